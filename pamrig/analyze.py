"""Figures of a run file: the glue between :class:`RunFile` and :mod:`pamrig.analysis`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.rigs.motor import RPM_PER_VOLT

from . import analysis as an
from .instants import running_instants, vibration_trigger
from .runfile import RunFile

METRIC_KEYS = (
    "theta", "damping_ratio", "frequency_hz",
    "omega0_rpm", "ripple_rpm", "non_uniformity", "cycles_to_500rpm", "speed_rpm_at_0p16s",
    "runout_theta", "runout_damping_ratio", "runout_frequency_hz",
    "rise_time_s", "overshoot_deg", "steady_state_error_deg", "settling_time_s",
    "valve_switches_per_s", "tracking_rms_deg",
)


@dataclass
class FileAnalysis:
    """The figures of one file (``metrics``: the CLI contract's keys) and what they came from."""

    name: str
    protocol: str
    status: str
    metrics: dict
    details: dict = field(default_factory=dict)
    #: instants found in the signal because the file's events lacked them (pamrig.instants)
    detected: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"name": self.name, "protocol": self.protocol, "status": self.status,
                **{k: _clean(v) for k, v in self.metrics.items()},
                "detected": {k: _clean_instant(v) for k, v in self.detected.items()}}


def _clean_instant(v):
    if isinstance(v, (list, tuple)):
        return [_clean(x) for x in v]
    return _clean(v)


def _clean(v):
    if v is None:
        return None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


class SignalView:
    """Samples ``a:b`` of a 1-D dataset, sliceable without reading the rest."""

    def __init__(self, ds, a: int, b: int):
        self.ds, self.a, self.b = ds, a, b

    def __len__(self) -> int:
        return self.b - self.a

    def __getitem__(self, sl: slice):
        start, stop, _ = sl.indices(len(self))
        return self.ds[self.a + start:self.a + stop]


@dataclass
class SpeedSource:
    """Where the speed comes from: the tacho (volts times k_n) or the sim's true speed."""

    ds: object
    scale: float
    fs: float

    def __len__(self) -> int:
        return self.ds.shape[0]

    def index(self, t_s: float) -> int:
        return int(min(max(0, round(t_s * self.fs)), len(self)))

    def window(self, t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, speed_rpm)`` between two times (clipped to the recording)."""
        a, b = self.index(t_from), self.index(t_to)
        return np.arange(a, b) / self.fs, np.asarray(self.ds[a:b], dtype=float) * self.scale

    def view(self, t_from: float, t_to: float) -> SignalView:
        return SignalView(self.ds, self.index(t_from), self.index(t_to))


def speed_source(run: RunFile, source: str = "tacho") -> SpeedSource:
    if source == "sim":
        ds = run.dataset("speed_rad_s", group="sim")
        return SpeedSource(ds, 30.0 / math.pi, float(ds.attrs["sample_rate_hz"]))
    ds = run.dataset("tacho_v")
    return SpeedSource(ds, float(ds.attrs.get("rpm_per_volt", RPM_PER_VOLT)), float(ds.attrs["sample_rate_hz"]))


def speed_rpm(run: RunFile) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t_s, speed_rpm, fs)`` of the whole recording, from the tacho and the file's k_n."""
    src = speed_source(run)
    t, v = src.window(0.0, len(src) / src.fs)
    return t, v, src.fs


def _ring(prefix: str, r: an.RingDown) -> dict:
    return {f"{prefix}theta": r.theta, f"{prefix}damping_ratio": r.damping_ratio,
            f"{prefix}frequency_hz": r.frequency_hz}


def _optocoupler_edges(run: RunFile, t_from: float, t_to: float) -> np.ndarray | None:
    """Times of the optocoupler's edges (half-turns), when its signal was recorded."""
    if "optocoupler" not in run.signal_names:
        return None
    ds = run.dataset("optocoupler")
    fs = float(ds.attrs["sample_rate_hz"])
    a, b = int(max(0, t_from * fs)), int(min(ds.shape[0], t_to * fs))
    lit = np.asarray(ds[a:b]) > 2.5   # a 0 / 5 V signal
    return (a + 1 + np.flatnonzero(lit[1:] != lit[:-1])) / fs


#: how much of a recording each analysis reads at most [s]
RINGDOWN_S, ACCEL_S, RUNOUT_S = 20.0, 10.0, 30.0


