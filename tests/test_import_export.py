"""pamrig import (TDMS, LVM, MAT v5 / v7.3, CSV) and pamrig export (MAT, CSV) on
known-answer recordings: every figure within the analysis's accuracy, the samples kept."""

import hashlib
import re
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from pamrig import export as export_mod
from pamrig import importers
from pamrig.analyze import analyze_path
from pamrig.cli import main
from pamrig.runfile import RunFile

from . import legacy_files as lf
from .conftest import modules_after_import, run_pamrig
from .knowns import RPM_PER_VOLT, check_figures, ringdown, running, write_run

KNOWNS = {"running": running, "vibration": ringdown}


def _tdms(path, k):
    pytest.importorskip("nptdms")
    return lf.write_tdms(path, k)


def _lvm_comma(path, k):
    return lf.write_lvm(path, k, decimal=",")


def _csv_volts(path, k):
    return lf.write_csv(path, k, with_time=False)


#: format -> (writer, suffix, extra options, where the rate comes from)
FORMATS = {
    "tdms": (_tdms, ".tdms", [], "wf_increment"),
    "lvm": (lf.write_lvm, ".lvm", [], "Delta_X"),
    "lvm-decimal-comma": (_lvm_comma, ".lvm", [], "Delta_X"),
    "mat5": (lf.write_mat5, ".mat", [], "fs"),
    "mat73": (lf.write_mat73, ".mat", [], "rec.Fs"),
    "csv": (lf.write_csv, ".csv", [], "time column"),
    "csv-volts-only": (_csv_volts, ".csv", ["--rate", "10000"], "--rate"),
}


def _import(args):
    return CliRunner().invoke(main, ["import", *map(str, args)])


@pytest.mark.parametrize("protocol", ["running", "vibration"])
@pytest.mark.parametrize("fmt", FORMATS)
def test_import_then_analyze_gives_every_figure(tmp_path, fmt, protocol):
    writer, suffix, extra, rate_from = FORMATS[fmt]
    k = KNOWNS[protocol]()
    src = writer(tmp_path / f"rec{suffix}", k)
    res = _import([src, "--name", k.name, "--out", tmp_path / "runs", *extra])
    assert res.exit_code == 0, res.output
    path = tmp_path / "runs" / f"{k.name}.h5"
    assert f"[{rate_from}]" in res.output
    with RunFile(path) as r:
        assert (r.backend, r.protocol, r.rig, r.status) == ("import", protocol, "motor", "complete")
        a = r.signal_attrs("tacho_v")
        assert a["units"] == "V" and a["sample_rate_hz"] == pytest.approx(k.fs, rel=1e-7)
        assert a["rpm_per_volt"] == RPM_PER_VOLT
        # text files hold 6 decimals of a volt
        assert np.allclose(r.signal("tacho_v"), k.volts, rtol=0, atol=6e-7)
        assert r.parameters["pressure_bar"] in (7.0, 8.0) and r.parameters["version"] == 1
        src_prov = r.provenance["source"]
        assert src_prov == {"file": str(src.resolve()), "size": src.stat().st_size,
                            "sha256": hashlib.sha256(src.read_bytes()).hexdigest(),
                            "channel": src_prov["channel"], "units": "V"}
        assert r.events == []
    fa = analyze_path(path)
    check_figures(fa.metrics, k)
    assert fa.detected   # every instant came from the signal
    assert all(v is not None for v in fa.detected.values())


def test_tdms_in_rpm_is_stored_in_volts(tmp_path):
    pytest.importorskip("nptdms")
    k = running(t_end=1.5)
    src = lf.write_tdms(tmp_path / "r.tdms", k, units="rpm")
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path, "--rpm-per-volt", "700"])
    assert res.exit_code == 0, res.output
    with RunFile(tmp_path / "p7a15sp86v1.h5") as r:
        assert r.signal_attrs("tacho_v")["rpm_per_volt"] == 700.0
        assert np.allclose(r.signal("tacho_v"), k.speed_rpm / 700.0, rtol=1e-6)
        assert r.provenance["source"]["units"] == "rpm"


def _one_line_exit_2(res, *needles):
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error:")]
    assert len(errors) == 1 and "Traceback" not in res.output, res.output
    for n in needles:
        assert n in errors[0], errors[0]
    return errors[0]


