"""Instants found in the signal when a file lacks pamrig's events (known-answer signals)."""

import shutil

import h5py
import numpy as np
import pytest

from pamrig.analysis import detect
from pamrig.analysis.detect import detect_running, detect_vibration, longest_steady_span
from pamrig.analyze import analyze_path
from pamrig.runner import RunRequest, run

from .knowns import TOLERANCE, check_figures, ringdown, running, write_run


def test_longest_steady_span():
    m = np.array([0.0, 5, 100, 100.5, 99.8, 100.2, 120, 120.1, 50])
    assert longest_steady_span(m, 0.01) == (2, 6)
    assert longest_steady_span(m, 0.001) == (6, 8)
    assert longest_steady_span(np.array([1.0, 1.0, 1.0]), 0.01) is None   # below the 30 rpm floor


def test_running_instants_of_a_known_signal():
    k = running()
    ev = detect_running(k.speed_rpm, k.fs)
    assert ev.start_s == pytest.approx(k.instants["start"], abs=0.002)
    # the envelope is within 1 % of W from 0.69 s after the start on
    assert k.instants["start"] + 0.6 <= ev.steady_from_s <= k.instants["start"] + 0.8
    assert k.instants["switch_off"] - 0.15 <= ev.steady_to_s <= k.instants["switch_off"]
    assert ev.switch_off_s == pytest.approx(k.instants["switch_off"], abs=0.04)
    assert ev.steady_rpm == pytest.approx(851.0, rel=0.002)


def test_known_instants_bound_the_search():
    k = running()
    ev = detect_running(k.speed_rpm, k.fs, start_s=0.3, switch_off_s=2.0)
    assert ev.start_s == 0.3 and ev.switch_off_s == 2.0
    assert ev.steady_to_s <= 2.0


def test_ringdown_release_and_trigger():
    k = ringdown()
    ev = detect_vibration(k.speed_rpm, k.fs)
    # |600 sin(2 pi 20 s)| passes 20 rpm (+1 rpm offset aside) 0.27 ms after the release
    assert ev.trigger_s == pytest.approx(k.instants["release"] + 0.00027, abs=0.0005)
    assert ev.release_s == pytest.approx(k.instants["release"], abs=0.005)
    assert ev.release_s <= ev.trigger_s


def test_no_motion_finds_nothing():
    x = np.random.default_rng(0).normal(0, 1.5, 30000)
    ev = detect_running(x, 10000.0)
    assert ev.start_s is None and ev.steady_from_s is None and ev.switch_off_s is None
    v = detect_vibration(x, 10000.0)
    assert v.release_s is None and v.trigger_s is None


def test_chunked_detection_equals_the_whole_array(tmp_path, monkeypatch):
    k = running()
    whole = detect_running(k.speed_rpm, k.fs)
    monkeypatch.setattr(detect, "CHUNK_SAMPLES", 4096)
    with h5py.File(tmp_path / "x.h5", "w") as f:
        ds = f.create_dataset("x", data=k.volts, chunks=(1000,))
        chunked = detect_running(ds, k.fs, 713.0)
    for a, b in zip(whole.__dict__.values(), chunked.__dict__.values()):
        assert a == pytest.approx(b, rel=1e-4, abs=2e-3)


@pytest.mark.parametrize("events", [(), ((0.3, "start", ""), (3.3, "switch_off", ""))],
                         ids=["no events", "start and switch_off"])
def test_foreign_running_file_gets_every_figure(tmp_path, events):
    k = running()
    fa = analyze_path(write_run(tmp_path / "r.h5", k, "running", events))
    check_figures(fa.metrics, k)
    assert set(fa.detected) == ({"start", "switch_off", "steady"} if not events else {"steady"})
    lo, hi = fa.as_json()["detected"]["steady"]
    assert 0.9 < lo < hi <= 3.3


def test_foreign_ringdown_file_gets_every_figure(tmp_path):
    k = ringdown()
    fa = analyze_path(write_run(tmp_path / "v.h5", k, "vibration"))
    check_figures(fa.metrics, k)
    assert fa.detected["trigger"] == pytest.approx(0.1003, abs=0.0005)


def test_events_in_the_file_win(tmp_path):
    k = running()
    # a start event 50 ms before the motion: the file's instant is used, not the signal's
    fa = analyze_path(write_run(tmp_path / "r.h5", k, "running",
                                [(0.25, "start", ""), (3.3, "switch_off", "")]))
    assert "start" not in fa.detected
    assert fa.details["acceleration"].t_to_500rpm_s > 0.17   # counted from 0.25 s, not 0.30 s


@pytest.fixture(scope="module")
def sim_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim")
    outcome = run(RunRequest(name="p7a15sp86", out_dir=out, seed=3,
                             durations={"steady_s": 1.0, "runout_s": 2.0}), echo=lambda m: None)
    return outcome.path


def _strip(src, dst, keep):
    shutil.copy(src, dst)
    with h5py.File(dst, "r+") as f:
        ev = f["events"][...]
        ev = ev[np.array([k.decode() in keep for k in ev["kind"]], bool)]
        del f["events"]
        f.create_dataset("events", data=ev, maxshape=(None,), chunks=(256,))
    return dst


def test_pamrig_file_without_phase_events_gives_the_same_figures(sim_run, tmp_path):
    with_events = analyze_path(sim_run)
    assert with_events.detected == {}
    stripped = analyze_path(_strip(sim_run, tmp_path / "s.h5", {"start", "switch_off", "end"}))
    assert set(stripped.detected) == {"steady"}
    for key, tol in TOLERANCE.items():
        want = with_events.metrics[key]
        if want is not None:
            assert stripped.metrics[key] == pytest.approx(want, **tol), key


def test_pamrig_file_without_any_event(sim_run, tmp_path):
    """Everything from the signal. The start is the motion's onset: on the simulated rig the
    valve switches 0.25 ms after the supply goes on and the shaft then leaves the dead point
    exponentially, so the detected start comes up to 20 ms after the runner's; the speed 0.16 s
    after it is taken where the first stroke accelerates steeply (several thousand rpm/s), so
    that figure differs by up to 30 % and is compared only loosely."""
    with_events = analyze_path(sim_run)
    bare = analyze_path(_strip(sim_run, tmp_path / "b.h5", set()))
    assert set(bare.detected) == {"start", "steady", "switch_off"}
    assert 0.2 < bare.detected["start"] < 0.22
    for key, tol in TOLERANCE.items():
        want = with_events.metrics[key]
        if want is None:
            continue
        if key == "speed_rpm_at_0p16s":
            tol = dict(rel=0.3)
        if key in ("first_switch_s", "half_turn_s"):   # timed from the later, detected start
            want -= bare.detected["start"] - 0.2   # the runner's start: its 0.2 s rest
        assert bare.metrics[key] == pytest.approx(want, **tol), key
