"""Readers of the lab's older recordings: TDMS, LabVIEW LVM, MATLAB .mat (v4/v5, v7.3), CSV.

Each reader lists the file's signal channels as :class:`Channel` objects (name, length,
sample rate and units where the file says them) whose samples are read in chunks, so a
recording of any length is imported in bounded memory (except a v4/v5 .mat, which
scipy.io reads whole). :func:`import_recording` (``pamrig import``) turns one channel
into a run file of format version 1 with ``backend = "import"``.

TDMS needs npTDMS, in the optional extra ``[legacy]``; nothing else here needs more
than numpy, scipy and h5py. Every problem with a file or the options is one line
(:class:`ImportProblem`, exit 2).
"""

from __future__ import annotations

import bisect
import io
import logging
import math
import os
import re
import secrets
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NoReturn

import numpy as np

from drivers.rigs.motor import RPM_PER_VOLT

from .inputs import not_a_file

#: samples per chunk read from a source and appended to the run file
CHUNK = 1 << 20
#: the lab's tacho generator [rpm/V] (drivers.rigs.motor), when neither the file nor --rpm-per-volt says
DEFAULT_RPM_PER_VOLT = RPM_PER_VOLT
#: a channel shorter than this is a setting, not a signal
MIN_SAMPLES = 16
#: a rate read from written times snaps to a rounder one at most this far away (relative)
SNAP_REL = 1e-4
#: the widest input range of the supported devices (the USB-6009's +-20 V): a sample beyond
#: it, or not a number, is not a reading, and pamrig's reader refuses a file that holds one
MAX_INPUT_V = 20.0
LEGACY_HINT = 'reading TDMS files needs npTDMS: pip install "pamrig[legacy]"'

_VOLT_UNITS = {"v": 1.0, "volt": 1.0, "volts": 1.0, "mv": 1e-3, "millivolts": 1e-3}
_RPM_UNITS = {"rpm", "1/min", "u/min", "min^-1", "min-1", "r/min", "rev/min"}
_RATE_KEYS = {"fs", "rate", "sample_rate", "sample_rate_hz", "samplerate", "sampling_rate", "srate",
              "sampling_frequency", "rate_hz"}
_STEP_KEYS = {"dt", "ts", "delta_x", "wf_increment", "sample_interval", "dx", "dt_s"}
_TIME_KEYS = {"t", "time", "t_s", "time_s", "zeit", "x_value", "timestamp"}
_UNIT_KEYS = {"units", "unit", "unit_string", "y_unit_label"}


class ImportProblem(ValueError):
    """A file that cannot be imported as asked, or options that do not fit it (exit 2)."""


@dataclass
class Channel:
    """One signal of a source file."""

    name: str
    chunks: Callable[[], Iterator[np.ndarray]]   # the samples, chunk after chunk
    n_samples: int | None = None                  # None: not known before reading (text files)
    rate_hz: float | None = None
    rate_from: str = ""                           # where the rate came from ("wf_increment", ...)
    units: str | None = None                      # as the file says them
    rpm_per_volt: float | None = None             # when the file says it (pamrig's own exports)

    def describe(self) -> str:
        bits = [f"{self.n_samples} samples" if self.n_samples is not None else None,
                f"{self.rate_hz:g} Hz" if self.rate_hz else "no rate",
                self.units or None]
        return f"{self.name} ({', '.join(b for b in bits if b)})"


@dataclass
class Source:
    path: Path
    format: str              # "tdms", "lvm", "mat5", "mat73", "csv"
    channels: list[Channel]
    close: Callable[[], None] = lambda: None


def _ident(key: str) -> str:
    return re.sub(r"[\s\[\]()]+", "_", key.strip().lower()).strip("_")


def _unit_key(text: str | None) -> str:
    return "" if text is None else text.strip().lower()


def volts_factor(units: str | None, rpm_per_volt: float) -> tuple[float, str] | None:
    """``(factor, canonical units)`` turning samples in ``units`` into volts; None if unknown."""
    u = _unit_key(units)
    if u in _VOLT_UNITS:
        return _VOLT_UNITS[u], "V" if u not in ("mv", "millivolts") else "mV"
    if u in _RPM_UNITS:
        return 1.0 / rpm_per_volt, "rpm"
    return None


# ------------------------------------------------------------------ TDMS
class _TdmsWarnings(logging.Handler):
    """npTDMS's warnings (it logs a segment that ends early and reads on), collected
    instead of printed, so that a truncated file is refused in one line."""

    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages: list[str] = []

    def emit(self, record) -> None:
        self.messages.append(record.getMessage())

    def __enter__(self):
        # npTDMS gives each of its modules a logger with its own console handler
        names = ["nptdms"] + [n for n in logging.root.manager.loggerDict if n.startswith("nptdms.")]
        self.saved = []
        for n in names:
            log = logging.getLogger(n)
            self.saved.append((log, log.handlers[:], log.propagate))
            log.handlers[:] = [self]
            log.propagate = False
        return self

    def __exit__(self, *exc) -> None:
        for log, handlers, propagate in self.saved:
            log.handlers[:] = handlers
            log.propagate = propagate


def open_tdms(path: Path) -> Source:
    try:
        from nptdms import TdmsFile
    except ImportError:
        raise ImportProblem(f"{path}: {LEGACY_HINT}") from None
    fh = open(path, "rb")
    with _TdmsWarnings() as warned:
        try:
            f = TdmsFile.open(fh)
        except Exception as exc:  # npTDMS raises many kinds on a damaged file
            fh.close()
            raise ImportProblem(f"{path}: not a readable TDMS file ({_short(exc)})") from None
    if warned.messages:
        f.close()
        fh.close()
        raise ImportProblem(f"{path}: truncated or damaged TDMS file ({warned.messages[0][:160]})")
    channels = []
    try:
        for group in f.groups():
            for ch in group.channels():
                try:
                    n = len(ch)
                    kind = np.dtype(ch.dtype).kind if ch.dtype is not None else ""
                except Exception:  # a channel of a type npTDMS cannot size (strings, timestamps)
                    continue
                if kind not in "fiu" or n < MIN_SAMPLES:
                    continue
                props = ch.properties
                inc = props.get("wf_increment")
                rate = 1.0 / float(inc) if inc and float(inc) > 0 else None
                channels.append(Channel(f"{group.name}/{ch.name}", _tdms_chunks(ch, n), n, rate,
                                        "wf_increment" if rate else "", props.get("unit_string")))
    except Exception as exc:
        f.close()
        fh.close()
        raise ImportProblem(f"{path}: not a readable TDMS file ({_short(exc)})") from None

    def close() -> None:
        f.close()
        fh.close()
    return Source(path, "tdms", channels, close)


