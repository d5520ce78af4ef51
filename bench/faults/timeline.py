"""The fault script played against a run: each fault started and ended on its trigger.

``FaultTimeline.poll()`` runs at the run loop's poll cadence (every 50 ms of sim time
under ``--clock lockstep``, of wall time under the wall clocks): a fault whose trigger
has come is applied there, and ended once its ``duration_s`` has passed. Where it acts:

- on the bus (``firmware_bridge.bus_faults``: dead servos, packet faults, the hub,
  contact bits), through the rig's bus, in whichever process serves it;
- on the servos' physics (``bench.servo_model.ServoBank``): a Hardware Error set as the
  servo sets it (its Shutdown bits switch torque off, latched until a REBOOT), a
  weakened joint (its torque caps cut), an encoder offset, a supply sag (every servo:
  slower and weaker, Present Input Voltage lower, and Input Voltage Error below the
  model's Min Voltage Limit);
- on the mocap (``bench.mocap.recorder``): markers occluded or swapped, the MAVLink
  stream silent.

A ``servo_error`` with no ``duration_s`` happens once (the servo latches it); with one,
the condition persists that long: a servo rebooted meanwhile detects it again.

Every start is a ``fault`` event and every end a ``fault_end`` event in
``events.jsonl``; ``summary()`` lists them for ``summary.json``. Random triggers (and an
``at_s`` start within its ``window_s``) draw from ``numpy.random.default_rng([seed, n])``, so under lockstep the same seed gives
the same faults at the same virtual times.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from firmware_bridge.control_table import load_table
from firmware_bridge.errors import MerbenchError

from .spec import ERRORS, Fault, FaultScript
from .mocap_faults import MocapFaults

Emit = Callable[..., None]


@dataclass
class _Occurrence:
    fault: Fault
    index: int
    t_start: float
    t_end: float | None


class FaultTimeline:
    """Plays ``script`` on one run.

    Args:
        script: the checked fault script (``spec.check_against``).
        seed: the random triggers' seed (the script's own, else the run's).
        world: the run's ``World`` (its ``bank``, ``servo_ids``, ``contact_state``).
        bus: the rig's bus (``apply_fault(n, dict)``, ``end_fault(n)``).
        emit: ``emit(kind, **fields)``, the run's event log.
        distance: forward distance of the head so far, m.
        mocap: the run's ``MocapRecorder`` (its ``faults``), or None without mocap.
        models: the model name of each servo, world order (for voltage limits).
    """

    def __init__(self, script: FaultScript, seed: int, world: Any, bus: Any, emit: Emit,
                 distance: Callable[[], float], mocap: Any = None, models: tuple[str, ...] = ()):
        self.script, self.world, self.bus, self.emit = script, world, bus, emit
        self.distance, self.mocap = distance, mocap
        self.seed = seed if script.seed is None else script.seed
        self._slot = {sid: k for k, sid in enumerate(world.servo_ids)}
        self._rngs = {f.n: np.random.default_rng([self.seed, f.n]) for f in script.faults}
        self._next: dict[int, float | None] = {}
        self._count: dict[int, int] = {f.n: 0 for f in script.faults}
        self.active: list[_Occurrence] = []
        self.done: list[_Occurrence] = []
        self._touchdowns0: int | None = None
        self._min_volts = [_min_voltage(m) for m in models] if models else []
        self._at: dict[int, float] = {}        # at_s faults: their start, window drawn
        for f in script.faults:
            if f.trigger == "rate_hz":
                self._next[f.n] = float(self._rngs[f.n].exponential(1.0 / f.value))
            elif f.trigger == "at_s":
                self._at[f.n] = f.value + (float(self._rngs[f.n].uniform(0.0, f.window_s))
                                           if f.window_s > 0 else 0.0)
        if mocap is not None:
            mocap.faults = MocapFaults()

    # -- the clock of faults -------------------------------------------------------------
    def _cycles(self) -> int:
        st = self.world.contact_state()
        n = st.touchdowns[0] if st.touchdowns else 0
        if self._touchdowns0 is None:
            self._touchdowns0 = n
        return n - self._touchdowns0

    def poll(self) -> None:
        """Start the faults whose trigger came, end those whose time is up."""
        t = self.world.time
        for occ in list(self.active):
            if occ.t_end is not None and t >= occ.t_end:
                self._end(occ, t)
            elif occ.fault.kind == "servo_error" and occ.t_end is not None:
                self._servo_error(occ.fault)       # the condition persists
        cycles = self._cycles()
        for f in self.script.faults:
            if self._due(f, t, cycles):
                self._start(f, t)

    def _due(self, f: Fault, t: float, cycles: int) -> bool:
        if any(o.fault.n == f.n for o in self.active):
            return False
        if f.trigger == "rate_hz":
            nxt = self._next.get(f.n)
            return nxt is not None and t >= nxt
        if self._count[f.n]:
            return False                              # a triggered fault happens once
        if f.trigger == "at_s":
            return t >= self._at[f.n]
        if f.trigger == "at_distance_cm":
            return 100 * self.distance() >= f.value
        return cycles >= f.value

    def _start(self, f: Fault, t: float) -> None:
        k = self._count[f.n]
        self._count[f.n] = k + 1
        end = t + f.duration_s if f.duration_s is not None else None
        occ = _Occurrence(f, k, t, end)
        self.active.append(occ)
        self.emit("fault", n=f.n, fault=f.kind, occurrence=k, trigger=f.trigger,
                  until_s=None if end is None else round(end, 6), **f.params)
        self._act(f, on=True)
        if f.kind == "servo_error" and f.duration_s is None:
            # a one-off error: the servo latched it, nothing is left to end
            self.active.remove(occ)
            occ.t_end = t
            self.done.append(occ)

    def _end(self, occ: _Occurrence, t: float) -> None:
        f = occ.fault
        self.active.remove(occ)
        occ.t_end = t
        self.done.append(occ)
        self._act(f, on=False)
        self.emit("fault_end", n=f.n, fault=f.kind, occurrence=occ.index)
        if f.trigger == "rate_hz":
            self._next[f.n] = t + float(self._rngs[f.n].exponential(1.0 / f.value))

    # -- what each kind does --------------------------------------------------------------
    def _act(self, f: Fault, on: bool) -> None:
        place = f.acts_on
        if place == "bus":
            if on:
                self.bus.apply_fault(f.n, {"kind": f.kind, **f.params})
            else:
                self.bus.end_fault(f.n)
        elif place == "servo":
            self._servo(f, on)
        elif self.mocap is not None and self.mocap.faults is not None:
            self.mocap.faults.set(f.n, f.kind, f.params.get("markers", ()), on,
                                  self.mocap.markers.names)

    def _servo(self, f: Fault, on: bool) -> None:
        bank = self.world.bank
        if f.kind == "servo_error":
            if on:
                self._servo_error(f)
        elif f.kind == "servo_weak":
            bank.set_fault_state(self._slot[f.params["id"]],
                                 strength=f.params["torque_fraction"] if on else 1.0)
        elif f.kind == "encoder_offset":
            bank.set_fault_state(self._slot[f.params["id"]],
                                 encoder_offset=math.radians(f.params["offset_deg"]) if on else 0.0)
        elif f.kind == "supply_sag":
            frac = f.params["fraction"] if on else 1.0
            for k in range(bank.n):
                bank.set_fault_state(k, supply=frac)
                if on and self._min_volts and bank._volt0[k] * frac < self._min_volts[k]:
                    bank.inject_error(k, int(ERRORS["input_voltage"]))

    def _servo_error(self, f: Fault) -> None:
        self.world.bank.inject_error(self._slot[f.params["id"]], int(ERRORS[f.params["error"]]))

    # -- the end ------------------------------------------------------------------------
    def close(self) -> None:
        """End what is still in force (the run is over): the events say so."""
        for occ in list(self.active):
            self.active.remove(occ)
            occ.t_end = self.world.time
            self.done.append(occ)
            self.emit("fault_end", n=occ.fault.n, fault=occ.fault.kind,
                      occurrence=occ.index, at="end of run")

    def summary(self, bus_counts: dict[str, int] | None = None) -> dict[str, Any]:
        """The faults as applied, in start order, for ``summary.json``."""
        occ = sorted(self.done + self.active, key=lambda o: (o.t_start, o.fault.n))
        return {
            "script": self.script.source, "seed": self.seed,
            "applied": [{"n": o.fault.n, "fault": o.fault.kind, "occurrence": o.index,
                         "t_start_s": round(o.t_start, 4),
                         "t_end_s": None if o.t_end is None else round(o.t_end, 4),
                         **o.fault.params} for o in occ],
            "bus": dict(bus_counts or {}),
        }


def _min_voltage(model: str) -> float:
    """The model's Min Voltage Limit at its default, V (below it: Input Voltage Error)."""
    try:
        spec = load_table(model)
    except MerbenchError:      # a model without a table has no such limit
        return 0.0
    if not spec.has("Min Voltage Limit"):
        return 0.0
    it = spec.item("Min Voltage Limit")
    return spec.to_si("Min Voltage Limit", it.default)
