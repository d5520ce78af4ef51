"""The in-process trial: the firmware's controller on in-process devices, stop rules, CLI."""

from __future__ import annotations

import csv
import math

import numpy as np
import pytest

from bench.cli import main
from bench.robot import load_robot
from bench.trial import (DirectBus, TrialSpec, aggregate, firmware_config_for, run_trial,
                         seeded)
from bench.world import StartPose
from firmware.mer_gait.config import load_config
from firmware.mer_gait.controller import Controller
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.devices import build_devices

# e-manual X-series units: Profile Velocity 0.229 rev/min, Profile Acceleration
# 214.577 rev/min^2 (addresses 112 / 108); Position P Gain at 84
RPM = 2 * math.pi / 60


def test_firmware_start_up_writes_land_in_the_control_tables():
    cfg = load_config()
    devices = {d.id: d for d in build_devices(robot_bus_spec("mer_n6_point"), clock=lambda: 0.0)}
    ctl = Controller(cfg, DirectBus(devices), clock=lambda: 0.0, sleep=lambda s: None)
    models = ctl.start()
    assert models[41] == 1240 and models[1] == 1060  # XC330-M288-T, XL430-W250-T model numbers
    lift, yaw = devices[61], devices[1]
    assert lift.table.get("Position P Gain") == 500 and lift.table.get("Position D Gain") == 500
    assert yaw.table.get("Position P Gain") == 640       # factory: the firmware leaves it
    assert lift.table.get("Operating Mode") == 3 and lift.table.get("Torque Enable") == 1
    assert lift.table.get("Profile Velocity") == round(8.0 / (0.229 * RPM))
    assert lift.table.get("Profile Acceleration") == round(200.0 / (214.577 * RPM / 60))
    assert lift.command.torque_enabled and lift.command.gains.position_p == 500


def test_firmware_config_of_a_robot_has_its_ids_and_n():
    robot = load_robot("mer_n3_point")
    cfg = firmware_config_for(robot)
    assert cfg.n_pairs == 3 and cfg.gait.n_pairs == 3
    assert cfg.yaw_ids == tuple(robot.servo(f"yaw_{k}").id for k in range(2))
    assert cfg.lift_ids[1] == robot.servo("lift_0_R").id
    assert cfg.foot_bits == tuple(range(6))
    assert cfg.gait.phase_lb == pytest.approx(-math.pi / 2)   # the firmware's default gait


@pytest.mark.slow  # two 1-cycle trials, ~4 s: determinism needs two
def test_a_flat_trial_walks_forward_and_is_deterministic():
    spec = TrialSpec(terrain="flat", seed=3, cycles=1, distance=None, stop_at_edge=False)
    a, b = run_trial(spec), run_trial(spec)
    assert a.stop_reason == "cycles" and a.cycles == pytest.approx(1.0)
    assert a.gait_time == pytest.approx(2.0, abs=0.011)      # T = 2 s, one 10 ms tick
    # the paper's point-leg bound for this robot is 0.43 BL/cycle; a first cycle from
    # standing is slower but clearly forward
    assert 0.15 < a.bl_per_cycle < 0.5
    assert 0.3 < a.duty_factor < 0.7 and len(a.duty_hat) == 1
    same = lambda r: {k: v for k, v in r.row().items() if k not in ("wall_time", "coast")}  # noqa: E731
    assert same(a) == same(b) and math.isnan(a.coast)


@pytest.mark.slow  # a 1-cycle trial plus 0.5 s frozen, ~3 s
def test_the_stop_test_freezes_the_robot_where_it_is():
    r = run_trial(TrialSpec(terrain="flat", seed=0, cycles=3, duration=2.5, distance=None,
                            stop_at_edge=False, freeze_s=0.5))
    assert r.stop_reason == "duration" and r.gait_time == pytest.approx(2.5, abs=0.011)
    # friction-dominated: the body moves a few mm at most once the joints hold
    # (the paper's coasting number is about 0.01 of a 34 cm stride)
    assert abs(r.coast) < 0.01


def test_trial_from_its_parts_takes_gait_params():
    from bench.trial import trial
    from firmware.mer_gait.gait import GaitParams

    r = trial("mer_n3_point", "flat", GaitParams(n_pairs=6, a_body=0.3, lift_angle=0.4),
              "siso", seed=2, cycles=1, distance=0.02, stop_at_edge=False)
    assert (r.robot, r.terrain, r.mode, r.seed) == ("mer_n3_point", "flat", "siso", 2)
    assert r.stop_reason == "distance"


@pytest.mark.slow  # an in-process trial of up to 2 s of gait
def test_distance_stops_a_trial():
    spec = TrialSpec(terrain="flat", seed=0, cycles=3, distance=0.05, stop_at_edge=False)
    r = run_trial(spec)
    assert r.stop_reason == "distance"
    assert 0.05 <= r.distance < 0.08 and r.gait_time < 2.0


@pytest.mark.slow  # an in-process trial on rg017 until its edge
def test_the_edge_stops_a_trial():
    # head 2 cm inside the far edge of rg017 (160 cm long), facing it
    spec = TrialSpec(terrain="rg017", cycles=3, distance=None, start=StartPose(1.58, 0.0, 0.0))
    r = run_trial(spec)
    assert r.stop_reason == "terrain edge" and r.gait_time < 4.0


