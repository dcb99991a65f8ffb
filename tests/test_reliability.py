"""Crash, Ctrl-C and SIGKILL with real processes and real files."""

import os
import signal
import subprocess
import time

import h5py
import pytest

from drivers.rigs.motor import RINGDOWN_FIGURES_S, RUNOUT_FIGURES_S
from pamrig.analyze import analyze_path
from pamrig.runfile import RunFile

from .conftest import PAMRIG, pamrig_process, run_pamrig, tree_env

RATE = 47000


def _wait_for_event(path, kind, timeout=40.0):
    """Until the run file being written at ``path`` holds an event of ``kind``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with RunFile(path) as r:
                if r.event_times(kind):
                    return
        except Exception:
            pass
        time.sleep(0.1)
    raise AssertionError(f"{path} never had a {kind} event")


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


#: (command, its file, the event that starts the last phase, the phase, how long it must be
#: to hold its figures, the figures)
LAST_PHASE_RUNS = [
    (["run", "p7a15sp86", "--realtime", "--steady-s", "0.3", "--runout-s", "30"], "p7a15sp86v1.h5", "switch_off",
     "run-out", RUNOUT_FIGURES_S, ("runout_damping_ratio", "runout_frequency_hz")),
    (["run", "p7a20", "--realtime", "--ringdown-s", "30"], "p7a20v1.h5", "trigger",
     "ring-down", RINGDOWN_FIGURES_S, ("damping_ratio", "frequency_hz")),
]


@pytest.mark.timeout(60)
@pytest.mark.parametrize("args,name,event,phase,held_s,keys", LAST_PHASE_RUNS, ids=["run-out", "ring-down"])
def test_ctrl_c_in_the_last_phase_keeps_the_run_complete(tmp_path, args, name, event, phase, held_s, keys):
    """A first Ctrl-C in the run-out or the ring-down (30 s asked for) ends it once it holds
    its figures, not before: complete is never a run without them."""
    proc = pamrig_process(args, tmp_path)
    path = tmp_path / "runs" / name
    _wait_for_event(path, event)
    proc.send_signal(signal.SIGINT)
    t0 = time.monotonic()
    out, err = proc.communicate(timeout=30)
    assert time.monotonic() - t0 < 15
    assert proc.returncode == 0, err
    with RunFile(path) as r:
        assert r.status == "complete"
        assert any(e.kind == "stop" and f"{phase} cut short" in e.detail for e in r.events)
        recorded = r.n_samples() / RATE - r.event_times(event)[0]
    assert held_s - 0.05 <= recorded < held_s + 1.0, recorded
    figures = analyze_path(path).metrics
    assert all(figures[k] is not None for k in keys), figures
    assert "Traceback" not in err


@pytest.mark.timeout(60)
@pytest.mark.parametrize("after_s", [0.15, 0.3, 0.45, 0.6, 0.8])
def test_sigint_during_start_up_exits_130_in_one_line(tmp_path, after_s):
    """Ctrl-C while the command loads its modules or opens the rig (numba, h5py): never lost,
    never a traceback of a half-built object; exit 130 with one line and nothing recorded,
    or, if the run had begun by then, its graceful end with the file kept."""
    proc = pamrig_process(["run", "p7a15sp86", "--realtime"], tmp_path)
    time.sleep(after_s)          # the interpreter is up; the command is importing or opening the rig
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "Exception ignored" not in err and "Aborted!" not in err, err
    lines = [line for line in err.splitlines() if line.strip()]
    files = sorted((tmp_path / "runs").glob("*.h5"))
    if lines == ["interrupted"]:   # before the file existed: nothing recorded
        assert not files
    else:   # while the file was created (acted on once it was: kept) or once the run had begun
        assert lines == ["Note: interrupted"] or "Ctrl-C: ending the experiment gracefully" in err, err
        with RunFile(files[0]) as rf:
            assert rf.status == "aborted"


#: a Ctrl-C that lands in an eval of a string, as one does in the middle of an import
#: (``namedtuple`` evaluates its class source): the run command gets a KeyboardInterrupt
INTERRUPT_IN_AN_EVAL = """
import pamrig.runner

def run(*args, **kwargs):
    eval("(_ for _ in ()).throw(KeyboardInterrupt)")

