"""``merbench bus``: serve a bus with no physics, and decode captures.

- ``merbench bus serve --spec BUS.toml | --robot NAME [--link PATH] [--tcp HOST:PORT]
  [--timing wire|fast] [--ignore-baud] [--capture FILE]``: the devices of a bus spec
  (or of a robot spec's servos and hub) on a pty (default) or a TCP port, for firmware
  bring-up. Servos hold their goal positions as present positions. Prints the port to
  connect to; Ctrl-C ends it cleanly.
- ``merbench bus decode FILE``: one line a transaction of a capture file.
"""

from __future__ import annotations

import argparse
import sys
import time

from .bus_spec import robot_bus_spec  # noqa: F401  (re-exported: `--robot NAME`)
from .errors import MerbenchError, TransportError


def register(subparsers):
    """Add ``bus`` and its actions; returns its sub-parsers, where the bench adds the
    actions that need the simulation (``replay``)."""
    bus = subparsers.add_parser("bus", help="the servo bus alone: serve devices, decode captures")
    sub = bus.add_subparsers(dest="bus_command", metavar="ACTION")

    serve = sub.add_parser("serve", help="serve a bus spec's devices with no physics")
    which = serve.add_mutually_exclusive_group(required=True)
    which.add_argument("--spec", metavar="BUS.toml", help="bus spec file")
    which.add_argument("--robot", metavar="NAME",
                       help="a robot spec's bus (NAME in urdf/, e.g. mer_n6_point, or a path)")
    add_bus_arguments(serve)
    serve.add_argument("--capture", metavar="FILE", default=None,
                       help="record all traffic to this capture file")
    serve.set_defaults(func=cmd_serve)

    decode = sub.add_parser("decode", help="decode a capture file, one transaction a line")
    decode.add_argument("file", metavar="FILE")
    decode.set_defaults(func=cmd_decode)

    bus.set_defaults(func=lambda args: (bus.print_help(), 2)[1])
    return sub


def add_bus_arguments(p: argparse.ArgumentParser) -> None:
    """The options every command that serves a bus shares (``bus serve``, ``run``,
    ``serve``): where the port is and how replies are timed."""
    p.add_argument("--link", metavar="PATH", default=None,
                   help="keep a symlink to the pty here (e.g. /tmp/ttyMER0)")
    p.add_argument("--tcp", metavar="HOST:PORT", default=None,
                   help="serve TCP (pyserial socket://) instead of a pty")
    p.add_argument("--timing", choices=("wire", "fast"), default="wire",
                   help="wire: replies paced as on a real bus (default); fast: at once")
    p.add_argument("--ignore-baud", action="store_true",
                   help="answer whatever baud the client sets on the pty")


def transport_url(link: str | None, tcp: str | None) -> str:
    """The transport URL for ``--link`` / ``--tcp``.

    Raises:
        TransportError: both given, or a malformed HOST:PORT.
    """
    if tcp is not None:
        if link is not None:
            raise TransportError("--link is for a pty; it cannot be used with --tcp")
        host, sep, port = tcp.rpartition(":")
        if not sep or not port.isdigit():
            raise TransportError(f"--tcp {tcp}: expected HOST:PORT, e.g. 127.0.0.1:7000")
        return f"tcp://{host or '127.0.0.1'}:{port}"
    return f"pty://?link={link}" if link else "pty://"


def load_spec(args):
    """The bus spec named by ``--spec`` or ``--robot``."""
    from . import bus_spec

    if args.spec is not None:
        return bus_spec.load_bus_spec(args.spec)
    return robot_bus_spec(args.robot)


def cmd_serve(args) -> int:
    from .bus import Bus
    from .capture import CaptureWriter
    from .devices import build_devices
    from .engine import BusEngine
    from .timing import set_timer_slack
    from .transports import open_transport

    spec = load_spec(args)
    devices = build_devices(spec)
    engine = BusEngine(devices, time.monotonic)
    transport = open_transport(transport_url(args.link, args.tcp))
    capture = None
    try:
        if args.capture:
            capture = CaptureWriter(args.capture, started=time.monotonic(),
                                    transport=transport.url, timing=args.timing,
                                    baud=spec.baud,
                                    devices=device_models(devices))
        bus = Bus(transport, engine, timing=args.timing, ignore_baud=args.ignore_baud,
                  baud=spec.baud, capture=capture)
        ids = ", ".join(sorted(device_models(devices), key=int))
        print(f"merbench bus: serving {len(device_models(devices))} devices (IDs {ids}) "
              f"on {transport.description}, timing {args.timing}", flush=True)
        print(transport.description if args.tcp else getattr(transport, "slave_path", ""),
              flush=True)
        set_timer_slack()                     # wire-timed replies on time (timing.py)
        _stop_on_sigterm()
        try:
            bus.serve_forever()
        except KeyboardInterrupt:
            print("merbench bus: stopped", file=sys.stderr)
        return 0
    finally:
        if capture is not None:
            capture.close()
        transport.close()


def _stop_on_sigterm() -> None:
    """Make SIGTERM end ``bus serve`` as cleanly as Ctrl-C (link removed, capture closed)."""
    import signal
    import threading

    def interrupt(signum, frame):
        raise KeyboardInterrupt

    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, interrupt)


def device_models(devices) -> dict[str, str]:
    """ID -> model name of every device (for the capture header and the banner)."""
    out = {}
    for d in devices:
        for dev_id, model in _ids_and_models(d):
            out[str(dev_id)] = model
    return out


def _ids_and_models(device):
    ids = getattr(device, "ids", None) or [getattr(device, "id")]
    model = getattr(device, "model", None)
    model = getattr(model, "model", model)
    return [(i, str(model)) for i in ids]


def cmd_decode(args) -> int:
    from .decode import decode_capture

    try:
        for line in decode_capture(args.file):
            print(line)
    except BrokenPipeError:                  # `| head`
        sys.stderr.close()
    return 0
