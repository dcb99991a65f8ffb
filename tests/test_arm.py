"""The antagonistic arm: its equations, the published valve sequence, closed-loop steps."""

import json
import math

import numpy as np
import pytest
from click.testing import CliRunner

from experiments.arm import characteristic_deg as controller_characteristic
from experiments.arm import inverse_characteristic_bar, load_schedule
from pamrig.cli import main
from pamrig.names import ArmName, NameError_, parse
from pamrig.runfile import RunFile
from sim_backend import arm


@pytest.fixture(scope="module")
def p():
    return arm.load_arm_parameters()


def test_contraction_inverts_the_mckibben_force(p):
    l0, b, n = p.nominal_length_m, p.thread_length_m, p.thread_turns
    for p_rel in (2e5, 4e5, 6e5):
        k = arm.contraction(p_rel, p.load_n, l0, b, n, 0.99)
        length = l0 * (1 - k)
        force = p_rel * (3 * length**2 - b**2) / (4 * math.pi * n**2)   # the classic McKibben pull
        assert force == pytest.approx(p.load_n, rel=1e-9)
    assert arm.contraction(0.0, p.load_n, l0, b, n, 0.25) == 0.0        # clamped where undefined
    assert arm.contraction(1e9, p.load_n, l0, b, n, 0.25) == 0.25


def test_volume_formula(p):
    l0, b, n = p.nominal_length_m, p.thread_length_m, p.thread_turns
    v = arm.muscle_volume_arm(0.1, l0, b, n)
    length = 0.9 * l0
    assert v == pytest.approx(length * (b**2 - length**2) / (4 * math.pi * n**2))
    assert arm.muscle_volume_arm(0.2, l0, b, n) > arm.muscle_volume_arm(0.0, l0, b, n)


def test_characteristic_is_odd_saturates_and_matches_the_controllers():
    for dp in (0.1, 0.5, 1.0, 3.0):
        assert arm.characteristic_deg(-dp, 0.02) == -arm.characteristic_deg(dp, 0.02)
        assert arm.characteristic_deg(dp, 0.02) == pytest.approx(controller_characteristic(dp))
    assert arm.characteristic_deg(7.0, 0.02) == pytest.approx(28.1, abs=0.05)
    assert arm.characteristic_deg(0.0, 0.02) == 0.0
    assert arm.characteristic_deg(0.01, 0.02) == pytest.approx(0.5 * controller_characteristic(0.01))  # ramped step
    for angle in (-25.0, -10.0, 3.0, 20.0):
        assert controller_characteristic(inverse_characteristic_bar(angle)) == pytest.approx(angle, abs=1e-6)
    # below the step at dp = 0 (0.97 deg) no dp holds the angle: the smallest one, in proportion, with its sign
    from drivers.rigs.arm import characteristic_g

    step = characteristic_g(0.0)
    for angle in (0.5, -0.5):
        assert inverse_characteristic_bar(angle) == pytest.approx(math.copysign(0.02 * 0.5 / step, angle))


def test_nozzle_flow(p):
    ca, a, lam = p.discharge_m_per_s_sqrt_pa, p.valve_area_m2, p.laminar_dp_pa
    assert arm.nozzle_flow(7e5, 1e5, ca, a, lam) == pytest.approx(ca * a * math.sqrt(6e5))
    assert arm.nozzle_flow(1e5, 2e5, ca, a, lam) == 0.0
    below, above = arm.nozzle_flow(1e5 + lam - 1e-6, 1e5, ca, a, lam), arm.nozzle_flow(1e5 + lam + 1e-6, 1e5, ca, a, lam)
    assert below == pytest.approx(above, rel=1e-6)


@pytest.fixture(scope="module")
def sequence_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("arm")
    res = CliRunner().invoke(main, ["run", "arm-sequence", "--out", str(d), "--seed", "1"])
    assert res.exit_code == 0, res.output
    return RunFile(d / "arm-sequencev1.h5")


def test_published_sequence_is_reproduced(sequence_run, p):
    r = sequence_run
    assert r.signal_names == ["angle_deg", "p1_bar", "p2_bar"]
    angle, fs = r.signal("angle_deg"), r.sample_rate("angle_deg")
    assert r.n_samples("angle_deg") == 10 * fs
    plateaus = {1.9: 0.0, 3.9: -28.1, 5.9: 0.0, 7.9: 28.1, 9.9: 0.0}
    for t, expected in plateaus.items():
        assert np.mean(angle[int((t - 0.1) * fs):int(t * fs)]) == pytest.approx(expected, abs=0.5)
    # muscle 1 vents at 2 s: nothing moves before the dead time has passed
    i = int(2.0 * fs)
    d = int(p.dead_time_s * fs)
    assert np.all(np.abs(angle[i:i + d - 1]) < 0.5)
    assert angle[i + d + 100] < -5
    valves = [e.detail for e in r.events if e.kind == "valve"]
    assert valves[:4] == ["SV_i1=open", "SV_i2=open", "SV_i1=close", "SV_o1=open"] and len(valves) == 10
    assert set(r.sim_names) >= {"p1_pa", "p2_pa", "angle_rad", "SV_i1", "SV_o2"}
    p1 = r.signal("p1_bar")
    assert np.mean(p1[int(1.8 * fs):int(1.9 * fs)]) == pytest.approx(6.0, abs=0.05)


