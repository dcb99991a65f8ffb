"""The equations of the crank-motor rig, one scalar function each.

Every function here is a pure function of floats, written once and used twice:
interpreted (the scipy reference integrator in :mod:`sim_backend.reference`, and
tests against hand calculations) and compiled into the fast stepper in
:mod:`sim_backend.motor` (``numba.extending.register_jitable`` leaves the Python
function as it is and lets jitted code inline it).

Units are SI throughout: Pa (absolute unless the name says ``rel``), m, m^3, kg/s,
rad, s. The equations and their sources: docs/model.md ("State and equations").

Sign convention (written down here, tested by an energy balance in the tests):
the crank angle ``alpha`` grows in the direction the motor is meant to run. The
strokes are ``s1 = r + r cos(alpha - e)`` and ``s2 = r + r cos(alpha - pi)``, where
``e`` is the crank phase error of muscle 1 (the start asymmetry). A muscle's
torque on the shaft is its pull times ``ds/dalpha`` (virtual work: a pulling muscle
does work ``F ds``), so with ``e = 0`` the muscle torque is
``r sin(alpha) (F2 - F1)``. Muscle 1 alone holds the shaft at ``alpha = e``.
"""

from __future__ import annotations

import math

from numba.extending import register_jitable

#: Reference state of ISO 6358: 20 C, 1 bar, 65 % relative humidity.
RHO0_KG_M3 = 1.185
T0_K = 293.15


@register_jitable
def crank_strokes(alpha, r, cos_e, sin_e):
    """Strokes of both muscles and their slopes against the crank angle.

    ``s1 = r + r cos(alpha - e)``, ``s2 = r + r cos(alpha - pi)`` (docs/model.md, with
    the phase error ``e`` of crank 1 as the documented start asymmetry, passed as
    ``cos e`` and ``sin e``). Returns ``(s1, ds1/dalpha, s2, ds2/dalpha)`` in m and m/rad.
    """
    return crank_strokes_cs(math.cos(alpha), math.sin(alpha), r, cos_e, sin_e)


@register_jitable
def crank_strokes_cs(ca, sa, r, cos_e, sin_e):
    """:func:`crank_strokes` from ``cos(alpha)`` and ``sin(alpha)``."""
    # cos(alpha - e) and sin(alpha - e) by the angle-difference identities
    s1 = r + r * (ca * cos_e + sa * sin_e)
    ds1 = -r * (sa * cos_e - ca * sin_e)
    # cos(alpha - pi) = -cos(alpha), sin(alpha - pi) = -sin(alpha)
    s2 = r - r * ca
    ds2 = r * sa
    return s1, ds1, s2, ds2


@register_jitable
def cos_sin_near(c0, s0, delta):
    """``(cos, sin)`` of ``a0 + delta`` from ``cos a0``, ``sin a0`` and a small ``delta``.

    Taylor series of ``cos delta`` and ``sin delta`` to the 8th order (error below
    3e-13 for ``|delta| <= 0.1``); beyond ``|delta| > 0.2`` use ``math.cos``.
    """
    d2 = delta * delta
    cd = 1.0 - d2 * (0.5 - d2 * (1.0 / 24.0 - d2 * (1.0 / 720.0 - d2 / 40320.0)))
    sd = delta * (1.0 - d2 * (1.0 / 6.0 - d2 * (1.0 / 120.0 - d2 / 5040.0)))
    return c0 * cd - s0 * sd, s0 * cd + c0 * sd


@register_jitable
def muscle_force(s, p_rel, c12, c11, c22, c21, c32, c31, c4):
    """Pull of a MAS-10 muscle [N] at stroke ``s`` [m] and relative pressure ``p_rel`` [Pa].

    ``F = (c12 + c11 P) s^3 + (c22 + c21 P) s^2 + (c32 + c31 P) s + c4 P``
    (docs/model.md; the coefficients are fitted to Festo's MuscleSim table by
    :func:`sim_backend.muscle.fit_force`), clipped at 0 because a muscle cannot push.
    """
    f = ((c12 + c11 * p_rel) * s * s * s + (c22 + c21 * p_rel) * s * s
         + (c32 + c31 * p_rel) * s + c4 * p_rel)
    return f if f > 0.0 else 0.0


