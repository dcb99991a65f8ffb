"""The start latency (``valve.start_latency_s``): the 5/2 valve's coil energises that long after
the optocoupler supply goes on, in the fast plant and in the reference integrator alike."""

import numpy as np
import pytest

from sim_backend.motor import simulate
from sim_backend.params import load_motor_parameters
from sim_backend.reference import simulate_reference

RATE = 47000


def test_the_published_and_the_lab_set_have_no_start_latency():
    assert load_motor_parameters("report").start_latency_s == 0.0
    assert load_motor_parameters("lab").start_latency_s == 0.0


def test_a_start_latency_shifts_the_whole_start_by_itself():
    base = load_motor_parameters("lab")
    latency = 40 / RATE     # a whole number of samples, so that the shifted start lands on the grid
    kw = dict(supply_pressure_bar=8, spindle_pct=100, beta_deg=32, on_s=0.0, duration_s=0.3, derived=False)
    now = simulate("running", parameters=base, **kw)
    late = simulate("running", parameters=base.replace(start_latency_s=latency), **kw)
    # the rest before the start is a steady state: the late start is the same start, later
    assert late.edge_times_s[0] == pytest.approx(now.edge_times_s[0] + latency, abs=2 / RATE)
    assert np.max(np.abs(late.speed_rpm[40:] - now.speed_rpm[:-40])) < 0.05
    assert np.all(late.speed_rpm[:40] == 0.0)


def test_the_start_latency_acts_on_the_start_only():
    p = load_motor_parameters("lab").replace(start_latency_s=0.03)
    r = simulate("running", parameters=p, supply_pressure_bar=7, spindle_pct=86, beta_deg=48, on_s=0.0,
                 duration_s=0.6, derived=False)
    # every later switch of the spool follows its optocoupler edge after the switching delay alone
    spool = r.valve
    moves = np.flatnonzero(np.diff(spool) != 0) + 1
    assert r.t_s[moves[0]] == pytest.approx(0.03 + p.switching_delay_s, abs=1.5 / RATE)
    assert len(r.edge_times_s) >= 8 and len(moves) == len(r.edge_times_s) + 1   # the spool follows every edge
    for t_edge, k in zip(r.edge_times_s, moves[1:]):
        assert r.t_s[k] == pytest.approx(t_edge + p.switching_delay_s, abs=1.5 / RATE)


def test_fast_path_agrees_with_the_reference_with_a_start_latency():
    p = load_motor_parameters("lab").replace(start_latency_s=0.05)
    kw = dict(parameters=p, supply_pressure_bar=8, spindle_pct=100, beta_deg=32, on_s=0.01, duration_s=0.35)
    fast, ref = simulate("running", **kw), simulate_reference("running", **kw)
    assert len(fast.edge_times_s) == len(ref.edge_times_s) >= 2
    assert np.max(np.abs(fast.edge_times_s - ref.edge_times_s)) < 2 / RATE
    assert fast.edge_times_s[0] > 0.01 + 0.05


def test_the_two_valve_motor_does_not_use_the_start_latency():
    from sim_backend.motor2v import simulate_2v

    p = load_motor_parameters("lab")
    kw = dict(supply_pressure_bar=7, spindle_pct=86, rest_s=0.0, on_s=0.1, duration_s=0.4)
    now = simulate_2v(parameters=p, **kw)
    late = simulate_2v(parameters=p.replace(start_latency_s=0.05), **kw)
    assert np.array_equal(now.speed_rpm, late.speed_rpm) and np.max(np.abs(now.speed_rpm)) > 100
