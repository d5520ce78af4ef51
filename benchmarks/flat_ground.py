"""The flat-ground bounds of docs/fidelity.md: stride against A_b per N, the 4 l_eff bound,
slip per foot, and whether the physics enforces self-collision beyond A_SC.

In-process trials (``bench.trial``) of the paper's gait family on flat ground, open loop,
A_p = 0, every other gait field the reference firmware's, seeded random starts. Per
trial it records, besides the trial's own figures:

- the modules' centroid at each whole gait period: the speed three ways, cm/cycle over
  the periods after the first (the steady stride): ``fwd`` along the start heading (the
  trial's), ``chord`` the length of each period's displacement (the direction of
  travel, whatever it is), ``heading`` along the modules' mean heading of that period;
- the largest displacement of any module's centre over a half period counted from the
  first gait tick (these half periods are not any foot's stance, so this is no test of
  the non-slip bound; ``stance`` is: it splits each module's travel into the motion
  relative to a touching foot, that foot's slip, and the travel with no foot down);
- the slip of each foot per period (the paper's d1 forward, d2 backward, along the start
  heading) from ``bench.diagnostics``;
- contacts between the robot's own links: steps with any, deepest penetration (m),
  largest normal force (N) and the link pairs that touched.

    .venv/bin/python benchmarks/flat_ground.py sweep --out runs/flat   # appends, resumes
    .venv/bin/python benchmarks/flat_ground.py sweep --n 6 --a-b 1.35 --seeds 10
    .venv/bin/python benchmarks/flat_ground.py stance --n 6 --a-b 1.0472 1.35
    .venv/bin/python benchmarks/flat_ground.py plot runs/flat/flat_ground.csv docs/flat_ground.png

Rows go to ``OUT/flat_ground.csv`` as each trial ends (nothing is lost on a crash, a
rerun skips the rows it has).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np

from bench.trial import TrialSpec, run_trial

PI = math.pi
CYCLES = 3          # gait periods; the first is left out of the speed
EVERY = 10          # sample every this many physics steps


def l_eff(n: int) -> float:
    """The foot's distance from the body axis with the leg across it, m."""
    from bench.robot import load_robot

    g = load_robot(f"mer_n{n}_point").geometry
    return g.shoulder_y + g.legs.length


def default_conditions() -> list[tuple[int, float, int]]:
    """(N, A_b, seeds) of the sweep: for N = 6 every pi/24 from 0 to pi/2 and a fine
    grid over 1.0-1.35 rad (around A_SC); for the other N every pi/24 from pi/6 to pi/2
    (every N's peak lies inside it)."""
    out = []
    n6 = sorted({round(k * PI / 24, 4) for k in range(13)} | {1.0, 1.096, 1.13, 1.25, 1.35})
    out += [(6, a, 1) for a in n6]
    for n in (3, 4, 5, 7, 8):
        out += [(n, round(k * PI / 24, 4), 1) for k in range(4, 13)]
    return out


def _yaw(q: np.ndarray) -> np.ndarray:
    x, y, z, w = q.T
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


class Recorder:
    """``on_step`` instrument: module body centres (top view) and headings, the robot's
    own contacts."""

    def __init__(self, every: int = EVERY):
        self.every = every
        self.t, self.centres, self.yaws = [], [], []
        self.self_steps = 0
        self.samples = 0
        self.depth = 0.0
        self.force = 0.0
        self.pairs: set[tuple[str, str]] = set()

    def __call__(self, world) -> None:
        if world.steps % self.every:
            return
        if not hasattr(self, "rows"):
            names = [n for n in world.link_names if n.startswith("module_")]
            self.rows = [world.link_names.index(n) for n in names]
            g = world.robot.geometry
            # a module's link frame is its pitch axis (the head's: its centre)
            self.offset = np.array([g.center_x(int(n.split("_")[1])) for n in names])
        pos, orn = world.link_poses()
        yaw = _yaw(orn[self.rows])
        xy = pos[self.rows, :2] + self.offset[:, None] * np.stack([np.cos(yaw), np.sin(yaw)], 1)
        self.t.append(world.time)
        self.centres.append(xy)
        self.yaws.append(yaw)
        self.samples += 1
        own = [c for c in world.engine.contacts() if c[2] == world.robot_body]
        if own:
            self.self_steps += 1
            self.depth = min(self.depth, min(c[8] for c in own))
            self.force = max(self.force, max(c[9] for c in own))
            for c in own:
                a, b = world.link_names[c[3] + 1], world.link_names[c[4] + 1]
                self.pairs.add(tuple(sorted((a, b))))


