"""``merbench run`` and ``merbench serve``: the bench's main job.

- ``merbench run``: world + bus + firmware child process, in real time, until the
  firmware exits, ``--duration``, ``--distance``, the terrain's edge, or Ctrl-C. With no
  arguments: the reference firmware in SISO mode driving the 12-legged point-leg MER on
  ``rg017`` from a seeded random start, on a wire-timed bus.
- ``merbench serve``: the same world and bus, no child process: prints the port and
  waits for a firmware started by hand (a debugger, another language) until Ctrl-C.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from firmware_bridge.commands import add_bus_arguments
from firmware_bridge.errors import MerbenchError


def _add_world_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="mer_n6_point",
                   help="robot: a canonical name in urdf/ or a robot spec .toml (default mer_n6_point)")
    p.add_argument("--terrain", default="rg017",
                   help="terrain: flat, rg017, rg032, a terrain .toml or a CSV grid (default rg017)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random start (default 0)")
    p.add_argument("--start", metavar="X,Y,YAW", default=None,
                   help="start pose of the head (m, m, rad) instead of a random one")
    add_bus_arguments(p)
    p.add_argument("--runs", metavar="DIR", default="runs", help="where run directories go (default ./runs)")
    p.add_argument("--out", metavar="DIR", default=None, help="write the run into exactly this directory")
    p.add_argument("--physics-rate", type=float, default=None, metavar="HZ",
                   help="physics rate (default: the world's)")
    p.add_argument("--friction", type=float, default=None, help="foot-terrain friction coefficient")
    p.add_argument("--no-mocap", action="store_true", help="no emulated motion capture (mocap.csv)")
    p.add_argument("--no-plots", action="store_true",
                   help="no trajectory.png and displacement.png (a study draws its own figures)")
    p.add_argument("--mocap-rate", type=float, default=None, metavar="HZ",
                   help="mocap frame rate (default 120 Hz, Motive's default; up to 240)")
    p.add_argument("--mocap-noise", type=float, default=None, metavar="PX",
                   help="mocap centroid noise, pixels (default: the rig's)")
    p.add_argument("--mocap-image-rate", type=float, default=None, metavar="HZ",
                   help="also run the image path (render, detect, triangulate) in the loop at "
                        "this rate, in a low-priority process: mocap_image.csv and "
                        "mocap_overhead.mp4; frames it cannot keep up with are dropped")
    p.add_argument("--mavlink", default=None, metavar="URL",
                   help="stream the head pose as ATT_POS_MOCAP, e.g. udpout:127.0.0.1:14550 "
                        "(the reference firmware gets its own copy on a port of its own)")
    p.add_argument("--mavlink-odometry", action="store_true",
                   help="with --mavlink, also send ODOMETRY (frame LOCAL_NED, estimator MOCAP)")
    p.add_argument("--natnet", nargs="?", const="127.0.0.1:1510", default=None, metavar="ADDR",
                   help="serve the mocap over NatNet as Motive does (bitstream 4.1): the command "
                        "port at ADDR = HOST[:PORT] (default 127.0.0.1:1510), data on PORT + 1; "
                        "unicast unless --natnet-multicast")
    p.add_argument("--natnet-multicast", nargs="?", const="239.255.42.99", default=None,
                   metavar="GROUP",
                   help="with --natnet, send the frames to this multicast group (default "
                        "239.255.42.99, Motive's) instead of to each connected client")
    p.add_argument("--no-pin", action="store_true",
                   help="with SCHED_FIFO, do not pin the world to its own CPU")
    p.add_argument("--rt-priority", type=int, default=50, metavar="N",
                   help="SCHED_FIFO priority of the world loop when permitted, the bus process "
                        "one above (default 50; 0: normal scheduling). See docs/realtime.md")
    p.add_argument("--clock", default="wall", metavar="CLOCK",
                   help="what paces the run: wall (sim time kept on wall time; the default), "
                        "scaled:K (the firmware's clocks and the world at K x wall time, "
                        "0 < K <= 10) or lockstep (virtual time: reproducible, as fast as "
                        "the CPUs allow). docs/clocks.md")
    p.add_argument("--cpu-scale", type=float, default=0.0, metavar="F",
                   help="with --clock lockstep: charge the firmware's CPU time x F of virtual "
                        "time, as on a board F x slower (default 0: compute is free)")
    p.add_argument("--watchdog", type=float, default=None, metavar="S",
                   help="with --clock lockstep: stop the run when a firmware thread runs this "
                        "many seconds of wall time without blocking (default 10)")
    p.add_argument("--faults", metavar="FAULTS.toml", default=None,
                   help="apply this fault script: dead servos, bus errors, stuck sensors, lost "
                        "mocap, each at a time, distance, cycle or at random (docs/faults.md)")
    p.add_argument("--aftermath", type=float, default=0.0, metavar="S",
                   help="after a firmware crash the world runs on S s of sim time, so the "
                        "summary says what its servos do with no control loop (stopped by "
                        "their Bus Watchdog, or still driving); default 0. docs/faults.md")
    p.add_argument("--quiet", action="store_true", help="no progress line")


def register(subparsers) -> None:
    run = subparsers.add_parser("run", help="run firmware against the simulated robot, in real time")
    _add_world_args(run)
    run.add_argument("--firmware", metavar="CMD", default=None,
                     help='firmware command line; {port} is replaced by the bench\'s port '
                          '(default: the reference firmware, python -m firmware.mer_gait)')
    run.add_argument("--mode", choices=("siso", "open"), default="siso",
                     help="reference firmware mode (default siso)")
    run.add_argument("--firmware-args", default="", metavar="ARGS",
                     help="extra arguments for the reference firmware, e.g. \"--ap 0.35 --cycles 3\"")
    run.add_argument("--duration", type=float, default=120.0, metavar="S",
                     help="stop after this much sim time (default 120 s; 0 = no limit)")
    run.add_argument("--distance", type=float, default=0.60, metavar="M",
                     help="stop after this forward distance (default 0.60 m, the paper's 60 cm; 0 = off)")
    run.add_argument("--no-edge-stop", action="store_true", help="do not stop at the terrain's edge")
    run.set_defaults(func=cmd_run)

    serve = subparsers.add_parser("serve", help="start the world and the bus, wait for a firmware")
    _add_world_args(serve)
    serve.set_defaults(func=cmd_serve)


def _start(text: str | None):
    if text is None:
        return None
    try:
        x, y, yaw = (float(v) for v in text.split(","))
    except ValueError:
        raise MerbenchError(f"--start {text}: expected X,Y,YAW in m, m, rad, e.g. 1.0,0,0") from None
    return (x, y, yaw)


def _config(args, **kw):
    from firmware_bridge.commands import transport_url

    from ..run import RunConfig

    return RunConfig(
        robot=args.robot, terrain=args.terrain, seed=args.seed, start=_start(args.start),
        timing=args.timing, ignore_baud=args.ignore_baud,
        transport=transport_url(args.link, args.tcp), runs_root=Path(args.runs),
        run_dir=Path(args.out) if args.out else None, physics_rate=args.physics_rate,
        friction=args.friction, progress=not args.quiet, plots=not args.no_plots, mocap=not args.no_mocap,
        rt_priority=args.rt_priority, pin_cpus=not args.no_pin, mocap_rate=args.mocap_rate, mocap_noise_px=args.mocap_noise,
        mocap_image_rate=args.mocap_image_rate, mavlink=args.mavlink,
        mavlink_odometry=args.mavlink_odometry, natnet=args.natnet,
        natnet_multicast=args.natnet_multicast, clock=args.clock,
        cpu_scale=args.cpu_scale, watchdog_s=args.watchdog,
        faults=Path(args.faults) if args.faults else None, aftermath_s=args.aftermath, **kw)


def _print_summary(res) -> None:
    s = res.summary

    def f(v, fmt):
        return "n/a" if v is None else format(v, fmt)

    lines = [
        f"run directory   {res.run_dir}",
        f"stopped by      {s['stop_reason']}",
        f"sim time        {s['sim_time_s']:.2f} s  (real-time factor {f(s['realtime_factor'], '.3f')})",
        f"distance        {100 * s['distance_m']:.1f} cm forward, {100 * s['lateral_m']:.1f} cm lateral",
        f"speed           {f(s['cm_per_cycle'], '.1f')} cm/cycle, {f(s['bl_per_cycle'], '.3f')} BL/cycle"
        f"  (period {f(s['gait_period_s'], '.2f')} s, {f(s['cycles'], '.2f')} cycles)",
        f"duty factor     {f(s['duty_factor'], '.3f')} (measured, all feet)",
        (f"overruns        {s['overruns']} (worst {s['worst_lateness_ms']:.2f} ms late)"
         if "worst_lateness_ms" in s else
         f"overruns        none by construction (virtual time, {s.get('virtual_time_s', 0):.2f} s)"),
        f"bus errors      {s['bus'].get('errors', 0)}",
        f"firmware        {s['firmware_exit'] or 'none'}",
    ]
    late = _reply_line(s["bus"].get("reply_lateness_ms"))
    if late:
        lines.append(f"bus replies     {late}")
    m = s.get("mocap")
    if m and "error_rms_m" in m:
        lines.append(f"mocap           {m['frames']} frames, markers seen {100 * m['visibility_mean']:.1f} %"
                     f" of frames, error {1e3 * (m['error_rms_m'] or 0):.2f} mm RMS"
                     f" / {1e3 * (m['error_p95_m'] or 0):.2f} mm p95")
        if m.get("left_view"):
            first = m["left_view"][0]
            lines.append(f"mocap view      the head left the cameras' view at {first['t']:.2f} s "
                         f"(x {100 * first['x']:.0f} cm, y {100 * first['y']:.0f} cm) and was out "
                         f"of it {m['out_of_view_s']:.1f} s (no mocap there)")
    nat = (m or {}).get("natnet")
    if nat:
        how = f"multicast {nat['multicast']}:{nat['data_port']}" if nat["multicast"] else \
            f"unicast to {nat['clients']} client(s)"
        lines.append(f"natnet          {nat['frames_sent']} frames served at {nat['address']} "
                     f"(NatNet {nat['natnet_version']}), {how}")
    mi = s.get("mocap_image")
    if mi:
        if "error_rms_m" in mi:
            lines.append(f"image path      {mi['frames']} frames ({mi['dropped']} dropped), "
                         f"markers seen {100 * mi['visibility_mean']:.1f} %, error "
                         f"{1e3 * (mi['error_rms_m'] or 0):.2f} mm RMS")
        else:
            lines.append(f"image path      {mi.get('error', 'failed')}")
    mach = s.get("machine") or {}
    if mach.get("stalls"):
        lines.append(f"machine         the host stopped this VM {mach['steal_ms']:.0f} ms in all "
                     f"(steal time; worst {mach['worst_stall_ms']:.0f} ms in 0.5 s): nothing ran "
                     f"then, the bus neither; events.jsonl 'machine_stall'")
    fl = s.get("faults")
    if fl:
        kinds = sorted({a["fault"] for a in fl["applied"]})
        lines.append(f"faults          {len(fl['applied'])} applied ({', '.join(kinds) or 'none'}); "
                     "events.jsonl 'fault' and 'fault_end'")
    lines.append(f"outcome         {s['outcome']} (exit {s['exit_code']}): {s['outcome_why']}")
    if s.get("kept_pace") is False:
        lines.append(f"WARNING: the world kept {s['achieved_scale']:g} x wall of the asked "
                     f"scaled:{s['scale']:g}; it gave time up, and the firmware's clock ended "
                     f"{s['firmware_ahead_s']:.2f} s ahead of sim time; see events.jsonl "
                     "(scaled_behind)")
    elif s.get("fell_behind_realtime"):
        lines.append("WARNING: the bench fell behind real time; see events.jsonl (overrun)")
    print("\n".join(lines))


def _reply_line(r) -> str:
    """How late the bus's replies were (the summary's line), or "" with none."""
    if not r or not r.get("count"):
        return ""
    return (f"late p50 {r['p50']:.2f} ms, p99 {r['p99']:.2f} ms, max {r['max']:.1f} ms; "
            f"{r['over_sdk_timeout']} past the SDK's {r['sdk_timeout_ms']:g} ms timeout")


def _limit(flag: str, value: float) -> float | None:
    """A stop limit: positive, or 0 for none; anything else is bad input."""
    if not value >= 0:                      # negative, or NaN
        raise MerbenchError(f"{flag} {value:g}: expected a positive number, or 0 for no limit")
    return value if value > 0 else None


def _natnet_line(cfg) -> str:
    """Where the NatNet server listens (a second line after the port), or ""."""
    if cfg.natnet is None:
        return ""
    from ..mocap.natnet_stream import parse_natnet_address

    host, port = parse_natnet_address(cfg.natnet)
    mode = f"multicast {cfg.natnet_multicast}" if cfg.natnet_multicast else "unicast"
    return f"\nnatnet: command {host}:{port}, data {host}:{port + 1} ({mode})"


def cmd_run(args) -> int:
    from ..run import Run

    cfg = _config(args, firmware=args.firmware, firmware_mode=args.mode,
                  firmware_args=args.firmware_args,
                  duration=_limit("--duration", args.duration),
                  distance=_limit("--distance", args.distance),
                  stop_at_edge=not args.no_edge_stop)
    res = Run(cfg, on_ready=lambda port: print(f"bench port: {port}{_natnet_line(cfg)}",
                                               flush=True)).execute()
    _print_summary(res)
    return res.exit_code


def cmd_serve(args) -> int:
    from ..run import Run

    cfg = _config(args, wait_for_firmware=False, duration=None, distance=None, stop_at_edge=False)

    def ready(port: str) -> None:
        print(f"bench port: {port}{_natnet_line(cfg)}\nwaiting for a firmware; Ctrl-C to stop",
              flush=True)

    res = Run(cfg, on_ready=ready).execute()
    _print_summary(res)
    return res.exit_code
