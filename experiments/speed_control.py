"""The speed-controlled running test on the two-valve motor, and its host speed controller.

The two-valve motor (``drivers.rigs.motor2v``) commutates its valves itself from its
encoder, each muscle inside its fill window (:class:`Commutation`). The host runs a
speed controller once per block (``drivers.rigs.motor2v.BLOCK_S``, 20 times a second)
that moves the windows to hold a set speed:

1. **The measured speed** (:class:`TurnSpeed`): the mean speed over the crank's last
   half-turn, from the encoder count of every sample. Each half-turn holds one power
   stroke, so the ripple of the two strokes per turn averages out exactly at every
   speed, with no filter tuned for one speed; the count and the sample clock are exact,
   so the figure has neither the tacho's noise nor its calibration's tolerance.
2. **One knob for the windows** (:class:`WindowSchedule`): ``u`` from 0 (the weakest
   windows) to 1 (the strongest) moves each muscle's fill window along a path of
   (advance, length) points: the advance is the half-disc's pre-shift ``beta`` (a fill
   that starts earlier has its pressure up by the dead point), the length the fill's
   duration in crank angle. On this plant a *shorter* fill is faster and uses less air:
   the muscle is vented before the other one stretches it again, so it no longer pulls
   against the stroke. The default path (:data:`SHORT_FILL`) follows the least air per
   turn from short fills after the dead point (slow) to the fastest windows found;
   :data:`HALF_DISC` is what the 5/2 valve and the half-disc can do, for comparison.
3. **A PI law on the relative speed error with conditional integration**
   (:class:`SpeedController`): ``u = I + K e`` with ``e = (n_set - n) / n_set``,
   ``I' = K e / T_i`` and the gain ``K = k_p n_set / 600 rpm`` (the loop's dead time is
   a fraction of a turn, so the gain may grow with the speed). The integrator starts at
   the feed-forward ``u_ff`` (the ``u`` that held the set speed on the simulated rig: the
   schedule's steady map) and is held
   (not integrated) whenever the output is at a limit and the error pushes it further,
   and it never leaves [0, 1]. Saturated at the strongest windows, the integrator waits
   where it was, so the controller never winds up: when the speed comes within reach,
   the proportional part alone brings ``u`` off the limit at once.
4. **The out-of-reach verdict**: saturated at the strongest windows with the speed
   steady below the set speed, the set speed is out of reach at this pressure and
   throttle; the run ends there (``failed``, the run-out recorded) and says the highest
   speed reached.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

from drivers.protocols import SupportsCommutation
from drivers.rigs.motor import MotorManualSettings
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation

from .base import Session, SteadyDetector

__all__ = ["TurnSpeed", "WindowSchedule", "SpeedController", "SpeedControlledRun", "DEFAULT_SCHEDULE",
           "SCHEDULES", "SHORT_FILL", "HALF_DISC", "windows_of"]


class TurnSpeed:
    """The crank's mean speed [rpm] over its last ``turns`` of a turn, from the encoder.

    Fed the encoder count of every sample of each block (:meth:`add`). While the history
    (``history_s``) holds less than ``turns`` of motion (at the start, or below a few rpm)
    the speed is the mean over the whole history instead.
    """

    def __init__(self, rate_hz: float, turns: float = 0.5, history_s: float = 1.0,
                 counts_per_rev: int = COUNTS_PER_REV):
        self.rate_hz = rate_hz
        self.turns = turns
        self.counts_per_rev = counts_per_rev
        self._keep = max(2, int(round(history_s * rate_hz)))
        self._counts = np.empty(0)

    def add(self, counts: np.ndarray) -> float | None:
        """Add one block's counts; the speed [rpm] at its end (None before two samples)."""
        self._counts = np.concatenate([self._counts, np.asarray(counts, dtype=float)])[-self._keep:]
        h = self._counts
        if len(h) < 2:
            return None
        now = h[-1]
        behind = np.flatnonzero(h <= now - self.turns * self.counts_per_rev)
        i = int(behind[-1]) if len(behind) else 0
        dt_s = (len(h) - 1 - i) / self.rate_hz
        return float((now - h[i]) / self.counts_per_rev / dt_s * 60.0)


