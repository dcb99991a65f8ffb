"""Where many simulations run: a warm local process pool, or a Dask cluster.

``make_executor(scheduler, jobs)`` gives an :class:`Executor` for picklable callables:
``submit(fn, *args, label=...)`` returns a future, ``as_completed(futures)`` yields them
as they finish, ``run_on_workers(fn, *args)`` calls ``fn`` once on each worker (for
checks such as the shared-folder probe). Workers are long-lived processes, so imports
and compiled kernels are paid once per worker, not once per task.

- ``scheduler=None``: :class:`LocalPool`, ``jobs`` processes of this machine
  (``concurrent.futures.ProcessPoolExecutor``). A pool whose worker dies is broken as a
  whole; it is rebuilt and the tasks it lost are submitted again.
- ``"local"``: a ``distributed.LocalCluster`` of ``jobs`` single-threaded worker processes.
- ``"tcp://HOST:PORT"`` (any ``proto://`` address) or ``FILE.json`` (a scheduler file as
  ``dask scheduler --scheduler-file`` writes it): a running Dask scheduler. A task whose
  worker dies is run again on another worker by Dask itself (at most
  ``distributed.scheduler.allowed-failures`` times, 3 by default).

Dask is imported only for a scheduler (the optional extra ``pamrig[cluster]``).
A task that raises makes its future raise; tasks that must always report (a
simulation run) catch their own errors and return them.
"""

from __future__ import annotations

import itertools
import json
import logging
import os
import queue
import shutil
import signal
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterable, Iterator
from concurrent import futures as cf
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

#: how long to wait for a scheduler before saying it cannot be reached [s] (chosen)
CONNECT_TIMEOUT_S = 4.0
#: times a task may lose its worker before it fails (Dask's allowed-failures default)
ALLOWED_FAILURES = 3
#: how long the other workers of a broken pool have, after the SIGTERM the pool sends them,
#: to close their run files and end before they are killed [s] (chosen: closing takes ms)
TERMINATE_GRACE_S = 10.0
#: how often a pool worker looks whether the sweep that started it is still there [s] (chosen)
PARENT_POLL_S = 0.2
CLUSTER_EXTRA = "pip install 'pamrig[cluster]'"


class ExecutorError(RuntimeError):
    """The executor cannot be set up (bad scheduler, unreachable, extra missing): one line."""


class WorkerLost(RuntimeError):
    """A task whose worker died more often than allowed."""


class Executor(Protocol):
    #: e.g. "2 local processes", "Dask scheduler tcp://10.0.0.5:8786 (4 workers)"
    description: str

    def submit(self, fn: Callable, /, *args: Any, label: str | None = None) -> Any: ...

    def as_completed(self, futures: Iterable) -> Iterator: ...

    def map(self, fn: Callable, items: Iterable, /) -> Iterator:
        """``fn(item)`` for each item, the results in the items' order (as
        ``concurrent.futures.Executor.map``: a task that raised raises here)."""

    def run_on_workers(self, fn: Callable, /, *args: Any) -> dict[str, Any]: ...

    def cancel(self, futures: Iterable) -> None: ...

    def release(self, future) -> None:
        """The result is taken: forget the task (Dask would otherwise run it again to
        recover a result lost with its worker)."""

    def close(self) -> None: ...

    def shutdown(self) -> None:
        """The same as :meth:`close` (the ``concurrent.futures`` name)."""

    def __enter__(self) -> "Executor": ...

    def __exit__(self, *exc) -> None: ...


def make_executor(scheduler: str | None, jobs: int, *, say: Callable[[str], None] | None = None,
                  initializer: Callable[[], None] | None = None) -> Executor:
    """The executor for ``scheduler`` (None: this machine's processes). ``say`` gets the
    executor's notes (a worker died, a task is retried); ``initializer`` runs once in each
    local worker process as it starts. Raises :class:`ExecutorError` with one line."""
    say = say or (lambda message: None)
    if scheduler is None:
        return LocalPool(jobs, say=say, initializer=initializer)
    return DaskExecutor(scheduler, jobs, say=say)


