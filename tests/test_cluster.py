"""Sweeps on long-lived workers: the local pool (a worker killed mid-sweep), the shared
folder check, and Dask distributed with real ``dask scheduler`` / ``dask worker`` processes."""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from pamrig.cluster import filesystem_type, probe_folder
from pamrig.executors import ALLOWED_FAILURES, TERMINATE_GRACE_S, LocalPool, WorkerLost
from pamrig.runfile import RunFile, RunFileError
from pamrig.sweep import expand

from .conftest import pamrig_process, run_pamrig, tree_env

#: short runs: the CI pays for every second of simulated time
SHORT = ["--seed", "3", "--steady-s", "0.5", "--runout-s", "0.5", "--no-report"]


def children(pid: int) -> list[int]:
    """Child processes of ``pid`` (Linux /proc)."""
    try:
        text = Path(f"/proc/{pid}/task/{pid}/children").read_text()
    except OSError:
        return []
    return [int(c) for c in text.split()]


def cmdline(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return ""


def stop(*procs) -> None:
    """End the processes this test started, by their PIDs."""
    for p in procs:
        if p is not None and p.poll() is None:
            p.terminate()
    for p in procs:
        if p is None:
            continue
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=10)


def open_run_files(pid: int, folder: Path) -> list[str]:
    """Names of the run files in ``folder`` that process ``pid`` has open (Linux /proc)."""
    names = []
    for fd in Path(f"/proc/{pid}/fd").glob("*"):
        try:
            target = Path(os.readlink(fd))
        except OSError:
            continue
        if target.suffix == ".h5" and target.parent == folder.resolve():
            names.append(target.name)
    return names


def statuses(folder: Path) -> dict[str, str]:
    """Each run file's status; "unreadable" for one a killed writer left unreadable."""
    out = {}
    for path in sorted(folder.glob("*.h5")):
        try:
            with RunFile(path) as rf:
                out[path.name] = rf.status
        except RunFileError:
            out[path.name] = "unreadable"
    return out


def read_until(stream, text: str, deadline: float) -> list[str]:
    lines = []
    while time.monotonic() < deadline:
        line = stream.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"{text!r} not seen in: {''.join(lines)}")


@pytest.mark.timeout(120)
def test_sweep_without_scheduler_imports_no_dask(tmp_path):
    code = ("import sys\n"
            "from pamrig.cli import main\n"
            "try:\n"
            "    main(['sweep', 'p6a20', '-j', '1', '--out', 'c', '--ringdown-s', '0.2', '--no-report'])\n"
            "except SystemExit as e:\n"
            "    assert e.code in (0, None), e.code\n"
            "print('dask imported:', sorted(m for m in sys.modules if m.split('.')[0] in ('dask', 'distributed')))\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=tree_env(tmp_path),
                         capture_output=True, text=True, timeout=100)
    assert res.returncode == 0, res.stderr
    assert "[1/1] p6a20 done" in res.stdout
    assert "dask imported: []" in res.stdout


@pytest.mark.timeout(60)
def test_scheduler_without_the_cluster_extra_says_which_to_install(tmp_path):
    code = ("import sys\n"
            "sys.modules['distributed'] = None  # as if pamrig[cluster] were not installed\n"
            "from pamrig.cli import main\n"
            "main(['sweep', 'p6a20', '--out', 'c', '--scheduler', 'local'], prog_name='pamrig')\n")
    res = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=tree_env(tmp_path),
                         capture_output=True, text=True, timeout=50)
    assert res.returncode == 2
    assert res.stderr.strip() == "Error: pamrig sweep: --scheduler needs Dask distributed: pip install 'pamrig[cluster]'"
    assert not (tmp_path / "c").exists()   # no run started: the folder made for the sweep is gone again


