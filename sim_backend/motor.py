"""The crank-motor plant: equations of motion, the compiled stepper and a small API.

State ``x = (alpha, omega, p1, p2)``: crank angle [rad], speed [rad/s] and the
absolute pressures of both muscles [Pa]. Discrete state: the valve coil (follows
the optocoupler while its supply is on), the valve spool (follows the coil after
the switching delay), and, in the vibration test, whether the operator still
holds the shaft.

The stepper is classical fixed-step RK4 on a grid of ``samples_per_step`` sample
periods, compiled with numba. It lands exactly on every discontinuity (a spool
switch, the release) by cutting the step there; optocoupler edges are located
inside a step on the cubic Hermite interpolant of the angle, so commutation has
full time resolution, not the sample period's. Every output sample between grid
points is the cubic Hermite interpolant of the step (4th order, like the step).

Use it directly::

    from sim_backend.motor import simulate
    run = simulate("running", supply_pressure_bar=7, spindle_pct=86, beta_deg=48,
                   on_s=0.1, off_s=3.0, duration_s=5.0)
    run.speed_rpm, run.p1_pa, run.t_s ...
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit
from numba.extending import register_jitable

from . import physics as ph
from .muscle import fit_force, fit_volume
from drivers.rigs import MAX_PRESSURE_BAR
from drivers.rigs.motor import CONFIGURATIONS as MOTOR_CONFIGURATIONS
from drivers.rigs.motor import TACHO_RATE_HZ

from .params import MotorParameters, load_motor_parameters

BAR = 1e5
RAD_S_TO_RPM = 30.0 / math.pi

CONFIGURATIONS = MOTOR_CONFIGURATIONS

# ---------------------------------------------------------------- parameter vector
(R, E, L0, INERTIA, VISC, COUL, WS, CHI, RGAS, TEMP, PAMB, PSUP,
 C_IN_FWD, C_IN_REV, B_IN, FACTOR, C_OUT, B_OUT, LAM, TD, BETA, M2,
 C12, C11, C22, C21, C32, C31, C4, V1, V2, V3, V4, COS_E, SIN_E, KF, VS, VH, LAT, VL, C_REG, C_REL,
 N_PARAMS) = range(43)

# ---------------------------------------------------------------- discrete state
(D_T, D_SPOOL, D_COIL, D_PENDING, D_T_PENDING, D_PENDING_VALUE, D_SUPPLY, D_HELD,
 D_T_RELEASE, D_DIRECT, N_DISC) = range(11)

_NO_DERIVED = np.empty((0, 4))

#: columns of the true-state block written by the stepper
STATE_COLUMNS = ("alpha_rad", "omega_rad_s", "p1_pa", "p2_pa", "valve", "p_line_pa")


@dataclass(frozen=True)
class MotorSettings:
    """What the operator sets by hand before a run (and which configuration is built).

    ``running``: shaft with flywheel, both muscles, started and stopped by the
    optocoupler supply. ``vibration``: shaft alone, muscle 2 removed, muscle 1 on
    supply; the operator holds the shaft at ``displacement_deg`` from its rest
    and lets go at ``release_at_s``.
    """

    configuration: str = "running"
    supply_pressure_bar: float = 7.0
    spindle_pct: float = 100.0
    beta_deg: float = 0.0
    displacement_deg: float = 0.0
    release_at_s: float = math.inf

    def __post_init__(self):
        if self.configuration not in CONFIGURATIONS:
            raise ValueError(f"configuration {self.configuration!r}; allowed: {', '.join(CONFIGURATIONS)}")
        if not 0 < self.supply_pressure_bar <= MAX_PRESSURE_BAR:
            raise ValueError(f"supply pressure {self.supply_pressure_bar} bar; allowed: above 0 up to {MAX_PRESSURE_BAR:g} bar (the muscles' rating)")
        if not 0 <= self.spindle_pct <= 100:
            raise ValueError(f"spindle opening {self.spindle_pct} %; allowed: 0 to 100 %")
        if not 0 <= self.beta_deg <= 80:
            raise ValueError(f"pre-shift {self.beta_deg} deg; allowed: 0 to 80 deg")
        if not -180 < self.displacement_deg < 180:
            raise ValueError(f"displacement {self.displacement_deg} deg; allowed: -180 to 180 deg")


def _pack_inlet(v: np.ndarray, p: MotorParameters, s: MotorSettings) -> None:
    """The inlet path's conductances into ``v``: the 5/2 valve's inlet with the throttle at its
    opening in series (or the report's factor of reduction); back-flow passes the throttle's
    check valve freely."""
    opening = s.spindle_pct / 100.0
    if s.configuration == "vibration":
        opening = 1.0  # the vibration test has no throttle setting: spindle fully open
    v[C_IN_REV] = p.inlet_conductance_m3_per_s_pa
    if p.model in ("needle", "spindle"):
        if p.model == "needle":
            c_thr = ph.needle_conductance(opening, p.needle_conductance_max_m3_per_s_pa,
                                          p.needle_opening_scale, p.needle_exponent)
        else:
            c_thr = ph.spindle_conductance(opening, p.needle_conductance_max_m3_per_s_pa,
                                           p.spindle_dead_opening, p.spindle_exponent)
        v[C_IN_FWD] = ph.series_conductance(p.inlet_conductance_m3_per_s_pa, c_thr)
        v[FACTOR] = 1.0
    else:  # the report's factor of reduction
        v[C_IN_FWD] = p.inlet_conductance_m3_per_s_pa
        v[FACTOR] = opening


def pack_parameters(p: MotorParameters, s: MotorSettings) -> np.ndarray:
    """The flat float64 vector the compiled functions read (indices above)."""
    v = np.zeros(N_PARAMS)
    v[R] = p.crank_radius_m
    v[E] = math.radians(p.crank_phase_error_deg)
    v[L0] = p.nominal_length_m
    running = s.configuration == "running"
    v[INERTIA] = ph.shaft_inertia(p.running_kg_m2 if running else p.shaft_kg_m2, p.attached_kg_m2,
                                  p.linkage_per_muscle_kg_m2, 2.0 if running else 1.0)
    v[VISC] = p.viscous_n_m_s_per_rad
    v[COUL] = p.coulomb_n_m
    v[WS] = p.coulomb_smoothing_rad_per_s
    v[CHI] = p.polytropic_exponent
    v[RGAS] = p.gas_constant_j_per_kg_k
    v[TEMP] = p.temperature_k
    v[PAMB] = p.ambient_pa
    v[PSUP] = p.ambient_pa + s.supply_pressure_bar * BAR
    _pack_inlet(v, p, s)
    v[B_IN] = p.inlet_critical_ratio
    v[C_OUT] = p.outlet_conductance_m3_per_s_pa
    v[B_OUT] = p.outlet_critical_ratio
    v[LAM] = p.laminar_ratio
    v[TD] = p.switching_delay_s
    v[BETA] = math.radians(s.beta_deg)
    v[M2] = 1.0 if s.configuration == "running" else 0.0
    v[C12:C4 + 1] = fit_force().scaled(p.force_scale).as_tuple()
    v[V1:V4 + 1] = fit_volume().as_tuple()
    v[COS_E] = math.cos(v[E])
    v[SIN_E] = math.sin(v[E])
    v[KF] = p.braid_friction_n_per_pa
    v[VS] = p.braid_friction_smoothing_m_per_s
    v[VH] = p.hose_volume_m3
    v[LAT] = p.start_latency_s
    v[VL] = p.line_volume_m3
    v[C_REG] = p.regulator_conductance_m3_per_s_pa
    v[C_REL] = p.regulator_relief_conductance_m3_per_s_pa
    return v


# ---------------------------------------------------------------- equations
@register_jitable
def muscle_flows(p1, p2, pl, spool, P):
    """Net mass flows into muscle 1 and 2 [kg/s] for the 5/2 valve's position ``spool``,
    the supply line at ``pl``.

    Spool 0 (coil de-energised): muscle 1 on supply through the throttle, muscle 2
    vented to ambient. Spool 1: the other way round. A 5/2 valve is two 3/2 valves
    (:func:`valve_flows`) switched together by one spool.
    """
    return valve_flows(p1, p2, pl, spool < 0.5, spool >= 0.5, P)


@register_jitable
def valve_supply_pressure(pl, P):
    """The pressure [Pa] the valve's inlet sees: the supply line's ``pl``, or the set pressure
    ``P[PSUP]`` itself without a line (an ideal supply, whatever sets ``P[PSUP]``)."""
    return pl if P[VL] > 0.0 else P[PSUP]


@register_jitable
def supply_flow(p, pl, P):
    """Mass flow [kg/s] from the supply line at ``pl`` into a muscle at ``p`` through the
    valve's inlet path and the throttle. The one-way throttle limits the flow *into* the
    muscle only; back-flow to the supply passes its check valve."""
    psup = valve_supply_pressure(pl, P)
    if psup >= p:
        return P[FACTOR] * ph.iso6358_mass_flow(psup, p, P[C_IN_FWD], P[B_IN], P[TEMP], P[LAM])
    return ph.iso6358_mass_flow(psup, p, P[C_IN_REV], P[B_IN], P[TEMP], P[LAM])


@register_jitable
def vent_flow(p, P):
    """Mass flow [kg/s] into a muscle at ``p`` vented through the valve's outlet path (<= 0)."""
    return -ph.iso6358_mass_flow(p, P[PAMB], P[C_OUT], P[B_OUT], P[TEMP], P[LAM])


@register_jitable
def valve_flows(p1, p2, pl, on1, on2, P):
    """Net mass flows into muscle 1 and 2 [kg/s], each muscle on its own 3/2 valve:
    ``on`` (energised) on the supply line at ``pl`` (:func:`supply_flow`), otherwise vented
    (:func:`vent_flow`). Muscle 2 removed (vibration test): no flow."""
    m1 = supply_flow(p1, pl, P) if on1 else vent_flow(p1, P)
    if P[M2] < 0.5:
        return m1, 0.0
    m2 = supply_flow(p2, pl, P) if on2 else vent_flow(p2, P)
    return m1, m2


@register_jitable
def line_rate(pl, m1, m2, on1, on2, P):
    """``p_L'`` [Pa/s] of the supply line between the regulator and the valves: the regulator's
    flow in (:func:`sim_backend.physics.regulator_flow`, from the set pressure ``P[PSUP]``) less
    the muscles' flows ``m1``, ``m2`` of those on supply (``on``), in a volume that does not
    change (:func:`sim_backend.physics.pressure_rate` with ``V' = 0``). Without a line
    (``supply.line_volume_m3`` = 0) the supply is ideal: the set pressure at the valve, rate 0."""
    if P[VL] <= 0.0:
        return 0.0
    out = 0.0
    if on1:
        out += m1
    if on2 and P[M2] > 0.5:
        out += m2
    m_in = ph.regulator_flow(P[PSUP], pl, P[C_REG], P[C_REL], P[B_IN], P[TEMP], P[LAM])
    return ph.pressure_rate(pl, P[VL], 0.0, m_in - out, P[CHI], P[RGAS], P[TEMP])


@register_jitable
def muscle_forces(alpha, omega, p1, p2, P):
    """Strokes' slopes and pulls of both muscles: ``(ds1, F1, ds2, F2, s1, s2)``."""
    return muscle_forces_cs(math.cos(alpha), math.sin(alpha), omega, p1, p2, P)


@register_jitable
def muscle_pull(s, ds, omega, p_rel, P):
    """Pull of one muscle [N]: MuscleSim's static force less the braid friction at the
    stroke rate ``s' = ds/dalpha * omega``, clipped at 0 (a muscle cannot push)."""
    f = ph.muscle_force(s, p_rel, P[C12], P[C11], P[C22], P[C21], P[C32], P[C31], P[C4])
    f -= ph.braid_friction(ds * omega, p_rel, P[KF], P[VS])
    return f if f > 0.0 else 0.0


@register_jitable
def muscle_forces_cs(ca, sa, omega, p1, p2, P):
    """:func:`muscle_forces` from ``cos(alpha)`` and ``sin(alpha)``."""
    s1, ds1, s2, ds2 = ph.crank_strokes_cs(ca, sa, P[R], P[COS_E], P[SIN_E])
    f1 = muscle_pull(s1, ds1, omega, p1 - P[PAMB], P)
    f2 = 0.0
    if P[M2] > 0.5:
        f2 = muscle_pull(s2, ds2, omega, p2 - P[PAMB], P)
    return ds1, f1, ds2, f2, s1, s2


@register_jitable
def motor_derivatives(alpha, omega, p1, p2, pl, spool, held, P):
    """``(alpha', omega', p1', p2', p_L')`` of the crank motor (``pl``: the supply line's
    pressure, :func:`line_rate`).

    ``I alpha'' = F1 ds1/dalpha + F2 ds2/dalpha - T_loss(alpha')`` (virtual work,
    docs/model.md) and the polytropic pressure equation for each muscle with
    ``V' = dV/dl * dl/dt``, ``l = l0 - s``, ``dl/dt = -ds/dalpha * omega``.
    While the operator holds the shaft (``held``) it does not move.
    """
    m1, m2 = muscle_flows(p1, p2, pl, spool, P)
    a, w, q1, q2 = derivatives_with_flows(alpha, omega, p1, p2, m1, m2, held, P)
    return a, w, q1, q2, line_rate(pl, m1, m2, spool < 0.5, spool >= 0.5, P)


@register_jitable
def derivatives_with_flows(alpha, omega, p1, p2, m1, m2, held, P):
    """:func:`motor_derivatives` with the muscles' mass flows ``m1``, ``m2`` [kg/s] given
    (whatever valves deliver them: the 5/2 valve, or two 3/2 valves)."""
    if held > 0.5:
        omega = 0.0
    ds1, f1, ds2, f2, s1, s2 = muscle_forces(alpha, omega, p1, p2, P)
    if held > 0.5:
        dalpha = 0.0
        domega = 0.0
    else:
        dalpha = omega
        torque = f1 * ds1 + f2 * ds2 - ph.loss_torque(omega, P[VISC], P[COUL], P[WS])
        domega = torque / P[INERTIA]
    l1 = P[L0] - s1
    vol1 = ph.chamber_volume(ph.muscle_volume(l1, P[V1], P[V2], P[V3], P[V4]), P[VH])
    dv1 = ph.muscle_volume_slope(l1, P[V1], P[V2], P[V3]) * (-ds1 * omega)
    dp1 = ph.pressure_rate(p1, vol1, dv1, m1, P[CHI], P[RGAS], P[TEMP])
    dp2 = 0.0
    if P[M2] > 0.5:
        l2 = P[L0] - s2
        vol2 = ph.chamber_volume(ph.muscle_volume(l2, P[V1], P[V2], P[V3], P[V4]), P[VH])
        dv2 = ph.muscle_volume_slope(l2, P[V1], P[V2], P[V3]) * (-ds2 * omega)
        dp2 = ph.pressure_rate(p2, vol2, dv2, m2, P[CHI], P[RGAS], P[TEMP])
    return dalpha, domega, dp1, dp2


@njit(cache=True)
def _hermite(x0, f0, x1, f1, h, s):
    s2 = s * s
    s3 = s2 * s
    return ((2.0 * s3 - 3.0 * s2 + 1.0) * x0 + (s3 - 2.0 * s2 + s) * h * f0
            + (-2.0 * s3 + 3.0 * s2) * x1 + (s3 - s2) * h * f1)


@njit(cache=True)
def _set_coil(d, coil, t_edge, P):
    """The coil changed at ``t_edge``: the spool follows after the switching delay.

    A newer coil change replaces a pending one, so a pulse shorter than the delay
    never moves the spool (a real valve does not respond to it either).
    """
    d[D_COIL] = coil
    if coil == d[D_SPOOL] and d[D_PENDING] < 0.5:
        return
    d[D_PENDING] = 1.0
    d[D_T_PENDING] = t_edge + P[TD]
    d[D_PENDING_VALUE] = coil


@njit(cache=True)
def set_inputs(x, d, supply, direct, P):
    """Set the plant's inputs from now (``d[D_T]``): the optocoupler supply, and a
    direct drive of the valve coil wired in parallel with the optocoupler's
    transistor (the ``valve`` role). The coil follows at once, the spool after the delay;
    when the optocoupler supply goes on and energises the coil, the coil follows after the
    start latency ``P[LAT]`` (``valve.start_latency_s``, 0 unless a set says otherwise)."""
    starting = supply and d[D_SUPPLY] < 0.5 and not direct
    d[D_SUPPLY] = 1.0 if supply else 0.0
    d[D_DIRECT] = 1.0 if direct else 0.0
    coil = 1.0 if (direct or (supply and ph.optocoupler_lit(x[0], P[BETA]))) else 0.0
    if coil != d[D_COIL]:
        _set_coil(d, coil, d[D_T] + (P[LAT] if starting and coil > 0.5 else 0.0), P)


@njit(cache=True)
def advance(x, d, P, n, dt, m, h_max, out, der, edges):
    """Advance the plant by ``n`` sample periods of ``dt``; write the true states.

    ``out[j] = (alpha, omega, p1, p2, spool, p_L)`` at ``t0 + j dt`` for ``j < n``
    (right-continuous: a switch at a sample instant shows in that sample), and,
    unless ``der`` has no rows, ``der[j] = (m1, m2, F1, F2)`` of that sample.
    The RK4 grid is ``m`` sample periods; no step is longer than ``h_max``. ``edges`` receives the times of the
    optocoupler edges in the block; returns how many there were (at most
    ``len(edges)`` are kept).
    """
    tol = 1e-9 * dt
    t0 = d[D_T]
    t = t0
    n_edges = 0
    f = np.empty(5)
    xs = np.empty(5)
    k1 = np.empty(5)
    f_valid = False
    j = 0
    first = 0
    while first < n:
        last = min(first + m, n)
        t_end = t0 + last * dt
        while True:
            # events due now
            if d[D_PENDING] > 0.5 and d[D_T_PENDING] <= t + tol:
                d[D_SPOOL] = d[D_PENDING_VALUE]
                d[D_PENDING] = 0.0
                f_valid = False
            if d[D_HELD] > 0.5 and d[D_T_RELEASE] <= t + tol:
                d[D_HELD] = 0.0
                f_valid = False
            if t >= t_end - tol:
                break
            t_target = min(t_end, t + h_max)
            if d[D_PENDING] > 0.5 and d[D_T_PENDING] < t_target:
                t_target = d[D_T_PENDING]
            if d[D_HELD] > 0.5 and d[D_T_RELEASE] < t_target:
                t_target = d[D_T_RELEASE]
            h = t_target - t
            spool = d[D_SPOOL]
            held = d[D_HELD]
            if not f_valid:
                a, b, c, e, l = motor_derivatives(x[0], x[1], x[2], x[3], x[4], spool, held, P)
                f[0] = a; f[1] = b; f[2] = c; f[3] = e; f[4] = l
            # RK4
            for i in range(5):
                k1[i] = f[i]
                xs[i] = x[i] + 0.5 * h * f[i]
            a2, b2, c2, e2, l2 = motor_derivatives(xs[0], xs[1], xs[2], xs[3], xs[4], spool, held, P)
            xs[0] = x[0] + 0.5 * h * a2; xs[1] = x[1] + 0.5 * h * b2
            xs[2] = x[2] + 0.5 * h * c2; xs[3] = x[3] + 0.5 * h * e2; xs[4] = x[4] + 0.5 * h * l2
            a3, b3, c3, e3, l3 = motor_derivatives(xs[0], xs[1], xs[2], xs[3], xs[4], spool, held, P)
            xs[0] = x[0] + h * a3; xs[1] = x[1] + h * b3
            xs[2] = x[2] + h * c3; xs[3] = x[3] + h * e3; xs[4] = x[4] + h * l3
            a4, b4, c4, e4, l4 = motor_derivatives(xs[0], xs[1], xs[2], xs[3], xs[4], spool, held, P)
            x1a = x[0] + h / 6.0 * (k1[0] + 2.0 * a2 + 2.0 * a3 + a4)
            x1w = x[1] + h / 6.0 * (k1[1] + 2.0 * b2 + 2.0 * b3 + b4)
            x1p = x[2] + h / 6.0 * (k1[2] + 2.0 * c2 + 2.0 * c3 + c4)
            x1q = x[3] + h / 6.0 * (k1[3] + 2.0 * e2 + 2.0 * e3 + e4)
            x1l = x[4] + h / 6.0 * (k1[4] + 2.0 * l2 + 2.0 * l3 + l4)
            g0, g1, g2, g3, g4 = motor_derivatives(x1a, x1w, x1p, x1q, x1l, spool, held, P)
            # optocoupler edge inside the step?
            if d[D_SUPPLY] > 0.5 and d[D_DIRECT] < 0.5:
                coil = 1.0 if ph.optocoupler_lit(x1a, P[BETA]) else 0.0
                if coil != d[D_COIL]:
                    kb0 = math.floor((x[0] + P[BETA]) / math.pi)
                    kb1 = math.floor((x1a + P[BETA]) / math.pi)
                    a_cross = max(kb0, kb1) * math.pi - P[BETA]
                    lo = 0.0
                    hi = 1.0
                    up = x1a > x[0]
                    for _ in range(40):
                        mid = 0.5 * (lo + hi)
                        am = _hermite(x[0], k1[0], x1a, g0, h, mid)
                        if (am < a_cross) == up:
                            lo = mid
                        else:
                            hi = mid
                    t_edge = t + hi * h
                    if n_edges < edges.shape[0]:
                        edges[n_edges] = t_edge
                    n_edges += 1
                    _set_coil(d, coil, t_edge, P)
                    if d[D_PENDING] > 0.5 and d[D_T_PENDING] < t + h - tol:
                        f_valid = True  # f at x is still valid: redo the step up to the switch
                        continue
            # output samples inside [t, t + h)
            t_next = t + h - tol
            want_der = der.shape[0] > 0
            if want_der:
                c0 = math.cos(x[0])
                s0 = math.sin(x[0])
            while j < n and t0 + j * dt < t_next:
                s = (t0 + j * dt - t) / h
                s2 = s * s
                s3 = s2 * s
                h01 = -2.0 * s3 + 3.0 * s2
                h00 = 1.0 - h01
                h10 = (s3 - 2.0 * s2 + s) * h
                h11 = (s3 - s2) * h
                out[j, 0] = h00 * x[0] + h10 * k1[0] + h01 * x1a + h11 * g0
                out[j, 1] = h00 * x[1] + h10 * k1[1] + h01 * x1w + h11 * g1
                out[j, 2] = h00 * x[2] + h10 * k1[2] + h01 * x1p + h11 * g2
                out[j, 3] = h00 * x[3] + h10 * k1[3] + h01 * x1q + h11 * g3
                out[j, 4] = spool
                out[j, 5] = valve_supply_pressure(h00 * x[4] + h10 * k1[4] + h01 * x1l + h11 * g4, P)
                if want_der:
                    delta = out[j, 0] - x[0]
                    if abs(delta) < 0.2:
                        ca, sa = ph.cos_sin_near(c0, s0, delta)
                    else:
                        ca = math.cos(out[j, 0])
                        sa = math.sin(out[j, 0])
                    m1, m2 = muscle_flows(out[j, 2], out[j, 3], out[j, 5], spool, P)
                    _a, f1, _b, f2, _c, _d = muscle_forces_cs(ca, sa, 0.0 if held > 0.5 else out[j, 1],
                                                               out[j, 2], out[j, 3], P)
                    der[j, 0] = m1
                    der[j, 1] = m2
                    der[j, 2] = f1
                    der[j, 3] = f2
                j += 1
            x[0] = x1a; x[1] = x1w; x[2] = x1p; x[3] = x1q; x[4] = x1l
            f[0] = g0; f[1] = g1; f[2] = g2; f[3] = g3; f[4] = g4
            f_valid = True
            t = t + h
        first = last
    d[D_T] = t0 + n * dt
    return n_edges


# ---------------------------------------------------------------- the plant object
class CrankPlant:
    """What every crank-motor plant sets up once (the 5/2 valve's :class:`MotorPlant`, the two
    valves' :class:`sim_backend.motor2v.Motor2VPlant`): the parameter set and the operator's
    settings, the packed vector, the stable step and the RK4 grid, the sample clock."""

    #: columns of the true states the plant's ``advance`` returns
    columns: tuple[str, ...] = STATE_COLUMNS
    #: the most muscles its valves put on the supply line at once (:func:`stable_step_s`)
    muscles_on_line: int = 1

    def __init__(self, parameters: MotorParameters | str, settings: MotorSettings | None,
                 sample_rate_hz: float, samples_per_step: int | None):
        if isinstance(parameters, str):
            parameters = load_motor_parameters(parameters)
        self.parameters = parameters
        self.settings = settings or MotorSettings()
        self.sample_rate_hz = float(sample_rate_hz)
        self.dt = 1.0 / self.sample_rate_hz
        self.P = pack_parameters(parameters, self.settings)
        self.h_max = stable_step_s(self.P, self.muscles_on_line)
        if samples_per_step is None:
            samples_per_step = max(1, min(MAX_SAMPLES_PER_STEP, int(self.h_max / self.dt)))
        if samples_per_step < 1:
            raise ValueError("samples_per_step must be >= 1")
        self.samples_per_step = int(samples_per_step)
        self.samples = 0
        self._buf = np.empty((0, len(self.columns)))
        self._edges = np.empty(0)

    @property
    def time_s(self) -> float:
        return self.samples * self.dt

    def _buffers(self, n: int, out: np.ndarray | None, derived: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Where ``advance`` writes ``n`` samples: ``out`` or a reused buffer, ``derived`` or none."""
        if out is None:
            if self._buf.shape[0] < n:
                self._buf = np.empty((n, len(self.columns)))
            out = self._buf[:n]
        if derived is None:
            derived = _NO_DERIVED
        elif derived.shape != (n, 4):
            raise ValueError(f"derived must have shape ({n}, 4), got {derived.shape}")
        return out, derived

    def _edge_log(self, n: int, edges_per_rev: int, columns: int = 0) -> np.ndarray:
        """The reused log the stepper writes ``n`` samples' coil edges to: room for every edge the
        shaft makes at :data:`MAX_SPEED_RPM` in ``n`` sample periods (:func:`edge_capacity`)."""
        need = edge_capacity(n, self.dt, edges_per_rev)
        if self._edges.shape[0] < need:
            self._edges = np.empty((need, columns) if columns else need)
        return self._edges

    def _tick(self, n: int) -> None:
        """``n`` samples done: the stepper's clock is t0 + n dt; keep it exact in samples to avoid drift."""
        self.samples += n
        self.d[D_T] = self.samples * self.dt   # both plants keep their clock in d[D_T] = d[0]

    d: np.ndarray


class MotorPlant(CrankPlant):
    """The crank motor as a stateful object that advances in sample periods.

    ``plant.advance(n)`` integrates ``n`` sample periods with the inputs as they
    are and returns the true states of those samples (a view into a reused
    buffer: copy what you keep). ``plant.set_optocoupler_supply(True)`` starts the
    motor from the current instant.
    """

    def __init__(self, parameters: MotorParameters | str = "default",
                 settings: MotorSettings | None = None, sample_rate_hz: float = TACHO_RATE_HZ,
                 samples_per_step: int | None = None):
        super().__init__(parameters, settings, sample_rate_hz, samples_per_step)
        self.x, self.d = initial_state(self.P, self.settings)
        _compile_now(self.P, self.dt)
        self.edge_times_s: list[float] = []

    @property
    def optocoupler_supply(self) -> bool:
        return bool(self.d[D_SUPPLY] > 0.5)

    @property
    def valve_direct(self) -> bool:
        return bool(self.d[D_DIRECT] > 0.5)

    def set_optocoupler_supply(self, on: bool) -> None:
        """Optocoupler supply on (the motor starts) or off (the valve falls back)."""
        set_inputs(self.x, self.d, bool(on), self.valve_direct, self.P)

    def set_valve_direct(self, on: bool) -> None:
        """Energise the 5/2 valve's coil directly, whatever the optocoupler says."""
        set_inputs(self.x, self.d, self.optocoupler_supply, bool(on), self.P)

    def optocoupler_lit(self, alpha_rad: np.ndarray) -> np.ndarray:
        """Whether the optocoupler is lit at these angles (its supply aside)."""
        return np.floor((alpha_rad + self.P[BETA]) / math.pi) % 2 == 0

    def advance(self, n: int, out: np.ndarray | None = None,
                derived: np.ndarray | None = None) -> np.ndarray:
        """True states of the next ``n`` samples, shape ``(n, 6)``, columns STATE_COLUMNS.

        With ``derived`` (shape ``(n, 4)``) the mass flows and forces of every
        sample are written there too, ``(m1, m2, F1, F2)``.
        """
        out, derived = self._buffers(n, out, derived)
        edges = self._edge_log(n, EDGES_PER_REV)
        ne = advance(self.x, self.d, self.P, n, self.dt, self.samples_per_step, self.h_max, out,
                     derived, edges)
        if ne > edges.shape[0]:
            raise RuntimeError(too_many_edges(ne, "optocoupler edges", n, self.dt))
        self.edge_times_s.extend(edges[:ne].tolist())
        self._tick(n)
        return out


#: the fastest the model turns the shaft, which sizes the stepper's edge logs: about four times the
#: fastest any shipped parameter set reaches (the two-valve motor at 8 bar and 100 %, lab set: 2417
#: rpm; the 5/2 motor: about 1700 rpm at 8 bar, 57-71 %, beta 80 deg), and above all the tacho reads on its
#: largest range (10 V x 713 rpm/V) (chosen) [rpm]
MAX_SPEED_RPM = 10_000.0
#: optocoupler edges per turn of the 5/2 motor: the half-disc lights it for half a turn
EDGES_PER_REV = 2
#: edge-log slots beyond the turns: part-turns at a block's ends, a shaft at rest on a switch point
EDGE_SLACK = 16


def edge_capacity(n: int, dt: float, edges_per_rev: int) -> int:
    """The most coil edges ``n`` sample periods of ``dt`` [s] hold: the turns the shaft makes at
    :data:`MAX_SPEED_RPM` in that time, ``edges_per_rev`` edges each, and :data:`EDGE_SLACK`. It
    follows the time the block spans, so no sample rate (47 kS/s or 1 S/s) can overflow it."""
    return EDGE_SLACK + math.ceil(MAX_SPEED_RPM / 60.0 * n * dt * edges_per_rev)


def too_many_edges(count: int, what: str, n: int, dt: float) -> str:
    """Why a block with more edges than :func:`edge_capacity` allows was refused."""
    return (f"{count} {what} in {n} samples ({n * dt:.3g} s): the shaft turned faster than the model's "
            f"{MAX_SPEED_RPM:g} rpm (check the parameter set)")


#: longest RK4 grid in sample periods, whatever the stability bound allows
MAX_SAMPLES_PER_STEP = 32
#: RK4 is stable on the negative real axis up to |lambda h| = 2.785; keep a margin
RK4_STABLE_LAMBDA_H = 2.0


def stable_step_s(P: np.ndarray, muscles_on_line: int = 1) -> float:
    """Longest stable RK4 step [s] for these parameters.

    The stiffest mode is a muscle settling in the laminar branch of the valve flow:
    ``lambda = chi R T / V_min * dm'/dp`` with ``dm'/dp = C rho0 sqrt(T0/T)
    sqrt(1 - x_l^2) / (1 - r_l)`` at the joint (independent of the pressure), the
    smallest muscle volume (full length) and the largest conductance. The Coulomb
    regularisation adds ``Tc / (w_s I)``, the braid friction's
    ``k_f P_sup r^2 / (v_s I)`` (its largest slope against the speed, two muscles).

    With a supply line ``V_L``, ``n`` muscles on it (``muscles_on_line``: one through the 5/2
    valve, up to two on the two-valve motor) settle together with the line while the regulator
    feeds it: with ``k = chi R T``, the inlet's slope ``g_in`` and the regulator's ``g_reg``,
    ``a = k g_in / V_min``, ``b = k g_in / V_L``, ``r = k g_reg / V_L``, the mode is the largest
    eigenvalue of ``[[-a, a], [n b, -(n b + r)]]``, ``(T + sqrt(T^2 - 4 a r)) / 2`` with
    ``T = a + n b + r`` (at least ``a``: the muscle's own mode); the step is also no longer than
    the largest conductance on both volumes, ``chi R T dm'/dp (1/V_min + 1/V_L)``, allows.
    """
    b = max(P[B_IN], P[B_OUT])
    xl = (P[LAM] - b) / (1.0 - b)
    slope = ph.RHO0_KG_M3 * math.sqrt(ph.T0_K / P[TEMP]) * math.sqrt(1.0 - xl * xl) / (1.0 - P[LAM])
    k = P[CHI] * P[RGAS] * P[TEMP]
    v_min = ph.chamber_volume(ph.muscle_volume(P[L0], P[V1], P[V2], P[V3], P[V4]), P[VH])
    g_in = max(P[C_IN_FWD] * P[FACTOR], P[C_IN_REV]) * slope
    lam_gas = k * max(g_in, P[C_OUT] * slope) / v_min
    if P[VL] > 0.0:
        g_reg = max(P[C_REG], P[C_REL]) * slope
        a, b_line, r = k * g_in / v_min, muscles_on_line * k * g_in / P[VL], k * g_reg / P[VL]
        trace = a + b_line + r
        coupled = 0.5 * (trace + math.sqrt(max(trace * trace - 4.0 * a * r, 0.0)))
        # and never longer than the largest conductance on both volumes allows, which keeps the
        # grid of the sets fitted with it
        lam_gas = max(lam_gas, coupled, k * max(g_in, P[C_OUT] * slope, g_reg) * (1.0 / v_min + 1.0 / P[VL]))
    lam_friction = P[COUL] / (P[WS] * P[INERTIA]) + P[VISC] / P[INERTIA]
    if P[KF] > 0.0:
        lam_friction += 2.0 * P[KF] * (P[PSUP] - P[PAMB]) * P[R] ** 2 / (P[VS] * P[INERTIA])
    return RK4_STABLE_LAMBDA_H / max(lam_gas, lam_friction)


def _compile_now(P: np.ndarray, dt: float) -> None:
    """Compile (or load from numba's cache) every kernel before a clock starts running:
    a first call must not stall a paced stream."""
    x, d = np.zeros(5), np.zeros(N_DISC)
    advance(x, d, P, 0, dt, 1, 1.0, np.empty((0, len(STATE_COLUMNS))), np.empty((0, 4)), np.empty(1))
    set_inputs(x, d, False, False, P)


def initial_state(P: np.ndarray, s: MotorSettings) -> tuple[np.ndarray, np.ndarray]:
    """The rig at rest before a run: muscle 1 on supply holds the shaft at its rest angle
    (``alpha = e``), muscle 2 at ambient, the supply line at the set pressure; in the
    vibration test the operator holds the shaft turned by the displacement."""
    x = np.array([P[E], 0.0, P[PSUP], P[PAMB], P[PSUP]])
    d = np.zeros(N_DISC)
    d[D_T_RELEASE] = math.inf
    if s.configuration == "vibration":
        x[0] = P[E] + math.radians(s.displacement_deg)
        d[D_HELD] = 1.0
        d[D_T_RELEASE] = s.release_at_s
    return x, d


# ---------------------------------------------------------------- one-call API
@dataclass
class MotorRun:
    """True states of a simulated run, one row per sample (``t_s[j] = j / rate``)."""

    sample_rate_hz: float
    t_s: np.ndarray
    alpha_rad: np.ndarray
    omega_rad_s: np.ndarray
    p1_pa: np.ndarray
    p2_pa: np.ndarray
    valve: np.ndarray
    mdot1_kg_s: np.ndarray
    mdot2_kg_s: np.ndarray
    force1_n: np.ndarray
    force2_n: np.ndarray
    edge_times_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    #: the supply line's pressure (the set pressure throughout without a line)
    p_line_pa: np.ndarray = field(default_factory=lambda: np.empty(0))

    @property
    def speed_rpm(self) -> np.ndarray:
        return self.omega_rad_s * RAD_S_TO_RPM


def simulate(configuration: str = "running", *, parameters: MotorParameters | str = "default",
             supply_pressure_bar: float = 7.0, spindle_pct: float = 100.0, beta_deg: float = 0.0,
             displacement_deg: float = 20.0, on_s: float = 0.1, off_s: float | None = None,
             release_at_s: float = 0.1, duration_s: float = 2.0, sample_rate_hz: float = TACHO_RATE_HZ,
             samples_per_step: int | None = None, derived: bool = True) -> MotorRun:
    """Run the plant from rest and return every true state at every sample.

    ``running``: the optocoupler supply goes on at ``on_s`` and off at ``off_s``
    (never, if None). ``vibration``: the shaft is held at ``displacement_deg``
    and released at ``release_at_s``.
    """
    vib = configuration == "vibration"
    settings = MotorSettings(configuration=configuration, supply_pressure_bar=supply_pressure_bar,
                             spindle_pct=spindle_pct, beta_deg=beta_deg,
                             displacement_deg=displacement_deg if vib else 0.0,
                             release_at_s=release_at_s if vib else math.inf)
    plant = MotorPlant(parameters, settings, sample_rate_hz, samples_per_step)
    n_total = int(round(duration_s * sample_rate_hz))
    states = np.empty((n_total, len(STATE_COLUMNS)))
    der: np.ndarray | None = np.empty((n_total, 4)) if derived else None
    on = int(round(on_s * sample_rate_hz)) if not vib else None
    off = int(round(off_s * sample_rate_hz)) if (off_s is not None and not vib) else None
    marks = sorted({0, n_total} | {k for k in (on, off) if k is not None and 0 <= k <= n_total})
    for a, b in zip(marks[:-1], marks[1:]):
        if a == on:
            plant.set_optocoupler_supply(True)
        if a == off:
            plant.set_optocoupler_supply(False)
        plant.advance(b - a, out=states[a:b], derived=None if der is None else der[a:b])
    if der is None:  # not computed: one read-only NaN column stands for all four
        der = np.broadcast_to(np.full(1, np.nan), (n_total, 4))
    return MotorRun(sample_rate_hz, np.arange(n_total) / sample_rate_hz,
                    states[:, 0], states[:, 1], states[:, 2], states[:, 3], states[:, 4],
                    der[:, 0], der[:, 1], der[:, 2], der[:, 3], np.asarray(plant.edge_times_s),
                    p_line_pa=states[:, 5])
