"""Faults on the wire and in the devices (``bus_faults``), checked against the e-manual's
packets: a dead servo gives no status, a lost, cut or flipped packet is what the parser
or the device makes of it, a stuck baud deafens, a stuck contact bit reads stuck."""

from __future__ import annotations

import math

import pytest

from firmware_bridge.bus import Bus
from firmware_bridge.bus_faults import BusFaults
from firmware_bridge.control_table import load_table
from firmware_bridge.devices import ContactHubDevice, ServoDevice
from firmware_bridge.engine import BusEngine
from firmware_bridge.protocol import Instruction, PacketParser, encode_instruction
from firmware_bridge.servo_io import ContactState

H = bytes.fromhex
PING_1 = H("FF FF FD 00 01 03 00 01 19 4E")                       # e-manual: PING to ID 1
WRITE_512 = H("FF FF FD 00 01 09 00 03 74 00 00 02 00 00 CA 89")  # Goal Position 512 to ID 1
WRITE_OK = H("FF FF FD 00 01 04 00 55 00 A1 0C")                   # its status packet


class Wire:
    """An in-memory transport: what the firmware sent, what it received."""

    baud = 1_000_000
    description = "memory"

    def __init__(self):
        self.inbox, self.received = b"", b""

    def read_available(self):
        data, self.inbox = self.inbox, b""
        return data

    def write(self, data):
        self.received += data

    def fileno(self):
        return -1

    def close(self):
        pass


def rig(n_servos=3, seed=0):
    clock = lambda: 1.0  # noqa: E731
    devs = []
    for i in range(1, n_servos + 1):
        d = ServoDevice(load_table("XM430-W350-T"), clock)
        d.table.set("ID", i)
        d.table.set("Baud Rate", 3)                 # 1 Mbps (factory: 57600)
        d.table.set("Return Delay Time", 0)
        devs.append(d)
    hub = ContactHubDevice(clock, state_source=lambda: ContactState(mask=0b100, touchdowns=(0,) * 12))
    hub.table.set("Return Delay Time", 0)
    devs.append(hub)
    engine = BusEngine(devs, clock)
    wire = Wire()
    bus = Bus(wire, engine, timing="fast")
    bus.faults = BusFaults(devs, engine, 1_000_000, seed=seed)
    return bus, wire, devs


def ask(bus, wire, packet):
    wire.received = b""
    wire.inbox = packet
    bus.service(0.0)
    bus.service(1.0)
    return wire.received


def ping(i):
    return encode_instruction(i, Instruction.PING)


def test_a_dead_servo_is_silent_and_limp_and_comes_back_from_a_power_on():
    bus, wire, (s1, s2, s3, hub) = rig()
    torque_on = encode_instruction(1, Instruction.WRITE, bytes([64, 0, 1]))
    assert ask(bus, wire, torque_on) == WRITE_OK
    assert s1.command.torque_enabled
    bus.faults.apply(0, {"kind": "servo_dead", "id": 1})
    assert ask(bus, wire, PING_1) == b""
    assert ask(bus, wire, WRITE_512) == b"" and s1.table.get("Goal Position") != 512
    assert not s1.command.torque_enabled                   # no power, no torque
    assert ask(bus, wire, ping(2)) != b""                  # the others answer
    bus.faults.end(0)
    assert PacketParser(accept_status=True).feed(ask(bus, wire, PING_1))[0].id == 1
    assert s1.table.get("Torque Enable") == 0 and s1.reboot_count == 1   # it restarted


def test_an_unplugged_cable_silences_everything_after_it_on_the_chain():
    bus, wire, devs = rig()
    bus.faults.apply(3, {"kind": "servo_dead", "id": 2, "downstream": True})
    assert ask(bus, wire, PING_1) != b""
    assert [ask(bus, wire, ping(i)) for i in (2, 3, 200)] == [b"", b"", b""]


@pytest.mark.parametrize("direction,executed,answered", [
    ("to_host", True, False), ("to_servos", False, False), ("both", False, False)])
def test_a_dropped_packet_in_each_direction(direction, executed, answered):
    bus, wire, (s1, *_) = rig()
    bus.faults.apply(0, {"kind": "packet_drop", "direction": direction, "rate": 1.0})
    got = ask(bus, wire, WRITE_512)
    assert (got == WRITE_OK) is answered and (got == b"") is not answered
    assert (s1.table.get("Goal Position") == 512) is executed