def _tdms_chunks(ch, n: int):
    def gen():
        for a in range(0, n, CHUNK):
            yield np.asarray(ch.read_data(offset=a, length=min(CHUNK, n - a)), dtype=float)
    return gen


# ------------------------------------------------------------------ LVM
def _split_header(line: str) -> list[str]:
    return line.rstrip("\r\n").split("\t")


def _lvm_header(fh, path: Path, what: str) -> dict[str, list[str]]:
    """Key/value lines up to ``***End_of_Header***`` (readline keeps ``tell()`` usable)."""
    out: dict[str, list[str]] = {}
    while True:
        line = fh.readline()
        if not line:
            raise ImportProblem(f"{path}: the LVM {what} has no end (***End_of_Header***): truncated?")
        if line.startswith("***End_of_Header***"):
            return out
        parts = _split_header(line)
        if parts and parts[0]:
            out[parts[0]] = parts[1:]


def open_lvm(path: Path) -> Source:
    """A LabVIEW Measurement text file (one or more segments of the same channels)."""
    fh = open(path, "r", encoding="latin-1", newline="")
    try:
        first = fh.readline()
        if not first.startswith("LabVIEW Measurement"):
            raise ImportProblem(f"{path}: not a LabVIEW LVM file (it does not start with 'LabVIEW Measurement')")
        head = _lvm_header(fh, path, "header")
        seg = _lvm_header(fh, path, "segment header")
        columns_line = fh.readline()
        data_start = fh.tell()
    finally:
        fh.close()
    decimal = (head.get("Decimal_Separator") or ["."])[0] or "."
    x_cols = (head.get("X_Columns") or ["One"])[0]
    names = _split_header(columns_line)
    if names and names[-1] == "Comment":
        names = names[:-1]
    try:
        n_ch = int((seg.get("Channels") or [str(max(1, len(names) - (x_cols == "One")))])[0])
    except ValueError:
        raise ImportProblem(f"{path}: LVM header 'Channels' is not a number") from None

    def per_channel(key: str) -> list[str]:
        v = [x for x in seg.get(key, [])]
        return (v + [""] * n_ch)[:n_ch]
    deltas, units = per_channel("Delta_X"), per_channel("Y_Unit_Label")
    # the data columns of each channel
    if x_cols == "Multi":
        y_cols = [2 * i + 1 for i in range(n_ch)]
    elif x_cols == "No":
        y_cols = list(range(n_ch))
    else:
        y_cols = [i + 1 for i in range(n_ch)]
    channels = []
    for i, col in enumerate(y_cols):
        label = names[col] if col < len(names) and names[col] else f"channel {i + 1}"
        rate = _step_rate(deltas[i], decimal)
        try:
            expected = int((seg.get("Samples") or [""])[i if i < len(seg.get("Samples", [])) else 0])
        except (ValueError, IndexError):
            expected = None
        channels.append(Channel(label, _text_chunks(path, data_start, "\t", decimal, col, label,
                                                    expected_rows=expected, segments=True), None, rate,
                                "Delta_X" if rate else "", units[i] or None))
    return Source(path, "lvm", channels)


#: the start of a row of numbers (nan and inf are read, then refused as no input reads them)
_NUMERIC_START = re.compile(r"^\s*(?:[-+.\d]|(?:nan|inf)\b)", re.IGNORECASE)


def _text_chunks(path: Path, offset: int, delimiter: str | None, decimal: str, col: int, name: str,
                 time_col: int | None = None, rate_hz: float | None = None,
                 expected_rows: int | None = None, segments: bool = False):
    """Column ``col`` (the channel ``name``) of a delimited text file from byte ``offset``,
    in chunks of rows.

    Every line is a row of numbers but blank lines at the end and, with ``segments``
    (LVM), a later segment's header; any other line (a word, a missing column, nan or inf)
    is refused, naming its line. With ``time_col`` the time column's spacing is checked
    against ``rate_hz`` (a gap or a restart is refused). A file whose last line is cut
    (no line end) or that holds fewer rows than its header's ``expected_rows`` (LVM: the
    segments' ``Samples``) is refused as truncated.
    """
    def gen():
        t_prev = None
        row = 0
        expected = expected_rows
        n_values = 0
        with open(path, "rb") as raw:
            rows = _DataRows(path, name, segments, raw.read(offset).count(b"\n") + 1)
        with open(path, "r", encoding="latin-1", newline="") as fh:
            fh.seek(offset)
            while True:
                lines = fh.readlines(CHUNK * 16)
                if not lines:
                    break
                if not lines[-1].endswith("\n"):
                    raise ImportProblem(f"{path}: truncated (the last line, row {row + len(lines)}, is cut)")
                if expected is not None:
                    # a later segment's header adds its samples (LVM)
                    more = [ln for ln in lines if ln.startswith("Samples\t")]
                    for ln in more:
                        try:
                            expected += int(ln.split("\t")[1])
                        except (ValueError, IndexError):
                            pass
                y, t = _parse_rows(rows, rows.take(lines), n_values, delimiter, decimal, col, time_col)
                row += len(lines)
                if t is not None and len(t):
                    _check_spacing(path, t, t_prev, rate_hz, row - len(lines))
                    t_prev = float(t[-1])
                n_values += len(y)
                if len(y):
                    yield y
        rows.finish()
        if expected is not None and n_values < expected:
            raise ImportProblem(f"{path}: truncated: {n_values} of the {expected} samples its header "
                                f"announces are in the file")
    return gen


