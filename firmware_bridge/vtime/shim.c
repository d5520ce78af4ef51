/* merbench virtual-time shim: preloaded into the firmware (LD_PRELOAD), and loaded by the
 * bench with ctypes for the host side of the same control channel.
 *
 * Firmware side: clock reads, sleeps and waits of every thread are answered in virtual
 * time kept in a shared-memory block (docs/clocks.md). Two modes:
 *   lockstep: virtual time moves only when every registered thread is blocked in an
 *             interposed wait (the bench then jumps it to the next event), plus a small
 *             fixed cost per unblocked clock read or poll, so busy-polling moves it too;
 *   scaled:   clocks run K times as fast as the real ones, sleeps and timeouts last 1/K.
 * Byte counting on the bench's serial port (and datagram counting on UDP sockets) makes
 * what a read returns independent of the kernel's delivery delay.
 *
 * Host side (mc_host_*): create the block, wait until every thread is blocked, wake the
 * threads whose wake-up is due.
 *
 * Nothing here runs unless MERBENCH_VTIME names a block: without it every interposed call
 * goes straight to libc.
 */
#define _GNU_SOURCE
#include <dlfcn.h>
#include <errno.h>
#include <fcntl.h>
#include <linux/futex.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <sys/prctl.h>
#include <signal.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/ioctl.h>
#include <sys/mman.h>
#include <sys/select.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/syscall.h>
#include <sys/time.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

#define MC_MAGIC 0x4d455654u /* "MEVT" */
#define MC_VERSION 4u
#define MC_SLOTS 64
#define MC_FDS 4096
#define MC_RING 65536
#define DRAIN_BYTES 1024 /* the pty's copy is dropped this often: well inside its 4 kB line buffer */
#define MC_NEVER INT64_MAX
#define NS 1000000000LL
#ifndef MC_SOURCE_SHA
#define MC_SOURCE_SHA "" /* setup.py stamps the sha256 of this file: a stale build is told */
#endif

enum { MODE_OFF = 0, MODE_LOCKSTEP = 1, MODE_SCALED = 2 };
enum { SLOT_FREE = 0, SLOT_RUNNING = 1, SLOT_BLOCKED = 2, SLOT_EXITED = 3 };

struct mc_slot {
    _Atomic uint32_t state;
    _Atomic uint32_t wake;        /* futex word: the host adds one to wake the thread */
    int32_t pid, tid;
    _Atomic int64_t deadline;     /* virtual ns of the thread's wake-up, MC_NEVER: none */
    _Atomic uint32_t wants_port;  /* blocked in a wait that includes reading the port */
    _Atomic uint32_t signalled;   /* a signal handler ran while the thread was blocked */
    _Atomic uint32_t eintr;       /* the host woke it for that handler: the wait fails EINTR */
    uint32_t pad;
    _Atomic int64_t blocks;       /* how many times it blocked */
};

struct mc_shared {
    uint32_t magic, version;
    _Atomic uint32_t mode;        /* MODE_*; the host may switch a run to MODE_OFF */
    uint32_t nslots;
    int32_t host_pid, pad0;
    _Atomic int64_t now;          /* lockstep: virtual ns since the run's start */
    _Atomic int64_t next_event;   /* lockstep: earliest host event or thread wake-up, ns */
    int64_t poll_cost;            /* ns charged per unblocked clock read or poll */
    double cpu_scale;             /* >0: charge thread CPU time x cpu_scale */
    double scale;                 /* scaled: K */
    int64_t mono_base;            /* virtual MONOTONIC at now = 0, ns */
    int64_t real_base;            /* virtual REALTIME at now = 0, ns */
    int64_t scaled_origin;        /* scaled: real MONOTONIC ns where the scaled clocks start */
    int64_t scaled_real_origin;   /* scaled: real REALTIME ns at the same instant */
    uint64_t port_rdev;           /* st_rdev of the port's terminal (0: none) */
    _Atomic uint64_t fw_tx;       /* bytes the firmware wrote to the port */
    _Atomic uint64_t fw_rx;       /* bytes the firmware read from the port */
    _Atomic uint64_t bus_tx;      /* bytes the bus wrote to the port */
    _Atomic uint64_t bus_rx;      /* bytes the bus read from the port */
    _Atomic uint64_t udp_tx;      /* datagrams the bench sent the firmware */
    _Atomic uint64_t udp_rx;      /* datagrams the firmware received */
    _Atomic uint32_t changed;     /* futex word: a thread blocked, registered or exited */
    _Atomic uint32_t registered;  /* slots ever taken */
    _Atomic int64_t unblocked;    /* unblocked clock reads and polls charged */
    _Atomic int64_t charged_cpu;  /* ns of CPU time charged (cpu_scale) */
    _Atomic uint64_t signals;     /* signal handlers the firmware has run to the end */
    int64_t spin_ns;              /* wall ns either side spins before it sleeps on a futex:
                                   * worth it only when the two run on different CPUs */
    struct mc_slot slots[MC_SLOTS];
    uint8_t fw_ring[MC_RING];     /* what the firmware wrote, at fw_tx modulo MC_RING */
    uint8_t bus_ring[MC_RING];    /* what the bus wrote, at bus_tx modulo MC_RING */
};

static struct mc_shared *sh;
static pthread_once_t once = PTHREAD_ONCE_INIT;
static __thread struct mc_slot *my_slot;
static __thread int64_t my_cpu_mark = -1;
static __thread int in_shim;
static __thread volatile int in_block;      /* inside block_until (a handler may interrupt) */
static __thread volatile int last_restart;  /* the last such handler had SA_RESTART */
static pthread_key_t slot_key;
static _Atomic uint8_t fd_kind[MC_FDS];  /* 0 unknown, 1 port, 2 udp, 3 other */
static _Atomic uint8_t ep_has_port[MC_FDS];  /* the port is in this epoll set */
static uint64_t ep_port_data[MC_FDS];    /* the port's epoll_data in that epoll set */
static uint64_t undrained;               /* bytes taken from the ring, not yet from the pty */
static pthread_mutex_t port_lock = PTHREAD_MUTEX_INITIALIZER;

static int (*r_clock_gettime)(clockid_t, struct timespec *);
static int (*r_gettimeofday)(struct timeval *, void *);
static int (*r_nanosleep)(const struct timespec *, struct timespec *);
static int (*r_clock_nanosleep)(clockid_t, int, const struct timespec *, struct timespec *);
static int (*r_select)(int, fd_set *, fd_set *, fd_set *, struct timeval *);
static int (*r_pselect)(int, fd_set *, fd_set *, fd_set *, const struct timespec *, const sigset_t *);
static int (*r_poll)(struct pollfd *, nfds_t, int);
static int (*r_ppoll)(struct pollfd *, nfds_t, const struct timespec *, const sigset_t *);
static int (*r_epoll_wait)(int, struct epoll_event *, int, int);
static int (*r_epoll_pwait)(int, struct epoll_event *, int, int, const sigset_t *);
static int (*r_epoll_ctl)(int, int, int, struct epoll_event *);
static ssize_t (*r_read)(int, void *, size_t);
static ssize_t (*r_write)(int, const void *, size_t);
static int (*r_close)(int);
static ssize_t (*r_recvfrom)(int, void *, size_t, int, struct sockaddr *, socklen_t *);
static ssize_t (*r_recv)(int, void *, size_t, int);
static ssize_t (*r_recvmsg)(int, struct msghdr *, int);
static pid_t (*r_waitpid)(pid_t, int *, int);
static pid_t (*r_wait4)(pid_t, int *, int, struct rusage *);
static int (*r_ioctl)(int, unsigned long, ...);

