"""``merbench terrain``: generate, inspect, import and list stepfields.

    merbench terrain generate [SPEC.toml] [--rg-target RG | --sd CM] [--mean CM]
                              [--increment CM] [--size LENGTHxWIDTH] [--min CM] [--max CM]
                              [--seed N] [--method quota|sample] --name NAME [--out DIR]
    merbench terrain inspect NAME_OR_PATH [--png FILE] [--px-per-block N]
    merbench terrain import GRID.csv --name NAME [--out DIR] [--block-side CM]
    merbench terrain list

Lengths on the command line are in cm, as in the spec files.
"""

from __future__ import annotations

import re
from dataclasses import replace
from pathlib import Path

from firmware_bridge.errors import MerbenchError

_CM = 0.01


def register(subparsers) -> None:
    parser = subparsers.add_parser("terrain", help="generate, inspect and import stepfield terrains",
                                   description="Generate, inspect and import stepfield terrains.")
    sub = parser.add_subparsers(dest="terrain_command", metavar="ACTION")
    parser.set_defaults(func=lambda a: (parser.print_help(), 2)[1])

    g = sub.add_parser("generate", help="generate a stepfield (writes NAME.csv and NAME.toml)")
    g.add_argument("spec", nargs="?", help="terrain spec TOML with a [generator] table "
                   "(options given here override its values)")
    g.add_argument("--name", help="terrain name (default: the spec's name)")
    g.add_argument("--out", default=".", help="output folder (default: .)")
    g.add_argument("--rg-target", type=float, help="choose the sd that gives this measured Rg")
    g.add_argument("--sd", type=float, help="normal sd, cm")
    g.add_argument("--mean", type=float, help="normal mean, cm (default 6)")
    g.add_argument("--increment", type=float, help="height increment, cm (default 1)")
    g.add_argument("--size", help="LENGTHxWIDTH in cm, whole blocks (default 160x80)")
    g.add_argument("--min", type=float, help="lowest height, cm (default 0)")
    g.add_argument("--max", type=float, help="highest height, cm (default 12)")
    g.add_argument("--seed", type=int, help="layout seed (default 0)")
    g.add_argument("--method", choices=("quota", "sample"), help="generation method (default quota)")
    g.add_argument("--description", default="", help="free text written into the spec")
    g.set_defaults(func=_generate)

    i = sub.add_parser("inspect", help="print a stepfield's size, heights and measured Rg")
    i.add_argument("terrain", help="canonical name (flat, rg017, rg032) or a .toml/.csv path")
    i.add_argument("--png", help="also write a top-view height map PNG")
    i.add_argument("--px-per-block", type=int, default=24, help="PNG pixels per block (default 24)")
    i.set_defaults(func=_inspect)

    m = sub.add_parser("import", help="import a lab's CSV grid of block heights (cm)")
    m.add_argument("csv", help="CSV grid: one line per block row along +x, heights in cm")
    m.add_argument("--name", required=True, help="terrain name")
    m.add_argument("--out", default=".", help="output folder (default: .)")
    m.add_argument("--block-side", type=float, default=10.0, help="block side, cm (default 10)")
    m.add_argument("--description", default="", help="free text written into the spec")
    m.set_defaults(func=_import)

    ls = sub.add_parser("list", help="list the canonical terrains")
    ls.set_defaults(func=_list)


def _parse_size(text: str) -> tuple[float, float]:
    m = re.fullmatch(r"\s*([0-9.]+)\s*[xX]\s*([0-9.]+)\s*", text)
    if not m:
        raise MerbenchError(f"--size: expected LENGTHxWIDTH in cm (e.g. 160x80), got {text!r}")
    try:
        return float(m.group(1)), float(m.group(2))
    except ValueError:
        raise MerbenchError(f"--size: expected LENGTHxWIDTH in cm (e.g. 160x80), got {text!r}") from None


