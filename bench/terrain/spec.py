"""Terrain spec files (TOML) and ``load_terrain``.

A terrain spec names a block-height grid and/or the parameters that generate one. All
lengths are in cm, as the paper and a lab's tape measure give them::

    name = "rg017"
    block_side_cm = 10.0
    heights = "rg017.csv"      # grid file, relative to this spec; optional

    [generator]                 # optional if `heights` is given
    method = "quota"            # or "sample"
    length_cm = 160.0           # along +x
    width_cm = 80.0             # along y
    mean_cm = 6.0
    sd_cm = 1.676
    increment_cm = 1.0
    min_cm = 0.0
    max_cm = 12.0
    seed = 17

    [measured]                  # written by `merbench terrain`; informational only
    rg = 0.1702
    ...

With ``heights`` the grid file is the terrain (the generator table, if present, is its
provenance and must agree with the grid's size); without it the terrain is generated.
"""

from __future__ import annotations

from pathlib import Path

from firmware_bridge.errors import MerbenchError, SpecError
from firmware_bridge.specfile import SpecReader

from ..paths import terrains_dir
from .stepfield import (BLOCK_SIDE, METHODS, GeneratorBoundError, Stepfield, generate, params_from_cm,
                        read_csv, write_csv)

CANONICAL = ("flat", "rg017", "rg032")
_CM = 0.01


def read_spec(path: str | Path) -> Stepfield:
    """Load the stepfield a terrain spec describes.

    Raises:
        SpecError: naming the file and field on any invalid or unknown field.
        MerbenchError: on a bad grid file (naming its line and column).
    """
    path = Path(path)
    r = SpecReader.from_file(path)
    name = r.str("name", default=path.stem)
    side_cm = r.float("block_side_cm", default=BLOCK_SIDE / _CM, lo=0, lo_open=True)
    heights = r.str("heights", default="")
    r.str("description", default="")
    params = None
    if r.has("generator"):
        g = r.table("generator")
        values = dict(
            length_cm=g.float("length_cm", lo=0, lo_open=True),
            width_cm=g.float("width_cm", lo=0, lo_open=True),
            mean_cm=g.float("mean_cm"),
            sd_cm=g.float("sd_cm", lo=0, lo_open=True),
            increment_cm=g.float("increment_cm", lo=0, lo_open=True),
            min_cm=g.float("min_cm", default=0.0, lo=0),
            max_cm=g.float("max_cm", default=12.0, lo=0, lo_open=True),
            seed=g.int("seed", default=0, lo=0),
            method=g.str("method", default="quota", choices=METHODS))
        try:
            params = params_from_cm(block_side_cm=side_cm, **values)
        except GeneratorBoundError as e:
            raise g.fail(e.field, str(e)) from None
        except MerbenchError as e:
            raise SpecError(f"{path}: generator: {e}") from None
        g.finish()
    r.table("measured", default={})  # informational; recomputed on use
    r.finish()
    if heights:
        grid_path = path.parent / heights
        if not grid_path.is_file():      # the spec's fault, so the spec's field is named
            raise SpecError(f"{path}: heights: no such height grid file {heights!r} "
                            f"(looked for {grid_path})")
        grid = read_csv(grid_path)
        if params is not None and grid.shape != (params.rows, params.cols):
            raise SpecError(f"{path}: heights: {heights} is {grid.shape[0]} x {grid.shape[1]} "
                            f"blocks but the generator makes {params.rows} x {params.cols}")
        return Stepfield(grid, block_side=side_cm * _CM, name=name, generator=params,
                         source=str(path))
    if params is None:
        raise SpecError(f"{path}: heights: is required when there is no [generator] table")
    try:
        return generate(params, name=name)
    except MerbenchError as e:      # e.g. mean_cm and sd_cm put no height in range
        raise SpecError(f"{path}: generator: {e}") from None


def spec_text(stepfield: Stepfield, heights_file: str | None, description: str = "") -> str:
    """The TOML text of a spec for ``stepfield`` (with its measured statistics)."""
    lines = ["# merbench terrain spec; lengths in cm (see terrains/README.md)",
             f"name = {_q(stepfield.name)}"]
    if description:
        lines.append(f"description = {_q(description)}")
    lines.append(f"block_side_cm = {_num(stepfield.block_side / _CM)}")
    if heights_file:
        lines.append(f"heights = {_q(heights_file)}")
    g = stepfield.generator
    if g is not None:
        lines += ["", "[generator]", f"method = {_q(g.method)}",
                  f"length_cm = {_num(g.rows * g.block_side / _CM)}",
                  f"width_cm = {_num(g.cols * g.block_side / _CM)}",
                  f"mean_cm = {_num(g.mean / _CM)}", f"sd_cm = {_num(g.sd / _CM)}",
                  f"increment_cm = {_num(g.increment / _CM)}",
                  f"min_cm = {_num(g.min_height / _CM)}", f"max_cm = {_num(g.max_height / _CM)}",
                  f"seed = {g.seed}"]
    st = stepfield.stats()
    lines += ["", "[measured]  # recomputed from the grid; Rg = population sd / block side",
              f"rg = {st['rg']:.4f}", f"mean_cm = {st['mean_cm']:.4f}", f"sd_cm = {st['sd_cm']:.4f}",
              f"min_cm = {_num(st['min_cm'])}", f"max_cm = {_num(st['max_cm'])}",
              f"rows = {st['rows']}", f"cols = {st['cols']}", f"blocks = {st['blocks']}"]
    return "\n".join(lines) + "\n"


def write_spec(stepfield: Stepfield, out_dir: str | Path, name: str | None = None,
               description: str = "") -> tuple[Path, Path]:
    """Write ``<name>.csv`` and ``<name>.toml`` into ``out_dir``; return both paths."""
    name = name or stepfield.name
    if not name or any(ch in name for ch in "/\\") or name.startswith("."):
        raise MerbenchError(f"bad terrain name {name!r}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    field = stepfield.renamed(name)
    csv_path, toml_path = out / f"{name}.csv", out / f"{name}.toml"
    write_csv(csv_path, field)
    toml_path.write_text(spec_text(field, csv_path.name, description))
    return csv_path, toml_path


def load_terrain(name_or_path: str | Path) -> Stepfield:
    """Load a terrain by canonical name (``flat``, ``rg017``, ``rg032``) or file path.

    A bare name (no ``/``, no suffix) is looked up as ``<name>.toml`` in
    ``bench.paths.terrains_dir()``. A ``.toml`` path is a terrain spec; a ``.csv`` path
    is a plain grid of block heights in cm with 10 cm blocks.

    Raises:
        MerbenchError: unknown name, missing file, or invalid content (field named).
    """
    s = str(name_or_path)
    p = Path(s)
    if p.suffix == "" and "/" not in s and "\\" not in s:
        spec = terrains_dir() / f"{s}.toml"
        if not spec.is_file():
            known = sorted(q.stem for q in terrains_dir().glob("*.toml"))
            raise MerbenchError(f"unknown terrain {s!r}; canonical terrains: {', '.join(known)} "
                                "(or give a .toml or .csv path)")
        return read_spec(spec)
    if p.suffix.lower() == ".csv":
        return Stepfield(read_csv(p), name=p.stem, source=str(p))
    if p.suffix.lower() == ".toml":
        return read_spec(p)
    raise MerbenchError(f"{s}: a terrain is a canonical name, a .toml spec or a .csv grid")


def _q(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def _num(v: float) -> str:
    t = f"{v:.6f}".rstrip("0")
    return t + "0" if t.endswith(".") else t
