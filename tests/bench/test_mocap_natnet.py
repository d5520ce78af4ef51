"""NatNet from the emulated rig, received by an independent client from PyPI (``natnet``):
server info, model definitions, and every frame's rigid body, marker sets and labelled
markers matching ``mocap.csv``, unicast and multicast, on loopback."""

import json
import math
import socket
import struct
import threading
import time

import numpy as np
import pytest

natnet = pytest.importorskip("natnet")

from bench.mocap import natnet_protocol as nn  # noqa: E402
from bench.mocap.motive_csv import read_motive_csv  # noqa: E402
from bench.mocap.natnet_stream import NatNetConfig, NatNetServer, parse_natnet_address  # noqa: E402
from bench.mocap.recorder import MocapRecorder  # noqa: E402
from bench.mocap.replay import ReplayScene  # noqa: E402
from bench.mocap.rig import auto_rig  # noqa: E402
from bench.robot import load_robot, urdf_file  # noqa: E402
from firmware_bridge.errors import MerbenchError  # noqa: E402

SPEC = load_robot("mer_n6_point")
RATE = 120.0


def free_port_pair() -> int:
    """A command port whose next port is free too (NatNet's command and data ports)."""
    for _ in range(50):
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as a:
            a.bind(("127.0.0.1", 0))
            port = a.getsockname()[1]
            if port >= 65534:
                continue
            try:
                with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as b:
                    b.bind(("127.0.0.1", port + 1))
            except OSError:
                continue
            return port
    raise RuntimeError("no free UDP port pair")


def pose_at(t):
    """A gait-like pose at time t: the robot creeps along x and waves its body."""
    head = (0.4 + 0.1 * t, 0.02, SPEC.geometry.rest_base_height)
    yaw = 0.2 * math.sin(2 * math.pi * t)
    q = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    joints = [0.3 * math.cos(2 * math.pi * t - i) if n.startswith("yaw") else 0.0
              for i, n in enumerate(SPEC.joint_names())]
    return head, q, joints


class ReplayWorld(ReplayScene):
    time = 0.0


@pytest.fixture(scope="module")
def world():
    w = ReplayWorld(urdf_file(SPEC), SPEC.joint_names())
    yield w
    w.close()


class Received:
    """What the PyPI client delivered, by frame number."""

    def __init__(self):
        self.frames = {}
        self.models = None

    def frame(self, f):
        self.frames[f.prefix.frame_number] = f

    def desc(self, d):
        self.models = d


def stream_and_receive(world, tmp_path, multicast=None, frames=90, noise_px=0.2):
    port = free_port_pair()
    rig = auto_rig((0.0, 1.2, -0.3, 0.3), top=0.2)
    rec = MocapRecorder(rig, SPEC, world, tmp_path, rate_hz=RATE, noise_px=noise_px,
                        natnet=NatNetConfig(f"127.0.0.1:{port}", multicast=multicast),
                        asset_name=SPEC.name)
    got = Received()
    client = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                 multicast_address=multicast or "239.255.42.99",
                                 command_port=port, data_port=port + 1,
                                 use_multicast=multicast is not None)
    client.on_data_frame_received_event.handlers.append(got.frame)
    client.on_data_description_received_event.handlers.append(got.desc)
    errors = []

    def connect():
        try:
            client.connect(timeout=10)
            client.request_modeldef()
            client.run_async()
        except Exception as e:  # reported in the main thread
            errors.append(e)

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    deadline = time.monotonic() + 15
    try:
        while (not client.running_asynchronously or got.models is None) and not errors:
            assert time.monotonic() < deadline, "the client never connected"
            rec.natnet.server.poll()
            time.sleep(0.005)
        assert not errors, errors
        info = client.server_info
        for k in range(frames):
            t = k / RATE
            world.set_pose(*pose_at(t))
            assert rec.maybe_capture(t) is not None
            time.sleep(0.002)       # a client thread keeping up, as at the rig's rate
        while len(got.frames) < frames and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        client.shutdown()
        summary = rec.close()
    return got, info, summary


