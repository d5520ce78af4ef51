"""One trial of a study: a full ``merbench run`` of the reference firmware, and its row.

A trial is (condition, index). Its seed is ``study.seed + index``, so trial k starts
from the same seeded random pose in every condition on the same robot and terrain (the
conditions are compared on common starts; no seed is ever chosen by hand). The start is
drawn by the bench's own ``random_start`` and passed to ``merbench run --start`` so that
the table knows it before the run, and the free length kept ahead of it follows the
protocol: 60 cm for a distance stop, otherwise 1.5 times the stride bound (4 l a cycle:
the bench's robots beat it on flat ground) times the cycles, but never more than 3/4 of
what the field leaves (so that x stays random).

The firmware gets every gait parameter on its command line (``--firmware-args``);
``merbench run`` passes them to ``python -m firmware.mer_gait``. The trial's row is read
from the run's ``summary.json``, ``meta.json`` and logs; nothing is measured twice.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
import time
from dataclasses import asdict, dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import MerbenchError

from .launch import Child
from .spec import NO_FAULT, Condition, StudySpec, fault_path

D60_M = 0.60
# firmware flag of each condition field (docs/firmware.md)
FIRMWARE_FLAGS = {"a_b": "--ab", "a_p": "--ap", "a_leg": "--aleg", "period": "--period",
                  "s_n": "--sn"}
START_MARGIN_M = 0.05


@dataclass(frozen=True)
class Trial:
    """One trial: its condition, index within the condition and seed."""

    study: str
    condition: Condition
    index: int
    seed: int
    stop: str
    cycles: int
    distance_m: float
    max_time_s: float
    ahead_m: float | None = None
    clock: str | None = None          # "lockstep" when merbench run offers it
    rt_priority: int | None = None    # None: merbench run's default
    pin: bool = True                  # False: --no-pin (several trials share the CPUs)
    launcher: str = "fork"            # bench.study.launch: forked from a warm server, or exec
    firmware: str | None = None       # a firmware command instead of the reference one

    @property
    def key(self) -> tuple[str, int]:
        return (self.condition.key, self.index)

    def run_dir(self, out: Path) -> Path:
        return out / "runs" / self.condition.slug / f"trial-{self.index:03d}"

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Trial":
        d = dict(d)
        d["condition"] = Condition(**d["condition"])
        return cls(**d)


def trials_of(spec: StudySpec, clock: str | None = None, rt_priority: int | None = None,
              pin: bool = True, launcher: str = "fork",
              firmware: str | None = None) -> list[Trial]:
    """Every trial of a study, condition by condition."""
    return [Trial(spec.name, c, k, spec.seed + k, spec.stop, spec.cycles, spec.distance_m,
                  spec.max_time_s, spec.ahead_m, clock, rt_priority, pin, launcher, firmware)
            for c in spec.conditions for k in range(spec.trials)]


@lru_cache(maxsize=None)
def _robot(name: str):
    from bench.robot import load_robot
    return load_robot(name)


@lru_cache(maxsize=None)
def _terrain(name: str):
    from bench.terrain import load_terrain
    return load_terrain(name)


def start_pose(trial: Trial) -> tuple[float, float, float]:
    """The trial's seeded random start (x, y, yaw) in m, m, rad (``random_start``)."""
    from bench.world import random_start

    robot, field = _robot(trial.condition.robot), _terrain(trial.condition.terrain)
    room = field.length - robot.body_length - 2 * START_MARGIN_M
    if trial.stop == "distance":
        ahead = trial.distance_m
    elif trial.ahead_m is not None:
        ahead = trial.ahead_m
    else:
        ahead = min(1.5 * 4 * robot.leg_length * trial.cycles, 0.75 * max(room, 0.0))
    p = random_start(robot, field, np.random.default_rng(trial.seed), ahead=ahead,
                     margin=START_MARGIN_M)
    return (round(p.x, 6), round(p.y, 6), round(p.yaw, 6))


@lru_cache(maxsize=None)
def firmware_default(table: str, key: str) -> float:
    """A number from the reference firmware's default config (e.g. gait.period_s)."""
    from importlib import resources

    from firmware_bridge.specfile import tomllib

    text = resources.files("firmware.mer_gait").joinpath("default_config.toml").read_text()
    return float(tomllib.loads(text)[table][key])


def firmware_default_period() -> float:
    """The reference firmware's default gait period T (s)."""
    return firmware_default("gait", "period_s")


@lru_cache(maxsize=None)
def merbench_run_options() -> frozenset[str]:
    """The option strings ``merbench run`` offers (so ``--clock`` is used once it exists)."""
    from bench.cli import build_parser

    parser = build_parser("run")
    sub = next(a for a in parser._actions if a.dest == "command")
    return frozenset(o for a in sub.choices["run"]._actions for o in a.option_strings)


