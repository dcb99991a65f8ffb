"""Run one named experiment end to end: backend, protocol, run file, safe state.

Every exit path leaves the rig in its safe state and the file with a true
``status``: ``complete`` (exit 0), ``aborted`` (Ctrl-C, exit 130), ``failed``
(exit 1). Bad names and options are refused (exit 2) before any output is touched.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Callable, Iterator
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from drivers.describe import DataDescriptor, describe_stream
from drivers.errors import DriverError, WiringError
from drivers.protocols import Rig, SupportsManualSettings, SupportsTrueStates
from drivers.registry import BUILTIN, open_backend
from drivers.rigs.motor import RINGDOWN_FIGURES_S, RUNOUT_FIGURES_S
from experiments import Abort, Experiment, Progress, Session

from . import __version__, provenance
from .config import Config, ConfigError, load_config
from .interrupts import deferred
from .kinds import Kind, NameError_, ParameterError, kind_of, parse
from .kinds.base import ExperimentName
from .names import next_version, run_file_path
from .h5write import reason
from .runfile import RunWriter, SignalSpec

#: exit statuses (a bad name or option exits 2, through click)
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130


class UsageProblem(ValueError):
    """A bad name, option or configuration: one line, exit 2, nothing touched."""


class RunFailed(RuntimeError):
    """The run could not start or did not finish (exit 1)."""


@dataclass
class RunRequest:
    name: str
    backend: str | None = None
    out_dir: Path | None = None
    config: str | Path | None = None
    yes: bool = False
    realtime: bool = False
    seed: int | None = None
    parameters: str | None = None
    #: values of the kind's declared options, by parameter name (``{"steady_s": 5.0}``)
    durations: dict = field(default_factory=dict)
    port: str | None = None


@dataclass
class RunOutcome:
    path: Path
    name: str
    status: str
    exit_code: int
    message: str = ""
    #: what the simulated rig is known to get wrong in this run (:meth:`Kind.simulated_notes`)
    notes: list[str] = field(default_factory=list)


class InterruptedAfterRun(KeyboardInterrupt):
    """Ctrl-C while the rig and the file were being closed: it was held until both were;
    ``outcome`` is the run's, its file kept with its true status."""

    def __init__(self, outcome: RunOutcome):
        super().__init__()
        self.outcome = outcome


@dataclass
class Plan:
    """What :func:`prepare` checked: the configuration, the name, its kind, every parameter,
    the protocol object and the file to write."""

    cfg: Config
    name: ExperimentName
    kind: Kind
    values: dict
    experiment: Experiment
    path: Path
    #: the rig it runs on (one of the kind's :attr:`~pamrig.kinds.base.Kind.runs_on`)
    rig: str = ""

    def __post_init__(self) -> None:
        self.rig = self.rig or self.kind.rig


def build_experiment(name: ExperimentName, given: dict, rig: str | None = None,
                     simulated: bool = True) -> tuple[Kind, dict, Experiment]:
    """The kind of a parsed name, every parameter of the run (checked against the kind's
    declarations, and on the ``simulated`` rig against each other) and the protocol object
    for ``rig`` (the kind's own when None)."""
    kind = kind_of(name)
    try:
        values = kind.values(name, given)
        if simulated:
            kind.check_simulated(values)
        return kind, values, kind.protocol_on(rig or kind.rig, name, values)
    except ParameterError as exc:
        raise UsageProblem(str(exc)) from None


def prepare_name(text: str) -> ExperimentName:
    """The parsed name of a whole run (no suffix), or :class:`UsageProblem`."""
    try:
        name = parse(text)
    except NameError_ as exc:
        raise UsageProblem(str(exc)) from None
    if name.suffix:
        raise UsageProblem(f"{text}: the suffix {name.suffix!r} names a part of a recording; "
                           f"pamrig run records whole runs: use {name.base}")
    return name


def _out_dir(request: RunRequest, cfg: Config) -> Path:
    """The output folder, checked (:func:`check_out_dir`). It is made only once the rig is
    open: a refused run touches nothing."""
    return check_out_dir(Path(request.out_dir) if request.out_dir is not None else cfg.out_dir)


