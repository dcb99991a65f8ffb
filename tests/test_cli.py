"""The CLI end to end on the simulated rig (click's CliRunner, in process)."""

import json
import math

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from pamrig import __version__
from pamrig.cli import main
from pamrig.runfile import RunFile

SHORT = ["--rest-s", "0.1", "--max-accel-s", "3", "--steady-s", "1", "--runout-s", "1.5"]


def invoke(*args):
    return CliRunner().invoke(main, list(args), catch_exceptions=False)


def test_version_and_help():
    assert __version__ in invoke("--version").output
    out = invoke("--help").output
    for cmd in ("run", "analyze", "devices", "init"):
        assert cmd in out


def test_run_writes_a_complete_run_file(in_tmp):
    res = invoke("run", "p8a05sp100", "--seed", "3", *SHORT)
    assert res.exit_code == 0, res.output
    path = in_tmp / "runs" / "p8a05sp100v1.h5"
    assert str(path.relative_to(in_tmp)) in res.output
    assert "omega0" in res.output and "rpm" in res.output
    with h5py.File(path, "r") as f:
        a = f.attrs
        assert (a["format"], a["format_version"], a["name"], a["protocol"], a["rig"], a["backend"], a["status"]) == \
            ("pamrig-run", 1, "p8a05sp100v1", "running", "motor", "sim", "complete")
        params = json.loads(a["parameters"])
        assert params["pressure_bar"] == 8 and params["spindle_pct"] == 100
        assert params["beta_deg"] == pytest.approx(16.0)
        json.loads(a["config"])
        tacho = f["signals/tacho_v"]
        assert tacho.attrs["units"] == "V" and tacho.attrs["rpm_per_volt"] == 713.0
        assert tacho.attrs["sample_rate_hz"] == 47000.0
        n = tacho.shape[0]
        for name in ("crank_angle_rad", "speed_rad_s", "p1_pa", "p2_pa", "mdot1_kg_s", "mdot2_kg_s",
                     "force1_n", "force2_n", "valve"):
            assert f["sim"][name].shape == (n,)
            assert "units" in f["sim"][name].attrs
        json.loads(f["sim"].attrs["model_parameters"])
        kinds = [k.decode() for k in f["events"]["kind"]]
        for kind in ("start", "switch_off"):
            assert kinds.count(kind) == 1
        # the tacho says what the plant did
        rpm = tacho[...] * 713.0
        true = f["sim/speed_rad_s"][...] * 30 / math.pi
        assert np.abs(rpm - true).mean() < 3.0


def test_versions_count_up_and_nothing_is_overwritten(in_tmp):
    for v in (1, 2):
        res = invoke("run", "p7a40", "--seed", "1")
        assert res.exit_code == 0, res.output
        assert f"p7a40v{v}.h5" in res.output
    before = (in_tmp / "runs" / "p7a40v1.h5").read_bytes()
    res = invoke("run", "p7a40v1")
    assert res.exit_code == 2
    assert "never overwritten" in res.output and "v3" in res.output
    assert (in_tmp / "runs" / "p7a40v1.h5").read_bytes() == before


def test_vibration_run_and_analyze_json(in_tmp):
    assert invoke("run", "p8a40", "--seed", "2").exit_code == 0
    res = invoke("analyze", "runs/p8a40v1.h5", "--json")
    obj = json.loads(res.output)
    assert obj["name"] == "p8a40v1" and obj["protocol"] == "vibration"
    for key in ("theta", "damping_ratio", "frequency_hz", "omega0_rpm", "ripple_rpm", "non_uniformity",
                "cycles_to_500rpm", "speed_rpm_at_0p16s", "runout_theta", "runout_damping_ratio",
                "runout_frequency_hz"):
        assert key in obj
    assert obj["omega0_rpm"] is None
    assert 0.02 < obj["damping_ratio"] < 0.3 and 10 < obj["frequency_hz"] < 30
    # the same figures from the simulated true speed
    sim = json.loads(invoke("analyze", "runs/p8a40v1.h5", "--json", "--source", "sim").output)
    assert sim["frequency_hz"] == pytest.approx(obj["frequency_hz"], rel=0.01)
    assert sim["damping_ratio"] == pytest.approx(obj["damping_ratio"], rel=0.1)


