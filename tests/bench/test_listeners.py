"""Every listener binds loopback unless the user names an address: the TCP bus, the
MAVLink mocap stream and the reference firmware's telemetry socket beside it, the NatNet
server's command and data sockets. Read from what the kernel says each socket is bound
to (``/proc/net``), not from the code."""

from __future__ import annotations

import ipaddress
import json
import os
import socket
import subprocess
import sys
import time

import pytest

from bench.mocap.mavlink_stream import MavlinkMocapStream
from firmware_bridge.commands import transport_url
from firmware_bridge.transports import open_transport

MERBENCH = [sys.executable, "-m", "bench.cli"]


def this_machines_address() -> str | None:
    """A non-loopback IPv4 address of this machine (the one its default route uses)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect(("192.0.2.1", 9))            # a UDP connect sends nothing
        except OSError:
            return None
        ip = s.getsockname()[0]
    return None if ipaddress.ip_address(ip).is_loopback else ip


def _hex_address(text: str) -> str:
    """/proc/net's ``0100007F:1F90`` (host byte order) -> '127.0.0.1'."""
    raw = bytes.fromhex(text.split(":")[0])
    if len(raw) == 4:
        return str(ipaddress.IPv4Address(raw[::-1]))
    words = b"".join(raw[i:i + 4][::-1] for i in range(0, 16, 4))
    return str(ipaddress.IPv6Address(words))


def bound_sockets(pids: list[int]) -> list[tuple[str, str]]:
    """(protocol, local address) of every listening TCP and bound UDP socket that
    ``pids`` hold."""
    inodes = set()
    for p in pids:
        try:
            for fd in os.listdir(f"/proc/{p}/fd"):
                try:
                    link = os.readlink(f"/proc/{p}/fd/{fd}")
                except OSError:
                    continue
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    out = []
    for proto in ("tcp", "tcp6", "udp", "udp6"):
        with open(f"/proc/net/{proto}") as f:
            next(f)
            for line in f:
                cols = line.split()
                local, state, inode = cols[1], cols[3], cols[9]
                if inode not in inodes:
                    continue
                if proto.startswith("tcp") and state != "0A":     # 0A: LISTEN
                    continue
                out.append((proto, _hex_address(local)))
    return out


def tree(root: int) -> list[int]:
    parents = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parents[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = [], [root]
    while todo:
        p = todo.pop()
        out.append(p)
        todo += [c for c, pp in parents.items() if pp == p]
    return out


def test_the_tcp_bus_listens_on_loopback_unless_told_otherwise():
    with open_transport(transport_url(None, ":0")) as t:            # --tcp :0
        host, port = t.address
        assert bound_sockets([os.getpid()]) == [("tcp", "127.0.0.1")]
        other = this_machines_address()
        if other is not None:                  # not reachable from the network
            with pytest.raises(ConnectionRefusedError):
                socket.create_connection((other, port), timeout=2).close()
        socket.create_connection(("127.0.0.1", port), timeout=2).close()
    with open_transport(transport_url(None, "0.0.0.0:0")) as t:     # the user's choice
        assert bound_sockets([os.getpid()]) == [("tcp", "0.0.0.0")]


def test_the_mavlink_stream_binds_loopback_or_the_interface_to_a_named_receiver():
    with MavlinkMocapStream("127.0.0.1:9") as s:
        assert bound_sockets([os.getpid()]) == [("udp", "127.0.0.1")]
    other = this_machines_address()
    if other is None:
        pytest.skip("no network interface but loopback")
    # a receiver elsewhere on the network: sent from that interface (a loopback-bound
    # socket cannot send off the machine), and never bound to every interface
    peer = str(ipaddress.IPv4Address(int(ipaddress.IPv4Address(other)) ^ 1))
    with MavlinkMocapStream(f"udpout:{peer}:14550") as s:
        s.update(0.0, (0.0, 0.0, 0.1), (0.0, 0.0, 0.0, 1.0))
        assert s.sent == 2 and s.unsent == 0                   # HEARTBEAT and the pose
        assert bound_sockets([os.getpid()]) == [("udp", other)]


@pytest.mark.slow  # a lockstep run of 3 s of sim time with MAVLink and NatNet on
def test_a_run_with_mavlink_and_natnet_listens_on_loopback_only(tmp_path):
    """The run's mocap stream, the reference firmware's telemetry socket (it hears its
    copy of the stream on a port of its own) and the NatNet server at its default
    address (``--natnet`` alone), seen while the run goes."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", 1510))    # NatNet's default command port
        except OSError:
            pytest.skip("NatNet's default port 1510 is taken on this machine")
    sink = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sink.bind(("127.0.0.1", 0))
    out = tmp_path / "run"
    proc = subprocess.Popen([*MERBENCH, "run", "--clock", "lockstep", "--terrain", "flat",
                             "--duration", "3", "--distance", "0", "--quiet", "--no-plots",
                             "--mavlink", f"udpout:127.0.0.1:{sink.getsockname()[1]}",
                             "--natnet", "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    seen: list[tuple[str, str]] = []
    try:
        end = time.monotonic() + 120
        while proc.poll() is None and time.monotonic() < end:
            seen = bound_sockets(tree(proc.pid))
            if len([s for s in seen if s[0].startswith("udp")]) >= 4:
                break
            time.sleep(0.2)
        assert proc.wait(timeout=180) == 0, proc.stdout.read()
    finally:
        if proc.poll() is None:
            proc.kill()
        sink.close()
    assert len([s for s in seen if s[0].startswith("udp")]) >= 4, seen
    assert all(ipaddress.ip_address(a).is_loopback for _, a in seen), seen
    assert json.loads((out / "summary.json").read_text())["mocap"]
