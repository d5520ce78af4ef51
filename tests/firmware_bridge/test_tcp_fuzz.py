"""The TCP bus (``merbench bus serve --tcp``, a process of its own) against hostile and
clumsy clients: malformed streams (hypothesis), abrupt disconnects (reset and half a
packet), a client that connects and never reads, and several clients at once. After
each, a fresh client's PING is answered: the bus neither died nor hung.

What a second client gets (docs/bus.md, "Clients over TCP"): the newest connection is
served and the previous one is closed (it reads end of file).
"""

from __future__ import annotations

import os
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from firmware_bridge.protocol import Instruction, PacketParser, encode_instruction

EXAMPLES = int(os.environ.get("MERBENCH_FUZZ_EXAMPLES", "150"))
PING_1 = bytes.fromhex("FFFFFD0001030001194E")          # e-manual: PING to ID 1
TRIED = {"streams": 0, "bytes": 0}


@pytest.fixture(scope="module")
def bus():
    """A ``bus serve --tcp`` process; yields its (host, port)."""
    proc = subprocess.Popen([sys.executable, "-m", "bench.cli", "bus", "serve", "--robot",
                             "mer_n3_point", "--tcp", "127.0.0.1:0", "--timing", "fast"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        proc.stdout.readline()
        url = proc.stdout.readline().strip()            # socket://127.0.0.1:PORT
        host, port = url.removeprefix("socket://").rsplit(":", 1)
        yield proc, (host, int(port))
    finally:
        proc.terminate()
        proc.wait(timeout=30)
    print(f"TCP fuzz: {TRIED['streams']} malformed streams, {TRIED['bytes']} bytes")


def connect(address) -> socket.socket:
    s = socket.create_connection(address, timeout=10)
    s.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
    return s


def answered(s: socket.socket, timeout: float = 10.0) -> bool:
    """Send PING to ID 1 on ``s``; True once its status packet arrives."""
    s.sendall(PING_1)
    parser = PacketParser(accept_status=True)
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        s.settimeout(max(0.01, end - time.monotonic()))
        try:
            chunk = s.recv(4096)
        except socket.timeout:
            return False
        if not chunk:
            return False
        for p in parser.feed(chunk):
            if p.is_status and p.id == 1 and len(p.params) == 3:
                return True
    return False


def alive(proc, address) -> None:
    assert proc.poll() is None, "the bus process died"
    with connect(address) as s:
        assert answered(s), "a fresh client got no reply"


def reset(s: socket.socket) -> None:
    """Close with a TCP reset (no FIN): a client killed, a cable pulled."""
    s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    s.close()


# a malformed stream: random bytes, headers with nonsense after them, corrupted pings
# (a single-bit error is always caught by the CRC), long runs of 0xFF
garbage = st.one_of(
    st.binary(min_size=1, max_size=300),
    st.binary(max_size=40).map(lambda b: b"\xff\xff\xfd\x00" + b),
    st.tuples(st.integers(0, len(PING_1) - 1), st.integers(0, 7)).map(
        lambda t: PING_1[:t[0]] + bytes([PING_1[t[0]] ^ (1 << t[1])]) + PING_1[t[0] + 1:]),
    st.integers(1, 5000).map(lambda n: b"\xff" * n),
    st.binary(max_size=8).map(lambda b: b"\xff\xff\xfd\x00\x01\xff\xff" + b),  # LEN 65535
)


@settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(chunks=st.lists(garbage, min_size=1, max_size=4))
def test_malformed_streams_are_survived(bus, chunks):
    proc, address = bus
    with connect(address) as s:
        for c in chunks:
            s.sendall(c)
            TRIED["bytes"] += len(c)
        TRIED["streams"] += 1
        # a PING right after the garbage on the same connection: a half packet in the
        # garbage may swallow it (as a real servo's parser would), so a fresh client's
        # PING is what must be answered
        answered(s, timeout=0.5)
    alive(proc, address)


def test_abrupt_disconnects(bus):
    proc, address = bus
    for i in range(20):
        s = connect(address)
        s.sendall(PING_1[: 1 + i % (len(PING_1) - 1)])   # half a packet, then gone
        if i % 2:
            reset(s)
        else:
            s.close()
    alive(proc, address)
    # a client gone while its reply is on the way
    for i in range(10):
        s = connect(address)
        s.sendall(PING_1 * 50)
        reset(s)
    alive(proc, address)


def test_a_client_that_never_reads_does_not_stop_the_bus(bus):
    proc, address = bus
    sync = encode_instruction(0xFE, Instruction.PING)            # every device answers
    hog = connect(address)
    hog.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    hog.setblocking(False)
    sent, end = 0, time.monotonic() + 3.0
    while time.monotonic() < end:              # ask for replies, read none of them
        try:
            sent += hog.send(sync * 64)
        except BlockingIOError:
            time.sleep(0.01)
    assert sent > 100_000, "the bus stopped reading early"
    # the bus still serves: a new client (which replaces the hog) is answered
    alive(proc, address)
    hog.close()


def test_a_second_client_replaces_the_first(bus):
    proc, address = bus
    first = connect(address)
    assert answered(first)
    second = connect(address)
    assert answered(second)                    # the newest is served ...
    first.settimeout(10)
    try:
        assert first.recv(4096) == b""         # ... and the first was closed
    except ConnectionResetError:
        pass
    first.close()
    second.close()


def test_several_clients_at_once(bus):
    proc, address = bus
    stop = time.monotonic() + 3.0
    errors: list[BaseException] = []
    served = [0]

    def client():
        try:
            while time.monotonic() < stop:
                with connect(address) as s:
                    served[0] += answered(s, timeout=0.5)
        except OSError:
            pass                              # a refused or reset connection is fine
        except BaseException as e:            # anything else is the test's own fault
            errors.append(e)

    threads = [threading.Thread(target=client) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=30)
    assert not errors
    assert served[0] > 0
    alive(proc, address)
