"""A straightforward reference integration of the crank motor with scipy's ``solve_ivp``.

Same equations as the fast path (the interpreted :func:`sim_backend.motor.motor_derivatives`),
a Python right-hand side, adaptive RK45 at tight tolerances, and the optocoupler
edges found by ``solve_ivp``'s event location. It is slow by design: it is the
baseline the compiled stepper is measured and checked against (tests and
``benchmarks/sim_speed.py``), not something to run experiments with.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import solve_ivp

from drivers.rigs.motor import TACHO_RATE_HZ

from .motor import (BETA, STATE_COLUMNS, TD, MotorRun, MotorSettings, initial_state,
                    motor_derivatives, pack_parameters)
from .params import MotorParameters, load_motor_parameters

DEFAULT_ATOL = np.array([1e-9, 1e-7, 1e-3, 1e-3])


class _Crossing:
    """A ``solve_ivp`` event: the crank angle plus the pre-shift ``beta`` crossing the
    half-turn boundary ``k`` pi in ``direction`` (an optocoupler edge, which ends the step)."""

    terminal = True

    def __init__(self, beta: float, k: int, direction: float):
        self.beta, self.k, self.direction = beta, k, direction

    def __call__(self, _t: float, y: np.ndarray) -> float:
        return y[0] + self.beta - self.k * math.pi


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
    beta = P[BETA]
    n = int(round(duration_s * sample_rate_hz))
    t_samples = np.arange(n) / sample_rate_hz
    states = np.empty((n, len(STATE_COLUMNS)))
    # the protocol's switch instants fall on samples, as on the rig
    on_t = round(on_s * sample_rate_hz) / sample_rate_hz
    off_t = round(off_s * sample_rate_hz) / sample_rate_hz if off_s is not None else math.inf

    t, x = 0.0, np.array(x0, dtype=float)
    spool = coil = 0.0
    supply = False
    held = 1.0 if vib else 0.0
    t_release = release_at_s if vib else math.inf
    pending: tuple[float, float] | None = None
    half_turn = math.floor((x[0] + beta) / math.pi)
    edges: list[float] = []

    def lit(k: int) -> float:
        return 1.0 if k % 2 == 0 else 0.0

    def change_coil(new: float, at: float):
        nonlocal coil, pending
        if new == coil:
            return
        coil = new
        if coil != spool or pending is not None:
            pending = (at + P[TD], coil)

    while t < duration_s:
        boundaries = [duration_s]
        for b in (on_t, off_t, t_release):
            if (not vib or b == t_release) and b > t:
                boundaries.append(b)
        if pending is not None:
            boundaries.append(max(pending[0], t))
        t_next = min(boundaries)
        events = []
        if supply:
            events = [_Crossing(beta, half_turn + 1, 1.0), _Crossing(beta, half_turn, -1.0)]
        if t_next > t:
            first = np.searchsorted(t_samples, t, "left")
            last = np.searchsorted(t_samples, t_next, "left")
            sp, hd = spool, held
            t_eval = np.append(t_samples[first:last], t_next)
            sol = solve_ivp(lambda _t, y, sp=sp, hd=hd: motor_derivatives(y[0], y[1], y[2], y[3], sp, hd, P),
                            (t, t_next), x, method="RK45", rtol=rtol, atol=atol,
                            t_eval=t_eval, events=events or None, max_step=1e-3)
            if not sol.success:
                raise RuntimeError(f"reference integration failed at t = {t}: {sol.message}")
            m = min(sol.t.shape[0], last - first)
            states[first:first + m, :4] = sol.y[:, :m].T
            states[first:first + m, 4] = spool
            if sol.status == 1:  # an optocoupler edge
                if sol.t_events[0].size:
                    t_hit, x, half_turn = sol.t_events[0][0], sol.y_events[0][0], half_turn + 1
                else:
                    t_hit, x, half_turn = sol.t_events[1][0], sol.y_events[1][0], half_turn - 1
                edges.append(t_hit)
                change_coil(lit(half_turn), t_hit)
                t = t_hit
                continue
            x = sol.y[:, -1]
        t = t_next
        # discrete events at t
        if pending is not None and pending[0] <= t + 1e-15:
            spool = pending[1]
            pending = None
        if t >= t_release:
            held, t_release = 0.0, math.inf
        if not vib and abs(t - on_t) < 1e-15:
            supply = True
            half_turn = math.floor((x[0] + beta) / math.pi)
            change_coil(lit(half_turn), t)
        if not vib and abs(t - off_t) < 1e-15:
            supply = False
            change_coil(0.0, t)
    run = MotorRun(sample_rate_hz, t_samples, states[:, 0], states[:, 1], states[:, 2],
                   states[:, 3], states[:, 4], np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan),
                   np.full(n, np.nan), edge_times_s=np.asarray(edges))
    return run