def analyze_run(run: RunFile, source: str = "tacho") -> FileAnalysis:
    """All figures of a motor run; ``source="sim"`` uses the simulated true speed instead.

    Only the windows each figure needs are read, so a long recording costs little memory.
    """
    metrics = {k: None for k in METRIC_KEYS}
    details: dict = {}
    if run.rig == "arm":
        return analyze_arm(run, metrics)
    if run.rig != "motor" or "tacho_v" not in run.signal_names:
        return FileAnalysis(run.name, run.protocol, run.status, metrics, details)
    src = speed_source(run, source)
    fs = src.fs
    detected: dict = {}
    if run.protocol == "vibration":
        t0, detected = vibration_trigger(run, src)
        t0 = 0.0 if t0 is None else t0
        t, v = src.window(t0, t0 + RINGDOWN_S)
        r = an.analyze_ringdown(t, v, fs=fs)
        metrics.update(_ring("", r))
        details["ringdown"] = r
    elif run.protocol == "running":
        ins = running_instants(run, src)
        detected = ins.detected
        t_off = ins.switch_off_s
        if ins.start_s is not None:
            t_start = ins.start_s
            steady_from = ins.steady_from_s if ins.steady_from_s is not None else math.inf
            t_end = min(t_start + ACCEL_S, t_off if t_off is not None else math.inf,
                        max(steady_from, t_start + 1.0))
            t, v = src.window(max(0.0, t_start - 0.05), t_end)
            acc = an.acceleration(t, v, t_start, fs, half_turn_times_s=_optocoupler_edges(run, t[0], t_end))
            metrics["cycles_to_500rpm"] = acc.cycles_to_500rpm
            metrics["speed_rpm_at_0p16s"] = acc.speed_rpm_at_0p16s
            details["acceleration"] = acc
        if ins.steady_from_s is not None and ins.steady_to_s is not None and ins.steady_to_s > ins.steady_from_s:
            ss = an.steady_state(src.view(ins.steady_from_s, ins.steady_to_s), fs, t0_s=ins.steady_from_s,
                                 scale=src.scale)
            metrics.update(omega0_rpm=ss.omega0_rpm, ripple_rpm=ss.ripple_rpm,
                           non_uniformity=ss.non_uniformity)
            details["steady"] = ss
        if t_off is not None:
            t, v = src.window(t_off, t_off + RUNOUT_S)
            ro = an.runout(t, v, t_off, fs)
            metrics.update(_ring("runout_", ro))
            details["runout"] = ro
    return FileAnalysis(run.name, run.protocol, run.status, metrics, details, detected)


def analyze_arm(run: RunFile, metrics: dict) -> FileAnalysis:
    """Step and tracking figures of an arm run (``angle_deg`` and the valve events)."""
    details: dict = {}
    if "angle_deg" not in run.signal_names:
        return FileAnalysis(run.name, run.protocol, run.status, metrics, details)
    a = run.signal("angle_deg").astype(float)
    fs = run.sample_rate("angle_deg")
    t = np.arange(len(a)) / fs
    switches = np.array(run.event_times("valve"))
    targets = [e for e in run.events if e.kind == "target"]
    params = run.parameters
    if run.protocol == "arm-step" and targets:
        r = an.step_response(t, a, targets[0].t_s, float(targets[0].detail), switches)
        metrics.update(rise_time_s=r.rise_time_s, overshoot_deg=r.overshoot_deg,
                       steady_state_error_deg=r.steady_state_error_deg, settling_time_s=r.settling_time_s,
                       valve_switches_per_s=r.valve_switches_per_s)
        details["step"] = r
    elif run.protocol == "arm-sine" and targets:
        t0, amp, period = targets[0].t_s, float(targets[0].detail), float(params.get("period_s", 4.0))
        sel = t >= t0 + 0.5 * period   # after the first half period
        target = amp * np.sin(2 * math.pi * (t - t0) / period)
        metrics["tracking_rms_deg"] = an.tracking_rms_deg(a[sel], target[sel]) if sel.any() else None
        dur = t[-1] - t0
        metrics["valve_switches_per_s"] = float(np.sum(switches >= t0) / dur) if dur > 0 else None
    elif len(t):
        metrics["valve_switches_per_s"] = float(len(switches) / (len(t) / fs))
    return FileAnalysis(run.name, run.protocol, run.status, metrics, details)


def analyze_path(path) -> FileAnalysis:
    with RunFile(path) as run:
        return analyze_run(run)


def headline(fa: FileAnalysis) -> str:
    """One line of the figures that matter most for this protocol."""
    m = fa.metrics

    def f(key, fmt):
        v = m.get(key)
        return "n/a" if v is None else format(v, fmt)
    if fa.protocol == "vibration":
        return (f"theta {f('theta', '.3f')}, D {f('damping_ratio', '.4f')}, "
                f"f {f('frequency_hz', '.2f')} Hz")
    if fa.protocol == "arm-step":
        return (f"rise time {f('rise_time_s', '.3f')} s, overshoot {f('overshoot_deg', '.2f')} deg, "
                f"steady-state error {f('steady_state_error_deg', '.2f')} deg, settled after "
                f"{f('settling_time_s', '.2f')} s, {f('valve_switches_per_s', '.1f')} valve switches/s")
    if fa.protocol == "arm-sine":
        return (f"tracking error {f('tracking_rms_deg', '.2f')} deg rms, "
                f"{f('valve_switches_per_s', '.1f')} valve switches/s")
    if fa.protocol == "arm-sequence":
        return f"{f('valve_switches_per_s', '.2f')} valve commands/s"
    if fa.protocol == "running":
        return (f"omega0 {f('omega0_rpm', '.1f')} rpm, ripple {f('ripple_rpm', '.1f')} rpm, "
                f"lambda {f('non_uniformity', '.4f')}, cycles to 500 rpm {f('cycles_to_500rpm', 'd')}, "
                f"n(0.16 s) {f('speed_rpm_at_0p16s', '.0f')} rpm, run-out theta {f('runout_theta', '.3f')} "
                f"D {f('runout_damping_ratio', '.4f')} f {f('runout_frequency_hz', '.2f')} Hz")
    return ""
