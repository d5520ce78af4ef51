"""The tap's native relay between two ptys: every byte both ways, in order, stamped;
the client's line settings carried to the far port; the caller's own bytes; a far end
that goes away."""

from __future__ import annotations

import os
import select
import termios
import time
import tty

import pytest

from firmware_bridge.relay import Relay


def raw_pty() -> tuple[int, int]:
    master, slave = os.openpty()
    tty.setraw(slave)
    tty.setraw(master)
    os.set_blocking(master, False)
    return master, slave


def read_n(fd: int, n: int, timeout: float = 5.0) -> bytes:
    got = b""
    end = time.monotonic() + timeout
    while len(got) < n and time.monotonic() < end:
        if select.select([fd], [], [], 0.05)[0]:
            try:
                got += os.read(fd, 4096)
            except BlockingIOError:
                pass
    return got


def take_all(relay: Relay, host: int, device: int, timeout: float = 5.0) -> list:
    out, end = [], time.monotonic() + timeout
    while time.monotonic() < end:
        out += relay.take()
        if sum(len(d) for _, k, d in out if k == 0) >= host and \
                sum(len(d) for _, k, d in out if k == 1) >= device:
            break
        time.sleep(0.005)
    return out


@pytest.fixture
def two_ptys():
    """(host master, host slave: the firmware's end), (far master: the servos, far slave:
    what the relay opens as the real port)."""
    fds = [*raw_pty(), *raw_pty()]
    os.set_blocking(fds[3], False)
    yield fds
    for fd in fds:
        os.close(fd)


def test_forwards_both_ways_in_order_and_records_each_chunk(two_ptys):
    hm, hs, fm, fs = two_ptys
    relay = Relay(hm, fs, hs)
    try:
        t0 = time.monotonic()
        os.write(hs, b"request-1")               # the firmware writes
        assert read_n(fm, 9) == b"request-1"     # the servos receive it
        os.write(fm, b"reply-1")
        assert read_n(hs, 7) == b"reply-1"
        relay.send(b"\xff\xff\xfd")              # the tap's own bytes, as host traffic
        assert read_n(fm, 3) == b"\xff\xff\xfd"
        chunks = take_all(relay, 12, 7)
        t1 = time.monotonic()
        host = b"".join(d for _, k, d in chunks if k == 0)
        device = b"".join(d for _, k, d in chunks if k == 1)
        assert (host, device) == (b"request-1\xff\xff\xfd", b"reply-1")
        times = [t for t, _, _ in chunks]
        assert times == sorted(times) and t0 <= times[0] and times[-1] <= t1
        s = relay.state()
        assert (s.host_bytes, s.device_bytes, s.dropped_bytes, s.error) == (12, 7, 0, None)
    finally:
        relay.close()


def test_the_client_line_settings_reach_the_far_port(two_ptys):
    hm, hs, fm, fs = two_ptys
    relay = Relay(hm, fs, hs)
    try:
        # a pty keeps baud and stop bits but forces CS8 without parity (Linux pty.c), so
        # those two are what a pty can show carried over
        attrs = termios.tcgetattr(hs)
        assert termios.tcgetattr(fs)[2] & termios.CSTOPB == 0
        attrs[4] = attrs[5] = termios.B57600
        attrs[2] |= termios.CSTOPB
        termios.tcsetattr(hs, termios.TCSANOW, attrs)
        os.write(hs, b"x")                       # applied before this byte goes out
        assert read_n(fm, 1) == b"x"
        far = termios.tcgetattr(fs)
        assert far[4] == far[5] == termios.B57600
        assert far[2] & termios.CSTOPB
        assert relay.state().baud == 57600
    finally:
        relay.close()


def test_a_far_end_that_goes_away_ends_the_relay_with_its_cause():
    hm, hs = raw_pty()
    fm, fs = raw_pty()
    os.set_blocking(fs, False)
    relay = Relay(hm, fs, hs)
    try:
        os.close(fm)                             # the adapter pulled out
        end = time.monotonic() + 5
        while relay.state().running and time.monotonic() < end:
            time.sleep(0.01)
        s = relay.state()
        assert not s.running and s.error in ("read", "hungup")
    finally:
        relay.close()
        for fd in (hm, hs, fs):
            os.close(fd)
