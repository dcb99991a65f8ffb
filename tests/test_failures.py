"""Bad input is one line; a run that did not do its experiment is failed; the steady state is found."""

import itertools

import numpy as np
import pytest
from click.testing import CliRunner

from experiments.base import SteadyDetector
from pamrig.cli import main
from pamrig.runfile import RunFile

from .conftest import run_pamrig


@pytest.mark.parametrize("args, says", [
    (["run", "p7a15sp86", "--port", "/dev/ttyACM0"], "--port /dev/ttyACM0: applies to --backend serial only"),
    (["run", "p7a15sp86", "--seed", "-1"], "'--seed'"),
    (["run", "p7a15sp86", "--backend", "serial", "--port", "/dev/x", "--seed", "1"], "--seed: applies to the simulated rig"),
    (["run", "p7a15sp86", "--backend", "daqmx", "--realtime"], "--realtime: applies to the simulated rig"),
    (["run", "arm-sine0"], "moves nothing"),
    (["run", "arm-stepm0"], "moves nothing"),
    (["run", "p7a15sp86", "--steady-s", "0"], "--steady-s 0.0: allowed 0.1 to 600"),
    (["run", "p\uff17a15sp86"], "plain ASCII"),
    (["run", "p7a15sp86v99999999999999999999"], "allowed: v1 to v99999"),
    (["run", "p7a15sp86v" + "9" * 5000], "allowed: v1 to v99999"),
    (["run", "p7a15sp86", "--params", "/nonexistent.toml"], "/nonexistent.toml"),
    (["run", "p7a15sp86", "--params", "."], "'.'"),
    (["run", "p7a15sp86", "--bogus"], "--bogus"),
    (["run", "p7a15sp86", "--no-browser"], "--no-browser: applies with --watch only"),
    (["run"], "NAME"),
    (["emulate", "--params", "bogus"], "--params"),
    (["report", "x.h5", "-o", "nodir/x.html"], "the folder nodir does not exist"),
    (["sweep", "p{5..8a20"], "unbalanced"),
    (["sweep", "p8a20", "--redo", "everything"], "--redo"),
    (["analyze"], "FILES"),
])
def test_bad_input_is_one_line_naming_the_option(in_tmp, args, says):
    (in_tmp / "x.h5").write_bytes(b"")
    res = CliRunner().invoke(main, args + ["--out", "outdir"] if args[0] == "run" and len(args) > 1 else args)
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: "), res.output
    assert says in lines[0]
    assert not (in_tmp / "outdir").exists()          # a refused run touches nothing


def test_usage_error_from_the_real_command_is_one_line(tmp_path):
    res = run_pamrig(["run", "p7a15sp86", "--seed", "-1", "--out", "o"], tmp_path, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "Error: pamrig run: Invalid value for '--seed': -1 is not in the range 0<=x<=4294967295."]
    assert not (tmp_path / "o").exists()


def test_output_that_cannot_be_written_is_one_line(in_tmp):
    res = CliRunner().invoke(main, ["init", "-o", "/proc/x.toml"])
    assert res.exit_code == 1 and res.output.count("\n") == 1 and "cannot write /proc/x.toml" in res.output


def _run(args):
    return CliRunner().invoke(main, ["run", *args, "--out", "runs"])


def test_no_release_in_time_is_failed_with_its_reason(in_tmp):
    # at 2 bar the muscle does not turn the shaft back against its friction: nothing to see
    # (a simulated operator who lets go after the wait is refused up front)
    res = _run(["p2a40", "--wait-s", "0.5", "--release-after-s", "0.2"])
    assert res.exit_code == 1, res.output
    assert "Error: no release within 0.5 s: the speed never passed the 20 rpm trigger" in res.output
    with RunFile(in_tmp / "runs" / "p2a40v1.h5") as r:
        assert r.status == "failed"
        assert [e.detail for e in r.events if e.kind == "error"][0].startswith("no release within 0.5 s")


def test_closed_throttle_is_a_motor_that_did_not_start(in_tmp):
    res = _run(["p7a15sp0", "--steady-s", "0.2", "--runout-s", "0.2"])
    assert res.exit_code == 1, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
    assert len(errors) == 1 and "did not start" in errors[0] and "sp0" in errors[0]
    with RunFile(in_tmp / "runs" / "p7a15sp0v1.h5") as r:
        assert r.status == "failed"
        kinds = [e.kind for e in r.events]
        assert "error" in kinds and "switch_off" in kinds and "steady" not in kinds


def test_worksheet_run_finds_its_steady_state(in_tmp):
    """Worksheet 2's p7a1sp57 --seed 1: steady long before the 5 s limit."""
    res = _run(["p7a1sp57", "--seed", "1", "--steady-s", "0.3", "--runout-s", "0.2"])
    assert res.exit_code == 0, res.output
    with RunFile(in_tmp / "runs" / "p7a1sp57v1.h5") as r:
        assert r.status == "complete"
        assert r.event_times("steady") and r.event_times("steady")[0] < 4.0
        assert not r.event_times("steady_timeout")


def _lab_steady(v: np.ndarray, fs: float, end_s: float) -> bool:
    """The lab's view: the means of the last two 1.5 s (several turns) agree within 1 %."""
    a = v[int((end_s - 3.0) * fs):int((end_s - 1.5) * fs)].mean()
    b = v[int((end_s - 1.5) * fs):int(end_s * fs)].mean()
    return min(a, b) > 30 and abs(a - b) <= 0.01 * (a + b) / 2


def test_steady_state_is_found_wherever_the_speed_is_steady():
    """A grid of pressures, openings and half-disc settings on the simulated motor: where
    the speed ends steady, the detector finds it within the 5 s limit, and what it calls
    steady is within 2 % of the final speed (relative: it holds for any calibration)."""
    from sim_backend.motor import simulate
    fs, block = 47000.0, 4700
    rng = np.random.default_rng(1)
    steady_points = 0
    for p, sp, a in itertools.product((3, 5, 8), (14, 29, 57, 100), (0.5, 1.5, 2.5)):
        run = simulate("running", supply_pressure_bar=p, spindle_pct=sp, beta_deg=32 * a, on_s=0.0,
                       off_s=10.0, duration_s=6.5)
        v = run.speed_rpm + rng.normal(0.0, 1.5, run.speed_rpm.size)   # the tacho's noise, in rpm
        det = SteadyDetector(block / fs)
        found = None
        for i in range(0, int(5.0 * fs), block):
            if det.add(float(v[i:i + block].mean())):
                found = (i + block) / fs
                break
        label = f"p{p} sp{sp} a{a}"
        final = v[int(5.0 * fs):].mean()
        if _lab_steady(v, fs, 6.5):
            steady_points += 1
            assert found is not None, f"{label}: steady at {final:.1f} rpm, but not detected within 5 s"
        if found is not None:
            after = v[int(found * fs):int((found + 0.5) * fs)].mean()
            assert abs(after - final) <= 0.02 * abs(final), f"{label}: called steady at {after:.1f} rpm, ends at {final:.1f}"
    # the lab set's throttle is shut below about 28 % opening: half the grid never runs; at 57 %
    # with the larger pre-shifts the flywheel is still coming up to speed after 6.5 s (p8 a2.5:
    # 1759 rpm at 6 s, 1766 at 8 s), so 14 of the 18 that run end steady; at least 12 must
    assert steady_points >= 12
