"""Run files: one HDF5 file per run, streamed with SWMR and readable after a crash.

Format ``pamrig-run``, format_version 1 (docs/file-format.md). The writer creates
every dataset first, switches to SWMR mode, then appends and flushes block by
block: if the process dies, the file holds everything but the block in flight and
its ``status`` still says ``running``. On a clean close the file is reopened
normally to set ``status`` and ``finished_utc``.

:class:`RunFile` is the one reader everything else uses.
"""

from __future__ import annotations

import errno
import json
import math
import os
import secrets
from collections.abc import Sequence
from dataclasses import dataclass
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Protocol

import h5py
import numpy as np

from .h5write import abandon, discard, errno_of, reason, write_error
from .validate import FORMAT, FORMAT_VERSION, STATUSES, RunFileError, check_structure, damaged, open_h5

KIND_LEN = 32
DETAIL_LEN = 256
CHUNK_SAMPLES = 16384
#: per-dataset chunk cache of the writer: two chunks, enough to combine block writes
CHUNK_CACHE_BYTES = 2 * CHUNK_SAMPLES * 8

EVENT_DTYPE = np.dtype([
    ("t_s", "<f8"),
    ("kind", h5py.string_dtype("utf-8", KIND_LEN)),
    ("detail", h5py.string_dtype("utf-8", DETAIL_LEN)),
])


def utc_now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


def _fixed(text: str, size: int) -> bytes:
    """UTF-8 bytes of ``text`` cut to ``size`` bytes on a character boundary."""
    raw = text.encode("utf-8")
    if len(raw) <= size:
        return raw
    return raw[:size].decode("utf-8", errors="ignore").encode("utf-8")


@dataclass(frozen=True)
class SignalSpec:
    """A dataset to stream: its name under its group, units, rate and type."""

    name: str
    units: str
    sample_rate_hz: float
    dtype: str = "<f4"
    attrs: tuple[tuple[str, object], ...] = ()
    #: the shape of one sample (``()``: one value per sample)
    shape: tuple[int, ...] = ()

    @classmethod
    def described(cls, d) -> "SignalSpec":
        """The dataset a stream's :class:`drivers.describe.DataDescriptor` describes."""
        return cls(d.name, d.units, d.sample_rate_hz, dtype=d.dtype, attrs=tuple(d.attrs), shape=tuple(d.shape))


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    return str(o)


def to_json(obj) -> str:
    def clean(x):
        if isinstance(x, float) and not math.isfinite(x):
            return None
        if isinstance(x, dict):
            return {k: clean(v) for k, v in x.items()}
        if isinstance(x, (list, tuple)):
            return [clean(v) for v in x]
        return x
    return json.dumps(clean(obj), default=_json_default, sort_keys=True)


#: the hidden name of a run file being set up: ``.<name>.h5.<pid>-<random>.part``
PART_SUFFIX = ".part"


def _publish(tmp: Path, path: Path) -> None:
    """Give the file ``tmp`` the name ``path`` at once; FileExistsError if it is taken."""
    try:
        os.link(tmp, path)            # atomic, and refuses an existing name
    except FileExistsError:
        raise
    except OSError:                   # a file system without hard links: reserve, then replace
        fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
        os.close(fd)
        os.replace(tmp, path)
        return
    tmp.unlink()


def _remove_stale_parts(folder: Path) -> None:
    """Remove hidden set-up files left by runs killed while they set up their file."""
    try:
        parts = list(folder.glob(f".*.h5.*{PART_SUFFIX}"))
    except OSError:
        return
    for p in parts:
        pid = p.name.rsplit(".", 2)[-2].split("-")[0]
        if pid.isdigit() and not _alive(int(pid)):
            p.unlink(missing_ok=True)


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:
        return True
    return True


