"""merbench run's exit codes, through the command line: 0 completed its stop rule,
1 bench failure (also a run that ended at t = 0), 2 bad input, 3 firmware failure,
130 interrupted; summary.json says the same."""

import json
import shlex
import signal
import subprocess
import sys
import time

import pytest

from bench.cli import main

pytestmark = pytest.mark.slow  # each exit code is a real `merbench run` in a child

PY = shlex.quote(sys.executable)
QUICK = ["--terrain", "flat", "--start", "1.0,0,0", "--no-mocap", "--rt-priority", "0",
         "--quiet", "--distance", "0", "--no-plots"]


def firmware(code: str) -> str:
    """A firmware command running ``code`` in Python (it ignores its port)."""
    return f"{PY} -c {shlex.quote(code)} {{port}}"


def run(tmp_path, *args) -> tuple[int, dict]:
    out = tmp_path / "run"
    code = main(["run", "--out", str(out), *QUICK, *args])
    return code, json.loads((out / "summary.json").read_text())


def test_a_run_that_completes_its_stop_rule_exits_0(tmp_path, capsys):
    code, s = run(tmp_path, "--duration", "0.4", "--firmware", firmware("import time; time.sleep(30)"))
    assert (code, s["stop_reason"], s["outcome"], s["exit_code"]) == (0, "duration", "completed", 0)
    assert "outcome         completed (exit 0)" in capsys.readouterr().out


def test_a_firmware_that_fails_exits_3(tmp_path, capsys):
    code, s = run(tmp_path, "--firmware", firmware("import sys, time; time.sleep(0.3); sys.exit(3)"))
    assert (code, s["stop_reason"], s["firmware_exit_code"]) == (3, "firmware crashed", 3)
    assert s["outcome"] == "firmware failure" and s["exit_code"] == 3
    assert "firmware failure (exit 3)" in capsys.readouterr().out


def test_a_bus_process_that_dies_is_a_bench_failure_exit_1(tmp_path):
    # the "firmware" kills the bus process (its PID is in meta.json before it starts)
    meta = tmp_path / "run" / "meta.json"
    kill_bus = (f"import json, os, signal, time; pid = json.load(open({str(meta)!r}))['bus']"
                f"['process_pid']; time.sleep(0.3); os.kill(pid, signal.SIGKILL); time.sleep(30)")
    code, s = run(tmp_path, "--duration", "20", "--firmware", firmware(kill_bus))
    assert (code, s["stop_reason"], s["outcome"]) == (1, "error", "bench failure")
    assert s["interrupted"] is True         # the run did not finish as asked


def test_a_run_that_ends_at_t_0_is_not_a_success(tmp_path):
    code, s = run(tmp_path, "--duration", "0.001", "--firmware", firmware("import time; time.sleep(30)"))
    assert s["stop_reason"] == "duration" and s["sim_time_s"] < 0.1   # with the shutdown
    assert code == 1 and s["outcome"] == "bench failure" and "t = 0" in s["outcome_why"]


def test_bad_input_exits_2(tmp_path, capsys):
    assert main(["run", "--out", str(tmp_path / "run"), "--terrain", "nowhere"]) == 2
    assert main(["run", "--out", str(tmp_path / "run"), "--clock", "sundial"]) == 2
    assert not (tmp_path / "run").exists()


def test_an_interrupted_run_exits_130(tmp_path):
    out = tmp_path / "int"
    p = subprocess.Popen([sys.executable, "-m", "bench.cli", "run", "--out", str(out), *QUICK,
                          "--firmware", firmware("import time; time.sleep(60)")],
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line, deadline = "", time.monotonic() + 30
    while "bench port" not in line:
        assert time.monotonic() < deadline and p.poll() is None
        line = p.stdout.readline()
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    text, _ = p.communicate(timeout=30)
    assert p.returncode == 130, text
    s = json.loads((out / "summary.json").read_text())
    assert (s["stop_reason"], s["outcome"], s["exit_code"]) == ("interrupted", "interrupted", 130)


BURN = "import time\nt = time.process_time()\nwhile time.process_time() - t < {s}: pass\n"


def test_a_firmware_that_exits_0_completes_the_run_and_its_cpu_is_its_own_tree(tmp_path):
    # 0.8 s of CPU in a child reaped before the run is not the firmware's; 0.3 s in a
    # child the firmware itself runs (and reaps) is.
    subprocess.run([sys.executable, "-c", BURN.format(s=0.8)], check=True)
    fw = f"import subprocess, sys; subprocess.run([sys.executable, '-c', {BURN.format(s=0.3)!r}])"
    code, s = run(tmp_path, "--duration", "30", "--firmware", firmware(fw))
    assert (code, s["stop_reason"], s["firmware_exit_code"]) == (0, "firmware exited", 0)
    cpu = s["cpu"]["firmware_s"]
    assert 0.3 <= cpu < 0.7, cpu            # the burn, plus two interpreters' start-up
    # the summary rounds seconds and fractions to 3 decimals: the fraction from the rounded
    # figures is within what those roundings allow (a run of half a second: 0.0025)
    wall = s["wall_time_s"]
    frac = cpu / wall
    assert s["cpu"]["firmware_fraction"] == pytest.approx(frac, abs=5e-4 + 5e-4 * (1 + frac) / wall)


def test_a_firmware_that_fails_its_shutdown_exits_3(tmp_path):
    # the stop rule is met, then the firmware, told to stop, exits 5 (as the reference
    # firmware does when torque-off is unconfirmed): the run is not a success
    fw = firmware("import signal, sys, time\n"
                  "signal.signal(signal.SIGTERM, lambda *_: sys.exit(5))\n"
                  "time.sleep(30)")
    code, s = run(tmp_path, "--duration", "0.4", "--firmware", fw)
    assert (code, s["stop_reason"], s["firmware_exit_code"]) == (3, "duration", 5)
    assert s["outcome"] == "firmware failure" and s["exit_code"] == 3


def test_a_firmware_without_a_sigterm_handler_still_completes(tmp_path):
    # SIGTERM is how the bench stops a firmware: dying of it is no failure
    code, s = run(tmp_path, "--duration", "0.4", "--firmware", firmware("import time; time.sleep(30)"))
    assert (code, s["firmware_exit_code"]) == (0, -signal.SIGTERM)