class _DataRows:
    """The data rows among a text file's lines, chunk after chunk, with their line numbers.

    A blank line is skipped, but refused between data rows (a sample left out would shift
    the time base); with ``segments`` (LVM) a line that is not numbers begins a later
    segment's header, skipped up to ``***End_of_Header***`` and the column names after it;
    any other line that is not numbers is refused.
    """

    def __init__(self, path: Path, name: str, segments: bool, first_line: int):
        self.path, self.name, self.segments, self.line = path, name, segments, first_line
        self.header: tuple[int, str] | None = None   # the line that began the segment header being skipped
        self.names_next = False                       # the header has ended: its column names come next
        self.blank: int | None = None                 # a blank line after data rows, none after it yet
        self.started = False                          # a data row has been read

    def take(self, lines: list[str]) -> tuple[list[str], list[tuple[int, int]]]:
        """The data rows of ``lines`` and where each run of them begins: (index, line number)."""
        first, self.line = self.line, self.line + len(lines)
        if self.header is None and self.blank is None and all(map(_NUMERIC_START.match, lines)):
            self.names_next, self.started = False, self.started or bool(lines)
            return lines, [(0, first)]   # the usual chunk: data rows only
        kept: list[str] = []
        starts: list[tuple[int, int]] = []
        for n, ln in enumerate(lines, first):
            numeric = _NUMERIC_START.match(ln) is not None
            if self.header is not None:
                if ln.startswith("***End_of_Header***"):
                    self.header, self.names_next = None, True
                elif numeric:
                    self.refuse(*self.header)
            elif self.names_next and not numeric:
                self.names_next = False
            elif not ln.strip():
                self.blank = self.blank or (n if self.started else None)
            elif not numeric and self.segments:
                self.header, self.blank = (n, ln), None
            elif not numeric:
                self.refuse(n, ln)
            elif self.blank is not None:
                raise ImportProblem(f"{self.path}: line {self.blank} is empty, amid the data rows (allowed: "
                                    f"a number in each column of every row); nothing imported")
            else:
                self.names_next, self.started = False, True
                if not starts or starts[-1][1] + len(kept) - starts[-1][0] != n:
                    starts.append((len(kept), n))
                kept.append(ln)
        return kept, starts

    def finish(self) -> None:
        if self.header is not None:   # a "header" that never ends was a data row
            self.refuse(*self.header)

    def refuse(self, n: int, text: str) -> NoReturn:
        raise ImportProblem(f"{self.path}: line {n} is not a row of numbers: {text.strip()[:60]!r} (allowed: "
                            f"a finite number in each column, not nan or inf); nothing imported")

    @staticmethod
    def line_of(starts: list[tuple[int, int]], i: int) -> int:
        """The line number of data row ``i`` of a chunk."""
        j = bisect.bisect_right(starts, (i, math.inf)) - 1
        return starts[j][1] + i - starts[j][0]


def _parse_rows(rows: _DataRows, taken: tuple[list[str], list[tuple[int, int]]], first_sample: int,
                delimiter: str | None, decimal: str, col: int,
                time_col: int | None) -> tuple[np.ndarray, np.ndarray | None]:
    """Column ``col`` of the data rows (and the time column's values, if there is one); the
    first row that is not finite numbers in those columns is refused (a sample of nan or
    inf as no input reads, naming the sample too)."""
    kept, starts = taken
    cols = (col,) if time_col is None else (time_col, col)
    if not kept:
        return np.zeros(0), (None if time_col is None else np.zeros(0))
    text = "".join(kept)
    if decimal != ".":
        text = text.replace(decimal, ".")
    try:
        arr = np.loadtxt(io.StringIO(text), delimiter=delimiter, usecols=cols, ndmin=2, dtype=float,
                         comments=None)
    except ValueError as exc:
        bad = _first_bad_row(kept, cols, delimiter, decimal)
        if bad is None:   # loadtxt refuses what float() takes: say where the chunk begins
            raise ImportProblem(f"{rows.path}: line {rows.line_of(starts, 0)} and after: not numbers "
                                f"({_short(exc)})") from None
        rows.refuse(rows.line_of(starts, bad), kept[bad])
    finite = np.isfinite(arr)
    odd = np.flatnonzero(~finite.all(axis=1))
    if odd.size:
        i = int(odd[0])
        if time_col is None or finite[i, 0]:   # the time is a number: the sample is not
            raise ImportProblem(_not_a_reading(rows.path, rows.name, first_sample + i + 1, arr[i, -1],
                                               f", line {rows.line_of(starts, i)}"))
        rows.refuse(rows.line_of(starts, i), kept[i])
    if time_col is None:
        return arr[:, 0], None
    return arr[:, 1], arr[:, 0]


def _first_bad_row(kept: list[str], cols: tuple[int, ...], delimiter: str | None, decimal: str) -> int | None:
    """The index of the first row whose columns ``cols`` are not finite numbers."""
    for i, ln in enumerate(kept):
        cells = ln.split(delimiter) if delimiter else ln.split()
        try:
            if not all(math.isfinite(float(cells[c].replace(decimal, "."))) for c in cols):
                return i
        except (ValueError, IndexError):
            return i
    return None


def _check_spacing(path: Path, t: np.ndarray, t_prev: float | None, rate_hz: float, row: int) -> None:
    dt = 1.0 / rate_hz
    steps = np.diff(t) if t_prev is None else np.diff(np.concatenate([[t_prev], t]))
    bad = np.flatnonzero(np.abs(steps - dt) > 0.5 * dt)
    if bad.size:
        i = int(bad[0]) + (1 if t_prev is None else 0)
        raise ImportProblem(f"{path}: the time column is not evenly spaced near row {row + i + 1} "
                            f"(step {steps[bad[0]]:.6g} s, expected {dt:.6g} s): a gap or a restart; "
                            f"pamrig needs an evenly sampled signal")


# ------------------------------------------------------------------ CSV
def _numbers(cells: list[str], decimal: str) -> list[float] | None:
    """The cells as finite numbers, or None."""
    try:
        values = [float(c.replace(decimal, ".")) for c in cells]
    except ValueError:
        return None
    return values if all(math.isfinite(v) for v in values) else None


def _is_number(s: str, decimal: str) -> bool:
    try:
        float(s.strip().replace(decimal, ".") if decimal != "." else s.strip())
        return True
    except ValueError:
        return False


