"""The robustness study end to end, in a small variant of ``studies/faults.toml`` (one
seeded trial of a clean baseline and of one fault of the suite, 3 cycles, lockstep): the
table, the per-fault summary and the figure, with what the reference firmware did.
"""

from __future__ import annotations

import pandas as pd
import pytest

from bench.cli import main

pytestmark = pytest.mark.slow      # two lockstep trials of about 8 s of sim time

SMALL = """
[study]
title = "Robustness, small"
stop = "cycles"
cycles = 3
trials = 1

[base]
robot = "mer_n6_point"
terrain = "flat"
mode = "siso"

[[condition]]

[sweep]
fault = ["none", "encoder_offset"]
"""


def test_a_small_fault_study_reports_survived_detected_and_distance_lost(tmp_path):
    spec = tmp_path / "small.toml"
    spec.write_text(SMALL)
    out = tmp_path / "study"
    assert main(["study", str(spec), "--out", str(out), "--workers", "1", "--quiet"]) == 0
    trials = pd.read_csv(out / "trials.csv")
    assert sorted(trials["fault"].fillna("none")) == ["encoder_offset", "none"]
    base = trials[trials["fault"].fillna("none") == "none"].iloc[0]
    # the clean baseline: the firmware named nothing
    log = (out / base["run_dir"] / "firmware.log").read_text()
    assert "fault:" not in log and not base["detected"]
    # the slipped encoder (15 deg at 4 s, docs/faults.md): named, walked on
    per_fault = pd.read_csv(out / "faults.csv")
    (row,) = per_fault.to_dict("records")
    assert row["fault"] == "encoder_offset" and row["trials"] == 1
    assert row["survived"] == 1.0 and row["detected"] == 1.0 and row["kept_running"] == 1.0
    assert row["distance_lost_cm_median"] == row["distance_lost_cm_median"]   # not NaN
    per_trial = pd.read_csv(out / "fault_trials.csv")
    assert list(per_trial["distance_lost_cm"]) == pytest.approx(
        [base["distance_cm"] - trials[trials["fault"] == "encoder_offset"]["distance_cm"].iloc[0]],
        abs=1e-3)
    assert (out / "figures" / "faults.png").stat().st_size > 10_000
