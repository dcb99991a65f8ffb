"""A straightforward reference integration of the crank motor with scipy's ``solve_ivp``.

Same equations as the fast path (the interpreted :func:`sim_backend.motor.motor_derivatives`),
a Python right-hand side, adaptive RK45 at tight tolerances, and the optocoupler
edges found by ``solve_ivp``'s event location. It is slow by design: it is the
baseline the compiled stepper is measured and checked against (tests and
``benchmarks/sim_speed.py``), not something to run experiments with.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from scipy.integrate import solve_ivp

from drivers.rigs.motor import TACHO_RATE_HZ
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation

from .motor import (BETA, LAT, STATE_COLUMNS, TD, MotorRun, MotorSettings, initial_state,
                    motor_derivatives, pack_parameters)
from .motor2v import COUNTS_PER_RAD, Motor2VRun, derivatives_2v, initial_state_2v
from .params import MotorParameters, load_motor_parameters

DEFAULT_ATOL = np.array([1e-9, 1e-7, 1e-3, 1e-3, 1e-3])


class _Crossing:
    """A ``solve_ivp`` event: the crank angle plus the pre-shift ``beta`` crossing the
    half-turn boundary ``k`` pi in ``direction`` (an optocoupler edge, which ends the step)."""

    terminal = True

    def __init__(self, beta: float, k: int, direction: float):
        self.beta, self.k, self.direction = beta, k, direction

    def __call__(self, _t: float, y: np.ndarray) -> float:
        return y[0] + self.beta - self.k * math.pi


class HalfDiscReference:
    """The 5/2-valve motor integrated by ``solve_ivp``: the same equations
    (:func:`sim_backend.motor.motor_derivatives`, interpreted), the optocoupler edges found
    by event location, the coil following the half-disc while the supply is on and the
    spool following the coil after the switching delay."""

    def __init__(self, P: np.ndarray, x0: np.ndarray, held: float, rtol: float, atol: np.ndarray):
        self.P, self.x, self.held = P, np.array(x0, dtype=float), held
        self.rtol, self.atol = rtol, atol
        self.beta = P[BETA]
        self.t = 0.0
        self.spool = self.coil = 0.0
        self.supply = False
        self.pending: tuple[float, float] | None = None
        self.half_turn = self._half_turn()
        self.edges: list[float] = []

    def _half_turn(self) -> int:
        return math.floor((self.x[0] + self.beta) / math.pi)

    def _change_coil(self, new: float, latency: float = 0.0) -> None:
        """The coil changes now (or ``latency`` later); the spool follows after the delay (a newer
        change replaces a pending one)."""
        if new == self.coil:
            return
        self.coil = new
        if self.coil != self.spool or self.pending is not None:
            self.pending = (self.t + latency + self.P[TD], self.coil)

    def set_supply(self, on: bool) -> None:
        """The optocoupler supply on (the coil follows the half-disc, energised after the start
        latency) or off (the coil drops)."""
        starting = on and not self.supply
        self.supply = on
        if on:
            self.half_turn = self._half_turn()
        coil = _lit(self.half_turn) if on else 0.0
        self._change_coil(coil, self.P[LAT] if starting and coil > 0.5 else 0.0)

    def release(self) -> None:
        """The operator lets go of the shaft (vibration test)."""
        self.held = 0.0

    def _events(self) -> list[_Crossing] | None:
        if not self.supply:
            return None
        return [_Crossing(self.beta, self.half_turn + 1, 1.0), _Crossing(self.beta, self.half_turn, -1.0)]

    def advance_to(self, t_stop: float, t_samples: np.ndarray, states: np.ndarray) -> None:
        """Integrate to ``t_stop``, writing the samples on the way; stop at every spool switch and edge."""
        while self.t < t_stop:
            t_next = min(t_stop, max(self.pending[0], self.t)) if self.pending is not None else t_stop
            if t_next > self.t and self._segment(t_next, t_samples, states):
                continue
            self.t = t_next
            if self.pending is not None and self.pending[0] <= self.t + 1e-15:
                self.spool, self.pending = self.pending[1], None

    def _segment(self, t_next: float, t_samples: np.ndarray, states: np.ndarray) -> bool:
        """Integrate from ``self.t`` towards ``t_next``; True when an optocoupler edge ended it."""
        first = int(np.searchsorted(t_samples, self.t, "left"))
        last = int(np.searchsorted(t_samples, t_next, "left"))
        sp, hd, P = self.spool, self.held, self.P
        sol = solve_ivp(lambda _t, y: motor_derivatives(y[0], y[1], y[2], y[3], y[4], sp, hd, P),
                        (self.t, t_next), self.x, method="RK45", rtol=self.rtol, atol=self.atol,
                        t_eval=np.append(t_samples[first:last], t_next), events=self._events(), max_step=1e-3)
        if not sol.success:
            raise RuntimeError(f"reference integration failed at t = {self.t}: {sol.message}")
        m = min(sol.t.shape[0], last - first)
        states[first:first + m, :4] = sol.y[:4, :m].T
        states[first:first + m, 4] = sp
        states[first:first + m, 5] = sol.y[4, :m]
        if sol.status != 1:
            self.x = sol.y[:, -1]
            return False
        up = bool(sol.t_events[0].size)
        which = 0 if up else 1
        self.t, self.x = float(sol.t_events[which][0]), sol.y_events[which][0]
        self.half_turn += 1 if up else -1
        self.edges.append(self.t)
        self._change_coil(_lit(self.half_turn))
        return True


def _lit(half_turn: int) -> float:
    """The coil on the even half-turns (:func:`sim_backend.physics.optocoupler_lit`)."""
    return 1.0 if half_turn % 2 == 0 else 0.0


def simulate_reference(configuration: str = "running", *, parameters: MotorParameters | str = "default",
                       supply_pressure_bar: float = 7.0, spindle_pct: float = 100.0,
                       beta_deg: float = 0.0, displacement_deg: float = 20.0, on_s: float = 0.1,
                       off_s: float | None = None, release_at_s: float = 0.1,
                       duration_s: float = 2.0, sample_rate_hz: float = TACHO_RATE_HZ,
                       rtol: float = 1e-9, atol: np.ndarray = DEFAULT_ATOL) -> MotorRun:
    """Like :func:`sim_backend.motor.simulate` (same arguments), integrated by ``solve_ivp``."""
    if isinstance(parameters, str):
        parameters = load_motor_parameters(parameters)
    vib = configuration == "vibration"
    settings = MotorSettings(configuration=configuration, supply_pressure_bar=supply_pressure_bar,
                             spindle_pct=spindle_pct, beta_deg=beta_deg,
                             displacement_deg=displacement_deg if vib else 0.0,
                             release_at_s=release_at_s if vib else math.inf)
    P = pack_parameters(parameters, settings)
    x0, _ = initial_state(P, settings)
    ref = HalfDiscReference(P, x0, 1.0 if vib else 0.0, rtol, atol)
    n = int(round(duration_s * sample_rate_hz))
    t_samples = np.arange(n) / sample_rate_hz
    states = np.empty((n, len(STATE_COLUMNS)))
    # the protocol's switch instants fall on samples, as on the rig
    acts: list[tuple[float, Callable[[], None]]] = []
    if vib:
        acts.append((release_at_s, ref.release))
    else:
        acts.append((round(on_s * sample_rate_hz) / sample_rate_hz, lambda: ref.set_supply(True)))
        if off_s is not None:
            acts.append((round(off_s * sample_rate_hz) / sample_rate_hz, lambda: ref.set_supply(False)))
    for t_act, act in acts:
        if t_act < duration_s:
            ref.advance_to(t_act, t_samples, states)
            act()
    ref.advance_to(duration_s, t_samples, states)
    nan = np.full(n, np.nan)
    return MotorRun(sample_rate_hz, t_samples, states[:, 0], states[:, 1], states[:, 2],
                    states[:, 3], states[:, 4], nan, nan, nan, nan, edge_times_s=np.asarray(ref.edges),
                    p_line_pa=states[:, 5])


# ---------------------------------------------------------------- the two-valve motor
class _Boundary:
    """A ``solve_ivp`` event: the crank angle crossing ``angle`` in ``direction`` (a window's
    boundary count of the two-valve motor's encoder, which ends the step)."""

    terminal = True

    def __init__(self, angle: float, direction: float):
        self.angle, self.direction = angle, direction

    def __call__(self, _t: float, y: np.ndarray) -> float:
        return y[0] - self.angle


class TwoValveReference:
    """The two-valve motor (:mod:`sim_backend.motor2v`) integrated by ``solve_ivp``: the
    same equations (:func:`sim_backend.motor2v.derivatives_2v`, interpreted), the windows'
    boundary counts found by event location, the windows themselves from the pure-Python
    :meth:`drivers.rigs.motor2v.Commutation.energised`. Protocol as
    :func:`sim_backend.motor2v.simulate_2v`."""

    def __init__(self, commutation: Commutation, parameters: MotorParameters | str, settings: MotorSettings,
                 sample_rate_hz: float, rtol: float, atol: np.ndarray):
        if isinstance(parameters, str):
            parameters = load_motor_parameters(parameters)
        self.c = commutation
        self.P = pack_parameters(parameters, settings)
        self.x, _ = initial_state_2v(self.P, settings)
        self.fs, self.rtol, self.atol = sample_rate_hz, rtol, atol
        self.t = 0.0
        self.coil, self.spool = [0.0, 0.0], [0.0, 0.0]
        self.pending: list[tuple[float, float] | None] = [None, None]
        self.commutating = False
        self.bounds = sorted(set(commutation.counts()))
        self.seg = 0
        self.edges: list[tuple[float, int, int, int]] = []

    def _bound(self, i: int) -> int:
        """The ``i``-th boundary count on the unwrapped count axis."""
        nb = len(self.bounds)
        return self.bounds[i % nb] + COUNTS_PER_REV * (i // nb)

    def set_coils(self, new: tuple[float, float], count: int | None = None) -> None:
        """The coils change now; each spool follows after the delay (a newer change replaces a pending one)."""
        for k in range(2):
            if new[k] == self.coil[k]:
                continue
            self.coil[k] = new[k]
            if count is not None:
                self.edges.append((self.t, k + 1, int(new[k]), count))
            if self.coil[k] != self.spool[k] or self.pending[k] is not None:
                self.pending[k] = (self.t + self.P[TD], self.coil[k])

    def commutate(self, on: bool) -> None:
        self.commutating = on
        if on:
            count = math.floor(self.x[0] * COUNTS_PER_RAD)
            self.seg = self._segment_of(count)
            e1, e2 = self.c.energised(count)
            self.set_coils((float(e1), float(e2)))
        else:
            self.set_coils((0.0, 0.0))

    def _segment_of(self, count: int) -> int:
        """The index ``i`` with ``bound(i) <= count < bound(i + 1)``."""
        i = len(self.bounds) * (count // COUNTS_PER_REV) - 1
        while self._bound(i + 1) <= count:
            i += 1
        while self._bound(i) > count:
            i -= 1
        return i

    def set_valve(self, k: int, on: bool) -> None:
        """Energise valve ``k`` (1 or 2) directly (not while commutating)."""
        new = list(self.coil)
        new[k - 1] = 1.0 if on else 0.0
        self.set_coils((new[0], new[1]))

    def _events(self) -> list[_Boundary]:
        if not self.commutating:
            return []
        return [_Boundary(self._bound(self.seg + 1) / COUNTS_PER_RAD, 1.0),
                _Boundary(self._bound(self.seg) / COUNTS_PER_RAD, -1.0)]

    def _crossed(self, up: bool) -> None:
        """A boundary count was crossed (at ``self.t``): the coils follow the windows there."""
        if up:
            self.seg += 1
            count = self._bound(self.seg)
        else:
            count = self._bound(self.seg) - 1
            self.seg -= 1
        e1, e2 = self.c.energised(count)
        self.set_coils((float(e1), float(e2)), count)

    def _spools_due(self) -> None:
        for k in range(2):
            due = self.pending[k]
            if due is not None and due[0] <= self.t + 1e-15:
                self.spool[k] = due[1]
                self.pending[k] = None

    def advance_to(self, t_stop: float, t_samples: np.ndarray, states: np.ndarray) -> None:
        """Integrate to ``t_stop``, writing the samples on the way; stop at every spool switch and crossing."""
        while self.t < t_stop:
            t_next = min([t_stop] + [max(p[0], self.t) for p in self.pending if p is not None])
            first = int(np.searchsorted(t_samples, self.t, "left"))
            last = int(np.searchsorted(t_samples, t_next, "left"))
            v1, v2 = self.spool
            P = self.P
            sol = solve_ivp(lambda _t, y: derivatives_2v(y[0], y[1], y[2], y[3], y[4], v1, v2, 0.0, P),
                            (self.t, t_next), self.x, method="RK45", rtol=self.rtol, atol=self.atol,
                            t_eval=np.append(t_samples[first:last], t_next), events=self._events() or None,
                            max_step=1e-3)
            if not sol.success:
                raise RuntimeError(f"reference integration failed at t = {self.t}: {sol.message}")
            m = min(sol.t.shape[0], last - first)
            states[first:first + m, :4] = sol.y[:4, :m].T
            states[first:first + m, 4:6] = (v1, v2)
            states[first:first + m, 6] = sol.y[4, :m]
            if sol.status == 1:
                up = bool(sol.t_events[0].size)
                which = 0 if up else 1
                self.t, self.x = float(sol.t_events[which][0]), sol.y_events[which][0]
                self._crossed(up)
                continue
            self.t, self.x = t_next, sol.y[:, -1]
            self._spools_due()


def simulate_reference_2v(commutation: Commutation | None = None, *,
                          parameters: MotorParameters | str = "default", supply_pressure_bar: float = 7.0,
                          spindle_pct: float = 100.0, rest_s: float = 0.0, on_s: float = 0.1,
                          off_s: float | None = None, duration_s: float = 2.0,
                          sample_rate_hz: float = TACHO_RATE_HZ, rtol: float = 1e-9,
                          atol: np.ndarray = DEFAULT_ATOL) -> Motor2VRun:
    """Like :func:`sim_backend.motor2v.simulate_2v` (same arguments), integrated by ``solve_ivp``."""
    settings = MotorSettings(configuration="running", supply_pressure_bar=supply_pressure_bar,
                             spindle_pct=spindle_pct)
    ref = TwoValveReference(commutation or Commutation.half_disc(0.0), parameters, settings, sample_rate_hz,
                            rtol, atol)
    n = int(round(duration_s * sample_rate_hz))
    t_samples = np.arange(n) / sample_rate_hz
    states = np.empty((n, 7))
    acts: list[tuple[float, int, Callable[[], None]]] = [
        (rest_s, 0, lambda: ref.set_valve(1, True)), (on_s, 1, lambda: ref.commutate(True))]
    if off_s is not None:
        acts += [(off_s, 2, lambda: ref.commutate(False)), (off_s, 3, lambda: ref.set_valve(1, True))]
    for t_act, _, act in sorted(acts, key=lambda a: (a[0], a[1])):
        ref.advance_to(round(t_act * sample_rate_hz) / sample_rate_hz, t_samples, states)
        act()
    ref.advance_to(duration_s, t_samples, states)
    nan = np.full(n, np.nan)
    return Motor2VRun(sample_rate_hz, t_samples, alpha_rad=states[:, 0], omega_rad_s=states[:, 1],
                      p1_pa=states[:, 2], p2_pa=states[:, 3], valve_1=states[:, 4], valve_2=states[:, 5],
                      mdot1_kg_s=nan, mdot2_kg_s=nan, force1_n=nan, force2_n=nan,
                      edges=np.array(ref.edges, dtype=float).reshape(-1, 4), p_line_pa=states[:, 6])
