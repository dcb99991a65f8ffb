"""Least-squares fits of the MAS-10 muscle to Festo's MuscleSim tables.

The tables ship in ``sim_backend/data`` (see ``data/README.md`` for their source).
The fits are done once per process, in code, from those files: nothing fitted is
pasted into the source.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import numpy as np

BAR = 1e5


def _read_table(name: str) -> list[list[str]]:
    text = resources.files("sim_backend").joinpath("data").joinpath(name).read_text(encoding="utf-8")
    rows = [row for row in csv.reader(io.StringIO(text)) if row and not row[0].startswith("#")]
    return rows


@dataclass(frozen=True)
class ForceTable:
    """MuscleSim's force table in SI: ``force_n[i, j]`` at ``pressure_pa[i]``, ``stroke_m[j]``."""

    pressure_pa: np.ndarray
    stroke_m: np.ndarray
    force_n: np.ndarray


@lru_cache(maxsize=None)
def force_table() -> ForceTable:
    rows = _read_table("musclesim_force_mas10_300.csv")
    header, body = rows[0], rows[1:]
    stroke_m = np.array([float(h.removeprefix("s").removesuffix("mm")) for h in header[1:]]) * 1e-3
    data = np.array([[float(x) for x in row] for row in body])
    return ForceTable(pressure_pa=data[:, 0] * BAR, stroke_m=stroke_m, force_n=data[:, 1:])


@lru_cache(maxsize=None)
def volume_table() -> tuple[np.ndarray, np.ndarray]:
    """``(length_m, volume_m3)`` from MuscleSim's volume table."""
    rows = _read_table("musclesim_volume_mas10_300.csv")
    data = np.array([[float(x) for x in row] for row in rows[1:]])
    return data[:, 0], data[:, 1]


@dataclass(frozen=True)
class ForceFit:
    """Coefficients of ``F = (c12 + c11 P) s^3 + (c22 + c21 P) s^2 + (c32 + c31 P) s + c4 P``."""

    c12: float
    c11: float
    c22: float
    c21: float
    c32: float
    c31: float
    c4: float

    def as_tuple(self) -> tuple[float, ...]:
        return (self.c12, self.c11, self.c22, self.c21, self.c32, self.c31, self.c4)

    def scaled(self, factor: float) -> "ForceFit":
        """The force times ``factor`` (``muscle.force_scale``: a muscle weaker or stronger than MuscleSim's)."""
        return ForceFit(*(c * factor for c in self.as_tuple()))

    def __call__(self, stroke_m, pressure_rel_pa):
        """Force [N], clipped at 0, for arrays or scalars."""
        s = np.asarray(stroke_m, dtype=float)
        p = np.asarray(pressure_rel_pa, dtype=float)
        f = ((self.c12 + self.c11 * p) * s**3 + (self.c22 + self.c21 * p) * s**2
             + (self.c32 + self.c31 * p) * s + self.c4 * p)
        return np.maximum(f, 0.0)


def _force_design(s: np.ndarray, p: np.ndarray) -> np.ndarray:
    return np.column_stack([s**3, p * s**3, s**2, p * s**2, s, p * s, p])


@lru_cache(maxsize=None)
def fit_force() -> ForceFit:
    """Fit the seven coefficients by least squares over the cells where the force is positive."""
    t = force_table()
    p, s = np.meshgrid(t.pressure_pa, t.stroke_m, indexing="ij")
    mask = t.force_n > 0
    a = _force_design(s[mask], p[mask])
    # scale the columns so the problem is well conditioned in SI units
    scale = np.abs(a).max(axis=0)
    coef, *_ = np.linalg.lstsq(a / scale, t.force_n[mask], rcond=None)
    return ForceFit(*(coef / scale))


@dataclass(frozen=True)
class VolumeFit:
    """Coefficients of ``V(l) = v1 l^3 + v2 l^2 + v3 l + v4`` (l in m, V in m^3)."""

    v1: float
    v2: float
    v3: float
    v4: float

    def as_tuple(self) -> tuple[float, ...]:
        return (self.v1, self.v2, self.v3, self.v4)

    def __call__(self, length_m):
        return np.polyval([self.v1, self.v2, self.v3, self.v4], np.asarray(length_m, dtype=float))


@lru_cache(maxsize=None)
def fit_volume() -> VolumeFit:
    length, volume = volume_table()
    return VolumeFit(*np.polyfit(length, volume, 3))