@dataclass(frozen=True)
class WindowSchedule:
    """The controller's knob ``u`` in [0, 1] as fill windows.

    ``path`` lists (advance [deg], length [deg]) points at evenly spaced ``u`` from 0 to 1;
    between them both are interpolated linearly. At advance ``a`` and length ``L``,
    muscle 2 is filled on ``[-a, L - a)`` and muscle 1 half a turn later; ``a = beta``,
    ``L = 180`` is the half-disc at pre-shift ``beta`` (:meth:`Commutation.half_disc`).
    ``steady_map``: (steady speed [rpm], ``u``) pairs of the simulated rig at 7 bar and
    86 %, rising in speed: the feed-forward (:meth:`feed_forward`).
    """

    path: tuple[tuple[float, float], ...]
    steady_map: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if len(self.path) < 2:
            raise ValueError("window schedule: at least two (advance, length) points")
        for a, length in self.path:
            if not (math.isfinite(a) and -180.0 < a < 180.0 and 1.0 <= length <= 359.0):
                raise ValueError(f"window schedule: point ({a:g}, {length:g}); allowed: advance -180 to 180 deg, "
                                 f"length 1 to 359 deg")
        speeds = [n for n, _ in self.steady_map]
        if speeds != sorted(speeds):
            raise ValueError("window schedule: the steady map's speeds must rise")

    def feed_forward(self, setpoint_rpm: float) -> float:
        """``u`` that held ``setpoint_rpm`` on the map (linear between its points, 0 or 1
        beyond; the middle of the range without a map)."""
        if not self.steady_map:
            return 0.5
        return float(np.interp(setpoint_rpm, [n for n, _ in self.steady_map], [u for _, u in self.steady_map]))

    def point(self, u: float) -> tuple[float, float]:
        """(advance, length) [deg] at ``u`` (clipped to [0, 1])."""
        x = min(max(u, 0.0), 1.0) * (len(self.path) - 1)
        k = min(int(x), len(self.path) - 2)
        f = x - k
        (a0, l0), (a1, l1) = self.path[k], self.path[k + 1]
        return a0 + f * (a1 - a0), l0 + f * (l1 - l0)

    def windows(self, u: float) -> Commutation:
        a, length = self.point(u)
        return windows_of(a, length)


def windows_of(advance_deg: float, length_deg: float) -> Commutation:
    """Both muscles' fill windows at an advance and a length (the half-disc's pattern)."""
    on_2 = (-advance_deg) % 360.0
    return Commutation(on_1_deg=(on_2 + 180.0) % 360.0, off_1_deg=(on_2 + 180.0 + length_deg) % 360.0,
                       on_2_deg=on_2, off_2_deg=(on_2 + length_deg) % 360.0)


#: chosen from a sweep of the windows on the simulated rig (lab set, 7 bar, 86 %;
#: benchmarks/control.py prints it): along the least air per turn for each speed. The
#: weakest windows are short fills well after the dead point (a pulse in mid-stroke); the
#: fill then moves ahead of the dead point and lengthens to the fastest windows found
#: (advance 50 deg, 105 deg long: the muscle vents well before the other one pulls
#: against it). The steady speed rises with ``u`` all along at 7 bar and 86 %. Its map:
#: the steady speed at each ``u`` (measured on the simulated rig, lab set, 7 bar and
#: 86 %, 4 s at each ``u``); at another pressure or throttle only where the integrator starts.
SHORT_FILL = WindowSchedule(
    ((-90.0, 30.0), (-60.0, 30.0), (-40.0, 30.0), (-20.0, 40.0), (0.0, 45.0), (20.0, 50.0), (35.0, 70.0),
     (50.0, 105.0)),
    ((310.0, 0.0), (331.0, 0.0714), (352.0, 0.1429), (370.0, 0.2143), (398.0, 0.2857), (471.0, 0.3571),
     (671.0, 0.4286), (883.0, 0.5), (1061.0, 0.5714), (1196.0, 0.6429), (1282.0, 0.7143), (1482.0, 0.7857),
     (1658.0, 0.8571), (1909.0, 0.9286), (2051.0, 1.0)))