def check_out_dir(out_dir: Path) -> Path:
    """``out_dir`` if it exists, or can be made (its nearest existing parent is a writable
    folder); else :class:`UsageProblem` naming what is in the way."""
    p = out_dir
    while not p.exists() and p.parent != p:
        p = p.parent
    if not p.is_dir():
        raise UsageProblem(f"--out {out_dir}: {p} is not a folder")
    if not os.access(p, os.W_OK | os.X_OK):
        raise UsageProblem(f"--out {out_dir}: {p} is not writable")
    return out_dir


#: options that only the simulated rig takes (the serial board alone takes --port)
SIM_ONLY = (("seed", "--seed"), ("parameters", "--params"), ("realtime", "--realtime"))
#: the built-in backends that drive real hardware: every one but the simulated rig's
HARDWARE = tuple(name for name in BUILTIN if name != "sim")


def check_backend_options(backend: str, request: RunRequest) -> None:
    """Refuse an option that does not apply to the chosen backend (it would be ignored)."""
    if request.port is not None and backend != "serial":
        raise UsageProblem(f"--port {request.port}: applies to --backend serial only (the backend is {backend})")
    if backend in HARDWARE:
        given = [flag for key, flag in SIM_ONLY if getattr(request, key)] + \
                ["--release-after-s"] * ("release_after_s" in request.durations)
        if given:
            raise UsageProblem(f"{given[0]}: applies to the simulated rig (--backend sim) only; "
                               f"the backend is {backend}")


def mounted_rig(cfg: Config, kind: Kind, text: str) -> str:
    """The rig ``kind`` runs on under ``cfg`` (the motor it mounts), or :class:`UsageProblem`."""
    rig = cfg.rig_for(kind.runs_on)
    if rig is None:
        raise UsageProblem(f"{text}: the {kind.title.lower()} runs on the {' or '.join(kind.runs_on)} rig; "
                           f"{cfg.source} wires the {cfg.mounted_motor} (pamrig init --rig {kind.runs_on[0]} "
                           f"writes a configuration for it)")
    return rig


def simulated_notes(names: list[str], cfg: Config) -> dict[str, list[str]]:
    """What the simulated rig is known to get wrong in these runs (:meth:`Kind.simulated_notes`
    on the rig each runs on under ``cfg``): each note, with the names of the runs it is for."""
    said: dict[str, list[str]] = {}
    for text in names:
        name = parse(text)
        kind = kind_of(name)
        for note in kind.simulated_notes(kind.values(name, {}), cfg.rig_for(kind.runs_on) or kind.rig):
            said.setdefault(note, []).append(text)
    return said


def prepare(request: RunRequest) -> Plan:
    """Check everything that can be checked before the rig is touched."""
    name = prepare_name(request.name)
    try:
        cfg = load_config(request.config, request.backend)
    except ConfigError as exc:
        raise UsageProblem(str(exc)) from None
    if name.pressure_bar is not None and name.pressure_bar > cfg.max_pressure_bar:
        raise UsageProblem(f"{request.name}: {name.pressure_bar:g} bar is above the configured limit "
                           f"(limits.max_pressure_bar = {cfg.max_pressure_bar:g} bar); refused")
    if request.backend is not None:
        cfg.backend = request.backend
    check_backend_options(cfg.backend, request)
    kind = kind_of(name)
    rig = mounted_rig(cfg, kind, request.name)
    if rig not in cfg.wiring:
        raise UsageProblem(f"{request.name}: the {kind.name} kind runs on a rig {rig!r} that is not "
                           f"configured; rigs: {', '.join(cfg.wiring)}")
    kind, values, experiment = build_experiment(name, request.durations, rig, simulated=cfg.backend == "sim")
    _check_parameter_set(request, cfg, rig)
    out_dir = _out_dir(request, cfg)
    try:
        name, path = run_file_path(out_dir, name)
    except FileExistsError as exc:
        raise UsageProblem(str(exc)) from None
    return Plan(cfg, name, kind, values, experiment, path, rig)


