"""The model's additions beyond the published one (docs/model.md "Model additions"):
the inertia that turns with the shaft, the braid friction of the muscles, the hoses'
dead volume and the spindle throttle, each against a hand case, and the fast path against the reference
with all of them on."""

import math

import numpy as np
import pytest

from sim_backend.motor import INERTIA, MotorSettings, pack_parameters, simulate
from sim_backend.params import load_motor_parameters
from sim_backend.reference import simulate_reference

FS = 47000.0


@pytest.fixture(scope="module")
def full():
    """Every addition switched on, values of the order the lab's rig needs."""
    return load_motor_parameters("report").replace(
        model="spindle", viscous_n_m_s_per_rad=0.004, coulomb_n_m=0.0, attached_kg_m2=1.8e-4,
        linkage_per_muscle_kg_m2=1e-5, braid_friction_n_per_pa=1.5e-5, inlet_conductance_m3_per_s_pa=2.5e-8,
        needle_conductance_max_m3_per_s_pa=2e-8, spindle_dead_opening=0.3, spindle_exponent=1.5,
        outlet_conductance_m3_per_s_pa=0.6e-8, switching_delay_s=0.002, hose_volume_m3=1e-5)


def _crossing_frequency(run, after_s):
    w = run.omega_rad_s[run.t_s > after_s]
    up = np.flatnonzero((w[:-1] < 0) & (w[1:] >= 0))
    return run.sample_rate_hz / np.median(np.diff(up[:6]))


def test_packed_inertia_counts_the_muscles_mounted(full):
    vib = pack_parameters(full, MotorSettings(configuration="vibration"))
    run = pack_parameters(full, MotorSettings(configuration="running"))
    assert vib[INERTIA] == pytest.approx(full.shaft_kg_m2 + 1.8e-4 + 1e-5)
    assert run[INERTIA] == pytest.approx(full.running_kg_m2 + 1.8e-4 + 2e-5)


def test_attached_inertia_lowers_the_small_amplitude_frequency_as_one_over_sqrt_i():
    """Linear air spring k = r F(2r, P) on the shaft: f = sqrt(k / I) / 2 pi, so adding
    inertia scales f by sqrt(I_s / (I_s + I_att)), whatever k is."""
    base = load_motor_parameters("report").replace(viscous_n_m_s_per_rad=0.0)
    heavy = base.replace(attached_kg_m2=base.shaft_kg_m2)  # doubles the inertia
    kw = dict(supply_pressure_bar=7, displacement_deg=3, release_at_s=0.01, duration_s=0.5, derived=False)
    f0 = _crossing_frequency(simulate("vibration", parameters=base, **kw), 0.01)
    f1 = _crossing_frequency(simulate("vibration", parameters=heavy, **kw), 0.01)
    assert f1 / f0 == pytest.approx(1 / math.sqrt(2), rel=0.01)


def test_energy_balance_holds_with_braid_friction(full):
    """The logged pulls include the friction: their work is still the kinetic energy."""
    p = full.replace(viscous_n_m_s_per_rad=0.0)
    run = simulate("vibration", parameters=p, supply_pressure_bar=7, displacement_deg=40,
                   release_at_s=0.02, duration_s=0.3)
    inertia = pack_parameters(p, MotorSettings(configuration="vibration"))[INERTIA]
    kinetic = 0.5 * inertia * run.omega_rad_s**2
    r, e = p.crank_radius_m, math.radians(p.crank_phase_error_deg)
    power = run.force1_n * (-r * np.sin(run.alpha_rad - e)) * run.omega_rad_s
    work = np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(run.t_s))])
    assert kinetic.max() > 0.1
    assert np.max(np.abs(work - kinetic)) < 3e-3 * kinetic.max()
    # and it is dissipative: the ring-down loses energy where a lossless one keeps it
    peaks = [np.max(kinetic[(run.t_s > a) & (run.t_s < a + 0.07)]) for a in (0.02, 0.2)]
    assert peaks[1] < 0.6 * peaks[0]


def _ringdown_theta(params, bar, deg):
    run = simulate("vibration", parameters=params, supply_pressure_bar=bar, displacement_deg=deg,
                   release_at_s=0.01, duration_s=0.6, sample_rate_hz=10000.0, derived=False)
    w = run.omega_rad_s[run.t_s > 0.01]
    from scipy.signal import find_peaks
    idx, _ = find_peaks(w, height=0.05 * w.max())
    v = w[idx][:4]
    return math.log(v[0] / v[-1]) / (len(v) - 1)


def test_braid_friction_damps_most_at_the_lowest_pressure():
    """Friction k_f P against a stiffness r F(2r, P) that vanishes near 3.4 bar: the
    damping ratio rises as the pressure falls (the lab's vibration tests: D highest at 5 bar)."""
    p = load_motor_parameters("report").replace(viscous_n_m_s_per_rad=0.0, braid_friction_n_per_pa=1.5e-5)
    theta = {bar: _ringdown_theta(p, bar, 40) for bar in (5, 8)}
    assert theta[5] > 1.3 * theta[8] > 0.05
    # rate-independent: the decrement hardly depends on the amplitude (a Coulomb
    # friction on the shaft would damp the small one far more)
    assert _ringdown_theta(p, 8, 20) == pytest.approx(theta[8], rel=0.25)


