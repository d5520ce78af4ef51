"""The virtual-time shim against the bus, with small clients in C and Python.

Each test starts a client under the preloaded shim, on a pty served by a wire-timed bus
in this process, and drives virtual time with ``Lockstep`` (no physics). Expected
figures come from the wire: Protocol 2.0 at 1 Mbit/s is 10 us a byte (8N1), a PING
request is 10 bytes and an XL430's status packet 14 (e-manual), and the robot's servos
answer with a Return Delay Time of 0.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from firmware_bridge.bus import Bus
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.devices import build_devices
from firmware_bridge.engine import BusEngine
from firmware_bridge.transports import open_transport
from firmware_bridge.vtime.channel import (DEFAULT_POLL_COST_NS, LOCKSTEP, MONO_BASE_NS, SCALED,
                                            Channel, shim_path)
from firmware_bridge.vtime.elf import NotInterposable, check_interposable
from firmware_bridge.vtime.lockstep import FirmwareHung, Lockstep

PING_1 = bytes.fromhex("FFFFFD0001030001194E")           # e-manual: PING to ID 1
RTT_NS = (len(PING_1) + 14) * 10 * 1000                  # 240 us of wire at 1 Mbit/s
STEP_NS = 2_000_000


class Bench:
    """A wire-timed bus of mer_n6_point's devices on a pty, in lockstep with a client."""

    def __init__(self, tmp_path, **channel_args):
        spec = robot_bus_spec("mer_n6_point")
        self.ls = None
        clock = lambda: self.ls.time() if self.ls else 0.0  # noqa: E731
        devices = build_devices(spec, clock=clock)
        self.transport = open_transport("pty://")
        self.bus = Bus(self.transport, BusEngine(devices, clock), timing="wire",
                       baud=spec.baud, clock=clock)
        self.ch = Channel(LOCKSTEP, port=self.transport.slave_path, **channel_args)
        self.tmp = tmp_path

    def start(self, argv, watchdog_s=10.0):
        self.ls = Lockstep(self.ch, self.bus, watchdog_s=watchdog_s)
        self.out = open(self.tmp / "client.log", "w+")
        argv = [a.replace("{port}", self.transport.slave_path) for a in argv]
        self.proc = subprocess.Popen(argv, env={**os.environ, **self.ch.env()},
                                     stdout=self.out, stderr=subprocess.STDOUT)
        return self

    def run(self, until_s: float) -> str:
        t = self.ls.now
        while self.ls.now < until_s * 1e9 and self.proc.poll() is None:
            t += STEP_NS
            self.ls.run_until(t)
        return self.finish()

    def finish(self) -> str:
        try:
            self.proc.wait(timeout=10)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
            self.ch.close()
            self.bus.close()
        self.out.seek(0)
        return self.out.read()


C_CLIENT = r"""
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/select.h>
#include <termios.h>
#include <time.h>
#include <unistd.h>

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(int argc, char **argv) {
    int fd = open(argv[1], O_RDWR | O_NOCTTY);
    struct termios tio;
    tcgetattr(fd, &tio);
    cfmakeraw(&tio);
    cfsetispeed(&tio, B1000000);
    cfsetospeed(&tio, B1000000);
    tcsetattr(fd, TCSANOW, &tio);
    const unsigned char ping[] = {0xFF, 0xFF, 0xFD, 0x00, 0x01, 0x03, 0x00, 0x01, 0x19, 0x4E};
    long long t0 = now_ns();
    for (int i = 0; i < 20; i++) {
        long long sent = now_ns();
        write(fd, ping, sizeof ping);
        unsigned char buf[64];
        int got = 0;
        while (got < 14) {
            fd_set r;
            FD_ZERO(&r);
            FD_SET(fd, &r);
            struct timeval tv = {0, 50000};
            if (select(fd + 1, &r, NULL, NULL, &tv) <= 0) break;
            int n = read(fd, buf + got, sizeof buf - got);
            if (n <= 0) break;
            got += n;
        }
        long long done = now_ns();
        printf("%d %d %02x %lld %lld\n", i, got, got > 8 ? buf[8] : 0, done - sent, sent - t0);
        struct timespec ten_ms = {0, 10000000};
        nanosleep(&ten_ms, NULL);
    }
    return 0;
}
"""

