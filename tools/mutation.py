"""Mutation testing with cosmic-ray: which deliberate bugs does the suite let through?

Not part of CI (a target takes minutes to an hour on 2 cores). Each target mutates one
module and runs only the tests that guard it. The work happens in a copy of the checkout
(``git ls-files``) so the working tree is never touched, with ``PYTHONPATH`` pointing at
the copy so that the mutated module is the one imported (also by test subprocesses).

    python tools/mutation.py --list
    python tools/mutation.py codec                    # one target
    python tools/mutation.py codec --report-only      # re-read a finished session
    python tools/mutation.py servo-model --max 150    # an evenly spaced sample
    python tools/mutation.py codec --sample 40 --seed 1   # a seeded random sample
    python tools/mutation.py codec --recheck          # the survivors, against today's tests

Needs the ``mutation`` extra (``pip install -e '.[test,mutation]'``). Prints one line per
surviving mutant (file:line, operator, the diff's changed line) and the totals; the
sessions are kept under ``--work`` (default ``mutation-work/``) for ``cr-report``.
Exit status: 0 when every mutant was killed, 1 when some survived, 2 on bad input.
"""

from __future__ import annotations

import argparse
import os
import random
import shutil
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]

# target -> (module to mutate, tests that guard it)
TARGETS: dict[str, tuple[str, list[str]]] = {
    "codec": ("firmware_bridge/protocol.py",
              ["tests/firmware_bridge/test_protocol.py", "tests/firmware_bridge/test_fuzz.py"]),
    "devices-servo": ("firmware_bridge/devices/servo.py",
                      ["tests/firmware_bridge/test_devices.py",
                       "tests/firmware_bridge/test_engine.py"]),
    "devices-base": ("firmware_bridge/devices/base.py",
                     ["tests/firmware_bridge/test_devices.py",
                      "tests/firmware_bridge/test_engine.py"]),
    "devices-hub": ("firmware_bridge/devices/contact_hub.py",
                    ["tests/firmware_bridge/test_devices.py",
                     "tests/firmware_bridge/test_engine.py"]),
    "servo-model": ("bench/servo_model.py", ["tests/bench/test_servo_model.py"]),
    "mocap-frames": ("bench/mocap/frames.py",
                     ["tests/bench/test_mocap_frames.py", "tests/bench/test_mocap_mavlink.py",
                      "tests/bench/test_mocap_motive_csv.py"]),
}


def copy_checkout(dest: Path) -> None:
    """The tracked files (and uncommitted edits to them) into ``dest``."""
    files = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, check=True,
                           capture_output=True).stdout.decode().split("\0")
    for rel in filter(None, files):
        src = REPO / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)


def config_text(module: str, tests: list[str], timeout: float) -> str:
    command = (f"{sys.executable} -m pytest -x -q -p no:cacheprovider "
               + " ".join(tests))
    return (f'[cosmic-ray]\nmodule-path = "{module}"\ntimeout = {timeout}\n'
            f'excluded-modules = []\ntest-command = "{command}"\n\n'
            '[cosmic-ray.distributor]\nname = "local"\n')


# One replacement per operator (as mutmut makes), not cosmic-ray's every pairing: an
# ``a + b`` mutated into all eleven other binary operators is eleven runs that mostly
# die together, and they made three quarters of the codec's mutants.
KEPT_PAIRS = {
    "ReplaceBinaryOperator": {"Add_Sub", "Sub_Add", "Mul_Div", "Div_Mul", "FloorDiv_Div",
                              "Mod_FloorDiv", "Pow_Mul", "LShift_RShift", "RShift_LShift",
                              "BitAnd_BitOr", "BitOr_BitAnd", "BitXor_BitOr"},
    "ReplaceComparisonOperator": {"Eq_NotEq", "NotEq_Eq", "Lt_LtE", "LtE_Lt", "Gt_GtE",
                                  "GtE_Gt", "Is_IsNot", "IsNot_Is", "In_NotIn", "NotIn_In"},
}


def kept(operator: str) -> bool:
    """Whether a cosmic-ray operator name (``core/ReplaceX_A_B``) is in the run."""
    name = operator.split("/")[-1]
    family, _, pair = name.partition("_")
    return family not in KEPT_PAIRS or pair in KEPT_PAIRS[family]


