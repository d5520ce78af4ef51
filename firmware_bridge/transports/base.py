"""The transport base class: one byte stream between the bus and one firmware.

A transport is what the bus engine talks through: a pty, a TCP socket or a real serial
port. Each backend overrides only ``_read()``, ``_write()`` and ``_close()``; this base
owns closing once, the context manager and the URL-option checks. Transports do no
framing: bytes in, bytes out (the codec lives in ``firmware_bridge.protocol``).
"""

from __future__ import annotations

from urllib.parse import parse_qs, urlsplit

from ..errors import TransportError


class Transport:
    """A non-blocking byte stream with a pollable file descriptor.

    Attributes:
        url: the URL this transport was opened from (or an equivalent one).
    """

    url: str = ""
    #: The URL grammar of the backend, restated in every URL error.
    grammar: str = ""
    #: Counts the clients that replaced another (TCP); what was pending for the old
    #: client is not the new one's. A pty or a serial port keeps 0.
    session: int = 0

    def __init__(self) -> None:
        self._closed = False

    # -- the interface ---------------------------------------------------------------
    def fileno(self) -> int:
        """A file descriptor that polls readable when ``read_available`` has bytes."""
        raise NotImplementedError

    def read_available(self) -> bytes:
        """Every byte the client has sent and nobody has read yet; ``b""`` if none.

        Never blocks.
        """
        if self._closed:
            raise TransportError(f"{self.url}: read on a closed transport")
        return self._read()

    def write(self, data: bytes) -> None:
        """Send ``data`` to the client (dropped silently if no client is attached)."""
        if self._closed:
            raise TransportError(f"{self.url}: write on a closed transport")
        if data:
            self._write(bytes(data))

    @property
    def baud(self) -> int | None:
        """The baud rate the client side has set (bit/s), or None if unknowable."""
        return None

    @property
    def description(self) -> str:
        """What a user connects their firmware to (a device path, an address)."""
        return self.url

    @property
    def closed(self) -> bool:
        return self._closed

    def close(self) -> None:
        """Release the port. Idempotent."""
        if not self._closed:
            self._closed = True
            self._close()

    def __enter__(self) -> "Transport":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- for backends ----------------------------------------------------------------
    def _read(self) -> bytes:
        raise NotImplementedError

    def _write(self, data: bytes) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        raise NotImplementedError

    @classmethod
    def parse_options(cls, url: str, allowed: set[str]) -> dict[str, str]:
        """The query options of ``url`` (one value each), refusing unknown ones.

        Raises:
            TransportError: on an unknown or repeated option, restating the grammar.
        """
        query = urlsplit(url).query
        try:
            options = parse_qs(query, keep_blank_values=True, strict_parsing=bool(query))
        except ValueError:
            raise TransportError(f"{url}: malformed options; expected {cls.grammar}") from None
        out = {}
        for key, values in options.items():
            if key not in allowed:
                raise TransportError(f"{url}: unknown option {key!r}; expected {cls.grammar}")
            if len(values) != 1:
                raise TransportError(f"{url}: option {key!r} given twice; expected {cls.grammar}")
            out[key] = values[0]
        return out
