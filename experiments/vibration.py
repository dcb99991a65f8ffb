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

from drivers.rigs.motor import (
    MIN_DISPLACEMENT_DEG,
    RINGDOWN_FIGURES_S,
    VIBRATION_PRESSURES_BAR,
    MotorManualSettings,
)

from .base import Block, Session

#: a release smaller than this may be too small to pass the trigger on a rig with more friction
#: than the simulated one (at 5 bar a 16 deg release passes the 20 rpm trigger six times over) [deg]
SMALL_RELEASE_DEG = 2 * MIN_DISPLACEMENT_DEG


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

    def _wait_for_release(self, s: Session) -> tuple[int | None, deque[Block], float]:
        """Read until the speed's magnitude passes the trigger, or ``wait_s``: the trigger's
        sample (None: none), the blocks kept before it, and the fastest reading [rpm]."""
        keep = max(1, int(np.ceil(self.pre_trigger_s * s.rate / s.block_samples)) + 1)
        pre: deque[Block] = deque(maxlen=keep)
        waited_until = s.samples + int(round(self.wait_s * s.rate))
        fastest = 0.0
        while s.samples < waited_until and not s.stop_requested:
            block = s.read(record=False)
            pre.append(block.copy())
            speed = np.abs(s.tacho_rpm(block))
            fastest = max(fastest, float(speed.max(initial=0.0)))
            above = np.flatnonzero(speed > self.trigger_rpm)
            if above.size:
                return block.first_sample + int(above[0]), pre, fastest
        return None, pre, fastest

    def _no_release(self, fastest_rpm: float) -> str:
        """Why the wait ended without a trigger: what was seen, and what may be the cause."""
        seen = (f"no release within {self.wait_s:g} s: the speed never passed the {self.trigger_rpm:g} rpm "
                f"trigger (its fastest reading: {fastest_rpm:.1f} rpm)")
        low, _ = VIBRATION_PRESSURES_BAR
        if self.pressure_bar < low:
            return (f"{seen}; was the shaft let go? Below {low:g} bar the muscle may not turn it back "
                    f"against its friction, or a {self.displacement_deg:g} deg release swing too little to be seen")
        if self.displacement_deg < SMALL_RELEASE_DEG:
            return (f"{seen}; was the shaft let go? A {self.displacement_deg:g} deg release may also swing too "
                    f"little to be seen")
        return f"{seen}: was the shaft let go?"

    def manual_settings(self) -> MotorManualSettings:
        return MotorManualSettings(configuration="vibration", pressure_bar=self.pressure_bar, spindle_pct=100.0,
                                   beta_deg=0.0, displacement_deg=self.displacement_deg,
                                   release_after_s=self.release_after_s)

    def run(self, s: Session) -> None:
        s.start()
        if self.two_valves:
            s.set_output("valve_1", True, detail="valve 1 on: muscle 1 on supply")
        s.phase = "armed"
        trigger_sample, pre, fastest = self._wait_for_release(s)
        if trigger_sample is None:
            # record what there is, so the file says what happened
            for b in pre:
                s.record(b)
            reason = "stop requested" if s.stop_requested else f"no release within {self.wait_s:g} s"
            s.event("no_trigger", reason)
            if not s.stop_requested:
                s.fail(self._no_release(fastest))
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