def test_several_channels_are_listed_and_one_is_chosen(tmp_path):
    pytest.importorskip("nptdms")
    k = running(t_end=1.5)
    src = lf.write_tdms(tmp_path / "two.tdms", k, second_channel=True)
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path]),
                     "2 channels", "--channel", "Tacho/ai0", "Tacho/ai1")
    assert not list(tmp_path.glob("*.h5"))
    res = _import([src, "--name", "p7a15sp86", "--out", tmp_path, "--channel", "ai1"])
    assert res.exit_code == 0, res.output
    with RunFile(tmp_path / "p7a15sp86v1.h5") as r:
        assert r.provenance["source"]["channel"] == "Tacho/ai1" and not r.signal("tacho_v").any()


def test_no_rate_asks_for_it(tmp_path):
    src = lf.write_csv(tmp_path / "v.csv", running(t_end=1.0), with_time=False)
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path]), "--rate")
    pytest.importorskip("nptdms")
    src = lf.write_tdms(tmp_path / "n.tdms", running(t_end=1.0), rate_property=False)
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path]), "--rate")


def _truncate(path, fraction):
    data = path.read_bytes()
    path.write_bytes(data[:int(len(data) * fraction)])
    return path


def _damaged_files(tmp_path):
    k = running(t_end=1.0)
    out = {
        "lvm cut in the data": _truncate(lf.write_lvm(tmp_path / "a.lvm", k), 0.5),
        "lvm cut in the header": _truncate(lf.write_lvm(tmp_path / "b.lvm", k), 0.0015),
        "mat5 cut": _truncate(lf.write_mat5(tmp_path / "c.mat", k), 0.5),
        "mat73 cut": _truncate(lf.write_mat73(tmp_path / "d.mat", k), 0.5),
        "csv cut": _truncate(lf.write_csv(tmp_path / "e.csv", k), 0.5),
        "elf as tdms": tmp_path / "f.tdms", "elf as mat": tmp_path / "f.mat",
        "elf as csv": tmp_path / "f.csv", "elf as lvm": tmp_path / "f.lvm",
        "words csv": tmp_path / "w.csv", "unknown suffix": tmp_path / "x.wav",
        "missing": tmp_path / "none.csv",
    }
    elf = Path(sys.executable).resolve().read_bytes()[:4096]
    for key in ("elf as tdms", "elf as mat", "elf as csv", "elf as lvm", "unknown suffix"):
        out[key].write_bytes(elf)
    out["words csv"].write_text("time,tacho\nfast,slow\n")
    try:
        import nptdms  # noqa: F401
        out["tdms cut in the data"] = _truncate(lf.write_tdms(tmp_path / "g.tdms", k), 0.7)
        out["tdms cut in the metadata"] = _truncate(lf.write_tdms(tmp_path / "h.tdms", k), 0.0003)
    except ImportError:
        pass
    return out


def test_truncated_or_foreign_files_are_one_line_exit_2(tmp_path):
    for label, path in _damaged_files(tmp_path).items():
        res = _import([path, "--name", "p7a15sp86", "--out", tmp_path / "runs"])
        line = _one_line_exit_2(res)
        assert str(path.name) in line, (label, line)
        assert not list((tmp_path / "runs").glob("*.h5")) if (tmp_path / "runs").exists() else True, label


def test_a_truncated_tdms_is_refused_as_truncated(tmp_path):
    pytest.importorskip("nptdms")
    src = _truncate(lf.write_tdms(tmp_path / "g.tdms", running(t_end=1.0)), 0.7)
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path]), "truncated")


def test_without_nptdms_the_command_names_the_extra(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "nptdms", None)   # import nptdms raises ImportError
    src = tmp_path / "r.tdms"
    src.write_bytes(b"TDSm")
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--out", tmp_path]), 'pip install "pamrig[legacy]"')


def test_the_core_never_imports_nptdms(tmp_path):
    assert "nptdms" not in modules_after_import("pamrig.cli, pamrig.importers, pamrig.export, pamrig.analyze, "
                                                "pamrig.report", tmp_path)


def test_bad_names_and_options(tmp_path):
    src = lf.write_csv(tmp_path / "r.csv", running(t_end=1.0))
    _one_line_exit_2(_import([src, "--name", "p9a15sp86", "--out", tmp_path]), "p9a15sp86")
    _one_line_exit_2(_import([src, "--name", "arm-step20", "--out", tmp_path]), "arm")
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--rate", "-5", "--out", tmp_path]), "--rate")
    _one_line_exit_2(_import([src, "--name", "p7a15sp86", "--channel", "ai7", "--out", tmp_path]), "ai7")
    assert _import([src, "--name", "p7a15sp86v4", "--out", tmp_path]).exit_code == 0
    _one_line_exit_2(_import([src, "--name", "p7a15sp86v4", "--out", tmp_path]), "never overwritten")


