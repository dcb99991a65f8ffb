"""The equations of the crank motor against tables, hand calculations and analytic cases."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sim_backend import physics as ph
from sim_backend.muscle import fit_force, fit_volume, force_table, volume_table

C, B, T, LAM = 1e-8, 0.3, 293.15, 0.999
BAR = 1e5


def flow(p1, p2, c=C, b=B):
    return ph.iso6358_mass_flow(p1, p2, c, b, T, LAM)


def test_force_fit_matches_musclesim_table():
    fit, table = fit_force(), force_table()
    p, s = np.meshgrid(table.pressure_pa, table.stroke_m, indexing="ij")
    cells = table.force_n > 0
    err = fit(s, p) - table.force_n
    rms = np.sqrt(np.mean(err[cells] ** 2))
    assert 4.0 < rms < 5.0  # the model notes: an SI least-squares fit gives an RMS near 4.6 N
    # the rig's working range: 0 to 15 % contraction (44 mm), 5 to 8 bar supply
    work = cells & (s <= 0.045 + 1e-12) & (p >= 5 * BAR)
    assert np.abs(err[work]).max() < 15.0
    # the rig's figures: 630 N at 0 %, 200 N at 15 % contraction, at 8 bar
    assert fit(0.0, 8 * BAR) == pytest.approx(630, rel=0.02)
    assert fit(0.044, 8 * BAR) == pytest.approx(200, rel=0.05)


def test_force_is_clipped_at_zero():
    fit = fit_force()
    assert fit(0.070, 1 * BAR) == 0.0   # far beyond what the muscle can pull at 1 bar
    assert ph.muscle_force(0.070, 1 * BAR, *fit.as_tuple()) == 0.0
    assert ph.muscle_force(0.0, 0.0, *fit.as_tuple()) == 0.0


def test_volume_fit_matches_musclesim_table():
    fit = fit_volume()
    length, volume = volume_table()
    err = fit(length) - volume
    assert np.sqrt(np.mean(err**2)) < 0.02 * volume.mean()
    assert np.abs(err).max() < 0.03 * volume.max()
    # the scalar function and its slope agree with the polynomial
    v = fit.as_tuple()
    assert ph.muscle_volume(0.28, *v) == pytest.approx(float(fit(0.28)))
    h = 1e-6
    slope = (ph.muscle_volume(0.28 + h, *v) - ph.muscle_volume(0.28 - h, *v)) / (2 * h)
    assert ph.muscle_volume_slope(0.28, *v[:3]) == pytest.approx(slope, rel=1e-6)


def test_choked_flow_value():
    p1 = 9e5
    expected = C * p1 * ph.RHO0_KG_M3 * math.sqrt(ph.T0_K / T)
    assert flow(p1, 0.2 * p1) == pytest.approx(expected)
    assert flow(p1, B * p1) == pytest.approx(expected)
    assert flow(p1, 1e5) == pytest.approx(expected)  # 1/9 < b: choked


def test_flow_is_continuous_at_b_and_at_the_laminar_joint():
    p1 = 8e5
    for r in (B, LAM):
        lo, hi = flow(p1, (r - 1e-9) * p1), flow(p1, (r + 1e-9) * p1)
        assert hi == pytest.approx(lo, rel=1e-5)
    assert flow(p1, p1) == 0.0


@settings(max_examples=200, deadline=None)
@given(st.floats(1e5, 1e6), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_flow_monotone_in_downstream_pressure(p1, r_a, r_b):
    lo, hi = sorted((r_a, r_b))
    assert flow(p1, lo * p1) >= flow(p1, hi * p1) - 1e-15


@settings(max_examples=200, deadline=None)
@given(st.floats(1e4, 1e6), st.floats(1e4, 1e6))
def test_flow_reverses_with_the_pressures(p1, p2):
    assert flow(p1, p2) == pytest.approx(-flow(p2, p1), abs=1e-18)
    assert math.copysign(1.0, flow(p1, p2)) == (1.0 if p1 >= p2 else -1.0) or p1 == p2


def test_series_conductance():
    assert ph.series_conductance(1e-8, 1e-8) == pytest.approx(1e-8 / math.sqrt(2))
    assert ph.series_conductance(1e-8, 1e-4) == pytest.approx(1e-8, rel=1e-6)
    assert ph.series_conductance(1e-8, 0.0) == 0.0


def test_needle_valve_is_far_from_proportional():
    c = [ph.needle_conductance(o, 3e-8, 0.644, 3.0) for o in (0.0, 0.43, 0.57, 0.71, 1.0)]
    assert c[0] == 0.0
    assert c[2] == pytest.approx(1.5e-8, rel=0.01)  # half the maximum at 57 %
    assert c[2] / c[1] > 1.5                        # sharp drop below 57 %
    assert c[4] / c[3] < 1.5                        # saturating above


def _fill(v, p0, ps, t_end, n, chi=1.26, r_gas=288.0):
    """Fill a fixed volume through one valve with a plain RK4 loop of the test's own."""
    def f(p):
        return ph.pressure_rate(p, v, 0.0, flow(ps, p), chi, r_gas, T)
    p, h = p0, t_end / n
    out = [p]
    for _ in range(n):
        k1 = f(p); k2 = f(p + h / 2 * k1); k3 = f(p + h / 2 * k2); k4 = f(p + h * k3)
        p += h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(p)
    return np.linspace(0, t_end, n + 1), np.array(out)


