"""A transparent tap: a firmware's pty on one side, a real serial port on the other.

The firmware opens the tap's pty (``PtyTransport``, with a ``link`` if asked) as it
would the real port; every byte it writes is forwarded to the real port at once, and
every byte the real port returns goes straight back. What the firmware sets on the pty
(baud, character size, parity, stop bits) is applied to the real port before the next
bytes are forwarded, so a firmware that changes baud reaches the real servos at the new
one.

Nothing waits behind bookkeeping: the forwarding is a native thread of its own
(``relay.Relay``: ``poll()`` on both sides, one ``read()`` and one ``write()`` a chunk,
no GIL, SCHED_FIFO where permitted), which stamps each chunk into a ring; ``serve()``
hands the chunks to the caller's ``record`` (capture, decoding, the twin) every
``IDLE_S``, at whatever pace that takes. The caller's thread should not be real-time:
every pty hop is finished by one of the kernel's normal-priority workers, and a
real-time thread doing bookkeeping keeps them off its CPU (docs/real-robot.md).

Failures of the real port are ``PortError`` with a ``cause``: ``"missing"`` (no such
device), ``"busy"`` (another program holds it: the tap opens it exclusively, as the
ROBOTIS tools do), ``"lost"`` (it vanished mid-run: an adapter unplugged).

``safe_stop_packets(ids_by_address)`` are the packets that switch torque off: one
SYNC WRITE of Torque Enable = 0 (a broadcast instruction) per Torque Enable address.
"""

from __future__ import annotations

import errno
import os
import time
from collections import deque
from typing import Callable, Iterable

from .capture import Direction
from .errors import TransportError
from .protocol import BROADCAST_ID, Instruction, encode_instruction
from .relay import Relay
from .transports.pty import PtyTransport

IDLE_S = 0.005                 # how often the chunks forwarded are handed on, s
TAKE_MARGIN_S = 0.02           # longer than the relay's write of one chunk takes, s


class PortError(TransportError):
    """The real port is missing, busy or gone; ``cause`` says which."""

    def __init__(self, message: str, cause: str):
        super().__init__(message)
        self.cause = cause


def open_real_port(port: str, baud: int):
    """Open the real port with pyserial, exclusively, non-blocking.

    Raises:
        PortError: missing (``cause="missing"``) or held by another program (``"busy"``),
            or it cannot be opened at all (``"unusable"``).
    """
    import serial

    try:
        ser = serial.serial_for_url(port, baudrate=baud, timeout=0, write_timeout=1.0,
                                    exclusive=True)
    except (serial.SerialException, OSError, ValueError) as e:
        code = getattr(e, "errno", None)
        text = str(e)
        if code == errno.ENOENT or "No such file" in text:
            raise PortError(f"{port}: no such port (is the adapter plugged in?)", "missing") \
                from None
        if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text \
                or "Resource temporarily unavailable" in text or "busy" in text.lower():
            raise PortError(f"{port}: busy (another program has it open)", "busy") from None
        raise PortError(f"{port}: cannot open: {text}", "unusable") from None
    try:
        ser.fileno()
    except Exception:
        ser.close()
        raise PortError(f"{port}: has no file descriptor to poll", "unusable") from None
    return ser