@pytest.mark.timeout(150)
def test_local_pool_replaces_a_killed_worker(tmp_path):
    """SIGKILL one pool worker in the middle: the pool is rebuilt, the lost runs are done
    again, every run has one complete file, and what the dead worker left is set aside."""
    proc = pamrig_process(["sweep", "p{5..8}a05sp{57,86}", "-j", "2", "--out", "c", *SHORT], tmp_path)
    try:
        read_until(proc.stdout, "[1/8]", time.monotonic() + 90)
        workers = [c for c in children(proc.pid) if "spawn_main" in cmdline(c)]
        assert len(workers) == 2, [cmdline(c) for c in children(proc.pid)]
        # the worker that is writing a run file, as soon as one is (else the first)
        victim, writing, deadline = workers[0], [], time.monotonic() + 10
        while not writing and time.monotonic() < deadline:
            for w in workers:
                writing = open_run_files(w, tmp_path / "c")
                if writing:
                    victim = w
                    break
        os.kill(victim, signal.SIGKILL)
        out, err = proc.communicate(timeout=90)
    finally:
        stop(proc)
    assert proc.returncode == 0, err
    assert "a worker process died" in err and "submitted again" in err
    assert "[8/8]" in out
    done = statuses(tmp_path / "c")
    assert sorted(name[:9] for name in done) == sorted(f"p{p}a05sp{s}" for p in (5, 6, 7, 8) for s in (57, 86))
    assert set(done.values()) == {"complete"}, done
    # what the killed worker and its terminated neighbour were writing: kept, out of the campaign
    lost = statuses(tmp_path / "c" / "lost") if (tmp_path / "c" / "lost").is_dir() else {}
    assert all(n[:9] in {d[:9] for d in done} for n in lost), lost
    assert writing and set(writing) <= set(lost), (writing, lost)   # the file it was writing is among them
    for name in lost:
        assert f"{name}: from an attempt whose worker died" in err


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.timeout(60)
def test_unreachable_scheduler_is_one_line(tmp_path):
    pytest.importorskip("distributed")
    t0 = time.monotonic()
    res = run_pamrig(["sweep", "p6a20", "--out", "c", "--scheduler", f"tcp://127.0.0.1:{free_port()}"],
                     tmp_path, timeout=50)
    took = time.monotonic() - t0
    assert res.returncode == 2, res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and "cannot reach the scheduler" in lines[0], res.stderr
    assert took < 20, took       # the connect timeout is 4 s; the rest is starting Python
    assert not list((tmp_path / "c").glob("*.h5"))
    bad = run_pamrig(["sweep", "p6a20", "--out", "c", "--scheduler", "somewhere"], tmp_path, timeout=50)
    assert bad.returncode == 2 and "allowed: local" in bad.stderr


SIGINT_IGNORED = """
import signal
from pamrig.executors import DaskExecutor

def ignored():
    return signal.getsignal(signal.SIGINT) is signal.SIG_IGN

if __name__ == "__main__":
    ex = DaskExecutor("local", 2, say=lambda message: None)
    print("at the start:", sorted(ex.run_on_workers(ignored).values()), flush=True)
    ex.client.restart_workers(ex.workers())
    ex.wait_for_workers(2, timeout=60)
    print("started again:", sorted(ex.run_on_workers(ignored).values()), flush=True)
    ex.close()
"""


@pytest.mark.timeout(150)
def test_a_local_clusters_workers_ignore_ctrl_c_also_when_started_again(tmp_path):
    """The terminal's Ctrl-C reaches every process of the sweep: the local cluster's workers
    leave it to the sweep, which ends their runs and closes them in order; so does a worker
    the cluster starts in place of one that died."""
    pytest.importorskip("distributed")
    (tmp_path / "probe.py").write_text(SIGINT_IGNORED)
    res = subprocess.run([sys.executable, "probe.py"], cwd=tmp_path, env=tree_env(tmp_path),
                         capture_output=True, text=True, timeout=140)
    assert res.stdout.splitlines() == ["at the start: [True, True]", "started again: [True, True]"], \
        res.stdout + res.stderr


