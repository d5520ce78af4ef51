"""What a tap knows of a bus from its traffic alone (``BusMonitor``), from the ROBOTIS
e-manual's Protocol 2.0 example packets: the goals the writes leave (WRITE, REG WRITE
+ ACTION, SYNC and BULK WRITE), the values the read replies report (READ, SYNC and BULK
READ), and the events a lab wants to hear about (a timeout, a bad CRC, a status's alert
bit and its error code)."""

from __future__ import annotations

import pytest

from firmware_bridge.bus_monitor import BusMonitor
from firmware_bridge.bus_spec import robot_bus_spec
from firmware_bridge.capture import Direction
from firmware_bridge.protocol import encode_status

HOST, DEVICE = Direction.HOST, Direction.DEVICE


def H(s: str) -> bytes:
    return bytes.fromhex(s)


# e-manual, Protocol 2.0, the instruction examples (IDs 1 and 2, X series tables)
WRITE_512 = H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")   # Goal Position 512 -> 1
WRITE_OK = H("FF FF FD 00 01 04 00 55 00 A1 0C")
REG_WRITE_200 = H("FF FF FD 00 01 09 00 04 68 00 C8 00 00 00 AE 8E")  # Goal Velocity 200 -> 1
ACTION = H("FF FF FD 00 01 03 00 05 02 CE")
SYNC_WRITE = H("FF FF FD 00 FE 11 00 83 74 00 04 00 01 96 00 00 00 02 AA 00 00 00 82 87")
BULK_WRITE = H("FF FF FD 00 FE 10 00 93 01 20 00 02 00 A0 00 02 1F 00 01 00 50 B7 68")
READ_POS = H("FF FF FD 00 01 07 00 02 84 00 04 00 1D 15")          # Present Position of 1
READ_POS_166 = H("FF FF FD 00 01 08 00 55 00 A6 00 00 00 8C C0")
SYNC_READ = H("FF FF FD 00 FE 09 00 82 84 00 04 00 01 02 CE FA")
SYNC_READ_1 = READ_POS_166
SYNC_READ_2 = H("FF FF FD 00 02 08 00 55 00 1F 08 00 00 BA BE")     # 2079
BULK_READ = H("FF FF FD 00 FE 0D 00 92 01 90 00 02 00 02 92 00 01 00 1A 05")
BULK_READ_1 = H("FF FF FD 00 01 06 00 55 00 77 00 C3 69")           # Present Input Voltage 119
BULK_READ_2 = H("FF FF FD 00 02 05 00 55 00 24 8B A9")              # Present Temperature 36


@pytest.fixture
def bus():
    events: list[tuple[str, dict]] = []
    m = BusMonitor(robot_bus_spec("mer_n6_point"), emit=lambda kind, **f: events.append((kind, f)))
    return m, events


def test_goals_from_write_reg_write_action_sync_and_bulk_write(bus):
    m, _ = bus
    m.feed(0.001, HOST, WRITE_512)
    m.feed(0.002, DEVICE, WRITE_OK)
    assert m.written(1, "Goal Position") == 512
    default = m.written(1, "Goal Velocity")
    m.feed(0.003, HOST, REG_WRITE_200)
    assert m.written(1, "Goal Velocity") == default       # registered, not yet done
    m.feed(0.004, HOST, ACTION)
    assert m.written(1, "Goal Velocity") == 200
    m.feed(0.005, HOST, SYNC_WRITE)
    assert (m.written(1, "Goal Position"), m.written(2, "Goal Position")) == (150, 170)
    m.feed(0.006, HOST, BULK_WRITE)
    # Temperature Limit 80 lands on ID 2; Max Voltage Limit 160 is out of an XL430's
    # range (60-140), so ID 1 refuses it as the device would and keeps its 140
    assert (m.written(1, "Max Voltage Limit"), m.written(2, "Temperature Limit")) == (140, 80)
    assert m.torque_ids() == {64: [1, 2]}                  # written to: the safe stop's IDs


def test_values_from_read_sync_read_and_bulk_read_replies(bus):
    m, events = bus
    assert m.reported(1, "Present Position") is None       # nothing reported yet
    m.feed(0.010, HOST, READ_POS)
    m.feed(0.011, DEVICE, READ_POS_166)
    assert m.reported(1, "Present Position") == 166
    m.feed(0.020, HOST, SYNC_READ)
    m.feed(0.021, DEVICE, SYNC_READ_1 + SYNC_READ_2[:7])   # a reply split across chunks
    m.feed(0.022, DEVICE, SYNC_READ_2[7:])
    assert m.reported(2, "Present Position") == 2079
    m.feed(0.030, HOST, BULK_READ)
    m.feed(0.031, DEVICE, BULK_READ_1 + BULK_READ_2)
    assert m.reported(1, "Present Input Voltage") == 119
    assert m.reported(2, "Present Temperature") == 36
    assert m.reported_at[2] == 0.031 and m.seen == {1, 2}
    m.finish()
    assert events == []                                    # every request answered


def test_timeout_crc_error_hardware_error_and_status_error_events(bus):
    m, events = bus
    m.feed(0.100, HOST, READ_POS)                  # no reply before the next request
    m.feed(0.200, HOST, READ_POS)
    bad = bytearray(READ_POS_166)
    bad[-1] ^= 0xFF
    m.feed(0.201, DEVICE, bytes(bad))              # its reply, CRC broken on the wire
    m.feed(0.300, HOST, READ_POS)
    alert = encode_status(1, 0x80, (166).to_bytes(4, "little"))   # the alert bit
    m.feed(0.301, DEVICE, alert)
    m.feed(0.400, HOST, READ_POS)
    m.feed(0.401, DEVICE, READ_POS_166)            # alert gone
    m.feed(0.500, HOST, WRITE_512)
    m.feed(0.501, DEVICE, encode_status(1, 0x07, b""))     # Access error
    kinds = [(k, f.get("id"), f["t"]) for k, f in events]
    assert kinds == [("timeout", 1, 0.1), ("crc_error", None, 0.201), ("timeout", 1, 0.2),
                     ("hardware_error", 1, 0.301), ("hardware_error_cleared", 1, 0.401),
                     ("status_error", 1, 0.501)]
    assert events[1][1]["direction"] == DEVICE.value
    assert events[-1][1]["error"] == "ACCESS"
    assert m.counts == {"timeout": 2, "crc_error": 1, "hardware_error": 1,
                        "hardware_error_cleared": 1, "status_error": 1}
