"""``merbench bus``: the bus alone (``firmware_bridge.commands``) and ``bus replay``.

- ``merbench bus replay CAPTURE [--robot R] [--terrain T] [--start X,Y,YAW] [--seed N]
  [--out DIR]``: the host-to-device traffic of a capture (real or simulated) replayed
  into the simulation at its recorded times; a run directory of what the simulated
  robot does under exactly those commands (``bench.replay``).
"""

from __future__ import annotations

from pathlib import Path

from firmware_bridge import commands as bus_commands


def register(subparsers) -> None:
    sub = bus_commands.register(subparsers)
    replay = sub.add_parser("replay", help="replay a capture's commands into the simulation")
    replay.add_argument("capture", metavar="CAPTURE", help="a bus_capture.jsonl")
    replay.add_argument("--robot", default=None,
                        help="robot (default: the recorded run's, from its meta.json; else mer_n6_point)")
    replay.add_argument("--terrain", default=None,
                        help="terrain (default: the recorded run's; else flat)")
    replay.add_argument("--start", metavar="X,Y,YAW", default=None,
                        help="start pose of the head (default: the recorded run's on its terrain)")
    replay.add_argument("--seed", type=int, default=None, help="world seed (default: the run's)")
    replay.add_argument("--runs", metavar="DIR", default="runs", help="where run directories go")
    replay.add_argument("--out", metavar="DIR", default=None, help="write into exactly this directory")
    replay.add_argument("--no-plots", action="store_true", help="no trajectory.png, displacement.png")
    replay.set_defaults(func=cmd_replay)


def cmd_replay(args) -> int:
    from ..replay import replay_capture
    from .run import _start

    s = replay_capture(args.capture, robot=args.robot, terrain=args.terrain,
                       start=_start(args.start), seed=args.seed, runs_root=Path(args.runs),
                       out=args.out, plots=not args.no_plots, progress=True)
    print(f"run directory   {s['run_dir']}\n"
          f"commands        {s['commands']} replayed over {s['sim_time_s']:.2f} s of sim time\n"
          f"distance        {100 * s['distance_m']:.1f} cm forward, {100 * s['lateral_m']:.1f} cm lateral")
    return 0
