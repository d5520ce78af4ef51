"""A small study end to end (2 conditions x 2 short trials, each a full merbench run):
on the local pool with 2 workers, on a local Ray instance, and interrupted and resumed.

Slow: every trial is a real-time run of the reference firmware (1 gait period of 1 s,
plus its start-up), about 4 s each on 2 cores.
"""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from bench.robot import load_robot
from firmware_bridge.errors import MerbenchError
from bench.study.trial import default_clock
from bench.terrain import load_terrain
from bench.world import random_start

pytestmark = pytest.mark.slow  # real-time trials, a Ray start: see the docstring

SPEC = """
[study]
title = "small"
trials = 2
seed = 3
cycles = 1
max_time_s = 15

[base]
robot = "mer_n6_point"
terrain = "flat"
mode = "open"
period = 1.0

[sweep]
a_p = [0, "pi/9"]

[[figure]]
kind = "errorbar"
x = "a_p"
y = "bl_per_cycle"

[[figure]]
kind = "profile"
"""


def study(out: Path, *args, **kw):
    return subprocess.Popen([sys.executable, "-m", "bench.cli", "study", str(out.parent / "small.toml"),
                             "--out", str(out), "--quiet", *args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)


@pytest.fixture(scope="module")
def spec_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("study")
    (d / "small.toml").write_text(SPEC)
    return d


def check_table(out: Path) -> pd.DataFrame:
    df = pd.read_csv(out / "trials.csv")   # one line, as a user would
    assert len(df) == 4
    assert not df.duplicated(["condition", "trial"]).any()
    assert sorted(df["seed"].unique()) == [3, 4]
    # the start pose is the bench's seeded random start, and the run used it
    robot, field = load_robot("mer_n6_point"), load_terrain("flat")
    for _, r in df.iterrows():
        p = random_start(robot, field, np.random.default_rng(int(r["seed"])),
                         ahead=min(1.5 * 4 * robot.leg_length, 0.75 * (field.length - robot.body_length - 0.1)))
        assert (r["start_x_m"], r["start_y_m"]) == pytest.approx((p.x, p.y), abs=1e-6)
        meta = json.loads((out / r["run_dir"] / "meta.json").read_text())
        assert meta["start"]["x"] == pytest.approx(r["start_x_m"], abs=1e-6)
        assert meta["seed"] == r["seed"] and meta["robot"] == "mer_n6_point"
        summary = json.loads((out / r["run_dir"] / "summary.json").read_text())
        assert summary["status"] == "completed"
        assert not (out / r["run_dir"] / "trajectory.png").exists()   # --no-plots
        assert r["distance_cm"] == pytest.approx(100 * summary["distance_m"], abs=1e-3)
    assert set(df["stop_reason"]) <= {"cycles", "edge"}
    # each trial that ran its cycle has it in cycles.csv, and its speed is that cycle's
    cycles = pd.read_csv(out / "cycles.csv")
    keys = set(map(tuple, df[["condition", "trial"]].values))
    assert set(map(tuple, cycles[["condition", "trial"]].values)) <= keys
    for _, r in df[df["stop_reason"] == "cycles"].iterrows():
        c = cycles[(cycles["condition"] == r["condition"]) & (cycles["trial"] == r["trial"])]
        # one cycle at most: the firmware ran one (on a loaded machine the world can lag
        # the firmware's wall-clock schedule so that no whole cycle fits in sim time)
        assert list(c["cycle"]) in ([1], [])
        if len(c):
            assert r["cm_per_cycle"] == pytest.approx(c["stride_cm"].iloc[0], abs=1e-3)
    return df


@pytest.fixture(scope="module")
def pool_run(spec_dir):
    """The study on the local pool with 2 workers, interrupted (SIGINT, as Ctrl-C)
    after its first finished trial, then resumed."""
    out = spec_dir / "pool"
    p = study(out, "--workers", "2")
    table = out / "trials.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and p.poll() is None:
        if table.exists() and len(table.read_text().splitlines()) >= 2:
            break
        time.sleep(0.1)
    p.send_signal(signal.SIGINT)
    _, stderr = p.communicate(timeout=60)
    first = pd.read_csv(table)
    stamps = {r["run_dir"]: os.stat(out / r["run_dir"] / "summary.json").st_mtime_ns
              for _, r in first.iterrows()}
    interrupted = (p.returncode, stderr)
    p = study(out, "--workers", "2")
    stdout, stderr = p.communicate(timeout=240)
    assert p.returncode == 0, stderr
    return out, stdout, first, stamps, interrupted


def test_local_pool_with_two_workers(pool_run):
    out, stdout, first, _, _ = pool_run
    check_table(out)
    assert f"{4 - len(first)} trials run, {len(first)} already in the table" in stdout
    report = (out / "report.md").read_text()
    assert "trials: 4 of 4" in report and "wall time" in report
    for f in ("errorbar_bl_per_cycle_vs_a_p", "profile_cm_per_cycle"):
        assert (out / "figures" / f"{f}.png").stat().st_size > 5000
        assert (out / "figures" / f"{f}.svg").exists()
        assert f"figures/{f}.png" in report
    sessions = json.loads((out / "study.json").read_text())["sessions"]
    assert [s["workers"] for s in sessions] == [2, 2]
    assert sessions[0]["interrupted"] and not sessions[1]["interrupted"]
    assert sum(s["ran"] for s in sessions) == 4


def test_interrupted_and_resumed_runs_no_trial_twice(pool_run):
    out, _, first, stamps, (code, stderr) = pool_run
    assert code == 130, stderr
    assert 1 <= len(first) < 4
    df = pd.read_csv(out / "trials.csv")
    for rd, ns in stamps.items():   # finished trials were not run again
        assert os.stat(out / rd / "summary.json").st_mtime_ns == ns
    assert df.iloc[: len(first)]["run_dir"].tolist() == first["run_dir"].tolist()


def test_a_finished_study_runs_nothing_again(pool_run):
    out = pool_run[0]
    before = (out / "trials.csv").read_bytes()
    p = study(out)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 0, stderr
    assert "0 trials run, 4 already in the table" in stdout
    assert (out / "trials.csv").read_bytes() == before


def test_ray_gives_the_same_trials(pool_run, spec_dir):
    pytest.importorskip("ray")
    out = spec_dir / "ray"
    p = study(out, "--backend", "ray", "--workers", "2")
    stdout, stderr = p.communicate(timeout=300)
    assert p.returncode == 0, stderr
    ray_df = check_table(out)
    pool_df = pd.read_csv(pool_run[0] / "trials.csv")
    key = ["condition", "trial", "seed", "start_x_m", "start_y_m", "start_yaw_rad", "a_p", "mode"]
    # on the wall clock the walks differ run to run; the trials themselves are the same
    assert ray_df[key].sort_values(key).values.tolist() == pool_df[key].sort_values(key).values.tolist()
    if default_clock() == "lockstep":   # in virtual time, so are the walks
        measured = key + ["distance_cm", "cm_per_cycle", "duty_factor"]
        assert ray_df[measured].sort_values(key).values.tolist() == \
            pool_df[measured].sort_values(key).values.tolist()
    assert json.loads((out / "study.json").read_text())["sessions"][-1]["backend"] == "ray"


def test_a_ray_instance_that_cannot_be_reached_is_one_line_not_a_traceback(spec_dir, monkeypatch):
    ray = pytest.importorskip("ray")
    from bench.study.runner import run_study
    from bench.study.spec import load_study

    def refuse(*a, **k):
        raise ConnectionError("Could not find any running Ray instance.\nmore detail")

    monkeypatch.setattr(ray, "init", refuse)
    monkeypatch.setattr(ray, "is_initialized", lambda: False)
    with pytest.raises(MerbenchError) as e:
        run_study(load_study(spec_dir / "small.toml"), spec_dir / "unreachable", workers=1,
                  backend="ray", address="10.0.0.1:6379", progress=False)
    assert str(e.value) == ("--backend ray: could not reach the Ray cluster at 10.0.0.1:6379: "
                            "ConnectionError: Could not find any running Ray instance.")