def _delimiter(lines: list[str]) -> str | None:
    """The delimiter of the data rows: a semicolon, tab or comma found the same number of
    times in each of the first rows after the first; else runs of blanks (None). The
    semicolon and the tab first: with a decimal comma every row also has its commas."""
    rows = lines[1:21] if len(lines) > 1 else lines
    for d in (";", "\t", ","):
        counts = {r.count(d) for r in rows}
        if len(counts) == 1 and counts.pop() > 0:
            return d
    return None


def open_csv(path: Path) -> Source:
    """A delimited text file: a time column and signal columns, or signal columns only."""
    csv = _csv_layout(path)
    time_col, rate, rate_file = _csv_time_column(path, csv)
    channels = []
    for i, name in enumerate(csv.names):
        if i == time_col:
            continue
        m = re.search(r"\[(.*?)\]|\((.*?)\)", name)
        units = (m.group(1) or m.group(2)) if m else None
        chunks = _text_chunks(path, csv.offset, csv.delimiter, csv.decimal, i, name, time_col, rate_file)
        channels.append(Channel(name, chunks, None, rate, "time column" if rate else "", units))
    return Source(path, "csv", channels)


@dataclass
class _CsvLayout:
    """How a delimited text file is laid out, from its first 64 kB."""

    delimiter: str | None      # None: runs of blanks
    decimal: str
    has_header: bool
    names: list[str]           # of the columns (``column N`` without a header)
    body: list[str]            # the data rows read
    offset: int                # the bytes before the first data row

    def split(self, line: str) -> list[str]:
        return line.split(self.delimiter) if self.delimiter else line.split()


#: the byte order mark a UTF-8 file may begin with (Excel's "CSV UTF-8"), read as latin-1
_BOM = "\xef\xbb\xbf"


def _csv_layout(path: Path) -> _CsvLayout:
    with open(path, "r", encoding="latin-1", newline="") as fh:
        sample = fh.read(65536)
    bom = sample.startswith(_BOM)
    if bom:   # not part of the first column's name; the names are UTF-8
        sample = _utf8(sample[len(_BOM):])
    lines = [ln for ln in sample.splitlines() if ln.strip()]
    if not lines:
        raise ImportProblem(f"{path}: empty file")
    if "\x00" in sample:
        raise ImportProblem(f"{path}: not a text file (CSV expected)")
    delimiter = _delimiter(lines)
    decimal = "," if delimiter in (";", "\t", None) and re.search(r"\d,\d", lines[-1]) else "."
    csv = _CsvLayout(delimiter, decimal, False, [], [], 0)
    header = [c.strip().strip('"') for c in csv.split(lines[0])]
    has_header = not all(_is_number(c, decimal) for c in header if c)
    if has_header and len(header) > 1 and len(lines) > 1 and len(csv.split(lines[1])) == 1:
        header = [lines[0].strip().strip('"')]   # one column whose name has blanks
    body = lines[1:] if has_header else lines
    if not body:
        raise ImportProblem(f"{path}: no data rows")
    first = csv.split(body[0])
    if not all(_is_number(c, decimal) for c in first if c.strip()):
        raise ImportProblem(f"{path}: row {2 if has_header else 1} is not numbers: {body[0][:60]!r}")
    n_cols = len(first)
    names = header if has_header and len(header) == n_cols else [f"column {i + 1}" for i in range(n_cols)]
    # skip the byte order mark and the header line (and any blank lines before it) exactly, in bytes
    offset = len(_BOM) if bom and not has_header else 0
    with open(path, "rb") as raw:
        for line in raw if has_header else ():
            offset += len(line)
            if line.strip():
                break
    return _CsvLayout(delimiter, decimal, has_header, names, body, offset)


def _utf8(text: str) -> str:
    """Text read as latin-1 that is UTF-8 (a file with a byte order mark), as UTF-8."""
    return text.encode("latin-1").decode("utf-8", errors="replace")


def _csv_time_column(path: Path, csv: _CsvLayout) -> tuple[int | None, float | None, float | None]:
    """The time column (named so, or without a header a first column rising evenly), the
    sample rate [Hz] and the rate in the column's own unit; None each if there is none."""
    n_cols = len(csv.names)
    # a row that is not numbers is left out here: reading the file refuses it, naming its line;
    # the last row read may be cut by the end of what was read
    rows = [(v, r) for v, r in ((_numbers(csv.split(r), csv.decimal), r) for r in csv.body[:-1] or csv.body)
            if v is not None and len(v) == n_cols]
    arr = np.array([v for v, _ in rows])
    time_col = None
    for i, name in enumerate(csv.names):
        key = _ident(re.sub(r"\[.*?\]|\(.*?\)", "", name))
        if key in _TIME_KEYS:
            time_col = i
            break
    if time_col is None and not csv.has_header and n_cols >= 2 and len(arr) >= 3:
        d = np.diff(arr[:, 0])
        if np.all(d > 0) and np.ptp(d) <= 0.01 * np.mean(d) + 1e-12:
            time_col = 0
    if time_col is None:
        return None, None, None
    if len(arr) < 2:
        raise ImportProblem(f"{path}: too few rows to tell the sample rate from the time column")
    steps = np.diff(arr[:, time_col])
    if not np.all(steps > 0):
        raise ImportProblem(f"{path}: the time column {csv.names[time_col]!r} does not rise")
    written = [csv.split(r)[time_col] for _, r in rows]
    rate_file = written_rate(arr[:, time_col], np.array([_resolution(c, csv.decimal) for c in written]))
    # the time column in seconds, unless its header says ms
    t_scale = 1e-3 if re.search(r"\bms\b|\[ms\]|\(ms\)", csv.names[time_col]) else 1.0
    return time_col, rate_file / t_scale, rate_file


def _resolution(cell: str, decimal: str) -> float:
    """The step of the last digit a number is written with (``0.000021277`` -> 1e-9,
    ``2.1276596E-05`` -> 1e-12); 0 if it cannot tell."""
    m = re.fullmatch(r"[-+]?\d*(?:[.,](\d*))?(?:[eE]([-+]?\d+))?", cell.strip().strip('"'))
    if not m:
        return 0.0
    return 10.0 ** (int(m.group(2) or 0) - len(m.group(1) or ""))


