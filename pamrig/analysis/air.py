"""Air drawn from the supply, in normal litres (simulated runs: the plant's supply mass flow).

A normal litre (NL) is the air that fills one litre at the normal conditions of DIN 1343
(0 degrees C = 273.15 K, 1.01325 bar = 101325 Pa), where dry air has the density
``rho_n = 1.293 kg/m^3`` (DIN 1343; ``p_n M / (R T_n)`` with the molar mass of dry air,
28.965 g/mol, gives 1.2923). Pneumatic catalogues quote consumption in these units
(Nl, "normal litres"). ``V_n = m / rho_n``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

#: density of dry air at the normal conditions of DIN 1343 (0 C, 1.01325 bar) (standard) [kg/m^3]
NORMAL_AIR_DENSITY_KG_M3 = 1.293
LITRES_PER_M3 = 1000.0


@dataclass(frozen=True)
class AirUse:
    """Air drawn from the supply over a window: normal litres per crank revolution."""

    air_per_rev_nl: float | None
    mass_kg: float
    revolutions: float


def normal_litres(mass_kg: float) -> float:
    """The normal volume [NL] of ``mass_kg`` of air (DIN 1343)."""
    return mass_kg / NORMAL_AIR_DENSITY_KG_M3 * LITRES_PER_M3


def air_per_revolution(mdot_supply_kg_s: np.ndarray, crank_angle_rad: np.ndarray, fs: float) -> AirUse:
    """Mass drawn from the supply (trapezoid over the samples) per turn of the crank over the
    same samples; None when the window holds less than one whole revolution."""
    m = np.asarray(mdot_supply_kg_s, dtype=float)
    a = np.asarray(crank_angle_rad, dtype=float)
    if m.shape[0] < 2 or a.shape[0] != m.shape[0]:
        return AirUse(None, 0.0, 0.0)
    mass = float((m.sum() - 0.5 * (m[0] + m[-1])) / fs)
    revolutions = float((a[-1] - a[0]) / (2.0 * math.pi))
    if abs(revolutions) < 1.0:
        return AirUse(None, mass, revolutions)
    return AirUse(normal_litres(mass) / abs(revolutions), mass, revolutions)
