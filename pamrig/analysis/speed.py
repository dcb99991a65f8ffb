"""The speed-controlled running test: how well the set speed was held.

Definitions (docs/cli.md "Analyzing"):

- the speed of a revolution: one whole turn of the crank over the time it took, turns
  counted from the start (the encoder's count, or the integral of the speed), so the
  ripple of the strokes within a turn averages out;
- ``speed_error_rpm``: the mean, over the whole revolutions of the hold, of
  ``|revolution speed - set speed|``;
- ``settling_time_s``: from the start to the end of the last revolution outside the band
  (2 % of the set speed) before the switch-off: from then on every revolution is in it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid


@dataclass(frozen=True)
class Revolutions:
    """Whole revolutions of a recording: when each ended [s] and its mean speed [rpm]."""

    t_end_s: np.ndarray
    speed_rpm: np.ndarray
    #: when the first one started [s]
    t0_s: float


def revolutions(t_s: np.ndarray, speed_rpm: np.ndarray) -> Revolutions:
    """The whole revolutions of a speed signal from ``t_s[0]`` on (the last, unfinished one
    left out): turns are the trapezoid integral of the speed."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 2:
        return Revolutions(np.empty(0), np.empty(0), float(t[0]) if len(t) else 0.0)
    return revolutions_of_turns(t, cumulative_trapezoid(np.asarray(speed_rpm, dtype=float) / 60.0, t, initial=0.0))


def revolutions_of_turns(t_s: np.ndarray, turns: np.ndarray) -> Revolutions:
    """The whole revolutions of an angle in turns (an encoder's count over its counts per
    turn, or an integrated speed) from ``t_s[0]`` on; the angle is kept from going back
    (a shaft that rocks does not count a turn twice). A revolution's speed is one turn
    over its duration."""
    t = np.asarray(t_s, dtype=float)
    if len(t) < 2:
        return Revolutions(np.empty(0), np.empty(0), float(t[0]) if len(t) else 0.0)
    x = np.maximum.accumulate(np.asarray(turns, dtype=float) - float(turns[0]))
    bounds = np.flatnonzero(np.diff(np.floor(x))) + 1     # the first sample of each new turn
    ends = t[bounds]
    return Revolutions(ends, 60.0 / np.diff(np.concatenate([[t[0]], ends])), float(t[0]))


def speed_error_rpm(revs: Revolutions, setpoint_rpm: float, t_from_s: float, t_to_s: float) -> float | None:
    """Mean absolute error of the revolutions that lie wholly in ``[t_from_s, t_to_s]``
    (None if there is none)."""
    starts = np.concatenate([[revs.t0_s], revs.t_end_s[:-1]])
    inside = (starts >= t_from_s) & (revs.t_end_s <= t_to_s)
    if not inside.any():
        return None
    return float(np.mean(np.abs(revs.speed_rpm[inside] - setpoint_rpm)))


def settling_time_s(revs: Revolutions, setpoint_rpm: float, tolerance: float = 0.02) -> float | None:
    """From the start of ``revs`` to the end of the last revolution outside the band; None
    when the last revolution itself is outside it (or there is none)."""
    if not len(revs.speed_rpm):
        return None
    outside = np.flatnonzero(np.abs(revs.speed_rpm - setpoint_rpm) > tolerance * setpoint_rpm)
    if not len(outside):
        return 0.0
    k = int(outside[-1])
    if k == len(revs.speed_rpm) - 1:
        return None
    return float(revs.t_end_s[k] - revs.t0_s)
