"""merbench robot generate / inspect / picture through bench.cli.main."""

import cv2
import pytest

from bench.cli import main
from bench.robot import default_robot_spec, load_robot
from bench.robot.urdf_gen import urdf_text


def test_generate_from_options_and_from_spec(tmp_path, capsys):
    assert main(["robot", "generate", "--pairs", "4", "--foot", "cleg", "--out",
                 str(tmp_path)]) == 0
    spec = load_robot(str(tmp_path / "mer_n4_cleg.toml"))
    assert spec == default_robot_spec(4, "cleg")
    assert (tmp_path / "mer_n4_cleg.urdf").read_text() == urdf_text(spec)
    edited = spec.to_toml().replace('name = "mer_n4_cleg"', 'name = "mine"').replace(
        "yaw_0 = { id = 1,", "yaw_0 = { id = 9,")
    (tmp_path / "in.toml").write_text(edited)
    out = tmp_path / "out"
    assert main(["robot", "generate", str(tmp_path / "in.toml"), "--out", str(out)]) == 0
    assert load_robot(str(out / "mine.toml")).servo("yaw_0").id == 9


def test_canonical_regeneration_into_a_folder(tmp_path):
    assert main(["robot", "generate", "--canonical", "--out", str(tmp_path)]) == 0
    assert sorted(p.stem for p in tmp_path.glob("*.urdf")) == sorted(
        [f"mer_n{n}_point" for n in range(3, 9)] + ["mer_n5_cleg", "mer_n6_cleg"])


@pytest.mark.slow  # one robot's geometric-mechanics prediction (A_SC, A_b*, the stride)
def test_inspect_prints_ids_lengths_and_a_sc(capsys):
    assert main(["robot", "inspect", "mer_n6_point"]) == 0
    out = capsys.readouterr().out
    assert "body length 0.8500 m" in out and "leg length 0.0840 m" in out
    assert "A_SC" in out and "foot_5_R=bit 11" in out
    assert any(line.split()[:3] == ["lift_5_R", "72", "XC330-M288-T"]
               for line in out.splitlines())


def test_picture_writes_a_png(tmp_path, capsys):
    png = tmp_path / "r.png"
    assert main(["robot", "picture", "mer_n3_point", str(png)]) == 0
    img = cv2.imread(str(png))
    assert img.shape == (480, 1280, 3)
    # the robot's blue bodies are in both halves, not just the background
    blue = (img[:, :, 0] > 150) & (img[:, :, 2] < 120)
    assert blue[:, :640].sum() > 500 and blue[:, 640:].sum() > 500


def test_unknown_robot_is_one_line_and_exit_2(capsys):
    assert main(["robot", "inspect", "no_such_robot"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "unknown robot" in err[0]


@pytest.mark.slow  # a full geometric-mechanics prediction for each of the 9 canonical robots
def test_inspect_reports_a_sc_and_a_b_star_of_every_canonical_robot_as_documented(capsys):
    # urdf/README.md's table is what inspect prints, for every canonical robot
    import re

    from bench.paths import urdf_dir
    from bench.robot import canonical_names

    table = (urdf_dir() / "README.md").read_text()
    for name in canonical_names():
        assert main(["robot", "inspect", name]) == 0
        out = capsys.readouterr().out
        a_sc = float(re.search(r"^A_SC ([0-9.]+) rad", out, re.M).group(1))
        star = re.search(r"^A_b\* ([0-9.]+) rad|^A_b\* beyond", out, re.M)
        row = re.search(rf"\| {name} \| \d \| [0-9.]+ \| ([0-9.]+) \| [0-9.]+ \| "
                        rf"(> 1.5708|[0-9.]+) \|", table)
        assert row, name
        assert a_sc == pytest.approx(float(row.group(1)), abs=5e-4), name
        if row.group(2).startswith(">"):
            assert star.group(0).startswith("A_b* beyond"), name
        else:
            assert float(star.group(1)) == pytest.approx(float(row.group(2)), abs=2e-3), name
        assert "predicted stride at min(A_SC, A_b*)" in out


def test_inspect_png_adds_the_height_function_beside_the_robot(tmp_path, capsys):
    png = tmp_path / "r.png"
    assert main(["robot", "inspect", "mer_n3_point", "--png", str(png)]) == 0
    img = cv2.imread(str(png))
    assert img.shape[0] == 480 and img.shape[1] > 1280 + 400
    panel = img[:, 1280:]
    red = (panel[:, :, 2] > 150) & (panel[:, :, 0] < 100)
    blue = (panel[:, :, 0] > 150) & (panel[:, :, 2] < 100)
    assert red.sum() > 200 and blue.sum() > 200      # both signs of the height function


def test_inspect_refuses_an_impossible_gait_family_in_one_line(capsys):
    assert main(["robot", "inspect", "mer_n3_point", "--sn", "0"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--sn" in err[0]


def test_firmware_config_prints_what_the_firmware_reads(tmp_path, capsys):
    from firmware.mer_gait.config import load_config

    assert main(["robot", "firmware-config", "mer_n5_cleg"]) == 0
    text = capsys.readouterr().out
    out = tmp_path / "fw.toml"
    assert main(["robot", "firmware-config", "mer_n5_cleg", "--out", str(out)]) == 0
    assert out.read_text() == text
    cfg = load_config(out)
    assert cfg.n_pairs == 5 and cfg.yaw_ids == (1, 2, 3, 4) and cfg.lift_ids[-1] == 70