#define REAL(name) r_##name = dlsym(RTLD_NEXT, #name)

static void resolve(void) {
    REAL(clock_gettime); REAL(gettimeofday); REAL(nanosleep); REAL(clock_nanosleep);
    REAL(select); REAL(pselect); REAL(poll); REAL(ppoll); REAL(epoll_wait); REAL(epoll_pwait);
    REAL(epoll_ctl); REAL(read); REAL(write); REAL(close); REAL(recvfrom); REAL(recv);
    REAL(recvmsg); REAL(waitpid); REAL(wait4); REAL(ioctl);
}

static long futex(_Atomic uint32_t *w, int op, uint32_t val, const struct timespec *ts) {
    return syscall(SYS_futex, (uint32_t *)w, op, val, ts, NULL, 0);
}

static int64_t real_ns(clockid_t c) {
    struct timespec ts;
    if (r_clock_gettime) r_clock_gettime(c, &ts);
    else syscall(SYS_clock_gettime, c, &ts);
    return (int64_t)ts.tv_sec * NS + ts.tv_nsec;
}


static void on_thread_exit(void *p) {
    struct mc_slot *s = p;
    if (s && sh) {
        atomic_store(&s->state, SLOT_EXITED);
        atomic_fetch_add(&sh->changed, 1);
        futex(&sh->changed, FUTEX_WAKE, INT32_MAX, NULL);
    }
}

static void at_exit(void) {
    if (my_slot) on_thread_exit(my_slot);
    my_slot = NULL;
}

static void after_fork_child(void) {
    /* the child is a new thread of a new process: it registers on its next call */
    my_slot = NULL;
    my_cpu_mark = -1;
}

static void init(void) {
    resolve();
    const char *path = getenv("MERBENCH_VTIME");
    if (!path || !*path) return;
    int fd = open(path, O_RDWR | O_CLOEXEC);
    if (fd < 0) return;
    void *p = mmap(NULL, sizeof(struct mc_shared), PROT_READ | PROT_WRITE, MAP_SHARED, fd, 0);
    r_close(fd);
    if (p == MAP_FAILED) return;
    struct mc_shared *s = p;
    if (s->magic != MC_MAGIC || s->version != MC_VERSION) return;
    sh = s;
    prctl(PR_SET_TIMERSLACK, 1000UL, 0, 0, 0); /* its short real waits end on time */
    pthread_key_create(&slot_key, on_thread_exit);
    pthread_atfork(NULL, NULL, after_fork_child);
    atexit(at_exit);
}

static inline int cur_mode(void) { return sh ? (int)atomic_load(&sh->mode) : MODE_OFF; }

static inline int active(void) {
    pthread_once(&once, init);
    return cur_mode() != MODE_OFF && !in_shim;
}

/* This thread's slot, taken on its first interposed call (or re-used after an exec). */
static struct mc_slot *slot(void) {
    if (my_slot) return my_slot;
    int pid = getpid(), tid = (int)syscall(SYS_gettid);
    struct mc_slot *got = NULL;
    for (int i = 0; i < MC_SLOTS && !got; i++)
        if (sh->slots[i].pid == pid && sh->slots[i].tid == tid) got = &sh->slots[i];
    for (int i = 0; i < MC_SLOTS && !got; i++) {
        uint32_t f = SLOT_FREE, x = SLOT_EXITED;
        if (atomic_compare_exchange_strong(&sh->slots[i].state, &f, SLOT_RUNNING) ||
            atomic_compare_exchange_strong(&sh->slots[i].state, &x, SLOT_RUNNING)) {
            got = &sh->slots[i];
            atomic_fetch_add(&sh->registered, 1);
        }
    }
    if (!got) abort(); /* more threads than slots: refuse rather than run untracked */
    got->pid = pid;
    got->tid = tid;
    atomic_store(&got->deadline, MC_NEVER);
    atomic_store(&got->state, SLOT_RUNNING);
    my_slot = got;
    pthread_setspecific(slot_key, got);
    atomic_fetch_add(&sh->changed, 1);
    futex(&sh->changed, FUTEX_WAKE, INT32_MAX, NULL);
    return got;
}

/* ---- lockstep core ------------------------------------------------------------------- */

static void lower_next_event(int64_t t) {
    int64_t cur = atomic_load(&sh->next_event);
    while (t < cur && !atomic_compare_exchange_weak(&sh->next_event, &cur, t)) {}
}

/* Block until the host wakes this thread: at `deadline` (virtual ns, MC_NEVER: none) or,
 * with `port`, when the bus has written to the port. Returns 1 when the host woke it
 * because a signal handler ran meanwhile (the bench's signal: the wait is interrupted,
 * EINTR, at the virtual instant the signal was sent), 0 otherwise. errno is kept: a
 * futex's EINTR or ETIMEDOUT left behind made Python's select() retry (one more clock
 * read) whenever the signal happened to land in the futex rather than in the spin. */
static int block_until(int64_t deadline, int port) {
    int saved_errno = errno;
    struct mc_slot *s = slot();
    atomic_store(&s->deadline, deadline);
    atomic_store(&s->wants_port, (uint32_t)port);
    atomic_store(&s->signalled, 0);
    atomic_store(&s->eintr, 0);
    if (deadline != MC_NEVER) lower_next_event(deadline);
    uint32_t seq = atomic_load(&s->wake);
    atomic_fetch_add(&s->blocks, 1);
    in_block = 1;
    atomic_store(&s->state, SLOT_BLOCKED);
    atomic_fetch_add(&sh->changed, 1);
    futex(&sh->changed, FUTEX_WAKE, INT32_MAX, NULL);
    /* spin a little first: the bench usually answers within tens of microseconds, and a
     * futex wake-up costs about as much again in scheduler latency */
    int64_t spin_end = real_ns(CLOCK_MONOTONIC) + sh->spin_ns;
    while (atomic_load(&s->wake) == seq && real_ns(CLOCK_MONOTONIC) < spin_end)
        __builtin_ia32_pause();
    struct timespec ts = {0, 100000000};
    while (atomic_load(&s->wake) == seq) {
        if (cur_mode() == MODE_OFF) break;  /* the bench let go while we were blocking */
        futex(&s->wake, FUTEX_WAIT, seq, &ts);
        if (atomic_load(&s->wake) == seq && kill(sh->host_pid, 0) != 0 && errno == ESRCH) {
            /* the bench is gone: carry on in real time rather than hang */
            atomic_store(&sh->mode, MODE_OFF);
            break;
        }
    }
    in_block = 0;
    /* the host set RUNNING before waking us */
    int intr = (int)atomic_exchange(&s->eintr, 0);
    errno = saved_errno;
    return intr;
}

