"""A run file to MATLAB (.mat) or CSV, for those who analyse elsewhere.

MATLAB: the variables ``run`` (name, protocol, rig, backend, status, times, format
version; ``config_json`` and ``provenance_json`` as JSON text for ``jsondecode``),
``parameters`` (a struct), ``signals`` (one struct per signal: ``data`` as a column,
``sample_rate_hz``, ``units`` and, for the tacho, ``rpm_per_volt``), ``events``
(``t_s`` a column, ``kind`` and ``detail`` char matrices, one row per event: ``cellstr``
makes cells of them) and, for a simulated run, ``sim`` (the true states, same layout).
A run whose arrays fit in :data:`MAT5_MAX_BYTES` is written by ``scipy.io.savemat``
(format 5), which needs every array whole in memory and copies it once more while
writing; a larger one is written in MATLAB's v7.3 layout (HDF5) chunk by chunk.

CSV: ``NAME.csv`` with a ``time_s`` column and one column per signal (header
``tacho_v [V]``), written chunk by chunk, and ``NAME_events.csv`` (``t_s, kind, detail``).
"""

from __future__ import annotations

import csv
import json
import re
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np

from .h5write import abandon, discard, reason, write_error
from .runfile import RunFile, _plain

#: largest run (all its arrays, as stored) written as a format-5 .mat; above: v7.3
MAT5_MAX_BYTES = 32 * 1024 * 1024
CHUNK = 1 << 20


class ExportProblem(ValueError):
    """The export cannot be done as asked (exit 2)."""


class ExportFailed(RuntimeError):
    """The export stopped on the way, e.g. the disk is full; none of its files is left (exit 1)."""


def _field(key: str) -> str:
    """A MATLAB field name: letters, digits and underscores, starting with a letter, <= 63."""
    f = re.sub(r"\W", "_", str(key))
    if not f or not f[0].isalpha():
        f = "x" + f
    return f[:63]


