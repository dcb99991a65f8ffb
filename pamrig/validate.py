"""A run file is checked before anything reads it: never a hang, never a traceback, never a misread.

Three layers, cheapest first (docs/file-format.md, "Damaged files"):

1. :func:`precheck` refuses a path that is not a regular file (a named pipe would block
   the open itself, a device reads for ever), then reads the HDF5 superblock with plain
   file I/O, before the HDF5 library touches the file: no signature, or an end-of-file
   address beyond the file's size (a truncated copy), is refused at once. A truncated file is what made
   the SWMR reader hang: the library retries a metadata read whose checksum fails,
   sleeping between attempts, for a very long time.
2. :func:`open_h5` opens with the number of those metadata read attempts bounded
   (:data:`READ_ATTEMPTS`), so a bit flip in the metadata is an error in
   milliseconds, not a hang. Where that bound cannot be set, :func:`probe` opens the
   file first in a forked child under a deadline.
3. :func:`check_structure` checks every attribute, group and dataset the readers use
   against the format: types, units, sample rates, declared sizes against the bytes
   actually stored, the events table's fields. What it returns is all a reader needs.

Every failure is a :class:`RunFileError` whose message is one line,
``FILE: damaged run file (what is wrong)`` or ``FILE: not a pamrig run file (...)``.
"""

from __future__ import annotations

import ctypes
import json
import math
import os
import select
import struct
import threading
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from .inputs import not_a_file

FORMAT = "pamrig-run"
FORMAT_VERSION = 1
STATUSES = ("running", "complete", "aborted", "failed")
SIGNATURE = b"\x89HDF\r\n\x1a\n"
#: metadata read attempts of the SWMR reader (HDF5's default for SWMR is 100, with sleeps)
READ_ATTEMPTS = 10
#: sample rates a run file may declare [Hz]: the USB-6009 does at most 48 kS/s
MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 1.0e6
#: a dataset may declare at most this many times the bytes it really stores (+ one chunk):
#: pamrig writes uncompressed; this leaves room for other tools' compression
MAX_COMPRESSION = 1000.0
#: the deadline of :func:`probe` [s]
PROBE_DEADLINE_S = float(os.environ.get("PAMRIG_OPEN_DEADLINE_S", "10"))
#: tacho units pamrig reads, and the volts of one stored unit
TACHO_UNITS = {"V": 1.0, "mV": 1.0e-3}
MAX_EVENTS = 1_000_000


class RunFileError(ValueError):
    """Not a pamrig run file, a damaged one, or one of a format version this pamrig cannot read."""


def damaged(path, what: str) -> RunFileError:
    return RunFileError(f"{path}: damaged run file ({_one_line(what)})")


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit - 3] + "..."


# ---------------------------------------------------------------- 1. the superblock
def _check_regular(path, mode: int) -> None:
    what = not_a_file(mode)
    if what == "a folder":
        raise RunFileError(f"{path}: is a folder, not a run file")
    if what is not None:
        raise RunFileError(f"{path}: is {what}, not a regular file")


def _open_regular(path: Path):
    """``path`` opened for reading if it is a regular file, else one line.

    A named pipe would block the open itself until a writer comes, a device such as
    /dev/zero reads forever: the path is checked before it is opened, and checked again
    on the descriptor (opened without blocking and without becoming a terminal) in case
    it changed in between."""
    _check_regular(path, os.stat(path).st_mode)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_NOCTTY", 0) | getattr(os, "O_CLOEXEC", 0)
    fd = os.open(path, flags)
    try:
        _check_regular(path, os.fstat(fd).st_mode)
        os.set_blocking(fd, True)
        return os.fdopen(fd, "rb")
    except BaseException:
        os.close(fd)
        raise


def precheck(path: Path) -> None:
    """Refuse a missing, empty, foreign or truncated file, or one that is not a regular
    file, before HDF5 opens it."""
    try:
        with _open_regular(path) as fh:
            size = os.fstat(fh.fileno()).st_size
            if size == 0:
                raise damaged(path, "empty: 0 bytes")
            offset = 0
            while True:   # the superblock is at 0, 512, 1024, 2048, ... (after a user block)
                fh.seek(offset)
                head = fh.read(96)
                if head[:8] == SIGNATURE:
                    break
                offset = 512 if offset == 0 else offset * 2
                if offset >= size:
                    raise RunFileError(f"{path}: not a pamrig run file (not an HDF5 file)")
    except FileNotFoundError:
        raise RunFileError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RunFileError(f"{path}: is a folder, not a run file") from None
    except PermissionError:
        raise RunFileError(f"{path}: cannot be read (permission denied)") from None
    except OSError as exc:
        raise RunFileError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    eof = _declared_eof(head)
    if eof is None:
        raise damaged(path, "superblock cut short" if len(head) < 48 else f"superblock of unknown version {head[8]}")
    if offset + eof > size:
        raise damaged(path, f"truncated: {size} bytes of the {offset + eof} the file declares")