PY_POLLER = textwrap.dedent(r"""
    import os, sys, time, termios, tty
    fd = os.open(sys.argv[1], os.O_RDWR | os.O_NOCTTY | os.O_NONBLOCK)
    tty.setraw(fd)
    attrs = termios.tcgetattr(fd)
    attrs[4] = attrs[5] = termios.B1000000
    termios.tcsetattr(fd, termios.TCSANOW, attrs)
    ping = bytes.fromhex("FFFFFD0001030001194E")
    for i in range(20):
        sent = time.monotonic_ns()
        os.write(fd, ping)
        buf = b""
        while len(buf) < 14 and time.monotonic_ns() - sent < 50_000_000:
            try:
                buf += os.read(fd, 64)          # never blocks: a busy poll
            except BlockingIOError:
                pass
        print(i, len(buf), time.monotonic_ns() - sent, flush=True)
        end = time.monotonic() + 0.005
        while time.monotonic() < end:           # a busy wait on the clock alone
            pass
""")


@pytest.fixture(scope="module")
def c_client(tmp_path_factory):
    d = tmp_path_factory.mktemp("cclient")
    (d / "client.c").write_text(C_CLIENT)
    subprocess.run(["cc", "-O1", "-o", str(d / "client"), str(d / "client.c")], check=True)
    return d / "client"


def test_the_shim_is_built_on_install():
    assert shim_path().is_file()


def test_a_stale_shim_is_refused_in_one_line(tmp_path):
    """An editable install whose shim.c moved on (a git pull) since its build is told to
    rebuild, in one line, instead of failing later on an undefined symbol; a build
    older than the source stamp (no stamp at all) likewise."""
    import ctypes

    from firmware_bridge.errors import MerbenchError
    from firmware_bridge.vtime import channel

    lib = ctypes.CDLL(str(shim_path()))
    channel.check_fresh(lib)                       # this install's: fresh
    moved = tmp_path / "shim.c"
    moved.write_bytes(Path(channel.__file__).with_name("shim.c").read_bytes() + b"/* new */\n")
    with pytest.raises(MerbenchError, match=r"pip install -e \.$") as e:
        channel.check_fresh(lib, moved)
    assert "\n" not in str(e.value)
    (tmp_path / "old.c").write_text("int mc_size(void) { return 0; }\n")
    subprocess.run(["cc", "-shared", "-fPIC", "-o", str(tmp_path / "old.so"),
                    str(tmp_path / "old.c")], check=True)
    with pytest.raises(MerbenchError, match="pip install -e"):
        channel.check_fresh(ctypes.CDLL(str(tmp_path / "old.so")))


UDP_CLIENT = """
import select, socket, sys, time
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", int(sys.argv[1])))
s.setblocking(False)
for _ in range(2):
    time.sleep(0.05)
    got = 0
    while True:
        try:
            s.recv(100)
            got += 1
        except BlockingIOError:
            break
    print(got, bool(select.select([s], [], [], 0)[0]), flush=True)
"""


