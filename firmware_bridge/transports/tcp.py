"""A TCP server transport for pyserial ``socket://HOST:PORT`` clients.

URL grammar::

    tcp://HOST:PORT

``HOST`` is the address to bind (``127.0.0.1`` unless the user names another: the bench
listens on loopback by default); ``PORT`` 0 picks a free port (see ``address``). One
client at a time: a new connection replaces the old one, which is closed (it reads end
of file), as when a firmware restarts (docs/bus.md, "Clients over TCP"). Bytes written
while no client is connected, or that a client which does not read has no room for,
are dropped, like bytes on an idle wire; the bus never waits for a client.
TCP carries no baud rate, so ``baud`` is None and the bus never goes silent for it.

pyserial's ``socket://`` client leaves Nagle's algorithm on, so its second small write
(a read right after a broadcast write) waits for the ACK of the first; with the
server's delayed ACK that is ~40 ms, longer than the SDK's packet timeout. The server
therefore re-arms ``TCP_QUICKACK`` after every receive (Linux clears it on its own).
"""

from __future__ import annotations

import select
import socket
from urllib.parse import urlsplit

from ..errors import TransportError
from .base import Transport

_QUICKACK = getattr(socket, "TCP_QUICKACK", None)   # Linux only
# Bytes read a call at most: 40 ms of a 1 Mbps wire, several of the largest packets. A
# client flooding the socket is then served in bounded pieces, and a new client is
# accepted between them.
READ_LIMIT = 4096
GRAMMAR = "tcp://HOST:PORT (e.g. tcp://127.0.0.1:7000; port 0 picks a free one)"


class TcpTransport(Transport):
    """Listens on ``(host, port)`` and serves one client at a time.

    ``fileno()`` is an epoll descriptor watching both the listening socket and the
    client, so it stays the same across reconnects.
    """

    grammar = GRAMMAR

    def __init__(self, host: str = "127.0.0.1", port: int = 0):
        super().__init__()
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)
            family, _, _, _, sockaddr = infos[0]
            self._listener = socket.socket(family, socket.SOCK_STREAM)
        except (OSError, IndexError) as e:
            raise TransportError(f"tcp://{host}:{port}: cannot resolve: {e}") from None
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._listener.bind(sockaddr)
            self._listener.listen(1)
        except OSError as e:
            self._listener.close()
            raise TransportError(f"tcp://{host}:{port}: cannot listen: {e.strerror}") from None
        self._listener.setblocking(False)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self.url = f"tcp://{self._format_host(self.address[0])}:{self.address[1]}"
        self._client: socket.socket | None = None
        self.dropped = 0        # reply bytes a client that did not read never got
        self._poll = select.epoll()
        self._poll.register(self._listener.fileno(), select.EPOLLIN)

    @staticmethod
    def _format_host(host: str) -> str:
        return f"[{host}]" if ":" in host else host

    @classmethod
    def from_url(cls, url: str) -> "TcpTransport":
        parts = urlsplit(url)
        try:
            port = parts.port
        except ValueError:
            port = None
        if not parts.hostname or port is None or parts.path not in ("", "/"):
            raise TransportError(f"{url}: expected {GRAMMAR}")
        cls.parse_options(url, set())
        return cls(parts.hostname, port)

    # -- Transport -------------------------------------------------------------------
    def fileno(self) -> int:
        return self._poll.fileno()

    @property
    def description(self) -> str:
        return f"socket://{self._format_host(self.address[0])}:{self.address[1]}"

    @property
    def connected(self) -> bool:
        return self._client is not None

    def _accept(self) -> None:
        while True:
            try:
                sock, _ = self._listener.accept()
            except (BlockingIOError, InterruptedError):
                return
            if self._client is not None:
                self.session += 1
            self._drop_client()
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)  # no Nagle delay
            sock.setblocking(False)
            self._client = sock
            self._poll.register(sock.fileno(), select.EPOLLIN)

    def _drop_client(self) -> None:
        if self._client is not None:
            self._poll.unregister(self._client.fileno())
            self._client.close()
            self._client = None

    def _read(self) -> bytes:
        self._accept()
        if self._client is None:
            return b""
        chunks = []
        room = READ_LIMIT
        while room > 0:
            try:
                chunk = self._client.recv(room, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                break
            except OSError:                       # reset by the peer
                self._drop_client()
                break
            if not chunk:                         # orderly close
                self._drop_client()
                break
            chunks.append(chunk)
            room -= len(chunk)
        # the client may have sent its last bytes and gone in one read (then it is None)
        if chunks and _QUICKACK is not None and self._client is not None:
            self._client.setsockopt(socket.IPPROTO_TCP, _QUICKACK, 1)
        return b"".join(chunks)

    def _write(self, data: bytes) -> None:
        if self._client is None:
            return
        view = memoryview(data)
        while view:
            try:
                n = self._client.send(view, socket.MSG_DONTWAIT)
            except BlockingIOError:
                # The client does not read and its buffers are full: drop the rest, as
                # bytes on a wire nobody listens to are lost (a blocking send would stop
                # the whole bus, and every later client, behind this one).
                self.dropped += len(view)
                return
            except InterruptedError:
                continue
            except OSError:
                self._drop_client()
                return
            view = view[n:]

    def _close(self) -> None:
        self._drop_client()
        self._poll.close()
        self._listener.close()