def _generate(args) -> int:
    from bench.terrain.spec import read_spec, write_spec
    from bench.terrain.stepfield import GeneratorBoundError, generate, params_from_cm, sd_for_rg

    if args.rg_target is not None and args.sd is not None:
        raise MerbenchError("give either --rg-target or --sd, not both")
    name = args.name
    if args.spec:
        base_field = read_spec(args.spec)
        if base_field.generator is None:
            raise MerbenchError(f"{args.spec}: has no [generator] table to generate from")
        gp = base_field.generator
        name = name or base_field.name
        values = dict(length_cm=gp.rows * gp.block_side / _CM, width_cm=gp.cols * gp.block_side / _CM,
                      mean_cm=gp.mean / _CM, sd_cm=gp.sd / _CM, increment_cm=gp.increment / _CM,
                      min_cm=gp.min_height / _CM, max_cm=gp.max_height / _CM, seed=gp.seed,
                      method=gp.method, block_side_cm=gp.block_side / _CM)
    else:
        values = dict(length_cm=160.0, width_cm=80.0, mean_cm=6.0, sd_cm=2.0, increment_cm=1.0,
                      min_cm=0.0, max_cm=12.0, seed=0, method="quota")
    if not name:
        raise MerbenchError("--name is required (or give a spec that has a name)")
    if args.size is not None:
        values["length_cm"], values["width_cm"] = _parse_size(args.size)
    for opt, key in (("mean", "mean_cm"), ("sd", "sd_cm"), ("increment", "increment_cm"),
                     ("min", "min_cm"), ("max", "max_cm"), ("seed", "seed"), ("method", "method")):
        if getattr(args, opt) is not None:
            values[key] = getattr(args, opt)
    try:
        params = params_from_cm(**values)
    except GeneratorBoundError as e:     # name the option the user typed, not the spec field
        option = {"length_cm": "--size", "increment_cm": "--increment"}[e.field]
        raise MerbenchError(f"{option}: {e}") from None
    if args.rg_target is not None:
        if not 0 < args.rg_target < 10:
            raise MerbenchError(f"--rg-target must be positive, got {args.rg_target:g}")
        params = replace(params, sd=sd_for_rg(args.rg_target, params))
    field = generate(params, name=name)
    csv_path, toml_path = write_spec(field, args.out, name, args.description)
    _print_stats(field)
    print(f"wrote {csv_path} and {toml_path}")
    return 0


def _inspect(args) -> int:
    from bench.terrain.spec import load_terrain

    field = load_terrain(args.terrain)
    _print_stats(field)
    if args.png:
        from bench.terrain.heightmap import write_heightmap_png
        print(f"wrote {write_heightmap_png(field, args.png, args.px_per_block)}")
    return 0


def _import(args) -> int:
    from bench.terrain.spec import write_spec
    from bench.terrain.stepfield import Stepfield, read_csv

    if not args.block_side > 0:
        raise MerbenchError(f"--block-side must be positive, got {args.block_side:g}")
    field = Stepfield(read_csv(args.csv), block_side=args.block_side * _CM, name=args.name,
                      source=f"imported from {args.csv}")
    description = args.description or f"imported from {Path(args.csv).name}"
    csv_path, toml_path = write_spec(field, args.out, args.name, description)
    _print_stats(field)
    print(f"wrote {csv_path} and {toml_path}")
    return 0


def _list(args) -> int:
    from bench.paths import terrains_dir
    from bench.terrain.spec import read_spec

    for spec in sorted(terrains_dir().glob("*.toml")):
        f = read_spec(spec)
        print(f"{f.name:8s} {f.length * 100:g} x {f.width * 100:g} cm  Rg {f.rg:.3f}")
    return 0


def _print_stats(field) -> None:
    st = field.stats()
    print(f"terrain  {field.name}  ({field.source})")
    print(f"size     {st['length_cm']:g} x {st['width_cm']:g} cm (x by y), "
          f"{st['rows']} x {st['cols']} = {st['blocks']} blocks of {st['block_side_cm']:g} cm")
    print(f"heights  min {st['min_cm']:g}  max {st['max_cm']:g}  mean {st['mean_cm']:.3f}  "
          f"sd {st['sd_cm']:.3f} cm (population), {st['levels']} levels")
    print(f"Rg       {st['rg']:.4f}")
    g = field.generator
    if g is not None:
        print(f"generator {g.method}: mean {g.mean / _CM:g} sd {g.sd / _CM:g} increment "
              f"{g.increment / _CM:g} range {g.min_height / _CM:g}..{g.max_height / _CM:g} cm, "
              f"seed {g.seed}")