static int64_t vnow(void);

static int bus_has_input(void) {
    return atomic_load(&sh->fw_tx) != atomic_load(&sh->bus_rx);
}

/* Charge `cost` ns to virtual time: at once when no event falls due in between (and the
 * bus has read what the firmware wrote), otherwise by blocking until then. */
static void charge(int64_t cost) {
    for (;;) {
        int64_t now = atomic_load(&sh->now);
        int64_t target = now + cost;
        if (bus_has_input() || target >= atomic_load(&sh->next_event)) {
            /* a clock read or a non-blocking call cannot fail EINTR: a signal's handler
             * runs, and the call still ends at its target */
            while (block_until(target, 0) && cur_mode() == MODE_LOCKSTEP && vnow() < target) {}
            return;
        }
        if (atomic_compare_exchange_weak(&sh->now, &now, target)) return;
    }
}

static void charge_cpu(void) {
    if (!(sh->cpu_scale > 0)) return;
    int64_t c = real_ns(CLOCK_THREAD_CPUTIME_ID);
    if (my_cpu_mark < 0) { my_cpu_mark = c; return; }
    int64_t d = (int64_t)((double)(c - my_cpu_mark) * sh->cpu_scale);
    my_cpu_mark = c;
    if (d > 0) {
        atomic_fetch_add(&sh->charged_cpu, d);
        charge(d);
    }
}

/* Every interposed call in lockstep starts here: register, charge CPU time. */
static void enter(void) {
    slot();
    charge_cpu();
}

static void unblocked(void) {
    atomic_fetch_add(&sh->unblocked, 1);
    charge(sh->poll_cost);
}

static int64_t vnow(void) { return atomic_load(&sh->now); }

/* ---- the port and UDP sockets ------------------------------------------------------- */

static int kind(int fd) {
    if (fd < 0 || fd >= MC_FDS) return 3;
    int k = atomic_load(&fd_kind[fd]);
    if (k) return k;
    struct stat st;
    k = 3;
    if (fstat(fd, &st) == 0) {
        if (S_ISCHR(st.st_mode) && sh->port_rdev && st.st_rdev == sh->port_rdev) k = 1;
        else if (S_ISSOCK(st.st_mode)) {
            int type = 0;
            socklen_t len = sizeof type;
            if (getsockopt(fd, SOL_SOCKET, SO_TYPE, &type, &len) == 0 && type == SOCK_DGRAM) k = 2;
        }
    }
    atomic_store(&fd_kind[fd], (uint8_t)k);
    return k;
}

static void forget_fd(int fd) {
    if (fd >= 0 && fd < MC_FDS) {
        atomic_store(&fd_kind[fd], 0);
        atomic_store(&ep_has_port[fd], 0);
    }
}

/* Bytes the bus has written that the firmware has not read. */
static int64_t port_avail(void) {
    return (int64_t)(atomic_load(&sh->bus_tx) - atomic_load(&sh->fw_rx));
}

/* The firmware reads the bus's bytes from the shared ring, at once and whole: the pty's
 * own copy arrives a kernel worker later (measured: up to 4 ms), so it is read and
 * dropped here as it comes, never waited for. */
static void drain(int fd) {
    if (undrained < DRAIN_BYTES) return;  /* now and then: a pty read costs ~0.1 ms */
    int saved_errno = errno;
    int ready = 0;
    if (r_ioctl(fd, FIONREAD, &ready) != 0 || ready <= 0) { errno = saved_errno; return; }
    int fl = fcntl(fd, F_GETFL);
    if (fl >= 0 && !(fl & O_NONBLOCK)) fcntl(fd, F_SETFL, fl | O_NONBLOCK);
    uint8_t junk[4096];
    while (undrained) {
        ssize_t r = r_read(fd, junk, undrained < sizeof junk ? undrained : sizeof junk);
        if (r <= 0) break;
        undrained = (uint64_t)r > undrained ? 0 : undrained - (uint64_t)r;
    }
    if (fl >= 0 && !(fl & O_NONBLOCK)) fcntl(fd, F_SETFL, fl);
    errno = saved_errno;
}

/* Copy up to `n` of the bus's bytes into `buf`; how many. */
static size_t take(int fd, void *buf, size_t n) {
    pthread_mutex_lock(&port_lock);
    int64_t avail = port_avail();
    size_t k = avail < (int64_t)n ? (size_t)avail : n;
    uint64_t at = atomic_load(&sh->fw_rx);
    for (size_t i = 0; i < k; i++) ((uint8_t *)buf)[i] = sh->bus_ring[(at + i) % MC_RING];
    atomic_fetch_add(&sh->fw_rx, k);
    undrained += k;
    drain(fd);
    pthread_mutex_unlock(&port_lock);
    return k;
}

/* Every datagram the bench has counted has been read: one the kernel holds beyond them
 * was sent for a later instant (the world steps ahead of the firmware), so it is not
 * readable yet. */
static int udp_drained(void) {
    return atomic_load(&sh->udp_tx) <= atomic_load(&sh->udp_rx);
}

/* Wait (capped) until a datagram the bench has sent is readable on `fd`. */
static void await_udp(int fd) {
    if (udp_drained()) return;
    struct pollfd p = {fd, POLLIN, 0};
    r_poll(&p, 1, 20);
}

/* ---- waits ----------------------------------------------------------------------------- */

struct wait_set {
    int port;       /* 1: the set includes reading the port */
    int port_fd;
    int udp;        /* 1: the set includes reading a UDP socket */
};

/* A wait on descriptors with a virtual timeout (ns, -1: none). `probe` polls them with a
 * zero timeout, the port counting as readable exactly when the ring holds bytes, and
 * returns the ready count (or -1 with errno). */
typedef int (*probe_fn)(void *ctx, struct wait_set *ws);

static int vwait(void *ctx, probe_fn probe, struct wait_set *ws, int64_t timeout) {
    enter();
    int64_t deadline = timeout < 0 ? MC_NEVER : vnow() + timeout;
    for (;;) {
        if (ws->port) {
            pthread_mutex_lock(&port_lock);
            drain(ws->port_fd);
            pthread_mutex_unlock(&port_lock);
        }
        int n = probe(ctx, ws);
        if (n != 0) {
            if (n > 0) unblocked();
            return n;
        }
        if (timeout == 0) {
            unblocked();
            return 0;
        }
        if (deadline != MC_NEVER && vnow() >= deadline) return 0;
        int intr = block_until(deadline, ws->port);
        if (cur_mode() != MODE_LOCKSTEP) return probe(ctx, ws);  /* let go: an early timeout */
        if (intr) { errno = EINTR; return -1; }  /* as the kernel's waits do, SA_RESTART or not */
        if (deadline != MC_NEVER && vnow() >= deadline && !(ws->port && port_avail() > 0))
            return probe(ctx, ws);
    }
}

