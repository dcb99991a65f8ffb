"""A disk that fills (or a file that may grow no more) while pamrig writes: the run is
``failed`` with the reason, the rig in its safe state, what was recorded kept; an export
leaves nothing; never a traceback or a crash.

The limit on a process's file size (RLIMIT_FSIZE) makes HDF5's writes fail as a full
disk does, without root; a real full disk (a small tmpfs) is tried when pamrig runs as
root and may mount one.
"""

import errno
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from pamrig.h5write import reason, write_error
from pamrig.runfile import RunFile, RunWriter, SignalSpec
from tests.conftest import PAMRIG, run_pamrig, tree_env

resource = pytest.importorskip("resource", reason="RLIMIT_FSIZE needs the resource module (POSIX)")

LIMIT = 1 << 20   # bytes a file may grow to
SHORT = ["--steady-s", "0.5", "--runout-s", "2", "--seed", "1"]


def _limited(args, cwd, timeout=180) -> subprocess.CompletedProcess:
    """``pamrig ARGS`` whose files may not grow beyond LIMIT (a write beyond fails: EFBIG)."""
    def limit() -> None:
        resource.setrlimit(resource.RLIMIT_FSIZE, (LIMIT, LIMIT))
    return subprocess.run([*PAMRIG, *args], cwd=cwd, env=tree_env(cwd), capture_output=True, text=True,
                          timeout=timeout, preexec_fn=limit)


def _clean(res: subprocess.CompletedProcess) -> None:
    assert res.returncode == 1, (res.returncode, res.stderr[-2000:])
    assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr, res.stderr[-2000:]
    assert "Segmentation" not in res.stderr


def _check_failed_run(path: Path) -> None:
    with RunFile(path) as r:
        assert r.status == "failed"
        errors = [e.detail for e in r.events if e.kind == "error"]
        assert errors and "failed" in errors[0]
        assert r.n_samples() > 0 and len(r.signal("tacho_v")) == r.n_samples()   # readable, kept
        assert r.finished_utc


def test_a_run_whose_file_cannot_grow_fails_in_one_line_without_a_crash(tmp_path):
    res = _limited(["run", "p7a15sp86", *SHORT], tmp_path)
    _clean(res)
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and "failed: File too large" in errors[0], res.stderr
    files = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert files == ["p7a15sp86v1.h5"]               # no hidden set-up file left
    # (the file's content is checked on a real full disk below: under the size limit HDF5
    # cannot even extend the file, sparsely, to the end its superblock declares)


@pytest.fixture(scope="module")
def big_run(tmp_path_factory) -> Path:
    """A run file whose export is larger than LIMIT."""
    folder = tmp_path_factory.mktemp("big")
    res = run_pamrig(["run", "p7a15sp86", *SHORT], folder)
    assert res.returncode == 0, res.stderr
    return folder / "runs" / "p7a15sp86v1.h5"


@pytest.mark.parametrize("how", [["--to", "mat", "--mat-version", "7.3"], ["--to", "mat", "--mat-version", "5"],
                                 ["--to", "csv"]])
def test_an_export_that_cannot_be_written_exits_1_and_leaves_nothing(tmp_path, big_run, how):
    out = tmp_path / "out"
    out.mkdir()
    res = _limited(["export", str(big_run), *how, "--out", f"{out}/"], tmp_path)
    _clean(res)
    assert res.stderr.count("\n") == 1 and "stopped (File too large); nothing written" in res.stderr, res.stderr
    assert list(out.iterdir()) == []


def test_a_sweep_whose_files_cannot_grow_fails_each_run_with_its_reason(tmp_path):
    out = tmp_path / "camp"
    res = _limited(["sweep", "p{7,8}a05sp57", "-j", "2", "--steady-s", "0.5", "--out", str(out)], tmp_path,
                   timeout=300)
    _clean(res)
    for name in ("p7a05sp57", "p8a05sp57"):
        assert f"{name}: exit 1 " in res.stderr and "File too large" in res.stderr, res.stderr
    assert "died" not in res.stderr + res.stdout
    assert not list(out.glob(".*.part")) and not (out / "lost").exists()


# ---------------------------------------------------------------- in-process
def test_errors_of_h5py_are_read_for_the_systems_errno():
    exc = RuntimeError("Unable to synchronously flush file (file write failed: time = x\n, filename = 'a.h5', "
                       "file descriptor = 3, errno = 28, error message = 'No space left on device', ...)")
    err = write_error(exc)
    assert isinstance(err, OSError) and err.errno == errno.ENOSPC and reason(err) == "the disk is full"
    assert write_error(KeyboardInterrupt()) is None and write_error(ValueError("x")) is None
    assert write_error(OSError(errno.EIO, "gone")).errno == errno.EIO


