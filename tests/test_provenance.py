"""Provenance in every run file, and the NeXus default plot for HDF5 viewers."""

import json
import re
import sys
from types import SimpleNamespace
from unittest import mock

import h5py
import numpy as np
import pytest

from drivers import daqmx, serial_board
from drivers.serial_protocol import BoardInfo
from drivers.wiring import default_wiring
from pamrig import __version__, nexus, provenance
from pamrig.runfile import RunFile
from pamrig.runner import RunRequest, run

from .knowns import running, write_run

KEYS = {"command_line", "host", "user", "timezone", "versions", "device", "parameter_set"}


@pytest.fixture(scope="module")
def sim_file(tmp_path_factory):
    out = tmp_path_factory.mktemp("prov")
    argv = ["pamrig", "run", "p8a40", "--ringdown-s", "0.5"]
    with mock.patch.object(sys, "argv", argv):
        outcome = run(RunRequest(name="p8a40", out_dir=out, seed=1, durations={"ringdown_s": 0.5}),
                      echo=lambda m: None)
    return outcome.path


def test_a_sim_run_records_its_provenance(sim_file):
    with RunFile(sim_file) as r:
        p = r.provenance
        model = r.model_parameters
    assert set(p) == KEYS
    assert p["command_line"] == ["pamrig", "run", "p8a40", "--ringdown-s", "0.5"]
    assert isinstance(p["host"], str) and p["host"]
    assert re.fullmatch(r".+ \(UTC[+-]\d\d:\d\d\)", p["timezone"])
    v = p["versions"]
    assert set(v) == {"pamrig", "python", "numpy", "scipy", "h5py", "hdf5", "numba", "nidaqmx"}
    assert v["pamrig"] == __version__ and v["numpy"] == np.__version__ and v["hdf5"] == h5py.version.hdf5_version
    assert v["python"] == ".".join(map(str, sys.version_info[:3]))
    assert p["device"] is None                      # the simulated rig
    ps = p["parameter_set"]
    assert ps["name"] == "lab" and re.fullmatch(r"[0-9a-f]{64}", ps["sha256"])
    # the hash is over the parameter set's values, as the file records them in /sim
    assert ps == provenance.parameter_set(model)
    changed = json.loads(json.dumps(model))
    changed["parameters"]["shaft_kg_m2"] *= 1.01
    assert provenance.parameter_set(changed)["sha256"] != ps["sha256"]


def test_every_writer_records_provenance(tmp_path):
    path = write_run(tmp_path / "r.h5", running(t_end=1.0), "running")
    with RunFile(path) as r:
        assert set(r.provenance) == KEYS and r.provenance["versions"]["pamrig"] == __version__


def test_the_daqmx_backend_records_the_device():
    rig = daqmx.DaqmxRig.__new__(daqmx.DaqmxRig)
    rig.wiring = default_wiring("motor")
    fake = SimpleNamespace(product_type="USB-6009", serial_num=0x1A2B3C4)
    with mock.patch("nidaqmx.system.Device", return_value=fake) as dev:
        info = provenance.device_of(rig)
    dev.assert_called_once_with("Dev1")
    assert info == {"name": "Dev1", "product_type": "USB-6009", "serial_number": "1A2B3C4"}
    with mock.patch("nidaqmx.system.Device", side_effect=RuntimeError("device gone")):
        assert provenance.device_of(rig) == {"name": "Dev1", "error": "device gone"}


def test_the_serial_backend_records_the_board():
    rig = serial_board.SerialRig.__new__(serial_board.SerialRig)
    rig.board = SimpleNamespace(port_name="/dev/ttyACM0",
                                info=BoardInfo(1, 4, 4, 2, 50000, 12, 3.3, "pamrig-rp2040"))
    info = provenance.device_of(rig)
    assert info["board"] == "pamrig-rp2040" and info["port"] == "/dev/ttyACM0"
    assert info["protocol_version"] == 1 and info["max_rate_hz"] == 50000


def _default_nxdata(f):
    entry = f[f.attrs["default"]]
    assert entry.attrs["NX_class"] == "NXentry"
    data = entry[entry.attrs["default"]]
    assert data.attrs["NX_class"] == "NXdata"
    return data


def test_nexus_default_plot_is_the_speed(sim_file):
    with h5py.File(sim_file, "r") as f:
        assert f.attrs["NX_class"] == "NXroot"
        data = _default_nxdata(f)
        signal, axes = data.attrs["signal"], data.attrs["axes"]
        assert (signal, axes) == ("speed_rpm", "time_s")
        y, t = data[signal][...], data[axes][...]
        assert data[signal].attrs["units"] == "rpm" and data[axes].attrs["units"] == "s"
        u = f["signals/tacho_v"]
        fs, k = u.attrs["sample_rate_hz"], u.attrs["rpm_per_volt"]
        dec = int(data[signal].attrs["decimation"])
        n = len(y)
        assert n == u.shape[0] // dec and n <= nexus.MAX_POINTS
        want = u[:n * dec].astype(float).reshape(n, dec).mean(axis=1) * k
        assert np.allclose(y, want, rtol=1e-5, atol=1e-3)
        assert t[0] == pytest.approx((dec - 1) / 2 / fs, abs=1e-6)
        assert t[-1] == pytest.approx(((n - 1) * dec + (dec - 1) / 2) / fs, rel=1e-6)


def test_nexus_quick_look_is_decimated_for_long_runs(tmp_path, monkeypatch):
    monkeypatch.setattr(nexus, "MAX_POINTS", 1000)
    k = running(t_end=1.0)                     # 10000 samples: means of 10
    path = write_run(tmp_path / "r.h5", k, "running")
    with h5py.File(path, "r") as f:
        data = _default_nxdata(f)
        assert data["speed_rpm"].attrs["decimation"] == 10 and data["speed_rpm"].shape == (1000,)
        assert np.allclose(data["speed_rpm"][...], k.volts.astype(float).reshape(1000, 10).mean(1) * 713.0,
                           rtol=1e-5, atol=1e-3)