@register_jitable
def muscle_volume(length, v1, v2, v3, v4):
    """Inner volume [m^3] at the current length [m]: ``V = v1 l^3 + v2 l^2 + v3 l + v4``."""
    return ((v1 * length + v2) * length + v3) * length + v4


@register_jitable
def muscle_volume_slope(length, v1, v2, v3):
    """``dV/dl`` [m^3/m] of :func:`muscle_volume`."""
    return (3.0 * v1 * length + 2.0 * v2) * length + v3


@register_jitable
def chamber_volume(muscle_volume_m3, hose_volume_m3):
    """Volume [m^3] the valve fills and vents for one muscle: ``V = V_muscle(l) + V_hose``.

    The hose from the 5/2 valve to the muscle and the muscle's end fittings hold air
    that is pressurised and vented with the muscle but does not change with its
    length, so it enters ``p' = chi/V (R_s T m' - p V')`` in ``V`` and not in ``V'``.
    """
    return muscle_volume_m3 + hose_volume_m3


@register_jitable
def iso6358_mass_flow(p_up, p_down, conductance, b, temperature, laminar_ratio):
    """Mass flow [kg/s] from ``p_up`` to ``p_down`` (absolute Pa) through a restriction.

    ISO 6358 in its standard form, with sonic conductance ``C`` [m^3/(s Pa)] and
    critical pressure ratio ``b``::

        m' = C p1 rho0 sqrt(T0/T1)                                   p2/p1 <= b (choked)
        m' = C p1 rho0 sqrt(T0/T1) sqrt(1 - ((p2/p1 - b)/(1 - b))^2)   b < p2/p1 <= 1

    The published report prints the subsonic branch without the square, which is
    discontinuous at ``p2/p1 = b``; this is the standard (continuous) form.

    Above ``laminar_ratio`` (about 0.999) the flow is linear in ``1 - p2/p1`` and
    matched in value at the joint, as the ISO 6358 orifice blocks of commercial
    simulators do: the square root's infinite slope at ``p2/p1 = 1`` would make
    the equations stiff exactly where a muscle settles. Flow reverses when
    ``p_down > p_up``: the roles swap and the sign changes.
    """
    sign = 1.0
    if p_down > p_up:
        p_up, p_down = p_down, p_up
        sign = -1.0
    if p_up <= 0.0 or conductance <= 0.0:
        return 0.0
    full = conductance * p_up * RHO0_KG_M3 * math.sqrt(T0_K / temperature)
    ratio = p_down / p_up
    if ratio <= b:
        return sign * full
    if ratio <= laminar_ratio:
        x = (ratio - b) / (1.0 - b)
        return sign * full * math.sqrt(1.0 - x * x)
    xl = (laminar_ratio - b) / (1.0 - b)
    at_joint = full * math.sqrt(1.0 - xl * xl)
    return sign * at_joint * (1.0 - ratio) / (1.0 - laminar_ratio)


@register_jitable
def regulator_flow(p_set, p_line, conductance, relief_conductance, b, temperature, laminar_ratio):
    """Mass flow [kg/s] a pressure regulator set to ``p_set`` passes into its line at ``p_line``
    (absolute Pa; negative: out of the line).

    Below the set pressure the main seat opens and the line fills as through a restriction of
    sonic conductance ``C`` from ``p_set`` (:func:`iso6358_mass_flow`; the regulator's droop
    is left out). Above it the main seat is shut: a non-relieving regulator (``C_r = 0``) takes
    nothing back, so air pushed back into the line by a muscle that is stretched stays there;
    a relieving one vents the excess through its relief seat, ``C_r`` from the line down to
    ``p_set``. A regulator passes air one way only, which is why the line and the muscle on
    supply act as one closed air spring while the muscle is stretched (docs/model.md).
    """
    if p_line <= p_set:
        return iso6358_mass_flow(p_set, p_line, conductance, b, temperature, laminar_ratio)
    return iso6358_mass_flow(p_set, p_line, relief_conductance, b, temperature, laminar_ratio)


@register_jitable
def series_conductance(c1, c2):
    """Two restrictions in series, ``1/C^2 = 1/C1^2 + 1/C2^2`` (ISO 6358-3, approximate)."""
    if c1 <= 0.0 or c2 <= 0.0:
        return 0.0
    return 1.0 / math.sqrt(1.0 / (c1 * c1) + 1.0 / (c2 * c2))


