"""Follow a run file while it is written, and build what the watch page shows.

:class:`RunTracker` follows one file: it keeps the file open with SWMR (no lock),
refreshes the datasets on every poll, reads only the samples that are new, and keeps
a min/max envelope of the whole run and the last seconds of the main signal (the
speed of the motor, the angle of the arm). The file's ``status`` attribute is set by
the writer after it leaves SWMR mode, so the tracker reopens the file when the data
stops growing. The figures are computed with :mod:`pamrig.analysis` on windows of
what is recorded, each at most once per step of new data.

:class:`Follower` picks the file (the given one, or the newest run in a folder) and
publishes the state as JSON for the server.
"""

from __future__ import annotations

import json
import math
import os
import threading
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import numpy as np

from ..runfile import RunFile, RunFileError, to_json, utc_now

#: seconds of the "last seconds" plot
RECENT_S = 10.0
#: buckets (min/max pairs) of a plot at most
MAX_BUCKETS = 1000
#: samples read from the file per poll at most (catching up on a long file takes a few polls)
READ_CHUNK = 2_000_000
#: a running file that has not grown for this long is checked for a living writer [s]
STALE_S = 3.0
#: the file is reopened (to see a new ``status``) at most this often while it does not grow [s]
REOPEN_S = 1.0
#: a read error is shown once it has lasted this long [s]
ERROR_GRACE_S = 3.0
#: the speed shown as "now": the mean of the last 10 ms, as the run's status line
NOW_S = 0.01
#: the run-file statuses that end a run
FINAL = ("complete", "aborted", "failed")
#: held while this process reads run files. HDF5 (2.0) returns wrong data (every chunk read as
#: the first) from a dataset refreshed while a second handle of it is open, until it is
#: refreshed alone again. A RunFile keeps one handle per dataset; two RunFiles of one file
#: (the followed run, and an /api/file request for it) must not read at the same time
FILE_LOCK = threading.RLock()