def test_running_figures_from_tacho_agree_with_true_states(in_tmp):
    assert invoke("run", "p7a05sp71", "--seed", "4", *SHORT).exit_code == 0
    tacho = json.loads(invoke("analyze", "runs/p7a05sp71v1.h5", "--json").output)
    sim = json.loads(invoke("analyze", "runs/p7a05sp71v1.h5", "--json", "--source", "sim").output)
    assert tacho["omega0_rpm"] == pytest.approx(sim["omega0_rpm"], rel=0.005)
    assert tacho["ripple_rpm"] == pytest.approx(sim["ripple_rpm"], rel=0.1)
    assert tacho["cycles_to_500rpm"] == sim["cycles_to_500rpm"]
    assert tacho["runout_frequency_hz"] == pytest.approx(sim["runout_frequency_hz"], rel=0.02)


MALFORMED = [
    ["run", "p9a15sp86"], ["run", "p0a15sp86"], ["run", "p-1a15sp86"], ["run", "p7a3sp86"],
    ["run", "p7a26sp86"], ["run", "p7a15sp101"], ["run", "p7a15sp86v0"], ["run", "p7a15sp"],
    ["run", "p7a15sp86ss"], ["run", "p7a15sp86xx"], ["run", "p8a0"], ["run", "p8a180"],
    ["run", "p8a400"], ["run", "pa40"], ["run", "p8"], ["run", "hello"], ["run", ""],
    ["run", "P7A15SP86"], ["run", "p7 a15sp86"], ["run", "p7,5a15sp86"], ["run", "p7a1.5sp86"],
    ["run", "p7a15sp86", "--backend", "usb"], ["run", "p7a15sp86", "--steady-s", "-1"],
    ["run", "p7a15sp86", "--steady-s", "nan"], ["run", "p7a15sp86", "--runout-s", "1e9"],
    ["run", "p7a15sp86", "--ringdown-s", "1"], ["run", "p8a40", "--steady-s", "1"],
    ["run", "p7a15sp86", "--seed", "x"], ["run", "p7a15sp86", "--params", "nonsense"],
    ["run", "p7a15sp86", "--config", "missing.toml"], ["run", "p7a15sp86", "--bogus"],
    ["run"], ["run", "p8.5a15sp86"], ["run", "p7a15sp86v1v2"],
]


@pytest.mark.parametrize("args", MALFORMED, ids=[" ".join(a) or "empty" for a in MALFORMED])
def test_malformed_names_and_options_exit_2_with_one_line(in_tmp, args):
    res = CliRunner().invoke(main, args)
    assert res.exit_code == 2, res.output
    assert "Traceback" not in res.output
    error_lines = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
    assert len(error_lines) == 1
    assert not (in_tmp / "runs").exists() or not any((in_tmp / "runs").iterdir())


def test_config_errors_name_the_key(in_tmp):
    (in_tmp / "pamrig.toml").write_text('backend = "sim"\n[motor]\nsample_rate_hz = 90000\n')
    res = CliRunner().invoke(main, ["run", "p7a15sp86"])
    assert res.exit_code == 2 and "motor.sample_rate_hz" in res.output
    (in_tmp / "pamrig.toml").write_text('[motor.tacho]\nchannel = "Dev1/ai0"\nrange_v = 3.3\n')
    res = CliRunner().invoke(main, ["run", "p7a15sp86"])
    assert res.exit_code == 2 and "motor.tacho.range_v" in res.output
    (in_tmp / "pamrig.toml").write_text('[limits]\nmax_pressure_bar = 6\n')
    res = CliRunner().invoke(main, ["run", "p7a15sp86"])
    assert res.exit_code == 2 and "refused" in res.output


def test_init_writes_a_config_that_loads(in_tmp):
    assert invoke("init").exit_code == 0
    assert CliRunner().invoke(main, ["init"]).exit_code == 2      # not overwritten
    from pamrig.config import load_config
    cfg = load_config(in_tmp / "pamrig.toml")
    assert cfg.backend == "sim" and cfg.wiring["motor"].channels["tacho"].range_v == 5.0


def test_unwritable_output_folder(in_tmp):
    (in_tmp / "afile").write_text("x")
    res = CliRunner().invoke(main, ["run", "p7a40", "--out", "afile/runs"])
    assert res.exit_code == 2
    assert "--out afile/runs: afile is not a folder" in res.output


