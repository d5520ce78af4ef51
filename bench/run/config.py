"""What defines a run (``RunConfig``), and the checks a bad one fails before any set-up."""

from __future__ import annotations

import shlex
import sys
from dataclasses import dataclass
from pathlib import Path

from firmware_bridge.errors import MerbenchError

from ..firmware_process import firmware_argv
from .clock import parse_clock


@dataclass
class RunConfig:
    """Everything that defines a run. Times in s, distances in m.

    ``firmware`` None means the reference firmware (``firmware.mer_gait``) in
    ``firmware_mode``; any other command must contain ``{port}``.
    """

    robot: str = "mer_n6_point"
    terrain: str = "rg017"
    seed: int = 0
    start: tuple[float, float, float] | None = None   # (x, y, yaw); None: random, seeded
    firmware: str | None = None
    firmware_mode: str = "siso"
    firmware_args: str = ""
    duration: float | None = 120.0
    distance: float | None = 0.60
    stop_at_edge: bool = True
    timing: str = "wire"
    ignore_baud: bool = False
    transport: str = "pty://"          # pty://[?link=PATH] or tcp://HOST:PORT
    runs_root: Path = Path("runs")
    run_dir: Path | None = None        # an explicit directory instead of runs_root/<stamp>
    label: str | None = None
    realtime: bool = True
    physics_rate: float | None = None  # Hz; None: the world's default
    friction: float | None = None
    mocap: bool = True                 # emulated OptiTrack: mocap.csv (Motive CSV) at mocap_rate
    mocap_rate: float | None = None    # Hz; None: the rig's (120 Hz, Motive's default)
    mocap_noise_px: float | None = None
    mocap_image_rate: float | None = None  # Hz: the image path in the loop too (live_image)
    mavlink: str | None = None         # e.g. "udpout:127.0.0.1:14550": stream the head pose
    mavlink_odometry: bool = False     # ... with ODOMETRY beside ATT_POS_MOCAP
    natnet: str | None = None          # "HOST[:PORT]": serve the mocap over NatNet there
    natnet_multicast: str | None = None  # ... to this multicast group instead of unicast
    progress: bool = True
    plots: bool = True                 # trajectory.png, displacement.png at the end
    wait_for_firmware: bool = True     # False for `merbench serve` (no child process)
    # SCHED_FIFO priority of the world loop when permitted, the bus process one above it
    # (its deadlines are the shorter); 0: normal scheduling. docs/realtime.md.
    rt_priority: int = 50
    pin_cpus: bool = True              # with SCHED_FIFO: the world on its own CPU
    clock: str = "wall"                # bench.run.clock: what paces the run
    cpu_scale: float = 0.0             # lockstep: charge the firmware's CPU time x this
    watchdog_s: float | None = None    # lockstep: wall s a firmware thread may not block
    faults: Path | None = None         # a fault script (bench.faults, docs/faults.md)
    aftermath_s: float = 0.0           # after a firmware crash, s of sim time the world runs on

    def check(self) -> None:
        """Fail on bad input in one line (``MerbenchError``) before anything is built."""
        if self.wait_for_firmware and self.firmware:
            firmware_argv(self.firmware, "PORT")
        if self.faults is not None:
            from ..faults import load_faults

            load_faults(self.faults)
        if self.mocap_image_rate:
            from ..mocap.live_image import check_rate

            check_rate(self.mocap_image_rate)
            if not self.mocap:
                raise MerbenchError("--mocap-image-rate needs mocap (drop --no-mocap)")
        if self.mavlink is not None:
            from ..mocap.mavlink_stream import parse_address

            if not self.mocap:
                raise MerbenchError("--mavlink streams the mocap: drop --no-mocap")
            parse_address(self.mavlink)
        elif self.mavlink_odometry:
            raise MerbenchError("--mavlink-odometry needs --mavlink URL")
        if self.natnet is not None:
            from ..mocap.natnet_stream import NatNetConfig

            if not self.mocap:
                raise MerbenchError("--natnet serves the mocap: drop --no-mocap")
            NatNetConfig(self.natnet, self.natnet_multicast).check()
        elif self.natnet_multicast is not None:
            raise MerbenchError("--natnet-multicast needs --natnet")
        if not self.cpu_scale >= 0:
            raise MerbenchError(f"--cpu-scale {self.cpu_scale:g}: must be 0 or more")
        if not (self.aftermath_s >= 0 and self.aftermath_s <= 60):
            raise MerbenchError(f"--aftermath {self.aftermath_s:g}: must be from 0 to 60 s")
        if self.watchdog_s is not None and not self.watchdog_s > 0:
            raise MerbenchError(f"--watchdog {self.watchdog_s:g}: must be more than 0 s")
        clock = parse_clock(self.clock, realtime=self.realtime, cpu_scale=self.cpu_scale,
                            serve=not self.wait_for_firmware, watchdog_s=self.watchdog_s)
        if clock.preloads and self.wait_for_firmware:
            # a firmware that cannot take the shim fails here, before anything is built
            from firmware_bridge.vtime.elf import check_interposable

            cmd = self.firmware or f"{shlex.quote(sys.executable)} {{port}}"
            check_interposable(firmware_argv(cmd, "PORT"), clock.name)
