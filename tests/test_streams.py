"""A closed or broken stdout or stderr changes nothing; a path that is not a regular file is one line.

``>&-`` and ``2>&-`` start pamrig without descriptor 1 or 2 (Python then has sys.stdout or
sys.stderr None); ``| head -1`` leaves it a pipe whose reader is gone. Either way every
command does what it would and exits as it would. A named pipe, a socket or a device
given as a run file is refused in one line before anything opens it (a named pipe with
no writer would block the open for ever).
"""

import os
import shutil
import socket
import subprocess

import pytest

from pamrig.runfile import RunFile, RunFileError
from pamrig.validate import precheck

from .conftest import pamrig_process, run_pamrig

#: the descriptors a test starts pamrig without
CLOSED = {"stdout": (1,), "stderr": (2,), "both": (1, 2)}


def _closing(fds):
    """Close ``fds`` in the child before pamrig starts (the shell's ``>&-``, ``2>&-``)."""
    def close() -> None:
        for fd in fds:
            os.close(fd)
    return close


def _pamrig_without(which: str, args, cwd, timeout=120) -> subprocess.CompletedProcess:
    return run_pamrig(args, cwd, timeout=timeout, preexec_fn=_closing(CLOSED[which]))


def _no_traceback(res, which: str) -> None:
    if which == "stdout":   # stderr is there to see it
        assert "Traceback" not in res.stderr and "Exception ignored" not in res.stderr, res.stderr


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """A vibration run and a running-test run, recorded once for the module."""
    home = tmp_path_factory.mktemp("streams")
    for name, extra in (("p8a20", ["--ringdown-s", "0.3"]),
                        ("p7a15sp86", ["--steady-s", "0.3", "--runout-s", "0.3"])):
        res = run_pamrig(["run", name, "--out", "o", "--seed", "1", *extra], home, timeout=120)
        assert res.returncode == 0, res.stderr
    return home / "o" / "p8a20v1.h5", home / "o" / "p7a15sp86v1.h5"


@pytest.mark.parametrize("which", list(CLOSED))
def test_a_run_is_recorded_with_stdout_or_stderr_closed(tmp_path, which):
    res = _pamrig_without(which, ["run", "p8a20", "--ringdown-s", "0.3", "--out", "o"], tmp_path)
    assert res.returncode == 0, res.stderr
    _no_traceback(res, which)
    with RunFile(tmp_path / "o" / "p8a20v1.h5") as r:
        assert r.status == "complete"


def test_a_failed_run_exits_1_with_stdout_and_stderr_closed(tmp_path):
    res = _pamrig_without("both", ["run", "p7a15sp0", "--steady-s", "0.2", "--runout-s", "0.2", "--out", "o"],
                          tmp_path)
    assert res.returncode == 1
    with RunFile(tmp_path / "o" / "p7a15sp0v1.h5") as r:
        assert r.status == "failed"


READERS = [(["analyze", "{vib}", "{run}"], 0), (["report", "{vib}", "-o", "r.html"], 0), (["compare", "{run}"], 0),
           (["params", "show", "default"], 0)]


@pytest.mark.parametrize("which, command, code", [
    *[("stdout", c, k) for c, k in READERS], *[("stderr", c, k) for c, k in READERS],
    ("stdout", ["analyze", "{vib}", "missing.h5", "{run}"], 1),
])
def test_the_readers_exit_as_they_would_with_stdout_or_stderr_closed(tmp_path, runs, which, command, code):
    vib, run = runs
    args = [a.format(vib=vib, run=run) for a in command]
    res = _pamrig_without(which, args, tmp_path, timeout=90)
    assert res.returncode == code, res.stderr
    _no_traceback(res, which)
    if command[0] == "report":
        assert (tmp_path / "r.html").stat().st_size > 0


def test_a_sweep_with_stdout_and_stderr_closed_does_its_runs(tmp_path):
    res = _pamrig_without("both", ["sweep", "p8a{20,30}", "-j", "1", "--ringdown-s", "0.2", "--out", "o"],
                          tmp_path, timeout=180)
    assert res.returncode == 0
    for name in ("p8a20v1.h5", "p8a30v1.h5"):
        with RunFile(tmp_path / "o" / name) as r:
            assert r.status == "complete"
    assert (tmp_path / "o" / "report.html").is_file()


