"""Ctrl-C while a command starts: noted, and acted on where the command can stop cleanly.

Python raises KeyboardInterrupt wherever the main thread is when the signal comes. In the
middle of loading numba, h5py or a DAQ driver that goes wrong in ways pamrig cannot mend
afterwards: raised inside a ``__del__`` the interrupt is only printed and the command goes
on; raised inside an object's construction it leaves a half-built object that prints a
traceback when it is freed. So around the start-up a Ctrl-C is only noted, and the
command raises it at the end of the block, with nothing half-done. A second Ctrl-C in the
block raises at once: the way out of a driver that hangs.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager


class Deferred:
    """What :func:`deferred` saw: ``noted`` is True once a Ctrl-C came during the block."""

    noted: bool = False

    def check(self) -> None:
        """Raise the Ctrl-C noted so far in the block, if one came (and forget it: a later
        one is noted anew)."""
        if self.noted:
            self.noted = False
            raise KeyboardInterrupt


@contextmanager
def deferred() -> Iterator[Deferred]:
    """Within the block, a first SIGINT only sets ``noted`` of the :class:`Deferred` it
    yields, a second raises KeyboardInterrupt; the handler before it comes back at the end.
    Not in a worker thread (no handlers there), and not where SIGINT is ignored (a pool
    worker): there it changes nothing."""
    state = Deferred()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return
    previous = signal.getsignal(signal.SIGINT)
    if previous is signal.SIG_IGN or previous is None:   # None: a handler not set from Python
        yield state
        return

    def note(signum, frame) -> None:
        if state.noted:
            raise KeyboardInterrupt
        state.noted = True

    signal.signal(signal.SIGINT, note)
    try:
        yield state
    finally:
        signal.signal(signal.SIGINT, previous)


@contextmanager
def held() -> Iterator[Deferred]:
    """Within the block SIGINT, SIGTERM and SIGHUP only set ``noted`` of the
    :class:`Deferred` it yields, however many come; the handlers before them come back at
    the end. For a block that must not be cut short (the shutdown of a process pool: a
    KeyboardInterrupt inside ``Thread.join`` leaves Python believing the thread has ended,
    and at exit it then waits for workers nothing will ever stop). A signal ignored stays
    ignored; in a worker thread it changes nothing."""
    state = Deferred()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def note(signum, frame) -> None:
        state.noted = True

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None and signal.getsignal(sig) not in (signal.SIG_IGN, None):
            previous[sig] = signal.signal(sig, note)
    try:
        yield state
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextmanager
def unseen_by_children() -> Iterator[None]:
    """Processes started within the block ignore SIGINT. The terminal sends Ctrl-C to the
    whole process group, and a Dask worker that gets it dies printing tracebacks while this
    process is still shutting the cluster down in order. An ignored signal stays ignored
    across exec, and Python and asyncio leave it so (a blocked one does not: multiprocessing
    clears the mask). So SIGINT is ignored meanwhile, and blocked in this thread so that a
    Ctrl-C that comes in the block stays pending (Linux never discards a blocked signal) and
    reaches the handler before it when the block ends; another thread of this process that
    does not block it may take it instead, and it is then lost (press again). Not in a
    worker thread, not where the handler was not set from Python, and not where there is no
    signal mask (Windows)."""
    previous = signal.getsignal(signal.SIGINT)
    if (threading.current_thread() is not threading.main_thread() or previous is None
            or not hasattr(signal, "pthread_sigmask")):
        yield
        return
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        if signal.SIGINT not in blocked:
            signal.pthread_sigmask(signal.SIG_UNBLOCK, {signal.SIGINT})
