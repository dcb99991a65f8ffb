import pytest
from click.testing import CliRunner

from pamrig.cli import main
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
