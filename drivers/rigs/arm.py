"""The antagonistic arm (rig B): roles, valves, safe outputs, wiring and its static characteristic.

Sources: the published model of the arm (docs/arm.md), the lab's wiring (docs/wiring.md).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

#: each muscle's on/off valves: (inlet, outlet) of muscle 1, of muscle 2
MUSCLE_VALVES = (("SV_i1", "SV_o1"), ("SV_i2", "SV_o2"))
#: the four on/off valves: inlet and outlet of muscle 1, inlet and outlet of muscle 2
VALVES = tuple(v for pair in MUSCLE_VALVES for v in pair)
#: roles, with the kinds of channel each may be wired to
ROLES: dict[str, tuple[str, ...]] = {
    "angle": ("ai",),
    "p1": ("ai",),
    "p2": ("ai",),
    **{v: ("do",) for v in sorted(VALVES)},   # the inlets, then the outlets
}
#: safe state: both inlets closed (the outlets keep their state)
SAFE_OUTPUTS = {"SV_i1": False, "SV_i2": False}
#: the emulated and the real board's pins (docs/serial-protocol.md)
BOARD_ADC = ("angle", "p1", "p2")
BOARD_OUT = VALVES
BOARD_PINS = {**{r: f"adc{k}" for k, r in enumerate(BOARD_ADC)},
              **{r: f"out{k}" for k, r in enumerate(BOARD_OUT)}}

#: the lab's wiring on the USB-6009 (docs/wiring.md): role -> Channel fields
DEFAULT_CHANNELS: dict[str, dict] = {
    "angle": {"kind": "ai", "channel": "Dev1/ai0", "range_v": 10.0, "terminal": "rse", "scale": 10.0, "units": "deg"},
    "p1": {"kind": "ai", "channel": "Dev1/ai1", "range_v": 10.0, "terminal": "rse", "scale": 1.0, "units": "bar"},
    "p2": {"kind": "ai", "channel": "Dev1/ai2", "range_v": 10.0, "terminal": "rse", "scale": 1.0, "units": "bar"},
    "SV_i1": {"kind": "do", "channel": "Dev1/port0/line0"},
    "SV_i2": {"kind": "do", "channel": "Dev1/port0/line1"},
    "SV_o1": {"kind": "do", "channel": "Dev1/port0/line2"},
    "SV_o2": {"kind": "do", "channel": "Dev1/port0/line3"},
}
#: acquisition of the arm: 1 kS/s in 5 ms blocks (docs/arm.md "Tuning") [Hz], [s]
SAMPLE_RATE_HZ = 1000.0
BLOCK_S = 0.005
#: the slowest rate the arm's controller and figures honour: it is tuned at 1 kS/s (the valves'
#: dead time on the sample grid); at 500 S/s a sine's tracking error grows by 40 % and its valve
#: switching by 30 %, at 200 S/s a step's switching doubles, at 1 S/s a run records no figures
#: (measured on the simulated arm) [Hz]
MIN_SAMPLE_RATE_HZ = 1000.0
MIN_SAMPLE_RATE_WHY = "the controller, tuned at 1 kS/s, tracks worse and switches its valves more"

#: the lab's measured static characteristic g(x) = A - B e^-x + C x e^-x [deg], x = |p1 - p2| [bar]
#: (published; used as the odd function sign(dp) g(|dp|), docs/arm.md)
CHAR_A_DEG, CHAR_B_DEG, CHAR_C_DEG_PER_BAR = 28.1225, 27.1489, 4.658
#: the characteristic's rising branch ends near this pressure difference [bar]
CHAR_MAX_DP_BAR = 6.8
#: the largest angle the characteristic reaches (at dp -> 6.8 bar) [deg]
MAX_ANGLE_DEG = 28.12


def characteristic_g(x_bar: float) -> float:
    """``g(x) = 28.1225 - 27.1489 e^-x + 4.658 x e^-x`` [deg] for ``x >= 0`` [bar]."""
    e = math.exp(-x_bar)
    return CHAR_A_DEG - CHAR_B_DEG * e + CHAR_C_DEG_PER_BAR * x_bar * e


def characteristic_slope(x_bar: float) -> float:
    """``dg/dx`` [deg/bar]."""
    return math.exp(-x_bar) * (CHAR_B_DEG + CHAR_C_DEG_PER_BAR - CHAR_C_DEG_PER_BAR * x_bar)


def characteristic_deg(dp_bar: float) -> float:
    """The static characteristic as an odd function of ``dp = p1 - p2`` [bar]: ``sign(dp) g(|dp|)``."""
    return math.copysign(characteristic_g(abs(dp_bar)), dp_bar)


@dataclass(frozen=True)
class ArmManualSettings:
    """What the operator sets by hand on the arm: the supply pressure (``None``: as configured)."""

    pressure_bar: float | None