def _check_parameter_set(request: RunRequest, cfg: Config, rig: str) -> None:
    """The simulated rig's parameter set, loaded now: a bad one is refused naming where it
    was given (--params or the configuration's sim.parameters), before a file is made."""
    if cfg.backend != "sim":
        return
    from sim_backend.params import ParameterError, load_set

    given = request.parameters or cfg.sim_parameters
    try:
        load_set(given, "arm" if rig == "arm" else "motor")   # both motors take the motor's sets
    except ParameterError as exc:
        where = "--params" if request.parameters else f"{cfg.source}: sim.parameters"
        raise UsageProblem(f"{where}: {exc}") from None


class _DescribedSink:
    """Records each row as its stream describes it: the reading, or ``scale * reading + offset``.
    A block the file cannot take puts the rig in its safe state at once, before anything
    else is tried: the run cannot go on unrecorded."""

    def __init__(self, writer: RunWriter, described: list[DataDescriptor], rig: Rig | None = None):
        self.writer = writer
        self.described = described
        self.identity = all(d.identity for d in described)
        self.rig = rig

    def append_block(self, data: np.ndarray, sim_states: dict | None = None) -> None:
        if not self.identity:
            data = np.stack([row if d.identity else row * d.scale + d.offset
                             for d, row in zip(self.described, data)])
        try:
            self.writer.append_block(data, sim_states)
        except OSError:
            if self.rig is not None:
                _safe_state(self.rig, _Result())   # a failure is said again by the run's own
            raise

    def append_event(self, t_s: float, kind: str, detail: str = "") -> None:
        self.writer.append_event(t_s, kind, detail)


@dataclass
class _Result:
    """The run's final status; the first reason given is the one kept."""

    status: str = "failed"
    code: int = EXIT_FAILED
    message: str = ""

    def set(self, status: str, code: int, message: str = "") -> None:
        self.status, self.code, self.message = status, code, message

    def fail(self, message: str) -> None:
        self.message = self.message or message
        self.status, self.code = "failed", EXIT_FAILED


def _failure(exc: BaseException, path: Path) -> tuple[str, int, str]:
    """The status, exit code and reason of an exception that ended a run."""
    if isinstance(exc, RunFailed):
        return "failed", EXIT_FAILED, str(exc)
    if isinstance(exc, Abort):
        return "aborted", EXIT_INTERRUPTED, str(exc)
    if isinstance(exc, KeyboardInterrupt):
        return "aborted", EXIT_INTERRUPTED, "interrupted"
    if isinstance(exc, DriverError):
        return "failed", EXIT_FAILED, str(exc)
    if isinstance(exc, OSError):
        return "failed", EXIT_FAILED, f"writing {path} failed: {reason(exc)}"
    return "failed", EXIT_FAILED, f"{type(exc).__name__}: {exc}"


@dataclass(eq=False)
class _Record:
    """The run file and the session, once they exist, and how to close the file."""

    path: Path
    writer: RunWriter | None = None
    session: Session | None = None
    #: the run's kind and parameters: a run that ends complete without its figures is failed
    kind: Kind | None = None
    values: dict = field(default_factory=dict)
    #: asked from outside (:func:`stop_runs_here`) before its session existed: "stop" or "abort"
    asked: str | None = None

    def ask(self, what: str) -> None:
        """End the run as a first Ctrl-C does ("stop") or a second ("abort"); a run still
        setting up acts on it once its session exists (call with :data:`_RUNS_LOCK` held)."""
        self.asked = what
        if self.session is None:
            return
        if what == "abort":
            self.session.request_abort("interrupted: the sweep was stopped", elsewhere=True)
        else:
            self.session.request_stop()

    def finish(self, result: _Result) -> None:
        """Check the figures of a complete run, note why the run ended and close the file
        with its final status (last of all)."""
        if self.writer is None:
            return
        try:
            if result.status == "complete" and self.kind is not None and (self.kind.required_figures
                                                                           or self.kind.essential_figures):
                self.writer.end_stream()   # the file read whole, its status still running
                why = unfinished(self.kind, self.values, self.path)
                if why:   # a complete run's note (a run-out cut short) no longer holds
                    result.status, result.code, result.message = "failed", EXIT_FAILED, why
            event = None
            if result.message and result.status != "complete":
                event = (self.session.t_s if self.session else 0.0,
                         "abort" if result.status == "aborted" else "error", result.message)
            self.writer.close(result.status, event)
        except Exception as exc:  # e.g. disk full: the SWMR file stays readable
            text = exc.strerror if isinstance(exc, OSError) and exc.strerror else str(exc)
            if self.writer.failure is not None and result.message:   # the reason is said: add the file's fate
                result.message = f"{result.message}; {text}"
            result.fail(f"closing {self.path} failed: {text}")


