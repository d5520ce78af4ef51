"""The reference firmware infers the faults no flag reports (docs/firmware.md, "Faults the
firmware infers from what it reads"): an encoder slip, a weak joint, a supply sag. In
process (``bench.trial``: the firmware's own controller on the bus's virtual devices,
bound to the world), with the faults set in the servo physics as ``merbench run
--faults`` sets them; and a clean trial names none.
"""

from __future__ import annotations

import math
import re
from dataclasses import replace

import pytest

from bench.trial import TrialSpec, run_trial
from bench.world import StartPose

pytestmark = pytest.mark.slow      # in-process trials of 3 and 2 cycles

SPEC = TrialSpec(terrain="flat", mode="siso", cycles=3, distance=None, start=StartPose(1.0))
SLIP_DEG = 15.0


def test_a_clean_trial_names_no_fault():
    r = run_trial(SPEC)
    assert r.stop_reason == "cycles" and len(r.duty_hat) == 3
    assert "fault:" not in r.firmware_log, r.firmware_log


def test_a_slip_a_weak_lift_and_a_sag_are_each_named():
    done = set()

    def inject(world):
        bank, names = world.bank, world.joint_names
        if world.time >= 1.5 and "slip" not in done:      # the gait starts at about 1.1 s
            done.add("slip")
            bank.set_fault_state(names.index("shoulder_1_R"),
                                 encoder_offset=math.radians(SLIP_DEG))
            bank.set_fault_state(names.index("lift_2_L"), strength=0.2)
        if world.time >= 3.5 and "sag" not in done:
            done.add("sag")
            for k in range(bank.n):
                bank.set_fault_state(k, supply=0.7)

    r = run_trial(replace(SPEC, cycles=2), on_step=inject)
    log = r.firmware_log
    faults = [ln for ln in log.splitlines() if "fault:" in ln]
    # the slip: a jump of the offset, in one tick, on that servo only (ID 44)
    (slip,) = [ln for ln in faults if "encoder slip" in ln]
    assert "servo ID 44 (shoulder_1_R)" in slip
    jump = float(re.search(r"jumped ([+-][\d.]+) deg", slip).group(1))
    assert abs(jump) == pytest.approx(SLIP_DEG, abs=1.5)
    # the weak lift (ID 65), and no other servo
    weak = [ln for ln in faults if "weak or stalled" in ln]
    assert len(weak) == 1 and "servo ID 65 (lift_2_L)" in weak[0], faults
    # the sag: 70 % of the start-up voltage, read every 25 ticks
    (sag,) = [ln for ln in faults if "sagging" in ln]
    assert "supply at 70 % of its start-up voltage" in sag
    assert len(faults) == 3, faults