def check_scheduler(scheduler: str) -> str:
    """The kind of a ``--scheduler`` value ("local", "address" or "file"), or ExecutorError."""
    if scheduler == "local":
        return "local"
    if "://" in scheduler:
        return "address"
    if scheduler.endswith(".json"):
        return "file"
    raise ExecutorError(f"--scheduler {scheduler}: allowed: local, a scheduler address "
                        f"tcp://HOST:PORT, or a scheduler file FILE.json")


class _Common:
    """What every executor here derives from submit, as_completed and close."""

    if TYPE_CHECKING:  # pragma: no cover - each executor defines them
        def submit(self, fn: Callable, /, *args: Any, label: str | None = None) -> Any: ...

        def cancel(self, futures: list) -> None: ...

        def close(self) -> None: ...

    def map(self, fn: Callable, items: Iterable, /) -> Iterator:
        futures = [self.submit(fn, item) for item in items]

        def results():
            try:
                for f in futures:
                    yield f.result()
            finally:
                self.cancel([f for f in futures if not f.done()])
        return results()

    def shutdown(self) -> None:
        self.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- this machine: a process pool that survives a dead worker -----------------------

def _die_with_parent() -> None:
    """A worker ends when the sweep that started it dies, even by kill -9: it never goes on
    taking runs alone. A run it is doing ends as on SIGTERM (the rig's safe state, the file
    closed ``aborted``; the campaign redoes it when resumed, pamrig.resume); a worker that
    has not ended :data:`TERMINATE_GRACE_S` later is ended there.

    A thread watches the parent. (Linux's PR_SET_PDEATHSIG follows the *thread* that started
    the worker, and the pool starts workers from whichever thread submits: a rebuilt pool's
    from its supervisor, which ends before the pool does. It killed healthy workers, one of
    them holding the pool's queue lock, and the pool's shutdown then waited forever.)"""
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_POLL_S)
        os.kill(os.getpid(), signal.SIGTERM)   # idle: the default action ends the worker at once
        time.sleep(TERMINATE_GRACE_S)
        os._exit(1)

    threading.Thread(target=watch, name="pamrig-parent-watch", daemon=True).start()


#: in a pool worker: a task is running, and the SIGTERM or SIGHUP that came meanwhile
_in_task = False
_ended_by: int | None = None


def _on_terminate(signum: int, frame: Any) -> None:
    """SIGTERM or SIGHUP to a pool worker outside a run's own handlers: an idle worker ends
    at once; one in a task ends once the task is done, so that a run's file, closed after
    its handlers are gone, is never left half-closed (the pool's shutdown and a broken pool
    both send SIGTERM, and several may come)."""
    global _ended_by
    if not _in_task:
        os._exit(128 + signum)
    _ended_by = signum


def _pool_worker_init(initializer: Callable[[], None] | None) -> None:
    _die_with_parent()
    # Ctrl-C reaches every process of the terminal: an idle worker ignores it; a worker
    # in a simulation run handles it the runner's way (end gracefully, keep the file).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
        if sig is not None:
            signal.signal(sig, _on_terminate)
    if initializer is not None:
        try:
            initializer()
        except Exception as exc:   # one line, not the pool's logged traceback; the pool sees the worker end
            sys.stderr.write(f"a pool worker cannot start: {type(exc).__name__}: {exc}\n")
            sys.stderr.flush()
            os._exit(1)


def _claim(start_file: str, who: str) -> bool:
    """Take a task: True for the first to take it, the worker that starts it or the client
    that cancels it (a task already in the pool's queue cannot be cancelled there)."""
    try:
        fd = os.open(start_file, os.O_WRONLY | os.O_CREAT | os.O_EXCL)
    except OSError:   # taken already, or the pool is closed (its folder gone)
        return False
    with os.fdopen(fd, "w") as f:
        f.write(who)
    return True


