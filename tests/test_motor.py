"""The simulated crank motor as a whole: energy, speeds, frequencies, and the fast
path against the scipy reference."""

import math

import numpy as np
import pytest

from sim_backend import physics as ph
from sim_backend.motor import INERTIA, MotorPlant, MotorSettings, pack_parameters, simulate
from sim_backend.params import ParameterError, load_motor_parameters
from sim_backend.reference import simulate_reference

LAB_VIBRATION_HZ = {5: 9.6, 6: 12.1, 7: 14.6, 8: 16.6}  # the lab's a20 runs


@pytest.fixture(scope="module")
def lossless():
    return load_motor_parameters("default").replace(viscous_n_m_s_per_rad=0.0, coulomb_n_m=0.0,
                                                    braid_friction_n_per_pa=0.0)


def _inertia(params, configuration):
    """The shaft's inertia as the plant packs it (published part plus what turns with it)."""
    return pack_parameters(params, MotorSettings(configuration=configuration))[INERTIA]


def _muscle_work(run, params):
    """Work of both muscles on the shaft, integrated from the true states (trapezoid)."""
    r, e = params.crank_radius_m, math.radians(params.crank_phase_error_deg)
    ds1 = -r * np.sin(run.alpha_rad - e)
    ds2 = r * np.sin(run.alpha_rad)
    power = (run.force1_n * ds1 + run.force2_n * ds2) * run.omega_rad_s
    return np.concatenate([[0.0], np.cumsum(0.5 * (power[1:] + power[:-1]) * np.diff(run.t_s))])


def test_energy_balance_without_losses(lossless):
    run = simulate("running", parameters=lossless, supply_pressure_bar=6, spindle_pct=71,
                   beta_deg=16, on_s=0.05, off_s=1.0, duration_s=1.5)
    kinetic = 0.5 * _inertia(lossless, "running") * run.omega_rad_s**2
    work = _muscle_work(run, lossless)
    scale = kinetic.max()
    assert scale > 1.0  # it really ran (joules)
    assert np.max(np.abs(work - (kinetic - kinetic[0]))) < 2e-3 * scale


def test_energy_balance_vibration(lossless):
    run = simulate("vibration", parameters=lossless, supply_pressure_bar=7, displacement_deg=40,
                   release_at_s=0.02, duration_s=0.3)
    kinetic = 0.5 * _inertia(lossless, "vibration") * run.omega_rad_s**2
    work = _muscle_work(run, lossless)
    assert kinetic.max() > 0.1
    assert np.max(np.abs(work - kinetic)) < 2e-3 * kinetic.max()


def test_losses_take_energy_out():
    p = load_motor_parameters("default")
    run = simulate("vibration", parameters=p, supply_pressure_bar=7, displacement_deg=40,
                   release_at_s=0.02, duration_s=0.6)
    kinetic = 0.5 * _inertia(p, "vibration") * run.omega_rad_s**2
    assert (kinetic - _muscle_work(run, p))[-1] < -0.05  # the work done exceeds what is left


def test_muscle_one_holds_the_shaft_at_rest():
    plant = MotorPlant("default", MotorSettings(supply_pressure_bar=7))
    states = plant.advance(4700)
    e = math.radians(plant.parameters.crank_phase_error_deg)
    assert np.allclose(states[:, 0], e, atol=1e-6)
    assert np.allclose(states[:, 1], 0.0, atol=1e-6)
    # muscle 1 on supply (at its dead point it holds the shaft whatever it pulls), muscle 2 vented
    assert np.allclose(states[:, 2], plant.parameters.ambient_pa + 7e5, rtol=1e-6)
    assert np.allclose(states[:, 3], plant.parameters.ambient_pa, rtol=1e-6)


@pytest.fixture(scope="module")
def steady_speeds():
    speeds = {}
    for p in (5, 6, 7, 8):
        run = simulate("running", supply_pressure_bar=p, spindle_pct=71, beta_deg=16,
                       on_s=0.05, duration_s=4.0, derived=False)
        speeds[p] = run.speed_rpm
    return speeds


def test_motor_reaches_a_steady_speed_faster_at_higher_pressure(steady_speeds):
    n = 47000
    means = {}
    for p, w in steady_speeds.items():
        late, later = w[2 * n:3 * n].mean(), w[3 * n:4 * n].mean()
        assert late > 200
        assert abs(later - late) < 0.01 * late       # steady
        means[p] = later
    assert means[5] < means[6] < means[7] < means[8]
    assert 300 < means[8] < 1500                     # the order the rig shows


def test_the_sign_of_the_asymmetry_decides_whether_the_motor_starts():
    kw = dict(supply_pressure_bar=7, spindle_pct=71, beta_deg=0, on_s=0.05, duration_s=1.0,
              derived=False)
    forwards = simulate("running", **kw)
    assert forwards.speed_rpm[-4700:].mean() > 200
    p = load_motor_parameters("default").replace(crank_phase_error_deg=-3.0)
    stuck = simulate("running", parameters=p, **kw)
    # resting 3 deg before the switch point, the optocoupler stays dark: muscle 1 holds on
    assert np.abs(stuck.speed_rpm).max() < 1.0


