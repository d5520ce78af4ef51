"""Serves the emulated rig over NatNet, as Motive streams a live take to a lab's clients.

Two UDP sockets, as Motive's: the command port (default 1510) answers ``NAT_CONNECT``
with the server info, ``NAT_REQUEST_MODELDEF`` with the model definitions and
``NAT_REQUEST_FRAMEOFDATA`` with the last frame; the data port (command port + 1) sends
every frame of data. Unicast (the default): each client that connected gets every frame
on the address it connected from, until it disconnects or is silent for
``CLIENT_TIMEOUT_S`` (its keep-alives count). Multicast: every frame goes once to the
group at the data port. Both bind loopback unless told an address.

What is streamed, in Motive's frame (Y-up unless ``up="z"``), metres (see
``natnet_protocol`` for the bytes):

- the head rigid body (ID 1) with its marker set, and a marker set of the other
  markers named after the robot (asset ID 2);
- labelled markers: every marker seen this frame, ID = asset ID << 16 | member number,
  with its diameter and its residual (the mean distance of its rays from it);
- frame number (the ``mocap.csv`` row), timestamp (the run's sim time, s) and the
  high-resolution stamps in ns of the same clock.

A marker not seen is (0, 0, 0) in its marker set and absent from the labelled markers;
an untracked rigid body is sent with a zero pose and its tracking-valid bit clear.
"""

from __future__ import annotations

import ipaddress
import socket
import time as _time
from dataclasses import dataclass

import numpy as np

from firmware_bridge.errors import MerbenchError

from . import natnet_protocol as nn
from .fast_path import MocapFrame
from .frames import convert_points, convert_quat, motive_axes
from .markers import MarkerSet, quat_to_matrix
from .udp import bound_udp_socket, drain, parse_host_port

DEFAULT_COMMAND_PORT = 1510
DEFAULT_ADDRESS = f"127.0.0.1:{DEFAULT_COMMAND_PORT}"
DEFAULT_GROUP = "239.255.42.99"      # Motive's default multicast group
CLIENT_TIMEOUT_S = 30.0              # wall s of silence before a unicast client is dropped
MAX_CLIENTS = 32                     # unicast subscribers kept (the oldest goes first)
CLOCK_HZ = 1_000_000_000             # the high-resolution stamps are ns
RIGID_BODY_ID = 1
ASSET_ID = 2
APP_VERSION = (0, 1, 0, 0)


def parse_natnet_address(address: str) -> tuple[str, int]:
    """``HOST[:PORT]`` -> (host, command port); the data port is the next one."""
    host, port = parse_host_port(address, "NatNet", default_port=DEFAULT_COMMAND_PORT)
    if port > 65534:
        raise MerbenchError(f"NatNet command port {port}: the data port above it must exist")
    return host, port


def check_group(group: str) -> str:
    """A multicast group address, or a one-line MerbenchError."""
    try:
        ok = ipaddress.IPv4Address(group).is_multicast
    except ValueError:
        ok = False
    if not ok:
        raise MerbenchError(f"bad NatNet multicast group {group!r}, expected 224.0.0.0 to "
                            "239.255.255.255 (Motive's default is 239.255.42.99)")
    return group


@dataclass(frozen=True)
class NatNetConfig:
    """Where to serve NatNet: the command address (data port = its port + 1) and, for
    multicast, the group."""

    address: str = DEFAULT_ADDRESS
    multicast: str | None = None

    def check(self) -> None:
        parse_natnet_address(self.address)
        if self.multicast is not None:
            check_group(self.multicast)


class NatNetServer:
    """The sockets and subscribers of a NatNet server; the frames are the caller's.

    Args:
        models: the model definitions to describe.
        config: where to serve.
        app_name: the application name in the server info.
        wall: the clock unicast clients' silence is measured on (s).
    """

    def __init__(self, models: nn.ModelDefinitions, config: NatNetConfig = NatNetConfig(),
                 app_name: str = "merbench", wall=_time.monotonic):
        config.check()
        host, port = parse_natnet_address(config.address)
        self.models = models.packet()
        self.group = config.multicast
        self.command = bound_udp_socket(host, port, "NatNet command")
        try:
            self.data = bound_udp_socket(host, port + 1, "NatNet data")
        except MerbenchError:
            self.command.close()
            raise
        self.data_port = port + 1
        self.address: tuple[str, int] = self.command.getsockname()   # (host, command port)
        if self.group is not None:
            if host not in ("0.0.0.0", ""):
                self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF,
                                     socket.inet_aton(host))
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1)
            self.data.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, 1)
        self.info = nn.server_info(app_name, APP_VERSION, CLOCK_HZ, self.data_port, self.group)
        self.wall = wall
        self.clients: dict[tuple[str, int], float] = {}    # address -> last heard (wall s)
        self.last_frame: bytes | None = None
        self.sent = 0
        self.requests = 0
        self.bad_packets = 0
        self.clients_seen: set[tuple[str, int]] = set()

    def _reply(self, data: bytes, to: tuple[str, int]) -> None:
        try:
            self.command.sendto(data, to)
        except OSError:
            pass    # a client gone (ICMP) must not stop a run

    def poll(self) -> None:
        """Answer every request waiting on the command port (never blocks)."""
        now = self.wall()
        for data, sender in drain(self.command):
            parsed = nn.parse_header(data)
            if parsed is None:
                self.bad_packets += 1
                continue
            self.requests += 1
            message, payload = parsed
            if message == nn.NAT_CONNECT:
                self._subscribe(sender, now)
                self._reply(self.info, sender)
            elif message == nn.NAT_KEEPALIVE:
                if sender in self.clients:
                    self.clients[sender] = now
            elif message == nn.NAT_REQUEST_MODELDEF:
                self._reply(self.models, sender)
            elif message == nn.NAT_REQUEST_FRAMEOFDATA:
                if self.last_frame is not None:
                    self._reply(self.last_frame, sender)
            elif message == nn.NAT_DISCONNECT:
                self.clients.pop(sender, None)
            elif message == nn.NAT_REQUEST:
                # no remote commands (recording, playback) on an emulated rig: -1, failed
                self._reply(nn.packet(nn.NAT_RESPONSE, (-1).to_bytes(4, "little", signed=True)),
                            sender)
            else:
                self._reply(nn.packet(nn.NAT_UNRECOGNIZED_REQUEST), sender)
        for addr, heard in list(self.clients.items()):
            if now - heard > CLIENT_TIMEOUT_S:
                del self.clients[addr]

    def _subscribe(self, sender: tuple[str, int], now: float) -> None:
        if self.group is not None:
            return      # multicast: frames go to the group, not to clients
        self.clients.pop(sender, None)
        self.clients[sender] = now
        self.clients_seen.add(sender)
        while len(self.clients) > MAX_CLIENTS:
            del self.clients[next(iter(self.clients))]

    def send(self, frame_packet: bytes) -> None:
        """Send one frame of data to the group or to every unicast client."""
        self.last_frame = frame_packet
        targets = [(self.group, self.data_port)] if self.group is not None else list(self.clients)
        for target in targets:
            try:
                self.data.sendto(frame_packet, target)
            except OSError:
                pass
        self.sent += 1

    def close(self) -> None:
        self.command.close()
        self.data.close()


