"""The running test: steady state, acceleration and run-out figures.

Definitions (docs/analysis.md):

- ``omega0``: mean speed over the whole revolutions of the steady window;
- ``delta-omega`` (ripple): the mean, over those revolutions, of the peak-to-peak
  speed within each revolution, on the 200 Hz low-passed signal;
- ``lambda = delta-omega / omega0`` (degree of non-uniformity);
- cycles to 500 rpm: half-turns (one cycle = between two switch points) completed
  after the start before the speed first reaches 500 rpm; 0 = within the first;
- speed 0.16 s after the start;
- run-out: the ring-down after the switch-off, from the first reversal of the shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from .ringdown import RingDown, analyse_ringdown, lowpass

RPM_TO_RAD_S = math.pi / 30.0


@dataclass(frozen=True)
class SteadyState:
    omega0_rpm: float | None
    ripple_rpm: float | None
    non_uniformity: float | None
    revolutions: int
    t_from_s: float | None = None
    t_to_s: float | None = None


def steady_state(t: np.ndarray, speed_rpm: np.ndarray, fs: float, cutoff_hz: float = 200.0) -> SteadyState:
    """omega0, delta-omega and lambda over whole revolutions of a steady window."""
    y = lowpass(speed_rpm, fs, cutoff_hz)
    if len(y) < 4 or np.mean(y) <= 0:
        return SteadyState(None, None, None, 0)
    turns = cumulative_trapezoid(y * RPM_TO_RAD_S, t, initial=0.0) / (2 * math.pi)
    n_rev = int(math.floor(turns[-1]))
    if n_rev < 1:
        return SteadyState(None, None, None, 0)
    edges = np.searchsorted(turns, np.arange(n_rev + 1))
    p2p, means = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        seg = y[a:b]
        if len(seg) < 2:
            continue
        p2p.append(seg.max() - seg.min())
        means.append(seg.mean())
    omega0 = float(np.mean(y[edges[0]:edges[-1]]))
    ripple = float(np.mean(p2p))
    return SteadyState(omega0, ripple, ripple / omega0 if omega0 > 0 else None, len(p2p),
                       float(t[edges[0]]), float(t[edges[-1] - 1]))


@dataclass(frozen=True)
class Acceleration:
    cycles_to_500rpm: int | None
    t_to_500rpm_s: float | None
    speed_rpm_at_0p16s: float | None


def acceleration(t: np.ndarray, speed_rpm: np.ndarray, t_start: float, fs: float,
                 half_turn_times_s: np.ndarray | None = None, cutoff_hz: float = 200.0,
                 target_rpm: float = 500.0, at_s: float = 0.16) -> Acceleration:
    """Half-turns before ``target_rpm`` is first reached, and the speed ``at_s`` after the start.

    Half-turns come from the optocoupler's edges when they are given, else from
    the angle integrated from the speed.
    """
    y = lowpass(speed_rpm, fs, cutoff_hz)
    i0 = int(np.searchsorted(t, t_start))
    ts, ys = t[i0:], y[i0:]
    at = t_start + at_s
    speed_at = float(np.interp(at, ts, ys)) if len(ts) and ts[-1] >= at else None
    reach = np.flatnonzero(ys >= target_rpm)
    if not reach.size:
        return Acceleration(None, None, speed_at)
    t_reach = float(ts[reach[0]])
    if half_turn_times_s is not None and len(half_turn_times_s):
        edges = np.asarray(half_turn_times_s)
        cycles = int(np.sum((edges > t_start) & (edges <= t_reach)))
    else:
        angle = cumulative_trapezoid(ys * RPM_TO_RAD_S, ts, initial=0.0)
        cycles = int(math.floor(abs(angle[reach[0]]) / math.pi))
    return Acceleration(cycles, t_reach - t_start, speed_at)


def runout(t: np.ndarray, speed_rpm: np.ndarray, t_off: float, fs: float,
           cutoff_hz: float = 200.0) -> RingDown:
    """Ring-down after the switch-off, from the shaft's first reversal on."""
    i0 = int(np.searchsorted(t, t_off))
    y = lowpass(speed_rpm[i0:], fs, cutoff_hz)
    if len(y) < 16:
        return analyse_ringdown(t[i0:], speed_rpm[i0:], fs=fs, cutoff_hz=cutoff_hz)
    sign0 = np.sign(y[0]) or 1.0
    rev = np.flatnonzero(np.sign(y) == -sign0)
    if not rev.size:
        return analyse_ringdown(t[i0:i0], speed_rpm[i0:i0], fs=fs)
    j = i0 + int(rev[0])
    return analyse_ringdown(t[j:], speed_rpm[j:], fs=fs, cutoff_hz=cutoff_hz)