/* poll(2) */
struct poll_ctx { struct pollfd *fds; nfds_t n; };
static int poll_probe(void *c, struct wait_set *ws) {
    struct poll_ctx *p = c;
    int n = r_poll(p->fds, p->n, 0);
    if (n < 0 || !(ws->port || ws->udp)) return n;
    n = 0;
    int avail = ws->port && port_avail() > 0, drained = udp_drained();
    for (nfds_t i = 0; i < p->n; i++) {
        if (drained && kind(p->fds[i].fd) == 2) p->fds[i].revents &= ~(POLLIN | POLLRDNORM);
        if (ws->port && p->fds[i].fd == ws->port_fd && (p->fds[i].events & POLLIN)) {
            p->fds[i].revents &= ~(POLLIN | POLLRDNORM);
            if (avail) p->fds[i].revents |= POLLIN | (p->fds[i].events & POLLRDNORM);
        }
        if (p->fds[i].revents) n++;
    }
    return n;
}
static void poll_set(struct pollfd *fds, nfds_t n, struct wait_set *ws) {
    ws->port = ws->udp = 0;
    for (nfds_t i = 0; i < n; i++) {
        int k = kind(fds[i].fd);
        if (k == 1 && (fds[i].events & POLLIN)) { ws->port = 1; ws->port_fd = fds[i].fd; }
        if (k == 2 && (fds[i].events & POLLIN)) { ws->udp = 1; await_udp(fds[i].fd); }
    }
}

/* select(2) */
struct sel_ctx { int nfds; fd_set *r, *w, *e; fd_set r0, w0, e0; };
static int sel_probe(void *c, struct wait_set *ws) {
    struct sel_ctx *s = c;
    if (s->r) *s->r = s->r0;
    if (s->w) *s->w = s->w0;
    if (s->e) *s->e = s->e0;
    struct timeval tv = {0, 0};
    int n = r_select(s->nfds, s->r, s->w, s->e, &tv);
    if (n < 0) return n;
    if (ws->udp && s->r && udp_drained())
        for (int fd = 0; fd < s->nfds && fd < FD_SETSIZE; fd++)
            if (FD_ISSET(fd, s->r) && kind(fd) == 2) { FD_CLR(fd, s->r); n--; }
    if (!ws->port) return n;
    int was = FD_ISSET(ws->port_fd, s->r) != 0, is = port_avail() > 0;
    if (was && !is) { FD_CLR(ws->port_fd, s->r); n--; }
    if (!was && is) { FD_SET(ws->port_fd, s->r); n++; }
    return n;
}
static void sel_init(struct sel_ctx *s, int nfds, fd_set *r, fd_set *w, fd_set *e, struct wait_set *ws) {
    s->nfds = nfds; s->r = r; s->w = w; s->e = e;
    if (r) s->r0 = *r;
    if (w) s->w0 = *w;
    if (e) s->e0 = *e;
    ws->port = ws->udp = 0;
    for (int fd = 0; r && fd < nfds && fd < FD_SETSIZE; fd++) {
        if (!FD_ISSET(fd, r)) continue;
        int k = kind(fd);
        if (k == 1) { ws->port = 1; ws->port_fd = fd; }
        if (k == 2) { ws->udp = 1; await_udp(fd); }
    }
}

/* epoll: the port's own entry is decided by the ring */
struct ep_ctx { int epfd; struct epoll_event *ev; int max; };
static int ep_probe(void *c, struct wait_set *ws) {
    struct ep_ctx *e = c;
    int n = r_epoll_wait(e->epfd, e->ev, e->max, 0);
    if (n < 0 || !ws->port) return n;
    uint64_t data = ep_port_data[e->epfd];
    int m = 0;
    for (int i = 0; i < n; i++)
        if (e->ev[i].data.u64 != data) e->ev[m++] = e->ev[i];
    if (port_avail() > 0 && m < e->max) {
        e->ev[m].events = EPOLLIN;
        e->ev[m].data.u64 = data;
        m++;
    }
    return m;
}

/* ---- scaled ---------------------------------------------------------------------------- */

static int64_t scaled_mono(void) {
    int64_t r = real_ns(CLOCK_MONOTONIC);
    return sh->scaled_origin + (int64_t)((double)(r - sh->scaled_origin) * sh->scale);
}
static int64_t scaled_real(void) {
    int64_t r = real_ns(CLOCK_MONOTONIC);
    return sh->scaled_real_origin + (int64_t)((double)(r - sh->scaled_origin) * sh->scale);
}
static int64_t unscale(int64_t virt_dur) { return (int64_t)((double)virt_dur / sh->scale); }

/* ---- helpers ---------------------------------------------------------------------------- */

static int is_virtual_clock(clockid_t c) {
    return c == CLOCK_MONOTONIC || c == CLOCK_MONOTONIC_RAW || c == CLOCK_BOOTTIME ||
           c == CLOCK_MONOTONIC_COARSE || c == CLOCK_REALTIME || c == CLOCK_REALTIME_COARSE ||
           c == CLOCK_TAI;
}
static int is_wall(clockid_t c) {
    return c == CLOCK_REALTIME || c == CLOCK_REALTIME_COARSE || c == CLOCK_TAI;
}
static int64_t ts_ns(const struct timespec *t) { return (int64_t)t->tv_sec * NS + t->tv_nsec; }
static struct timespec ns_ts(int64_t n) {
    if (n < 0) n = 0;
    struct timespec t = {n / NS, n % NS};
    return t;
}

/* The virtual time of clock `c` now (lockstep or scaled), ns. */
static int64_t virt_clock(clockid_t c) {
    if (cur_mode() == MODE_SCALED) return is_wall(c) ? scaled_real() : scaled_mono();
    return (is_wall(c) ? sh->real_base : sh->mono_base) + vnow();
}

/* ---- interposed: clocks ------------------------------------------------------------------ */

int clock_gettime(clockid_t c, struct timespec *ts) {
    if (!active() || !is_virtual_clock(c)) return r_clock_gettime(c, ts);
    if (cur_mode() == MODE_LOCKSTEP) {
        enter();
        unblocked();
    }
    *ts = ns_ts(virt_clock(c));
    return 0;
}

int gettimeofday(struct timeval *tv, void *tz) {
    if (!active()) return r_gettimeofday(tv, tz);
    if (cur_mode() == MODE_LOCKSTEP) {
        enter();
        unblocked();
    }
    {
        int64_t n = virt_clock(CLOCK_REALTIME);
        tv->tv_sec = n / NS;
        tv->tv_usec = (n % NS) / 1000;
    }
    return 0;
}

time_t time(time_t *t) {
    if (!active()) {
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        if (t) *t = ts.tv_sec;
        return ts.tv_sec;
    }
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    if (t) *t = ts.tv_sec;
    return ts.tv_sec;
}

