"""Records a NatNet stream (a real Motive's, or the bench's own) into Motive CSV.

The client is the ``natnet`` package from PyPI (``pip install merbench[natnet]``): it
speaks every NatNet bitstream Motive has streamed (2.x to 4.2), unicast or multicast,
in its own threads. Once the model definitions have come, every frame of data becomes
a row of ``mocap.csv`` in the layout ``motive_csv`` writes:

- the rigid body (``rigid_body``, or the one named "head", or the first one): its
  quaternion and position; empty cells when Motive says it is not tracked;
- every labelled marker of every marker set, named as the model definitions name it
  (``set:name`` where two sets share a name); empty cells for a marker sent as
  (0, 0, 0) or NaN, as the bench's server and Motive send an unseen one;
- the Frame column keeps Motive's frame numbers (a gap is a frame lost on the way).

Values are written as streamed: Motive's frame (Y-up unless it streams Z-up), metres.

Time is the caller's clock (the run's, s): a frame's Motive timestamp plus the smallest
(arrival - timestamp) seen so far, so arrival jitter is taken out and what is left is
the transit latency of the fastest frame (below a millisecond on a LAN). Frames that
come before the model definitions are counted and dropped.
"""

from __future__ import annotations

import math
import threading
import time as _time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from firmware_bridge.errors import MerbenchError

from .motive_csv import MotiveCsvWriter
from .natnet_stream import check_group, parse_natnet_address

LEGACY_ALL_SET = "all"     # NatNet 2/3 streams a marker set of every labelled marker too


def _client_class():
    try:
        from natnet import NatNetClient
    except ImportError:
        raise MerbenchError("recording NatNet needs the natnet package: "
                            "pip install 'merbench[natnet]'") from None
    return NatNetClient