def test_the_random_start_is_the_runs():
    from bench.terrain import load_terrain
    from bench.world import random_start

    robot, field = load_robot("mer_n6_point"), load_terrain("rg017")
    want = random_start(robot, field, np.random.default_rng(7), ahead=0.6)
    # the start is drawn before the trial runs: a tenth of a second of gait tells it
    r = run_trial(TrialSpec(terrain="rg017", seed=7, cycles=1, distance=0.6, duration=0.1))
    assert r.start == (want.x, want.y, want.yaw) and r.stop_reason == "duration"


def test_aggregate_mean_sd_cv():
    from bench.trial import TrialResult

    spec = TrialSpec()

    rows = [TrialResult("r", "t", "open", s, (0, 0, 0), "cycles", 6.0, 3.0, 0.0, 0.0,
                        cm, cm / 85, 0.5, (), (), 0.85, 1.0) for s, cm in enumerate([30.0, 34.0])]
    a = aggregate(rows)
    assert a.n == 2 and a.mean_cm == pytest.approx(32.0)
    assert a.sd_cm == pytest.approx(math.sqrt(8.0))          # sample sd of (30, 34)
    assert a.cv_bl == pytest.approx(math.sqrt(8.0) / 32.0)
    assert [s.seed for s in seeded(spec, [4, 5])] == [4, 5]


def test_cli_writes_a_csv_and_a_table(tmp_path, capsys):
    out = tmp_path / "t.csv"
    code = main(["trial", "--seeds", "1", "--cycles", "1", "--distance", "0.02", "--quiet",
                 "--csv", str(out)])
    assert code == 0
    text = capsys.readouterr().out
    assert "1 trials:" in text and "BL/cycle" in text
    rows = list(csv.DictReader(out.open()))
    assert len(rows) == 1 and rows[0]["stop_reason"] == "distance"
    assert float(rows[0]["distance"]) >= 0.02


@pytest.mark.parametrize("argv, words", [
    (["--seeds", "x"], "--seeds x"),
    (["--cycles", "0"], "--cycles 0"),
    (["--mode", "mimo"], None),
    (["--ab", "pie"], "bad angle"),
    (["--robot", "nope"], "nope"),
])
def test_cli_bad_input_is_one_line(argv, words, capsys):
    with pytest.raises(SystemExit) if words is None else _nothing():
        code = main(["trial", "--quiet", *argv])
        assert code == 2
    err = capsys.readouterr().err.strip().splitlines()
    if words is not None:
        assert len(err) == 1 and words in err[0] and err[0].startswith("merbench: error:")


class _nothing:
    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


@pytest.mark.slow  # one cycle with diagnostics every 5 steps, ~3 s
def test_diagnostics_on_flat_ground(tmp_path):
    r = run_trial(TrialSpec(terrain="flat", seed=0, cycles=1, distance=None,
                            stop_at_edge=False, diagnostics=True, diagnostics_every=5))
    d = r.diagnostics
    assert d.weight == pytest.approx(1.56 * 9.81, rel=0.01)   # urdf/README.md: N = 6 weighs 1.56 kg
    assert d.t.shape == (200,) and d.dt == pytest.approx(0.01)
    # over a gait cycle the ground carries the weight (no aerial phase, bounded COM motion)
    assert d.normal.sum(axis=1).mean() == pytest.approx(d.weight, rel=0.05)
    # on flat ground only the feet touch, and the body stays well above the floor
    # (at rest its boxes clear it by 5.5 - 3.6/2 = 3.7 cm)
    assert d.body_load_share() == 0.0 and d.clearance.min() > 0.01
    assert max(d.at_limit().values()) < 0.05
    d1, d2 = d.slip_per_period()
    assert d1.shape == (1, 12) and (d1 >= 0).all() and (d2 >= 0).all()
    assert 0 < d1.mean() < 0.1 and 0 < d2.mean() < 0.1
    # feet in stance track their (stance) goals well: shoulders within a few degrees
    assert d.tracking_rms()["shoulder_2_L"] < math.radians(5)
    d.save(tmp_path / "d.npz")
    assert set(np.load(tmp_path / "d.npz").files) >= {"normal", "slip", "clearance"}


def test_direct_bus_overrides_every_transfer_of_the_firmwares_bus():
    # A ServoBus method that talks to the port and is not overridden would reach for a
    # port the in-process bus does not have, in the middle of a trial.
    import inspect

    from firmware.mer_gait import bus_client

    base = bus_client.ServoBus
    for name, fn in inspect.getmembers(base, inspect.isfunction):
        if name.startswith("_") or not any(w in inspect.getsource(fn)
                                           for w in ("self.port.", "self.packet.", "sdk.")):
            continue
        mine = DirectBus.__dict__.get(name)
        assert mine is not None, f"DirectBus does not override ServoBus.{name}"
        assert (list(inspect.signature(mine).parameters)
                == list(inspect.signature(fn).parameters)), name