def _tracked(start_file: str, fn: Callable, args: tuple) -> Any:
    # the mark that this task reached a worker: a task lost with a worker counts a failure
    # only if it had started (the others were waiting in the queue)
    global _in_task
    if not _claim(start_file, str(os.getpid())):
        return None   # cancelled before a worker took it: its future is cancelled already
    _in_task = True
    try:
        return fn(*args)
    finally:
        _in_task = False
        if _ended_by is not None:   # terminated during the task: end, take no other
            os._exit(128 + _ended_by)


def _processes_of(pool: cf.ProcessPoolExecutor) -> list:
    """The worker processes of ``pool`` (``multiprocessing.Process``), while it still has
    them: ``shutdown`` forgets them, and its manager thread may be removing some."""
    for _ in range(10):
        try:
            return list(dict(getattr(pool, "_processes", None) or {}).values())
        except RuntimeError:  # the dict changed size while it was copied: again
            time.sleep(0.01)
    return []


class _Task:
    __slots__ = ("fn", "args", "label", "outer", "start_file", "failures", "pool", "inner")

    def __init__(self, fn, args, label, start_file):
        self.fn, self.args, self.label, self.start_file = fn, args, label, start_file
        self.outer: cf.Future = cf.Future()
        self.failures = 0
        self.pool = self.inner = None  # the pool it was last submitted to, and its future there


