"""Study specs: parsing, the conditions they expand to, and one-line errors that name
the field (through the real command line, as a user sees them)."""

import math
import subprocess
import sys

import pytest

from bench.study.spec import angle_label, load_study, parse_angle, study_names
from firmware_bridge.errors import SpecError

GOOD = """
[study]
title = "t"
trials = 3
seed = 5

[base]
terrain = "flat"
mode = "open"

[[condition]]
a_p = 0
[[condition]]
mode = "siso"

[sweep]
a_b = ["pi/12", "pi/6"]
"""


def write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize("text,value", [
    ("pi/9", math.pi / 9), ("2*pi/9", 2 * math.pi / 9), ("-pi/12", -math.pi / 12),
    ("pi", math.pi), ("5 * pi / 12", 5 * math.pi / 12), (0.35, 0.35), ("0.35", 0.35), (0, 0.0)])
def test_angles(text, value):
    assert parse_angle(text) == pytest.approx(value, abs=1e-15)


@pytest.mark.parametrize("bad", ["pi/x", "pie", "", True, "pi/0", float("nan")])
def test_bad_angles(bad):
    with pytest.raises(ValueError):
        parse_angle(bad)


def test_angle_labels():
    assert [angle_label(a) for a in (0, math.pi / 9, 2 * math.pi / 9, math.pi / 2, 0.3)] == \
        ["0", "π/9", "2π/9", "π/2", "0.300"]


def test_conditions_cross_the_sweep(tmp_path):
    s = load_study(write(tmp_path, GOOD))
    assert s.trials == 3 and s.seed == 5 and s.stop == "cycles" and s.cycles == 3
    got = sorted((c.mode, c.a_p, round(c.a_b, 6)) for c in s.conditions)
    a, b = round(math.pi / 12, 6), round(math.pi / 6, 6)
    assert got == [("open", 0.0, a), ("open", 0.0, b), ("siso", None, a), ("siso", None, b)]
    assert s.n_trials == 12
    assert len({c.key for c in s.conditions}) == 4


def test_a_condition_field_is_not_swept_for_it(tmp_path):
    text = GOOD.replace('[[condition]]\nmode = "siso"', '[[condition]]\nmode = "siso"\na_b = 0.1')
    s = load_study(write(tmp_path, text))
    assert sorted(c.a_b for c in s.conditions if c.mode == "siso") == [0.1]


# slow (the suite's slowest study test): loading resolves a_b = "best" through the
# geometric mechanics for every robot of fig4b1 and fig7b3 (one solve each, cached)
@pytest.mark.slow
def test_every_shipped_study_loads_or_says_what_it_needs():
    names = study_names()
    assert {"fig2b1", "fig2b2", "fig3c4", "fig4a", "fig4b1", "fig5b", "fig5f", "fig6ef",
            "fig7b3", "paper"} <= set(names)
    for name in names:
        try:
            s = load_study(name)
        except SpecError as e:  # only the prediction-dependent A_b may be missing here
            assert "geometric-mechanics module" in str(e), str(e)
            continue
        assert s.include or s.conditions, name
        assert s.figures or s.include, name


def test_paper_has_every_figure():
    p = load_study("paper")
    assert set(p.include) == set(study_names()) - {"paper", "faults"}   # faults: not a figure


BAD = [
    (GOOD.replace("seed = 5", "seed = 5\nspeed = 3"), "study.speed: unknown field"),
    (GOOD.replace("trials = 3", "trials = 0"), "study.trials: must be from 1"),
    (GOOD.replace('mode = "open"', 'mode = "closed"', 1), "mode: must be one of open, siso"),
    (GOOD.replace('"pi/6"]', '"pi/x"]'), 'sweep.a_b[1]: must be an angle'),
    (GOOD.replace('terrain = "flat"', 'terrain = "rg099"'), ".terrain: unknown terrain"),
    (GOOD.replace('[sweep]', '[sweep]\nfoot = ["cleg"]'), "sweep.foot: unknown field"),
    (GOOD.replace('a_p = 0', 'a_p = "3*pi"'), "a_p: must be from 0 to pi/2"),
    (GOOD.replace('stop = "cycles"', '') + '\n[[figure]]\nkind = "pie"\n', "figure[0].kind"),
]


@pytest.mark.parametrize("text,needle", BAD)
def test_bad_spec_fails_in_one_line_naming_the_field(tmp_path, text, needle):
    path = write(tmp_path, text)
    with pytest.raises(SpecError) as e:
        load_study(path)
    assert needle in str(e.value) and str(path) in str(e.value)
    assert "\n" not in str(e.value)


@pytest.mark.parametrize("text,needle", [BAD[0], BAD[3]])
def test_bad_spec_on_the_command_line(tmp_path, text, needle):
    path = write(tmp_path, text)
    r = subprocess.run([sys.executable, "-m", "bench.cli", "study", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2
    err = r.stderr.strip().splitlines()
    assert len(err) == 1 and needle in err[0] and err[0].startswith("merbench: error: "), r.stderr
    assert not (tmp_path / "runs").exists()  # nothing was run


def test_unknown_study_names_the_shipped_ones():
    with pytest.raises(SpecError, match="fig3c4"):
        load_study("fig99")


def test_list_names_them_all():
    r = subprocess.run([sys.executable, "-m", "bench.cli", "study", "--list"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    listed = [line.split()[0] for line in r.stdout.splitlines()]
    assert listed == study_names()
