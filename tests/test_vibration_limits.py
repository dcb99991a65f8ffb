"""What a vibration test can measure, and what it says when it could not."""

import pytest

from .conftest import run_pamrig


def _one_line(res):
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr
    return lines[0]


def _error(res):
    """The one error line of a run that was recorded (the progress lines before it aside)."""
    lines = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert len(lines) == 1, res.stderr
    return lines[0]


# -- the smallest displacement
@pytest.mark.timeout(120)
@pytest.mark.parametrize("name", ["p8a1", "p8a2", "p8a3", "p8a15"])
def test_a_displacement_below_16_deg_is_one_line_naming_the_range(tmp_path, name):
    """p8a1 waited 120 s and failed blaming the operator; p8a2 and p8a3 were complete with
    theta, D and f all n/a."""
    res = run_pamrig(["run", name, "--out", "runs"], tmp_path)
    assert res.returncode == 2, res.stderr
    line = _one_line(res)
    assert f"{name}: displacement a{name[3:]} deg; allowed: 16 to 179 deg (below 16 deg the swing back" in line, line
    assert not (tmp_path / "runs").exists()


def _ring(tmp_path, name: str, seed: int, rate: int = 47000, **durations):
    from pamrig.analyze import analyze_path
    from pamrig.runner import RunRequest, run

    folder = tmp_path / f"{name}-{seed}-{rate}"
    folder.mkdir()
    (folder / "pamrig.toml").write_text(f"[motor]\nsample_rate_hz = {rate}\n")
    out = run(RunRequest(name=name, out_dir=folder, seed=seed, config=folder / "pamrig.toml",
                         durations=durations), echo=lambda m: None)
    return out, analyze_path(out.path)


@pytest.mark.timeout(300)
@pytest.mark.parametrize("rate", [47000, 5000])
def test_16_deg_at_5_bar_gives_the_figures_at_every_allowed_rate(tmp_path, rate):
    """5 bar is the slowest ring with the largest share of friction; 5 kS/s the noisiest
    allowed rate. (12 deg has no second swing even at 47 kS/s.) Every noise seed at every rate
    gives the damping ratio of the twin's run at 47 kS/s (the lab set's own figure)."""
    from pamrig.twin import setup_from_name, twin_figures
    from sim_backend.params import load_motor_parameters

    want = twin_figures(setup_from_name("p5a16"), load_motor_parameters("lab"))["damping_ratio"]
    assert 0.2 < want < 0.35     # friction dominates this ring (the lab's p5a20 has D 0.227)
    for seed in range(4):
        out, fa = _ring(tmp_path, "p5a16", seed, rate)
        assert out.status == "complete", out.message
        assert fa.metrics["damping_ratio"] == pytest.approx(want, rel=0.03), seed
        assert fa.metrics["frequency_hz"] == pytest.approx(9.7, rel=0.06), seed


# -- a release never seen
@pytest.mark.timeout(120)
def test_no_release_says_the_trigger_was_never_passed_and_what_was_seen(tmp_path):
    """At 3 bar the muscle does not turn the shaft back against its friction; the reason said
    'was the shaft let go?' alone, and '20 rpm' without saying it is the trigger."""
    res = run_pamrig(["run", "p3a40", "--wait-s", "2", "--seed", "1", "--out", "runs"], tmp_path)
    assert res.returncode == 1, res.stderr
    line = _error(res)
    assert line.startswith("Error: no release within 2 s: the speed never passed the 20 rpm trigger (its fastest "
                           "reading: "), line
    assert "was the shaft let go? Below 5 bar the muscle may not turn it back against its friction, or a 40 deg " \
           "release swing too little to be seen" in line, line


@pytest.mark.parametrize("bar, deg, says", [
    (8.0, 20, "was the shaft let go? A 20 deg release may also swing too little to be seen"),
    (8.0, 90, "trigger (its fastest reading: 3.0 rpm): was the shaft let go?"),
])
def test_no_release_names_a_small_release_as_a_cause(bar, deg, says):
    from experiments.vibration import VibrationTest

    test = VibrationTest(bar, deg, pre_trigger_s=0.1, ringdown_s=1.5, wait_s=120.0, trigger_rpm=20.0,
                         release_after_s=0.5)
    why = test._no_release(3.0)
    assert why.startswith("no release within 120 s: the speed never passed the 20 rpm trigger"), why
    assert why.endswith(says), why


