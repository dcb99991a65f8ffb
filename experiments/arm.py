"""The arm actuator's protocols: the published valve sequence, steps, tracking.

All of them run on the driver Protocols only: each block they read the angle and
both pressures and set the four valves (SV_i1, SV_o1, SV_i2, SV_o2).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from drivers.rigs import arm
from drivers.rigs.arm import MAX_ANGLE_DEG, MUSCLE_VALVES, VALVES, ArmManualSettings, characteristic_deg

from .base import Session

__all__ = ["VALVES", "MAX_ANGLE_DEG", "characteristic_deg", "inverse_characteristic_bar", "load_schedule",
           "ArmSequence", "ArmClosedLoop", "ThreePositionController", "PUBLISHED_SEQUENCE"]

#: the published run (docs/arm.md): t [s], valve, open?
PUBLISHED_SEQUENCE: tuple[tuple[float, str, bool], ...] = (
    (0.5, "SV_i1", True), (0.5, "SV_i2", True),
    (2.0, "SV_i1", False), (2.0, "SV_o1", True),
    (4.0, "SV_o1", False), (4.0, "SV_i1", True),
    (6.0, "SV_i2", False), (6.0, "SV_o2", True),
    (8.0, "SV_o2", False), (8.0, "SV_i2", True),
)


# ---------------------------------------------------------------- the static characteristic
def inverse_characteristic_bar(angle_deg: float) -> float:
    """``dp`` [bar] that holds ``angle_deg`` on the measured characteristic
    (:func:`drivers.rigs.arm.characteristic_deg`; Newton on the rising branch, |dp| < 6.8 bar)."""
    target = abs(angle_deg)
    step_deg = arm.characteristic_g(0.0)   # the step at dp = 0
    if target < step_deg:  # below the step: the smallest pressure difference
        return math.copysign(0.02 * target / step_deg, angle_deg)
    if target >= MAX_ANGLE_DEG:
        raise ValueError(f"{angle_deg} deg is beyond the arm's range (+-{MAX_ANGLE_DEG} deg)")
    x = 0.5
    for _ in range(50):
        step = (arm.characteristic_g(x) - target) / arm.characteristic_slope(x)
        x = min(max(x - step, 1e-6), arm.CHAR_MAX_DP_BAR)
        if abs(step) < 1e-10:
            break
    return math.copysign(x, angle_deg)


# ---------------------------------------------------------------- schedules
def load_schedule(path: str | Path) -> list[tuple[float, str, bool]]:
    """A valve schedule file: one line per command, ``t_s, valve, open|close`` (``#`` comments).

    Example (the first seconds of the published run)::

        # t_s, valve, action
        0.5, SV_i1, open
        0.5, SV_i2, open
        2.0, SV_i1, close
        2.0, SV_o1, open
    """
    rows = []
    for lineno, line in enumerate(Path(path).read_text(encoding="utf-8").splitlines(), 1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = [p.strip() for p in line.split(",")]
        where = f"{path}:{lineno}"
        if len(parts) != 3:
            raise ValueError(f"{where}: expected 't_s, valve, open|close', got {line!r}")
        try:
            t = float(parts[0])
        except ValueError:
            raise ValueError(f"{where}: time {parts[0]!r} is not a number") from None
        if not (math.isfinite(t) and t >= 0):
            raise ValueError(f"{where}: time {parts[0]} must be >= 0")
        if parts[1] not in VALVES:
            raise ValueError(f"{where}: valve {parts[1]!r}; allowed: {', '.join(VALVES)}")
        if parts[2] not in ("open", "close"):
            raise ValueError(f"{where}: action {parts[2]!r}; allowed: open, close")
        rows.append((t, parts[1], parts[2] == "open"))
    if not rows:
        raise ValueError(f"{path}: no valve commands")
    return sorted(rows, key=lambda r: r[0])


def _measure(s: Session, block) -> tuple[float, float, float]:
    """Angle [deg] and pressures [bar] of a block: the mean of its last samples."""
    tail = slice(-max(1, min(block.n, 3)), None)
    return (float(np.mean(s.physical(block, "angle")[tail])),
            float(np.mean(s.physical(block, "p1")[tail])),
            float(np.mean(s.physical(block, "p2")[tail])))


@dataclass
class ArmSequence:
    """Open-loop valve schedule (the published run by default); ends at ``duration_s``."""

    #: declared with its default and bounds by ``pamrig.kinds.arm_sequence``
    duration_s: float
    schedule: tuple[tuple[float, str, bool], ...] = PUBLISHED_SEQUENCE
    protocol = "arm-sequence"
    rig = "arm"

    def manual_settings(self) -> ArmManualSettings:
        return ArmManualSettings(pressure_bar=None)

    def run(self, s: Session) -> None:
        s.start()
        s.enter("sequence")
        pending = deque(self.schedule)
        while s.t_s < self.duration_s and not s.stop_requested:
            while pending and pending[0][0] <= s.t_s + 1e-9:
                t, valve, is_open = pending.popleft()
                s.set_output(valve, is_open, kind="valve", detail=f"{valve}={'open' if is_open else 'close'}")
            s.read()


# ---------------------------------------------------------------- closed loop
class Controller(Protocol):
    """Each block: the measured angle and pressures in, the four valve states out."""

    def reset(self) -> None: ...

    def update(self, dt_s: float, angle_deg: float, p1_bar: float, p2_bar: float,
               target_deg: float) -> dict[str, bool]: ...


@dataclass
class ThreePositionController:
    """Three-position control of both muscle pressures with a deadband, dead-time aware.

    The target angle becomes a pressure difference through the inverse static
    characteristic, split around ``mean_bar``: ``p1* = mean + dp/2``, ``p2* = mean - dp/2``.
    Each muscle is filled (inlet open), held (both closed) or vented (outlet open) on
    the *predicted* pressure error: the measured pressure plus what the valve commands
    still travelling through the lines (the last ``dead_time_s``) will add, from a simple
    rate model ``k sqrt(pressure drop)``. A slow integral on the angle error corrects
    the characteristic's mismatch. The valves switch only when the predicted error
    leaves the deadband, which bounds the switching rate.
    """

    name = "threeposition"
    mean_bar: float = 3.0
    supply_bar: float = 6.0
    deadband_bar: float = 0.025
    dead_time_s: float = 0.02
    #: filling and venting rates of a muscle, bar/s per sqrt(bar) of pressure drop (tuned on the sim)
    fill_k: float = 6.0
    vent_k: float = 6.5
    integral_bar_per_deg_s: float = 0.02
    integral_limit_bar: float = 0.5
    _history: deque = field(default_factory=deque, repr=False)
    _integral: float = 0.0
    _state: dict = field(default_factory=dict, repr=False)

    def reset(self) -> None:
        self._history.clear()
        self._integral = 0.0
        self._state = {v: False for v in VALVES}

    def _rate(self, p: float, inlet: bool, outlet: bool) -> float:
        r = 0.0
        if inlet:
            r += self.fill_k * math.sqrt(max(self.supply_bar - p, 0.0))
        if outlet:
            r -= self.vent_k * math.sqrt(max(p, 0.0))
        return r

    def update(self, dt_s, angle_deg, p1_bar, p2_bar, target_deg):
        if not self._state:
            self.reset()
        target = max(-MAX_ANGLE_DEG + 1.0, min(MAX_ANGLE_DEG - 1.0, target_deg))
        err = target - angle_deg
        if abs(err) < 3.0:   # integrate near the target only (no wind-up during a step)
            self._integral += self.integral_bar_per_deg_s * err * dt_s
            self._integral = max(-self.integral_limit_bar, min(self.integral_limit_bar, self._integral))
        dp = inverse_characteristic_bar(target) + self._integral
        targets = (self.mean_bar + dp / 2, self.mean_bar - dp / 2)
        # what the commands still in the lines will add before they show
        in_flight = [0.0, 0.0]
        pressures = (p1_bar, p2_bar)
        for (d_t, cmd) in self._history:
            for k, (inlet, outlet) in enumerate(MUSCLE_VALVES):
                in_flight[k] += self._rate(pressures[k], cmd[inlet], cmd[outlet]) * d_t
        new = {}
        for k, ((inlet, outlet), p) in enumerate(zip(MUSCLE_VALVES, pressures)):
            e = targets[k] - (p + in_flight[k])
            if e > self.deadband_bar:
                new[inlet], new[outlet] = True, False
            elif e < -self.deadband_bar:
                new[inlet], new[outlet] = False, True
            else:
                new[inlet], new[outlet] = False, False
        self._history.append((dt_s, dict(new)))
        total = sum(d for d, _ in self._history)
        while self._history and total - self._history[0][0] >= self.dead_time_s - 1e-12:
            total -= self._history.popleft()[0]
        self._state = new
        return new


def _default_controller() -> Controller:
    from .arm_control import make_controller
    return make_controller()


@dataclass
class ArmClosedLoop:
    """Closed-loop position control: a step (``kind="step"``) or a sine (``kind="sine"``).

    ``pre_s`` with target 0 (both muscles brought to the mean pressure), then the
    target: a step to ``target_deg`` held for ``hold_s``, or ``target_deg sin(2 pi t / period_s)``.
    The controller is any :class:`Controller` (``experiments.arm_control.CONTROLLERS`` names them).
    """

    kind: str
    target_deg: float
    #: the durations, declared once with their defaults and bounds by the kinds
    #: (``pamrig.kinds.arm_step``, ``arm_sine``), which build this protocol; a step has no period
    pre_s: float
    hold_s: float
    period_s: float | None = None
    #: the default is :class:`experiments.arm_control.PredictiveController`
    controller: Controller = field(default_factory=_default_controller)

    rig = "arm"

    def __post_init__(self) -> None:
        if self.kind == "sine" and not (self.period_s is not None and self.period_s > 0):
            raise ValueError(f"a sine needs its period; got period_s = {self.period_s!r}")

    @property
    def protocol(self) -> str:
        return f"arm-{self.kind}"

    def manual_settings(self) -> ArmManualSettings:
        return ArmManualSettings(pressure_bar=None)

    def target_at(self, t_s: float) -> float:
        if t_s < self.pre_s:
            return 0.0
        if self.kind == "step":
            return self.target_deg
        assert self.period_s is not None   # checked in __post_init__
        return self.target_deg * math.sin(2 * math.pi * (t_s - self.pre_s) / self.period_s)

    def run(self, s: Session) -> None:
        s.start()
        s.enter("settle")
        self.controller.reset()
        state = {v: False for v in VALVES}
        dt = s.block_samples / s.rate
        stepped = False
        end = self.pre_s + self.hold_s
        block = s.read()
        while s.t_s < end and not s.stop_requested:
            if not stepped and s.t_s >= self.pre_s:
                stepped = True
                s.enter("step" if self.kind == "step" else "track")
                s.event("target", f"{self.target_deg:g}")
            angle, p1, p2 = _measure(s, block)
            cmd = self.controller.update(dt, angle, p1, p2, self.target_at(s.t_s))
            for v in VALVES:
                if cmd[v] != state[v]:
                    s.set_output(v, cmd[v], kind="valve", detail=f"{v}={'open' if cmd[v] else 'close'}")
                    state[v] = cmd[v]
            block = s.read()
