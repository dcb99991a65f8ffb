"""pamrig.interrupts: a Ctrl-C in a start-up block is noted, not raised in the middle of it."""

import os
import signal
import time

import pytest

from pamrig.interrupts import deferred, held, unseen_by_children


def _deliver_sigint() -> None:
    os.kill(os.getpid(), signal.SIGINT)
    deadline = time.monotonic() + 0.2
    while time.monotonic() < deadline:   # the Python handler runs between these bytecodes
        pass


def test_a_ctrl_c_in_the_block_is_noted_and_raised_by_check():
    before = signal.getsignal(signal.SIGINT)
    with deferred() as block:
        _deliver_sigint()
        reached_the_end = True
    assert reached_the_end and block.noted
    assert signal.getsignal(signal.SIGINT) is before
    with pytest.raises(KeyboardInterrupt):
        block.check()


def test_a_second_ctrl_c_in_the_block_raises_at_once():
    """The way out of a start-up that hangs (a driver that does not answer)."""
    before = signal.getsignal(signal.SIGINT)
    reached = []
    with pytest.raises(KeyboardInterrupt):
        with deferred():
            _deliver_sigint()
            reached.append("first noted")
            _deliver_sigint()
            reached.append("past the second")
    assert reached == ["first noted"]
    assert signal.getsignal(signal.SIGINT) is before


def test_without_a_ctrl_c_check_does_nothing():
    with deferred() as block:
        pass
    assert not block.noted
    block.check()


def test_where_sigint_is_ignored_it_stays_ignored():
    """A pool worker ignores SIGINT: the block must not turn it into a KeyboardInterrupt."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with deferred() as block:
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
            _deliver_sigint()
        assert not block.noted
        block.check()
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_held_block_only_notes_every_ctrl_c_and_sigterm():
    """Nothing cuts a held block short (a pool's shutdown), however many signals come;
    check raises once it is over, and the handlers before it come back."""
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    signal.signal(signal.SIGTERM, lambda signum, frame: None)
    try:
        with held() as block:
            _deliver_sigint()
            _deliver_sigint()
            os.kill(os.getpid(), signal.SIGTERM)
            time.sleep(0.1)
            reached_the_end = True
        assert reached_the_end and block.noted
        assert signal.getsignal(signal.SIGINT) is before[signal.SIGINT]
        with pytest.raises(KeyboardInterrupt):
            block.check()
    finally:
        signal.signal(signal.SIGTERM, before[signal.SIGTERM])


SCENARIO = """
import multiprocessing, os, signal, time
from pamrig.interrupts import unseen_by_children

def disposition(answer):
    answer.put(signal.getsignal(signal.SIGINT) is signal.SIG_IGN)

if __name__ == "__main__":
    spawn = multiprocessing.get_context("spawn")
    answer = spawn.Queue()
    before = signal.getsignal(signal.SIGINT)
    try:
        with unseen_by_children():
            child = spawn.Process(target=disposition, args=(answer,))
            child.start()
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.2)
            print("the block ran to its end", flush=True)
    except KeyboardInterrupt:
        print("raised after the block", flush=True)
    print("child ignores it:", answer.get(timeout=60), flush=True)
    child.join(30)
    print("handler back:", signal.getsignal(signal.SIGINT) is before, flush=True)
    outside = spawn.Process(target=disposition, args=(answer,))
    outside.start()
    print("a child started after it ignores it:", answer.get(timeout=60), flush=True)
    outside.join(30)
"""


@pytest.mark.timeout(120)
def test_processes_started_in_the_block_ignore_ctrl_c_and_one_that_came_is_raised_after_it(tmp_path):
    """A Dask worker started in the block must not die of the terminal's Ctrl-C (it used to
    print its tracebacks); this process still gets the one that came, once the block ends.
    In a process of its own: with other threads (a test run's), one of them may take it."""
    import subprocess
    import sys

    from .conftest import tree_env

    (tmp_path / "scenario.py").write_text(SCENARIO)
    res = subprocess.run([sys.executable, "scenario.py"], cwd=tmp_path, env=tree_env(tmp_path),
                         capture_output=True, text=True, timeout=120)
    assert res.stdout.splitlines() == ["the block ran to its end", "raised after the block", "child ignores it: True",
                                       "handler back: True", "a child started after it ignores it: False"], \
        res.stdout + res.stderr
