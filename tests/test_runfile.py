import h5py
import numpy as np
import pytest

from pamrig.runfile import FORMAT_VERSION, RunFile, RunFileError, RunWriter, SignalSpec


def _writer(path, **kw):
    return RunWriter(path, name="p7a15sp86v1", protocol="running", rig="motor", backend="sim",
                     parameters={"pressure_bar": 7.0}, config={"backend": "sim"},
                     signals=[SignalSpec("tacho_v", "V", 1000.0, attrs=(("rpm_per_volt", 713.0),))],
                     sim_signals=[SignalSpec("p1_pa", "Pa", 1000.0, dtype="<f8")],
                     model_parameters={"x": 1}, pamrig_version="test", **kw)


def test_write_and_read_back(tmp_path):
    path = tmp_path / "run.h5"
    w = _writer(path)
    for k in range(3):
        w.append_block(np.full((1, 100), float(k)), {"p1_pa": np.full(100, 1e5 + k)})
    w.append_event(0.05, "start", "optocoupler supply on — ünïcode")
    w.append_event(0.2, "switch_off", "x" * 1000)
    w.close("complete")
    with RunFile(path) as r:
        assert (r.name, r.protocol, r.rig, r.backend, r.status) == ("p7a15sp86v1", "running", "motor", "sim", "complete")
        assert r.format_version == FORMAT_VERSION
        assert r.parameters == {"pressure_bar": 7.0}
        tacho = r.signal("tacho_v")
        assert tacho.shape == (300,) and tacho[150] == 1.0
        assert r.signal_attrs("tacho_v")["rpm_per_volt"] == 713.0
        assert r.sample_rate("tacho_v") == 1000.0
        assert r.sim("p1_pa")[-1] == 1e5 + 2
        assert r.model_parameters == {"x": 1}
        ev = r.events
        assert [e.kind for e in ev] == ["start", "switch_off"]
        assert ev[0].detail.endswith("ünïcode")
        assert len(ev[1].detail) == 256
        assert r.finished_utc >= r.started_utc


def test_never_overwrites(tmp_path):
    path = tmp_path / "run.h5"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        _writer(path)
    assert path.read_bytes() == b"precious"


def test_status_stays_running_until_closed(tmp_path):
    path = tmp_path / "run.h5"
    w = _writer(path)
    w.append_block(np.zeros((1, 10)))
    with RunFile(path) as r:       # a reader while the writer streams (SWMR)
        assert r.status == "running"
        assert r.n_samples() == 10
    w.close("aborted")
    assert RunFile(path).status == "aborted"


def test_rejects_other_files_and_versions(tmp_path):
    other = tmp_path / "other.h5"
    with h5py.File(other, "w") as f:
        f.attrs["format"] = "something-else"
    with pytest.raises(RunFileError, match="not a pamrig run file"):
        RunFile(other)
    future = tmp_path / "future.h5"
    with h5py.File(future, "w") as f:
        f.attrs["format"] = "pamrig-run"
        f.attrs["format_version"] = 2
    with pytest.raises(RunFileError, match="format_version 2 is not supported"):
        RunFile(future)
    junk = tmp_path / "junk.h5"
    junk.write_text("not hdf5")
    with pytest.raises(RunFileError, match="not an HDF5 file"):
        RunFile(junk)


def test_a_run_file_appears_whole_and_never_twice(tmp_path):
    """Created under a hidden name, then linked: the name exists only with its header, a
    taken name is FileExistsError, and a set-up file left by a dead run is cleared."""
    stale = tmp_path / ".run.h5.999999999-abcd1234.part"     # no such process
    stale.write_bytes(b"")
    w = _writer(tmp_path / "run.h5")
    assert not stale.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]
    with RunFile(tmp_path / "run.h5") as r:                 # readable at once, header and all
        assert r.status == "running" and r.n_samples() == 0
    with pytest.raises(FileExistsError):
        _writer(tmp_path / "run.h5")
    w.close("complete")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.h5"]
