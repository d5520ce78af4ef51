"""Runs a study's trials that are not yet in its table, on a local pool or on Ray.

Each trial is its own ``merbench run`` process (own ports, seam and run directory), so
trials are independent however many run at once. The local pool keeps ``workers`` of
them running; the Ray backend submits each as a task (``num_cpus=1``). Rows are written
as trials finish, whichever finishes first; the table is ordered by completion, and
``(condition, trial)`` is its key.

Ctrl-C (or SIGTERM) stops the running trials (each leaves a run directory flagged
interrupted, and no row), keeps every finished row, and exits 130; running the study
again runs only what is missing.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from concurrent.futures import FIRST_COMPLETED, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

from firmware_bridge.errors import MerbenchError

from . import trial as trial_mod
from .spec import StudySpec
from .table import CYCLE_COLUMNS, TRIAL_COLUMNS, AppendTable, done_keys
from .trial import Trial, trials_of


@dataclass
class StudyRun:
    """What one invocation did."""

    out: Path
    total: int
    skipped: int
    ran: int = 0
    failed: list[str] = field(default_factory=list)
    failed_attempts: int = 0      # attempts that failed (each in failures.jsonl)
    interrupted: bool = False
    wall_s: float = 0.0


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)


def run_study(spec: StudySpec, out: Path, workers: int | None = None, backend: str = "local",
              address: str | None = None, progress: bool = True,
              clock: str | None = "auto", rt_priority: int | None = None,
              retries: int = 2, launcher: str = "fork",
              firmware: str | None = None) -> StudyRun:
    """Run the trials of ``spec`` missing from ``out/trials.csv``.

    Args:
        out: the study's directory (tables, ``runs/``, figures, report).
        workers: trials at once (default: the cores); on Ray, the local instance's CPUs.
        backend: "local" (a pool on this machine) or "ray".
        address: a Ray cluster's address (``ray start --head`` prints it); None starts
            a local instance.
        clock: "auto" uses ``--clock lockstep`` when ``merbench run`` offers it.
        retries: attempts after a trial's run failed (``run_trial_retrying``).
        launcher: how each trial's ``merbench run`` starts (``bench.study.launch``):
            "fork", from a server that has imported the bench, or "exec", a fresh
            interpreter.
        firmware: a firmware command (``{port}`` in it) instead of the reference one.
        rt_priority: passed to every trial's ``merbench run --rt-priority`` (None: its
            default). With more than one trial at once, trials run with ``--no-pin``:
            each would otherwise pin its world to the same CPU.
    """
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    workers = workers or default_workers()
    if workers < 1:
        raise MerbenchError(f"--workers {workers}: must be at least 1")
    trial_mod.check_firmware_supports(spec.conditions)
    if clock == "auto":
        clock = trial_mod.default_clock()
    pin = workers == 1 and backend == "local"
    table = AppendTable(out / "trials.csv", TRIAL_COLUMNS)
    cycles = AppendTable(out / "cycles.csv", CYCLE_COLUMNS)
    done = done_keys(table)
    cycles.keep_only(done)   # cycles of a trial whose row a crash cut off: it runs again
    todo = [t for t in trials_of(spec, clock, rt_priority, pin, launcher, firmware)
            if t.key not in done]
    for t in todo:  # a start that cannot be placed fails now, not in a worker
        try:
            trial_mod.start_pose(t)
        except MerbenchError as e:
            raise MerbenchError(f"condition {t.condition.key}: {e}") from None
    res = StudyRun(out, spec.n_trials, spec.n_trials - len(todo))
    failures = out / "failures.jsonl"
    t0 = time.monotonic()
    bar = _progress(spec, res, progress)

    def record(r: dict[str, Any]) -> None:
        if r.get("bad_input"):  # every trial would be refused alike: stop the study
            raise _BadInput(f"condition {r['key'][0]} trial {r['key'][1]}: merbench run "
                            f"refused the trial: {r['error'].split(': ', 1)[-1]}")
        attempts = r.pop("failed_attempts", [])
        if attempts:
            with open(failures, "a") as f:
                for a in attempts:
                    f.write(json.dumps({"utc": _utc(), **a}) + "\n")
        res.failed_attempts += len(attempts)
        if "row" in r:
            cycles.append(r["cycles"])   # the trial's own row last: it marks the trial done
            table.append([r["row"]])
            res.ran += 1
        elif r.get("key") and not r.get("interrupted"):
            res.failed.append(f"{r['key'][0]} trial {r['key'][1]}: {r['error']}")
            bar.write(f"merbench: trial failed: {res.failed[-1]}", file=sys.stderr)
        bar.update(1)

    # Ctrl-C and SIGTERM only set a flag; the loops act on it between two trials' rows,
    # so a row is never cut off from its counts and cycles by the interrupt
    old = {}
    if _main_thread():
        for sig in (signal.SIGINT, signal.SIGTERM):
            old[sig] = signal.signal(sig, _flag_interrupt)
    _INTERRUPTED.clear()
    try:
        if todo:
            if backend == "ray":
                _run_ray(todo, out, workers, address, record, retries)
            elif backend == "local":
                _run_local(todo, out, workers, record, retries)
            else:
                raise MerbenchError(f"--backend {backend}: must be local or ray")
    except KeyboardInterrupt:
        res.interrupted = True
    except _BadInput as e:
        raise MerbenchError(str(e)) from None
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        bar.close()
        res.wall_s = time.monotonic() - t0
        _log_session(out, spec, res, workers, backend, clock)
    return res


class _BadInput(KeyboardInterrupt):
    """Raised by ``record`` to stop the study as an interrupt does (every running
    trial is stopped), then reported as the one-line error it is."""


def _utc() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="seconds")


def _main_thread() -> bool:
    return threading.current_thread() is threading.main_thread()


_INTERRUPTED = threading.Event()


def _flag_interrupt(signum, frame):
    _INTERRUPTED.set()


def _check_interrupt() -> None:
    """Raise KeyboardInterrupt at a safe point once Ctrl-C or SIGTERM came."""
    if _INTERRUPTED.is_set():
        raise KeyboardInterrupt


def _progress(spec: StudySpec, res: StudyRun, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=res.total, initial=res.skipped, unit="trial", desc=spec.name,
                disable=not enabled, dynamic_ncols=True, smoothing=0.1, file=sys.stderr)


def _log_session(out: Path, spec: StudySpec, res: StudyRun, workers: int, backend: str,
                 clock: str | None) -> None:
    """Append this invocation to ``study.json`` (the report's wall time is their sum)."""
    from bench.run_dir import write_json_atomic

    path = out / "study.json"
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError):
        data = {"study": spec.name, "source": spec.source, "sessions": []}
    data["sessions"].append({"utc": _utc(), "wall_s": round(res.wall_s, 3), "ran": res.ran,
                             "skipped": res.skipped, "failed": len(res.failed),
                             "interrupted": res.interrupted, "workers": workers,
                             "backend": backend, "clock": clock or "wall"})
    write_json_atomic(path, data)