def _declared_eof(head: bytes) -> int | None:
    """The end-of-file address a superblock declares (relative to its base), or None."""
    if len(head) < 9:
        return None
    version = head[8]
    if version in (0, 1):
        if len(head) < 24:
            return None
        size_off = head[13]
        pos = 24 + (4 if version == 1 else 0)   # version 1 adds the indexed-storage K
        # base address, free-space info address, end-of-file address
    elif version in (2, 3):
        if len(head) < 12:
            return None
        size_off = head[9]
        pos = 12   # base address, superblock extension address, end-of-file address
    else:
        return None
    if size_off not in (2, 4, 8):
        return None
    fmt = {2: "<H", 4: "<I", 8: "<Q"}[size_off]
    at = pos + 2 * size_off
    if len(head) < at + size_off:
        return None
    return struct.unpack_from(fmt, head, at)[0]


# ---------------------------------------------------------------- 2. a bounded open
def _hdf5_library():
    """The HDF5 library h5py uses, through ctypes (None where it cannot be found)."""
    candidates = []
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as fh:
            for line in fh:
                p = line.split()[-1] if line.strip() else ""
                if "libhdf5" in os.path.basename(p) and "_hl" not in os.path.basename(p) and p not in candidates:
                    candidates.append(p)
    except OSError:
        pass
    libs = Path(h5py.__file__).parent.parent / "h5py.libs"
    if libs.is_dir():
        candidates += [str(p) for p in sorted(libs.glob("libhdf5-*"))]
    for c in candidates:
        try:
            lib = ctypes.CDLL(c)
            fn = lib.H5Pset_metadata_read_attempts
        except (OSError, AttributeError):
            continue
        fn.argtypes = [ctypes.c_int64, ctypes.c_uint]
        fn.restype = ctypes.c_int
        return fn
    return None


_set_attempts = None
_set_attempts_known = False
_lock = threading.Lock()


def _bounded_fapl():
    """A file-access property list with the SWMR metadata read attempts bounded, or None."""
    global _set_attempts, _set_attempts_known
    from h5py import h5f, h5p
    with _lock:
        if not _set_attempts_known:
            try:
                _set_attempts = _hdf5_library()
            except Exception:
                _set_attempts = None
            _set_attempts_known = True
    fapl = h5p.create(h5p.FILE_ACCESS)
    fapl.set_libver_bounds(h5f.LIBVER_LATEST, h5f.LIBVER_LATEST)
    if _set_attempts is None or _set_attempts(fapl.id, READ_ATTEMPTS) < 0:
        return None
    return fapl


def bounded_open_available() -> bool:
    return _bounded_fapl() is not None


def _plain_open(path: Path):
    def open_(unlocked: bool):
        return h5py.File(path, "r", libver="latest", swmr=True, **({"locking": False} if unlocked else {}))
    return open_


def without_lock(open_):
    """``open_(True)``: the file opened without a file lock, for a reader that holds a lock
    makes the writer's final reopen (setting ``status``) fail, so a run watched or analysed
    from another process while it ends would be recorded as failed. A file this process
    has open already (writing it, say) must be opened as it was: ``open_(False)``."""
    try:
        return open_(True)
    except OSError as exc:
        if "locking flag values don't match" not in str(exc):
            raise
        return open_(False)


def open_h5(path: Path):
    """``h5py.File`` of ``path`` for SWMR reading, with bounded metadata read attempts.

    Checks the superblock first; raises :class:`RunFileError` (one line)."""
    from h5py import h5f
    precheck(path)
    fapl = _bounded_fapl()

    def bounded(unlocked: bool):
        f = fapl if unlocked else _bounded_fapl()
        if unlocked:
            f.set_file_locking(False, True)
        return h5py.File(h5f.open(os.fsencode(str(path)), h5f.ACC_RDONLY | h5f.ACC_SWMR_READ, fapl=f))

    try:
        if fapl is None:
            probe(path)
            return without_lock(_plain_open(path))
        return without_lock(bounded)
    except RunFileError:
        raise
    except FileNotFoundError:
        raise RunFileError(f"{path}: no such file") from None
    except Exception as exc:
        raise damaged(path, f"HDF5 cannot open it: {exc}") from None