def test_filling_a_fixed_volume_follows_the_analytic_solution():
    """Choked: the pressure rises linearly; subsonic: p = ps (b + (1 - b) sin(c (t - t_b)))."""
    v, ps, p0 = 3e-5, 9e5, 1e5
    chi, r_gas = 1.26, 288.0
    k = chi * r_gas * T / v * C * ph.RHO0_KG_M3 * math.sqrt(ph.T0_K / T)  # [1/s]
    t_b = (B * ps - p0) / (k * ps)              # end of the choked phase
    c = k / (1 - B)
    t_lam = t_b + math.asin((LAM - B) / (1 - B)) / c
    t, p = _fill(v, p0, ps, t_lam, 20000)
    analytic = np.where(t <= t_b, p0 + k * ps * t,
                        ps * (B + (1 - B) * np.sin(c * np.clip(t - t_b, 0, None))))
    assert np.max(np.abs(p - analytic)) < 1e-4 * ps
    # and it settles at the supply pressure, never above it
    t2, p2 = _fill(v, p0, ps, 5 * t_lam, 20000)
    assert p2[-1] == pytest.approx(ps, rel=1e-6)
    assert p2.max() <= ps * (1 + 1e-9)


def test_crank_strokes_and_sign_convention():
    r = 0.022
    s1, ds1, s2, ds2 = ph.crank_strokes(0.0, r, 1.0, 0.0)
    assert (s1, s2) == pytest.approx((2 * r, 0.0))
    s1, ds1, s2, ds2 = ph.crank_strokes(math.pi / 2, r, 1.0, 0.0)
    assert (s1, ds1, s2, ds2) == pytest.approx((r, -r, r, r))
    # slopes are the derivatives of the strokes, with a phase error too
    e, a, h = math.radians(3), 1.1, 1e-7
    ce, se = math.cos(e), math.sin(e)
    plus, minus = ph.crank_strokes(a + h, r, ce, se), ph.crank_strokes(a - h, r, ce, se)
    mid = ph.crank_strokes(a, r, ce, se)
    assert mid[1] == pytest.approx((plus[0] - minus[0]) / (2 * h), rel=1e-6)
    assert mid[3] == pytest.approx((plus[2] - minus[2]) / (2 * h), rel=1e-6)
    assert mid[0] == pytest.approx(r + r * math.cos(a - e))


def test_optocoupler_half_turns():
    beta = math.radians(20)
    assert ph.optocoupler_lit(0.0, 0.0)
    assert not ph.optocoupler_lit(-1e-9, 0.0)
    assert ph.optocoupler_lit(-beta + 1e-9, beta)      # switches beta earlier
    assert not ph.optocoupler_lit(math.pi - beta + 1e-9, beta)
    assert ph.optocoupler_lit(2 * math.pi + 0.1, 0.0)


