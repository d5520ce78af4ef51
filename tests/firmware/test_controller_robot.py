"""The controller uses the config's per-servo zeros and checks the pinged Model Numbers."""

import math

import pytest

from firmware.mer_gait.config import load_config
from firmware.mer_gait.controller import Controller
from firmware.mer_gait.errors import WrongModelError
from firmware.mer_gait.gait import posture


class PingOnlyBus:
    """Answers every ping with a model per ID; records configure() so start() can end."""

    def __init__(self, models):
        self.models, self.configured = models, False

    def require(self, ids, name_of):
        return {i: self.models.get(i, 1060) for i in ids}

    def hardware_error(self, i):
        return 0

    def input_voltages(self, ids, fast=False):
        return {i: 11.1 for i in ids}

    def configure(self, *a, **k):
        self.configured = True


def three_module_config(tmp_path, servo_extra=""):
    f = tmp_path / "r.toml"
    f.write_text('[ids]\nyaw = [1, 2]\npitch = [21, 22]\nshoulder = [41, 42, 43, 44, 45, 46]\n'
                 'lift = [61, 62, 63, 64, 65, 66]\n[servo]\nreversed = [42]\n' + servo_extra)
    return load_config(f)


def test_goal_positions_use_each_servos_zero_and_direction(tmp_path):
    cfg = three_module_config(tmp_path, "zero_raw_of = { 42 = 1000, 1 = 3000 }\n")
    ctl = Controller(cfg, bus=None)
    p = posture(0.3, cfg.gait)
    goals = ctl.goals_of(p)
    pulse = 4096 / (2 * math.pi)
    assert goals[1] == 3000 + round(p.yaw[0] * pulse)
    assert goals[42] == 1000 - round(p.shoulder[0, 1] * pulse)   # reversed
    assert goals[43] == 2048 + round(p.shoulder[1, 0] * pulse)


def test_a_servo_of_the_wrong_model_stops_start_up_before_any_write(tmp_path):
    cfg = three_module_config(tmp_path, "models = { 41 = 1220, 1 = 1060 }\n")
    bus = PingOnlyBus({41: 1220})
    Controller(cfg, bus).start()
    assert bus.configured
    bus = PingOnlyBus({41: 1060})
    with pytest.raises(WrongModelError, match=r"servo ID 41 \(shoulder_0_L\) is Model Number "
                                              r"1060, the config expects 1220"):
        Controller(cfg, bus).start()
    assert not bus.configured and WrongModelError.exit_code == 4
