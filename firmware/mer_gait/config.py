"""The firmware's own config file (TOML): device IDs, bus settings, gait and SISO gains.

``default_config.toml`` next to this module holds the defaults (the bench's default
12-legged robot) and documents every field; a user file only lists what it changes.
Every error names the file and the field. Angles may be written as numbers (rad) or as
``"pi/6"``-style strings (``[sign][number*]pi[/number]``).

The firmware is stand-alone, so this is a small reader of its own rather than the
bench's spec reader.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, replace
from importlib import resources
from pathlib import Path
from typing import Any

from .gait import GaitParams
from .errors import ConfigError

DEFAULT_CONFIG = "default_config.toml"
ON_DEAD_SERVO = ("walk_on", "stop")
_PI_EXPR = re.compile(r"^\s*([+-]?)\s*(\d+(?:\.\d*)?)?\s*\*?\s*pi\s*(?:/\s*(\d+(?:\.\d*)?))?\s*$")


def parse_angle(value: Any) -> float:
    """An angle in rad from a number or a ``"[-][a*]pi[/b]"`` string.

    Raises:
        ValueError: anything else.
    """
    if isinstance(value, bool):
        raise ValueError("must be a number or a 'pi/6'-style string")
    if isinstance(value, (int, float)):
        return float(value)
    if isinstance(value, str):
        m = _PI_EXPR.match(value)
        if m:
            sign = -1.0 if m.group(1) == "-" else 1.0
            num = float(m.group(2)) if m.group(2) else 1.0
            den = float(m.group(3)) if m.group(3) else 1.0
            if den == 0:
                raise ValueError("divides by zero")
            return sign * num * math.pi / den
    raise ValueError(f"must be a number or a 'pi/6'-style string, got {value!r}")


@dataclass(frozen=True)
class FirmwareConfig:
    """Everything the firmware needs besides the port. SI units.

    Attributes:
        yaw_ids, pitch_ids: servo IDs of ``yaw_k``/``pitch_k``, k = 0..N-2.
        shoulder_ids, lift_ids: servo IDs of module i's legs, ``[0L, 0R, 1L, 1R, ...]``.
        hub_id: ID of the foot-contact hub.
        contact_address, contact_size: where the hub's contact bitmask is (bytes).
        foot_bits: hub bit of each leg, same order as ``shoulder_ids``.
        models: expected Model Number per servo ID (checked at the ping); IDs not in
            it are not checked.
        baud: bus baud rate (bit/s).
        rate_hz: control rate (Hz).
        fast_sync_read: read present positions with Fast Sync Read instead of Sync Read.
        zero_raw: raw position of joint angle 0.
        zero_raw_of: per-ID exceptions to ``zero_raw`` (raw position of angle 0).
        reversed_ids: servos mounted with direction -1.
        profile_velocity: servo Profile Velocity (rad/s; 0 = the servo's maximum).
        profile_acceleration: servo Profile Acceleration (rad/s^2; 0 = unlimited).
        ease_s: time to move from the present pose into the gait's first posture (s).
        lift_position_gains: Position (P, I, D) Gain written to every lift servo at
            start-up, the control table's integers (addresses 84, 82, 80).
        period_s: T, gait period (s).
        gait: gait shape (A_b, A_p, A_leg, d, S_n, phi_lb, lift angle).
        siso_gain: p of the SISO law (rad).
        a_pitch_min, a_pitch_max: safe range of A_p (rad), applied in both modes.
        max_bus_failures: consecutive failed ticks before the firmware gives up.
        read_retries: tries again of a failed read within its tick.
        dead_after_ticks: failed ticks in a row before the silent devices are pinged.
        on_dead_servo: "walk_on" (without it) or "stop" (torque off, exit 6).
        reboot_latched: reboot a servo whose Shutdown switched its torque off.
        health_check: read every servo's Hardware Error Status once a period.
        bus_watchdog_s: each servo's Bus Watchdog (s, a multiple of 20 ms; 0 = off): a
            servo that hears no instruction packet for longer stops where it is.
        encoder_jump: a Present Position that moves this far (rad) off its motion in
            one tick is named an encoder slip (0 = no check).
        weak_ratio: a leg servo whose mean tracking error over a period is this many
            times its group's (shoulders, lifts) median is named weak (0 = no check).
        supply_sag: the servos' median Present Input Voltage under this fraction of the
            start-up value is named a supply sag (0 = no check).
    """

    yaw_ids: tuple[int, ...]
    pitch_ids: tuple[int, ...]
    shoulder_ids: tuple[int, ...]
    lift_ids: tuple[int, ...]
    hub_id: int
    contact_address: int
    contact_size: int
    foot_bits: tuple[int, ...]
    models: dict[int, int]
    baud: int
    rate_hz: float
    fast_sync_read: bool
    zero_raw: int
    zero_raw_of: dict[int, int]
    reversed_ids: frozenset[int]
    profile_velocity: float
    profile_acceleration: float
    ease_s: float
    lift_position_gains: tuple[int, int, int]
    period_s: float
    gait: GaitParams
    siso_gain: float
    a_pitch_min: float
    a_pitch_max: float
    max_bus_failures: int
    read_retries: int = 1
    dead_after_ticks: int = 5
    on_dead_servo: str = "walk_on"
    reboot_latched: bool = False
    health_check: bool = True
    bus_watchdog_s: float = 0.5
    encoder_jump: float = 0.2
    weak_ratio: float = 1.5
    supply_sag: float = 0.85
    source: str = field(default="<defaults>", compare=False)

    def zero_of(self, dxl_id: int) -> int:
        """Raw position of joint angle 0 of one servo."""
        return self.zero_raw_of.get(dxl_id, self.zero_raw)

    @property
    def n_pairs(self) -> int:
        return len(self.shoulder_ids) // 2

    @property
    def servo_ids(self) -> tuple[int, ...]:
        """Every servo ID, in the order yaw, pitch, shoulder, lift."""
        return self.yaw_ids + self.pitch_ids + self.shoulder_ids + self.lift_ids

    def joint_name(self, dxl_id: int) -> str:
        """The contract's joint name of a servo ID (``pitch_2``, ``lift_0_R``), or "hub"."""
        if dxl_id == self.hub_id:
            return "hub"
        for kind, ids, per_leg in (("yaw", self.yaw_ids, False), ("pitch", self.pitch_ids, False),
                                   ("shoulder", self.shoulder_ids, True),
                                   ("lift", self.lift_ids, True)):
            if dxl_id in ids:
                j = ids.index(dxl_id)
                return f"{kind}_{j // 2}_{'LR'[j % 2]}" if per_leg else f"{kind}_{j}"
        return "unknown"

    def with_overrides(self, **changes: Any) -> "FirmwareConfig":
        """A copy with top-level fields or gait fields (``gait_<name>``) replaced, re-checked."""
        gait_changes = {k[5:]: v for k, v in changes.items() if k.startswith("gait_")}
        top = {k: v for k, v in changes.items() if not k.startswith("gait_")}
        cfg = replace(self, gait=replace(self.gait, **gait_changes), **top)
        _check(cfg, "command line")
        return cfg


class _Table:
    """Typed access to one TOML table; unknown keys are errors."""

    def __init__(self, data: Any, source: str, name: str):
        if not isinstance(data, dict):
            raise ConfigError(f"{source}: {name}: must be a table")
        self.data, self.source, self.name = data, source, name
        self.used: set[str] = set()

    def fail(self, key: str, message: str) -> ConfigError:
        return ConfigError(f"{self.source}: {self.name}.{key}: {message}")

    def _value(self, key: str, default: Any) -> Any:
        self.used.add(key)
        return self.data.get(key, default)

    def number(self, key: str, default: float, lo: float, hi: float,
               lo_open: bool = False, angle: bool = False) -> float:
        v = self._value(key, default)
        try:
            x = parse_angle(v) if angle else _plain_number(v)
        except ValueError as e:
            raise self.fail(key, str(e)) from None
        if not math.isfinite(x) or x < lo or x > hi or (lo_open and x == lo):
            left = "(" if lo_open else "["
            raise self.fail(key, f"must be in {left}{lo:g}, {hi:g}], got {v!r}")
        return x

    def integer(self, key: str, default: int, lo: int, hi: int) -> int:
        v = self._value(key, default)
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.fail(key, f"must be an integer, got {v!r}")
        if not lo <= v <= hi:
            raise self.fail(key, f"must be in [{lo}, {hi}], got {v}")
        return v

    def boolean(self, key: str, default: bool) -> bool:
        v = self._value(key, default)
        if not isinstance(v, bool):
            raise self.fail(key, f"must be true or false, got {v!r}")
        return v

    def choice(self, key: str, default: str, choices: tuple[str, ...]) -> str:
        v = self._value(key, default)
        if v not in choices:
            raise self.fail(key, f"must be one of {', '.join(choices)}, got {v!r}")
        return v

    def ids(self, key: str, default: list[int]) -> tuple[int, ...]:
        v = self._value(key, default)
        if not isinstance(v, list) or any(isinstance(x, bool) or not isinstance(x, int)
                                          for x in v):
            raise self.fail(key, f"must be a list of integer IDs, got {v!r}")
        bad = [x for x in v if not 0 <= x <= 252]
        if bad:
            raise self.fail(key, f"ID {bad[0]} is outside 0..252")
        return tuple(v)

    def id_map(self, key: str, lo: int, hi: int) -> dict[int, int]:
        """A table ``{ "41" = value, ... }`` keyed by servo ID, of integers in [lo, hi]."""
        v = self._value(key, {})
        if not isinstance(v, dict):
            raise self.fail(key, f"must be a table of ID = integer, got {v!r}")
        out = {}
        for k, x in v.items():
            if not k.isdigit() or not 0 <= int(k) <= 252:
                raise self.fail(f"{key}.{k}", "key must be a servo ID 0..252")
            if isinstance(x, bool) or not isinstance(x, int) or not lo <= x <= hi:
                raise self.fail(f"{key}.{k}", f"must be an integer in [{lo}, {hi}], got {x!r}")
            out[int(k)] = x
        return out

    def finish(self) -> None:
        extra = sorted(set(self.data) - self.used)
        if extra:
            raise self.fail(extra[0], "unknown field")


def _plain_number(v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ValueError(f"must be a number, got {v!r}")
    return float(v)


def _merge(base: dict, user: dict) -> dict:
    out = dict(base)
    for k, v in user.items():
        out[k] = _merge(base[k], v) if isinstance(v, dict) and isinstance(base.get(k), dict) else v
    return out


def _read_toml(text: str, source: str) -> dict:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ConfigError(f"{source}: not valid TOML: {e}") from None


def load_config(path: str | Path | None = None) -> FirmwareConfig:
    """The defaults, overlaid with the user's file at ``path`` if given.

    Raises:
        ConfigError: unreadable file, bad TOML, unknown or invalid field (named).
    """
    defaults = _read_toml(resources.files(__package__).joinpath(DEFAULT_CONFIG).read_text(),
                          DEFAULT_CONFIG)
    if path is None:
        return _build(defaults, DEFAULT_CONFIG)
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read config: {e.strerror}") from None
    user = _read_toml(text, str(path))
    for k, v in user.items():
        if k not in defaults:
            raise ConfigError(f"{path}: {k}: unknown section")
        if not isinstance(v, dict):
            raise ConfigError(f"{path}: {k}: must be a table")
    return _build(_merge(defaults, user), str(path))


def _build(data: dict, source: str) -> FirmwareConfig:
    t = {name: _Table(data.get(name, {}), source, name)
         for name in ("ids", "hub", "bus", "servo", "gait", "siso", "faults")}
    ids, hub, bus, servo, gait, siso, faults = t.values()
    cfg = FirmwareConfig(
        yaw_ids=ids.ids("yaw", []),
        pitch_ids=ids.ids("pitch", []),
        shoulder_ids=ids.ids("shoulder", []),
        lift_ids=ids.ids("lift", []),
        hub_id=hub.integer("id", 200, 0, 252),
        contact_address=hub.integer("contact_address", 128, 0, 65535),
        contact_size=hub.integer("contact_size", 4, 1, 4),
        foot_bits=hub.ids("foot_bits", []),
        models=servo.id_map("models", 0, 0xFFFF),
        baud=bus.integer("baud", 1_000_000, 9600, 4_500_000),
        rate_hz=bus.number("rate_hz", 100.0, 0.0, 1000.0, lo_open=True),
        fast_sync_read=bus.boolean("fast_sync_read", True),
        zero_raw=servo.integer("zero_raw", 2048, 0, 4095),
        zero_raw_of=servo.id_map("zero_raw_of", 0, 4095),
        reversed_ids=frozenset(servo.ids("reversed", [])),
        profile_velocity=servo.number("profile_velocity", 8.0, 0.0, 100.0),
        profile_acceleration=servo.number("profile_acceleration", 200.0, 0.0, 10000.0),
        ease_s=servo.number("ease_s", 1.0, 0.0, 30.0),
        lift_position_gains=(servo.integer("lift_position_p", 1100, 0, 16383),
                             servo.integer("lift_position_i", 0, 0, 16383),
                             servo.integer("lift_position_d", 500, 0, 16383)),
        period_s=gait.number("period_s", 2.0, 0.0, 60.0, lo_open=True),
        gait=GaitParams(
            a_body=gait.number("a_body", math.pi / 6, 0.0, math.pi / 2, angle=True),
            a_pitch=gait.number("a_pitch", 0.0, 0.0, math.pi / 2, angle=True),
            a_leg=gait.number("a_leg", math.pi / 12, 0.0, math.pi / 2, angle=True),
            duty=gait.number("duty", 0.5, 0.0, 1.0, lo_open=True),
            spatial_period=gait.number("spatial_period", 1.0, 0.0, 10.0, lo_open=True),
            phase_lb=gait.number("phase_lb", 0.0, -2 * math.pi, 2 * math.pi, angle=True),
            lift_angle=gait.number("lift_angle", math.pi / 6, 0.0, math.pi / 2, angle=True),
            stance_lift=gait.number("stance_lift", 0.0, -math.pi / 6, 0.0, angle=True),
            touchdown_lead=gait.number("touchdown_lead", 0.0, 0.0, math.pi / 2, angle=True),
        ),
        siso_gain=siso.number("gain", 3.2, 0.0, 100.0),
        a_pitch_min=siso.number("a_pitch_min", 0.0, 0.0, math.pi / 2, angle=True),
        a_pitch_max=siso.number("a_pitch_max", math.pi / 4, 0.0, math.pi / 2, angle=True),
        max_bus_failures=bus.integer("max_failed_ticks", 50, 1, 1_000_000),
        read_retries=faults.integer("read_retries", 1, 0, 10),
        dead_after_ticks=faults.integer("dead_after_ticks", 5, 1, 1_000_000),
        on_dead_servo=faults.choice("on_dead_servo", "walk_on", ON_DEAD_SERVO),
        reboot_latched=faults.boolean("reboot_latched", False),
        health_check=faults.boolean("health_check", True),
        bus_watchdog_s=faults.number("bus_watchdog_s", 0.5, 0.0, 2.54),
        encoder_jump=faults.number("encoder_jump", 0.2, 0.0, math.pi, angle=True),
        weak_ratio=faults.number("weak_ratio", 1.5, 0.0, 100.0),
        supply_sag=faults.number("supply_sag", 0.85, 0.0, 1.0),
        source=source,
    )
    for table in t.values():
        table.finish()
    n = len(cfg.shoulder_ids) // 2
    cfg = replace(cfg, foot_bits=cfg.foot_bits or tuple(range(2 * n)),
                  gait=replace(cfg.gait, n_pairs=max(n, 2)))
    _check(cfg, source)
    return cfg


def _check(cfg: FirmwareConfig, source: str) -> None:
    """Cross-field rules, each error naming the field it blames."""
    n = len(cfg.shoulder_ids) // 2
    if len(cfg.shoulder_ids) < 4 or len(cfg.shoulder_ids) % 2:
        raise ConfigError(f"{source}: ids.shoulder: needs an even number (>= 4) of IDs, "
                          f"two per module, got {len(cfg.shoulder_ids)}")
    for key, ids, want in (("ids.lift", cfg.lift_ids, 2 * n), ("ids.yaw", cfg.yaw_ids, n - 1),
                           ("ids.pitch", cfg.pitch_ids, n - 1)):
        if len(ids) != want:
            raise ConfigError(f"{source}: {key}: needs {want} IDs for {n} modules, got {len(ids)}")
    seen: dict[int, str] = {}
    for key, ids in (("ids.yaw", cfg.yaw_ids), ("ids.pitch", cfg.pitch_ids),
                     ("ids.shoulder", cfg.shoulder_ids), ("ids.lift", cfg.lift_ids),
                     ("hub.id", (cfg.hub_id,))):
        for i in ids:
            if i in seen:
                raise ConfigError(f"{source}: {key}: ID {i} is also used in {seen[i]}")
            seen[i] = key
    if 2 * n > 8 * cfg.contact_size:
        raise ConfigError(f"{source}: hub.contact_size: {cfg.contact_size} bytes hold fewer "
                          f"than the {2 * n} foot bits")
    if len(cfg.foot_bits) != 2 * n:
        raise ConfigError(f"{source}: hub.foot_bits: needs {2 * n} bits for {n} modules, "
                          f"got {len(cfg.foot_bits)}")
    if len(set(cfg.foot_bits)) != len(cfg.foot_bits):
        dup = next(b for b in cfg.foot_bits if cfg.foot_bits.count(b) > 1)
        raise ConfigError(f"{source}: hub.foot_bits: bit {dup} is used twice")
    over = [b for b in cfg.foot_bits if b >= 8 * cfg.contact_size]
    if over:
        raise ConfigError(f"{source}: hub.foot_bits: bit {over[0]} is beyond the "
                          f"{cfg.contact_size}-byte contact mask")
    for key, table in (("servo.zero_raw_of", cfg.zero_raw_of), ("servo.models", cfg.models)):
        stray = sorted(set(table) - set(cfg.servo_ids))
        if stray:
            raise ConfigError(f"{source}: {key}.{stray[0]}: ID {stray[0]} is not a servo "
                              f"in ids.*")
    if cfg.a_pitch_min > cfg.a_pitch_max:
        raise ConfigError(f"{source}: siso.a_pitch_min: is above siso.a_pitch_max")
    if not cfg.a_pitch_min <= cfg.gait.a_pitch <= cfg.a_pitch_max:
        raise ConfigError(f"{source}: gait.a_pitch: {cfg.gait.a_pitch:.4g} rad is outside the "
                          f"safe range [{cfg.a_pitch_min:.4g}, {cfg.a_pitch_max:.4g}] (siso.*)")
    if not 0 < cfg.rate_hz <= 1000:
        raise ConfigError(f"{source}: bus.rate_hz: must be in (0, 1000], got {cfg.rate_hz}")
    if not 0 < cfg.gait.duty < 1:
        raise ConfigError(f"{source}: gait.duty: must be in (0, 1), got {cfg.gait.duty}")
    if not (math.isfinite(cfg.gait.spatial_period) and 0 < cfg.gait.spatial_period <= 10):
        raise ConfigError(f"{source}: gait.spatial_period: must be in (0, 10], got "
                          f"{cfg.gait.spatial_period:g}")
    units = cfg.bus_watchdog_s / 0.02
    if abs(units - round(units)) > 1e-6:
        raise ConfigError(f"{source}: faults.bus_watchdog_s: must be a multiple of 0.02 s "
                          f"(the servo's unit), got {cfg.bus_watchdog_s:g}")
    if 0 < cfg.bus_watchdog_s < 3 / cfg.rate_hz:
        raise ConfigError(f"{source}: faults.bus_watchdog_s: {cfg.bus_watchdog_s:g} s is under "
                          "three control ticks (every servo would stop)")
    if 0 < cfg.weak_ratio <= 1:
        raise ConfigError(f"{source}: faults.weak_ratio: must be 0 (off) or above 1, got "
                          f"{cfg.weak_ratio:g}")
    if cfg.period_s * cfg.rate_hz < 4:
        raise ConfigError(f"{source}: gait.period_s: {cfg.period_s} s is under 4 control ticks")
