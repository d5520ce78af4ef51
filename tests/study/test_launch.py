"""How a study starts a trial's ``merbench run`` (``bench.study.launch``): forked from a
server that has imported the bench, or a fresh interpreter; either way the trial's exit
code and output are merbench's own, and it runs in a session of its own."""

from __future__ import annotations

import os
import signal
import sys

import pytest

from bench.study.launch import Child


@pytest.mark.parametrize("launcher", ["fork", "exec"])
def test_a_trial_exits_with_merbenchs_code_and_its_output(launcher):
    ok = Child([sys.executable, "-m", "bench.cli", "run", "--help"], launcher)
    assert ok.wait(timeout=120) == 0
    assert ok.output().startswith("usage: merbench run")
    bad = Child([sys.executable, "-m", "bench.cli", "run", "--clock", "nonesuch"], launcher)
    assert bad.wait(timeout=120) == 2                       # merbench's bad input
    text = bad.output()
    assert "--clock" in text and "Traceback" not in text
    assert bad.output() == ""                               # read once; the file is gone


def test_a_forked_trial_has_its_own_session_and_stops_on_sigint(tmp_path):
    # bus serve waits for Ctrl-C: the trial leads its own session (the study signals
    # the whole group), and SIGINT ends it as a user's Ctrl-C does (exit 0)
    spec = tmp_path / "bus.toml"
    spec.write_text('[[device]]\nid = 1\nmodel = "XL430-W250-T"\n')
    c = Child([sys.executable, "-m", "bench.cli", "bus", "serve", "--spec", str(spec),
               "--link", str(tmp_path / "tty")], "fork")
    try:
        import time
        end = time.monotonic() + 120
        while not (tmp_path / "tty").exists():
            assert c.poll() is None and time.monotonic() < end, c.output()
            time.sleep(0.05)
        assert os.getsid(c.pid) == c.pid != os.getsid(0)
    finally:
        c.signal(signal.SIGINT)
    assert c.wait(timeout=60) == 0, c.output()


def test_the_fork_launcher_runs_merbench_command_lines_only():
    with pytest.raises(ValueError, match="bench.cli"):
        Child([sys.executable, "-c", "pass"], "fork")
    with pytest.raises(ValueError, match="launcher"):
        Child([sys.executable, "-m", "bench.cli"], "thread")
