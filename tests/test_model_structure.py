"""The model's additions beyond the published one (docs/model.md "Model additions"):
the inertia that turns with the shaft, the braid friction of the muscles, the hoses'
dead volume, the spindle throttle and the supply line, each against a hand case, and the fast
path against the reference with all of them on."""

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
        outlet_conductance_m3_per_s_pa=0.6e-8, switching_delay_s=0.002, hose_volume_m3=1e-5,
        line_volume_m3=2.5e-5, regulator_conductance_m3_per_s_pa=3e-8)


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
    from sim_backend.motor import L0, V1, V2, V3, V4, E, R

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


# ---------------------------------------------------------------- the supply line
def test_the_regulator_passes_air_one_way():
    """Below its set pressure the regulator fills the line as a restriction from the set
    pressure; above it a non-relieving one passes nothing, a relieving one vents the excess."""
    from sim_backend import physics as ph

    p_set, c, b, temp, lam = 7e5, 3e-8, 0.3, 293.15, 0.999
    for p_line in (3e5, 6.5e5, 6.999e5):
        want = ph.iso6358_mass_flow(p_set, p_line, c, b, temp, lam)
        assert ph.regulator_flow(p_set, p_line, c, 0.0, b, temp, lam) == want > 0
    assert ph.regulator_flow(p_set, 8e5, c, 0.0, b, temp, lam) == 0.0
    relief = ph.regulator_flow(p_set, 8e5, c, 1e-9, b, temp, lam)
    assert relief == pytest.approx(-ph.iso6358_mass_flow(8e5, p_set, 1e-9, b, temp, lam)) and relief < 0


def _runout(params, bar=6.0):
    return simulate("running", parameters=params, supply_pressure_bar=bar, spindle_pct=100, beta_deg=48,
                    on_s=0.05, off_s=1.2, duration_s=3.0, sample_rate_hz=10000.0)


def test_without_a_line_the_supply_stays_at_the_set_pressure():
    lab = load_motor_parameters("lab")
    run = _runout(lab.replace(line_volume_m3=0.0))
    assert np.max(np.abs(run.p_line_pa - (lab.ambient_pa + 6e5))) < 1e-6


def test_a_closed_line_keeps_the_air_a_stretched_muscle_pushes_back():
    """Isothermal (chi = 1), the gas in a volume is m = p V / (R T). While the line is above the
    set pressure a non-relieving regulator is shut, so the line and the muscle on supply
    exchange air and lose none: their mass stays what it was. Muscle 1 is on supply all through
    the run-out (the spool rests at 0) and the shaft swings it long and short."""
    from sim_backend import physics as ph
    from sim_backend.motor import L0, PSUP, V1, V2, V3, V4, VH, E, R

    p = load_motor_parameters("lab").replace(polytropic_exponent=1.0, line_volume_m3=2.5e-5)
    run = _runout(p)
    P = pack_parameters(p, MotorSettings(supply_pressure_bar=6.0))
    p_set = P[PSUP]
    s1 = P[R] + P[R] * np.cos(run.alpha_rad - P[E])
    v1 = ph.chamber_volume(ph.muscle_volume(P[L0] - s1, P[V1], P[V2], P[V3], P[V4]), P[VH])
    mass = (run.p1_pa * v1 + run.p_line_pa * p.line_volume_m3) / (p.gas_constant_j_per_kg_k * p.temperature_k)
    closed = (run.t_s > 1.3) & (run.valve == 0) & (run.p_line_pa > p_set * 1.002)
    starts = np.flatnonzero(np.diff(closed.astype(int)) == 1) + 1
    ends = np.flatnonzero(np.diff(closed.astype(int)) == -1)
    spans = [(a, b) for a in starts for b in ends[ends > a][:1] if b - a > 20]
    assert len(spans) >= 3
    for a, b in spans:
        assert run.p_line_pa[a:b].max() > p_set * 1.02          # the line was pressed above the set point
        assert mass[b] == pytest.approx(mass[a], rel=1e-4)      # ... and no air left it


