"""The running test's first switch after the start (``first_switch_s``) and the switch points
that cycles to 500 rpm count, found as the lab found them: by integrating the speed."""

import math

import numpy as np
import pytest

from pamrig import calibrate as cal
from pamrig.analysis.running import first_switch_s, switch_points_passed
from pamrig.twin import setup_from_name, twin_figures
from sim_backend.motor import simulate
from sim_backend.params import load_motor_parameters, load_set


def test_first_switch_of_a_constant_speed_is_where_the_angle_reaches_the_switch_point():
    ts = np.linspace(0.0, 1.0, 10001)
    ys = np.full_like(ts, 300.0)                  # 300 rpm = 1800 deg/s
    assert first_switch_s(ts, ys, 148.0) == pytest.approx(148.0 / 1800.0, abs=1e-6)
    assert first_switch_s(ts + 2.0, ys, 148.0) == pytest.approx(148.0 / 1800.0, abs=1e-6)  # from the start
    assert first_switch_s(ts, ys, 4000.0) is None   # never turns that far in the window
    assert first_switch_s(ts, ys, None) is None     # the switch point is not known
    assert first_switch_s(ts, -ys, 148.0) is None   # backwards: never reaches it


def test_switch_points_passed_count_from_the_half_discs_first_one():
    first = 148.0
    assert switch_points_passed(math.radians(147.0), first) == 0
    assert switch_points_passed(math.radians(149.0), first) == 1
    assert switch_points_passed(math.radians(149.0 + 180.0), first) == 2
    assert switch_points_passed(math.radians(179.0), None) == 0   # unknown: every half-turn
    assert switch_points_passed(math.radians(181.0), None) == 1


def test_the_twins_first_switch_is_the_plants_first_optocoupler_edge():
    """From the integrated tacho speed, within 2 ms of the true edge (the edge lies e before
    the angle 180 deg - beta from the rest position, the speed is low-passed at 200 Hz)."""
    params = load_motor_parameters("lab")
    fig = twin_figures(setup_from_name("p8a1sp100"), params)
    run = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=100, beta_deg=32.0,
                   on_s=0.0, duration_s=0.3, derived=False)
    assert fig["first_switch_s"] == pytest.approx(run.edge_times_s[0], abs=0.002)
    later = twin_figures(setup_from_name("p8a25sp100"), params)   # beta 80 deg: an earlier switch point
    assert later["first_switch_s"] < fig["first_switch_s"]


def test_the_twins_half_turn_is_when_the_plants_shaft_reaches_180_deg():
    """``half_turn_s``, from the integrated tacho speed, within 2 ms of the true time the shaft
    has turned 180 deg from its rest position; after the first switch, as the lab's example."""
    params = load_motor_parameters("lab")
    fig = twin_figures(setup_from_name("p8a15sp100"), params)
    run = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=100, beta_deg=48.0,
                   on_s=0.0, duration_s=0.3, derived=False)
    turned = run.alpha_rad - run.alpha_rad[0]
    t_true = float(run.t_s[np.flatnonzero(turned >= math.pi)[0]])
    assert fig["half_turn_s"] == pytest.approx(t_true, abs=0.002)
    assert fig["first_switch_s"] < fig["half_turn_s"] < fig["first_switch_s"] + 0.05


@pytest.mark.timeout(120)
def test_calibrate_recovers_the_crank_phase_error_from_a_first_switch(tmp_path):
    """The lab set's e is fitted to the report's first switch: a table target of the twin's
    first switch at e = 1 deg gives e = 1 deg back, from the lab set's e."""
    lab = load_set("lab")
    truth = lab.values.replace(crank_phase_error_deg=1.0)
    setup = setup_from_name("p8a1sp100")
    t1 = twin_figures(setup, truth)["first_switch_s"]
    table = tmp_path / "t.csv"
    table.write_text(f"name,key,value\np8a1sp100v1,first_switch_s,{t1!r}\n")
    free = cal.free_specs(["geometry.crank_phase_error_deg"], type(lab.values))
    fit = cal.calibrate(cal.read_targets([table]), lab.values, free, cal.InProcess())
    assert fit.converged
    assert fit.values["geometry.crank_phase_error_deg"] == pytest.approx(1.0, rel=0.05)
