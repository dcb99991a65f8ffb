import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# A test run started in the background of a non-interactive shell (``cmd &`` in a script)
# inherits SIGINT ignored, and so would every pamrig it starts: the tests of Ctrl-C are of a
# pamrig started from a terminal, where SIGINT is delivered, so it is delivered here too (a
# Python handler is reset to the default in the processes the tests start).
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)

# the same examples on every run: a property test must not make main flaky
settings.register_profile("pamrig", derandomize=True, deadline=None)
settings.load_profile("pamrig")

#: the tree under test: subprocesses run its code, not whatever pamrig is installed
ROOT = Path(__file__).resolve().parent.parent
#: ``pamrig`` as a subprocess command line, from the tree under test
PAMRIG = [sys.executable, "-m", "pamrig"]


def tree_env(cwd, **extra) -> dict:
    """Environment for a subprocess of the tree under test (the tree first on the path)."""
    path = os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH", "")) if p)
    return dict(os.environ, PYTHONPATH=path, XDG_CONFIG_HOME=str(Path(cwd) / "xdg"),
                PYTHONUNBUFFERED="1", **extra)


def modules_after_import(imports: str, cwd) -> set[str]:
    """The modules a new Python of the tree under test holds after ``import IMPORTS``."""
    code = f"import sys, pamrig, {imports}; print(pamrig.__file__); print(' '.join(sorted(sys.modules)))"
    res = subprocess.run([sys.executable, "-c", code], cwd=cwd, env=tree_env(cwd), capture_output=True, text=True,
                         check=True, timeout=60)
    where, modules = res.stdout.splitlines()
    assert Path(where).is_relative_to(ROOT), where   # the tree's pamrig, not an installed one
    return set(modules.split())


def run_pamrig(args, cwd, timeout=120, **kw) -> subprocess.CompletedProcess:
    """Run ``pamrig ARGS`` from the tree under test to its end, within ``timeout`` seconds."""
    return subprocess.run([*PAMRIG, *args], cwd=cwd, env=tree_env(cwd), capture_output=True,
                          text=True, timeout=timeout, **kw)


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    """Run in an empty folder with no pamrig.toml around."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "xdg"))
    return tmp_path


#: the processes :func:`pamrig_process` started in the running test
_STARTED: list[subprocess.Popen] = []


def pamrig_process(args, cwd, **kw):
    """Start ``pamrig ARGS`` as a real process (for signals and crashes). Whatever the test
    does, the process is killed, if still running, and its pipes closed when it ends."""
    proc = subprocess.Popen([*PAMRIG, *args], cwd=cwd, env=tree_env(cwd), stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, **kw)
    _STARTED.append(proc)
    return proc


@pytest.fixture(autouse=True)
def _end_started_processes():
    """A test that failed half-way (a timeout) leaves no process running and no pipe open
    (an unclosed pipe warns later, in whichever test the garbage collector runs)."""
    yield
    while _STARTED:
        proc = _STARTED.pop()
        if proc.poll() is None:
            proc.kill()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            pass
        for stream in (proc.stdin, proc.stdout, proc.stderr):
            if stream is not None:
                stream.close()
