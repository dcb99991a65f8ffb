"""Small defects a user met at pamrig's edges: each message says what is accepted, once."""

import pytest

from tests.conftest import run_pamrig


def _one_line(res):
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    return lines[0]


# -- the two-valve motor's fill windows: the declared bound is what Commutation accepts
def test_a_fill_window_at_360_deg_is_refused_by_the_option_saying_below_360(tmp_path):
    (tmp_path / "m2v.toml").write_text("[motor-2v]\n")
    res = run_pamrig(["run", "p7a15sp86", "--config", "m2v.toml", "--on-1-deg", "360", "--off-1-deg", "90",
                      "--on-2-deg", "180", "--off-2-deg", "270"], tmp_path)
    assert res.returncode == 2
    line = _one_line(res)
    assert "--on-1-deg 360.0: allowed 0 to below 360" in line, line
    assert not (tmp_path / "runs").exists()


def test_the_window_options_declare_the_bounds_commutation_accepts():
    from drivers.rigs.motor2v import Commutation
    from pamrig.kinds.base import ParameterError
    from pamrig.kinds.running import WINDOWS

    for p in WINDOWS:
        assert p.allowed() == "0 to below 360"
        assert p.check(359.9) == 359.9 and p.check(0) == 0.0
        with pytest.raises(ParameterError, match="allowed 0 to below 360"):
            p.check(360.0)
    Commutation(359.9, 90.0, 180.0, 270.0)
    with pytest.raises(ValueError, match="allowed: 0 to below 360 deg"):
        Commutation(360.0, 90.0, 180.0, 270.0)


# -- experiment names: each kind's form once, the version said once
@pytest.mark.parametrize("bad", ["BAD", "p7a15sp", "armx"])
def test_a_bad_name_lists_each_form_once_and_the_version_once(tmp_path, bad):
    res = run_pamrig(["run", bad], tmp_path)
    assert res.returncode == 2
    line = _one_line(res)
    assert line.count("v<n>") == 1 and "optional v<n>" not in line, line
    forms = line.split("allowed: ", 1)[1].split("; each may end in a version v<n>")[0].split(", ")
    assert len(forms) == len(set(forms)) > 1, forms
    assert not (tmp_path / "runs").exists()


def test_a_bad_arm_sequence_name_is_not_offered_an_angle(tmp_path):
    line = _one_line(run_pamrig(["run", "arm-sequencex"], tmp_path))
    assert line.endswith("allowed: arm-sequence[v<n>]") and "deg" not in line, line


def test_a_sweep_of_a_bad_name_says_it_the_same_way(tmp_path):
    res = run_pamrig(["sweep", "p7a{1,2}sp"], tmp_path)
    assert res.returncode == 2
    line = _one_line(res)
    assert line.count("v<n>") == 1 and "speed-controlled running test p<bar>sp<percent>n<rpm>" in line, line


# -- parameter sets: every rig's sets in the refusal, and which rig's default is shown
def test_an_unknown_set_is_refused_with_every_rigs_sets(tmp_path):
    res = run_pamrig(["params", "show", "nope"], tmp_path)
    assert res.returncode == 2 and res.stdout == ""
    line = _one_line(res)
    assert "no parameter set 'nope'; shipped: motor lab (the default), prior, report; arm default" in line, line


def test_show_default_says_whose_default_it_prints(tmp_path):
    res = run_pamrig(["params", "show", "default"], tmp_path)
    assert res.returncode == 0
    assert _one_line(res) == "pamrig params show: default is the motor's lab set (the arm's default: --rig arm)"
    assert res.stdout == run_pamrig(["params", "show", "lab"], tmp_path).stdout
    arm = run_pamrig(["params", "show", "default", "--rig", "arm"], tmp_path)
    assert arm.returncode == 0 and arm.stderr == "" and "antagonistic arm" in arm.stdout.splitlines()[0]