/* ---- interposed: sleeps ------------------------------------------------------------------ */

/* 0, or EINTR when the bench's signal interrupted the sleep (its handler has run). */
static int vsleep_until(int64_t deadline) {
    enter();
    while (cur_mode() == MODE_LOCKSTEP && vnow() < deadline)
        if (block_until(deadline, 0)) return EINTR;
    return 0;
}

int clock_nanosleep(clockid_t c, int flags, const struct timespec *req, struct timespec *rem) {
    if (!active() || !is_virtual_clock(c)) return r_clock_nanosleep(c, flags, req, rem);
    int64_t v = ts_ns(req);
    if (cur_mode() == MODE_SCALED) {
        int64_t dur = (flags & TIMER_ABSTIME) ? v - virt_clock(c) : v;
        struct timespec t = ns_ts(unscale(dur));
        int r = r_clock_nanosleep(CLOCK_MONOTONIC, 0, &t, NULL);
        if (r == EINTR && rem && !(flags & TIMER_ABSTIME)) *rem = ns_ts(0);
        return r;
    }
    int64_t base = is_wall(c) ? sh->real_base : sh->mono_base;
    int64_t deadline = (flags & TIMER_ABSTIME) ? v - base : vnow() + v;
    int r = vsleep_until(deadline);
    if (rem && !(flags & TIMER_ABSTIME)) *rem = ns_ts(r ? deadline - vnow() : 0);
    return r;
}

int nanosleep(const struct timespec *req, struct timespec *rem) {
    if (!active()) return r_nanosleep(req, rem);
    int r = clock_nanosleep(CLOCK_MONOTONIC, 0, req, rem);
    if (r) { errno = r; return -1; }
    return 0;
}

int usleep(useconds_t us) {
    struct timespec t = ns_ts((int64_t)us * 1000);
    return nanosleep(&t, NULL);
}

unsigned int sleep(unsigned int s) {
    struct timespec t = ns_ts((int64_t)s * NS), rem = {0, 0};
    if (nanosleep(&t, &rem) != 0) return (unsigned int)(rem.tv_sec + (rem.tv_nsec > 0));
    return 0;
}

/* ---- interposed: waits ------------------------------------------------------------------- */

static int scaled_ms(int ms) {
    if (ms <= 0) return ms;
    int64_t r = unscale((int64_t)ms * 1000000);
    return (int)((r + 999999) / 1000000);
}

int poll(struct pollfd *fds, nfds_t n, int ms) {
    if (!active()) return r_poll(fds, n, ms);
    if (cur_mode() == MODE_SCALED) return r_poll(fds, n, scaled_ms(ms));
    struct poll_ctx c = {fds, n};
    struct wait_set ws;
    poll_set(fds, n, &ws);
    return vwait(&c, poll_probe, &ws, ms < 0 ? -1 : (int64_t)ms * 1000000);
}

int __poll_chk(struct pollfd *fds, nfds_t n, int ms, size_t len) {
    (void)len;
    return poll(fds, n, ms);
}

int ppoll(struct pollfd *fds, nfds_t n, const struct timespec *t, const sigset_t *mask) {
    if (!active()) return r_ppoll(fds, n, t, mask);
    if (cur_mode() == MODE_SCALED) {
        struct timespec u;
        if (t) u = ns_ts(unscale(ts_ns(t)));
        return r_ppoll(fds, n, t ? &u : NULL, mask);
    }
    struct poll_ctx c = {fds, n};
    struct wait_set ws;
    poll_set(fds, n, &ws);
    return vwait(&c, poll_probe, &ws, t ? ts_ns(t) : -1);
}

int select(int nfds, fd_set *r, fd_set *w, fd_set *e, struct timeval *tv) {
    if (!active()) return r_select(nfds, r, w, e, tv);
    if (cur_mode() == MODE_SCALED) {
        struct timeval u;
        if (tv) {
            int64_t d = unscale((int64_t)tv->tv_sec * NS + (int64_t)tv->tv_usec * 1000);
            u.tv_sec = d / NS;
            u.tv_usec = (d % NS) / 1000;
        }
        return r_select(nfds, r, w, e, tv ? &u : NULL);
    }
    struct sel_ctx c;
    struct wait_set ws;
    sel_init(&c, nfds, r, w, e, &ws);
    int64_t t = tv ? (int64_t)tv->tv_sec * NS + (int64_t)tv->tv_usec * 1000 : -1;
    int n = vwait(&c, sel_probe, &ws, t);
    if (n == 0) {
        if (r) FD_ZERO(r);
        if (w) FD_ZERO(w);
        if (e) FD_ZERO(e);
    }
    if (tv) tv->tv_sec = tv->tv_usec = 0;
    return n;
}

int pselect(int nfds, fd_set *r, fd_set *w, fd_set *e, const struct timespec *t, const sigset_t *m) {
    if (!active()) return r_pselect(nfds, r, w, e, t, m);
    if (cur_mode() == MODE_SCALED) {
        struct timespec u;
        if (t) u = ns_ts(unscale(ts_ns(t)));
        return r_pselect(nfds, r, w, e, t ? &u : NULL, m);
    }
    struct sel_ctx c;
    struct wait_set ws;
    sel_init(&c, nfds, r, w, e, &ws);
    int n = vwait(&c, sel_probe, &ws, t ? ts_ns(t) : -1);
    if (n == 0) {
        if (r) FD_ZERO(r);
        if (w) FD_ZERO(w);
        if (e) FD_ZERO(e);
    }
    return n;
}

int epoll_ctl(int epfd, int op, int fd, struct epoll_event *ev) {
    int r = r_epoll_ctl ? r_epoll_ctl(epfd, op, fd, ev) : (resolve(), r_epoll_ctl(epfd, op, fd, ev));
    if (r == 0 && active() && epfd >= 0 && epfd < MC_FDS && kind(fd) == 1) {
        if (op == EPOLL_CTL_DEL) atomic_store(&ep_has_port[epfd], 0);
        else if (ev && (ev->events & EPOLLIN)) {
            ep_port_data[epfd] = ev->data.u64;
            atomic_store(&ep_has_port[epfd], 1);
        }
    }
    return r;
}

int epoll_wait(int epfd, struct epoll_event *ev, int max, int ms) {
    if (!active()) return r_epoll_wait(epfd, ev, max, ms);
    if (cur_mode() == MODE_SCALED) return r_epoll_wait(epfd, ev, max, scaled_ms(ms));
    struct ep_ctx c = {epfd, ev, max};
    struct wait_set ws = {0, -1};
    if (epfd >= 0 && epfd < MC_FDS && atomic_load(&ep_has_port[epfd])) {
        ws.port = 1;
        ws.port_fd = -1;
    }
    return vwait(&c, ep_probe, &ws, ms < 0 ? -1 : (int64_t)ms * 1000000);
}

int epoll_pwait(int epfd, struct epoll_event *ev, int max, int ms, const sigset_t *m) {
    if (!active()) return r_epoll_pwait(epfd, ev, max, ms, m);
    return epoll_wait(epfd, ev, max, ms);
}

