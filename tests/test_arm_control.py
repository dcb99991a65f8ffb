"""The arm's predictive controller: its model, the targets of the control issue (short
runs on the simulated rig), robustness to a plant off the model, the --controller choice."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from drivers import default_wiring, open_backend
from experiments.arm import ArmClosedLoop, ThreePositionController
from experiments.arm_control import (CLOSED, FILL, VENT, ArmValveModel, PredictiveController, make_controller,
                                     record_in_memory)
from pamrig.analysis.arm import sine_tracking, step_response
from pamrig.cli import main
from pamrig.runfile import RunFile
from sim_backend import arm as sim_arm

#: the issue's targets (benchmarks/control.py prints the full table)
SETTLE_S, HOLD_SWITCHES_PER_S, SINE_RMS_DEG, SINE_SWITCHES_PER_S = 0.5, 5.0, 1.0, 50.0


@pytest.fixture(scope="module")
def plant():
    return sim_arm.load_arm_parameters()


def run(kind, target, parameters=None, controller=None, pre_s=1.0, hold_s=1.5, seed=1):
    rig = open_backend("sim", default_wiring("arm"), parameters=parameters, seed=seed)
    exp = ArmClosedLoop(kind, target, pre_s=pre_s, hold_s=hold_s, period_s=4.0,
                        controller=controller or PredictiveController())
    try:
        t, angle, switches = record_in_memory(rig, exp)
    finally:
        rig.close()
    if kind == "sine":
        return sine_tracking(t, angle, pre_s, target, 4.0, switches), angle
    return step_response(t, angle, pre_s, target, switches), angle


# ---------------------------------------------------------------- the controller's model
def test_model_rate_is_the_nozzle_over_the_effective_volume():
    m = ArmValveModel()
    v = m.volume_m3(3.0)
    fill = 1.01325 * 2.42e-6 * math.sqrt(3.0e5) / v      # P_a C sqrt(dp) / V_e, by hand
    assert m.rate_bar_s(3.0, FILL) == pytest.approx(fill, rel=1e-12)
    assert m.rate_bar_s(3.0, VENT) == pytest.approx(-fill, rel=1e-12)      # midway: the same drop
    assert m.rate_bar_s(3.0, CLOSED) == 0.0
    assert m.rate_bar_s(6.0, FILL) == 0.0 and m.rate_bar_s(0.0, VENT) == 0.0
    assert m.rate_bar_s(5.0, FILL) < m.rate_bar_s(1.0, FILL)               # fill slows near supply
    # a closed-form case: constant volume (p > 4.3 bar), vent p' = -k sqrt(p): sqrt(p) falls linearly
    k = 1.01325 * 2.42e-6 * math.sqrt(1e5) / m.volume_m3(5.0)
    assert m.advance(5.5, VENT, 0.01) == pytest.approx((math.sqrt(5.5) - 0.5 * k * 0.01) ** 2, rel=1e-4)


def test_model_volume_table_follows_the_muscle_it_was_fitted_on(plant):
    """The table is the controller's own; here it is checked against the simulated
    muscle's effective volume, where the arm works (1.5 to 5 bar)."""
    m, P = ArmValveModel(), sim_arm.pack_arm(plant)
    for p_bar in (1.5, 2.0, 2.7, 3.0, 3.3, 4.0, 5.0):
        true = sim_arm.effective_volume(plant.ambient_pa + p_bar * 1e5, P)[0]
        assert m.volume_m3(p_bar) == pytest.approx(true, rel=0.05)


def test_model_parameters_are_bounded():
    with pytest.raises(ValueError, match="dead_time_s = -0.01 s; allowed 0 to 0.2"):
        ArmValveModel(dead_time_s=-0.01)
    with pytest.raises(ValueError, match="volume_table"):
        ArmValveModel(volume_table=((0.0, 1e-4),))
    assert ArmValveModel().angle_deg(-1.0) == -ArmValveModel().angle_deg(1.0)


def test_volume_scale_changes_the_volume_only(plant):
    big = plant.with_volume_scale(1.2)
    P0, P1 = sim_arm.pack_arm(plant), sim_arm.pack_arm(big)
    for p_bar in (0.5, 2.0, 3.0, 4.5):
        ve0, v0, k0 = sim_arm.effective_volume(plant.ambient_pa + p_bar * 1e5, P0)
        ve1, v1, k1 = sim_arm.effective_volume(plant.ambient_pa + p_bar * 1e5, P1)
        assert ve1 == pytest.approx(1.2 * ve0, rel=1e-6) and k1 == pytest.approx(k0, abs=1e-9)


# ---------------------------------------------------------------- the targets, short runs
@pytest.mark.timeout(120)
@pytest.mark.parametrize("target", [10.0, -10.0, 20.0, -20.0])
def test_steps_settle_fast_and_hold_without_chatter(target):
    r, angle = run("step", target)
    assert r.settling_time_s is not None and r.settling_time_s < SETTLE_S
    assert r.hold_switches_per_s <= HOLD_SWITCHES_PER_S
    assert np.max(np.abs(angle[-500:] - target)) < 1.0


@pytest.mark.timeout(120)
def test_sine_tracked_within_a_degree_at_a_moderate_switching_rate():
    tr, _ = run("sine", 15.0, hold_s=4.0)
    assert tr.rms_deg <= SINE_RMS_DEG
    assert tr.valve_switches_per_s <= SINE_SWITCHES_PER_S


@pytest.mark.timeout(120)
def test_the_three_position_controller_is_the_baseline_that_chatters():
    """Same plant, same step: the three-position controller switches over the hold; the
    predictive one does not (the reason it exists)."""
    old, _ = run("step", -10.0, controller=ThreePositionController())
    new, _ = run("step", -10.0)
    assert old.hold_switches_per_s > 4 * max(new.hold_switches_per_s, 1.0)


