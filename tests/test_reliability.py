"""Crash, Ctrl-C and SIGKILL with real processes and real files."""

import signal
import time

import h5py
import pytest

from pamrig.runfile import RunFile

from .conftest import pamrig_process, run_pamrig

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


BLOCK = RATE // 10   # the writer appends and flushes one block (0.1 s) at a time


def _count(path) -> int | None:
    try:
        with RunFile(path) as r:
            return r.n_samples()
    except Exception:
        return None


@pytest.mark.timeout(90)
def test_sigkill_loses_at_most_the_block_in_flight(tmp_path):
    """The documented bound: a kill -9 loses at most the block in flight. Watched from a
    reader: every flush adds whole blocks, and what was flushed before the kill is all there."""
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    _wait_for_samples(path, RATE // 2)
    seen = [_count(path)]
    t_end = time.monotonic() + 1.0
    while time.monotonic() < t_end:      # watch the flushes for a second
        n = _count(path)
        if n is not None and n != seen[-1]:
            seen.append(n)
        time.sleep(0.01)
    # then kill just after a flush was seen, in the middle of the next block
    last = seen[-1]
    while (n := _count(path)) == last:
        time.sleep(0.005)
    n_before = n
    time.sleep(0.05)
    proc.kill()
    proc.communicate(timeout=10)
    assert proc.returncode == -signal.SIGKILL
    with h5py.File(path, "r", swmr=True) as f:
        assert f.attrs["status"] == "running"
        n_after = f["signals/tacho_v"].shape[0]
        assert f["sim/speed_rad_s"].shape[0] == n_after
    steps = [b - a for a, b in zip(seen, seen[1:])] + [n_before - last]
    assert all(d > 0 and d % BLOCK == 0 for d in steps), steps   # flushed block by block
    # all that was flushed is there, and at most one more block was flushed before the kill
    assert n_after in (n_before, n_before + BLOCK), (n_before, n_after)
    with RunFile(path) as r:                                     # and pamrig reads it
        assert r.status == "running" and r.n_samples() == n_after
    # and its analysis says the file was not closed, not only "running"
    out = run_pamrig(["analyze", str(path)], tmp_path, timeout=60).stdout
    assert "status running: the file was not closed (a run still recording, or one killed on the way)" in out


@pytest.mark.timeout(60)
def test_ctrl_c_in_the_runout_keeps_the_run_complete(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "0.3", "--runout-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    deadline = time.monotonic() + 40
    while time.monotonic() < deadline:
        try:
            with RunFile(path) as r:
                if r.event_times("switch_off"):
                    break
        except Exception:
            pass
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 15                    # the 30 s run-out is cut short
    assert proc.returncode == 0, err
    with RunFile(path) as r:
        assert r.status == "complete"
        assert any(e.kind == "stop" and "run-out cut short" in e.detail for e in r.events)
    assert "Traceback" not in err


@pytest.mark.timeout(60)
@pytest.mark.xfail(strict=False, reason="known defect: in a fresh environment a Ctrl-C that arrives while the "
                   "command's modules are still being imported is sometimes lost and the run goes on")
def test_sigint_during_start_up_exits_130_in_one_line(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime"], tmp_path)
    time.sleep(0.3)              # the interpreter is up; the command is importing or opening the rig
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Aborted!" not in err
    assert len(err.strip().splitlines()) <= 3, err


@pytest.mark.timeout(120)
def test_concurrent_runs_into_one_folder_get_distinct_versions(tmp_path):
    procs = [pamrig_process(["run", "p8a20", "--ringdown-s", "0.3", "--out", "same"], tmp_path) for _ in range(4)]
    for p in procs:
        out, err = p.communicate(timeout=100)
        assert p.returncode == 0, err
    files = sorted((tmp_path / "same").glob("*.h5"))
    assert [f.name for f in files] == [f"p8a20v{k}.h5" for k in range(1, 5)]
    for f in files:
        with RunFile(f) as r:
            assert r.status == "complete" and r.name == f.stem
    assert not list((tmp_path / "same").glob(".*"))     # no set-up file left behind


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
    assert time.monotonic() - t0 < 15         # not the 30 s run-out (the rest: closing, the figures)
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