pid_t waitpid(pid_t pid, int *status, int options) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || (options & WNOHANG)) return r_waitpid(pid, status, options);
    /* waiting for a child is blocked for virtual time's sake: the child runs meanwhile */
    struct mc_slot *s = slot();
    atomic_store(&s->deadline, MC_NEVER);
    atomic_store(&s->state, SLOT_BLOCKED);
    atomic_fetch_add(&sh->changed, 1);
    futex(&sh->changed, FUTEX_WAKE, INT32_MAX, NULL);
    pid_t r = r_waitpid(pid, status, options);
    atomic_store(&s->state, SLOT_RUNNING);
    return r;
}

pid_t wait4(pid_t pid, int *status, int options, struct rusage *ru) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || (options & WNOHANG)) return r_wait4(pid, status, options, ru);
    struct mc_slot *s = slot();
    atomic_store(&s->deadline, MC_NEVER);
    atomic_store(&s->state, SLOT_BLOCKED);
    atomic_fetch_add(&sh->changed, 1);
    futex(&sh->changed, FUTEX_WAKE, INT32_MAX, NULL);
    pid_t r = r_wait4(pid, status, options, ru);
    atomic_store(&s->state, SLOT_RUNNING);
    return r;
}

/* ---- interposed: reads and writes ---------------------------------------------------------- */

ssize_t read(int fd, void *buf, size_t n) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 1) return r_read(fd, buf, n);
    enter();
    if (n == 0) return 0;
    if (port_avail() <= 0) {
        int fl = fcntl(fd, F_GETFL);
        if (fl >= 0 && (fl & O_NONBLOCK)) {
            unblocked();
            pthread_mutex_lock(&port_lock);
            drain(fd);
            pthread_mutex_unlock(&port_lock);
            if (port_avail() <= 0) { errno = EAGAIN; return -1; }
        } else {
            /* a blocking read: VMIN = 0 waits up to VTIME, VMIN > 0 for the first byte */
            struct termios tio;
            int64_t t = -1;
            if (tcgetattr(fd, &tio) == 0) {
                if (tio.c_cc[VMIN] == 0 && tio.c_cc[VTIME] == 0) t = 0;
                else if (tio.c_cc[VMIN] == 0) t = (int64_t)tio.c_cc[VTIME] * 100000000LL;
            }
            struct pollfd p = {fd, POLLIN, 0};
            struct poll_ctx c = {&p, 1};
            struct wait_set ws = {1, fd};
            int got = vwait(&c, poll_probe, &ws, t);
            if (got < 0 && errno == EINTR && last_restart) return read(fd, buf, n);  /* SA_RESTART */
            if (got < 0) return -1;
            if (got == 0) return 0;
        }
    }
    return (ssize_t)take(fd, buf, n);
}

ssize_t __read_chk(int fd, void *buf, size_t n, size_t len) {
    (void)len;
    return read(fd, buf, n);
}

ssize_t write(int fd, const void *buf, size_t n) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 1) return r_write(fd, buf, n);
    enter();
    ssize_t r = r_write(fd, buf, n);
    if (r > 0) {
        /* the bus takes them from the ring at once; the pty's copy is dropped there */
        uint64_t at = atomic_load(&sh->fw_tx);
        for (ssize_t i = 0; i < r; i++) sh->fw_ring[(at + (uint64_t)i) % MC_RING] = ((const uint8_t *)buf)[i];
        atomic_fetch_add(&sh->fw_tx, (uint64_t)r);
    }
    return r;
}

int close(int fd) {
    if (!r_close) resolve();
    forget_fd(fd);
    return r_close(fd);
}

static int nonblocking(int fd, int flags) {
    if (flags & MSG_DONTWAIT) return 1;
    int fl = fcntl(fd, F_GETFL);
    return fl >= 0 && (fl & O_NONBLOCK);
}

static void count_udp(int fd, ssize_t r) {
    if (r >= 0) atomic_fetch_add(&sh->udp_rx, 1);
    (void)fd;
}

ssize_t recvfrom(int fd, void *buf, size_t n, int flags, struct sockaddr *a, socklen_t *l) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 2) return r_recvfrom(fd, buf, n, flags, a, l);
    enter();
    if (udp_drained() && nonblocking(fd, flags)) { unblocked(); errno = EAGAIN; return -1; }
    await_udp(fd);
    ssize_t r = r_recvfrom(fd, buf, n, flags, a, l);
    if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) { int e = errno; unblocked(); errno = e; }
    else if (!(flags & MSG_PEEK)) count_udp(fd, r);
    return r;
}

ssize_t recv(int fd, void *buf, size_t n, int flags) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 2) return r_recv(fd, buf, n, flags);
    return recvfrom(fd, buf, n, flags, NULL, NULL);
}

ssize_t recvmsg(int fd, struct msghdr *m, int flags) {
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 2) return r_recvmsg(fd, m, flags);
    enter();
    if (udp_drained() && nonblocking(fd, flags)) { unblocked(); errno = EAGAIN; return -1; }
    await_udp(fd);
    ssize_t r = r_recvmsg(fd, m, flags);
    if (r < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) { int e = errno; unblocked(); errno = e; }
    else if (!(flags & MSG_PEEK)) count_udp(fd, r);
    return r;
}

/* Signal handlers are wrapped so the bench knows when one has run: it signals the
 * firmware only while every thread is blocked, and waits for this count before time
 * moves on, so a signal lands at the same virtual instant in every run. */
static struct sigaction user_act[65];

static void tramp(int sig, siginfo_t *info, void *uc) {
    int saved_errno = errno;
    struct sigaction *a = &user_act[sig];
    if (a->sa_flags & SA_SIGINFO) a->sa_sigaction(sig, info, uc);
    else if (a->sa_handler != SIG_IGN && a->sa_handler != SIG_DFL) a->sa_handler(sig);
    if (sh) {
        /* ran inside a virtual wait: the bench wakes this thread (mc_host_interrupt) */
        if (in_block && my_slot) {
            last_restart = (a->sa_flags & SA_RESTART) != 0;
            atomic_store(&my_slot->signalled, 1);
        }
        atomic_fetch_add(&sh->signals, 1);
    }
    errno = saved_errno;
}