def skip_unkept(session: Path, limit: int | None = None, sample: int | None = None,
                seed: int = 0) -> tuple[int, int]:
    """Mark the mutants outside ``KEPT_PAIRS`` as skipped (as cr-filter-operators does),
    and with ``limit`` all but that many, evenly spaced through the module, or with
    ``sample`` all but a seeded random sample of that many. Returns (kept mutants, of
    how many the module has)."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import WorkerOutcome, WorkResult

    with use_db(str(session), WorkDB.Mode.open) as db:
        items = list(db.pending_work_items)
        keep = sorted((w for w in items if kept(w.mutations[0].operator_name)),
                      key=lambda w: (w.mutations[0].start_pos, w.mutations[0].operator_name,
                                     w.mutations[0].occurrence))
        population = len(keep)
        if limit is not None and len(keep) > limit:
            step = len(keep) / limit
            keep = [keep[int(k * step)] for k in range(limit)]
        if sample is not None and len(keep) > sample:
            keep = random.Random(seed).sample(keep, sample)
        chosen = {w.job_id for w in keep}
        skip = [w.job_id for w in items if w.job_id not in chosen]
        db.set_multiple_results(skip, WorkResult(worker_outcome=WorkerOutcome.SKIPPED))
    return len(chosen), population


def counts(session: Path) -> tuple[int, int]:
    from cosmic_ray.work_db import WorkDB, use_db

    with use_db(str(session), WorkDB.Mode.open) as db:
        return db.num_work_items, db.num_results


def report(session: Path) -> int:
    """Print the survivors and totals; returns how many survived."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome, WorkerOutcome

    survived, killed, incompetent, skipped = [], 0, 0, 0
    with use_db(str(session), WorkDB.Mode.open) as db:
        for item, result in db.completed_work_items:
            if result.worker_outcome == WorkerOutcome.SKIPPED:
                skipped += 1
            elif result.test_outcome == TestOutcome.SURVIVED:
                survived.append((item, result))
            elif result.test_outcome == TestOutcome.KILLED:
                killed += 1
            else:
                incompetent += 1
        total = db.num_work_items - skipped
    for item, result in sorted(survived, key=lambda ir: ir[0].mutations[0].start_pos):
        m = item.mutations[0]
        changed = [l[1:].strip() for l in (result.diff or "").splitlines()
                   if l.startswith("+") and not l.startswith("+++")]
        print(f"SURVIVED {m.module_path}:{m.start_pos[0]} {m.operator_name} "
              f"#{m.occurrence}: {changed[0] if changed else ''}")
    print(f"{session.stem}: {total} mutants, {killed} killed, {len(survived)} survived, "
          f"{incompetent} incompetent (timeouts and mutants that do not run), "
          f"{total - killed - len(survived) - incompetent} pending")
    return len(survived)


def apply_hunks(text: str, diff: str) -> str | None:
    """``text`` with a cosmic-ray diff's hunks applied where their lines are found (by
    content, not line number), or None when a hunk's lines are no longer there."""
    lines = text.split("\n")
    hunks, cur = [], None
    for l in diff.split("\n"):
        if l.startswith("@@"):
            cur = ([], [])
            hunks.append(cur)
        elif cur is not None and l[:1] in (" ", "-", "+"):
            if l[:1] in (" ", "-"):
                cur[0].append(l[1:])
            if l[:1] in (" ", "+"):
                cur[1].append(l[1:])
    for old, new in hunks:
        while old and new and not old[-1].strip() and not new[-1].strip():
            old, new = old[:-1], new[:-1]             # a trailing blank context line
        at = next((i for i in range(len(lines) - len(old) + 1)
                   if lines[i:i + len(old)] == old), None)
        if at is None or not old:
            return None
        lines[at:at + len(old)] = new
    return "\n".join(lines)


def recheck(target: str, session: Path, work: Path, timeout: float,
            tests: list[str] | None = None, from_line: int = 0) -> int:
    """Apply each survivor of ``session`` to a fresh copy of the current checkout and run
    the target's tests on it (tests added since the session ran may kill it). Prints one
    line per mutant; returns how many still survive."""
    from cosmic_ray.work_db import WorkDB, use_db
    from cosmic_ray.work_item import TestOutcome

    module, default_tests = TARGETS[target]
    tests = tests or default_tests
    with use_db(str(session), WorkDB.Mode.open) as db:
        survivors = [(item.mutations[0], result.diff) for item, result in db.completed_work_items
                     if result.test_outcome == TestOutcome.SURVIVED
                     and item.mutations[0].start_pos[0] >= from_line]
    copy = work / f"{target}-recheck"
    if copy.exists():
        shutil.rmtree(copy)
    copy.mkdir(parents=True)
    copy_checkout(copy)
    original = (copy / module).read_bytes()
    env = {**os.environ, "PYTHONPATH": str(copy)}
    command = [sys.executable, "-m", "pytest", "-x", "-q", "-p", "no:cacheprovider", *tests]
    still = gone = 0
    for m, diff in sorted(survivors, key=lambda md: md[0].start_pos):
        # the session's diff, applied where its lines are now (the module may have moved
        # on since), so the mutant is the same code change
        mutated = apply_hunks(original.decode(), diff)
        changed = [l[1:].strip() for l in diff.splitlines()[3:] if l.startswith("+")]
        line = changed[0] if changed else ""
        if mutated is None:
            gone += 1
            print(f"{'not found':10s} {m.module_path}:{m.start_pos[0]} {m.operator_name} "
                  f"#{m.occurrence}: {line} (that code has changed)", flush=True)
            continue
        (copy / module).write_text(mutated)
        try:
            rc = subprocess.run(command, cwd=copy, env=env, capture_output=True,
                                timeout=timeout).returncode
        except subprocess.TimeoutExpired:
            rc = None                     # a hang, or a loaded machine: said, not counted
        finally:
            (copy / module).write_bytes(original)
        if rc is None:
            gone += 1
            print(f"{'timed out':10s} {m.module_path}:{m.start_pos[0]} {m.operator_name} "
                  f"#{m.occurrence}: {line}", flush=True)
            continue
        verdict = "survives" if rc == 0 else "killed now"
        still += rc == 0
        print(f"{verdict:10s} {m.module_path}:{m.start_pos[0]} {m.operator_name} "
              f"#{m.occurrence}: {line}", flush=True)
    print(f"{target}: {len(survivors)} survivors rechecked, {len(survivors) - still - gone} "
          f"killed by the current tests, {still} still survive, {gone} no longer apply or timed out")
    return still