@pytest.mark.parametrize("files, code", [(["{vib}", "{run}"], 0), (["{vib}", "missing.h5", "{run}"], 1)])
def test_analyze_whose_reader_is_gone_exits_as_it_would(tmp_path, runs, files, code):
    """``pamrig analyze A B | head -1``: exit 1 says a file could not be read, never that
    the reader stopped reading."""
    vib, run = runs
    proc = pamrig_process(["analyze", *[f.format(vib=vib, run=run) for f in files]], tmp_path)
    proc.stdout.close()   # the reader is gone before the first line
    _, err = proc.communicate(timeout=90)
    assert proc.returncode == code, err
    assert "Traceback" not in err and "Exception ignored" not in err, err
    assert err.strip().splitlines() == (["Error: missing.h5: no such file"] if code else [])


@pytest.fixture
def odd_paths(tmp_path):
    """A named pipe, a socket, a character device and a folder, each named like a run file."""
    bad = tmp_path / "bad"
    bad.mkdir()
    os.mkfifo(bad / "fifo.h5")
    sock = socket.socket(socket.AF_UNIX)
    here = os.getcwd()
    os.chdir(bad)   # a socket's path may be at most 107 bytes: bound by its name in its folder
    try:
        sock.bind("sock.h5")
    finally:
        os.chdir(here)
    (bad / "zero.h5").symlink_to("/dev/zero")
    (bad / "null.h5").symlink_to("/dev/null")
    (bad / "folder.h5").mkdir()
    yield bad
    sock.close()


@pytest.mark.timeout(30)
@pytest.mark.parametrize("name, says", [
    ("fifo.h5", "is a named pipe (FIFO), not a regular file"),
    ("sock.h5", "is a socket, not a regular file"),
    ("zero.h5", "is a character device, not a regular file"),
    ("null.h5", "is a character device, not a regular file"),
])
def test_a_path_that_is_not_a_regular_file_is_refused_unopened(odd_paths, name, says):
    with pytest.raises(RunFileError) as exc:
        precheck(odd_paths / name)
    assert str(exc.value) == f"{odd_paths / name}: {says}"


def test_analyze_says_each_path_that_is_not_a_regular_file_and_does_the_others(tmp_path, runs, odd_paths):
    vib, _ = runs
    shutil.copy(vib, odd_paths / "good.h5")
    names = ["fifo.h5", "good.h5", "sock.h5", "zero.h5", "folder.h5"]
    res = run_pamrig(["analyze", *[f"bad/{n}" for n in names]], odd_paths.parent, timeout=60)
    assert res.returncode == 1
    assert res.stderr.strip().splitlines() == [
        "Error: bad/fifo.h5: is a named pipe (FIFO), not a regular file",
        "Error: bad/sock.h5: is a socket, not a regular file",
        "Error: bad/zero.h5: is a character device, not a regular file",
        "Error: bad/folder.h5: is a folder, not a run file"]
    assert res.stdout.startswith("p8a20v1  (vibration, complete)")


@pytest.mark.parametrize("command, code", [
    (["report", "bad/fifo.h5", "-o", "r.html"], 1),
    (["compare", "bad/fifo.h5"], 1),
    (["export", "bad/fifo.h5", "--to", "csv", "--out", "x.csv"], 2),
])
def test_report_compare_and_export_refuse_a_named_pipe_in_one_line(odd_paths, command, code):
    res = run_pamrig(command, odd_paths.parent, timeout=60)
    assert res.returncode == code, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("Error: ") and \
        lines[0].endswith("bad/fifo.h5: is a named pipe (FIFO), not a regular file"), res.stderr
    assert not (odd_paths.parent / "r.html").exists() and not (odd_paths.parent / "x.csv").exists()


def test_a_campaign_report_lists_a_named_pipe_and_reports_the_others(tmp_path, runs, odd_paths):
    vib, _ = runs
    shutil.copy(vib, odd_paths / "good.h5")
    for n in ("sock.h5", "zero.h5", "null.h5"):
        (odd_paths / n).unlink()
    (odd_paths / "folder.h5").rmdir()
    res = run_pamrig(["report", "bad"], odd_paths.parent, timeout=120)
    assert res.returncode == 1, res.stderr
    assert res.stderr.strip().splitlines() == ["Error: bad/fifo.h5: is a named pipe (FIFO), not a regular file"]
    assert (odd_paths / "report.html").is_file()