def test_disk_full_mid_run_keeps_the_file_and_leaves_the_rig_safe(in_tmp, monkeypatch):
    import errno

    from pamrig import runfile
    from sim_backend import backend as sb

    rigs = []
    original_open = sb.open_rig
    monkeypatch.setattr(sb, "open_rig", lambda *a, **k: rigs.append(original_open(*a, **k)) or rigs[-1])
    original = runfile.RunWriter.append_block
    calls = {"n": 0}

    def failing(self, data, sim_states=None):
        calls["n"] += 1
        if calls["n"] > 5:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original(self, data, sim_states)

    monkeypatch.setattr(runfile.RunWriter, "append_block", failing)
    res = CliRunner().invoke(main, ["run", "p7a15sp86", *SHORT])
    assert res.exit_code == 1
    assert "disk is full" in res.output
    assert not rigs[0].plant.optocoupler_supply           # safe state
    with RunFile(in_tmp / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "failed"
        assert r.n_samples() == 5 * 4700                  # what was recorded is kept
        assert any(e.kind == "error" for e in r.events)


def test_devices_says_why_there_are_none(in_tmp):
    res = invoke("devices")
    assert res.exit_code == 0
    assert "NI-DAQmx" in res.output


def test_cycles_to_500rpm_from_the_recorded_optocoupler(in_tmp):
    """With the optocoupler recorded, half-turns come from its edges; they agree with the
    integrated angle."""
    (in_tmp / "pamrig.toml").write_text(
        '[motor]\nsample_rate_hz = 24000\n[motor.tacho]\nchannel = "Dev1/ai0"\nrange_v = 5.0\n'
        '[motor.optocoupler]\nchannel = "Dev1/ai1"\nrange_v = 10.0\nterminal = "rse"\n'
        '[motor.optocoupler_supply]\nchannel = "Dev1/port0/line0"\n')
    # at 5 bar the lab set's motor is still gaining speed at 1.5 s: give it the time to settle
    res = invoke("run", "p5a1sp100", "--seed", "1", *SHORT, "--max-accel-s", "4")
    assert res.exit_code == 0, res.output
    path = in_tmp / "runs" / "p5a1sp100v1.h5"
    with RunFile(path) as r:
        assert "optocoupler" in r.signal_names and r.sample_rate("optocoupler") == 24000
        from pamrig.analyze import optocoupler_edges
        edges = optocoupler_edges(r, 0.0, 2.0)
        assert len(edges) > 10
    with_opto = json.loads(invoke("analyze", str(path), "--json").output)
    assert with_opto["cycles_to_500rpm"] == 1          # at 5 bar more than one cycle, as on the rig
    from pamrig.analysis import acceleration
    from pamrig.analyze import speed_rpm
    with RunFile(path) as r:
        t, v, fs = speed_rpm(r)
        start = r.event_times("start")[0]
    assert acceleration(t, v, start, fs).cycles_to_500rpm == 1   # from the integrated angle


def _listed_peaks(text: str) -> dict:
    """``pamrig analyze --peaks``' text: {label: [(t, rpm, used), ...]}."""
    out: dict = {}
    label = None
    for line in text.splitlines():
        if line.strip().startswith("peaks of the "):
            label = line.strip().removeprefix("peaks of the ").split(" (")[0]
            out[label] = []
        elif label and line.startswith("    "):
            t, v, used = line.split()
            out[label].append((float(t), float(v), used == "yes"))
        else:
            label = None
    return out


def test_analyze_json_with_peaks_holds_the_peaks_the_text_lists(tmp_path):
    """``--peaks --json``: each file's object holds its ring-downs' peaks under ``peaks``, the
    same the text lists (worksheet 1 computes from them); without ``--peaks`` there are none."""
    from .conftest import run_pamrig

    for args in (["p7a20"], ["p8a05sp100", *SHORT]):
        assert run_pamrig(["run", *args, "--seed", "1"], tmp_path).returncode == 0
    for path, label in (("runs/p7a20v1.h5", "ringdown"), ("runs/p8a05sp100v1.h5", "runout")):
        text = run_pamrig(["analyze", path, "--peaks"], tmp_path)
        with_peaks = run_pamrig(["analyze", path, "--peaks", "--json"], tmp_path)
        plain = run_pamrig(["analyze", path, "--json"], tmp_path)
        assert text.returncode == with_peaks.returncode == plain.returncode == 0, text.stderr + with_peaks.stderr
        listed = _listed_peaks(text.stdout)[label]
        peaks = json.loads(with_peaks.stdout)["peaks"]
        assert set(peaks) == {label} and len(listed) >= 3 and len(peaks[label]) == len(listed)
        for p, (t, v, used) in zip(peaks[label], listed):
            assert set(p) == {"t_s", "rpm", "used"} and p["used"] is used
            assert p["t_s"] == pytest.approx(t, abs=1e-5) and p["rpm"] == pytest.approx(v, abs=0.01)
        assert "peaks" not in json.loads(plain.stdout)