# -- a ring-down without figures is no vibration test
@pytest.mark.timeout(120)
def test_a_ring_down_without_figures_fails_with_the_reason(tmp_path):
    """At 4 bar a 20 deg release swings back within the noise: the run was complete, every
    figure n/a."""
    import h5py

    res = run_pamrig(["run", "p4a20", "--seed", "1", "--out", "runs"], tmp_path)
    assert res.returncode == 1, res.stderr
    path = tmp_path / "runs" / "p4a20v1.h5"
    assert res.stdout.splitlines() == [f"{path.relative_to(tmp_path)}  (failed)"]
    line = _error(res)
    assert line.startswith("Error: the ring-down gave no theta, D nor f: the ring-down holds 1 usable peak(s)"), line
    assert line.endswith("(below 5 bar the muscle's spring is weak against the shaft's friction: the lab rings it "
                         "down at 5 to 8 bar)"), line
    with h5py.File(path) as f:
        assert f.attrs["status"] == "failed"
        kinds = [k.decode().rstrip("\0") for k in f["events"]["kind"]]
        assert "trigger" in kinds and kinds[-1] == "error"


def test_the_verdict_reads_only_the_kinds_essential_figures():
    from pamrig.analyze import FileAnalysis
    from pamrig.kinds import kind_of
    from pamrig.names import parse

    vib, running = kind_of(parse("p8a40")), kind_of(parse("p7a15sp86"))
    none = FileAnalysis("p8a40v1", "vibration", "running", {k: None for k in vib.figures},
                        reasons={k: "why" for k in vib.figures})
    assert vib.unfinished(none, {"pressure_bar": 8.0}) == "the ring-down gave no theta, D nor f: why"
    some = FileAnalysis("p8a40v1", "vibration", "running", {**none.metrics, "frequency_hz": 16.0})
    assert vib.unfinished(some, {"pressure_bar": 8.0}) is None
    # the running test's protocol decides: a short run-out's n/a figures leave it complete
    assert running.essential_figures == ()
    assert running.unfinished(none, {}) is None


# -- the simulated operator lets go within the wait
@pytest.mark.timeout(120)
@pytest.mark.parametrize("args, says", [
    (["--release-after-s", "200"], "--release-after-s 200 with --wait-s 120: "),
    (["--wait-s", "0.5"], "--release-after-s 0.5 with --wait-s 0.5: "),
    (["--wait-s", "10", "--release-after-s", "9.95"], "--release-after-s 9.95 with --wait-s 10: "),
])
def test_a_release_after_the_wait_is_refused_up_front(tmp_path, args, says):
    """p8a40 --release-after-s 200 was accepted and failed 120 s later."""
    res = run_pamrig(["run", "p8a40", *args, "--out", "runs"], tmp_path)
    assert res.returncode == 2, res.stderr
    line = _one_line(res)
    assert says + "the simulated operator lets go too late for the wait for the release; allowed: " \
                  "--release-after-s up to --wait-s minus 0.1 s" in line, line
    assert not (tmp_path / "runs").exists()


def test_a_release_within_the_wait_runs_and_real_hardware_has_no_simulated_operator(tmp_path):
    from pamrig.names import parse
    from pamrig.runner import UsageProblem, build_experiment

    _, values, _ = build_experiment(parse("p8a40"), {"wait_s": 10.0, "release_after_s": 9.9})
    assert values["release_after_s"] == 9.9
    with pytest.raises(UsageProblem):
        build_experiment(parse("p8a40"), {"wait_s": 0.3})
    # on hardware the operator lets go; the simulated one's default does not bound --wait-s
    assert build_experiment(parse("p8a40"), {"wait_s": 0.3}, simulated=False)[1]["wait_s"] == 0.3
    out, fa = _ring(tmp_path, "p8a40", 1, wait_s=1.0, release_after_s=0.9)
    assert out.status == "complete" and fa.metrics["frequency_hz"] == pytest.approx(16.3, rel=0.02)
