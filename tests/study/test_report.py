"""The report's conditions table names what sets each condition apart."""

from __future__ import annotations

import pandas as pd

from bench.study.report import _conditions_table


def _trials(conditions):
    import math

    rows = []
    for c in conditions:
        robot, terrain, mode = c.split("/")[:3]
        rows.append({"condition": c, "robot": robot, "terrain": terrain, "mode": mode,
                     "a_b": None, "a_p": None, "s_n": None, "cm_per_cycle": 30.0,
                     "bl_per_cycle": 0.35, "t_d60_s": 5.0, "duty_factor": 0.5,
                     "a_leg": math.pi / 12 if "a_leg=" in c else None,
                     "stop_reason": "cycles"})
    return pd.DataFrame(rows)


def test_conditions_that_differ_by_fault_firmware_args_or_leg_amplitude_say_so():
    table = _conditions_table(_trials([
        "mer_n6_point/flat/siso/fault=none",
        "mer_n6_point/flat/siso/fault=servo_dead/fw=--on-dead-servo stop",
        "mer_n6_point/flat/open/a_b=0.5236/a_leg=0.2618/period=2.0000"]))
    header, _, *rows = table
    assert "| also |" in header
    assert "| fault=none |" in rows[0]
    assert "| fault=servo_dead, fw=--on-dead-servo stop |" in rows[1]
    assert "| a_leg=π/12, period=2.0000 |" in rows[2]
    assert all(r.count("|") == header.count("|") for r in rows)


def test_a_study_whose_conditions_the_columns_already_tell_apart_has_no_extra_column():
    header, *_ = _conditions_table(_trials(["mer_n6_point/flat/open/a_b=0.5236",
                                            "mer_n6_point/rg017/open/a_b=0.5236"]))
    assert "also" not in header
