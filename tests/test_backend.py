"""The simulated backend honours the driver Protocols and the clock contract."""

import time

import numpy as np
import pytest

from drivers import (AnalogInputStream, DigitalOutputs, Rig, SupportsManualSettings,
                     SupportsTrueStates, WiringError, default_wiring, open_backend)
from drivers.errors import BackendUnavailableError, DeviceNotFoundError
from drivers.rigs.motor import MotorManualSettings
from drivers.wiring import Channel, Wiring
from sim_backend.backend import quantise
from sim_backend.params import load_motor_parameters


def running(pressure_bar, beta_deg=0.0):
    """The running test's manual settings, throttle fully open."""
    return MotorManualSettings(configuration="running", pressure_bar=pressure_bar, spindle_pct=100.0,
                               beta_deg=beta_deg, displacement_deg=0.0, release_after_s=None)


def _rig(**kw):
    return open_backend("sim", default_wiring("motor"), seed=1, **kw)


def test_is_a_rig_with_the_protocols():
    rig = _rig()
    assert isinstance(rig, Rig)
    assert isinstance(rig.analog, AnalogInputStream)
    assert isinstance(rig.outputs, DigitalOutputs)
    assert isinstance(rig, SupportsManualSettings) and isinstance(rig, SupportsTrueStates)


def test_block_reads_and_sample_count():
    with _rig() as rig:
        rig.apply_manual_settings(running(7))
        rig.analog.start()
        buf = np.empty((1, 4700))
        counts = []
        for n in (4700, 100, 1):
            b = buf[:, :n]
            assert rig.analog.read_into(b) == n
            counts.append(rig.analog.samples_read)
        assert counts == [4700, 4800, 4801]
        with pytest.raises(ValueError, match="shape"):
            rig.analog.read_into(np.empty((2, 10)))


def test_an_output_acts_from_the_next_sample():
    params = load_motor_parameters("default").replace(switching_delay_s=0.0)
    with open_backend("sim", default_wiring("motor"), parameters=params, seed=1) as rig:
        rig.apply_manual_settings(running(7))
        rig.analog.start()
        buf = np.empty((1, 1000))
        rig.analog.read_into(buf)
        assert np.all(rig.true_states()["valve"] == 0)
        rig.outputs.write("optocoupler_supply", True)
        rig.analog.read_into(buf)
        valve = rig.true_states()["valve"]
        assert valve[0] == 1 and np.all(valve == 1)   # from the first sample of the next block
        speed = rig.true_states()["speed_rad_s"]
        assert speed[0] == 0.0 and speed[-1] > 0.0     # the shaft starts moving in this block


def test_safe_state_and_close():
    rig = _rig()
    rig.apply_manual_settings(running(7))
    rig.analog.start()
    rig.outputs.write("optocoupler_supply", True)
    rig.close()
    assert not rig.plant.optocoupler_supply and not rig.plant.valve_direct


def test_paced_mode_is_never_faster_than_real_time():
    w = default_wiring("motor")
    with open_backend("sim", w, realtime=True, seed=1) as rig:
        rig.analog.start()
        t0 = time.monotonic()
        buf = np.empty((1, 2350))   # 50 ms blocks
        for k in range(1, 7):
            rig.analog.read_into(buf)
            assert time.monotonic() - t0 >= k * 0.05 - 1e-3


def test_tacho_signal_units_and_quantisation():
    with _rig() as rig:
        rig.apply_manual_settings(running(7, beta_deg=16))
        rig.analog.start()
        rig.outputs.write("optocoupler_supply", True)
        buf = np.empty((1, 47000))
        rig.analog.read_into(buf)
        true_rpm = rig.true_states()["speed_rad_s"] * 30 / np.pi
        lsb = 10.0 / 2**14
        codes = buf[0] / lsb
        assert np.allclose(codes, np.round(codes))          # 14-bit codes over +-5 V
        err = buf[0] * 713.0 - true_rpm
        assert abs(err.mean() - 0.0015 * 713) < 0.3        # the offset
        assert 0.8 < err.std() / (0.002 * 713) < 1.3        # the noise


def test_quantise_clips_at_the_rails():
    assert quantise(np.array([7.0, -7.0]), 5.0).tolist() == [5.0 - 10 / 2**14, -5.0]


def test_wiring_errors():
    bad = Wiring("motor", {"tacho": Channel("tacho", "ai", "Dev1/ai0", 5.0),
                           "angle": Channel("angle", "ai", "Dev1/ai1", 5.0)})
    with pytest.raises(WiringError, match="no analog signal for role 'angle'"):
        open_backend("sim", bad)
    with _rig() as rig:
        with pytest.raises(WiringError, match="not wired"):
            rig.outputs.write("valve", True)


def test_registry_knows_the_backends_and_refuses_others():
    with pytest.raises(BackendUnavailableError, match="unknown backend 'x'; allowed: daqmx, serial, sim"):
        open_backend("x", default_wiring("motor"))
    with pytest.raises(DeviceNotFoundError, match="--backend sim"):
        open_backend("daqmx", default_wiring("motor"))
    with pytest.raises(WiringError, match="needs a port"):
        open_backend("serial", default_wiring("motor"))


def test_manual_settings_are_typed_and_complete():
    with _rig() as rig:
        with pytest.raises(TypeError):
            rig.apply_manual_settings({"configuration": "running", "pressure_bar": 7})
    with pytest.raises(TypeError):
        MotorManualSettings(configuration="running", pressure_bar=7)   # missing fields
    with pytest.raises(TypeError):
        MotorManualSettings(configuration="running", pressure_bar=7, spindle_pct=100, beta_deg=0,
                            displacement_deg=0, release_after_s=None, presure_bar=7)   # unknown field
