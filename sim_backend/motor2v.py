"""The crank motor with two 3/2 valves and an encoder (rig ``motor-2v``): its compiled stepper.

The shaft, the muscles and the throttle are those of :mod:`sim_backend.motor` (every
equation is reused from there and from :mod:`sim_backend.physics`); what differs is the
valves. Each muscle has its own 3/2 valve: energised, the muscle is on supply through the
throttle (the 5/2 valve's inlet path); de-energised, it is vented through the outlet path
(:func:`sim_backend.motor.valve_flows`). Each valve's spool follows its coil after the
switching delay of the parameter set, independently of the other.

An incremental encoder on the crankshaft counts ``COUNTS_PER_REV`` per turn, count 0 at
``alpha = 0`` and counting up in the direction of rotation: ``count = floor(alpha N / 2 pi)``.
While the plant commutates (as the board's firmware does), valve k's coil is energised while
the count is inside its window (:meth:`drivers.rigs.motor2v.Commutation.counts`). The count
crossings inside an RK4 step are located on the step's cubic Hermite interpolant of the
angle, as the 5/2 motor's optocoupler edges are, so the coils switch at the count edge, not
at the next grid point. Otherwise the coils follow the direct drive (``outputs.write``).

State ``x = (alpha, omega, p1, p2)`` as in the 5/2 motor. Use it directly::

    from sim_backend.motor2v import simulate_2v
    run = simulate_2v(supply_pressure_bar=7, spindle_pct=86, commutation=Commutation.half_disc(48),
                      on_s=0.1, off_s=3.0, duration_s=5.0)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numba.extending import register_jitable

from drivers.rigs.motor import TACHO_RATE_HZ
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation

from . import motor as mo
from .motor import (RAD_S_TO_RPM, TD, CrankPlant, MotorSettings, derivatives_with_flows, line_rate,
                    muscle_forces_cs, valve_flows, valve_supply_pressure)
from .params import MotorParameters

#: encoder counts per radian of crank angle
COUNTS_PER_RAD = COUNTS_PER_REV / (2.0 * math.pi)
#: coil edges per turn: each valve's fill window opens and closes once a turn
EDGES_PER_REV = 4

# ---------------------------------------------------------------- discrete state
# per valve k (0, 1): coil, spool, pending switch, its time and value (stride 5)
(D_T, D_COMMUTATE, D_HELD, D_T_RELEASE, D_ON1, D_OFF1, D_ON2, D_OFF2,
 D_COIL, D_SPOOL, D_PENDING, D_T_PENDING, D_PENDING_VALUE) = range(13)
VALVE_STRIDE = 5
D_DIRECT = D_COIL + 2 * VALVE_STRIDE          # direct drive of valve 1, then valve 2
N_DISC = D_DIRECT + 2

#: columns of the true-state block written by the stepper (valves: the spools' positions)
STATE_COLUMNS = ("alpha_rad", "omega_rad_s", "p1_pa", "p2_pa", "valve_1", "valve_2", "p_line_pa")
#: columns of the coil-edge log: time [s], valve (1 or 2), new coil state, encoder count
EDGE_COLUMNS = ("t_s", "valve", "coil", "count")

_NO_DERIVED = np.empty((0, 4))


@register_jitable
def derivatives_2v(alpha, omega, p1, p2, pl, on1, on2, held, P):
    """``(alpha', omega', p1', p2', p_L')`` with each muscle on its own valve (``on``: spool
    energised), both fed from the one supply line at ``pl`` (:func:`sim_backend.motor.line_rate`)."""
    m1, m2 = valve_flows(p1, p2, pl, on1 > 0.5, on2 > 0.5, P)
    a, w, q1, q2 = derivatives_with_flows(alpha, omega, p1, p2, m1, m2, held, P)
    return a, w, q1, q2, line_rate(pl, m1, m2, on1 > 0.5, on2 > 0.5, P)


@register_jitable
def window_energised(count, on, off):
    """Whether ``count`` (any integer, as a float) is in ``[on, off)`` on the circle of counts."""
    c = count - COUNTS_PER_REV * math.floor(count / COUNTS_PER_REV)
    if on < off:
        return 1.0 if (on <= c < off) else 0.0
    return 1.0 if (c >= on or c < off) else 0.0


@njit(cache=True)
def set_valve_coil(d, k, coil, t_edge, td):
    """Valve ``k``'s coil changed at ``t_edge``: its spool follows after the delay ``td``
    (a newer change replaces a pending one, as :func:`sim_backend.motor._set_coil`)."""
    b = VALVE_STRIDE * k
    d[D_COIL + b] = coil
    if coil == d[D_SPOOL + b] and d[D_PENDING + b] < 0.5:
        return
    d[D_PENDING + b] = 1.0
    d[D_T_PENDING + b] = t_edge + td
    d[D_PENDING_VALUE + b] = coil


@njit(cache=True)
def wanted_coils(alpha, d):
    """The coils the inputs ask for now: the windows at the encoder count while
    commutating, the direct drive otherwise."""
    if d[D_COMMUTATE] > 0.5:
        count = math.floor(alpha * COUNTS_PER_RAD)
        return (window_energised(count, d[D_ON1], d[D_OFF1]),
                window_energised(count, d[D_ON2], d[D_OFF2]))
    return d[D_DIRECT], d[D_DIRECT + 1]


@njit(cache=True)
def apply_inputs(x, d, P):
    """The coils follow the inputs from now (``d[D_T]``); the spools after the delay."""
    c1, c2 = wanted_coils(x[0], d)
    if c1 != d[D_COIL]:
        set_valve_coil(d, 0, c1, d[D_T], P[TD])
    if c2 != d[D_COIL + VALVE_STRIDE]:
        set_valve_coil(d, 1, c2, d[D_T], P[TD])


@register_jitable
def _rk4(x, f, h, v1, v2, held, P, xs, k, x1, g):
    """One classical RK4 step of ``h`` from ``x`` (``f``: the derivatives at ``x``):
    ``x1`` the new state, ``g`` its derivatives; ``k`` (3 x 5) and ``xs`` scratch."""
    for i in range(5):
        xs[i] = x[i] + 0.5 * h * f[i]
    for stage in range(3):
        a, b, c, e, q = derivatives_2v(xs[0], xs[1], xs[2], xs[3], xs[4], v1, v2, held, P)
        k[stage, 0] = a; k[stage, 1] = b; k[stage, 2] = c; k[stage, 3] = e; k[stage, 4] = q
        w = 0.5 * h if stage == 0 else h
        for i in range(5):
            xs[i] = x[i] + w * k[stage, i]
    for i in range(5):
        x1[i] = x[i] + h / 6.0 * (f[i] + 2.0 * k[0, i] + 2.0 * k[1, i] + k[2, i])
    a, b, c, e, q = derivatives_2v(x1[0], x1[1], x1[2], x1[3], x1[4], v1, v2, held, P)
    g[0] = a; g[1] = b; g[2] = c; g[3] = e; g[4] = q


@register_jitable
def _crossing_time(x0, f0, x1, f1, h, angle):
    """Fraction of the step at which the Hermite interpolant of the angle reaches ``angle``."""
    lo = 0.0
    hi = 1.0
    up = x1 > x0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if (mo._hermite(x0, f0, x1, f1, h, mid) < angle) == up:
            lo = mid
        else:
            hi = mid
    return hi


@njit(cache=True)
def _commutate_in_step(x, f, x1, g, t, h, d, P, edges, n_edges):
    """Walk the encoder counts the step crosses, in order; at each count whose windows
    ask for another coil state, switch the coils at the crossing's time. Stops at the
    first switch whose spool moves inside the step (the step is then redone up to it).
    Returns ``(n_edges, redo)``."""
    c0 = math.floor(x[0] * COUNTS_PER_RAD)
    c1 = math.floor(x1[0] * COUNTS_PER_RAD)
    step = 1.0 if c1 > c0 else -1.0
    c = c0
    tol = 1e-12
    while c != c1:
        c += step
        e1 = window_energised(c, d[D_ON1], d[D_OFF1])
        e2 = window_energised(c, d[D_ON2], d[D_OFF2])
        if e1 == d[D_COIL] and e2 == d[D_COIL + VALVE_STRIDE]:
            continue
        angle = (c if step > 0 else c + 1.0) / COUNTS_PER_RAD
        t_edge = t + h * _crossing_time(x[0], f[0], x1[0], g[0], h, angle)
        for k in range(2):
            e = e1 if k == 0 else e2
            if e != d[D_COIL + VALVE_STRIDE * k]:
                if n_edges < edges.shape[0]:
                    edges[n_edges, 0] = t_edge
                    edges[n_edges, 1] = k + 1
                    edges[n_edges, 2] = e
                    edges[n_edges, 3] = c
                n_edges += 1
                set_valve_coil(d, k, e, t_edge, P[TD])
        for k in range(2):
            b = VALVE_STRIDE * k
            if d[D_PENDING + b] > 0.5 and d[D_T_PENDING + b] < t + h - tol:
                return n_edges, True
    return n_edges, False


@register_jitable
def _next_stop(d, t, t_end, h_max):
    """End of the next step: the block's grid point, the longest step, or an event."""
    t_target = min(t_end, t + h_max)
    for k in range(2):
        b = VALVE_STRIDE * k
        if d[D_PENDING + b] > 0.5 and d[D_T_PENDING + b] < t_target:
            t_target = d[D_T_PENDING + b]
    if d[D_HELD] > 0.5 and d[D_T_RELEASE] < t_target:
        t_target = d[D_T_RELEASE]
    return t_target


