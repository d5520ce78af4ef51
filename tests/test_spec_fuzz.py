"""Hypothesis fuzzing of every spec loader: robot, terrain, camera rig, bus, study and
fault-script TOML. Each example is a shipped (or documented) spec with one field mutated: replaced by
a value of any TOML type (huge, negative, NaN, infinite, empty, nested), deleted, or
joined by an unknown field; or its text cut short or with one character changed.

Whatever the input, the loader returns a spec or raises ``MerbenchError`` with one line
that names the file (and, for a replaced or unknown field, the field), which the command
line prints as one line with exit 2; never any other exception. A few bad files go
through the command line itself to check that last part.

``MERBENCH_FUZZ_EXAMPLES`` sets the examples per loader (default 150); the counts tried
are printed (``pytest -s``).
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import sys
from datetime import date, datetime, time as dtime
from pathlib import Path

import pytest
from hypothesis import HealthCheck, Phase, given, settings, strategies as st

try:
    import tomllib
except ModuleNotFoundError:  # pragma: no cover - Python 3.10
    import tomli as tomllib

from bench.faults.spec import load_faults
from bench.mocap.rig import load_rig
from bench.robot.spec import load_robot_spec
from bench.study.spec import load_study
from bench.terrain.spec import read_spec
from firmware_bridge.bus_spec import load_bus_spec
from firmware_bridge.errors import MerbenchError

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = int(os.environ.get("MERBENCH_FUZZ_EXAMPLES", "150"))
TRIED: dict[str, dict[str, int]] = {}

BUS_TOML = """\
baud = 1000000
state_file = "bus_eeprom.json"
[eeprom]
"Return Delay Time" = 0

[[device]]
id = 1
model = "XL430-W250-T"
eeprom = { "Drive Mode" = 1 }

[[device]]
ids = [5, 6]
model = "2XL430-W250-T"

[[device]]
id = 200
model = "MERBENCH-CONTACT-HUB"
feet = 12
"""

RIG_TOML = """\
rate_hz = 120
noise_px = 0.1
min_marker_px = 2

[[camera]]
name = "cam0"
position = [0.75, -0.8875, 1.95]
target = [0.75, -0.473258, 1.039833]
up = [0.0, 0.910167, 0.414242]
size = [1280, 1024]
hfov_deg = 56.0

[[camera]]
name = "cam1"
position = [0.75, 0.8875, 1.95]
target = [0.75, 0.473258, 1.039833]
up = [0.0, -0.910167, 0.414242]
size = [1280, 1024]
hfov_deg = 56.0
"""

FAULTS_TOML = """\
seed = 7

[[fault]]
kind = "servo_dead"
joint = "pitch_2"
at_s = 5.0
duration_s = 3.0