def test_a_datagram_beyond_the_count_is_not_readable_yet(tmp_path):
    """The world of a pipelined run sends a step's MAVLink datagrams while the firmware
    still runs the interval before: a datagram the bench has not counted yet must be
    neither read nor seen ready, however early the kernel delivered it."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    b = Bench(tmp_path).start([sys.executable, "-c", UDP_CLIENT, str(port)])
    # its start-up (clock reads at 5 us) takes a few ms; then it sleeps until about 50 ms
    b.ls.run_until(40_000_000)
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as tx:
        for _ in range(2):
            tx.sendto(b"x", ("127.0.0.1", port))
    time.sleep(0.05)                               # both in the client's socket by now
    b.ch.add_datagrams(1)
    b.ls.run_until(80_000_000)                     # it reads at about 50 ms
    b.ch.add_datagrams(1)
    out = b.run(0.2)                               # and at about 100 ms
    assert out.split() == ["1", "False", "1", "False"], out


def test_c_termios_client_sees_wire_time_and_its_sleeps_in_virtual_time(tmp_path, c_client):
    out = Bench(tmp_path).start([str(c_client), "{port}"]).run(2.0)
    rows = [list(map(int, line.split()[:2])) + [line.split()[2]] + list(map(int, line.split()[3:]))
            for line in out.splitlines()]
    assert len(rows) == 20
    for i, got, err, rtt, at in rows:
        assert got == 14 and err == "00"                 # a whole, error-free status packet
        # the wire time, plus the client's own few unblocked calls at 1 us each
        assert RTT_NS <= rtt <= RTT_NS + 20_000
    # each pass: the reply, then exactly 10 ms of sleep
    gaps = [b[4] - a[4] for a, b in zip(rows, rows[1:])]
    assert all(10_000_000 + RTT_NS <= g <= 10_000_000 + RTT_NS + 20_000 for g in gaps)


def test_c_client_runs_are_identical(tmp_path, c_client):
    a = Bench(tmp_path).start([str(c_client), "{port}"]).run(1.0)
    b = Bench(tmp_path).start([str(c_client), "{port}"]).run(1.0)
    assert a == b and len(a.splitlines()) == 20


def test_busy_polling_python_client_moves_virtual_time(tmp_path):
    script = tmp_path / "poller.py"
    script.write_text(PY_POLLER)
    bench = Bench(tmp_path).start([sys.executable, str(script), "{port}"])
    out = bench.run(2.0)
    rows = [list(map(int, line.split())) for line in out.splitlines()]
    assert len(rows) == 20
    for i, got, rtt in rows:
        assert got == 14
        # never blocks, yet sees the reply once its wire time has passed (1 us a call)
        assert RTT_NS <= rtt <= RTT_NS + 50_000
    again = Bench(tmp_path).start([sys.executable, str(script), "{port}"]).run(2.0)
    assert again == out


def test_sdk_packet_timeout_is_kept_in_virtual_time(tmp_path):
    # ID 77 is not on the bus: the SDK waits its packet timeout, busy-polling.
    script = tmp_path / "sdk_ping.py"
    script.write_text(textwrap.dedent("""
        import sys, time
        import dynamixel_sdk as sdk
        port = sdk.PortHandler(sys.argv[1]); port.openPort(); port.setBaudRate(1000000)
        packet = sdk.PacketHandler(2.0)
        for dxl_id in (1, 77, 1):
            t0 = time.monotonic_ns()
            model, result, err = packet.ping(port, dxl_id)
            print(dxl_id, result, time.monotonic_ns() - t0, flush=True)
    """))
    out = Bench(tmp_path).start([sys.executable, str(script), "{port}"]).run(1.0)
    rows = [list(map(int, line.split())) for line in out.splitlines()]
    assert [r[:2] for r in rows] == [[1, 0], [77, -3001], [1, 0]]   # COMM_SUCCESS, COMM_RX_TIMEOUT
    # the SDK's own timeout (port_handler.setPacketTimeout(11), 11 bytes being the
    # shortest status): 10 bits x 11 / 1 Mbit/s + 2 x LATENCY_TIMER (16 ms) + 2 ms
    expected = (11 * 10 / 1e6 * 1000 + 2 * 16 + 2.0) * 1e6
    assert expected <= rows[1][2] <= expected + 200_000
    assert RTT_NS <= rows[0][2] <= RTT_NS + 100_000


def test_a_firmware_that_spins_without_blocking_is_stopped_by_the_watchdog(tmp_path):
    script = tmp_path / "spin.py"
    script.write_text("import time\ntime.sleep(0.01)\nwhile True:\n    pass\n")
    bench = Bench(tmp_path).start([sys.executable, str(script)], watchdog_s=1.0)
    t0 = time.monotonic()
    with pytest.raises(FirmwareHung, match="without blocking"):
        bench.run(1.0)
    assert time.monotonic() - t0 < 10
    bench.proc.kill()
    bench.finish()


C_SIGNALLED = r"""
#include <errno.h>
#include <signal.h>
#include <stdio.h>
#include <time.h>

static volatile sig_atomic_t got;
static void on_term(int sig) { got = sig; }

static long long now_ns(void) {
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec * 1000000000LL + t.tv_nsec;
}

