import pytest
from hypothesis import given
from hypothesis import strategies as st

from pamrig.names import NameError_, RunningName, VibrationName, next_version, parse


def test_running_names():
    n = parse("p7a15sp86v1")
    assert isinstance(n, RunningName)
    assert (n.pressure_bar, n.setting, n.spindle_pct, n.version) == (7, 1.5, 86, 1)
    assert n.beta_deg == pytest.approx(48.0)
    assert n.spindle_turns == pytest.approx(12.04)
    assert parse("p5a05sp43").setting == 0.5
    assert parse("p5a1sp43").setting == 1.0
    assert parse("p5a25sp43").beta_deg == pytest.approx(80.0)
    assert parse("p7a15sp86v2ss").suffix == "ss"
    assert parse("p7a15sp86").version is None


def test_vibration_names():
    n = parse("p8a40v1")
    assert isinstance(n, VibrationName)
    assert (n.pressure_bar, n.displacement_deg, n.version) == (8, 40, 1)


@pytest.mark.parametrize("bad, says", [
    ("p9a15sp86", "above 0 up to 8 bar"), ("p0a15sp86", "above 0 up to 8 bar"),
    ("p7a3sp86", "a0 to a25"), ("p7a15sp101", "sp0 to sp100"), ("p7a15sp86v0", "v1 to v99999"), ("p7a15sp86v100000", "v1 to v99999"),
    ("p７a15sp86", "plain ASCII"), ("arm-sine0", "moves nothing"),
    ("p8a180", "16 to 179"), ("p8a0", "16 to 179"), ("p8a1", "16 to 179 deg .below 16 deg the swing back"),
    ("p8a15", "16 to 179"), ("x7a15sp86", "allowed"),
    ("p7a15sp86xx", "unknown suffix"), ("", "empty"),
])
def test_bad_names_say_what_is_allowed(bad, says):
    with pytest.raises(NameError_, match=says):
        parse(bad)


pressures = st.integers(1, 8).map(float) | st.sampled_from([0.5, 6.5, 7.5])
settings = st.sampled_from([0.0, 0.5, 1.0, 1.5, 2.0, 2.5, 1.25])
versions = st.none() | st.integers(1, 999)


@given(pressures, settings, st.integers(0, 100), versions, st.sampled_from(["", "acc", "ss", "ro", "f"]))
def test_format_parse_roundtrip_running(p, a, sp, v, suffix):
    name = RunningName(p, a, sp, v, suffix)
    text = name.format()
    assert parse(text) == name
    assert parse(text).format() == text


@given(pressures, st.integers(16, 179), versions)
def test_format_parse_roundtrip_vibration(p, d, v):
    name = VibrationName(p, d, v)
    assert parse(name.format()) == name
    assert parse(name.format()).format() == name.format()


def test_next_version(tmp_path):
    assert next_version(tmp_path, "p7a15sp86") == 1
    (tmp_path / "p7a15sp86v1.h5").touch()
    (tmp_path / "p7a15sp86v3.h5").touch()
    (tmp_path / "p7a15sp860v9.h5").touch()   # another name
    assert next_version(tmp_path, "p7a15sp86") == 4