def _step_rate(text: str, decimal: str) -> float | None:
    """The sample rate of a sample interval as written (LVM ``Delta_X``): the rate of fewest
    significant digits whose interval rounds to the written one (``2.1276596E-5`` -> 47000
    Hz); None if it is not a positive number."""
    try:
        dx = float(text.replace(decimal, ".")) if text else None
    except ValueError:
        return None
    if dx is None or not (math.isfinite(dx) and dx > 0):
        return None
    t = np.array([0.0, dx])
    return written_rate(t, np.array([0.0, _resolution(text, decimal)]))


def written_rate(t: np.ndarray, resolution: np.ndarray) -> float:
    """The sample rate of evenly spaced times ``t`` as written (each to its ``resolution``):
    the rate of fewest significant digits whose sample times ``t[0] + i / rate`` round to
    the written ones, i.e. within half a last digit of each (and of ``t[0]``), and within
    :data:`SNAP_REL` of the mean step's rate. So a time column of 47000 Hz written with 9
    decimals gives 47000 Hz, not the 46999.995 Hz its rounded times span. Times that no
    such rate reproduces (a clock's jitter, times too coarse to tell): the mean step's rate."""
    span = t - t[0]
    raw = float((len(t) - 1) / span[-1])
    tol = (resolution + resolution[0]) / 2 * (1 + 1e-6) + 8 * np.finfo(float).eps * np.abs(t)
    i = np.arange(len(t))
    for digits in range(1, 16):
        rate = float(f"{raw:.{digits}g}")
        if abs(rate - raw) <= SNAP_REL * raw and np.all(np.abs(span - i / rate) <= tol):
            return rate
    return raw


# ------------------------------------------------------------------ MAT
def open_mat(path: Path) -> Source:
    from scipy.io.matlab import matfile_version
    try:
        major, _ = matfile_version(str(path))
    except Exception as exc:
        raise ImportProblem(f"{path}: not a MATLAB .mat file ({_short(exc)})") from None
    if major == 2:
        return _open_mat73(path)
    return _open_mat5(path)


def _rate_of(d: dict, length: int, prefix: str = "") -> tuple[float | None, str]:
    """A sample rate among the scalars (or a time vector) of a MATLAB struct / workspace."""
    for key, v in d.items():
        k = _ident(key)
        try:
            x = np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            continue
        if x.size == 1 and math.isfinite(float(x)) and float(x) > 0:
            if k in _RATE_KEYS:
                return float(x), f"{prefix}{key}"
            if k in _STEP_KEYS:
                return 1.0 / float(x), f"1/{prefix}{key}"
        if k in _TIME_KEYS and x.ndim == 1 and x.size == length and length >= 2:
            d_t = np.diff(x)
            if np.all(d_t > 0) and np.ptp(d_t) <= 0.01 * np.mean(d_t):
                return float((length - 1) / (x[-1] - x[0])), f"time vector {prefix}{key}"
    return None, ""


def _text_of(v) -> str | None:
    if isinstance(v, str):
        return v
    if isinstance(v, np.ndarray) and v.dtype.kind == "U":
        return "".join(v.ravel().tolist()).strip()
    return None


def _scalar_of(d: dict, key: str) -> float | None:
    if key not in d:
        return None
    try:
        x = np.asarray(d.get(key), dtype=float)
        return float(x) if x.size == 1 else None
    except (TypeError, ValueError):
        return None


#: a MATLAB matrix of at most this many columns (samples along its longer side) is taken
#: as that many channels, ``name(:,1)``, ``name(:,2)``, ... (as a CSV's columns)
MAX_MATRIX_COLUMNS = 64


def _mat_candidates(tree: dict, make_chunks, prefix: str = "", parents: tuple = ()) -> list[Channel]:
    out = []
    for key, v in tree.items():
        if key.startswith("__") or key.startswith("#"):
            continue
        if isinstance(v, dict):
            out += _mat_candidates(v, make_chunks, f"{prefix}{key}.", parents + (tree,))
            continue
        shape = getattr(v, "shape", ())
        kind = getattr(getattr(v, "dtype", None), "kind", "")
        if kind not in "fiu" or not shape or _ident(key) in _TIME_KEYS or max(shape) < MIN_SAMPLES:
            continue
        if len(shape) == 2 and 1 < min(shape) <= MAX_MATRIX_COLUMNS:
            out += _matrix_channels(tree, key, v, prefix, parents)
            continue
        if len([s for s in shape if s > 1]) != 1:
            continue
        n = int(max(shape))
        name = prefix.rstrip(".") if key == "data" and prefix else f"{prefix}{key}"
        rate, rate_from, units, k_n = _mat_meta(tree, key, n, prefix, parents)
        out.append(Channel(name, make_chunks(v, n), n, rate, rate_from, units, k_n))
    return out


def _mat_meta(tree: dict, key: str, n: int, prefix: str, parents: tuple):
    """``(rate, rate_from, units, rpm_per_volt)`` of the variable ``key`` of ``n`` samples,
    from what is beside it (or, for the rate, at an outer level)."""
    rate, rate_from = _rate_of(tree, n, prefix)
    for p in reversed(parents):   # a rate at an outer level applies to what it holds
        if rate is None:
            rate, rate_from = _rate_of(p, n)
    units = next((_text_of(tree[k]) for k in tree if _ident(k) in _UNIT_KEYS and _text_of(tree[k])), None)
    if units is None and f"{key}_units" in tree:
        units = _text_of(tree[f"{key}_units"])
    return rate, rate_from, units, _scalar_of(tree, "rpm_per_volt")


def _matrix_channels(tree: dict, key: str, v, prefix: str, parents: tuple) -> list[Channel]:
    """The columns of a matrix of samples as channels ``key(:,k)``; a first column that
    rises evenly is its time (the rate), not a channel."""
    n, cols = int(max(v.shape)), int(min(v.shape))
    rate, rate_from, units, k_n = _mat_meta(tree, key, n, prefix, parents)
    first = 0
    head = _matrix_column(v, 0, 0, min(n, 100000))
    steps = np.diff(head)
    if rate is None and np.all(steps > 0) and np.ptp(steps) <= 0.01 * np.mean(steps):
        rate, rate_from, first = float((len(head) - 1) / (head[-1] - head[0])), f"time column {prefix}{key}(:,1)", 1
    return [Channel(f"{prefix}{key}(:,{c + 1})", _matrix_chunks(v, c, n), n, rate, rate_from, units, k_n)
            for c in range(first, cols)]