class Tap:
    """Forwards between the firmware's pty and the real port (see the module docstring).

    Args:
        port: the real port (``/dev/ttyUSB0``; anything pyserial opens with a descriptor).
        baud: the real port's baud until the firmware sets one on the pty, bit/s.
        link: keep a symlink to the pty here, or None.
        priority: the forwarding thread's SCHED_FIFO priority when permitted (0: normal).

    Raises:
        PortError: the real port cannot be opened.
        TransportError: the link is held by another server.
    """

    def __init__(self, port: str, baud: int, link: str | None = None, priority: int = 0):
        self.port = port
        self.real = open_real_port(port, baud)
        try:
            self.pty = PtyTransport(link)
        except BaseException:
            self.real.close()
            raise
        self._initial_baud = baud
        self.bytes = {Direction.HOST: 0, Direction.DEVICE: 0}
        self.queue: deque[tuple[float, Direction, bytes]] = deque()
        self.taken_at = time.monotonic()    # every chunk stamped before this is queued
        self.dropped_bytes = 0              # forwarded but lost to the record (a full ring)
        self._closed = False
        try:
            self.relay = Relay(self.pty.fileno(), self.real.fileno(), self.pty.slave_fd,
                               priority=priority)
        except BaseException:
            self.real.close()
            self.pty.close()
            raise
        fifo = self.relay.state().fifo
        self.scheduler = (f"SCHED_FIFO {priority} (the forwarding thread)" if fifo else
                          "normal (SCHED_FIFO not permitted)" if priority else "normal")

    @property
    def firmware_port(self) -> str:
        """What the firmware opens: the link if there is one, else the pty's path."""
        return str(self.pty.link or self.pty.slave_path)

    @property
    def baud(self) -> int:
        """The real port's baud now, bit/s (as the firmware last set it on the pty)."""
        return self.relay.state().baud or self._initial_baud

    # -- forwarding -----------------------------------------------------------------
    def pump(self) -> bool:
        """Queue what the relay forwarded since the last call, and raise its failure.
        Returns whether anything came."""
        # the relay stamps a chunk before writing it on and puts it in the ring after:
        # a chunk stamped up to a write's duration before this may come next time
        taken = time.monotonic() - TAKE_MARGIN_S
        chunks = self.relay.take()
        for t, d, data in chunks:
            direction = Direction.HOST if d == 0 else Direction.DEVICE
            self.queue.append((t, direction, data))
            self.bytes[direction] += len(data)
        s = self.relay.state()
        self.dropped_bytes = s.dropped_bytes
        self.taken_at = max(self.taken_at, taken)
        if not chunks:
            self._check(s)
        return bool(chunks)

    def _check(self, s) -> None:
        if s.error is None:
            return
        why = os.strerror(s.errno) if s.errno else ""
        if s.error == "hungup":
            raise PortError(f"{self.port}: the port hung up (adapter unplugged?)", "lost")
        if s.error == "line":
            raise PortError(f"{self.port}: cannot apply the line settings: {why}", "lost")
        raise PortError(f"{self.port}: {s.error} failed ({why}): the port is gone", "lost")

    def serve(self, until: Callable[[], bool],
              record: Callable[[float, Direction, bytes], None]) -> None:
        """Until ``until()`` is true (checked every ``IDLE_S``), hand each forwarded
        chunk to ``record(time, direction, data)``; forwarding itself goes on in the
        relay's thread whatever ``record`` does."""
        while not until():
            self.pump()
            self.drain(record)
            time.sleep(IDLE_S)
        self.pump()
        self.drain(record)

    def drain(self, record: Callable[[float, Direction, bytes], None]) -> None:
        """Hand every queued chunk to ``record``."""
        while self.queue:
            record(*self.queue.popleft())

    def send(self, data: bytes) -> None:
        """Put the tap's own bytes on the real port (the safe stop), as HOST traffic."""
        self.relay.send(data)

    def listen(self, seconds: float) -> None:
        """Keep queueing for ``seconds`` (the replies to what ``send`` sent)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            time.sleep(min(left, IDLE_S / 5))
            self.pump()
        self.pump()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.relay.close()
            try:
                self.real.close()
            except Exception:       # a vanished port may fail to close; it is gone anyway
                pass
            self.pty.close()


def safe_stop_packets(ids_by_address: dict[int, Iterable[int]]) -> list[bytes]:
    """SYNC WRITE Torque Enable = 0: one packet per Torque Enable address (X series: 64)."""
    out = []
    for address, ids in sorted(ids_by_address.items()):
        ids = sorted(set(ids))
        if not ids:
            continue
        params = bytes([address & 0xFF, address >> 8, 1, 0])
        params += b"".join(bytes([i, 0]) for i in ids)
        out.append(encode_instruction(BROADCAST_ID, Instruction.SYNC_WRITE, params))
    return out
