"""``report.md`` of a study (and the one page of ``paper``): the paper's results beside
the bench's, with tolerances and verdicts, the per-condition figures, the trial count
and the wall time.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .figures import draw
from .spec import ANGLE_FIELDS, StudySpec, angle_label
from .verdicts import Verdict, evaluate


def load_tables(out: Path):
    import pandas as pd

    trials = pd.read_csv(out / "trials.csv")
    cycles = pd.read_csv(out / "cycles.csv") if (out / "cycles.csv").exists() else pd.DataFrame(
        columns=["condition", "trial", "cycle", "stride_cm", "displacement_bl"])
    return trials, cycles


def wall_time(out: Path) -> tuple[float, list[dict]]:
    """Total wall time (s) of every invocation of the study, and the invocations."""
    try:
        sessions = json.loads((out / "study.json").read_text())["sessions"]
    except (OSError, ValueError, KeyError):
        return 0.0, []
    return sum(s["wall_s"] for s in sessions), sessions


def verdicts(spec: StudySpec, trials, cycles) -> list[Verdict]:
    return [evaluate(r, trials, cycles) for r in spec.results]


def _fmt(v, nd=1) -> str:
    return "–" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{nd}f}"


def _cond_cell(v, field) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "default"
    return angle_label(float(v)) if field in ANGLE_FIELDS else str(v)


# the condition key's fields (``Condition.key``) with no column of their own in the table
_OTHER_FIELDS = ("a_leg", "period", "fault", "fw")


def _other_fields(condition: str, row) -> str:
    """What else sets a condition apart (``fault=overload, fw=--reboot-latched``), from
    its key; A_leg from the trial's own column, as a fraction of π where it is one."""
    out = []
    for part in condition.split("/")[3:]:
        key = part.partition("=")[0]
        if key == "a_leg" and "a_leg" in row:
            out.append(f"a_leg={_cond_cell(row['a_leg'], 'a_leg')}")
        elif key in _OTHER_FIELDS:
            out.append(part)
    return ", ".join(out)


def _conditions_table(trials) -> list[str]:
    others = {c: _other_fields(c, g.iloc[0]) for c, g in trials.groupby("condition", sort=False)}
    also = any(others.values())   # a column only when some condition needs it
    lines = ["| robot | terrain | mode | A_b | A_p | S_n | " + ("also | " if also else "")
             + "trials | cm/cycle (mean ± sd) | BL/cycle | T_D=60 (s) | duty | stops |",
             "|---|---|---|---|---|---|" + ("---|" if also else "") + "---|---|---|---|---|---|"]
    for cond, g in trials.groupby("condition", sort=False):
        r = g.iloc[0]
        stops = ", ".join(f"{k} {v}" for k, v in g["stop_reason"].value_counts().items())
        td = g["t_d60_s"].dropna()
        lines.append(
            f"| {r['robot']} | {r['terrain']} | {r['mode']} | {_cond_cell(r['a_b'], 'a_b')} | "
            f"{_cond_cell(r['a_p'], 'a_p')} | {_cond_cell(r['s_n'], 's_n')} | "
            + (f"{others[cond]} | " if also else "") + f"{len(g)} | "
            f"{_fmt(g['cm_per_cycle'].mean())} ± {_fmt(g['cm_per_cycle'].std())} | "
            f"{_fmt(g['bl_per_cycle'].mean(), 3)} ± {_fmt(g['bl_per_cycle'].std(), 3)} | "
            + (f"{td.mean():.1f} ± {_fmt(td.std())} ({len(td)}/{len(g)})" if len(td) else "not reached")
            + f" | {_fmt(g['duty_factor'].mean(), 3)} | {stops} |")
    return lines


def verdict_rows(spec: StudySpec, vs: list[Verdict]) -> list[str]:
    return [f"| {spec.name} | {v.claim} | {v.paper} | {v.bench} | {v.tolerance} | **{v.verdict}** |"
            for v in vs]


VERDICT_HEADER = ["| study | the paper's result | paper | bench | tolerance | verdict |",
                  "|---|---|---|---|---|---|"]


def _clock(sessions) -> str:
    clocks = sorted({s.get("clock", "wall") for s in sessions})
    return ", ".join(clocks) or "–"


def write_report(spec: StudySpec, out: Path) -> Path:
    """Draw the figures and write ``out/report.md``; returns its path."""
    out = Path(out)
    trials, cycles = load_tables(out)
    figs = draw(spec, trials, cycles, out / "figures")
    vs = verdicts(spec, trials, cycles)
    wall, sessions = wall_time(out)
    expected = spec.n_trials
    lines = [f"# {spec.title}", ""]
    if spec.paper:
        lines += [spec.paper, ""]
    lines += [
        f"- trials: {len(trials)} of {expected} ({len(spec.conditions)} conditions x "
        f"{spec.trials}); stop: " + (f"{100 * spec.distance_m:g} cm" if spec.stop == "distance"
                                     else f"{spec.cycles} cycles") + ", or the terrain's edge",
        f"- wall time: {wall:.0f} s over {len(sessions)} invocation(s), "
        f"{wall / max(len(trials), 1):.1f} s a trial; clock: {_clock(sessions)}",
        "- tables: `trials.csv` (one row a trial), `cycles.csv` (one row a gait cycle)"]
    if (out / "failures.jsonl").exists():
        n = len((out / "failures.jsonl").read_text().splitlines())
        lines += [f"- failed attempts (bench or firmware failures, not in the table; "
                  f"attempted again): {n}, see `failures.jsonl`"]
    lines.append("")
    if vs:
        lines += ["## Against the paper", "", *VERDICT_HEADER, *verdict_rows(spec, vs), ""]
    lines += ["## Conditions", "", *_conditions_table(trials), ""]
    if figs:
        lines += ["## Figures", ""] + [f"![{f}](figures/{f})" for f in figs] + [""]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_paper_report(spec: StudySpec, parts: list[StudySpec], out: Path,
                       missing: dict[str, str] | None = None) -> Path:
    """One page for a study of studies (``out/report.md``): every verdict in one table,
    every figure. ``missing``: parts that could not be loaded, and why."""
    out = Path(out)
    rows, figs, total, wall_all, n_expected = [], [], 0, 0.0, 0
    for name, why in (missing or {}).items():
        rows.append(f"| {name} | – | – | cannot run here: {why.split(': ', 1)[-1]} | – | **not run** |")
    for part in parts:
        d = out / part.name
        n_expected += part.n_trials
        if not (d / "trials.csv").exists():
            rows.append(f"| {part.name} | {part.title} | – | not run | – | **no data** |")
            continue
        trials, cycles = load_tables(d)
        total += len(trials)
        wall_all += wall_time(d)[0]
        vs = verdicts(part, trials, cycles)
        rows += verdict_rows(part, vs) or [f"| {part.name} | {part.title} (no tolerance set) | "
                                           f"– | {len(trials)} trials | – | – |"]
        figs += [(part.name, f) for f in sorted((d / "figures").glob("*.png"))]
    lines = [f"# {spec.title}", "", spec.paper, "",
             f"- trials: {total} of {n_expected}; wall time {wall_all:.0f} s "
             f"({wall_all / 60:.1f} min)", "",
             "## Does the bench reproduce the paper?", "", *VERDICT_HEADER, *rows, "",
             "## Figures", ""]
    lines += [f"![{name}: {p.stem}]({p.relative_to(out)})" for name, p in figs]
    path = out / "report.md"
    path.write_text("\n".join(lines) + "\n")
    return path
