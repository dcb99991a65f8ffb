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
    commands per second after the step.
    """

    rise_time_s: float | None
    overshoot_deg: float | None
    steady_state_error_deg: float | None
    settling_time_s: float | None
    valve_switches_per_s: float | None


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
    rate = None
    if switch_times_s is not None:
        n = int(np.sum(np.asarray(switch_times_s) >= t_step))
        rate = n / float(ts[-1] - t_step) if ts[-1] > t_step else None
    return StepResponse(rise, overshoot, sse, settle, rate)


def tracking_rms_deg(angle_deg: np.ndarray, target_deg: np.ndarray) -> float:
    """RMS of the tracking error."""
    return float(np.sqrt(np.mean((np.asarray(angle_deg) - np.asarray(target_deg)) ** 2)))
