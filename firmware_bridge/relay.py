"""A byte relay between two descriptors in a native thread (``relay.c``, built on install).

``Relay(host_fd, real_fd)`` forwards every byte both ways from a thread that blocks in
``poll()`` and never takes the GIL, at SCHED_FIFO when permitted; each chunk is stamped
(``time.monotonic()`` s) and kept in a ring that ``take()`` drains, so whatever the
Python side does with the chunks (capture, decoding, a twin) never delays a byte.
``send(data)`` puts the caller's own bytes on the real side, as host traffic, in order
with the rest. With ``slave_fd`` (the host pty's slave), the line settings the client
sets there (baud, character size, parity, stop bits) are applied to the real port
before the next host bytes go out.

Errors of the real side end the thread; ``state()`` says which (``"read"``, ``"write"``,
``"hungup"``, ``"line"``) with the errno.
"""

from __future__ import annotations

import ctypes
import os
import struct
import time
from dataclasses import dataclass
from pathlib import Path

from .errors import MerbenchError
from .native import built_library

RING_BYTES = 8 << 20           # 64 s of a 1 Mbit/s bus both ways before records are lost
_RECORD = struct.Struct("=dII")   # time s, length, direction (0 host, 1 device)
_ERRORS = {0: None, 1: "read", 2: "write", 3: "hungup", 4: "line"}


def library_path() -> Path:
    """The built relay library (MerbenchError when the install did not build it)."""
    return built_library("firmware_bridge.librelay", "the tap's relay")


_lib: ctypes.CDLL | None = None


def _load() -> ctypes.CDLL:
    global _lib
    if _lib is None:
        lib = ctypes.CDLL(str(library_path()))
        vp, i, u64 = ctypes.c_void_p, ctypes.c_int, ctypes.c_uint64
        lib.relay_new.restype = vp
        lib.relay_new.argtypes = [i, i, i, i, u64, i]
        lib.relay_start.argtypes = [vp, i]
        lib.relay_join.argtypes = [vp]
        lib.relay_take.restype = u64
        lib.relay_take.argtypes = [vp, ctypes.c_char_p, u64]
        lib.relay_state.argtypes = [vp, ctypes.POINTER(ctypes.c_int64)]
        lib.relay_state.restype = None
        lib.relay_join.restype = None
        lib.relay_free.restype = None
        lib.relay_free.argtypes = [vp]
        _lib = lib
    return _lib


@dataclass
class RelayState:
    running: bool
    starting: bool             # the thread has not yet asked for its scheduling
    error: str | None          # what failed on the real side, or None
    errno: int
    host_bytes: int
    device_bytes: int
    dropped_bytes: int         # chunks forwarded but lost to the record (a full ring)
    baud: int                  # the real port's, as the relay last set or found it (0: not a tty)
    fifo: bool                 # the thread got SCHED_FIFO


class Relay:
    """Forwards between ``host_fd`` and ``real_fd`` until ``close()``.

    Args:
        host_fd, real_fd: non-blocking descriptors (a pty master; the real port).
        slave_fd: the host pty's slave, whose line settings are followed, or -1.
        priority: SCHED_FIFO priority of the thread when permitted (0: normal).
        record: keep the chunks for ``take()`` (False: a bare forwarder, the floor).

    Raises:
        MerbenchError: the library is not built, or the thread cannot start.
    """

    def __init__(self, host_fd: int, real_fd: int, slave_fd: int = -1, priority: int = 0,
                 record: bool = True, ring_bytes: int = RING_BYTES):
        self._lib = _load()
        self._inject_r, self._inject_w = os.pipe()
        os.set_blocking(self._inject_r, False)
        self._r = self._lib.relay_new(host_fd, real_fd, slave_fd, self._inject_r,
                                      ring_bytes, int(record))
        if not self._r:
            self._close_pipe()
            raise MerbenchError("the relay cannot allocate its ring")
        self._buf = ctypes.create_string_buffer(ring_bytes + _RECORD.size)
        err = self._lib.relay_start(self._r, priority)
        if err:
            self._lib.relay_free(self._r)
            self._r = None
            self._close_pipe()
            raise MerbenchError(f"the relay thread cannot start: {os.strerror(err)}")
        self._state = (ctypes.c_int64 * 8)()
        end = time.monotonic() + 1.0
        while self.state().starting and time.monotonic() < end:
            time.sleep(0.0002)          # until the thread has its scheduling (microseconds)

    def _close_pipe(self) -> None:
        for fd in (self._inject_r, self._inject_w):
            if fd is not None and fd >= 0:
                os.close(fd)
        self._inject_r = self._inject_w = -1

    def take(self) -> list[tuple[float, int, bytes]]:
        """The chunks forwarded since the last call: (time s, 0 host / 1 device, bytes)."""
        if self._r is None:
            return []
        n = self._lib.relay_take(self._r, self._buf, len(self._buf))
        if not n:
            return []
        raw = self._buf.raw[:n]
        out, pos, size = [], 0, _RECORD.size
        while pos < n:
            t, length, direction = _RECORD.unpack_from(raw, pos)
            pos += size
            out.append((t, direction, raw[pos:pos + length]))
            pos += length
        return out

    def send(self, data: bytes) -> None:
        """Put ``data`` on the real side (recorded as host traffic)."""
        view = memoryview(data)
        while view:
            view = view[os.write(self._inject_w, view):]

    def state(self) -> RelayState:
        if self._r is None:
            raise MerbenchError("the relay is closed")
        self._lib.relay_state(self._r, self._state)
        s = list(self._state)
        return RelayState(running=s[0] != 0, starting=s[0] == 1,
                          error=_ERRORS.get(s[1], "unknown"), errno=s[2],
                          host_bytes=s[3], device_bytes=s[4], dropped_bytes=s[5], baud=s[6],
                          fifo=bool(s[7]))

    def close(self) -> None:
        """Stop the thread and free the ring (chunks not taken are lost: take() first)."""
        if self._r is None:
            return
        os.close(self._inject_w)         # the thread sees the pipe's end and stops
        self._inject_w = -1
        self._lib.relay_join(self._r)
        self._lib.relay_free(self._r)
        self._r = None
        self._close_pipe()
