"""A campaign's plot and tables tell its runs apart: one line per combination of every
setting but the x axis, labelled by the settings that differ; repeats on one line."""

import csv

import numpy as np
import pytest
from click.testing import CliRunner

from pamrig.analyze import FileAnalysis
from pamrig.campaign import (
    Line,
    campaign_lines,
    differing,
    name_parameter_sets,
    setting_keys,
)
from pamrig.cli import main
from pamrig.kinds import get
from pamrig.report import _read_campaign

SHORT = ["--rest-s", "0.1", "--max-accel-s", "5", "--steady-s", "1", "--runout-s", "1.5"]
RUNNING, VIBRATION = get("running"), get("vibration")


def _run(folder, name, *extra):
    res = CliRunner().invoke(main, ["run", name, "--out", str(folder), *extra])
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="module")
def mixed(tmp_path_factory):
    """Two half-disc settings at 7 bar (the lab set, seed 1); p7a05sp57 again with the prior
    set (v2); p7a2sp57 again with seed 2 (v2, a repeat); a vibration test at two
    displacements and two pressures."""
    d = tmp_path_factory.mktemp("mixed")
    for name in ("p7a05sp57", "p7a05sp86", "p7a20sp57", "p7a20sp86"):
        _run(d, name, "--seed", "1", *SHORT)
    _run(d, "p7a05sp57", "--seed", "1", "--params", "prior", *SHORT)
    _run(d, "p7a20sp57", "--seed", "2", *SHORT)
    for name in ("p6a20", "p8a20", "p6a40", "p8a40"):
        _run(d, name, "--seed", "1")
    return d


def _names(line: Line) -> list[str]:
    return [fa.name for fa, _ in line.runs]


def test_two_half_disc_settings_are_two_lines_named_by_the_setting(mixed):
    rows = [r for r in _read_campaign(mixed)[0]["running"] if r[0].name.endswith("v1")]
    lines = campaign_lines(rows, RUNNING, "spindle_pct")
    assert [line.label for line in lines] == ["a05", "a2"]   # 7 bar and the lab set are the same in every run
    assert [_names(line) for line in lines] == [["p7a05sp57v1", "p7a05sp86v1"], ["p7a2sp57v1", "p7a2sp86v1"]]
    for line in lines:
        xs, ys = line.means("spindle_pct", "omega0_rpm")
        assert list(xs) == [57, 86]
        assert list(ys) == [fa.metrics["omega0_rpm"] for fa, _ in line.runs]


def test_another_parameter_set_is_its_own_line_and_a_repeat_is_on_its_settings_line(mixed):
    rows = _read_campaign(mixed)[0]["running"]
    lines = {line.label: line for line in campaign_lines(rows, RUNNING, "spindle_pct")}
    assert sorted(lines) == ["a05, lab", "a05, prior", "a2, lab"]
    assert _names(lines["a05, prior"]) == ["p7a05sp57v2"]
    repeat = lines["a2, lab"]
    assert sorted(_names(repeat)) == ["p7a2sp57v1", "p7a2sp57v2", "p7a2sp86v1"]
    xs, _ = repeat.points("spindle_pct", "omega0_rpm")
    assert list(xs) == [57, 57, 86]                  # two markers at one x, not a vertical line
    at57 = [fa.metrics["omega0_rpm"] for fa, _ in repeat.runs if fa.name.startswith("p7a2sp57")]
    mx, my = repeat.means("spindle_pct", "omega0_rpm")
    assert list(mx) == [57, 86] and my[0] == pytest.approx(sum(at57) / 2)


def test_vibration_tests_are_one_line_per_displacement_against_the_pressure(mixed):
    rows = _read_campaign(mixed)[0]["vibration"]
    lines = campaign_lines(rows, VIBRATION, "pressure_bar")
    assert [line.label for line in lines] == ["a20", "a40"]
    assert [list(line.points("pressure_bar", "frequency_hz")[0]) for line in lines] == [[6, 8], [6, 8]]


