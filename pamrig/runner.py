"""Run one named experiment end to end: backend, protocol, run file, safe state.

Every exit path leaves the rig in its safe state and the file with a true
``status``: ``complete`` (exit 0), ``aborted`` (Ctrl-C, exit 130), ``failed``
(exit 1). Bad names and options are refused (exit 2) before any output is touched.
"""

from __future__ import annotations

import errno
import math

import numpy as np
import signal
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from drivers.errors import DriverError, WiringError
from drivers.protocols import SupportsManualSettings, SupportsTrueStates
from drivers.registry import open_backend
from experiments import (Abort, ArmClosedLoop, ArmSequence, Progress, RunningTest, Session,
                         VibrationTest, load_schedule)

from . import __version__, provenance
from .config import Config, ConfigError, load_config
from .names import ArmName, ExperimentName, NameError_, RunningName, VibrationName, next_version, parse
from .runfile import RunWriter, SignalSpec

#: exit statuses (a bad name or option exits 2, through click)
EXIT_OK, EXIT_FAILED, EXIT_INTERRUPTED = 0, 1, 130

#: phase-duration options of each protocol, with their limits (seconds unless named)
DURATION_LIMITS = {
    "rest_s": (0.0, 60.0), "max_accel_s": (0.1, 120.0), "steady_s": (0.0, 600.0),
    "runout_s": (0.0, 120.0), "pre_trigger_s": (0.0, 5.0), "ringdown_s": (0.1, 60.0),
    "wait_s": (0.1, 3600.0), "release_after_s": (0.0, 3600.0),
    "duration_s": (0.1, 3600.0), "pre_s": (0.0, 60.0), "hold_s": (0.1, 600.0), "period_s": (0.2, 600.0),
}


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
    durations: dict = field(default_factory=dict)
    schedule: str | Path | None = None
    port: str | None = None


@dataclass
class RunOutcome:
    path: Path
    name: str
    status: str
    exit_code: int
    message: str = ""


def build_experiment(name: ExperimentName, durations: dict, schedule: str | Path | None = None):
    """The protocol object of a parsed name, with phase durations applied."""
    for key, value in durations.items():
        lo, hi = DURATION_LIMITS.get(key, (None, None))
        if lo is None:
            raise UsageProblem(f"unknown phase duration {key!r}; allowed: {', '.join(DURATION_LIMITS)}")
        if not (isinstance(value, (int, float)) and math.isfinite(value) and lo <= value <= hi):
            raise UsageProblem(f"--{key.replace('_', '-')} {value}: allowed {lo:g} to {hi:g}")
    if isinstance(name, RunningName):
        allowed = {"rest_s", "max_accel_s", "steady_s", "runout_s"}
        exp = RunningTest(name.pressure_bar, name.setting, name.spindle_pct)
    elif isinstance(name, VibrationName):
        allowed = {"pre_trigger_s", "ringdown_s", "wait_s", "release_after_s"}
        exp = VibrationTest(name.pressure_bar, name.displacement_deg)
    elif isinstance(name, ArmName) and name.kind == "sequence":
        allowed = {"duration_s"}
        exp = ArmSequence()
        if schedule is not None:
            try:
                exp.schedule = tuple(load_schedule(schedule))
            except (OSError, ValueError) as exc:
                raise UsageProblem(f"--schedule: {exc}") from None
    elif isinstance(name, ArmName):
        allowed = {"pre_s", "hold_s"} | ({"period_s"} if name.kind == "sine" else set())
        exp = ArmClosedLoop(name.kind, name.target_deg)
    else:  # pragma: no cover - parse() returns one of the above
        raise UsageProblem(f"no protocol for {name!r}")
    if schedule is not None and not isinstance(exp, ArmSequence):
        raise UsageProblem("--schedule applies to arm-sequence only")
    for key, value in durations.items():
        if key not in allowed:
            raise UsageProblem(f"--{key.replace('_', '-')} does not apply to a {exp.protocol} test; "
                               f"it takes: {', '.join('--' + k.replace('_', '-') for k in sorted(allowed))}")
        setattr(exp, key, float(value))
    return exp