def _run_local(todo: list[Trial], out: Path, workers: int, record: Callable,
               retries: int) -> None:
    stop = threading.Event()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        pending = set()
        it = iter(todo)
        try:
            for t in it:
                pending.add(pool.submit(_local_trial, t.to_dict(), str(out), stop, retries))
                if len(pending) >= workers:
                    break
            while pending:
                _check_interrupt()
                finished, pending = wait(pending, timeout=0.5, return_when=FIRST_COMPLETED)
                for f in finished:
                    record(f.result())
                    nxt = next(it, None)
                    if nxt is not None:
                        pending.add(pool.submit(_local_trial, nxt.to_dict(), str(out), stop, retries))
        except KeyboardInterrupt:
            stop.set()
            trial_mod.interrupt_all()
            deadline = time.monotonic() + 20
            for f in pending:  # running trials stop; what they leave is not a row
                try:
                    f.result(timeout=max(deadline - time.monotonic(), 0.1))
                except Exception:
                    trial_mod.interrupt_all(signal.SIGKILL)
            raise


def _local_trial(trial_d, out, stop: threading.Event, retries: int):
    if stop.is_set():
        return {"error": "not started (interrupted)", "key": []}
    return trial_mod.run_trial_retrying(trial_d, out, 0 if stop.is_set() else retries)


def _run_ray(todo: list[Trial], out: Path, workers: int, address: str | None,
             record: Callable, retries: int) -> None:
    try:
        import ray
    except ImportError:
        raise MerbenchError("--backend ray needs Ray: pip install 'merbench[ray]'") from None
    started = not ray.is_initialized()
    if started:
        kw: dict[str, Any] = {"include_dashboard": False, "log_to_driver": False,
                              "configure_logging": False}
        if address is None:
            kw["num_cpus"] = workers
        try:
            ray.init(address=address, **kw)
        except Exception as e:   # a cluster not there, a local instance that did not start
            where = f"reach the Ray cluster at {address}" if address else "start a local Ray instance"
            raise MerbenchError(f"--backend ray: could not {where}: {type(e).__name__}: "
                                f"{str(e).splitlines()[0] if str(e) else ''}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(trial_mod.run_trial_retrying)
        pending = {remote.remote(t.to_dict(), str(out), retries): t for t in todo}
        try:
            while pending:
                _check_interrupt()
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=0.5)
                for ref in ready:
                    t = pending.pop(ref)
                    try:
                        r = ray.get(ref)
                    except Exception as e:  # the task itself died (node lost, worker crash)
                        r = {"error": f"ray task failed: {type(e).__name__}: {e}",
                             "key": list(t.key)}
                    record(r)
        except KeyboardInterrupt:
            for ref in pending:
                ray.cancel(ref)   # a KeyboardInterrupt in the task: it stops its run
            for ref in pending:
                try:
                    ray.get(ref, timeout=15)
                except Exception:
                    pass
            raise
    finally:
        if started:
            ray.shutdown()