def probe(path: Path, deadline_s: float = PROBE_DEADLINE_S) -> None:
    """Open and check ``path`` in a forked child; refuse it if that fails or takes too long.

    The backstop where the read attempts cannot be bounded: a call that blocks inside
    the HDF5 library cannot be interrupted in this process, but a child can be killed.
    Without ``os.fork`` (or with other threads running) the file is opened directly."""
    if not hasattr(os, "fork") or threading.active_count() > 1:
        return
    r, w = os.pipe()
    pid = os.fork()
    if pid == 0:   # the child: open, check, report one line, leave without cleanup
        try:
            os.close(r)
            msg = b""
            try:
                with without_lock(_plain_open(path)) as f:
                    check_structure(f, path)
            except RunFileError as exc:
                msg = str(exc).encode("utf-8", "replace")
            except Exception as exc:
                msg = str(damaged(path, f"HDF5 cannot read it: {exc}")).encode("utf-8", "replace")
            os.write(w, b"E" + msg if msg else b"K")
        finally:
            os._exit(0)
    os.close(w)
    try:
        ready, _, _ = select.select([r], [], [], deadline_s)
        answer = os.read(r, 65536) if ready else None
    finally:
        os.close(r)
        if answer is None:
            try:
                os.kill(pid, 9)
            except ProcessLookupError:
                pass
        os.waitpid(pid, 0)
    if answer is None:
        raise damaged(path, f"no answer from the HDF5 library within {deadline_s:g} s")
    if answer.startswith(b"E"):
        raise RunFileError(answer[1:].decode("utf-8", "replace"))
    if answer != b"K":
        raise damaged(path, "the check stopped without an answer")


# ---------------------------------------------------------------- 3. the structure
@dataclass(frozen=True)
class SignalInfo:
    """A 1-D dataset as checked: its length, rate, units and volts (or units) per stored unit."""

    name: str
    n: int
    sample_rate_hz: float
    units: str
    scale: float = 1.0


@dataclass(frozen=True)
class Checked:
    attrs: dict
    parameters: dict
    config: dict
    signals: dict
    sim: dict
    model_parameters: dict
    n_events: int
    #: what made the file, or None for a file written before provenance existed
    provenance: dict | None = None


def _text_attr(a, key: str, path, required: bool = True, default: str = "") -> str:
    if key not in a:
        if required:
            raise damaged(path, f"no root attribute {key!r}")
        return default
    v = a[key]
    if isinstance(v, bytes):
        try:
            return v.decode("utf-8")
        except UnicodeDecodeError:
            raise damaged(path, f"attribute {key!r} is not UTF-8 text") from None
    if isinstance(v, str):
        return v
    raise damaged(path, f"attribute {key!r} is {_type_name(v)}, expected text")


def _type_name(v) -> str:
    if isinstance(v, np.ndarray):
        return f"an array of {v.dtype} {v.shape}"
    if isinstance(v, np.generic):
        return f"a number ({v.dtype})"
    return type(v).__name__


def _number_attr(attrs, key: str, where: str, path) -> float:
    if key not in attrs:
        raise damaged(path, f"{where} has no attribute {key!r}")
    v = attrs[key]
    if isinstance(v, np.ndarray) and v.shape in ((), (1,)):
        v = v.reshape(-1)[0]
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise damaged(path, f"{where} attribute {key} is {_type_name(v)}, expected a number")
    x = float(v)
    if not math.isfinite(x):
        raise damaged(path, f"{where} attribute {key} = {x}")
    return x


def _json_attr(text: str, key: str, path) -> dict:
    if text == "":
        return {}
    try:
        value = json.loads(text)
    except (ValueError, RecursionError) as exc:
        raise damaged(path, f"attribute {key!r} is not JSON ({exc})") from None
    if not isinstance(value, dict):
        raise damaged(path, f"attribute {key!r} is JSON {type(value).__name__}, expected an object")
    return value


def _storage_bytes(ds) -> int:
    try:
        return int(ds.id.get_storage_size())
    except Exception:
        return 0