#: the runs in progress in this process (a Dask worker runs them in its threads, where no
#: signal reaches them), for :func:`stop_runs_here`
_RUNS: set[_Record] = set()
_RUNS_LOCK = threading.Lock()


def stop_runs_here(now: bool = False) -> int:
    """Ask every run in progress in this process to end as a first Ctrl-C ends a ``pamrig
    run`` (the experiment ends gracefully, its run-out recorded, ``aborted``), or with
    ``now`` as a second one (the rig's safe state at once, the file closed ``aborted``).
    Returns how many were asked. What a Dask client calls on its workers on Ctrl-C."""
    with _RUNS_LOCK:
        for record in _RUNS:
            record.ask("abort" if now else "stop")
        return len(_RUNS)


def runs_here() -> int:
    """How many runs are in progress in this process (their files not yet closed)."""
    with _RUNS_LOCK:
        return len(_RUNS)


def _forget(record: _Record) -> None:
    with _RUNS_LOCK:
        _RUNS.discard(record)


def unfinished(kind: Kind, values: dict, path: Path) -> str | None:
    """Why the run at ``path``, whose protocol ended normally, did not do its experiment by
    its figures (:meth:`pamrig.kinds.base.Kind.unfinished`), or None."""
    from .analyze import analyze_path

    try:
        fa = analyze_path(path)
    except Exception as exc:   # the file is closed all the same, failed with this reason
        return f"its figures could not be computed: {exc}"
    return kind.unfinished(fa, values)


#: the signal (SIGTERM or SIGHUP) that asked this process to end during a run, once one did
_terminated_by: int | None = None


def termination_requested() -> int | None:
    """The signal that asked this process to end during a run, or None. A worker process
    ends once :func:`run` returns (the file is closed by then), whatever stage the signal
    found the run in: set-up, experiment or analysis."""
    return _terminated_by


@contextmanager
def _signal_handlers(record: _Record, echo: Callable[[str], None]) -> Iterator[None]:
    """Ctrl-C once: end gracefully; twice: safe state now. SIGTERM, or SIGHUP when the
    terminal goes away: safe state now, keep the file. The old handlers come back on exit."""

    def on_sigint(signum: int, frame: Any) -> None:
        session = record.session
        if session is None:
            raise KeyboardInterrupt
        if session.stop_requested:
            session.request_abort()
            echo("second Ctrl-C: rig in its safe state, closing the file")
        elif session.phase in LAST_PHASES:
            session.request_stop()
            held_s, after = LAST_PHASES[session.phase]
            echo(f"Ctrl-C: the {session.phase} ends once it holds its figures ({held_s:g} s after the {after}); "
                 f"the run is complete (Ctrl-C again to stop at once)")
        else:
            session.request_stop()
            echo("Ctrl-C: ending the experiment gracefully (Ctrl-C again to stop at once)")

    def on_terminate(signum: int, frame: Any) -> None:
        global _terminated_by
        _terminated_by = signum
        if record.session is None:
            raise KeyboardInterrupt
        record.session.request_abort(f"terminated ({signal.Signals(signum).name})")

    previous: dict = {}
    try:
        previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_sigint)
        for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
            if sig is not None:
                previous[sig] = signal.signal(sig, on_terminate)
    except ValueError:  # not the main thread: no signal handling
        pass
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _open_rig(plan: Plan, options: dict) -> Rig:
    try:
        return open_backend(plan.cfg.backend, plan.cfg.wiring[plan.rig], **options)
    except WiringError as exc:  # the configuration or the options do not fit the rig
        raise UsageProblem(str(exc)) from None
    except DriverError as exc:
        raise RunFailed(str(exc)) from None
    except ValueError as exc:  # e.g. a bad simulation parameter file
        raise UsageProblem(str(exc)) from None


