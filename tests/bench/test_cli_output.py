"""What every command's output looks like from outside: no pybullet banner, and a reader
that goes away (``| head``) ends the command quietly."""

import signal
import subprocess
import sys

import pytest


def merbench(*args, **kw):
    return subprocess.run([sys.executable, "-m", "bench.cli", *args], capture_output=True,
                          text=True, timeout=120, **kw)


def test_pybullet_prints_no_banner_through_bench():
    code = "import bench, pybullet; print('only this')"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=60)
    assert out.returncode == 0 and out.stdout == "only this\n" and out.stderr == ""


@pytest.mark.slow  # a real robot inspect with its PNG: pybullet's renderer in a child
def test_a_command_that_uses_pybullet_prints_only_its_own_output(tmp_path):
    out = merbench("robot", "inspect", "mer_n3_point", "--png", str(tmp_path / "r.png"))
    assert out.returncode == 0, out.stderr
    assert "pybullet" not in out.stdout + out.stderr
    assert out.stdout.startswith("robot mer_n3_point")


@pytest.mark.parametrize("args", [("robot", "inspect", "mer_n6_point"),
                                  ("terrain", "inspect", "rg017")])
def test_a_closed_pipe_ends_the_command_without_a_traceback(args):
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", *args], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    p.stdout.close()                       # the reader is gone before the first line
    err = p.stderr.read()
    assert p.wait(timeout=120) == 128 + signal.SIGPIPE
    assert err == ""
