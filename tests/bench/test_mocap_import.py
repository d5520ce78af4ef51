"""`merbench mocap import`: real Motive exports (tests/bench/data/motive) into a run
directory, on the run's clock, in metres, read back with the standard library's csv."""

import csv
import datetime as dt
import json
from pathlib import Path

import numpy as np
import pytest

from bench.cli import main
from bench.mocap.motive_csv import read_motive_csv
from bench.mocap.take_import import capture_start, import_take
from firmware_bridge.errors import MerbenchError

DATA = Path(__file__).parent / "data" / "motive"
BODIES = DATA / "rigid_bodies_100hz.csv"      # frames 72210-72230 at 722.10-722.30 s
MARKERS = DATA / "markers_30hz_mm.csv"        # millimetres, frames 0-4


def real_run(tmp_path, sim_time=10.0, **meta) -> Path:
    run = tmp_path / "real"
    run.mkdir()
    (run / "meta.json").write_text(json.dumps({"kind": "real", "robot": "mer_n6_point",
                                               "terrain": "flat", **meta}))
    (run / "summary.json").write_text(json.dumps({"sim_time_s": sim_time, "status": "completed"}))
    return run


def rows(path):
    """Data rows of a Motive CSV, read with the csv module: {frame: row}."""
    with open(path, newline="") as f:
        table = list(csv.reader(f))
    at = next(i for i, r in enumerate(table) if r[:1] == ["Frame"])
    return table[: at + 1], {int(r[0]): r for r in table[at + 1:] if r}


def test_a_rigid_body_take_lands_on_the_run_clock(tmp_path, capsys):
    run = real_run(tmp_path)
    assert main(["mocap", "import", str(run), str(BODIES), "--offset", "-722.1",
                 "--rigid-body", "device05"]) == 0
    part = json.loads(capsys.readouterr().out)
    assert part["frames"] == 21 and part["dropped_outside_run"] == 0
    head, src = rows(BODIES)
    _, out = rows(run / "mocap.csv")
    assert sorted(out) == list(range(72210, 72231))          # Motive's frame numbers kept
    names = head[3]
    cols = [j for j, n in enumerate(names) if n == "device05"][:7]   # quaternion, position
    for frame, r in src.items():
        assert float(out[frame][1]) == pytest.approx(float(r[1]) - 722.1, abs=1e-6)
        got = out[frame][2:9]
        if r[cols[0]] == "":                                     # untracked in the take
            assert got == [""] * 7
        else:
            assert [float(x) for x in got] == pytest.approx([float(r[j]) for j in cols],
                                                            abs=1e-6)
    assert part["rigid_body"] == "device05"
    assert part["rigid_body_tracked"] == pytest.approx(20 / 21, abs=1e-4)
    loc = part["locomotion"]
    assert loc["duration"] == pytest.approx(0.2, abs=1e-6)
    assert (run / "trajectory.png").stat().st_size > 0        # a real run: the plots are these
    summary = json.loads((run / "summary.json").read_text())
    assert summary["mocap"]["take"] == BODIES.name and summary["status"] == "completed"


def test_millimetres_become_metres_and_markers_are_kept(tmp_path):
    run = real_run(tmp_path)
    part = import_take(run, MARKERS, offset=1.0, plots=False)
    assert part["units"] == "Millimeters" and part["rigid_body"] is None
    take = read_motive_csv(run / "mocap.csv")
    src = read_motive_csv(MARKERS)
    assert take.marker_names == src.marker_names
    np.testing.assert_allclose(take.markers, src.markers / 1000, atol=5.1e-7)   # %.6f m: 1 um
    np.testing.assert_allclose(take.times, src.times + 1.0, atol=1e-6)
    assert take.header["Length Units"] == "Meters"


def test_the_default_offset_comes_from_the_two_start_times(tmp_path):
    start = capture_start(read_motive_csv(BODIES).header)
    assert start is not None and start.microsecond == 695000
    run = real_run(tmp_path, sim_time=1.0,
                   created_utc=(start + dt.timedelta(seconds=722.0)).isoformat())
    part = import_take(run, BODIES, plots=False)
    assert part["offset_s"] == pytest.approx(-722.0, abs=1e-6)
    assert part["frames"] == 21                                # 0.1 .. 0.3 s of the run


def test_bad_imports_are_one_line_errors(tmp_path):
    run = real_run(tmp_path, sim_time=1.0)
    with pytest.raises(MerbenchError, match="no frame of the take falls in the run"):
        import_take(run, BODIES, offset=5.0)
    with pytest.raises(MerbenchError, match="no rigid body 'nope'"):
        import_take(run, BODIES, offset=-722.1, rigid_body="nope")
    with pytest.raises(MerbenchError, match="not a run directory"):
        import_take(tmp_path, BODIES, offset=0.0)
    import_take(run, BODIES, offset=-722.1, plots=False)
    assert main(["mocap", "import", str(run), str(BODIES), "--offset", "-722.1"]) == 2
    assert main(["mocap", "import", str(run), str(BODIES), "--offset", "-722.1",
                 "--replace", "--no-plots"]) == 0
    bad = tmp_path / "bad.csv"
    bad.write_text(BODIES.read_text().replace("Length Units,Meters", "Length Units,Inches"))
    with pytest.raises(MerbenchError, match="Length Units 'Inches'"):
        import_take(run, bad, offset=-722.1, replace=True)
