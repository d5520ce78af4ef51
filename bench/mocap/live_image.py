"""The image path in the loop, at a low rate, in a process of its own.

Rendering four cameras costs hundreds of ms a frame (docs/mocap.md), far more than a
2 ms physics step, so ``merbench run --mocap-image-rate HZ`` hands poses to a child
process (``python -m bench.mocap.live_image``) that renders them with the offline
path's ``ImageRecorder`` into the run directory (``mocap_image.csv``,
``mocap_overhead.mp4``). The child runs at nice +10: it only takes CPU the run leaves.

Protocol: the parent writes frames to the child's stdin, each ``len`` (uint32) then
``len`` float64 values ``t, head xyz, head quaternion xyzw, joint angles``; the child
writes one byte to stdout when it has finished a frame. The parent offers a frame
only when the previous one is done, so a child that cannot keep up drops frames
(counted) rather than queueing them; the run never waits. On EOF the child closes its
files and prints its summary as one JSON line.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from firmware_bridge.errors import MerbenchError

NICE = 10
_LEN = struct.Struct("<I")


def _read_exact(f, n: int) -> bytes | None:
    buf = b""
    while len(buf) < n:
        chunk = f.read(n - len(buf))
        if not chunk:
            return None
        buf += chunk
    return buf


def child_main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench.mocap.live_image")
    ap.add_argument("--robot", required=True)
    ap.add_argument("--terrain", required=True)
    ap.add_argument("--rig", required=True, help="rig TOML (the run's rig.toml)")
    ap.add_argument("--out", required=True, help="run directory")
    ap.add_argument("--rate", type=float, required=True, help="frame rate, Hz")
    ap.add_argument("--size", default="640x512")
    ap.add_argument("--camera", type=int, default=0)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the parent ends us by closing stdin
    try:
        os.nice(NICE)
    except OSError:
        pass
    from bench.robot import load_robot
    from bench.terrain import load_terrain

    from .image_recorder import ImageRecorder
    from .rig import load_rig

    w, h = (int(v) for v in args.size.lower().split("x"))
    rig = load_rig(args.rig).with_size(w, h)
    rec = ImageRecorder(load_robot(args.robot), load_terrain(args.terrain), rig,
                        Path(args.out), fps=args.rate, camera=args.camera, seed=args.seed)
    stdin, stdout = sys.stdin.buffer, sys.stdout.buffer
    stdout.write(b"R")                                  # ready
    stdout.flush()
    try:
        while True:
            head = _read_exact(stdin, _LEN.size)
            if head is None:
                break
            n = _LEN.unpack(head)[0]
            body = _read_exact(stdin, 8 * n)
            if body is None:
                break
            v = np.frombuffer(body, dtype="<f8")
            rec.frame(v[0], v[1:4], v[4:8], v[8:])
            stdout.write(b".")
            stdout.flush()
    finally:
        summary = rec.close()
    stdout.write(b"\n" + json.dumps(summary).encode() + b"\n")
    stdout.flush()
    return 0


MAX_RATE_HZ = 30.0   # a frame takes ~0.5 s to render: more only drops frames


def check_rate(rate_hz: float) -> None:
    """A clear error for a frame rate the in-loop image path does not take."""
    if not 0 < rate_hz <= MAX_RATE_HZ:
        raise MerbenchError(f"--mocap-image-rate {rate_hz:g}: expected 0 < Hz <= {MAX_RATE_HZ:g}")


class LiveImagePath:
    """The parent's side: offer poses at ``rate_hz`` of sim time; see the module docstring.

    Args:
        robot, terrain: names or paths, as the run was given them.
        rig_path: the run's rig.toml.
        out_dir: the run directory.
        rate_hz: frames per second of sim time wanted.
        size: render size (w, h), px.
    """

    def __init__(self, robot: str, terrain: str, rig_path: str | Path, out_dir: str | Path,
                 rate_hz: float, size: tuple[int, int] = (640, 512), camera: int = 0,
                 seed: int = 0, ready_timeout: float = 60.0):
        check_rate(rate_hz)
        self.rate_hz = float(rate_hz)
        argv = [sys.executable, "-m", "bench.mocap.live_image", "--robot", str(robot),
                "--terrain", str(terrain), "--rig", str(rig_path), "--out", str(out_dir),
                "--rate", f"{rate_hz:g}", "--size", f"{size[0]}x{size[1]}",
                "--camera", str(camera), "--seed", str(seed)]
        self.log_path = Path(out_dir) / "mocap_image.log"
        self._log = open(self.log_path, "w")
        self.proc = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=self._log)
        self._out = self.proc.stdout.fileno()
        r, _, _ = select.select([self._out], [], [], ready_timeout)
        if not r or os.read(self._out, 1) != b"R":
            self.proc.kill()
            self.proc.wait()
            self._log.close()
            raise MerbenchError(f"the live image path did not start; see {self.log_path}")
        self.offered = self.dropped = 0
        self._busy = False
        self._next: float | None = None

    def maybe_offer(self, t: float, head_position, head_quaternion, joint_angles) -> bool:
        """Offer the pose at sim time ``t`` s if a frame is due; never blocks. Returns
        whether it was sent (False when not due, or dropped: the child was busy)."""
        if self._next is None:
            self._next = t
        if t + 1e-9 < self._next:
            return False
        while self._next <= t + 1e-9:
            self._next += 1.0 / self.rate_hz
        if self._busy and select.select([self._out], [], [], 0)[0]:
            # one "." a finished frame; b"" when the child died (poll() below says so)
            self._busy = not os.read(self._out, 4096)
        if self._busy or self.proc.poll() is not None:
            self.dropped += 1
            return False
        v = np.concatenate([[t], np.asarray(head_position, float), np.asarray(head_quaternion, float),
                            np.asarray(joint_angles, float)]).astype("<f8")
        try:
            os.write(self.proc.stdin.fileno(), _LEN.pack(len(v)) + v.tobytes())
        except BrokenPipeError:
            self.dropped += 1
            return False
        self._busy = True
        self.offered += 1
        return True

    def close(self, timeout: float = 120.0) -> dict[str, Any]:
        """Let the child finish its last frame and its files; its summary, plus the
        frames offered and dropped."""
        try:
            out, _ = self.proc.communicate(timeout=timeout)   # closes stdin: EOF ends the child
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        self._log.close()
        text = (out or b"").decode(errors="replace")
        summary: dict[str, Any] = {}
        for line in text.splitlines():
            if line.startswith("{"):
                summary = json.loads(line)
        if not summary:
            summary = {"error": f"the live image path failed (exit {self.proc.returncode}); "
                                f"see {self.log_path.name}"}
        summary.update(rate_hz=self.rate_hz, offered=self.offered, dropped=self.dropped)
        return summary


if __name__ == "__main__":
    sys.exit(child_main())
