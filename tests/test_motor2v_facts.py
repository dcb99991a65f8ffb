"""The two-valve motor's facts: commutation windows, and which motor a configuration mounts."""

import math

import pytest

from drivers.rigs import motor2v
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation
from pamrig.config import ConfigError, config_from_dict


@pytest.mark.parametrize("beta_deg", [0.0, 16.0, 48.0, 80.0])
def test_half_disc_windows_fill_the_muscle_the_5_2_valve_fills(beta_deg):
    from sim_backend.physics import optocoupler_lit

    c = Commutation.half_disc(beta_deg)
    for count in range(0, COUNTS_PER_REV, 7):
        alpha = (count + 0.5) / COUNTS_PER_REV * 2 * math.pi
        lit = optocoupler_lit(alpha, math.radians(beta_deg))   # coil on: muscle 2 on supply
        assert c.energised(count) == (not lit, lit), count


def test_windows_may_overlap_wrap_or_leave_a_gap():
    c = Commutation(on_1_deg=350.0, off_1_deg=10.0, on_2_deg=90.0, off_2_deg=100.0)
    assert c.energised(motor2v.count_of(355.0)) == (True, False)
    assert c.energised(motor2v.count_of(5.0)) == (True, False)
    assert c.energised(motor2v.count_of(45.0)) == (False, False)
    assert c.energised(motor2v.count_of(95.0) + 3 * COUNTS_PER_REV) == (False, True)
    overlap = Commutation(0.0, 200.0, 170.0, 10.0)
    assert overlap.energised(motor2v.count_of(180.0)) == (True, True)


@pytest.mark.parametrize("fields, words", [
    ((10.0, 10.0, 0.0, 90.0), "muscle 1's fill window is empty"),
    ((0.0, 360.0, 0.0, 90.0), "off_1_deg = 360.0"),
    ((0.0, 90.0, float("nan"), 90.0), "on_2_deg = nan"),
])
def test_bad_windows_are_refused_in_one_line(fields, words):
    with pytest.raises(ValueError, match=words) as e:
        Commutation(*fields)
    assert "\n" not in str(e.value)


def test_the_configuration_mounts_one_motor():
    assert config_from_dict({}).rig_for(("motor", "motor-2v")) == "motor"
    assert config_from_dict({}).rig_for(("motor-2v",)) == "motor-2v"
    two = config_from_dict({"motor-2v": {}})
    assert two.mounted_motor == "motor-2v"
    assert two.rig_for(("motor", "motor-2v")) == "motor-2v"
    assert two.rig_for(("arm",)) == "arm"
    assert config_from_dict({"motor": {}}).rig_for(("motor-2v",)) is None
    with pytest.raises(ConfigError, match=r"both \[motor\] and \[motor-2v\]"):
        config_from_dict({"motor": {}, "motor-2v": {}})
