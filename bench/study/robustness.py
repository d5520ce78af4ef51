"""The robustness report of a fault study: per fault, against the clean baseline.

From ``trials.csv`` (each fault trial has ``fault``, ``survived``, ``detected``, ...,
``bench.study.trial.fault_columns``) and each trial's ``truth.csv``:

- ``distance_lost_cm``: the baseline trial's distance with the same seed (same start)
  less this trial's;
- ``recovery_s``: from the fault's start to the head moving forward again at half the
  baseline's speed (1 s windows); 0 when it never fell below, empty when it never came
  back (stopped, or crawling). Both tracks end where the run's gait window does
  (``gait_window_s``): the robot standing through the firmware's shutdown is no fault's.

Writes ``fault_trials.csv`` (one row a fault trial), ``faults.csv`` (one row a fault
condition: trials, the fractions that survived, were detected and kept running, the
median, min and max distance lost, the median recovery) and ``figures/faults.png``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from .spec import NO_FAULT, StudySpec

WINDOW_S = 1.0          # speed window, s
RECOVERED = 0.5         # of the baseline's speed


def _speed_curve(rd: Path, yaw0: float):
    """(sim time, forward displacement) of the head up to the end of the gait window."""
    import json

    import pandas as pd

    from bench import analysis

    truth = pd.read_csv(rd / "truth.csv", usecols=["sim_time", "head_x", "head_y"])
    try:
        end = json.loads((rd / "summary.json").read_text())["gait_window_s"][1]
    except (OSError, KeyError, TypeError, ValueError, IndexError):
        end = None
    if end is not None:
        truth = truth[truth["sim_time"] <= end + 1e-9]
    t = truth["sim_time"].to_numpy()
    fwd = analysis.forward_displacement(truth[["head_x", "head_y"]].to_numpy(), yaw0)
    return t, fwd


def recovery_time(t: np.ndarray, fwd: np.ndarray, t_fault: float, v_base: float) -> float | None:
    """Seconds from ``t_fault`` until the 1 s forward speed is back at half ``v_base``
    (m/s): 0 if it never fell below, None if it never came back."""
    if len(t) < 2 or v_base <= 0:
        return None
    ends = t[(t >= t_fault + WINDOW_S) & (t <= t[-1])]
    if not len(ends):
        return None
    v = (np.interp(ends, t, fwd) - np.interp(ends - WINDOW_S, t, fwd)) / WINDOW_S
    slow = v < RECOVERED * v_base
    if not slow.any():
        return 0.0
    after = np.flatnonzero(~slow & (np.arange(len(v)) > np.flatnonzero(slow)[0]))
    return None if not len(after) else round(float(ends[after[0]] - t_fault), 3)


def _base_speed(rd: Path, yaw0: float, t_from: float) -> float:
    t, fwd = _speed_curve(rd, yaw0)
    if len(t) < 2 or t[-1] <= t_from + WINDOW_S:
        return 0.0
    return float((fwd[-1] - np.interp(t_from, t, fwd)) / (t[-1] - t_from))


def fault_table(out: Path):
    """(per-trial rows, per-fault rows) as DataFrames, from ``out/trials.csv``."""
    import pandas as pd

    trials = pd.read_csv(out / "trials.csv")
    # (the condition key names the fault too: "/fault=NAME")
    named = trials["condition"].str.extract(r"/fault=([^/]*)")[0]
    trials["fault"] = trials["fault"].fillna(named).fillna(NO_FAULT)
    fw = trials["condition"].str.extract(r"/fw=(.*)$")[0].fillna("")
    trials["firmware_args"] = fw
    base = trials[(trials["fault"] == NO_FAULT) & (fw == "")].set_index("seed")
    rows = []
    for _, r in trials[trials["fault"] != NO_FAULT].iterrows():
        b = base.loc[r["seed"]] if r["seed"] in base.index else None
        t_f = r.get("fault_start_s")
        row = {"fault": r["fault"], "firmware_args": r["firmware_args"], "trial": r["trial"],
               "seed": r["seed"], "survived": bool(r["survived"]),
               "detected": bool(r["detected"]), "kept_running": bool(r["kept_running"]),
               "distance_cm": r["distance_cm"], "distance_lost_cm": None, "recovery_s": None,
               "run_dir": r["run_dir"]}
        if b is not None:
            row["distance_lost_cm"] = round(float(b["distance_cm"] - r["distance_cm"]), 3)
            if t_f == t_f and t_f is not None:        # not NaN: the fault was applied
                v_b = _base_speed(out / b["run_dir"], float(b["start_yaw_rad"]), float(t_f))
                t, fwd = _speed_curve(out / r["run_dir"], float(r["start_yaw_rad"]))
                row["recovery_s"] = recovery_time(t, fwd, float(t_f), v_b)
        rows.append(row)
    per_trial = pd.DataFrame(rows)
    if per_trial.empty:
        return per_trial, per_trial
    groups = []
    for (fault, args), g in per_trial.groupby(["fault", "firmware_args"], sort=False):
        lost = g["distance_lost_cm"].dropna()
        rec = g["recovery_s"].dropna()
        groups.append({
            "fault": fault, "firmware_args": args, "trials": len(g),
            "survived": round(float(g["survived"].mean()), 3),
            "detected": round(float(g["detected"].mean()), 3),
            "kept_running": round(float(g["kept_running"].mean()), 3),
            "distance_lost_cm_median": round(float(lost.median()), 2) if len(lost) else None,
            "distance_lost_cm_min": round(float(lost.min()), 2) if len(lost) else None,
            "distance_lost_cm_max": round(float(lost.max()), 2) if len(lost) else None,
            "recovered": int(len(rec)),
            "recovery_s_median": round(float(rec.median()), 2) if len(rec) else None,
        })
    return per_trial, pd.DataFrame(groups)


def write_robustness(spec: StudySpec, out: Path) -> list[str]:
    """Write the tables and the figure; returns the lines to print."""
    out = Path(out)
    per_trial, per_fault = fault_table(out)
    if per_fault.empty:
        return ["faults          no fault trials in the table yet"]
    per_trial.to_csv(out / "fault_trials.csv", index=False)
    per_fault.to_csv(out / "faults.csv", index=False)
    fig = _figure(per_fault, out / "figures", spec.title)
    lines = [f"faults          {out / 'faults.csv'} ({len(per_fault)} faults), {fig}"]
    for _, r in per_fault.iterrows():
        label = r["fault"] + (f" [{r['firmware_args']}]" if r["firmware_args"] else "")
        lost = r["distance_lost_cm_median"]
        rec = r["recovery_s_median"]
        lines.append(f"  {label:36s} survived {100 * r['survived']:3.0f} %  detected "
                     f"{100 * r['detected']:3.0f} %  lost {_num(lost, '.1f')} cm  "
                     f"recovery {_num(rec, '.2f')} s")
    return lines


def _num(v: Any, fmt: str) -> str:
    return "n/a" if v is None or v != v else format(v, fmt)


def _figure(per_fault, folder: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder.mkdir(parents=True, exist_ok=True)
    labels = [f + (f"\n[{a}]" if a else "") for f, a in zip(per_fault["fault"],
                                                            per_fault["firmware_args"])]
    y = np.arange(len(labels))
    med = per_fault["distance_lost_cm_median"].astype(float).to_numpy()
    lo = med - per_fault["distance_lost_cm_min"].astype(float).to_numpy()
    hi = per_fault["distance_lost_cm_max"].astype(float).to_numpy() - med
    ok = per_fault["survived"].to_numpy(dtype=float)
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 0.5 * len(labels) + 2), sharey=True)
    colours = plt.cm.RdYlGn(ok)
    a1.barh(y, np.nan_to_num(med), xerr=[np.nan_to_num(lo), np.nan_to_num(hi)],
            color=colours, edgecolor="k")
    a1.axvline(0, color="k", lw=0.8)
    a1.set_yticks(y, labels)
    a1.invert_yaxis()
    a1.set_xlabel("distance lost against the baseline, cm (median, min-max)")
    for k, (s, d) in enumerate(zip(per_fault["survived"], per_fault["detected"])):
        a1.annotate(f"survived {100 * s:.0f} %, detected {100 * d:.0f} %", (0, k),
                    xytext=(4, -12), textcoords="offset points", fontsize=7)
    rec = per_fault["recovery_s_median"].astype(float).to_numpy()
    a2.barh(y, np.nan_to_num(rec), color="tab:blue")
    for k, (r, n, m) in enumerate(zip(rec, per_fault["recovered"], per_fault["trials"])):
        a2.annotate(f"{n}/{m} recovered" if r == r else "never recovered", (0, k),
                    xytext=(4, -12), textcoords="offset points", fontsize=7)
    a2.set_xlabel("recovery time, s (median; to half the baseline's speed)")
    fig.suptitle(title + " (bar colour: fraction that survived)")
    fig.tight_layout()
    path = folder / "faults.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
