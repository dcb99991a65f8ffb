"""A predictive controller for the arm's four on/off valves: tracks and holds without chatter.

The three-position controller (:class:`experiments.arm.ThreePositionController`) keeps a
25 mbar deadband on each muscle pressure; one valve pulse (a block, 5 ms) moves a muscle
by about 40 mbar, more than the band is wide, and the pressure noise makes it fire again
and again while the arm is on target: 25-70 switches a second over a held step.

:class:`PredictiveController` decides on the *angle the arm will settle at* instead:

1. **Its own model of the arm** (:class:`ArmValveModel`, every value with unit, bounds
   and provenance; nothing is read from the rig): each valve a nozzle, the muscle's
   effective volume a table over the pressure, the lines' dead time, the arm's lag and
   the lab's static characteristic.
2. **A pressure observer**: the model integrates the commands that have reached the
   muscles; the measured pressure corrects it (a small gain while a muscle is closed, so
   the held pressure is averaged over many blocks; a large one while it flows).
3. **Prediction through the dead time**: the commands still travelling through the
   lines are integrated ahead, so the controller knows the pressures at the moment its
   next command will act (fill and vent at their own rates: the asymmetry is in the model).
4. **A receding-horizon choice over the valve states**: each block, for each of the nine
   states (each muscle filling, closed or venting; never inlet and outlet together), the
   model predicts the pressures one block after the command acts and the arm's settling
   angle there; the cost is the squared angle error (against the target, led by the dead
   time and the arm's lag when the target moves), a price for each valve opened (it also
   has to close again), and a penalty when the mean pressure leaves its band. The cheapest
   state is sent. A valve stays open at least ``min_open_s`` and closed at least
   ``min_closed_s`` before it reopens.
5. **A hold band with hysteresis** for a target that does not move: once no valve state
   improves the predicted angle, or its error is within ``hold_enter_deg``, all valves
   close and stay closed until the predicted error leaves ``hold_leave_deg`` (or the mean
   pressure leaves its band). A held arm on tight valves switches nothing.
6. **An output-bias observer**: the measured angle minus the model's (lagged) angle,
   filtered over ``bias_time_s``, corrects the characteristic's mismatch on a real arm.

It sees only the measured angle and pressures (the driver Protocols), like the
three-position controller; both satisfy :class:`experiments.arm.Controller`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.rigs import MAX_PRESSURE_BAR
from drivers.rigs.arm import MUSCLE_VALVES

from .arm import MAX_ANGLE_DEG, VALVES, ThreePositionController, characteristic_deg
from .base import MemorySink, Session

#: muscle modes: vent, closed, fill
VENT, CLOSED, FILL = -1, 0, 1
#: the block length the observer gains are given for [s]
OBSERVER_BLOCK_S = 0.005
#: the nine valve states the controller chooses among: (mode of muscle 1, mode of muscle 2)
STATES = tuple((m1, m2) for m1 in (FILL, CLOSED, VENT) for m2 in (FILL, CLOSED, VENT))

#: the controller's model of the arm: name -> (unit, lower bound, upper bound, provenance)
MODEL_PARAMETERS: dict[str, tuple[str, float, float, str]] = {
    "supply_bar": ("bar (relative)", 0.5, MAX_PRESSURE_BAR, "chosen: the arm's supply regulator setting"),
    "ambient_bar": ("bar (absolute)", 0.8, 1.1, "standard atmosphere"),
    "conductance_m3_per_s_sqrt_pa": ("m^3/s/sqrt(Pa)", 1e-8, 1e-4,
                                     "datasheet class: C_a A_v of a 2/2 solenoid valve with a 2 mm "
                                     "orifice (C_d 0.6, air at 1.2 kg/m^3)"),
    "laminar_bar": ("bar", 1e-4, 0.1, "chosen: the nozzle flow is linear below this pressure drop"),
    "dead_time_s": ("s", 0.0, 0.2, "chosen: the transport delay of the valve block's lines (order of "
                                   "the published plots); measure it on the rig"),
    "tau_arm_s": ("s", 0.001, 1.0, "chosen: the arm follows the static characteristic with this lag"),
    "smooth_bar": ("bar", 1e-4, 0.2, "chosen: the characteristic's 0.97 deg step at dp = 0 ramped over "
                                     "this pressure difference"),
}

#: effective muscle volume ``V + P dV/dP`` [m^3] against the relative pressure [bar], the
#: slope of a fill curve (fitted: inlet opened on an empty muscle of the lab's class, a
#: 200 mm McKibben muscle of 20 mm diameter under a 300 N pretension; measured on the
#: simulated rig's default muscle): stiff while the load keeps it stretched, largest where
#: it starts to contract, constant once it is fully contracted.
DEFAULT_VOLUME_TABLE: tuple[tuple[float, float], ...] = (
    (0.0, 63e-6), (1.1, 63e-6), (1.2, 334e-6), (1.4, 279e-6), (1.6, 244e-6), (1.8, 222e-6),
    (2.0, 207e-6), (2.5, 184e-6), (3.0, 173e-6), (3.5, 166e-6), (4.0, 162e-6), (4.3, 142e-6),
    (8.0, 142e-6),
)


@dataclass(frozen=True)
class ArmValveModel:
    """The controller's own model of the arm (nominal values; see :data:`MODEL_PARAMETERS`).

    Pressures are relative [bar]. A valve is a nozzle ``Q = C sqrt(dp)`` (linear below
    ``laminar_bar``); a muscle's pressure changes as ``p' = P_a (Q_in - Q_out) / V_e(p)``
    with ``V_e`` from :data:`DEFAULT_VOLUME_TABLE` (the published pressure equation with
    the volume change folded into an effective volume).
    """

    supply_bar: float = 6.0
    ambient_bar: float = 1.01325
    conductance_m3_per_s_sqrt_pa: float = 2.42e-6
    laminar_bar: float = 0.01
    dead_time_s: float = 0.02
    tau_arm_s: float = 0.05
    smooth_bar: float = 0.02
    volume_table: tuple[tuple[float, float], ...] = DEFAULT_VOLUME_TABLE

    def __post_init__(self) -> None:
        for key, (unit, lo, hi, _why) in MODEL_PARAMETERS.items():
            v = getattr(self, key)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"arm controller model: {key} = {v!r} {unit}; allowed {lo:g} to {hi:g}")
        ps = [p for p, _ in self.volume_table]
        if len(ps) < 2 or ps != sorted(ps) or any(v <= 0 for _, v in self.volume_table):
            raise ValueError("arm controller model: volume_table needs rising pressures and positive volumes")

    def volume_m3(self, p_bar: float) -> float:
        """Effective volume at ``p_bar`` (linear in the table, constant beyond its ends)."""
        table = self.volume_table
        if p_bar <= table[0][0]:
            return table[0][1]
        for (p0, v0), (p1, v1) in zip(table, table[1:]):
            if p_bar <= p1:
                return v0 + (v1 - v0) * (p_bar - p0) / (p1 - p0)
        return table[-1][1]

    def _flow(self, drop_bar: float) -> float:
        """Nozzle flow [m^3/s at ambient] for a pressure drop [bar]."""
        if drop_bar <= 0.0:
            return 0.0
        c = self.conductance_m3_per_s_sqrt_pa
        if drop_bar < self.laminar_bar:
            return c * math.sqrt(self.laminar_bar * 1e5) * drop_bar / self.laminar_bar
        return c * math.sqrt(drop_bar * 1e5)

    def rate_bar_s(self, p_bar: float, mode: int) -> float:
        """``p'`` [bar/s] of a muscle at ``p_bar`` filling (+1), closed (0) or venting (-1)."""
        if mode == CLOSED:
            return 0.0
        q = self._flow(self.supply_bar - p_bar) if mode == FILL else -self._flow(p_bar)
        return self.ambient_bar * q / self.volume_m3(p_bar)

    def advance(self, p_bar: float, mode: int, duration_s: float) -> float:
        """The pressure after ``duration_s`` in ``mode`` (midpoint rule, steps of at most 2.5 ms)."""
        if mode == CLOSED or duration_s <= 0.0:
            return p_bar
        n = max(1, int(math.ceil(duration_s / 0.0025 - 1e-9)))
        h = duration_s / n
        for _ in range(n):
            mid = p_bar + 0.5 * h * self.rate_bar_s(p_bar, mode)
            p_bar += h * self.rate_bar_s(mid, mode)
        return min(max(p_bar, 0.0), self.supply_bar)

    def angle_deg(self, dp_bar: float) -> float:
        """The settling angle for ``dp = p1 - p2``: the lab's characteristic, odd, its step at 0
        ramped over ``smooth_bar``."""
        a = characteristic_deg(dp_bar)
        x = abs(dp_bar)
        return a * x / self.smooth_bar if x < self.smooth_bar else a


