"""The simulated twin of a motor experiment, and its figures as ``pamrig analyze`` computes them.

A :class:`Setup` says what the experiment is: the settings (pressure, throttle,
half-disc, displacement) and its timing. It comes from a name (``p7a20``,
``p8a05sp57``: the protocol's own phase durations, the steady state detected as
the protocol detects it) or from a run file (its settings and its events' times,
so the twin lines up with the recording: at the start for a running test, at the
trigger for a vibration test).

:func:`simulate_twin` runs the crank-motor plant without its flows and forces
(only the angle and the speed are kept) and makes the tacho signal the simulated
rig would record (its offset, noise with a fixed seed and the ADC's 14 bits); it
returns an in-memory run that :func:`pamrig.analyze.analyze_run` reads like a
file, so the twin's figures are computed by the very code ``pamrig analyze`` uses.

Runs of the two-valve motor (rig ``motor-2v``) are twinned too: their running and
vibration tests on its plant with the fill windows the file recorded, its
speed-controlled test by running the protocol and its controller on the simulated rig
(:mod:`pamrig.twin2v`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from drivers.rigs import motor as facts

from .analyze import FileAnalysis, analyze_run
from .kinds import get as get_kind
from .runfile import Event


def _figures_of(protocol: str) -> tuple[str, ...]:
    kind = get_kind(protocol)
    if kind is None:  # pragma: no cover - the motor's kinds are built in
        raise RuntimeError(f"no experiment kind {protocol!r} is registered")
    return tuple(k for k in kind.figures if k not in kind.sim_figures)


#: the figures ``pamrig analyze`` gives for each motor protocol from a measurement (the kinds' declarations)
FIGURE_KEYS = {k: _figures_of(k) for k in ("vibration", "running", "speed")}
#: the rigs the twin simulates: the 5/2 crank motor, and its two-valve variant (:mod:`pamrig.twin2v`)
TWIN_RIGS = ("motor", "motor-2v")
#: the tacho input's range on the lab's wiring [V] (its ADC steps are part of the signal)
TACHO_RANGE_V = float(facts.DEFAULT_CHANNELS["tacho"]["range_v"])
#: seed of the twin's tacho noise: the same noise for every parameter set, so a fit sees smooth figures
TWIN_SEED = 0


class SetupError(ValueError):
    """The experiment cannot be set up from this name or file; one line says why."""


@dataclass(frozen=True)
class Setup:
    """One motor experiment as the twin runs it (times in seconds from the recording's start).

    The phase durations are the protocol's (:func:`protocol_durations`); those of the
    other protocol are None."""

    name: str
    protocol: str
    pressure_bar: float
    spindle_pct: float = 100.0
    beta_deg: float = 0.0
    displacement_deg: float = 0.0
    # running test: start, steady phase (None: detected as the protocol does), switch-off, end
    t_start: float | None = None
    t_steady: float | None = None
    t_off: float | None = None
    t_end: float | None = None
    max_accel_s: float | None = None
    steady_s: float | None = None
    runout_s: float | None = None
    steady_tolerance: float | None = None
    steady_window_s: float | None = None
    # vibration test: the trigger's time in the recording and what follows it
    t_trigger: float | None = None
    pre_trigger_s: float | None = None
    ringdown_s: float | None = None
    release_after_s: float | None = None
    trigger_rpm: float | None = None
    sample_rate_hz: float = facts.SAMPLE_RATE_HZ
    block_s: float = facts.BLOCK_S
    #: instants of a run file found in its signal because its events lacked them (words), and
    #: their kinds: the twin's run leaves those events out, so analyze finds them the same way
    detected: str = ""
    found: tuple[str, ...] = ()
    #: the rig: the 5/2 motor, or the two-valve motor (``motor-2v``), whose fill windows
    #: (a :class:`drivers.rigs.motor2v.Commutation`) a running test's file recorded
    rig: str = "motor"
    windows: Any = None
    #: the speed-controlled test: every parameter value of its kind, as sorted (key, value) pairs
    values: tuple = ()
    #: what the twin assumed because the run file did not say it (words; empty: nothing)
    assumed: str = ""

    @property
    def figure_keys(self) -> tuple[str, ...]:
        return FIGURE_KEYS[self.protocol]

    def need(self, *attrs: str) -> tuple[float, ...]:
        """The values of these times and durations, or :class:`SetupError` naming those this
        setup lacks (each protocol's setup has its own; the other protocol's are None)."""
        values = tuple(getattr(self, a) for a in attrs)
        missing = [a for a, v in zip(attrs, values) if v is None]
        if missing:
            raise SetupError(f"{self.name}: the {self.protocol} test's setup has no {', '.join(missing)}")
        return values


#: the protocol's attributes the twin follows (the running test's rest is the twin's t_start)
_DURATIONS = ("rest_s", "max_accel_s", "steady_s", "runout_s", "steady_tolerance", "steady_window_s",
              "pre_trigger_s", "ringdown_s", "release_after_s", "trigger_rpm")


def protocol_durations(name) -> dict:
    """The phase durations ``pamrig run`` uses for this parsed name (one source: the protocol)."""
    from .runner import build_experiment
    _kind, _values, exp = build_experiment(name, {})
    out = {k: float(getattr(exp, k)) for k in _DURATIONS if hasattr(exp, k)}
    if "rest_s" in out:
        out["t_start"] = out.pop("rest_s")
    return out


def _parsed(text: str):
    from .kinds.speed import SpeedName
    from .names import NameError_, RunningName, VibrationName, parse
    try:
        name = parse(text)
    except NameError_ as exc:
        raise SetupError(str(exc)) from None
    if not isinstance(name, (RunningName, VibrationName, SpeedName)):
        raise SetupError(f"{text}: not a motor experiment (running test p<bar>a<setting>sp<percent>, "
                         f"vibration test p<bar>a<degrees>, speed-controlled test p<bar>sp<percent>n<rpm>)")
    return name


def _setup(name) -> Setup:
    if name.protocol == "speed":
        from .twin2v import speed_setup
        return speed_setup(name)
    base = dict(name=name.base, protocol=name.protocol, pressure_bar=float(name.pressure_bar),
                **protocol_durations(name))
    if name.protocol == "running":
        return Setup(spindle_pct=float(name.spindle_pct), beta_deg=float(name.beta_deg), **base)
    return Setup(displacement_deg=float(name.displacement_deg), **base)


def setup_from_name(text: str) -> Setup:
    """The experiment a lab name stands for, timed as ``pamrig run`` times it."""
    return _setup(_parsed(text))


def _name_from_parameters(run):
    """The experiment of a file whose name is not the lab's, from its parameters."""
    from .names import RunningName, VibrationName
    p = run.parameters or {}
    try:
        if run.protocol == "running":
            setting = float(p["setting"]) if "setting" in p else float(p["beta_deg"]) / facts.BETA_DEG_PER_SETTING
            return RunningName(float(p["pressure_bar"]), setting, int(p["spindle_pct"]))
        if run.protocol == "vibration":
            return VibrationName(float(p["pressure_bar"]), int(p["displacement_deg"]))
    except (KeyError, TypeError, ValueError):
        pass
    raise SetupError(f"{run.name}: neither its name nor its parameters say the experiment "
                     f"(pressure_bar and spindle_pct, beta_deg or displacement_deg)")


class _Events:
    """A run with its events readable even when the file has none."""

    def __init__(self, run):
        self._run = run
        try:
            self.events = list(run.events)
        except (KeyError, OSError):
            self.events = []

    def event_times(self, kind: str) -> list[float]:
        return [e.t_s for e in self.events if e.kind == kind]


def _check_twinnable(run) -> None:
    """:class:`SetupError` unless the twin runs this file's rig and protocol and it has a tacho."""
    if run.rig not in TWIN_RIGS:
        raise SetupError(f"{run.name}: a run on the rig {run.rig!r}; the simulated twin is the crank motor's: "
                         f"allowed: runs on the rigs {' and '.join(repr(r) for r in TWIN_RIGS)}")
    if run.protocol not in FIGURE_KEYS:
        raise SetupError(f"{run.name}: protocol {run.protocol!r}; the twin runs: {', '.join(FIGURE_KEYS)}")
    if "tacho_v" not in run.signal_names:
        raise SetupError(f"{run.name}: no tacho_v signal to compare with")


def setup_from_run(run) -> Setup:
    """The experiment of a motor run file: its settings (the file's parameters, else its
    name) and its timing (its events; where they are missing, the instants
    :mod:`pamrig.instants` finds in the signal). One line (:class:`SetupError`) if it
    cannot be set up."""
    from .analyze import speed_source
    from .instants import describe_detected, running_instants, vibration_trigger

    _check_twinnable(run)
    if run.protocol == "speed":
        from .twin2v import speed_setup_from_run
        return speed_setup_from_run(run)
    try:
        s = setup_from_name(run.name)
    except SetupError:
        s = _setup(_name_from_parameters(run))
    if s.protocol != run.protocol:
        raise SetupError(f"{run.name}: the name says a {s.protocol} test, the file a {run.protocol} test")
    p = run.parameters or {}
    changes: dict[str, Any] = {k: float(p[k]) for k in ("pressure_bar", "spindle_pct", "beta_deg", "displacement_deg",
                                        "max_accel_s", "steady_s", "runout_s", "pre_trigger_s",
                                        "ringdown_s", "release_after_s", "trigger_rpm")
               if isinstance(p.get(k), (int, float)) and not isinstance(p.get(k), bool)}
    src = speed_source(run)
    length = len(src) / src.fs
    events = _Events(run)
    if run.protocol == "running":
        ins = running_instants(events, src)
        if ins.start_s is None or ins.switch_off_s is None:
            missing = " and ".join(k for k, v in (("start", ins.start_s), ("switch-off", ins.switch_off_s))
                                   if v is None)
            raise SetupError(f"{run.name}: no {missing} in the file's events nor in its signal, so the twin "
                             f"cannot be lined up with it")
        changes.update(t_start=ins.start_s, t_steady=ins.steady_from_s, t_off=ins.switch_off_s, t_end=length)
        detected = ins.detected
    else:
        t_trig, detected = vibration_trigger(events, src)
        if t_trig is None:
            raise SetupError(f"{run.name}: no trigger in the file's events nor in its signal (the shaft never "
                             f"moved?), so the twin cannot be lined up with it")
        changes.update(t_trigger=t_trig, ringdown_s=max(0.0, length - t_trig))
    if run.rig == "motor-2v":
        from .twin2v import two_valve_changes
        changes.update(two_valve_changes(run, s))
    return replace(s, sample_rate_hz=src.fs, detected=describe_detected(detected) if detected else "",
                   found=tuple(detected), **changes)


# ---------------------------------------------------------------- an in-memory run
class MemoryDataset:
    """A signal in memory as analyze reads an HDF5 dataset: shape, attrs, slices (the twin's runs)."""

    def __init__(self, data: np.ndarray, **attrs):
        self.data = data
        self.attrs = attrs
        self.shape = data.shape

    def __getitem__(self, item):
        return self.data[item]

    def __len__(self) -> int:
        return len(self.data)


@dataclass
class TwinRun:
    """A simulated recording in memory, readable by :func:`pamrig.analyze.analyze_run`."""

    name: str
    protocol: str
    sample_rate_hz: float
    tacho_v: np.ndarray
    speed_rad_s: np.ndarray
    events: list
    parameters: dict
    rpm_per_volt: float = facts.RPM_PER_VOLT
    rig: str = "motor"
    status: str = "complete"
    signal_names: tuple = ("tacho_v",)

    def dataset(self, name: str, group: str = "signals") -> MemoryDataset:
        if group == "sim" and name == "speed_rad_s":
            return MemoryDataset(self.speed_rad_s, sample_rate_hz=self.sample_rate_hz)
        if group == "signals" and name == "tacho_v":
            return MemoryDataset(self.tacho_v, sample_rate_hz=self.sample_rate_hz, rpm_per_volt=self.rpm_per_volt)
        raise KeyError(f"no {group} dataset {name!r} in the twin")

    def event_times(self, kind: str) -> list[float]:
        return [e.t_s for e in self.events if e.kind == kind]

    # what analyze reads of a RunFile besides the datasets
    @property
    def path(self) -> str:
        return f"<twin of {self.name}>"

    def signal_attrs(self, name: str) -> dict:
        return dict(self.dataset(name).attrs, units="V")

    def volts_per_unit(self, name: str) -> float:
        return 1.0

    def sample_rate(self, name: str, group: str = "signals") -> float:
        return self.sample_rate_hz

    def n_samples(self, name: str = "tacho_v") -> int:
        return len(self.tacho_v)

    def signal(self, name: str) -> np.ndarray:
        return self.dataset(name).data

    @property
    def t_s(self) -> np.ndarray:
        return np.arange(len(self.tacho_v)) / self.sample_rate_hz

    @property
    def speed_rpm(self) -> np.ndarray:
        """The tacho's speed, as analyze reads it."""
        return self.tacho_v * self.rpm_per_volt


def _tacho(omega: np.ndarray, params, rng) -> np.ndarray:
    from sim_backend.backend import quantise
    from sim_backend.motor import RAD_S_TO_RPM
    v = omega * (RAD_S_TO_RPM / params.rpm_per_volt) + params.offset_v
    if params.noise_v > 0:
        v = v + rng.normal(0.0, params.noise_v, len(v))
    return quantise(v, TACHO_RANGE_V)


def simulate_twin(setup: Setup, params, seed: int | None = TWIN_SEED) -> TwinRun:
    """The twin's recording of ``setup`` with the motor parameters ``params`` (on the two-valve
    motor: its plant, :mod:`pamrig.twin2v`)."""
    if setup.rig == "motor-2v":
        return _simulate_2v(setup, params, seed)
    rng = np.random.default_rng(seed)
    if setup.protocol == "vibration":
        return _simulate_vibration(setup, params, rng)
    return _simulate_running(setup, params, rng)


def _simulate_2v(setup: Setup, params, seed: int | None) -> TwinRun:
    """The two-valve motor: the speed-controlled test runs its protocol on the simulated rig;
    the running and the vibration tests run as on the 5/2 motor, on the two-valve plant."""
    from . import twin2v
    if setup.protocol == "speed":
        return twin2v.simulate_speed(setup, params, seed)
    rng = np.random.default_rng(seed)
    simulate = _simulate_vibration if setup.protocol == "vibration" else _simulate_running
    return twin2v.on_two_valves(simulate(setup, params, rng, twin2v.plant_maker(setup)), setup)


def _simulate_vibration(setup: Setup, params, rng, make_plant=None) -> TwinRun:
    """Displace, release, and keep the ring-down from the pre-trigger on, as the protocol records it
    (``make_plant(params, settings, fs)``: the plant, the 5/2 motor's by default)."""
    from sim_backend.motor import MotorPlant, MotorSettings

    fs = setup.sample_rate_hz
    ringdown_s, trigger_rpm, release_after_s = setup.need("ringdown_s", "trigger_rpm", "release_after_s")
    t_trig = setup.t_trigger if setup.t_trigger is not None else setup.need("pre_trigger_s")[0]
    release = max(release_after_s, t_trig + setup.block_s)
    settings = MotorSettings(configuration="vibration", supply_pressure_bar=setup.pressure_bar,
                             displacement_deg=setup.displacement_deg, release_at_s=release)
    plant = (make_plant or MotorPlant)(params, settings, fs)
    n = _samples(release + 1.0 + ringdown_s, fs)
    omega = plant.advance(n)[:, 1].copy()
    tacho = _tacho(omega, params, rng)
    above = np.flatnonzero(np.abs(tacho * params.rpm_per_volt) > trigger_rpm)
    if not above.size:
        return TwinRun(setup.name, "vibration", fs, tacho[:0], omega[:0],
                       [Event(0.0, "no_trigger", "the shaft never moved")], {})
    k = int(above[0])
    origin = max(0, k - _samples(t_trig, fs))
    end = min(n, k + _samples(ringdown_s, fs))
    events = [Event(0.0, "armed", ""), Event((k - origin) / fs, "trigger", f"|speed| > {trigger_rpm:g} rpm")]
    return TwinRun(setup.name, "vibration", fs, tacho[origin:end], omega[origin:end], _kept(events, setup),
                   {"pressure_bar": setup.pressure_bar, "displacement_deg": setup.displacement_deg},
                   rpm_per_volt=params.rpm_per_volt)


def _samples(t: float, fs: float) -> int:
    return int(round(t * fs))


class _Shaft:
    """The plant advanced sample by sample, its shaft speed kept [rad/s]."""

    def __init__(self, plant, fs: float):
        self.plant, self.fs = plant, fs
        self.chunks: list[np.ndarray] = []
        self.done = 0

    @property
    def t(self) -> float:
        return self.done / self.fs

    def advance(self, n: int) -> np.ndarray:
        chunk = self.plant.advance(n)[:, 1].copy()
        self.chunks.append(chunk)
        self.done += n
        return chunk

    def advance_to(self, t: float) -> None:
        k = _samples(t, self.fs) - self.done
        if k > 0:
            self.advance(k)

    def omega(self) -> np.ndarray:
        return np.concatenate(self.chunks) if self.chunks else np.empty(0)


def _run_to_steady(shaft: _Shaft, setup: Setup, t_start: float) -> float:
    """Run on block by block until the block means are steady as the protocol finds them (or
    the acceleration phase ends); the time reached."""
    from experiments.base import steady
    from sim_backend.motor import RAD_S_TO_RPM

    max_accel_s, window_s, tolerance = setup.need("max_accel_s", "steady_window_s", "steady_tolerance")
    block = max(1, _samples(setup.block_s, shaft.fs))
    window = max(2, int(round(window_s / setup.block_s)))
    means: list[float] = []
    t_limit = t_start + max_accel_s
    while True:
        means = (means + [float(np.mean(shaft.advance(block))) * RAD_S_TO_RPM])[-window:]
        if len(means) == window and steady(means, tolerance):
            break
        if shaft.t >= t_limit - 1e-9:
            break
    return shaft.t


def _simulate_running(setup: Setup, params, rng, make_plant=None) -> TwinRun:
    """Rest, start, accelerate to the steady state, switch off and run out, at the setup's times
    (``make_plant(params, settings, fs)``: the plant, the 5/2 motor's by default)."""
    from sim_backend.motor import MotorPlant, MotorSettings

    fs = setup.sample_rate_hz
    settings = MotorSettings(configuration="running", supply_pressure_bar=setup.pressure_bar,
                             spindle_pct=setup.spindle_pct, beta_deg=setup.beta_deg)
    shaft = _Shaft((make_plant or MotorPlant)(params, settings, fs), fs)
    (t_start,) = setup.need("t_start")
    shaft.advance_to(t_start)
    shaft.plant.set_optocoupler_supply(True)
    events = [Event(0.0, "phase", "rest"), Event(t_start, "start", "optocoupler supply on")]
    if setup.t_steady is None:  # detect the steady state as the protocol does, on block means
        t_steady = _run_to_steady(shaft, setup, t_start)
    else:
        t_steady = setup.t_steady
        shaft.advance_to(t_steady)
    events.append(Event(t_steady, "phase", "steady"))
    t_off = setup.t_off if setup.t_off is not None else t_steady + setup.need("steady_s")[0]
    shaft.advance_to(t_off)
    shaft.plant.set_optocoupler_supply(False)
    events.append(Event(t_off, "switch_off", "optocoupler supply off"))
    shaft.advance_to(setup.t_end if setup.t_end is not None else t_off + setup.need("runout_s")[0])
    omega = shaft.omega()
    return TwinRun(setup.name, "running", fs, _tacho(omega, params, rng), omega, _kept(events, setup),
                   {"pressure_bar": setup.pressure_bar, "spindle_pct": setup.spindle_pct,
                    "beta_deg": setup.beta_deg}, rpm_per_volt=params.rpm_per_volt)


def _kept(events: list, setup: Setup) -> list:
    """The twin's events but those the measured file lacked (found in its signal instead)."""
    def kind(e):
        return "steady" if (e.kind == "phase" and e.detail == "steady") else e.kind
    return [e for e in events if kind(e) not in setup.found or kind(e) == "switch_off"]


#: which time of the setup each instant found in the signal lines up. The switch-off is not
#: re-found: the twin switches off at the instant found in the measured signal and keeps that
#: event (the run-out figures start from the shaft's first reversal, whatever the exact instant)
_ALIGN = {"start": "t_start", "trigger": "t_trigger"}


def twin_analysis(setup: Setup, params, seed: int | None = TWIN_SEED) -> tuple[TwinRun, FileAnalysis]:
    """The twin's run of ``setup`` and its figures. Where the measured file's instants were
    found in its signal, the twin's are found in its own signal the same way, and the twin is
    shifted so that both land on the same times (a second run)."""
    run = simulate_twin(setup, params, seed)
    fa = analyze_run(run)
    shifts = {}
    for kind, attr in _ALIGN.items():
        found, target = fa.detected.get(kind), getattr(setup, attr)
        if kind in setup.found and isinstance(found, float) and target is not None:
            shifts[attr] = target - (found - target)
    hold = _held_to_switch_off(setup, fa, shifts)
    if hold is not None:
        shifts["values"] = hold
    if shifts and all(not isinstance(v, float) or v > 0 for v in shifts.values()):
        run = simulate_twin(replace(setup, **shifts), params, seed)
        fa = analyze_run(run)
    return run, fa


def _held_to_switch_off(setup: Setup, fa: FileAnalysis, shifts: dict) -> tuple | None:
    """The speed-controlled test switches off when its protocol has held the set speed for
    ``hold_s``: where the measured file's switch-off was found in its signal, the hold the
    twin's switch-off lands on it with (the twin's start moved by ``shifts``), else None. The
    run-out starts from wherever the shaft is at the switch-off, so the instant matters."""
    found = fa.detected.get("switch_off")
    if setup.protocol != "speed" or "switch_off" not in setup.found or not isinstance(found, float) \
            or setup.t_off is None:
        return None
    moved = shifts.get("t_start", setup.t_start) - setup.t_start if setup.t_start is not None else 0.0
    values = dict(setup.values)
    values["hold_s"] = max(setup.block_s, float(values["hold_s"]) + (setup.t_off - found) - moved)
    return tuple(sorted(values.items()))


def twin_figures(setup: Setup, params, seed: int | None = TWIN_SEED) -> dict:
    """The figures of the twin's run of ``setup`` (the protocol's keys; None where not found)."""
    _run, fa = twin_analysis(setup, params, seed)
    return {k: _finite(fa.metrics.get(k)) for k in setup.figure_keys}


def _finite(v):
    if v is None:
        return None
    v = float(v)
    return v if math.isfinite(v) else None
