"""The shadow twin: the simulated robot beside the real one, driven by the tapped writes.

The tap (``bench.tap``) starts ``python -m bench.twin`` and hands it every host-to-device
chunk with its time (``Twin.send``: one ``"T HEX"`` line on stdin, ``T`` in s since the
tap started) and, while the line is quiet, the time alone (``Twin.tick``). The child
is a ``bench.replay.CommandDriver``: it executes the commands at their times and steps
the world up to the latest time it has heard, never past it, so it runs on the tap's
clock however far behind it falls; it never answers on the wire (it has none). It
writes ``twin_truth.csv``, ``twin_servos.csv`` and ``twin_contacts.csv`` (the columns
of ``truth.csv``, ``servos.csv``, ``contacts.csv``) into the run directory.

At the end (``Twin.finish``) the tap's rebuilt ``servos.csv`` and the twin's are set
side by side: ``sim_vs_real.csv`` (per joint, real and simulated present position at
the real rows' times), ``sim_vs_real.png``, and the gaps (``gaps``): RMS joint error
per servo, when each first diverged (error above ``DIVERGED_RAD``), and the gait
period, duty factor and stride of each where they can be had (the real stride needs
real mocap in the run directory).
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

DIVERGED_RAD = 0.1          # a joint this far from its twin has diverged, rad
PREFIX = "twin_"


class Twin:
    """The tap's handle on the twin process (see the module docstring)."""

    def __init__(self, robot, robot_spec: str, terrain: str,
                 start: tuple[float, float, float] | None, seed: int, run_dir: Path):
        argv = [sys.executable, "-m", "bench.twin", "--robot", str(robot_spec),
                "--terrain", terrain, "--seed", str(seed), "--out", str(run_dir)]
        if start is not None:
            argv += ["--start", ",".join(f"{v:g}" for v in start)]
        self.robot = robot
        self.run_dir = Path(run_dir)
        self.log = open(self.run_dir / "twin.log", "w")
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=self.log,
                                     stderr=subprocess.STDOUT, text=True)
        self.last_tick = 0.0
        self.broken = False

    def _write(self, line: str) -> None:
        if self.broken:
            return
        try:
            self.proc.stdin.write(line)
        except (BrokenPipeError, ValueError):
            self.broken = True                # the twin died: the real run goes on

    def send(self, t: float, data: bytes) -> None:
        """Host bytes at ``t`` s since the tap started."""
        self._write(f"{t:.6f} {data.hex()}\n")

    def tick(self, t: float) -> None:
        """The tap's time: the twin may step up to it (sent at most every 10 ms)."""
        if t - self.last_tick >= 0.01:
            self.last_tick = t
            self._write(f"{t:.6f}\n")
            try:
                self.proc.stdin.flush()
            except (BrokenPipeError, ValueError):
                self.broken = True

    def finish(self, rd, real_servos, plots: bool = True, timeout: float = 600.0) -> dict[str, Any]:
        """Let the twin catch up and end, then compare; returns the gaps."""
        try:
            self.proc.stdin.close()
        except (BrokenPipeError, ValueError):
            pass
        try:
            code = self.proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self.log.close()
        if code != 0:
            return {"error": f"the twin exited {code} (twin.log)"}
        return compare(rd.path, self.robot, plots=plots)


