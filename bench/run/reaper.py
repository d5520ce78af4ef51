"""A watcher that outlives a killed run and removes what the run would have removed.

A run that ends in any ordinary way (a stop rule, Ctrl-C, an exception) tears its rig
down itself. One killed outright (SIGKILL, the OOM killer) cannot: its firmware would
run on, orphaned, and the virtual-time channel in ``/dev/shm``, a pty link made in the
world's process and its lock file would stay. ``Reaper`` starts a small process (this
file, standard library only) that reads what to clean up from a pipe; when the pipe
closes without a ``done`` line, the run died, and the watcher SIGKILLs the registered
process groups and removes the registered files, then exits.

    reaper = Reaper()
    reaper.watch_group(firmware.pid)          # its own session: pgid = pid
    reaper.remove(channel.path)
    reaper.remove_link(link, slave_path)      # only while it still points there
    ...
    reaper.done()                             # the run cleaned up itself
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys


class Reaper:
    """The parent's side: register what a killed run leaves (see the module docstring).

    A reaper that could not start (no ``sys.executable``) is inert: runs work as before.
    """

    def __init__(self) -> None:
        try:
            self._proc: subprocess.Popen | None = subprocess.Popen(
                [sys.executable, "-I", "-S", __file__], stdin=subprocess.PIPE,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True)      # a Ctrl-C to the terminal does not reach it
        except OSError:
            self._proc = None

    @property
    def pid(self) -> int | None:
        return self._proc.pid if self._proc is not None else None

    def _say(self, *words: str) -> None:
        if self._proc is None or self._proc.stdin.closed:
            return
        try:
            self._proc.stdin.write(("\t".join(words) + "\n").encode())
            self._proc.stdin.flush()
        except OSError:
            pass

    def watch_group(self, pgid: int) -> None:
        """SIGKILL process group ``pgid`` if the run dies."""
        self._say("group", str(int(pgid)))

    def remove(self, path: str | os.PathLike) -> None:
        """Remove ``path`` if the run dies (missing already: nothing to do)."""
        self._say("file", str(path))

    def remove_link(self, link: str | os.PathLike, target: str) -> None:
        """Remove symlink ``link`` if the run dies while it still points at ``target``."""
        self._say("link", str(link), str(target))

    def done(self) -> None:
        """The run cleaned up after itself: the watcher exits doing nothing."""
        if self._proc is None:
            return
        self._say("done")
        try:
            self._proc.stdin.close()
        except OSError:
            pass
        try:
            self._proc.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
        self._proc = None


def _watch(stream) -> int:
    """The watcher: read orders until EOF; act unless the last was ``done``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)   # dies with the run only by a pipe EOF
    groups: list[int] = []
    files: list[str] = []
    links: list[tuple[str, str]] = []
    for raw in stream:
        words = raw.decode(errors="replace").rstrip("\n").split("\t")
        if words[0] == "done":
            return 0
        if words[0] == "group" and len(words) == 2:
            groups.append(int(words[1]))
        elif words[0] == "file" and len(words) == 2:
            files.append(words[1])
        elif words[0] == "link" and len(words) == 3:
            links.append((words[1], words[2]))
    for g in groups:
        try:
            os.killpg(g, signal.SIGKILL)
        except (ProcessLookupError, PermissionError):
            pass
    for link, target in links:
        try:
            if os.readlink(link) == target:
                os.unlink(link)
        except OSError:
            pass
    for f in files:
        try:
            os.unlink(f)
        except OSError:
            pass
    return 0


if __name__ == "__main__":
    sys.exit(_watch(sys.stdin.buffer))
