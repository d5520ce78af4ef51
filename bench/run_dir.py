"""One self-describing run directory: meta, logs, events, summary, plots.

Layout (``runs/<UTC stamp>-<label>/``)::

    meta.json       specs, seeds, versions, git commit, command line
    events.jsonl    one JSON object a line: {"t_sim", "t_wall", "kind", ...}
    summary.json    rewritten as the run goes; "status" is "running" until the run
                    ends, so a run killed with SIGKILL still leaves a summary that
                    says it did not finish ("interrupted": true)
    *.csv           logs, flushed at least every ``flush_interval`` seconds
    *.png           plots, drawn at the end

Crash safety: events are flushed as they are written; CSV rows are kept in memory and
handed to a writer thread by ``RunDirectory.flush_if_due()`` (the run loop calls it each
step), which writes them, then the live summary, in that order; JSON files are replaced
atomically (temp file, fsync, rename; the live summary without the fsync), so a reader
never sees half of one. A new
directory appears whole (made under a temporary name, then renamed).
A full disk: the directory holds ``RESERVE_BYTES`` in ``.reserve`` from its start and
gives them back when a write fails (``release_reserve``), so the run's last event and
its final summary still fit; closing a log on a full disk loses only what did not fit.
"""

from __future__ import annotations

import csv
import errno
import io
import json
import os
import platform
import shutil
import subprocess
import sys
import threading
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Iterable

from firmware_bridge.eeprom_store import write_atomic
from firmware_bridge.errors import MerbenchError


RESERVE_NAME = ".reserve"   # space held for the end of a run on a disk that fills up
RESERVE_BYTES = 256 * 1024  # the summary and the last events, many times over


def write_json_atomic(path: Path, data: Any, sync: bool = True) -> None:
    """Replace ``path`` with ``data`` as JSON so that readers see the old or new file
    (``sync``: fsync it, as ``firmware_bridge.eeprom_store.write_atomic``)."""
    write_atomic(path, _json_bytes(data), sync)


def _json_bytes(data: Any) -> bytes:
    return (json.dumps(data, indent=2, sort_keys=False, default=_json_default) + "\n").encode()


class _DiskWriter:
    """A run directory's writes to disk, in a thread of its own and in the order given,
    so the run loop never waits for the disk: the logs' chunks (``put_log``, appended)
    and the live summary (``put_summary``, replacing the file as ``write_atomic`` does,
    without fsync). Measured in the loop's thread on a shared ext4 disk: the rename of
    the live summary blocked it for milliseconds every flush, and a log's flush for up
    to 0.7 s once in a 20 s run.

    A summary given while an older one still waits replaces it, at the end of the queue,
    so a summary never lands before the log rows it counts. An error in the thread is
    raised by the next ``put_*`` (or ``drain(raise_error=True)``), so a full disk still
    reaches the run loop. The thread's Python between its system calls is a few lines,
    so it never holds the GIL long when the loop wakes.
    """

    def __init__(self):
        self._cond = threading.Condition()
        self._jobs: deque[tuple[Any, bytes]] = deque()   # (file object or summary path, data)
        self._busy = False
        self._error: BaseException | None = None
        self._thread: threading.Thread | None = None

    def _put(self, target: Any, data: bytes, replace: bool) -> None:
        with self._cond:
            if self._error is not None:
                e, self._error = self._error, None
                raise e
            if replace:
                self._jobs = deque(j for j in self._jobs if j[0] != target)
            self._jobs.append((target, data))
            self._cond.notify_all()
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name="run-dir-writer", daemon=True)
            self._thread.start()

    def put_log(self, f, data: bytes) -> None:
        """Append ``data`` to the open binary file ``f`` (and flush it to the OS)."""
        self._put(f, data, replace=False)

    def put_summary(self, path: Path, payload: bytes) -> None:
        """Replace ``path`` with ``payload``, atomically."""
        self._put(path, payload, replace=True)

    def drain(self, raise_error: bool = False) -> None:
        """Wait until everything given is on disk (or failed); ``raise_error``: raise
        the thread's error now rather than at the next ``put_*``."""
        with self._cond:
            while self._jobs or self._busy:
                self._cond.wait()
            e = self._error
            if raise_error:
                self._error = None
        if raise_error and e is not None:
            raise e

    def _run(self) -> None:
        while True:
            with self._cond:
                while not self._jobs:
                    self._cond.wait()
                target, data = self._jobs.popleft()
                self._busy = True
            try:
                if isinstance(target, Path):
                    write_atomic(target, data, sync=False)
                else:
                    target.write(data)
                    target.flush()
            except BaseException as e:   # handed to the caller's thread
                with self._cond:
                    self._error = e
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


