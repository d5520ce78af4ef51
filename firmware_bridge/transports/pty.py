"""A pseudo-terminal transport: the firmware opens the slave end as its serial port.

URL grammar::

    pty://[?link=PATH]

``link`` names a symlink (e.g. ``/tmp/ttyMER0``) that is pointed at the slave device
while the transport is open, so a firmware's configuration never changes between runs;
an existing symlink there is replaced, any other file there is an error. A live server
holds the link: it keeps an exclusive ``flock`` on ``.NAME.lock`` beside it (holding its
PID), and a second server for the same link is refused with that PID. A link left by a
server that died is taken over (the kernel drops a dead process's locks).

The bench keeps its own descriptor on the slave open: otherwise reads on the master
fail with EIO whenever the firmware closes the port (docs/bus.md, "The pty"). The baud
rate the client sets with termios is readable on the slave (``baud``), which is how the
bus keeps devices silent at a wrong baud like real ones.
"""

from __future__ import annotations

import array
import errno
import fcntl
import os
import select
import termios
import tty
from pathlib import Path
from urllib.parse import urlsplit

from ..errors import TransportError
from .base import Transport

GRAMMAR = "pty://[?link=PATH]"

# _IOR('T', 0x2A, struct termios2) on x86 and arm Linux; struct termios2 is 44 bytes
# with c_ispeed at byte 36 and c_ospeed at byte 40 (kernel include/uapi/asm-generic).
_TCGETS2 = 0x802C542A
# B-constants -> bit/s, for kernels/arches where TCGETS2 is unavailable.
_BAUDS = {getattr(termios, n): int(n[1:]) for n in dir(termios)
          if n.startswith("B") and n[1:].isdigit()}


class PtyTransport(Transport):
    """Serves one pty; the client opens ``slave_path`` (or ``link``).

    Args:
        link: optional symlink to keep pointed at the slave while open.
    """

    grammar = GRAMMAR

    def __init__(self, link: str | os.PathLike | None = None):
        super().__init__()
        self._master, self._slave = os.openpty()
        tty.setraw(self._slave)                 # no echo, no line discipline
        os.set_blocking(self._master, False)
        self.slave_path = os.ttyname(self._slave)
        self.link = Path(link) if link else None
        self.url = f"pty://?link={self.link}" if self.link else "pty://"
        self._lock: int | None = None
        if self.link is not None:
            try:
                self._hold_link()
                self._make_link()
            except BaseException:
                self._release_link()
                os.close(self._master)
                os.close(self._slave)
                raise

    @classmethod
    def from_url(cls, url: str) -> "PtyTransport":
        parts = urlsplit(url)
        if parts.netloc or parts.path not in ("", "/"):
            raise TransportError(f"{url}: a pty takes no host or path; expected {GRAMMAR}")
        options = cls.parse_options(url, {"link"})
        if "link" in options and not options["link"]:
            raise TransportError(f"{url}: empty link; expected {GRAMMAR}")
        return cls(link=options.get("link"))

    @property
    def lock_path(self) -> Path | None:
        """The lock file a live server holds for ``link`` (None without a link)."""
        return self.link.with_name(f".{self.link.name}.lock") if self.link else None

    def _hold_link(self) -> None:
        path = self.lock_path
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise TransportError(f"{path}: cannot create the lock file: {e.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = os.read(fd, 32).decode(errors="replace").strip() or "unknown"
            os.close(fd)
            raise TransportError(f"{self.link}: already served by a running merbench "
                                 f"(PID {owner}); stop it first") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._lock = fd

    def _release_link(self) -> None:
        if self._lock is None:
            return
        try:
            self.lock_path.unlink()             # while still held: no one else has it
        except OSError:
            pass
        os.close(self._lock)
        self._lock = None

    def _make_link(self) -> None:
        link = self.link
        if link.exists() or link.is_symlink():
            if not link.is_symlink():
                raise TransportError(f"{link}: exists and is not a symlink; not replacing it")
        tmp = link.with_name(f".{link.name}.{os.getpid()}.tmp")
        try:
            if tmp.is_symlink():
                tmp.unlink()
            os.symlink(self.slave_path, tmp)
            os.replace(tmp, link)               # atomic: a client never sees no link
        except OSError as e:
            raise TransportError(f"{link}: cannot create the symlink: {e.strerror}") from None

    # -- Transport -------------------------------------------------------------------
    def fileno(self) -> int:
        return self._master

    @property
    def slave_fd(self) -> int:
        """The bench's own descriptor on the slave (where the client's termios is read)."""
        return self._slave

    @property
    def description(self) -> str:
        return f"{self.slave_path} (link {self.link})" if self.link else self.slave_path

    @property
    def baud(self) -> int | None:
        """The client's input baud rate from the slave's termios (bit/s)."""
        if self._closed:
            return None
        buf = array.array("I", bytes(44))
        try:
            fcntl.ioctl(self._slave, _TCGETS2, buf, True)
            return int(buf[9])
        except OSError:
            return _BAUDS.get(termios.tcgetattr(self._slave)[4])

    def line(self) -> tuple[int, int]:
        """(input baud bit/s, termios ``c_cflag``) the client has set on the slave: what
        a tap applies to the real port (one ioctl)."""
        buf = array.array("I", bytes(44))
        try:
            fcntl.ioctl(self._slave, _TCGETS2, buf, True)
            return int(buf[9]), int(buf[2])
        except OSError:
            attrs = termios.tcgetattr(self._slave)
            return _BAUDS.get(attrs[4], 0), attrs[2]

    def _read(self) -> bytes:
        # Read only what the line discipline already holds: a read() finding it empty
        # waits for the kernel worker that moves the client's bytes over (measured: up
        # to 4 ms when the client busy-polls the other core), which stalls the bench.
        if not select.select([self._master], [], [], 0)[0]:
            return b""
        chunks = []
        while True:
            try:
                chunk = os.read(self._master, 65536)
            except BlockingIOError:
                break
            except OSError as e:                 # EIO only if the slave were closed
                if e.errno == errno.EIO:
                    break
                raise
            if not chunk:
                break
            chunks.append(chunk)
            if len(chunk) < 65536:
                break
        return b"".join(chunks)

    def _write(self, data: bytes) -> None:
        view = memoryview(data)
        while view:
            try:
                n = os.write(self._master, view)
            except BlockingIOError:
                # The client is not reading and the pty buffer is full: drop the rest,
                # as bytes on a wire nobody listens to are lost.
                return
            view = view[n:]

    def _close(self) -> None:
        if self.link is not None:
            try:
                if self.link.is_symlink() and os.readlink(self.link) == self.slave_path:
                    self.link.unlink()
            except OSError:
                pass
        self._release_link()
        os.close(self._master)
        os.close(self._slave)
