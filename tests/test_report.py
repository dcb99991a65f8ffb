"""Reports: one run, a campaign, and no markup injected from a file."""

import csv
import json
import re

import h5py
import pytest
from click.testing import CliRunner

from pamrig.cli import main

# the lab set's motor settles within about 2-3 s at 5-8 bar
SHORT = ["--rest-s", "0.1", "--max-accel-s", "4", "--steady-s", "1", "--runout-s", "1.5"]


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    d = tmp_path_factory.mktemp("campaign")
    for name in ("p6a05sp71", "p8a05sp71", "p6a05sp100", "p8a05sp100"):
        assert CliRunner().invoke(main, ["run", name, "--out", str(d), "--seed", "1", *SHORT]).exit_code == 0
    for name in ("p6a20", "p8a20"):
        assert CliRunner().invoke(main, ["run", name, "--out", str(d), "--seed", "1"]).exit_code == 0
    return d


def test_file_report_has_plots_figures_and_parameters(campaign):
    res = CliRunner().invoke(main, ["report", str(campaign / "p8a05sp71v1.h5")])
    assert res.exit_code == 0, res.output
    page = (campaign / "p8a05sp71v1.html").read_text()
    assert len(re.findall(r'<img alt="" src="data:image/png;base64,', page)) >= 5
    for text in ("omega0 [rpm]", "Steady state", "Inside the simulated rig", "Run-out", "switch_off",
                 "pressure_bar", "complete"):
        assert text in page
    res = CliRunner().invoke(main, ["report", str(campaign / "p8a20v1.h5"), "-o", str(campaign / "v.html")])
    page = (campaign / "v.html").read_text()
    assert "Ring-down" in page and "harmonic peaks" in page


def test_campaign_report_and_csv(campaign):
    res = CliRunner().invoke(main, ["report", str(campaign)])
    assert res.exit_code == 0, res.output
    page = (campaign / "report.html").read_text()
    assert "running tests" in page and "vibration tests" in page
    rows = list(csv.reader((campaign / "report_running.csv").read_text().splitlines()))
    assert rows[0] == ["figure", "p6a05sp71v1", "p6a05sp100v1", "p8a05sp71v1", "p8a05sp100v1"]
    omega = next(r for r in rows if r[0] == "omega0_rpm")
    assert all(float(x) > 200 for x in omega[1:])
    vib = list(csv.reader((campaign / "report_vibration.csv").read_text().splitlines()))
    f = next(r for r in vib if r[0] == "frequency_hz")
    assert float(f[1]) < float(f[2])     # rises with pressure


def test_strings_from_a_file_are_escaped(campaign, tmp_path):
    src = campaign / "p6a20v1.h5"
    evil = tmp_path / "p6a20v9.h5"
    evil.write_bytes(src.read_bytes())
    payload = "<script>alert(1)</script>"
    with h5py.File(evil, "r+") as f:
        f.attrs["name"] = payload
        f.attrs["parameters"] = json.dumps({"pressure_bar": 6, "note": payload})
        ev = f["events"]
        row = ev[0]
        row["detail"] = payload.encode()
        ev[0] = row
    res = CliRunner().invoke(main, ["report", str(evil)])
    assert res.exit_code == 0, res.output
    page = evil.with_suffix(".html").read_text()
    assert "<script>" not in page
    assert "&lt;script&gt;" in page


def test_report_of_a_non_run_file_is_one_line(tmp_path):
    bad = tmp_path / "x.h5"
    bad.write_text("nope")
    res = CliRunner().invoke(main, ["report", str(bad)])
    assert res.exit_code == 1 and "not an HDF5 file" in res.output and "Traceback" not in res.output