def check_against_csv(got, run_dir, frames=None, step_jitter=1e-9, asset=SPEC.name,
                      max_lost=0.0):
    """Every received frame equals its mocap.csv row. ``frames``: exactly frames 0 to
    frames - 1 came; else at most ``max_lost`` of those between the first and the last
    received may be missing (UDP on a loaded machine). Returns the markers' residuals."""
    take = read_motive_csv(run_dir / "mocap.csv")       # Motive's frame, as streamed
    numbers = np.array(sorted(got.frames))
    if frames is not None:
        assert numbers.tolist() == list(range(frames))  # every frame
    span = numbers[-1] - numbers[0] + 1
    assert 1 - len(numbers) / span <= max_lost, f"{span - len(numbers)} of {span} lost"
    stamps = np.array([got.frames[k].suffix.timestamp for k in numbers])
    assert stamps == pytest.approx(take.times[numbers], abs=6e-7)     # %.6f in the CSV
    # at the rig's rate: one frame every 1/120 s of the run's clock (in a run each at the
    # first physics step at or after its due time: ``step_jitter``)
    step = np.diff(stamps) / np.diff(numbers)
    assert step == pytest.approx(np.full(len(step), 1 / RATE), abs=step_jitter)
    assert (stamps[-1] - stamps[0]) / (span - 1) == pytest.approx(1 / RATE, abs=1e-4)
    rb_pos, rb_quat = take.rigid_bodies["head"]
    models = got.models
    (rb_desc,) = models.rigid_bodies
    sets = {s.name: s.marker_names for s in models.marker_sets}
    head_names = [m.name for m in rb_desc.markers]
    assert rb_desc.name == "head" and sets["head"] == tuple(head_names)
    by_model = {1: head_names, 2: list(sets[asset])}
    assert sorted(head_names + by_model[2]) == sorted(take.marker_names)
    col = {n: i for i, n in enumerate(take.marker_names)}
    residuals = []
    for k in numbers:
        f = got.frames[k]
        (rb,) = f.rigid_bodies
        if np.isnan(rb_pos[k]).any():
            assert not rb.tracking_valid
        else:
            assert rb.tracking_valid and rb.id_num == 1
            assert rb.pos == pytest.approx(rb_pos[k], abs=2e-6)
            q = np.array(rb.rot)
            assert abs(np.dot(q, rb_quat[k])) == pytest.approx(1.0, abs=1e-5)
            assert 0 <= rb.marker_error < 2e-3
        for ms in f.marker_sets:
            for name, p in zip(sets[ms.model_name], ms.marker_pos_list):
                want = take.markers[k, col[name]]
                assert p == pytest.approx(np.nan_to_num(want, nan=0.0), abs=2e-6)
        seen = {by_model[m.model_id][m.marker_id - 1]: m for m in f.labeled_markers}
        want_seen = {n for n in take.marker_names if not np.isnan(take.markers[k, col[n]]).any()}
        assert set(seen) == want_seen
        for name, m in seen.items():
            assert m.pos == pytest.approx(take.markers[k, col[name]], abs=2e-6)
            residuals.append(m.residual)
    return np.array(residuals)


def test_a_pypi_client_receives_every_frame_unicast(world, tmp_path):
    frames = 90
    got, info, summary = stream_and_receive(world, tmp_path, frames=frames)
    assert info.nat_net_protocol_version == natnet.Version(4, 1, 0, 0)
    assert info.application_name == "merbench"
    res = check_against_csv(got, tmp_path, frames)
    # residual: the rays' mean distance from the point; with 0.2 px of noise at about 2 m
    # over a 1204 px focal length, a few tenths of a millimetre
    assert 0 < np.median(res) < 1e-3
    assert summary["natnet"]["frames_sent"] == frames and summary["natnet"]["clients"] == 1


def test_residuals_vanish_without_noise(world, tmp_path):
    got, _, _ = stream_and_receive(world, tmp_path, frames=12, noise_px=0.0)
    res = check_against_csv(got, tmp_path, 12)
    assert np.max(res) < 1e-9


def test_a_pypi_client_receives_the_multicast_group(world, tmp_path):
    frames = 60
    got, info, summary = stream_and_receive(world, tmp_path, multicast="239.255.42.151",
                                            frames=frames)
    check_against_csv(got, tmp_path, frames)
    assert summary["natnet"]["multicast"] == "239.255.42.151"


def test_requests_garbage_and_disconnect():
    models = nn.ModelDefinitions({"s": ("a", "b")})
    port = free_port_pair()
    server = NatNetServer(models, NatNetConfig(f"127.0.0.1:{port}"))
    c = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    c.bind(("127.0.0.1", 0))
    c.settimeout(2)
    try:
        def ask(data, wait=5.0):
            c.sendto(data, ("127.0.0.1", port))
            deadline = time.monotonic() + wait
            while time.monotonic() < deadline:
                server.poll()
                c.setblocking(False)
                try:
                    return c.recv(65535)
                except BlockingIOError:
                    time.sleep(0.005)
                finally:
                    c.setblocking(True)
            return None

        reply = ask(nn.packet(nn.NAT_CONNECT))
        assert struct.unpack_from("<HH", reply) == (nn.NAT_SERVERINFO, len(reply) - 4)
        # sSender_Server: name, versions, clock frequency, data port, multicast, group
        assert reply[4 + 260:4 + 264] == bytes([4, 1, 0, 0])
        assert struct.unpack_from("<QH?", reply, 4 + 264) == (10 ** 9, port + 1, False)
        assert len(server.clients) == 1
        assert ask(b"\x07", 0.3) is None and server.bad_packets == 1     # too short
        assert ask(struct.pack("<HH", 4, 9), 0.3) is None                 # size disagrees
        assert struct.unpack_from("<H", ask(nn.packet(77)))[0] == nn.NAT_UNRECOGNIZED_REQUEST
        r = ask(nn.packet(nn.NAT_REQUEST, b"StartRecording\0"))
        assert struct.unpack("<HHi", r) == (nn.NAT_RESPONSE, 4, -1)
        c.sendto(nn.packet(nn.NAT_DISCONNECT), ("127.0.0.1", port))
        deadline = time.monotonic() + 2
        while server.clients and time.monotonic() < deadline:
            server.poll()
            time.sleep(0.005)
        assert server.clients == {}
    finally:
        c.close()
        server.close()


