import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# the same examples on every run: a property test must not make main flaky
settings.register_profile("pamrig", derandomize=True, deadline=None)
settings.load_profile("pamrig")

PAMRIG = shutil.which("pamrig", path=str(Path(sys.executable).parent)) or "pamrig"


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    """Run in an empty folder with no pamrig.toml around."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    return tmp_path


def pamrig_process(args, cwd, **kw):
    """Start ``pamrig ARGS`` as a real process (for signals and crashes)."""
    env = dict(os.environ, XDG_CONFIG_HOME=str(Path(cwd) / "xdg"), PYTHONUNBUFFERED="1")
    return subprocess.Popen([PAMRIG, *args], cwd=cwd, env=env, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)
