"""The ``merbench`` command line: a thin ``main()`` over one module per subcommand.

Each subcommand module exposes ``register(subparsers)``, which adds its parser and sets
``func`` (called with the parsed namespace, returning an exit code). Modules are imported
lazily so ``merbench bus ...`` never pays for pybullet. Any ``MerbenchError`` becomes one
line on stderr and a non-zero exit code, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import os
import signal
import sys

from firmware_bridge.errors import MerbenchError

# subcommand -> module that registers it
COMMANDS: dict[str, str] = {
    "robot": "bench.commands.robot",
    "terrain": "bench.commands.terrain",
    "bus": "bench.commands.bus",
    "run": "bench.commands.run",
    "serve": "bench.commands.run",
    "mocap": "bench.commands.mocap",
    "trial": "bench.commands.trial",
    "attach": "firmware_bridge.vtime.attach",
    "study": "bench.commands.study",
    "tap": "bench.commands.tap",
}


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="merbench",
        description="Hardware-in-the-loop bench for multi-legged elongate robots.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    done: set[str] = set()
    for name, module in COMMANDS.items():
        if name in sub.choices:
            continue
        if only is not None and module != COMMANDS[only]:
            sub.add_parser(name, help=f"(see merbench {name} --help)")
            continue
        if module in done:
            continue
        done.add(module)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name != module:
                raise
            continue  # subcommand not built yet
        mod.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    # Import only the module of the subcommand asked for (fast start, lazy pybullet).
    first = next((a for a in argv if not a.startswith("-")), None)
    parser = build_parser(first if first in COMMANDS else None)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        code = int(args.func(args) or 0)
        sys.stdout.flush()               # a closed pipe shows here, inside the handler
        return code
    except MerbenchError as e:
        print(f"merbench: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("merbench: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        # The reader went away (``merbench ... | head``): stop quietly, as a C program
        # killed by SIGPIPE would; stdout to /dev/null so the exit-time flush is silent.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 128 + signal.SIGPIPE


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