def test_vibration_frequency_rises_with_pressure_near_the_lab_values():
    freqs = {}
    for p in (5, 6, 7, 8):
        run = simulate("vibration", supply_pressure_bar=p, displacement_deg=20, release_at_s=0.02,
                       duration_s=1.0, derived=False)
        w = run.omega_rad_s[run.t_s > 0.02]
        up = np.flatnonzero((w[:-1] < 0) & (w[1:] >= 0))
        freqs[p] = 47000 / np.median(np.diff(up[:4]))
    assert freqs[5] < freqs[6] < freqs[7] < freqs[8]
    for p, f in freqs.items():
        # the lab set (the default) is calibrated to these within 10 % (benchmarks/fidelity.py)
        assert 0.9 * LAB_VIBRATION_HZ[p] < f < 1.1 * LAB_VIBRATION_HZ[p]


def test_fast_path_agrees_with_the_reference_integration():
    kw = dict(supply_pressure_bar=7, spindle_pct=86, beta_deg=48, on_s=0.05, off_s=0.5,
              duration_s=0.8)
    fast = simulate("running", **kw)
    ref = simulate_reference("running", **kw)
    diff = fast.speed_rpm - ref.speed_rpm
    assert np.sqrt(np.mean(diff**2)) < 0.005 * np.mean(np.abs(ref.speed_rpm))
    assert len(fast.edge_times_s) == len(ref.edge_times_s) > 5
    assert np.max(np.abs(fast.edge_times_s - ref.edge_times_s)) < 2 / 47000
    assert np.max(np.abs(fast.p1_pa - ref.p1_pa)) < 0.005 * 8e5


def test_fast_path_agrees_with_the_reference_vibration():
    kw = dict(supply_pressure_bar=6, displacement_deg=40, release_at_s=0.01, duration_s=0.3)
    fast, ref = simulate("vibration", **kw), simulate_reference("vibration", **kw)
    assert np.max(np.abs(fast.speed_rpm - ref.speed_rpm)) < 1e-3 * np.abs(ref.speed_rpm).max()


def test_step_size_does_not_change_the_answer():
    kw = dict(supply_pressure_bar=8, spindle_pct=57, beta_deg=32, on_s=0.05, duration_s=1.0,
              derived=False)
    fine, coarse = simulate("running", samples_per_step=1, **kw), simulate("running", **kw)
    assert np.max(np.abs(fine.speed_rpm - coarse.speed_rpm)) < 0.05


def test_valve_follows_the_optocoupler_after_the_delay():
    p = load_motor_parameters("default")
    run = simulate("running", supply_pressure_bar=7, spindle_pct=86, beta_deg=0, on_s=0.05,
                   duration_s=0.5)
    edges = run.edge_times_s
    switches = run.t_s[1:][np.diff(run.valve) != 0]
    # first switch: supply on at 0.05 s (muscle 1 rests where the optocoupler is lit)
    assert switches[0] == pytest.approx(0.05 + p.switching_delay_s, abs=1.5 / 47000)
    assert len(edges) >= 4 and len(switches) == len(edges) + 1   # the spool follows every edge
    for t_sw, t_edge in zip(switches[1:], edges):
        assert t_sw == pytest.approx(t_edge + p.switching_delay_s, abs=1.5 / 47000)


def test_report_parameter_set_is_the_published_one():
    rep = load_motor_parameters("report")
    assert rep.viscous_n_m_s_per_rad == 0.035 and rep.coulomb_n_m == 0.0 and rep.model == "factor"
    run = simulate("running", parameters=rep, supply_pressure_bar=8, spindle_pct=100, beta_deg=0,
                   on_s=0.05, duration_s=3.0, derived=False)
    assert 300 < run.speed_rpm[-47000:].mean() < 900   # the lab's rig: roughly 600 rpm at 8 bar


def test_bad_parameters_are_refused():
    with pytest.raises(ParameterError, match="throttle.model"):
        load_motor_parameters("default").replace(model="magic")
    with pytest.raises(ParameterError, match="no parameter set"):
        load_motor_parameters("nonsense")
    with pytest.raises(ValueError, match="8 bar"):
        MotorSettings(supply_pressure_bar=9)


def test_stable_step_bound_follows_the_conductance():
    # an ideal supply: with a line the bound is the line's coupled mode
    # (tests/test_model_structure.py checks it against the Jacobian)
    p = load_motor_parameters("default").replace(line_volume_m3=0.0)
    base = MotorPlant(p)
    # the bound follows the largest conductance (the check valve's back-flow passes the 5/2 valve's inlet)
    c = max(p.inlet_conductance_m3_per_s_pa, p.outlet_conductance_m3_per_s_pa)
    big = MotorPlant(p.replace(outlet_conductance_m3_per_s_pa=4 * c))
    assert big.h_max == pytest.approx(base.h_max / 4, rel=1e-6)
    assert big.samples_per_step < base.samples_per_step
    assert ph.RHO0_KG_M3 == 1.185


