"""Bus request-to-reply latency with the official dynamixel-sdk as the client, over a pty.

The bus (``firmware_bridge.bus.Bus``) runs in this process, optionally with a PyBullet
physics loop stepping the default MER in the same thread (the run loop of
docs/contracts.md: one ``select()`` up to the earlier of the physics deadline and the
bus's next reply). The SDK client runs in a child process (this script with
``--client``) and times each transaction with ``perf_counter``:

- READ of Present Position (4 bytes) from one servo;
- SYNC_READ of Present Position from 12 and from 24 servos;

in fast timing (with and without physics) and in wire timing, where the median is
compared with the ideal wire time of the same transaction at the bus baud (request and
replies at 10 bits a byte, Return Delay Time 0). Prints a table. Targets (issue 3):
fast p99 < 0.5 ms while physics runs; wire within 10 % of ideal.

The loop wakes ``Bus.wake_lead`` before a reply is due (``Bus.next_wakeup()``) and
serves the bus until it is written, since a ``select()`` timeout wakes late
(``--wake-lead-us 0``: wake at the due time, as before).

First it measures the **pty floor**: the same SDK client against a bare server in this
process that answers each request with canned status bytes (``select``, ``read``, one
``write``; no engine, no scheduling). That round trip (kernel pty hand-offs both ways,
wake-ups, the SDK's own Python) is in every measured latency and no bus could remove
it; the wire rows give ``p50/(ideal+floor)``, the median over the ideal wire time plus
the floor's median, next to the plain ``p50/ideal``. That floor is a lower bound: with an
immediate reply part of the hand-off overlaps the client's own write call. So a second,
paced floor (``floor-w``) writes each canned status when its last byte would arrive on
an ideal wire, counted from when the request was read (as the bus counts; sleeping,
then busy-waiting the last ``DEFAULT_WAKE_LEAD``): about the best a wire-timed bus on
this pty could do, to compare the wire rows with.

Physics runs two ways: ``500 Hz``, bare pybullet in the bus's own thread (the worst
case the issue names), and ``500 sep``, the deployed arrangement of ``merbench run``:
the bus in its own process and the real world (mer_n6_point on rg032, servo model and
all) stepping in real time in another, joined by the shared-memory seam, at the run's
scheduling (``serve_split``).

Usage: python benchmarks/bus_latency.py [--n 2000] [--physics-hz 500] [--baud 1000000]
       [--only fast|wire] [--timer-slack-ns 1000] [--wake-lead-us 100] [--no-floor]
"""

from __future__ import annotations

import argparse
import json
import os
import select
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
PRESENT_POSITION = 132
CASES = [("READ x1", 1), ("SYNC_READ x12", 12), ("SYNC_READ x24", 24)]


def ideal_wire_time(case: str, n: int, baud: int) -> float:
    """Seconds on a real bus: request bytes, then each 4-byte status (RDT 0)."""
    if case.startswith("READ"):
        request, replies = 14, 15
    else:
        request, replies = 14 + n, 15 * n
    return (request + replies) * 10 / baud


# -- the client (child process) -------------------------------------------------------
def client(path: str, n_iter: int, baud: int, out_path: str, ids: list[int] | None = None) -> None:
    from dynamixel_sdk import COMM_SUCCESS, GroupSyncRead, PacketHandler, PortHandler

    port = PortHandler(path)
    port.baudrate = baud
    assert port.openPort()
    ph = PacketHandler(2.0)
    out = {}
    for case, n in CASES:
        if n == 1:
            def once():
                return ph.read4ByteTxRx(port, ids[0] if ids else 1, PRESENT_POSITION)[1]
        else:
            group = GroupSyncRead(port, ph, PRESENT_POSITION, 4)
            for i in (ids[:n] if ids else range(1, n + 1)):
                group.addParam(i)
            once = group.txRxPacket
        for _ in range(50):                       # warm up
            once()
        lat = []
        fails = 0
        t0 = time.perf_counter()
        for _ in range(n_iter):
            a = time.perf_counter()
            if once() != COMM_SUCCESS:
                fails += 1
            lat.append(time.perf_counter() - a)
        out[case] = {"lat": lat, "wall": time.perf_counter() - t0, "fails": fails}
    port.closePort()
    Path(out_path).write_text(json.dumps(out))     # a file: a pipe would fill and block


