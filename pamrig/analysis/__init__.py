"""Analysis of the rigs' signals: arrays in, dataclasses out (numpy and scipy only).

Usable from a notebook on any recording::

    from pamrig.analysis import analyse_ringdown
    r = analyse_ringdown(t, speed_rpm)
    r.theta, r.damping_ratio, r.frequency_hz
"""

from .arm import StepResponse, Tracking, sine_tracking, step_response, tracking_rms_deg
from .ringdown import (RingDown, Spectrum, analyse_ringdown, damping_ratio, dominant_frequency,
                       log_decrement, lowpass, natural_frequency, noise_rms, spectrum)
from .running import Acceleration, SteadyState, acceleration, runout, steady_state

__all__ = [
    "StepResponse", "Tracking", "sine_tracking", "step_response", "tracking_rms_deg",
    "Acceleration", "RingDown", "Spectrum", "SteadyState", "acceleration", "analyse_ringdown",
    "damping_ratio", "dominant_frequency", "log_decrement", "lowpass", "natural_frequency",
    "noise_rms", "runout", "spectrum", "steady_state",
]
