"""Campaign runs on workers: the task, the shared-folder check, the worker's environment.

Each run of a sweep is one task, :func:`run_task`, which a worker runs in its own
long-lived process through the same code as ``pamrig run NAME --out OUT``
(:func:`pamrig.runner.run`), so imports and compiled kernels are paid once per worker.
The output folder must be one folder that every worker and the client see: before the
first run :func:`check_folder` has each worker read a probe file the client wrote and
write one the client reads back; every task checks the client's probe again, so a worker
that joins later is held to the same rule.

Shared network folders (NFS, SMB/CIFS, Lustre, ...), settled here for every worker:

- ``HDF5_USE_FILE_LOCKING=FALSE`` when the output folder is on a network filesystem
  (unless set already). Every run file has one writer, its own worker, and is read only
  once complete, so HDF5's file locks protect nothing here, and many network
  filesystems refuse them ("unable to lock file").
- ``NUMBA_CACHE_DIR`` to a folder of the worker's own machine when pamrig's code is on
  a network filesystem (unless set already): compiled kernels are then cached per
  machine, not written by every host into one shared ``__pycache__``.
"""

from __future__ import annotations

import os
import secrets
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any
from pathlib import Path

from .executors import Executor, ExecutorError, WorkerLost

#: filesystem types of /proc/mounts that are network (or cluster) filesystems
NETWORK_FILESYSTEMS = ("nfs", "nfs4", "cifs", "smb3", "smbfs", "fuse.sshfs", "9p", "lustre", "gpfs",
                       "beegfs", "ceph", "fuse.ceph", "glusterfs", "fuse.glusterfs", "afs", "panfs")
PROBE_PREFIX = ".pamrig-probe-"
LOST_FOLDER = "lost"


class FolderNotShared(ExecutorError):
    """A worker cannot read or write the output folder (one line naming the worker)."""


@dataclass(frozen=True)
class RunResult:
    """What a worker reports of one run: ``code`` as ``pamrig run`` exits."""
    name: str
    code: int
    message: str = ""
    path: str | None = None
    status: str | None = None
    worker: str = ""
    #: the worker does not see the client's output folder: the sweep stops
    unshared: bool = False
    #: wall time of the run in the worker [s]
    seconds: float = 0.0


def filesystem_type(path: str | Path) -> str | None:
    """The filesystem type of the mount holding ``path`` (Linux /proc/mounts), or None."""
    try:
        mounts = Path("/proc/mounts").read_text().splitlines()
    except OSError:
        return None
    target = os.path.realpath(path)
    best, kind = "", None
    for line in mounts:
        parts = line.split()
        if len(parts) < 3:
            continue
        point = parts[1].replace("\\040", " ")
        inside = target == point or target.startswith(point.rstrip("/") + "/")
        if inside and len(point) >= len(best):
            best, kind = point, parts[2]
    return kind


def on_network_filesystem(path: str | Path) -> bool:
    kind = filesystem_type(path)
    return kind is not None and (kind in NETWORK_FILESYSTEMS or kind.startswith("nfs"))


def prepare_environment(out_dir: str | Path) -> list[str]:
    """Settle HDF5 file locking and the numba cache for this process (a worker); returns
    what was set. Must run before numba and HDF5 are first used in the process."""
    notes = []
    if "HDF5_USE_FILE_LOCKING" not in os.environ and on_network_filesystem(out_dir):
        os.environ["HDF5_USE_FILE_LOCKING"] = "FALSE"
        notes.append(f"HDF5_USE_FILE_LOCKING=FALSE ({out_dir} is on {filesystem_type(out_dir)})")
    code = Path(__file__).resolve().parent.parent
    if "NUMBA_CACHE_DIR" not in os.environ and "numba" not in sys.modules and on_network_filesystem(code):
        cache = Path(tempfile.gettempdir()) / f"pamrig-numba-{_user()}"
        os.environ["NUMBA_CACHE_DIR"] = str(cache)
        notes.append(f"NUMBA_CACHE_DIR={cache} (pamrig is installed on {filesystem_type(code)})")
    return notes


def _user() -> str:
    try:
        return str(os.getuid())
    except AttributeError:  # Windows
        return os.environ.get("USERNAME", "user")


