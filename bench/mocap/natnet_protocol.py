"""The NatNet wire format (OptiTrack Motive's streaming protocol), bitstream 4.1: bytes
out of frames and model definitions, requests parsed; no I/O.

Every datagram is ``uint16 message id, uint16 payload bytes, payload``, little-endian.
Bitstream 4.1 (Motive 3.1 and later) writes every list in a frame of data and every
dataset of a model definition as ``int32 count, int32 byte size, items``, so a client
skips what it does not know.

Server info (``NAT_SERVERINFO``, the reply to ``NAT_CONNECT``): ``char[256]`` application
name, ``uint8[4]`` application version, ``uint8[4]`` NatNet version, ``uint64`` high
resolution clock frequency (ticks/s), ``uint16`` data port, ``bool`` multicast,
``uint8[4]`` multicast group.

Model definitions (``NAT_MODELDEF``): marker sets (type 0: name, marker names) and rigid
bodies (type 1: name, ID, parent ID, offset, then their markers' offsets, active labels
and names).

Frame of data (``NAT_FRAMEOFDATA``): frame number; marker sets (name, positions);
legacy "other" markers; rigid bodies (ID, position, quaternion x y z w, mean marker
error m, params: bit 0 tracking valid); skeletons; assets; labelled markers (ID = model
ID << 16 | member ID, position, size m, params, residual m); force plates; devices; then
timecode, timecode subframe, ``double`` timestamp s, three ``uint64`` high-resolution
stamps (camera mid-exposure, data received, transmit), the two ``uint32`` precision
(PTP) timestamp fields, ``int16`` params (bit 0 recording, bit 1 models changed) and an
``int32`` end-of-data tag 0.

Positions are metres, in Motive's frame (see ``frames``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_UNRECOGNIZED_REQUEST = 100

NATNET_VERSION = (4, 1, 0, 0)
MAX_PAYLOAD = 65535 - 4        # the payload size is a uint16

DATASET_MARKERSET = 0
DATASET_RIGIDBODY = 1

# labelled-marker params
MARKER_OCCLUDED = 0x01
MARKER_PC_SOLVED = 0x02
MARKER_MODEL_SOLVED = 0x04
MARKER_HAS_MODEL = 0x08
RIGID_BODY_TRACKED = 0x01


# a labelled marker on the wire: ID, position, size, params, residual (packed, 30 bytes)
LABELED_DTYPE = np.dtype([("id", "<i4"), ("pos", "<f4", 3), ("size", "<f4"),
                          ("params", "<i2"), ("residual", "<f4")])


def labeled_markers(ids, positions, sizes, params, residuals) -> np.ndarray:
    """Labelled markers as one packed array (``LABELED_DTYPE``), ready for the wire."""
    out = np.zeros(len(ids), LABELED_DTYPE)
    out["id"], out["pos"], out["size"] = ids, positions, sizes
    out["params"], out["residual"] = params, residuals
    return out


def _string(s: str) -> bytes:
    return s.encode("utf-8") + b"\0"


def _section(count: int, body: bytes) -> bytes:
    """A 4.1 list: count, byte size, items."""
    return struct.pack("<ii", count, len(body)) + body


def packet(message_id: int, payload: bytes = b"") -> bytes:
    """One datagram: header and payload."""
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"NatNet payload of {len(payload)} bytes is over {MAX_PAYLOAD}")
    return struct.pack("<HH", message_id, len(payload)) + payload


def parse_header(data: bytes) -> tuple[int, bytes] | None:
    """(message id, payload) of a datagram, or None when it is not a NatNet packet (too
    short, or a payload size that disagrees with the datagram)."""
    if len(data) < 4:
        return None
    message_id, size = struct.unpack_from("<HH", data)
    if size != len(data) - 4:
        return None
    return message_id, bytes(data[4:])


def request_string(payload: bytes) -> str:
    """The NUL-terminated command of a ``NAT_REQUEST`` (undecodable bytes replaced)."""
    return payload.split(b"\0", 1)[0].decode("utf-8", "replace")


def server_info(app_name: str, app_version: Sequence[int], clock_hz: int, data_port: int,
                multicast_group: str | None) -> bytes:
    """The ``NAT_SERVERINFO`` packet."""
    name = app_name.encode("utf-8")[:255].ljust(256, b"\0")
    group = bytes(int(x) for x in multicast_group.split(".")) if multicast_group else bytes(4)
    payload = (name + bytes(app_version) + bytes(NATNET_VERSION)
               + struct.pack("<QH?", clock_hz, data_port, multicast_group is not None) + group)
    return packet(NAT_SERVERINFO, payload)


@dataclass(frozen=True)
class RigidBodyModel:
    """A rigid body as the model definitions describe it.

    Attributes:
        name, id: its name and streaming ID.
        marker_names: its markers, in member order (member IDs 1, 2, ...).
        marker_offsets: (k, 3) the markers in the body frame, Motive's axes, m.
    """

    name: str
    id: int
    marker_names: tuple[str, ...]
    marker_offsets: np.ndarray


@dataclass(frozen=True)
class ModelDefinitions:
    """What ``NAT_MODELDEF`` lists: marker sets (name -> marker names) and rigid bodies."""

    marker_sets: dict[str, tuple[str, ...]]
    rigid_bodies: tuple[RigidBodyModel, ...] = ()

    def packet(self) -> bytes:
        sets = []
        for name, markers in self.marker_sets.items():
            body = _string(name) + struct.pack("<i", len(markers)) + b"".join(
                _string(m) for m in markers)
            sets.append(struct.pack("<ii", DATASET_MARKERSET, len(body)) + body)
        for rb in self.rigid_bodies:
            k = len(rb.marker_names)
            body = (_string(rb.name) + struct.pack("<ii3f", rb.id, -1, 0.0, 0.0, 0.0)
                    + struct.pack("<i", k)
                    + np.asarray(rb.marker_offsets, "<f4").reshape(k, 3).tobytes()
                    + struct.pack(f"<{k}i", *([0] * k))          # active labels: passive
                    + b"".join(_string(m) for m in rb.marker_names))
            sets.append(struct.pack("<ii", DATASET_RIGIDBODY, len(body)) + body)
        return packet(NAT_MODELDEF, struct.pack("<i", len(sets)) + b"".join(sets))


@dataclass
class FrameOfData:
    """One frame of data to send.

    Attributes:
        frame: frame number.
        timestamp: s since the stream's start.
        marker_sets: name -> (n, 3) positions, Motive frame, m (zeros where missing).
        rigid_bodies: (id, position (3,), quaternion xyzw (4,), mean error m, tracked).
        labeled: the markers seen (``labeled_markers``: id, position, size m, params,
            residual m).
        stamp_ticks: the high-resolution stamp (all three), in server clock ticks.
    """

    frame: int
    timestamp: float
    marker_sets: dict[str, np.ndarray] = field(default_factory=dict)
    rigid_bodies: list[tuple] = field(default_factory=list)
    labeled: np.ndarray = field(default_factory=lambda: np.zeros(0, LABELED_DTYPE))
    stamp_ticks: int = 0

    def packet(self) -> bytes:
        sets = b"".join(_string(name) + struct.pack("<i", len(p)) +
                        np.asarray(p, "<f4").reshape(-1, 3).tobytes()
                        for name, p in self.marker_sets.items())
        bodies = b"".join(struct.pack("<i3f4ffh", rid, *np.asarray(pos, float).tolist(),
                                      *np.asarray(q, float).tolist(), err,
                                      RIGID_BODY_TRACKED if ok else 0)
                          for rid, pos, q, err, ok in self.rigid_bodies)
        labeled = np.asarray(self.labeled, LABELED_DTYPE).tobytes()
        stamp = int(self.stamp_ticks)
        suffix = struct.pack("<IIdQQQIIhi", 0, 0, self.timestamp, stamp, stamp, stamp, 0, 0,
                             0, 0)
        payload = (struct.pack("<i", self.frame) + _section(len(self.marker_sets), sets)
                   + _section(0, b"")                               # legacy other markers
                   + _section(len(self.rigid_bodies), bodies)
                   + _section(0, b"") + _section(0, b"")            # skeletons, assets
                   + _section(len(self.labeled), labeled)
                   + _section(0, b"") + _section(0, b"")            # force plates, devices
                   + suffix)
        return packet(NAT_FRAMEOFDATA, payload)


def labeled_marker_id(model_id: int, member_id: int) -> int:
    """A labelled marker's ID: the model (asset) ID in the high word, the member in the low."""
    return (model_id << 16) | member_id