def test_show_lab_into_a_file_is_the_toml_alone(tmp_path):
    from sim_backend.params import load_set

    res = run_pamrig(["params", "show", "lab"], tmp_path)
    assert res.returncode == 0 and res.stderr == ""
    (tmp_path / "mine.toml").write_text(res.stdout)
    assert load_set(str(tmp_path / "mine.toml"), "motor").values == load_set("lab", "motor").values


# -- a running motor that starts backwards: every message says so
@pytest.fixture(scope="module")
def backwards_run(tmp_path_factory):
    """p7a25sp86 with muscle 1 resting 10 deg before the switch point and an ideal supply: the
    shaft starts backwards (with the lab set's supply line this one starts forwards)."""
    import re

    d = tmp_path_factory.mktemp("backwards")
    lab = run_pamrig(["params", "show", "lab"], d).stdout
    neg = re.sub(r"(?m)^crank_phase_error_deg = \S+", "crank_phase_error_deg = -10.0", lab)
    (d / "neg.toml").write_text(re.sub(r"(?m)^line_volume_m3 = \S+", "line_volume_m3 = 0.0", neg))
    res = run_pamrig(["run", "p7a25sp86", "--params", "neg.toml", "--seed", "1", "--runout-s", "0.5"], d)
    return d, res


def test_a_motor_that_starts_backwards_fails_saying_backwards(backwards_run):
    _d, res = backwards_run
    assert res.returncode == 1, res.stderr
    last = res.stderr.strip().splitlines()[-1]
    assert "the shaft turned backwards (negative speed: -" in last and "rpm 1.5 s after the start" in last, last


def test_its_analysis_says_backwards_not_only_that_500_rpm_was_never_reached(backwards_run):
    import json

    d, _res = backwards_run
    res = run_pamrig(["analyze", "runs/p7a25sp86v1.h5", "--json"], d)
    out = json.loads(res.stdout)
    assert out["cycles_to_500rpm"] is None and out["speed_rpm_at_0p16s"] < 0
    assert "the shaft turned backwards (negative speed, down to -" in out["reasons"]["cycles_to_500rpm"]
    assert "backwards" in out["reasons"]["omega0_rpm"]
    assert out["half_turn_s"] is None
    assert "never turned 180 deg forwards" in out["reasons"]["half_turn_s"], out["reasons"]["half_turn_s"]
    assert "the shaft turned backwards (negative speed" in out["reasons"]["half_turn_s"]


def test_a_recording_of_it_without_events_says_backwards_and_counts_no_cycles(backwards_run):
    """Out to CSV and back in: no events, the instants come from the signal alone."""
    import json

    d, _res = backwards_run
    assert run_pamrig(["export", "runs/p7a25sp86v1.h5", "--to", "csv", "--out", "csv/"], d).returncode == 0
    imp = run_pamrig(["import", "csv/p7a25sp86v1.csv", "--name", "p7a25sp86v9", "--out", "imported"], d)
    assert imp.returncode == 0, imp.stderr
    out = json.loads(run_pamrig(["analyze", "imported/p7a25sp86v9.h5", "--json"], d).stdout)
    assert out["cycles_to_500rpm"] is None       # half-turns the wrong way are not a start
    reason = out["reasons"]["cycles_to_500rpm"]
    # whether the shaft, turned round, still passes 500 rpm within the window depends on the set
    assert "before it reached 500 rpm" in reason or "the speed never reached 500 rpm" in reason, reason
    for key in ("omega0_rpm", "cycles_to_500rpm"):
        assert "the shaft turned backwards (negative speed, down to -" in out["reasons"][key], out["reasons"][key]


def test_a_start_that_runs_forwards_is_not_called_backwards():
    import numpy as np

    from pamrig.analysis.direction import backwards

    assert backwards(np.r_[np.linspace(0, -40, 50), np.linspace(-40, 480, 500)]) == ""
    assert backwards(np.zeros(10)) == "" and backwards(np.array([])) == ""
    assert backwards(np.linspace(0, -900, 100)) == ": the shaft turned backwards (negative speed, down to -900 rpm)"


