"""Streams the head rigid body over MAVLink (UDP), as a mocap system feeds a robot.

Messages (MAVLink 2, common dialect): ATT_POS_MOCAP (quaternion w, x, y, z and position,
NED, see ``frames``) and optionally ODOMETRY (frame LOCAL_NED, child BODY_FRD, estimator
MOCAP, velocities unknown = NaN), at ``rate_hz``; HEARTBEAT at 1 Hz. Every packet sent or
received goes to the optional ``.tlog``.

The socket is bound to an ephemeral loopback port (or ``bind``), unless the user names
a receiver off this machine: then to the address of the interface that reaches it (a
socket bound to loopback cannot send off the machine; Linux refuses with EINVAL), never
to every interface. Whatever the firmware
sends back to it (its telemetry) is read by ``poll()`` and logged too. A firmware that
opens ``udpin:127.0.0.1:PORT`` (pymavlink) hears our HEARTBEAT first and so replies to
this socket, the usual MAVLink GCS pattern.

Every message goes to ``address`` and to each of ``also_to`` (the same bytes; logged
once): a run gives the firmware a copy on a port of its own, so the user's address
stays the user's (a ground station listening there receives every message).

Our system ID is ``MOCAP_SYSTEM_ID`` (200): not 255, the usual ground station's, nor 1,
the usual vehicle's (the reference firmware's).
"""

from __future__ import annotations

import ipaddress
import math
import socket

from pymavlink.dialects.v20 import common as mavlink2

from firmware_bridge.errors import MerbenchError

from .frames import to_ned
from .tlog import TlogWriter
from .udp import bound_udp_socket, drain, parse_host_port

DEFAULT_ADDRESS = "127.0.0.1:14550"
MOCAP_SYSTEM_ID = 200


def parse_address(address: str, allow_any_port: bool = False) -> tuple[str, int]:
    """``host:port`` (or pymavlink's ``udpout:host:port``) -> (host, port).

    Raises MerbenchError on a malformed address.
    """
    for prefix in ("udpout:", "udp:"):
        if address.startswith(prefix):
            address = address[len(prefix):]
    return parse_host_port(address, "MAVLink UDP", allow_any_port=allow_any_port)


def source_address(target: tuple[str, int]) -> str:
    """The local address to send to ``target`` from: loopback when ``target`` is on this
    machine, else the address of the interface the kernel routes it through."""
    try:
        host = socket.gethostbyname(target[0])
    except OSError as e:
        raise MerbenchError(f"MAVLink address {target[0]}: cannot resolve: {e}") from None
    if ipaddress.ip_address(host).is_loopback:
        return "127.0.0.1"
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.connect((host, target[1]))     # a UDP connect sends nothing
        except OSError as e:
            raise MerbenchError(f"MAVLink address {target[0]}: no route: {e.strerror}") from None
        local = probe.getsockname()[0]
    # an address of this machine's own is reached over loopback
    return "127.0.0.1" if local == host else local


class MavlinkMocapStream:
    """Sends mocap poses to ``address`` over UDP.

    Args:
        address: ``host:port`` of the receiver (loopback by default).
        rate_hz: pose messages per second (of the caller's clock).
        odometry: also send ODOMETRY.
        tlog: a TlogWriter recording every packet, or None.
        system_id, component_id: our MAVLink identity (default ``MOCAP_SYSTEM_ID`` and
            MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY).
        bind: local ``host:port`` to bind (default: an ephemeral port on loopback, or on
            the interface that reaches ``address`` when that is off this machine).
        also_to: more receivers (``host:port``) of every message.
    """

    def __init__(self, address: str = DEFAULT_ADDRESS, rate_hz: float = 50.0,
                 odometry: bool = False, tlog: TlogWriter | None = None,
                 system_id: int = MOCAP_SYSTEM_ID,
                 component_id: int = mavlink2.MAV_COMP_ID_VISUAL_INERTIAL_ODOMETRY,
                 bind: str | None = None, also_to: tuple[str, ...] = ()):
        if not rate_hz > 0:
            raise MerbenchError("MAVLink mocap rate must be positive")
        self.target = parse_address(address)
        self.targets = [self.target] + [parse_address(a) for a in also_to]
        self.period = 1.0 / rate_hz
        self.odometry = odometry
        self.tlog = tlog
        self.mav = mavlink2.MAVLink(None, srcSystem=system_id, srcComponent=component_id)
        self.mav.robust_parsing = True
        self.unsent = 0     # datagrams the kernel refused (no receiver, no route)
        if bind is None:
            bind = f"{source_address(self.target)}:0"
        self.sock = bound_udp_socket(*parse_address(bind, allow_any_port=True), "MAVLink")
        self._next_pose = -math.inf
        self._next_heartbeat = -math.inf
        self.sent = 0

    def _send(self, msg) -> None:
        buf = msg.pack(self.mav)
        for target in self.targets:
            try:
                self.sock.sendto(buf, target)
            except OSError:
                self.unsent += 1  # nobody listening (ICMP unreachable) must not stop a run
        if self.tlog is not None:
            self.tlog.write(buf)
        self.sent += 1

    def update(self, t: float, position=None, quaternion=None) -> None:
        """Send whatever is due at time ``t`` (s).

        Args:
            t: the caller's clock (sim time in a run), s; also time_usec of the messages.
            position: head position in the world, m, or None when not tracked.
            quaternion: head orientation x, y, z, w in the world.
        """
        if t >= self._next_heartbeat:
            self._next_heartbeat = max(self._next_heartbeat + 1.0, t) if \
                math.isfinite(self._next_heartbeat) else t + 1.0
            self._send(self.mav.heartbeat_encode(
                mavlink2.MAV_TYPE_ONBOARD_CONTROLLER, mavlink2.MAV_AUTOPILOT_INVALID,
                0, 0, mavlink2.MAV_STATE_ACTIVE))
        if position is None or t < self._next_pose:
            return
        self._next_pose = (self._next_pose + self.period if math.isfinite(self._next_pose)
                           else t + self.period)
        if self._next_pose <= t:
            self._next_pose = t + self.period
        self.send_pose(t, position, quaternion)

    def send_pose(self, t: float, position, quaternion) -> None:
        """Send ATT_POS_MOCAP (and ODOMETRY if enabled) for a world pose now."""
        p, q = to_ned(position, quaternion)
        usec = int(round(t * 1e6))
        cov = [math.nan] + [0.0] * 20  # NaN first element: covariance unknown
        self._send(self.mav.att_pos_mocap_encode(usec, q.tolist(), *p.tolist(), cov))
        if self.odometry:
            nan = math.nan
            self._send(self.mav.odometry_encode(
                usec, mavlink2.MAV_FRAME_LOCAL_NED, mavlink2.MAV_FRAME_BODY_FRD,
                *p.tolist(), q.tolist(), nan, nan, nan, nan, nan, nan, cov, cov,
                0, mavlink2.MAV_ESTIMATOR_TYPE_MOCAP, 100))

    def poll(self) -> list:
        """Read (without blocking) what was sent to our socket; log it; return messages."""
        msgs = []
        for data, _ in drain(self.sock):
            if self.tlog is not None:
                self.tlog.write(data)
            try:
                msgs.extend(self.mav.parse_buffer(data) or [])
            except mavlink2.MAVError:
                pass
        return msgs

    @property
    def local_address(self) -> tuple[str, int]:
        return self.sock.getsockname()

    def close(self) -> None:
        self.sock.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
