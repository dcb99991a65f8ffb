"""The arm actuator: step response and tracking figures (arrays in, a dataclass out)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepResponse:
    """Figures of a step from the angle at ``t_step`` to ``target_deg``.

    ``rise_time_s``: 10 % to 90 % of the step; ``overshoot_deg``: the largest excursion
    beyond the target in the step's direction (0 if none); ``settling_time_s``: after the
    step, from when the error stays within ``band_deg`` to the end, which has to be at
    least ``min_held_s`` later (an arm inside the band only for the last moments has not
    settled); ``steady_state_error_deg``: the mean absolute error over the last
    ``tail_s`` of the recording, but never before the settling time (None if the arm
    never settled: the transient is no steady state); ``valve_switches_per_s``: valve
    commands per second after the step; ``hold_switches_per_s``: valve commands per second
    over the hold, from the settling time to the end (None if the arm never settled).
    """

    rise_time_s: float | None
    overshoot_deg: float | None
    steady_state_error_deg: float | None
    settling_time_s: float | None
    valve_switches_per_s: float | None
    hold_switches_per_s: float | None = None


#: how long the arm has to stay inside the band, to the end of the recording, to count as
#: settled (one inside it only for its last moments has not shown that it holds), and so the
#: shortest window of the steady-state error and the hold's switching rate (chosen: with a
#: step settled in under 0.5 s, docs/arm.md's target, the shortest hold of 1 s keeps it) [s]
MIN_HELD_S = 0.5
#: the steady-state error is the mean over at most this last part of the hold [s]
TAIL_S = 1.0


def step_response(t: np.ndarray, angle_deg: np.ndarray, t_step: float, target_deg: float,
                  switch_times_s: np.ndarray | None = None, tail_s: float = TAIL_S,
                  band_deg: float = 1.0, min_held_s: float = MIN_HELD_S) -> StepResponse:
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
    settle = _settling_time(ts, a, t_step, target_deg, band_deg, min_held_s)
    sse = rate = hold_rate = None
    if settle is not None:
        tail = ts >= max(ts[-1] - tail_s, t_step + settle)
        sse = float(np.mean(np.abs(a[tail] - target_deg)))
    if switch_times_s is not None:
        times = np.asarray(switch_times_s, dtype=float)
        rate = _rate(times, t_step, float(ts[-1]))
        if settle is not None:
            hold_rate = _rate(times, t_step + settle, float(ts[-1]))
    return StepResponse(rise, overshoot, sse, settle, rate, hold_rate)


def _settling_time(ts: np.ndarray, a: np.ndarray, t_step: float, target_deg: float, band_deg: float,
                   min_held_s: float) -> float | None:
    """From the step to when ``a`` enters the band for good, at least ``min_held_s`` before
    the end of ``ts``; None when it does not."""
    outside = np.flatnonzero(np.abs(a - target_deg) > band_deg)
    settle = 0.0 if not outside.size else float(ts[outside[-1] + 1] - t_step) if outside[-1] < len(a) - 1 else None
    if settle is None or float(ts[-1]) - (t_step + settle) < min_held_s - 1e-9:
        return None
    return settle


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