# -- the bus (this process) ------------------------------------------------------------
class Physics:
    """Bare pybullet stepping the default MER on a plane (the load, not a model)."""

    def __init__(self, hz: float):
        import pybullet as p
        import pybullet_data

        self.p = p
        self.cid = p.connect(p.DIRECT)
        p.setAdditionalSearchPath(pybullet_data.getDataPath())
        p.setGravity(0, 0, -9.81)
        p.setPhysicsEngineParameter(fixedTimeStep=1.0 / hz, numSolverIterations=50)
        p.loadURDF("plane.urdf")
        self.body = p.loadURDF(str(ROOT / "urdf" / "mer_n6_point.urdf"), [0, 0, 0.1])
        self.joints = list(range(p.getNumJoints(self.body)))
        self.dt = 1.0 / hz
        self.steps = 0
        self.step_time = 0.0

    def step(self) -> None:
        a = time.perf_counter()
        self.p.setJointMotorControlArray(self.body, self.joints, self.p.POSITION_CONTROL,
                                         targetPositions=[0.1 * np.sin(self.steps * self.dt)]
                                         * len(self.joints))
        self.p.stepSimulation()
        self.step_time += time.perf_counter() - a
        self.steps += 1


def _run_client(path: str, n_iter: int, baud: int, ids: list[int] | None = None):
    out_file = tempfile.NamedTemporaryFile(suffix=".json", delete=False)
    out_file.close()
    child = subprocess.Popen([sys.executable, __file__, "--client", path,
                              "--n", str(n_iter), "--baud", str(baud), "--out", out_file.name]
                             + (["--ids", ",".join(map(str, ids))] if ids else []))
    return child, out_file.name


def _client_result(child, out_name: str) -> dict:
    if child.returncode != 0:
        raise SystemExit(f"the SDK client failed (exit {child.returncode})")
    result = json.loads(Path(out_name).read_text())
    os.unlink(out_name)
    return result


def floor(n_iter: int, baud: int, paced: bool = False) -> dict:
    """The pty floor: the SDK client against canned replies (see the module docstring).

    ``paced``: each canned status is written when its last byte would arrive on an ideal
    wire (counted from when the request was read, as the bus counts), the server
    busy-waiting for it: the best a bus on this pty could do in wire timing.
    """
    import tty

    from firmware_bridge.bus import DEFAULT_WAKE_LEAD
    from firmware_bridge.protocol import Instruction, encode_instruction, encode_status

    canned = {}
    for case, n in CASES:
        address = PRESENT_POSITION.to_bytes(2, "little") + (4).to_bytes(2, "little")
        if n == 1:
            canned[encode_instruction(1, Instruction.READ, address)] = [encode_status(1, 0, bytes(4))]
        else:
            canned[encode_instruction(0xFE, Instruction.SYNC_READ, address + bytes(range(1, n + 1)))] = \
                [encode_status(i, 0, bytes(4)) for i in range(1, n + 1)]
    master, slave = os.openpty()
    tty.setraw(slave)
    os.set_blocking(master, False)
    child, out_name = _run_client(os.ttyname(slave), n_iter, baud)
    buf = b""
    try:
        while child.poll() is None:
            if not select.select([master], [], [], 0.05)[0]:
                continue
            now = time.monotonic()
            try:
                buf += os.read(master, 65536)
            except BlockingIOError:
                continue
            replies = canned.get(buf)
            if replies is not None and not paced:
                os.write(master, b"".join(replies))
                buf = b""
            elif replies is not None:
                sent = len(buf)
                for reply in replies:
                    sent += len(reply)
                    due = now + sent * 10 / baud
                    wait = due - DEFAULT_WAKE_LEAD - time.monotonic()
                    if wait > 0:                    # sleep, then spin the last stretch
                        select.select([], [], [], wait)
                    while time.monotonic() < due:
                        pass
                    os.write(master, reply)
                buf = b""
            elif len(buf) > 64:
                buf = b""
    finally:
        os.close(master)
        os.close(slave)
    return _client_result(child, out_name)