@lru_cache(maxsize=None)
def firmware_options() -> frozenset[str]:
    """The option strings of the reference firmware's command line."""
    out = subprocess.run([sys.executable, "-m", "firmware.mer_gait", "--help"],
                         capture_output=True, text=True, timeout=60)
    return frozenset(w.strip("[],") for w in out.stdout.split() if w.startswith(("--", "[--")))


def default_clock() -> str | None:
    """``lockstep`` when ``merbench run --clock`` knows it, else None (the wall clock)."""
    if "--clock" not in merbench_run_options():
        return None
    try:
        from bench.run.clock import CLOCKS
    except ImportError:
        return None
    return "lockstep" if "lockstep" in CLOCKS else None


def check_firmware_supports(conditions) -> None:
    """Fail in one line when a condition sets a parameter the firmware has no flag for,
    or names a robot the firmware cannot be configured for.

    The firmware's built-in config is the 12-legged robot's; any other robot needs the
    config ``merbench run`` writes from its spec (``bench.firmware_config``). Without
    it a longer robot would answer every ping and walk with some joints never driven.
    """
    have = firmware_options()
    try:
        import bench.firmware_config  # noqa: F401
        configurable = True
    except ImportError:
        configurable = False
    for c in conditions:
        if not configurable and c.robot != "mer_n6_point":
            raise MerbenchError(f"condition {c.key}: robot: this merbench runs the reference "
                                "firmware with its built-in config, the 12-legged robot's "
                                "(mer_n6_point) only")
        for f, flag in FIRMWARE_FLAGS.items():
            if getattr(c, f) is not None and flag not in have:
                raise MerbenchError(f"condition {c.key}: {f}: the reference firmware has no "
                                    f"{flag} option (python -m firmware.mer_gait --help)")


def _fmt(v: float) -> str:
    return repr(round(float(v), 9))


def run_argv(trial: Trial, run_dir: Path) -> list[str]:
    """The ``merbench run`` command line of a trial."""
    c = trial.condition
    x, y, yaw = start_pose(trial)
    fw = [f"{FIRMWARE_FLAGS[f]} {_fmt(getattr(c, f))}" for f in FIRMWARE_FLAGS
          if getattr(c, f) is not None]
    if trial.stop == "cycles":
        fw.append(f"--cycles {trial.cycles}")
    if c.firmware_args:
        fw.append(c.firmware_args)
    argv = [sys.executable, "-m", "bench.cli", "run", "--robot", c.robot, "--terrain", c.terrain,
            "--seed", str(trial.seed), "--start", f"{x!r},{y!r},{yaw!r}", "--mode", c.mode,
            f"--firmware-args={' '.join(fw)}", "--duration", _fmt(trial.max_time_s),
            "--distance", _fmt(trial.distance_m if trial.stop == "distance" else 0),
            "--out", str(run_dir), "--quiet", "--no-mocap"]
    if "--no-plots" in merbench_run_options():  # the study draws its own figures
        argv.append("--no-plots")
    if trial.rt_priority is not None:
        argv += ["--rt-priority", str(trial.rt_priority)]
    if not trial.pin:
        argv.append("--no-pin")
    if trial.clock:
        argv += ["--clock", trial.clock]
    if c.fault not in (None, NO_FAULT):
        argv += ["--faults", str(fault_path(c.fault))]
    if trial.firmware:
        argv += ["--firmware", trial.firmware]
    return argv


_LIVE: set[Child] = set()
_LIVE_LOCK = threading.Lock()


def interrupt_all(sig: int = signal.SIGINT) -> None:
    """Signal every trial this process is running (SIGINT: each stops cleanly and
    leaves a run directory flagged interrupted)."""
    with _LIVE_LOCK:
        procs = list(_LIVE)
    for p in procs:
        if p.poll() is None:
            p.signal(sig)


