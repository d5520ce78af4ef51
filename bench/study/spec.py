"""The study spec (TOML): conditions x trials, the paper's protocol, figures and results.

A study is a base condition, optional explicit ``[[condition]]`` overrides and a
``[sweep]`` whose lists are crossed with them; every condition then runs ``trials``
seeded trials. Angles are numbers (rad) or strings like ``"pi/9"`` or ``"2*pi/9"``.
Every error names the file and the field, in one line (``SpecError``)::

    studies/fig3c4.toml: sweep.a_b[2]: must be an angle (rad, or like "pi/9"), got 'pi/x'

Spec layout (all tables optional except ``[study]``)::

    [study]      title, paper, trials (10), seed (0), stop ("cycles" | "distance"),
                 cycles (3), distance_cm (60), max_time_s (120), ahead_cm, include
    [base]       robot, terrain, mode, a_b, a_p, a_leg, s_n, period   (the defaults)
    [[condition]] any of the [base] fields, one table a condition
    [sweep]      any of the [base] fields, each a list: crossed with the conditions
                 (a field a condition sets itself is not swept for it)
    [[figure]]   kind = "errorbar" | "cdf" | "profile" | "bars", x, y, series, ...
    [[result]]   kind = "argmax" | "saturation" | "min_spread" | "beats" | "spread", ...
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from firmware_bridge.errors import MerbenchError, SpecError
from firmware_bridge.specfile import SpecReader

MODES = ("open", "siso")
STOPS = ("cycles", "distance")
FIGURE_KINDS = ("errorbar", "cdf", "profile", "bars")
RESULT_KINDS = ("argmax", "saturation", "min_spread", "beats", "spread")
# condition fields a figure or result may group or sweep by
CONDITION_FIELDS = ("robot", "terrain", "mode", "a_b", "a_p", "a_leg", "s_n", "period",
                    "fault", "firmware_args")
NO_FAULT = "none"    # the fault condition of a clean baseline
ANGLE_FIELDS = ("a_b", "a_p", "a_leg")
# a_b = "best": the paper's feasible optimum min(A_SC, A_b*) from geometric mechanics
BEST = "best"


def parse_angle(v: Any) -> float:
    """An angle in rad from a finite number, a number written as text, or a string like
    ``"pi/9"``, ``"2*pi/9"``, ``"-pi"`` (the reference firmware's own angle syntax).

    Raises:
        ValueError: anything else.
    """
    from firmware.mer_gait.config import parse_angle as firmware_angle

    if isinstance(v, (int, float)) and not isinstance(v, bool) and not math.isfinite(v):
        raise ValueError(v)
    try:
        return firmware_angle(v)
    except ValueError:
        if isinstance(v, str):
            return float(v)
        raise


def angle_label(a: float) -> str:
    """``π/9``-style label of an angle when it is a simple fraction of π, else decimals."""
    if abs(a) < 1e-12:
        return "0"
    for d in range(1, 49):
        k = a / math.pi * d
        if abs(k - round(k)) < 1e-6 and round(k) != 0:
            k = int(round(k))
            num = {1: "π", -1: "−π"}.get(k, f"{k}π".replace("-", "−"))
            return num if d == 1 else f"{num}/{d}"
    return f"{a:.3f}"


@dataclass(frozen=True)
class Condition:
    """One experimental condition. Angles in rad, period in s; ``s_n`` None: the
    firmware's default (1)."""

    robot: str = "mer_n6_point"
    terrain: str = "flat"
    mode: str = "open"
    a_b: float | None = None
    a_p: float | None = None
    a_leg: float | None = None
    s_n: float | None = None
    period: float | None = None
    fault: str | None = None            # a fault script of studies/faults/ ("none": clean)
    firmware_args: str | None = None    # more arguments for the reference firmware

    @property
    def key(self) -> str:
        """A stable, readable id: the fields that are set, e.g.
        ``mer_n6_point/flat/open/a_b=0.5236``."""
        parts = [self.robot, self.terrain, self.mode]
        for f in ("a_b", "a_p", "a_leg", "s_n", "period"):
            v = getattr(self, f)
            if v is not None:
                parts.append(f"{f}={v:.4f}")
        if self.fault is not None:
            parts.append(f"fault={self.fault}")
        if self.firmware_args:
            parts.append(f"fw={self.firmware_args}")
        return "/".join(parts)

    @property
    def slug(self) -> str:
        """The key as one path component (for the trials' run directories)."""
        return re.sub(r"[^A-Za-z0-9_.=-]+", "_", self.key.replace("/", "__"))


@dataclass(frozen=True)
class FigureSpec:
    kind: str
    x: str | None = None          # condition field on the x axis (errorbar; bars: None
                                  # is one bar a condition)
    y: str = "cm_per_cycle"       # table column
    series: str | None = None     # condition field, one line per value
    normalize: str | None = None  # cdf: "open_a_p0" (v/v_open)
    prediction: bool = False      # errorbar: draw the geometric-mechanics prediction
    title: str = ""
    name: str = ""                # file stem


@dataclass(frozen=True)
class ResultSpec:
    kind: str
    claim: str                    # the paper's result, in words
    params: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class StudySpec:
    name: str
    title: str
    paper: str
    trials: int
    seed: int
    stop: str                     # "cycles" or "distance"
    cycles: int
    distance_m: float
    max_time_s: float
    ahead_m: float | None         # free length kept ahead of a random start (None: auto)
    conditions: tuple[Condition, ...]
    figures: tuple[FigureSpec, ...] = ()
    results: tuple[ResultSpec, ...] = ()
    include: tuple[str, ...] = ()  # a study of studies (``paper``)
    source: str = ""

    @property
    def n_trials(self) -> int:
        return self.trials * len(self.conditions)


def _condition_value(r: SpecReader, key: str, v: Any, where: str) -> Any:
    if key == "a_b" and v == BEST:
        return BEST
    if key in ANGLE_FIELDS:
        try:
            return parse_angle(v)
        except ValueError:
            raise SpecError(f"{r.source}: {where}: must be an angle (rad, or like \"pi/9\"), "
                            f"got {v!r}") from None
    if key == "mode":
        if v not in MODES:
            raise SpecError(f"{r.source}: {where}: must be one of {', '.join(MODES)}; got {v!r}")
        return v
    if key in ("robot", "terrain"):
        if not isinstance(v, str) or not v:
            raise SpecError(f"{r.source}: {where}: must be a name, got {v!r}")
        return v
    if key == "fault":
        if v != NO_FAULT and v not in fault_suite():
            raise SpecError(f"{r.source}: {where}: must be {NO_FAULT!r} or a fault script of "
                            f"studies/faults/ ({', '.join(fault_suite())}); got {v!r}")
        return v
    if key == "firmware_args":
        if not isinstance(v, str):
            raise SpecError(f"{r.source}: {where}: must be a string, got {v!r}")
        return v
    if key in ("s_n", "period"):
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v <= 0:
            raise SpecError(f"{r.source}: {where}: must be a number greater than 0, got {v!r}")
        return float(v)
    raise SpecError(f"{r.source}: {where}: unknown field")


def _condition_fields(r: SpecReader) -> dict[str, Any]:
    out = {}
    for key in r.data:
        if key not in CONDITION_FIELDS:
            raise r.fail(key, "unknown field")
        out[key] = _condition_value(r, key, r.data[key], r.where(key))
    return out


def _check_condition(source: str, where: str, c: Condition) -> None:
    """Values that parse but cannot be run: unknown robot or terrain, a negative amplitude."""
    from bench.robot import load_robot
    from bench.terrain import load_terrain

    for f in ANGLE_FIELDS:
        v = getattr(c, f)
        if v is not None and not 0 <= v <= math.pi / 2 + 1e-9:
            raise SpecError(f"{source}: {where}.{f}: must be from 0 to pi/2 rad, got {v:g}")
    try:
        load_robot(c.robot)
    except MerbenchError as e:
        raise SpecError(f"{source}: {where}.robot: {e}") from None
    try:
        load_terrain(c.terrain)
    except MerbenchError as e:
        raise SpecError(f"{source}: {where}.terrain: {e}") from None


def _resolve_best(source: str, c: Condition) -> Condition:
    if c.a_b != BEST:
        return c
    from . import prediction

    p = prediction.predict(c.robot, c.a_leg, c.s_n)
    if p is None:
        raise SpecError(f"{source}: condition {c.robot}: a_b = \"best\" needs the "
                        "geometric-mechanics module (bench.geometric_mechanics)")
    return replace(c, a_b=float(p.a_b_best))


def parse_study(r: SpecReader, name: str, resolve: bool = True) -> StudySpec:
    """A study from its TOML reader. ``resolve`` False leaves ``a_b = "best"`` unresolved
    and skips the robot/terrain checks (enough to name and count a study: ``--list``)."""
    st = r.table("study")
    title = st.str("title", default=name)
    paper = st.str("paper", default="")
    include = tuple(st.list("include", default=[]))
    for i, inc in enumerate(include):
        if not isinstance(inc, str):
            raise st.fail(f"include[{i}]", f"must be a study name, got {inc!r}")
    trials = st.int("trials", default=10, lo=1, hi=10000)
    seed = st.int("seed", default=0, lo=0)
    stop = st.str("stop", default="cycles", choices=STOPS)
    cycles = st.int("cycles", default=3, lo=1, hi=1000)
    distance_m = st.float("distance_cm", default=60.0, lo=0, lo_open=True) / 100
    max_time_s = st.float("max_time_s", default=120.0, lo=0, lo_open=True)
    ahead = st.float("ahead_cm", default=-1.0)
    ahead_m = None if ahead < 0 else ahead / 100
    st.finish()

    base = Condition(**_condition_fields(r.table("base", default={})))
    explicit = [_condition_fields(t) for t in r.tables("condition", default=[])]
    sw = r.table("sweep", default={})
    axes: list[tuple[str, list]] = []
    for key, values in sw.data.items():
        if key not in CONDITION_FIELDS:
            raise sw.fail(key, "unknown field")
        if not isinstance(values, list) or not values:
            raise sw.fail(key, f"must be a non-empty list, got {values!r}")
        axes.append((key, [_condition_value(sw, key, v, f"{sw.where(key)}[{i}]")
                           for i, v in enumerate(values)]))
    conds: list[Condition] = []
    for ex in explicit or [{}]:
        for combo in itertools.product(*(vals for _, vals in axes)):
            # an explicit condition's own fields win over the sweep's
            c = replace(base, **{**{k: v for (k, _), v in zip(axes, combo)}, **ex})
            if c not in conds:
                conds.append(c)
    if resolve:
        conds = [_resolve_best(r.source, c) for c in conds]
    if include or not resolve:
        conds = conds if not include else []
    else:
        for i, c in enumerate(conds):
            _check_condition(r.source, f"condition {c.key}" if explicit or axes else "base", c)

    figures = []
    for t in r.tables("figure", default=[]):
        kind = t.str("kind", choices=FIGURE_KINDS)
        fs = FigureSpec(
            kind=kind,
            x=_field_name(t, "x", required=kind == "errorbar"),
            y=t.str("y", default="cm_per_cycle", choices=METRICS),
            series=_field_name(t, "series", required=False),
            normalize=t.str("normalize", default="", choices=("", "open_a_p0")) or None,
            prediction=t.bool("prediction", default=False),
            title=t.str("title", default=""),
            name=t.str("name", default=""))
        t.finish()
        figures.append(replace(fs, name=fs.name or f"{kind}_{fs.y}" + (f"_vs_{fs.x}" if fs.x else "")))
    results = []
    for t in r.tables("result", default=[]):
        kind = t.str("kind", choices=RESULT_KINDS)
        claim = t.str("claim")
        params = {k: v for k, v in t.data.items() if k not in ("kind", "claim")}
        for k, v in params.items():
            if k in ("x", "series", "over") and v not in CONDITION_FIELDS:
                raise t.fail(k, f"must be one of {', '.join(CONDITION_FIELDS)}; got {v!r}")
            if k == "paper" and v == "gm":
                continue
            if k == "where" and not isinstance(v, dict):
                raise t.fail(k, f"must be a table of condition fields, got {v!r}")
            if k in ("paper", "tolerance", "lo", "hi", "target", "max_spread", "plateau"):
                try:
                    params[k] = parse_angle(v)
                except ValueError:
                    raise t.fail(k, f"must be a number or an angle, got {v!r}") from None
        results.append(ResultSpec(kind, claim, params))
    r.finish()
    return StudySpec(name=name, title=title, paper=paper, trials=trials, seed=seed, stop=stop,
                     cycles=cycles, distance_m=distance_m, max_time_s=max_time_s,
                     ahead_m=ahead_m, conditions=tuple(conds), figures=tuple(figures),
                     results=tuple(results), include=include, source=r.source)


# per-trial table columns a figure may plot
METRICS = ("cm_per_cycle", "bl_per_cycle", "t_d60_s", "distance_cm", "duty_factor")


def _field_name(t: SpecReader, key: str, required: bool) -> str | None:
    if not t.has(key):
        if required:
            raise t.fail(key, "is required")
        t._used.add(key)
        return None
    return t.str(key, choices=CONDITION_FIELDS)


def studies_dir() -> Path:
    """The folder of shipped study specs (``studies/``)."""
    from importlib import resources

    return Path(str(resources.files("studies")))


def fault_suite() -> list[str]:
    """The fault scripts a study condition may name (``studies/faults/*.toml``)."""
    return sorted(p.stem for p in (studies_dir() / "faults").glob("*.toml"))


def fault_path(name: str) -> Path:
    return studies_dir() / "faults" / f"{name}.toml"


def study_names() -> list[str]:
    return sorted(p.stem for p in studies_dir().glob("*.toml"))


def load_study(name_or_path: str | Path, resolve: bool = True) -> StudySpec:
    """A study by shipped name (``fig3c4``, ``paper``) or by path to a ``.toml`` file.

    Raises:
        SpecError: unknown name, unreadable file, or a field that fails validation.
    """
    s = str(name_or_path)
    p = Path(s)
    if p.suffix != ".toml" and "/" not in s:
        p = studies_dir() / f"{s}.toml"
        if not p.exists():
            raise SpecError(f"unknown study {s!r}: not a .toml file, and not one of "
                            f"{', '.join(study_names())}")
    spec = parse_study(SpecReader.from_file(p), p.stem, resolve)
    for i, inc in enumerate(spec.include):
        if inc == spec.name or inc not in study_names():
            raise SpecError(f"{spec.source}: study.include[{i}]: not a shipped study: {inc!r}")
    return spec