def _safe_state(rig: Rig, result: _Result) -> None:
    try:
        rig.outputs.safe_state()
    except Exception as exc:  # the device may be gone: say so, keep the file
        result.fail(f"could not put the rig in its safe state: {exc}")


def _close_rig(rig: Rig, result: _Result) -> None:
    try:
        rig.close()
    except Exception as exc:
        result.fail(f"closing the rig failed: {exc}")


def _set_up(rig: Rig, plan: Plan, yes: bool, confirm: Callable[[str], None] | None) -> None:
    """The manual settings: the simulated rig makes them itself (it builds its plant: a
    Ctrl-C is acted on once that is done), the operator is prompted (a Ctrl-C stops the
    prompt at once)."""
    if isinstance(rig, SupportsManualSettings):
        with deferred() as applying:
            rig.apply_manual_settings(plan.experiment.manual_settings())
        applying.check()
    elif not yes and confirm is not None:
        for line in plan.kind.prompts(plan.values, plan.rig):
            confirm(line)


#: how many next versions a run tries when other runs take theirs at the same time
VERSION_ATTEMPTS = 100


def _open_writer(plan: Plan, rig: Rig, seed: int | None, explicit: bool) -> tuple[RunWriter, list[DataDescriptor]]:
    """The run file, its version taken atomically: if another run took it first, the next
    free one (``plan.name`` and ``plan.path`` follow), unless the name gave its version."""
    described = describe_stream(rig.analog, rig.wiring)
    true = rig if isinstance(rig, SupportsTrueStates) else None
    model = true.model_parameters() if true else None
    try:
        plan.path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFailed(f"cannot create the output folder {plan.path.parent}: {exc.strerror or exc}") from None
    for _ in range(VERSION_ATTEMPTS):
        try:
            writer = RunWriter(plan.path, name=plan.name.format(), protocol=plan.kind.name, rig=plan.rig,
                               backend=plan.cfg.backend, config=plan.cfg.as_dict(),
                               parameters={**plan.kind.recorded(plan.values, plan.experiment), "seed": seed,
                                           "version": plan.name.version},
                               signals=[SignalSpec.described(d) for d in described],
                               sim_signals=[SignalSpec.described(d) for d in true.describe_true_states()]
                               if true else None,
                               model_parameters=model, pamrig_version=__version__,
                               provenance=provenance.of_rig(rig, model))
            return writer, described
        except FileExistsError:
            if explicit:
                raise RunFailed(f"{plan.path} exists (made meanwhile by another run); a run file is never "
                                f"overwritten") from None
            folder = plan.path.parent
            plan.name = plan.name.with_version(max((plan.name.version or 0) + 1, next_version(folder, plan.name.base)))
            plan.path = folder / f"{plan.name.format()}.h5"
        except OSError as exc:   # e.g. no room for the file's header: nothing recorded, no file left
            raise RunFailed(f"cannot create {plan.path}: {reason(exc)}; nothing recorded") from None
    raise RunFailed(f"no free version of {plan.name.base} in {plan.path.parent} after {VERSION_ATTEMPTS} attempts")


def _run_options(request: RunRequest, cfg: Config) -> dict:
    return {"seed": request.seed if request.seed is not None else cfg.sim_seed,
            "realtime": request.realtime,
            "parameters": request.parameters or cfg.sim_parameters,
            "port": request.port or cfg.serial_port, "baud": cfg.serial_baud}