class RunWriter:
    """Streams one run into ``path``; never overwrites a file (exclusive create)."""

    def __init__(self, path: Path, *, name: str, protocol: str, rig: str, backend: str,
                 parameters: dict, config: dict, signals: list[SignalSpec],
                 sim_signals: list[SignalSpec] | None = None, model_parameters: dict | None = None,
                 pamrig_version: str = "", provenance: dict | None = None):
        self.path = Path(path)
        if os.path.lexists(self.path):
            raise FileExistsError(errno.EEXIST, "a run file is never overwritten", str(self.path))
        # the file is made whole under a hidden name, then published under its own name in
        # one step that fails if the name is taken: a run file never exists without its
        # header, and two runs never get the same version
        _remove_stale_parts(self.path.parent)
        tmp = self.path.with_name(f".{self.path.name}.{os.getpid()}-{secrets.token_hex(4)}{PART_SUFFIX}")
        self._f = f = _create_part(tmp)
        try:
            f.attrs["format"] = FORMAT
            f.attrs["format_version"] = FORMAT_VERSION
            f.attrs["name"] = name
            f.attrs["protocol"] = protocol
            f.attrs["rig"] = rig
            f.attrs["backend"] = backend
            f.attrs["status"] = "running"
            f.attrs["started_utc"] = utc_now()
            f.attrs["finished_utc"] = ""
            f.attrs["parameters"] = to_json(parameters)
            f.attrs["config"] = to_json(config)
            f.attrs["pamrig_version"] = pamrig_version
            if provenance is None:
                from .provenance import collect
                provenance = collect()
            f.attrs["provenance"] = to_json(provenance)
            self._signals = [self._create(f.require_group("signals"), s) for s in signals]
            self._sim = []
            if sim_signals:
                g = f.require_group("sim")
                g.attrs["model_parameters"] = to_json(model_parameters or {})
                self._sim = [self._create(g, s) for s in sim_signals]
            self._events = f.create_dataset("events", shape=(0,), maxshape=(None,), dtype=EVENT_DTYPE,
                                            chunks=(256,))
            f.swmr_mode = True
            f.flush()
            _publish(tmp, self.path)
        except BaseException as exc:
            err = _give_up_set_up(f, tmp, exc)
            if err is None:
                raise
            raise err from None
        self._start_stream()

    def _start_stream(self) -> None:
        self.samples_written = 0
        self.sim_samples_written = 0
        self._closed = False
        #: the first write that failed (then nothing more is written but the final status)
        self.failure: OSError | None = None
        #: samples, simulated samples and events on disk: what the last flush wrote
        self._flushed = (0, 0, 0)
        #: events not yet on disk (written again if a write fails before they are)
        self._unflushed: list[np.ndarray] = []
        #: the SWMR session is open (until :meth:`end_stream` or :meth:`close`)
        self._streaming = True

    @staticmethod
    def _create(group: h5py.Group, s: SignalSpec) -> h5py.Dataset:
        ds = group.create_dataset(s.name, shape=(0, *s.shape), maxshape=(None, *s.shape), dtype=s.dtype,
                                  chunks=(CHUNK_SAMPLES, *s.shape))
        ds.attrs["units"] = s.units
        ds.attrs["sample_rate_hz"] = float(s.sample_rate_hz)
        for k, v in s.attrs:
            ds.attrs[k] = v
        return ds

    @staticmethod
    def _append(ds: h5py.Dataset, start: int, values: np.ndarray) -> None:
        n = values.shape[0]
        ds.resize((start + n, *ds.shape[1:]))
        ds[start:start + n] = values

    def append_block(self, data: np.ndarray, sim_states: dict | None = None) -> None:
        """Append one block: ``data[i]`` is signal ``i``'s samples; ``sim_states`` by name.
        A write that fails raises the ``OSError`` it is (:attr:`failure`); the file then
        takes no more samples."""
        if self.failure is not None:
            raise self.failure
        try:
            self._write_block(data, sim_states)
            self._f.flush()
        except Exception as exc:
            raise self._failed(exc) from None
        self._flushed = (self.samples_written, self.sim_samples_written, self._events.shape[0])
        self._unflushed.clear()

    def _write_block(self, data: np.ndarray, sim_states: dict | None) -> None:
        n = data.shape[1]
        for ds, row in zip(self._signals, data):
            self._append(ds, self.samples_written, row)
        self.samples_written += n
        if self._sim and sim_states is not None:
            m = None
            for ds in self._sim:
                values = sim_states[ds.name.rsplit("/", 1)[-1]]
                self._append(ds, self.sim_samples_written, values)
                m = values.shape[0]
            self.sim_samples_written += m or 0

    def _failed(self, exc: BaseException) -> BaseException:
        """Note the first write that failed; the error to raise for ``exc``."""
        err = write_error(exc)
        if err is None:
            return exc
        if self.failure is None:
            self.failure = err
        return self.failure

    def append_event(self, t_s: float, kind: str, detail: str = "") -> None:
        row = np.array([(t_s, _fixed(kind, KIND_LEN), _fixed(detail, DETAIL_LEN))], dtype=EVENT_DTYPE)
        self._unflushed.append(row)
        if self.failure is None:   # after a failed write it is written with the final status
            try:
                self._write_events([row])   # flushed with the next block (or on close)
            except Exception as exc:
                raise self._failed(exc) from None

    def _write_events(self, rows: list[np.ndarray]) -> None:
        for row in rows:
            n = self._events.shape[0]
            self._events.resize((n + 1,))
            self._events[n:n + 1] = row

    def end_stream(self) -> None:
        """Close the stream: the file can then be read whole (its status still ``running``)
        before :meth:`close` records how the run ended. Nothing can be appended after it.
        After a failed write the stream stays for :meth:`close` to end (closing it could crash)."""
        if not self._streaming or self.failure is not None:
            return
        try:
            self._f.flush()
        except Exception as exc:
            if self._failed(exc) is not self.failure:
                raise
            return
        self._streaming = False
        self._f.close()

    def close(self, status: str, event: tuple[float, str, str] | None = None) -> None:
        """End the stream and record the final status (``complete``, ``aborted``, ``failed``);
        ``event`` (``t_s, kind, detail``), the last event, is added if it can be, also after
        :meth:`end_stream` (the status matters more).

        After a failed write the file keeps what the disk holds; its status is set if that
        can still be written, else :class:`OSError` says so (the file says ``running``)."""
        if self._closed:
            return
        if status not in STATUSES:
            raise ValueError(f"status {status!r}; allowed: {', '.join(STATUSES)}")
        self._closed = True
        if not self._streaming:   # after end_stream: the file is opened again for the rest
            self._finish(status, in_place=False, event=event)
            return
        if event is not None:
            try:
                self.append_event(*event)
            except Exception:
                pass
        in_place = False
        if self.failure is None:
            try:
                self._f.flush()
                in_place = self._set_status(status)
            except Exception as exc:
                if self._failed(exc) is not self.failure:
                    raise
        if self.failure is not None:
            self._close_after_failure(status)
            return
        self._f.close()
        self._finish(status, in_place)

    def _set_status(self, status: str) -> bool:
        """Write the final status in place, in the SWMR session (a full disk cannot stop
        that); False if this HDF5 does not modify attributes there."""
        try:
            self._f.attrs.modify("status", status)
            self._f.attrs.modify("finished_utc", utc_now())
        except Exception as exc:
            if errno_of(exc) is not None:   # the disk refused it
                raise
            return False
        self._f.flush()
        return True

    def _close_after_failure(self, status: str) -> None:
        """Drop what the disk did not take, then write the events and the status in place;
        if even that cannot be written, let the file go as the disk holds it."""
        f = self._f
        samples, sim_samples, events = self._flushed
        try:
            for ds in self._signals:
                ds.resize((samples, *ds.shape[1:]))
            for ds in self._sim:
                ds.resize((sim_samples, *ds.shape[1:]))
            self._events.resize((events,))
            f.flush()   # nothing but chunks already on disk left to write
            self.samples_written, self.sim_samples_written = samples, sim_samples
            self._write_events(self._unflushed)
            f.attrs.modify("status", status)
            f.attrs.modify("finished_utc", utc_now())
            f.flush()
        except Exception:
            abandon(f)
            err = self.failure or OSError(errno.EIO, "write failed")
            raise OSError(err.errno, f"the file's status could not be written (it says running); the "
                                     f"{samples} samples on disk are kept") from None
        f.close()

    def _finish(self, status: str, in_place: bool, event: tuple[float, str, str] | None = None) -> None:
        """The final status (unless written in place), after ``event`` if it can be written,
        and the viewers' quick look if the disk has room for it (else the file is not opened again)."""
        room = _room_for_plot(self.path, self.samples_written)
        if in_place and not room:
            _no_plot(self.path, "the disk is nearly full")
            return
        try:
            with h5py.File(self.path, "r+", libver="latest") as f:
                if event is not None:
                    _last_event(f["events"], event)
                if not in_place:
                    f.attrs["status"] = status
                    f.attrs["finished_utc"] = utc_now()
                    f.flush()
                if room:
                    _write_plot(f)
        except Exception as exc:
            err = write_error(exc)
            if err is None:
                raise
            raise OSError(err.errno, f"{reason(err)}: the file's status could not be written") from None