def _matrix_column(v, col: int, a: int, b: int) -> np.ndarray:
    """Samples ``a:b`` of column ``col`` (from 0) of a matrix whose longer side is the samples'."""
    if isinstance(v, _Lazy):   # HDF5 holds a MATLAB matrix transposed
        ds = v.ds
        return np.asarray(ds[col, a:b] if ds.shape[1] >= ds.shape[0] else ds[a:b, col], dtype=float)
    arr = np.asarray(v)
    return np.asarray(arr[a:b, col] if arr.shape[0] >= arr.shape[1] else arr[col, a:b], dtype=float)


def _matrix_chunks(v, col: int, n: int):
    def gen():
        for a in range(0, n, CHUNK):
            yield _matrix_column(v, col, a, min(n, a + CHUNK))
    return gen


def _open_mat5(path: Path) -> Source:
    from scipy.io import loadmat
    try:
        tree = loadmat(str(path), squeeze_me=True, simplify_cells=True)
    except Exception as exc:
        raise ImportProblem(f"{path}: not a readable MATLAB file ({_short(exc)})") from None

    def make_chunks(v, n):
        flat = np.ravel(v)

        def gen():
            for a in range(0, n, CHUNK):
                yield np.asarray(flat[a:a + CHUNK], dtype=float)
        return gen
    return Source(path, "mat5", _mat_candidates(tree, make_chunks))


class _Lazy:
    """A v7.3 dataset seen as a MATLAB array (shape transposed), read only on demand."""

    def __init__(self, ds):
        self.ds = ds
        self.shape = tuple(reversed(ds.shape))
        self.dtype = ds.dtype

    def __array__(self, dtype=None, copy=None):
        return np.asarray(self.ds[...].T, dtype=dtype)


def _h5_tree(group) -> dict:
    import h5py
    out: dict[str, object] = {}
    for key, obj in group.items():
        if key.startswith("#"):
            continue
        cls = obj.attrs.get("MATLAB_class", b"")
        cls = cls.decode() if isinstance(cls, bytes) else str(cls)
        if isinstance(obj, h5py.Group):
            out[key] = _h5_tree(obj)
        elif cls == "char":
            out[key] = "".join(chr(c) for c in np.asarray(obj[...]).ravel() if c)
        elif obj.dtype.kind in "fiu" and obj.size <= 16:
            out[key] = np.asarray(obj[...]).T.squeeze()
        elif obj.dtype.kind in "fiu":
            out[key] = _Lazy(obj)
    return out


def _open_mat73(path: Path) -> Source:
    import h5py
    try:
        f = h5py.File(path, "r")
        tree = _h5_tree(f)
    except Exception as exc:
        raise ImportProblem(f"{path}: not a readable MATLAB v7.3 file ({_short(exc)})") from None

    def make_chunks(v: _Lazy, n):
        ds = v.ds

        def gen():
            for a in range(0, n, CHUNK):
                b = min(n, a + CHUNK)
                sel = ds[a:b] if ds.ndim == 1 else (ds[0, a:b] if ds.shape[0] == 1 else ds[a:b, 0])
                yield np.asarray(sel, dtype=float)
        return gen
    return Source(path, "mat73", _mat_candidates(tree, make_chunks), f.close)


# ------------------------------------------------------------------ common
READERS = {".tdms": open_tdms, ".lvm": open_lvm, ".mat": open_mat, ".csv": open_csv, ".txt": open_csv,
           ".tsv": open_csv, ".dat": open_csv}


def open_source(path: Path) -> Source:
    path = Path(path)
    try:
        what = not_a_file(path.stat().st_mode)
    except OSError:
        raise ImportProblem(f"{path}: no such file") from None
    if what is not None:   # a named pipe would block its reader until a writer comes
        raise ImportProblem(f"{path}: is {what}, not a regular file")
    reader = READERS.get(path.suffix.lower())
    if reader is None:
        raise ImportProblem(f"{path}: unknown kind of file {path.suffix!r}; pamrig imports "
                            f"{', '.join(sorted(READERS))}")
    return reader(path)


def _short(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]


def choose_channel(src: Source, channel: str | None) -> Channel:
    if not src.channels:
        raise ImportProblem(f"{src.path}: no signal in the file (no numeric channel of {MIN_SAMPLES} "
                            f"samples or more)")
    if channel is None:
        if len(src.channels) == 1:
            return src.channels[0]
        raise ImportProblem(f"{src.path} has {len(src.channels)} channels; choose one with --channel: "
                            + "; ".join(c.describe() for c in src.channels))
    for c in src.channels:
        if channel == c.name:
            return c
    bare = [c for c in src.channels if channel == c.name.rsplit("/", 1)[-1]]
    if len(bare) > 1:   # a TDMS channel's name in several groups
        raise ImportProblem(f"--channel {channel!r} is in {len(bare)} groups of {src.path}: "
                            + "; ".join(c.describe() for c in bare) + f"; give its group too "
                            f"(--channel {bare[0].name})")
    if bare:
        return bare[0]
    if channel.isdigit() and 1 <= int(channel) <= len(src.channels):
        return src.channels[int(channel) - 1]
    raise ImportProblem(f"--channel {channel!r} is not in {src.path}; it has: "
                        + "; ".join(c.describe() for c in src.channels))


# ------------------------------------------------------------------ into a run file
class ImportWriteError(Exception):
    """The run file could not be written (a read-only folder, a full disk): one line, exit 1;
    nothing is left behind."""


@dataclass
class Imported:
    path: Path
    name: str
    source_format: str
    channel: str
    rate_hz: float
    rate_from: str
    units: str
    rpm_per_volt: float
    n_samples: int


@dataclass
class _Plan:
    """What goes into the run file: the channel, its rate, units and tacho constant, and
    where each came from."""

    ch: Channel
    rate: float
    rate_from: str
    factor: float          # samples -> volts
    canonical: str         # the channel's units, as pamrig names them
    units_from: str
    k_n: float
    k_from: str