def serve(timing: str, physics_hz: float | None, n_iter: int, baud: int,
          wake_lead: float | None = None) -> tuple[dict, dict]:
    from firmware_bridge.bus import Bus
    from firmware_bridge.bus_spec import BusSpec
    from firmware_bridge.devices import build_devices
    from firmware_bridge.engine import BusEngine
    from firmware_bridge.transports.pty import PtyTransport

    spec = BusSpec.from_dict({"baud": baud, "eeprom": {"Return Delay Time": 0},
                              "device": [{"id": i, "model": "XL430-W250-T"} for i in range(1, 25)]})
    engine = BusEngine(build_devices(spec), time.monotonic)
    physics = Physics(physics_hz) if physics_hz else None
    stats = {"overruns": 0, "late": []}
    with Bus(PtyTransport(), engine, timing=timing, baud=baud) as bus:
        if wake_lead is not None:
            bus.wake_lead = wake_lead
        child, out_name = _run_client(bus.transport.slave_path, n_iter, baud)
        fds = [bus.fileno()]
        next_step = time.monotonic()
        next_poll = 0.0
        while True:
            now = time.monotonic()
            if now >= next_poll:
                if child.poll() is not None:
                    break
                next_poll = now + 0.1
            deadline = next_step if physics else now + 0.05
            wake = bus.next_wakeup()
            if wake is not None:
                deadline = min(deadline, wake)
            select.select(fds, [], [], max(deadline - now, 0.0))
            now = time.monotonic()
            due = bus.next_deadline()
            bus.service(now)
            if due is not None and due <= now:
                stats["late"].append(now - due)      # reply written this late after due
            if physics and now >= next_step:
                physics.step()
                next_step += physics.dt
                if time.monotonic() > next_step:
                    stats["overruns"] += 1
                    next_step = time.monotonic()
        result = _client_result(child, out_name)
    if physics:
        stats["mean_step_ms"] = 1e3 * physics.step_time / max(physics.steps, 1)
        stats["steps"] = physics.steps
        physics.p.disconnect(physics.cid)
    return result, stats