def _matlab_value(v):
    if v is None:
        return np.zeros((0, 0))
    if isinstance(v, bool):
        return np.array(v)
    if isinstance(v, dict):
        return {_field(k): _matlab_value(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        if all(isinstance(x, (int, float)) and not isinstance(x, bool) for x in v):
            return np.asarray(v, dtype=float)
        return json.dumps(v)
    return v


def _run_struct(run: RunFile) -> dict:
    return {"name": run.name, "protocol": run.protocol, "rig": run.rig, "backend": run.backend,
            "status": run.status, "started_utc": run.started_utc, "finished_utc": run.finished_utc,
            "format": "pamrig-run", "format_version": float(run.format_version),
            "pamrig_version": run.pamrig_version, "config_json": json.dumps(run.config),
            "provenance_json": json.dumps(run.provenance) if run.provenance is not None else ""}


def _char_matrix(texts: list[str]) -> np.ndarray:
    width = max([len(t) for t in texts] + [1])
    return np.array([t.ljust(width) for t in texts]) if texts else np.zeros((0, 0))


def _events_struct(run: RunFile) -> dict:
    ev = run.events
    return {"t_s": np.array([e.t_s for e in ev], dtype=float)[:, None] if ev else np.zeros((0, 1)),
            "kind": _char_matrix([e.kind for e in ev]), "detail": _char_matrix([e.detail for e in ev])}


def _groups(run: RunFile) -> list[tuple[str, str, list[str]]]:
    out = [("signals", "signals", run.signal_names)]
    if run.has_sim:
        out.append(("sim", "sim", run.sim_names))
    return out


def _array_bytes(run: RunFile) -> int:
    total = 0
    for group, _, names in _groups(run):
        for n in names:
            ds = run.dataset(n, group=group)
            total += ds.shape[0] * ds.dtype.itemsize
    return total


def _signal_meta(ds) -> dict:
    meta = {"sample_rate_hz": float(ds.attrs["sample_rate_hz"]), "units": str(_plain(ds.attrs.get("units", "")))}
    for k, v in ds.attrs.items():
        if k not in ("sample_rate_hz", "units"):
            meta[_field(k)] = _plain(v)
    return meta


def export_mat(run: RunFile, out: Path, version: str | None = None) -> str:
    """Write ``out``; ``version``: "5", "7.3" or None (by size). Returns the version written."""
    if version is None:
        version = "5" if _array_bytes(run) <= MAT5_MAX_BYTES else "7.3"
    if version == "5":
        _export_mat5(run, out)
    elif version == "7.3":
        _export_mat73(run, out)
    else:
        raise ExportProblem(f"MAT version {version!r}; allowed: 5, 7.3")
    return version


def _export_mat5(run: RunFile, out: Path) -> None:
    from scipy.io import savemat
    doc = {"run": _run_struct(run), "parameters": _matlab_value(run.parameters) or {"none": np.zeros((0, 0))},
           "events": _events_struct(run)}
    for group, var, names in _groups(run):
        doc[var] = {}
        for n in names:
            ds = run.dataset(n, group=group)
            doc[var][_field(n)] = {"data": ds[...][:, None], **_signal_meta(ds)}
    savemat(out, doc, do_compression=False, oned_as="column")


# ---------------------------------------------------------------- MATLAB v7.3 (HDF5)
def _mat73_header() -> bytes:
    text = (f"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: {time.strftime('%a %b %d %H:%M:%S %Y')} "
            f"HDF5 schema 1.00 .").encode("ascii")
    return text.ljust(116, b" ") + b"\x00" * 8 + b"\x00\x02IM"


_MATLAB_CLASS = {"f8": "double", "f4": "single", "i1": "int8", "i2": "int16", "i4": "int32", "i8": "int64",
                 "u1": "uint8", "u2": "uint16", "u4": "uint32", "u8": "uint64", "b1": "logical"}


def _h5_class(dtype) -> str:
    dt = np.dtype(dtype)
    return "logical" if dt.kind == "b" else _MATLAB_CLASS[f"{dt.kind}{dt.itemsize}"]


def _h5_struct(parent, name: str, keep: list):
    import h5py
    g = parent.create_group(name)
    keep.append(g)
    g.attrs["MATLAB_class"] = np.bytes_("struct")
    return g, h5py


def _h5_finish_struct(g) -> None:
    import h5py
    names = list(g.keys())
    dt = h5py.vlen_dtype(np.dtype("S1"))
    arr = np.empty(len(names), dtype=object)
    for i, n in enumerate(names):
        arr[i] = np.array([c.encode("ascii") for c in n], dtype="S1")
    g.attrs.create("MATLAB_fields", arr, dtype=dt)


def _h5_value(g, name: str, v, keep: list) -> None:
    """A MATLAB value in MATLAB's v7.3 layout (arrays stored transposed); every object made
    is added to ``keep`` (see :func:`_export_mat73`)."""
    if isinstance(v, dict):
        sub, _ = _h5_struct(g, name, keep)
        for k, x in v.items():
            _h5_value(sub, k, x, keep)
        _h5_finish_struct(sub)
        return
    if isinstance(v, str):
        codes = np.array([ord(c) for c in v], dtype=np.uint16)
        if not codes.size:
            _h5_empty(g, name, "char", keep)
            return
        ds = _h5_dataset(g, name, codes[:, None], keep)   # a 1 x L row, transposed
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        ds.attrs["MATLAB_int_decode"] = np.int32(2)
        return
    a = np.asarray(v)
    if a.dtype.kind == "U":   # a char matrix, one row per string
        if a.size == 0:
            _h5_empty(g, name, "char", keep)
            return
        codes = np.array([[ord(c) for c in row] for row in a], dtype=np.uint16)
        ds = _h5_dataset(g, name, codes.T, keep)
        ds.attrs["MATLAB_class"] = np.bytes_("char")
        ds.attrs["MATLAB_int_decode"] = np.int32(2)
        return
    if a.size == 0:
        _h5_empty(g, name, _h5_class(a.dtype if a.dtype.kind in "fiub" else np.float64), keep)
        return
    if a.dtype.kind == "b":
        a = a.astype(np.uint8)
        cls = "logical"
    else:
        cls = _h5_class(a.dtype)
    a2 = a.reshape(1, 1) if a.ndim == 0 else (a[:, None] if a.ndim == 1 else a)
    ds = _h5_dataset(g, name, a2.T, keep)
    ds.attrs["MATLAB_class"] = np.bytes_(cls)
    if cls == "logical":
        ds.attrs["MATLAB_int_decode"] = np.int32(1)


def _h5_dataset(g, name: str, data: np.ndarray, keep: list):
    """A dataset holding ``data``, made first and written then: kept open (in ``keep``)
    even if the write fails."""
    ds = g.create_dataset(name, shape=data.shape, dtype=data.dtype)
    keep.append(ds)
    ds[...] = data
    return ds


def _h5_empty(g, name: str, cls: str, keep: list) -> None:
    ds = _h5_dataset(g, name, np.zeros(2, dtype=np.uint64), keep)
    ds.attrs["MATLAB_class"] = np.bytes_(cls)
    ds.attrs["MATLAB_empty"] = np.uint8(1)


def _export_mat73(run: RunFile, out: Path) -> None:
    """The v7.3 file. Every object stays open until all is flushed: HDF5 crashes later
    if one it cannot write (a full disk) is closed. A write that fails is the ``OSError``
    it is; the file is then let go unclosed, and emptied."""
    import h5py
    try:
        f = h5py.File(out, "w", userblock_size=512, libver="earliest")
    except (OSError, RuntimeError) as exc:
        raise (write_error(exc) or exc) from None
    keep: list = []
    try:
        _mat73_body(f, run, keep)
        f.flush()   # all written: closing writes nothing more
    except BaseException as exc:
        err = write_error(exc)
        if err is None:
            f.close()
            raise
        abandon(f)
        discard(out)
        raise err from None
    finally:
        keep.clear()
    f.close()
    with open(out, "r+b") as fh:
        fh.write(_mat73_header())


def _mat73_body(f, run: RunFile, keep: list) -> None:
    _h5_value(f, "run", _run_struct(run), keep)
    _h5_value(f, "parameters", _matlab_value(run.parameters) or {"none": np.zeros((0, 0))}, keep)
    _h5_value(f, "events", _events_struct(run), keep)
    for group, var, names in _groups(run):
        g, _ = _h5_struct(f, var, keep)
        for n in names:
            src = run.dataset(n, group=group)
            sg, _ = _h5_struct(g, _field(n), keep)
            length = src.shape[0]
            ds = sg.create_dataset("data", shape=(1, length), dtype=src.dtype,
                                   chunks=(1, min(max(1, length), 65536)))
            keep.append(ds)
            ds.attrs["MATLAB_class"] = np.bytes_(_h5_class(src.dtype))
            for a in range(0, length, CHUNK):
                b = min(length, a + CHUNK)
                ds[0, a:b] = src[a:b]
                f.flush()   # a full disk is an error here, not later in a close
            for k, v in _signal_meta(src).items():
                _h5_value(sg, k, v, keep)
            _h5_finish_struct(sg)
        _h5_finish_struct(g)


# ---------------------------------------------------------------- CSV
def export_csv(run: RunFile, out: Path, with_sim: bool = False) -> tuple[Path, Path]:
    """``out`` (signals, time first) and ``out``'s ``_events.csv`` sibling."""
    cols = [("signals", n) for n in run.signal_names]
    if with_sim:
        cols += [("sim", n) for n in run.sim_names]
    if not cols:
        raise ExportProblem(f"{run.path}: no signals to export")
    dsets = [run.dataset(n, group=g) for g, n in cols]
    fs = float(dsets[0].attrs["sample_rate_hz"])
    length = min(d.shape[0] for d in dsets)
    header = ["time_s"] + [f"{'sim_' if g == 'sim' else ''}{n} [{_plain(d.attrs.get('units', ''))}]"
                           for (g, n), d in zip(cols, dsets)]
    fmt = ["%.9f"] + ["%.9g"] * len(dsets)
    with open(out, "w", newline="") as fh:
        fh.write(",".join(header) + "\n")
        for a in range(0, length, CHUNK):
            b = min(length, a + CHUNK)
            block = np.empty((b - a, 1 + len(dsets)))
            block[:, 0] = np.arange(a, b) / fs
            for j, d in enumerate(dsets):
                block[:, j + 1] = d[a:b]
            np.savetxt(fh, block, fmt=fmt, delimiter=",")
    events = out.with_name(out.stem + "_events.csv")
    with open(events, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["t_s", "kind", "detail"])
        for e in run.events:
            w.writerow([f"{e.t_s:.9f}", e.kind, e.detail])
    return out, events


#: each format's file suffix and name
FORMATS = {"mat": (".mat", "MATLAB"), "csv": (".csv", "CSV")}


def export_run(path: Path, to: str, out: Path | None = None, mat_version: str | None = None,
               with_sim: bool = False, into_folder: bool = False) -> tuple[list[Path], str]:
    """Export the run file ``path``; returns the files written and what they are.

    ``out``: the file to write, or a folder to write ``NAME.mat``/``NAME.csv`` into (with
    ``into_folder`` it is made if need be, in a folder that exists). The options, ``out``
    and the run file are checked before anything is made; a failed export leaves none of
    its files (nor a folder it made) behind.
    """
    path = Path(path)
    _check_options(to, mat_version, with_sim)
    target, folder = _target(path, to, Path(out) if out is not None else None, into_folder)
    try:
        run = RunFile(path)
    except (OSError, RuntimeError) as exc:   # h5py's reading of a damaged superblock
        raise ExportProblem(f"{path}: not a readable HDF5 file ({str(exc).splitlines()[0][:160]})") from None
    with run:
        if with_sim and not run.has_sim:
            raise ExportProblem(f"--with-sim: {path} holds no simulated states (backend {run.backend}); "
                                f"it applies to a simulated run")
        files = [target] if to == "mat" else [target, target.with_name(target.stem + "_events.csv")]
        for p in files:
            _refuse_existing(p)
        with _new_files(files, folder):
            if to == "mat":
                return files, f"MATLAB format {export_mat(run, target, mat_version)}"
            export_csv(run, target, with_sim)
            return files, "CSV"


def _check_options(to: str, mat_version: str | None, with_sim: bool) -> None:
    if to not in FORMATS:
        raise ExportProblem(f"--to {to!r}; allowed: mat, csv")
    if mat_version is not None and to != "mat":
        raise ExportProblem(f"--mat-version {mat_version} applies to --to mat only; a {FORMATS[to][1]} "
                            f"export has no format version")
    if with_sim and to != "csv":
        raise ExportProblem("--with-sim applies to --to csv only; a MATLAB export always holds a simulated "
                            "run's true states (the variable sim)")


def _target(path: Path, to: str, out: Path | None, into_folder: bool) -> tuple[Path, Path | None]:
    """The file to write and the folder to make for it (None: it exists), or one line."""
    suffix, what = FORMATS[to]
    if out is None:
        return path.with_suffix(suffix), None
    if out.is_dir() or into_folder:
        if out.exists() and not out.is_dir():
            raise ExportProblem(f"--out {out}/: {out} is a file, not a folder")
        _folder_exists(out.parent, f"{out}/")
        return out / f"{path.stem}{suffix}", None if out.is_dir() else out
    if out.suffix.lower() != suffix:
        raise ExportProblem(f"--out {out}: a {what} export is a {suffix} file (give NAME{suffix}, or a "
                            f"folder: DIR/)")
    _folder_exists(out.parent, str(out))
    return out, None


def _folder_exists(folder: Path, out: str) -> None:
    if not folder.is_dir():
        raise ExportProblem(f"--out {out}: " + (f"{folder} is not a folder" if folder.exists() else
                                                f"the folder {folder} does not exist"))


@contextmanager
def _new_files(files: list[Path], folder: Path | None) -> Iterator[None]:
    """Make ``folder`` (if given) and the empty ``files``, then write them; if anything
    fails, the files and the folder made are removed again (an error of the system's is one
    line)."""
    made: list[Path] = []
    try:
        _make(files, folder, made)
        yield
    except BaseException as exc:
        for p in reversed(made):
            if p.is_dir():
                if not any(p.iterdir()):
                    p.rmdir()
            else:
                p.unlink(missing_ok=True)
        if isinstance(exc, OSError):   # a full disk, a file system gone, a read the file refuses
            raise ExportFailed(f"the export to {files[0]} stopped ({reason(exc)}); nothing "
                               f"written") from None
        raise


def _make(files: list[Path], folder: Path | None, made: list[Path]) -> None:
    """``folder`` and the empty ``files``, each added to ``made`` once made, or one line
    (a file that appeared meanwhile, a folder the system does not let one write to)."""
    try:
        if folder is not None and not folder.is_dir():
            folder.mkdir()
            made.append(folder)
        for p in files:
            p.open("x").close()
            made.append(p)
    except FileExistsError as exc:
        raise ExportProblem(f"{exc.filename} exists; pamrig does not overwrite it (give another --out)") from None
    except OSError as exc:
        raise ExportProblem(f"cannot write {exc.filename}: {exc.strerror or exc}; give an --out in a "
                            f"folder that takes files") from None


def _refuse_existing(p: Path) -> None:
    if p.exists():
        raise ExportProblem(f"{p} exists; pamrig does not overwrite it (give another --out)")
