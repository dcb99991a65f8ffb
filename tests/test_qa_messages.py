"""Messages a user meets at the edges of what pamrig does: one line, what is wrong and
what is allowed, exit 2, nothing written."""

import pytest
from click.testing import CliRunner

from pamrig.cli import main


@pytest.fixture(scope="module")
def two_valve_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("m2v")
    (d / "m2v.toml").write_text("[motor-2v]\n")
    res = CliRunner().invoke(main, ["run", "p7a15sp86", "--config", str(d / "m2v.toml"), "--out", str(d / "runs"),
                                    "--seed", "1", "--rest-s", "0.1", "--steady-s", "0.3", "--runout-s", "0.3"])
    assert res.exit_code == 0, res.output
    return d / "runs" / "p7a15sp86v1.h5"


def test_compare_refuses_a_run_of_another_rig_saying_what_it_twins(two_valve_run, tmp_path):
    """The twin is the crank motor's, 5/2 or two-valve (tests/test_twin_2v.py compares the
    latter); a file of another rig is one line naming the rigs it twins."""
    import shutil

    import h5py

    arm = tmp_path / "p7a15sp86v9.h5"
    shutil.copy(two_valve_run, arm)
    with h5py.File(arm, "r+") as f:
        f.attrs["rig"] = "arm"
    out = tmp_path / "cmp.html"
    res = CliRunner().invoke(main, ["compare", str(arm), "-o", str(out)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "a run on the rig 'arm'" in lines[0], lines
    assert "allowed: runs on the rigs 'motor' and 'motor-2v'" in lines[0]
    assert not out.exists()


def test_sweep_refuses_a_run_the_mounted_motor_cannot_do_before_any_run(tmp_path):
    (tmp_path / "motor.toml").write_text("[motor]\n")
    out = tmp_path / "campaign"
    res = CliRunner().invoke(main, ["sweep", "p7sp86n{400,600}", "--config", str(tmp_path / "motor.toml"),
                                    "--out", str(out)])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "runs on the motor-2v rig" in lines[0] and "wires the motor" in lines[0]
    assert not out.exists()                              # no report of nothing, no folder


def test_sweep_checks_the_fill_windows_on_the_rig_the_configuration_mounts(tmp_path):
    (tmp_path / "m2v.toml").write_text("[motor-2v]\n")
    out = tmp_path / "campaign"
    res = CliRunner().invoke(main, ["sweep", "p7a15sp86", "--config", str(tmp_path / "m2v.toml"),
                                    "--out", str(out), "--on-1-deg", "10"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "--off-1-deg missing: give all four" in lines[0], lines
    assert not out.exists()


def test_the_docs_parameter_example_gives_a_file_its_motor_run_accepts(tmp_path):
    """docs/cli.md: ``pamrig params show X > mine.toml`` then ``pamrig run p7a20 --params mine.toml``."""
    import re
    import shlex
    from pathlib import Path

    from sim_backend.params import load_set

    text = (Path(__file__).parents[1] / "docs" / "cli.md").read_text()
    show = re.search(r"^    pamrig (params show \S+) > mine\.toml", text, re.M)
    assert show and re.search(r"^    pamrig run p7a20 --params mine\.toml", text, re.M)
    res = CliRunner().invoke(main, shlex.split(show[1]))
    assert res.exit_code == 0, res.output
    (tmp_path / "mine.toml").write_text(res.output)
    load_set(str(tmp_path / "mine.toml"), "motor")       # raises on an arm set or a bad file


def test_export_to_a_folder_named_with_a_trailing_slash(two_valve_run, tmp_path):
    """docs/cli.md: ``pamrig export RUN.h5 --to csv --out tables/`` writes into the folder tables/."""
    res = CliRunner().invoke(main, ["export", str(two_valve_run), "--to", "csv", "--out", f"{tmp_path}/tables/"])
    assert res.exit_code == 0, res.output
    assert (tmp_path / "tables").is_dir()
    assert sorted(p.name for p in (tmp_path / "tables").iterdir()) == ["p7a15sp86v1.csv", "p7a15sp86v1_events.csv"]


def test_a_campaign_of_speed_controlled_runs_is_redone_under_another_parameter_set(in_tmp):
    """The two-valve motor's runs use the motor's parameter set too: a campaign wants it."""
    from pamrig.config import load_config
    from pamrig.sweep import campaign_wanted

    cfg = load_config(None)
    lab = campaign_wanted(cfg, "sim", None, "lab", {})
    report = campaign_wanted(cfg, "sim", None, "report", {})
    for name in ("p7sp86n600", "p7a15sp86"):
        assert lab(name).parameter_set_sha256 is not None
        assert lab(name).parameter_set_sha256 != report(name).parameter_set_sha256
    assert lab("arm-step20").parameter_set_sha256 is None