def where() -> str:
    """This worker, for messages: its Dask address if it is one, else host and process."""
    if "distributed" in sys.modules:  # never imported here for it
        from distributed import get_worker
        try:
            return f"{get_worker().address} ({socket.gethostname()})"
        except ValueError:  # not in a Dask worker
            pass
    return f"{socket.gethostname()} pid {os.getpid()}"


def worker_start(out_dir: str) -> None:
    """A local pool worker's start: its environment, imports and compiled kernels, before
    the first run."""
    prepare_environment(out_dir)
    from . import runner  # noqa: F401  (imports h5py, scipy, the protocols)
    from sim_backend import backend  # noqa: F401  (numba and the simulated rigs)


# --- the shared-folder probe ----------------------------------------------------------

def probe_folder(out_dir: str, token: str, version: str | None = None) -> tuple[bool, str]:
    """On a worker: read the client's probe file, write this worker's. Returns
    (True, the name written) or (False, what is wrong). With ``version`` (the client's
    pamrig), a worker running another version answers False."""
    from . import __version__

    folder = Path(out_dir)
    host = socket.gethostname()
    if version is not None and version != __version__:
        return False, (f"runs pamrig {__version__} on {host}, the client pamrig {version}: "
                       f"install the same on every worker")
    if not folder.is_dir():
        return False, f"cannot see the output folder {out_dir} (no such folder on {host})"
    try:
        seen = (folder / f"{PROBE_PREFIX}{token}").read_text()
    except OSError:
        seen = None
    if seen != token:
        return False, (f"sees a folder {out_dir} on {host}, but not the client's probe file in it: "
                       f"it is another folder (share it and mount it at the same path)")
    name = f"{PROBE_PREFIX}{token}-{host}-{os.getpid()}"
    try:
        (folder / name).write_text(token)
        back = (folder / name).read_text()
    except OSError as exc:
        return False, f"cannot write to the output folder {out_dir} on {host}: {exc.strerror or exc}"
    if back != token:
        return False, f"reads back something else than it wrote in {out_dir} on {host}"
    return True, name


def check_folder(executor: Executor, out_dir: Path) -> str:
    """Every worker present reads and writes ``out_dir`` and the client reads what they
    wrote; returns the token every task checks again. Raises FolderNotShared (one line)."""
    token = secrets.token_hex(8)
    mine = out_dir / f"{PROBE_PREFIX}{token}"
    try:
        mine.write_text(token)
    except OSError as exc:
        raise FolderNotShared(f"cannot write to the output folder {out_dir}: {exc.strerror or exc}") from None
    from . import __version__

    try:
        answers = executor.run_on_workers(probe_folder, str(out_dir), token, __version__)
    except Exception as exc:  # e.g. a worker without pamrig: the check cannot even run there
        remove_probes(out_dir, token)
        raise ExecutorError(f"the workers could not run the folder check (is pamrig installed on every "
                            f"worker?): {one_line(exc)}") from None
    try:
        for worker, (ok, detail) in sorted(answers.items()):
            if not ok:
                raise FolderNotShared(f"worker {worker} {detail}")
            try:
                back = (out_dir / detail).read_text()
            except OSError:
                back = None
            if back != token:
                raise FolderNotShared(f"worker {worker} writes the output folder {out_dir} into another "
                                      f"folder than the client's (share it and mount it at the same path)")
            (out_dir / detail).unlink(missing_ok=True)
    except FolderNotShared:
        remove_probes(out_dir, token)
        raise
    return token


def remove_probes(out_dir: Path, token: str) -> None:
    for p in out_dir.glob(f"{PROBE_PREFIX}{token}*"):
        try:
            p.unlink()
        except OSError:
            pass


# --- one run on a worker --------------------------------------------------------------

def run_task(request, token: str | None = None) -> RunResult:
    """Run ``request`` (a :class:`pamrig.runner.RunRequest`) here, as ``pamrig run`` would;
    never raises for a run that went wrong: the result says it, as the exit status would.
    With ``token``, first check that this worker sees the client's probe file."""
    me = where()
    out_dir = Path(request.out_dir)
    if token is not None:
        try:
            seen = (out_dir / f"{PROBE_PREFIX}{token}").read_text()
        except OSError:
            seen = None
        if seen != token:
            return RunResult(request.name, 2, f"worker {me} cannot see the output folder {out_dir} "
                                              f"(share it and mount it at the same path)",
                             worker=me, unshared=True)
    prepare_environment(out_dir)
    from .runner import RunFailed, UsageProblem, run

    t0 = time.perf_counter()
    try:
        outcome = run(request, echo=lambda message: None)
    except UsageProblem as exc:
        return RunResult(request.name, 2, str(exc), worker=me)
    except RunFailed as exc:
        return RunResult(request.name, 1, str(exc), worker=me, seconds=time.perf_counter() - t0)
    finally:
        _end_if_terminated()
    return RunResult(request.name, outcome.exit_code, outcome.message, str(outcome.path),
                     outcome.status, me, seconds=time.perf_counter() - t0)


