"""NeXus default plot of a run file, so that HDF5 viewers (H5Web, silx) show the speed.

The root group gets ``NX_class = "NXroot"`` and ``default = "entry"``; ``/entry`` is an
``NXentry`` with ``default = "speed"``; ``/entry/speed`` an ``NXdata`` with
``signal = "speed_rpm"`` and ``axes = "time_s"`` (an arm run: ``angle_deg``). Its
datasets are a quick look, not the recording: above :data:`MAX_POINTS` samples they are
means of ``decimation`` samples each (the attribute says so). The recording itself
stays in ``/signals``.
"""

from __future__ import annotations

import math

import numpy as np

from drivers.rigs.motor import RPM_PER_VOLT

from .analysis.detect import block_means

#: largest number of points of the quick look
MAX_POINTS = 100_000
ENTRY, DATA = "entry", "speed"


def write_default_plot(f) -> bool:
    """Add the NeXus entry to an open, writable h5py file; False if there is nothing to plot."""
    sig = f.get("signals")
    if sig is None:
        return False
    if "tacho_v" in sig:
        ds, name, units, long_name = sig["tacho_v"], "speed_rpm", "rpm", "speed [rpm]"
        scale = float(ds.attrs.get("rpm_per_volt", RPM_PER_VOLT))
    elif len(sig):
        key = "angle_deg" if "angle_deg" in sig else sorted(sig)[0]
        ds, name = sig[key], key
        units = str(ds.attrs.get("units", ""))
        long_name, scale = f"{key} [{units}]", 1.0
    else:
        return False
    fs = float(ds.attrs["sample_rate_hz"])
    n = ds.shape[0]
    k = max(1, math.ceil(n / MAX_POINTS))
    y = block_means(ds, k, scale).astype(np.float32)
    t = ((np.arange(len(y)) * k + (k - 1) / 2.0) / fs).astype(np.float32)
    f.attrs["NX_class"] = "NXroot"
    f.attrs["default"] = ENTRY
    if ENTRY in f:
        del f[ENTRY]
    entry = f.create_group(ENTRY)
    entry.attrs["NX_class"] = "NXentry"
    entry.attrs["default"] = DATA
    data = entry.create_group(DATA)
    data.attrs["NX_class"] = "NXdata"
    data.attrs["signal"] = name
    data.attrs["axes"] = "time_s"
    data.attrs["time_s_indices"] = 0
    title = f.attrs.get("name", "")
    data.attrs["title"] = title.decode() if isinstance(title, bytes) else str(title)
    dy = data.create_dataset(name, data=y)
    dy.attrs["units"] = units
    dy.attrs["long_name"] = long_name
    dy.attrs["decimation"] = k
    dy.attrs["source"] = ds.name
    dt = data.create_dataset("time_s", data=t)
    dt.attrs["units"] = "s"
    dt.attrs["long_name"] = "time [s]"
    return True