# -- the campaign CSV: a blank figure carries its reason, as the page's n/a does
def test_the_campaign_csv_gives_the_reason_of_each_blank_figure(tmp_path):
    import csv

    res = run_pamrig(["sweep", "p7a15sp86", "--seed", "1", "--out", "camp", "--rest-s", "0.1",
                      "--steady-s", "0.5", "--runout-s", "1"], tmp_path)
    assert res.returncode == 0, res.stderr
    rows = {r[0]: r[1:] for r in csv.reader((tmp_path / "camp" / "report_running.csv").read_text().splitlines())}
    assert rows["air_per_rev_nl"] == [""]
    assert rows["why air_per_rev_nl is n/a"] == ["the air use comes from the simulated supply mass flow: "
                                                 "analyze with --source sim"]
    assert float(rows["omega0_rpm"][0]) > 200 and "why omega0_rpm is n/a" not in rows
    blank = [k for k, v in rows.items() if v == [""]]
    assert blank and all(rows[f"why {k} is n/a"][0] for k in blank)


# -- a serial board's wiring is checked against the board's limits, not the USB-6009's
SERIAL_WIRING = ('[motor]\nsample_rate_hz = {rate}\n[motor.tacho]\nchannel = "adc0"\nrange_v = 3.3\n'
                 '[motor.optocoupler_supply]\nkind = "do"\nchannel = "out0"\n')


def test_the_usb6009s_limits_are_said_as_the_usb6009s(tmp_path):
    (tmp_path / "daq.toml").write_text('backend = "daqmx"\n' + SERIAL_WIRING.format(rate=50000))
    line = _one_line(run_pamrig(["run", "p7a15sp86", "--config", "daq.toml"], tmp_path))
    assert "motor.sample_rate_hz = 50000; allowed: 5000 to 48000 S/s (below 5000 " in line, line
    assert line.endswith("; the USB-6009 samples 48000 S/s at most)"), line


def test_a_serial_boards_wiring_is_not_held_to_the_usb6009s_limits():
    from pamrig.config import tomllib

    from pamrig.config import ConfigError, config_from_dict

    doc = tomllib.loads('backend = "serial"\n' + SERIAL_WIRING.format(rate=50000))
    cfg = config_from_dict(doc, "b.toml")
    assert cfg.wiring["motor"].sample_rate_hz == 50000 and cfg.wiring["motor"].channels["tacho"].range_v == 3.3
    with pytest.raises(ConfigError, match="the USB-6009 samples 48000 S/s at most"):
        config_from_dict(doc | {"backend": "daqmx"}, "b.toml")
    with pytest.raises(ConfigError, match="the USB-6009 samples 48000 S/s at most"):   # the file's board, --backend daqmx
        config_from_dict(doc, "b.toml", backend_override="daqmx")
    config_from_dict(doc | {"backend": "sim"}, "b.toml", backend_override="serial")
    bad = tomllib.loads('backend = "serial"\n' + SERIAL_WIRING.format(rate=47000.5))
    with pytest.raises(ConfigError) as e:
        config_from_dict(bad, "b.toml")
    assert "USB-6009" not in str(e.value) and "a whole number 5000 to 4294967295 S/s (" in str(e.value)
    assert "the serial protocol's CONFIGURE carries 4294967295 at most" in str(e.value)
    neg = tomllib.loads('backend = "serial"\n' + SERIAL_WIRING.format(rate=47000).replace("3.3", "-1"))
    with pytest.raises(ConfigError, match="range_v = -1; allowed: above 0 V .a serial board reads with its own"):
        config_from_dict(neg, "b.toml")


