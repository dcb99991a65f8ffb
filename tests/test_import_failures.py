"""pamrig import where the file system, the process or the recording's details get in the
way: a read-only folder, a full disk, a kill, a Ctrl-C, a rate no run file may declare,
a byte order mark, a channel name in two groups, a MATLAB matrix, a name of another rig,
and a rate written to 8 digits (the same figures as the rate itself)."""

from __future__ import annotations

import math
import os
import shutil
import signal
import subprocess
import time
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from pamrig import importers
from pamrig.analysis.detect import detect_running
from pamrig.analyze import analyze_path
from pamrig.cli import main
from pamrig.runfile import RunFile

from . import legacy_files as lf
from .conftest import pamrig_process, run_pamrig
from .knowns import running
from .test_import_export import _one_line_exit_2


def _import(args):
    return CliRunner().invoke(main, ["import", *map(str, args)])


def _one_line(res: subprocess.CompletedProcess, code: int, *needles) -> str:
    assert res.returncode == code, (res.returncode, res.stderr)
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in res.stderr, res.stderr
    for n in needles:
        assert n in lines[0], lines[0]
    return lines[0]


def _files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir()) if folder.exists() else []


def _csv_47k(path: Path, seconds: float) -> Path:
    """A pamrig-export-like CSV at 47 kHz (times with 9 decimals), written fast."""
    n = int(round(seconds * 47000))
    t = np.arange(n) / 47000.0
    with open(path, "w") as f:
        f.write("time_s,tacho_v [V]\n")
        np.savetxt(f, np.column_stack([t, 0.5 + 0.3 * np.sin(2 * np.pi * 7 * t)]), fmt=["%.9f", "%.6f"],
                   delimiter=",")
    return path


# ------------------------------------------------------------------ a read-only folder, a full disk
@pytest.fixture
def tmpfs(tmp_path):
    """``mount(name, options)``: a 1 MB tmpfs at ``tmp_path/name``, unmounted at the end."""
    mounted: list[Path] = []
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("mounting a small tmpfs needs root and mount(8)")

    def mount(name: str, options: str) -> Path:
        where = tmp_path / name
        where.mkdir()
        res = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True,
                             text=True, timeout=30)
        if res.returncode != 0:
            pytest.skip(f"cannot mount a tmpfs here: {res.stderr.strip()}")
        mounted.append(where)
        return where
    yield mount
    for where in mounted:
        subprocess.run(["umount", str(where)], capture_output=True, timeout=30)


def test_import_into_a_read_only_folder_is_one_line_and_exit_1(tmp_path, tmpfs):
    ro = tmpfs("ro", "size=1m,ro")
    lf.write_csv(tmp_path / "r.csv", running(t_end=1.0))
    for out in (ro, ro / "new"):
        res = run_pamrig(["import", "r.csv", "--name", "p7a15sp86", "--out", str(out)], tmp_path)
        _one_line(res, 1, "Read-only file system", "nothing imported")
    assert _files(ro) == []


def test_import_onto_a_full_disk_is_one_line_and_leaves_nothing(tmp_path, tmpfs):
    full = tmpfs("full", "size=1m")
    _csv_47k(tmp_path / "big.csv", 8.0)   # 1.5 MB of float32 samples
    for out in (full, full / "new"):
        res = run_pamrig(["import", "big.csv", "--name", "p7a15sp86", "--out", str(out)], tmp_path)
        _one_line(res, 1, "No space left on device", "p7a15sp86v1.h5", "nothing imported")
        assert _files(full) == []   # no file, no hidden part, no folder the import made


