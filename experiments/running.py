"""The running test: start, acceleration, steady state, switch-off and run-out.

Sections as the lab runs them (docs/cli.md "Running experiments"): rest with the
optocoupler supply off; ``start`` (supply on) and acceleration (section I) until
the speed is steady or a time limit passes; a steady recording window (section
II); ``switch_off`` (supply off: the valve falls back, muscle 1 pulls the shaft
back) and the run-out (section III). A stop request (first Ctrl-C) skips ahead to
the switch-off, so the run-out is still recorded; one during the run-out ends it once it
holds its figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drivers.errors import WiringError
from drivers.protocols import SupportsCommutation
from drivers.rigs.motor import BETA_DEG_PER_SETTING, MotorManualSettings
from drivers.rigs.motor2v import Commutation

from .base import Session, SteadyDetector

__all__ = ["RunningTest", "BETA_DEG_PER_SETTING"]



@dataclass
class RunningTest:
    """The running test's protocol; its parameters, their defaults and bounds are declared
    once, by ``pamrig.kinds.running``."""

    pressure_bar: float
    setting: float
    spindle_pct: float
    rest_s: float
    max_accel_s: float
    steady_s: float
    runout_s: float
    #: steady when the means of the last two windows of ``steady_window_s`` (at least three
    #: turns each) agree within this fraction (:class:`SteadyDetector`)
    steady_tolerance: float = 0.01
    steady_window_s: float = 0.5
    #: the motor has started when it turns faster than ``moving_rpm`` this long after the start
    start_check_s: float = 1.5
    moving_rpm: float = 30.0
    #: the two-valve motor's fill windows (None: the 5/2 motor, its half-disc commutates)
    commutation: Commutation | None = None

    protocol = "running"

    @property
    def rig(self) -> str:
        return "motor" if self.commutation is None else "motor-2v"

    @property
    def beta_deg(self) -> float:
        return self.setting * BETA_DEG_PER_SETTING

    def manual_settings(self) -> MotorManualSettings:
        return MotorManualSettings(configuration="running", pressure_bar=self.pressure_bar,
                                   spindle_pct=self.spindle_pct, beta_deg=self.beta_deg,
                                   displacement_deg=0.0, release_after_s=None)

    def run(self, s: Session) -> None:
        s.start()
        s.enter("rest")
        if self.commutation is not None:   # as the de-energised 5/2 valve: muscle 1 holds the shaft
            s.set_output("valve_1", True, detail="valve 1 on: muscle 1 holds the shaft")
        s.read_for(self.rest_s, until=lambda: s.stop_requested)
        if not s.stop_requested:
            self._start(s)
            s.enter("acceleration")
            detector = SteadyDetector(s.block_samples / s.rate, self.steady_tolerance, self.steady_window_s,
                                      min_rpm=self.moving_rpm)
            t_start = s.t_s
            moving = False
            while not s.stop_requested:
                block = s.read()
                if detector.add(float(np.mean(s.tacho_rpm(block)))) and detector.last is not None:
                    s.event("steady", f"mean {np.mean(detector.last):.1f} rpm")
                    break
                elapsed = s.t_s - t_start
                recent = float(np.mean(detector.means[-3:]))
                moving = moving or recent > self.moving_rpm
                if not moving and elapsed >= self.start_check_s:
                    s.fail(self._not_started(recent, elapsed))
                    break
                if elapsed >= self.max_accel_s:
                    s.event("steady_timeout", f"not steady after {self.max_accel_s:g} s")
                    last = detector.last
                    spread = "" if last is None else (f" (the last two window means, {last[0]:.1f} and "
                                                      f"{last[1]:.1f} rpm, differ by more than "
                                                      f"{100 * self.steady_tolerance:g} %)")
                    s.fail(f"no steady state within {self.max_accel_s:g} s{spread}")
                    break
            if not s.stop_requested and s.failure is None:
                s.enter("steady")
                s.read_for(self.steady_s, until=lambda: s.stop_requested)
        if s.stop_requested:
            s.event("stop", "stop requested by the operator")
        self._switch_off(s)
        s.enter("run-out")
        s.read_runout(self.runout_s)
        if self.commutation is not None:
            s.rig.outputs.safe_state()
            s.event("output", "safe state: both valves off")

    def _commutating_rig(self, s: Session) -> SupportsCommutation:
        rig = s.rig
        if not isinstance(rig, SupportsCommutation):
            raise WiringError(f"the {rig.backend} backend's {rig.rig} does not commutate from an encoder; "
                              f"the fill windows need the two-valve motor (motor-2v)")
        return rig

    def _start(self, s: Session) -> None:
        """The 5/2 motor: optocoupler supply on; motor-2v: the windows loaded, commutation on."""
        if self.commutation is None:
            s.set_output("optocoupler_supply", True, kind="start", detail="optocoupler supply on")
            return
        rig = self._commutating_rig(s)
        rig.set_commutation(self.commutation)
        rig.commutate(True)
        c = self.commutation
        s.event("start", f"commutation on: muscle 1 {c.on_1_deg:g}-{c.off_1_deg:g} deg, "
                         f"muscle 2 {c.on_2_deg:g}-{c.off_2_deg:g} deg")

    def _switch_off(self, s: Session) -> None:
        """The 5/2 motor: supply off (the valve falls back, muscle 1 on supply); motor-2v:
        commutation off and valve 1 on, so muscle 1 pulls the shaft back as on the 5/2 motor."""
        if self.commutation is None:
            s.set_output("optocoupler_supply", False, kind="switch_off", detail="optocoupler supply off")
            return
        self._commutating_rig(s).commutate(False)
        s.set_output("valve_1", True, kind="switch_off", detail="commutation off, valve 1 on")

    def _not_started(self, speed_rpm: float, elapsed_s: float) -> str:
        if speed_rpm < -self.moving_rpm:
            return (f"the shaft turned backwards (negative speed: {speed_rpm:.0f} rpm {elapsed_s:.1f} s after the "
                    f"start): check the half-disc and the valve wiring")
        why = " (the throttle is closed: sp0)" if self.spindle_pct == 0 else ""
        return f"the motor did not start: {speed_rpm:.0f} rpm {elapsed_s:.1f} s after the supply went on{why}"
