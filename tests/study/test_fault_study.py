"""The robustness study end to end, in a small variant of ``studies/faults.toml`` (one
seeded trial of a clean baseline and of one fault of the suite, 3 cycles, lockstep): the
table, the per-fault summary and the figure, with what the reference firmware did.
"""

from __future__ import annotations

import json

import pandas as pd
import pytest

from bench.cli import main
from bench.study.trial import fault_columns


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


@pytest.mark.slow      # two lockstep trials of about 8 s of sim time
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
    # the fault's event marks where the log stood when it began: the naming came after
    rd = out / trials[trials["fault"] == "encoder_offset"]["run_dir"].iloc[0]
    (event,) = [e for e in map(json.loads, (rd / "events.jsonl").read_text().splitlines())
                if e["kind"] == "fault"]
    log = (rd / "firmware.log").read_bytes()
    assert 0 < event["firmware_log_bytes"] < len(log)
    assert b"fault:" not in log[:event["firmware_log_bytes"]]
    assert b"fault:" in log[event["firmware_log_bytes"]:]


def _run_dir(tmp_path, log: str, events: list[dict]):
    (tmp_path / "firmware.log").write_text(log)
    (tmp_path / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    return tmp_path


def test_detected_counts_only_what_the_firmware_printed_after_the_fault_began(tmp_path):
    before = "mer_gait: error: servo ID 3 did not answer the ping\n"
    rd = _run_dir(tmp_path, before + "period 0 d_hat=0.5\n", [
        {"t_sim": 0.0, "kind": "firmware_start"},
        {"t_sim": 4.0, "kind": "fault", "fault": "servo_dead", "firmware_log_bytes": len(before)},
        {"t_sim": 9.0, "kind": "fault_end", "fault": "servo_dead"}])
    assert fault_columns(rd, {})["detected"] is False
    with open(rd / "firmware.log", "a") as f:
        f.write("mer_gait: fault: servo ID 23 (pitch_2) is not answering\n")
    assert fault_columns(rd, {})["detected"] is True
    # events that do not say (a run from before the field): the whole log counts
    (tmp_path / "old").mkdir()
    rd2 = _run_dir(tmp_path / "old", before, [{"t_sim": 4.0, "kind": "fault"}])
    assert fault_columns(rd2, {})["detected"] is True