def _last_event(events: h5py.Dataset, event: tuple[float, str, str]) -> None:
    """Append the last event to a file opened again, if it can be: the status matters more."""
    t_s, kind, detail = event
    try:
        n = events.shape[0]
        events.resize((n + 1,))
        events[n:n + 1] = np.array([(t_s, _fixed(kind, KIND_LEN), _fixed(detail, DETAIL_LEN))], dtype=EVENT_DTYPE)
    except Exception:
        pass


def _no_plot(path: Path, why: object) -> None:
    import logging
    text = str(why)
    logging.getLogger(__name__).warning("%s: no NeXus default plot: %s", path,
                                        text.splitlines()[0] if text else repr(why))


def _write_plot(f: h5py.File) -> None:
    """The viewers' quick look; the run is recorded without it if it cannot be written."""
    try:
        from .nexus import write_default_plot
        write_default_plot(f)
        f.flush()
    except Exception as exc:
        _drop_plot(f)
        _no_plot(Path(f.filename), exc)


#: free space the quick look leaves on the disk at the least [bytes]
PLOT_MARGIN_BYTES = 1 << 20


def _room_for_plot(path: Path, samples: int) -> bool:
    """Whether the disk has room for the quick look and a margin."""
    from .nexus import MAX_POINTS
    need = 2 * 4 * min(samples, MAX_POINTS) + PLOT_MARGIN_BYTES
    try:
        st = os.statvfs(path)
    except (OSError, AttributeError):   # no statvfs: try
        return True
    return st.f_bavail * st.f_frsize >= need


