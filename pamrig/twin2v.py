"""The simulated twin on the two-valve motor (rig ``motor-2v``): the part of :mod:`pamrig.twin`
that differs from the 5/2 motor's.

- The running test and the vibration test run as on the 5/2 motor (:mod:`pamrig.twin`:
  the file's settings and times), on the two-valve plant (:class:`TwoValvePlant`): valve 1
  energised from the first sample (muscle 1 holds the shaft, as the protocols do), the fill
  windows the file recorded (``on_1_deg`` ... ``off_2_deg``; a file without them: the
  half-disc's at the name's beta, as ``pamrig run`` uses) commutating from the start to the
  switch-off, then valve 1 alone (muscle 1 pulls the shaft back).
- The speed-controlled test (``p<bar>sp<percent>n<rpm>``) has no times to impose: its
  controller decides when the speed has settled. The twin runs the protocol itself
  (:class:`experiments.speed_control.SpeedControlledRun`, the file's parameters: gain,
  integral time, band, window path, durations) on the simulated rig
  (:class:`sim_backend.backend.SimMotor2VRig`) in memory, so the twin's controller is the
  recording's; it is lined up at the start (its rest ends where the file's does).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from drivers.rigs import motor2v

from .kinds import ParameterError
from .kinds import get as get_kind
from .runfile import Event
from .twin import MemoryDataset, Setup, SetupError, TwinRun

#: the encoder's signal in a run file
ENCODER = motor2v.SIGNAL_NAMES["encoder"]


# ---------------------------------------------------------------- running and vibration tests
def two_valve_changes(run, setup: Setup) -> dict:
    """What a motor-2v file changes in the setup of its running or vibration test: the rig,
    and a running test's fill windows (and, when the file does not record them, that the
    twin assumes the half-disc's)."""
    if run.protocol != "running":
        return {"rig": "motor-2v"}
    windows = windows_of_run(run)
    recorded = windows is not None
    if windows is None:
        from drivers.rigs.motor2v import Commutation
        windows = Commutation.half_disc(setup.beta_deg)
    assumed = "" if recorded else (f"fill windows the half-disc's at beta {setup.beta_deg:g} deg, as pamrig run "
                                   f"uses without window options (on_1_deg ... off_2_deg)")
    return {"rig": "motor-2v", "windows": windows, "assumed": assumed}


def windows_of_run(run):
    """The fill windows a motor-2v running test's file recorded (None: it records none)."""
    from .kinds.running import windows_of

    try:
        return windows_of(run.parameters or {})
    except ValueError as exc:
        raise SetupError(f"{run.name}: the file's fill windows: {exc}") from None


class TwoValvePlant:
    """The two-valve plant driven through the two inputs of the 5/2 twin's plant: at rest
    valve 1 energised (muscle 1 on supply holds the shaft, as the protocols do on motor-2v);
    ``set_optocoupler_supply(True)`` starts commutating with the fill windows (the running
    test's start), ``False`` stops it and energises valve 1 again (its switch-off)."""

    def __init__(self, params, settings, fs: float, commutation=None):
        from sim_backend.motor2v import Motor2VPlant
        self.plant = Motor2VPlant(params, settings, fs, commutation=commutation)
        self.plant.set_valve(1, True)

    def advance(self, n: int) -> np.ndarray:
        return self.plant.advance(n)

    def set_optocoupler_supply(self, on: bool) -> None:
        self.plant.commutate(bool(on))
        if not on:
            self.plant.set_valve(1, True)


def plant_maker(setup: Setup):
    """``make_plant(params, settings, fs)`` of :func:`pamrig.twin.simulate_twin` for this setup."""
    def make(params, settings, fs):
        return TwoValvePlant(params, settings, fs, setup.windows)
    return make


def on_two_valves(run: TwinRun, setup: Setup) -> TwinRun:
    """The twin's run as the two-valve motor's (its rig, and the windows among its parameters)."""
    windows = setup.windows.as_dict() if setup.windows is not None else {}
    return replace(run, rig="motor-2v", parameters={**run.parameters, **windows})


# ---------------------------------------------------------------- the speed-controlled test
#: how much longer than the file the twin of a speed-controlled test without a stated run-out runs
#: out (its recording is cut at the file's end)
RUNOUT_MARGIN_S = 0.25


