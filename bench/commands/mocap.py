"""``merbench mocap``: check a camera rig against a terrain; render a run offline; record
a Motive's NatNet stream; import a Motive CSV export into a run.

    merbench mocap calibrate --terrain NAME [--rig RIG.toml] [--png FILE] [--write-rig FILE]
                             [--resolution CM]
    merbench mocap render RUN_DIR [--rig RIG.toml] [--size WxH] [--camera N] [--every N]
                          [--max-frames N] [--workers N]
    merbench mocap record HOST[:PORT] --out DIR [--local IP] [--multicast [GROUP]]
                          [--data-port N] [--duration S] [--rigid-body NAME]
    merbench mocap import RUN_DIR TAKE.csv [--offset S] [--up y|z] [--rigid-body NAME]
                          [--replace] [--no-plots]

Without ``--rig``, calibrate places the default four cameras over the terrain.
"""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path

from firmware_bridge.errors import MerbenchError


def register(subparsers) -> None:
    parser = subparsers.add_parser("mocap", help="motion-capture rig check, offline render, "
                                   "NatNet recording, Motive CSV import",
                                   description="OptiTrack: calibrate and render the emulated "
                                   "rig; record a Motive's NatNet stream; import a Motive take.")
    sub = parser.add_subparsers(dest="mocap_command", metavar="ACTION")
    parser.set_defaults(func=lambda a: (parser.print_help(), 2)[1])

    c = sub.add_parser("calibrate", help="map where fewer than two cameras see the terrain")
    c.add_argument("--terrain", required=True, help="canonical name or .toml/.csv path")
    c.add_argument("--rig", help="rig spec TOML (default: four cameras placed automatically)")
    c.add_argument("--png", help="coverage map PNG (default: coverage_<terrain>.png)")
    c.add_argument("--write-rig", help="also write the rig used as a rig spec TOML")
    c.add_argument("--resolution", type=float, default=1.0, help="grid step, cm (default 1)")
    c.set_defaults(func=_calibrate)

    r = sub.add_parser("render", help="replay a run's truth.csv through the image path")
    r.add_argument("run_dir", help="run directory (meta.json, truth.csv)")
    r.add_argument("--rig", help="rig spec TOML (default: the run's rig.toml, else automatic)")
    r.add_argument("--size", default="640x512", help="render size WxH, px (default 640x512)")
    r.add_argument("--camera", type=int, default=0, help="camera in the video (default 0)")
    r.add_argument("--every", type=int, default=1, help="render every n-th truth row")
    r.add_argument("--max-frames", type=int, help="stop after this many frames")
    r.add_argument("--workers", type=int, default=None,
                   help="rendering processes (default: one per CPU; frames are independent)")
    r.set_defaults(func=_render)

    rec = sub.add_parser("record", help="record a Motive's NatNet stream as mocap.csv")
    rec.add_argument("server", help="Motive's command address HOST[:PORT] (port 1510 by default)")
    rec.add_argument("--out", required=True, metavar="DIR",
                     help="directory to write mocap.csv into (created; a run directory too)")
    rec.add_argument("--local", default="127.0.0.1", metavar="IP",
                     help="this machine's address on Motive's network (default 127.0.0.1)")
    rec.add_argument("--multicast", nargs="?", const="239.255.42.99", default=None,
                     metavar="GROUP", help="Motive streams multicast to GROUP (default "
                     "239.255.42.99) instead of unicast")
    rec.add_argument("--data-port", type=int, default=None, metavar="N",
                     help="multicast data port (default: the command port + 1)")
    rec.add_argument("--duration", type=float, default=0.0, metavar="S",
                     help="stop after S seconds (default 0: until Ctrl-C)")
    rec.add_argument("--rigid-body", default=None, metavar="NAME",
                     help='rigid body to record (default "head", else the first)')
    rec.set_defaults(func=_record)

    imp = sub.add_parser("import", help="import a Motive CSV export of a take into a run")
    imp.add_argument("run_dir", help="run directory (meta.json)")
    imp.add_argument("take", help="the Motive CSV export")
    imp.add_argument("--offset", type=float, default=None, metavar="S",
                     help="run time of the take's time 0, s (default: from the take's Capture "
                          "Start Time and the run's start, to the second)")
    imp.add_argument("--up", choices=("y", "z"), default="y",
                     help="the take's up axis (default y, Motive's)")
    imp.add_argument("--rigid-body", default=None, metavar="NAME",
                     help='rigid body whose path the summary and plots use (default "head", '
                          "else the first)")
    imp.add_argument("--replace", action="store_true", help="overwrite the run's mocap.csv")
    imp.add_argument("--no-plots", action="store_true", help="no trajectory/displacement PNGs")
    imp.set_defaults(func=_import)