def run_trial(trial_d: dict[str, Any], out: str) -> dict[str, Any]:
    """Run one trial (a ``merbench run`` child process, ``bench.study.launch``) and
    return its result.

    Takes and returns plain dicts so it can run in a pool worker or a Ray task. The
    trial's run directory is made fresh (what an interrupted attempt left is removed).

    Returns:
        ``{"row": {...}, "cycles": [{...}, ...]}`` for a finished run, or
        ``{"error": "...", "key": ...}`` when it did not finish.
    """
    trial = Trial.from_dict(trial_d)
    out_p = Path(out)
    rd = trial.run_dir(out_p)
    if rd.exists():
        shutil.rmtree(rd)
    rd.parent.mkdir(parents=True, exist_ok=True)
    argv = run_argv(trial, rd)
    t0 = time.monotonic()
    # Own session: a Ctrl-C meant for the study is passed on by the study itself, so
    # every trial stops cleanly and in one place.
    proc = Child(argv, trial.launcher)
    with _LIVE_LOCK:
        _LIVE.add(proc)
    try:
        proc.wait()
    except BaseException:
        _stop(proc)
        raise
    finally:
        with _LIVE_LOCK:
            _LIVE.discard(proc)
        output = proc.output()
    wall = time.monotonic() - t0
    key = list(trial.key)
    try:
        summary = json.loads((rd / "summary.json").read_text())
        meta = json.loads((rd / "meta.json").read_text())
    except (OSError, ValueError):
        last = output.strip().splitlines()[-1:] or [""]
        return {"error": f"exit {proc.returncode}, no summary: {last[0]}", "key": key,
                "interrupted": proc.returncode in (130, -signal.SIGINT),
                "bad_input": proc.returncode == BAD_INPUT}
    # under a fault a firmware's crash is what is measured; the bench's is not
    failed_stops = FAULT_FAILED_STOPS if trial.condition.fault is not None else FAILED_STOPS
    if summary.get("status") != "completed" or summary.get("stop_reason") in failed_stops:
        why = summary.get("firmware_exit") or summary.get("stop_reason")
        last = _last_line(rd / "firmware.log")
        return {"error": f"exit {proc.returncode}, run {summary.get('status')}: {why}"
                         + (f" ({last})" if last else ""), "key": key,
                "run_dir": os.path.relpath(rd, out_p),
                "interrupted": summary.get("stop_reason") == "interrupted"}
    row, cycles = trial_row(trial, rd, summary, meta, proc.returncode, wall, out_p)
    return {"row": row, "cycles": cycles}


def run_trial_retrying(trial_d: dict[str, Any], out: str, retries: int = 0) -> dict[str, Any]:
    """``run_trial``, attempted up to ``1 + retries`` times while its run fails (a run
    that stops as in ``FAILED_STOPS`` measured the bench, not the robot: on the wall
    clock a loaded machine can make a firmware's start-up ping time out). Every failed
    attempt is returned in ``"failed_attempts"``, so the study logs it; a run that
    finishes is never repeated, whatever it measured.
    """
    failed = []
    for _ in range(retries + 1):
        r = run_trial(trial_d, out)
        if "row" in r or r.get("interrupted") or r.get("bad_input"):
            break
        failed.append(r)
    r["failed_attempts"] = failed
    return r


def _stop(proc: Child) -> None:
    """SIGINT a trial's run (it then leaves a directory flagged interrupted), SIGKILL
    after a grace period."""
    if proc.poll() is None:
        proc.signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.signal(signal.SIGKILL)
            proc.wait()


def _last_line(path: Path) -> str:
    try:
        lines = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return ""
    return lines[-1][:200] if lines else ""


BAD_INPUT = 2   # merbench run's exit code for a refused command line: never retried
# a run that stopped like this measured the bench, not the robot: no row, run it again
FAILED_STOPS = ("firmware crashed", "error", "interrupted")
FAULT_FAILED_STOPS = ("error", "interrupted")
STOP_REASONS = {"firmware exited": "cycles", "distance": "distance", "terrain edge": "edge",
                "duration": "time"}


def trial_row(trial: Trial, rd: Path, summary: dict, meta: dict, exit_code: int, wall: float,
              out: Path) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """The table row of a finished trial and its per-cycle rows."""
    c = trial.condition
    robot = _robot(c.robot)
    start = meta["start"]
    period = c.period or firmware_default_period()
    t_d60, cyc = _from_logs(rd, start["yaw"], summary, period, robot.body_length,
                            trial.cycles if trial.stop == "cycles" else None)
    # speed over the whole commanded periods (the summary's period is estimated from
    # the log, and a short run estimates it poorly); the summary's when none is whole
    if cyc:
        cmc = float(np.mean([x["stride_cm"] for x in cyc]))
        cm_per_cycle, bl_per_cycle = round(cmc, 3), round(cmc / 100 / robot.body_length, 4)
    else:
        cm_per_cycle, bl_per_cycle = summary.get("cm_per_cycle"), summary.get("bl_per_cycle")
    rel = os.path.relpath(rd, out)
    row = {
        "study": trial.study, "condition": c.key, "robot": c.robot, "n_pairs": robot.n_pairs,
        "foot": robot.foot_type, "terrain": c.terrain, "mode": c.mode,
        "a_b": c.a_b, "a_p": c.a_p, "a_leg": c.a_leg, "s_n": c.s_n, "period_s": c.period,
        "trial": trial.index, "seed": trial.seed,
        "start_x_m": start["x"], "start_y_m": start["y"], "start_yaw_rad": start["yaw"],
        "distance_cm": round(100 * summary["distance_m"], 3),
        "cm_per_cycle": cm_per_cycle, "bl_per_cycle": bl_per_cycle,
        "t_d60_s": t_d60, "duty_factor": summary.get("duty_factor"),
        "cycles": summary.get("cycles"), "gait_period_s": summary.get("gait_period_s"),
        "stop_reason": STOP_REASONS.get(summary["stop_reason"], summary["stop_reason"]),
        "exit_code": exit_code, "sim_time_s": summary.get("sim_time_s"),
        "wall_time_s": round(wall, 3), "run_dir": rel,
    }
    if c.fault is not None:
        row.update(fault=c.fault, **fault_columns(rd, summary))
    for cy in cyc:
        cy.update(condition=c.key, trial=trial.index)
    return row, cyc