def minmax_buckets(x: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum of each whole bucket of ``k`` samples (a trailing part is left out)."""
    m = len(x) // k * k
    r = x[:m].reshape(-1, k)
    return r.min(axis=1), r.max(axis=1)


class Envelope:
    """Min/max envelope of a growing signal, built as the samples arrive.

    Buckets of ``k`` samples; when there would be more than ``2 * max_buckets`` of
    them, neighbours are merged and ``k`` doubles. So the whole run is always
    described by at most ``2 * max_buckets`` min/max pairs, none of its peaks lost,
    while every sample is read once.
    """

    def __init__(self, max_buckets: int = MAX_BUCKETS):
        self.max_buckets = max_buckets
        self.k = 1
        self.mn = np.empty(0)
        self.mx = np.empty(0)
        self.part: tuple[float, float, int] | None = None          # (min, max, count) of the bucket being filled
        self.samples = 0

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, dtype=float)
        if not len(x):
            return
        self.samples += len(x)
        pn = self.part[2] if self.part else 0
        while len(self.mn) + (pn + len(x)) // self.k > 2 * self.max_buckets:
            self._coarsen()
            pn = self.part[2] if self.part else 0
        if self.part:
            lo, hi, n = self.part
            take = min(self.k - n, len(x))
            head, x = x[:take], x[take:]
            self.part = (min(lo, head.min()), max(hi, head.max()), n + take)
            if self.part[2] == self.k:
                self._push(np.array([self.part[0]]), np.array([self.part[1]]))
                self.part = None
        mn, mx = minmax_buckets(x, self.k)
        self._push(mn, mx)
        tail = x[len(mn) * self.k:]
        if len(tail):
            self.part = (tail.min(), tail.max(), len(tail))

    def _push(self, mn: np.ndarray, mx: np.ndarray) -> None:
        if len(mn):
            self.mn = np.concatenate([self.mn, mn])
            self.mx = np.concatenate([self.mx, mx])

    def _coarsen(self) -> None:
        n = len(self.mn)
        even = n // 2 * 2
        if n % 2:   # the odd last bucket starts the new partial one
            lo, hi = self.mn[-1], self.mx[-1]
            if self.part:
                lo, hi = min(lo, self.part[0]), max(hi, self.part[1])
            self.part = (lo, hi, self.k + (self.part[2] if self.part else 0))
        self.mn = self.mn[:even].reshape(-1, 2).min(axis=1)
        self.mx = self.mx[:even].reshape(-1, 2).max(axis=1)
        self.k *= 2

    def buckets(self) -> tuple[np.ndarray, np.ndarray]:
        """The envelope, the bucket being filled included as the last one."""
        if not self.part:
            return self.mn, self.mx
        return np.append(self.mn, self.part[0]), np.append(self.mx, self.part[1])


def _plot_json(mn: np.ndarray, mx: np.ndarray, k: int, first_sample: int, samples: int, fs: float) -> dict:
    return {"t0_s": first_sample / fs, "dt_s": k / fs, "samples_per_bucket": k, "samples": samples,
            "min": np.round(mn, 3).tolist(), "max": np.round(mx, 3).tolist()}


def _epoch(iso: str) -> float | None:
    try:
        return datetime.fromisoformat(iso).timestamp()
    except (TypeError, ValueError):
        return None


def writer_alive(path: Path) -> bool | None:
    """Whether a process has ``path`` open for writing (Linux ``/proc``); None when it cannot be told.

    Only the processes of the file's owner are looked at: the writer created the file.
    """
    proc = Path("/proc")
    if not (proc / "self" / "fd").is_dir():
        return None
    try:
        target = os.path.realpath(path)
        owner = os.stat(path).st_uid
    except OSError:
        return None
    if os.geteuid() not in (0, owner):
        return None
    for pid_dir in proc.iterdir():
        if not pid_dir.name.isdigit():
            continue
        try:
            if pid_dir.stat().st_uid != owner:
                continue
            fds = os.listdir(pid_dir / "fd")
        except OSError:
            continue
        for fd in fds:
            try:
                if os.readlink(pid_dir / "fd" / fd) != target:
                    continue
                info = (pid_dir / "fdinfo" / fd).read_text()
            except OSError:
                continue
            for line in info.splitlines():
                if line.startswith("flags:") and int(line.split()[1], 8) & (os.O_WRONLY | os.O_RDWR):
                    return True
    return False


ANALYSIS_READY = threading.Event()
_preload_lock = threading.Lock()
_preloading: list = []


def _import_analysis() -> None:
    try:
        from .. import analysis  # noqa: F401  (scipy)
        from ..kinds import running, vibration  # noqa: F401
    finally:
        ANALYSIS_READY.set()


def preload_analysis() -> None:
    """Import the analysis (scipy: seconds on a busy PC) in a thread, once, so that the
    first figures do not hold up the page."""
    with _preload_lock:
        if not _preloading:
            t = threading.Thread(target=_import_analysis, name="import-analysis", daemon=True)
            _preloading.append(t)
            t.start()


#: the protocols whose figures the page computes while the run goes (from the tacho); the
#: others' (the arm's, the speed-controlled test's) come from ``pamrig analyze``
LIVE_FIGURES = ("running", "vibration")


class RunTracker:
    """The live state of one run file."""

    def __init__(self, path: Path, folder: Path):
        self.path = Path(path)
        self.folder = Path(folder)
        self.rf: RunFile | None = None
        self._failing_since: float | None = None
        self.meta: dict = {}
        self.error = ""
        self.events: list = []
        self.samples: dict[str, int] = {}
        self.main: tuple[str, float, str, str, float] | None = None  # (dataset name, scale, units, label, fs)
        self.env = Envelope()
        self.recent = np.empty(0)
        self.read_upto = 0
        self.figures: dict = {}
        self.pending: dict = {}
        self.provisional: set = set()
        self._marks: dict = {}      # figure group -> recorded seconds it was computed on
        self.last_growth = time.monotonic()
        self.last_reopen = 0.0
        self.writer: bool | None = None
        self.last_writer_check = 0.0
        self.live: dict = {}
        self.version = 0
        self.updated_utc = ""

    # ------------------------------------------------------------ the file
    def _open(self) -> bool:
        try:
            self.rf = RunFile(self.path)
        except (RunFileError, OSError) as exc:
            self.rf = None
            self._failed(str(exc))
            return False
        self._failing_since = None
        rf = self.rf
        self.meta = {"name": rf.name, "protocol": rf.protocol, "rig": rf.rig, "backend": rf.backend,
                     "status": rf.status, "started_utc": rf.started_utc, "finished_utc": rf.finished_utc,
                     "parameters": rf.parameters}
        self.error = ""
        self.last_reopen = time.monotonic()
        return True

    def close(self) -> None:
        if self.rf is not None:
            try:
                self.rf.close()
            except Exception:
                pass
            self.rf = None

    def _ds(self, name: str):
        """A signal dataset: the RunFile's one handle of it, refreshed."""
        assert self.rf is not None, "read while no file is open"
        return self.rf.dataset(name)

    def _reopen(self) -> bool:
        self.close()
        return self._open()

    @property
    def status(self) -> str:
        return self.meta.get("status", "")

    @property
    def finished(self) -> bool:
        """The run is over: a final status, or the writer is gone."""
        return self.status in FINAL or self.writer is False

    def poll(self) -> None:
        """Read what is new; reopen to see a new status when the data stopped growing."""
        now = time.monotonic()
        if self.rf is None and not self._open():
            self.updated_utc = utc_now()
            return
        try:
            grew = self._read_new()
            if not grew and self.status == "running" and now - self.last_reopen >= REOPEN_S:
                if self._reopen():
                    self._read_new()
            if self.status == "running" and now - self.last_growth >= STALE_S:
                if now - self.last_writer_check >= 2 * REOPEN_S:
                    self.writer = writer_alive(self.path)
                    self.last_writer_check = now
            elif self.status != "running":
                self.writer = None
            self._figures()
            self._live_values()
        except (RunFileError, OSError, KeyError, ValueError) as exc:
            self._failed(f"{self.path.name}: {exc}")
            self.close()
        self.updated_utc = utc_now()

    def _failed(self, message: str) -> None:
        """A read failed. The writer's final reopen makes a reader fail for a moment (the file is
        briefly neither in SWMR mode nor closed): say so only when it lasts."""
        now = time.monotonic()
        if self._failing_since is None:
            self._failing_since = now
        if not self.meta or now - self._failing_since >= ERROR_GRACE_S:
            self.error = message.splitlines()[0]
    def _read_new(self) -> bool:
        rf = self.rf
        assert rf is not None, "read while no file is open"
        names = rf.signal_names
        samples = {n: int(self._ds(n).shape[0]) for n in names}
        self.events = rf.events
        if self.main is None and names:
            if "tacho_v" in names:
                # the file's k_n and the tacho's stored units (V or mV), as checked on opening
                scale = float(rf.signal_attrs("tacho_v")["rpm_per_volt"]) * rf.volts_per_unit("tacho_v")
                self.main = ("tacho_v", scale, "rpm", "speed", rf.sample_rate("tacho_v"))
            else:
                name = "angle_deg" if "angle_deg" in names else names[0]
                units = str(rf.signal_attrs(name).get("units", ""))
                self.main = (name, 1.0, units, "angle" if name == "angle_deg" else name, rf.sample_rate(name))
        grew = samples != self.samples
        self.samples = samples
        if self.main is not None:
            name, scale, _, _, fs = self.main
            n = samples.get(name, 0)
            if n > self.read_upto:
                b = min(n, self.read_upto + READ_CHUNK)
                x = np.asarray(self._ds(name)[self.read_upto:b], dtype=float) * scale
                self.env.add(x)
                keep = int(RECENT_S * fs)
                self.recent = np.concatenate([self.recent[-keep:], x])[-keep:]
                self.read_upto = b
                grew = True
        if grew:
            self.last_growth = time.monotonic()
            self.writer = None
            self.version += 1
        return grew

    # ------------------------------------------------------------ figures
    def _window(self, t_from: float, t_to: float) -> tuple[np.ndarray, np.ndarray]:
        assert self.main is not None, "no signal chosen yet"
        name, scale, _, _, fs = self.main
        a, b = max(0, int(round(t_from * fs))), max(0, int(round(t_to * fs)))
        v = np.asarray(self._ds(name)[a:b], dtype=float) * scale
        return np.arange(a, a + len(v)) / fs, v

    def _due(self, group: str, span_s: float, final: bool, step_s: float, grow: float = 1.0) -> bool:
        """Compute ``group`` again? Once final; before that each ``step_s`` (and ``grow`` times) of new data."""
        last = self._marks.get(group)
        if last == "final":
            return False
        if final:
            return True
        return last is None or (span_s - last >= step_s and span_s >= grow * last)

    def _figures(self) -> None:
        if self.main is None or self.main[0] != "tacho_v":
            return
        if not ANALYSIS_READY.is_set():   # scipy takes seconds to import: meanwhile the page goes on
            preload_analysis()
            return
        # scipy: imported once there is something to compute
        from ..kinds.running import RUNOUT_S
        from ..kinds.vibration import RINGDOWN_S
        fs = self.main[4]
        rec_s = self.read_upto / fs
        over = self.finished and self.read_upto >= self.samples.get("tacho_v", 0)
        kinds = [(e.kind, e.detail, e.t_s) for e in self.events]
        first: dict[str, float] = {}
        for kind, detail, t in kinds:
            first.setdefault(kind, t)
            if kind == "phase":
                first.setdefault(f"phase:{detail}", t)
        protocol = self.meta.get("protocol")
        if protocol == "running":
            self._steady(first.get("phase:steady"), first.get("switch_off"), rec_s, fs, over)
            self._ring("runout", first.get("switch_off"), RUNOUT_S, rec_s, over,
                       "after the switch-off (the run-out)")
        elif protocol == "vibration":
            self._ring("ringdown", first.get("trigger"), RINGDOWN_S, rec_s, over,
                       "after the release (the trigger)")

    def _steady(self, t_steady, t_off, rec_s: float, fs: float, over: bool) -> None:
        keys = ("omega0_rpm", "ripple_rpm", "non_uniformity")
        if t_steady is None:
            for k in keys:
                self.pending[k] = "once the speed is steady" if not over else "the speed never became steady"
            return
        end = t_off if t_off is not None and t_off > t_steady and rec_s >= t_off else rec_s
        final = over or (t_off is not None and rec_s >= t_off)
        span = end - t_steady
        if span <= 0 or not self._due("steady", span, final, step_s=1.0, grow=1.25):
            return
        from .. import analysis as an
        assert self.main is not None, "no signal chosen yet"
        name, scale, _, _, _ = self.main
        a, b = int(round(t_steady * fs)), int(round(end * fs))
        ss = an.steady_state(np.asarray(self._ds(name)[a:b]), fs, t0_s=t_steady, scale=scale)
        self._marks["steady"] = "final" if final else span
        for k in keys:
            self._set(k, getattr(ss, k), final, "no whole revolution in the steady window yet")

    def _set(self, key: str, value, final: bool, reason: str) -> None:
        """A figure, or why there is none; ``provisional`` while its window is still growing."""
        if value is None or not math.isfinite(value):
            self.figures.pop(key, None)
            self.pending[key] = reason
            self.provisional.discard(key)
            return
        self.figures[key] = float(value)
        self.pending.pop(key, None)
        if final:
            self.provisional.discard(key)
        else:
            self.provisional.add(key)

    def _ring(self, group: str, t0, max_s: float, rec_s: float, over: bool, when: str) -> None:
        prefix = "runout_" if group == "runout" else ""
        keys = (f"{prefix}theta", f"{prefix}damping_ratio", f"{prefix}frequency_hz")
        if t0 is None:
            for k in keys:
                self.pending[k] = when if not over else f"nothing recorded {when.split(' (')[0]}"
            return
        end = min(rec_s, t0 + max_s)
        final = over or rec_s >= t0 + max_s
        span = end - t0
        if span <= 0.05 or not self._due(group, span, final, step_s=0.5):
            return
        from .. import analysis as an
        t, v = self._window(t0, end)
        assert self.main is not None, "no signal chosen yet"
        fs = self.main[4]
        rest = an.rest_level(self._window(0.0, min(t0, an.REST_S))[1], fs)   # as the analysis takes it
        r = an.runout(t, v, t0, fs, rest=rest) if group == "runout" else an.analyze_ringdown(
            t, v, fs=fs, rest_level=rest, first_swing=True)   # as the vibration test's analysis
        self._marks[group] = "final" if final else span
        if not len(r.peak_times_s):
            reason = "no oscillation above the noise"
        else:
            reason = f"{int(np.sum(r.used))} usable peaks ({r.min_peaks} needed)"
        for k, value in zip(keys, (r.theta, r.damping_ratio, r.frequency_hz)):
            self._set(k, value, final, reason if not final else f"cannot be computed: {reason}")

    # ------------------------------------------------------------ live values
    def _live_values(self) -> None:
        live: dict = {}
        if self.main is not None and len(self.recent):
            name, _, units, label, fs = self.main
            n = max(1, int(NOW_S * fs))
            live[f"{label}_{units}" if label != "angle" else "angle_deg"] = float(self.recent[-n:].mean())
            live["t_s"] = self.read_upto / fs
        if self.meta.get("rig") == "arm":
            for p in ("p1_bar", "p2_bar"):
                n = self.samples.get(p, 0)
                if n:
                    live[p] = float(self._ds(p)[n - 1])
            live["valves"] = self._valves()
            target = self._target(live.get("t_s"))
            if target is not None:
                live["target_deg"] = target
        self.live = live

    def _valves(self) -> dict:
        from drivers.wiring import RIG_ROLES
        valves = {r: "closed" for r, kinds in RIG_ROLES["arm"].items() if kinds == ("do",)}
        for e in self.events:
            if e.kind == "valve" and "=" in e.detail:
                role, state = e.detail.split("=", 1)
                valves[role] = "open" if state == "open" else "closed"
        return valves

    def _target(self, t_s) -> float | None:
        protocol = self.meta.get("protocol", "")
        if t_s is None or protocol not in ("arm-step", "arm-sine"):
            return None
        from experiments.arm import ArmClosedLoop
        from pamrig.kinds.arm_sine import PERIOD
        p = self.meta.get("parameters", {})
        try:
            exp = ArmClosedLoop(protocol.split("-", 1)[1], float(p["target_deg"]),
                                pre_s=float(p["pre_s"]), hold_s=float(p["hold_s"]),
                                period_s=float(p.get("period_s", PERIOD.default)))
        except (KeyError, TypeError, ValueError):
            return None
        return float(exp.target_at(t_s))

    # ------------------------------------------------------------ what the page gets
    def figures_note(self) -> str:
        """Why the page shows no figures of this run's protocol (empty when it computes them)."""
        protocol = self.meta.get("protocol")
        if not protocol or protocol in LIVE_FIGURES:
            return ""
        return (f"the page computes live figures for the {' and '.join(LIVE_FIGURES)} tests only, not for "
                f"{protocol}: `pamrig analyze {self.path.name}` gives this run's figures")

    def shown_status(self) -> str:
        if not self.meta:
            return "unreadable"
        if self.status == "running" and self.writer is False:
            return "killed"
        return self.status

    def lost(self) -> tuple[int | None, str]:
        """Samples lost, and how that is known."""
        if self.error_events():
            for e in self.error_events():
                if "lost" in e.detail:
                    return None, e.detail
        end = [e for e in self.events if e.kind == "end"]
        written = self.samples.get(self.main[0], 0) if self.main else 0
        if end:
            try:
                acquired = int(end[0].detail.split()[0])
            except (ValueError, IndexError):
                return None, f"end event unreadable: {end[0].detail!r}"
            return acquired - written, "samples acquired by the stream minus samples in the file"
        return 0, "none reported by the stream so far"

    def error_events(self) -> list:
        return [e for e in self.events if e.kind in ("error", "abort")]

    def state(self) -> dict:
        lost, lost_note = self.lost()
        phases = [e.detail for e in self.events if e.kind == "phase"]
        fs = self.main[4] if self.main else None
        stale = time.monotonic() - self.last_growth
        note = ""
        if self.status == "running":
            if self.writer is False:
                note = "the file says running, but no process is writing it: the run was killed"
            elif stale >= STALE_S:
                note = f"no new data for {stale:.0f} s"
        shown_events = [e for e in self.events if e.kind != "valve"]
        try:
            rel = str(self.path.resolve().relative_to(self.folder.resolve()))
        except ValueError:
            rel = self.path.name
        return {
            "name": self.meta.get("name", self.path.stem), "path": rel,
            "protocol": self.meta.get("protocol", ""), "rig": self.meta.get("rig", ""),
            "backend": self.meta.get("backend", ""),
            "status": self.status, "shown_status": self.shown_status(), "note": note,
            "error": self.error,
            "phase": phases[-1] if phases else "",
            "started_utc": self.meta.get("started_utc", ""), "finished_utc": self.meta.get("finished_utc", ""),
            "samples": dict(self.samples), "samples_total": int(sum(self.samples.values())),
            "sample_rate_hz": fs, "recorded_s": (self.read_upto / fs) if fs else 0.0,
            "lost": lost, "lost_note": lost_note,
            "figures": dict(self.figures), "figures_pending": dict(self.pending),
            "figures_provisional": sorted(self.provisional), "figures_note": self.figures_note(),
            "events": [{"t_s": e.t_s, "kind": e.kind, "detail": e.detail} for e in shown_events[-60:]],
            "events_total": len(self.events),
            "messages": [f"{e.kind}: {e.detail}" for e in self.error_events()],
            "live": dict(self.live),
            "updated_utc": self.updated_utc,
        }

    def plot(self) -> dict:
        if self.main is None:
            return {"signal": None, "samples": 0, "whole": None, "recent": None}
        name, _, units, label, fs = self.main
        mn, mx = self.env.buckets()
        whole = _plot_json(mn, mx, self.env.k, 0, self.env.samples, fs)
        k = max(1, math.ceil(RECENT_S * fs / MAX_BUCKETS))
        first = self.read_upto - len(self.recent)
        skip = (-first) % k      # buckets on multiples of k: the plot does not shimmer
        rmn, rmx = minmax_buckets(self.recent[skip:], k)
        recent = _plot_json(rmn, rmx, k, first + skip, len(rmn) * k, fs)
        events = [{"t_s": e.t_s, "kind": e.kind} for e in self.events
                  if e.kind in ("start", "steady", "switch_off", "trigger", "stop", "target", "abort", "error")]
        return {"signal": name, "label": label, "units": units, "sample_rate_hz": fs,
                "samples": self.read_upto, "whole": whole, "recent": recent, "events": events}


class Follower:
    """Follow a run file, or the newest run in a folder (and the next one when it starts).

    ``since``: in a folder, only runs started at or after this time (epoch seconds) count.
    """

    SCAN_S = 1.0

    def __init__(self, target: Path, since: float | None = None, poll_s: float = 0.5):
        target = Path(target)
        # a folder (perhaps not there yet: a run about to start creates it), or one run file
        self.fixed = target if target.suffix == ".h5" and not target.is_dir() else None
        self.folder = target if self.fixed is None else target.parent
        self.since = since
        self.poll_s = poll_s
        self.tracker: RunTracker | None = None
        self._lock = threading.Lock()
        self._state = b""
        self._plot = b""
        self._plot_version: tuple[int, int] | None = None
        self._started: dict[Path, tuple[float | None, float]] = {}   # path -> (started epoch, retry at)
        self._last_scan = 0.0
        self.ever_followed = False
        self.on_first_file: Callable[[], None] | None = None

    # --------------------------------------------------------- choosing the file
    def runs(self) -> list[tuple[float, Path]]:
        """The run files of the folder with their start times (opened once each)."""
        now = time.monotonic()
        found = []
        try:
            paths = sorted(self.folder.glob("*.h5"))
        except OSError:
            return []
        for p in paths:
            started, retry = self._started.get(p, (None, 0.0))
            if started is None and now >= retry:
                try:
                    with RunFile(p) as rf:
                        started = _epoch(rf.started_utc)
                except (RunFileError, OSError):
                    started = None
                self._started[p] = (started, now + 5.0)
            if started is not None:
                found.append((started, p))
        return found

    def _choose(self) -> Path | None:
        if self.fixed is not None:
            return self.fixed
        now = time.monotonic()
        if self.tracker is not None and now - self._last_scan < self.SCAN_S:
            return self.tracker.path
        self._last_scan = now
        runs = [(t, p) for t, p in self.runs() if self.since is None or t >= self.since - 1.0]
        if not runs:
            return None
        return max(runs, key=lambda tp: (tp[0], tp[1].name))[1]

    # --------------------------------------------------------- the loop
    def step(self) -> None:
        path = self._choose()
        if path is not None and (self.tracker is None or self.tracker.path != path):
            if self.tracker is not None:
                self.tracker.close()
            self.tracker = RunTracker(path, self.folder)
            if not self.ever_followed and self.on_first_file is not None:
                self.on_first_file()
            self.ever_followed = True
        tr = self.tracker
        if tr is not None:
            with FILE_LOCK:
                tr.poll()
        state = to_json(self._state_dict()).encode()
        plot = None
        # the plot is built here, in the one thread that reads the file, when there is new data
        if tr is not None and (id(tr), tr.version) != self._plot_version:
            plot = json.dumps(tr.plot()).encode()
        with self._lock:
            self._state = state
            if plot is not None and tr is not None:
                self._plot, self._plot_version = plot, (id(tr), tr.version)

    def _state_dict(self) -> dict:
        base = {"watching": str(self.folder), "following": "file" if self.fixed else "newest run in the folder"}
        if self.tracker is None:
            return {"name": "", "path": "", "status": "", "shown_status": "waiting", "phase": "",
                    "note": f"waiting for a run file in {self.folder}", "samples": {}, "samples_total": 0,
                    "lost": 0, "figures": {}, "figures_pending": {}, "events": [], "live": {},
                    "updated_utc": utc_now(), **base}
        return {**self.tracker.state(), **base}

    def run(self, stop: threading.Event) -> None:
        preload_analysis()
        while not stop.is_set():
            t0 = time.monotonic()
            try:
                self.step()
            except Exception as exc:  # never let the loop die: say what went wrong on the page
                with self._lock:
                    self._state = to_json({"name": "", "status": "", "shown_status": "watcher error",
                                           "error": f"{type(exc).__name__}: {exc}", "samples": {},
                                           "lost": None, "figures": {}, "updated_utc": utc_now()}).encode()
            stop.wait(max(0.05, self.poll_s - (time.monotonic() - t0)))
        if self.tracker is not None:
            self.tracker.close()

    # --------------------------------------------------------- for the server
    def state_json(self) -> bytes:
        with self._lock:
            return self._state or b"{}"

    def plot_json(self) -> bytes:
        with self._lock:
            return self._plot or b'{"signal": null, "samples": 0}'

    def files(self) -> list[dict]:
        current = self.tracker.path if self.tracker else None
        return [{"path": p.name, "started_utc": datetime.fromtimestamp(t).astimezone().isoformat(),
                 "followed": p == current} for t, p in sorted(self._started_known())]

    def _started_known(self) -> list[tuple[float, Path]]:
        return [(t, p) for p, (t, _) in self._started.items() if t is not None and p.exists()]