# ------------------------------------------------------------------ export
@pytest.fixture
def run_file(tmp_path):
    k = running(t_end=2.0)
    return write_run(tmp_path / "p7a15sp86v1.h5", k, "running",
                     [(0.3, "start", "optocoupler supply on"), (1.5, "switch_off", "supply off")]), k


@pytest.mark.parametrize("to, version", [("mat", "5"), ("mat", "7.3"), ("csv", None)])
def test_export_then_import_gives_the_same_samples(run_file, tmp_path, monkeypatch, to, version):
    path, k = run_file
    monkeypatch.setattr(export_mod, "CHUNK", 7000)      # several chunks
    monkeypatch.setattr(importers, "CHUNK", 5000)
    args = ["export", path, "--to", to, "--out", tmp_path / f"x.{to}"] + (["--mat-version", version] if version else [])
    res = CliRunner().invoke(main, list(map(str, args)))
    assert res.exit_code == 0, res.output
    channel = ["--channel", "signals.tacho_v"] if to == "mat" else []
    res = _import([tmp_path / f"x.{to}", "--name", "p7a15sp86", "--out", tmp_path / "back", *channel])
    assert res.exit_code == 0, res.output
    with RunFile(path) as a, RunFile(tmp_path / "back" / "p7a15sp86v1.h5") as b:
        assert np.array_equal(a.signal("tacho_v"), b.signal("tacho_v"))
        assert b.sample_rate("tacho_v") == pytest.approx(a.sample_rate("tacho_v"), rel=1e-9 if to == "mat" else 1e-6)
        assert b.signal_attrs("tacho_v")["rpm_per_volt"] == a.signal_attrs("tacho_v")["rpm_per_volt"]


def test_mat5_export_loads_as_matlab_would(run_file, tmp_path):
    from scipy.io import loadmat
    path, k = run_file
    out = tmp_path / "x.mat"
    res = CliRunner().invoke(main, ["export", str(path), "--to", "mat", "--out", str(out)])
    assert res.exit_code == 0 and "format 5" in res.output, res.output
    m = loadmat(out, squeeze_me=False, struct_as_record=True)
    tacho = m["signals"]["tacho_v"][0, 0]
    data = tacho["data"][0, 0]
    assert data.shape == (len(k.volts), 1) and data.dtype == np.float32
    assert np.array_equal(data[:, 0], k.volts)
    assert tacho["sample_rate_hz"][0, 0][0, 0] == k.fs and tacho["units"][0, 0][0] == "V"
    assert tacho["rpm_per_volt"][0, 0][0, 0] == RPM_PER_VOLT
    ev = m["events"][0, 0]
    assert list(ev["t_s"][:, 0]) == [0.3, 1.5]
    assert [s.rstrip() for s in ev["kind"]] == ["start", "switch_off"]
    assert m["run"]["name"][0, 0][0] == "p7a15sp86v1" and m["run"]["protocol"][0, 0][0] == "running"