@pytest.mark.timeout(120)
def test_a_sweep_on_a_local_cluster_says_nothing_of_a_port_another_cluster_holds(tmp_path):
    """Two sweeps at once (or a test's cluster still closing): the scheduler's HTTP server
    used to take port 8787 and print Dask's warning when it was taken."""
    import socket

    pytest.importorskip("distributed")
    with socket.socket() as holder:
        holder.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            holder.bind(("0.0.0.0", 8787))
            holder.listen()
        except OSError:   # already held by another process: the case to test
            pass
        res = run_pamrig(["sweep", "p6a20", "--out", "c", "--scheduler", "local", "-j", "1", "--seed", "3",
                          "--ringdown-s", "0.3", "--no-report"], tmp_path, timeout=110)
    assert res.returncode == 0, res.stderr
    assert res.stderr == "", res.stderr


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """A real ``dask scheduler`` and two ``dask worker`` processes on 127.0.0.1, ephemeral
    ports; the scheduler file gives the address. Stopped by their PIDs."""
    pytest.importorskip("distributed")
    home = tmp_path_factory.mktemp("dask")
    sched_file = home / "scheduler.json"
    env = tree_env(home)
    dask = [sys.executable, "-m", "dask"]
    procs, handles = [], []

    def log_to(path):
        handles.append(open(path, "w"))
        return handles[-1]

    try:
        procs.append(subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(sched_file)], cwd=home, env=env,
                                      stdout=subprocess.DEVNULL, stderr=log_to(home / "scheduler.log")))
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline:
            time.sleep(0.1)
        assert sched_file.exists(), (home / "scheduler.log").read_text()
        logs = []
        for k in (1, 2):
            log = home / f"worker{k}.log"
            logs.append(log)
            procs.append(subprocess.Popen([*dask, "worker", "--scheduler-file", str(sched_file), "--host", "127.0.0.1",
                                           "--nthreads", "1", "--no-nanny", "--no-dashboard", "--name", f"w{k}"],
                                          cwd=home, env=env, stdout=subprocess.DEVNULL, stderr=log_to(log)))
        while time.monotonic() < deadline and not all("Registered to" in log.read_text() for log in logs):
            time.sleep(0.2)
        assert all("Registered to" in log.read_text() for log in logs), [log.read_text() for log in logs]
        yield {"file": sched_file, "scheduler": procs[0], "workers": procs[1:]}
    finally:
        stop(*procs[1:])   # the workers first: a worker whose scheduler is gone waits for it
        stop(*procs[:1])
        for h in handles:
            h.close()


def figures(folder: Path) -> dict:
    import json
    res = run_pamrig(["analyze", "--json", *sorted(str(p) for p in folder.glob("*.h5"))], folder, timeout=120)
    assert res.returncode == 0, res.stderr
    rows = [json.loads(line) for line in res.stdout.splitlines()]
    return {r["name"]: {k: v for k, v in r.items() if k != "path"} for r in rows}


CAMPAIGN = "p{5..8}a05sp{57,86}"


@pytest.mark.timeout(240)
def test_sweep_on_dask_workers_matches_a_local_sweep(tmp_path, dask_cluster):
    local = run_pamrig(["sweep", CAMPAIGN, "-j", "2", "--out", "local", *SHORT], tmp_path, timeout=150)
    assert local.returncode == 0, local.stderr
    res = run_pamrig(["sweep", CAMPAIGN, "--scheduler", str(dask_cluster["file"]), "--out", "dask", *SHORT],
                     tmp_path, timeout=150)
    assert res.returncode == 0, res.stderr
    assert "on Dask scheduler tcp://127.0.0.1:" in res.stdout and "[8/8]" in res.stdout
    assert set(statuses(tmp_path / "dask").values()) == {"complete"} and len(statuses(tmp_path / "dask")) == 8
    expected, got = figures(tmp_path / "local"), figures(tmp_path / "dask")
    assert len(got) == 8 and got == expected
    assert not list((tmp_path / "dask").glob(".pamrig-probe-*"))