@register_jitable
def _events_due(d, t, tol):
    """Move the spools whose delay has passed and release the shaft when due; True if anything changed."""
    changed = False
    for k in range(2):
        b = VALVE_STRIDE * k
        if d[D_PENDING + b] > 0.5 and d[D_T_PENDING + b] <= t + tol:
            d[D_SPOOL + b] = d[D_PENDING_VALUE + b]
            d[D_PENDING + b] = 0.0
            changed = True
    if d[D_HELD] > 0.5 and d[D_T_RELEASE] <= t + tol:
        d[D_HELD] = 0.0
        changed = True
    return changed


@register_jitable
def _write_sample(out, der, j, s, h, x, f, x1, g, v1, v2, held, P):
    """Sample ``j`` at the fraction ``s`` of the step: the Hermite interpolant of every
    state, the spools, and (when ``der`` has rows) the flows and pulls."""
    s2 = s * s
    s3 = s2 * s
    h01 = -2.0 * s3 + 3.0 * s2
    h10 = (s3 - 2.0 * s2 + s) * h
    h11 = (s3 - s2) * h
    for i in range(4):
        out[j, i] = (1.0 - h01) * x[i] + h10 * f[i] + h01 * x1[i] + h11 * g[i]
    out[j, 4] = v1
    out[j, 5] = v2
    out[j, 6] = valve_supply_pressure((1.0 - h01) * x[4] + h10 * f[4] + h01 * x1[4] + h11 * g[4], P)
    if der.shape[0] > 0:
        m1, m2 = valve_flows(out[j, 2], out[j, 3], out[j, 6], v1 > 0.5, v2 > 0.5, P)
        omega = 0.0 if held > 0.5 else out[j, 1]
        _a, f1, _b, f2, _c, _d = muscle_forces_cs(math.cos(out[j, 0]), math.sin(out[j, 0]), omega,
                                                   out[j, 2], out[j, 3], P)
        der[j, 0] = m1
        der[j, 1] = m2
        der[j, 2] = f1
        der[j, 3] = f2