def _calibrate(args) -> int:
    from bench.mocap.coverage import coverage_map, write_coverage_png
    from bench.mocap.rig import load_rig, rig_for_terrain, rig_to_toml
    from bench.terrain import load_terrain

    if not 0.1 <= args.resolution <= 20:
        raise MerbenchError("--resolution must be from 0.1 to 20 cm")
    field = load_terrain(args.terrain)
    rig = load_rig(args.rig) if args.rig else rig_for_terrain(field)
    for cam in rig.cameras:
        x, y, z = cam.position
        print(f"{cam.name}: at ({x:.3f}, {y:.3f}, {z:.3f}) m, {cam.width}x{cam.height} px, "
              f"{cam.hfov_deg:.1f} deg")
    cov = coverage_map(rig, field, resolution=args.resolution / 100)
    png = Path(args.png or f"coverage_{field.name or 'terrain'}.png")
    write_coverage_png(cov, png, title=field.name)
    frac = cov.fraction_under_two
    print(f"field {field.length:.2f} x {field.width:.2f} m: {100 * frac:.2f}% of the surface "
          f"seen by fewer than two cameras; map: {png}")
    if args.write_rig:
        Path(args.write_rig).write_text(rig_to_toml(rig))
        print(f"rig written to {args.write_rig}")
    return 0


def _render(args) -> int:
    from bench.mocap.render_run import render_run

    m = re.fullmatch(r"(\d+)x(\d+)", args.size)
    if not m:
        raise MerbenchError(f"--size must be WIDTHxHEIGHT in pixels, got {args.size!r}")
    if args.every < 1:
        raise MerbenchError("--every must be at least 1")

    if args.workers is not None and args.workers < 1:
        raise MerbenchError("--workers must be at least 1")
    if args.max_frames is not None and args.max_frames < 1:
        raise MerbenchError("--max-frames must be at least 1")
    from tqdm import tqdm

    bar = tqdm(desc="rendering", unit="frame", file=sys.stderr, dynamic_ncols=True)

    def progress(done, total):
        bar.total = total
        bar.update(done - bar.n)

    try:
        summary = render_run(args.run_dir, args.rig, (int(m[1]), int(m[2])), args.camera,
                             args.every, args.max_frames, progress=progress,
                             workers=args.workers)
    finally:
        bar.close()
    vis = summary.pop("visibility")
    print(json.dumps(summary, indent=2))
    low = sorted(vis.items(), key=lambda kv: kv[1])[:3]
    print("least visible markers: " + ", ".join(f"{n} {100 * v:.0f}%" for n, v in low))
    return 0


def _record(args) -> int:
    import time

    from tqdm import tqdm

    from bench.mocap.natnet_record import NatNetRecorder
    from bench.mocap.recorder import CSV_NAME

    if not args.duration >= 0:
        raise MerbenchError(f"--duration {args.duration:g}: expected 0 or more seconds")
    if args.data_port is not None and not 0 < args.data_port < 65536:
        raise MerbenchError(f"--data-port {args.data_port}: expected 1 to 65535")
    out = Path(args.out)
    if (out / CSV_NAME).exists():
        raise MerbenchError(f"{out / CSV_NAME} exists: record into another directory")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise MerbenchError(f"cannot create {out}: {e.strerror}") from None
    rec = NatNetRecorder(out / CSV_NAME, args.server, local=args.local, multicast=args.multicast,
                         data_port=args.data_port, rigid_body=args.rigid_body,
                         take_name=out.name)
    bar = tqdm(desc="NatNet frames", unit="frame", file=sys.stderr, dynamic_ncols=True)
    try:
        rec.start()
        if not rec.wait_for_models():
            raise MerbenchError(f"{args.server} sent no model definitions in 5 s")
        t_end = time.monotonic() + args.duration if args.duration else None
        while t_end is None or time.monotonic() < t_end:
            time.sleep(0.2)
            bar.update(rec.frames - bar.n)
    except KeyboardInterrupt:
        pass
    finally:
        bar.close()
        summary = rec.close()
    print(json.dumps(summary, indent=2))
    if summary.get("error"):
        raise MerbenchError(summary["error"])
    if not summary["frames"]:
        print("no frames of data received (is Motive streaming, and live or playing?)")
        return 1
    return 0


def _import(args) -> int:
    from bench.mocap.take_import import import_take

    part = import_take(args.run_dir, args.take, offset=args.offset, up=args.up,
                       rigid_body=args.rigid_body, replace=args.replace,
                       plots=not args.no_plots)
    print(json.dumps(part, indent=2))
    return 0
