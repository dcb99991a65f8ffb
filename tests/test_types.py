"""The type checker over the four packages (configuration in pyproject.toml, [tool.mypy])."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.timeout(240)
def test_mypy_finds_no_errors(tmp_path):
    res = subprocess.run([sys.executable, "-m", "mypy", "--cache-dir", str(tmp_path / "mypy-cache")],
                         cwd=ROOT, capture_output=True, text=True, timeout=230)
    assert res.returncode == 0, res.stdout + res.stderr
    checked = re.search(r"no issues found in (\d+) source files", res.stdout)
    assert checked and int(checked[1]) >= 50, res.stdout   # the four packages, not a few files
