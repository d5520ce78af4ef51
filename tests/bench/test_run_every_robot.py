"""End to end: every canonical robot, and a generated one wired unlike any of them, runs
with the reference firmware, which gets the robot from the config the bench writes.

Each run is one short gait cycle (T = 1 s) on flat ground, in lockstep (virtual time,
docs/clocks.md: on a loaded machine a wall-clock run's status replies can miss the SDK's
timeout): start-up (every ID pinged and configured, the Model Numbers checked),
ease-in, one period, torque off.
"""

import json

import pytest

from bench.robot import canonical_names, load_robot
from bench.run import Run, RunConfig

pytestmark = pytest.mark.slow  # a lockstep run of a gait cycle for each robot (9 of them)

FLAT_START = (1.0, 0.0, 0.0)


def one_cycle(tmp_path, robot: str) -> dict:
    cfg = RunConfig(robot=robot, terrain="flat", start=FLAT_START, firmware_mode="open",
                    firmware_args="--cycles 1 --period 1", distance=None, duration=20,
                    run_dir=tmp_path / "run", progress=False, mocap=False, plots=False, clock="lockstep")
    res = Run(cfg).execute()
    summary = json.loads((res.run_dir / "summary.json").read_text())
    log = (res.run_dir / "firmware.log").read_text()
    assert summary["stop_reason"] == "firmware exited" and summary["firmware_exit_code"] == 0, log
    assert res.exit_code == 0
    return summary


@pytest.mark.parametrize("name", canonical_names())
def test_every_canonical_robot_walks_with_the_reference_firmware(name, tmp_path):
    spec = load_robot(name)
    s = one_cycle(tmp_path, name)
    log = (tmp_path / "run" / "firmware.log").read_text()
    assert f"{len(spec.servos)} servos and hub {spec.hub_id} ready" in log
    assert "period 0 " in log
    assert (tmp_path / "run" / "firmware.toml").exists()
    assert s["bus"]["errors"] == 0
    # one cycle of the gait moves the robot forward along its heading
    assert s["distance_m"] > 0.05 * spec.body_length, s["distance_m"]


def test_a_generated_robot_with_its_own_wiring_walks(odd_robot, tmp_path):
    # shuffled IDs, mirrored right legs with their own zeros, reversed hub bits, hub 150,
    # 2 Mbps: a firmware that got any of it wrong would not start, or would not walk
    path = tmp_path / "odd.toml"
    path.write_text(odd_robot.to_toml())
    s = one_cycle(tmp_path, str(path))
    text = (tmp_path / "run" / "firmware.toml").read_text()
    assert "id = 150" in text and "baud = 2000000" in text
    assert s["distance_m"] > 0.05 * odd_robot.body_length, s["distance_m"]
    # the firmware's own duty factor, from the hub bits it was told, agrees with the
    # bench's, from the contacts
    log = (tmp_path / "run" / "firmware.log").read_text()
    d_hat = float(log.split("period 0 d_hat=")[1].split()[0])
    assert d_hat == pytest.approx(s["duty_factor"], abs=0.05) and d_hat > 0.3
