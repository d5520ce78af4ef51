"""Faults on the wire and in the devices, applied where the bus runs.

The bench decides when a fault starts and ends (``bench.faults``); what it does to the
bytes and the devices happens here, in the bus's own process or the world's (whichever
serves the bus), so that a dropped reply is dropped on the wire the firmware listens to.
Each fault is a plain dict (it crosses the bus process's stdin as JSON), keyed by its
number ``n`` in the fault script:

- ``servo_dead``: the servo (and with ``downstream`` every device after it on the daisy
  chain, the bus spec's order) stops answering and loses power: torque off, limp. When
  the fault ends the power comes back: the device restarts as from a power cycle.
- ``hub_silent``: the contact hub stops answering.
- ``baud_stuck``: the listed devices (default: every servo) listen at ``baud`` only, as
  after a Baud Rate change the firmware does not know of.
- ``packet_drop`` / ``packet_truncate`` / ``packet_corrupt``: each transfer in
  ``direction`` ("to_servos", "to_host" or "both") is, with probability ``rate``, lost,
  cut short (a random number of its bytes kept) or given one flipped bit.
- ``reply_latency``: with probability ``rate`` a request's replies go out ``extra_ms``
  later.
- ``line_noise``: a burst of noise: every byte either way is flipped in one bit with
  probability ``byte_rate``, and garbage bytes reach the host between replies.
- ``contact_stuck``: hub bit ``foot`` reads ``value`` (0 or 1); ``contact_dropout``:
  it reads 0 with probability ``rate`` at each read.

Random choices come from one ``random.Random(seed)``: with the same traffic (a lockstep
run) the same packets are hit.
"""

from __future__ import annotations

import random
from collections import Counter
from dataclasses import replace
from typing import Any, Iterable

from .devices.contact_hub import ContactHubDevice
from .servo_io import ContactState

BUS_KINDS = frozenset(("servo_dead", "hub_silent", "baud_stuck", "packet_drop", "packet_truncate",
                       "packet_corrupt", "reply_latency", "line_noise", "contact_stuck",
                       "contact_dropout"))
TO_SERVOS, TO_HOST = "to_servos", "to_host"


