"""Analysis of the rigs' signals: arrays in, dataclasses out (numpy and scipy only).

Usable from a notebook on any recording::

    from pamrig.analysis import analyze_ringdown
    r = analyze_ringdown(t, speed_rpm)
    r.theta, r.damping_ratio, r.frequency_hz
"""

from .arm import StepResponse, Tracking, sine_tracking, step_response, tracking_rms_deg
from .detect import RunningEvents, VibrationEvents, detect_running, detect_vibration
from .ringdown import (CLEAR, MIN_PEAKS, PEAK_OVER_FLOOR, REST_S, RingDown, Spectrum, analyze_ringdown, damping_ratio,
                       dominant_frequency,
                       log_decrement, lowpass, natural_frequency, noise_rms, rest_level, spectrum)
from .running import Acceleration, SteadyState, acceleration, runout, steady_state

__all__ = [
    "StepResponse", "Tracking", "sine_tracking", "step_response", "tracking_rms_deg",
    "RunningEvents", "VibrationEvents", "detect_running", "detect_vibration",
    "CLEAR", "MIN_PEAKS", "PEAK_OVER_FLOOR", "REST_S",
    "Acceleration", "RingDown", "Spectrum", "SteadyState", "acceleration", "analyze_ringdown",
    "damping_ratio", "dominant_frequency", "log_decrement", "lowpass", "natural_frequency",
    "noise_rms", "rest_level", "runout", "spectrum", "steady_state",
]