def _json_default(o: Any) -> Any:
    if hasattr(o, "tolist"):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if hasattr(o, "__dataclass_fields__"):
        from dataclasses import asdict
        return asdict(o)
    return str(o)


LINE_END = "\r\n"          # csv.writer's default line terminator, which CsvLog uses


class CsvLog:
    """A CSV log with a fixed header. Rows are kept in memory until the run directory
    flushes (its ``flush``: handed to its disk writer's thread, so the loop never waits
    for the disk); ``flush()`` here writes everything now (a reader of the file)."""

    def __init__(self, path: Path, header: Iterable[str], disk: _DiskWriter | None = None):
        self.path = path
        self.header = list(header)
        self._file = open(path, "wb")
        self._text = io.StringIO()
        self._writer = csv.writer(self._text)
        self._disk = disk
        self._writer.writerow(self.header)
        self._file.write(self._take())
        self._file.flush()
        self.rows = 0

    def write(self, row: Iterable[Any]) -> None:
        self._writer.writerow(row)
        self.rows += 1

    def write_line(self, line: str) -> None:
        """A row formatted as ``write`` would write it: cells that need no quoting,
        joined by commas, ending in ``LINE_END``. The recorders' per-row path (one
        ``%`` format instead of a cell at a time)."""
        self._text.write(line)
        self.rows += 1

    def _take(self) -> bytes:
        """The rows written since the last call, as bytes."""
        text = self._text.getvalue()
        self._text.seek(0)
        self._text.truncate()
        return text.encode()

    def hand_off(self) -> None:
        """The rows so far to the disk writer's thread (at once without one)."""
        if self._disk is None:
            self.flush()
            return
        data = self._take()
        if data and not self._file.closed:
            self._disk.put_log(self._file, data)

    def flush(self) -> None:
        """Everything written so far to the file, now (after what was handed off)."""
        if self._disk is not None:
            self._disk.drain(raise_error=True)
        data = self._take()
        if not self._file.closed:
            if data:
                self._file.write(data)
            self._file.flush()

    def close(self) -> None:
        try:
            if self._disk is not None:
                self._disk.drain(raise_error=True)
            data = self._take()
            if data and not self._file.closed:
                self._file.write(data)
        except OSError as e:        # a full disk: what did not fit is lost
            if not disk_full(e):
                raise
        _close_file(self._file)


def _close_file(f) -> None:
    """Flush, fsync and close ``f``; on a full disk what did not fit is lost, and the
    file is closed all the same (what was written before stays readable)."""
    if f.closed:
        return
    try:
        f.flush()
        os.fsync(f.fileno())
    except OSError as e:
        if not disk_full(e):
            raise
    finally:
        try:
            f.close()
        except OSError:
            pass


def disk_full(e: BaseException) -> bool:
    """Whether ``e`` says a file could not grow: no space, over the file-size limit
    (RLIMIT_FSIZE) or over quota."""
    return isinstance(e, OSError) and e.errno in (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)


class EventLog:
    """``events.jsonl``: one event a line, flushed immediately (events are rare)."""

    def __init__(self, path: Path, clock_sim=lambda: 0.0):
        self.path = path
        self._file = open(path, "a")
        self._clock_sim = clock_sim
        self._t0 = time.monotonic()
        self.counts: dict[str, int] = {}
        self.lost = 0               # events a full disk had no room for

    def emit(self, kind: str, **fields: Any) -> None:
        rec = {"t_sim": round(float(self._clock_sim()), 6),
               "t_wall": round(time.monotonic() - self._t0, 6), "kind": kind}
        rec.update(fields)
        self.counts[kind] = self.counts.get(kind, 0) + 1
        try:
            self._file.write(json.dumps(rec, default=_json_default) + "\n")
            self._file.flush()
        except OSError as e:        # a full disk: counted in the summary, not written
            if not disk_full(e):
                raise
            self.lost += 1

    def close(self) -> None:
        _close_file(self._file)