def prepare(request: RunRequest) -> tuple[Config, ExperimentName, object, Path]:
    """Check everything that can be checked before the rig is touched."""
    try:
        name = parse(request.name)
    except NameError_ as exc:
        raise UsageProblem(str(exc)) from None
    if name.suffix:
        raise UsageProblem(f"{request.name}: the suffix {name.suffix!r} names a part of a recording; "
                           f"pamrig run records whole runs: use {name.base}")
    try:
        cfg = load_config(request.config)
    except ConfigError as exc:
        raise UsageProblem(str(exc)) from None
    if name.pressure_bar > cfg.max_pressure_bar:
        raise UsageProblem(f"{request.name}: {name.pressure_bar:g} bar is above the configured limit "
                           f"(limits.max_pressure_bar = {cfg.max_pressure_bar:g} bar); refused")
    if request.backend is not None:
        cfg.backend = request.backend
    experiment = build_experiment(name, request.durations, request.schedule)
    out_dir = Path(request.out_dir) if request.out_dir is not None else cfg.out_dir
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageProblem(f"cannot create the output folder {out_dir}: {exc.strerror}") from None
    if not out_dir.is_dir():
        raise UsageProblem(f"the output folder {out_dir} is not a folder")
    if name.version is None:
        name = name.with_version(next_version(out_dir, name.base))
    path = out_dir / f"{name.format()}.h5"
    if path.exists():
        raise UsageProblem(f"{path} exists and a run file is never overwritten; leave out the version "
                           f"to get the next free one (v{next_version(out_dir, name.base)})")
    return cfg, name, experiment, path


def _signal_specs(rig, session_roles: tuple[str, ...], rate: float) -> list[SignalSpec]:
    specs = []
    for role in session_roles:
        if role == "tacho":
            specs.append(SignalSpec("tacho_v", "V", rate, attrs=(("rpm_per_volt", rig.wiring.rpm_per_volt),)))
        elif role == "optocoupler":
            specs.append(SignalSpec("optocoupler", "V", rate))
        else:
            ch = rig.wiring.channels[role]
            specs.append(SignalSpec(f"{role}_{ch.units.lower()}", ch.units, rate,
                                    attrs=(("volts_scale", ch.scale), ("volts_offset", ch.offset))))
    return specs


class _CalibratedSink:
    """Records each role in its channel's units: volts, or ``scale * volts + offset``."""

    def __init__(self, writer: RunWriter, rig, roles: tuple[str, ...]):
        self.writer = writer
        self.channels = [rig.wiring.channels[r] for r in roles]
        self.identity = not any(c.calibrated for c in self.channels)

    def append_block(self, data, sim_states=None) -> None:
        if not self.identity:
            data = np.stack([c.physical(row) if c.calibrated else row for c, row in zip(self.channels, data)])
        self.writer.append_block(data, sim_states)

    def append_event(self, t_s, kind, detail="") -> None:
        self.writer.append_event(t_s, kind, detail)


def _sim_specs(rig, rate: float) -> list[SignalSpec]:
    def dtype(name: str, units: str) -> str:
        if name == "crank_angle_rad":
            return "<f8"
        return "i1" if units == "1" else "<f4"   # valve states
    return [SignalSpec(k, u, rate, dtype=dtype(k, u)) for k, u in rig.true_state_units.items()]