# ------------------------------------------------------------------ a rate no run file may declare
def _csv_step(path: Path, step: float) -> Path:
    lines = [f"{i * step:.9g},{0.1 * math.sin(i / 5):.6f}" for i in range(200)]
    path.write_text("time_s,tacho [V]\n" + "\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("how", ["--rate 1e9", "--rate 0.5", "tdms 1e-8", "csv 1e-7", "csv 10"])
def test_a_rate_outside_1_hz_to_1_mhz_is_refused_before_writing(tmp_path, how):
    kind, value = how.split()
    extra: list[str] = []
    if kind == "--rate":
        src, extra, where = lf.write_csv(tmp_path / "r.csv", running(t_end=1.0)), ["--rate", value], "--rate"
    elif kind == "tdms":
        pytest.importorskip("nptdms")
        from nptdms import ChannelObject, TdmsWriter
        src, where = tmp_path / "r.tdms", "wf_increment"
        with TdmsWriter(src) as w:
            w.write_segment([ChannelObject("Tacho", "ai0", np.zeros(100), properties={"wf_increment": 1e-8})])
    else:
        src, where = _csv_step(tmp_path / "r.csv", float(value)), "time column"
    line = _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path / "runs", *extra]),
                            where, "allowed: 1 to 1e+06 Hz", "nothing imported")
    assert kind == "--rate" or src.name in line
    assert not (tmp_path / "runs").exists()


def test_a_run_file_the_analysis_cannot_read_is_no_traceback(tmp_path, monkeypatch):
    from pamrig import analyze
    from pamrig.validate import RunFileError

    def refuse(path):
        raise RunFileError(f"{path}: damaged run file (for the test)")
    monkeypatch.setattr(analyze, "analyze_path", refuse)
    src = lf.write_csv(tmp_path / "r.csv", running(t_end=1.0))
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path])
    assert res.exit_code == 0 and res.exception is None, res.output
    assert "(no figures: " in res.output and "damaged run file (for the test)" in res.output


