"""The run-out's peaks do not depend on how long the run-out was recorded: the ring-down is
taken around the tacho's level at rest (before the start), not around the mean of its last
swings, which a shaft still swinging (and settling towards a rest angle that moves as the
vented muscle empties) would bias by tens of rpm; and no maximum at the recording's end counts
as a peak."""

from dataclasses import replace

import pytest

from pamrig.twin import setup_from_name
from sim_backend.params import load_motor_parameters


@pytest.mark.timeout(120)
def test_runout_peaks_are_the_same_whatever_the_runout_recorded():
    """A shorter run-out holds the longer one's first peaks, around the same level: its figures
    differ only by the peaks it has. (How much they differ is the ring-down's own physics: the
    dry friction makes the decrement grow as the swings shrink, the braid friction and the air
    spring make it fall, and the supply line stiffens the large swings; with the lab set D is
    0.0285 from the 1.5 s run-out's first 3 peaks and 0.0320 from the 3 s one's 9.)"""
    from pamrig.twin import twin_analysis

    params = load_motor_parameters("lab")
    setup = setup_from_name("p7a15sp86")
    rings = {ro: twin_analysis(replace(setup, runout_s=ro), params)[1].details["runout"]
             for ro in (1.5, 1.6, 1.7, 1.8, 3.0)}
    longest = rings[3.0]
    for ro, r in rings.items():
        assert r.damping_ratio is not None and r.used.sum() >= 3, ro
        assert r.baseline == pytest.approx(longest.baseline, abs=0.05), ro
        n = len(r.peak_values)
        assert r.peak_values == pytest.approx(longest.peak_values[:n], abs=0.05), ro
        assert r.peak_times_s == pytest.approx(longest.peak_times_s[:n], abs=1e-4), ro
        assert r.damping_ratio == pytest.approx(longest.damping_ratio, rel=0.15), ro
