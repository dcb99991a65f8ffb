"""Short holds: the options' lower bounds are what the figures need, the steady-state error is
taken after the settling, and a run that ends without its kind's figures is ``failed``."""

import json

import numpy as np
import pytest

from pamrig.analysis.arm import step_response
from pamrig.runfile import RunFile

from .conftest import run_pamrig


# ---------------------------------------------------------------- the analysis
def _step(hold_s: float, tau_s: float = 0.05, target: float = 20.0):
    t = np.arange(0.0, 2.0 + hold_s, 0.001)
    return t, np.where(t < 2.0, 0.0, target * (1 - np.exp(-(t - 2.0) / tau_s)))


def test_the_steady_state_error_is_taken_after_the_settling_not_over_the_transient():
    t, angle = _step(hold_s=1.0)        # into +-1 deg of 20 after 0.05 ln 20 = 0.15 s
    r = step_response(t, angle, 2.0, 20.0)
    assert r.settling_time_s == pytest.approx(0.05 * np.log(20.0), abs=2e-3)
    held = t >= 2.0 + r.settling_time_s
    assert r.steady_state_error_deg == pytest.approx(np.mean(np.abs(angle[held] - 20.0)), rel=1e-9)
    assert r.steady_state_error_deg < 0.2    # before: the mean over the whole hold, rise included, 1.0 deg
    long = step_response(*_step(hold_s=4.0), 2.0, 20.0)
    assert long.steady_state_error_deg < 1e-6    # the last second only, as before


def test_an_arm_inside_the_band_only_at_the_very_end_has_not_settled():
    t, angle = _step(hold_s=1.0, tau_s=0.3)     # enters +-1 deg of 20 at 0.9 s: 0.1 s before the end
    r = step_response(t, angle, 2.0, 20.0, np.array([2.5]))
    assert r.settling_time_s is None and r.steady_state_error_deg is None and r.hold_switches_per_s is None
    assert r.rise_time_s is not None and r.valve_switches_per_s is not None
    ok = step_response(t, angle, 2.0, 20.0, min_held_s=0.05)
    assert ok.settling_time_s == pytest.approx(0.3 * np.log(20.0), abs=2e-3)


# ---------------------------------------------------------------- the bounds: one line, exit 2, nothing written
@pytest.mark.parametrize("args, says", [
    (["arm-step20", "--hold-s", "0.5"], "--hold-s 0.5: allowed 1 to 600"),
    (["arm-sine15", "--hold-s", "0.1"], "--hold-s 0.1: allowed 1 to 600"),
    (["arm-sine15", "--hold-s", "2"], "--hold-s 2: allowed 4 to 600 with --period-s 4 (the default) (the tracking "
                                      "figures start after the first half period and need the next half period)"),
    (["arm-sine15", "--period-s", "2", "--hold-s", "1.5"], "--hold-s 1.5: allowed 2 to 600 with --period-s 2 ("),
    (["arm-sine15", "--period-s", "0.5", "--hold-s", "1"], "--period-s 0.5: allowed 1 to 600"),
    (["p7sp86n600", "--hold-s", "0.1"], "--hold-s 0.1: allowed 0.2 to 600"),
    (["p7sp86n200", "--hold-s", "0.5"], "--hold-s 0.5: allowed 0.6 to 600 at 200 rpm (the hold's figures need 2 "
                                        "whole turns at the set speed)"),
])
def test_a_hold_too_short_for_its_figures_is_refused_in_one_line(tmp_path, args, says):
    res = run_pamrig(["run", *args], tmp_path, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: pamrig run: ") and says in lines[0], res.stderr
    assert not (tmp_path / "runs").exists()


# ---------------------------------------------------------------- the shortest hold holds its figures
@pytest.mark.timeout(120)
def test_the_shortest_step_hold_gives_the_steady_state_error_of_the_settled_arm(tmp_path):
    res = run_pamrig(["run", "arm-step27", "--hold-s", "1", "--seed", "1"], tmp_path)
    assert res.returncode == 0 and "(complete)" in res.stdout, res.stderr
    out = json.loads(run_pamrig(["analyze", "runs/arm-step27v1.h5", "--json"], tmp_path).stdout)
    assert out["settling_time_s"] < 0.5
    assert out["steady_state_error_deg"] < 1.0          # settled into +-1 deg; before: 3.26 deg
    assert out["hold_switches_per_s"] is not None


# ---------------------------------------------------------------- no figures: failed, with the reason
class _Idle:
    """A controller that never opens a valve: the arm stays where it is."""

    def reset(self) -> None:
        pass

    def update(self, dt_s, angle_deg, p1_bar, p2_bar, target_deg):
        return {v: False for v in ("SV_i1", "SV_i2", "SV_o1", "SV_o2")}


@pytest.mark.timeout(120)
def test_a_step_that_never_settles_is_a_failed_run_saying_why(in_tmp, monkeypatch):
    import experiments.arm_control as arm_control
    from pamrig.runner import EXIT_FAILED, RunRequest, run

    monkeypatch.setattr(arm_control, "make_controller", lambda name="predictive": _Idle())
    outcome = run(RunRequest(name="arm-step20", durations={"pre_s": 0.5, "hold_s": 1.0}, seed=1),
                  echo=lambda m: None)
    assert (outcome.status, outcome.exit_code) == ("failed", EXIT_FAILED)      # before: complete, exit 0
    assert outcome.message.startswith("the run has no settling time (+-1 deg), steady-state error, valve "
                                      "switches per s over the hold: the arm did not settle"), outcome.message
    with RunFile(outcome.path) as r:
        assert r.status == "failed"
        assert [e.detail for e in r.events if e.kind == "error"] == [outcome.message]
