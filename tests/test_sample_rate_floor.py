"""The sample rate a configuration may give a rig has a floor its analysis needs: 5 kS/s for the
motor's tacho (its figures come after a 200 Hz low-pass, and the noise that leaves grows as
the rate falls), 1 kS/s for the arm (its controller is tuned at that rate). A slower rate is
one line (exit 2, nothing written); at the floor the figures are those of 47 kS/s."""

from pathlib import Path

import pytest

from .conftest import run_pamrig


def _one_line(res):
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    return lines[0]


@pytest.mark.timeout(120)
@pytest.mark.parametrize("rig, name, rate, allowed", [
    ("motor", "p7a15sp86", 1, "allowed: 5000 to 48000 S/s (below 5000 the noise left after the tacho's 200 Hz"),
    ("motor", "p8a40", 10, "allowed: 5000 to 48000 S/s"),
    ("motor", "p7a15sp86", 4999, "allowed: 5000 to 48000 S/s"),
    ("motor-2v", "p7sp86n600", 2000, "allowed: 5000 to 48000 S/s"),
    ("arm", "arm-step20", 500, "allowed: 1000 to 48000 S/s (below 1000 the controller, tuned at 1 kS/s,"),
])
def test_a_rate_below_what_the_analysis_needs_is_one_line(tmp_path, rig, name, rate, allowed):
    """At 1 S/s the run failed with '24 optocoupler edges in 1 samples' (an internal error), at
    10 S/s it was complete with ripple 0.0 rpm, at 1 S/s the arm complete with no figure."""
    (tmp_path / "pamrig.toml").write_text(f"[{rig}]\nsample_rate_hz = {rate}\n")
    res = run_pamrig(["run", name, "--out", "runs"], tmp_path)
    assert res.returncode == 2, res.stderr
    line = _one_line(res)
    assert f"{rig}.sample_rate_hz = {rate}; {allowed}" in line, line
    assert not (tmp_path / "runs").exists()


def test_a_serial_boards_rate_has_the_same_floor():
    from pamrig.config import ConfigError, config_from_dict, tomllib

    doc = tomllib.loads('backend = "serial"\n[motor]\nsample_rate_hz = 4000\n')
    with pytest.raises(ConfigError, match="allowed: a whole number 5000 to 4294967295 S/s .below 5000 the noise"):
        config_from_dict(doc, "b.toml")
    doc["motor"]["sample_rate_hz"] = 5000
    assert config_from_dict(doc, "b.toml").wiring["motor"].sample_rate_hz == 5000


def _figures(tmp_path: Path, name: str, rate: int, seed: int) -> dict:
    from pamrig.analyze import analyze_path
    from pamrig.runner import RunRequest, run

    folder = tmp_path / f"{rate}"
    folder.mkdir(exist_ok=True)
    (folder / "pamrig.toml").write_text(f"[motor]\nsample_rate_hz = {rate}\n")
    out = run(RunRequest(name=name, out_dir=folder, seed=seed, config=folder / "pamrig.toml"), echo=lambda m: None)
    assert out.status == "complete", out.message
    return analyze_path(out.path).metrics


@pytest.mark.timeout(300)
@pytest.mark.parametrize("name, seed, keys, rel", [
    # the slowest running test: its ripple reads 4 % high at 5 kS/s; this seed's run-out gave f 97 Hz
    ("p5a05sp43", 0, ("ripple_rpm", "non_uniformity", "runout_damping_ratio", "runout_frequency_hz"), 0.05),
    ("p7a15sp86", 1, ("omega0_rpm", "ripple_rpm", "first_switch_s", "runout_damping_ratio",
                      "runout_frequency_hz"), 0.02),
    # a two-swing ring-down at 5 bar: this seed's lost its figures to the filter's end
    ("p5a18", 8, ("theta", "damping_ratio", "frequency_hz"), 0.05),
])
def test_at_the_floor_the_figures_are_those_of_47_khz(tmp_path, name, seed, keys, rel):
    slow, fast = _figures(tmp_path, name, 5000, seed), _figures(tmp_path, name, 47000, seed)
    for key in keys:
        assert slow[key] == pytest.approx(fast[key], rel=rel), (key, slow[key], fast[key])