pamrig.runner.run = run
"""


#: a Ctrl-C that arrives while a ``__del__`` runs as the rig opens or the session is made
#: (numba and llvmlite free objects, and call back from C, all through): Python only prints
#: an exception raised there
INTERRUPT_IN_A_DEL = """
import os, signal
import pamrig.runner

original = pamrig.runner.{target}

class Freed:
    def __del__(self):
        os.kill(os.getpid(), signal.SIGINT)
        for _ in range(10000):   # the handler runs here, inside __del__
            pass

def hooked(*args, **kwargs):
    Freed()
    return original(*args, **kwargs)

pamrig.runner.{target} = hooked
"""


def run_hooked(tmp_path, hook_source: str) -> subprocess.CompletedProcess:
    """``pamrig run p7a15sp86`` with ``hook_source`` run first (as a sitecustomize)."""
    hook = tmp_path / "hook"
    hook.mkdir()
    (hook / "sitecustomize.py").write_text(hook_source)
    env = tree_env(tmp_path)
    env["PYTHONPATH"] = os.pathsep.join([env["PYTHONPATH"], str(hook)])
    return subprocess.run([*PAMRIG, "run", "p7a15sp86", "--steady-s", "0.5"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=50)


@pytest.mark.timeout(60)
def test_ctrl_c_inside_an_eval_still_exits_130(tmp_path):
    """Under ``python -m``, CPython ends the process by SIGINT (status -2) after a
    KeyboardInterrupt came out of an eval of a string, even a caught one; pamrig's own
    exit status, 130 with one line, must stand."""
    res = run_hooked(tmp_path, INTERRUPT_IN_AN_EVAL)
    assert res.returncode == 130, (res.returncode, res.stderr)
    assert res.stderr.strip() == "interrupted", res.stderr
    assert not (tmp_path / "runs").exists()


@pytest.mark.timeout(60)
@pytest.mark.parametrize("target", ["_open_rig", "Session"])
def test_ctrl_c_at_start_up_is_not_lost_in_a_del(tmp_path, target):
    """While the rig opens, and until the session exists, a Ctrl-C is only noted, then
    acted on: raised in a ``__del__`` it would be printed and lost, and the run would go
    on. Before the file exists nothing is recorded; after, the file is kept, aborted."""
    res = run_hooked(tmp_path, INTERRUPT_IN_A_DEL.format(target=target))
    assert res.returncode == 130, (res.returncode, res.stderr)
    assert "Exception ignored" not in res.stderr, res.stderr
    files = list(tmp_path.glob("runs/*.h5"))
    if target == "_open_rig":
        assert res.stderr.strip() == "interrupted", res.stderr
        assert not files
    else:
        assert res.stderr.strip() == "Note: interrupted", res.stderr
        with RunFile(files[0]) as rf:
            assert rf.status == "aborted"


#: a Ctrl-C that arrives as the run's file is being closed (the rig in its safe state, the
#: run's own handlers gone): raised there, it would leave the file unclosed
INTERRUPT_AS_THE_FILE_CLOSES = """
import os, signal
import pamrig.runner

original = pamrig.runner.RunWriter.close

def close(self, *args, **kwargs):
    os.kill(os.getpid(), signal.SIGINT)
    for _ in range(10000):   # the handler runs here
        pass
    return original(self, *args, **kwargs)

pamrig.runner.RunWriter.close = close
"""


@pytest.mark.timeout(60)
def test_ctrl_c_as_the_file_closes_is_held_until_it_is_closed(tmp_path):
    """The file is closed with its true status, the command says the run is recorded and
    where its figures are, and exits 130 without computing them."""
    res = run_hooked(tmp_path, INTERRUPT_AS_THE_FILE_CLOSES)
    assert res.returncode == 130, (res.returncode, res.stderr)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    assert res.stdout.strip() == f"{path.relative_to(tmp_path)}  (complete)", res.stdout
    assert res.stderr.strip().splitlines()[-1] == (
        f"interrupted; the run is recorded (complete): `pamrig analyze {path.relative_to(tmp_path)}` gives its figures")
    assert "Traceback" not in res.stderr
    with RunFile(path) as rf:
        assert rf.status == "complete"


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