def test_the_line_stiffens_the_run_out_the_more_the_smaller_it_is():
    """The muscle on supply, stretched by the swing, pushes air back into a closed line: the
    smaller the line, the higher the pressure and the faster the ring. A relieving regulator
    with a wide relief seat lets it go and rings as the ideal supply does."""
    from pamrig.twin import setup_from_name, twin_figures

    lab = load_motor_parameters("lab")
    setup = setup_from_name("p6a15sp100")

    def f(**changes):
        return twin_figures(setup, lab.replace(**changes))["runout_frequency_hz"]

    ideal = f(line_volume_m3=0.0)
    lines = [f(line_volume_m3=v) for v in (2e-4, 5e-5, 1.5e-5)]
    assert ideal < lines[0] < lines[1] < lines[2]
    assert lines[2] > 1.1 * ideal
    relieved = f(line_volume_m3=1.5e-5, regulator_relief_conductance_m3_per_s_pa=1e-7)
    assert relieved == pytest.approx(ideal, rel=0.02)


def test_a_simulated_run_file_records_the_supply_line(tmp_path):
    """The line's pressure is a true state in the file (docs/file-format.md): at the set pressure
    at rest, pumped above it by the run-out's first swings (lab set)."""
    import h5py

    from pamrig.runfile import RunFile
    from pamrig.runner import RunRequest, run

    out = run(RunRequest(name="p8a15sp100", out_dir=tmp_path, seed=1,
                         durations={"steady_s": 0.5, "runout_s": 1.0}), echo=lambda m: None)
    assert out.status == "complete", out.message
    with RunFile(out.path) as r:
        line = r.sim("p_line_pa")
        fs = r.sample_rate("p_line_pa", "sim")
        assert len(line) == len(r.sim("p1_pa"))
        t_start, t_off = r.event_times("start")[0], r.event_times("switch_off")[0]
        set_pa = load_motor_parameters("lab").ambient_pa + 8e5
        assert np.max(np.abs(line[:int(t_start * fs)] - set_pa)) < 1.0
        assert line[int(t_off * fs):].max() > set_pa + 1e5
    with h5py.File(out.path, "r") as f:
        assert f["sim/p_line_pa"].attrs["units"] == "Pa"


@pytest.mark.parametrize("set_name", ["lab", "prior"])
@pytest.mark.parametrize("plant, changes", [
    ("5/2", {}), ("2v", {}),
    ("5/2", {"line_volume_m3": 2e-6, "regulator_relief_conductance_m3_per_s_pa": 3e-8}),
    ("2v", {"line_volume_m3": 2e-6, "regulator_relief_conductance_m3_per_s_pa": 3e-8}),
    ("2v", {"line_volume_m3": 0.0})])
def test_the_step_is_stable_for_the_stiffest_pneumatic_mode(set_name, plant, changes):
    """|lambda h| <= 2 (RK4's limit on the real axis is 2.785) for the pressures' Jacobian where
    the flows are steepest: the pressures equal (the laminar branches), the shaft held at 0 with
    muscle 2 at its full length (its smallest volume) on the line, and on the two-valve motor
    muscle 1 on the line as well; the 5/2 valve vents muscle 1, at ambient."""
    from sim_backend.motor import PAMB, PSUP, MotorPlant, motor_derivatives
    from sim_backend.motor2v import Motor2VPlant, derivatives_2v

    p = load_motor_parameters(set_name).replace(**changes)
    made = (MotorPlant if plant == "5/2" else Motor2VPlant)(p, MotorSettings(supply_pressure_bar=6), FS)
    P = made.P

    def rates(y):
        if plant == "5/2":
            return np.array(motor_derivatives(0.0, 0.0, y[0], y[1], y[2], 1.0, 1.0, P)[2:])
        return np.array(derivatives_2v(0.0, 0.0, y[0], y[1], y[2], 1.0, 1.0, 1.0, P)[2:])

    y0 = np.array([P[PAMB] if plant == "5/2" else P[PSUP], P[PSUP], P[PSUP]])
    jac = np.empty((3, 3))
    for i in range(3):
        dy = np.zeros(3)
        dy[i] = 1.0   # Pa: well inside the laminar band (0.1 % of the pressure)
        jac[:, i] = (rates(y0 + dy) - rates(y0 - dy)) / 2.0
    lam = np.max(np.abs(np.linalg.eigvals(jac)))
    assert lam > 0
    assert lam * made.h_max <= 2.0 * 1.001