def _positive(value: float | None, option: str) -> None:
    if value is not None and not (math.isfinite(value) and value > 0):
        raise ImportProblem(f"{option} {value:g}: must be a positive number")


def import_recording(src_path, name_text: str, *, channel: str | None = None, rate_hz: float | None = None,
                     units: str | None = None, rpm_per_volt: float | None = None,
                     out_dir: Path = Path("runs")) -> Imported:
    """Import one channel of ``src_path`` as the run ``name_text`` into ``out_dir``.

    The tacho signal is stored in volts (rpm divided by ``rpm_per_volt``); the rate,
    channel and units come from the file where it says them, the options win. The run
    file is written under a hidden name (``.NAME.h5.PID-RANDOM.part``) and given its name
    once complete; it is never overwritten. A failed or interrupted import leaves no file
    behind, nor a folder it made.
    """
    from .interrupts import deferred

    name = _motor_name(name_text)
    _positive(rate_hz, "--rate")
    _positive(rpm_per_volt, "--rpm-per-volt")
    src = open_source(Path(src_path))
    folder = _Folder(Path(out_dir))
    try:
        plan = _plan(src, channel, rate_hz, units, rpm_per_volt)
        # a Ctrl-C is acted on between chunks (raised inside h5py it could be lost)
        with deferred() as ctrl_c:
            name, path, n = _write_run(src, plan, name, Path(out_dir), ctrl_c.check)
    except BaseException:
        folder.remove_if_made()
        raise
    finally:
        src.close()
    return Imported(path, name.format(), src.format, plan.ch.name, plan.rate, plan.rate_from,
                    plan.canonical, plan.k_n, n)


def _plan(src: Source, channel: str | None, rate_hz: float | None, units: str | None,
          rpm_per_volt: float | None) -> _Plan:
    """The channel and how to store it, from the file and the options; one line if they do not fit."""
    ch = choose_channel(src, channel)
    rate = rate_hz or ch.rate_hz
    if rate is None:
        raise ImportProblem(f"{src.path}: the file does not say the sample rate of {ch.name!r}; "
                            f"give it with --rate HZ")
    rate_from = "--rate" if rate_hz else ch.rate_from
    _check_rate(src.path, rate, rate_from)
    k_n = rpm_per_volt or ch.rpm_per_volt or DEFAULT_RPM_PER_VOLT
    k_from = "--rpm-per-volt" if rpm_per_volt else ("the file" if ch.rpm_per_volt else
                                                    "the lab's generator (default)")
    factor, canonical = _to_volts(src, ch, units, k_n)
    units_from = "--units" if units else ("the file" if ch.units else "assumed (the file does not say)")
    return _Plan(ch, rate, rate_from, factor, canonical, units_from, k_n, k_from)


def _check_rate(path: Path, rate: float, rate_from: str) -> None:
    """Refuse a sample rate no run file may declare (pamrig.validate's range)."""
    from .validate import MAX_RATE_HZ, MIN_RATE_HZ

    if not MIN_RATE_HZ <= rate <= MAX_RATE_HZ:
        where = "--rate" if rate_from == "--rate" else f"{path}: the file's {rate_from}"
        raise ImportProblem(f"{where} gives a sample rate of {rate:g} Hz (a sample every {1.0 / rate:g} s); "
                            f"allowed: {MIN_RATE_HZ:g} to {MAX_RATE_HZ:g} Hz; nothing imported")


def _to_volts(src: Source, ch: Channel, units: str | None, k_n: float) -> tuple[float, str]:
    """The factor from the channel's samples to volts, and its canonical units, or one line."""
    conv = volts_factor(units or ch.units or "V", k_n)
    if conv is None:
        raise ImportProblem(f"{src.path}: channel {ch.name!r} is in {ch.units!r}; "
                            f"say what it is with --units V or --units rpm")
    return conv


class _Folder:
    """The output folder: a failed import removes it again if it made it and it is empty."""

    def __init__(self, path: Path):
        self.path, self.existed = path, path.exists()

    def remove_if_made(self) -> None:
        try:
            if not self.existed and self.path.is_dir() and not any(self.path.iterdir()):
                self.path.rmdir()
        except OSError:   # taken over meanwhile, or a file system gone: leave it
            pass


#: how the messages call the rigs (drivers.rigs)
_RIG_WORDS = {"motor": "the 5/2 motor", "motor-2v": "the two-valve motor", "arm": "the arm"}


def _motor_name(name_text: str):
    """The parsed name of an experiment on the 5/2 motor (what pamrig import brings in), or one line."""
    from .kinds import get
    from .names import NameError_, parse

    try:
        name = parse(name_text)
    except NameError_ as exc:
        raise ImportProblem(str(exc)) from None
    kind = get(name.protocol)
    rigs = kind.runs_on if kind is not None else (getattr(name, "rig", ""),)
    if "motor" not in rigs:
        rig = rigs[0] if rigs else "?"
        what = kind.title[0].lower() + kind.title[1:] if kind is not None else f"a {name.protocol} experiment"
        raise ImportProblem(f"{name_text}: pamrig import brings in the 5/2 motor's tacho recordings (running "
                            f"and vibration tests); {name_text} is a {what}, an experiment of "
                            f"{_RIG_WORDS.get(rig, 'the rig')} ({rig})")
    return name


def _new_run_path(out_dir: Path, name):
    """The name with its version and the new run file's path in ``out_dir`` (created if need be)."""
    from .names import run_file_path

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ImportWriteError(f"cannot create the output folder {out_dir}: {exc.strerror or exc}; "
                               f"nothing imported") from None
    try:
        return run_file_path(out_dir, name)
    except FileExistsError as exc:
        raise ImportProblem(str(exc)) from None


def _partial_path(path: Path) -> Path:
    """The hidden name an import is written under (runfile's ``.NAME.h5.PID-RANDOM.part``: a
    run or import in the folder removes it once its process is gone)."""
    from .runfile import PART_SUFFIX
    return path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}{PART_SUFFIX}")