def compare(run_dir: Path, robot, plots: bool = True) -> dict[str, Any]:
    """Real (``servos.csv``) against twin (``twin_servos.csv``): writes
    ``sim_vs_real.csv`` (and ``sim_vs_real.png``); returns the gaps (rad, s)."""
    from .analysis import duty_factor, estimate_period
    from .run.recorders.contacts import read_contacts
    from .run.recorders.servos import read_servos

    run_dir = Path(run_dir)
    joints = robot.joint_names()
    hr, real = read_servos(run_dir / "servos.csv")
    hs, sim = read_servos(run_dir / f"{PREFIX}servos.csv")
    t = real[:, 0]
    col = lambda h, j, f: h.index(f"{j}_{f}")  # noqa: E731
    if len(sim) < 2 or len(t) == 0:
        return {"error": "the twin recorded nothing"}
    rp = np.column_stack([real[:, col(hr, j, "present")] for j in joints])
    sp = np.column_stack([np.interp(t, sim[:, 0], sim[:, col(hs, j, "present")],
                                    left=np.nan, right=np.nan) for j in joints])
    import pandas as pd

    table = pd.DataFrame({"sim_time": t})
    for k, j in enumerate(joints):
        table[f"{j}_real"] = rp[:, k]
        table[f"{j}_sim"] = sp[:, k]
    table.to_csv(run_dir / "sim_vs_real.csv", index=False, float_format="%.5f")
    # compared while the real robot was reporting: from its first present position to
    # the last time one changed (after that the rebuilt values are the last reported)
    live = ~np.isnan(rp).all(axis=1)
    changed = np.flatnonzero((np.abs(np.diff(np.nan_to_num(rp), axis=0)) > 0).any(axis=1))
    if len(changed):
        live &= t <= t[changed[-1] + 1]
    err = np.where(live[:, None], sp - rp, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        rms = np.sqrt(np.nanmean(err ** 2, axis=0))
    diverged = {}
    for k, j in enumerate(joints):
        over = np.flatnonzero(np.abs(np.nan_to_num(err[:, k])) > DIVERGED_RAD)
        if len(over):
            diverged[j] = round(float(t[over[0]]), 3)
    good = ~np.isnan(rms)
    worst = int(np.nanargmax(rms)) if good.any() else 0
    gaps: dict[str, Any] = {
        "rms_rad": None if not good.any() else round(float(np.sqrt(np.nanmean(rms[good] ** 2))), 5),
        "per_servo_rms_rad": {j: (None if math.isnan(v) else round(float(v), 5))
                              for j, v in zip(joints, rms)},
        "worst_joint": joints[worst], "worst_rms_rad": None if not good.any()
        else round(float(rms[worst]), 5),
        "diverged_at_s": diverged, "diverged_threshold_rad": DIVERGED_RAD,
        "samples": int(np.sum(~np.isnan(err).all(axis=1))),
        "window_s": [round(float(t[live][0]), 3), round(float(t[live][-1]), 3)]
        if live.any() else None,
    }
    # gait figures of each over the same window
    w0, w1 = gaps["window_s"] or (0.0, 0.0)
    in_real = live & ~np.isnan(rp[:, 0])
    in_sim = (sim[:, 0] >= w0) & (sim[:, 0] <= w1)
    sim_present = sim[:, col(hs, joints[0], "present")]
    periods = {"real": estimate_period(t[in_real], rp[in_real, 0]) if in_real.sum() > 10 else None,
               "sim": estimate_period(sim[in_sim, 0], sim_present[in_sim])
               if in_sim.sum() > 10 else None}
    gaps["period_s"] = {k: None if v is None else round(v, 4) for k, v in periods.items()}
    duty = {}
    for who, name in (("real", "contacts.csv"), ("sim", f"{PREFIX}contacts.csv")):
        try:
            _, c = read_contacts(run_dir / name)
            c = c[~np.isnan(c[:, 1]) & (c[:, 0] >= w0) & (c[:, 0] <= w1)][:, 2:] > 0.5
            duty[who] = round(duty_factor(c), 4) if c.size else None
        except Exception:
            duty[who] = None
    gaps["duty_factor"] = duty
    real_path = _head_path(run_dir / "mocap.csv", real=True)
    sim_path = _head_path(run_dir / f"{PREFIX}truth.csv")
    gaps["stride_m"] = {"real": _stride(real_path, periods["real"]),
                        "sim": _stride(sim_path, periods["sim"])}
    paths = None
    if real_path is not None and sim_path is not None and len(sim_path[0]) > 1:
        # the trajectories side by side: the twin's head where the real head was seen
        tr, xr = real_path
        xs = np.column_stack([np.interp(tr, sim_path[0], sim_path[1][:, k], left=np.nan,
                                        right=np.nan) for k in (0, 1)])
        d = np.hypot(*(xs - xr).T)
        ok = ~np.isnan(d)
        if ok.any():
            gaps["trajectory_gap_m"] = {"rms": round(float(np.sqrt(np.mean(d[ok] ** 2))), 4),
                                        "final": round(float(d[ok][-1]), 4),
                                        "frames": int(ok.sum())}
            paths = (xr, sim_path[1])
    if plots:
        sim_vs_real_plot(t, rp, sp, joints, run_dir / "sim_vs_real.png", gaps, paths)
    return gaps


def _head_path(path: Path, real: bool = False):
    """(times (n,) s, head positions (n, 2) m in the world) of a mocap.csv (real: the
    first rigid body, the head) or a truth.csv; None without one."""
    if not path.exists():
        return None
    try:
        if real:
            from .mocap.motive_csv import read_motive_csv   # the real mocap, when recorded
            take = read_motive_csv(path, to_world=take_up_axis(path))
            if not take.rigid_bodies:
                return None
            pos = next(iter(take.rigid_bodies.values()))[0]
            t, xy = take.times, pos[:, :2]
        else:
            from .run.recorders.truth import read_truth
            h, a = read_truth(path)
            t, xy = a[:, 0], a[:, [h.index("head_x"), h.index("head_y")]]
    except Exception:
        return None
    keep = ~np.isnan(xy).any(axis=1)
    return t[keep], xy[keep]


def _stride(path, period: float | None) -> float | None:
    """Distance covered per gait period, m, along a head path (None without one)."""
    if period is None or path is None:
        return None
    t, xy = path
    if len(t) < 2 or t[-1] - t[0] < period:
        return None
    d = float(np.hypot(*(xy[-1] - xy[0])))
    return round(float(d / ((t[-1] - t[0]) / period)), 4)


def take_up_axis(path: Path) -> str:
    """The up axis a Motive CSV's header names ("y", Motive's default, if it does not)."""
    try:
        first = Path(path).read_text().splitlines()[0].lower()
    except (OSError, IndexError):
        return "y"
    return "z" if "z up" in first or "z-up" in first else "y"


def sim_vs_real_plot(t, real, sim, joints, path: Path, gaps: dict[str, Any],
                     paths: tuple[np.ndarray, np.ndarray] | None = None) -> None:
    """Real and simulated present position of the joints with the largest gaps, the
    worst gap over time and, with real mocap, both head paths (``paths``: real, sim)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rms = [gaps["per_servo_rms_rad"].get(j) or 0.0 for j in joints]
    order = sorted(range(len(joints)), key=lambda k: -rms[k])[:4]
    rows = len(order) + 1 + (paths is not None)
    fig, axes = plt.subplots(rows, 1, figsize=(9, 2.2 * rows))
    for ax, k in zip(axes, order):
        ax.plot(t, real[:, k], label="real", lw=1.2)
        ax.plot(t, sim[:, k], label="twin (sim)", lw=1.0, ls="--")
        ax.set_ylabel(f"{joints[k]}\n(rad)")
        ax.set_title(f"{joints[k]}: RMS gap {rms[k]:.3f} rad", fontsize=9, loc="left")
        ax.legend(fontsize=7, loc="upper right")
    err = np.abs(sim - real)
    worst = np.full(len(t), np.nan)
    rows = ~np.isnan(err).all(axis=1)
    worst[rows] = np.nanmax(err[rows], axis=1)
    ax = axes[len(order)]
    ax.plot(t, worst, color="k", lw=1)
    ax.axhline(DIVERGED_RAD, color="r", ls=":", lw=1)
    ax.set_ylabel("worst joint\ngap (rad)")
    ax.set_xlabel("time since the tap started (s)")
    for a in axes[:len(order) + 1]:
        a.set_xlim(t[0], t[-1])
    if paths is not None:
        ax = axes[-1]
        ax.plot(*paths[0].T, label="real (mocap)", lw=1.2)
        ax.plot(*paths[1].T, label="twin (sim)", lw=1.0, ls="--")
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.legend(fontsize=7)
        ax.set_title(f"head paths: RMS gap {gaps['trajectory_gap_m']['rms']:.3f} m",
                     fontsize=9, loc="left")
    fig.suptitle(f"real vs twin: joint RMS gap {gaps['rms_rad']} rad")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


class _Prefixed:
    """The part of a run directory recorders use, writing ``twin_NAME`` files."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.logs = []

    def csv(self, name: str, header):
        from .run_dir import CsvLog

        log = CsvLog(self.path / f"{PREFIX}{name}", header)
        self.logs.append(log)
        return log

    def flush(self) -> None:
        for log in self.logs:
            log.flush()

    def close(self) -> None:
        for log in self.logs:
            log.close()


def child_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.twin")
    ap.add_argument("--robot", required=True)
    ap.add_argument("--terrain", required=True)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--start", default=None)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    try:
        os.nice(10)        # the real robot's firmware and the tap come first
    except OSError:
        pass
    from .replay import CommandDriver
    from .run.recorders import ContactRecorder, ServoRecorder, TruthRecorder

    start = tuple(float(v) for v in args.start.split(",")) if args.start else None
    driver = CommandDriver(args.robot, args.terrain, start, seed=args.seed)
    w = driver.world
    rd = _Prefixed(Path(args.out))
    recorders = [TruthRecorder(rd, w), ServoRecorder(rd, w), ContactRecorder(rd, w, driver.robot)]
    next_flush = time.monotonic() + 0.5
    try:
        for line in sys.stdin:
            t_text, _, hexdata = line.strip().partition(" ")
            if not t_text:
                continue
            t = float(t_text)
            driver.step_to(t, recorders)
            if hexdata:
                driver.feed(bytes.fromhex(hexdata))
            if time.monotonic() >= next_flush:
                rd.flush()
                next_flush = time.monotonic() + 0.5
    finally:
        rd.close()
        driver.close()
    return 0


if __name__ == "__main__":
    sys.exit(child_main())