class LocalPool(_Common):
    """``jobs`` long-lived processes of this machine. ``ProcessPoolExecutor`` breaks as a
    whole when a worker dies (and terminates the others): the pool is rebuilt and every
    task it lost is submitted again; one that was running counts a failure, and fails
    with :class:`WorkerLost` after more than :data:`ALLOWED_FAILURES`."""

    def __init__(self, jobs: int, *, say: Callable[[str], None], initializer: Callable[[], None] | None = None):
        import multiprocessing

        self.jobs = max(1, int(jobs))
        self.description = f"{self.jobs} local process{'es' if self.jobs > 1 else ''}"
        self._say = say
        self._initializer = initializer
        # spawn: no fork of a threaded process, and the same on every platform
        self._context = multiprocessing.get_context("spawn")
        self._marks = tempfile.mkdtemp(prefix="pamrig-pool-")
        self._ids = itertools.count()
        self._lock = threading.Lock()
        self._lost: queue.Queue[_Task | None] = queue.Queue()
        self._closed = False
        self._idle_breaks = 0   # the pool broke this many times in a row with no task started
        self._tasks: dict[cf.Future, _Task] = {}
        self._pool = self._new_pool()
        self._supervisor = threading.Thread(target=self._supervise, name="pamrig-pool-supervisor", daemon=True)
        self._supervisor.start()

    def _new_pool(self) -> cf.ProcessPoolExecutor:
        pool = cf.ProcessPoolExecutor(max_workers=self.jobs, mp_context=self._context,
                                      initializer=_pool_worker_init, initargs=(self._initializer,))
        # Start every worker now. Under "spawn" the pool starts one per submit, and a worker
        # started after the pool last looked at its workers is not watched until another
        # answers: if it dies while the others are in long runs, its task waits that long.
        # The workers answer these first, so the pool watches them all before a run starts.
        for _ in range(self.jobs):
            pool.submit(os.getpid)
        return pool

    def submit(self, fn: Callable, /, *args: Any, label: str | None = None) -> cf.Future:
        task = _Task(fn, args, label or getattr(fn, "__name__", "task"),
                     os.path.join(self._marks, f"task-{next(self._ids)}"))
        with self._lock:
            self._tasks[task.outer] = task
            self._start(task)
        return task.outer

    def _start(self, task: _Task) -> None:
        # called with the lock held
        task.pool = self._pool
        try:
            inner = self._pool.submit(_tracked, task.start_file, task.fn, task.args)
        except cf.BrokenExecutor:  # the pool broke a moment ago: the supervisor rebuilds it
            self._lost.put(task)
            return
        task.inner = inner
        inner.add_done_callback(partial(self._finished, task))

    def _finished(self, task: _Task, inner: cf.Future) -> None:
        if task.outer.done():  # cancelled by the client
            return
        if inner.cancelled():
            task.outer.cancel()
            return
        exc = inner.exception()
        if isinstance(exc, cf.process.BrokenProcessPool) and self._closed:   # its workers were stopped
            task.outer.set_exception(WorkerLost("its worker process was stopped as the pool closed"))
        elif isinstance(exc, cf.process.BrokenProcessPool):
            self._lost.put(task)
        elif exc is not None:
            task.outer.set_exception(exc)
        else:
            task.outer.set_result(inner.result())

    def _next_lost(self) -> list[_Task] | None:
        """The next batch of lost tasks, or None once the pool closes."""
        task = self._lost.get()
        if task is None:
            return None
        time.sleep(0.2)  # the broken pool fails every task it held at once: take them together
        lost = [task]
        while True:
            try:
                more = self._lost.get_nowait()
            except queue.Empty:
                return lost
            if more is None:
                return None
            lost.append(more)

    def _supervise(self) -> None:
        while True:
            lost = self._next_lost()
            if lost is None:
                return
            with self._lock:
                if self._closed:
                    for t in lost:
                        t.outer.cancel()
                    return
                # a pool breaks once, but its lost tasks may come in more than one batch
                old = self._pool if any(t.pool is self._pool for t in lost) else None
                running = [t for t in lost if not t.outer.done() and os.path.exists(t.start_file)]
                for t in running:
                    t.failures += 1
                    os.remove(t.start_file)
                if old is not None:
                    # a pool that breaks again and again before any task starts: its workers cannot start
                    self._idle_breaks = 0 if running else self._idle_breaks + 1
                    self._pool = self._new_pool()
                    names = ", ".join(t.label for t in running) or "nothing"
                    self._say(f"a worker process died (the pool was running {names}); the pool is "
                              f"rebuilt and its {len(lost)} unfinished task{'s' if len(lost) != 1 else ''} "
                              f"submitted again")
                cannot_start = self._idle_breaks > ALLOWED_FAILURES
                for t in lost:
                    if t.outer.done():
                        continue
                    if cannot_start:
                        t.outer.set_exception(WorkerLost(f"the pool's worker processes died {self._idle_breaks} "
                                                         f"times in a row before taking a task: they cannot start"))
                    elif t.failures > ALLOWED_FAILURES:
                        t.outer.set_exception(WorkerLost(f"its worker process died {t.failures} times "
                                                         f"while running it"))
                    else:
                        self._start(t)
            if old is not None:
                stragglers = _processes_of(old)
                old.shutdown(wait=False, cancel_futures=True)
                threading.Thread(target=self._reap, args=(stragglers,), name="pamrig-pool-reaper",
                                 daemon=True).start()

    def _reap(self, processes: list, whose: str = "the broken pool") -> None:
        """Kill what is left of a broken pool once :data:`TERMINATE_GRACE_S` have passed:
        the pool joins its old workers (and Python joins the pool at exit), so one that
        outlives its SIGTERM would hold the sweep open forever."""
        from multiprocessing.connection import wait

        deadline = time.monotonic() + TERMINATE_GRACE_S
        waiting = {p.sentinel: p for p in processes}
        while waiting and time.monotonic() < deadline:
            for ended in wait(list(waiting), timeout=max(0.0, deadline - time.monotonic())):
                waiting.pop(ended)
        for p in waiting.values():
            p.kill()
            self._say(f"a worker of {whose} (pid {p.pid}) was still running "
                      f"{TERMINATE_GRACE_S:.0f} s after its SIGTERM: killed")

    def as_completed(self, futures: Iterable) -> Iterator:
        return cf.as_completed(list(futures))

    def run_on_workers(self, fn: Callable, /, *args: Any) -> dict[str, Any]:
        # the workers are processes of this machine: one of them answers for all
        result = self.submit(fn, *args, label="probe").result()
        return {f"local pool ({self.description})": result}

    def cancel(self, futures: Iterable) -> None:
        with self._lock:
            for f in futures:
                task = self._tasks.get(f)
                if task is not None and task.inner is not None:
                    task.inner.cancel()  # a task already running goes on to its end
                    _claim(task.start_file, "cancelled")   # one in the pool's queue never starts
                f.cancel()

    def release(self, future) -> None:
        with self._lock:
            self._tasks.pop(future, None)

    def close(self) -> None:
        """No task starts any more; wait for those running to end. A Ctrl-C, SIGTERM or
        SIGHUP meanwhile (a second Ctrl-C of a sweep) stops the workers (SIGTERM: a run
        closes its file and ends; killed :data:`TERMINATE_GRACE_S` later), then raises
        KeyboardInterrupt. Signals never cut the shutdown short: an interrupted one
        leaves the workers running, and Python waits for them at exit."""
        from .interrupts import held

        with held() as interrupted:
            with self._lock:
                self._closed = True
                pool = self._pool
                for task in self._tasks.values():
                    if not task.outer.done() and _claim(task.start_file, "cancelled"):
                        task.outer.cancel()
            self._lost.put(None)
            processes = _processes_of(pool)
            manager = getattr(pool, "_executor_manager_thread", None)
            pool.shutdown(wait=False, cancel_futures=True)
            while manager is not None and manager.is_alive() and not interrupted.noted:
                manager.join(0.1)
            if interrupted.noted:
                for p in processes:
                    p.terminate()
                self._reap(processes, "the pool")
                if manager is not None:
                    manager.join(5)
            self._supervisor.join(timeout=5)
            shutil.rmtree(self._marks, ignore_errors=True)
        interrupted.check()