@pytest.mark.timeout(60)
def test_a_serial_board_runs_at_its_own_rate_and_refuses_one_above_it(tmp_path):
    """The emulated board streams 50 kS/s at most (its HELLO_ACK): 50 kS/s runs, 60 kS/s is refused by the board."""
    from drivers.rigs.motor import MotorManualSettings
    from pamrig.runfile import RunFile
    from sim_backend.emulator import BoardEmulator

    settings = MotorManualSettings(configuration="running", pressure_bar=7, spindle_pct=86, beta_deg=48,
                                   displacement_deg=0.0, release_after_s=None)
    short = ["--yes", "--rest-s", "0.1", "--steady-s", "0.3", "--runout-s", "0.3", "--max-accel-s", "4"]
    for rate in (50000, 60000):
        (tmp_path / "b.toml").write_text('backend = "serial"\n' + SERIAL_WIRING.format(rate=rate))
        with BoardEmulator("motor", settings, seed=1) as emu:
            res = run_pamrig(["run", "p7a15sp86", "--config", "b.toml", "--port", emu.port, *short], tmp_path)
        if rate == 50000:
            assert res.returncode == 0, res.stderr
            with RunFile(tmp_path / "runs" / "p7a15sp86v1.h5") as r:
                assert r.sample_rate("tacho_v") == 50000 and r.status == "complete"
        else:
            assert res.returncode == 2
            assert _one_line(res).endswith("60000 S/s is more than the board 'pamrig-emulator (motor)' streams "
                                           "(50000 S/s at most)")


# -- the speed-controlled test starts a low set speed at the strongest windows, as docs/control.md says
def test_a_low_set_speed_starts_the_motor_and_is_held_or_refused_for_what_it_is(tmp_path):
    (tmp_path / "m2v.toml").write_text("[motor-2v]\n")
    short = ["--config", "m2v.toml", "--seed", "1", "--hold-s", "0.75", "--runout-s", "0.5"]   # two turns at 160 rpm
    held = run_pamrig(["run", "p5sp43n200", *short], tmp_path)
    assert held.returncode == 0, held.stderr               # before: "the motor did not start ... 0 rpm"
    assert held.stdout.splitlines()[1].startswith("set 200 rpm: error ")
    low = run_pamrig(["run", "p7sp86n170", *short], tmp_path)   # the weakest windows hold 180 rpm there (docs/control.md)
    assert low.returncode == 1
    last = low.stderr.strip().splitlines()[-1]
    assert "170 rpm is below what the weakest windows hold at 7 bar and 86 %: the motor stays at 18" in last, last



# -- pamrig.toml: every refusal names the file and the key, in words
@pytest.mark.parametrize("toml, says", [
    ('[sim]\nseed = -1\n', "sim.seed = -1; allowed: 0 to 4294967295 (a whole number, as --seed)"),
    ('[sim]\nparameters = "nope"\n', "sim.parameters = 'nope'; shipped: motor lab (the default), prior, report; "
                                     "arm default (or a .toml path)"),
    ('[sim]\nparameters = "mine.toml"\n', "sim.parameters = 'mine.toml': no such file"),
    ('[motor]\nsample_rate_hz = "fast"\n', "motor.sample_rate_hz: expected a number, got 'fast'"),
    ('[serial]\nbaud = -1\n', "serial.baud = -1; allowed: a whole number above 0 (e.g. 115200)"),
])
def test_a_bad_configuration_value_is_one_line_naming_the_file_and_the_key(tmp_path, toml, says):
    (tmp_path / "pamrig.toml").write_text(toml)
    res = run_pamrig(["run", "p7a15sp86"], tmp_path)
    assert res.returncode == 2
    line = _one_line(res)
    assert line.startswith(f"Error: pamrig run: {tmp_path / 'pamrig.toml'}: ") and line.endswith(says), line
    assert not (tmp_path / "runs").exists()


# -- import: a sample no input could have read is refused before anything is written
@pytest.mark.parametrize("bad, says", [("nan", "nan V is not a reading"), ("1e300", "1e+300 V is not a reading"),
                                       ("-25", "-25 V is not a reading")])
