"""Figures of a run file: the glue between :class:`RunFile` and :mod:`pamrig.analysis`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import analysis as an
from .runfile import RunFile

METRIC_KEYS = (
    "theta", "damping_ratio", "frequency_hz",
    "omega0_rpm", "ripple_rpm", "non_uniformity", "cycles_to_500rpm", "speed_rpm_at_0p16s",
    "runout_theta", "runout_damping_ratio", "runout_frequency_hz",
)


@dataclass
class FileAnalysis:
    """The figures of one file (``metrics``: the CLI contract's keys) and what they came from."""

    name: str
    protocol: str
    status: str
    metrics: dict
    details: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"name": self.name, "protocol": self.protocol, "status": self.status,
                **{k: _clean(v) for k, v in self.metrics.items()}}


def _clean(v):
    if v is None:
        return None
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def speed_rpm(run: RunFile) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t_s, speed_rpm, fs)`` from the tacho voltage and the file's k_n."""
    u = run.signal("tacho_v")
    attrs = run.signal_attrs("tacho_v")
    fs = float(attrs["sample_rate_hz"])
    kn = float(attrs.get("rpm_per_volt", 713.0))
    return np.arange(len(u)) / fs, u.astype(float) * kn, fs


def _ring(prefix: str, r: an.RingDown) -> dict:
    return {f"{prefix}theta": r.theta, f"{prefix}damping_ratio": r.damping_ratio,
            f"{prefix}frequency_hz": r.frequency_hz}


def analyze_run(run: RunFile, source: str = "tacho") -> FileAnalysis:
    """All figures of a motor run; ``source="sim"`` uses the simulated true speed instead."""
    metrics = {k: None for k in METRIC_KEYS}
    details: dict = {}
    if run.rig != "motor" or "tacho_v" not in run.signal_names:
        return FileAnalysis(run.name, run.protocol, run.status, metrics, details)
    t, speed, fs = speed_rpm(run)
    if source == "sim":
        speed = run.sim("speed_rad_s").astype(float) * 30.0 / math.pi
        t = np.arange(len(speed)) / fs
    if run.protocol == "vibration":
        trig = run.event_times("trigger")
        i0 = int(np.searchsorted(t, trig[0])) if trig else 0
        r = an.analyse_ringdown(t[i0:], speed[i0:], fs=fs)
        metrics.update(_ring("", r))
        details["ringdown"] = r
    elif run.protocol == "running":
        starts = run.event_times("start")
        offs = run.event_times("switch_off")
        phases = {e.detail: e.t_s for e in run.events if e.kind == "phase"}
        if starts:
            acc = an.acceleration(t, speed, starts[0], fs)
            metrics["cycles_to_500rpm"] = acc.cycles_to_500rpm
            metrics["speed_rpm_at_0p16s"] = acc.speed_rpm_at_0p16s
            details["acceleration"] = acc
        t_off = offs[0] if offs else None
        if "steady" in phases and t_off is not None and t_off > phases["steady"]:
            a, b = np.searchsorted(t, [phases["steady"], t_off])
            ss = an.steady_state(t[a:b], speed[a:b], fs)
            metrics.update(omega0_rpm=ss.omega0_rpm, ripple_rpm=ss.ripple_rpm,
                           non_uniformity=ss.non_uniformity)
            details["steady"] = ss
        if t_off is not None:
            ro = an.runout(t, speed, t_off, fs)
            metrics.update(_ring("runout_", ro))
            details["runout"] = ro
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
    if fa.protocol == "running":
        return (f"omega0 {f('omega0_rpm', '.1f')} rpm, ripple {f('ripple_rpm', '.1f')} rpm, "
                f"lambda {f('non_uniformity', '.4f')}, cycles to 500 rpm {f('cycles_to_500rpm', 'd')}, "
                f"n(0.16 s) {f('speed_rpm_at_0p16s', '.0f')} rpm, run-out theta {f('runout_theta', '.3f')} "
                f"D {f('runout_damping_ratio', '.4f')} f {f('runout_frequency_hz', '.2f')} Hz")
    return ""