def test_the_tables_name_the_settings_that_differ(mixed, tmp_path):
    out = tmp_path / "c.html"
    res = CliRunner().invoke(main, ["report", str(mixed), "-o", str(out)])
    assert res.exit_code == 0, res.output
    rows = {r[0]: r[1:] for r in csv.reader((tmp_path / "c_running.csv").read_text().splitlines())}
    assert rows["figure"] == ["p7a05sp57v1", "p7a05sp57v2", "p7a05sp86v1", "p7a2sp57v1", "p7a2sp57v2", "p7a2sp86v1"]
    assert rows["parameter_set"] == ["lab", "prior", "lab", "lab", "lab", "lab"]
    assert [float(x) for x in rows["setting"]] == [0.5, 0.5, 0.5, 2, 2, 2]
    assert rows["seed"] == ["1", "1", "1", "1", "2", "1"]
    assert "pressure_bar" not in rows and "rest_s" not in rows     # the same in every run
    page = out.read_text()
    assert "<th class='l'>parameter_set</th>" in page
    assert "The same in every run: pressure_bar=7, rest_s=0.1" in page


# -- the grouping itself, on made-up rows
def _row(name: str, omega0: float | None, **settings) -> tuple[FileAnalysis, dict]:
    return FileAnalysis(name, "running", "complete", {"omega0_rpm": omega0}), settings


def test_a_line_goes_through_the_mean_of_the_runs_at_one_x():
    line = Line("a05", (_row("v1", 600.0, spindle_pct=57), _row("v2", 640.0, spindle_pct=57),
                        _row("v3", None, spindle_pct=57), _row("v1", None, spindle_pct=86),
                        _row("x", 1.0)))             # a run without an x is left out
    xs, ys = line.points("spindle_pct", "omega0_rpm")
    assert list(xs) == [57, 57, 57, 86] and np.isnan(ys).sum() == 2
    mx, my = line.means("spindle_pct", "omega0_rpm")
    assert list(mx) == [57, 86] and my[0] == 620.0 and np.isnan(my[1])


def test_only_the_settings_that_differ_label_a_line():
    base = {"pressure_bar": 7.0, "setting": 0.5, "rest_s": 0.2, "backend": "sim", "rig": "motor",
            "parameter_set": "lab"}
    rows = [_row("a", 1.0, **base, spindle_pct=57), _row("b", 2.0, **{**base, "pressure_bar": 6.0}, spindle_pct=57),
            _row("c", 3.0, **{**base, "rest_s": 0.5}, spindle_pct=86)]
    differ, shared = differing(rows, setting_keys(RUNNING, "spindle_pct"))
    assert differ == ["pressure_bar", "rest_s"] and shared["setting"] == 0.5 and "spindle_pct" not in shared
    assert [line.label for line in campaign_lines(rows, RUNNING, "spindle_pct")] == [
        "7 bar, rest_s=0.2", "6 bar, rest_s=0.2", "7 bar, rest_s=0.5"]
    one = campaign_lines(rows[:1], RUNNING, "spindle_pct")   # nothing differs: the name's settings
    assert [line.label for line in one] == ["7 bar, a05"]


def test_a_setting_only_some_runs_have_is_said_when_it_alone_tells_them_apart():
    rows = [_row("a", 1.0, spindle_pct=57, on_1_deg=30.0), _row("b", 1.0, spindle_pct=57)]
    assert [line.label for line in campaign_lines(rows, RUNNING, "spindle_pct")] == [
        "on_1_deg=30", "on_1_deg n/a"]


def test_one_set_name_of_two_value_sets_is_told_apart_by_its_hash():
    settings = [{"parameter_set": "mine", "parameter_set_sha256": "3f2a9c1" + "0" * 57},
                {"parameter_set": "mine", "parameter_set_sha256": "77d0e4b" + "0" * 57},
                {"parameter_set": "lab", "parameter_set_sha256": "ab" * 32}, {"parameter_set": None}]
    name_parameter_sets(settings)
    assert [s["parameter_set"] for s in settings] == ["mine 3f2a9c1", "mine 77d0e4b", "lab", None]


def test_a_label_from_a_file_is_drawn_as_text():
    """A parameter set named with dollar signs is not mathtext (which would fail to parse)."""
    from pamrig.report import campaign_plot

    rows = [_row(f"r{i}", 600.0 + i, spindle_pct=57 + i, parameter_set=s) for i, s in enumerate(("$x^$", "lab"))]
    for fa, _ in rows:
        fa.metrics["non_uniformity"] = 0.1
    html = campaign_plot(rows, RUNNING, "spindle_pct", ("omega0_rpm", "non_uniformity"), "x", ("a", "b"))
    assert html.startswith('<img alt="" src="data:image/png;base64,')
