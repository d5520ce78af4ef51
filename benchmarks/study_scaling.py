"""How a study scales on this machine: trials per hour with 1 and 2 workers, and the
per-trial overhead (set-up to tear-down) as a share of a 3-cycle trial.

The same small study (N = 6 on flat ground, open loop, the firmware's default T = 2 s,
3 cycles, ``--trials`` seeded trials) runs in each configuration of ``--configs``
(launcher:workers, in that order), each in a fresh directory, through
``bench.study.runner.run_study`` as ``merbench study`` does. The launcher is how each
trial's ``merbench run`` starts (``bench.study.launch``): ``exec``, a fresh interpreter,
or ``fork``, forked from a server that imported the bench once.

- trials/hour: trials finished over the study's wall time, per configuration.
- overhead: a trial's wall time (its ``merbench run`` process, start to exit) less the
  wall time of the 3 gait periods it exists for, i.e. Python and pybullet start-up, world and bus set-up,
  the firmware's ping, ease-in and torque-off, the run's plots and tear-down. Medians
  over trials, per 1-worker configuration (no contention between trials), so that the
  two launchers are compared side by side in the same run.

    .venv/bin/python benchmarks/study_scaling.py --trials 4
    .venv/bin/python benchmarks/study_scaling.py --configs exec:1,fork:1   # launchers only

Real time: about 4 x 11 s + 4 x 11 s / 2 of wall time at the defaults. On a machine
shared with other jobs the figures are noisy; the ratio is taken side by side.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

SPEC = """
[study]
title = "scaling"
trials = {trials}
cycles = {cycles}

[base]
robot = "mer_n6_point"
terrain = "flat"
mode = "open"
a_p = 0
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--trials", type=int, default=4, help="trials per configuration (default 4)")
    ap.add_argument("--cycles", type=int, default=3, help="gait cycles a trial (default 3)")
    ap.add_argument("--configs", default="exec:1,fork:1,fork:2",
                    help="launcher:workers to compare, run in this order "
                         "(default exec:1,fork:1,fork:2)")
    args = ap.parse_args(argv)

    import pandas as pd

    from bench.study.launch import LAUNCHERS
    from bench.study.runner import run_study
    from bench.study.spec import parse_study
    from bench.study.trial import firmware_default_period
    from firmware_bridge.specfile import SpecReader

    spec = parse_study(SpecReader.from_text(SPEC.format(trials=args.trials, cycles=args.cycles),
                                            "scaling.toml"), "scaling")
    period = firmware_default_period()
    gait_s = args.cycles * period
    configs = []
    for c in args.configs.split(","):
        launcher, _, w = c.partition(":")
        if launcher not in LAUNCHERS or not w.isdigit() or int(w) < 1:
            ap.error(f"--configs: {c!r} is not launcher:workers (launcher one of {LAUNCHERS})")
        configs.append((launcher, int(w)))
    rows, parts = [], {}
    with tempfile.TemporaryDirectory(prefix="study-scaling-") as tmp:
        for n, (launcher, w) in enumerate(configs):
            out = Path(tmp) / f"{n}-{launcher}-w{w}"
            load0 = os.getloadavg()[0]
            t0 = time.monotonic()
            res = run_study(spec, out, workers=w, progress=False, launcher=launcher)
            wall = time.monotonic() - t0
            df = pd.read_csv(out / "trials.csv")
            trial_wall = float(df["wall_time_s"].median())
            if w == 1:
                parts[launcher] = pd.DataFrame([breakdown(out / r["run_dir"], r["wall_time_s"],
                                                          gait_s)
                                                for _, r in df.iterrows()]).median()
            rows.append({"config": f"{launcher}:{w}", "launcher": launcher, "workers": w,
                         "trials": res.ran, "failed_attempts": res.failed_attempts,
                         "wall_s": wall, "per_hour": 3600 * res.ran / wall,
                         "trial_wall_s": trial_wall, "load": (load0 + os.getloadavg()[0]) / 2,
                         "cm_per_cycle": float(df["cm_per_cycle"].median())})
    from bench.study.trial import default_clock

    print(f"study_scaling: {args.trials} trials a configuration, {args.cycles} cycles of "
          f"T = {period:g} s ({gait_s:g} s of gait a trial), clock {default_clock() or 'wall'}; "
          "machine shared: figures are noisy")
    print(f"{'config':>7} {'trials':>6} {'failed':>6} {'wall s':>7} {'trials/h':>9} "
          f"{'trial s (median)':>16} {'cm/cycle':>8} {'load':>5}")
    for r in rows:
        print(f"{r['config']:>7} {r['trials']:>6} {r['failed_attempts']:>6} {r['wall_s']:>7.1f} "
              f"{r['per_hour']:>9.0f} {r['trial_wall_s']:>16.2f} {r['cm_per_cycle']:>8.1f} "
              f"{r['load']:>5.1f}")
    for r in rows:
        base = next((b for b in rows if b["workers"] == 1 and b["launcher"] == r["launcher"]),
                    None)
        if r["workers"] != 1 and base is not None:
            print(f"speed-up {r['config']} over {base['config']}: "
                  f"{r['per_hour'] / base['per_hour']:.2f} x (target 1.8 x)")
    for launcher, p in parts.items():
        one = next(r for r in rows if r["workers"] == 1 and r["launcher"] == launcher)
        overhead = one["trial_wall_s"] - p["gait (the trial itself)"]
        print(f"per-trial overhead ({launcher}, 1 worker): {overhead:.2f} s of a "
              f"{one['trial_wall_s']:.2f} s trial = {100 * overhead / one['trial_wall_s']:.0f} % "
              f"(target under 5 %)")
    if parts:
        print("where it goes (s, medians): " + "  ".join(f"{k:>8}" for k in parts))
        for k in next(iter(parts.values())).index:
            print(f"  {k:<46} " + "  ".join(f"{p[k]:8.2f}" for p in parts.values()))
    return 0