@pytest.mark.timeout(240)
def test_calibrate_on_dask_workers_fits_as_in_one_process(tmp_path, dask_cluster):
    import json
    (tmp_path / "t.csv").write_text("p6a40,damping_ratio,0.05\np6a40,frequency_hz,12.5\n")
    args = ["calibrate", "t.csv", "--free", "losses.viscous_n_m_s_per_rad", "--json"]
    here = run_pamrig([*args, "-j", "1", "--out", "here.toml"], tmp_path, timeout=200)
    there = run_pamrig([*args, "--scheduler", str(dask_cluster["file"]), "--out", "there.toml"],
                       tmp_path, timeout=200)
    assert here.returncode in (0, 1) and there.returncode == here.returncode, there.stderr
    fit_here = json.loads(here.stdout.splitlines()[-1])
    fit_there = json.loads(there.stdout.splitlines()[-1])
    assert fit_there["parameters"] == fit_here["parameters"]
    assert fit_there["cost_after"] == fit_here["cost_after"] < fit_here["cost_before"]


def _can_unshare() -> bool:
    try:
        return subprocess.run(["unshare", "-m", "true"], capture_output=True, timeout=10).returncode == 0
    except (OSError, subprocess.TimeoutExpired):
        return False


@pytest.mark.timeout(120)
def test_a_worker_that_sees_another_folder_stops_the_sweep(tmp_path, dask_cluster):
    """A third worker in its own mount namespace, where the output folder is a fresh
    tmpfs: the same path, another folder. The sweep stops before any run, naming it."""
    if not _can_unshare():
        pytest.skip("needs unshare -m (mount namespaces) to give a worker another folder at the same path")
    out = tmp_path / "c"
    out.mkdir()
    log = tmp_path / "w3.log"
    worker = f"mount -t tmpfs none {out} && exec {sys.executable} -m dask worker --scheduler-file " \
             f"{dask_cluster['file']} --host 127.0.0.1 --nthreads 1 --no-nanny --no-dashboard --name w3"
    with open(log, "w") as fh:
        w3 = subprocess.Popen(["unshare", "-m", "sh", "-c", worker], cwd=tmp_path, env=tree_env(tmp_path),
                              stdout=subprocess.DEVNULL, stderr=fh)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and "Registered to" not in log.read_text() and w3.poll() is None:
            time.sleep(0.2)
        assert "Registered to" in log.read_text(), log.read_text()
        res = run_pamrig(["sweep", "p6a20", "--scheduler", str(dask_cluster["file"]), "--out", str(out),
                          "--ringdown-s", "0.2"], tmp_path, timeout=90)
    finally:
        stop(w3)
    assert res.returncode == 2, res.stdout + res.stderr
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("Error: pamrig sweep: worker tcp://127.0.0.1:"), res.stderr
    assert "not the client's probe file" in lines[0] and "mount it at the same path" in lines[0]
    assert not list(out.glob("*.h5")) and not list(out.glob(".pamrig-probe-*"))


@pytest.mark.timeout(240)
def test_dask_worker_killed_mid_sweep(tmp_path, dask_cluster):
    """Runs last on the module's cluster: one of its workers is killed."""
    proc = pamrig_process(["sweep", CAMPAIGN, "--scheduler", str(dask_cluster["file"]), "--out", "c", *SHORT],
                          tmp_path)
    victim = dask_cluster["workers"][0]
    try:
        read_until(proc.stdout, "[1/8]", time.monotonic() + 90)
        time.sleep(0.1)
        os.kill(victim.pid, signal.SIGKILL)
        out, err = proc.communicate(timeout=150)
    finally:
        stop(proc)
    victim.wait(timeout=10)
    assert proc.returncode == 0, err
    assert "is gone" in err, err
    assert "[8/8]" in out
    done = statuses(tmp_path / "c")
    assert sorted(name[:9] for name in done) == sorted(expand(CAMPAIGN)) and set(done.values()) == {"complete"}
    lost = statuses(tmp_path / "c" / "lost") if (tmp_path / "c" / "lost").is_dir() else {}
    if "running or next in its queue" in err:
        assert "on another worker" in err
    # what the killed worker wrote: kept, out of the campaign (it may be complete: a run that
    # ended just before its worker died, whose result never reached the client)
    for name in lost:
        assert f"{name}: from an attempt whose worker died" in err