def speed_setup(name, given: dict | None = None) -> Setup:
    """The speed-controlled test of a parsed name, with the kind's parameters (``given``:
    options as a file records them; the kind's defaults for the rest)."""
    kind = _speed_kind()
    opts = {p.name for p in kind.options}
    try:
        values = kind.values(name, {k: v for k, v in (given or {}).items() if k in opts})
    except ParameterError as exc:
        raise SetupError(f"{name.format()}: {exc}") from None
    return Setup(name=name.base, protocol="speed", pressure_bar=float(name.pressure_bar),
                 spindle_pct=float(name.spindle_pct), rig="motor-2v", t_start=float(values["rest_s"]),
                 values=_frozen(values), sample_rate_hz=motor2v.SAMPLE_RATE_HZ, block_s=motor2v.BLOCK_S)


def _speed_kind():
    kind = get_kind("speed")
    if kind is None:  # pragma: no cover - a built-in kind
        raise RuntimeError("no experiment kind 'speed' is registered")
    return kind


def _frozen(values: dict) -> tuple:
    return tuple(sorted(values.items()))


def _speed_name(run):
    """The parsed name of a speed-controlled file: its name, else its parameters."""
    from .kinds.speed import SpeedName
    from .names import NameError_, parse
    try:
        name = parse(run.name)
        if isinstance(name, SpeedName):
            return name
    except NameError_:
        pass
    p = run.parameters or {}
    try:
        return SpeedName(float(p["pressure_bar"]), int(p["spindle_pct"]), int(p["speed_setpoint_rpm"]))
    except (KeyError, TypeError, ValueError):
        raise SetupError(f"{run.name}: neither its name nor its parameters say the experiment "
                         f"(pressure_bar, spindle_pct and speed_setpoint_rpm)") from None


def speed_setup_from_run(run) -> Setup:
    """The speed-controlled test of a run file: its name and parameters, its start (the
    file's event, else found in the signal); the run-out and hold as long as the file's
    when its parameters do not say."""
    from .analyze import speed_source
    from .instants import describe_detected
    from .kinds.speed import hold_instants

    if run.rig != "motor-2v":
        raise SetupError(f"{run.name}: a speed-controlled test recorded on the rig {run.rig!r}; it runs on the "
                         f"two-valve motor only: allowed: runs on the rig 'motor-2v'")
    params = run.parameters or {}
    s = speed_setup(_speed_name(run), params)
    src = speed_source(run)
    length = len(src) / src.fs
    ins = hold_instants(run, src)   # as the analysis finds them
    if ins.start_s is None:
        raise SetupError(f"{run.name}: no start in the file's events nor in its signal, so the twin cannot be "
                         f"lined up with it")
    values = dict(s.values)
    if "runout_s" not in params and ins.switch_off_s is not None:
        # the found switch-off comes a little after the true one: run out past the file's end, and
        # the twin's recording is cut at it (a ring-down's figures depend on where it ends)
        values["runout_s"] = max(0.0, length - ins.switch_off_s) + RUNOUT_MARGIN_S
    if "hold_s" not in params and ins.switch_off_s is not None and ins.steady_from_s is not None:
        values["hold_s"] = max(s.block_s, ins.switch_off_s - ins.steady_from_s)
    detected = ins.detected
    missing = [p.name for p in _speed_kind().options if p.name not in params and p.name not in
               ("rest_s", "runout_s", "hold_s")]
    assumed = ("the speed controller's and the test's defaults for " + ", ".join(missing)) if missing else ""
    block_s = _block_s(run)
    if block_s is None:
        block_s = s.block_s
        assumed = ", ".join(filter(None, (assumed, f"the controller's block of {block_s:g} s (the file's "
                                                    f"configuration does not say it)")))
    return replace(s, assumed=assumed, block_s=block_s, t_start=ins.start_s, t_steady=ins.steady_from_s,
                   t_off=ins.switch_off_s, t_end=length, values=_frozen(values), sample_rate_hz=src.fs,
                   detected=describe_detected(detected) if detected else "", found=tuple(detected))


def _block_s(run) -> float | None:
    """The block length the run was read in (the controller updates once a block), from the
    configuration the file records; None if it does not say."""
    try:
        v = (run.config or {})["rigs"][run.rig]["block_s"]
    except (KeyError, TypeError, AttributeError):
        return None
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) and 0 < v < 10 else None