#: what the 5/2 valve and the half-disc can do, for comparison: half-turn fills, ``u`` the
#: pre-shift beta from 0 to 80 deg (the half-disc's range, a0 to a25); its map measured as
#: :data:`SHORT_FILL`'s (5 s at each ``u``)
HALF_DISC = WindowSchedule(
    ((0.0, 180.0), (80.0, 180.0)),
    ((414.0, 0.0), (529.0, 0.125), (668.0, 0.25), (829.0, 0.375), (1016.0, 0.5), (1202.0, 0.625),
     (1355.0, 0.75), (1451.0, 0.875), (1481.0, 1.0)))
#: the window paths by name (``--windows``); the first is the default
SCHEDULES = {"short-fill": SHORT_FILL, "half-disc": HALF_DISC}
DEFAULT_SCHEDULE = SHORT_FILL


#: the set speed at which the gain is ``kp``; it grows in proportion to the set speed
#: because the loop's dead time does not: the half-turn the speed is averaged over, and the
#: stroke a new window first acts in, both last ``30 / n`` seconds, so the loop may be as
#: much faster as the motor turns (chosen: the gain that holds 300-600 rpm without a limit
#: cycle is too slow at 1850 rpm, where 3-4 times as much settles without one)
GAIN_REF_RPM = 600.0

#: an output within this of a limit, pushed towards it, counts as saturated
SATURATED = 0.01


@dataclass
class SpeedController:
    """PI on the relative speed error with conditional integration (module docstring, 3.).

    ``update(speed, dt)`` once per block returns ``u``; :meth:`windows` its fill windows.
    ``saturation``: +1 at the strongest windows with the error pushing further, -1 at the
    weakest, 0 otherwise.
    """

    setpoint_rpm: float
    #: chosen on the simulated rig (settled in 0.5-2 s from 300 to 1850 rpm at 7 bar, 86 %, with
    #: the lab set before its refit; with the present one 0.8-1.8 s at 400-600 rpm, 3.8 s at 2060 rpm):
    #: ``u`` per unit of relative speed error at :data:`GAIN_REF_RPM`; the gain used is
    #: ``kp n_set / GAIN_REF_RPM`` (:attr:`gain`)
    kp: float = 1.4
    #: chosen with ``kp``: the integral time [s]
    ti_s: float = 0.35
    schedule: WindowSchedule = DEFAULT_SCHEDULE
    #: the integrator's start (feed-forward); None: from the schedule's steady map
    u_ff: float | None = None

    def __post_init__(self) -> None:
        if not (self.setpoint_rpm > 0 and self.kp > 0 and self.ti_s > 0):
            raise ValueError("speed controller: set speed, k_p and T_i must be positive")
        u_ff = self.schedule.feed_forward(self.setpoint_rpm) if self.u_ff is None else self.u_ff
        self.integral = min(max(u_ff, 0.0), 1.0)
        self.gain = self.kp * self.setpoint_rpm / GAIN_REF_RPM
        self.u = self.integral
        self.saturation = 0

    def update(self, speed_rpm: float, dt_s: float) -> float:
        e = (self.setpoint_rpm - speed_rpm) / self.setpoint_rpm
        v = self.integral + self.gain * e
        self.u = min(max(v, 0.0), 1.0)
        if not (v >= 1.0 and e > 0 or v <= 0.0 and e < 0):   # conditional integration: no wind-up
            self.integral = min(max(self.integral + self.gain * e * dt_s / self.ti_s, 0.0), 1.0)
        # the integrator holds the output at the limit from just below it: within SATURATED of it counts
        self.saturation = 1 if v >= 1.0 - SATURATED and e > 0 else -1 if v <= SATURATED and e < 0 else 0
        return self.u

    def windows(self) -> Commutation:
        return self.schedule.windows(self.u)


