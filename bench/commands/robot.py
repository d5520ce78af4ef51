"""``merbench robot``: generate, inspect and picture robot specs and URDFs.

    merbench robot generate [SPEC.toml] [--pairs N] [--foot point|cleg] [--name NAME] [--out DIR]
    merbench robot generate --canonical [--out DIR]
    merbench robot inspect NAME_OR_PATH [--png FILE] [--a-leg A] [--phase-lb P] [--sn S]
    merbench robot firmware-config NAME_OR_PATH [--out FILE]
    merbench robot picture NAME_OR_PATH FILE
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from firmware_bridge.errors import MerbenchError


def register(subparsers) -> None:
    p = subparsers.add_parser("robot", help="generate, inspect or picture a robot (URDF + spec)")
    sub = p.add_subparsers(dest="robot_command", metavar="ACTION")
    p.set_defaults(func=lambda a: (p.print_help(), 2)[1])

    g = sub.add_parser("generate", help="write <name>.urdf and <name>.toml")
    g.add_argument("spec", nargs="?", help="robot spec TOML (default: built from the options)")
    g.add_argument("--pairs", type=int, default=6, help="leg pairs, 2..10 (default 6)")
    g.add_argument("--foot", choices=("point", "cleg"), default="point")
    g.add_argument("--name", help="robot name (default mer_n{pairs}_{foot})")
    g.add_argument("--out", default=".", help="output folder (default: current folder)")
    g.add_argument("--canonical", action="store_true",
                   help="regenerate every canonical robot (default --out: the urdf/ folder)")
    g.set_defaults(func=_generate)

    i = sub.add_parser("inspect", help="print joints, servo IDs, lengths, A_SC, A_b*, hub bits")
    i.add_argument("robot", help="canonical name (e.g. mer_n6_point) or robot spec TOML")
    i.add_argument("--png", help="also render a PNG picture to this file (with the height "
                                 "function, A_SC and A_b*)")
    i.add_argument("--a-leg", type=float, default=math.pi / 12,
                   help="A_leg of the gait family, rad (default pi/12)")
    i.add_argument("--phase-lb", type=float, default=-math.pi / 2,
                   help="leg/body phase phi_lb, rad (default -pi/2, the reference firmware's)")
    i.add_argument("--sn", type=float, default=1.0, help="spatial period S_n (default 1)")
    i.set_defaults(func=_inspect)

    f = sub.add_parser("firmware-config",
                       help="write the reference firmware's config for a robot (its IDs, hub, servos)")
    f.add_argument("robot", help="canonical name or robot spec TOML")
    f.add_argument("--out", help="output file (default: print it)")
    f.set_defaults(func=_firmware_config)

    c = sub.add_parser("picture", help="render a PNG picture (oblique + labelled top view)")
    c.add_argument("robot", help="canonical name or robot spec TOML")
    c.add_argument("png", help="output PNG file")
    c.add_argument("--a-b", type=float, default=0.3, help="body amplitude of the pose, rad")
    c.set_defaults(func=_picture)


def _generate(args: argparse.Namespace) -> int:
    from bench.robot import default_robot_spec, load_robot_spec, write_canonical, write_robot

    if args.canonical:
        paths = write_canonical(None if args.out == "." else args.out)
    else:
        spec = (load_robot_spec(args.spec) if args.spec
                else default_robot_spec(args.pairs, args.foot, name=args.name))
        paths = list(write_robot(spec, args.out))
    for path in paths:
        print(path)
    return 0


def _inspect(args: argparse.Namespace) -> int:
    from bench.robot import load_robot
    from bench.robot.catalog import SERVOS
    from bench.geometric_mechanics import GeometricMechanics

    spec = load_robot(args.robot)
    g = spec.geometry
    if not (0 < args.sn <= 10 and 0 <= args.a_leg <= math.pi / 2):
        raise MerbenchError(f"--sn must be in (0, 10] and --a-leg in [0, pi/2]; got "
                            f"{args.sn:g}, {args.a_leg:g}")
    print(f"robot {spec.name}: {spec.n_pairs} leg pairs, {spec.foot_type} feet")
    print(f"body length {spec.body_length:.4f} m, leg length {spec.leg_length:.4f} m, "
          f"standing height {g.rest_base_height:.4f} m, module pitch {g.body.module_pitch:.4f} m")
    gm = GeometricMechanics(g, a_leg=args.a_leg, phase_lb=args.phase_lb,
                            spatial_period=args.sn)
    p = gm.predict()
    bl, cm = spec.body_length, lambda s: f"{s * 100:.1f} cm/cycle ({s / bl:.3f} BL)"  # noqa: E731
    print(f"gait family: A_leg = {args.a_leg:.4f} rad, phi_lb = {args.phase_lb:.4f} rad, "
          f"S_n = {args.sn:g}, d = 0.5 (geometric mechanics: quasi-static Coulomb friction)")
    sc_note = " (the yaw limit: no collision)" if p.a_sc >= g.limits.yaw else ""
    print(f"A_SC {p.a_sc:.4f} rad ({math.degrees(p.a_sc):.1f} deg): legs, servo cases or "
          f"bodies of neighbouring modules touch, or adjacent feet come within 1 cm{sc_note}")
    if p.a_b_star is None:
        print(f"A_b* beyond {g.limits.yaw:.4f} rad (the yaw limit): the stride still grows there")
    else:
        print(f"A_b* {p.a_b_star:.4f} rad ({math.degrees(p.a_b_star):.1f} deg): the longest "
              f"stride, {cm(float(np.interp(p.a_b_star, p.amplitudes, p.strides)))}")
    print(f"predicted stride at min(A_SC, A_b*) = {p.a_b_best:.4f} rad: {cm(p.stride_best)}; "
          f"at A_b = pi/6: {cm(float(gm.stride(math.pi / 6)[0]))}; legs alone (A_b = 0): "
          f"{cm(float(p.strides[0]))}")
    print(f"bus {spec.baud} bps, contact hub ID {spec.hub_id}")
    print(f"{'joint':<14} {'id':>4}  {'model':<14} {'dir':>3} {'zero':>5}  "
          f"{'effort N*m':>10} {'vel rad/s':>9}")
    for j in spec.joint_names():
        s = spec.servo(j)
        m = SERVOS[s.model]
        print(f"{j:<14} {s.id:>4}  {s.model:<14} {s.direction:>+3d} {s.zero:>5}  "
              f"{m.stall_torque:>10.2f} {m.no_load_speed:>9.2f}")
    print("feet: " + ", ".join(f"{f}=bit {spec.hub_bit(f)}" for f in spec.foot_names()))
    heads = [m.name for m in spec.markers if m.rigid_body]
    print(f"markers: {len(spec.markers) - len(heads)} on joints, rigid body 'head' of "
          f"{len(heads)}")
    if args.png:
        from bench.mechanics_plot import height_function_image
        from bench.robot.picture import render_png
        print(render_png(spec, args.png, extra=height_function_image(gm, p, spec.name)))
    return 0


def _firmware_config(args: argparse.Namespace) -> int:
    from bench.firmware_config import firmware_config_text, write_firmware_config
    from bench.robot import load_robot

    spec = load_robot(args.robot)
    if args.out:
        print(write_firmware_config(spec, args.out))
    else:
        print(firmware_config_text(spec), end="")
    return 0


def _picture(args: argparse.Namespace) -> int:
    from bench.robot import load_robot
    from bench.robot.picture import render_png

    print(render_png(load_robot(args.robot), args.png, a_b=args.a_b))
    return 0
