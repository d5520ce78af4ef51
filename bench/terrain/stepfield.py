"""Stepfields: NIST-style fields of 10 x 10 cm blocks of random height.

Frame (every part of merbench relies on it):

- World Z up; +x runs along the field's long axis.
- The field spans ``x`` in ``[0, length]`` and ``y`` in ``[-width/2, width/2]``.
- Block ``(r, c)`` covers ``x`` in ``[r*s, (r+1)*s)`` and ``y`` in
  ``[-width/2 + c*s, -width/2 + (c+1)*s)`` (``s`` the block side), so rows run along +x
  (row 0 at ``x = 0``) and columns along +y (column 0 on the robot's right when it faces
  +x). Its top is at ``z = heights_m[r, c]``; its faces are vertical.
- The floor around the field is ``z = 0``.

The grid file is a plain CSV of block heights in cm, one line per row (line order =
row order, so the first data line is the block row at ``x = 0``), one cell per column.
Lines starting with ``#`` and blank lines are ignored, so a lab can type its own field.

Rugosity ``Rg`` is the population standard deviation (``ddof = 0``) of all block heights
divided by the block side, the paper's definition applied to the whole field.

Generation (``method = "quota"``, the default) follows the paper's Methods: "the number
of blocks associated with each height was determined from a normal distribution",
truncated to ``[min, max]``. Each allowed level ``min + k * increment`` gets the
truncated-normal mass of the heights that round to it, the block counts are apportioned
from those masses by largest remainder, and a seeded permutation lays the blocks out. The
histogram, hence ``Rg``, depends only on the distribution and the block count; the seed
only moves blocks around. ``method = "sample"`` instead draws every block independently
(rejection-sampled truncated normal, rounded to the nearest level), so ``Rg`` varies
with the seed.
"""

from __future__ import annotations

import csv
import math
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from firmware_bridge.errors import MerbenchError, SpecError

BLOCK_SIDE = 0.10  # m, the paper's and NIST's block
METHODS = ("quota", "sample")
_CM = 0.01


MAX_BLOCKS = 1_000_000      # a generated field: 100 x 100 m of 10 cm blocks
MAX_LEVELS = 100_000        # height levels of a generator