@dataclass
class SpeedControlledRun:
    """The speed-controlled running test; its parameters are declared by ``pamrig.kinds.speed``.

    Rest with valve 1 energised (muscle 1 holds the shaft at its dead point, as the 5/2
    valve does at rest); ``start`` (commutation on, the controller's windows); reach: the
    controller runs until the measured speed has stayed within ``tolerance`` of the set
    speed for ``settle_s``; hold: ``hold_s`` more at the set speed; ``switch_off``
    (commutation off, valve 1 energised: muscle 1 pulls the shaft back) and the run-out.
    A set speed out of reach ends the reach early (see the module docstring); so does a
    motor that does not turn.
    """

    name: str
    pressure_bar: float
    spindle_pct: float
    setpoint_rpm: float
    rest_s: float = 0.2
    max_reach_s: float = 10.0
    hold_s: float = 3.0
    runout_s: float = 3.0
    #: the band around the set speed that counts as reached (relative)
    tolerance: float = 0.02
    #: the speed stays in the band this long before the hold begins [s]
    settle_s: float = 0.5
    kp: float = 1.4
    ti_s: float = 0.35
    schedule: WindowSchedule = field(default_factory=lambda: DEFAULT_SCHEDULE)
    #: out of reach when saturated and the means of two windows of ``steady_window_s``
    #: agree within ``steady_tolerance`` (:class:`SteadyDetector`)
    steady_tolerance: float = 0.005
    steady_window_s: float = 1.0
    #: the motor turns when faster than ``moving_rpm``; not turning for ``start_check_s``
    #: (after the start, or later) ends the run
    start_check_s: float = 1.5
    moving_rpm: float = 30.0

    protocol = "speed"
    rig = "motor-2v"

    def manual_settings(self) -> MotorManualSettings:
        return MotorManualSettings(configuration="running", pressure_bar=self.pressure_bar,
                                   spindle_pct=self.spindle_pct, beta_deg=0.0,
                                   displacement_deg=0.0, release_after_s=None)

    def controller(self) -> SpeedController:
        return SpeedController(self.setpoint_rpm, self.kp, self.ti_s, self.schedule)

    def run(self, s: Session) -> None:
        rig = s.rig
        if not isinstance(rig, SupportsCommutation) or "encoder" not in s.roles:
            s.fail(f"{self.name}: the speed-controlled running test needs the two-valve motor's encoder and "
                   f"commutation (motor-2v); this {s.rig.rig} rig streams {', '.join(s.roles) or 'nothing'}")
            return
        s.start()
        s.enter("rest")
        s.set_output("valve_1", True, detail="valve_1 on: muscle 1 holds the shaft")
        s.read_for(self.rest_s, until=lambda: s.stop_requested)
        if not s.stop_requested:
            loop = _Loop(self, s, rig)
            loop.switch_on()
            if loop.reach() and not s.stop_requested:
                s.enter("hold")
                loop.hold()
        if s.stop_requested:
            s.event("stop", "stop requested by the operator")
        switch_off(s, rig)
        s.enter("run-out")
        s.read_runout(self.runout_s)
        s.rig.outputs.safe_state()
        s.event("output", "safe state: both valves off")


def switch_off(s: Session, rig: SupportsCommutation) -> None:
    """Commutation off, then valve 1 energised: muscle 1 pulls the shaft back (the run-out)."""
    rig.commutate(False)
    s.set_output("valve_1", True, kind="switch_off", detail="commutation off, valve_1 on")