class RunDirectory:
    """Creates and fills one run directory.

    Args:
        root: the folder that holds runs (created if missing).
        label: a short name appended to the time stamp.
        flush_interval: seconds of wall time between CSV flushes (<= 0.5 s keeps the
            promise that a SIGKILL loses at most half a second of logs).
    """

    def __init__(self, root: str | Path, label: str = "run", flush_interval: float = 0.5,
                 path: str | Path | None = None):
        if path is not None:
            self.path = Path(path)
        else:
            stamp = datetime.now(timezone.utc).strftime("%Y%m%dT%H%M%SZ")
            self.path = Path(root) / f"{stamp}-{label}"
            n = 1
            while self.path.exists():
                n += 1
                self.path = Path(root) / f"{stamp}-{label}-{n}"
        self.flush_interval = flush_interval
        self._logs: dict[str, CsvLog] = {}
        self._last_flush = time.monotonic()
        self.summary: dict[str, Any] = {"status": "running", "interrupted": True}
        self._live: _DiskWriter | None = None   # the logs' and the live summary's writes
        # A new directory appears whole, with its summary: made under a temporary name
        # and renamed, so a kill at any moment leaves none or one that says "running".
        final = self.path
        fresh = not final.exists()
        if fresh:
            self.path = final.with_name(f".{final.name}.{os.getpid()}.part")
        try:
            self.path.mkdir(parents=True, exist_ok=not fresh)
            self.events = EventLog(self.path / "events.jsonl")
            self.write_summary()
            self._reserve()
            if fresh:
                os.rename(self.path, final)
        except OSError as e:
            raise MerbenchError(f"cannot create run directory {final}: {e.strerror}") from None
        finally:
            if self.path != final and self.path.exists():
                shutil.rmtree(self.path, ignore_errors=True)
        self.path = final
        self.events.path = final / "events.jsonl"
        self.reserve = final / RESERVE_NAME

    def _reserve(self) -> None:
        """Hold ``RESERVE_BYTES`` of the disk in a file of its own, given back when the
        disk fills: the last event and the final summary then still fit."""
        with open(self.path / RESERVE_NAME, "wb") as f:
            try:
                os.posix_fallocate(f.fileno(), 0, RESERVE_BYTES)
            except OSError:
                f.write(bytes(RESERVE_BYTES))

    def release_reserve(self, keep: int = 0) -> None:
        """Give the reserved space back, all but ``keep`` bytes of it: the disk is full
        (keep some for the final summary, as the other logs take what is freed), or
        the run is over."""
        try:
            if keep:
                os.truncate(self.reserve, min(keep, self.reserve.stat().st_size))
            else:
                self.reserve.unlink()
        except FileNotFoundError:
            pass

    # -- files -------------------------------------------------------------------
    def file(self, name: str) -> Path:
        return self.path / name

    def csv(self, name: str, header: Iterable[str]) -> CsvLog:
        if self._live is None:
            self._live = _DiskWriter()
        log = CsvLog(self.path / name, header, self._live)
        self._logs[name] = log
        return log

    def write_meta(self, meta: dict[str, Any]) -> None:
        full = {"created_utc": datetime.now(timezone.utc).isoformat(timespec="seconds"),
                "versions": software_versions(), "git_commit": git_commit(),
                "command_line": sys.argv, **meta}
        write_json_atomic(self.path / "meta.json", full)

    def write_summary(self, **updates: Any) -> None:
        self.summary.update(updates)
        if self._live is not None:
            self._live.drain()       # a live write in flight must not land after this one
        write_json_atomic(self.path / "summary.json", self.summary)

    # -- flushing ----------------------------------------------------------------
    def flush_if_due(self, now: float | None = None, live_summary: dict | None = None) -> bool:
        """Flush logs if ``flush_interval`` has passed; returns whether it did."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush < self.flush_interval:
            return False
        self.flush(live_summary)
        self._last_flush = now
        return True

    def flush(self, live_summary: dict | None = None) -> None:
        """Hand the logs' new rows, then the live summary, to the disk writer's thread
        (in that order: the summary never counts rows the logs do not have)."""
        for log in self._logs.values():
            log.hand_off()
        if live_summary is not None:
            # written in the background without fsync: it is rewritten every flush and a
            # killed run loses nothing without it, while the fsyncs and the rename
            # stalled the world's loop (about 5 % of its time); the final summary is
            # written in this thread and synced
            self.summary.update(live_summary)
            if self._live is None:
                self._live = _DiskWriter()
            self._live.put_summary(self.path / "summary.json", _json_bytes(self.summary))

    def close(self, summary: dict[str, Any], interrupted: bool) -> None:
        """Close every log and write the final summary."""
        for log in self._logs.values():
            log.close()
        self.events.close()
        self.release_reserve()
        self.write_summary(**summary, status="interrupted" if interrupted else "completed",
                           interrupted=interrupted)


def git_commit() -> str | None:
    """The commit of the merbench checkout, or None when not run from a checkout."""
    here = Path(__file__).resolve().parent
    try:
        out = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"],
                             capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.TimeoutExpired):
        return None
    if out.returncode != 0:
        return None
    dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5).stdout.strip()
    return out.stdout.strip() + ("-dirty" if dirty else "")


def software_versions() -> dict[str, str]:
    from importlib import metadata
    versions = {"python": platform.python_version(), "platform": platform.platform()}
    for dist in ("merbench", "pybullet", "numpy", "pyserial", "pymavlink",
                 "opencv-python-headless", "dynamixel-sdk"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            pass
    return versions