def _from_logs(rd: Path, yaw0: float, summary: dict, period: float, body_length: float,
               max_cycles: int | None = None):
    """T_D=60 (s from the firmware's first commanded motion to 60 cm forward; None when
    not reached) and the stride (cm) and end displacement (cm, BL) of each whole gait
    cycle before the stop.

    The cycles follow the firmware's own schedule: its gait starts ``servo.ease_s``
    after its first commanded motion (the ease-in), one period T after another. (Counting
    whole periods back from the stop would take in the firmware's shutdown, when the
    robot stands still.)
    """
    import pandas as pd

    from bench import analysis

    truth = pd.read_csv(rd / "truth.csv", usecols=["sim_time", "head_x", "head_y"])
    t = truth["sim_time"].to_numpy()
    if len(t) < 2:
        return None, []
    fwd = analysis.forward_displacement(truth[["head_x", "head_y"]].to_numpy(), yaw0)
    # the first commanded motion of any joint (at A_b = 0 the yaw joints never move)
    servos = pd.read_csv(rd / "servos.csv", usecols=lambda c: c == "sim_time" or c.endswith("_goal"))
    goals = servos.drop(columns="sim_time").to_numpy()
    moved = np.flatnonzero((np.abs(goals - goals[0]) > 1e-3).any(axis=1))
    if not len(moved):
        return None, []
    t_motion = float(servos["sim_time"].iloc[moved[0]])
    t_d60 = None
    hit = np.flatnonzero(fwd >= D60_M)
    if len(hit):
        t_d60 = round(float(t[hit[0]]) - t_motion, 3)
    t_stop = float((summary.get("gait_window_s") or [t[-1], t[-1]])[1])
    g0 = t_motion + firmware_default("servo", "ease_s")
    n = int(math.floor((t_stop - g0) / period + 0.02)) if t_stop > g0 else 0
    if max_cycles is not None:   # the firmware ran this many; then it shut down
        n = min(n, max_cycles)
    cycles = []
    d0 = float(np.interp(g0, t, fwd))
    for k in range(n):
        a, b = g0 + k * period, min(g0 + (k + 1) * period, t_stop)
        da, db = float(np.interp(a, t, fwd)), float(np.interp(b, t, fwd))
        cycles.append({"cycle": k + 1, "t_end_s": round(b, 4), "stride_cm": round(100 * (db - da), 3),
                       "displacement_cm": round(100 * (db - d0), 3),
                       "displacement_bl": round((db - d0) / body_length, 4)})
    return t_d60, cycles


# a line of a firmware's log that says it saw something wrong (the reference firmware's
# "mer_gait: fault: ..." and "mer_gait: error: ..."; most programs say one of these)
DETECTED = re.compile(r"(?i)\bfault\b|\berror:")


def fault_columns(rd: Path, summary: dict) -> dict[str, Any]:
    """A fault trial's own columns (docs/faults.md): whether the firmware kept running or
    stopped with every torque off (survived), and whether its log said so (detected) in
    what it printed after the first fault began."""
    applied = (summary.get("faults") or {}).get("applied") or []
    code = summary.get("firmware_exit_code")
    torque_on = summary.get("torque_on_at_end") or []
    try:
        log = (rd / "firmware.log").read_bytes()
    except OSError:
        log = b""
    log = log[_log_offset_at_first_fault(rd):].decode(errors="replace")
    return {
        "fault_start_s": applied[0]["t_start_s"] if applied else None,
        "firmware_exit_code": code, "torque_on_at_end": len(torque_on),
        "kept_running": code == 0 and summary.get("stop_reason") != "error",
        "survived": not torque_on and summary.get("stop_reason") != "error",
        "detected": bool(DETECTED.search(log)),
    }


def _log_offset_at_first_fault(rd: Path) -> int:
    """The firmware log's size, bytes, when the run's first fault began (its event's
    ``firmware_log_bytes``); 0 when the events do not say (no fault, or no log)."""
    try:
        with open(rd / "events.jsonl") as f:
            for line in f:
                if '"kind": "fault"' in line:
                    return int(json.loads(line).get("firmware_log_bytes") or 0)
    except (OSError, ValueError):
        pass
    return 0

