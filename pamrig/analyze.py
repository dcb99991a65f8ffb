"""Figures of a run file: the glue between :class:`RunFile` and :mod:`pamrig.analysis`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from drivers import usb6009

from . import analysis as an
from .kinds import Kind, get, metric_keys
from .runfile import Recording, RunFile, RunFileError
from .validate import damaged

#: the keys of ``pamrig analyze --json``: every figure every registered kind declares
METRIC_KEYS = metric_keys()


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

    def as_json(self, peaks: bool = False) -> dict:
        """``pamrig analyze --json``'s object; with ``peaks``, also :meth:`peaks` under ``"peaks"``."""
        doc = {"name": self.name, "protocol": self.protocol, "status": self.status,
               **{k: _clean(v) for k, v in self.metrics.items()},
               "detected": {k: _clean_instant(v) for k, v in self.detected.items()},
               "reasons": {k: self.reasons[k] for k in self.reasons if self.metrics.get(k) is None}}
        if peaks:
            doc["peaks"] = self.peaks()
        return doc

    def peaks(self) -> dict[str, list[dict]]:
        """The peaks of each ring-down the figures came from (``ringdown``, ``runout``), as
        ``--peaks`` lists them: ``{"t_s", "rpm" (the speed less the ring-down's offset), "used"}``;
        an empty list where none was found."""
        return {label: [{"t_s": float(t), "rpm": float(v), "used": bool(u)}
                        for t, v, u in zip(r.peak_times_s, r.peak_values, r.used)]
                for label, r in self.details.items() if hasattr(r, "peak_times_s")}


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

    ds: Any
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


#: the widest analog input range of the supported devices (the USB-6009's) [V]
MAX_INPUT_V = max(usb6009.DIFF_RANGES_V)
#: a simulated speed beyond this is damage [rad/s] (about 100 000 rpm)
MAX_SPEED_RAD_S = 1.0e4


def speed_source(run: Recording, source: str = "tacho") -> SpeedSource:
    if source == "sim":
        ds = run.dataset("speed_rad_s", group="sim")
        return SpeedSource(ds, 30.0 / math.pi, run.sample_rate("speed_rad_s", "sim"), MAX_SPEED_RAD_S * 30.0 / math.pi,
                           str(run.path), "/sim/speed_rad_s")
    ds = run.dataset("tacho_v")
    # the file's k_n and units, as checked on opening (a tacho in mV is converted, never misread)
    scale = float(run.signal_attrs("tacho_v")["rpm_per_volt"]) * run.volts_per_unit("tacho_v")
    return SpeedSource(ds, scale, run.sample_rate("tacho_v"), MAX_INPUT_V * abs(float(
        run.signal_attrs("tacho_v")["rpm_per_volt"])), str(run.path), "/signals/tacho_v")


def speed_rpm(run: Recording) -> tuple[np.ndarray, np.ndarray, float]:
    """``(t_s, speed_rpm, fs)`` of the whole recording, from the tacho and the file's k_n."""
    src = speed_source(run)
    t, v = src.window(0.0, len(src) / src.fs)
    return t, v, src.fs


def ring_figures(prefix: str, r: an.RingDown) -> dict:
    """The figures of a ring-down (``theta``, ``damping_ratio``, ``frequency_hz``), keys prefixed."""
    return {f"{prefix}theta": r.theta, f"{prefix}damping_ratio": r.damping_ratio,
            f"{prefix}frequency_hz": r.frequency_hz}


def optocoupler_edges(run: Recording, t_from: float, t_to: float) -> np.ndarray | None:
    """Times of the optocoupler's edges (half-turns), when its signal was recorded."""
    if "optocoupler" not in run.signal_names:
        return None
    ds = run.dataset("optocoupler")
    fs = float(ds.attrs["sample_rate_hz"])
    a, b = int(max(0, round(t_from * fs))), int(min(ds.shape[0], round(t_to * fs)))
    lit = np.asarray(ds[a:b]) > 2.5   # a 0 / 5 V signal
    return (a + 1 + np.flatnonzero(lit[1:] != lit[:-1])) / fs


RING_KEYS = ("theta", "damping_ratio", "frequency_hz")
#: fewer samples than this hold no figure
MIN_SAMPLES = 16


class Figures:
    """Collects a kind's figures, and for each missing one the reason (never a bare n/a)."""

    def __init__(self, kind: Kind | None):
        self.metrics: dict = {k: None for k in METRIC_KEYS}
        self.details: dict = {}
        self.detected: dict = {}
        self.reasons: dict = {}
        self.keys: tuple[str, ...] = tuple(kind.figures) if kind is not None else ()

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

    def result(self, run: Recording, fallback: str) -> FileAnalysis:
        self.why(self.keys, fallback)
        return FileAnalysis(run.name, run.protocol, run.status, self.metrics, self.details,
                            detected=self.detected, reasons=self.reasons)


def tacho_source(run: Recording, source: str, fig: Figures) -> SpeedSource | None:
    """The speed of a motor run, or None with the reason given to every figure."""
    if "tacho_v" not in run.signal_names:
        fig.why(fig.keys, f"no analysis for rig {run.rig!r} without a tacho signal")
        return None
    src = speed_source(run, source)
    if len(src) < MIN_SAMPLES:
        fig.why(fig.keys, f"only {len(src)} sample(s) recorded")
        return None
    return src


def analyze_run(run: Recording, source: str = "tacho") -> FileAnalysis:
    """All figures of a run, by its kind; ``source="sim"`` uses the simulated true speed.

    Every key of :data:`METRIC_KEYS` is there (None where it does not apply). Only the
    windows each figure needs are read, so a long recording costs little memory. A figure
    that cannot be found gets a reason (``FileAnalysis.reasons``).
    """
    kind = get(run.protocol)
    fig = Figures(kind)
    if kind is None:
        fig.reasons["protocol"] = f"no figures are defined for protocol {run.protocol!r}"
    else:
        kind.analyze(run, source, fig)
    return fig.result(run, "not found in the recording")


def ring_reason(r: an.RingDown, what: str) -> str:
    """Why a ring-down has no figures."""
    used = int(np.sum(r.used)) if r.used is not None and len(r.used) else 0
    if not len(r.peak_times_s):
        return f"no oscillation found in the {what} (no peak above 8x the noise)"
    need = f"at least {r.min_peaks} are needed" + (f", the second {an.CLEAR:g}x clear of the noise threshold"
                                                  if r.min_peaks == 2 else "")
    return f"the {what} holds {used} usable peak(s); {need}"


def analyze_path(path) -> FileAnalysis:
    with RunFile(path) as run:
        return analyze_run(run)


def headline(fa: FileAnalysis) -> str:
    """One line of the figures that matter most for this kind; why any is missing."""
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
    kind = get(fa.protocol)
    line = kind.headline(f) if kind is not None else ""
    return line + (f"  (n/a: {'; '.join(missing)})" if missing else "")
