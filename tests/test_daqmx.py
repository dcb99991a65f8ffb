"""The NI-DAQmx backend at nidaqmx's own seam: the real nidaqmx code runs down to an
autospecced interpreter (as nidaqmx-python's own unit tests do), no NI driver needed."""

from unittest import mock

import numpy as np
import pytest

import nidaqmx.utils
from nidaqmx._base_interpreter import BaseInterpreter
from nidaqmx.constants import AcquisitionType, LineGrouping, TerminalConfiguration
from nidaqmx.errors import DaqError

from drivers import daqmx
from drivers.errors import DeviceLostError, DeviceNotFoundError, DeviceTimeoutError, SamplesLostError, WiringError
from drivers.wiring import Channel, Wiring, default_wiring

TOTAL_ACQUIRED = 0x192A


@pytest.fixture
def interp():
    it = mock.create_autospec(BaseInterpreter, instance=True)
    handles = iter(range(1, 100))
    it.create_task.side_effect = lambda name: (f"handle-{next(handles)}", True)
    it.get_task_attribute_string.return_value = "pamrig"
    state = {"acquired": 0}

    def read(task, n, timeout, fill_mode, data):
        data[...] = np.arange(data.size, dtype=float).reshape(data.shape) * 1e-3
        state["acquired"] += n
        return None, n
    it.read_analog_f64.side_effect = read
    it.get_read_attribute_uint64.side_effect = lambda task, attr: state["acquired"]
    it.state = state
    with mock.patch.object(nidaqmx.utils, "_select_interpreter", return_value=it):
        yield it


def motor_wiring(**kw):
    return Wiring("motor", {
        "tacho": Channel("tacho", "ai", "Dev1/ai0", range_v=5.0, terminal="diff"),
        "optocoupler": Channel("optocoupler", "ai", "Dev1/ai1", range_v=10.0, terminal="rse"),
        "optocoupler_supply": Channel("optocoupler_supply", "do", "Dev1/port0/line0"),
        "valve": Channel("valve", "do", "Dev1/port0/line1"),
    }, **{"sample_rate_hz": 24000.0, **kw})


def test_task_setup(interp):
    rig = daqmx.open_rig(motor_wiring())
    calls = interp.create_ai_voltage_chan.call_args_list
    assert [c.args[1] for c in calls] == ["Dev1/ai0", "Dev1/ai1"]
    assert [c.args[2] for c in calls] == ["tacho", "optocoupler"]
    assert calls[0].args[3] == TerminalConfiguration.DIFF.value and calls[1].args[3] == TerminalConfiguration.RSE.value
    assert calls[0].args[4:6] == (-5.0, 5.0)
    (_, rate, _, _, mode, buffer_size), _ = interp.cfg_samp_clk_timing.call_args
    assert rate == 24000.0 and mode == AcquisitionType.CONTINUOUS.value and buffer_size == 48000
    do = interp.create_do_chan.call_args_list
    assert [c.args[1] for c in do] == ["Dev1/port0/line0", "Dev1/port0/line1"]
    assert all(c.args[3] == LineGrouping.CHAN_PER_LINE.value for c in do)
    # the outputs are driven to the safe state at once
    first_write = interp.write_digital_lines.call_args_list[0].args[5]
    assert not first_write.any()
    rig.close()


def test_block_reads_into_the_callers_buffer(interp):
    with daqmx.open_rig(motor_wiring()) as rig:
        rig.analog.start()
        interp.start_task.assert_called_once()
        buf = np.empty((2, 2400))
        for k in range(1, 4):
            assert rig.analog.read_into(buf) == 2400
            assert rig.analog.samples_read == 2400 * k
        assert interp.read_analog_f64.call_args.args[4] is buf      # no copy
        assert interp.read_analog_f64.call_args.args[1] == 2400
        assert buf[1, 0] == pytest.approx(2.4)


def test_outputs_and_cleanup_on_every_exit(interp):
    rig = daqmx.open_rig(motor_wiring())
    rig.outputs.write("optocoupler_supply", True)
    assert interp.write_digital_lines.call_args.args[5].ravel().tolist() == [True, False]
    with pytest.raises(WiringError, match="not wired"):
        rig.outputs.write("SV_i1", True)
    rig.close()
    assert interp.write_digital_lines.call_args.args[5].ravel().tolist() == [False, False]   # safe state
    assert interp.clear_task.call_count == 2                                                 # ai + do


@pytest.mark.parametrize("code, error, says", [
    (-200279, SamplesLostError, "overwritten"),
    (-200361, SamplesLostError, "onboard memory overflowed"),
    (-200010, SamplesLostError, "FIFO overflowed"),
    (-200284, DeviceTimeoutError, "timeout"),
    (-200045, DeviceLostError, "plugged in"),
    (-50405, DeviceLostError, "plugged in"),
])
def test_nidaqmx_errors_map_to_the_protocols(interp, code, error, says):
    with daqmx.open_rig(motor_wiring()) as rig:
        rig.analog.start()
        interp.read_analog_f64.side_effect = DaqError("boom", code)
        with pytest.raises(error, match=says):
            rig.analog.read_into(np.empty((2, 100)))
    assert interp.clear_task.call_count == 2


def test_lost_samples_are_never_silent(interp):
    with daqmx.open_rig(motor_wiring()) as rig:
        rig.analog.start()
        buf = np.empty((2, 100))
        rig.analog.read_into(buf)
        interp.state["acquired"] += rig.buffer_samples + 50   # the device ran on, the buffer wrapped
        with pytest.raises(SamplesLostError, match="50 were overwritten"):
            rig.analog.read_into(buf)


def test_refuses_what_the_usb_6009_cannot_do(interp):
    with pytest.raises(WiringError, match="48000 S/s at most"):
        daqmx.open_rig(motor_wiring(sample_rate_hz=47000.0))        # two channels
    bad = Wiring("motor", {"tacho": Channel("tacho", "ai", "Dev1/ai0", range_v=5.0, terminal="rse")})
    with pytest.raises(WiringError, match="single-ended"):
        daqmx.open_rig(bad)
    interp.create_task.assert_not_called()


def test_driver_missing_is_one_line():
    # no mock: this machine has no NI-DAQmx driver (the test is skipped where one is)
    try:
        import nidaqmx.system
        _ = nidaqmx.system.System.local().driver_version
        pytest.skip("an NI-DAQmx driver is installed here")
    except Exception:
        pass
    with pytest.raises(DeviceNotFoundError, match="NI-DAQmx driver is not installed.*--backend sim"):
        daqmx.open_rig(default_wiring("motor"))
    with pytest.raises(DeviceNotFoundError, match="--backend sim"):
        daqmx.list_devices()


def test_the_two_valve_motor_is_refused_in_one_line_before_the_driver_is_touched():
    with mock.patch.object(daqmx, "_import", side_effect=AssertionError("nidaqmx touched")), \
            pytest.raises(WiringError) as e:
        daqmx.open_rig(default_wiring("motor-2v"))
    assert str(e.value) == ("the USB-6009 cannot count a fast encoder and its software-timed lines are too slow "
                            "to commutate: wire the two-valve motor to a serial board (docs/wiring.md)")
