"""Figures of a run file: the glue between :class:`RunFile` and :mod:`pamrig.analysis`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import analysis as an
from .instants import running_instants, vibration_trigger
from .runfile import RunFile, RunFileError
from .validate import damaged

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
    #: why a figure of this protocol is missing, by key (never a bare n/a)
    reasons: dict = field(default_factory=dict)

    def as_json(self) -> dict:
        return {"name": self.name, "protocol": self.protocol, "status": self.status,
                **{k: _clean(v) for k, v in self.metrics.items()},
                "detected": {k: _clean_instant(v) for k, v in self.detected.items()},
                "reasons": {k: self.reasons[k] for k in self.reasons if self.metrics.get(k) is None}}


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
    """Samples ``a:b`` of a speed source in rpm, sliceable without reading the rest."""

    def __init__(self, src, a: int, b: int):
        self.src, self.a, self.b = src, a, b

    def __len__(self) -> int:
        return self.b - self.a

    def __getitem__(self, sl: slice):
        start, stop, _ = sl.indices(len(self))
        return self.src.read(self.a + start, self.a + stop)


@dataclass
class SpeedSource:
    """Where the speed comes from: the tacho (volts times k_n) or the sim's true speed."""

    ds: object
    scale: float
    fs: float
    #: |speed| [rpm] beyond which a sample is damage, not a measurement (None: no check)
    limit: float | None = None
    path: str = ""
    name: str = ""

    def __len__(self) -> int:
        return self.ds.shape[0]

    def index(self, t_s: float) -> int:
        return int(min(max(0, round(t_s * self.fs)), len(self)))

    def window(self, t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
        """``(t_s, speed_rpm)`` between two times (clipped to the recording)."""
        a, b = self.index(t_from), self.index(t_to)
        return np.arange(a, b) / self.fs, self.read(a, b)

    def read(self, a: int, b: int) -> np.ndarray:
        """Samples ``a:b`` as speed [rpm]; a sample no input could have read is refused."""
        v = np.asarray(self.ds[a:b], dtype=float) * self.scale
        if self.limit is not None and len(v):
            bad = ~(np.abs(v) <= self.limit)
            if bad.any():
                i = int(np.flatnonzero(bad)[0])
                raise damaged(self.path, f"{self.name} holds {int(bad.sum())} sample(s) no input range "
                                         f"reads (first {v[i] / self.scale:g} at t = {(a + i) / self.fs:.4f} s)")
        return v

    def view(self, t_from: float, t_to: float) -> SignalView:
        return SignalView(self, self.index(t_from), self.index(t_to))


#: the widest analog input range of the supported devices (USB-6009: +-20 V) [V]
MAX_INPUT_V = 20.0
#: a simulated speed beyond this is damage [rad/s] (about 100 000 rpm)
MAX_SPEED_RAD_S = 1.0e4


def speed_source(run: RunFile, source: str = "tacho") -> SpeedSource:
    if source == "sim":
        ds = run.dataset("speed_rad_s", group="sim")
        return SpeedSource(ds, 30.0 / math.pi, run.sample_rate("speed_rad_s", "sim"), MAX_SPEED_RAD_S * 30.0 / math.pi,
                           str(run.path), "/sim/speed_rad_s")
    ds = run.dataset("tacho_v")
    # the file's k_n and units, as checked on opening (a tacho in mV is converted, never misread)
    scale = float(run.signal_attrs("tacho_v")["rpm_per_volt"]) * run.volts_per_unit("tacho_v")
    return SpeedSource(ds, scale, run.sample_rate("tacho_v"), MAX_INPUT_V * abs(float(
        run.signal_attrs("tacho_v")["rpm_per_volt"])), str(run.path), "/signals/tacho_v")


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


#: the figures each protocol has (a missing one of these always has a reason)
PROTOCOL_KEYS = {
    "vibration": ("theta", "damping_ratio", "frequency_hz"),
    "running": ("omega0_rpm", "ripple_rpm", "non_uniformity", "cycles_to_500rpm", "speed_rpm_at_0p16s",
                "runout_theta", "runout_damping_ratio", "runout_frequency_hz"),
    "arm-step": ("rise_time_s", "overshoot_deg", "steady_state_error_deg", "settling_time_s",
                 "valve_switches_per_s"),
    "arm-sine": ("tracking_rms_deg", "valve_switches_per_s"),
    "arm-sequence": ("valve_switches_per_s",),
}
RING_KEYS = ("theta", "damping_ratio", "frequency_hz")
#: fewer samples than this hold no figure
MIN_SAMPLES = 16


class _Figures:
    """Collects figures, and for each missing one the reason."""

    def __init__(self, protocol: str):
        self.metrics = {k: None for k in METRIC_KEYS}
        self.details: dict = {}
        self.detected: dict = {}
        self.reasons: dict = {}
        self.keys = PROTOCOL_KEYS.get(protocol, ())

    def why(self, keys, reason: str) -> None:
        for k in keys:
            if self.metrics.get(k) is None:
                self.reasons.setdefault(k, reason)

    def attempt(self, keys, fn) -> None:
        """Run ``fn()``; an error in it is the reason of ``keys``, not a traceback."""
        try:
            fn()
        except RunFileError:
            raise
        except Exception as exc:  # a figure that cannot be computed says why
            self.why(keys, f"could not be computed ({type(exc).__name__}: {exc})")

    def result(self, run: RunFile, fallback: str) -> FileAnalysis:
        self.why(self.keys, fallback)
        if not self.keys and run.protocol not in PROTOCOL_KEYS:
            self.reasons["protocol"] = f"no figures are defined for protocol {run.protocol!r}"
        return FileAnalysis(run.name, run.protocol, run.status, self.metrics, self.details,
                            detected=self.detected, reasons=self.reasons)


def analyze_run(run: RunFile, source: str = "tacho") -> FileAnalysis:
    """All figures of a motor run; ``source="sim"`` uses the simulated true speed instead.

    Only the windows each figure needs are read, so a long recording costs little memory.
    A figure that cannot be found gets a reason (``FileAnalysis.reasons``).
    """
    if run.rig == "arm":
        return analyze_arm(run)
    fig = _Figures(run.protocol)
    if run.rig != "motor" or "tacho_v" not in run.signal_names:
        return fig.result(run, f"no analysis for rig {run.rig!r} without a tacho signal")
    src = speed_source(run, source)
    fs = src.fs
    if len(src) < MIN_SAMPLES:
        return fig.result(run, f"only {len(src)} sample(s) recorded")
    events = run.events
    if run.protocol == "vibration":
        t0, fig.detected = vibration_trigger(run, src)
        if t0 is None:
            why = [e.detail for e in events if e.kind == "no_trigger"]
            return fig.result(run, "no release: " + (why[0] if why else
                                                     "no trigger in the file's events nor in the signal"))

        def ring():
            t, v = src.window(t0, t0 + RINGDOWN_S)
            r = an.analyze_ringdown(t, v, fs=fs)
            fig.metrics.update(_ring("", r))
            fig.details["ringdown"] = r
            fig.why(RING_KEYS, _ring_reason(r, "ring-down"))
        fig.attempt(RING_KEYS, ring)
    elif run.protocol == "running":
        acc_keys = ("cycles_to_500rpm", "speed_rpm_at_0p16s")
        ss_keys = ("omega0_rpm", "ripple_rpm", "non_uniformity")
        ro_keys = tuple("runout_" + k for k in RING_KEYS)
        ins = running_instants(run, src)
        fig.detected = ins.detected
        t_off = ins.switch_off_s
        if ins.start_s is not None:
            t_start = ins.start_s

            def accel():
                steady_from = ins.steady_from_s if ins.steady_from_s is not None else math.inf
                t_end = min(t_start + ACCEL_S, t_off if t_off is not None else math.inf,
                            max(steady_from, t_start + 1.0))
                t, v = src.window(max(0.0, t_start - 0.05), t_end)
                acc = an.acceleration(t, v, t_start, fs,
                                      half_turn_times_s=_optocoupler_edges(run, t[0], t_end))
                fig.metrics["cycles_to_500rpm"] = acc.cycles_to_500rpm
                fig.metrics["speed_rpm_at_0p16s"] = acc.speed_rpm_at_0p16s
                fig.details["acceleration"] = acc
                fig.why(("cycles_to_500rpm",), "the speed never reached 500 rpm")
                fig.why(("speed_rpm_at_0p16s",), "the recording ends before 0.16 s after the start")
            fig.attempt(acc_keys, accel)
        else:
            fig.why(acc_keys, "no start: not in the file's events, and the speed never leaves rest")
        s_from, s_to = ins.steady_from_s, ins.steady_to_s
        if s_from is not None and s_to is not None and s_to > s_from:
            def steady():
                ss = an.steady_state(src.view(s_from, s_to), fs, t0_s=s_from)
                fig.metrics.update(omega0_rpm=ss.omega0_rpm, ripple_rpm=ss.ripple_rpm,
                                   non_uniformity=ss.non_uniformity)
                fig.details["steady"] = ss
                fig.why(ss_keys, f"no whole revolution in the steady window ({ss.revolutions} found)")
            fig.attempt(ss_keys, steady)
        else:
            timeout = [e.detail for e in events if e.kind in ("steady_timeout", "error")]
            fig.why(ss_keys, ("no steady state: " + timeout[0]) if timeout else
                    "no steady window: not in the file's events, and the speed is nowhere steady")
        if t_off is not None:
            def runout():
                t, v = src.window(t_off, t_off + RUNOUT_S)
                ro = an.runout(t, v, t_off, fs)
                fig.metrics.update(_ring("runout_", ro))
                fig.details["runout"] = ro
                fig.why(ro_keys, _ring_reason(ro, "run-out"))
            fig.attempt(ro_keys, runout)
        else:
            fig.why(ro_keys, "no switch_off: not in the file's events, nor found in the signal")
    return fig.result(run, "not found in the recording")


def _ring_reason(r: an.RingDown, what: str) -> str:
    used = int(np.sum(r.used)) if r.used is not None and len(r.used) else 0
    if not len(r.peak_times_s):
        return f"no oscillation found in the {what} (no peak above 8x the noise)"
    return f"the {what} holds {used} usable peak(s); at least 3 are needed"


def analyze_arm(run: RunFile, metrics: dict | None = None) -> FileAnalysis:
    """Step and tracking figures of an arm run (``angle_deg`` and the valve events)."""
    fig = _Figures(run.protocol)
    if "angle_deg" not in run.signal_names:
        return fig.result(run, "no angle_deg signal in the file")
    fs = run.sample_rate("angle_deg")
    if run.n_samples("angle_deg") < MIN_SAMPLES:
        return fig.result(run, f"only {run.n_samples('angle_deg')} sample(s) recorded")
    a = run.signal("angle_deg").astype(float)
    t = np.arange(len(a)) / fs
    switches = np.array(run.event_times("valve"))
    targets = [e for e in run.events if e.kind == "target"]
    params = run.parameters
    metrics = fig.metrics

    def arm():
        if run.protocol == "arm-step" and targets:
            r = an.step_response(t, a, targets[0].t_s, float(targets[0].detail), switches)
            metrics.update(rise_time_s=r.rise_time_s, overshoot_deg=r.overshoot_deg,
                           steady_state_error_deg=r.steady_state_error_deg, settling_time_s=r.settling_time_s,
                           valve_switches_per_s=r.valve_switches_per_s)
            fig.details["step"] = r
        elif run.protocol == "arm-sine" and targets:
            t0, amp, period = targets[0].t_s, float(targets[0].detail), float(params.get("period_s", 4.0))
            sel = t >= t0 + 0.5 * period   # after the first half period
            target = amp * np.sin(2 * math.pi * (t - t0) / period)
            metrics["tracking_rms_deg"] = an.tracking_rms_deg(a[sel], target[sel]) if sel.any() else None
            fig.why(("tracking_rms_deg",), "the recording ends within the first half period")
            dur = t[-1] - t0
            metrics["valve_switches_per_s"] = float(np.sum(switches >= t0) / dur) if dur > 0 else None
        elif run.protocol in ("arm-step", "arm-sine"):
            fig.why(fig.keys, "no target event in the file")
        elif len(t):
            metrics["valve_switches_per_s"] = float(len(switches) / (len(t) / fs))
    fig.attempt(fig.keys, arm)
    return fig.result(run, "not found in the recording")


def analyze_path(path) -> FileAnalysis:
    with RunFile(path) as run:
        return analyze_run(run)


def headline(fa: FileAnalysis) -> str:
    """One line of the figures that matter most for this protocol."""
    m = fa.metrics
    missing: list[str] = []

    def f(key, fmt):
        v = m.get(key)
        if v is None:
            reason = fa.reasons.get(key, "not found")
            if reason not in missing:
                missing.append(reason)
            return "n/a"
        return format(v, fmt)
    line = _headline(fa, f)
    return line + (f"  (n/a: {'; '.join(missing)})" if missing else "")


def _headline(fa: FileAnalysis, f) -> str:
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
