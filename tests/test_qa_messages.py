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


def test_compare_refuses_a_two_valve_run_saying_what_it_twins(two_valve_run, tmp_path):
    out = tmp_path / "cmp.html"
    res = CliRunner().invoke(main, ["compare", str(two_valve_run), "-o", str(out)])
    assert res.exit_code == 2
    lines = res.output.strip().splitlines()
    assert len(lines) == 1 and "a motor-2v run" in lines[0] and "allowed: runs on the rig 'motor'" in lines[0]
    assert not out.exists()
