"""benchmarks/fidelity.py's checks of the lab's qualitative findings, on made-up figures."""

import sys

import pytest

from tests.conftest import ROOT


@pytest.fixture(scope="module")
def fidelity():
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        import fidelity
        yield fidelity
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))


def _figures(speeds: dict):
    return lambda name: {"omega0_rpm": speeds[name.split("a")[1].split("sp")[0]]}


def test_the_pre_shift_check_passes_only_when_a05_is_fastest(fidelity):
    rig_like = {"0": 400.0, "05": 819.0, "1": 700.0, "15": 600.0, "2": 500.0, "25": 450.0}
    label, rig, shown, ok = fidelity.preshift_check(_figures(rig_like))
    assert ok and shown == "400/819/700/600/500/450" and "a0/0.5/1/1.5/2/2.5" in label and "a0.5" in rig
    rising = {a: 300.0 + 100 * i for i, a in enumerate(rig_like)}
    assert fidelity.preshift_check(_figures(rising))[3] is False


def test_the_pre_shift_check_fails_without_figures(fidelity):
    none = dict.fromkeys(("0", "05", "1", "15", "2", "25"))
    _label, _rig, shown, ok = fidelity.preshift_check(_figures(none))
    assert ok is False and shown == "n/a/n/a/n/a/n/a/n/a/n/a"
    some = {"0": 400.0, "05": None, "1": 700.0, "15": None, "2": None, "25": None}
    assert fidelity.preshift_check(_figures(some))[3] is False   # a0.5 not measured is not a pass
