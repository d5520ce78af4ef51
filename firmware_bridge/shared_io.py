"""The servo I/O seam (``servo_io``) in shared memory, for a bus and a physics in two processes.

In ``merbench run`` the bus (transport, engine, devices) runs in a process of its own
(``firmware_bridge.bus_process``), so a physics step never delays a reply and a large
request never delays a step. The two sides meet in one memory-mapped file of float64
words, laid out per servo *slot* (the order both sides agree on: the world's joints):

- header: magic, layout version, slot count, sim time (s), bus counters;
- commands, one row per slot: a sequence word and the ``ServoCommand`` fields
  (``COMMAND_FIELDS``, gains flattened). Written by the bus side when a device's
  ``command_version`` moves; the sequence word's half is the slot's command version;
- states: one sequence word, then a matrix of the ``ServoState`` fields
  (``STATE_FIELDS``) by slot. Written by the physics after every servo update;
- contacts: a sequence word, the contact mask and 32 touchdown counters;
- flags, one word per slot, written by the bus side: 1 while the Bus Watchdog has
  expired.

Each block is a seqlock: the writer makes its sequence word odd, writes, makes it even;
a reader copies the block and keeps the copy only if the word was even and unchanged.
Each block has one writer. The ordering this relies on (stores seen in program order)
holds on x86-64 (TSO), the machines merbench runs on.
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile
from dataclasses import fields
from operator import attrgetter
from pathlib import Path

import numpy as np

from .errors import MerbenchError
from .servo_io import (ContactState, HardwareError, MovingStatus, OperatingMode, ServoCommand,
                       ServoGains, ServoState)

MAGIC = 0x4D455253  # "MERS"
LAYOUT_VERSION = 2   # 2: ServoState.reboot_count
MAX_FEET = 32

GAIN_FIELDS = tuple(f.name for f in fields(ServoGains))
COMMAND_FIELDS = tuple(f.name for f in fields(ServoCommand) if f.name != "gains") + tuple(
    f"gains.{g}" for g in GAIN_FIELDS)
STATE_FIELDS = tuple(f.name for f in fields(ServoState))

# header words
_H_MAGIC, _H_VERSION, _H_SLOTS, _H_TIME, _H_REQUESTS, _H_REPLIES, _H_ERRORS = range(7)
HEADER_WORDS = 8

_NC = len(COMMAND_FIELDS)
_NS = len(STATE_FIELDS)
_ROW = struct.Struct(f"{_NC}d")
_WORD = struct.Struct("d")
_get_command = attrgetter(*(f for f in COMMAND_FIELDS if not f.startswith("gains.")))
_get_gains = attrgetter(*GAIN_FIELDS)
_N_PLAIN = len(COMMAND_FIELDS) - len(GAIN_FIELDS)


def _command_converters():
    conv = {}
    for f in fields(ServoCommand):
        if f.name == "gains":
            continue
        default = f.default
        if isinstance(default, bool):
            conv[f.name] = bool
        elif isinstance(default, OperatingMode):
            conv[f.name] = lambda v: OperatingMode(int(v))
        elif isinstance(default, HardwareError):
            conv[f.name] = lambda v: HardwareError(int(v))
        elif isinstance(default, int):
            conv[f.name] = int
        else:
            conv[f.name] = float
    return tuple(conv[f] for f in COMMAND_FIELDS[:_N_PLAIN])


_CONVERT = _command_converters()


def pack_command(cmd: ServoCommand) -> tuple[float, ...]:
    """A command as its ``COMMAND_FIELDS`` values (exact in float64)."""
    return _get_command(cmd) + _get_gains(cmd.gains)


def unpack_command(values, previous: ServoCommand | None = None,
                   previous_values: tuple | None = None) -> ServoCommand:
    """The inverse of ``pack_command``. Given the previous command and its values, only
    the fields that differ are converted (a goal write changes one)."""
    if previous is None or previous_values is None:
        kw = {f: c(v) for f, c, v in zip(COMMAND_FIELDS, _CONVERT, values)}
        kw["gains"] = ServoGains(*(int(v) for v in values[_N_PLAIN:]))
        return ServoCommand(**kw)
    d = dict(previous.__dict__)
    for k in range(_N_PLAIN):
        if values[k] != previous_values[k]:
            d[COMMAND_FIELDS[k]] = _CONVERT[k](values[k])
    if values[_N_PLAIN:] != previous_values[_N_PLAIN:]:
        d["gains"] = ServoGains(*(int(v) for v in values[_N_PLAIN:]))
    cmd = object.__new__(ServoCommand)       # frozen dataclass: filled like a copy
    cmd.__dict__.update(d)
    return cmd


_FLAGS: dict[tuple[type, int], object] = {}


def _flag(cls, value: int):
    """``cls(value)`` for the seam's status flags, looked up once per value (a bus read
    builds a state a servo an update)."""
    try:
        return _FLAGS[cls, value]
    except KeyError:
        f = _FLAGS[cls, value] = cls(value)
        return f


def _shm_dir() -> str:
    return "/dev/shm" if os.path.isdir("/dev/shm") and os.access("/dev/shm", os.W_OK) \
        else tempfile.gettempdir()


class SharedSeam:
    """One seam file, mapped. Make it with ``create`` (the physics side, which owns and
    removes the file) and open it with ``attach`` (the bus side)."""

    def __init__(self, path: str | os.PathLike, owner: bool = False):
        self.path = Path(path)
        self._owner = owner
        fd = os.open(self.path, os.O_RDWR)
        try:
            size = os.fstat(fd).st_size
            if size < HEADER_WORDS * 8:
                raise MerbenchError(f"{self.path}: not a merbench seam file")
            self._mm = mmap.mmap(fd, size)
        finally:
            os.close(fd)
        words = np.frombuffer(self._mm, dtype=np.float64)
        if words[_H_MAGIC] != MAGIC or words[_H_VERSION] != LAYOUT_VERSION:
            raise MerbenchError(f"{self.path}: not a merbench seam file of layout "
                                f"{LAYOUT_VERSION}")
        n = self.slots = int(words[_H_SLOTS])
        self._words = words
        self._mv = memoryview(self._mm)
        self._h = self._mv.cast("d")
        o = HEADER_WORDS
        self._cmd_off = o
        self._cmd = words[o:o + n * (1 + _NC)].reshape(n, 1 + _NC)
        o += n * (1 + _NC)
        self._state_seq = o
        self._states = words[o + 1:o + 1 + _NS * n].reshape(_NS, n)
        o += 1 + _NS * n
        self._contact_seq = o
        self._contacts = words[o + 1:o + 2 + MAX_FEET]
        o += 2 + MAX_FEET
        self._flags = words[o:o + n]
        # reader caches
        self._seen_cmd = np.full(n, -1.0)
        self._last_cmd: list[ServoCommand | None] = [None] * n
        self._last_vals: list[tuple | None] = [None] * n
        self._state_cache_seq = -1.0
        self._state_cols: list[list] = []
        self._state_objs: list[ServoState | None] = []
        self._contact_cache: tuple[float, ContactState] = (-1.0, ContactState())
        self._contacts_published: ContactState | None = None    # writer's last

    @staticmethod
    def size(slots: int) -> int:
        return 8 * (HEADER_WORDS + slots * (1 + _NC) + 1 + _NS * slots + 2 + MAX_FEET + slots)

    @classmethod
    def create(cls, slots: int, directory: str | os.PathLike | None = None) -> "SharedSeam":
        """A new zeroed seam for ``slots`` servos, in /dev/shm when there is one."""
        fd, name = tempfile.mkstemp(prefix="merbench-seam-", suffix=".bin",
                                    dir=directory or _shm_dir())
        try:
            os.ftruncate(fd, cls.size(slots))
            head = struct.pack("3d", MAGIC, LAYOUT_VERSION, slots)
            os.pwrite(fd, head, 0)
        finally:
            os.close(fd)
        return cls(name, owner=True)

    @classmethod
    def attach(cls, path: str | os.PathLike) -> "SharedSeam":
        return cls(path)

    # -- sim time and bus counters ----------------------------------------------------
    @property
    def time(self) -> float:
        """Sim time, s (written by the physics after each step)."""
        return self._h[_H_TIME]

    @time.setter
    def time(self, t: float) -> None:
        self._h[_H_TIME] = t

    def clock(self) -> float:
        """Sim time, s: the devices' ``clock``."""
        return self._h[_H_TIME]

    def set_bus_counts(self, requests: int, replies: int, errors: int) -> None:
        h = self._h
        h[_H_REQUESTS], h[_H_REPLIES], h[_H_ERRORS] = requests, replies, errors

    def bus_counts(self) -> dict[str, int]:
        h = self._h
        return {"requests": int(h[_H_REQUESTS]), "replies": int(h[_H_REPLIES]),
                "errors": int(h[_H_ERRORS])}

    # -- commands: bus side writes, physics side reads -----------------------------------
    def publish_command(self, slot: int, cmd: ServoCommand) -> None:
        """Bus side: slot's command changed."""
        self.publish_command_values(slot, pack_command(cmd))

    def command_version(self, slot: int) -> int:
        """How many times the slot's command has been published."""
        return int(self._h[self._cmd_off + slot * (1 + _NC)]) // 2

    def changed_commands(self) -> list[tuple[int, ServoCommand]]:
        """Physics side: ``(slot, command)`` for each slot published since the last call."""
        seqs = self._cmd[:, 0]
        changed = np.flatnonzero(seqs != self._seen_cmd)
        out = []
        for slot in changed.tolist():
            got = self._read_command(int(slot))
            if got is not None:
                out.append((slot, got))
        return out

    def _read_command(self, slot: int) -> ServoCommand | None:
        h = self._h
        base = self._cmd_off + slot * (1 + _NC)
        for _ in range(100):
            s1 = h[base]
            if s1 % 2:
                continue
            vals = _ROW.unpack_from(self._mm, 8 * (base + 1))
            if h[base] == s1:
                break
        else:
            return None                     # the writer is mid-row: next update gets it
        self._seen_cmd[slot] = s1
        if s1 == 0:
            return None                     # never published
        cmd = unpack_command(vals, self._last_cmd[slot], self._last_vals[slot])
        self._last_cmd[slot], self._last_vals[slot] = cmd, vals
        return cmd

    # -- states: physics side writes, bus side reads -------------------------------------
    def publish_states(self, columns) -> None:
        """Physics side: every slot's ``ServoState`` values, a (len(STATE_FIELDS), slots)
        array-like in ``STATE_FIELDS`` order."""
        self._write_block(self._state_seq, self._states, columns)

    def servo_state(self, slot: int) -> ServoState:
        """Bus side: the slot's latest state (one object per publication, built lazily)."""
        w, i = self._words, self._state_seq
        seq = w[i]
        if seq != self._state_cache_seq:
            self._refresh_states()
        st = self._state_objs[slot]
        if st is None:
            c = self._state_cols
            st = self._state_objs[slot] = ServoState(
                present_position=c[0][slot], present_velocity=c[1][slot],
                present_current=c[2][slot], present_pwm=c[3][slot], moving=bool(c[4][slot]),
                moving_status=_flag(MovingStatus, int(c[5][slot])), input_voltage=c[6][slot],
                temperature=c[7][slot], hardware_error=_flag(HardwareError, int(c[8][slot])),
                torque_enabled=bool(c[9][slot]), position_trajectory=c[10][slot],
                velocity_trajectory=c[11][slot], reboot_count=int(c[12][slot]))
        return st

    def _read_block(self, i: int, block: np.ndarray) -> tuple[float, np.ndarray] | None:
        """Seqlock read: (sequence, copy of ``block``) of a complete publication, or None
        when the writer kept it busy (the caller keeps what it had)."""
        w = self._words
        for _ in range(1000):
            seq = w[i]
            if seq % 2 == 0:
                copy = block.copy()
                if w[i] == seq:
                    return seq, copy
        return None

    def _write_block(self, i: int, block: np.ndarray, values) -> None:
        """Seqlock write: sequence odd, the values, sequence even."""
        w = self._words
        seq = w[i]
        w[i] = seq + 1.0
        block[...] = values
        w[i] = seq + 2.0

    def _refresh_states(self) -> None:
        got = self._read_block(self._state_seq, self._states)
        if got is None:
            return                          # keep the previous states
        seq, cols = got
        if seq == 0:                        # nothing published yet: a servo at rest
            st = ServoState()
            self._state_cols = [[getattr(st, f)] * self.slots for f in STATE_FIELDS]
        else:
            self._state_cols = cols.tolist()
        self._state_cache_seq = seq
        self._state_objs = [None] * self.slots

    def state_source(self, slot: int):
        """A callable for a device's ``state_source``."""
        return lambda: self.servo_state(slot)

    # -- contacts: physics side writes, bus side reads -----------------------------------
    def publish_contacts(self, state: ContactState) -> None:
        """Physics side: the feet (unchanged since the last publication: nothing to write,
        the readers' copies stand)."""
        if state is self._contacts_published or state == self._contacts_published:
            return
        self._contacts_published = state
        values = np.zeros(1 + MAX_FEET)
        values[0] = state.mask
        n = min(len(state.touchdowns), MAX_FEET)
        values[1:1 + n] = state.touchdowns[:n]
        self._write_block(self._contact_seq, self._contacts, values)

    def contact_state(self) -> ContactState:
        cached_seq, cached = self._contact_cache
        if self._words[self._contact_seq] == cached_seq:
            return cached
        got = self._read_block(self._contact_seq, self._contacts)
        if got is None:
            return cached
        seq, vals = got
        st = ContactState(mask=int(vals[0]), touchdowns=tuple(int(v) for v in vals[1:]))
        self._contact_cache = (seq, st)
        return st

    # -- whole snapshots: the pipelined lockstep's barrier (docs/clocks.md) -------------
    def snapshot(self) -> bytes:
        """Physics side: what the bus side reads, as one message: sim time, every
        slot's state, the contacts (the physics is their only writer, in this process,
        so the copy is whole)."""
        w = self._words
        return (w[_H_TIME:_H_TIME + 1].tobytes() + self._states.tobytes()
                + self._contacts.tobytes())

    def load_snapshot(self, data: bytes) -> None:
        """Bus side: publish a ``snapshot`` of the physics side's seam into this one, as
        its physics would (the devices read it from here until the next)."""
        v = np.frombuffer(data, dtype=np.float64)
        ns = self._states.size
        self._h[_H_TIME] = v[0]
        self._write_block(self._state_seq, self._states, v[1:1 + ns].reshape(self._states.shape))
        self._write_block(self._contact_seq, self._contacts, v[1 + ns:])

    def snapshot_size(self) -> int:
        """Bytes of a ``snapshot``."""
        return 8 * (1 + self._states.size + self._contacts.size)

    def publish_command_values(self, slot: int, values) -> None:
        """Physics side of a pipelined lockstep: a command the bus side packed
        (``pack_command``), as if its bus had published it here."""
        h = self._h
        base = self._cmd_off + slot * (1 + _NC)
        seq = h[base]
        h[base] = seq + 1.0                                   # odd: being written
        _ROW.pack_into(self._mm, 8 * (base + 1), *values)
        h[base] = seq + 2.0

    # -- flags: bus side writes -----------------------------------------------------------
    def set_watchdog_expired(self, slot: int, expired: bool) -> None:
        self._flags[slot] = 1.0 if expired else 0.0

    def watchdog_expired(self, slot: int) -> bool:
        return bool(self._flags[slot])

    # -- life cycle -----------------------------------------------------------------------
    def unlink(self) -> None:
        """Remove the file now; both mappings stay valid. Done once the other side has
        attached, so that not even a kill -9 leaves the file behind."""
        self.path.unlink(missing_ok=True)
        self._owner = False

    def close(self) -> None:
        """Unmap; the creating side also removes the file."""
        self._cmd = self._states = self._contacts = self._flags = self._words = None
        self._h.release()
        self._mv.release()
        try:
            self._mm.close()
        except BufferError:   # a view still alive elsewhere: the mapping goes with it
            pass
        if self._owner:
            self.path.unlink(missing_ok=True)
            self._owner = False

    def __enter__(self) -> "SharedSeam":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
