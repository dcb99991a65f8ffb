"""The running and vibration tests on the simulated two-valve motor, end to end through
``pamrig run``, ``analyze`` and ``report``; the air per revolution of both motors."""

import json

import h5py
import pytest

from tests.conftest import run_pamrig

FIGURES = ("omega0_rpm", "ripple_rpm", "non_uniformity", "speed_rpm_at_0p16s", "runout_theta",
           "runout_damping_ratio", "runout_frequency_hz", "air_per_rev_nl")


def _figures(path, cwd, source="sim") -> dict:
    res = run_pamrig(["analyze", "--json", "--source", source, str(path)], cwd, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """p7a15sp86 on the two-valve motor (a config with only ``[motor-2v]``) and on the 5/2 motor."""
    d = tmp_path_factory.mktemp("motor2v")
    (d / "motor2v.toml").write_text("[motor-2v]\n")
    two = run_pamrig(["run", "p7a15sp86", "--config", "motor2v.toml", "--seed", "1", "--out", "two"], d,
                     timeout=180)
    assert two.returncode == 0, two.stderr
    five = run_pamrig(["run", "p7a15sp86", "--seed", "1", "--out", "five"], d, timeout=180)
    assert five.returncode == 0, five.stderr
    return d, d / "two" / "p7a15sp86v1.h5", d / "five" / "p7a15sp86v1.h5"


def test_pamrig_run_runs_the_running_test_on_the_variant_a_config_mounts(runs):
    _, two, _ = runs
    with h5py.File(two) as f:
        assert f.attrs["rig"] == "motor-2v" and f.attrs["status"] == "complete"
        params = json.loads(f.attrs["parameters"])
        # the half-disc's windows at beta = 48 deg: muscle 2 on [-48, 132), muscle 1 on [132, 312)
        assert (params["on_1_deg"], params["off_1_deg"], params["on_2_deg"], params["off_2_deg"]) == \
            (132.0, 312.0, 312.0, 132.0)
        enc = f["signals/encoder_counts"]
        assert enc.dtype == "float64" and enc.attrs["units"] == "count" and enc.attrs["counts_per_rev"] == 4000
        assert enc.shape == f["signals/tacho_v"].shape and enc[-1] - enc[0] > 4000 * 30
        for name in ("valve_1", "valve_2", "mdot_supply_kg_s", "crank_angle_rad"):
            assert f["sim"][name].shape == enc.shape
        kinds = [k.decode() for k in f["events"]["kind"]]
        assert kinds.count("start") == 1 and kinds.count("switch_off") == 1
        details = [d.decode() for d in f["events"]["detail"]]
        assert any("commutation on" in d for d in details) and any("safe state" in d for d in details)


def test_the_half_disc_windows_reproduce_the_5_2_motors_running_test(runs):
    d, two, five = runs
    a, b = _figures(two, d), _figures(five, d)
    assert a["reasons"] == {} and b["reasons"] == {}
    # measured (motor-2v / 5/2): omega0 978.5 / 977.8 rpm, ripple 83.29 / 83.33 rpm, air 0.1866 / 0.1876 NL
    # per turn. The plants differ only by the switch points on count boundaries (0.06 deg, test_motor2v.py);
    # the steady windows the protocol finds differ by one block (2.15 / 2.20 s), which moves the air use most
    for key, rel in (("omega0_rpm", 0.005), ("ripple_rpm", 0.03), ("non_uniformity", 0.03),
                     ("speed_rpm_at_0p16s", 0.01), ("runout_frequency_hz", 0.02), ("air_per_rev_nl", 0.02)):
        assert a[key] == pytest.approx(b[key], rel=rel), key
    assert a["cycles_to_500rpm"] == b["cycles_to_500rpm"]
    assert 0.05 < a["air_per_rev_nl"] < 1.0


def test_the_air_use_needs_the_simulated_true_states(runs):
    d, two, _ = runs
    tacho = _figures(two, d, source="tacho")
    assert tacho["air_per_rev_nl"] is None and "--source sim" in tacho["reasons"]["air_per_rev_nl"]
    assert tacho["omega0_rpm"] is not None
    # a run file without the supply mass flow (a real rig's, or an older one) says so
    old = d / "old.h5"
    old.write_bytes(two.read_bytes())
    with h5py.File(old, "a") as f:
        del f["sim/mdot_supply_kg_s"]
    fig = _figures(old, d)
    assert fig["air_per_rev_nl"] is None and "mdot_supply_kg_s" in fig["reasons"]["air_per_rev_nl"]


def test_report_of_a_two_valve_run(runs):
    d, two, _ = runs
    res = run_pamrig(["report", str(two), "-o", str(d / "two.html")], d, timeout=120)
    assert res.returncode == 0, res.stderr
    html = (d / "two.html").read_text()
    assert "Inside the simulated rig" in html and "Run-out" in html


def test_fill_windows_are_refused_on_the_5_2_motor_and_must_come_in_fours():
    from pamrig.names import parse
    from pamrig.runner import UsageProblem, build_experiment

    name = parse("p7a15sp86")
    with pytest.raises(UsageProblem, match="motor-2v") as e:
        build_experiment(name, {"on_1_deg": 10.0}, "motor")
    assert "\n" not in str(e.value)
    with pytest.raises(UsageProblem, match="--on-2-deg missing"):
        build_experiment(name, {"on_1_deg": 10.0, "off_1_deg": 20.0}, "motor-2v")
    with pytest.raises(UsageProblem, match="on-1-deg 360.0: allowed 0 to below 360"):
        build_experiment(name, {"on_1_deg": 360.0, "off_1_deg": 20.0, "on_2_deg": 0.0, "off_2_deg": 90.0},
                         "motor-2v")
    _, values, exp = build_experiment(name, {"on_1_deg": 150.0, "off_1_deg": 340.0, "on_2_deg": 320.0,
                                             "off_2_deg": 120.0}, "motor-2v")
    assert exp.rig == "motor-2v" and exp.commutation.counts() == (1666, 3777, 3555, 1333)
    _, _, five = build_experiment(name, {}, "motor")
    assert five.rig == "motor" and five.commutation is None


def test_the_vibration_test_runs_on_the_variant(tmp_path):
    (tmp_path / "motor2v.toml").write_text("[motor-2v]\n")
    res = run_pamrig(["run", "p7a40", "--config", "motor2v.toml", "--seed", "1"], tmp_path, timeout=180)
    assert res.returncode == 0, res.stderr
    fig = _figures(tmp_path / "runs" / "p7a40v1.h5", tmp_path, source="tacho")
    # the same shaft and muscle as the 5/2 motor's: its twin's figures (lab set), which ring
    # within the fidelity target of the lab's p7a40v1 (14.8 Hz)
    from pamrig.twin import setup_from_name, twin_figures
    from sim_backend.params import load_motor_parameters

    five = twin_figures(setup_from_name("p7a40"), load_motor_parameters("lab"))
    assert five["frequency_hz"] == pytest.approx(14.8, rel=0.10)
    assert fig["frequency_hz"] == pytest.approx(five["frequency_hz"], rel=0.02)
    assert fig["theta"] == pytest.approx(five["theta"], rel=0.05)


def test_fill_windows_that_are_not_numbers_fall_back_to_the_half_disc():
    """A file whose four window parameters are all there but none a number (a foreign or
    damaged file): the first switch comes from the half-disc's beta, not a crash."""
    from types import SimpleNamespace

    from pamrig.kinds.running import WINDOW_KEYS, first_switch_angle_deg

    run = SimpleNamespace(name="p8a15sp100v1", parameters={k: "n/a" for k in WINDOW_KEYS})
    angle, why = first_switch_angle_deg(run)
    assert why is None and angle == pytest.approx(180.0 - 48.0, abs=5.0), (angle, why)
    half = SimpleNamespace(name="p8a15sp100v1", parameters={})
    assert first_switch_angle_deg(half) == (angle, None)
