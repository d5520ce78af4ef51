"""``merbench study NAME | SPEC.toml | --list``: run a study, draw its figures, write its report.

Runs the trials missing from ``OUT/trials.csv`` (so a study that was interrupted goes on
where it stopped), then writes ``OUT/figures/*`` and ``OUT/report.md``. Exit codes: 0
done, 1 some trials failed (they are listed in ``failures.jsonl`` and run again next
time), 2 a bad spec or option, 130 interrupted.
"""

from __future__ import annotations

from pathlib import Path

from firmware_bridge.errors import MerbenchError


def register(subparsers) -> None:
    p = subparsers.add_parser("study", help="run one of the paper's experiments (or your own): "
                                            "conditions x trials, table, figures, report")
    p.add_argument("study", nargs="?", metavar="NAME|SPEC.toml",
                   help="a shipped study (see --list) or a study spec file")
    p.add_argument("--list", action="store_true", help="name the shipped studies and stop")
    p.add_argument("--out", metavar="DIR", default=None,
                   help="the study's directory (default runs/study-NAME)")
    p.add_argument("--workers", type=int, default=None, metavar="N",
                   help="trials at once (default: the number of cores)")
    p.add_argument("--backend", choices=("local", "ray"), default="local",
                   help="local: a pool on this machine; ray: tasks on a Ray cluster")
    p.add_argument("--address", default=None, metavar="ADDR",
                   help="with --backend ray: the cluster's address (default: start a local instance)")
    p.add_argument("--trials", type=int, default=None, metavar="N",
                   help="trials per condition instead of the spec's (default 10)")
    p.add_argument("--report", action="store_true",
                   help="also write one page with every figure and the verdict table "
                        "(for a study of studies, such as paper)")
    p.add_argument("--report-only", action="store_true",
                   help="run nothing: redraw the figures and the report from the tables")
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="passed to each trial's merbench run (default: its own with one "
                        "worker, 0 with more)")
    p.add_argument("--retries", type=int, default=2, metavar="N",
                   help="attempts after a trial's run failed at the bench (firmware crash, bus "
                        "error; each attempt is logged in failures.jsonl; default 2)")
    p.add_argument("--firmware", metavar="CMD", default=None,
                   help="run this firmware instead of the reference one ({port} is the "
                        "bench's port), e.g. to grade it with: merbench study faults")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_study)


def cmd_study(args) -> int:
    from dataclasses import replace

    from ..study.spec import load_study, study_names

    if args.list:
        from firmware_bridge.errors import SpecError

        for name in study_names():
            try:
                s = load_study(name, resolve=False)
                n = sum(load_study(i, resolve=False).n_trials for i in s.include) \
                    if s.include else s.n_trials
                print(f"{name:8s}  {n:4d} trials  {s.title}")
            except SpecError as e:
                print(f"{name:8s}     - trials  cannot run here: {e}")
        return 0
    if not args.study:
        raise MerbenchError("merbench study: name a study (NAME or SPEC.toml), or --list")
    if args.trials is not None and args.trials < 1:
        raise MerbenchError(f"--trials {args.trials}: must be at least 1")
    if args.retries < 0:
        raise MerbenchError(f"--retries {args.retries}: must be at least 0")
    if args.workers is not None and args.workers < 1:
        raise MerbenchError(f"--workers {args.workers}: must be at least 1")
    if args.address and args.backend != "ray":
        raise MerbenchError("--address needs --backend ray")
    from firmware_bridge.errors import SpecError

    spec = load_study(args.study)
    out = Path(args.out) if args.out else Path("runs") / f"study-{spec.name}"
    if not spec.include:
        if args.trials is not None:
            spec = replace(spec, trials=args.trials)
        return _one(spec, out, args)
    # a study of studies: each part in its own directory; a part that cannot be loaded
    # here is said so (and in the report), the others still run
    parts, missing, code = [], {}, 0
    for name in spec.include:
        try:
            part = load_study(name)
        except SpecError as e:
            missing[name] = str(e)
            print(f"study {name}: cannot run here: {e}")
            code = 1
            continue
        parts.append(replace(part, trials=args.trials) if args.trials is not None else part)
    for part in parts:
        if args.report_only and not (out / part.name / "trials.csv").exists():
            print(f"study {part.name}: not run yet")
            continue
        try:
            code = max(code, _one(part, out / part.name, args))
        except MerbenchError as e:  # e.g. a firmware option this part needs is missing
            missing[part.name] = str(e)
            print(f"study {part.name}: cannot run here: {e}")
            code = max(code, 1)
        if code == 130:
            return 130
    parts = [p for p in parts if p.name not in missing]
    if args.report:
        from ..study.report import write_paper_report

        print(f"one page        {write_paper_report(spec, parts, out, missing)}")
    return code


def _one(spec, out: Path, args) -> int:
    from ..study.report import write_report
    from ..study.runner import run_study

    if not args.report_only:
        res = run_study(spec, out, workers=args.workers, backend=args.backend,
                        address=args.address, progress=not args.quiet,
                        rt_priority=args.rt_priority, retries=args.retries,
                        firmware=args.firmware)
        print(f"study {spec.name}: {res.ran} trials run, {res.skipped} already in the table, "
              f"{len(res.failed)} failed ({res.failed_attempts} failed attempts), "
              f"{res.wall_s:.0f} s -> {out / 'trials.csv'}")
        if res.interrupted:
            print(f"study {spec.name}: interrupted; run the same command again to go on")
            return 130
    elif not (out / "trials.csv").exists():
        raise MerbenchError(f"{out / 'trials.csv'}: no table to report on (run the study first)")
    report = write_report(spec, out)
    if any(c.fault is not None for c in spec.conditions):
        from ..study.robustness import write_robustness

        for line in write_robustness(spec, out):
            print(line)
    print(f"report          {report}")
    if not args.report_only and res.failed:
        return 1
    return 0
