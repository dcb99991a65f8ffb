"""The run-out's figures do not depend on how long the run-out was recorded: the ring-down is
taken around the tacho's level at rest (before the start), not around the mean of its last
swings, which a shaft still swinging (and settling towards a rest angle that moves as the
vented muscle empties) would bias by tens of rpm; and no maximum at the recording's end counts
as a peak."""

from dataclasses import replace

import pytest

from pamrig.twin import setup_from_name, twin_figures
from sim_backend.params import load_motor_parameters


@pytest.mark.timeout(120)
def test_runout_damping_is_the_same_whatever_the_runout_recorded():
    params = load_motor_parameters("lab")
    setup = setup_from_name("p7a15sp86")
    d = {ro: twin_figures(replace(setup, runout_s=ro), params)["runout_damping_ratio"]
         for ro in (1.5, 1.6, 1.7, 1.8, 3.0)}
    assert None not in d.values(), d
    for ro, v in d.items():
        assert v == pytest.approx(d[3.0], rel=0.03), (ro, d)