def serve_split(timing: str, physics_hz: float, n_iter: int,
                mode: str = "fifo-pin") -> tuple[dict, dict]:
    """The deployed arrangement (``merbench run``): the bus in its own process
    (``BusProcess``), the world (the default MER on rg032, its servo model feeding the
    states the client reads) stepping in real time in this one, joined by the seam;
    both at the run's scheduling (``mode`` "fifo-pin": SCHED_FIFO 50 / 51, the world on
    its own CPU, when permitted; "fifo": not pinned; "normal"). The client reads the
    robot's own servo IDs."""
    from bench.pacer import Pacer
    from bench.robot import load_robot
    from bench.run import place_realtime, restore_scheduling
    from bench.terrain import load_terrain
    from bench.world import PhysicsSettings, World
    from firmware_bridge.bus_process import BusProcess
    from firmware_bridge.shared_io import SharedSeam

    robot = load_robot("mer_n6_point")
    bus = BusProcess("mer_n6_point", "pty://", timing=timing,
                     rt_priority=51 if mode.startswith("fifo") else 0)
    world = World(robot, load_terrain("rg032"),
                  PhysicsSettings(rate=physics_hz, servo_rate=physics_hz, contact_rate=physics_hz))
    seam = SharedSeam.create(len(world.joint_names))
    world.attach_seam(seam)
    bus.serve(seam.path, list(world.servo_ids), robot.hub_id, None, time.monotonic())
    seam.unlink()
    sched, cpus = place_realtime(50 if mode.startswith("fifo") else 0, bus, pin=mode == "fifo-pin")
    child, out_name = _run_client(bus.port, n_iter, bus.baud, ids=list(world.servo_ids))
    pacer = Pacer(world.dt, realtime=True, tolerance=0.002, max_lag=0.25)
    pacer.start(time.monotonic())
    step_time = 0.0
    try:
        while child.poll() is None:
            now = time.monotonic()
            if not pacer.due(now):
                select.select([], [], [], max(pacer.next_deadline() - now, 0.0))
                continue
            pacer.mark_step(now)
            a = time.perf_counter()
            world.step()
            step_time += time.perf_counter() - a
    finally:
        restore_scheduling(cpus)
        bus.stop()
        seam.close()
        world.close()
    result = _client_result(child, out_name)
    return result, {"steps": pacer.steps, "overruns": pacer.overruns, "late": [],
                    "mean_step_ms": 1e3 * step_time / max(pacer.steps, 1), "scheduling": sched}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=2000, help="transactions per case")
    ap.add_argument("--physics-hz", type=float, default=500.0, help="0: no physics runs")
    ap.add_argument("--baud", type=int, default=1_000_000)
    ap.add_argument("--only", choices=("fast", "wire"), help="run one timing mode only")
    ap.add_argument("--split-scheduling", choices=("fifo-pin", "fifo", "normal"),
                    default="fifo-pin", help="scheduling of the '500 sep' rows (default: "
                    "merbench run's, fifo-pin)")
    ap.add_argument("--client", metavar="PTY", help=argparse.SUPPRESS)
    ap.add_argument("--out", help=argparse.SUPPRESS)
    ap.add_argument("--ids", help=argparse.SUPPRESS)
    ap.add_argument("--timer-slack-ns", type=int, default=1000,
                    help="the bus process's timer slack (Linux; 0 leaves the 50 us default)")
    ap.add_argument("--wake-lead-us", type=float, default=None,
                    help="wake this long before a reply is due (default: the Bus's, "
                         "firmware_bridge.bus.DEFAULT_WAKE_LEAD; 0: at the due time)")
    ap.add_argument("--no-floor", action="store_true", help="skip the bare-pty floor run")
    args = ap.parse_args()
    if args.timer_slack_ns and not args.client:
        from firmware_bridge.timing import set_timer_slack

        set_timer_slack(args.timer_slack_ns)
    if args.client:
        client(args.client, args.n, args.baud, args.out,
               [int(i) for i in args.ids.split(",")] if args.ids else None)
        return

    runs = [(t, hz) for t in ("fast", "wire")
            for hz in ((None, args.physics_hz, -args.physics_hz) if args.physics_hz else (None,))
            if args.only in (None, t)]
    print(f"bus latency, dynamixel-sdk client over a pty, {args.n} transactions a case, "
          f"{args.baud} bit/s, physics {args.physics_hz:g} Hz (default MER)")
    wake_lead = None if args.wake_lead_us is None else args.wake_lead_us * 1e-6
    from firmware_bridge.bus import DEFAULT_WAKE_LEAD

    print(f"wake lead {1e6 * (DEFAULT_WAKE_LEAD if wake_lead is None else wake_lead):g} us; "
          f"floor: canned replies at once; floor-w: canned replies at ideal wire times; "
          f"p50/(ideal+floor): p50 over (ideal + floor p50)")
    print(f"{'timing':6} {'physics':8} {'case':14} {'p50 ms':>8} {'p99 ms':>8} {'max ms':>8} "
          f"{'tx/s':>7} {'ideal ms':>9} {'p50/ideal':>9} {'p50/(ideal+floor)':>17} {'fails':>5}")
    floor_p50: dict[str, float] = {}
    if not args.no_floor:
        runs[:0] = [("floor", None)] + ([("floor-w", None)] if args.only != "fast" else [])
    for timing, hz in runs:
        if timing.startswith("floor"):
            result, stats = floor(args.n, args.baud, paced=timing == "floor-w"), {}
        elif hz and hz < 0:
            result, stats = serve_split(timing, -hz, args.n, args.split_scheduling)
        else:
            result, stats = serve(timing, hz, args.n, args.baud, wake_lead)
        for case, n in CASES:
            r = result[case]
            lat = np.array(r["lat"]) * 1e3
            p50, p99, mx = np.percentile(lat, 50), np.percentile(lat, 99), lat.max()
            ideal = ideal_wire_time(case, n, args.baud) * 1e3
            if timing == "floor":
                floor_p50[case] = p50
            ratio = f"{p50 / ideal:9.2f}" if timing in ("wire", "floor-w") else f"{'-':>9}"
            ratio_floor = (f"{p50 / (ideal + floor_p50[case]):17.2f}"
                           if timing in ("wire", "floor-w") and case in floor_p50 else f"{'-':>17}")
            where = "none" if not hz else (f"{-hz:g} sep" if hz < 0 else f"{hz:g} Hz")
            print(f"{timing:6} {where:8} {case:14} {p50:8.3f} {p99:8.3f} "
                  f"{mx:8.3f} {len(lat) / r['wall']:7.0f} {ideal:9.3f} {ratio} {ratio_floor} "
                  f"{r['fails']:5d}")
        if timing == "wire" and stats["late"]:
            late = np.array(stats["late"]) * 1e3
            print(f"       bus writes after their due time: p50 {np.percentile(late, 50):.3f} ms, "
                  f"p99 {np.percentile(late, 99):.3f} ms")
        if hz:
            print(f"       physics: {stats['steps']} steps, mean step {stats['mean_step_ms']:.3f} ms, "
                  f"{stats['overruns']} overruns"
                  + (f"; in its own process, {stats['scheduling']}" if hz < 0 else
                     "; in the bus's thread"))


if __name__ == "__main__":
    main()