int main(void) {
    struct sigaction a = {0};
    a.sa_handler = on_term;                  /* no SA_RESTART: a sleep fails EINTR */
    sigemptyset(&a.sa_mask);
    sigaction(SIGTERM, &a, NULL);
    int kept = 1;
    for (int i = 0; i < 50; i++) {           /* a wait that succeeds leaves errno alone */
        struct timespec ms = {0, 1000000};
        errno = 0;
        if (nanosleep(&ms, NULL) != 0 || errno != 0) kept = 0;
    }
    struct timespec one = {1, 0}, rem = {0, 0};
    long long start = now_ns();
    int r = nanosleep(&one, &rem);
    int eintr = r == -1 && errno == EINTR;
    long long woke = now_ns();
    printf("%d %d %d %lld %lld %lld\n", kept, eintr, (int)got, start, woke,
           rem.tv_sec * 1000000000LL + rem.tv_nsec);
    return 0;
}
"""


def _signal_at(bench, at_ns, until_s):
    """Run ``bench`` to virtual ``at_ns``, SIGTERM its client there, run on to ``until_s``."""
    import signal as sig

    t = bench.ls.now
    while t < at_ns:
        t = min(at_ns, t + STEP_NS)
        bench.ls.run_until(t)
    bench.ls.signal(bench.proc.pid, lambda: bench.proc.send_signal(sig.SIGTERM))
    return bench.run(until_s)


def test_the_benchs_signal_interrupts_a_wait_at_its_virtual_instant(tmp_path):
    src = tmp_path / "signalled.c"
    src.write_text(C_SIGNALLED)
    exe = tmp_path / "signalled"
    subprocess.run(["cc", "-O1", "-o", str(exe), str(src)], check=True)
    at = 200_000_000
    outs = [_signal_at(Bench(tmp_path).start([str(exe)]), at, 2.0) for _ in range(2)]
    assert outs[0] == outs[1]                           # the same instant, every run
    kept, eintr, got, start, woke, rem = map(int, outs[0].split())
    assert kept == 1 and eintr == 1 and got == 15       # the handler ran; EINTR, as the kernel's
    base = MONO_BASE_NS
    # woken at the signal's instant (its clock read charged one poll cost), with the
    # rest of the second left in rem
    assert woke == base + at + DEFAULT_POLL_COST_NS
    assert rem == start + 1_000_000_000 - (base + at)


def test_a_python_handler_runs_at_the_signals_instant_and_the_sleep_goes_on(tmp_path):
    # PEP 475: time.sleep, interrupted, runs the handler and sleeps on to its deadline
    script = tmp_path / "handler.py"
    script.write_text(textwrap.dedent("""
        import signal, time
        at = []
        signal.signal(signal.SIGTERM, lambda *_: at.append(time.monotonic_ns()))
        t0 = time.monotonic_ns()
        time.sleep(1.0)
        print(t0, at[0], time.monotonic_ns(), flush=True)
    """))
    at = 300_000_000
    out = _signal_at(Bench(tmp_path).start([sys.executable, str(script)]), at, 2.0)
    t0, handled, end = map(int, out.split())
    assert handled == MONO_BASE_NS + at + DEFAULT_POLL_COST_NS
    assert t0 + 1_000_000_000 <= end <= t0 + 1_000_000_000 + 50_000


def test_scaled_clock_runs_the_client_k_times_as_fast(tmp_path):
    ch = Channel(SCALED, scale=4.0)
    code = ("import time; a = time.monotonic(); w = time.time(); time.sleep(0.4); "
            "print(time.monotonic() - a, time.time() - w)")
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-c", code], env={**os.environ, **ch.env()},
                         capture_output=True, text=True, check=True).stdout
    wall = time.monotonic() - t0
    ch.close()
    mono, real = map(float, out.split())
    assert 0.4 <= mono < 0.5 and 0.4 <= real < 0.5      # the client's clocks: 0.4 s slept
    assert wall < 0.4                                    # the world's: a quarter of it, plus start-up


def test_static_binaries_are_refused_before_the_run(tmp_path):
    src = tmp_path / "hello.c"
    src.write_text('#include <stdio.h>\nint main(void) { puts("hi"); return 0; }\n')
    static = tmp_path / "hello_static"
    subprocess.run(["cc", "-static", "-o", str(static), str(src)], check=True)
    with pytest.raises(NotInterposable, match="statically linked.*--clock wall"):
        check_interposable([str(static)])
    dynamic = tmp_path / "hello"
    subprocess.run(["cc", "-o", str(dynamic), str(src)], check=True)
    check_interposable([str(dynamic)])
    check_interposable([sys.executable, "-c", "pass"])
    script = tmp_path / "fw.sh"
    script.write_text(f"#!{static}\n")
    script.chmod(0o755)
    with pytest.raises(NotInterposable):                 # a #! script's interpreter counts
        check_interposable([str(script)])


def test_cpu_scale_charges_the_threads_cpu_time(tmp_path):
    # The client burns CPU between two clock reads and measures both with clocks the shim
    # leaves alone (its thread's CPU time) and one it does not (MONOTONIC).
    script = tmp_path / "burn.py"
    script.write_text(textwrap.dedent("""
        import time
        time.sleep(0.001)
        for burn in (0.02, 0.05):
            c0, m0 = time.thread_time(), time.monotonic()
            while time.thread_time() - c0 < burn:
                pass
            print(time.thread_time() - c0, time.monotonic() - m0, flush=True)
    """))
    rows = []
    for scale in (0.0, 3.0):
        out = Bench(tmp_path, cpu_scale=scale).start([sys.executable, str(script)]).run(5.0)
        rows.append([tuple(map(float, line.split())) for line in out.splitlines()])
    free, charged = rows
    for cpu, virt in free:
        assert virt < 0.001               # compute is free: only the clock reads' 5 us
    for cpu, virt in charged:
        assert virt == pytest.approx(3.0 * cpu, rel=0.1)
