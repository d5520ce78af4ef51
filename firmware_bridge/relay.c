/* A byte relay between two descriptors, in a thread of its own that needs no GIL.
 *
 * The thread blocks in poll() on the host side (a pty master), the real side (a serial
 * port) and an inject pipe (the tap's own bytes, sent as host traffic), and forwards
 * each chunk with one read() and one write(). Each chunk is then copied, stamped on
 * CLOCK_MONOTONIC (Python's time.monotonic), into a single-producer single-consumer
 * ring that the caller drains when it likes: nothing the caller does (recording,
 * decoding, the garbage collector) stands between a byte and its forwarding.
 *
 * Before forwarding host bytes, the line settings the client has set on the pty's slave
 * (baud, character size, parity, stop bits) are applied to the real port when they
 * changed (TCGETS2 on the slave, TCSETS2 on the real port: any baud).
 *
 * Loaded with ctypes (firmware_bridge/relay.py); built on install (setup.py).
 */
#define _GNU_SOURCE
#include <asm/ioctls.h>
#include <asm/termbits.h>
#include <errno.h>
#include <poll.h>
#include <pthread.h>
#include <sched.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>
#include <unistd.h>

int ioctl(int fd, unsigned long request, ...);

#define CHUNK 65536
#define LINE_BITS (CSIZE | PARENB | PARODD | CSTOPB)

enum { DIR_HOST = 0, DIR_DEVICE = 1 };
enum { ERR_NONE = 0, ERR_READ = 1, ERR_WRITE = 2, ERR_HUNGUP = 3, ERR_LINE = 4 };

struct record {          /* one chunk in the ring, followed by its bytes */
    double t;
    uint32_t len;
    uint32_t dir;
};

struct relay {
    int host_fd, real_fd, slave_fd, inject_fd;
    int record;                      /* 0: forward only (a latency floor) */
    uint8_t *buf;                    /* the chunk being forwarded */
    uint8_t *ring;
    uint64_t cap;
    _Atomic uint64_t head, tail;     /* bytes written / taken, ever */
    _Atomic uint64_t dropped;        /* record bytes lost to a full ring */
    _Atomic uint64_t bytes[2];
    _Atomic int error, error_errno;
    _Atomic uint32_t baud;
    _Atomic int running;
    int follow;                      /* slave_fd given and real_fd a tty */
    speed_t line_speed;
    tcflag_t line_cflag;
    int have_line;
    pthread_t thread;
    int priority;
    _Atomic int got_fifo;
};