def test_bad_addresses_and_a_busy_port_are_one_line_errors():
    assert parse_natnet_address("10.0.0.5") == ("10.0.0.5", 1510)
    for bad in ("", "host:", ":1510", "h:70000", "h:65535"):
        with pytest.raises(MerbenchError, match="NatNet"):
            parse_natnet_address(bad)
    with pytest.raises(MerbenchError, match="multicast group"):
        NatNetConfig(multicast="10.1.2.3").check()
    port = free_port_pair()
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as busy:
        busy.bind(("127.0.0.1", port + 1))
        with pytest.raises(MerbenchError, match="cannot bind NatNet data socket"):
            NatNetServer(nn.ModelDefinitions({}), NatNetConfig(f"127.0.0.1:{port}"))
    # the command socket was let go: the port binds again
    NatNetServer(nn.ModelDefinitions({}), NatNetConfig(f"127.0.0.1:{port}")).close()


@pytest.mark.slow  # a real-time run of the reference firmware
def test_merbench_run_natnet_serves_a_pypi_client_at_the_rig_rate(tmp_path):
    # The whole path: `merbench run --natnet` with the reference firmware on flat ground;
    # the PyPI client connects while it runs (retrying until the server is up) and
    # receives every frame from then on, each equal to its row of the run's mocap.csv.
    from bench.cli import main

    port = free_port_pair()
    got = Received()
    arrivals = []
    stop = threading.Event()
    clients = []

    def on_frame(f):
        arrivals.append(time.monotonic())
        got.frame(f)

    def connect():
        while not stop.is_set():
            c = natnet.NatNetClient(server_ip_address="127.0.0.1", local_ip_address="127.0.0.1",
                                    command_port=port, data_port=port + 1, use_multicast=False)
            c.on_data_frame_received_event.handlers.append(on_frame)
            c.on_data_description_received_event.handlers.append(got.desc)
            try:
                c.connect(timeout=1.0)
            except TimeoutError:
                continue            # the run is still building its world
            clients.append(c)
            c.request_modeldef()
            c.run_async()
            return

    thread = threading.Thread(target=connect, daemon=True)
    thread.start()
    out = tmp_path / "run"
    try:
        code = main(["run", "--terrain", "flat", "--start", "1.0,0,0", "--mode", "open",
                     "--duration", "4", "--distance", "0", "--no-plots", "--quiet",
                     "--out", str(out), "--natnet", f"127.0.0.1:{port}"])
        time.sleep(0.2)                      # the last datagrams in flight
    finally:
        stop.set()
        thread.join(5)
        for c in clients:
            c.shutdown()
    assert code == 0
    summary = __import__("json").loads((out / "summary.json").read_text())
    nat = summary["mocap"]["natnet"]
    assert nat["clients"] == 1 and nat["frames_sent"] == summary["mocap"]["frames"]
    assert got.models is not None and len(got.frames) > 120      # over a second of it
    # a frame is captured at the first physics step at or after its due time (2 ms steps).
    # Frames lost here are the client's: a run that falls behind on a loaded machine
    # catches up in bursts that overflow a Python client's socket buffer (measured: none
    # lost at load 10, a quarter at load 25); that every frame arrives when the client
    # keeps up is the paced test's (test_a_pypi_client_receives_every_frame_unicast)
    check_against_csv(got, out, step_jitter=2.001e-3, asset="mer_n6_point", max_lost=0.5)
    wall = np.diff(arrivals)
    numbers = sorted(got.frames)
    print(f"NatNet frames received: {len(numbers)} of {numbers[-1] - numbers[0] + 1}, wall "
          f"rate {1 / np.median(wall):.1f} Hz (median), p99 gap "
          f"{1e3 * np.percentile(wall, 99):.1f} ms")