# --- Dask distributed ----------------------------------------------------------------

def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ExecutorError(f"--scheduler needs Dask distributed: {CLUSTER_EXTRA}") from None
    return distributed


def scheduler_address(path: Path) -> str:
    """The address in a scheduler file, or ExecutorError naming what is wrong."""
    from .inputs import input_problem
    why = input_problem(path)
    if why is not None and why != "no such file":
        raise ExecutorError(f"--scheduler {path}: {why}")
    try:
        info = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ExecutorError(f"--scheduler {path}: no such scheduler file "
                            f"(dask scheduler --scheduler-file {path} writes it)") from None
    except (OSError, ValueError) as exc:
        raise ExecutorError(f"--scheduler {path}: not a scheduler file: {exc}") from None
    address = info.get("address") if isinstance(info, dict) else None
    if not isinstance(address, str) or "://" not in address:
        raise ExecutorError(f"--scheduler {path}: not a scheduler file (no \"address\")")
    return address


class DaskExecutor(_Common):
    """Tasks on a Dask cluster: a local one (``"local"``) or a running scheduler."""

    def __init__(self, scheduler: str, jobs: int, *, say: Callable[[str], None]):
        kind = check_scheduler(scheduler)
        distributed = _import_distributed()
        self._distributed = distributed
        self._say = say
        self._labels: dict[str, str] = {}
        self._cluster = None
        self._stop_now = False   # a Ctrl-C came while the futures were cancelled
        try:
            if kind == "local":
                from .interrupts import unseen_by_children

                with unseen_by_children():   # this process stops them, in order, on Ctrl-C
                    # its HTTP server on a free port of this machine: without one, the scheduler
                    # takes 8787 and warns whenever another cluster holds it (two sweeps at once)
                    self._cluster = distributed.LocalCluster(n_workers=max(1, jobs), threads_per_worker=1,
                                                             processes=True, dashboard_address="127.0.0.1:0",
                                                             silence_logs=logging.ERROR)
                address = self._cluster.scheduler_address
            else:
                address = scheduler if kind == "address" else scheduler_address(Path(scheduler))
            self.client = distributed.Client(address, timeout=CONNECT_TIMEOUT_S, set_as_default=False)
            if self._cluster is not None:
                from .dask_plugins import IgnoreCtrlC

                self.client.register_plugin(IgnoreCtrlC())
        except (ExecutorError, KeyboardInterrupt):   # a Ctrl-C while the cluster started comes here
            self._close_cluster()
            raise
        except (OSError, TimeoutError, ValueError) as exc:
            self._close_cluster()
            what = scheduler if kind != "file" else f"{scheduler} ({address})"
            raise ExecutorError(f"--scheduler {what}: cannot reach the scheduler: {exc}") from None
        self.address = address
        self.description = ("a local Dask cluster" if kind == "local" else f"Dask scheduler {address}")
        self.client.subscribe_topic("all", self._on_event)

    def _close_cluster(self) -> None:
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def _on_event(self, event) -> None:
        # runs on the client's event loop: say it, nothing more
        _, msg = event
        if not isinstance(msg, dict) or msg.get("action") != "remove-worker" or msg.get("expected"):
            return
        keys = msg.get("processing-tasks") or ()
        names = ", ".join(sorted(self._labels.get(k, str(k)) for k in keys))
        if names:
            self._say(f"worker {msg.get('worker')} is gone with {names} (running or next in its queue); "
                      f"Dask runs {'it' if len(keys) == 1 else 'them'} on another worker")
        else:
            self._say(f"worker {msg.get('worker')} is gone")

    def workers(self) -> list[str]:
        return sorted(self.client.scheduler_info(n_workers=-1).get("workers", {}))

    def wait_for_workers(self, n: int = 1, timeout: float | None = None) -> None:
        self.client.wait_for_workers(n, timeout=timeout)

    def submit(self, fn: Callable, /, *args: Any, label: str | None = None):
        label = label or str(getattr(fn, "__name__", "task"))
        key = f"{label}-{uuid.uuid4().hex[:12]}"
        self._labels[key] = label
        # pure=False: the same arguments twice are two runs
        return self.client.submit(fn, *args, key=key, pure=False)

    def as_completed(self, futures: Iterable) -> Iterator:
        return iter(self._distributed.as_completed(list(futures), loop=self.client.loop))

    def run_on_workers(self, fn: Callable, /, *args: Any) -> dict[str, Any]:
        return self.client.run(fn, *args)

    def cancel(self, futures: Iterable) -> None:
        from .interrupts import held

        with held() as again:   # a sweep's second Ctrl-C may come while the scheduler cancels
            self.client.cancel(list(futures))
        self._stop_now = self._stop_now or again.noted

    def release(self, future) -> None:
        self._labels.pop(future.key, None)
        future.release()

    def close(self) -> None:
        """Close the client (and the local cluster); a Ctrl-C, SIGTERM or SIGHUP meanwhile
        (a second Ctrl-C of a sweep) is raised once they are closed, never half-way."""
        from .interrupts import held

        with held() as interrupted:
            try:
                if self._cluster is not None:
                    self._end_local_runs(interrupted)
                self.client.unsubscribe_topic("all")
                self.client.close()
            finally:
                self._close_cluster()
        interrupted.check()

    def _end_local_runs(self, interrupted) -> None:
        """The runs still in progress on the local cluster's workers (a sweep stopped by
        Ctrl-C) end as with ``-j``: the ``pamrig run`` way (run-out recorded, ``aborted``),
        and this waits for them. Its workers ignore the terminal's Ctrl-C, so the client asks
        them (:func:`pamrig.runner.stop_runs_here`). A second Ctrl-C meanwhile ends them at
        once (safe state, file closed ``aborted``); one not ended :data:`TERMINATE_GRACE_S`
        later goes with its worker when the cluster closes."""
        from .runner import runs_here, stop_runs_here

        try:
            if not sum(self.client.run(stop_runs_here).values()):
                return
            deadline = None
            while sum(self.client.run(runs_here).values()):
                if (self._stop_now or interrupted.noted) and deadline is None:
                    self.client.run(stop_runs_here, True)
                    deadline = time.monotonic() + TERMINATE_GRACE_S
                if deadline is not None and time.monotonic() > deadline:
                    return
                time.sleep(0.2)
        except (OSError, TimeoutError):   # a worker gone (CommClosedError is an OSError): closed all the same
            return
