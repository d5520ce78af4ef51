"""The bench's end of the virtual-time shim's control channel (docs/clocks.md).

The shim (``shim.c``, built on install as ``libvtime*.so``) is preloaded into the
firmware. Both ends map one block of shared memory: virtual time, one slot per firmware
thread (running or blocked, and until when), and byte counters for the port. This module
creates the block, gives the environment that starts a firmware under it, and calls the
host functions of the same library (through ctypes) that wait for every firmware thread
to block and wake the ones whose time has come.

Times here are integer nanoseconds of virtual time since the run's start.
"""

from __future__ import annotations

import ctypes
import hashlib
import mmap
import os
import tempfile
import time
from pathlib import Path

from ..errors import MerbenchError
from ..native import built_library

LOCKSTEP, SCALED = 1, 2
NEVER = 2**63 - 1
RUNNING, QUIET, EXITED, NOT_STARTED = 0, 1, 2, 3  # Channel.wait()

#: Virtual time charged for each clock read or poll that does not block, ns.
#: dynamixel-sdk waits for a reply by polling a non-blocking read and the clock; a pass
#: of its loop makes three to four such calls and took 4 us of real time here (about
#: 1 us a call), so charging 5 us a call makes a poll loop reach the reply's due time
#: in a fifth of the passes, and a pass sees the wire to within about 20 us: small
#: against every time the firmware keeps (the SDK's 34 ms packet timeout, a 10 ms
#: control period); docs/clocks.md has the measurements.
DEFAULT_POLL_COST_NS = 5_000
#: Wall ns either side of the channel spins before it sleeps on a futex: a wake-up after
#: a sleep costs tens of microseconds of scheduler latency, a spin none, but only while
#: the two sides run on different CPUs (a spin on the CPU of the side it waits for
#: delays it instead).
DEFAULT_SPIN_NS = 30_000
#: Virtual MONOTONIC and REALTIME at the start of a lockstep run: fixed, so that two
#: runs compute exactly the same deadlines (2023-11-14T22:13:20Z for the wall clock).
MONO_BASE_NS = 1_000 * 10**9
REAL_BASE_NS = 1_700_000_000 * 10**9

_FW_TX, _FW_RX, _BUS_TX, _BUS_RX, _UDP_TX, _UDP_RX, _UNBLOCKED, _CPU, _THREADS, _ORIGIN, _SIGNALS = range(11)


def shim_path() -> Path:
    """The built shim library (raises MerbenchError when the install did not build it)."""
    return built_library("firmware_bridge.vtime.libvtime", "the virtual-time shim")


STALE = ("the virtual-time shim was built from an older merbench (its shim.c has changed "
         "since: a git pull?); rebuild it: pip install -e .")


def check_fresh(lib: ctypes.CDLL, source: Path | None = None) -> None:
    """Refuse a shim built from another ``shim.c`` than the one beside this module (an
    editable install after ``git pull``), in one line, instead of an undefined symbol
    later. A wheel ships no source: nothing to compare, nothing refused.

    Raises:
        MerbenchError: the build is stale (or older than its source stamp).
    """
    source = Path(__file__).with_name("shim.c") if source is None else source
    if not source.exists():
        return
    try:
        fn = lib.mc_source_sha
    except AttributeError:                   # built before the stamp existed
        raise MerbenchError(STALE) from None
    fn.restype = ctypes.c_char_p
    if fn().decode() != hashlib.sha256(source.read_bytes()).hexdigest():
        raise MerbenchError(STALE)


def check_shim() -> None:
    """Before a run writes anything: raise ``MerbenchError`` in one line unless the shim
    is built and fresh (``shim_path``, ``check_fresh``)."""
    _lib()