def _square(x):
    return x * x


def _die(x):
    os._exit(3)


@pytest.mark.timeout(120)
def test_local_pool_map_and_a_task_that_always_kills_its_worker():
    said = []
    with LocalPool(1, say=said.append) as pool:
        assert list(pool.map(_square, range(5))) == [0, 1, 4, 9, 16]
        poison = pool.submit(_die, 0, label="poison")
        with pytest.raises(WorkerLost, match=f"died {ALLOWED_FAILURES + 1} times"):
            poison.result(timeout=100)
        assert list(pool.map(_square, [7])) == [49]      # rebuilt, and usable
    assert sum("running poison" in m for m in said) == ALLOWED_FAILURES + 1, said


def _stubborn(marks: str) -> str:
    """First attempt: ignore SIGTERM and sleep far past the test (a worker that will not end
    when its broken pool terminates it). Later attempts return at once."""
    first = Path(marks, "stubborn")
    if not first.exists():
        signal.signal(signal.SIGTERM, signal.SIG_IGN)
        first.write_text(str(os.getpid()))
        time.sleep(300)
    return "stubborn"


def _die_once(marks: str) -> str:
    """First attempt: wait until the stubborn task runs, then kill this worker."""
    first = Path(marks, "died")
    if not first.exists():
        first.write_text("")
        while not Path(marks, "stubborn").exists():
            time.sleep(0.05)
        os._exit(3)
    return "died once"


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@pytest.mark.timeout(120)
def test_a_broken_pools_worker_that_outlives_its_sigterm_is_killed(tmp_path):
    """The pool terminates the other workers when one dies, and Python joins them at exit:
    a worker that ignores the SIGTERM is killed after the grace period, so neither the
    rebuilt pool nor the end of the sweep waits for it."""
    said = []
    pool = LocalPool(2, say=said.append)
    try:
        stubborn = pool.submit(_stubborn, str(tmp_path), label="stubborn")
        dying = pool.submit(_die_once, str(tmp_path), label="dying")
        assert dying.result(timeout=60) == "died once"
        assert stubborn.result(timeout=60) == "stubborn"      # done again on the new pool
        pid = int((tmp_path / "stubborn").read_text())
        deadline = time.monotonic() + TERMINATE_GRACE_S + 15
        while _running(pid) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert not _running(pid), f"pid {pid} still runs {TERMINATE_GRACE_S + 15:.0f} s after the break"
        assert any(f"(pid {pid})" in m and "killed" in m for m in said), said
        t0 = time.monotonic()
        pool.close()
        assert time.monotonic() - t0 < 10
    finally:
        pid_file = tmp_path / "stubborn"
        if pid_file.exists() and _running(int(pid_file.read_text())):
            os.kill(int(pid_file.read_text()), signal.SIGKILL)
        pool.close()   # no thread of it left behind for the next test