def test_mat73_export_has_matlabs_layout(run_file, tmp_path):
    path, k = run_file
    out = tmp_path / "x.mat"
    res = CliRunner().invoke(main, ["export", str(path), "--to", "mat", "--mat-version", "7.3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:19] == b"MATLAB 7.3 MAT-file"
    with h5py.File(out, "r") as f:
        assert f.userblock_size == 512
        g = f["signals/tacho_v"]
        assert g.attrs["MATLAB_class"] == b"struct" and f["signals"].attrs["MATLAB_class"] == b"struct"
        assert g["data"].shape == (1, len(k.volts)) and g["data"].attrs["MATLAB_class"] == b"single"
        assert np.array_equal(g["data"][0], k.volts)
        units = "".join(chr(c) for c in g["units"][:, 0])
        assert units == "V" and g["units"].attrs["MATLAB_class"] == b"char"
        kinds = f["events/kind"][...].T
        assert ["".join(map(chr, row)).rstrip() for row in kinds] == ["start", "switch_off"]
        assert sorted(b"".join(x).decode() for x in g.attrs["MATLAB_fields"]) == sorted(g.keys())


def test_csv_export_files(run_file, tmp_path):
    path, k = run_file
    out = tmp_path / "x.csv"
    res = CliRunner().invoke(main, ["export", str(path), "--to", "csv", "--out", str(out)])
    assert res.exit_code == 0, res.output
    lines = out.read_text().splitlines()
    assert lines[0] == "time_s,tacho_v [V]" and len(lines) == len(k.volts) + 1
    t, v = map(float, lines[2].split(","))
    assert t == pytest.approx(1 / k.fs) and np.float32(v) == k.volts[1]
    ev = (tmp_path / "x_events.csv").read_text().splitlines()
    assert ev == ["t_s,kind,detail", "0.300000000,start,optocoupler supply on", "1.500000000,switch_off,supply off"]
    # never overwritten
    res = CliRunner().invoke(main, ["export", str(path), "--to", "csv", "--out", str(out)])
    _one_line_exit_2(res, "exists")


def test_export_of_a_foreign_file_is_one_line(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    _one_line_exit_2(CliRunner().invoke(main, ["export", str(bad), "--to", "mat"]), "bad.h5")


# ------------------------------------------------------------------ a data row that is not numbers
def _column_csv(path, rows, bad_line=None, bad="abc"):
    """A one-column CSV of ``rows`` volts; ``bad`` in place of the row on line ``bad_line``."""
    lines = [f"{0.5 * np.sin(i / 40):.6f}" for i in range(rows)]
    if bad_line is not None:
        lines[bad_line - 1] = bad
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("bad, says", [("abc", "not a row of numbers: 'abc'"), ("1.5abc", "not a row of numbers"),
                                       ("", "is empty"), ("nan", "sample 5000: nan V is not a reading"),
                                       ("NaN", "sample 5000: nan V is not a reading"),
                                       ("inf", "sample 5000: inf V is not a reading")])
def test_a_csv_row_that_is_not_a_number_is_refused_naming_its_line(tmp_path, bad, says):
    """Left out, the row would shift every later sample by one sample period."""
    src = _column_csv(tmp_path / "long_bad.csv", 9400, bad_line=5000, bad=bad)
    res = _import([src, "--name", "p7a20", "--rate", "47000", "--out", tmp_path / "imp"])
    line = _one_line_exit_2(res, "long_bad.csv", says, "allowed")
    assert re.search(r"\bline 5000\b", line), line
    assert not (tmp_path / "imp").exists()


#: a bad row within the rows read to find the time column, and after them (a row short of a
#: column among the first rows makes them rows of another delimiter: refused at the first)
@pytest.mark.parametrize("row, at", [("0.100000,abc", (4, 3000)), ("nan,0.1", (4, 3000)),
                                     ("0.100000,inf", (4, 3000)), ("", (4, 3000)), ("0.100000", (3000,))])
def test_a_csv_row_with_a_time_column_that_is_not_numbers_is_refused(tmp_path, row, at):
    k = running(t_end=1.0)
    src = lf.write_csv(tmp_path / "t.csv", k)
    lines = src.read_text().splitlines()
    for n in at:
        bad = lines[:n - 1] + [row] + lines[n:]
        src.write_text("\n".join(bad) + "\n")
        res = _import([src, "--name", "p7a15sp86", "--out", tmp_path / "runs"])
        line = _one_line_exit_2(res, "t.csv", "allowed")
        assert re.search(rf"\bline {n}\b", line), line
        assert not (tmp_path / "runs").exists()


def test_a_short_csv_with_a_word_is_one_line_and_exit_2(tmp_path):
    (tmp_path / "bad.csv").write_text("1\n2\nabc\n")
    res = run_pamrig(["import", "bad.csv", "--name", "p7a20", "--rate", "1000"], tmp_path)
    assert res.returncode == 2 and "Traceback" not in res.stderr, res.stderr
    assert res.stderr.splitlines() == [res.stderr.strip()] and "line 3" in res.stderr, res.stderr
    assert not (tmp_path / "runs").exists()


def _lvm_segments(path, k, parts, bad_row=None):
    """``k`` as an LVM file of several segments, each with its own header; ``bad_row``:
    (index of a sample, the text that replaces its row)."""
    t = np.arange(len(k.volts)) / k.fs
    rows = [f"{a:.6f}\t{b:.6f}" for a, b in zip(t, k.volts.astype(float))]
    if bad_row is not None:
        rows[bad_row[0]] = bad_row[1]
    head = lf.write_lvm(path, k).read_text().split("\nChannels")[0].splitlines()
    bounds = np.linspace(0, len(rows), parts + 1).astype(int)
    lines = list(head)
    for a, b in zip(bounds[:-1], bounds[1:]):
        lines += ["", "Channels\t1\t", f"Samples\t{b - a}\t", "Y_Unit_Label\tVolts\t",
                  f"Delta_X\t{1.0 / k.fs:.16E}\t", "***End_of_Header***", "X_Value\tTacho\tComment"]
        lines += rows[a:b]
    path.write_text("\n".join(lines) + "\n", encoding="latin-1")
    return path, len(head) + 8   # the line of the first sample


def test_lvm_segment_headers_are_skipped_but_a_word_in_the_data_is_refused(tmp_path):
    k = running(t_end=1.0)
    src, _ = _lvm_segments(tmp_path / "three.lvm", k, 3)
    assert _import([src, "--name", "p7a15sp86", "--out", tmp_path / "runs"]).exit_code == 0
    with RunFile(tmp_path / "runs" / "p7a15sp86v1.h5") as r:
        assert np.allclose(r.signal("tacho_v"), k.volts, rtol=0, atol=6e-7)
    n = len(k.volts)
    for i, text in [(100, "abc"), (n // 2, "NaN\tNaN"), (n - 10, "0.5\tnan"), (n - 1, "x")]:
        src, first = _lvm_segments(tmp_path / "bad.lvm", k, 2, bad_row=(i, text))
        line = first + i + (7 if i >= n // 2 else 0)   # the second segment's blank line and header
        res = _import([src, "--name", "p7a15sp86", "--out", tmp_path / "bad"])
        assert re.search(rf"\bline {line}\b", _one_line_exit_2(res, "bad.lvm", "allowed")), (i, text)
        assert not (tmp_path / "bad").exists()


# ------------------------------------------------------------------ export: what is refused before anything is written
#: --to and --mat-version of each way of writing a run
WRITERS = {"csv": ["--to", "csv"], "mat5": ["--to", "mat", "--mat-version", "5"],
           "mat73": ["--to", "mat", "--mat-version", "7.3"]}


def _export(args):
    return CliRunner().invoke(main, ["export", *map(str, args)])


def _files_under(folder):
    return sorted(p.relative_to(folder).as_posix() for p in Path(folder).rglob("*"))


@pytest.mark.parametrize("writer", WRITERS)
def test_export_into_a_folder_that_does_not_exist_is_one_line(run_file, tmp_path, writer):
    path, _ = run_file
    (tmp_path / "afile").write_text("a file, not a folder")
    before = _files_under(tmp_path)
    ext = WRITERS[writer][1]
    for out, needle in [(tmp_path / "none" / f"x.{ext}", "does not exist"),
                        (tmp_path / "afile" / f"x.{ext}", "not a folder"),
                        (f"{tmp_path}/none/deeper/", "does not exist"),
                        (f"{tmp_path}/afile/", "not a folder")]:
        _one_line_exit_2(_export([path, *WRITERS[writer], "--out", out]), "--out", needle)
        assert _files_under(tmp_path) == before, out


@pytest.mark.skipif(not Path("/proc/self").is_dir(), reason="a folder no file can be made in: Linux's /proc")
@pytest.mark.parametrize("writer", WRITERS)
def test_export_into_a_folder_that_takes_no_files_is_one_line(run_file, writer):
    path, _ = run_file
    ext = WRITERS[writer][1]
    _one_line_exit_2(_export([path, *WRITERS[writer], "--out", f"/proc/x.{ext}"]), f"/proc/x.{ext}")
    assert not Path(f"/proc/x.{ext}").exists()


def _sim_run(path, k):
    from pamrig.runfile import RunWriter, SignalSpec
    w = RunWriter(path, name=k.name, protocol="running", rig="motor", backend="sim", parameters={}, config={},
                  signals=[SignalSpec("tacho_v", "V", k.fs, attrs=(("rpm_per_volt", RPM_PER_VOLT),))],
                  sim_signals=[SignalSpec("speed_rad_s", "rad/s", k.fs)])
    w.append_block(k.volts[None, :], {"speed_rad_s": k.volts * RPM_PER_VOLT * np.pi / 30})
    w.close("complete")
    return path


@pytest.mark.parametrize("args, needles", [
    (["--to", "csv", "--mat-version", "7.3"], ["--mat-version", "--to mat"]),
    (["--to", "mat", "--with-sim"], ["--with-sim", "--to csv"]),   # a .mat holds the true states anyway
    (["--to", "mat", "--out", "e6.csv"], ["e6.csv", ".mat"]),
    (["--to", "csv", "--out", "e6.mat"], ["e6.mat", ".csv"]),
    (["--to", "csv", "--out", "e6"], ["e6", ".csv"]),
])
def test_export_options_that_do_not_apply_are_refused(run_file, tmp_path, monkeypatch, args, needles):
    path, _ = run_file
    (tmp_path / "out").mkdir()
    monkeypatch.chdir(tmp_path / "out")
    _one_line_exit_2(_export([path, *args]), *needles)
    assert _files_under(tmp_path) == ["out", path.name]   # nothing written, beside the run file either


def test_with_sim_is_for_a_run_with_simulated_states(run_file, tmp_path):
    path, _ = run_file
    _one_line_exit_2(_export([path, "--to", "csv", "--with-sim", "--out", tmp_path / "e.csv"]),
                     "--with-sim", "simulated")
    assert not list(tmp_path.glob("e*.csv"))
    sim = _sim_run(tmp_path / "sim.h5", running(t_end=0.5))
    assert _export([sim, "--to", "csv", "--with-sim", "--out", tmp_path / "s.csv"]).exit_code == 0
    assert (tmp_path / "s.csv").read_text().split("\n", 1)[0] == "time_s,tacho_v [V],sim_speed_rad_s [rad/s]"


@pytest.mark.parametrize("writer", WRITERS)
def test_export_of_a_damaged_file_makes_no_folder(run_file, tmp_path, writer):
    path, _ = run_file
    bad = tmp_path / "cut.h5"
    bad.write_bytes(path.read_bytes()[:20000])
    _one_line_exit_2(_export([bad, *WRITERS[writer], "--out", f"{tmp_path}/tables/"]), "cut.h5")
    assert not (tmp_path / "tables").exists()


@pytest.mark.parametrize("writer", WRITERS)
def test_an_export_that_fails_half_way_leaves_none_of_its_files(run_file, tmp_path, writer):
    """An event's time is checked when the events are read (CSV: after the signals are written)."""
    path, _ = run_file
    with h5py.File(path, "r+") as f:
        f["events"][0] = (np.nan, b"start", b"x")
    _one_line_exit_2(_export([path, *WRITERS[writer], "--out", f"{tmp_path}/tables/"]), "not a number")
    assert not (tmp_path / "tables").exists()


def test_an_imported_run_says_why_it_has_no_air_use(tmp_path):
    """A recording with no simulated plant cannot be analysed from one: the reason says what
    is missing, not to analyze with --source sim (which refuses such a file)."""
    src = lf.write_csv(tmp_path / "r.csv", running(t_end=3.0))
    assert _import([src, "--name", "p7a15sp86", "--out", tmp_path]).exit_code == 0
    why = analyze_path(tmp_path / "p7a15sp86v1.h5").reasons["air_per_rev_nl"]
    assert "which this recording does not hold" in why and "--source sim" not in why, why


@pytest.mark.parametrize("delimiter", [";", "\t"])
def test_a_csv_with_a_decimal_comma_keeps_its_values(tmp_path, delimiter):
    """Semicolons or tabs between the columns, a comma in each number (as a German Excel writes)."""
    t = np.arange(2000) / 1000.0
    volts = 0.5 + 0.25 * np.sin(t)
    text = f"time [s]{delimiter}tacho [V]\n" + "".join(f"{a:.4f}{delimiter}{b:.6f}\n".replace(".", ",")
                                                        for a, b in zip(t, volts))
    src = tmp_path / "comma.csv"
    src.write_text(text)
    res = _import([src, "--name", "p7a20", "--out", tmp_path])
    assert res.exit_code == 0, res.output
    with RunFile(tmp_path / "p7a20v1.h5") as r:
        assert r.signal("tacho_v") == pytest.approx(volts, abs=1e-6)
        assert r.sample_rate("tacho_v") == pytest.approx(1000.0)


@pytest.mark.timeout(60)
def test_import_of_a_named_pipe_is_one_line_not_a_hang(tmp_path):
    import os

    fifo = tmp_path / "live.csv"
    os.mkfifo(fifo)
    res = run_pamrig(["import", "live.csv", "--name", "p7a20", "--rate", "1000", "--out", "o"], tmp_path, timeout=30)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "live.csv: is a named pipe (FIFO), not a regular file" in lines[0], lines
    assert not (tmp_path / "o").exists()
