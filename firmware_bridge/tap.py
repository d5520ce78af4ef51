"""A transparent tap: a firmware's pty on one side, a real serial port on the other.

The firmware opens the tap's pty (``PtyTransport``, with a ``link`` if asked) as it
would the real port; every byte it writes is forwarded to the real port at once, and
every byte the real port returns goes straight back. What the firmware sets on the pty
(baud, character size, parity, stop bits) is applied to the real port before the next
bytes are forwarded, so a firmware that changes baud reaches the real servos at the new
one.

Nothing waits behind bookkeeping: ``serve()`` forwards, stamps and queues each chunk,
and the caller's ``record`` (capture, decoding, the twin) runs only when neither side has
bytes waiting, one queued chunk at a time. A chunk costs its reader tens of
microseconds, so bytes arriving meanwhile wait at most that long.

Failures of the real port are ``PortError`` with a ``cause``: ``"missing"`` (no such
device), ``"busy"`` (another program holds it: the tap opens it exclusively, as the
ROBOTIS tools do), ``"lost"`` (it vanished mid-run: an adapter unplugged).

``safe_stop_packets(ids_by_address)`` are the packets that switch torque off: one
SYNC WRITE of Torque Enable = 0 (a broadcast instruction) per Torque Enable address.
"""

from __future__ import annotations

import errno
import os
import select
import termios
import time
from collections import deque
from typing import Callable, Iterable

from .capture import Direction
from .errors import TransportError
from .protocol import BROADCAST_ID, Instruction, encode_instruction
from .transports.pty import PtyTransport

IDLE_S = 0.005                 # longest wait without traffic (the caller's until() runs)

# termios c_cflag -> pyserial line settings
_SIZES = {termios.CS5: 5, termios.CS6: 6, termios.CS7: 7, termios.CS8: 8}


class PortError(TransportError):
    """The real port is missing, busy or gone; ``cause`` says which."""

    def __init__(self, message: str, cause: str):
        super().__init__(message)
        self.cause = cause


def line_settings(cflag: int) -> dict[str, object]:
    """pyserial's ``bytesize``, ``parity``, ``stopbits`` of a termios ``c_cflag``."""
    parity = "N"
    if cflag & termios.PARENB:
        parity = "O" if cflag & termios.PARODD else "E"
    return {"bytesize": _SIZES.get(cflag & termios.CSIZE, 8), "parity": parity,
            "stopbits": 2 if cflag & termios.CSTOPB else 1}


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

    Raises:
        PortError: the real port cannot be opened.
        TransportError: the link is held by another server.
    """

    def __init__(self, port: str, baud: int, link: str | None = None):
        self.port = port
        self.real = open_real_port(port, baud)
        try:
            self.pty = PtyTransport(link)
        except BaseException:
            self.real.close()
            raise
        self.baud = baud
        self._line: tuple[int, int] | None = None
        self._real_fd = self.real.fileno()
        self.bytes = {Direction.HOST: 0, Direction.DEVICE: 0}
        self.queue: deque[tuple[float, Direction, bytes]] = deque()
        self._closed = False

    @property
    def firmware_port(self) -> str:
        """What the firmware opens: the link if there is one, else the pty's path."""
        return str(self.pty.link or self.pty.slave_path)

    # -- forwarding -----------------------------------------------------------------
    def _follow_line(self) -> None:
        """Apply the pty's baud and line settings to the real port when they changed."""
        line = self.pty.line()
        if line == self._line:
            return
        self._line = line
        baud, cflag = line
        settings = line_settings(cflag)
        try:
            if baud and baud != self.real.baudrate:
                self.real.baudrate = baud
            for k, v in settings.items():
                if getattr(self.real, k) != v:
                    setattr(self.real, k, v)
        except (OSError, ValueError) as e:
            raise PortError(f"{self.port}: cannot set {baud} bit/s {settings}: {e}", "lost") \
                from None
        self.baud = self.real.baudrate

    def _to_real(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._real_fd, view)
            except BlockingIOError:
                select.select([], [self._real_fd], [], 0.01)
                continue
            except OSError as e:
                raise PortError(f"{self.port}: write failed ({e.strerror}): the port is gone",
                                "lost") from None
            view = view[n:]

    def _from_real(self) -> bytes:
        try:
            data = os.read(self._real_fd, 65536)
        except BlockingIOError:
            return b""
        except OSError as e:
            raise PortError(f"{self.port}: read failed ({e.strerror}): the port is gone",
                            "lost") from None
        if not data:       # readable with nothing to read: the device hung up
            raise PortError(f"{self.port}: the port hung up (adapter unplugged?)", "lost")
        return data

    def pump(self, timeout: float) -> bool:
        """Wait up to ``timeout`` s for bytes; forward what came and queue it stamped.
        Returns whether anything was forwarded."""
        host_fd = self.pty.fileno()
        ready, _, _ = select.select([host_fd, self._real_fd], [], [], timeout)
        moved = False
        if host_fd in ready:
            data = self.pty.read_available()
            if data:
                t = time.monotonic()
                self._follow_line()
                self._to_real(data)
                self.queue.append((t, Direction.HOST, data))
                self.bytes[Direction.HOST] += len(data)
                moved = True
        if self._real_fd in ready:
            data = self._from_real()
            t = time.monotonic()
            self.pty.write(data)
            self.queue.append((t, Direction.DEVICE, data))
            self.bytes[Direction.DEVICE] += len(data)
            moved = True
        return moved

    def serve(self, until: Callable[[], bool],
              record: Callable[[float, Direction, bytes], None]) -> None:
        """Forward until ``until()`` is true (checked at least every ``IDLE_S``); each
        chunk goes to ``record(time, direction, data)`` when the line is idle."""
        next_check = 0.0
        while True:
            now = time.monotonic()
            if now >= next_check:
                if until():
                    break
                next_check = now + IDLE_S
            if self.pump(0.0 if self.queue else IDLE_S):
                continue
            if self.queue:
                record(*self.queue.popleft())
        self.drain(record)

    def drain(self, record: Callable[[float, Direction, bytes], None]) -> None:
        """Hand every queued chunk to ``record``."""
        while self.queue:
            record(*self.queue.popleft())

    def send(self, data: bytes) -> None:
        """Put the tap's own bytes on the real port (the safe stop), as HOST traffic."""
        t = time.monotonic()
        self._to_real(data)
        self.queue.append((t, Direction.HOST, data))
        self.bytes[Direction.HOST] += len(data)

    def listen(self, seconds: float) -> None:
        """Keep forwarding for ``seconds`` (the replies to what ``send`` sent)."""
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            self.pump(min(left, IDLE_S))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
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
