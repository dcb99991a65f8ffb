import pytest
from click.testing import CliRunner

from pamrig.cli import main
from pamrig.runfile import RunFile
from pamrig.sweep import PatternError, expand, plan


def test_brace_expansion():
    assert expand("p{5..8}a05sp{43,57}") == [f"p{p}a05sp{s}" for p in (5, 6, 7, 8) for s in (43, 57)]
    assert expand("p8a{20..40..20}") == ["p8a20", "p8a40"]
    assert expand("p{8..6}a20") == ["p8a20", "p7a20", "p6a20"]
    assert expand("p7a05sp{086,100}") == ["p7a05sp086", "p7a05sp100"]
    assert expand("p7a20") == ["p7a20"]
    for bad in ("p{5..8a20", "p{5}a20", "p{}a20", "p{{5,6}}a20", "p{1..9..0}a20"):
        with pytest.raises(PatternError):
            expand(bad)
    with pytest.raises(PatternError, match="at most"):
        expand("p{1..8}a{1..179}sp{0..100}")


def test_plan_redoes_a_run_whose_file_holds_nothing(tmp_path):
    (tmp_path / "p7a20v1.h5").touch()       # an empty file is never a done run (tests/test_campaigns.py)
    todo, skipped = plan(["p{7,8}a20", "p7a20"], tmp_path)
    assert todo == ["p7a20", "p8a20"] and skipped == []
    with pytest.raises(PatternError, match="8 bar"):
        plan(["p{8..9}a20"], tmp_path)


def test_sweep_runs_in_parallel_and_reports(in_tmp):
    res = CliRunner().invoke(main, ["sweep", "p{6,8}a20", "-j", "2", "--seed", "1", "--out", "c"])
    assert res.exit_code == 0, res.output
    assert "[2/2]" in res.output and "campaign report" in res.output
    assert sorted(p.name for p in (in_tmp / "c").glob("*.h5")) == ["p6a20v1.h5", "p8a20v1.h5"]
    assert (in_tmp / "c" / "report_vibration.csv").exists()
    again = CliRunner().invoke(main, ["sweep", "p{6,8}a20", "--seed", "1", "--out", "c", "--no-report"])
    assert again.exit_code == 0 and "nothing to run" in again.output


def test_options_that_no_run_takes_are_refused_before_any_run(in_tmp):
    """One line, exit 2, nothing written: an option of the hardware's backend that the simulated
    rig alone takes, and a kind option none of the campaign's runs takes."""
    for args, says in ((["p7a20", "--backend", "daqmx", "--seed", "1"], "--seed: applies to the simulated rig"),
                       (["p{6,8}a20", "--steady-s", "3"], "--steady-s: none of the campaign's runs takes it"),
                       (["p7a20", "--backend", "serial"], "--backend serial: a sweep takes the board's port")):
        res = CliRunner().invoke(main, ["sweep", *args, "--out", "c"])
        assert res.exit_code == 2, res.output
        lines = res.output.strip().splitlines()
        assert len(lines) == 1 and says in lines[0], lines
        assert not (in_tmp / "c").exists()


def test_a_campaign_of_two_kinds_gives_each_run_the_options_of_its_kind(in_tmp):
    res = CliRunner().invoke(main, ["sweep", "p7a20", "p7a15sp86", "--seed", "1", "--steady-s", "0.5",
                                    "--runout-s", "2", "--ringdown-s", "0.5", "--out", "c", "--no-report"])
    assert res.exit_code == 0, res.output
    with RunFile(in_tmp / "c" / "p7a20v1.h5") as vib, RunFile(in_tmp / "c" / "p7a15sp86v1.h5") as run:
        assert vib.status == run.status == "complete"
        assert vib.n_samples() < run.n_samples()
    again = CliRunner().invoke(main, ["sweep", "p7a20", "p7a15sp86", "--seed", "1", "--steady-s", "0.5",
                                      "--runout-s", "2", "--ringdown-s", "0.5", "--out", "c", "--no-report"])
    assert again.exit_code == 0 and "nothing to run" in again.output, again.output


def test_an_output_folder_that_cannot_be_made_is_one_line(in_tmp):
    (in_tmp / "afile").write_text("")
    res = CliRunner().invoke(main, ["sweep", "p7a20", "--out", "afile/c"])
    assert res.exit_code == 2, res.output
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "--out afile/c: afile is not a folder" in lines[0], lines
