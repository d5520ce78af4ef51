"""The control loop: start-up, ease-in, the gait at a fixed rate, SISO updates, shutdown.

Ticks are scheduled on a grid of ``time.monotonic()`` deadlines ``t0 + k/rate`` (computed
from k, so they never drift). A tick whose work ends after the next deadline is late;
deadlines missed entirely are skipped (and counted), so the gait phase stays on time.
Each tick: one Sync Write of every Goal Position, one Sync Read (or Fast Sync Read) of
every Present Position, one Read of the hub's contact bitmask.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass, replace
from typing import Any, Callable, Iterator, TextIO

import numpy as np

from .adaptation import DutyFactorMeter, siso_amplitude
from .bus_client import ADDR_TORQUE_ENABLE, RAD_PER_PULSE, WATCHDOG_EXPIRED, ServoBus
from .config import FirmwareConfig
from .errors import BusError, ServoFaultError, WrongModelError
from .gait import Posture, posture
from .telemetry import Telemetry

MODES = ("open", "siso")
MIN_TICKS_STUCK = 20    # ticks of a period before a contact bit that never changed is said
SUPPLY_EVERY = 25       # ticks between reads of the servos' Present Input Voltage
WEAK_MARGIN = 0.03      # rad: a weak servo's mean tracking error also exceeds its group's by this


@dataclass
class LoopStats:
    """Timing and bus figures of a run (the gait part, after the ease-in).

    Attributes:
        ticks: control ticks run.
        late: ticks whose work ended after the following deadline.
        skipped: deadlines missed entirely (no tick ran for them).
        worst_lateness_s: largest start of a tick after its deadline (s).
        elapsed_s: wall time from the first gait deadline to the end of the last tick's
            slot (its deadline + 1/rate, or its actual end if it overran).
        periods: gait periods completed.
        bus_errors: failed transfers (reads that timed out or were corrupt).
        retried: reads that failed and then succeeded on a retry in the same tick.
    """

    ticks: int = 0
    late: int = 0
    skipped: int = 0
    worst_lateness_s: float = 0.0
    elapsed_s: float = 0.0
    periods: int = 0
    bus_errors: int = 0
    retried: int = 0

    @property
    def achieved_hz(self) -> float:
        """Ticks run per second of wall time (0 before any tick)."""
        return self.ticks / self.elapsed_s if self.elapsed_s > 0 else 0.0


@dataclass(frozen=True)
class PeriodReport:
    """What was measured over one gait period and the amplitude chosen for the next."""

    index: int
    duty_hat: float
    a_pitch_next: float
    ticks: int


class Controller:
    """Runs the reference gait on one bus.

    Args:
        cfg: the firmware config.
        bus: an opened ``ServoBus``.
        mode: "open" (fixed A_p = ``cfg.gait.a_pitch``) or "siso" (A_p = p (d - d_hat)).
        cycles: periods to run, or None to run until ``request_stop()``.
        telemetry: optional MAVLink sender.
        out: where the per-period lines go.
        clock, sleep: monotonic time source (s) and its sleep, injectable for tests.
    """

    def __init__(self, cfg: FirmwareConfig, bus: ServoBus, mode: str = "open",
                 cycles: int | None = None, telemetry: Telemetry | None = None,
                 out: TextIO = sys.stdout, clock: Callable[[], float] = time.monotonic,
                 sleep: Callable[[float], None] = time.sleep):
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}")
        self.cfg, self.bus, self.mode, self.cycles = cfg, bus, mode, cycles
        self.telemetry, self.out, self.clock, self.sleep = telemetry, out, clock, sleep
        self.dt = 1.0 / cfg.rate_hz
        self.a_pitch = cfg.gait.a_pitch
        self.stats = LoopStats()
        self.reports: list[PeriodReport] = []
        self.positions: dict[int, int] = {}
        self._stop = False
        self._torque_touched = False  # set once configure() may have enabled torque
        self._failed_in_a_row = 0
        self._positions_failed = self._contacts_failed = 0   # failed reads in a row, each
        self._boot = clock()
        ids = cfg.servo_ids
        self._ids = ids
        # faults: the servos read each tick (the ones answering), those that went silent
        # or latched a hardware error (ID -> why), the hub's health, reboots per servo
        self.live: tuple[int, ...] = ids
        self.dead: dict[int, str] = {}
        self.latched: dict[int, int] = {}
        self.hub_ok = True
        self.reboots: dict[int, int] = {}
        self._since_recheck = 0
        self._health_in: int | None = None     # ticks to a health check tried again
        self._errors_said = self._retried_said = 0
        self.stuck_feet: set[int] = set()
        # the firmware's own checks on what it reads: goals sent this tick, the start-up
        # supply voltage, each servo's last position (raw, time, rad/s), tracking error
        self._goals: dict[int, int] = {}
        self.v_ref: dict[int, float] = {}
        self.sagging = False
        self._last_read: dict[int, tuple[int, float, float | None]] = {}
        self._index = {i: k for k, i in enumerate(ids)}
        self._err_sum = np.zeros(len(ids))
        self._err_n = np.zeros(len(ids), dtype=int)
        self.weak: set[int] = set()
        # the legs' servos, each group alike in its task (a body joint's load depends on
        # its place along the body: the middle yaw joints lag more, by design)
        self._groups = (("shoulder", cfg.shoulder_ids), ("lift", cfg.lift_ids))
        self._ticks = 0
        self._sign = np.array([-1 if i in cfg.reversed_ids else 1 for i in ids])
        self._zero = np.array([cfg.zero_of(i) for i in ids])

    def request_stop(self) -> None:
        """Ask the loop to end after the current tick (safe from a signal handler)."""
        self._stop = True

    # -- conversion ------------------------------------------------------------------
    def goals_of(self, p: Posture) -> dict[int, int]:
        """Raw Goal Position per servo ID for a posture."""
        angles = np.concatenate([p.yaw, p.pitch, p.shoulder.ravel(), p.lift.ravel()])
        return self._raw(angles)

    def _raw(self, angles: np.ndarray) -> dict[int, int]:
        raw = self._zero + self._sign * np.rint(angles / RAD_PER_PULSE).astype(int)
        return dict(zip(self._ids, raw.tolist()))

    # -- phases of a run -------------------------------------------------------------
    def start(self) -> dict[int, int]:
        """Ping every device, check and configure the servos (torque on at the end).

        Returns:
            model number per ID.
        """
        cfg = self.cfg
        models = self.bus.require(list(cfg.servo_ids) + [cfg.hub_id], cfg.joint_name)
        for i, want in cfg.models.items():
            if models[i] != want:
                raise WrongModelError(f"servo ID {i} ({cfg.joint_name(i)}) is Model Number "
                                      f"{models[i]}, the config expects {want}")
        for i in cfg.servo_ids:
            err = self.bus.hardware_error(i)
            if err:
                raise BusError(f"servo ID {i} ({cfg.joint_name(i)}) reports Hardware Error "
                               f"Status 0x{err:02x}; reboot it before running")
        if cfg.supply_sag > 0:
            for _ in range(3):
                volts = self.bus.input_voltages(cfg.servo_ids, cfg.fast_sync_read)
                if volts:
                    self.v_ref = {i: v for i, v in volts.items() if v > 0}
                    break
        self._torque_touched = True
        lift_gains = {i: cfg.lift_position_gains for i in cfg.lift_ids}
        self.bus.configure(list(cfg.servo_ids), cfg.profile_velocity, cfg.profile_acceleration,
                           position_gains=lift_gains, watchdog_s=cfg.bus_watchdog_s)
        return models

    def ease_in(self) -> None:
        """Move from the present pose to the gait's first posture over ``cfg.ease_s``."""
        present = None
        for _ in range(3):
            present = self.bus.read_positions(self._ids, self.cfg.fast_sync_read)
            if present is not None:
                break
        if present is None:
            raise BusError("cannot read the present positions at start-up")
        first = np.array(list(self.goals_of(self._first_posture()).values()), dtype=float)
        here = np.array([present[i] for i in self._ids], dtype=float)
        n = max(1, round(self.cfg.ease_s * self.cfg.rate_hz))
        for k, _deadline in self._schedule(LoopStats()):
            s = min(1.0, (k + 1) / n)
            s = s * s * (3 - 2 * s)  # smoothstep: no velocity jump at either end
            raw = np.rint(here + s * (first - here)).astype(int)
            self.bus.write_goals(dict(zip(self._ids, raw.tolist())))
            if k + 1 >= n:
                break

    def _first_posture(self) -> Posture:
        return posture(0.0, replace(self.cfg.gait, a_pitch=self.a_pitch))

    def run(self) -> LoopStats:
        """Run the gait until ``cycles`` periods are done or a stop is requested."""
        cfg, st = self.cfg, self.stats
        meter = DutyFactorMeter(list(cfg.foot_bits))
        ticks_per_period = cfg.period_s * cfg.rate_hz
        period = 0
        params = replace(cfg.gait, a_pitch=self.a_pitch)
        t0 = None
        last = None
        for k, deadline in self._schedule(st):
            if t0 is None:
                t0 = deadline
            # deadlines skipped for half the Bus Watchdog since the last tick (a stalled
            # host): the servos may have stopped; look now rather than at the period's end
            if last is not None and 0 < cfg.bus_watchdog_s < 2 * (deadline - last):
                self._watchdog_check()
            last = deadline
            idx = math.floor(k / ticks_per_period + 1e-9)
            if idx != period:
                self._end_period(period, meter)
                params = replace(params, a_pitch=self.a_pitch)
                period = idx
                if self.cycles is not None and st.periods >= self.cycles:
                    break
            phase = 2 * math.pi * (k * self.dt) / cfg.period_s
            self._tick(posture(phase, params), meter)
            # up to this tick's slot end (or later, if it overran): ticks/elapsed = rate
            st.elapsed_s = max(self.clock(), deadline + self.dt) - t0
        st.bus_errors = self.bus.errors
        return st

    def _tick(self, p: Posture, meter: DutyFactorMeter) -> None:
        cfg = self.cfg
        ok = True
        self._goals = self.goals_of(p)
        try:
            self.bus.write_goals(self._goals)
        except BusError:
            ok = False
        present = self._read(lambda: self.bus.read_positions(self.live, cfg.fast_sync_read))
        if present is None:
            ok = False
            self._positions_failed += 1
        else:
            self.positions = present
            self._positions_failed = 0
            self._encoder_check(present)
            self._track(present)
        self._ticks += 1
        if self._ticks % SUPPLY_EVERY == 0:
            self._supply_check()
        if self.hub_ok:
            contacts = self._read(lambda: self.bus.read_contacts(
                cfg.hub_id, cfg.contact_address, cfg.contact_size))
            if contacts is None:
                ok = False
                self._contacts_failed += 1
            else:
                meter.add(contacts)
                self._contacts_failed = 0
        if self.telemetry is not None:
            self.telemetry.poll(self.clock())
        self._failed_in_a_row = 0 if ok else self._failed_in_a_row + 1
        if self._failed_in_a_row and self._failed_in_a_row % cfg.dead_after_ticks == 0:
            if self._diagnose():
                self._failed_in_a_row = 0
        if self._failed_in_a_row >= cfg.max_bus_failures:
            raise BusError(f"{self._failed_in_a_row} control ticks in a row failed on "
                           f"{self.bus.port_name} (is the robot powered and connected?)")
        if self._health_in is not None:
            self._health_in -= 1
            if self._health_in <= 0:
                self._health_check()
        self._since_recheck += 1
        if self._since_recheck >= cfg.rate_hz and (self.dead or not self.hub_ok):
            self._since_recheck = 0
            self._recheck()

    # -- faults: what a good lab controller does when the robot fails under it --------
    def fault(self, text: str) -> None:
        """Say a fault, in the log (``mer_gait: fault: ...``) and the telemetry."""
        print(f"mer_gait: fault: {text}", file=self.out, flush=True)
        if self.telemetry is not None:
            self.telemetry.status(text)

    def _read(self, read: Callable[[], Any]) -> Any:
        """A read, tried again up to ``read_retries`` times when it fails."""
        for attempt in range(1 + self.cfg.read_retries):
            value = read()
            if value is not None:
                if attempt:
                    self.stats.retried += 1
                return value
        return None

    def _diagnose(self) -> bool:
        """Reads keep failing: ping the devices read each tick, name the silent ones and
        walk on without them (or stop, per ``on_dead_servo``). True if one was found."""
        cfg = self.cfg
        # only the devices whose reads failed; a device is silent after three pings
        servos = self.live if self._positions_failed >= cfg.dead_after_ticks else ()
        silent = [i for i in servos if self._ping(i, 3) is None]
        hub_silent = (self.hub_ok and self._contacts_failed >= cfg.dead_after_ticks
                      and self._ping(cfg.hub_id, 3) is None)
        if silent and len(silent) == len(self.live):
            return False          # nothing answers: no robot to walk (max_failed_ticks says so)
        for i in silent:
            self.dead[i] = "not answering"
            self._lost(i, "is not answering")
        self.live = tuple(i for i in self.live if i not in self.dead)
        if hub_silent:
            self.hub_ok = False
            self.fault(f"hub ID {cfg.hub_id} is not answering: walking on without foot "
                       "contacts (A_p held)")
        return bool(silent or hub_silent)

    def _lost(self, i: int, what: str) -> None:
        name = self.cfg.joint_name(i)
        if self.cfg.on_dead_servo == "stop":
            self.fault(f"servo ID {i} ({name}) {what}: stopping, torque off")
            raise ServoFaultError(f"servo ID {i} ({name}) {what}; stopped (faults.on_dead_servo "
                                  "= \"stop\")")
        self.fault(f"servo ID {i} ({name}) {what}: walking on without it")

    def _recheck(self) -> None:
        """Once a second: is a device named silent back (power back: it restarted)?"""
        cfg = self.cfg
        for i in list(self.dead):
            if self._ping(i, 1) is None:
                continue
            try:
                self._configure(i)
            except BusError:
                continue
            del self.dead[i]
            self.live = tuple(j for j in self._ids if j not in self.dead)
            self.fault(f"servo ID {i} ({cfg.joint_name(i)}) answers again: re-configured, "
                       "back in the gait")
        if not self.hub_ok and self._ping(cfg.hub_id, 1) is not None:
            self.hub_ok = True
            self.fault(f"hub ID {cfg.hub_id} answers again: foot contacts back")

    def _ping(self, i: int, tries: int) -> int | None:
        """Ping a device of the running robot (the SDK's timeout, about 34 ms a try); after
        each silent try the last goals go out again, so that waiting on one silent device
        does not let the others' Bus Watchdogs expire."""
        for _ in range(tries):
            model = self.bus.ping(i, tries=1, patient=False)
            if model is not None:
                return model
            self._keep_alive()
        return None

    def _keep_alive(self) -> None:
        """The last goals again (one Sync Write, no status): every servo's Bus Watchdog
        starts over, and none moves."""
        if self._goals and self.cfg.bus_watchdog_s > 0:
            try:
                self.bus.write_goals(self._goals)
            except BusError:
                pass

    def _configure(self, i: int) -> None:
        cfg = self.cfg
        gains = {i: cfg.lift_position_gains} if i in cfg.lift_ids else None
        self.bus.configure([i], cfg.profile_velocity, cfg.profile_acceleration,
                           position_gains=gains, watchdog_s=cfg.bus_watchdog_s)
        # a restarted servo: its motion and tracking so far say nothing of it now
        self._last_read.pop(i, None)
        k = self._index[i]
        self._err_sum[k], self._err_n[k] = 0.0, 0

    # -- checks on what the firmware reads ---------------------------------------------
    def _encoder_check(self, present: dict[int, int]) -> None:
        """A Present Position that leaves its motion (extrapolated from the last tick) by
        more than ``encoder_jump`` in one tick: no motor turns that fast, so the encoder
        slipped. Named once a servo, and its zero moved by the jump, so that the joint
        goes back where the gait wants it."""
        thr = self.cfg.encoder_jump
        if thr <= 0:
            return
        now = self.clock()
        for i, raw in present.items():
            last = self._last_read.get(i)
            self._last_read[i] = (raw, now, None)
            if last is None:
                continue
            raw0, t0, v0 = last
            dt = now - t0
            if not 0 < dt <= 1.5 * self.dt:       # a missed read: the motion is unknown
                continue
            v = (raw - raw0) * RAD_PER_PULSE / dt
            self._last_read[i] = (raw, now, v)
            if v0 is None:
                continue
            jump = (v - v0) * dt
            if abs(jump) <= thr:
                continue
            self._last_read[i] = (raw, now, v0)   # the motion goes on as before the jump
            k = self._index[i]
            self._zero[k] += round(jump / RAD_PER_PULSE)
            self.fault(f"servo ID {i} ({self.cfg.joint_name(i)}): Present Position jumped "
                       f"{math.degrees(jump):+.1f} deg in one tick (faster than the motor "
                       "turns): encoder slip, its zero moved by as much")

    def _track(self, present: dict[int, int]) -> None:
        """Add this tick's |Present - Goal Position| of every servo read (rad)."""
        goals, idx = self._goals, self._index
        for i, raw in present.items():
            k = idx[i]
            self._err_sum[k] += abs(raw - goals[i]) * RAD_PER_PULSE
            self._err_n[k] += 1

    def _tracking_check(self, index: int) -> None:
        """Once a period: a servo whose mean tracking error is ``weak_ratio`` times its
        group's median (and ``WEAK_MARGIN`` above it) is named weak (once): the gait asks
        the same of every shoulder, and of every lift, so one that lags far behind the
        others lacks torque (a worn gear train, a torque limit cut, a stall)."""
        ratio = self.cfg.weak_ratio
        n, total = self._err_n, self._err_sum
        # a loop that missed ticks (a starved host) compares goals that jumped: its
        # tracking errors measure the host, not the joints
        full = n.max(initial=0) >= 0.9 * self.cfg.period_s * self.cfg.rate_hz
        if ratio > 0 and full:
            for group, ids in self._groups:
                ks = [self._index[i] for i in ids if n[self._index[i]] >= MIN_TICKS_STUCK
                      and i not in self.dead and i not in self.latched]
                if len(ks) < 3:
                    continue
                mean = {k: total[k] / n[k] for k in ks}
                med = float(np.median(list(mean.values())))
                for k, e in mean.items():
                    i = self._ids[k]
                    if i not in self.weak and e > ratio * med and e - med > WEAK_MARGIN:
                        self.weak.add(i)
                        self.fault(f"servo ID {i} ({self.cfg.joint_name(i)}) tracks its goal "
                                   f"{e / med:.1f}x worse than the other {group} servos "
                                   f"(mean error {e:.3f} rad against {med:.3f}) in period "
                                   f"{index}: a weak or stalled joint")
        total[:] = 0.0
        n[:] = 0

    def _supply_check(self) -> None:
        """Every ``SUPPLY_EVERY`` ticks: each servo's Present Input Voltage over its
        start-up value (servo models may sit on different rails), and the median of those;
        under ``supply_sag`` the supply is named sagging (the motors slower and weaker),
        and named back once halfway back above."""
        frac = self.cfg.supply_sag
        ids = tuple(i for i in self.live if i in self.v_ref)
        if frac <= 0 or not ids:
            return
        volts = self.bus.input_voltages(ids, self.cfg.fast_sync_read)
        if not volts:
            return
        r = float(np.median([v / self.v_ref[i] for i, v in volts.items()]))
        if not self.sagging and r < frac:
            self.sagging = True
            self.fault(f"supply at {100 * r:.0f} % of its start-up voltage (median of "
                       f"{len(volts)} servos): sagging, the servos slower and weaker")
        elif self.sagging and r >= (1 + frac) / 2:
            self.sagging = False
            self.fault(f"supply back at {100 * r:.0f} % of its start-up voltage")

    def _watchdog_check(self) -> None:
        """Once a period: a servo whose Bus Watchdog expired (a stall of this program, or
        packets lost, for longer than ``bus_watchdog_s``) stopped and refuses goals until
        it is cleared: cleared, its profiles written again, re-armed, named."""
        cfg = self.cfg
        if cfg.bus_watchdog_s <= 0 or not self.live:
            return
        states = self.bus.bus_watchdogs(self.live, cfg.fast_sync_read)
        for i, v in (states or {}).items():
            if v != WATCHDOG_EXPIRED:
                continue
            try:
                self.bus.rearm_watchdog(i, cfg.bus_watchdog_s, cfg.profile_velocity,
                                        cfg.profile_acceleration)
            except BusError:
                continue                          # tried again next period
            self.fault(f"servo ID {i} ({cfg.joint_name(i)}): its Bus Watchdog expired (no "
                       f"packet for {1000 * cfg.bus_watchdog_s:.0f} ms), it stopped: re-armed")

    def _plausibility(self, index: int, meter: DutyFactorMeter) -> None:
        """Once a period: say the failed transfers, and a foot whose contact bit never
        changed while the gait lifted and lowered it (a stuck or dead sensor; said once)."""
        errors = self.bus.errors
        new, self._errors_said = errors - self._errors_said, errors
        if new:
            self.fault(f"{new} failed transfers in period {index} "
                       f"({self.stats.retried - self._retried_said} recovered by a retry)")
        self._retried_said = self.stats.retried
        if meter.ticks < MIN_TICKS_STUCK:
            return
        for k, frac in enumerate(meter.per_foot()):
            if frac in (0.0, 1.0) and k not in self.stuck_feet:
                self.stuck_feet.add(k)
                self.fault(f"foot {k // 2}{'LR'[k % 2]} (hub bit {self.cfg.foot_bits[k]}) read "
                           f"{int(frac)} for the whole period {index}: its contact sensor "
                           "may be stuck")

    def _health_check(self) -> None:
        """Once a period: every servo's Hardware Error Status. A latched servo is
        rebooted and re-configured when ``reboot_latched`` (three times at most), else
        named and handled as ``on_dead_servo`` says."""
        cfg = self.cfg
        errors = self.bus.hardware_errors(self.live, cfg.fast_sync_read) if self.live else None
        # a failed check is tried again ten ticks later, not a period later
        self._health_in = None if errors is not None or not self.live else 10
        for i, err in (errors or {}).items():
            if not err or i in self.latched:
                continue
            what = f"reports Hardware Error Status 0x{err:02x} ({hardware_error_names(err)})"
            try:
                shut_down = self.bus.read(i, ADDR_TORQUE_ENABLE, 1) == 0
            except BusError:
                shut_down = True
            if not shut_down:       # an error outside its Shutdown bits: it still drives
                self.latched[i] = err
                self.fault(f"servo ID {i} ({cfg.joint_name(i)}) {what}: torque still on, "
                           "walking on")
                continue
            what += ", torque off (Shutdown)"
            if cfg.reboot_latched and self.reboots.get(i, 0) < 3:
                self.reboots[i] = self.reboots.get(i, 0) + 1
                try:
                    if not self.bus.reboot(i):
                        raise BusError("no status")
                    self._configure(i)
                except BusError:
                    if self.reboots[i] < 3:     # a lossy bus: tried again ten ticks on
                        self._health_in = 10
                        continue
                    self.latched[i] = err
                    self._lost(i, f"{what}, and three reboots failed")
                    continue
                self.fault(f"servo ID {i} ({cfg.joint_name(i)}) {what}: rebooted and "
                           "re-configured")
            else:
                self.latched[i] = err
                self._lost(i, what)

    def _end_period(self, index: int, meter: DutyFactorMeter) -> None:
        cfg = self.cfg
        duty_hat = meter.duty()
        if self.mode == "siso" and meter.ticks:
            self.a_pitch = siso_amplitude(cfg.gait.duty, duty_hat, cfg.a_pitch_min,
                                          cfg.a_pitch_max, cfg.siso_gain)
        report = PeriodReport(index, duty_hat, self.a_pitch, meter.ticks)
        self.reports.append(report)
        self.stats.periods += 1
        if cfg.health_check:
            self._health_check()
            self._watchdog_check()
            self._plausibility(index, meter)
        self._tracking_check(index)
        print(f"period {index} d_hat={duty_hat:.4f} A_p={self.a_pitch:.4f} "
              f"ticks={meter.ticks}", file=self.out, flush=True)
        if self.telemetry is not None:
            self.telemetry.period(self.clock() - self._boot, duty_hat, self.a_pitch)
        meter.reset()

    def _schedule(self, st: LoopStats) -> Iterator[tuple[int, float]]:
        """Yield (k, deadline) on the grid ``t0 + k*dt``, sleeping until each deadline.

        The caller's work happens between yields; lateness is counted into ``st``.
        """
        t0 = self.clock()
        k = 0
        while not self._stop:
            deadline = t0 + k * self.dt
            now = self.clock()
            if now < deadline:
                self.sleep(deadline - now)
                now = self.clock()
            st.worst_lateness_s = max(st.worst_lateness_s, now - deadline)
            yield k, deadline
            st.ticks += 1
            end = self.clock()
            k += 1
            if end > t0 + k * self.dt:
                st.late += 1
                missed = math.floor((end - (t0 + k * self.dt)) / self.dt)
                st.skipped += missed
                k += missed

    def shutdown(self) -> list[int]:
        """Torque off every servo (each confirmed, if set-up got that far), close the port.

        Returns:
            IDs whose torque-off was not confirmed.
        """
        failed: list[int] = []
        try:
            if self._torque_touched:
                # every servo, the ones named dead too (once each, the SDK's timeout: one
                # wrongly named must not keep its torque); only the others must confirm
                for i in self.cfg.servo_ids:
                    if i not in self.dead:
                        failed += self.bus.torque_off([i])
                        # the servos still on must not stop by their watchdog meanwhile
                        # (a slow bus: 34 confirmed writes took over 0.5 s, measured)
                        self._keep_alive()
                self.bus.torque_off(list(self.dead), tries=1, patient=False)
        finally:
            self.bus.close()
            if self.telemetry is not None:
                self.telemetry.close()
        return failed


HARDWARE_ERRORS = ((0x01, "input voltage"), (0x04, "overheating"), (0x08, "motor encoder"),
                   (0x10, "electrical shock"), (0x20, "overload"))   # e-manual, address 70


def hardware_error_names(status: int) -> str:
    """The Hardware Error Status bits in words, e.g. "overload, overheating"."""
    return ", ".join(name for bit, name in HARDWARE_ERRORS if status & bit) or "unknown"