def test_loss_torque():
    assert ph.loss_torque(10.0, 0.035, 0.0, 0.05) == pytest.approx(0.35)
    assert ph.loss_torque(10.0, 0.0, 0.004, 0.05) == pytest.approx(0.004)
    assert ph.loss_torque(-10.0, 0.0, 0.004, 0.05) == pytest.approx(-0.004)
    assert ph.loss_torque(0.0, 0.035, 0.004, 0.05) == 0.0


def test_spindle_valve_rises_over_the_whole_range():
    c_max, dead, n = 4e-8, 0.3, 1.5
    openings = np.linspace(0.0, 1.0, 101)
    c = np.array([ph.spindle_conductance(o, c_max, dead, n) for o in openings])
    assert np.all(c[openings <= dead] == 0.0)           # the needle still on its seat
    assert ph.spindle_conductance(1.0, c_max, dead, n) == pytest.approx(c_max)
    # the power law by hand, halfway through the lift
    assert ph.spindle_conductance(0.65, c_max, dead, n) == pytest.approx(c_max * 0.5**1.5)
    lifted = c[openings > dead]
    assert np.all(np.diff(lifted) > 0)                   # rises at every step up to 100 %
    # far from proportional, and no saturation between 57 and 100 % (unlike the needle model)
    c57, c100 = (ph.spindle_conductance(o, c_max, dead, n) for o in (0.57, 1.0))
    assert c100 / c57 > 2.0
    assert ph.spindle_conductance(1.2, c_max, dead, n) == pytest.approx(c_max)  # clipped at fully open


def test_braid_friction_is_pressure_proportional_and_dissipative():
    k, vs = 2e-5, 0.005
    # far above the regularisation speed it is Coulomb-like: k P, whatever the rate
    assert ph.braid_friction(1.0, 5 * BAR, k, vs) == pytest.approx(k * 5 * BAR, rel=1e-9)
    assert ph.braid_friction(0.2, 5 * BAR, k, vs) == pytest.approx(k * 5 * BAR, rel=1e-9)
    assert ph.braid_friction(1.0, 8 * BAR, k, vs) == pytest.approx(1.6 * ph.braid_friction(1.0, 5 * BAR, k, vs))
    # odd in the stroke rate, tanh-regularised through zero
    assert ph.braid_friction(-0.3, 6 * BAR, k, vs) == -ph.braid_friction(0.3, 6 * BAR, k, vs)
    assert ph.braid_friction(0.0, 6 * BAR, k, vs) == 0.0
    assert ph.braid_friction(vs, 6 * BAR, k, vs) == pytest.approx(k * 6 * BAR * math.tanh(1.0))
    # it only takes energy out: F_f s' >= 0 for every rate
    for rate in (-1.0, -1e-3, 1e-4, 0.5):
        assert ph.braid_friction(rate, 7 * BAR, k, vs) * rate >= 0.0
    # no friction without pressure or without a coefficient
    assert ph.braid_friction(1.0, 0.0, k, vs) == 0.0
    assert ph.braid_friction(1.0, -0.2 * BAR, k, vs) == 0.0
    assert ph.braid_friction(1.0, 6 * BAR, 0.0, vs) == 0.0


def test_shaft_inertia_adds_what_turns_with_the_shaft():
    assert ph.shaft_inertia(2.347e-4, 1e-4, 2e-5, 1.0) == pytest.approx(3.547e-4)
    assert ph.shaft_inertia(55.25e-4, 1e-4, 2e-5, 2.0) == pytest.approx(56.65e-4)
    assert ph.shaft_inertia(55.25e-4, 0.0, 0.0, 2.0) == 55.25e-4


def test_hose_volume_adds_to_the_muscle_and_slows_the_filling():
    assert ph.chamber_volume(3e-5, 1e-5) == pytest.approx(4e-5)
    # choked filling of a fixed volume: p' = chi R T m' / V, so twice the volume, half the rate
    m = flow(9e5, 2e5)
    rate = [ph.pressure_rate(2e5, ph.chamber_volume(2e-5, h), 0.0, m, 1.26, 288.0, T) for h in (0.0, 2e-5)]
    assert rate[1] == pytest.approx(rate[0] / 2)