static double now(void) {
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void ring_put(struct relay *r, double t, int dir, const uint8_t *data, uint32_t len) {
    if (!r->record)
        return;
    uint64_t need = sizeof(struct record) + len;
    uint64_t head = atomic_load_explicit(&r->head, memory_order_relaxed);
    uint64_t tail = atomic_load_explicit(&r->tail, memory_order_acquire);
    if (need > r->cap - (head - tail)) {
        atomic_fetch_add(&r->dropped, len);
        return;
    }
    struct record rec = {t, len, (uint32_t)dir};
    const uint8_t *parts[2] = {(const uint8_t *)&rec, data};
    uint64_t sizes[2] = {sizeof rec, len};
    uint64_t pos = head;
    for (int k = 0; k < 2; k++) {
        uint64_t off = pos % r->cap, n = sizes[k];
        uint64_t first = n < r->cap - off ? n : r->cap - off;
        memcpy(r->ring + off, parts[k], first);
        memcpy(r->ring, parts[k] + first, n - first);
        pos += n;
    }
    atomic_store_explicit(&r->head, pos, memory_order_release);
}

static void fail(struct relay *r, int what, int err) {
    atomic_store(&r->error_errno, err);
    atomic_store(&r->error, what);
}

/* The B-constant of a standard rate (what tcgetattr users expect), else BOTHER. */
static tcflag_t speed_code(speed_t baud) {
    static const struct { speed_t baud; tcflag_t code; } table[] = {
        {50, B50}, {75, B75}, {110, B110}, {134, B134}, {150, B150}, {200, B200},
        {300, B300}, {600, B600}, {1200, B1200}, {1800, B1800}, {2400, B2400},
        {4800, B4800}, {9600, B9600}, {19200, B19200}, {38400, B38400}, {57600, B57600},
        {115200, B115200}, {230400, B230400}, {460800, B460800}, {500000, B500000},
        {576000, B576000}, {921600, B921600}, {1000000, B1000000}, {1152000, B1152000},
        {1500000, B1500000}, {2000000, B2000000}, {2500000, B2500000}, {3000000, B3000000},
        {3500000, B3500000}, {4000000, B4000000}};
    for (size_t k = 0; k < sizeof table / sizeof table[0]; k++)
        if (table[k].baud == baud)
            return table[k].code;
    return BOTHER;
}

/* Apply the slave's line settings to the real port if they changed; 0 or -1 (error). */
static int follow_line(struct relay *r) {
    struct termios2 s, real;
    if (ioctl(r->slave_fd, TCGETS2, &s) != 0)
        return 0;
    tcflag_t cflag = s.c_cflag & LINE_BITS;
    if (r->have_line && s.c_ispeed == r->line_speed && cflag == r->line_cflag)
        return 0;
    r->have_line = 1;
    r->line_speed = s.c_ispeed;
    r->line_cflag = cflag;
    if (ioctl(r->real_fd, TCGETS2, &real) != 0)
        return -1;
    real.c_cflag = (real.c_cflag & ~LINE_BITS) | cflag;
    if (s.c_ispeed) {
        tcflag_t code = speed_code(s.c_ispeed);
        real.c_cflag = (real.c_cflag & ~(CBAUD | (CBAUD << IBSHIFT))) | code | (code << IBSHIFT);
        real.c_ispeed = real.c_ospeed = s.c_ispeed;
    }
    if (ioctl(r->real_fd, TCSETS2, &real) != 0)
        return -1;
    if (ioctl(r->real_fd, TCGETS2, &real) == 0)
        atomic_store(&r->baud, real.c_ospeed);
    return 0;
}

static int write_all(int fd, const uint8_t *p, size_t n, int drop_when_full) {
    while (n) {
        ssize_t k = write(fd, p, n);
        if (k > 0) {
            p += k;
            n -= (size_t)k;
            continue;
        }
        if (k < 0 && errno == EINTR)
            continue;
        if (k < 0 && errno == EAGAIN) {
            if (drop_when_full)     /* nobody reads the pty: bytes on a dead wire */
                return 0;
            struct pollfd w = {fd, POLLOUT, 0};
            poll(&w, 1, 10);
            continue;
        }
        return -1;
    }
    return 0;
}

static void *run(void *arg) {
    struct relay *r = arg;
    uint8_t *buf = r->buf;
    if (r->priority > 0) {
        struct sched_param sp = {.sched_priority = r->priority};
        atomic_store(&r->got_fifo, pthread_setschedparam(pthread_self(), SCHED_FIFO, &sp) == 0);
    }
    struct pollfd fds[3] = {{r->host_fd, POLLIN, 0}, {r->real_fd, POLLIN, 0},
                            {r->inject_fd, POLLIN, 0}};
    atomic_store(&r->running, 2);
    while (buf && !atomic_load(&r->error)) {
        if (poll(fds, 3, -1) < 0) {
            if (errno == EINTR)
                continue;
            fail(r, ERR_READ, errno);
            break;
        }
        if (fds[0].revents & POLLIN) {          /* the firmware's bytes */
            ssize_t n = read(r->host_fd, buf, CHUNK);
            if (n > 0) {
                double t = now();
                if (r->follow && follow_line(r) != 0) {
                    fail(r, ERR_LINE, errno);
                    break;
                }
                if (write_all(r->real_fd, buf, (size_t)n, 0) != 0) {
                    fail(r, ERR_WRITE, errno);
                    break;
                }
                atomic_fetch_add(&r->bytes[DIR_HOST], (uint64_t)n);
                ring_put(r, t, DIR_HOST, buf, (uint32_t)n);
            }
        }
        if (fds[1].revents & (POLLIN | POLLHUP | POLLERR)) {   /* the servos' bytes */
            ssize_t n = read(r->real_fd, buf, CHUNK);
            if (n > 0) {
                double t = now();
                write_all(r->host_fd, buf, (size_t)n, 1);
                atomic_fetch_add(&r->bytes[DIR_DEVICE], (uint64_t)n);
                ring_put(r, t, DIR_DEVICE, buf, (uint32_t)n);
            } else if (n == 0) {                /* readable with nothing: hung up */
                fail(r, ERR_HUNGUP, 0);
                break;
            } else if (errno != EAGAIN && errno != EINTR) {
                fail(r, ERR_READ, errno);
                break;
            }
        }
        if (fds[2].revents & (POLLIN | POLLHUP)) {   /* the caller's own bytes, or stop */
            ssize_t n = read(r->inject_fd, buf, CHUNK);
            if (n <= 0 && !(n < 0 && (errno == EAGAIN || errno == EINTR)))
                break;                          /* write end closed: stop */
            if (n > 0) {
                double t = now();
                if (write_all(r->real_fd, buf, (size_t)n, 0) != 0) {
                    fail(r, ERR_WRITE, errno);
                    break;
                }
                atomic_fetch_add(&r->bytes[DIR_HOST], (uint64_t)n);
                ring_put(r, t, DIR_HOST, buf, (uint32_t)n);
            }
        }
    }
    atomic_store(&r->running, 0);
    return NULL;
}

/* Memory the thread writes, in RAM before it starts: a chunk that lands on a page never
 * touched (the ring's first pass) or reclaimed since would wait for a page fault, and
 * with it the bytes, milliseconds on a loaded machine. Locked where permitted, else at
 * least touched once. */
static void *resident(size_t n) {
    void *p = malloc(n);
    if (p) {
        memset(p, 0, n);
        mlock(p, n);
    }
    return p;
}

/* A relay (not started); NULL when out of memory. slave_fd < 0: no line following. */
struct relay *relay_new(int host_fd, int real_fd, int slave_fd, int inject_fd,
                        uint64_t ring_bytes, int record) {
    struct relay *r = calloc(1, sizeof *r);
    if (!r)
        return NULL;
    r->host_fd = host_fd;
    r->real_fd = real_fd;
    r->slave_fd = slave_fd;
    r->inject_fd = inject_fd;
    r->record = record;
    r->cap = ring_bytes;
    r->buf = resident(CHUNK);
    r->ring = record ? resident(ring_bytes) : NULL;
    if (!r->buf || (record && !r->ring)) {
        free(r->buf);
        free(r->ring);
        free(r);
        return NULL;
    }
    struct termios2 t;
    r->follow = slave_fd >= 0 && ioctl(real_fd, TCGETS2, &t) == 0;
    if (r->follow)
        atomic_store(&r->baud, t.c_ospeed);
    return r;
}

/* Start the thread, at SCHED_FIFO priority when > 0 and permitted; 0 or an errno. */
int relay_start(struct relay *r, int priority) {
    r->priority = priority;
    atomic_store(&r->running, 1);
    int e = pthread_create(&r->thread, NULL, run, r);
    if (e)
        atomic_store(&r->running, 0);
    return e;
}

/* Wait for the thread to end (the caller closed the inject pipe's write end first). */
void relay_join(struct relay *r) {
    pthread_join(r->thread, NULL);
}

/* Copy out whole records (header then bytes) into buf, up to cap bytes; the count. */
uint64_t relay_take(struct relay *r, uint8_t *buf, uint64_t cap) {
    if (!r->record)
        return 0;
    uint64_t tail = atomic_load_explicit(&r->tail, memory_order_relaxed);
    uint64_t head = atomic_load_explicit(&r->head, memory_order_acquire);
    uint64_t pos = tail, out = 0;
    while (pos < head) {
        struct record rec;
        for (uint64_t k = 0; k < sizeof rec; k++)
            ((uint8_t *)&rec)[k] = r->ring[(pos + k) % r->cap];
        uint64_t n = sizeof rec + rec.len;
        if (out + n > cap)
            break;
        uint64_t off = pos % r->cap, first = n < r->cap - off ? n : r->cap - off;
        memcpy(buf + out, r->ring + off, first);
        memcpy(buf + out + first, r->ring, n - first);
        out += n;
        pos += n;
    }
    atomic_store_explicit(&r->tail, pos, memory_order_release);
    return out;
}

/* state[0..7]: running (0 ended, 1 starting, 2 forwarding), error kind, its errno,
 * host bytes, device bytes, record bytes dropped, real port baud, got SCHED_FIFO. */
void relay_state(struct relay *r, int64_t *state) {
    state[0] = atomic_load(&r->running);
    state[1] = atomic_load(&r->error);
    state[2] = atomic_load(&r->error_errno);
    state[3] = (int64_t)atomic_load(&r->bytes[DIR_HOST]);
    state[4] = (int64_t)atomic_load(&r->bytes[DIR_DEVICE]);
    state[5] = (int64_t)atomic_load(&r->dropped);
    state[6] = atomic_load(&r->baud);
    state[7] = atomic_load(&r->got_fifo);
}

void relay_free(struct relay *r) {
    if (r) {
        if (r->ring)
            munlock(r->ring, r->cap);
        munlock(r->buf, CHUNK);
        free(r->buf);
        free(r->ring);
        free(r);
    }
}