def test_after_a_failed_flush_the_file_keeps_what_is_on_disk_and_says_failed(tmp_path, monkeypatch):
    path = tmp_path / "r.h5"
    w = RunWriter(path, name="r", protocol="running", rig="motor", backend="sim", parameters={}, config={},
                  signals=[SignalSpec("tacho_v", "V", 10000.0, attrs=(("rpm_per_volt", 713.0),))])
    block = np.ones((1, 1000), dtype=np.float32)
    w.append_block(block)
    w.append_event(0.05, "phase", "rest")
    w.append_block(block)
    w.append_event(0.15, "start", "on")                 # not on disk when the next flush fails
    real_flush = w._f.flush

    def full() -> None:
        raise RuntimeError("Unable to synchronously flush file (file write failed: errno = 28, "
                           "error message = 'No space left on device')")

    monkeypatch.setattr(w._f, "flush", full)
    with pytest.raises(OSError) as caught:
        w.append_block(2 * block)
    assert caught.value.errno == errno.ENOSPC and w.failure is caught.value
    with pytest.raises(OSError):                          # the file takes no more samples
        w.append_block(block)
    w.append_event(0.2, "error", "the disk is full")
    monkeypatch.setattr(w._f, "flush", real_flush)
    w.close("failed")
    with RunFile(path) as r:
        assert r.status == "failed" and r.finished_utc
        assert r.n_samples() == 2000 and float(r.signal("tacho_v").max()) == 1.0   # the failed block dropped
        assert [e.kind for e in r.events] == ["phase", "start", "error"]


def test_the_rig_is_safe_before_the_file_is_closed(in_tmp, monkeypatch):
    from pamrig import runfile
    from pamrig.runner import RunRequest, run
    from sim_backend import backend as sb

    order: list[str] = []
    original_open = sb.open_rig

    def open_rig(*a, **k):
        rig = original_open(*a, **k)
        safe = rig.outputs.safe_state
        monkeypatch.setattr(rig.outputs, "safe_state", lambda: (order.append("safe"), safe())[1])
        return rig

    monkeypatch.setattr(sb, "open_rig", open_rig)
    original_append, original_close = runfile.RunWriter.append_block, runfile.RunWriter.close
    calls = {"n": 0}

    def append(self, data, sim_states=None):
        calls["n"] += 1
        if calls["n"] > 3:
            raise OSError(errno.ENOSPC, "No space left on device")
        return original_append(self, data, sim_states)

    monkeypatch.setattr(runfile.RunWriter, "append_block", append)
    monkeypatch.setattr(runfile.RunWriter, "close",
                        lambda self, s, event=None: (order.append("close"), original_close(self, s, event))[1])
    outcome = run(RunRequest(name="p7a15sp86", durations={"steady_s": 0.5}))
    assert outcome.status == "failed" and "the disk is full" in outcome.message
    assert order and order[0] == "safe" and "close" in order and order.index("safe") < order.index("close")


# ---------------------------------------------------------------- a real full disk
@pytest.fixture
def tiny_disk(tmp_path):
    """A mounted 1 MB tmpfs (root only), unmounted afterwards."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("mounting a tmpfs needs root")
    mnt = tmp_path / "mnt"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=1m", "tmpfs", str(mnt)], capture_output=True,
                         text=True)
    if res.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs: {res.stderr.strip()}")
    try:
        yield mnt
    finally:
        subprocess.run(["umount", str(mnt)], capture_output=True)


def test_a_run_on_a_full_disk_says_the_disk_is_full(tmp_path, tiny_disk, big_run):
    res = run_pamrig(["run", "p7a15sp86", *SHORT, "--out", str(tiny_disk)], tmp_path)
    _clean(res)
    assert "Error: writing " in res.stderr and "failed: the disk is full" in res.stderr, res.stderr
    _check_failed_run(tiny_disk / "p7a15sp86v1.h5")
    assert sorted(p.name for p in tiny_disk.iterdir()) == ["p7a15sp86v1.h5"]
    (tiny_disk / "p7a15sp86v1.h5").unlink()
    res = run_pamrig(["export", str(big_run), "--to", "mat", "--mat-version", "7.3", "--out", f"{tiny_disk}/"],
                     tmp_path)
    _clean(res)
    assert "stopped (the disk is full); nothing written" in res.stderr and not list(tiny_disk.iterdir())