def test_spindle_throttle_speeds_up_the_first_half_turn_over_the_whole_range(full):
    """docs/model.md, "What the lab observed": "the acceleration [is] faster with a more
    open flow-control valve. Caused by a quicker pressure evolution in the actuator": the first switch comes sooner at every
    step from 57 to 100 % (the needle model saturates above 57 % and shows no difference)."""
    first = []
    for sp in (57, 71, 86, 100):
        run = simulate("running", parameters=full, supply_pressure_bar=8, spindle_pct=sp, beta_deg=16,
                       on_s=0.05, duration_s=0.3, sample_rate_hz=10000.0, derived=False)
        first.append(run.edge_times_s[0] - 0.05)
    assert all(b < a - 0.001 for a, b in zip(first, first[1:])), first


def test_fast_path_agrees_with_the_reference_with_every_addition(full):
    kw = dict(parameters=full, supply_pressure_bar=8, spindle_pct=71, beta_deg=16, on_s=0.05,
              off_s=0.45, duration_s=0.7)
    fast, ref = simulate("running", **kw), simulate_reference("running", **kw)
    diff = fast.speed_rpm - ref.speed_rpm
    assert np.sqrt(np.mean(diff**2)) < 0.005 * np.mean(np.abs(ref.speed_rpm))
    assert len(fast.edge_times_s) == len(ref.edge_times_s) > 5
    assert np.max(np.abs(fast.edge_times_s - ref.edge_times_s)) < 2 / FS
    vib = dict(parameters=full, supply_pressure_bar=5, displacement_deg=20, release_at_s=0.01, duration_s=0.3)
    fast, ref = simulate("vibration", **vib), simulate_reference("vibration", **vib)
    assert np.max(np.abs(fast.speed_rpm - ref.speed_rpm)) < 1e-3 * np.abs(ref.speed_rpm).max()


def _first_switch_s(params):
    run = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=100, beta_deg=32, on_s=0.0,
                   duration_s=0.25, sample_rate_hz=10000.0, derived=False)
    return run.edge_times_s[0]


def test_the_first_switch_is_set_by_the_escape_from_the_dead_point():
    """docs/model.md "The start": the shaft leaves the dead point exponentially from the torque
    arm r sin(e), so each halving of the crank phase error e adds about the same time to the
    first switch (t ~ ln(1/e) / lambda); halving the inlet's, the exhaust's or the throttle's
    conductance moves it less than one halving of e (at the lab set's e)."""
    lab = load_motor_parameters("lab")
    e = lab.crank_phase_error_deg
    t = [_first_switch_s(lab.replace(crank_phase_error_deg=x)) for x in (4 * e, 2 * e, e)]
    assert t[0] < t[1] < t[2]
    assert (t[2] - t[1]) == pytest.approx(t[1] - t[0], rel=0.3)
    assert t[1] - t[0] > 0.01
    for key in ("inlet_conductance_m3_per_s_pa", "outlet_conductance_m3_per_s_pa",
                "needle_conductance_max_m3_per_s_pa"):
        halved = lab.replace(**{key: getattr(lab, key) / 2})
        assert abs(_first_switch_s(halved) - t[2]) < t[2] - t[1], key


def test_hose_volume_slows_the_plant_s_filling_as_the_hand_case():
    """Just after the spool switches at the start, the shaft is still at rest (V' = 0) and
    muscle 2 fills choked, the same mass flow whatever the hose: p' = chi R T m' / (V + V_h),
    so its pressure first rises in the ratio of the chamber volumes."""
    from sim_backend import physics as ph
    from sim_backend.motor import E, L0, R, V1, V2, V3, V4

    base = load_motor_parameters("lab")
    slopes = {}
    for hose in (0.0, 1e-5, 3e-5):
        p = base.replace(hose_volume_m3=hose)
        run = simulate("running", parameters=p, supply_pressure_bar=7, spindle_pct=100, beta_deg=32, on_s=0.0,
                       duration_s=0.02, derived=False)
        k = int(np.flatnonzero(np.diff(run.valve) != 0)[0]) + 1   # the spool's first switch
        slopes[hose] = (run.p2_pa[k + 20] - run.p2_pa[k]) / (run.t_s[k + 20] - run.t_s[k])
        assert abs(run.omega_rad_s[k + 20]) < 1e-3
    P = pack_parameters(base, MotorSettings(supply_pressure_bar=7))
    *_s1, s2, _ds2 = ph.crank_strokes_cs(math.cos(P[E]), math.sin(P[E]), P[R], math.cos(P[E]), math.sin(P[E]))
    muscle = ph.muscle_volume(P[L0] - s2, P[V1], P[V2], P[V3], P[V4])
    for hose in (1e-5, 3e-5):
        assert slopes[0.0] / slopes[hose] == pytest.approx((muscle + hose) / muscle, rel=0.01)