class BusFaults:
    """The faults in force on one bus (see the module docstring).

    Args:
        devices: every device on the bus, in daisy-chain order (the bus spec's).
        engine: the ``BusEngine`` serving them (its silence and baud overrides).
        baud: the bus spec's baud, the line's speed when the transport does not say.
        seed: seeds the random choices.

    Attributes:
        counts: what the faults did so far, e.g. ``{"dropped_to_host": 12}``.
    """

    def __init__(self, devices: Iterable[Any], engine: Any, baud: int, seed: int = 0):
        self.devices = list(devices)
        self.engine = engine
        self.baud = baud
        self.rng = random.Random(seed)
        self.active: dict[int, dict[str, Any]] = {}
        self.counts: Counter[str] = Counter()
        self._hub_sources: dict[int, Any] = {}

    # -- start and end --------------------------------------------------------------------
    def apply(self, n: int, fault: dict[str, Any]) -> None:
        """Start fault ``n`` (a dict with ``kind`` and its parameters)."""
        if fault.get("kind") not in BUS_KINDS:
            raise ValueError(f"not a bus fault: {fault.get('kind')!r}")
        self.active[n] = dict(fault)
        kind = fault["kind"]
        if kind == "servo_dead":
            for d in self._dead_devices(fault):
                if hasattr(d, "power_off"):
                    d.power_off()
        self._refresh()

    def end(self, n: int) -> None:
        """End fault ``n`` (nothing if it is not in force)."""
        fault = self.active.pop(n, None)
        if fault is None:
            return
        if fault["kind"] == "servo_dead":
            still = {id(d) for f in self.active.values() if f["kind"] == "servo_dead"
                     for d in self._dead_devices(f)}
            for d in self._dead_devices(fault):
                if id(d) not in still:
                    d.reboot()          # power back: a power-on restart
        self._refresh()

    def _by_id(self, dev_id: int):
        for d in self.devices:
            if d.id == dev_id or getattr(d, "slot", "") == str(dev_id):
                return d
        return None

    def _dead_devices(self, fault: dict[str, Any]) -> list[Any]:
        d = self._by_id(fault["id"])
        if d is None:
            return []
        if not fault.get("downstream"):
            return [d]
        return self.devices[self.devices.index(d):]

    def _refresh(self) -> None:
        """Tell the engine who is silent and who listens at another baud; wrap the hub."""
        silent: set[Any] = set()
        bauds: dict[Any, int] = {}
        stuck: dict[int, int] = {}
        dropout: dict[int, float] = {}
        for f in self.active.values():
            kind = f["kind"]
            if kind == "servo_dead":
                silent.update(self._dead_devices(f))
            elif kind == "hub_silent":
                silent.update(d for d in self.devices if _is_hub(d))
            elif kind == "baud_stuck":
                ids = f.get("ids") or [d.id for d in self.devices if not _is_hub(d)]
                for i in ids:
                    d = self._by_id(i)
                    if d is not None:
                        bauds[d] = int(f["baud"])
            elif kind == "contact_stuck":
                stuck[int(f["foot"])] = int(f["value"])
            elif kind == "contact_dropout":
                dropout[int(f["foot"])] = float(f["rate"])
        self.engine.set_faults(silent=silent, bauds=bauds, line_baud=self.baud)
        for hub in (d for d in self.devices if _is_hub(d)):
            key = id(hub)
            if key not in self._hub_sources:
                self._hub_sources[key] = hub.state_source
            base = self._hub_sources[key]
            if stuck or dropout:
                hub.state_source = self._contact_filter(base, stuck, dropout)
            else:
                hub.state_source = base

    def _contact_filter(self, base, stuck: dict[int, int], dropout: dict[int, float]):
        set1 = sum(1 << k for k, v in stuck.items() if v)
        set0 = sum(1 << k for k, v in stuck.items() if not v)

        def source() -> ContactState:
            st = base() if base is not None else ContactState()
            mask = (st.mask & ~set0) | set1
            for k, rate in dropout.items():
                if mask >> k & 1 and self.rng.random() < rate:
                    mask &= ~(1 << k)
                    self.counts["contact_dropouts"] += 1
            return st if mask == st.mask else replace(st, mask=mask)
        return source

    # -- the wire ---------------------------------------------------------------------------
    def _line(self, direction: str) -> list[dict[str, Any]]:
        return [f for f in self.active.values()
                if f["kind"] in ("packet_drop", "packet_truncate", "packet_corrupt", "line_noise")
                and (f["kind"] == "line_noise" or f.get("direction", "both") in (direction, "both"))]

    def to_servos(self, data: bytes) -> bytes:
        """What the devices hear of ``data`` the firmware sent (b"": nothing)."""
        return self._hit(data, TO_SERVOS) if self.active else data

    def to_host(self, data: bytes) -> bytes:
        """What the firmware receives of one reply ``data`` (b"": nothing)."""
        return self._hit(data, TO_HOST) if self.active else data

    def reply_delay(self) -> float:
        """Extra delay (s) for the replies to the request just read."""
        extra = 0.0
        for f in self.active.values():
            if f["kind"] == "reply_latency" and self.rng.random() < float(f["rate"]):
                extra = max(extra, float(f["extra_ms"]) * 1e-3)
        if extra:
            self.counts["delayed"] += 1
        return extra

    def noise(self) -> bytes:
        """Garbage bytes a noisy line puts in front of the host now (b"" when quiet)."""
        for f in self.active.values():
            if f["kind"] == "line_noise" and self.rng.random() < 0.5:
                n = self.rng.randint(1, 8)
                self.counts["noise_bytes"] += n
                return bytes(self.rng.getrandbits(8) for _ in range(n))
        return b""

    def _hit(self, data: bytes, direction: str) -> bytes:
        rng = self.rng
        for f in self._line(direction):
            kind = f["kind"]
            if kind == "line_noise":
                rate = float(f.get("byte_rate", 0.01))
                out = bytearray(data)
                flipped = 0
                for i in range(len(out)):
                    if rng.random() < rate:
                        out[i] ^= 1 << rng.randrange(8)
                        flipped += 1
                if flipped:
                    self.counts[f"noise_{direction}"] += 1
                    data = bytes(out)
                continue
            if not data or rng.random() >= float(f["rate"]):
                continue
            if kind == "packet_drop":
                self.counts[f"dropped_{direction}"] += 1
                return b""
            if kind == "packet_truncate":
                self.counts[f"truncated_{direction}"] += 1
                data = data[:rng.randrange(len(data))]
            else:
                self.counts[f"corrupted_{direction}"] += 1
                out = bytearray(data)
                out[rng.randrange(len(out))] ^= 1 << rng.randrange(8)
                data = bytes(out)
        return data


def _is_hub(d: Any) -> bool:
    return isinstance(d, ContactHubDevice)
