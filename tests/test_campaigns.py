"""Campaigns resume honestly: what counts as done, kill -9 and resume, the question before a large one."""

import os
import signal
import subprocess
import time
from datetime import datetime, timezone
from functools import partial
from pathlib import Path

import h5py
import pytest

from drivers.rigs.motor import RUNOUT_FIGURES_S
from pamrig.executors import TERMINATE_GRACE_S
from pamrig.resume import Wanted, plan_runs
from pamrig.runfile import RunFile
from pamrig.sweep import default_wanted

from .conftest import PAMRIG, pamrig_process, run_pamrig, tree_env
from .corpus import base_file
from .test_cluster import statuses

DURATIONS = default_wanted("p7a15sp86").durations


def _file(folder, version, status="complete", seed=1, **params):
    p = base_file(folder / f"p7a15sp86v{version}.h5")
    with h5py.File(p, "r+") as f:
        import json
        stored = json.loads(f.attrs["parameters"])
        stored.update(DURATIONS, seed=seed, version=version, **params)
        f.attrs["parameters"] = json.dumps(stored)
        f.attrs["status"] = status
    return p


def _plan(folder, redo=("failed", "aborted"), seed=1, **durations):
    return plan_runs(["p7a15sp86"], folder, lambda n: Wanted(seed, {**DURATIONS, **durations}), redo)


def test_done_only_when_complete_and_made_the_same_way(tmp_path):
    assert _plan(tmp_path).verdicts["p7a15sp86"].kind == "new"
    _file(tmp_path, 1, status="failed")
    p = _plan(tmp_path)
    assert p.todo == ["p7a15sp86"] and p.verdicts["p7a15sp86"].kind == "failed"
    assert _plan(tmp_path, redo=("aborted",)).kept        # --redo aborted keeps the failed one
    _file(tmp_path, 2, status="running")                  # killed on the way
    assert _plan(tmp_path).verdicts["p7a15sp86"].kind == "aborted"
    _file(tmp_path, 3, status="complete", seed=2)
    v = _plan(tmp_path).verdicts["p7a15sp86"]
    assert not v.done and v.kind == "changed" and "seed 2" in v.why
    assert _plan(tmp_path, seed=2).done == ["p7a15sp86"]   # the same seed: done
    assert _plan(tmp_path, seed=2, steady_s=5.0).verdicts["p7a15sp86"].kind == "changed"
    (tmp_path / "p7a15sp86v4.h5").write_bytes(b"\x89HDF\r\n\x1a\n")   # damaged: never done
    assert _plan(tmp_path).verdicts["p7a15sp86"].kind == "damaged"
    assert _plan(tmp_path, seed=2).done == ["p7a15sp86"]   # an earlier complete one still counts


def _wait_for(pred, timeout):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if pred():
            return True
        time.sleep(0.1)
    return False


@pytest.mark.timeout(240)
def test_sweep_killed_with_minus_9_resumes_and_redoes_nothing_complete(tmp_path):
    out = tmp_path / "c"
    args = ["sweep", "p{6,7,8}a20", "-j", "1", "--seed", "1", "--out", str(out), "--no-report",
            "--ringdown-s", "0.5", "--yes"]
    sweep = pamrig_process(args, tmp_path)
    # kill the sweep once its first run is complete and the second one is recording
    assert _wait_for(lambda: list(statuses(out).values()).count("complete") >= 1
                     and len(list(out.glob("*.h5"))) >= 2, 120), statuses(out)
    sweep.kill()
    sweep.communicate(timeout=30)
    # its workers end with it: nothing goes on writing (a file left ``running`` is redone)
    time.sleep(1.0)
    sizes = {p.name: p.stat().st_size for p in out.glob("*.h5")}
    time.sleep(1.5)
    assert sizes == {p.name: p.stat().st_size for p in out.glob("*.h5")}
    before = statuses(out)
    complete = {n for n, s in before.items() if s == "complete"}
    mtimes = {n: os.stat(out / n).st_mtime_ns for n in complete}
    res = run_pamrig(args, tmp_path, timeout=180)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "Traceback" not in res.stderr
    after = statuses(out)
    done = {n.split("v")[0] for n, s in after.items() if s == "complete"}
    assert done == {"p6a20", "p7a20", "p8a20"}, after
    for n in complete:                                  # none redone that was complete
        assert os.stat(out / n).st_mtime_ns == mtimes[n]
        base = n.split("v")[0]
        assert [m for m, s in after.items() if m.startswith(base + "v") and s == "complete"] == [n]


