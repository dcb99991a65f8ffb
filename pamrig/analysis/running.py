"""The running test: steady state, acceleration and run-out figures.

Definitions (docs/cli.md "Analyzing"):

- ``omega0``: mean speed over the whole revolutions of the steady window;
- ``delta-omega`` (ripple): the mean, over those revolutions, of the peak-to-peak
  speed within each revolution, on the 200 Hz low-passed signal;
- ``lambda = delta-omega / omega0`` (degree of non-uniformity);
- cycles to 500 rpm: half-turns (one cycle = between two switch points, the start being
  the first) completed after the start before the speed first reaches 500 rpm; 0 = within
  the first. The switch points are the optocoupler's edges when they were recorded, else
  where the angle integrated from the speed passes the half-disc's (180 deg - beta from the
  rest position, then every half-turn);
- speed 0.16 s after the start;
- first switch: the time from the start until the angle integrated from the speed reaches
  the half-disc's first switch point, 180 deg - beta from the rest position (the lab's
  way of finding it in a recording of the tacho alone);
- half-turn: the time from the start until that angle reaches 180 deg (the report's example:
  the first switch at 0.155 s, 180 deg at 0.1795 s);
- run-out: the ring-down after the switch-off, from the first reversal of the shaft.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.integrate import cumulative_trapezoid

from .ringdown import RingDown, analyze_ringdown, lowpass

RPM_TO_RAD_S = math.pi / 30.0
#: the fewest peaks a run-out's figures come from: it rings lightly (theta about 0.2, the
#: flywheel's), so fewer than three peaks is a recording cut short, not a heavy damping
RUNOUT_MIN_PEAKS = 3


@dataclass(frozen=True)
class SteadyState:
    omega0_rpm: float | None
    ripple_rpm: float | None
    non_uniformity: float | None
    revolutions: int
    t_from_s: float | None = None
    t_to_s: float | None = None


def _filtered_chunks(x, fs: float, cutoff_hz: float, scale: float, chunk_s: float = 5.0,
                     margin_s: float = 0.25):
    """Zero-phase low-passed ``scale * x``, chunk after chunk.

    Each chunk is filtered with ``margin_s`` of signal on both sides and the margins
    dropped, so the result equals filtering the whole signal (to well below the
    noise: the filter's impulse response has died out within the margin), while
    memory stays bounded whatever the recording's length. ``x`` may be any
    sliceable 1-D array (a numpy array, a memory map, an HDF5 dataset).
    """
    n = len(x)
    step = max(1, int(round(chunk_s * fs)))
    margin = int(round(margin_s * fs))
    for a in range(0, n, step):
        b = min(n, a + step)
        lo, hi = max(0, a - margin), min(n, b + margin)
        seg = lowpass(np.asarray(x[lo:hi], dtype=float) * scale, fs, cutoff_hz)
        yield seg[a - lo:a - lo + (b - a)]


def steady_state(speed_rpm, fs: float, t0_s: float = 0.0, cutoff_hz: float = 200.0,
                 scale: float = 1.0) -> SteadyState:
    """omega0, delta-omega and lambda over the whole revolutions of a steady window.

    ``speed_rpm`` (times ``scale``, e.g. the tacho volts times k_n) starts at
    ``t0_s``; it is processed in chunks, so a recording of any length fits in memory.
    """
    revs = _Revolutions(fs)
    for y in _filtered_chunks(speed_rpm, fs, cutoff_hz, scale):
        revs.add(y)
    # revolutions count from the window's start; the last, unfinished one is left out
    if not revs.n:
        return SteadyState(None, None, None, 0)
    mx_a, mn_a = np.array(revs.max), np.array(revs.min)
    sums, counts = np.array(revs.sum), np.array(revs.n)
    if np.sum(sums) <= 0:
        return SteadyState(None, None, None, 0)
    omega0 = float(np.sum(sums) / np.sum(counts))
    ripple = float(np.mean(mx_a - mn_a))
    t_from = t0_s
    t_to = t0_s + float(np.sum(counts)) / fs
    return SteadyState(omega0, ripple, ripple / omega0 if omega0 > 0 else None, len(counts),
                       t_from, t_to)


class _Revolutions:
    """The speed's maximum, minimum, sum and count over each finished revolution, fed chunk
    by chunk (the revolution in progress is held until it ends)."""

    def __init__(self, fs: float):
        self.fs = fs
        self.turns_carry = 0.0
        self.last_value: float | None = None
        self.max: list[float] = []
        self.min: list[float] = []
        self.sum: list[float] = []
        self.n: list[int] = []
        self.cur: list | None = None  # [rev index, max, min, sum, n]

    def turns(self, y: np.ndarray) -> np.ndarray:
        """The angle in turns at each sample, continued across chunks (trapezoid)."""
        prev = y[0] if self.last_value is None else self.last_value
        incr = np.empty_like(y)
        incr[0] = 0.5 * (prev + y[0]) / self.fs if self.last_value is not None else 0.0
        incr[1:] = 0.5 * (y[1:] + y[:-1]) / self.fs
        turns = self.turns_carry + np.cumsum(incr) * RPM_TO_RAD_S / (2 * math.pi)
        self.turns_carry, self.last_value = float(turns[-1]), float(y[-1])
        return turns

    def add(self, y: np.ndarray) -> None:
        rev = np.floor(self.turns(y)).astype(np.int64)
        bounds = np.flatnonzero(np.diff(rev)) + 1
        starts = np.concatenate([[0], bounds])
        mx = np.maximum.reduceat(y, starts)
        mn = np.minimum.reduceat(y, starts)
        sm = np.add.reduceat(y, starts)
        cnt = np.diff(np.concatenate([starts, [len(y)]]))
        for k, i in enumerate(starts):
            r = int(rev[i])
            cur = self.cur
            if cur is not None and cur[0] == r:
                cur[1] = max(cur[1], mx[k]); cur[2] = min(cur[2], mn[k])
                cur[3] += sm[k]; cur[4] += cnt[k]
                continue
            if cur is not None:
                self.max.append(cur[1]); self.min.append(cur[2]); self.sum.append(cur[3]); self.n.append(cur[4])
            self.cur = [r, mx[k], mn[k], sm[k], cnt[k]]


@dataclass(frozen=True)
class Acceleration:
    cycles_to_500rpm: int | None
    t_to_500rpm_s: float | None
    speed_rpm_at_0p16s: float | None
    first_switch_s: float | None = None
    half_turn_s: float | None = None


def first_switch_s(ts: np.ndarray, ys: np.ndarray, switch_angle_deg: float | None) -> float | None:
    """Time from ``ts[0]`` (the start) until the angle integrated from the speed ``ys`` [rpm]
    first reaches ``switch_angle_deg``; None if it never does or the angle is not known."""
    return _first_reach_s(ts, _angle_rad(ts, ys), switch_angle_deg)


def _angle_rad(ts: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """The angle turned since ``ts[0]`` [rad], integrated from the speed ``ys`` [rpm]."""
    return cumulative_trapezoid(ys * RPM_TO_RAD_S, ts, initial=0.0) if len(ts) else np.empty(0)


def _first_reach_s(ts: np.ndarray, angle: np.ndarray, switch_angle_deg: float | None) -> float | None:
    if switch_angle_deg is None or len(ts) < 2:
        return None
    target = math.radians(switch_angle_deg)
    reach = np.flatnonzero(angle >= target)
    if not reach.size:
        return None
    j = int(reach[0])
    if j == 0:
        return 0.0
    # linear between the two samples around the crossing
    t_cross = np.interp(target, angle[j - 1:j + 1], ts[j - 1:j + 1])
    return float(t_cross - ts[0])


def acceleration(t: np.ndarray, speed_rpm: np.ndarray, t_start: float, fs: float,
                 half_turn_times_s: np.ndarray | None = None, cutoff_hz: float = 200.0,
                 target_rpm: float = 500.0, at_s: float = 0.16,
                 switch_angle_deg: float | None = None) -> Acceleration:
    """Half-turns before ``target_rpm`` is first reached, the speed ``at_s`` after the start,
    (given the half-disc's first switch point ``switch_angle_deg``) the first switch, and the
    time the shaft has turned half a turn from its rest position.

    Half-turns come from the optocoupler's edges when they are given, else from
    the angle integrated from the speed.
    """
    y = lowpass(speed_rpm, fs, cutoff_hz)
    i0 = int(np.searchsorted(t, t_start))
    ts, ys = t[i0:], y[i0:]
    at = t_start + at_s
    speed_at = float(np.interp(at, ts, ys)) if len(ts) and ts[-1] >= at else None
    angle = _angle_rad(ts, ys)
    t_switch = _first_reach_s(ts, angle, switch_angle_deg)
    t_half = _first_reach_s(ts, angle, 180.0)
    reach = np.flatnonzero(ys >= target_rpm)
    if not reach.size:
        return Acceleration(None, None, speed_at, t_switch, t_half)
    t_reach = float(ts[reach[0]])
    if half_turn_times_s is not None and len(half_turn_times_s):
        edges = np.asarray(half_turn_times_s)
        cycles = int(np.sum((edges > t_start) & (edges <= t_reach)))
    else:
        cycles = switch_points_passed(abs(float(angle[reach[0]])), switch_angle_deg)
    return Acceleration(cycles, t_reach - t_start, speed_at, t_switch, t_half)


def switch_points_passed(angle_rad: float, switch_angle_deg: float | None) -> int:
    """How many switch points an angle ``angle_rad`` from the rest position has passed: they
    lie at ``switch_angle_deg`` and every half-turn after it (180 deg when it is not known)."""
    first = math.radians(180.0 if switch_angle_deg is None else switch_angle_deg)
    return 0 if angle_rad < first else 1 + int(math.floor((angle_rad - first) / math.pi))


def runout(t: np.ndarray, speed_rpm: np.ndarray, t_off: float, fs: float,
           cutoff_hz: float = 200.0, rest: float | None = None) -> RingDown:
    """Ring-down after the switch-off, from the shaft's first reversal on, around the speed
    signal's level at rest ``rest`` when it is known (else the ring-down's tail)."""
    i0 = int(np.searchsorted(t, t_off))
    y = lowpass(speed_rpm[i0:], fs, cutoff_hz)
    if len(y) < 16:
        return analyze_ringdown(t[i0:], speed_rpm[i0:], fs=fs, cutoff_hz=cutoff_hz, min_peaks=RUNOUT_MIN_PEAKS)
    sign0 = np.sign(y[0]) or 1.0
    rev = np.flatnonzero(np.sign(y) == -sign0)
    if not rev.size:
        return analyze_ringdown(t[i0:i0], speed_rpm[i0:i0], fs=fs, min_peaks=RUNOUT_MIN_PEAKS)
    j = i0 + int(rev[0])
    return analyze_ringdown(t[j:], speed_rpm[j:], fs=fs, cutoff_hz=cutoff_hz, rest_level=rest,
                            min_peaks=RUNOUT_MIN_PEAKS)