def _write_run(src: Source, plan: _Plan, name, out_dir: Path, check: Callable[[], None]):
    """``(name, path, samples)`` of the run file written whole under a hidden name, then
    given its name (the next free version if another took it meanwhile); ``check`` raises
    a Ctrl-C that came meanwhile."""
    given = name.version is not None
    name, path = _new_run_path(out_dir, name)
    partial = _partial_path(path)
    writer = _open_writer(src, plan, name, partial)
    n = _write_samples(writer, partial, src, plan.ch, plan.factor, check)
    try:
        check()
        name, path = _publish_run(partial, name, path, given)
    except BaseException:
        partial.unlink(missing_ok=True)
        raise
    return name, path, n


def _open_writer(src: Source, plan: _Plan, name, partial: Path):
    from .provenance import collect, sha256_file
    from .runfile import RunWriter, SignalSpec

    source = {"file": str(src.path.resolve()), "size": src.path.stat().st_size,
              "sha256": sha256_file(src.path), "channel": plan.ch.name, "units": plan.canonical}
    config = {"import": {"format": src.format, "channel": plan.ch.name, "rate_hz": plan.rate,
                         "rate_from": plan.rate_from, "units": plan.canonical, "units_from": plan.units_from,
                         "rpm_per_volt": plan.k_n, "rpm_per_volt_from": plan.k_from}}
    try:
        return RunWriter(partial, name=name.format(), protocol=name.protocol, rig="motor", backend="import",
                         parameters=_parameters(name), config=config,
                         signals=[SignalSpec("tacho_v", "V", plan.rate, attrs=(("rpm_per_volt", plan.k_n),))],
                         pamrig_version=_version(), provenance=collect(source=source))
    except (OSError, RuntimeError) as exc:   # h5py: a read-only folder, a full disk
        raise ImportWriteError(f"cannot write the run file in {partial.parent}: {_os_reason(exc)}; "
                               f"nothing imported") from None


def _parameters(name) -> dict:
    return {**name.parameters(), **({"suffix": name.suffix} if name.suffix else {})}


def _os_reason(exc: BaseException) -> str:
    """What the OS said (h5py puts it in a long message: ``error message = '...'``)."""
    m = re.search(r"error message = '([^']*)'", str(exc))
    return m.group(1) if m else (getattr(exc, "strerror", None) or _short(exc))


def _publish_run(partial: Path, name, path: Path, given: bool):
    """Give the complete file its name in one step that never replaces a file; if the
    version was taken meanwhile (another import or run), the next free one, unless the
    name gave its version."""
    from .names import next_version
    from .runfile import _publish

    for _ in range(1000):
        try:
            _publish(partial, path)
            return name, path
        except FileExistsError:
            if given:
                raise ImportProblem(f"{path} was written by another run meanwhile, and a run file is never "
                                    f"overwritten; nothing imported") from None
            name = name.with_version(next_version(path.parent, name.base))
            path = path.with_name(f"{name.format()}.h5")
            _rename_run(partial, name)
        except OSError as exc:
            raise ImportWriteError(f"cannot give the run file its name {path}: {_os_reason(exc)}; "
                                   f"nothing imported") from None
    raise ImportProblem(f"{path}: no free version found; nothing imported")


def _rename_run(partial: Path, name) -> None:
    """The run's name (and version) inside its file, for another version."""
    import h5py

    from .runfile import to_json
    with h5py.File(partial, "r+") as f:
        f.attrs["name"] = name.format()
        f.attrs["parameters"] = to_json(_parameters(name))
        if "entry/speed" in f:
            f["entry/speed"].attrs["title"] = name.format()


def _write_samples(writer, partial: Path, src: Source, ch: Channel, factor: float,
                   check: Callable[[], None] = lambda: None) -> int:
    """Every sample of the channel into the run file, in volts; on any failure (or a
    Ctrl-C) the file is thrown away and one line says why."""
    n = 0
    try:
        for chunk in ch.chunks():
            volts = np.asarray(chunk, dtype=float) * factor
            _check_readings(volts, n, src, ch)
            _writing(lambda: writer.append_block(volts.astype(np.float32)[None, :]), partial, n)
            n += len(chunk)
            check()
        if n < MIN_SAMPLES:
            raise ImportProblem(f"{src.path}: channel {ch.name!r} holds {n} samples; nothing to analyze")
        _writing(lambda: writer.close("complete"), partial, n)
    except BaseException as exc:
        _discard(writer, partial)
        if isinstance(exc, (ImportProblem, ImportWriteError, KeyboardInterrupt)):
            raise
        raise ImportProblem(f"{src.path}: reading {ch.name!r} failed after {n} samples "
                            f"({_short(exc)}); nothing imported") from None
    return n


def _writing(step: Callable[[], None], partial: Path, n: int) -> None:
    """A write to the run file; what the OS refuses (a full disk) as one line."""
    try:
        step()
    except (OSError, RuntimeError) as exc:   # h5py raises either for a failed write
        final = partial.parent / partial.name[1:].rsplit(".", 2)[0]   # the name it was to get
        raise ImportWriteError(f"writing the run file {final} stopped after {n} samples "
                               f"({_os_reason(exc)}); nothing imported") from None


def _discard(writer, partial: Path) -> None:
    """Close and remove the file of an import that failed. Its data are cut off first: on a
    full disk that frees the room HDF5 needs to close the file (a close that fails leaves
    HDF5's objects half closed, and freeing them later crashes the process)."""
    try:
        os.truncate(partial, 0)
    except OSError:
        pass
    f = writer._f   # the writer's HDF5 file: closed without recording a status, as it goes
    if f.id.valid:
        try:
            f.close()
        except Exception:   # nothing more can be done for it; the file goes all the same
            pass
    partial.unlink(missing_ok=True)


def _check_readings(volts: np.ndarray, first: int, src: Source, ch: Channel) -> None:
    """:class:`ImportProblem` at the first sample that no input could have read."""
    bad = np.flatnonzero(~(np.abs(volts) <= MAX_INPUT_V))
    if bad.size:
        i = int(bad[0])
        raise ImportProblem(_not_a_reading(src.path, ch.name, first + i + 1, volts[i]))


def _not_a_reading(path: Path, channel: str, sample: int, volts: float, where: str = "") -> str:
    return (f"{path}: channel {channel!r}, sample {sample}: {volts:g} V is not a reading (allowed: a finite "
            f"value within +-{MAX_INPUT_V:g} V, the widest input range){where}; nothing imported")


def _version() -> str:
    from . import __version__
    return __version__