class NatNetRecorder:
    """A NatNet client writing what it receives to a Motive CSV file.

    Args:
        path: the ``mocap.csv`` to write.
        server: the Motive's command address ``HOST[:PORT]`` (port 1510 by default).
        local: the local interface address (the one Motive can reach).
        multicast: the multicast group Motive streams to, or None for unicast.
        data_port: the data port (multicast), default command port + 1.
        clock: the clock rows are stamped on, s (default: monotonic since start).
        rigid_body: the rigid body to record (default "head", else the first).
        take_name: the take name in the CSV header.
    """

    def __init__(self, path: str | Path, server: str, local: str = "127.0.0.1",
                 multicast: str | None = None, data_port: int | None = None,
                 clock: Callable[[], float] | None = None, rigid_body: str | None = None,
                 take_name: str | None = None):
        host, port = parse_natnet_address(server)
        if multicast is not None:
            check_group(multicast)
        client_class = _client_class()
        self.path = Path(path)
        self.take_name = take_name
        self.wanted_body = rigid_body
        t0 = _time.monotonic()
        self.clock = clock or (lambda: _time.monotonic() - t0)
        self.client = client_class(server_ip_address=host, local_ip_address=local,
                                   multicast_address=multicast or "239.255.42.99",
                                   command_port=port, data_port=data_port or port + 1,
                                   use_multicast=multicast is not None)
        self.server = f"{host}:{port}"
        self.lock = threading.Lock()
        self.writer: MotiveCsvWriter | None = None
        self.columns: list[tuple[str, int]] = []   # (marker set, index) per marker column
        self.body_id: int | None = None
        self.offset = math.inf
        self.frames = 0
        self.early = 0          # frames before the model definitions
        self.lost = 0           # frame numbers skipped
        self.last_number: int | None = None
        self.stamps: list[float] = []
        self.error: str | None = None
        self.closed = False
        self.client.on_data_description_received_event.handlers.append(
            self._guarded(self._models))
        self.client.on_data_frame_received_event.handlers.append(self._guarded(self._frame))

    def start(self, timeout: float = 5.0) -> None:
        """Connect, ask for the model definitions and receive in the client's threads.

        Raises MerbenchError when the server does not answer within ``timeout`` s.
        """
        try:
            self.client.connect(timeout=timeout)
        except TimeoutError:
            raise MerbenchError(f"no NatNet server answered at {self.server} within "
                                f"{timeout:g} s (is streaming on, and the address Motive's?)"
                                ) from None
        except OSError as e:
            raise MerbenchError(f"NatNet client cannot open its sockets: {e}") from None
        self.client.request_modeldef()
        self.client.run_async()

    def wait_for_models(self, timeout: float = 5.0) -> bool:
        """Ask again for the model definitions until they came (True) or ``timeout`` s."""
        deadline = _time.monotonic() + timeout
        while self.writer is None and _time.monotonic() < deadline:
            self.client.request_modeldef()
            _time.sleep(0.1)
        return self.writer is not None

    # -- the client's threads ---------------------------------------------------------
    def _guarded(self, handler):
        """A handler whose failure (a full disk) is kept for the summary and stops the
        writing, instead of killing the client's thread unseen."""
        def run(*args):
            if self.error is not None:
                return
            try:
                handler(*args)
            except Exception as e:     # reported by close()
                self.error = f"recording stopped: {e}"
        return run

    def _models(self, desc) -> None:
        with self.lock:
            if self.writer is not None:
                return      # the columns are fixed once the file is started
            sets = [s for s in desc.marker_sets if s.name != LEGACY_ALL_SET]
            names = [m for s in sets for m in s.marker_names]
            dup = {n for n in names if names.count(n) > 1}
            marker_names = [f"{s.name}:{m}" if m in dup else m for s in sets
                            for m in s.marker_names]
            self.columns = [(s.name, i) for s in sets for i in range(len(s.marker_names))]
            bodies = list(desc.rigid_bodies)
            pick = next((b for b in bodies if b.name == (self.wanted_body or "head")), None)
            if pick is None and self.wanted_body is None and bodies:
                pick = bodies[0]
            if self.wanted_body is not None and pick is None:
                self.error = (f"no rigid body {self.wanted_body!r} in the stream "
                              f"(it has {', '.join(b.name for b in bodies) or 'none'})")
            self.body_id = pick.id_num if pick is not None else None
            self.writer = MotiveCsvWriter(
                self.path, marker_names, rate_hz=0.0, take_name=self.take_name,
                rigid_body=pick.name if pick is not None else None,
                up="z")     # the stream is already in Motive's frame: written unchanged

    def _frame(self, f) -> None:
        arrival = self.clock()
        with self.lock:
            if self.writer is None or self.closed:
                self.early += 1
                return
            stamp = float(f.suffix.timestamp)
            self.offset = min(self.offset, arrival - stamp)
            t = stamp + self.offset
            number = int(f.prefix.frame_number)
            if self.last_number is not None and number > self.last_number + 1:
                self.lost += number - self.last_number - 1
            self.last_number = number
            positions = {s.model_name: s.marker_pos_list for s in f.marker_sets}
            markers = np.full((len(self.columns), 3), np.nan)
            for j, (name, i) in enumerate(self.columns):
                pos = positions.get(name)
                if pos is not None and i < len(pos):
                    p = np.asarray(pos[i], float)
                    if np.isfinite(p).all() and p.any():
                        markers[j] = p
            body = None
            for rb in f.rigid_bodies:
                if rb.id_num == self.body_id and rb.tracking_valid is not False:
                    body = (np.asarray(rb.pos, float), np.asarray(rb.rot, float))
            self.writer.write_frame(t, markers, body, frame=number)
            self.frames += 1
            if len(self.stamps) < 1000:
                self.stamps.append(stamp)

    # -- the end ----------------------------------------------------------------------
    def rate_hz(self) -> float | None:
        """The stream's frame rate from Motive's timestamps (median step), Hz."""
        d = np.diff(self.stamps)
        d = d[d > 0]
        return round(1.0 / float(np.median(d)), 3) if len(d) else None

    def close(self) -> dict[str, Any]:
        """Stop the client, finish the file; the summary (frames, lost, rate, offset)."""
        self.client.shutdown()
        with self.lock:
            self.closed = True
            rate = self.rate_hz()
            if self.writer is not None:
                self.writer.rate_hz = rate or 0.0
                self.writer.close()
        out = {"server": self.server, "csv": self.path.name if self.writer else None,
               "frames": self.frames, "lost": self.lost, "before_models": self.early,
               "rate_hz": rate,
               "clock_offset_s": None if math.isinf(self.offset) else round(self.offset, 6)}
        if self.error:
            out["error"] = self.error
        return out

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.close()