@register_jitable
def needle_conductance(opening, c_max, opening_scale, exponent):
    """Sonic conductance of the throttle's needle valve at a spindle opening (0..1).

    ``C = C_max (1 - exp(-(opening / opening_scale)^exponent))``: nearly shut for
    small openings, a steep rise through the middle turns, saturating once the
    seat no longer limits the flow. The shape is chosen (not published) so that
    the throttle acts far from proportionally, as the lab measured.
    """
    if opening <= 0.0:
        return 0.0
    return c_max * (1.0 - math.exp(-((opening / opening_scale) ** exponent)))


@register_jitable
def spindle_conductance(opening, c_max, dead_opening, exponent):
    """Sonic conductance of the one-way flow-control valve at a spindle opening (0..1).

    ``C = C_max ((o - o_d) / (1 - o_d))^n`` for ``o > o_d``, 0 below: the needle
    clears its seat only after the first turns (``o_d``, the dead opening), then the
    free annulus grows as a power ``n`` of the lift up to ``C_max`` at 100 %. Unlike
    :func:`needle_conductance` it keeps rising over the whole range, as the rig's
    early acceleration does (docs/model.md, the report: "the position of the spindle is not
    proportional to the factor of reduction, it is a nonlinear relationship").
    """
    if opening <= dead_opening:
        return 0.0
    x = (opening - dead_opening) / (1.0 - dead_opening)
    if x > 1.0:
        x = 1.0
    return c_max * x ** exponent


@register_jitable
def braid_friction(stroke_rate, p_rel, coefficient, smoothing):
    """Friction force [N] of a muscle's braid against its stroke rate ``s'`` [m/s].

    ``F_f = k_f max(P, 0) tanh(s' / v_s)``: the braid's threads and the rubber rub
    with a normal force that grows with the relative pressure ``P`` [Pa], so the
    friction is Coulomb-like (rate-independent) and proportional to ``P`` (the
    hysteresis of McKibben muscles, a few percent of the pull). ``k_f`` [N/Pa] is
    an effective friction area, ``v_s`` [m/s] the regularisation speed. The
    muscle's pull is ``F(s, P) - F_f``: lower while it contracts, higher while it
    is stretched, so the muscle dissipates ``F_f s'`` >= 0.
    """
    if coefficient <= 0.0 or p_rel <= 0.0:
        return 0.0
    return coefficient * p_rel * math.tanh(stroke_rate / smoothing)


@register_jitable
def shaft_inertia(base, attached, per_muscle, muscles):
    """Moment of inertia on the shaft [kg m^2]: ``I = I_base + I_att + n I_m``.

    ``I_base`` is the published shaft (with or without flywheel), ``I_att`` what
    turns with it in both configurations (the tachogenerator's rotor and its
    coupling), ``I_m`` each mounted muscle's moving end and linkage referred to
    the crank (``m r^2`` of the moving mass), ``n`` the muscles mounted (1 in the
    vibration test, 2 when running).
    """
    return base + attached + muscles * per_muscle


@register_jitable
def pressure_rate(p, volume, volume_rate, mass_flow, chi, gas_constant, temperature):
    """``p' = chi / V (R_s T m' - p V')``: polytropic pressure change of a muscle [Pa/s]
    (of the supply line too, whose volume does not change: ``V' = 0``)."""
    return chi / volume * (gas_constant * temperature * mass_flow - p * volume_rate)


@register_jitable
def loss_torque(omega, viscous, coulomb, omega_smooth):
    """Friction torque [N m]: viscous ``d omega`` plus Coulomb ``Tc tanh(omega / w_s)``.

    The Coulomb part is regularised over ``w_s`` (a few hundredths of rad/s) so the
    equations stay smooth; below that speed the shaft creeps instead of sticking.
    """
    t = viscous * omega
    if coulomb > 0.0:
        t += coulomb * math.tanh(omega / omega_smooth)
    return t


@register_jitable
def optocoupler_lit(alpha, beta):
    """True on the half-turn where the optocoupler is lit and the valve coil energised.

    With pre-shift ``beta`` = 0 the switch points are ``alpha = 0`` (to muscle 2) and
    ``alpha = pi`` (back to muscle 1); ``beta`` moves both earlier in the direction
    of rotation: lit for ``alpha`` in ``[-beta, pi - beta)`` modulo ``2 pi``.
    """
    half_turns = math.floor((alpha + beta) / math.pi)
    return half_turns % 2 == 0