def test_import_refuses_a_recording_with_a_sample_no_input_reads(tmp_path, bad, says):
    rows = [f"{k / 47000:.9f},{0.5 if k != 100 else bad}" for k in range(2000)]
    (tmp_path / "rec.csv").write_text("time_s,tacho_v [V]\n" + "\n".join(rows) + "\n")
    res = run_pamrig(["import", "rec.csv", "--name", "p7a15sp86", "--out", "imported"], tmp_path)
    assert res.returncode == 2                          # before: a file written, then a traceback
    line = _one_line(res)
    assert f"rec.csv: channel 'tacho_v [V]', sample 101: {says} (allowed: a finite value within +-20 V" in line, line
    assert "Traceback" not in res.stderr and not (tmp_path / "imported").exists()


# -- a bad parameter set for a run is refused naming where it was given, before a file is made
def test_a_bad_parameter_set_for_a_run_says_where_it_was_given(tmp_path):
    (tmp_path / "bad.toml").write_text("not toml at all\n")
    (tmp_path / "folder").mkdir()
    (tmp_path / "c.toml").write_text('[sim]\nparameters = "bad.toml"\n')
    cases = [(["run", "p8a20", "--params", "bad.toml"], "Error: pamrig run: --params: bad.toml: not valid TOML"),
             (["run", "p8a20", "--config", "c.toml"], "Error: pamrig run: c.toml: sim.parameters: bad.toml: not valid TOML"),
             (["run", "arm-step20", "--params", "lab"], "Error: pamrig run: --params: no parameter set 'lab' for the arm"),
             (["run", "p8a20", "--params", "folder"], "Error: pamrig run: --params: 'folder' is a folder, not a "
                                                      "parameter file"),
             (["params", "show", "folder"], "Error: pamrig params show: 'folder' is a folder, not a parameter file")]
    for args, says in cases:
        res = run_pamrig(args, tmp_path)
        assert res.returncode == 2, (args, res.stderr)
        assert _one_line(res).startswith(says), (args, res.stderr)
    assert not (tmp_path / "runs").exists()
    (tmp_path / "lab").mkdir()                          # a shipped set's name wins over a folder of that name
    assert run_pamrig(["params", "show", "lab"], tmp_path).returncode == 0


@pytest.mark.parametrize("free", [",,", "losses.viscous_n_m_s_per_rad,", ",losses.coulomb_n_m"])
def test_calibrate_says_an_empty_free_key_is_empty(tmp_path, free):
    (tmp_path / "t.csv").write_text("p7a20,frequency_hz,14.6\n")
    res = run_pamrig(["calibrate", "t.csv", "--free", free, "-j", "1"], tmp_path)
    assert res.returncode == 2                          # before: "--free: unknown key ''"
    assert _one_line(res).endswith("--free: an empty key (two commas in a row, or one at an end); give "
                                   "comma-separated dotted keys, e.g. losses.viscous_n_m_s_per_rad")
    assert not (tmp_path / "calibrated.toml").exists()


def test_report_of_a_folder_without_run_files_is_one_line_and_writes_nothing(tmp_path):
    (tmp_path / "empty").mkdir()
    res = run_pamrig(["report", "empty"], tmp_path)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "no run files" in res.stderr and not (tmp_path / "empty" / "report.html").exists()


@pytest.mark.timeout(120)
def test_a_sweep_with_nothing_to_do_counts_its_runs_in_words(tmp_path):
    assert run_pamrig(["sweep", "p6a20", "--out", "c", "--ringdown-s", "1"], tmp_path, timeout=100).returncode == 0
    again = run_pamrig(["sweep", "p6a20", "--out", "c", "--ringdown-s", "1"], tmp_path, timeout=100)
    assert again.returncode == 0 and "nothing to run: 1 run done, 0 runs kept" in again.stdout


def test_a_runout_recorded_too_short_says_how_short(tmp_path):
    res = run_pamrig(["run", "p8a1sp100", "--steady-s", "0.5", "--runout-s", "0.3", "--seed", "2"], tmp_path)
    assert res.returncode == 0, res.stderr
    doc = run_pamrig(["analyze", "runs/p8a1sp100v1.h5"], tmp_path).stdout
    line = next(x for x in doc.splitlines() if x.strip().startswith("runout_damping_ratio"))
    assert "n/a" in line and "the recording ends 0.30 s after the switch-off" in line, line
