"""End-to-end confirmation of docs/fidelity.md: ``merbench run`` with the reference
firmware over the bus, per row and seed (``--clock lockstep`` by default: the
firmware's time is the simulator's, so a loaded machine changes no figure), measured as the trial measures.

The paper's protocol as ``bench.trial`` applies it: 3 gait periods (the firmware's
``--cycles 3``), 60 cm, or the terrain's edge. Speed is the head's forward travel from
the firmware's first gait tick (the yaw goals first move at the ease-in, the gait
starts ``ease_s`` = 1 s later; read from ``servos.csv``) to the stop, over the periods
elapsed, from ``truth.csv``.

    .venv/bin/python benchmarks/fidelity_e2e.py --seeds 3 --out runs/fidelity_e2e
    .venv/bin/python benchmarks/fidelity_e2e.py p6_flat_open p6_flat_ab_pi3

A row of 3 seeds takes about a minute of wall time on an idle machine.
"""

from __future__ import annotations

import argparse
import json
import shlex
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

ROWS = {  # name: merbench run arguments
    "p6_flat_open": "--terrain flat --mode open",
    "cleg_flat_open": "--robot mer_n5_cleg --terrain flat --mode open",
    "cleg_rg017_open": "--robot mer_n5_cleg --terrain rg017 --mode open",
    "cleg_rg032_open": "--robot mer_n5_cleg --terrain rg032 --mode open",
    "p6_rg032_siso": "--terrain rg032 --mode siso",
    "p6_rg032_ap0": "--terrain rg032 --mode open",
    "p6_rg032_ap2pi9": "--terrain rg032 --mode open --ap",
    "p6_rg017_siso": "--terrain rg017 --mode siso",
    # flat-ground geometry: a wider body wave, inside and beyond A_SC (1.096 rad)
    "p6_flat_ab_pi3": "--terrain flat --mode open --ab pi/3",
    "p6_flat_ab_5pi12": "--terrain flat --mode open --ab 5*pi/12",
}
EASE_S = 1.0
PERIOD_S = 2.0


def measure(run: Path, body_length: float) -> dict:
    """The trial's figures from one run directory."""
    s = json.loads((run / "summary.json").read_text())
    tr = pd.read_csv(run / "truth.csv")
    sv = pd.read_csv(run / "servos.csv")
    goal, t = sv["yaw_0_goal"].to_numpy(), sv["sim_time"].to_numpy()
    moved = np.flatnonzero(np.abs(goal - goal[0]) > 1e-3)
    if not len(moved):
        return {"run": run.name, "stop": s.get("stop_reason"), "bl_per_cycle": float("nan")}
    t_gait = t[moved[0]] + EASE_S
    t_end = float(tr.sim_time.iloc[-1])
    if s.get("stop_reason") in ("distance", "terrain edge"):
        t_end = min(t_end, float(s.get("sim_time_s", t_end)))
    t_end = min(t_end, t_gait + 3 * PERIOD_S)
    x = np.interp([t_gait, t_end], tr.sim_time, tr.head_x)
    y = np.interp([t_gait, t_end], tr.sim_time, tr.head_y)
    cycles = (t_end - t_gait) / PERIOD_S
    cm = 100 * (x[1] - x[0]) / cycles if cycles > 0 else float("nan")
    return {"run": run.name, "stop": s.get("stop_reason"), "cycles": round(cycles, 2),
            "cm_per_cycle": cm, "bl_per_cycle": cm / 100 / body_length,
            "lateral_cm": 100 * (y[1] - y[0]), "duty": s.get("duty_factor"),
            "overruns": s.get("overruns")}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rows", nargs="*", default=list(ROWS), help=f"rows (default all: {', '.join(ROWS)})")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--out", default="runs/fidelity_e2e")
    ap.add_argument("--clock", default="lockstep", help="merbench run --clock (default lockstep)")
    ap.add_argument("--merbench", default=str(Path(sys.executable).with_name("merbench")))
    args = ap.parse_args(argv)
    from bench.robot import load_robot

    out = Path(args.out)
    print(f"{'row':18} {'seed':>4} {'stop':>14} {'cycles':>6} {'cm/cyc':>6} {'BL/cyc':>6} "
          f"{'lat cm':>6} {'duty':>5} {'overruns':>8}", flush=True)
    for row in args.rows:
        extra = ROWS[row]
        fw = "--cycles 3"
        if extra.endswith("--ap"):
            extra, fw = extra[: -len(" --ap")], "--cycles 3 --ap 2*pi/9"
        if " --ab " in extra:   # a firmware option, not the bench's
            extra, ab = extra.split(" --ab ")
            fw = f"--cycles 3 --ab {ab}"
        words = shlex.split(extra)
        robot = load_robot(words[words.index("--robot") + 1] if "--robot" in words else "mer_n6_point")
        vals = []
        for seed in range(args.seeds):
            d = out / f"{row}-seed{seed}"
            cmd = [args.merbench, "run", *words, "--seed", str(seed), "--distance", "0.6",
                   "--no-mocap", "--quiet", "--clock", args.clock, "--out", str(d),
                   "--firmware-args", fw]
            proc = subprocess.run(cmd, capture_output=True, text=True)
            if not (d / "summary.json").exists():
                print(f"{row:18} {seed:4d} run failed (exit {proc.returncode}): "
                      f"{(proc.stderr.strip().splitlines() or ['?'])[-1]}", flush=True)
                continue
            m = measure(d, robot.body_length)
            vals.append(m["bl_per_cycle"])
            print(f"{row:18} {seed:4d} {m['stop']:>14} {m.get('cycles', 0):6.2f} "
                  f"{m.get('cm_per_cycle', float('nan')):6.1f} {m['bl_per_cycle']:6.3f} "
                  f"{m.get('lateral_cm', float('nan')):6.1f} {m.get('duty') or float('nan'):5.3f} "
                  f"{m.get('overruns', 0):8d}", flush=True)
        v = np.array(vals, float)
        v = v[np.isfinite(v)]       # a run that died before its gait has no speed
        if v.size:
            print(f"{row:18} mean {v.mean():.3f} sd {v.std(ddof=1) if v.size > 1 else float('nan'):.3f} "
                  f"over {v.size} runs", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