def test_a_flipped_bit_is_caught_by_the_crc_and_a_cut_packet_is_incomplete():
    bus, wire, (s1, *_) = rig()
    bus.faults.apply(0, {"kind": "packet_corrupt", "direction": "to_host", "rate": 1.0})
    got = ask(bus, wire, WRITE_512)
    assert len(got) == len(WRITE_OK)
    diff = [a ^ b for a, b in zip(got, WRITE_OK) if a != b]
    assert len(diff) == 1 and bin(diff[0]).count("1") == 1      # exactly one bit
    parser = PacketParser(accept_status=True)
    # the CRC-16 catches every single-bit error: the firmware sees no valid status
    # (a flip in the header leaves no header to find at all)
    assert parser.feed(got) == []
    bus.faults.end(0)
    bus.faults.apply(1, {"kind": "packet_truncate", "direction": "to_servos", "rate": 1.0})
    s1.table.set("Goal Position", 0)
    assert ask(bus, wire, WRITE_512) == b"" and s1.table.get("Goal Position") == 0


def test_the_same_seed_hits_the_same_packets():
    def pattern(seed):
        bus, wire, _ = rig(seed=seed)
        bus.faults.apply(0, {"kind": "packet_drop", "direction": "to_host", "rate": 0.5})
        return [ask(bus, wire, PING_1) != b"" for _ in range(200)]

    a, b, c = pattern(5), pattern(5), pattern(6)
    assert a == b and a != c
    assert 70 <= sum(a) <= 130          # rate 0.5 of 200: within 4 sigma (sigma ~7)


def test_a_stuck_baud_leaves_the_servos_deaf_at_the_line_speed():
    bus, wire, _ = rig()
    bus.faults.apply(0, {"kind": "baud_stuck", "baud": 57600})
    assert ask(bus, wire, PING_1) == b""
    assert ask(bus, wire, ping(200)) != b""                 # the hub was not listed
    wire.baud = 57600                                       # the firmware finds the speed
    assert ask(bus, wire, PING_1) != b""
    bus.faults.end(0)
    wire.baud = 1_000_000
    assert ask(bus, wire, PING_1) != b""


def _contacts(bus, wire):
    raw = ask(bus, wire, encode_instruction(200, Instruction.READ, bytes([128, 0, 4, 0])))
    (p,) = PacketParser(accept_status=True).feed(raw)
    return int.from_bytes(p.params, "little")


def test_contact_bits_stuck_dropping_out_and_a_silent_hub():
    bus, wire, _ = rig()
    assert _contacts(bus, wire) == 0b100
    bus.faults.apply(0, {"kind": "contact_stuck", "foot": 0, "value": 1})
    bus.faults.apply(1, {"kind": "contact_stuck", "foot": 2, "value": 0})
    assert _contacts(bus, wire) == 0b001
    bus.faults.end(1)
    assert _contacts(bus, wire) == 0b101
    bus.faults.end(0)
    bus.faults.apply(2, {"kind": "contact_dropout", "foot": 2, "rate": 1.0})
    assert _contacts(bus, wire) == 0
    bus.faults.end(2)
    bus.faults.apply(3, {"kind": "hub_silent"})
    assert ask(bus, wire, ping(200)) == b"" and ask(bus, wire, PING_1) != b""


def test_a_latency_spike_delays_the_reply_by_its_extra_time():
    clock = lambda: 1.0  # noqa: E731
    d = ServoDevice(load_table("XM430-W350-T"), clock)
    d.table.set("ID", 1)
    d.table.set("Baud Rate", 3)
    engine = BusEngine([d], clock)
    wire = Wire()
    bus = Bus(wire, engine, timing="wire")
    bus.faults = BusFaults([d], engine, 1_000_000)
    wire.inbox = PING_1
    bus.service(0.0)
    due0 = bus.next_deadline()
    bus.service(1.0)
    bus.faults.apply(0, {"kind": "reply_latency", "rate": 1.0, "extra_ms": 40.0})
    wire.inbox = PING_1
    bus.service(2.0)
    assert bus.next_deadline() - 2.0 == pytest.approx(due0 + 0.040, abs=1e-9)
    bus.service(2.039)
    assert wire.received.count(b"\xff\xff\xfd") == 1       # not yet
    bus.service(2.05)
    assert wire.received.count(b"\xff\xff\xfd") == 2
    assert math.isfinite(due0)
