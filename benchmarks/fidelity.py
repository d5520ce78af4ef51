"""The experiments of docs/fidelity.md: seeded in-process trials per condition, one table.

Each condition is a robot, a terrain, a mode and the changes under test (physics
settings, gait fields, firmware fields, a robot spec); every condition runs the same
seeds (10 by default) with the paper's protocol unless it says otherwise, with light
diagnostics (every 10th step) for the body's load share and the slip.

    .venv/bin/python benchmarks/fidelity.py --list
    .venv/bin/python benchmarks/fidelity.py baseline body_mu --seeds 10 --jobs 2 --out runs/fidelity

Prints one row per condition (mean, sd and CV of BL/cycle over the seeds, cm/cycle,
duty, lateral drift, body load share, d1/d2, stops) and writes every trial to
``OUT/<condition>.csv``. Trials are independent, so ``--jobs`` runs them in parallel
processes; on a shared machine the figures do not depend on it (no timing is measured).
"""

from __future__ import annotations

import argparse
import math
import sys
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from bench.trial import TrialSpec, aggregate, run_trial, write_csv
from bench.world import PhysicsSettings, StartPose

PI = math.pi
P0 = PhysicsSettings()

# flat-ground sweeps: the head started far from every edge, the steady stride
FLAT = dict(terrain="flat", cycles=4, skip_cycles=1, distance=None, stop_at_edge=False,
            start=StartPose(0.95, 0.0, 0.0))


def pitch_robot(n: int, pitch: float, foot: str = "point"):
    """The canonical robot with another module pitch (m), for the geometry experiments."""
    from bench.robot.geometry import Body
    from bench.robot.spec import default_robot_spec

    return default_robot_spec(n, foot, name=f"mer_n{n}_{foot}_p{round(pitch * 1000)}",
                              body=Body(module_pitch=pitch))


def semicircle_cleg(n: int = 5):
    """The C-leg robot with a semicircular arc (RHex's C-leg) of the same radius."""
    from bench.robot.geometry import Foot
    from bench.robot.spec import default_robot_spec

    r = Foot().radius
    return default_robot_spec(n, "cleg", name=f"mer_n{n}_cleg_semi",
                              foot_shape=Foot(type="cleg", arc_length=PI * r, segments=12))


def body_servo_robot(model: str, n: int = 6, foot: str = "point"):
    """The canonical robot with its yaw and pitch servos another model (the same case
    for the X430 series; its catalogue mass and motor ratings follow the model)."""
    from bench.robot.spec import default_robot_spec

    base = default_robot_spec(n, foot)
    servos = tuple(replace(s, model=model) if s.joint.startswith(("yaw_", "pitch_")) else s
                   for s in base.servos)
    return replace(base, name=f"mer_n{n}_{foot}_{model.split('-')[0].lower()}", servos=servos)


def _targets(prefix: str, **changes) -> dict[str, dict]:
    """The rugose targets (and the flat references) under one set of changes."""
    gait = changes.pop("gait", {})
    changes["gait"] = gait
    ap = {k: v for k, v in changes.items() if k != "gait"}
    return {
        f"{prefix}/cleg_flat": dict(robot="mer_n5_cleg", terrain="flat", **changes),
        f"{prefix}/cleg_rg017": dict(robot="mer_n5_cleg", terrain="rg017", **changes),
        f"{prefix}/cleg_rg032": dict(robot="mer_n5_cleg", terrain="rg032", **changes),
        f"{prefix}/p6_rg032_siso": dict(terrain="rg032", mode="siso", **changes),
        f"{prefix}/p6_rg032_ap0": dict(terrain="rg032", **changes),
        f"{prefix}/p6_rg032_ap2pi9": dict(terrain="rg032", gait={**gait, "a_pitch": 2 * PI / 9}, **ap),
        f"{prefix}/p6_rg017_siso": dict(terrain="rg017", mode="siso", **changes),
        f"{prefix}/p6_flat": dict(**FLAT, **changes),
    }


