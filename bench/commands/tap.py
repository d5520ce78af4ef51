"""``merbench tap``: record a real robot's bus through a transparent tap (``bench.tap``).

``merbench tap --port /dev/ttyUSB0 [--baud B] [--firmware CMD | --link PATH] [--decode]
[--no-safe-stop] [--twin [--terrain T] [--start X,Y,YAW]] [--natnet HOST[:PORT]
[--natnet-local IP] [--natnet-multicast [GROUP]]]``
"""

from __future__ import annotations

from pathlib import Path

from firmware_bridge.errors import MerbenchError


def register(subparsers) -> None:
    tap = subparsers.add_parser("tap", help="record a real robot's servo bus through a transparent tap")
    tap.add_argument("--port", required=True, help="the real servo port (/dev/ttyUSB0, a U2D2)")
    tap.add_argument("--baud", type=int, default=1_000_000,
                     help="the real port's baud until the firmware sets one (default 1000000)")
    tap.add_argument("--robot", default="mer_n6_point",
                     help="the robot on the bus: its IDs, models and joints (default mer_n6_point)")
    tap.add_argument("--firmware", metavar="CMD", default=None,
                     help="firmware command line; {port} becomes the tap's port (default: wait "
                          "for a firmware started by hand, until Ctrl-C)")
    tap.add_argument("--link", metavar="PATH", default=None,
                     help="keep a symlink to the tap's pty here (e.g. /tmp/ttyMER0)")
    tap.add_argument("--decode", action="store_true",
                     help="print one decoded line a transaction as it happens")
    tap.add_argument("--no-safe-stop", action="store_true",
                     help="do not switch torque off on the IDs seen when the firmware or the tap ends")
    tap.add_argument("--twin", action="store_true",
                     help="run the simulated robot beside the real one, driven by the same writes")
    tap.add_argument("--terrain", default="flat", help="the twin's terrain (default flat)")
    tap.add_argument("--start", metavar="X,Y,YAW", default=None,
                     help="the twin's start pose (default: the terrain's)")
    tap.add_argument("--seed", type=int, default=0, help="the twin's world seed")
    tap.add_argument("--runs", metavar="DIR", default="runs", help="where run directories go")
    tap.add_argument("--out", metavar="DIR", default=None, help="write the run into exactly this directory")
    tap.add_argument("--no-plots", action="store_true", help="no sim_vs_real.png")
    tap.add_argument("--rt-priority", type=int, default=50, metavar="N",
                     help="SCHED_FIFO priority of the tap's forwarding thread, when permitted "
                          "(default 50; 0: normal scheduling; its bookkeeping is always normal)")
    tap.add_argument("--natnet", metavar="ADDR", default=None,
                     help="record a Motive's NatNet stream (its command address HOST[:PORT], "
                          "port 1510 by default) as mocap.csv on the tap's clock")
    tap.add_argument("--natnet-local", metavar="IP", default="127.0.0.1",
                     help="with --natnet, this machine's address on Motive's network")
    tap.add_argument("--natnet-multicast", nargs="?", const="239.255.42.99", default=None,
                     metavar="GROUP", help="with --natnet, Motive streams multicast to GROUP "
                     "(default 239.255.42.99)")
    tap.add_argument("--quiet", action="store_true", help="no progress line")
    tap.set_defaults(func=cmd_tap)


def cmd_tap(args) -> int:
    from ..tap import TapConfig, TapFailure, TapRun
    from .run import _start

    if args.baud <= 0:
        raise MerbenchError(f"--baud {args.baud}: expected a positive number of bit/s")
    cfg = TapConfig(port=args.port, baud=args.baud, robot=args.robot, firmware=args.firmware,
                    link=args.link, runs_root=Path(args.runs),
                    run_dir=Path(args.out) if args.out else None, decode=args.decode,
                    safe_stop=not args.no_safe_stop, twin=args.twin, terrain=args.terrain,
                    start=_start(args.start), seed=args.seed, plots=not args.no_plots,
                    progress=not args.quiet, rt_priority=args.rt_priority,
                    natnet=args.natnet, natnet_local=args.natnet_local,
                    natnet_multicast=args.natnet_multicast)
    if cfg.natnet is not None:
        from ..mocap.natnet_stream import NatNetConfig

        NatNetConfig(cfg.natnet, cfg.natnet_multicast).check()   # before the port opens
    elif cfg.natnet_multicast is not None:
        raise MerbenchError("--natnet-multicast needs --natnet ADDR")

    def ready(port: str, run_dir) -> None:
        print(f"tap port: {port}\nrun directory: {run_dir}", flush=True)
        if not args.firmware:
            print("waiting for a firmware; Ctrl-C to stop", flush=True)

    run = TapRun(cfg, on_ready=ready)
    try:
        s = run.execute()
    except TapFailure:
        print(f"run directory   {run.run_dir}")
        raise
    _print(s, run.run_dir)
    return s["exit_code"]


def _print(s, run_dir) -> None:
    b = s["bus"]
    lines = [f"run directory   {run_dir}",
             f"stopped by      {s['stop_reason']} after {s['sim_time_s']:.2f} s",
             f"bus             {b['packets_out']} packets out, {b['packets_in']} in; "
             f"{b['timeouts']} timeouts, {b['crc_errors']} CRC errors, "
             f"{b['hardware_errors']} hardware errors",
             f"firmware        {s['firmware_exit'] or 'external'}"]
    safe = s.get("safe_stop")
    if isinstance(safe, dict):
        lines.append(f"safe stop       torque off sent to {len(safe['ids'])} IDs, "
                     f"{len(safe['confirmed'])} confirmed off")
    else:
        lines.append("safe stop       off (--no-safe-stop)")
    twin = s.get("twin")
    if twin and "rms_rad" in twin:
        lines.append(f"twin            joint RMS error {twin['rms_rad']:.4f} rad (worst "
                     f"{twin['worst_joint']} {twin['worst_rms_rad']:.4f} rad)")
    elif twin:
        lines.append(f"twin            {twin.get('error', 'no data')}")
    m = s.get("mocap")
    if m:
        lines.append(f"mocap           {m['frames']} NatNet frames from {m['server']} "
                     f"({m['lost']} lost) into mocap.csv" if "frames" in m else
                     f"mocap           {m.get('error')}")
    lines.append(f"outcome         {s['outcome']} (exit {s['exit_code']}): {s['outcome_why']}")
    print("\n".join(lines))
