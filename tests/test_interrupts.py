"""pamrig.interrupts: a Ctrl-C in a start-up block is noted, not raised in the middle of it."""

import os
import signal
import time

import pytest

from pamrig.interrupts import deferred, held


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