def speeds(rec: Recorder, t_gait: float, period: float, skip: int = 1) -> dict:
    """The speed three ways and the largest half-period module displacement, from a
    ``Recorder`` (cm/cycle, m)."""
    t = np.asarray(rec.t)
    cen = np.asarray(rec.centres)                     # (S, N, 2)
    yaw = np.unwrap(np.asarray(rec.yaws), axis=0)     # (S, N)

    def at(tk):
        return int(np.argmin(np.abs(t - tk)))

    whole = int(math.floor((t[-1] - t_gait + 1e-6) / period))
    marks = [at(t_gait + k * period) for k in range(skip, whole + 1)]
    mid = cen.mean(axis=1)
    fwd, chord, head = [], [], []
    for a, b in zip(marks[:-1], marks[1:]):
        d = mid[b] - mid[a]
        h = float(yaw[a:b + 1].mean())
        fwd.append(d[0])
        chord.append(float(np.hypot(*d)))
        head.append(float(d[0] * math.cos(h) + d[1] * math.sin(h)))
    halves = [at(t_gait + k * period / 2) for k in range(2 * skip, 2 * whole + 1)]
    half = max(float(np.linalg.norm(cen[b] - cen[a], axis=1).max())
               for a, b in zip(halves[:-1], halves[1:]))
    return {"fwd_cm": 100 * float(np.mean(fwd)), "chord_cm": 100 * float(np.mean(chord)),
            "heading_cm": 100 * float(np.mean(head)), "half_max_m": half}


class StanceRecorder(Recorder):
    """Also each foot's terrain contact point and whether it touches, every step."""

    def __init__(self):
        super().__init__(every=1)
        self.touch, self.points = [], []

    def __call__(self, world) -> None:
        if not hasattr(self, "feet"):
            self.feet = [world.link_names.index(f"foot_{i}_{s}")
                         for i in range(world.robot.n_pairs) for s in ("L", "R")]
        super().__call__(world)
        normal, _, _, pts = world.link_contacts()
        xy = np.full((len(self.feet), 2), np.nan)
        w = np.zeros(len(self.feet))
        for row, pos, _, f in pts:
            if row in self.feet and f > 0:
                k = self.feet.index(row)
                xy[k] = np.nan_to_num(xy[k]) * w[k] / (w[k] + f) + np.asarray(pos[:2]) * f / (w[k] + f)
                w[k] += f
        self.touch.append(normal[self.feet] > 0.05)
        self.points.append(xy)


