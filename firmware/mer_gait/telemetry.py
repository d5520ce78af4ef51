"""Optional MAVLink telemetry over UDP (pymavlink): HEARTBEAT at 1 Hz, and once a period
NAMED_VALUE_FLOAT "d_hat" (measured duty factor) and "A_p" (vertical wave amplitude, rad).

https://mavlink.io/en/messages/common.html#HEARTBEAT and #NAMED_VALUE_FLOAT.
"""

from __future__ import annotations

from .errors import ConfigError

HEARTBEAT_PERIOD_S = 1.0


class Telemetry:
    """A MAVLink sender on a pymavlink connection string.

    Args:
        url: pymavlink connection string, e.g. ``udpout:127.0.0.1:14550``.
        system_id: MAVLink system ID of the robot.
    """

    def __init__(self, url: str, system_id: int = 1):
        from pymavlink import mavutil  # imported only when telemetry is asked for

        if not url.startswith(("udpout:", "udp:", "udpin:", "udpbcast:")):
            raise ConfigError(f"--mavlink: {url!r} is not a UDP address "
                              "(use udpout:HOST:PORT)")
        try:
            self.conn = mavutil.mavlink_connection(url, source_system=system_id,
                                                   source_component=1, dialect="common")
        except Exception as e:
            raise ConfigError(f"--mavlink: cannot open {url!r}: {e}") from None
        self.mav = self.conn.mav
        self._m = mavutil.mavlink
        self._next_heartbeat = float("-inf")
        self.sent_heartbeats = 0
        self.mocap = None  # the latest ATT_POS_MOCAP received (NED), if any

    def status(self, text: str, severity: int = 4) -> None:
        """A STATUSTEXT (MAV_SEVERITY_WARNING by default): a fault, for the ground station."""
        self.mav.statustext_send(severity, text.encode()[:50])

    def poll(self, now: float) -> None:
        """Read what has arrived, and send a HEARTBEAT when one is due; ``now`` is
        monotonic time (s).

        Reading matters with ``udpin:``: pymavlink sends to the address it last heard
        from, so a firmware that listens (for the bench's or a lab's mocap stream) is
        heard back only once it has read. The latest ATT_POS_MOCAP is kept in ``mocap``.
        """
        while True:
            msg = self.conn.recv_msg()
            if msg is None:
                break
            if msg.get_type() == "ATT_POS_MOCAP":
                self.mocap = msg
        if now >= self._next_heartbeat:
            m = self._m
            self.mav.heartbeat_send(m.MAV_TYPE_GROUND_ROVER, m.MAV_AUTOPILOT_GENERIC,
                                    0, 0, m.MAV_STATE_ACTIVE)
            self.sent_heartbeats += 1
            self._next_heartbeat = (now + HEARTBEAT_PERIOD_S
                                    if now - self._next_heartbeat > HEARTBEAT_PERIOD_S
                                    else self._next_heartbeat + HEARTBEAT_PERIOD_S)

    def period(self, time_boot_s: float, duty_hat: float, a_pitch: float) -> None:
        """Report one period's d_hat and the A_p chosen for the next period."""
        ms = int(time_boot_s * 1000) & 0xFFFFFFFF
        self.mav.named_value_float_send(ms, b"d_hat", float(duty_hat))
        self.mav.named_value_float_send(ms, b"A_p", float(a_pitch))

    def close(self) -> None:
        self.conn.close()