def _drop_plot(f: h5py.File) -> None:
    """Remove a quick look that could not be written whole (the file closes without it)."""
    try:
        if "entry" in f:
            del f["entry"]
        f.flush()
    except Exception:
        pass


def _create_part(tmp: Path) -> h5py.File:
    """The hidden file a run file is set up in; a write error (e.g. no room for the
    superblock) is the ``OSError`` it is, and leaves nothing behind."""
    try:
        return h5py.File(tmp, "x", libver="latest", rdcc_nbytes=CHUNK_CACHE_BYTES)
    except BaseException as exc:
        tmp.unlink(missing_ok=True)
        err = write_error(exc)
        if err is None:
            raise
        raise err from None


def _give_up_set_up(f: h5py.File, tmp: Path, exc: BaseException) -> OSError | None:
    """A run file whose set-up failed: closed and removed; one that cannot be written is
    let go (closing it could crash) and its space freed. The write error, if it is one."""
    err = write_error(exc)
    if err is None or isinstance(exc, FileExistsError):
        f.close()
        tmp.unlink(missing_ok=True)
        return None
    abandon(f)
    discard(tmp)
    return err


# ---------------------------------------------------------------- reading
@dataclass(frozen=True)
class Event:
    t_s: float
    kind: str
    detail: str


