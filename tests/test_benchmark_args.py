"""The benchmark scripts say a bad option in one line and exit 2, before any work."""

import subprocess
import sys

import pytest

from tests.conftest import ROOT, tree_env

#: (script, a bad option, what the one line must say)
BAD = [
    ("fidelity.py", ["--jobs", "2,x"], "'2,x' is not whole numbers of 1 or more"),
    ("fidelity.py", ["--sets", "report,nosuch"], "no parameter set 'nosuch'"),
    ("fidelity.py", ["--sets", "lab,"], "a set's name is empty"),
    ("first_stroke.py", ["--params", "nosuch.toml"], "cannot read the parameter file nosuch.toml"),
    ("start_physics.py", ["--params", "nosuch"], "no parameter set 'nosuch'"),
    ("runout_bound.py", ["--params", "nosuch"], "no parameter set 'nosuch'"),
    ("preshift.py", ["--params", "nosuch"], "no parameter set 'nosuch'"),
    ("preshift.py", ["-j", "0"], "'0' is not a whole number of 1 or more"),
    ("sim_speed.py", ["--repeats", "0"], "'0' is not a whole number of 1 or more"),
    ("motor2v.py", ["--duration", "-1"], "'-1' is not a number above 0"),
    ("analysis_speed.py", ["--minutes", "nan"], "'nan' is not a number above 0"),
    ("import_speed.py", ["--repeat", "1.5"], "'1.5' is not a whole number of 1 or more"),
    ("run_logging.py", ["--seconds", "0"], "'0' is not a number above 0"),
    ("sweep_speed.py", ["--jobs", "0"], "'0' is not a whole number of 1 or more"),
    ("watch_load.py", ["--seconds", "inf"], "'inf' is not a number above 0"),
    ("control.py", ["--nosuch"], "unrecognized arguments: --nosuch"),
    ("faults.py", ["--seed", "x"], "invalid int value: 'x'"),
]


@pytest.mark.parametrize("script,args,says", BAD, ids=[f"{b[0]} {b[1][0]}" for b in BAD])
def test_a_benchmark_says_a_bad_option_in_one_line(script, args, says, tmp_path):
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / script), *args], cwd=tmp_path,
                         env=tree_env(tmp_path), capture_output=True, text=True, timeout=60)
    lines = res.stderr.strip().splitlines()
    assert res.returncode == 2, res.stderr
    assert len(lines) == 1 and says in lines[0], lines
    assert lines[0].startswith(script.removesuffix(".py")), lines
    assert res.stdout == ""
