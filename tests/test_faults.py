"""Damaged, foreign and hostile files: one line each, never a hang, a traceback or a wrong figure."""

import json
import time

import pytest
from click.testing import CliRunner

from pamrig.cli import main

from .conftest import run_pamrig
from .corpus import base_file, corpus

FIGURES = ("omega0_rpm", "ripple_rpm", "non_uniformity", "cycles_to_500rpm", "speed_rpm_at_0p16s",
           "runout_theta", "runout_frequency_hz")


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    return corpus(tmp_path_factory.mktemp("corpus"), n_truncations=20, n_flips=20)


def _same(a: dict, b: dict, rel: float = 1e-6) -> bool:
    return all((a[k] is None and b[k] is None) or (a[k] is not None and b[k] is not None
                                                    and abs(a[k] - b[k]) <= rel * max(1.0, abs(b[k])))
               for k in FIGURES)


@pytest.mark.timeout(120)
def test_analyze_goes_through_every_damaged_file(damaged, tmp_path):
    base, files = damaged
    args = ["analyze", "--json", str(base)] + [str(p) for _, p, _ in files] + [str(base)]
    t0 = time.monotonic()
    res = run_pamrig(args, tmp_path, timeout=100)
    assert time.monotonic() - t0 < 100
    assert "Traceback" not in res.stderr, res.stderr[-2000:]
    assert res.returncode == 1
    out = [json.loads(line) for line in res.stdout.splitlines()]
    errors = res.stderr.splitlines()
    # every file is either one JSON line or one error line, in order; the base file at both ends
    assert len(out) + len(errors) == len(files) + 2
    assert _same(out[0], out[-1]) and out[0]["omega0_rpm"] > 800
    refused = {line.split(": ", 2)[1] for line in errors}
    assert all(line.startswith("Error: ") for line in errors)
    by_name = {}
    it = iter(out[1:-1])
    for label, p, kind in files:
        if str(p) in refused:
            assert kind not in ("same", "close"), f"{label}: refused, but pamrig must read it"
            continue
        got = next(it)
        by_name[label] = got
        assert kind != "refuse", f"{label}: read, but it must be refused: {got}"
        if kind in ("same", "close"):
            assert _same(got, out[0], 1e-6 if kind == "same" else 0.02), \
                f"{label}: figures differ from the undamaged file's: {got}"
        for key in FIGURES:   # a figure that is missing says why
            if got[key] is None:
                assert got["reasons"].get(key), f"{label}: {key} is null without a reason"
    assert "tacho-int32-mV" in by_name and "tacho-float-mV" in by_name


@pytest.mark.timeout(120)
def test_report_of_damaged_files_is_one_line_each(damaged, tmp_path):
    base, files = damaged
    runner = CliRunner()
    for label, p, kind in files[:: 3]:
        res = runner.invoke(main, ["report", str(p), "-o", str(tmp_path / "r.html")])
        assert res.exception is None or isinstance(res.exception, SystemExit), (label, res.exception)
        assert "Traceback" not in res.output
        if res.exit_code:
            assert res.exit_code == 1 and len(res.output.strip().splitlines()) == 1, (label, res.output)
        else:
            assert kind != "refuse", label


@pytest.mark.timeout(120)
def test_campaign_report_lists_damaged_files_and_keeps_the_rest(damaged, tmp_path):
    base, files = damaged
    folder = tmp_path / "c"
    folder.mkdir()
    base_file(folder / "p7a15sp86v1.h5")
    for label, p, kind in files[:12] + files[-5:]:
        (folder / p.name).write_bytes(p.read_bytes())
    res = CliRunner().invoke(main, ["report", str(folder)])
    assert res.exit_code == 1, res.output
    html = (folder / "report.html").read_text()
    assert "p7a15sp86v1" in html and "Files not read" in html
    assert "<script>" not in html


def test_missing_and_foreign_files_do_not_stop_the_others(tmp_path):
    good = base_file(tmp_path / "good.h5")
    (tmp_path / "text.h5").write_text("hello")
    res = run_pamrig(["analyze", "missing.h5", "text.h5", str(good)], tmp_path, timeout=60)
    assert res.returncode == 1
    assert res.stderr.splitlines() == ["Error: missing.h5: no such file",
                                       "Error: text.h5: not a pamrig run file (not an HDF5 file)"]
    assert "omega0_rpm" in res.stdout


def test_truncated_file_is_refused_quickly_not_hung(tmp_path):
    good = base_file(tmp_path / "good.h5")
    data = good.read_bytes()
    for n in (1024, 3000):
        p = tmp_path / f"cut{n}.h5"
        p.write_bytes(data[:n])
        t0 = time.monotonic()
        res = run_pamrig(["analyze", str(p)], tmp_path, timeout=30)
        assert time.monotonic() - t0 < 10
        assert res.returncode == 1
        assert res.stderr.strip() == f"Error: {p}: damaged run file (truncated: {n} bytes of the {len(data)} the file declares)"


def test_zero_sample_run_has_reasons_not_a_traceback(tmp_path):
    p = base_file(tmp_path / "p7a15sp86v1.h5", n_samples=0)
    res = run_pamrig(["analyze", "--json", str(p)], tmp_path, timeout=60)
    assert res.returncode == 0, res.stderr
    obj = json.loads(res.stdout)
    assert obj["omega0_rpm"] is None and "sample" in obj["reasons"]["omega0_rpm"]
    res = run_pamrig(["analyze", str(p)], tmp_path, timeout=60)
    assert "omega0_rpm" in res.stdout and "n/a:" in res.stdout


def test_second_handle_refresh_does_not_corrupt_reads(tmp_path):
    """HDF5 reads every chunk as the first one after a second SWMR handle is refreshed:
    the reader keeps one handle per dataset, so analysis and report see the true samples."""
    import h5py
    from pamrig.runfile import RunFile
    p = base_file(tmp_path / "x.h5")
    with h5py.File(p, "r") as f:
        truth = f["signals/tacho_v"][...]
    with RunFile(p) as r:
        r.dataset("tacho_v")
        r.signal_attrs("tacho_v")
        r.n_samples()
        assert (r.signal("tacho_v") == truth).all()


@pytest.mark.timeout(60)
def test_probe_kills_an_open_that_hangs(tmp_path):
    """Without bounded read attempts, opening a truncated file blocks inside HDF5: the
    forked probe gives up at its deadline and says so in one line."""
    from pamrig.validate import RunFileError, probe
    good = base_file(tmp_path / "good.h5")
    cut = tmp_path / "cut.h5"
    cut.write_bytes(good.read_bytes()[:1024])
    probe(good, deadline_s=20)   # a sound file passes
    t0 = time.monotonic()
    with pytest.raises(RunFileError, match="no answer"):
        probe(cut, deadline_s=2)
    assert time.monotonic() - t0 < 10