def stance_split(rec: StanceRecorder, t_gait: float, period: float, skip: int = 1) -> dict:
    """Each module's forward travel (along +x, the start heading) over the steady
    periods, split by what carried it (cm per cycle, mean over modules):
    ``geometric`` the centre moving relative to a foot that touches (bounded by 2 l_eff
    a stance), ``slip`` that foot's contact point moving over the ground, ``unsupported``
    the centre moving while neither of its feet touches."""
    t = np.asarray(rec.t)
    c = np.asarray(rec.centres)[:, :, 0]                # (S, N) x of each module centre
    px = np.asarray(rec.points)[:, :, 0]                # (S, 2N)
    on = np.asarray(rec.touch)
    whole = int(math.floor((t[-1] - t_gait + 1e-6) / period))
    sel = (t >= t_gait + skip * period - 1e-9) & (t <= t_gait + whole * period + 1e-9)
    idx = np.flatnonzero(sel)
    n = c.shape[1]
    geo = slip = gap = 0.0
    for i in range(n):
        for a, b in zip(idx[:-1], idx[1:]):
            dc = c[b, i] - c[a, i]
            both = [k for k in (2 * i, 2 * i + 1) if on[a, k] and on[b, k]
                    and np.isfinite(px[a, k]) and np.isfinite(px[b, k])]
            if not both:
                gap += dc
                continue
            dp = float(np.mean([px[b, k] - px[a, k] for k in both]))
            slip += dp
            geo += dc - dp
    cycles = whole - skip
    k = 100 / n / cycles
    return {"geometric_cm": geo * k, "slip_cm": slip * k, "unsupported_cm": gap * k,
            "module_cm": (geo + slip + gap) * k}


def run_stance(n: int, a_b: float, seed: int) -> dict:
    rec = StanceRecorder()
    from firmware.mer_gait.config import load_config

    spec = TrialSpec(robot=f"mer_n{n}_point", terrain="flat", seed=seed, cycles=CYCLES,
                     skip_cycles=1, distance=None, stop_at_edge=False, gait={"a_body": a_b})
    r = run_trial(spec, on_step=rec)
    t_gait = rec.t[-1] - r.gait_time
    out = {"n": n, "a_b": a_b, "seed": seed, "cm_per_cycle": r.cm_per_cycle,
           "4_l_eff_cm": 400 * l_eff(n)}
    out.update(stance_split(rec, t_gait, load_config().period_s))
    return out


def run_one(n: int, a_b: float, seed: int) -> dict:
    from firmware.mer_gait.config import load_config

    rec = Recorder()
    spec = TrialSpec(robot=f"mer_n{n}_point", terrain="flat", seed=seed, cycles=CYCLES,
                     skip_cycles=1, distance=None, stop_at_edge=False,
                     gait={"a_body": a_b}, diagnostics=True, diagnostics_every=EVERY)
    r = run_trial(spec, on_step=rec)
    period = load_config().period_s
    t_gait = r.diagnostics.t0
    s = speeds(rec, t_gait, period)
    d1, d2 = r.diagnostics.slip_per_period()
    d1, d2 = d1[1:], d2[1:]                 # the steady periods
    foot = d1.mean(axis=0) - d2.mean(axis=0)
    return {"n": n, "a_b": a_b, "seed": seed, "start_x": r.start[0], "start_y": r.start[1],
            "cm_per_cycle": r.cm_per_cycle, **s, "lateral_cm": 100 * r.lateral,
            "duty": r.duty_factor, "l_eff_m": l_eff(n),
            "d1_cm": 100 * float(d1.mean()), "d2_cm": 100 * float(d2.mean()),
            "foot_d1_minus_d2_min_cm": 100 * float(foot.min()),
            "foot_d1_minus_d2_max_cm": 100 * float(foot.max()),
            "self_contact_fraction": rec.self_steps / max(rec.samples, 1),
            "self_depth_mm": 1000 * rec.depth, "self_force_max_n": rec.force,
            "self_pairs": ";".join("-".join(p) for p in sorted(rec.pairs)),
            "wall_s": r.wall_time}


def sweep(out: Path, conditions, seeds_override: int | None) -> int:
    from tqdm import tqdm

    out.mkdir(parents=True, exist_ok=True)
    path = out / "flat_ground.csv"
    done = set()
    if path.exists():
        with open(path) as f:
            done = {(int(r["n"]), float(r["a_b"]), int(r["seed"])) for r in csv.DictReader(f)}
    jobs = [(n, a, s) for n, a, k in conditions
            for s in range(seeds_override or k) if (n, a, s) not in done]
    with tqdm(jobs, desc="flat trials", unit="trial") as bar:
        for n, a, s in bar:
            row = run_one(n, a, s)
            new = not path.exists()
            with open(path, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(row))
                if new:
                    w.writeheader()
                w.writerow(row)
            bar.set_postfix_str(f"N={n} A_b={a:.3f}: {row['chord_cm']:.1f} cm/cycle")
    return 0