@njit(cache=True)
def advance_2v(x, d, P, n, dt, m, h_max, out, der, edges):
    """Advance the two-valve plant by ``n`` sample periods of ``dt``; write the true states.

    ``out[j] = (alpha, omega, p1, p2, spool 1, spool 2, p_L)`` at ``t0 + j dt`` (right-continuous),
    ``der[j] = (m1, m2, F1, F2)`` unless ``der`` has no rows. RK4 on a grid of ``m`` sample
    periods, no step longer than ``h_max``, cut at every spool switch and the release.
    ``edges`` receives the coil edges of the block (:data:`EDGE_COLUMNS`); returns their number.
    """
    tol = 1e-9 * dt
    t0 = d[D_T]
    t = t0
    n_edges = 0
    f = np.empty(5)
    xs = np.empty(5)
    x1 = np.empty(5)
    g = np.empty(5)
    k = np.empty((3, 5))
    f_valid = False
    j = 0
    first = 0
    while first < n:
        last = min(first + m, n)
        t_end = t0 + last * dt
        while True:
            if _events_due(d, t, tol):
                f_valid = False
            if t >= t_end - tol:
                break
            h = _next_stop(d, t, t_end, h_max) - t
            v1 = d[D_SPOOL]
            v2 = d[D_SPOOL + VALVE_STRIDE]
            held = d[D_HELD]
            if not f_valid:
                a, b, c, e, q = derivatives_2v(x[0], x[1], x[2], x[3], x[4], v1, v2, held, P)
                f[0] = a; f[1] = b; f[2] = c; f[3] = e; f[4] = q
            _rk4(x, f, h, v1, v2, held, P, xs, k, x1, g)
            if d[D_COMMUTATE] > 0.5:
                n_edges, redo = _commutate_in_step(x, f, x1, g, t, h, d, P, edges, n_edges)
                if redo:
                    f_valid = True  # f at x is still valid: redo the step up to the switch
                    continue
            t_next = t + h - tol
            while j < n and t0 + j * dt < t_next:
                _write_sample(out, der, j, (t0 + j * dt - t) / h, h, x, f, x1, g, v1, v2, held, P)
                j += 1
            for i in range(5):
                x[i] = x1[i]
                f[i] = g[i]
            f_valid = True
            t = t + h
        first = last
    d[D_T] = t0 + n * dt
    return n_edges


