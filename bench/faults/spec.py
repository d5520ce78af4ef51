"""The fault script (TOML): which faults, when each starts, how long it lasts.

::

    seed = 7                      # optional: the random choices (default: the run's seed)

    [[fault]]
    kind = "servo_dead"           # what fails (FAULT_KINDS, docs/faults.md)
    id = 23                       # its target: a servo ID (or joint = "pitch_2")
    at_s = 5.0                    # when: at_s | at_distance_cm | at_cycle | rate_hz
    window_s = 2.0                # optional, with at_s: at a seeded moment of [5, 7) s
    duration_s = 3.0              # how long (omitted: to the end of the run)

One trigger a fault: ``at_s`` (sim time, s), ``at_distance_cm`` (forward distance of
the head), ``at_cycle`` (the n-th touchdown of foot 0 since the start: one a gait cycle)
or ``rate_hz`` (at random, a Poisson process of that rate in sim time, seeded; each
occurrence lasts ``duration_s``, which is then required). With ``at_s``, ``window_s``
draws the start uniformly from [at_s, at_s + window_s) (seeded: a study's trials then hit
the gait at different phases). Every error names the file and
the field in one line (``SpecError``), like every spec of the project.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from firmware_bridge.errors import SpecError
from firmware_bridge.specfile import SpecReader
from firmware_bridge.servo_io import HardwareError

TRIGGERS = ("at_s", "at_distance_cm", "at_cycle", "rate_hz")
DIRECTIONS = ("to_servos", "to_host", "both")
ERRORS = {"overload": HardwareError.OVERLOAD, "overheating": HardwareError.OVERHEATING,
          "input_voltage": HardwareError.INPUT_VOLTAGE,
          "electrical_shock": HardwareError.ELECTRICAL_SHOCK,
          "motor_encoder": HardwareError.MOTOR_ENCODER}
BAUDS = (9600, 57600, 115200, 1_000_000, 2_000_000, 3_000_000, 4_000_000, 4_500_000)

# kind -> where it acts: "bus" (firmware_bridge.bus_faults), "servo" (the servo physics),
# "mocap" (the emulated OptiTrack and its stream)
FAULT_KINDS = {
    "servo_dead": "bus", "servo_error": "servo", "servo_weak": "servo",
    "encoder_offset": "servo", "supply_sag": "servo",
    "packet_drop": "bus", "packet_truncate": "bus", "packet_corrupt": "bus",
    "reply_latency": "bus", "line_noise": "bus", "baud_stuck": "bus",
    "contact_stuck": "bus", "contact_dropout": "bus", "hub_silent": "bus",
    "markers_occluded": "mocap", "markers_swapped": "mocap", "mavlink_lost": "mocap",
    "natnet_lost": "mocap",
}
SERVO_TARGET = ("servo_dead", "servo_error", "servo_weak", "encoder_offset")


@dataclass(frozen=True)
class Fault:
    """One fault of the script. ``params`` are the kind's own fields (SI units but for
    the names' suffixes: ``_ms``, ``_deg``, ``_cm``); ``where`` is its place in the
    file (``fault[2]``), for messages and events."""

    n: int
    kind: str
    trigger: str                   # one of TRIGGERS
    value: float                   # the trigger's value (s, cm, cycle, Hz)
    duration_s: float | None       # None: to the end of the run
    params: dict[str, Any] = field(default_factory=dict)
    where: str = ""
    window_s: float = 0.0          # with at_s: the start drawn from [value, value + window_s)

    @property
    def acts_on(self) -> str:
        return FAULT_KINDS[self.kind]

    def describe(self) -> str:
        """A short label, e.g. ``servo_dead id=23``."""
        bits = [f"{k}={v}" for k, v in self.params.items()]
        return " ".join([self.kind, *bits])


@dataclass(frozen=True)
class FaultScript:
    faults: tuple[Fault, ...]
    seed: int | None = None
    source: str = ""


def load_faults(path: str | Path) -> FaultScript:
    """Read and check a fault script (see the module docstring).

    Raises:
        SpecError: one line naming the file and the field.
    """
    return parse_faults(SpecReader.from_file(path))


def parse_faults(r: SpecReader) -> FaultScript:
    seed = r.int("seed", lo=0) if r.has("seed") else None
    if not r.has("fault"):
        raise r.fail("fault", "is required (one [[fault]] table a fault)")
    faults = []
    for n, t in enumerate(r.tables("fault")):
        faults.append(_fault(n, t))
    r.finish()
    return FaultScript(tuple(faults), seed, r.source)


def _fault(n: int, t: SpecReader) -> Fault:
    kind = t.str("kind", choices=FAULT_KINDS)
    given = [k for k in TRIGGERS if t.has(k)]
    if len(given) != 1:
        raise t.fail("at_s", f"give exactly one of {', '.join(TRIGGERS)}"
                     + (f" (got {', '.join(given)})" if given else ""))
    trig = given[0]
    if trig == "at_cycle":
        value = float(t.int(trig, lo=0, hi=100000))
    elif trig == "rate_hz":
        value = t.float(trig, lo=0.0, hi=1000.0, lo_open=True)
    else:
        value = t.float(trig, lo=0.0, hi=1e6)
    duration = t.float("duration_s", lo=0.0, hi=1e6, lo_open=True) if t.has("duration_s") else None
    if trig == "rate_hz" and duration is None:
        raise t.fail("duration_s", "is required with rate_hz (each occurrence lasts it)")
    window = 0.0
    if t.has("window_s"):
        if trig != "at_s":
            raise t.fail("window_s", "goes with at_s only")
        window = t.float("window_s", lo=0.0, hi=1e6)
    params = _params(kind, t)
    t.finish()
    return Fault(n, kind, trig, value, duration, params, t.prefix, window)


def _params(kind: str, t: SpecReader) -> dict[str, Any]:
    p: dict[str, Any] = {}
    if kind in SERVO_TARGET:
        if t.has("id") == t.has("joint"):
            raise t.fail("id", "give the servo's id or its joint (one of them)")
        if t.has("id"):
            p["id"] = t.int("id", lo=0, hi=252)
        else:
            p["joint"] = t.str("joint")
    if kind == "servo_dead":
        p["downstream"] = t.bool("downstream", default=False)
    elif kind == "servo_error":
        p["error"] = t.str("error", choices=ERRORS)
    elif kind == "servo_weak":
        p["torque_fraction"] = t.float("torque_fraction", lo=0.0, hi=1.0)
    elif kind == "encoder_offset":
        p["offset_deg"] = t.float("offset_deg", lo=-360.0, hi=360.0)
    elif kind == "supply_sag":
        p["fraction"] = t.float("fraction", lo=0.0, hi=1.0, lo_open=True)
    elif kind in ("packet_drop", "packet_truncate", "packet_corrupt"):
        p["direction"] = t.str("direction", default="both", choices=DIRECTIONS)
        p["rate"] = t.float("rate", lo=0.0, hi=1.0)
    elif kind == "reply_latency":
        p["rate"] = t.float("rate", default=1.0, lo=0.0, hi=1.0)
        p["extra_ms"] = t.float("extra_ms", lo=0.0, hi=10000.0, lo_open=True)
    elif kind == "line_noise":
        p["byte_rate"] = t.float("byte_rate", default=0.01, lo=0.0, hi=1.0, lo_open=True)
    elif kind == "baud_stuck":
        baud = t.int("baud")
        if baud not in BAUDS:
            raise t.fail("baud", f"must be an X-series baud ({', '.join(map(str, BAUDS))}), got {baud}")
        p["baud"] = baud
        ids = t.list("ids", default=[])
        for i, v in enumerate(ids):
            if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 252:
                raise t.fail(f"ids[{i}]", f"must be an ID from 0 to 252, got {v!r}")
        if ids:
            p["ids"] = list(ids)
    elif kind in ("contact_stuck", "contact_dropout"):
        p["foot"] = t.int("foot", lo=0, hi=31)
        if kind == "contact_stuck":
            p["value"] = t.int("value", lo=0, hi=1)
        else:
            p["rate"] = t.float("rate", lo=0.0, hi=1.0)
    elif kind in ("markers_occluded", "markers_swapped"):
        names = t.list("markers", default=[])
        for i, v in enumerate(names):
            if not isinstance(v, str) or not v:
                raise t.fail(f"markers[{i}]", f"must be a marker name, got {v!r}")
        if kind == "markers_swapped" and len(names) != 2:
            raise t.fail("markers", f"must name two markers to swap, got {len(names)}")
        p["markers"] = list(names)
    return p


def check_against(script: FaultScript, robot: Any, marker_names: tuple[str, ...] = ()) -> FaultScript:
    """Resolve and check the targets on this robot: a joint becomes its servo ID; an ID
    the robot lacks, a foot bit it has no foot on or an unknown marker is an error.

    Raises:
        SpecError: naming the file and the field.
    """
    ids = {s.id: s.joint for s in robot.servos}
    by_joint = {s.joint: s.id for s in robot.servos}
    bits = {f.hub_bit for f in robot.feet}
    out = []
    for f in script.faults:
        p = dict(f.params)
        where = f"{script.source}: {f.where}"
        if "joint" in p:
            if p["joint"] not in by_joint:
                raise SpecError(f"{where}.joint: {robot.name} has no joint {p['joint']!r}")
            p = {"id": by_joint[p.pop("joint")], **p}
        if "id" in p and p["id"] not in ids:
            raise SpecError(f"{where}.id: {robot.name} has no servo with ID {p['id']}")
        for i, sid in enumerate(p.get("ids", ())):
            if sid not in ids and sid != robot.hub_id:
                raise SpecError(f"{where}.ids[{i}]: {robot.name} has no device with ID {sid}")
        if "foot" in p and p["foot"] not in bits:
            raise SpecError(f"{where}.foot: {robot.name} has no foot on hub bit {p['foot']}")
        if marker_names:
            for i, m in enumerate(p.get("markers", ())):
                if m not in marker_names:
                    raise SpecError(f"{where}.markers[{i}]: no marker {m!r} "
                                    f"(the robot's: {', '.join(marker_names[:4])}, ...)")
        out.append(Fault(f.n, f.kind, f.trigger, f.value, f.duration_s, p, f.where, f.window_s))
    return FaultScript(tuple(out), script.seed, script.source)