def plot(csv_path: Path, png: Path) -> int:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import pandas as pd

    from bench.geometric_mechanics import GeometricMechanics
    from bench.robot import load_robot

    df = pd.read_csv(csv_path)
    g = df.groupby(["n", "a_b"]).agg(chord=("chord_cm", "median"), fwd=("fwd_cm", "median"),
                                     contact=("self_contact_fraction", "max")).reset_index()
    ns = sorted(g.n.unique())
    fig, axes = plt.subplots(2, 3, figsize=(12, 7), sharex=True, sharey=True)
    for ax, n in zip(axes.flat, ns):
        d = g[g.n == n]
        pred = GeometricMechanics(load_robot(f"mer_n{n}_point").geometry).predict()
        bound = 4 * 100 * l_eff(n)
        ax.plot(pred.amplitudes, 100 * np.asarray(pred.strides), "-", color="tab:olive",
                lw=1, label="geometric mechanics")
        ax.plot(d.a_b, d.chord, "o-", label="trial, chord per cycle")
        ax.plot(d.a_b, d.fwd, "s--", ms=3, label="trial, along start heading")
        hit = d[d.contact > 0]
        ax.plot(hit.a_b, hit.chord, "rx", ms=9, label="legs touch")
        ax.axhline(bound, color="k", lw=1, label="4 l_eff")
        ax.axhline(1.05 * bound, color="k", lw=1, ls=":", label="4 l_eff + 5 %")
        ax.axhline(33.6, color="grey", lw=1, ls="--", label="paper's 4l")
        ax.axvline(pred.a_sc, color="tab:red", lw=1, label="A_SC")
        if pred.a_b_star is not None:
            ax.axvline(pred.a_b_star, color="tab:green", lw=1, label="A_b*")
        ax.set_title(f"N = {n} ({2 * n} legs)")
        ax.grid(alpha=0.3)
    for ax in axes[-1]:
        ax.set_xlabel("A_b, rad")
    for ax in axes[:, 0]:
        ax.set_ylabel("cm / cycle")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=5, fontsize=8)
    fig.suptitle("Flat ground, open loop, A_p = 0: stride against body amplitude "
                 "(median over the seeds)")
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    fig.savefig(png, dpi=110)
    print(f"wrote {png}")
    return 0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("sweep")
    s.add_argument("--out", default="runs/flat")
    s.add_argument("--n", type=int, nargs="*", help="only these N")
    s.add_argument("--a-b", type=float, nargs="*", help="only these A_b (rad)")
    s.add_argument("--seeds", type=int, help="seeds per condition (0..k-1)")
    st = sub.add_parser("stance", help="split each module's travel by what carried it")
    st.add_argument("--n", type=int, default=6)
    st.add_argument("--a-b", type=float, nargs="+", required=True)
    st.add_argument("--seed", type=int, default=0)
    pl = sub.add_parser("plot")
    pl.add_argument("csv")
    pl.add_argument("png")
    args = ap.parse_args(argv)
    if args.cmd == "plot":
        return plot(Path(args.csv), Path(args.png))
    if args.cmd == "stance":
        for a in args.a_b:
            print({k: round(v, 2) if isinstance(v, float) else v
                   for k, v in run_stance(args.n, a, args.seed).items()}, flush=True)
        return 0
    conds = default_conditions()
    if args.n:
        conds = [c for c in conds if c[0] in args.n]
    if args.a_b:
        conds = [(n, a, k) for n in (args.n or [6]) for a in args.a_b for k in (1,)]
    return sweep(Path(args.out), conds, args.seeds)


if __name__ == "__main__":
    sys.exit(main())