# ---------------------------------------------------------------- the plant object
def initial_state_2v(P: np.ndarray, s: MotorSettings) -> tuple[np.ndarray, np.ndarray]:
    """The rig at power-up: both valves de-energised (its safe state), both muscles at
    ambient pressure, the shaft at muscle 1's rest angle ``alpha = e`` (where muscle 1
    left it); in the vibration test the operator holds it turned by the displacement."""
    x, d5 = mo.initial_state(P, s)
    x[2] = P[mo.PAMB]
    d = np.zeros(N_DISC)
    d[D_HELD] = d5[mo.D_HELD]
    d[D_T_RELEASE] = d5[mo.D_T_RELEASE]
    return x, d


class Motor2VPlant(CrankPlant):
    """The two-valve motor as a stateful object that advances in sample periods.

    ``plant.advance(n)`` integrates ``n`` sample periods and returns the true states of
    those samples (:data:`STATE_COLUMNS`; a view into a reused buffer). The inputs:
    :meth:`set_commutation`, :meth:`commutate`, :meth:`set_valve` (while not commutating).
    ``settings.beta_deg`` is not used: the variant has no half-disc.
    """

    columns = STATE_COLUMNS
    muscles_on_line = 2   # both valves may be energised at once

    def __init__(self, parameters: MotorParameters | str = "default",
                 settings: MotorSettings | None = None, sample_rate_hz: float = TACHO_RATE_HZ,
                 samples_per_step: int | None = None, commutation: Commutation | None = None):
        super().__init__(parameters, settings, sample_rate_hz, samples_per_step)
        self.x, self.d = initial_state_2v(self.P, self.settings)
        self.edges: list[tuple[float, int, int, int]] = []
        self.set_commutation(commutation or Commutation.half_disc(0.0))
        _compile_now(self.P, self.dt)

    @property
    def commutating(self) -> bool:
        return bool(self.d[D_COMMUTATE] > 0.5)

    @property
    def coils(self) -> tuple[bool, bool]:
        return bool(self.d[D_COIL] > 0.5), bool(self.d[D_COIL + VALVE_STRIDE] > 0.5)

    def encoder_count(self, alpha_rad: np.ndarray) -> np.ndarray:
        """The (unwrapped) encoder counts at these crank angles, as float64."""
        return np.floor(np.asarray(alpha_rad) * COUNTS_PER_RAD)

    def set_commutation(self, commutation: Commutation) -> None:
        """Load the fill windows; they take effect at the next encoder count."""
        self.commutation = commutation
        self.d[D_ON1:D_OFF2 + 1] = commutation.counts()

    def commutate(self, on: bool) -> None:
        """True: the valves follow the windows from now; False: both de-energised, then
        each follows :meth:`set_valve`."""
        self.d[D_COMMUTATE] = 1.0 if on else 0.0
        self.d[D_DIRECT] = self.d[D_DIRECT + 1] = 0.0
        apply_inputs(self.x, self.d, self.P)

    def set_valve(self, valve: int, on: bool) -> None:
        """Energise (or not) valve 1 or 2 directly; its spool follows after the delay."""
        if valve not in (1, 2):
            raise ValueError(f"valve {valve!r}; allowed: 1, 2")
        self.d[D_DIRECT + valve - 1] = 1.0 if on else 0.0
        apply_inputs(self.x, self.d, self.P)

    def advance(self, n: int, out: np.ndarray | None = None,
                derived: np.ndarray | None = None) -> np.ndarray:
        """True states of the next ``n`` samples, shape ``(n, 7)``; with ``derived``
        (shape ``(n, 4)``) the flows and pulls ``(m1, m2, F1, F2)`` of every sample too."""
        out, derived = self._buffers(n, out, derived)
        log = self._edge_log(n, EDGES_PER_REV, len(EDGE_COLUMNS))
        ne = advance_2v(self.x, self.d, self.P, n, self.dt, self.samples_per_step, self.h_max, out,
                        derived, log)
        if ne > log.shape[0]:
            raise RuntimeError(mo.too_many_edges(ne, "valve switches", n, self.dt))
        self.edges.extend((float(r[0]), int(r[1]), int(r[2]), int(r[3])) for r in log[:ne])
        self._tick(n)
        return out


