"""Sweeps on long-lived workers: the local pool (a worker killed mid-sweep), the shared
folder check, and Dask distributed with real ``dask scheduler`` / ``dask worker`` processes."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from pamrig.cluster import probe_folder, filesystem_type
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


@pytest.mark.timeout(150)
def test_local_pool_replaces_a_killed_worker(tmp_path):
    """SIGKILL one pool worker in the middle: the pool is rebuilt, the lost runs are done
    again, every run has one complete file, and what the dead worker left is set aside."""
    proc = pamrig_process(["sweep", "p{5..8}a05sp{57,86}", "-j", "2", "--out", "c", *SHORT], tmp_path)
    try:
        read_until(proc.stdout, "[1/8]", time.monotonic() + 90)
        workers = [c for c in children(proc.pid) if "spawn_main" in cmdline(c)]
        assert len(workers) == 2, [cmdline(c) for c in children(proc.pid)]
        os.kill(workers[0], signal.SIGKILL)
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
    assert "complete" not in lost.values() and all(n[:9] in {d[:9] for d in done} for n in lost), lost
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
        stop(*reversed(procs))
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
    assert "complete" not in lost.values(), (lost, err)
    for name in lost:   # what the killed worker was writing: kept, out of the campaign
        assert f"{name}: from an attempt whose worker died" in err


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
    assert filesystem_type(tmp_path) is not None or not Path("/proc/mounts").exists()
