"""Known-answer recordings written as the lab's older tools write them: TDMS (npTDMS's
writer), LabVIEW LVM, MATLAB v5 (scipy.io) and v7.3 (HDF5 with MATLAB's header), CSV."""

from __future__ import annotations

import time

import h5py
import numpy as np

from .knowns import Known


def write_tdms(path, k: Known, *, units="V", second_channel=False, rate_property=True):
    from nptdms import ChannelObject, TdmsWriter
    props = {"unit_string": units}
    if rate_property:
        props.update(wf_increment=1.0 / k.fs, wf_start_offset=0.0, wf_samples=len(k.speed_rpm))
    data = k.volts.astype(np.float64) if units == "V" else k.speed_rpm
    with TdmsWriter(path) as w:
        half = len(data) // 2   # two segments, as LabVIEW writes block after block
        for part in (slice(0, half), slice(half, None)):
            chans = [ChannelObject("Tacho", "ai0", data[part], properties=props)]
            if second_channel:
                chans.append(ChannelObject("Tacho", "ai1", np.zeros_like(data[part]), properties=props))
            w.write_segment(chans)
    return path


def write_lvm(path, k: Known, *, decimal=".", units="Volts"):
    n = len(k.speed_rpm)
    t = np.arange(n) / k.fs
    lines = ["LabVIEW Measurement\t", "Writer_Version\t2", "Reader_Version\t2", "Separator\tTab",
             f"Decimal_Separator\t{decimal}", "Multi_Headings\tNo", "X_Columns\tOne", "Time_Pref\tRelative",
             "Operator\tlab", "Date\t2015/05/12", "Time\t10:12:13.1", "***End_of_Header***", "",
             "Channels\t1\t", f"Samples\t{n}\t", "Date\t2015/05/12\t", "Time\t10:12:13.1\t",
             f"Y_Unit_Label\t{units}\t", "X_Dimension\tTime\t", "X0\t0.0000000000000000E+0\t",
             f"Delta_X\t{1.0 / k.fs:.16E}\t", "***End_of_Header***", "X_Value\tTacho\tComment"]
    body = "\n".join(f"{a:.6f}\t{b:.6f}" for a, b in zip(t, k.volts.astype(float)))
    if decimal != ".":
        body = body.replace(".", decimal)
    with open(path, "w", encoding="latin-1") as f:
        f.write("\n".join(lines) + "\n" + body + "\n")
    return path


def write_mat5(path, k: Known):
    from scipy.io import savemat
    savemat(path, {"tacho": k.volts.astype(np.float64)[:, None], "fs": k.fs, "units": "V"})
    return path


def _mat73_header() -> bytes:
    text = (f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: "
            f"{time.strftime('%a %b %d %H:%M:%S %Y')} HDF5 schema 1.00 .").encode("ascii")
    return text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM"


def write_mat73(path, k: Known):
    """What MATLAB's save -v7.3 writes for a struct rec with fields tacho (N x 1) and Fs."""
    with h5py.File(path, "w", userblock_size=512) as f:
        g = f.create_group("rec")
        g.attrs["MATLAB_class"] = np.bytes_("struct")
        d = g.create_dataset("tacho", data=k.volts.astype(np.float64)[None, :], chunks=(1, 8192))
        d.attrs["MATLAB_class"] = np.bytes_("double")
        s = g.create_dataset("Fs", data=np.array([[k.fs]]))
        s.attrs["MATLAB_class"] = np.bytes_("double")
    with open(path, "r+b") as f:
        f.write(_mat73_header())
    return path


def write_csv(path, k: Known, *, with_time=True, header=True):
    n = len(k.speed_rpm)
    with open(path, "w") as f:
        if header:
            f.write("time [s],tacho [V]\n" if with_time else "tacho [V]\n")
        if with_time:
            t = np.arange(n) / k.fs
            f.write("\n".join(f"{a:.6f},{b:.6f}" for a, b in zip(t, k.volts.astype(float))) + "\n")
        else:
            f.write("\n".join(f"{b:.6f}" for b in k.volts.astype(float)) + "\n")
    return path