class NatNetMocapStream:
    """The rig's frames as NatNet: model definitions of ``markers``, a frame per capture.

    Args:
        markers: the robot's marker set (its rigid body becomes rigid body 1).
        config: where to serve.
        asset_name: the name of the marker set of the markers off the rigid body.
        up: Motive's up axis, "y" (Motive's default) or "z".
    """

    def __init__(self, markers: MarkerSet, config: NatNetConfig = NatNetConfig(),
                 asset_name: str = "robot", up: str = "y"):
        self.markers = markers
        self.axes = motive_axes(up)
        body = [int(i) for i in markers.rigid_body]
        rest = [i for i in range(len(markers)) if i not in set(body)]
        self.body, self.rest = body, rest
        self.asset_name = asset_name
        sets = {}
        bodies = ()
        if body:
            names = tuple(markers.names[i] for i in body)
            sets[markers.rigid_body_name] = names
            bodies = (nn.RigidBodyModel(markers.rigid_body_name, RIGID_BODY_ID, names,
                                        convert_points(self.axes, markers.rigid_body_model)),)
        if rest:
            sets[asset_name] = tuple(markers.names[i] for i in rest)
        self.models = nn.ModelDefinitions(sets, bodies)
        ids = np.zeros(len(markers), dtype=int)
        for member, i in enumerate(body):
            ids[i] = nn.labeled_marker_id(RIGID_BODY_ID, member + 1)
        for member, i in enumerate(rest):
            ids[i] = nn.labeled_marker_id(ASSET_ID, member + 1)
        self.ids = ids
        self.server = NatNetServer(self.models, config)

    def frame_packet(self, number: int, t: float, frame: MocapFrame,
                     residuals: np.ndarray) -> bytes:
        """The ``NAT_FRAMEOFDATA`` datagram of one captured frame.

        Args:
            number: frame number (the ``mocap.csv`` row).
            t: its time, s.
            frame: the capture (world positions, m; NaN rows missing).
            residuals: (m,) marker residuals, m.
        """
        world = frame.positions
        motive = convert_points(self.axes, world)
        motive[np.isnan(motive)] = 0.0
        out = nn.FrameOfData(number, t, stamp_ticks=round(t * CLOCK_HZ))
        if self.body:
            out.marker_sets[self.markers.rigid_body_name] = motive[self.body]
        if self.rest:
            out.marker_sets[self.asset_name] = motive[self.rest]
        if self.body:
            rb = frame.rigid_body
            if rb is None:
                out.rigid_bodies.append((RIGID_BODY_ID, np.zeros(3), np.array([0, 0, 0, 1.0]),
                                         0.0, False))
            else:
                pos, q = rb
                model = pos + self.markers.rigid_body_model @ quat_to_matrix(q).T
                err = np.linalg.norm(world[self.body] - model, axis=1)
                err = err[~np.isnan(err)]     # the markers it was fitted to (three or more)
                out.rigid_bodies.append((RIGID_BODY_ID, convert_points(self.axes, pos),
                                         convert_quat(self.axes, q), float(err.mean()), True))
        seen = ~np.isnan(world).any(axis=1)
        out.labeled = nn.labeled_markers(self.ids[seen], motive[seen],
                                         self.markers.diameters[seen],
                                         nn.MARKER_PC_SOLVED | nn.MARKER_HAS_MODEL,
                                         residuals[seen])
        return out.packet()

    def update(self, number: int, t: float, frame: MocapFrame, residuals: np.ndarray) -> None:
        """Answer waiting requests, then send this frame."""
        self.server.poll()
        self.server.send(self.frame_packet(number, t, frame, residuals))

    def summary(self) -> dict:
        host, port = self.server.address
        return {"address": f"{host}:{port}", "data_port": self.server.data_port,
                "multicast": self.server.group, "natnet_version": ".".join(
                    str(v) for v in nn.NATNET_VERSION[:2]), "frames_sent": self.server.sent,
                "clients": len(self.server.clients_seen), "requests": self.server.requests}

    def close(self) -> None:
        self.server.close()