@pytest.mark.timeout(120)
def test_the_run_under_way_when_a_sweep_is_killed_is_closed_aborted(tmp_path):
    """kill -9 of the sweep: its worker ends the run it is doing as on SIGTERM (the rig's
    safe state, the file closed) instead of leaving it unclosed, and takes no other."""
    out = tmp_path / "c"
    sweep = pamrig_process(["sweep", "p7a20", "p8a20", "-j", "1", "--seed", "1", "--out", str(out), "--no-report",
                            "--ringdown-s", "60"], tmp_path)
    path = out / "p7a20v1.h5"

    def recording() -> bool:
        try:
            with RunFile(path) as rf:
                return rf.n_samples() > 47000
        except Exception:
            return False
    assert _wait_for(recording, 90)
    sweep.kill()
    sweep.communicate(timeout=30)
    assert _wait_for(lambda: statuses(out).get(path.name) == "aborted", 15), statuses(out)
    time.sleep(1.0)
    assert list(statuses(out)) == [path.name]    # the queued run was not started


@pytest.mark.timeout(120)
def test_sigterm_ends_a_sweep_as_ctrl_c_does(tmp_path):
    out = tmp_path / "c"
    sweep = pamrig_process(["sweep", "p{6,7,8}a20", "-j", "1", "--seed", "1", "--out", str(out),
                            "--ringdown-s", "20"], tmp_path)
    assert _wait_for(lambda: len(list(out.glob("*.h5"))) >= 1, 90)
    sweep.send_signal(signal.SIGTERM)
    _out, err = sweep.communicate(timeout=60)
    assert sweep.returncode == 130, err
    assert err.strip().splitlines()[-1] == "interrupted" and "Traceback" not in err and "leaked" not in err, err
    assert not (out / "report.html").exists()
    assert set(statuses(out).values()) <= {"complete", "aborted"}, statuses(out)


def _alive_in_group(pgid: int) -> list[int]:
    """The processes of process group ``pgid`` still running (not zombies)."""
    alive = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            state, _ppid, group = stat.read_text().rsplit(")", 1)[1].split()[:3]
        except OSError:
            continue
        if int(group) == pgid and state != "Z":
            alive.append(int(stat.parent.name))
    return alive


@pytest.mark.timeout(150)
@pytest.mark.parametrize("to", ["group", "client"])
def test_a_second_ctrl_c_ends_a_sweep_at_once_and_its_workers_with_it(tmp_path, to):
    """Ctrl-C twice, as the terminal sends it (to every process of the sweep) or to the
    client alone: exit 130 in one line within seconds, no worker left, the runs under way
    closed aborted and none started after the first. (The second used to land in the
    pool's shutdown: the sweep then waited at exit for workers nothing would stop.)"""
    out = tmp_path / "c"
    sweep = pamrig_process(["sweep", "p{7,8}a05sp{57,100}", "-j", "2", "--seed", "1", "--steady-s", "300",
                            "--out", str(out), "--no-report"], tmp_path, start_new_session=True)
    assert _wait_for(lambda: len(list(out.glob("*.h5"))) >= 2, 90), list(out.glob("*"))
    time.sleep(1.0)                       # both runs in their experiment, the two others queued
    signalled = datetime.now(timezone.utc)
    send = partial(os.killpg, sweep.pid) if to == "group" else sweep.send_signal
    send(signal.SIGINT)
    time.sleep(0.3)
    send(signal.SIGINT)
    t0 = time.monotonic()
    _out, err = sweep.communicate(timeout=60)
    assert sweep.returncode == 130, err
    assert time.monotonic() - t0 < TERMINATE_GRACE_S + 5, err
    assert err.strip().splitlines() == ["interrupted"], err
    assert _wait_for(lambda: not _alive_in_group(sweep.pid), 5), _alive_in_group(sweep.pid)
    files = statuses(out)
    assert sorted(files) == ["p7a05sp100v1.h5", "p7a05sp57v1.h5"], files     # the queued runs never started
    assert set(files.values()) == {"aborted"}, files
    for name in files:
        with RunFile(out / name) as rf:
            assert datetime.fromisoformat(rf.started_utc) < signalled, (name, rf.started_utc, signalled)