def _experiment(plan: Plan, rig: Rig, record: _Record, request: RunRequest, seed: int | None,
                progress: Callable[[Progress], None] | None, confirm: Callable[[str], None] | None) -> _Result:
    """Set up, open the file, run the protocol: the status it ended with."""
    _set_up(rig, plan, request.yes, confirm)
    with deferred() as creating:   # h5py, and the rig's first compiled calls: until the session exists
        record.writer, described = _open_writer(plan, rig, seed, explicit=parse(request.name).version is not None)
        record.path = plan.path
        session = Session(rig, _DescribedSink(record.writer, described, rig), progress)
    with _RUNS_LOCK:
        record.session = session
        if record.asked:   # asked to end while it set up
            record.ask(record.asked)
    creating.check()
    plan.experiment.run(session)
    session.event("end", f"{session.samples - session.record_origin} samples acquired")
    return _verdict(session)


#: the last phase of an experiment that a first Ctrl-C cuts short, once it holds its figures:
#: how long after its start that is [s], and what starts it
LAST_PHASES = {"run-out": (RUNOUT_FIGURES_S, "switch-off"), "ring-down": (RINGDOWN_FIGURES_S, "trigger")}


def _verdict(session: Session) -> _Result:
    """The status of a run whose protocol ended normally: did it do its experiment?"""
    if session.failure is not None:
        return _Result("failed", EXIT_FAILED, session.failure)
    if session.stop_requested and session.stop_phase in LAST_PHASES:
        # everything the experiment needs was recorded: Ctrl-C only cut its last phase short
        note = f"{session.stop_phase} cut short by Ctrl-C at t = {session.t_s:.2f} s; the run is complete"
        session.event("stop", note)
        return _Result("complete", EXIT_OK, note)
    if session.stop_requested:
        return _Result("aborted", EXIT_INTERRUPTED)
    return _Result("complete", EXIT_OK)


def run(request: RunRequest, *, echo: Callable[[str], None] = print,
        progress: Callable[[Progress], None] | None = None,
        confirm: Callable[[str], None] | None = None) -> RunOutcome:
    """Run the experiment named in ``request``. Raises :class:`UsageProblem` (exit 2) or
    :class:`RunFailed` (exit 1, nothing recorded) before a file exists; afterwards it
    always returns an outcome with the file's final status.

    One :class:`contextlib.ExitStack` guarantees the shutdown on every path, in this
    order: the rig's safe state, the old signal handlers back, the rig closed, the file
    closed with its true status. A Ctrl-C while the rig opens (numba, the DAQ's driver)
    or the file is created is acted on once that is done: the rig is closed, the file
    (if it exists) kept as ``aborted``. One while they are closed after the run is held
    until both are, then raised as :class:`InterruptedAfterRun` with the outcome."""
    with ExitStack() as stack:
        # outside the run's own handlers (before and after them) a first Ctrl-C is only noted
        held = stack.enter_context(deferred())
        plan = prepare(request)
        options = _run_options(request, plan.cfg)
        rig = _open_rig(plan, options)
        result = _Result()
        record = _Record(plan.path, kind=plan.kind, values=plan.values)
        with _RUNS_LOCK:
            _RUNS.add(record)
        stack.callback(_forget, record)   # once its file is closed
        stack.callback(record.finish, result)
        stack.callback(_close_rig, rig, result)
        stack.enter_context(_signal_handlers(record, echo))
        stack.callback(_safe_state, rig, result)
        try:
            held.check()   # a Ctrl-C while the rig opened
            ended = _experiment(plan, rig, record, request, options["seed"], progress, confirm)
            result.set(ended.status, ended.code, ended.message)
        except (Exception, KeyboardInterrupt) as exc:
            result.set(*_failure(exc, plan.path))
    if record.writer is None:
        if result.code == EXIT_INTERRUPTED:   # Ctrl-C before the file existed: nothing recorded
            raise KeyboardInterrupt
        raise RunFailed(result.message or "the run could not start")
    notes = plan.kind.simulated_notes(plan.values, plan.rig) if plan.cfg.backend == "sim" else []
    outcome = RunOutcome(plan.path, plan.name.format(), result.status, result.code, result.message, notes)
    if held.noted:   # a Ctrl-C while the rig and the file were closed
        raise InterruptedAfterRun(outcome)
    return outcome