@dataclass
class SpeedTwinRun(TwinRun):
    """The twin's speed-controlled run: the tacho, and the encoder's count as the rig streams it."""

    encoder_counts: np.ndarray | None = None

    def dataset(self, name: str, group: str = "signals") -> MemoryDataset:
        if group == "signals" and name == ENCODER and self.encoder_counts is not None:
            return MemoryDataset(self.encoder_counts, sample_rate_hz=self.sample_rate_hz,
                                 counts_per_rev=float(motor2v.COUNTS_PER_REV))
        return super().dataset(name, group)


class _Recorder:
    """A session's sink in memory: the blocks' signals, the simulated true speed, the events."""

    def __init__(self) -> None:
        self.blocks: list[np.ndarray] = []
        self.speed: list[np.ndarray] = []
        self.events: list[Event] = []

    def append_block(self, data: np.ndarray, sim_states: dict | None = None) -> None:
        self.blocks.append(data.copy())
        self.speed.append(np.array(sim_states["speed_rad_s"], dtype=float) if sim_states else
                          np.full(data.shape[1], np.nan))

    def append_event(self, t_s: float, kind: str, detail: str = "") -> None:
        self.events.append(Event(float(t_s), kind, detail))


#: the events the analysis of a speed-controlled test reads, by the instant they give
_INSTANT_EVENTS = {"start": ("start", None), "switch_off": ("switch_off", None), "steady": ("phase", "hold")}


def simulate_speed(setup: Setup, params, seed: int | None) -> SpeedTwinRun:
    """The speed-controlled protocol run on the simulated two-valve rig with ``params``,
    recorded in memory from its first sample; the rest ends at the setup's start (the
    protocol rests in whole blocks: the rest's first samples are left out to land on it)."""
    from drivers import default_wiring
    from experiments.base import Session
    from sim_backend.backend import SimMotor2VRig

    from .names import parse

    (t_start,) = setup.need("t_start")
    values = {**dict(setup.values), "rest_s": t_start}
    experiment = _speed_kind().protocol(parse(setup.name), values)
    wiring = replace(default_wiring("motor-2v"), sample_rate_hz=setup.sample_rate_hz, block_s=setup.block_s)
    rig = SimMotor2VRig(wiring, parameters=params, seed=seed)
    rec = _Recorder()
    try:
        rig.apply_manual_settings(experiment.manual_settings())
        session = Session(rig, rec)
        experiment.run(session)
        if session.failure is not None:   # as the runner closes a failed run: the reason among the events
            session.event("error", session.failure)
        roles = session.roles
    finally:
        rig.close()
    data = np.concatenate(rec.blocks, axis=1) if rec.blocks else np.empty((len(roles), 0))
    fs = setup.sample_rate_hz
    started = [e.t_s for e in rec.events if e.kind == "start"]
    crop = int(round(max(0.0, started[0] - t_start) * fs)) if started else 0
    shift = crop / fs
    # a switch-off found in the file's signal: the twin's lands on it (pamrig.twin.twin_analysis), and
    # its recording ends where the file's does; else the protocol's run-out ends it
    t_end = setup.t_end if "switch_off" in setup.found else None
    end = data.shape[1] if t_end is None else min(data.shape[1], crop + int(round(t_end * fs)))
    events = [Event(max(0.0, e.t_s - shift), e.kind, e.detail) for e in rec.events
              if not _lacked(e, setup.found) and e.t_s - shift <= (end - crop) / fs]
    speed = np.concatenate(rec.speed)[crop:end] if rec.speed else np.empty(0)
    return SpeedTwinRun(setup.name, "speed", fs, data[roles.index("tacho"), crop:end], speed, events, values,
                        rpm_per_volt=params.rpm_per_volt, rig="motor-2v",
                        status="failed" if session.failure is not None else "complete",
                        signal_names=("tacho_v", ENCODER), encoder_counts=data[roles.index("encoder"), crop:end])


def _lacked(e: Event, found: tuple[str, ...]) -> bool:
    """An event of an instant the measured file lacked (found in its signal instead): the
    twin's run leaves it out, so analyze finds it in the twin's signal the same way."""
    return any(e.kind == kind and (detail is None or e.detail == detail)
               for instant, (kind, detail) in _INSTANT_EVENTS.items() if instant in found)
