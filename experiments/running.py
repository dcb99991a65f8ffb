"""The running test: start, acceleration, steady state, switch-off and run-out.

Sections as the lab runs them (docs/cli.md "Running experiments"): rest with the
optocoupler supply off; ``start`` (supply on) and acceleration (section I) until
the speed is steady or a time limit passes; a steady recording window (section
II); ``switch_off`` (supply off: the valve falls back, muscle 1 pulls the shaft
back) and the run-out (section III). A stop request (first Ctrl-C) skips ahead to
the switch-off, so the run-out is still recorded.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from drivers.rigs.motor import BETA_DEG_PER_SETTING, MotorManualSettings

from .base import Session, steady

__all__ = ["RunningTest", "BETA_DEG_PER_SETTING"]



@dataclass
class RunningTest:
    """The running test's protocol; its parameters are declared by ``pamrig.kinds.running``."""

    pressure_bar: float
    setting: float
    spindle_pct: float
    rest_s: float = 0.2
    max_accel_s: float = 5.0
    steady_s: float = 2.0
    runout_s: float = 3.0
    #: steady when the block means of the last ``steady_window_s`` agree within this fraction
    steady_tolerance: float = 0.01
    steady_window_s: float = 0.5

    protocol = "running"
    rig = "motor"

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
        s.read_for(self.rest_s, until=lambda: s.stop_requested)
        if not s.stop_requested:
            s.set_output("optocoupler_supply", True, kind="start", detail="optocoupler supply on")
            s.enter("acceleration")
            window = max(2, int(round(self.steady_window_s / (s.block_samples / s.rate))))
            means: deque[float] = deque(maxlen=window)
            t_start = s.t_s
            while not s.stop_requested:
                block = s.read()
                speed = s.tacho_rpm(block)
                means.append(float(np.mean(speed)))
                if len(means) == window and steady(list(means), self.steady_tolerance):
                    s.event("steady", f"mean {np.mean(means):.1f} rpm")
                    break
                if s.t_s - t_start >= self.max_accel_s:
                    s.event("steady_timeout", f"not steady after {self.max_accel_s:g} s")
                    break
            if not s.stop_requested:
                s.enter("steady")
                s.read_for(self.steady_s, until=lambda: s.stop_requested)
        if s.stop_requested:
            s.event("stop", "stop requested by the operator")
        s.set_output("optocoupler_supply", False, kind="switch_off", detail="optocoupler supply off")
        s.enter("run-out")
        s.read_for(self.runout_s)