def _check_size(ds, where: str, path, file_size: int) -> int:
    n = int(ds.shape[0])
    declared = n * ds.dtype.itemsize
    chunk = (ds.chunks[0] if ds.chunks else n) * ds.dtype.itemsize
    stored = _storage_bytes(ds)
    limit = min(file_size, stored) * (MAX_COMPRESSION if ds.compression else 1.0) + chunk
    if declared > limit:
        raise damaged(path, f"{where} declares {n} samples ({declared / 1e6:.6g} MB) but the file "
                            f"stores {stored / 1e6:.6g} MB of it")
    return n


def _check_dataset(group, name: str, where: str, path, file_size: int) -> SignalInfo:
    obj = _open(group, name, where, path, h5py.Dataset)
    if obj.ndim != 1:
        raise damaged(path, f"{where} has shape {obj.shape}, expected one dimension")
    if obj.dtype.kind not in "fiub":
        raise damaged(path, f"{where} holds {obj.dtype}, expected numbers")
    n = _check_size(obj, where, path, file_size)
    attrs = obj.attrs
    rate = _number_attr(attrs, "sample_rate_hz", where, path)
    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        raise damaged(path, f"{where} sample_rate_hz = {rate:g}; allowed {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz")
    units = ""
    if "units" in attrs:
        u = attrs["units"]
        if isinstance(u, bytes):
            u = u.decode("utf-8", "replace")
        if not isinstance(u, str):
            raise damaged(path, f"{where} attribute units is {_type_name(u)}, expected text")
        units = u
    return SignalInfo(name, n, rate, units)


def _open(parent, key: str, where: str, path, kind):
    """``parent[key]`` if it is a ``kind`` (h5py.Group or h5py.Dataset), else one line."""
    try:
        obj = parent[key]
    except Exception as exc:
        raise damaged(path, f"{where} cannot be opened: {exc}") from None
    if not isinstance(obj, kind):
        raise damaged(path, f"{where} is a {type(obj).__name__}, expected a {kind.__name__.lower()}")
    return obj


def _group(f, name: str, path):
    return _open(f, name, f"/{name}", path, h5py.Group)


def _keys(group, where: str, path) -> list[str]:
    try:
        return list(group.keys())
    except Exception as exc:
        raise damaged(path, f"{where} unreadable: {exc}") from None


def _check_tacho(group, info: SignalInfo, path) -> SignalInfo:
    ds = group["tacho_v"]
    where = "/signals/tacho_v"
    if info.units not in TACHO_UNITS:
        raise damaged(path, f"{where} units {info.units!r}; allowed: {', '.join(TACHO_UNITS)}")
    if ds.dtype.kind != "f" and info.units == "V":
        raise damaged(path, f"{where} holds {ds.dtype} volts; a tacho in volts is float32 or float64 "
                            f"(integers are read only as mV)")
    kn = _number_attr(ds.attrs, "rpm_per_volt", where, path)
    if not 0 < kn <= 1.0e6:
        raise damaged(path, f"{where} rpm_per_volt = {kn:g}; allowed above 0 up to 1e6")
    return SignalInfo(info.name, info.n, info.sample_rate_hz, info.units, TACHO_UNITS[info.units])


def check_events(f, path, file_size: int) -> int:
    try:
        if "events" not in f:
            return 0
    except Exception as exc:
        raise damaged(path, f"root group unreadable: {exc}") from None
    ds = _open(f, "events", "/events", path, h5py.Dataset)
    if ds.ndim != 1:
        raise damaged(path, "/events is not a one-dimensional table")
    names = ds.dtype.names or ()
    if not {"t_s", "kind", "detail"} <= set(names):
        raise damaged(path, f"/events has fields ({', '.join(names) or ds.dtype.str}); expected t_s, kind, detail")
    if ds.dtype["t_s"].kind != "f":
        raise damaged(path, f"/events t_s is {ds.dtype['t_s']}, expected float64 seconds")
    for k in ("kind", "detail"):
        if h5py.check_string_dtype(ds.dtype[k]) is None and ds.dtype[k].kind not in "SUO":
            raise damaged(path, f"/events {k} is {ds.dtype[k]}, expected text")
    n = _check_size(ds, "/events", path, file_size)
    if n > MAX_EVENTS:
        raise damaged(path, f"/events declares {n} events; at most {MAX_EVENTS}")
    return n