@pytest.mark.parametrize("force_scale", [1.0, 0.6])
def test_logged_forces_and_flows_match_the_equations(force_scale):
    """The stepper's per-sample forces and flows against the interpreted functions; ``muscle.force_scale``
    scales MuscleSim's force, not the braid friction."""
    from sim_backend.motor import muscle_flows, pack_parameters
    from sim_backend.muscle import fit_force

    p = load_motor_parameters("default").replace(force_scale=force_scale)
    run = simulate("running", supply_pressure_bar=7, spindle_pct=86, beta_deg=48, on_s=0.05,
                   duration_s=0.6, parameters=p)
    P = pack_parameters(p, MotorSettings(supply_pressure_bar=7, spindle_pct=86, beta_deg=48))
    r, e = p.crank_radius_m, math.radians(p.crank_phase_error_deg)
    s1 = r + r * np.cos(run.alpha_rad - e)
    s2 = r - r * np.cos(run.alpha_rad)
    fit = fit_force()
    if force_scale != 1.0:
        unscaled = fit
        fit = fit.scaled(force_scale)
        assert fit(0.01, 5e5) == pytest.approx(force_scale * unscaled(0.01, 5e5), rel=1e-12)
    # the pull is MuscleSim's force less the braid friction at the stroke rate, clipped at 0
    friction = np.vectorize(lambda rate, p_rel: ph.braid_friction(rate, p_rel, p.braid_friction_n_per_pa,
                                                                   p.braid_friction_smoothing_m_per_s))
    rate1 = -r * np.sin(run.alpha_rad - e) * run.omega_rad_s
    rate2 = r * np.sin(run.alpha_rad) * run.omega_rad_s
    p1, p2 = run.p1_pa - p.ambient_pa, run.p2_pa - p.ambient_pa
    assert p.braid_friction_n_per_pa > 0
    assert np.allclose(run.force1_n, np.maximum(fit(s1, p1) - friction(rate1, p1), 0.0), atol=1e-6)
    assert np.allclose(run.force2_n, np.maximum(fit(s2, p2) - friction(rate2, p2), 0.0), atol=1e-6)
    for j in range(0, len(run.t_s), 997):
        m1, m2 = muscle_flows(run.p1_pa[j], run.p2_pa[j], run.p_line_pa[j], run.valve[j], P)
        assert (run.mdot1_kg_s[j], run.mdot2_kg_s[j]) == pytest.approx((m1, m2), rel=1e-9, abs=1e-15)


def test_cos_sin_near():
    for a0 in (0.0, 1.0, -2.5, 900.0):
        for delta in (0.0, 1e-3, 0.05, -0.1, 0.19):
            c, s = ph.cos_sin_near(math.cos(a0), math.sin(a0), delta)
            assert c == pytest.approx(math.cos(a0 + delta), abs=1e-11)
            assert s == pytest.approx(math.sin(a0 + delta), abs=1e-11)


def test_opening_the_throttle_further_makes_the_motor_slower():
    """The lab's finding (docs/model.md): fastest near 57 %, a sharp drop below, slower above."""
    speed = {}
    for sp in (43, 57, 100):
        run = simulate("running", supply_pressure_bar=7, spindle_pct=sp, beta_deg=32, on_s=0.05,
                       duration_s=2.5, derived=False)
        speed[sp] = run.speed_rpm[-47000:].mean()
    assert speed[57] > 1.08 * speed[43]
    assert speed[100] < 0.99 * speed[57]


def _edges_in_3_s(rate_hz: float, block: int) -> tuple[int, float]:
    """The optocoupler edges of a 5/2 motor at full throttle (8 bar, beta 80 deg: its fastest)
    over its first 3 s, read in blocks of ``block`` samples at ``rate_hz``; its speed then [rpm]."""
    plant = MotorPlant("default", MotorSettings(supply_pressure_bar=8.0, spindle_pct=100.0, beta_deg=80.0),
                       rate_hz)
    plant.set_optocoupler_supply(True)
    for _ in range(round(3.0 * rate_hz) // block):
        plant.advance(block)
    return len(plant.edge_times_s), float(plant.x[1]) * 30.0 / math.pi


def test_the_edge_log_holds_every_edge_of_a_block_at_any_rate():
    """A block's edge log is sized from the time it spans at the model's top speed: one sample
    at 1 S/s holds its 45 edges at 1340 rpm (a log of 16 + n // 100 slots, sized for 47 kS/s,
    overflowed) and the shaft makes the edges it makes at 47 kS/s."""
    n_slow, rpm = _edges_in_3_s(1.0, 1)
    n_fast, _ = _edges_in_3_s(47_000.0, 4_700)
    assert rpm > 1300
    assert n_slow == n_fast > 100
