"""``merbench terrain``: generate, inspect (with the PNG), import, list, and bad input."""

import cv2
import numpy as np
import pytest

from bench.cli import main
from bench.terrain import load_terrain
from bench.terrain.heightmap import render_heightmap


def test_generate_for_a_target_rg_writes_a_loadable_spec(tmp_path, capsys):
    rc = main(["terrain", "generate", "--rg-target", "0.25", "--size", "200x100", "--increment",
               "1", "--seed", "4", "--name", "mine", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert rc == 0
    f = load_terrain(tmp_path / "mine.toml")
    assert f.heights_m.shape == (20, 10) and abs(f.rg - 0.25) < 0.01
    assert f"Rg       {f.rg:.4f}" in out
    # the written spec regenerates the same field
    rc = main(["terrain", "generate", str(tmp_path / "mine.toml"), "--name", "again",
               "--out", str(tmp_path)])
    assert rc == 0
    np.testing.assert_array_equal(load_terrain(tmp_path / "again.csv").heights_m, f.heights_m)


def test_generate_options_override_the_spec(tmp_path, capsys):
    from bench.paths import terrains_dir
    rc = main(["terrain", "generate", str(terrains_dir() / "rg032.toml"), "--seed", "9",
               "--name", "other", "--out", str(tmp_path)])
    assert rc == 0
    f, ref = load_terrain(tmp_path / "other.toml"), load_terrain("rg032")
    assert f.generator.seed == 9 and f.generator.sd == ref.generator.sd
    assert not np.array_equal(f.heights_m, ref.heights_m)
    assert f.rg == pytest.approx(ref.rg)  # quota: the seed only moves blocks


def test_inspect_prints_stats_and_writes_the_height_map(tmp_path, capsys):
    png = tmp_path / "rg032.png"
    assert main(["terrain", "inspect", "rg032", "--png", str(png)]) == 0
    out = capsys.readouterr().out
    f = load_terrain("rg032")
    assert "300 x 50 cm" in out and "150 blocks" in out and f"Rg       {f.rg:.4f}" in out
    img = cv2.imread(str(png))
    np.testing.assert_array_equal(img, render_heightmap(f))


def test_height_map_pixels_show_the_right_block_in_the_right_place():
    f = load_terrain("rg017")
    k = 24
    img = render_heightmap(f, px_per_block=k, top_cm=12)
    lut = cv2.applyColorMap(np.arange(256, dtype=np.uint8)[:, None], cv2.COLORMAP_VIRIDIS)[:, 0]
    left, top = 70, 40  # the margins the renderer uses
    for r, c in [(0, 0), (15, 7), (3, 5)]:
        u = left + r * k + k // 2               # +x to the right
        v = top + (f.cols - 1 - c) * k + k // 2  # +y up
        level = int(round(f.heights_m[r, c] * 100 / 12 * 255))
        np.testing.assert_array_equal(img[v, u], lut[level])


def test_import_a_lab_grid(tmp_path, capsys):
    grid = tmp_path / "lab.csv"
    grid.write_text("# typed in the lab\n5,7.5\n0,12\n2.5,2.5\n")
    rc = main(["terrain", "import", str(grid), "--name", "lab1", "--out", str(tmp_path / "t")])
    assert rc == 0
    f = load_terrain(tmp_path / "t" / "lab1.toml")
    np.testing.assert_allclose(f.heights_m * 100, [[5, 7.5], [0, 12], [2.5, 2.5]])
    assert f.generator is None and f.name == "lab1"
    assert "3 x 2 = 6 blocks" in capsys.readouterr().out


@pytest.mark.parametrize("argv_tail, message", [
    (["inspect", "rg099"], "unknown terrain 'rg099'"),
    (["generate", "--name", "x", "--size", "155x80"], "length 155 cm is not a positive whole number"),
    (["generate", "--name", "x", "--size", "big"], "--size: expected LENGTHxWIDTH"),
    (["generate", "--name", "x", "--rg-target", "0.2", "--sd", "2"], "either --rg-target or --sd"),
    (["generate", "--name", "x", "--rg-target", "0.9"], "out of reach"),
    # bounded like the spec loader, before any array is allocated
    (["generate", "--name", "x", "--size", "1000000x100000"], "--size: 100000 x 10000 blocks: more than"),
    (["generate", "--name", "x", "--increment", "0.00001"], "--increment: 1e-05 cm makes 1.2e+06 height"),
    (["generate", "--name", "x", "--seed", "-1"], "seed must be non-negative"),
    (["inspect", "flat", "--png", "map.jpg"], "use a .png name"),
    (["inspect", "flat", "--png", "/nonexistent/dir/map.png"], "no such folder"),
])
def test_bad_input_is_one_line_and_nonzero(tmp_path, capsys, argv_tail, message):
    argv = ["terrain", *argv_tail]
    if argv_tail[0] == "generate":
        argv += ["--out", str(tmp_path)]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("merbench: error: ") and message in err


def test_bad_csv_import_is_one_line_naming_the_cell(tmp_path, capsys):
    grid = tmp_path / "bad.csv"
    grid.write_text("1,2,3\n4,five,6\n")
    assert main(["terrain", "import", str(grid), "--name", "b", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err == f"merbench: error: {grid}: line 2, column 2: not a number: 'five'\n"
    assert not (tmp_path / "b.toml").exists()


def test_terrain_without_an_action_prints_help(capsys):
    assert main(["terrain"]) == 2
    assert "generate" in capsys.readouterr().out


def test_list_shows_the_canonical_terrains(capsys):
    assert main(["terrain", "list"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert [line.split()[0] for line in out] == ["flat", "rg017", "rg032"]
