"""The simulated twin on the two-valve motor (motor-2v): pamrig compare and the calibration's
targets on its running test (with the file's fill windows), its speed-controlled test (the
protocol and its controller run again) and its vibration test."""

import json

import h5py
import pytest
from click.testing import CliRunner

from drivers.rigs.motor2v import Commutation
from pamrig import calibrate as cal
from pamrig.analyze import analyze_path
from pamrig.cli import main
from pamrig.runfile import FORMAT, FORMAT_VERSION, RunFile
from pamrig.twin import setup_from_run

#: windows far from the half-disc's (it gives about 980 rpm here, these about 1800 rpm)
WINDOWS = ["--on-1-deg", "150", "--off-1-deg", "250", "--on-2-deg", "330", "--off-2-deg", "70"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Simulated motor-2v recordings with tacho noise (seed 3), shortened where the figures allow."""
    d = tmp_path_factory.mktemp("twin2v")
    (d / "m2v.toml").write_text("[motor-2v]\n")
    for args in (["p7a15sp86", "--steady-s", "0.6", "--runout-s", "2.5", *WINDOWS],
                 ["p7sp86n600", "--hold-s", "1.0", "--runout-s", "1.5"],
                 ["p7a20", "--ringdown-s", "1.0"]):
        res = CliRunner().invoke(main, ["run", *args, "--config", str(d / "m2v.toml"), "--out", str(d),
                                        "--seed", "3"])
        assert res.exit_code == 0, res.output
    return d


def _compare(path, *args):
    res = CliRunner().invoke(main, ["compare", str(path), "--json", *args])
    assert res.exit_code == 0, res.output
    return json.loads(res.output.splitlines()[0])


#: the twin's tacho noise is another seed's: at 600 rpm, where the ripple is about 19 rpm, that
#: moves the held speed's peak-to-peak ripple and the run-out's peaks by up to a few per cent
HELD_TOL = 0.03


@pytest.mark.parametrize("name,n_figures,tol", [("p7a15sp86v1", 10, 0.01), ("p7sp86n600v1", 9, HELD_TOL),
                                                ("p7a20v1", 3, 0.01)])
def test_compare_on_a_two_valve_run_is_near_zero_and_its_figures_are_analyzes(runs, name, n_figures, tol):
    doc = _compare(runs / f"{name}.h5")
    analysed = analyze_path(runs / f"{name}.h5").metrics
    assert doc["name"] == name and len(doc["figures"]) == n_figures
    for fig in doc["figures"]:
        assert set(fig) == {"key", "measured", "simulated", "rel_error"}
        assert fig["measured"] == analysed[fig["key"]]
        assert fig["rel_error"] is not None and abs(fig["rel_error"]) < tol, fig


def test_the_twin_runs_the_windows_and_the_controller_the_file_recorded(runs):
    with RunFile(runs / "p7a15sp86v1.h5") as run:
        s = setup_from_run(run)
    assert s.rig == "motor-2v" and s.windows == Commutation(150.0, 250.0, 330.0, 70.0) and not s.assumed
    with RunFile(runs / "p7sp86n600v1.h5") as run:
        s = setup_from_run(run)
    values = dict(s.values)
    assert (values["speed_setpoint_rpm"], values["hold_s"], values["speed_kp"]) == (600, 1.0, 1.4)
    # the encoder-counted figures are the controller's doing: the same plant gives the same ones
    figures = {f["key"]: f for f in _compare(runs / "p7sp86n600v1.h5")["figures"]}
    for key in ("speed_error_rpm", "settling_time_s"):
        assert figures[key]["simulated"] == pytest.approx(figures[key]["measured"], rel=1e-9)
    # another parameter set: the twin differs, so the comparison can fail
    other = {f["key"]: f["rel_error"] for f in _compare(runs / "p7sp86n600v1.h5", "--params", "report")["figures"]}
    assert max(abs(other[k]) for k in ("runout_damping_ratio", "runout_frequency_hz", "ripple_rpm")) > 0.05


def test_a_set_speed_out_of_reach_fails_in_the_twin_as_in_the_recording(runs, tmp_path):
    res = CliRunner().invoke(main, ["run", "p5sp86n1990", "--runout-s", "3", "--config", str(runs / "m2v.toml"),
                                    "--out", str(tmp_path), "--seed", "3"])
    assert res.exit_code == 1 and "out of reach" in res.output, res.output
    res = CliRunner().invoke(main, ["compare", str(tmp_path / "p5sp86n1990v1.h5"), "-o", str(tmp_path / "c.html")])
    assert res.exit_code == 0, res.output
    assert "the twin's run failed (as the recording): p5sp86n1990: 1990 rpm is out of reach" in res.output
    assert "run failed (as the recording): p5sp86n1990" in (tmp_path / "c.html").read_text()
    figures = {f["key"]: f for f in _compare(tmp_path / "p5sp86n1990v1.h5")["figures"]}
    assert figures["speed_error_rpm"]["measured"] is None and figures["speed_error_rpm"]["simulated"] is None
    for key in ("omega0_rpm", "ripple_rpm", "runout_damping_ratio"):
        assert abs(figures[key]["rel_error"]) < 0.01, figures[key]


def _foreign(src, dest, name):
    """A motor-2v file as another program might write it: tacho and encoder, no events, no parameters."""
    with h5py.File(src, "r") as a, h5py.File(dest, "w") as b:
        b.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, "name": name,
                        "protocol": a.attrs["protocol"], "rig": "motor-2v", "backend": "other", "status": "complete"})
        for signal in ("tacho_v", "encoder_counts"):
            ds = b.create_dataset(f"signals/{signal}", data=a[f"signals/{signal}"][...])
            ds.attrs.update(dict(a[f"signals/{signal}"].attrs))


def test_compare_a_two_valve_file_pamrig_did_not_record(runs, tmp_path):
    speed = tmp_path / "p7sp86n600v8.h5"
    _foreign(runs / "p7sp86n600v1.h5", speed, "p7sp86n600v8")
    res = CliRunner().invoke(main, ["compare", str(speed), "-o", str(tmp_path / "cmp.html")])
    assert res.exit_code == 0, res.output
    assert "found in the signal" in res.output and "the twin assumes" in res.output
    assert (tmp_path / "cmp.html").read_text().count("<img") == 4   # whole run, reach, hold, run-out
    figures = {f["key"]: f for f in _compare(speed)["figures"]}
    assert figures["speed_setpoint_rpm"]["measured"] is None      # the file does not say it
    for key in ("omega0_rpm", "ripple_rpm", "runout_damping_ratio", "runout_frequency_hz"):
        assert abs(figures[key]["rel_error"]) < HELD_TOL, figures[key]
    # a running test without its windows: the half-disc's, said so (and far from these windows)
    running = tmp_path / "p7a15sp86v8.h5"
    _foreign(runs / "p7a15sp86v1.h5", running, "p7a15sp86v8")
    res = CliRunner().invoke(main, ["compare", str(running)])
    assert res.exit_code == 0, res.output
    assert "the half-disc's at beta 48 deg" in res.output


def test_two_valve_runs_are_calibration_targets(runs, tmp_path):
    targets = cal.read_targets([runs / "p7a15sp86v1.h5", runs / "p7sp86n600v1.h5"])
    assert {(t.name, t.key) for t in targets} >= {("p7sp86n600v1", k) for k in cal.RUN_TARGET_KEYS["speed"]}
    assert all(t.setup.rig == "motor-2v" for t in targets)
    # a table may name a speed-controlled test; its figures are the speed kind's
    table = tmp_path / "t.csv"
    table.write_text("p7sp86n600,ripple_rpm,20\n")
    (t,) = cal.read_targets([table])
    assert t.setup.protocol == "speed" and dict(t.setup.values)["hold_s"] == 3.0
    table.write_text("p7sp86n600,theta,0.2\n")
    with pytest.raises(cal.CalibrationInput, match="not a figure of a speed test"):
        cal.read_targets([table])


def test_calibrate_recovers_a_known_parameter_from_a_speed_controlled_run(runs, tmp_path):
    """The fit runs the controller again for every parameter vector: a "measured" run with the
    viscous loss doubled gives it back (its ripple at the set speed and its run-out; a run-out
    of 3 s, as by default: a shorter one leaves the damping ratio jumping with its last peaks)."""
    from sim_backend.params import load_set

    base = load_set("default")
    true_viscous = 2.0 * base.values.viscous_n_m_s_per_rad
    (tmp_path / "perturbed.toml").write_text(
        base.with_values({"losses.viscous_n_m_s_per_rad": true_viscous}, name="perturbed").to_toml())
    res = CliRunner().invoke(main, ["run", "p7sp86n600", "--hold-s", "1.0", "--config", str(runs / "m2v.toml"),
                                    "--out", str(tmp_path), "--seed", "3", "--params", str(tmp_path / "perturbed.toml")])
    assert res.exit_code == 0, res.output
    res = CliRunner().invoke(main, ["calibrate", str(tmp_path / "p7sp86n600v1.h5"), "--free",
                                    "losses.viscous_n_m_s_per_rad", "-j", "1", "--json",
                                    "--out", str(tmp_path / "fitted.toml")])
    assert res.exit_code == 0, res.output
    doc = json.loads(res.output.splitlines()[-1])
    assert doc["converged"] and doc["cost_after"] < 0.01 * doc["cost_before"]
    assert doc["parameters"]["losses.viscous_n_m_s_per_rad"] == pytest.approx(true_viscous, rel=0.05)
