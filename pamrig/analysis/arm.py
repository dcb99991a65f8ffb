"""The arm actuator: step response and tracking figures (arrays in, a dataclass out)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepResponse:
    """Figures of a step from the angle at ``t_step`` to ``target_deg``.

    ``rise_time_s``: 10 % to 90 % of the step; ``overshoot_deg``: the largest excursion
    beyond the target in the step's direction (0 if none); ``steady_state_error_deg``:
    the mean absolute error over the last ``tail_s``; ``settling_time_s``: after the step,
    from when the error stays within ``band_deg``; ``valve_switches_per_s``: valve
    commands per second after the step; ``hold_switches_per_s``: valve commands per second
    over the hold, from the settling time to the end (None if the arm never settled or
    the hold is empty).
    """

    rise_time_s: float | None
    overshoot_deg: float | None
    steady_state_error_deg: float | None
    settling_time_s: float | None
    valve_switches_per_s: float | None
    hold_switches_per_s: float | None = None


def step_response(t: np.ndarray, angle_deg: np.ndarray, t_step: float, target_deg: float,
                  switch_times_s: np.ndarray | None = None, tail_s: float = 1.0,
                  band_deg: float = 1.0) -> StepResponse:
    i0 = int(np.searchsorted(t, t_step))
    if i0 >= len(t) - 2:
        return StepResponse(None, None, None, None, None)
    ts, a = t[i0:], np.asarray(angle_deg[i0:], dtype=float)
    start = float(np.median(angle_deg[max(0, i0 - 20):i0 + 1]))
    span = target_deg - start
    if span == 0:
        return StepResponse(None, None, None, None, None)
    frac = (a - start) / span
    i10, i90 = np.flatnonzero(frac >= 0.1), np.flatnonzero(frac >= 0.9)
    rise = float(ts[i90[0]] - ts[i10[0]]) if i10.size and i90.size else None
    overshoot = float(max(0.0, np.max((a - target_deg) * np.sign(span))))
    tail = ts >= ts[-1] - tail_s
    sse = float(np.mean(np.abs(a[tail] - target_deg)))
    outside = np.flatnonzero(np.abs(a - target_deg) > band_deg)
    if not outside.size:
        settle = 0.0
    elif outside[-1] < len(a) - 1:
        settle = float(ts[outside[-1] + 1] - t_step)
    else:
        settle = None
    rate = hold_rate = None
    if switch_times_s is not None:
        times = np.asarray(switch_times_s, dtype=float)
        rate = _rate(times, t_step, float(ts[-1]))
        if settle is not None:
            hold_rate = _rate(times, t_step + settle, float(ts[-1]))
    return StepResponse(rise, overshoot, sse, settle, rate, hold_rate)


def _rate(times: np.ndarray, t0: float, t1: float) -> float | None:
    """Events per second in ``[t0, t1]`` (None for an empty interval)."""
    if t1 <= t0:
        return None
    return float(np.sum((times >= t0) & (times <= t1)) / (t1 - t0))


@dataclass(frozen=True)
class Tracking:
    """Figures of tracking ``amplitude_deg sin(2 pi (t - t0) / period_s)`` from ``t0``:
    ``rms_deg`` and ``max_error_deg`` after the first half period (the start-up),
    ``valve_switches_per_s`` from ``t0`` to the end."""

    rms_deg: float | None
    max_error_deg: float | None
    valve_switches_per_s: float | None


def sine_tracking(t: np.ndarray, angle_deg: np.ndarray, t0: float, amplitude_deg: float, period_s: float,
                  switch_times_s: np.ndarray | None = None) -> Tracking:
    t = np.asarray(t, dtype=float)
    sel = t >= t0 + 0.5 * period_s
    rms = max_err = rate = None
    if sel.any():
        err = np.asarray(angle_deg, dtype=float)[sel] - amplitude_deg * np.sin(2 * np.pi * (t[sel] - t0) / period_s)
        rms, max_err = tracking_rms_deg(err, np.zeros_like(err)), float(np.max(np.abs(err)))
    if switch_times_s is not None and len(t):
        rate = _rate(np.asarray(switch_times_s, dtype=float), t0, float(t[-1]))
    return Tracking(rms, max_err, rate)


def tracking_rms_deg(angle_deg: np.ndarray, target_deg: np.ndarray) -> float:
    """RMS of the tracking error."""
    return float(np.sqrt(np.mean((np.asarray(angle_deg) - np.asarray(target_deg)) ** 2)))
