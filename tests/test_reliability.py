"""Crash, Ctrl-C and SIGKILL with real processes and real files."""

import signal
import time

import h5py
import pytest

from pamrig.runfile import RunFile

from .conftest import pamrig_process

RATE = 47000


def _wait_for_samples(path, n, timeout=30.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.exists():
            try:
                with RunFile(path) as r:
                    if r.n_samples() >= n:
                        return
            except Exception:
                pass
        time.sleep(0.1)
    raise AssertionError(f"{path} never reached {n} samples")


def test_sigkill_leaves_a_readable_file(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    _wait_for_samples(path, RATE // 2)
    t0 = time.monotonic()
    time.sleep(2.0)
    # everything up to about now: what the stream had delivered, less at most a second
    with RunFile(path) as r:
        n_before = r.n_samples()
    proc.kill()
    proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    with h5py.File(path, "r", swmr=True) as f:
        assert f.attrs["status"] == "running"
        n = f["signals/tacho_v"].shape[0]
        assert f["sim/speed_rad_s"].shape[0] == n
    elapsed = time.monotonic() - t0
    assert n >= n_before
    assert n >= (2.0 + 0.5 - 1.0) * RATE   # all but at most the last second
    assert elapsed < 10


def test_one_sigint_ends_gracefully_with_the_runout(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30", "--runout-s", "1"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    _wait_for_samples(path, RATE)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    with RunFile(path) as r:
        assert r.status == "aborted"
        kinds = [e.kind for e in r.events]
        assert "stop" in kinds and "switch_off" in kinds
        t_off = r.event_times("switch_off")[0]
        assert r.n_samples() / RATE >= t_off + 1.0 - 1e-6   # the run-out was recorded
    assert "Traceback" not in err


def test_second_sigint_stops_at_once_in_the_safe_state(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30", "--runout-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    _wait_for_samples(path, RATE)
    proc.send_signal(signal.SIGINT)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 5          # not the 30 s run-out
    assert proc.returncode == 130
    with RunFile(path) as r:
        assert r.status == "aborted"
        kinds = [e.kind for e in r.events]
        assert kinds.count("switch_off") == 1 and "abort" in kinds
        t_off = r.event_times("switch_off")[0]
        assert r.n_samples() / RATE < t_off + 2.0
    assert "Traceback" not in err


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_terminate_or_hangup_stops_safely_and_keeps_the_file(tmp_path, sig):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    _wait_for_samples(path, RATE)
    proc.send_signal(sig)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    with RunFile(path) as r:
        assert r.status == "aborted"
        abort = [e for e in r.events if e.kind == "abort"]
        assert abort and signal.Signals(sig).name in abort[0].detail
    assert "Traceback" not in err