@pytest.mark.timeout(60)
def test_a_large_campaign_asks_first(tmp_path):
    res = subprocess.run([*PAMRIG, "sweep", "p{1..8}a{20..30}", "--out", "big", "--no-report"], cwd=tmp_path,
                         env=tree_env(tmp_path), input="n\n", capture_output=True, text=True, timeout=60)
    assert res.returncode == 1
    assert "88 runs: about" in res.stdout and "GB" in res.stdout and "go on?" in res.stdout
    assert not list(tmp_path.glob("big/*.h5"))


def test_a_closed_stdout_never_fails_a_run(tmp_path):
    p = subprocess.Popen([*PAMRIG, "run", "p8a20", "--ringdown-s", "0.3", "--out", "o"], cwd=tmp_path,
                         env=tree_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    p.stdout.close()        # like `| head -1`: the reader is gone
    p.stderr.close()
    assert p.wait(timeout=120) == 0
    with RunFile(tmp_path / "o" / "p8a20v1.h5") as r:
        assert r.status == "complete"


@pytest.mark.timeout(150)
@pytest.mark.parametrize("presses", [1, 2])
def test_ctrl_c_ends_a_sweep_on_a_local_dask_cluster_in_one_line(tmp_path, presses):
    """The terminal sends Ctrl-C to every process of the group, Dask's worker processes too:
    they used to die printing their asyncio tracebacks, leaving the runs in progress
    ``running``. Now they ignore it; the sweep asks them to end their runs as with ``-j``
    (once: the ``pamrig run`` way, run-out recorded; twice: at once), and closes them."""
    pytest.importorskip("distributed")
    out = tmp_path / "c"
    # a first Ctrl-C records the run-out (faster than real time: 3 s of it take a tenth of a
    # second here), so the second comes in a 120 s one
    runout = ["--runout-s", "120"] if presses == 2 else []
    sweep = pamrig_process(["sweep", "p{7,8}a05sp{57,100}", "-j", "2", "--seed", "1", "--steady-s", "300",
                            *runout, "--scheduler", "local", "--out", str(out), "--no-report"], tmp_path,
                           start_new_session=True)
    assert _wait_for(lambda: len(list(out.glob("*.h5"))) >= 2, 120), list(out.glob("*"))
    time.sleep(1.0)
    for _ in range(presses):
        os.killpg(sweep.pid, signal.SIGINT)
        time.sleep(0.3)
    _out, err = sweep.communicate(timeout=90)
    assert sweep.returncode == 130, err
    assert err.strip().splitlines() == ["interrupted"], err
    assert _wait_for(lambda: not _alive_in_group(sweep.pid), 10), _alive_in_group(sweep.pid)
    files = statuses(out)
    assert sorted(files) == ["p7a05sp100v1.h5", "p7a05sp57v1.h5"] and set(files.values()) == {"aborted"}, files
    for name in files:
        with RunFile(out / name) as rf:
            events = {e.kind: e for e in rf.events}
            recorded_s = rf.n_samples() / rf.sample_rate("tacho_v")
            if presses == 1:   # the run-out recorded, as long as its figures need
                assert recorded_s - events["switch_off"].t_s >= RUNOUT_FIGURES_S, (name, recorded_s, events)
            else:
                assert events["abort"].detail == "interrupted: the sweep was stopped", (name, rf.events)
                assert recorded_s - events["switch_off"].t_s < 60, (name, recorded_s, rf.events)
