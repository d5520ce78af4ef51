"""UDP helpers the mocap streams share: ``host:port`` parsing, a bound non-blocking
socket with a one-line error, and draining what arrived without blocking."""

from __future__ import annotations

import socket

from firmware_bridge.errors import MerbenchError


def parse_host_port(address: str, what: str, default_port: int | None = None,
                    allow_any_port: bool = False) -> tuple[str, int]:
    """``host:port`` (or ``host`` alone when ``default_port`` is given) -> (host, port).

    Args:
        address: the text to parse.
        what: names the address in the error ("MAVLink UDP", "NatNet").
        default_port: the port of a bare ``host``; None makes the port required.
        allow_any_port: accept port 0 (bind to an ephemeral port).

    Raises MerbenchError on a malformed address.
    """
    host, sep, port = address.rpartition(":")
    if not sep and default_port is not None and address and ":" not in address:
        host, port = address, str(default_port)
    lo = 0 if allow_any_port else 1
    if not host or not port.isdigit() or not lo <= int(port) < 65536:
        form = "HOST[:PORT]" if default_port is not None else "HOST:PORT"
        raise MerbenchError(f"bad {what} address {address!r}, expected {form}")
    return host, int(port)


def bound_udp_socket(host: str, port: int, what: str) -> socket.socket:
    """A non-blocking UDP socket bound to (host, port); a clear MerbenchError if not."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        sock.bind((host, port))
    except OSError as e:
        sock.close()
        raise MerbenchError(f"cannot bind {what} socket {host}:{port}: {e.strerror}") from None
    sock.setblocking(False)
    return sock


def drain(sock: socket.socket, size: int = 65535) -> list[tuple[bytes, tuple[str, int]]]:
    """Every datagram waiting on a non-blocking socket, with its sender, without blocking."""
    got = []
    while True:
        try:
            got.append(sock.recvfrom(size))
        except (BlockingIOError, InterruptedError):
            return got
        except OSError:     # an ICMP error reported on the socket: nothing more to read
            return got