#: the valves that turn the arm the other way (raising p1 - p2: SV_i1, SV_o2; lowering it: SV_o1, SV_i2)
_OPPOSITE = {"SV_i1": ("SV_o1", "SV_i2"), "SV_o2": ("SV_o1", "SV_i2"),
             "SV_o1": ("SV_i1", "SV_o2"), "SV_i2": ("SV_i1", "SV_o2")}


def _valves(state: tuple[int, int]) -> dict[str, bool]:
    """Which valves a state opens: each muscle's inlet to fill it, its outlet to vent it."""
    out = {}
    for (inlet, outlet), mode in zip(MUSCLE_VALVES, state):
        out[inlet], out[outlet] = mode == FILL, mode == VENT
    return out


@dataclass
class PredictiveController:
    """Receding-horizon choice over the valve states with a hold band (module docstring).

    Tuning values are chosen on the simulated rig (``benchmarks/control.py``) and are
    in degrees, bar and seconds.
    """

    name = "predictive"

    model: ArmValveModel = field(default_factory=ArmValveModel)
    #: chosen: the muscles' mean pressure, midway in the supply so either can fill or vent
    mean_bar: float = 3.0
    #: chosen: the mean pressure may wander this far before the controller spends air on it
    mean_band_bar: float = 0.3
    #: cost of a mean pressure outside its band, deg^2 per bar^2
    mean_weight_deg2_per_bar2: float = 20.0
    #: chosen: price of opening a valve (it has to close again), deg^2
    switch_cost_deg2: float = 0.1
    #: chosen: a held target is good enough within this predicted error
    hold_enter_deg: float = 0.2
    #: chosen: a held target is corrected again when the predicted error leaves this band
    hold_leave_deg: float = 0.5
    #: chosen: a valve stays closed at least this long before it reopens
    min_closed_s: float = 0.015
    #: chosen: a valve stays open at least this long (one 5 ms block of the default set-up;
    #: with shorter blocks the pulses would get smaller and more frequent)
    min_open_s: float = 0.005
    #: chosen: the arm is not driven the other way sooner than this after a pulse (the
    #: lines' dead time and the observer need it to see the pulse's effect)
    reverse_after_s: float = 0.04
    #: observer gains: the measurement's weight per 5 ms block while a muscle flows / is closed
    observer_gain_flowing: float = 0.4
    observer_gain_closed: float = 0.1
    #: chosen: the angle-bias observer's time constant
    bias_time_s: float = 0.5
    bias_limit_deg: float = 3.0
    #: a target that moves faster than this is a step: no lead for it
    step_rate_deg_s: float = 150.0

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self._t = 0.0
        self._p: list[float] | None = None        # observed pressures now [bar]
        self._commands: list[tuple[float, tuple[int, int]]] = [(-1.0, (CLOSED, CLOSED))]
        self._closed_at = {v: -1.0 for v in VALVES}
        self._opened_at = [-1.0, -1.0]     # when each muscle's open valve opened
        self._last_target: float | None = None
        self._holding = False
        self._bias = 0.0
        self._model_angle: float | None = None
        self._state = (CLOSED, CLOSED)

    # -- the commands in the lines
    def _propagate(self, p: list[float], t0: float, t1: float) -> list[float]:
        """Model the pressures from ``t0`` to ``t1`` under the commands that act then (each
        command acts ``dead_time_s`` after it was sent)."""
        td = self.model.dead_time_s
        acting = [(t + td, s) for t, s in self._commands]
        p = list(p)
        a = t0
        while a < t1 - 1e-12:
            state = acting[0][1]
            b = t1
            for t_act, s in acting:
                if t_act <= a + 1e-9:
                    state = s
                elif t_act < b:
                    b = t_act
                    break
            for k in (0, 1):
                p[k] = self.model.advance(p[k], state[k], b - a)
            a = b
        return p

    def _acting_modes(self, t0: float, t1: float) -> tuple[bool, bool]:
        """Whether each muscle had a valve open at some time in ``[t0, t1]``."""
        td = self.model.dead_time_s
        flowing = [False, False]
        for i, (t, s) in enumerate(self._commands):
            start = t + td
            end = self._commands[i + 1][0] + td if i + 1 < len(self._commands) else math.inf
            if start < t1 and end > t0:
                for k in (0, 1):
                    flowing[k] = flowing[k] or s[k] != CLOSED
        return flowing[0], flowing[1]

    # -- one block
    def update(self, dt_s, angle_deg, p1_bar, p2_bar, target_deg):
        m = self.model
        now = self._t
        p = self._observe(dt_s, (p1_bar, p2_bar), now)
        self._track_bias(dt_s, angle_deg, p)
        aim, rate = self._aim(dt_s, target_deg)
        # the pressures when the command sent now starts to act, and one block later
        p_act = self._propagate(p, now, now + m.dead_time_s)
        costs = self._costs(p_act, aim, dt_s)
        best = self._choose(costs, p_act, aim, rate, now)
        best = self._keep_young_pulses(best, now)
        self._send(best, now)
        self._t = now + dt_s
        return _valves(best)

    def _observe(self, dt_s: float, measured: tuple[float, float], now: float) -> list[float]:
        """The muscles' pressures: the model's prediction over the block pulled toward the measurement."""
        if self._p is None:
            self._p = list(measured)
            return self._p
        p = self._p
        prev = now - dt_s
        predicted = self._propagate(p, prev, now)
        flowing = self._acting_modes(prev, now)
        for k in (0, 1):
            gain = self.observer_gain_flowing if flowing[k] else self.observer_gain_closed
            gain = 1.0 - (1.0 - gain) ** (dt_s / OBSERVER_BLOCK_S)   # the same per second at any block
            p[k] = predicted[k] + gain * (measured[k] - predicted[k])
        return p

    def _track_bias(self, dt_s: float, angle_deg: float, p: list[float]) -> None:
        """The output bias: the measured angle against the model's lagged angle."""
        m = self.model
        settle_now = m.angle_deg(p[0] - p[1])
        if self._model_angle is None:
            self._model_angle = angle_deg
        self._model_angle = settle_now + (self._model_angle - settle_now) * math.exp(-dt_s / m.tau_arm_s)
        self._bias += dt_s / self.bias_time_s * ((angle_deg - self._model_angle) - self._bias)
        self._bias = max(-self.bias_limit_deg, min(self.bias_limit_deg, self._bias))

    def _aim(self, dt_s: float, target_deg: float) -> tuple[float, float]:
        """Where to aim (the target, led by how fast it moves, over the loop's lags) and that rate."""
        m = self.model
        target = max(-MAX_ANGLE_DEG + 1.0, min(MAX_ANGLE_DEG - 1.0, target_deg))
        rate = 0.0 if self._last_target is None else (target - self._last_target) / dt_s
        if abs(rate) > self.step_rate_deg_s:
            rate = 0.0
        self._last_target = target
        return target + rate * (m.dead_time_s + dt_s + m.tau_arm_s), rate

    def _costs(self, p_act, aim: float, dt_s: float) -> dict[tuple[int, int], float]:
        """Each valve state's cost one block after it acts: angle error, mean pressure, valves opened."""
        m = self.model
        costs: dict[tuple[int, int], float] = {}
        pulse = max(dt_s, self.min_open_s)    # a valve opened now stays open this long
        for state in STATES:
            q1, q2 = (m.advance(p_act[k], state[k], pulse if state[k] not in (CLOSED, self._state[k]) else dt_s)
                      for k in (0, 1))
            err = aim - (m.angle_deg(q1 - q2) + self._bias)
            mean_off = max(0.0, abs(0.5 * (q1 + q2) - self.mean_bar) - self.mean_band_bar)
            opened = sum(1 for v, is_open in _valves(state).items() if is_open and not self._is_open(v))
            costs[state] = (err * err + self.mean_weight_deg2_per_bar2 * mean_off * mean_off
                            + 2.0 * self.switch_cost_deg2 * opened)
        return costs

    def _choose(self, costs: dict[tuple[int, int], float], p_act, aim: float, rate: float, now: float) -> tuple[int, int]:
        """The cheapest allowed state, or holding (all closed) near a still target."""
        m = self.model
        closed = (CLOSED, CLOSED)
        hold_err = abs(aim - (m.angle_deg(p_act[0] - p_act[1]) + self._bias))
        mean_off_now = abs(0.5 * (p_act[0] + p_act[1]) - self.mean_bar) - self.mean_band_bar
        # the best state regardless of the dwell time: closed means nothing would help
        unconstrained = min(costs, key=lambda s: costs[s])
        best = min((s for s in costs if self._allowed(s, now)), key=lambda s: costs[s])
        if rate == 0.0:
            if self._holding and hold_err < self.hold_leave_deg and mean_off_now < 0.1:
                best = closed
            elif unconstrained == closed or hold_err < self.hold_enter_deg and mean_off_now <= 0.0:
                best, self._holding = closed, True
            else:
                self._holding = False
        else:
            self._holding = False
        return best

    def _is_open(self, valve: str) -> bool:
        return _valves(self._state)[valve]

    def _keep_young_pulses(self, state: tuple[int, int], now: float) -> tuple[int, int]:
        """``state`` with each muscle whose valve opened less than ``min_open_s`` ago kept as it is."""
        young = [self._state[k] != CLOSED and now - self._opened_at[k] < self.min_open_s - 1e-9 for k in (0, 1)]
        return (self._state[0] if young[0] else state[0], self._state[1] if young[1] else state[1])

    def _allowed(self, state: tuple[int, int], now: float) -> bool:
        if self._keep_young_pulses(state, now) != state:
            return False
        for v, is_open in _valves(state).items():
            if not is_open or self._is_open(v):
                continue
            if now - self._closed_at[v] < self.min_closed_s - 1e-9:
                return False
            if any(now - self._closed_at[o] < self.reverse_after_s - 1e-9 for o in _OPPOSITE[v]):
                return False
        return True

    def _send(self, state: tuple[int, int], now: float) -> None:
        new = _valves(state)
        for v, was_open in _valves(self._state).items():
            if was_open and not new[v]:
                self._closed_at[v] = now
        for k in (0, 1):
            if state[k] != CLOSED and state[k] != self._state[k]:
                self._opened_at[k] = now
        if state != self._state:
            self._commands.append((now, state))
        self._state = state
        # forget commands that no longer act (keep the one acting now)
        horizon = now - self.model.dead_time_s - 0.05
        while len(self._commands) > 1 and self._commands[1][0] < horizon:
            self._commands.pop(0)


def record_in_memory(rig, experiment) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run an arm experiment on an opened rig into memory (benchmarks, tests): the time [s],
    the angle [deg] and the valve switching times [s]. The caller closes the rig."""
    sink = MemorySink()
    session = Session(rig, sink)
    experiment.run(session)
    volts = np.concatenate([b[session.roles.index("angle")] for b in sink.blocks])
    angle = rig.wiring.channels["angle"].physical(volts)
    return np.arange(len(angle)) / session.rate, angle, sink.event_times("valve")


#: the arm's controllers by name (``pamrig run arm-step20 --controller NAME``); the first is the default
CONTROLLERS = {"predictive": PredictiveController, "threeposition": ThreePositionController}
DEFAULT_CONTROLLER = "predictive"


def make_controller(name: str = DEFAULT_CONTROLLER):
    """A new controller of the given name; ValueError naming the allowed ones otherwise."""
    try:
        return CONTROLLERS[name]()
    except KeyError:
        raise ValueError(f"controller {name!r}; allowed: {', '.join(CONTROLLERS)}") from None
