"""Inputs and outputs of every command: a page or a table never lands on a recording, and a
file a command reads that is not a regular file (a named pipe, a device) is one line, never a hang."""

import json
import os
import shutil

import pytest

from .conftest import run_pamrig


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A short vibration run's file (a run file to protect, and an input)."""
    d = tmp_path_factory.mktemp("rec")
    res = run_pamrig(["run", "p7a20", "--seed", "1", "--out", "."], d)
    assert res.returncode == 0, res.stderr
    return d / "p7a20v1.h5"


def _one_line_exit(res, code: int, *words: str) -> None:
    lines = [line for line in res.stderr.splitlines() if line.strip()]
    assert res.returncode == code and len(lines) == 1, res.stdout + res.stderr
    assert all(w in lines[0] for w in words), lines[0]


@pytest.mark.parametrize("args, words", [
    (["compare", "a.h5", "-o", "a.h5"], ["must end in .html"]),
    (["report", "a.h5", "-o", "b.h5"], ["must end in .html"]),
    (["report", "a.h5", "-o", "page.html"], ["is a run file", "never written over"]),
    (["compare", "a.h5", "-o", "page.html"], ["is a run file", "never written over"]),
    (["calibrate", "a.h5", "--out", "a.h5", "--force"], ["must end in .toml"]),
    (["calibrate", "a.h5", "--out", "fit.toml", "--report", "page.html", "--force"], ["is a run file"]),
    (["init", "-o", "b.h5", "--force"], ["must end in .toml"]),
])
def test_no_output_lands_on_a_recording(recorded, tmp_path, args, words):
    """``report -o``, ``compare -o`` (which replace their page), ``calibrate --out/--report``
    with ``--force`` and ``init -o --force`` keep every run file, even one named like a page."""
    for name in ("a.h5", "b.h5", "page.html"):   # page.html: a run file under a page's name
        shutil.copy(recorded, tmp_path / name)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    res = run_pamrig(args, tmp_path, timeout=90)
    _one_line_exit(res, 2, *words)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == before


def test_an_output_in_a_file_not_a_folder_says_so(recorded, tmp_path):
    (tmp_path / "afile").write_text("")
    res = run_pamrig(["report", str(recorded), "-o", "afile/x.html"], tmp_path, timeout=60)
    _one_line_exit(res, 2, "afile is not a folder")


@pytest.mark.parametrize("command", ["report", "compare", "analyze"])
def test_a_missing_run_file_is_exit_1_for_every_reader(tmp_path, command):
    """analyze, report and compare say the same of a file that is not there (docs/cli.md: 1)."""
    res = run_pamrig([command, "nosuch.h5"], tmp_path, timeout=60)
    _one_line_exit(res, 1, "nosuch.h5: no such file")


def test_compare_of_a_folder_is_exit_1(tmp_path):
    (tmp_path / "d.h5").mkdir()
    _one_line_exit(run_pamrig(["compare", "d.h5"], tmp_path, timeout=60), 1, "is a folder")


def test_compare_of_a_failed_run_says_it_failed(tmp_path):
    """A run that did not do its experiment is compared with its twin (which may fail alike),
    and the comparison says first that the recording failed and why (it did not say)."""
    res = run_pamrig(["run", "p3a15sp20", "--seed", "1", "--out", "."], tmp_path)
    assert res.returncode == 1, res.stderr
    res = run_pamrig(["compare", "p3a15sp20v1.h5", "-o", "c.html"], tmp_path, timeout=90)
    assert res.returncode == 0, res.stderr
    said = "the recording: the run failed (the motor did not start"
    assert res.stdout.splitlines()[1].strip().startswith(said), res.stdout
    assert "The recording: the run failed (the motor did not start" in (tmp_path / "c.html").read_text()
    res = run_pamrig(["compare", "p3a15sp20v1.h5", "--json"], tmp_path, timeout=90)
    assert json.loads(res.stdout)["recording_failed"].startswith("the run failed (the motor did not start")


@pytest.fixture
def fifos(tmp_path):
    """Named pipes under the names of the files commands read (nobody ever writes to them)."""
    names = ("t.csv", "p.toml", "c.toml", "s.txt", "sched.json", "w.h5")
    for n in names:
        os.mkfifo(tmp_path / n)
    return tmp_path


@pytest.mark.parametrize("args", [
    ["calibrate", "t.csv", "--free", "losses.coulomb_n_m"],
    ["params", "show", "p.toml"],
    ["run", "p8a40", "--params", "p.toml"],
    ["run", "p8a40", "--config", "c.toml"],
    ["run", "arm-sequence", "--schedule", "s.txt"],
    ["sweep", "p8a40", "--scheduler", "sched.json", "--out", "sw"],
    ["watch", "w.h5", "--no-browser"],
], ids=lambda a: " ".join(a[:2]))
def test_a_named_pipe_as_an_input_is_one_line_not_a_hang(fifos, args):
    """Reading a named pipe blocks until a writer comes: each command refuses it in one line
    (every one of these hung, or called it 'no such file')."""
    res = run_pamrig(args, fifos, timeout=60)
    _one_line_exit(res, 2, "named pipe (FIFO)")
    assert not (fifos / "runs").exists() and not (fifos / "sw").exists()


def test_the_other_rigs_parameter_set_is_named_as_such(tmp_path):
    res = run_pamrig(["params", "show", "default", "--rig", "arm"], tmp_path, timeout=60)
    (tmp_path / "arm.toml").write_text(res.stdout)
    res = run_pamrig(["run", "p7a20", "--params", "arm.toml"], tmp_path, timeout=60)
    _one_line_exit(res, 2, "is a parameter set of the arm", "not of the motor")
    res = run_pamrig(["params", "show", "lab"], tmp_path, timeout=60)
    (tmp_path / "lab.toml").write_text(res.stdout)
    res = run_pamrig(["run", "arm-step20", "--params", "lab.toml"], tmp_path, timeout=60)
    _one_line_exit(res, 2, "is a parameter set of the motor", "not of the arm")


def test_a_missing_scheduler_file_leaves_no_folder(tmp_path):
    """A --scheduler that cannot be used is refused before the campaign's folder is made."""
    res = run_pamrig(["sweep", "p8a40", "--scheduler", "nosuch.json", "--out", "sw"], tmp_path, timeout=60)
    _one_line_exit(res, 2, "Error: pamrig sweep: --scheduler nosuch.json: no such scheduler file")
    assert not (tmp_path / "sw").exists()