int sigaction(int sig, const struct sigaction *act, struct sigaction *old) {
    static int (*r_sigaction)(int, const struct sigaction *, struct sigaction *);
    if (!r_sigaction) r_sigaction = dlsym(RTLD_NEXT, "sigaction");
    pthread_once(&once, init);
    if (!sh || sig <= 0 || sig > 64 || sig == SIGSEGV || sig == SIGBUS || sig == SIGFPE ||
        sig == SIGILL)
        return r_sigaction(sig, act, old);
    struct sigaction prev = user_act[sig];
    int wrapped = prev.sa_handler != NULL && prev.sa_handler != SIG_DFL && prev.sa_handler != SIG_IGN;
    int r;
    if (act && act->sa_handler != SIG_DFL && act->sa_handler != SIG_IGN) {
        struct sigaction w = *act;
        w.sa_flags |= SA_SIGINFO;
        w.sa_sigaction = tramp;
        struct sigaction kold;
        r = r_sigaction(sig, &w, &kold);
        if (r == 0) {
            if (old) *old = wrapped ? prev : kold;
            user_act[sig] = *act;
        }
        return r;
    }
    r = r_sigaction(sig, act, old);
    if (r == 0 && old && wrapped) *old = prev;
    if (r == 0 && act) memset(&user_act[sig], 0, sizeof user_act[sig]);
    return r;
}

sighandler_t signal(int sig, sighandler_t h) {
    struct sigaction a, o;
    memset(&a, 0, sizeof a);
    a.sa_handler = h;
    a.sa_flags = SA_RESTART;
    sigemptyset(&a.sa_mask);
    if (sigaction(sig, &a, &o) != 0) return SIG_ERR;
    return o.sa_handler;
}

int tcflush(int fd, int q) {
    static int (*r_tcflush)(int, int);
    if (!r_tcflush) r_tcflush = dlsym(RTLD_NEXT, "tcflush");
    if (!active() || cur_mode() != MODE_LOCKSTEP || kind(fd) != 1 || q == TCOFLUSH) return r_tcflush(fd, q);
    enter();
    if (q == TCIFLUSH || q == TCIOFLUSH) {
        /* what the bus wrote and the firmware has not read is discarded whole (the
         * pty's copy goes with the drain) */
        pthread_mutex_lock(&port_lock);
        int64_t avail = port_avail();
        if (avail > 0) {
            atomic_fetch_add(&sh->fw_rx, (uint64_t)avail);
            undrained += (uint64_t)avail;
        }
        drain(fd);
        pthread_mutex_unlock(&port_lock);
    }
    return q == TCIOFLUSH ? r_tcflush(fd, TCOFLUSH) : 0;
}

int ioctl(int fd, unsigned long req, ...) {
    if (!r_ioctl) resolve();
    va_list ap;
    va_start(ap, req);
    void *arg = va_arg(ap, void *);
    va_end(ap);
    if (req == FIONREAD && active() && cur_mode() == MODE_LOCKSTEP && kind(fd) == 1) {
        enter();
        unblocked();
        *(int *)arg = (int)port_avail();   /* the ring's count, not the pty's */
        return 0;
    }
    return r_ioctl(fd, req, arg);
}

__attribute__((constructor)) static void shim_load(void) {
    pthread_once(&once, init);
    if (cur_mode() == MODE_LOCKSTEP) slot(); /* the main thread takes part from the start */
}

/* ---- the host side ---------------------------------------------------------------------- */

void mc_host_release(void *p);

size_t mc_size(void) { return sizeof(struct mc_shared); }

/* Lay out a new block in the mapped memory `p` (zeroed, mc_size() bytes). */
void mc_host_init(void *p, int m, int64_t poll_cost, double cpu_scale, double scale,
                  int64_t mono_base, int64_t real_base, uint64_t port_rdev) {
    resolve();
    struct mc_shared *s = p;
    memset(s, 0, sizeof *s);
    s->magic = MC_MAGIC;
    s->version = MC_VERSION;
    s->mode = (uint32_t)m;
    s->nslots = MC_SLOTS;
    s->host_pid = getpid();
    s->poll_cost = poll_cost;
    s->cpu_scale = cpu_scale;
    s->scale = scale;
    s->mono_base = mono_base;
    s->real_base = real_base;
    s->port_rdev = port_rdev;
    s->next_event = 0;
    if (m == MODE_SCALED) {
        s->scaled_origin = real_ns(CLOCK_MONOTONIC);
        s->scaled_real_origin = real_ns(CLOCK_REALTIME);
    }
    s->spin_ns = 30000;
    for (int i = 0; i < MC_SLOTS; i++) s->slots[i].deadline = MC_NEVER;
}

/* How long either side spins before it sleeps (wall ns; 0: never spin). */
void mc_host_set_spin(void *p, int64_t ns) { ((struct mc_shared *)p)->spin_ns = ns; }

/* The sha256 of the shim.c this library was built from ("" when built without it): the
 * bench compares it with the source beside it and refuses a stale build in one line. */
const char *mc_source_sha(void) { return MC_SOURCE_SHA; }

/* The block's layout version: a block made by another build is refused. */
int mc_host_version(void *p) { return (int)((struct mc_shared *)p)->version; }

static int thread_alive(int pid, int tid) {
    if (syscall(SYS_tgkill, pid, tid, 0) != 0 && errno == ESRCH) return 0;
    /* a killed process is a zombie until its parent reaps it: its threads are gone */
    char path[64], buf[256];
    snprintf(path, sizeof path, "/proc/%d/task/%d/stat", pid, tid);
    int fd = open(path, O_RDONLY | O_CLOEXEC);
    if (fd < 0) return 0;
    ssize_t n = r_read(fd, buf, sizeof buf - 1);
    r_close(fd);
    if (n <= 0) return 0;
    buf[n] = 0;
    char *rp = strrchr(buf, ')');
    return !(rp && rp[1] == ' ' && (rp[2] == 'Z' || rp[2] == 'X'));
}

/* Mark the slots of threads that died without saying so (kill -9) as exited. */
static void reap(struct mc_shared *s) {
    for (int i = 0; i < MC_SLOTS; i++) {
        struct mc_slot *t = &s->slots[i];
        uint32_t st = atomic_load(&t->state);
        if ((st == SLOT_RUNNING || st == SLOT_BLOCKED) && t->tid && !thread_alive(t->pid, t->tid))
            atomic_store(&t->state, SLOT_EXITED);
    }
}

/* 1 when at least one thread has registered and none is running; 0 otherwise. */
static int quiet(struct mc_shared *s) {
    if (atomic_load(&s->registered) == 0) return 0;
    for (int i = 0; i < MC_SLOTS; i++)
        if (atomic_load(&s->slots[i].state) == SLOT_RUNNING) return 0;
    return 1;
}

/* Wait up to `timeout_ns` of wall time until every firmware thread is blocked.
 * Returns 1 when they are, 0 on timeout, 2 when every registered thread has exited,
 * 3 on timeout when no thread has registered yet. */