def breakdown(rd: Path, wall: float, gait_s: float) -> dict:
    """A trial's wall time split at the run directory's own marks: meta.json is written
    once the world and bus are built, the loop's wall time is in summary.json, the
    firmware's first commanded motion is in servos.csv, and truth.csv maps sim time to
    the loop's wall time (so the split holds on any clock)."""
    import json

    import numpy as np
    import pandas as pd

    from bench.study.trial import firmware_default

    summary = json.loads((rd / "summary.json").read_text())
    end = max(p.stat().st_mtime for p in rd.iterdir())
    start = end - wall
    setup = (rd / "meta.json").stat().st_mtime - start
    loop = summary["wall_time_s"]
    truth = pd.read_csv(rd / "truth.csv", usecols=["sim_time", "wall_time"])
    if truth["wall_time"].notna().all():
        w = lambda t: float(np.interp(t, truth["sim_time"], truth["wall_time"]))  # noqa: E731
    else:  # lockstep logs no wall time: spread the loop's wall time evenly over sim time
        rate = loop / summary["sim_time_s"]
        w = lambda t: t * rate  # noqa: E731
    servos = pd.read_csv(rd / "servos.csv", usecols=lambda c: c == "sim_time" or c.endswith("_goal"))
    g = servos.drop(columns="sim_time").to_numpy()
    moved = (abs(g - g[0]) > 1e-3).any(axis=1).nonzero()[0]
    t_motion = float(servos["sim_time"].iloc[moved[0]]) if len(moved) else 0.0
    g0 = t_motion + firmware_default("servo", "ease_s")
    return {"python, pybullet, world and bus set-up": setup,
            "firmware start-up (ping, config, torque on)": w(t_motion),
            "firmware ease-in": w(g0) - w(t_motion),
            "gait (the trial itself)": w(g0 + gait_s) - w(g0),
            "firmware shutdown (torque off), stop": loop - w(g0 + gait_s),
            "summary, exit": wall - setup - loop}


if __name__ == "__main__":
    sys.exit(main())
