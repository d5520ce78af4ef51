"""``python -m firmware.mer_gait --port PORT``: the reference MER gait firmware.

Knows only a serial port, a baud and its config file. Exit codes: 0 done (or stopped by
SIGINT/SIGTERM), 2 bad config or command line, 3 port cannot be opened, 4 a device did
not answer its ping (or is another model than the config says), 5 bus failure (set-up, running, or torque-off not confirmed), 6 a servo died or latched a hardware error and
the config says stop (torque off first).
"""

from __future__ import annotations

import argparse
import signal
import sys

from .config import load_config, parse_angle
from .controller import MODES, Controller
from .errors import BusError, ConfigError, FirmwareError

PROG = "mer_gait"


def _angle(text: str) -> float:
    try:
        return parse_angle(float(text) if _is_number(text) else text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _is_number(text: str) -> bool:
    try:
        float(text)
        return True
    except ValueError:
        return False


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog=f"python -m firmware.{PROG}",
        description="Reference gait firmware for a multi-legged elongate robot "
                    "(Dynamixel Protocol 2.0 bus). Angles in rad, or like pi/9.")
    ap.add_argument("--port", required=True, help="serial port (/dev/ttyUSB0, a pty path)")
    ap.add_argument("--baud", type=int, help="bit/s (default: config bus.baud, 1000000)")
    ap.add_argument("--config", help="TOML file overriding the defaults (see docs/firmware.md)")
    ap.add_argument("--mode", choices=MODES, default="open",
                    help="open: fixed A_p; siso: A_p = p (d - d_hat) once a period")
    ap.add_argument("--ap", type=_angle, help="A_p, vertical wave amplitude (start value in siso)")
    ap.add_argument("--ab", type=_angle, help="A_b, lateral wave amplitude")
    ap.add_argument("--aleg", type=_angle, help="A_leg, shoulder amplitude")
    ap.add_argument("--duty", type=float, help="d, commanded duty factor")
    ap.add_argument("--phase-lb", type=_angle, help="phi_lb, leg/body phase")
    ap.add_argument("--sn", "--spatial-period", dest="spatial_period", type=float,
                    help="S_n, spatial periods of the waves along the body (default: config "
                         "gait.spatial_period, 1)")
    ap.add_argument("--period", type=float, help="T, gait period (s)")
    ap.add_argument("--rate", type=float, help="control rate (Hz)")
    ap.add_argument("--fast-sync-read", action=argparse.BooleanOptionalAction, default=None,
                    help="read positions with Fast Sync Read (default: bus.fast_sync_read)")
    ap.add_argument("--cycles", type=int, help="periods to run, then stop (default: until "
                                                "SIGINT/SIGTERM)")
    ap.add_argument("--mavlink", metavar="URL", help="telemetry, e.g. udpout:127.0.0.1:14550")
    ap.add_argument("--on-dead-servo", choices=("walk_on", "stop"), default=None,
                    help="a servo that stops answering or latches an error: walk on without "
                         "it, or stop with torque off (default: config faults.on_dead_servo)")
    ap.add_argument("--reboot-latched", action=argparse.BooleanOptionalAction, default=None,
                    help="reboot a servo whose hardware error switched its torque off "
                         "(default: config faults.reboot_latched)")
    return ap


def configure(args: argparse.Namespace):
    """The config file overlaid with the command-line overrides (re-validated)."""
    cfg = load_config(args.config)
    changes = {k: v for k, v in {
        "baud": args.baud, "rate_hz": args.rate, "period_s": args.period,
        "fast_sync_read": args.fast_sync_read, "gait_a_pitch": args.ap,
        "gait_a_body": args.ab, "gait_a_leg": args.aleg, "gait_duty": args.duty,
        "gait_phase_lb": args.phase_lb,
        "gait_spatial_period": args.spatial_period, "on_dead_servo": args.on_dead_servo,
        "reboot_latched": args.reboot_latched}.items() if v is not None}
    if args.cycles is not None and args.cycles < 1:
        raise ConfigError(f"--cycles: must be at least 1, got {args.cycles}")
    return cfg.with_overrides(**changes) if changes else cfg


def run(args: argparse.Namespace) -> int:
    from .bus_client import ServoBus
    from .telemetry import Telemetry

    cfg = configure(args)
    telemetry = Telemetry(args.mavlink) if args.mavlink else None
    bus = ServoBus(args.port, cfg.baud)
    ctl = Controller(cfg, bus, args.mode, args.cycles, telemetry)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: ctl.request_stop())
    try:
        ctl.start()
        print(f"{PROG}: {len(cfg.servo_ids)} servos and hub {cfg.hub_id} ready on "
              f"{args.port}; {args.mode} mode, T={cfg.period_s:g} s, "
              f"{cfg.rate_hz:g} Hz", flush=True)
        ctl.ease_in()
        st = ctl.run()
    finally:
        failed = ctl.shutdown()
    print(f"{PROG}: {st.periods} periods, {st.ticks} ticks in {st.elapsed_s:.3f} s = "
          f"{st.achieved_hz:.2f} Hz achieved (requested {cfg.rate_hz:g} Hz), "
          f"late {st.late}, skipped {st.skipped}, worst lateness "
          f"{st.worst_lateness_s * 1e3:.2f} ms, bus errors {st.bus_errors} "
          f"({st.retried} recovered by a retry)", flush=True)
    if failed:
        raise BusError(f"torque off not confirmed by servo ID {failed[0]} "
                       f"({cfg.joint_name(failed[0])}) and {len(failed) - 1} more")
    return 0


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return run(args)
    except FirmwareError as e:
        print(f"{PROG}: error: {e}", file=sys.stderr)
        return e.exit_code


if __name__ == "__main__":
    sys.exit(main())
