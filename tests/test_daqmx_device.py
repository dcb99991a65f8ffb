"""Against a real NI USB-6009: skipped unless one is configured (PAMRIG_DAQMX_DEVICE=Dev1).

Wire a known voltage (or the tacho at rest) to AI0 and run
``PAMRIG_DAQMX_DEVICE=Dev1 python -m pytest tests/test_daqmx_device.py``.
"""

import os

import numpy as np
import pytest

from drivers import daqmx
from drivers.wiring import Channel, Wiring

pytestmark = pytest.mark.skipif(not os.environ.get("PAMRIG_DAQMX_DEVICE"),
                                reason="no real USB-6009 configured (set PAMRIG_DAQMX_DEVICE=Dev1 to run against one)")


def test_real_device_reads_blocks_without_losing_samples():
    dev = os.environ["PAMRIG_DAQMX_DEVICE"]
    w = Wiring("motor", {"tacho": Channel("tacho", "ai", f"{dev}/ai0", range_v=5.0),
                         "optocoupler_supply": Channel("optocoupler_supply", "do", f"{dev}/port0/line0")},
               sample_rate_hz=47000.0)
    with daqmx.open_rig(w) as rig:
        rig.analog.start()
        buf = np.empty((1, 4700))
        for k in range(1, 21):
            assert rig.analog.read_into(buf) == 4700
            assert rig.analog.samples_read == 4700 * k
        assert np.all(np.abs(buf) <= 5.0)
        rig.outputs.write("optocoupler_supply", False)


def test_real_device_is_listed():
    assert any(os.environ["PAMRIG_DAQMX_DEVICE"] in line for line in daqmx.list_devices())
