"""Figures of a run file: the glue between :class:`RunFile` and :mod:`pamrig.analysis`."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from drivers.rigs.motor import RPM_PER_VOLT

from . import analysis as an
from .kinds import get, metric_keys
from .runfile import RunFile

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


def ring_figures(prefix: str, r: an.RingDown) -> dict:
    """The figures of a ring-down (``theta``, ``damping_ratio``, ``frequency_hz``), keys prefixed."""
    return {f"{prefix}theta": r.theta, f"{prefix}damping_ratio": r.damping_ratio,
            f"{prefix}frequency_hz": r.frequency_hz}


def optocoupler_edges(run: RunFile, t_from: float, t_to: float) -> np.ndarray | None:
    """Times of the optocoupler's edges (half-turns), when its signal was recorded."""
    if "optocoupler" not in run.signal_names:
        return None
    ds = run.dataset("optocoupler")
    fs = float(ds.attrs["sample_rate_hz"])
    a, b = int(max(0, t_from * fs)), int(min(ds.shape[0], t_to * fs))
    lit = np.asarray(ds[a:b]) > 2.5   # a 0 / 5 V signal
    return (a + 1 + np.flatnonzero(lit[1:] != lit[:-1])) / fs


def analyze_run(run: RunFile, source: str = "tacho") -> FileAnalysis:
    """All figures of a run, by its kind; ``source="sim"`` uses the simulated true speed.

    Every key of :data:`METRIC_KEYS` is there (None where it does not apply). Only the
    windows each figure needs are read, so a long recording costs little memory. A file
    of a kind that is not registered here has no figures.
    """
    metrics: dict = {k: None for k in METRIC_KEYS}
    details: dict = {}
    kind = get(run.protocol)
    if kind is not None:
        found, details = kind.analyze(run, source)
        metrics.update(found)
    detected = details.pop("detected", {})
    return FileAnalysis(run.name, run.protocol, run.status, metrics, details, detected)


def analyze_path(path) -> FileAnalysis:
    with RunFile(path) as run:
        return analyze_run(run)


def headline(fa: FileAnalysis) -> str:
    """One line of the figures that matter most for this kind."""
    kind = get(fa.protocol)
    return kind.headline(fa.metrics) if kind is not None else ""