def check_structure(f, path) -> Checked:
    """Check an open file against the format; returns what the readers use."""
    path = Path(path)
    try:
        file_size = os.path.getsize(path)
    except OSError:
        file_size = 0
    try:
        a = f.attrs
        keys = set(a.keys())
    except Exception as exc:
        raise damaged(path, f"root attributes unreadable: {exc}") from None
    attrs: dict = {"format_version": _check_format(a, keys, path)}
    for key in ("name", "protocol", "rig", "backend", "status"):
        attrs[key] = _text_attr(a, key, path)
    for key in ("started_utc", "finished_utc", "pamrig_version", "parameters", "config"):
        attrs[key] = _text_attr(a, key, path, required=False)
    if attrs["status"] not in STATUSES:
        raise damaged(path, f"status {attrs['status']!r}; allowed: {', '.join(STATUSES)}")
    parameters = _json_attr(attrs["parameters"], "parameters", path)
    provenance = None
    if "provenance" in keys:
        provenance = _json_attr(_text_attr(a, "provenance", path), "provenance", path)
    config = _json_attr(attrs["config"], "config", path)
    try:
        has = {k: k in f for k in ("signals", "sim", "events")}
    except Exception as exc:
        raise damaged(path, f"root group unreadable: {exc}") from None
    signals = _check_signals(f, has["signals"], attrs["rig"], path, file_size)
    sim, model_parameters = _check_sim(f, path, file_size) if has["sim"] else ({}, {})
    n_events = check_events(f, path, file_size)
    return Checked(attrs, parameters, config, signals, sim, model_parameters, n_events, provenance)


def _check_format(a, keys: set, path: Path) -> int:
    """The file's format_version, once its format attribute says it is a pamrig run file."""
    if "format" not in keys:
        raise RunFileError(f"{path}: not a pamrig run file (no format attribute; an HDF5 file of another tool)")
    try:
        fmt = _text_attr(a, "format", path)
    except RunFileError:
        raise RunFileError(f"{path}: not a pamrig run file (format attribute is not text)") from None
    if fmt != FORMAT:
        raise RunFileError(f"{path}: not a pamrig run file (format {fmt!r}, expected {FORMAT!r})")
    if "format_version" not in keys:
        raise damaged(path, "no format_version")
    v = a["format_version"]
    if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer, float, np.floating)) \
            or not float(v).is_integer():
        shown = _one_line(v.decode("utf-8", "replace") if isinstance(v, bytes) else
                          f"{v}" if np.ndim(v) == 0 else f"{_type_name(v)}", 40)
        raise RunFileError(f"{path}: run-file format_version {shown!r} is not supported; "
                           f"this pamrig reads format_version {FORMAT_VERSION}")
    if int(v) != FORMAT_VERSION:
        raise RunFileError(f"{path}: run-file format_version {int(v)} is not supported; "
                           f"this pamrig reads format_version {FORMAT_VERSION}")
    return int(v)


def _check_signals(f, present: bool, rig: str, path: Path, file_size: int) -> dict[str, SignalInfo]:
    """Every dataset of /signals (the tacho's constant and units too)."""
    if not present:
        raise damaged(path, "no /signals group: nothing was recorded")
    signals: dict[str, SignalInfo] = {}
    g = _group(f, "signals", path)
    for name in _keys(g, "/signals", path):
        info = _check_dataset(g, name, f"/signals/{name}", path, file_size)
        if name == "tacho_v":
            info = _check_tacho(g, info, path)
        signals[name] = info
    if rig == "motor" and "tacho_v" not in signals:
        raise damaged(path, "a motor run without /signals/tacho_v")
    return signals


def _check_sim(f, path: Path, file_size: int) -> tuple[dict[str, SignalInfo], dict]:
    """Every dataset of /sim, and the model parameters it was simulated with."""
    s = _group(f, "sim", path)
    sim = {name: _check_dataset(s, name, f"/sim/{name}", path, file_size) for name in _keys(s, "/sim", path)}
    model_parameters: dict = {}
    if "model_parameters" in s.attrs:
        mp = s.attrs["model_parameters"]
        if isinstance(mp, bytes):
            mp = mp.decode("utf-8", "replace")
        if not isinstance(mp, str):
            raise damaged(path, f"/sim attribute model_parameters is {_type_name(mp)}, expected JSON text")
        model_parameters = _json_attr(mp, "model_parameters", path)
    return sim, model_parameters