def _end_if_terminated() -> None:
    """SIGTERM or SIGHUP during the run (a local pool rebuilt after a worker died, a Dask
    worker stopped): the run's file, if it got one, is closed; end this worker process as
    asked instead of taking the next task, whether the signal came in the set-up, the
    experiment or the analysis. (In a worker thread the runner installs no handlers.)"""
    from .runner import termination_requested

    signum = termination_requested()
    if signum is not None and threading.current_thread() is threading.main_thread():
        os._exit(128 + signum)


# --- a campaign on an executor --------------------------------------------------------

def run_campaign(names: list[str], template, executor: Executor,
                 progress: Callable[[int, int, str, int], None],
                 say: Callable[[str], None]) -> list[RunResult]:
    """Run ``names`` (``template`` a RunRequest with everything but the name; its
    ``out_dir`` absolute) on ``executor``; returns the results in the order they came.
    Raises FolderNotShared before any run if a worker cannot use the folder."""
    from .sweep import taken_options

    out_dir = Path(template.out_dir)
    before = set(out_dir.glob("*.h5"))
    token = check_folder(executor, out_dir)
    results: list[RunResult] = []
    futures = {}
    try:
        for name in names:
            request = replace(template, name=name, durations=taken_options(name, template.durations))
            futures[executor.submit(run_task, request, token, label=name)] = name
        for k, fut in enumerate(executor.as_completed(list(futures)), 1):
            name = futures.pop(fut)
            try:
                res = fut.result()
            except WorkerLost as exc:
                res = RunResult(name, 1, str(exc))
            except Exception as exc:  # e.g. Dask's KilledWorker after too many worker deaths
                res = RunResult(name, 1, one_line(exc))
            executor.release(fut)
            del fut
            if res.unshared:
                executor.cancel(futures)
                raise FolderNotShared(res.message)
            results.append(res)
            progress(k, len(names), name, res.code)
    except BaseException:
        executor.cancel(futures)
        raise
    finally:
        remove_probes(out_dir, token)
    _set_aside_lost(out_dir, before, names, results, say)
    return results


def one_line(exc: BaseException) -> str:
    """An exception as one line: its type and the first line of its message."""
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _set_aside_lost(out_dir: Path, before: set[Path], names: list[str], results: list[RunResult],
                    say: Callable[[str], None]) -> None:
    """Files a dead worker left half-written (its run was done again under the next
    version) go into ``out_dir/lost/``: kept, but out of the campaign."""
    from .names import parse

    kept = {Path(r.path).resolve() for r in results if r.path}
    bases = {parse(n).base for n in names}
    for path in sorted(set(out_dir.glob("*.h5")) - before):
        if path.resolve() in kept:
            continue
        try:
            base = parse(path.stem).base
        except ValueError:
            continue
        if base not in bases:
            continue
        lost = out_dir / LOST_FOLDER
        lost.mkdir(exist_ok=True)
        path.rename(lost / path.name)
        say(f"{path.name}: from an attempt whose worker died (the run was done again); "
            f"moved to {lost / path.name}")


def open_executor(scheduler: str | None, jobs: int, out_dir: Path, say: Callable[[str], None]) -> Executor:
    """The executor of a sweep: local pool workers start with :func:`worker_start`; on a
    running scheduler without workers, wait for the first (a SLURM job may be queued)."""
    from functools import partial

    from .executors import make_executor

    executor = make_executor(scheduler, jobs, say=say, initializer=partial(worker_start, str(out_dir)))
    if scheduler not in (None, "local"):
        try:
            dask: Any = executor   # a DaskExecutor: it has workers
            if not dask.workers():
                say("no worker has joined the scheduler yet: waiting for one (Ctrl-C stops)")
                dask.wait_for_workers(1)
        except BaseException:
            executor.close()
            raise
    return executor