def run(target: str, work: Path, timeout: float, limit: int | None = None,
        sample: int | None = None, seed: int = 0) -> Path:
    from rich.progress import Progress

    module, tests = TARGETS[target]
    copy = work / f"{target}-tree"
    if copy.exists():
        shutil.rmtree(copy)
    copy.mkdir(parents=True)
    copy_checkout(copy)
    cfg = copy / "cosmic-ray.toml"
    cfg.write_text(config_text(module, tests, timeout))
    session = work / f"{target}.sqlite"
    session.unlink(missing_ok=True)
    env = {**os.environ, "PYTHONPATH": str(copy)}
    cr = [sys.executable, "-m", "cosmic_ray.cli"]
    subprocess.run([*cr, "init", str(cfg), str(session)], cwd=copy, env=env, check=True)
    chosen, population = skip_unkept(session, limit, sample, seed)
    if chosen < population:
        print(f"{target}: {chosen} of {population} mutants "
              + (f"(seeded random sample, seed {seed})" if sample else "(evenly spaced)"),
              flush=True)
    base = subprocess.run([*cr, "baseline", str(cfg)], cwd=copy, env=env)
    if base.returncode != 0:
        raise SystemExit(f"mutation: error: the unmutated tests fail for {target}")
    proc = subprocess.Popen([*cr, "exec", str(cfg), str(session)], cwd=copy, env=env,
                            stdout=subprocess.DEVNULL)
    with Progress() as bar:
        done0 = counts(session)[1]                   # the skipped ones
        task = bar.add_task(target, total=counts(session)[0] - done0)
        while proc.poll() is None:
            time.sleep(2.0)
            bar.update(task, completed=counts(session)[1] - done0)
        bar.update(task, completed=counts(session)[1] - done0)
    if proc.returncode != 0:
        raise SystemExit(f"mutation: error: cosmic-ray exec exited {proc.returncode}")
    return session


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("targets", nargs="*", help="targets to run (see --list)")
    ap.add_argument("--list", action="store_true", help="list the targets")
    ap.add_argument("--work", type=Path, default=REPO / "mutation-work",
                    help="where the copies and sessions go")
    ap.add_argument("--timeout", type=float, default=60.0, help="per-mutant test timeout, s")
    ap.add_argument("--max", type=int, metavar="N",
                    help="run only N mutants, evenly spaced through the module (a sample, "
                         "for the big modules on a slow machine)")
    ap.add_argument("--sample", type=int, metavar="N",
                    help="run a seeded random sample of N mutants (see --seed)")
    ap.add_argument("--seed", type=int, default=0, help="the sample's seed (default 0)")
    ap.add_argument("--report-only", action="store_true",
                    help="report finished sessions without running")
    ap.add_argument("--recheck", action="store_true",
                    help="run the current tests against a finished session's survivors")
    ap.add_argument("--from-line", type=int, default=0, metavar="N",
                    help="with --recheck: only the survivors at line N or later")
    ap.add_argument("--tests", nargs="+", metavar="PATH",
                    help="with --recheck: these test files instead of the target's (e.g. "
                         "only the file that gained tests, which is much faster)")
    args = ap.parse_args(argv)
    if args.list or not args.targets:
        for name, (module, tests) in TARGETS.items():
            print(f"{name:14s} {module}  <- {' '.join(tests)}")
        return 0
    unknown = [t for t in args.targets if t not in TARGETS]
    if unknown:
        print(f"mutation: error: unknown target {unknown[0]!r} (see --list)", file=sys.stderr)
        return 2
    args.work.mkdir(parents=True, exist_ok=True)
    survivors = 0
    for target in args.targets:
        session = (args.work / f"{target}.sqlite" if args.report_only or args.recheck
                   else run(target, args.work.resolve(), args.timeout, args.max,
                           args.sample, args.seed))
        if not session.exists():
            print(f"mutation: error: no session for {target} in {args.work}", file=sys.stderr)
            return 2
        if args.recheck:
            survivors += recheck(target, session, args.work.resolve(), args.timeout,
                                 args.tests, args.from_line)
        else:
            survivors += report(session)
    return 1 if survivors else 0


if __name__ == "__main__":
    sys.exit(main())