def run(request: RunRequest, *, echo: Callable[[str], None] = print,
        progress: Callable[[Progress], None] | None = None,
        confirm: Callable[[str], None] | None = None) -> RunOutcome:
    """Run the experiment named in ``request``. Raises :class:`UsageProblem` (exit 2) or
    :class:`RunFailed` (exit 1, nothing recorded) before a file exists; afterwards it
    always returns an outcome with the file's final status."""
    cfg, name, experiment, path = prepare(request)
    wiring = cfg.wiring[experiment.rig]
    options = {"seed": request.seed if request.seed is not None else cfg.sim_seed,
               "realtime": request.realtime,
               "parameters": request.parameters or cfg.sim_parameters,
               "port": request.port or cfg.serial_port, "baud": cfg.serial_baud}
    try:
        rig = open_backend(cfg.backend, wiring, **options)
    except WiringError as exc:  # the configuration or the options do not fit the rig
        raise UsageProblem(str(exc)) from None
    except DriverError as exc:
        raise RunFailed(str(exc)) from None
    except ValueError as exc:  # e.g. a bad simulation parameter file
        raise UsageProblem(str(exc)) from None
    writer = None
    status, code, message = "failed", EXIT_FAILED, ""
    previous = {}
    session = None
    try:
        settings = experiment.manual_settings()
        if isinstance(rig, SupportsManualSettings):
            rig.apply_manual_settings(settings)
        elif not request.yes and confirm is not None:
            for line in experiment.prompts():
                confirm(line)
        rate = rig.analog.sample_rate_hz
        sim = isinstance(rig, SupportsTrueStates)
        parameters = {**name.parameters(), **experiment.durations(), "seed": options["seed"]}
        writer = RunWriter(path, name=name.format(), protocol=experiment.protocol, rig=experiment.rig,
                           backend=cfg.backend, parameters=parameters, config=cfg.as_dict(),
                           signals=_signal_specs(rig, rig.analog.roles, rate),
                           sim_signals=_sim_specs(rig, rate) if sim else None,
                           model_parameters=rig.model_parameters() if sim else None,
                           pamrig_version=__version__,
                           provenance=provenance.of_rig(rig, rig.model_parameters() if sim else None))
        session = Session(rig, _CalibratedSink(writer, rig, rig.analog.roles), progress)

        def on_sigint(signum, frame):
            if session.stop_requested:
                session.request_abort()
                echo("second Ctrl-C: rig in its safe state, closing the file")
            else:
                session.request_stop()
                echo("Ctrl-C: ending the experiment gracefully (Ctrl-C again to stop at once)")

        def on_terminate(signum, frame):
            # SIGTERM, or SIGHUP when the terminal goes away: safe state now, keep the file
            session.request_abort(f"terminated ({signal.Signals(signum).name})")

        try:
            previous[signal.SIGINT] = signal.signal(signal.SIGINT, on_sigint)
            for sig in (signal.SIGTERM, getattr(signal, "SIGHUP", None)):
                if sig is not None:
                    previous[sig] = signal.signal(sig, on_terminate)
        except ValueError:  # not the main thread: no signal handling
            pass
        experiment.run(session)
        session.event("end", f"{session.samples - session.record_origin} samples acquired")
        if session.stop_requested:
            status, code = "aborted", EXIT_INTERRUPTED
        else:
            status, code = "complete", EXIT_OK
    except Abort as exc:
        status, code, message = "aborted", EXIT_INTERRUPTED, str(exc)
    except KeyboardInterrupt:
        status, code, message = "aborted", EXIT_INTERRUPTED, "interrupted"
    except DriverError as exc:
        status, code, message = "failed", EXIT_FAILED, str(exc)
    except OSError as exc:
        reason = "the disk is full" if exc.errno == errno.ENOSPC else (exc.strerror or str(exc))
        status, code, message = "failed", EXIT_FAILED, f"writing {path} failed: {reason}"
    except Exception as exc:  # the run failed: keep the file, say why
        status, code, message = "failed", EXIT_FAILED, f"{type(exc).__name__}: {exc}"
    finally:
        try:
            rig.outputs.safe_state()
        except Exception as exc:  # the device may be gone: say so, keep the file
            message = message or f"could not put the rig in its safe state: {exc}"
            status, code = "failed", EXIT_FAILED
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            try:
                rig.close()
            except Exception as exc:
                message = message or f"closing the rig failed: {exc}"
                status, code = "failed", EXIT_FAILED
            if writer is not None:
                try:
                    if message and status != "complete":
                        writer.append_event(session.t_s if session else 0.0,
                                            "abort" if status == "aborted" else "error", message)
                except Exception:
                    pass
                try:
                    writer.close(status)
                except Exception as exc:  # e.g. disk full: the SWMR file stays readable
                    message = message or f"closing {path} failed: {exc}"
                    status, code = "failed", EXIT_FAILED
    if writer is None:
        raise RunFailed(message or "the run could not start")
    return RunOutcome(path, name.format(), status, code, message)