[[fault]]
kind = "packet_drop"
direction = "to_host"
rate = 0.05
rate_hz = 0.2
duration_s = 1.0
""" + (ROOT / "studies/faults/packet_loss.toml").read_text()

# name -> (the valid text, its file name, the loader, files it reads beside it)
LOADERS = {
    "robot": ((ROOT / "urdf/mer_n6_point.toml").read_text(), "robot.toml", load_robot_spec, []),
    "terrain": ((ROOT / "terrains/rg017.toml").read_text(), "terrain.toml", read_spec,
                [ROOT / "terrains/rg017.csv"]),
    # the same field made by its generator (no grid file): its sizes become arrays
    "terrain_generated": ((ROOT / "terrains/rg017.toml").read_text().replace(
        'heights = "rg017.csv"\n', ""), "terrain.toml", read_spec, []),
    "rig": (RIG_TOML, "rig.toml", load_rig, []),
    "bus": (BUS_TOML, "bus.toml", load_bus_spec, []),
    "study": ((ROOT / "studies/fig3c4.toml").read_text(), "study.toml", load_study, []),
    "faults": (FAULTS_TOML, "faults.toml", load_faults, []),
}


# -- a TOML writer for the mutated documents (inline tables, so any nesting) ---------
def toml_string(v: str) -> str:
    out = []
    for ch in v:
        if ch in '"\\':
            out.append("\\" + ch)
        elif ord(ch) < 0x20 or ord(ch) == 0x7F:
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return toml_string(v)
    if isinstance(v, (datetime, date, dtime)):
        return v.isoformat()
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{toml_string(k)} = {toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(type(v))


def toml_text(doc: dict) -> str:
    return "".join(f"{toml_string(k)} = {toml_value(v)}\n" for k, v in doc.items())


def paths(node, prefix=()):
    """Every (path) to a value inside ``node`` (table keys and list indices)."""
    if isinstance(node, dict):
        items = node.items()
    elif isinstance(node, list):
        items = enumerate(node)
    else:
        return
    for k, v in items:
        yield prefix + (k,)
        yield from paths(v, prefix + (k,))


def parent_of(doc, path):
    node = doc
    for k in path[:-1]:
        node = node[k]
    return node


text = st.text(st.characters(codec="utf-8"), max_size=12)     # TOML strings: no surrogates
scalars = st.one_of(
    st.integers(min_value=-2**63, max_value=2**63 - 1),
    st.sampled_from([0, -1, 1, 2, 253, 254, 255, 65535, 10**9, -10**12]),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, -1e-9, 1e-300, 1e300, 0.5]),
    text,
    st.sampled_from(["", "pi", "pi/0", "1e999", "-", "XL430-W250-T", "flat", "../etc"]),
    st.booleans(),
    st.datetimes(min_value=datetime(1900, 1, 1), max_value=datetime(2100, 1, 1)),
)
values = st.recursive(scalars, lambda inner: st.one_of(
    st.lists(inner, max_size=4),
    st.dictionaries(st.text(st.characters(codec="utf-8"), min_size=1, max_size=6), inner,
                    max_size=3)), max_leaves=6)


@st.composite
def mutated(draw, text: str):
    """(kind, field or None, text) of one mutated spec."""
    kind = draw(st.sampled_from(["replace", "replace", "replace", "delete", "unknown", "text"]))
    if kind == "text":
        cut = draw(st.integers(0, len(text)))
        if draw(st.booleans()):
            return kind, None, text[:cut]
        ch = draw(st.characters(codec="utf-8"))
        return kind, None, text[:cut] + ch + text[cut + 1:]
    doc = tomllib.loads(text)
    where = draw(st.sampled_from(list(paths(doc))))
    parent = parent_of(doc, where)
    key = where[-1]
    if kind == "replace":
        parent[key] = draw(values)
    elif kind == "delete":
        del parent[key]
    else:
        if not isinstance(parent, dict):
            parent = doc
        key = draw(st.text(alphabet="abcdefghijklmnopqrstuvwxyz_", min_size=1, max_size=8))
        if key in parent:
            return "unknown", None, toml_text(doc)
        parent[key] = draw(values)
    field = key if isinstance(key, str) else next((k for k in reversed(where) if isinstance(k, str)), None)
    return kind, field, toml_text(doc)


def check_one(name: str, tmp: Path, kind: str, field: str | None, text: str) -> None:
    _, file_name, loader, beside = LOADERS[name]
    path = tmp / file_name
    path.write_text(text, encoding="utf-8")
    count = TRIED.setdefault(name, {"tried": 0, "accepted": 0, "refused": 0})
    count["tried"] += 1
    try:
        loader(path)
    except MerbenchError as e:
        count["refused"] += 1
        message = str(e)
        assert "\n" not in message and message.strip(), repr(message)
        assert str(path) in message or file_name in message, message
        if kind == "unknown" and field is not None:
            assert field in message, (field, message)
    else:
        count["accepted"] += 1


def make_test(name):
    text = LOADERS[name][0]

    # no shrinking: a failing spec is shown as found (shrinking a whole robot spec takes
    # minutes)
    @settings(max_examples=EXAMPLES, deadline=None, derandomize=True,
              phases=[Phase.explicit, Phase.reuse, Phase.generate],
              suppress_health_check=[HealthCheck.function_scoped_fixture,
                                     HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(case=mutated(text))
    def test(tmp_path, case):
        for f in LOADERS[name][3]:
            if not (tmp_path / f.name).exists():
                shutil.copy(f, tmp_path / f.name)
        check_one(name, tmp_path, *case)

    test.__name__ = f"test_{name}_loader_refuses_any_bad_spec_in_one_line"
    return test


for _name in LOADERS:
    globals()[f"test_{_name}_loader_refuses_any_bad_spec_in_one_line"] = make_test(_name)


def test_counts_tried():
    """The counts (printed with ``-s``); runs after the fuzz tests in file order."""
    for name, c in sorted(TRIED.items()):
        print(f"spec fuzz {name}: {c['tried']} tried, {c['refused']} refused in one line, "
              f"{c['accepted']} accepted")
    assert all(c["tried"] and c["refused"] for c in TRIED.values()) or not TRIED


@pytest.mark.parametrize("command, name, text, field", [
    (["robot", "inspect"], "robot.toml", LOADERS["robot"][0].replace("pairs = 6", "pairs = 0"),
     "body.pairs"),
    (["terrain", "inspect"], "terrain.toml", "name = 'x'\nblock_side_cm = -1\nheights = 'x.csv'\n",
     "block_side_cm"),
    (["bus", "serve", "--spec"], "bus.toml", "[[device]]\nid = 1\nmodel = 'XL999'\n",
     "device[0].model"),
    (["study"], "study.toml", LOADERS["study"][0].replace("cycles = 3", "cycles = 'three'"),
     "study.cycles"),
])
def test_the_command_line_says_one_line_and_exits_2(tmp_path, command, name, text, field):
    path = tmp_path / name
    path.write_text(text)
    r = subprocess.run([sys.executable, "-m", "bench.cli", *command, str(path)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.returncode, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in r.stderr, r.stderr