def test_user_schedule(in_tmp):
    (in_tmp / "s.csv").write_text("# t_s, valve, action\n0.2, SV_i2, open\n0.2, SV_o1, open\n")
    res = CliRunner().invoke(main, ["run", "arm-sequence", "--schedule", "s.csv", "--duration-s", "2"])
    assert res.exit_code == 0, res.output
    with RunFile(in_tmp / "runs" / "arm-sequencev1.h5") as r:
        assert r.signal("angle_deg")[-100:].mean() == pytest.approx(-28.1, abs=0.5)   # p2 full, p1 vented
    (in_tmp / "bad.csv").write_text("0.2, SV_x, open\n")
    res = CliRunner().invoke(main, ["run", "arm-sequence", "--schedule", "bad.csv"])
    assert res.exit_code == 2 and "allowed: SV_i1, SV_o1, SV_i2, SV_o2" in res.output
    with pytest.raises(ValueError, match="open, close"):
        (in_tmp / "b2.csv").write_text("1, SV_i1, shut\n")
        load_schedule(in_tmp / "b2.csv")
    # a command the run would end before: refused, nothing recorded
    (in_tmp / "late.csv").write_text("0.2, SV_i2, open\n50, SV_o1, open\n")
    res = CliRunner().invoke(main, ["run", "arm-sequence", "--schedule", "late.csv", "--duration-s", "3",
                                    "--out", "late"])
    assert res.exit_code == 2 and len(res.output.strip().splitlines()) == 1, res.output
    assert "a command at t = 50 s, after the run's end (--duration-s 3)" in res.output
    assert not (in_tmp / "late").exists()


@pytest.mark.parametrize("target", [10, -10, 20, -20])
def test_closed_loop_steps_settle_within_a_degree(in_tmp, target):
    name = f"arm-step{'m' if target < 0 else ''}{abs(target)}"
    res = CliRunner().invoke(main, ["run", name, "--seed", "5"])
    assert res.exit_code == 0, res.output
    path = in_tmp / "runs" / f"{name}v1.h5"
    out = json.loads(CliRunner().invoke(main, ["analyze", str(path), "--json"]).output)
    assert out["protocol"] == "arm-step"
    assert out["steady_state_error_deg"] < 1.0
    assert out["settling_time_s"] is not None and out["settling_time_s"] < 2.0
    assert out["overshoot_deg"] < 2.0
    assert 0.02 < out["rise_time_s"] < 1.0
    assert out["valve_switches_per_s"] < 100
    with RunFile(path) as r:
        a = r.signal("angle_deg")
        assert np.max(np.abs(a[-1000:] - target)) < 1.0      # within +-1 deg over the last second


def test_tracking_a_sine(in_tmp):
    res = CliRunner().invoke(main, ["run", "arm-sine15", "--seed", "1", "--hold-s", "8"])
    assert res.exit_code == 0, res.output
    out = json.loads(CliRunner().invoke(main, ["analyze", "runs/arm-sine15v1.h5", "--json"]).output)
    assert out["tracking_rms_deg"] < 3.0


def test_arm_names():
    assert parse("arm-sequence") == ArmName("sequence")
    assert parse("arm-stepm20v2") == ArmName("step", -20.0, 2)
    assert parse("arm-sine12.5").target_deg == 12.5
    for n in ("arm-sequence", "arm-step20", "arm-stepm7.5v3", "arm-sine15v1"):
        assert parse(n).format() == n
    for bad, says in (("arm-step30", "-27 to 27"), ("arm-step", "needs a target"), ("arm-sequence5", "no angle"),
                      ("arm-jump5", "arm-sequence, arm-step")):
        with pytest.raises(NameError_, match=says):
            parse(bad)


def test_arm_safe_state_closes_the_inlets():
    from drivers import default_wiring, open_backend
    rig = open_backend("sim", default_wiring("arm"), seed=1)
    rig.analog.start()
    rig.outputs.write("SV_i1", True)
    rig.outputs.write("SV_o2", True)
    rig.close()
    assert rig.plant.commanded.tolist() == [0.0, 0.0, 0.0, 1.0]   # inlets closed, outlets as they were