class RunFile:
    """Read a run file (also one still being written, or left by a crash).

    ``RunFile(path)`` checks the format and version; then ``.name``, ``.protocol``,
    ``.status``, ``.parameters`` (dict), ``.config`` (dict), ``.events``,
    ``.signal("tacho_v")``, ``.sample_rate("tacho_v")``, ``.sim("p1_pa")``.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._f = open_h5(self.path)   # the superblock checked, the read attempts bounded
        try:
            c = check_structure(self._f, self.path)
        except BaseException:
            self._f.close()
            raise
        self.checked = c
        a = c.attrs
        self.format_version = a["format_version"]
        self.name = a["name"]
        self.protocol = a["protocol"]
        self.rig = a["rig"]
        self.backend = a["backend"]
        self.status = a["status"]
        self.started_utc = a["started_utc"]
        self.finished_utc = a["finished_utc"]
        self.pamrig_version = a["pamrig_version"]
        self.parameters = c.parameters
        self.config = c.config
        #: one handle per dataset: refreshing a second SWMR handle of a dataset makes HDF5
        #: read every chunk of it as its first chunk (seen with HDF5 2.0.0), so never open two
        self._handles: dict[str, h5py.Dataset] = {}
        #: what made the file (dict), or None for a file written before provenance existed
        self.provenance = c.provenance

    def close(self) -> None:
        self._handles.clear()
        self._f.close()

    def __enter__(self) -> "RunFile":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # signals
    @property
    def signal_names(self) -> list[str]:
        return list(self.checked.signals)

    def _ds(self, group: str, name: str) -> h5py.Dataset:
        known = self.checked.signals if group == "signals" else self.checked.sim if group == "sim" else {}
        if name not in known:
            raise RunFileError(f"{self.path}: no {group} dataset {name!r}")
        return self._handle(f"{group}/{name}")

    def _handle(self, key: str) -> h5py.Dataset:
        try:
            ds = self._handles.get(key)
            if ds is None:
                ds = self._handles[key] = self._f[key]
            ds.refresh()
        except Exception as exc:
            raise damaged(self.path, f"/{key} unreadable: {exc}") from None
        return ds

    def dataset(self, name: str, group: str = "signals") -> h5py.Dataset:
        """The HDF5 dataset itself, to read slices of a long recording."""
        return self._ds(group, name)

    def _read(self, group: str, name: str) -> np.ndarray:
        ds = self._ds(group, name)
        try:
            return ds[...]
        except Exception as exc:
            raise damaged(self.path, f"/{group}/{name} unreadable: {exc}") from None

    def signal(self, name: str) -> np.ndarray:
        """A signal in its stored units (the tacho: see :meth:`volts_per_unit`)."""
        return self._read("signals", name)

    def signal_attrs(self, name: str) -> dict:
        return {k: _plain(v) for k, v in self._ds("signals", name).attrs.items()}

    def sample_rate(self, name: str, group: str = "signals") -> float:
        known = self.checked.signals if group == "signals" else self.checked.sim
        if name not in known:
            raise RunFileError(f"{self.path}: no {group} dataset {name!r}")
        return known[name].sample_rate_hz

    def volts_per_unit(self, name: str = "tacho_v") -> float:
        """Volts of one stored unit of a signal (1 for volts, 1e-3 for a tacho stored in mV)."""
        if name not in self.checked.signals:
            raise RunFileError(f"{self.path}: no signals dataset {name!r}")
        return self.checked.signals[name].scale

    def n_samples(self, name: str = "tacho_v") -> int:
        return int(self._ds("signals", name).shape[0])

    # simulated runs
    @property
    def has_sim(self) -> bool:
        return bool(self.checked.sim)

    @property
    def sim_names(self) -> list[str]:
        return list(self.checked.sim)

    def sim(self, name: str) -> np.ndarray:
        return self._read("sim", name)

    @property
    def model_parameters(self) -> dict:
        return self.checked.model_parameters

    # events
    @property
    def events(self) -> list[Event]:
        if self.checked.n_events == 0 and "events" not in self._f:
            return []
        ds = self._handle("events")
        try:
            rows = ds[...]
        except Exception as exc:
            raise damaged(self.path, f"/events unreadable: {exc}") from None
        events = [Event(float(r["t_s"]), _text(r["kind"]), _text(r["detail"])) for r in rows]
        bad = [e for e in events if not math.isfinite(e.t_s)]
        if bad:
            raise damaged(self.path, f"/events: {len(bad)} event(s) at a time that is not a number "
                                     f"(first: {bad[0].kind} at {bad[0].t_s})")
        return events

    def event_times(self, kind: str) -> list[float]:
        return [e.t_s for e in self.events if e.kind == kind]


def _text(v) -> str:
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    return "" if v is None else str(v)


def _plain(v):
    if isinstance(v, bytes):
        return v.decode("utf-8", errors="replace")
    if isinstance(v, np.generic):
        return v.item()
    return v


class Recording(Protocol):
    """What the analysis reads of a run: a :class:`RunFile`, or a recording held in memory
    (the simulated twin's, :class:`pamrig.twin.TwinRun`)."""

    @property
    def name(self) -> str: ...
    @property
    def protocol(self) -> str: ...
    @property
    def rig(self) -> str: ...
    @property
    def status(self) -> str: ...
    @property
    def path(self) -> str | Path: ...
    @property
    def parameters(self) -> dict: ...
    @property
    def signal_names(self) -> Sequence[str]: ...
    @property
    def events(self) -> list[Event]: ...

    def dataset(self, name: str, group: str = "signals") -> Any: ...
    def signal(self, name: str) -> np.ndarray: ...
    def signal_attrs(self, name: str) -> dict: ...
    def sample_rate(self, name: str, group: str = "signals") -> float: ...
    def volts_per_unit(self, name: str) -> float: ...
    def n_samples(self, name: str = "tacho_v") -> int: ...
    def event_times(self, kind: str) -> list[float]: ...