def _lib() -> ctypes.CDLL:
    lib = ctypes.CDLL(str(shim_path()))
    check_fresh(lib)
    i64, vp = ctypes.c_int64, ctypes.c_void_p
    lib.mc_host_set_spin.argtypes = [vp, i64]
    lib.mc_host_version.argtypes = [vp]
    lib.mc_host_version.restype = ctypes.c_int
    lib.mc_size.restype = ctypes.c_size_t
    lib.mc_host_init.argtypes = [vp, ctypes.c_int, i64, ctypes.c_double, ctypes.c_double,
                                 i64, i64, ctypes.c_uint64]
    lib.mc_host_wait.argtypes = [vp, i64]
    lib.mc_host_wait.restype = ctypes.c_int
    lib.mc_host_earliest.argtypes = [vp]
    lib.mc_host_earliest.restype = i64
    lib.mc_host_advance.argtypes = [vp, i64, i64, ctypes.c_int]
    lib.mc_host_advance.restype = ctypes.c_int
    lib.mc_host_interrupt.argtypes = [vp, i64]
    lib.mc_host_interrupt.restype = ctypes.c_int
    lib.mc_host_now.argtypes = [vp]
    lib.mc_host_now.restype = i64
    lib.mc_host_counter.argtypes = [vp, ctypes.c_int]
    lib.mc_host_counter.restype = i64
    lib.mc_host_add.argtypes = [vp, ctypes.c_int, i64]
    lib.mc_host_take.argtypes = [vp, ctypes.c_char_p, ctypes.c_size_t]
    lib.mc_host_take.restype = ctypes.c_size_t
    lib.mc_host_put.argtypes = [vp, ctypes.c_char_p, ctypes.c_size_t]
    lib.mc_host_off.argtypes = [vp]
    lib.mc_host_release.argtypes = [vp]
    return lib