@pytest.mark.timeout(180)
@pytest.mark.parametrize("variant", ["dead time -20%", "dead time +20%", "volumes -20%", "volumes +20%"])
def test_targets_hold_with_the_plant_off_the_model(plant, variant):
    parameters = {"dead time -20%": plant.replace(dead_time_s=0.8 * plant.dead_time_s),
                  "dead time +20%": plant.replace(dead_time_s=1.2 * plant.dead_time_s),
                  "volumes -20%": plant.with_volume_scale(0.8),
                  "volumes +20%": plant.with_volume_scale(1.2)}[variant]
    for target in (20.0, -10.0):
        r, _ = run("step", target, parameters)
        assert r.settling_time_s is not None and r.settling_time_s < SETTLE_S, (target, r)
        assert r.hold_switches_per_s <= HOLD_SWITCHES_PER_S, (target, r)
    tr, _ = run("sine", 15.0, parameters, hold_s=4.0)
    assert tr.rms_deg <= SINE_RMS_DEG and tr.valve_switches_per_s <= SINE_SWITCHES_PER_S, tr


@pytest.mark.timeout(120)
def test_dwell_times_hold_with_short_blocks():
    """With 2 ms blocks every valve still stays open 5 ms and closed 15 ms at least."""
    import dataclasses

    from experiments.base import MemorySink, Session
    c = PredictiveController()
    rig = open_backend("sim", dataclasses.replace(default_wiring("arm"), block_s=0.002), seed=1)
    sink = MemorySink()
    try:
        ArmClosedLoop("sine", 15.0, pre_s=1.0, hold_s=2.0, period_s=4.0, controller=c).run(Session(rig, sink))
    finally:
        rig.close()
    opened, closed, pulses = {}, {}, 0
    for t, kind, detail in sink.events:
        if kind != "valve":
            continue
        valve, action = detail.split("=")
        if action == "open":
            assert t - closed.get(valve, -1.0) >= c.min_closed_s - 1e-9, (t, detail)
            opened[valve] = t
        else:
            assert t - opened[valve] >= c.min_open_s - 1e-9, (t, detail)
            closed[valve] = t
            pulses += 1
    assert pulses > 20          # it did pulse


# ---------------------------------------------------------------- the analysis figures
def test_hold_switching_rate_counts_after_settling_only():
    t = np.arange(0, 4.0, 0.001)
    angle = np.where(t < 1.0, 0.0, 10.0 * (1 - np.exp(-(t - 1.0) / 0.05)))
    switches = np.r_[np.full(6, 1.01), [2.0, 3.0]]   # six during the step, two over the hold
    r = step_response(t, angle, 1.0, 10.0, switches)
    settle = 0.05 * math.log(10.0)                    # into +-1 deg of 10
    assert r.settling_time_s == pytest.approx(settle, abs=2e-3)
    assert r.hold_switches_per_s == pytest.approx(2 / (t[-1] - 1.0 - r.settling_time_s), rel=1e-9)
    assert r.valve_switches_per_s == pytest.approx(8 / (t[-1] - 1.0), rel=1e-9)
    never = step_response(t, np.zeros_like(t), 1.0, 10.0, switches)
    assert never.settling_time_s is None and never.hold_switches_per_s is None


def test_sine_tracking_figures():
    t = np.arange(0, 6.0, 0.001)
    angle = 15 * np.sin(2 * np.pi * (t - 1.0) / 4.0) + 0.5 * np.sign(np.sin(40 * t))
    tr = sine_tracking(t, angle, 1.0, 15.0, 4.0, np.array([0.5, 1.5, 2.5]))
    assert tr.rms_deg == pytest.approx(0.5, abs=0.01) and tr.max_error_deg == pytest.approx(0.5, abs=1e-9)
    assert tr.valve_switches_per_s == pytest.approx(2 / (t[-1] - 1.0))


# ---------------------------------------------------------------- choosing the controller
def test_controller_option(in_tmp):
    res = CliRunner().invoke(main, ["run", "arm-stepm10", "--controller", "threeposition", "--pre-s", "1",
                                    "--hold-s", "1", "--seed", "2"])
    assert res.exit_code == 0, res.output
    assert "over the hold" in res.output
    with RunFile(in_tmp / "runs" / "arm-stepm10v1.h5") as r:
        assert r.parameters["controller"] == "threeposition"
    res = CliRunner().invoke(main, ["run", "arm-step10", "--pre-s", "1", "--hold-s", "1"])
    out = json.loads(CliRunner().invoke(main, ["analyze", "runs/arm-step10v1.h5", "--json"]).output)
    with RunFile(in_tmp / "runs" / "arm-step10v1.h5") as r:
        assert r.parameters["controller"] == "predictive"     # the default
    assert out["hold_switches_per_s"] is not None and out["hold_switches_per_s"] <= HOLD_SWITCHES_PER_S
    for args, says in ((["arm-step10", "--controller", "pid"], "--controller pid: allowed predictive, threeposition"),
                       (["arm-sequence", "--controller", "predictive"], "--controller does not apply")):
        res = CliRunner().invoke(main, ["run", *args])
        assert res.exit_code == 2 and says in res.output, res.output
    assert not (in_tmp / "runs" / "arm-sequencev1.h5").exists()
    with pytest.raises(ValueError, match="allowed"):
        make_controller("bangbang")


def test_the_declared_controller_choices_are_the_registry():
    from experiments.arm_control import CONTROLLERS, DEFAULT_CONTROLLER
    from pamrig.kinds.arm_step import CONTROLLER
    assert set(CONTROLLER.choices) == set(CONTROLLERS) and CONTROLLER.default == DEFAULT_CONTROLLER