# ------------------------------------------------------------------ killed, interrupted, raced
def _wait_for_part(folder: Path, proc, timeout: float = 60.0) -> None:
    """Until the import writes its samples (into ``.NAME.h5.PID-RANDOM.part``; the run file's
    own set-up file before it has one more dot in front)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if folder.exists() and any(p.name.endswith(".part") and not p.name.startswith("..")
                                   for p in folder.iterdir()):
            return
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.01)
    raise AssertionError("the import never began writing")


@pytest.mark.timeout(180)
def test_a_killed_import_leaves_only_a_hidden_part_that_the_next_one_removes(tmp_path):
    _csv_47k(tmp_path / "big.csv", 40.0)
    proc = pamrig_process(["import", "big.csv", "--name", "p8a40", "--out", "runs"], tmp_path)
    _wait_for_part(tmp_path / "runs", proc)
    proc.kill()
    proc.wait(timeout=30)
    left = _files(tmp_path / "runs")
    assert left and all(n.startswith(".p8a40v1.h5.") and n.endswith(".part") for n in left), left
    lf.write_csv(tmp_path / "small.csv", running(t_end=1.0))
    res = run_pamrig(["import", "small.csv", "--name", "p8a40", "--out", "runs"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert _files(tmp_path / "runs") == ["p8a40v1.h5"]   # its version, and the killed one's part gone


@pytest.mark.timeout(180)
def test_ctrl_c_during_an_import_removes_the_folder_it_made(tmp_path):
    _csv_47k(tmp_path / "big.csv", 40.0)
    proc = pamrig_process(["import", "big.csv", "--name", "p8a40", "--out", "newfolder"], tmp_path)
    _wait_for_part(tmp_path / "newfolder", proc)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert not (tmp_path / "newfolder").exists()


def test_a_version_taken_while_importing_gives_the_next_one(tmp_path, monkeypatch):
    src = lf.write_csv(tmp_path / "r.csv", running(t_end=1.0))
    write = importers._write_samples

    def meanwhile(writer, partial, *args):
        n = write(writer, partial, *args)
        (tmp_path / "p7a15sp86v1.h5").write_bytes(b"another run's")
        return n
    monkeypatch.setattr(importers, "_write_samples", meanwhile)
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "p7a15sp86v1.h5").read_bytes() == b"another run's"
    with RunFile(tmp_path / "p7a15sp86v2.h5") as r:
        assert r.name == "p7a15sp86v2" and r.parameters["version"] == 2 and r.status == "complete"
    with h5py.File(tmp_path / "p7a15sp86v2.h5", "r") as f:
        assert f["entry/speed"].attrs["title"] == "p7a15sp86v2"
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".part")]


# ------------------------------------------------------------------ a rate written to 8 digits
def test_a_rate_a_hair_off_gives_the_same_start():
    """int(0.2 * 46999.9996) is 9399, one sample short of 0.2 s: the start moved by up to 13 samples."""
    for seed in range(30):
        x = running(fs=47000.0, t_end=1.0, seed=seed).volts
        a = detect_running(x, 47000.0, 713.0).start_s
        b = detect_running(x, 46999.9996, 713.0).start_s
        assert a is not None and b is not None and abs(a - b) < 1e-6, (seed, a, b)


def test_the_figures_are_those_of_the_rate_not_of_its_8th_digit(tmp_path):
    """A CSV's time column with 9 decimals spans 46999.995 Hz in its first rows; the rate it
    was written at is 47000 Hz: the import keeps that, and the figures of 46999.995 Hz equal
    those of 47000 Hz."""
    k = running(fs=47000.0, t_end=4.0, seed=22)
    with open(tmp_path / "r.csv", "w") as f:
        f.write("time_s,tacho_v [V]\n" + "".join(f"{i / 47000.0:.9f},{float(v)!r}\n" for i, v in enumerate(k.volts)))
    lf.write_mat5(tmp_path / "r.mat", k)
    figures = {}
    for label, args in {"mat": ["r.mat"], "csv": ["r.csv"], "rate": ["r.mat", "--rate", "46999.995"]}.items():
        res = _import([tmp_path / args[0], *args[1:], "--name", "p7a15sp86", "--out", tmp_path / label])
        assert res.exit_code == 0, res.output
        with RunFile(tmp_path / label / "p7a15sp86v1.h5") as r:
            assert r.sample_rate("tacho_v") == (46999.995 if label == "rate" else 47000.0)
        figures[label] = analyze_path(tmp_path / label / "p7a15sp86v1.h5").metrics
    assert figures["csv"] == figures["mat"]
    assert figures["rate"].keys() == figures["mat"].keys()
    for key, v in figures["mat"].items():
        assert figures["rate"][key] == (v if v is None else pytest.approx(v, rel=2e-7)), key


@pytest.mark.parametrize("fs, decimals", [(47000.0, 9), (47000.0, 6), (10000.0, 6), (47013.0, 6), (1000.0, 3)])
def test_a_time_column_gives_the_rate_it_was_written_at(fs, decimals):
    cells = [f"{i / fs:.{decimals}f}" for i in range(3000)]
    t = np.array([float(c) for c in cells])
    q = np.array([importers._resolution(c, ".") for c in cells])
    assert importers.written_rate(t, q) == fs


def test_an_lvm_delta_x_gives_the_rate_it_was_written_at():
    assert importers._step_rate("2.1276596E-5", ".") == 47000.0
    assert importers._step_rate("2,127660E-5", ",") == 47000.0
    assert importers._step_rate("0.000021", ".") == pytest.approx(1 / 0.000021, rel=1e-4)   # too coarse to tell


# ------------------------------------------------------------------ files as other tools write them
def test_a_csv_with_a_byte_order_mark_keeps_its_time_column(tmp_path):
    k = running(t_end=1.0)
    src = tmp_path / "excel.csv"
    src.write_text("time_s,tacho_v [V]\n" + "".join(f"{i / k.fs:.6f},{v:.6f}\n" for i, v in enumerate(k.volts)),
                   encoding="utf-8-sig")
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path])
    assert res.exit_code == 0 and "[time column]" in res.output, res.output
    with RunFile(tmp_path / "p7a15sp86v1.h5") as r:
        assert r.sample_rate("tacho_v") == k.fs and r.provenance["source"]["channel"] == "tacho_v [V]"
    src.write_text("".join(f"{v:.6f}\n" for v in k.volts), encoding="utf-8-sig")   # no header either
    assert _import([src, "--name", "p7a15sp86", "--rate", "10000", "--out", tmp_path]).exit_code == 0


def test_a_channel_name_in_two_tdms_groups_is_refused_listing_both(tmp_path):
    pytest.importorskip("nptdms")
    from nptdms import ChannelObject, TdmsWriter
    src = tmp_path / "two.tdms"
    props = {"wf_increment": 1e-4, "unit_string": "V"}
    with TdmsWriter(src) as w:
        w.write_segment([ChannelObject("Messung", "Tacho", np.zeros(100), properties=props),
                         ChannelObject("Other", "Tacho", np.zeros(100), properties=props)])
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--channel", "Tacho", "--out", tmp_path]),
                     "Messung/Tacho", "Other/Tacho", "2 groups")
    assert not list(tmp_path.glob("*.h5"))
    assert _import([src, "--name", "p7a15sp86", "--channel", "Other/Tacho", "--out", tmp_path]).exit_code == 0


def test_a_name_of_the_two_valve_motor_says_so(tmp_path):
    src = lf.write_csv(tmp_path / "r.csv", running(t_end=1.0))
    line = _one_line_exit_2(_import([src, "--name", "p7sp86n600", "--out", tmp_path]),
                            "p7sp86n600", "two-valve motor (motor-2v)")
    assert "arm" not in line
    _one_line_exit_2(_import([src, "--name", "arm-step20", "--out", tmp_path]), "the arm (arm)")


def test_a_mat_matrix_gives_its_columns_as_channels(tmp_path):
    from scipy.io import savemat
    k = running(t_end=1.0)
    v = k.volts.astype(float)
    savemat(tmp_path / "tv.mat", {"data": np.column_stack([np.arange(len(v)) / k.fs, v])})
    res = _import([tmp_path / "tv.mat", "--name", "p7a15sp86", "--out", tmp_path / "a"])
    assert res.exit_code == 0 and "'data(:,2)'" in res.output and "[time column data(:,1)]" in res.output, res.output
    savemat(tmp_path / "two.mat", {"data": np.column_stack([np.zeros_like(v), v]), "fs": k.fs})
    _one_line_exit_2(_import([tmp_path / "two.mat", "--name", "p7a15sp86", "--out", tmp_path / "b"]),
                     "data(:,1)", "data(:,2)", "--channel")
    for pick in ("2", "data(:,2)"):
        res = _import([tmp_path / "two.mat", "--name", "p7a15sp86", "--channel", pick, "--out", tmp_path / "b"])
        assert res.exit_code == 0, res.output
    with RunFile(tmp_path / "b" / "p7a15sp86v2.h5") as r:
        assert np.array_equal(r.signal("tacho_v"), k.volts) and r.sample_rate("tacho_v") == k.fs


def test_a_mat73_matrix_gives_its_columns_as_channels(tmp_path):
    k = running(t_end=1.0)
    src = lf.write_mat73(tmp_path / "m.mat", k)
    with h5py.File(src, "r+") as f:   # MATLAB's N x 2 matrix [t, tacho], stored transposed
        t = np.arange(len(k.volts)) / k.fs
        d = f.create_dataset("m", data=np.vstack([t, k.volts.astype(float)]))
        d.attrs["MATLAB_class"] = np.bytes_("double")
        del f["rec"]
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path])
    assert res.exit_code == 0 and "'m(:,2)'" in res.output, res.output
    with RunFile(tmp_path / "p7a15sp86v1.h5") as r:
        assert np.array_equal(r.signal("tacho_v"), k.volts) and r.sample_rate("tacho_v") == pytest.approx(k.fs)