def test_the_recorder_writes_the_bench_stream_back_as_the_same_motive_csv(world, tmp_path):
    # NatNetRecorder (the natnet client inside) records the bench's own server: the
    # same Motive CSV back, frame numbers kept, values to float32, times on its clock.
    from bench.mocap.natnet_record import NatNetRecorder

    port = free_port_pair()
    rig = auto_rig((0.0, 1.2, -0.3, 0.3), top=0.2)
    run_dir, rec_dir = tmp_path / "run", tmp_path / "rec"
    run_dir.mkdir()
    rec_dir.mkdir()
    mocap = MocapRecorder(rig, SPEC, world, run_dir, rate_hz=RATE, noise_px=0.2,
                          natnet=f"127.0.0.1:{port}", asset_name=SPEC.name)
    recorder = NatNetRecorder(rec_dir / "mocap.csv", f"127.0.0.1:{port}")
    ready = threading.Event()

    def start():
        recorder.start(timeout=10)
        recorder.wait_for_models(timeout=10)
        ready.set()

    thread = threading.Thread(target=start, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    try:
        while not ready.is_set():
            assert time.monotonic() < deadline and thread.is_alive(), "never connected"
            mocap.natnet.server.poll()
            time.sleep(0.005)
        frames = 60
        t0 = time.monotonic()
        for k in range(frames):          # streamed at the rate its timestamps say, as Motive does
            time.sleep(max(0.0, t0 + k / RATE - time.monotonic()))
            world.set_pose(*pose_at(k / RATE))
            mocap.maybe_capture(k / RATE)
        while recorder.frames < frames and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        summary = recorder.close()
        mocap.close()
    assert summary["frames"] == frames and summary["lost"] == 0
    assert summary["rate_hz"] == pytest.approx(RATE, abs=1e-3)
    orig = read_motive_csv(run_dir / "mocap.csv")
    got = read_motive_csv(rec_dir / "mocap.csv")
    assert got.header["Capture Frame Rate"] == "120.000000"
    assert got.header["Total Frames in Take"] == str(frames)
    assert got.frames.tolist() == orig.frames.tolist()
    assert sorted(got.marker_names) == sorted(orig.marker_names)
    cols = [orig.marker_names.index(n) for n in got.marker_names]
    np.testing.assert_allclose(got.markers, orig.markers[:, cols], atol=2e-6)
    for a, b in zip(got.rigid_bodies["head"], orig.rigid_bodies["head"]):
        np.testing.assert_allclose(a, b, atol=2e-6)
    # on the recorder's clock: Motive's timestamp plus the smallest arrival delay seen so
    # far, so the offset only ever falls, by no more than the arrival jitter of a loopback
    # datagram (a frame is never sent before its time), and ends at the summary's
    shift = got.times - orig.times
    assert np.all(np.diff(shift) <= 2e-6)
    assert np.ptp(shift) < 0.02                                   # s
    assert shift[-1] == pytest.approx(summary["clock_offset_s"], abs=2e-6)


def test_recording_with_nobody_streaming_is_a_one_line_error(tmp_path):
    from bench.mocap.natnet_record import NatNetRecorder

    rec = NatNetRecorder(tmp_path / "mocap.csv", f"127.0.0.1:{free_port_pair()}")
    with pytest.raises(MerbenchError, match="no NatNet server answered"):
        rec.start(timeout=0.5)
    assert rec.close()["frames"] == 0 and not (tmp_path / "mocap.csv").exists()


def test_merbench_mocap_record_writes_mocap_csv_until_its_duration(world, tmp_path, capsys):
    from bench.cli import main

    port = free_port_pair()
    rig = auto_rig((0.0, 1.2, -0.3, 0.3), top=0.2)
    run_dir = tmp_path / "run"
    run_dir.mkdir()
    mocap = MocapRecorder(rig, SPEC, world, run_dir, rate_hz=RATE,
                          natnet=f"127.0.0.1:{port}", asset_name=SPEC.name)
    stop = threading.Event()

    def serve():                     # the "Motive": a frame every 1/120 s of wall time
        t0, k = time.monotonic(), 0
        while not stop.is_set():
            mocap.natnet.server.poll()
            if time.monotonic() - t0 >= k / RATE:
                mocap.capture(k / RATE)
                k += 1
            time.sleep(0.001)

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    out = tmp_path / "rec"
    try:
        code = main(["mocap", "record", f"127.0.0.1:{port}", "--out", str(out),
                     "--duration", "1.5"])
    finally:
        stop.set()
        thread.join(5)
        mocap.close()
    assert code == 0
    summary = json.loads(capsys.readouterr().out)
    got = read_motive_csv(out / "mocap.csv")
    assert summary["frames"] == len(got.frames) > 10 and summary["lost"] == 0
    assert summary["rate_hz"] == pytest.approx(RATE, abs=1e-3)
    assert main(["mocap", "record", f"127.0.0.1:{port}", "--out", str(out)]) == 2  # exists
    assert main(["mocap", "record", f"127.0.0.1:{free_port_pair()}", "--out",
                 str(tmp_path / "none")]) == 2                                   # nobody