class Channel:
    """One run's control block, created by the bench.

    Args:
        mode: ``LOCKSTEP`` or ``SCALED``.
        poll_cost_ns: lockstep: virtual ns per unblocked clock read or poll.
        cpu_scale: lockstep: charge each firmware thread's CPU time x this (0: compute
            is free).
        scale: scaled: K, the firmware's clocks run K x real time (0 < K <= 10).
        port: the serial port's path (its terminal device is the one whose bytes are
            counted), or None.
    """

    def __init__(self, mode: int, *, poll_cost_ns: int = DEFAULT_POLL_COST_NS,
                 cpu_scale: float = 0.0, scale: float = 1.0, port: str | os.PathLike | None = None,
                 spin_ns: int = DEFAULT_SPIN_NS, _attach: str | os.PathLike | None = None):
        self.mode = mode
        self._lib = _lib()
        size = self._lib.mc_size()
        if _attach is None:
            root = "/dev/shm" if os.path.isdir("/dev/shm") else None
            fd, name = tempfile.mkstemp(prefix="merbench-vtime-", dir=root)
        else:
            fd, name = os.open(_attach, os.O_RDWR), str(_attach)
        self.path = Path(name)
        try:
            if _attach is None:
                os.ftruncate(fd, size)
            elif os.fstat(fd).st_size != size:
                raise MerbenchError(f"{name}: not a control block of this shim")
            self._map = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        self._buf = (ctypes.c_char * size).from_buffer(self._map)
        self._p = ctypes.c_void_p(ctypes.addressof(self._buf))
        if _attach is None:
            rdev = os.stat(port).st_rdev if port is not None else 0
            self._lib.mc_host_init(self._p, mode, int(poll_cost_ns), float(cpu_scale),
                                   float(scale), MONO_BASE_NS, REAL_BASE_NS, rdev)
            self._lib.mc_host_set_spin(self._p, int(spin_ns))
        self.poll_cost_ns = int(poll_cost_ns)
        self.cpu_scale = float(cpu_scale)
        self.scale = float(scale)
        self._closed = False
        self._owner = _attach is None
        self._take_buf = ctypes.create_string_buffer(65536)

    @classmethod
    def attach(cls, path: str | os.PathLike) -> "Channel":
        """Map the lockstep block another process made (its host side runs here: the
        bus process of a pipelined lockstep run). ``close`` leaves the file to its maker."""
        return cls(LOCKSTEP, _attach=path)

    def set_spin(self, ns: int) -> None:
        """Wall ns either side spins before it sleeps (``DEFAULT_SPIN_NS``; 0: never)."""
        self._lib.mc_host_set_spin(self._p, int(ns))

    def env(self, base: dict[str, str] | None = None) -> dict[str, str]:
        """The environment variables that put a firmware under this channel:
        ``LD_PRELOAD`` (the shim first), ``MERBENCH_VTIME`` and, for repeatable
        runs, ``PYTHONHASHSEED=0`` and one BLAS thread."""
        base = dict(os.environ if base is None else base)
        pre = base.get("LD_PRELOAD", "")
        return {"LD_PRELOAD": f"{shim_path()}{' ' + pre if pre else ''}",
                "MERBENCH_VTIME": str(self.path), "PYTHONHASHSEED": "0",
                "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"}

    # -- the host calls (lockstep) ------------------------------------------------------
    def wait(self, timeout_s: float) -> int:
        """Wait up to ``timeout_s`` of wall time until every firmware thread is blocked.
        Returns ``QUIET`` when they are, ``RUNNING`` on timeout (a thread still runs),
        ``EXITED`` when every thread that took part has exited, ``NOT_STARTED`` on
        timeout when none has taken part yet."""
        return self._lib.mc_host_wait(self._p, int(timeout_s * 1e9))

    @property
    def now(self) -> int:
        """Virtual time, ns (firmware threads move it by their unblocked calls)."""
        return self._lib.mc_host_now(self._p)

    def earliest(self) -> int:
        """The earliest wake-up among blocked firmware threads, ns (``NEVER``: none)."""
        return self._lib.mc_host_earliest(self._p)

    def advance(self, now: int, next_event: int, port: bool = False) -> int:
        """Set virtual time to ``now``, publish the host's next event (no firmware thread
        may charge past it), and wake the threads whose wake-up is due (or that wait to
        read the port, with ``port``). Returns how many were woken."""
        return self._lib.mc_host_advance(self._p, int(now), int(next_event), int(port))

    def interrupt(self, now: int) -> int:
        """The bench's signal has been handled: set virtual time to ``now`` and wake the
        blocked threads in which a handler ran; their waits fail with EINTR (sleeps,
        select, poll, epoll, a blocking read without SA_RESTART), as real ones would.
        Returns how many were woken."""
        return self._lib.mc_host_interrupt(self._p, int(now))

    def scaled_time(self) -> float:
        """Scaled: the firmware's MONOTONIC now, s (K x real time since the channel was
        made, from the real MONOTONIC of that instant)."""
        o = self.counter(_ORIGIN)
        return (o + self.scale * (time.monotonic_ns() - o)) / 1e9

    def to_real(self, t: float) -> float:
        """Scaled: the real MONOTONIC time (s) at which the firmware's clock reads ``t``."""
        o = self.counter(_ORIGIN) / 1e9
        return o + (t - o) / self.scale

    def counter(self, which: int) -> int:
        return self._lib.mc_host_counter(self._p, which)

    @property
    def firmware_written(self) -> int:
        """Bytes the firmware has written to the port."""
        return self.counter(_FW_TX)

    @property
    def bus_read(self) -> int:
        """Bytes the bus has taken."""
        return self.counter(_BUS_RX)

    @property
    def bus_written(self) -> int:
        """Bytes the bus has put."""
        return self.counter(_BUS_TX)

    def take(self) -> bytes:
        """The bytes the firmware has written to the port since the last take (from the
        shared ring: no wait for the pty's kernel worker)."""
        buf = self._take_buf
        n = self._lib.mc_host_take(self._p, buf, len(buf))
        return buf.raw[:n] if n else b""

    def put(self, data: bytes) -> None:
        """The bus wrote ``data`` to the port: the firmware's reads return it from the
        shared ring, its readiness and count too."""
        self._lib.mc_host_put(self._p, data, len(data))

    def add_datagrams(self, n: int) -> None:
        """The bench sent the firmware ``n`` UDP datagrams."""
        if n:
            self._lib.mc_host_add(self._p, _UDP_TX, int(n))

    @property
    def threads(self) -> int:
        """Firmware threads that have taken part so far."""
        return self.counter(_THREADS)

    @property
    def signals_handled(self) -> int:
        """Signal handlers the firmware has run to the end (the shim wraps them)."""
        return self.counter(_SIGNALS)

    def stats(self) -> dict[str, int]:
        """Counters for the summary."""
        c = self.counter
        return {"threads": c(_THREADS), "unblocked_calls": c(_UNBLOCKED),
                "firmware_bytes_written": c(_FW_TX), "firmware_bytes_read": c(_FW_RX),
                "bus_bytes_written": c(_BUS_TX), "bus_bytes_read": c(_BUS_RX),
                "datagrams_sent": c(_UDP_TX), "datagrams_received": c(_UDP_RX),
                "cpu_charged_ns": c(_CPU)}

    def off(self) -> None:
        """Put the firmware back on real time and wake every blocked thread (the end of a
        run, or a run given up): it must be able to finish on its own."""
        if not self._closed:
            self._lib.mc_host_off(self._p)

    def close(self) -> None:
        """``off()``, then remove the block (idempotent)."""
        if self._closed:
            return
        self.off()
        self._closed = True
        if self._owner:
            try:
                self.path.unlink()
            except OSError:
                pass
        # the mapping stays until the object goes: ctypes holds a view of it