@pytest.mark.timeout(120)
def test_pool_workers_outlive_the_thread_that_started_them():
    """The pool starts a worker from whichever thread submits: a rebuilt pool's from its
    supervisor thread, which ends first when the pool closes. A worker that ended with its
    starting thread (as Linux's parent-death signal does) was killed there, perhaps
    holding the pool's queue lock, and the pool's shutdown then waited forever."""
    said, made, first = [], [], set()

    def start_pool():   # lives on until its workers are up, as the supervisor does
        pool = LocalPool(2, say=said.append)
        made.append(pool)
        first.update(f.result(timeout=60) for f in [pool.submit(os.getpid) for _ in range(4)])

    starter = threading.Thread(target=start_pool)
    starter.start()
    starter.join()
    pool = made[0]
    try:
        assert first
        time.sleep(1.0)                       # the thread is gone: its workers must not be
        assert all(_running(pid) for pid in first), first
        assert pool.submit(os.getpid).result(timeout=60) in first
        assert not any("died" in m for m in said), said
    finally:
        pool.close()


#: a pool worker's run that gets SIGTERM at one stage: the worker must end, not take a task
SIGTERM_AT = """
import os, signal, sys
from pathlib import Path
from pamrig import runner
from pamrig.cluster import run_task
from pamrig.runner import RunRequest

stage = sys.argv[1]
target = {"set-up": "_open_writer", "analysis": "_verdict"}[stage]
original = getattr(runner, target)

def hit(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGTERM)
    return original(*args, **kwargs)

setattr(runner, target, hit)
result = run_task(RunRequest("p8a20", out_dir=Path("out").resolve(), durations={"ringdown_s": 0.3}))
print("the worker went on after", result)
"""


@pytest.mark.timeout(120)
@pytest.mark.parametrize("stage", ["set-up", "analysis"])
def test_sigterm_at_any_stage_of_a_run_ends_its_worker(tmp_path, stage):
    """SIGTERM in the set-up (no session yet) or after the experiment (the session ended)
    ends the worker process once the run is over, as it does in the experiment; a worker
    that went on would take the next task of a pool that is gone."""
    res = subprocess.run([sys.executable, "-c", SIGTERM_AT, stage], cwd=tmp_path, env=tree_env(tmp_path),
                         capture_output=True, text=True, timeout=100)
    assert res.returncode == 128 + signal.SIGTERM, (res.returncode, res.stdout, res.stderr)
    assert "went on" not in res.stdout
    files = statuses(tmp_path / "out") if (tmp_path / "out").is_dir() else {}
    # the set-up's signal comes before the file exists; the analysis' after the experiment is done
    assert list(files.values()) == ([] if stage == "set-up" else ["complete"]), files


def _cannot_start():
    raise ImportError("No module named 'numba'")


@pytest.mark.timeout(120)
def test_a_pool_whose_workers_cannot_start_fails_its_tasks(capfd):
    """Workers that die in their start-up (the initializer) never take a task: the pool
    gives up after a few rebuilds instead of rebuilding for ever, and each worker says why
    in one line."""
    said = []
    with LocalPool(1, say=said.append, initializer=_cannot_start) as pool:
        task = pool.submit(_square, 3)
        with pytest.raises(WorkerLost, match="before taking a task: they cannot start"):
            task.result(timeout=100)
    assert sum("running nothing" in m for m in said) == ALLOWED_FAILURES + 1, said
    err = capfd.readouterr().err
    assert "a pool worker cannot start: ImportError: No module named 'numba'" in err
    assert "Traceback" not in err, err


def test_probe_tells_another_folder_from_the_shared_one(tmp_path):
    folder = tmp_path / "shared"
    folder.mkdir()
    ok, detail = probe_folder(str(folder), "abc123")
    assert not ok and "another folder" in detail          # no probe file of the client there
    (folder / ".pamrig-probe-abc123").write_text("abc123")
    ok, name = probe_folder(str(folder), "abc123")
    assert ok and (folder / name).read_text() == "abc123"
    ok, detail = probe_folder(str(tmp_path / "absent"), "abc123")
    assert not ok and "no such folder" in detail
    ok, detail = probe_folder(str(folder), "abc123", "0.0.0-other")
    assert not ok and "the client pamrig 0.0.0-other" in detail
    assert filesystem_type(tmp_path) is not None or not Path("/proc/mounts").exists()