int mc_host_wait(void *p, int64_t timeout_ns) {
    struct mc_shared *s = p;
    int64_t end = real_ns(CLOCK_MONOTONIC) + timeout_ns;
    int reaped = 0;
    int64_t spun = 0;
    for (;;) {
        uint32_t seq = atomic_load(&s->changed);
        if (quiet(s)) {
            int any = 0;
            for (int i = 0; i < MC_SLOTS; i++)
                if (atomic_load(&s->slots[i].state) == SLOT_BLOCKED) any = 1;
            return any ? 1 : 2;
        }
        int64_t left = end - real_ns(CLOCK_MONOTONIC);
        if (left <= 0) {
            if (!reaped) { reap(s); reaped = 1; continue; }
            return atomic_load(&s->registered) ? 0 : 3;
        }
        if (spun < s->spin_ns) {       /* see block_until: spin before sleeping */
            int64_t t0 = real_ns(CLOCK_MONOTONIC);
            while (atomic_load(&s->changed) == seq && real_ns(CLOCK_MONOTONIC) - t0 < 20000)
                __builtin_ia32_pause();
            spun += real_ns(CLOCK_MONOTONIC) - t0;
            continue;
        }
        if (left > 20000000) left = 20000000; /* re-check for dead threads now and then */
        struct timespec ts = ns_ts(left);
        futex(&s->changed, FUTEX_WAIT, seq, &ts);
        if (real_ns(CLOCK_MONOTONIC) >= end - 1) { reap(s); reaped = 1; }
    }
}

/* The earliest wake-up among blocked threads, virtual ns (MC_NEVER: none). */
int64_t mc_host_earliest(void *p) {
    struct mc_shared *s = p;
    int64_t m = MC_NEVER;
    for (int i = 0; i < MC_SLOTS; i++) {
        struct mc_slot *t = &s->slots[i];
        if (atomic_load(&t->state) == SLOT_BLOCKED) {
            int64_t d = atomic_load(&t->deadline);
            if (d < m) m = d;
        }
    }
    return m;
}

/* Set virtual time, publish the next host event, and wake every blocked thread whose
 * wake-up is due (or, with `port`, that waits to read the port). Returns how many. */
int mc_host_advance(void *p, int64_t now, int64_t next_event, int port) {
    struct mc_shared *s = p;
    atomic_store(&s->now, now);
    /* next_event first: a woken thread must see it before it charges anything */
    int64_t ne = next_event;
    uint64_t wake = 0;
    for (int i = 0; i < MC_SLOTS; i++) {
        struct mc_slot *t = &s->slots[i];
        if (atomic_load(&t->state) != SLOT_BLOCKED) continue;
        int64_t d = atomic_load(&t->deadline);
        if (d <= now || (port && atomic_load(&t->wants_port))) wake |= 1ull << i;
        else if (d < ne) ne = d;
    }
    atomic_store(&s->next_event, ne);
    int woken = 0;
    for (int i = 0; i < MC_SLOTS; i++) {
        if (!(wake >> i & 1)) continue;
        struct mc_slot *t = &s->slots[i];
        atomic_store(&t->state, SLOT_RUNNING);
        atomic_fetch_add(&t->wake, 1);
        futex(&t->wake, FUTEX_WAKE, 1, NULL);
        woken++;
    }
    return woken;
}

/* The bench's signal has been handled: set virtual time to `now` (and the next event to
 * it: a woken thread's first charge blocks), and wake every blocked thread in which a
 * handler ran, its wait failing EINTR, as a real one would. Returns how many. */
int mc_host_interrupt(void *p, int64_t now) {
    struct mc_shared *s = p;
    if (now > atomic_load(&s->now)) atomic_store(&s->now, now);
    atomic_store(&s->next_event, atomic_load(&s->now));
    int woken = 0;
    for (int i = 0; i < MC_SLOTS; i++) {
        struct mc_slot *t = &s->slots[i];
        if (atomic_load(&t->state) != SLOT_BLOCKED || !atomic_exchange(&t->signalled, 0)) continue;
        atomic_store(&t->eintr, 1);
        atomic_store(&t->state, SLOT_RUNNING);
        atomic_fetch_add(&t->wake, 1);
        futex(&t->wake, FUTEX_WAKE, 1, NULL);
        woken++;
    }
    return woken;
}

int64_t mc_host_now(void *p) { return atomic_load(&((struct mc_shared *)p)->now); }

/* Counters the host reads and writes: 0 fw_tx, 1 fw_rx, 2 bus_tx, 3 bus_rx, 4 udp_tx,
 * 5 udp_rx, 6 unblocked calls, 7 CPU ns charged, 8 threads registered, 9 the real
 * MONOTONIC ns where scaled clocks start, 10 signal handlers run. */
int64_t mc_host_counter(void *p, int which) {
    struct mc_shared *s = p;
    switch (which) {
    case 0: return (int64_t)atomic_load(&s->fw_tx);
    case 1: return (int64_t)atomic_load(&s->fw_rx);
    case 2: return (int64_t)atomic_load(&s->bus_tx);
    case 3: return (int64_t)atomic_load(&s->bus_rx);
    case 4: return (int64_t)atomic_load(&s->udp_tx);
    case 5: return (int64_t)atomic_load(&s->udp_rx);
    case 6: return atomic_load(&s->unblocked);
    case 7: return atomic_load(&s->charged_cpu);
    case 8: return (int64_t)atomic_load(&s->registered);
    case 9: return s->scaled_origin;
    case 10: return (int64_t)atomic_load(&s->signals);
    }
    return -1;
}

void mc_host_add(void *p, int which, int64_t n) {
    struct mc_shared *s = p;
    if (which == 2) atomic_fetch_add(&s->bus_tx, (uint64_t)n);
    else if (which == 3) atomic_fetch_add(&s->bus_rx, (uint64_t)n);
    else if (which == 4) atomic_fetch_add(&s->udp_tx, (uint64_t)n);
}

/* The bus's side of the rings: take up to `n` bytes the firmware wrote (how many), and
 * put `n` bytes the bus wrote to the port. */
size_t mc_host_take(void *p, uint8_t *buf, size_t n) {
    struct mc_shared *s = p;
    uint64_t at = atomic_load(&s->bus_rx), end = atomic_load(&s->fw_tx);
    size_t k = end - at < n ? (size_t)(end - at) : n;
    for (size_t i = 0; i < k; i++) buf[i] = s->fw_ring[(at + i) % MC_RING];
    atomic_fetch_add(&s->bus_rx, k);
    return k;
}

void mc_host_put(void *p, const uint8_t *buf, size_t n) {
    struct mc_shared *s = p;
    uint64_t at = atomic_load(&s->bus_tx);
    for (size_t i = 0; i < n; i++) s->bus_ring[(at + i) % MC_RING] = buf[i];
    atomic_fetch_add(&s->bus_tx, n);
}

/* Switch the firmware's clocks back to real time (the run is over, or given up). */
void mc_host_off(void *p) {
    struct mc_shared *s = p;
    atomic_store(&s->mode, MODE_OFF);
    mc_host_release(p);
}

/* Wake every blocked thread whatever its deadline (the run is ending). */
void mc_host_release(void *p) {
    struct mc_shared *s = p;
    for (int i = 0; i < MC_SLOTS; i++) {
        struct mc_slot *t = &s->slots[i];
        if (atomic_load(&t->state) == SLOT_BLOCKED) {
            atomic_store(&t->state, SLOT_RUNNING);
            atomic_fetch_add(&t->wake, 1);
            futex(&t->wake, FUTEX_WAKE, 1, NULL);
        }
    }
}