def conditions() -> dict[str, dict]:
    c: dict[str, dict] = {}
    c.update(_targets("baseline"))
    c.update(_targets("body_mu0.4", physics=replace(P0, body_friction=0.5)))
    c.update(_targets("body_mu0.1", physics=replace(P0, body_friction=0.125)))
    c.update(_targets("self_collision", physics=replace(P0, self_collision=True)))
    c.update(_targets("solver100", physics=replace(P0, solver_iterations=100)))
    c.update(_targets("rate1000", physics=replace(P0, rate=1000.0, servo_rate=1000.0,
                                                  contact_rate=1000.0)))
    c.update(_targets("lift_pi4", gait={"lift_angle": PI / 4}))
    c.update(_targets("lift_pi3", gait={"lift_angle": PI / 3}))
    c.update(_targets("lift_p1100", firmware_fields={"lift_position_gains": (1100, 0, 500)}))
    c.update(_targets("foot_rolling", physics=replace(P0, foot_rolling_friction=0.001,
                                                      foot_spinning_friction=0.001)))
    # XPS foam blocks: a 1 cm foot carrying 1/6 of the 1.56 kg robot (bench.terrain.material)
    from bench.terrain.material import foam_contact
    foam = foam_contact(0.005, 1.5637 / 6)
    c.update(_targets("foam", physics=replace(P0, terrain_stiffness=foam.stiffness,
                                              terrain_damping=foam.damping)))
    for t in ("flat", "rg017", "rg032"):
        c[f"cleg_semicircle/{t}"] = dict(robot=semicircle_cleg(), terrain=t)
    # the C-leg's lift angle, a gait (firmware) parameter, on the model as it is
    for name, lift in (("pi6", PI / 6), ("pi4", PI / 4), ("pi3", PI / 3), ("5pi12", 5 * PI / 12)):
        for t in ("flat", "rg017", "rg032"):
            c[f"cleg_lift/{name}/{t}"] = dict(robot="mer_n5_cleg", terrain=t,
                                              gait={"lift_angle": lift})
    # the body servos' rating: XM430-W350 (4.1 N m, 82 g) in the XL430's case
    xm = body_servo_robot("XM430-W350-T")
    c["body_xm430/p6_rg032_siso"] = dict(robot=xm, terrain="rg032", mode="siso")
    c["body_xm430/p6_rg032_ap0"] = dict(robot=xm, terrain="rg032")
    c["body_xm430/p6_rg032_ap2pi9"] = dict(robot=xm, terrain="rg032", gait={"a_pitch": 2 * PI / 9})
    c["body_xm430/p6_flat"] = dict(**FLAT, robot=xm)
    # contact numerics: more solver iterations; the physics step alone at 1 kHz (the
    # servo firmware and the foot switches stay at their 500 Hz)
    for name, ph in (("solver100", replace(P0, solver_iterations=100)),
                     ("rate1000", replace(P0, rate=1000.0))):
        c[f"numerics/{name}/p6_rg032_siso"] = dict(terrain="rg032", mode="siso", physics=ph)
        c[f"numerics/{name}/cleg_rg017"] = dict(robot="mer_n5_cleg", terrain="rg017", physics=ph)
    for ab in (0, PI / 12, PI / 6, PI / 4, PI / 3, 5 * PI / 12, PI / 2):
        c[f"flat_ab/{ab:.3f}"] = dict(**FLAT, gait={"a_body": ab})
        c[f"flat_ab_sc/{ab:.3f}"] = dict(**FLAT, gait={"a_body": ab},
                                         physics=replace(P0, self_collision=True))
    for n in range(3, 9):
        c[f"flat_n/{n}"] = dict(**FLAT, robot=f"mer_n{n}_point")
        c[f"flat_n_sc/{n}"] = dict(**FLAT, robot=f"mer_n{n}_point",
                                   physics=replace(P0, self_collision=True))
        c[f"flat_n_pitch14/{n}"] = dict(**FLAT, robot=pitch_robot(n, 0.140),
                                        physics=replace(P0, self_collision=True))
    for ab in (PI / 6, PI / 4, PI / 3, 5 * PI / 12):
        c[f"flat_ab_pitch14/{ab:.3f}"] = dict(**FLAT, robot=pitch_robot(6, 0.140),
                                              gait={"a_body": ab},
                                              physics=replace(P0, self_collision=True))
    return c


def build(name: str, cond: dict, seed: int) -> TrialSpec:
    from firmware.mer_gait.config import load_config

    cond = dict(cond)
    fw_fields = cond.pop("firmware_fields", None)
    gait = cond.pop("gait", {})
    spec = TrialSpec(seed=seed, gait=gait, diagnostics=True, diagnostics_every=10, **cond)
    if fw_fields:
        spec = replace(spec, firmware=replace(load_config(), **fw_fields))
    return spec


def _one(job):
    name, cond, seed = job
    r = run_trial(build(name, cond, seed))
    s = r.diagnostics.summary()
    return name, replace(r, diagnostics=None), s


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("names", nargs="*", help="condition names or prefixes (see --list)")
    ap.add_argument("--seeds", type=int, default=10)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="runs/fidelity")
    ap.add_argument("--list", action="store_true")
    args = ap.parse_args(argv)
    all_c = conditions()
    if args.list or not args.names:
        print("\n".join(all_c))
        return 0
    chosen = [n for n in all_c if any(n == a or n.startswith(a.rstrip("/") + "/") for a in args.names)]
    if not chosen:
        print(f"fidelity: no condition matches {args.names}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(n, all_c[n], s) for n in chosen for s in range(args.seeds)]
    from tqdm import tqdm

    results: dict[str, list] = {n: [] for n in chosen}
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        for name, r, s in tqdm(pool.map(_one, jobs), total=len(jobs), desc="trials"):
            results[name].append((r, s))
    print(f"{'condition':34} {'n':>2} {'BL/cyc':>6} {'sd':>6} {'CV':>5} {'cm/cyc':>6} "
          f"{'duty':>5} {'lat cm':>6} {'body':>5} {'d1 cm':>5} {'d2 cm':>5}  stops")
    for n in chosen:
        rows = [r for r, _ in results[n]]
        sums = [s for _, s in results[n]]
        write_csv(rows, out / (n.replace("/", "__") + ".csv"))
        a = aggregate(rows)
        body = np.mean([s["body_load_share"] for s in sums])
        d1 = np.nanmean([s["d1_m"] for s in sums])
        d2 = np.nanmean([s["d2_m"] for s in sums])
        print(f"{n:34} {a.n:2d} {a.mean_bl:6.3f} {a.sd_bl:6.3f} {a.cv_bl:5.2f} {a.mean_cm:6.1f} "
              f"{a.mean_duty:5.3f} {100 * a.mean_lateral:6.1f} {body:5.2f} {100 * d1:5.2f} "
              f"{100 * d2:5.2f}  {a.stops}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