def _compile_now(P: np.ndarray, dt: float) -> None:
    """Compile (or load from numba's cache) the kernels before a clock starts running."""
    x, d = np.zeros(5), np.zeros(N_DISC)
    advance_2v(x, d, P, 0, dt, 1, 1.0, np.empty((0, len(STATE_COLUMNS))), _NO_DERIVED,
               np.empty((1, len(EDGE_COLUMNS))))
    apply_inputs(x, d, P)


def supply_mass_flow(states: np.ndarray, derived: np.ndarray) -> np.ndarray:
    """Mass flow drawn from the supply [kg/s] per sample: the flows into the muscles whose
    valves are on supply (a muscle on supply is connected to nothing else)."""
    return states[:, 4] * derived[:, 0] + states[:, 5] * derived[:, 1]


# ---------------------------------------------------------------- one-call API
@dataclass
class Motor2VRun:
    """True states of a simulated two-valve run, one row per sample (``t_s[j] = j / rate``)."""

    sample_rate_hz: float
    t_s: np.ndarray
    alpha_rad: np.ndarray
    omega_rad_s: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    valve_1: np.ndarray
    valve_2: np.ndarray
    mdot1_kg_s: np.ndarray
    mdot2_kg_s: np.ndarray
    force1_n: np.ndarray
    force2_n: np.ndarray
    #: the coil edges, rows of :data:`EDGE_COLUMNS`
    edges: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    #: the supply line's pressure (the set pressure throughout without a line)
    p_line_pa: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def speed_rpm(self) -> np.ndarray:
        return self.omega_rad_s * RAD_S_TO_RPM

    @property
    def encoder_counts(self) -> np.ndarray:
        return np.floor(self.alpha_rad * COUNTS_PER_RAD)

    @property
    def mdot_supply_kg_s(self) -> np.ndarray:
        return self.valve_1 * self.mdot1_kg_s + self.valve_2 * self.mdot2_kg_s


def simulate_2v(commutation: Commutation | None = None, *, parameters: MotorParameters | str = "default",
                supply_pressure_bar: float = 7.0, spindle_pct: float = 100.0, rest_s: float = 0.0,
                on_s: float = 0.1, off_s: float | None = None, duration_s: float = 2.0,
                sample_rate_hz: float = TACHO_RATE_HZ, samples_per_step: int | None = None) -> Motor2VRun:
    """The running test on the two-valve motor from power-up, every true state at every sample.

    Valve 1 is energised at ``rest_s`` (muscle 1 fills and holds the shaft), commutation
    starts at ``on_s`` with the windows ``commutation`` (the half-disc's at beta = 0 if None)
    and stops at ``off_s`` (never, if None), when valve 1 is energised again.
    """
    settings = MotorSettings(configuration="running", supply_pressure_bar=supply_pressure_bar,
                             spindle_pct=spindle_pct)
    plant = Motor2VPlant(parameters, settings, sample_rate_hz, samples_per_step, commutation)
    n_total = int(round(duration_s * sample_rate_hz))
    states = np.empty((n_total, len(STATE_COLUMNS)))
    der = np.empty((n_total, 4))
    def switch_off() -> None:
        plant.commutate(False)
        plant.set_valve(1, True)

    actions: dict[int, list] = {}
    for t_s, act in ((rest_s, lambda: plant.set_valve(1, True)), (on_s, lambda: plant.commutate(True)),
                     (off_s, switch_off)):
        if t_s is not None:
            actions.setdefault(int(round(t_s * sample_rate_hz)), []).append(act)
    marks = sorted({0, n_total} | {k for k in actions if 0 <= k <= n_total})
    for a, b in zip(marks[:-1], marks[1:]):
        for act in actions.get(a, ()):
            act()
        plant.advance(b - a, out=states[a:b], derived=der[a:b])
    edges = np.array(plant.edges, dtype=float).reshape(-1, len(EDGE_COLUMNS))
    return Motor2VRun(sample_rate_hz, np.arange(n_total) / sample_rate_hz, alpha_rad=states[:, 0],
                      omega_rad_s=states[:, 1], p1_pa=states[:, 2], p2_pa=states[:, 3], valve_1=states[:, 4],
                      valve_2=states[:, 5], mdot1_kg_s=der[:, 0], mdot2_kg_s=der[:, 1], force1_n=der[:, 2],
                      force2_n=der[:, 3], edges=edges, p_line_pa=states[:, 6])
