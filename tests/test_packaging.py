"""The package builds cleanly, as a wheel and as an editable install: no setuptools
warning (pip shows them even under -q), and every data file in the wheel."""

import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture
def source_copy(tmp_path) -> Path:
    """The tracked files alone, so that the build leaves nothing in the checkout."""
    out = subprocess.run(["git", "ls-files"], cwd=ROOT, capture_output=True, text=True)
    if out.returncode != 0:
        pytest.skip("not a git checkout")
    src = tmp_path / "src"
    for rel in out.stdout.splitlines():
        if (ROOT / rel).is_file():
            (src / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(ROOT / rel, src / rel)
    return src


def _build(src: Path, hook: str, out: Path) -> str:
    # No build isolation: the test's own setuptools (a test dependency), offline.
    code = (f"import sys; from setuptools import build_meta as b; "
            f"print(b.{hook}(sys.argv[1]))")
    proc = subprocess.run([sys.executable, "-c", code, str(out)], cwd=src,
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    log = proc.stderr
    assert "Warning" not in log and "deprecated" not in log, log
    return proc.stdout.strip().splitlines()[-1]


@pytest.mark.slow  # builds a wheel (about 3 s)
def test_wheel_builds_without_warnings_and_ships_the_data(source_copy, tmp_path):
    name = _build(source_copy, "build_wheel", tmp_path / "dist")
    names = set(zipfile.ZipFile(tmp_path / "dist" / name).namelist())
    assert "bench/data/servo_models.toml" in names
    assert "firmware_bridge/control_tables/XL430-W250-T.toml" in names
    assert "firmware/mer_gait/default_config.toml" in names
    assert "studies/faults/packet_loss.toml" in names
    assert any(n.startswith("firmware_bridge/librelay") and n.endswith(".so") for n in names)
    assert not any(n.startswith(("tests/", "benchmarks/")) for n in names)


@pytest.mark.slow  # builds an editable wheel (about 3 s)
def test_editable_install_builds_without_warnings(source_copy, tmp_path):
    _build(source_copy, "build_editable", tmp_path / "dist")


def test_ci_runs_the_readmes_test_command():
    # README: ".ci/run runs exactly this test command"
    readme = (ROOT / "README.md").read_text()
    command = next(line for line in readme.splitlines()
                   if line.startswith("python3 -m venv .venv") and "pytest" in line)
    pytest_part = command[command.index(".venv/bin/python -m pytest"):]
    ci = (ROOT / ".ci" / "run").read_text().splitlines()
    assert pytest_part in ci