class _Loop:
    """The controller in the loop of one run: measure, update, set the windows, each block."""

    def __init__(self, run: SpeedControlledRun, s: Session, rig: SupportsCommutation):
        self.run, self.s, self.rig = run, s, rig
        self.ctl = run.controller()
        self.ctl.update(0.0, 0.0)
        self.speed = TurnSpeed(s.rate)
        self.dt_s = s.block_samples / s.rate
        self.highest_rpm = self.last_rpm = 0.0
        self.still_s = 0.0                 # how long the motor has not turned
        # at rest: the strongest windows, to start, until the motor first turns faster than
        # moving_rpm (step): a low set speed's output at rest (u = u_ff + K, K small) may be
        # windows too weak to start it from its rest angle
        self.windows = self.ctl.schedule.windows(1.0)

    def switch_on(self) -> None:
        self.rig.set_commutation(self.windows)
        self.rig.commutate(True)
        self.s.event("start", f"commutation on, set speed {self.run.setpoint_rpm:g} rpm")
        self.s.enter("reach")

    def step(self) -> float:
        """One block: read, measure, update the controller, send its windows; the speed [rpm]."""
        block = self.s.read()
        n = self.speed.add(self.s.physical(block, "encoder"))
        n = self.last_rpm = 0.0 if n is None else n
        self.highest_rpm = max(self.highest_rpm, n)
        self.still_s = self.still_s + self.dt_s if abs(n) < self.run.moving_rpm else 0.0
        self.ctl.update(n, self.dt_s)
        # until the motor has first turned, the strongest windows (the start), whatever u is
        started = self.highest_rpm >= self.run.moving_rpm
        windows = self.ctl.windows() if started else self.ctl.schedule.windows(1.0)
        if windows.counts() != self.windows.counts():
            self.rig.set_commutation(windows)
            self.windows = windows
        self.s.event("control", f"n {n:.1f} rpm, u {self.ctl.u:.4f}")
        return n

    def blocks(self, duration_s: float) -> Iterator[float]:
        """The measured speed of each block for ``duration_s`` (stream time), until a stop
        request or a motor that does not turn (the run then fails)."""
        end = self.s.t_s + duration_s
        while self.s.t_s < end - 1e-9 and not self.s.stop_requested and self.s.failure is None:
            n = self.step()
            if self.still_s >= self.run.start_check_s:
                self.s.fail(self._not_turning())
                return
            yield n

    def reach(self) -> bool:
        """Run until the speed has settled in the band; False (the run failed) if it cannot."""
        r, s = self.run, self.s
        band = r.tolerance * r.setpoint_rpm
        inside = 0
        need = max(1, int(math.ceil(r.settle_s / self.dt_s - 1e-9)))
        detector = self._detector()
        for n in self.blocks(r.max_reach_s):
            inside = inside + 1 if abs(n - r.setpoint_rpm) <= band else 0
            if inside >= need:
                s.event("settled", f"within {100 * r.tolerance:g} % of {r.setpoint_rpm:g} rpm for {r.settle_s:g} s")
                return True
            if self.ctl.saturation == 0:
                detector = self._detector()
            elif detector.add(n) and detector.last is not None:
                s.fail(self._out_of_reach(float(np.mean(detector.last))))
                return False
        if not s.stop_requested and s.failure is None:
            s.fail(f"{r.name}: not within {100 * r.tolerance:g} % of {r.setpoint_rpm:g} rpm after "
                   f"{r.max_reach_s:g} s (the speed was {self.last_rpm:.0f} rpm, the highest {self.highest_rpm:.0f} rpm)")
        return False

    def hold(self) -> None:
        for _ in self.blocks(self.run.hold_s):
            pass

    def _detector(self) -> SteadyDetector:
        return SteadyDetector(self.dt_s, self.run.steady_tolerance, self.run.steady_window_s)

    def _where(self) -> str:
        return f"at {self.run.pressure_bar:g} bar and {self.run.spindle_pct:g} %"

    def _out_of_reach(self, steady_rpm: float) -> str:
        r = self.run
        if self.ctl.saturation > 0:
            return (f"{r.name}: {r.setpoint_rpm:g} rpm is out of reach {self._where()}: the highest speed reached "
                    f"was {self.highest_rpm:.0f} rpm")
        return (f"{r.name}: {r.setpoint_rpm:g} rpm is below what the weakest windows hold {self._where()}: "
                f"the motor stays at {steady_rpm:.0f} rpm")

    def _not_turning(self) -> str:
        r = self.run
        if self.highest_rpm < r.moving_rpm:
            why = " (the throttle is closed: sp0)" if r.spindle_pct == 0 else ""
            return (f"{r.name}: the motor did not start {self._where()}: {self.last_rpm:.0f} rpm "
                    f"{r.start_check_s:g} s after the start{why}")
        return (f"{r.name}: the motor stopped {self._where()} (below {r.moving_rpm:g} rpm for {r.start_check_s:g} s, "
                f"after {self.highest_rpm:.0f} rpm)")
