"""The import layers of the README, checked by import-linter over the tree's packages."""

import subprocess
import sys
from pathlib import Path

from .conftest import ROOT, modules_after_import, tree_env


def test_import_layers_hold(tmp_path):
    lint = Path(sys.executable).with_name("lint-imports")
    res = subprocess.run([str(lint)], cwd=ROOT, env=tree_env(tmp_path), capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stdout + res.stderr
    assert "4 kept, 0 broken" in res.stdout


def test_help_does_not_import_the_heavy_packages(tmp_path):
    heavy = {"numpy", "scipy", "h5py", "numba", "matplotlib"}
    assert not heavy & modules_after_import("pamrig.cli", tmp_path)