class GeneratorBoundError(MerbenchError):
    """A generator asks for more blocks or height levels than the bench allows.

    ``field`` names the spec field at fault (``length_cm`` or ``increment_cm``).
    """

    def __init__(self, field: str, message: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class GeneratorParams:
    """How a stepfield is generated. Lengths in m.

    Attributes:
        rows: blocks along x (the field's length is ``rows * block_side``).
        cols: blocks along y (the width).
        mean: mean of the (untruncated) normal, m.
        sd: standard deviation of the (untruncated) normal, m. Truncation and rounding
            make the measured sd differ from it.
        increment: height step between allowed levels, m.
        min_height: lowest allowed height (the lower truncation), m.
        max_height: upper truncation, m; the highest level is the largest
            ``min_height + k * increment`` not above it.
        seed: seed of the ``numpy.random.Generator`` that lays out (or draws) blocks.
        method: ``"quota"`` or ``"sample"`` (see the module docstring).
        block_side: block side, m.
    """

    rows: int
    cols: int
    mean: float
    sd: float
    increment: float
    min_height: float = 0.0
    max_height: float = 0.12
    seed: int = 0
    method: str = "quota"
    block_side: float = BLOCK_SIDE

    def __post_init__(self):
        if self.rows < 1 or self.cols < 1:
            raise MerbenchError(f"grid size must be at least 1 x 1 blocks, got {self.rows} x {self.cols}")
        if not self.sd > 0:
            raise MerbenchError(f"sd must be positive, got {self.sd * 100:g} cm")
        if not self.increment > 0:
            raise MerbenchError(f"increment must be positive, got {self.increment * 100:g} cm")
        if not 0 <= self.min_height < self.max_height:
            raise MerbenchError("height range must satisfy 0 <= min < max, got "
                                f"{self.min_height * 100:g}..{self.max_height * 100:g} cm")
        if not self.block_side > 0:
            raise MerbenchError(f"block side must be positive, got {self.block_side * 100:g} cm")
        if self.method not in METHODS:
            raise MerbenchError(f"method must be one of {', '.join(METHODS)}, got {self.method!r}")
        if self.seed < 0:
            raise MerbenchError(f"seed must be non-negative, got {self.seed}")
        # a generator is a few arrays of these sizes: bound them, so a typo cannot ask
        # for terabytes
        if self.rows * self.cols > MAX_BLOCKS:
            raise GeneratorBoundError("length_cm", f"{self.rows} x {self.cols} blocks: more than "
                                                   f"{MAX_BLOCKS:g}")
        levels = (self.max_height - self.min_height) / self.increment
        if levels > MAX_LEVELS:
            raise GeneratorBoundError("increment_cm", f"{self.increment * 100:g} cm makes "
                                      f"{levels:.3g} height levels from min to max; at most "
                                      f"{MAX_LEVELS:g}")

    def levels(self) -> np.ndarray:
        """The allowed block heights, m, ascending."""
        n = int(math.floor((self.max_height - self.min_height) / self.increment + 1e-9))
        return self.min_height + self.increment * np.arange(n + 1)

    def level_probabilities(self) -> np.ndarray:
        """Truncated-normal mass of the heights that round to each level (sums to 1)."""
        lv = self.levels()
        edges = np.concatenate(([self.min_height], (lv[:-1] + lv[1:]) / 2, [self.max_height]))
        cdf = np.array([_phi((e - self.mean) / self.sd) for e in edges])
        mass = np.diff(cdf)
        if not mass.sum() > 0:
            raise MerbenchError("the normal has no mass inside the height range "
                                f"(mean {self.mean * 100:g} cm, sd {self.sd * 100:g} cm)")
        return mass / mass.sum()

    def expected_rg(self) -> float:
        """Rg of the rounded truncated distribution itself (an infinite field)."""
        lv, p = self.levels(), self.level_probabilities()
        m = float(p @ lv)
        return math.sqrt(float(p @ (lv - m) ** 2)) / self.block_side


@dataclass(frozen=True, eq=False)
class Stepfield:
    """A field of blocks; see the module docstring for the frame.

    Attributes:
        heights_m: block heights, m, shape ``(rows, cols)``; rows along +x, columns
            along +y. Stored read-only.
        block_side: block side, m.
        name: short name (a canonical terrain's name, or the file stem).
        generator: the parameters it was generated from, or None (imported/typed).
        source: where it came from, for run metadata (free text).
    """

    heights_m: np.ndarray
    block_side: float = BLOCK_SIDE
    name: str = ""
    generator: GeneratorParams | None = None
    source: str = ""

    def __post_init__(self):
        h = np.array(self.heights_m, dtype=float)  # a private copy
        if h.ndim != 2 or h.shape[0] < 1 or h.shape[1] < 1:
            raise MerbenchError(f"stepfield heights must be a non-empty 2-D grid, got shape {h.shape}")
        if not np.all(np.isfinite(h)):
            raise MerbenchError("stepfield heights must be finite")
        if np.any(h < 0):
            r, c = np.argwhere(h < 0)[0]
            raise MerbenchError(f"stepfield block ({r}, {c}) has a negative height {h[r, c] * 100:g} cm")
        if not self.block_side > 0:
            raise MerbenchError(f"block side must be positive, got {self.block_side}")
        h.setflags(write=False)
        object.__setattr__(self, "heights_m", h)

    # -- geometry ------------------------------------------------------------------
    @property
    def rows(self) -> int:
        """Blocks along x."""
        return self.heights_m.shape[0]

    @property
    def cols(self) -> int:
        """Blocks along y."""
        return self.heights_m.shape[1]

    @property
    def length(self) -> float:
        """Extent along x, m."""
        return self.rows * self.block_side

    @property
    def width(self) -> float:
        """Extent along y, m."""
        return self.cols * self.block_side

    @property
    def extent(self) -> tuple[tuple[float, float], tuple[float, float]]:
        """``((x_min, x_max), (y_min, y_max))`` of the field, m."""
        return (0.0, self.length), (-self.width / 2, self.width / 2)

    @property
    def max_height(self) -> float:
        """Tallest block, m."""
        return float(self.heights_m.max())

    @property
    def rg(self) -> float:
        """Measured rugosity: population sd (ddof=0) of the block heights / block side."""
        return float(np.std(self.heights_m, ddof=0)) / self.block_side

    def _cell(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        # Snap to an edge within 1 nm so that e.g. x = 0.3 on a 3-row field is off it
        # despite 3 * 0.1 = 0.30000000000000004.
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        r = np.floor(x / self.block_side + 1e-8)
        c = np.floor((y + self.width / 2) / self.block_side + 1e-8)
        return r, c

    def inside(self, x, y):
        """True where ``(x, y)`` (m, broadcast numpy arrays or scalars) is on the field.

        The field is the half-open box ``[0, length) x [-width/2, width/2)`` (edges
        resolved to 1 nm).
        """
        r, c = self._cell(x, y)
        return (r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols)

    def block_index(self, x, y) -> tuple[np.ndarray, np.ndarray]:
        """Row and column of the block under ``(x, y)``, m; -1 where off the field."""
        r, c = self._cell(x, y)
        ok = (r >= 0) & (r < self.rows) & (c >= 0) & (c < self.cols)
        return np.where(ok, r, -1).astype(int), np.where(ok, c, -1).astype(int)

    def height_at(self, x, y):
        """Top surface height, m, at ``(x, y)`` (m; numpy arrays broadcast).

        The height of the block containing the point (the floor, 0, off the field). On
        a shared block edge the block with the larger index wins (half-open cells).
        Returns a float for scalar input, else an array of the broadcast shape.
        """
        r, c = self.block_index(x, y)
        h = np.where(r >= 0, self.heights_m[np.maximum(r, 0), np.maximum(c, 0)], 0.0)
        return float(h) if h.ndim == 0 else h

    def block_center(self, r: int, c: int) -> tuple[float, float]:
        """``(x, y)`` of the centre of block ``(r, c)``, m."""
        if not (0 <= r < self.rows and 0 <= c < self.cols):
            raise IndexError(f"block ({r}, {c}) is outside a {self.rows} x {self.cols} field")
        s = self.block_side
        return (r + 0.5) * s, -self.width / 2 + (c + 0.5) * s

    def stats(self) -> dict[str, float]:
        """Summary for reports: size (cm), block count, height stats (cm), Rg."""
        h = self.heights_m / _CM
        return {
            "length_cm": self.length / _CM, "width_cm": self.width / _CM,
            "rows": self.rows, "cols": self.cols, "blocks": self.rows * self.cols,
            "block_side_cm": self.block_side / _CM,
            "min_cm": float(h.min()), "max_cm": float(h.max()),
            "mean_cm": float(h.mean()), "sd_cm": float(h.std(ddof=0)),
            "levels": int(np.unique(self.heights_m).size), "rg": self.rg,
        }

    def renamed(self, name: str, source: str | None = None) -> "Stepfield":
        """A copy with another name (and source)."""
        return replace(self, name=name, source=self.source if source is None else source)


# -- generation ------------------------------------------------------------------------
def _phi(z: float) -> float:
    return 0.5 * (1.0 + math.erf(z / math.sqrt(2.0)))


def level_counts(params: GeneratorParams) -> np.ndarray:
    """Blocks per level under the quota method (largest remainder; ties to lower levels)."""
    n = params.rows * params.cols
    quota = params.level_probabilities() * n
    counts = np.floor(quota).astype(int)
    rest = n - counts.sum()
    order = np.argsort(-(quota - counts), kind="stable")
    counts[order[:rest]] += 1
    return counts


def generate(params: GeneratorParams, name: str = "") -> Stepfield:
    """Generate a stepfield; identical output for identical parameters (incl. seed)."""
    rng = np.random.default_rng(params.seed)
    lv = params.levels()
    n = params.rows * params.cols
    if params.method == "quota":
        flat = np.repeat(lv, level_counts(params))
        flat = rng.permutation(flat)
    else:
        draws = np.empty(0)
        while draws.size < n:  # rejection sampling of the truncated normal
            d = rng.normal(params.mean, params.sd, size=2 * n)
            draws = np.concatenate((draws, d[(d >= params.min_height) & (d <= params.max_height)]))
        k = np.rint((draws[:n] - params.min_height) / params.increment)
        flat = lv[np.clip(k, 0, lv.size - 1).astype(int)]
    # Levels as exact multiples of a cm-rounded value, so the CSV round-trips.
    heights = np.round(flat.reshape(params.rows, params.cols) / _CM, 6) * _CM
    return Stepfield(heights, block_side=params.block_side, name=name, generator=params,
                     source=f"generated ({params.method}, seed {params.seed})")


def quota_rg(params: GeneratorParams) -> float:
    """Measured Rg of any field the quota method makes with these parameters."""
    lv = params.levels()
    heights = np.repeat(lv, level_counts(params))
    return float(np.std(heights, ddof=0)) / params.block_side


def sd_for_rg(target_rg: float, params: GeneratorParams, resolution: float = 1e-5) -> float:
    """The normal sd (m) that gives a field of measured ``Rg`` closest to ``target_rg``.

    Solves ``expected_rg(sd) = target_rg`` by bisection (it increases with sd). Under the
    quota method the block counts are whole numbers, so the sd is then refined by a scan
    within 25 % of that solution for the measured Rg nearest the target (ties to the
    smaller change). The sd is a multiple of ``resolution`` m (default 0.001 cm) so that
    a spec file written with it reproduces the field.

    Raises:
        MerbenchError: if the target cannot be reached with this mean and height range.
    """
    def rg_of(sd):
        return replace(params, sd=sd).expected_rg()

    lo, hi = 1e-6, 10.0  # m; far beyond any useful sd
    if not rg_of(lo) <= target_rg <= rg_of(hi):
        raise MerbenchError(
            f"Rg {target_rg:g} is out of reach for mean {params.mean * 100:g} cm in "
            f"{params.min_height * 100:g}..{params.max_height * 100:g} cm with "
            f"{params.increment * 100:g} cm increments (reachable "
            f"{rg_of(lo):.3f}..{rg_of(hi):.3f})")
    for _ in range(80):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if rg_of(mid) < target_rg else (lo, mid)
    k0 = max(1, round((lo + hi) / 2 / resolution))
    if params.method != "quota":
        return k0 * resolution
    span = max(1, int(0.25 * k0))
    ks = sorted(range(max(1, k0 - span), k0 + span + 1), key=lambda k: abs(k - k0))
    best = min(ks, key=lambda k: abs(quota_rg(replace(params, sd=k * resolution)) - target_rg))
    return best * resolution


# -- CSV -------------------------------------------------------------------------------
def read_csv(path: str | Path) -> np.ndarray:
    """Read a grid of block heights (cm) and return it in m, shape ``(rows, cols)``.

    Cells are separated by commas; a file with semicolons is read as semicolon-separated
    with decimal commas allowed (``5;7,5``), and one with neither by tabs or whitespace,
    as spreadsheets in other locales write them.

    Raises:
        MerbenchError: naming the 1-based line and column of a non-numeric, empty or
            negative cell, or of a row whose length differs from the first row's.
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # spreadsheets may add a BOM
    except FileNotFoundError:
        raise MerbenchError(f"{path}: no such height grid") from None
    except (OSError, UnicodeDecodeError) as e:
        raise MerbenchError(f"{path}: cannot read: {e}") from None
    rows: list[list[float]] = []
    first_line = 0
    data = [ln for ln in text.splitlines() if not ln.lstrip().startswith("#")]
    # ";" first: a semicolon file may use decimal commas (e.g. "7,5")
    delimiter = next((d for d in ";,\t" if any(d in ln for ln in data)), None)
    decimal_comma = delimiter == ";"
    for lineno, line in enumerate(text.splitlines(), start=1):
        if line.lstrip().startswith("#") or not line.strip():
            continue
        cells = next(csv.reader([line], delimiter=delimiter)) if delimiter else line.split()
        row = []
        for col, cell in enumerate(cells, start=1):
            where = f"{path}: line {lineno}, column {col}"
            s = cell.strip()
            if not s:
                raise MerbenchError(f"{where}: empty cell")
            try:
                v = float(s.replace(",", ".") if decimal_comma else s)
            except ValueError:
                raise MerbenchError(f"{where}: not a number: {s!r}") from None
            if not math.isfinite(v):
                raise MerbenchError(f"{where}: not a finite number: {s!r}")
            if v < 0:
                raise MerbenchError(f"{where}: negative height {v:g} cm")
            row.append(v)
        if rows and len(row) != len(rows[0]):
            raise MerbenchError(f"{path}: line {lineno}: {len(row)} columns, but line "
                                f"{first_line} has {len(rows[0])}")
        if not rows:
            first_line = lineno
        rows.append(row)
    if not rows:
        raise MerbenchError(f"{path}: no block heights in the file")
    return np.array(rows) * _CM


def _cm_text(v_m: float) -> str:
    s = f"{v_m / _CM:.4f}".rstrip("0").rstrip(".")
    return "0" if s in ("", "-0") else s


def write_csv(path: str | Path, stepfield: Stepfield) -> None:
    """Write the grid in cm (0.0001 cm resolution) with a one-line header comment."""
    path = Path(path)
    lines = [f"# {stepfield.name or path.stem}: block heights in cm; line = block row "
             f"along +x from x=0, column along +y from y=-width/2; block side "
             f"{_cm_text(stepfield.block_side)} cm"]
    lines += [",".join(_cm_text(v) for v in row) for row in stepfield.heights_m]
    path.write_text("\n".join(lines) + "\n")


def params_from_cm(*, length_cm: float, width_cm: float, mean_cm: float, sd_cm: float,
                   increment_cm: float, min_cm: float = 0.0, max_cm: float = 12.0,
                   seed: int = 0, method: str = "quota",
                   block_side_cm: float = BLOCK_SIDE / _CM) -> GeneratorParams:
    """GeneratorParams from the cm values of a spec or the command line.

    Raises:
        MerbenchError: if the size is not a whole number of blocks.
    """
    dims = []
    for label, v in (("length", length_cm), ("width", width_cm)):
        n = v / block_side_cm
        if not n >= 1 or abs(n - round(n)) > 1e-9:
            raise SpecError(f"{label} {v:g} cm is not a positive whole number of "
                            f"{block_side_cm:g} cm blocks")
        dims.append(int(round(n)))
    return GeneratorParams(rows=dims[0], cols=dims[1], mean=mean_cm * _CM, sd=sd_cm * _CM,
                           increment=increment_cm * _CM, min_height=min_cm * _CM,
                           max_height=max_cm * _CM, seed=seed, method=method,
                           block_side=block_side_cm * _CM)
