"""The vibration test: one muscle as an air spring, the shaft alone, a ring-down.

The operator removes muscle 2 and the flywheel, turns the shaft by the initial
displacement and lets go. The protocol arms a trigger on the speed signal, keeps a
pre-trigger buffer while it waits (not recorded), and records from
``pre_trigger_s`` before the trigger to ``ringdown_s`` after it.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from drivers.rigs.motor import RINGDOWN_FIGURES_S, MotorManualSettings

from .base import Block, Session


@dataclass
class VibrationTest:
    """The vibration test's protocol; its parameters, their defaults and bounds are declared
    once, by ``pamrig.kinds.vibration``."""

    pressure_bar: float
    displacement_deg: float
    pre_trigger_s: float
    ringdown_s: float
    #: how long to wait for the operator to let go
    wait_s: float
    trigger_rpm: float
    #: the simulated operator lets go this long after the trigger is armed
    release_after_s: float
    #: the two-valve motor (motor-2v): valve 1 energised puts muscle 1 on supply
    two_valves: bool = False

    protocol = "vibration"

    @property
    def rig(self) -> str:
        return "motor-2v" if self.two_valves else "motor"

    def manual_settings(self) -> MotorManualSettings:
        return MotorManualSettings(configuration="vibration", pressure_bar=self.pressure_bar, spindle_pct=100.0,
                                   beta_deg=0.0, displacement_deg=self.displacement_deg,
                                   release_after_s=self.release_after_s)

    def run(self, s: Session) -> None:
        s.start()
        if self.two_valves:
            s.set_output("valve_1", True, detail="valve 1 on: muscle 1 on supply")
        s.phase = "armed"
        keep = max(1, int(np.ceil(self.pre_trigger_s * s.rate / s.block_samples)) + 1)
        pre: deque[Block] = deque(maxlen=keep)
        waited_until = s.samples + int(round(self.wait_s * s.rate))
        trigger_sample = None
        while s.samples < waited_until and not s.stop_requested:
            block = s.read(record=False)
            pre.append(block.copy())
            speed = np.abs(s.tacho_rpm(block))
            above = np.flatnonzero(speed > self.trigger_rpm)
            if above.size:
                trigger_sample = block.first_sample + int(above[0])
                break
        if trigger_sample is None:
            # record what there is, so the file says what happened
            for b in pre:
                s.record(b)
            reason = "stop requested" if s.stop_requested else f"no release within {self.wait_s:g} s"
            s.event("no_trigger", reason)
            if not s.stop_requested:
                s.fail(f"no release within {self.wait_s:g} s: the speed never passed "
                       f"{self.trigger_rpm:g} rpm (was the shaft let go?)")
            return
        first = trigger_sample - int(round(self.pre_trigger_s * s.rate))
        for b in pre:
            if b.first_sample + b.n > first:
                s.record(b)
        s.event("armed", f"trigger at {self.trigger_rpm:g} rpm", t_s=0.0)
        s.event("trigger", f"|speed| > {self.trigger_rpm:g} rpm",
                t_s=(trigger_sample - s.record_origin) / s.rate)
        s.enter("ring-down")
        end = trigger_sample + int(round(self.ringdown_s * s.rate))
        # a stop requested during the ring-down ends it once it holds its figures, not before
        whole = trigger_sample + int(round(min(self.ringdown_s, RINGDOWN_FIGURES_S) * s.rate))
        while s.samples < end and not (s.stop_requested and (s.stop_phase != "ring-down" or s.samples >= whole)):
            s.read()
