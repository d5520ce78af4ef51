"""How a study starts a trial's ``merbench run``: a fresh process forked from a server
that has already imported the bench, or a fresh interpreter.

A trial's ``merbench run`` spends about a second of CPU importing Python, numpy, pybullet
and the bench before it builds anything (docs/studies.md, "What a study costs"). The
``fork`` launcher pays that once a study: a ``multiprocessing`` fork server imports the
modules in ``PRELOAD`` when the first trial starts, and forks every trial from it. Each
trial is still its own process, started clean (no world, bus, port or seam exists in
the server), with its own session, its own ports, seam and run directory, running
``merbench run``'s own command line (``bench.cli.main``) and exiting with its exit code.
The ``exec`` launcher is the plain ``python -m bench.cli run ...`` (the benchmark
compares the two).
"""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys
import tempfile
from pathlib import Path

LAUNCHERS = ("fork", "exec")

# What a trial's merbench run imports (python -X importtime of one, lockstep and wall):
# loaded once in the fork server; a module missed here is imported by the trial itself.
# Not bench.cli: a study run as ``python -m bench.cli`` has it as its main module, which
# multiprocessing runs again in each child (runpy warns when it is already imported).
PRELOAD = ["numpy", "numpy.random", "numpy.ma", "importlib.metadata",
           "bench.commands.run", "bench.run", "bench.run.run", "bench.run.lockstep_clock",
           "bench.world", "bench.terrain.pybullet_loader", "pybullet"]

_CTX = None


def _context():
    global _CTX
    if _CTX is None:
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(PRELOAD)
        _CTX = ctx
    return _CTX


class Child:
    """A started trial: ``pid`` (its own process group), ``poll``, ``wait``, and the
    output it wrote (stdout and stderr together), as from a ``subprocess.Popen``."""

    def __init__(self, argv: list[str], launcher: str = "fork"):
        if launcher not in LAUNCHERS:
            raise ValueError(f"launcher {launcher!r}: must be one of {LAUNCHERS}")
        if launcher == "fork" and argv[1:3] != ["-m", "bench.cli"]:
            raise ValueError("the fork launcher runs bench.cli command lines only")
        fd, self._log = tempfile.mkstemp(prefix="merbench-trial-", suffix=".out")
        os.close(fd)
        if launcher == "exec":
            with open(self._log, "wb") as log:
                self._proc = subprocess.Popen(argv, stdout=log, stderr=subprocess.STDOUT,
                                              stdin=subprocess.DEVNULL, start_new_session=True)
            self._mp = None
            self.pid = self._proc.pid
        else:
            self._proc = None
            self._mp = _context().Process(target=_main, args=(argv[3:], self._log), daemon=False)
            self._mp.start()
            self.pid = self._mp.pid

    @property
    def returncode(self) -> int | None:
        if self._proc is not None:
            return self._proc.poll()
        return self._mp.exitcode

    def poll(self) -> int | None:
        return self.returncode

    def wait(self, timeout: float | None = None) -> int:
        if self._proc is not None:
            return self._proc.wait(timeout)
        self._mp.join(timeout)
        if self._mp.exitcode is None:
            raise subprocess.TimeoutExpired("merbench run", timeout)
        return self._mp.exitcode

    def output(self) -> str:
        """What the trial printed; the temporary file is removed."""
        try:
            return Path(self._log).read_text(errors="replace")
        except OSError:
            return ""
        finally:
            Path(self._log).unlink(missing_ok=True)

    def signal(self, sig: int) -> None:
        """``sig`` to the trial's process group (its firmware and bus with it)."""
        try:
            os.killpg(self.pid, sig)
        except ProcessLookupError:   # not yet its own group (just forked), or gone
            try:
                os.kill(self.pid, sig)
            except ProcessLookupError:
                pass


def _main(argv: list[str], log: str) -> None:
    """The forked trial: its own session, its output to ``log``, merbench's exit code."""
    os.setsid()
    fd = os.open(log, os.O_WRONLY | os.O_APPEND)
    devnull = os.open(os.devnull, os.O_RDONLY)
    os.dup2(devnull, 0)
    os.dup2(fd, 1)
    os.dup2(fd, 2)
    os.close(fd)
    os.close(devnull)
    sys.stdin = open(0, closefd=False)
    sys.stdout = open(1, "w", buffering=1, closefd=False)
    sys.stderr = open(2, "w", buffering=1, closefd=False)
    sys.argv = ["merbench", *argv]
    from bench.cli import main

    code = main(argv)
    sys.stdout.flush()
    sys.stderr.flush()
    sys.exit(code)
