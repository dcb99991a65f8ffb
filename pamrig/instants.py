"""The instants an analysis needs, from the file's events or, where they are missing,
from the signal (:mod:`pamrig.analysis.detect`).

Events in the file win. What had to be found in the signal is listed in ``detected``
(event name -> time in s, or ``[from, to]`` for the steady window; None: looked for and
not found), which ``pamrig analyze --json`` reports under the key ``detected``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from .analysis.detect import detect_running, detect_vibration


@dataclass
class RunningInstants:
    start_s: float | None
    steady_from_s: float | None
    steady_to_s: float | None
    switch_off_s: float | None
    detected: dict = field(default_factory=dict)


def running_instants(run, src) -> RunningInstants:
    """Start, steady window and switch-off of a running test (``src``: a speed source
    with ``ds``, ``fs`` and ``scale``)."""
    starts = run.event_times("start")
    offs = run.event_times("switch_off")
    phases = {e.detail: e.t_s for e in run.events if e.kind == "phase"}
    start = starts[0] if starts else None
    t_off = offs[0] if offs else None
    steady = phases.get("steady")
    have_steady = steady is not None and t_off is not None and t_off > steady
    if start is not None and t_off is not None and have_steady:
        return RunningInstants(start, steady, t_off, t_off)
    ev = detect_running(src.ds, src.fs, src.scale, start_s=start, switch_off_s=t_off)
    detected: dict = {}
    if start is None:
        detected["start"] = ev.start_s
    if t_off is None:
        detected["switch_off"] = ev.switch_off_s
    if have_steady:
        s_from, s_to = steady, t_off
    else:
        s_from, s_to = ev.steady_from_s, ev.steady_to_s
        detected["steady"] = None if s_from is None else [s_from, s_to]
    return RunningInstants(ev.start_s, s_from, s_to, ev.switch_off_s, detected)


def vibration_trigger(run, src) -> tuple[float | None, dict]:
    """The trigger of a vibration test, and what had to be found in the signal."""
    trig = run.event_times("trigger") or run.event_times("release")
    if trig:
        return trig[0], {}
    ev = detect_vibration(src.ds, src.fs, src.scale)
    return ev.trigger_s, {"release": ev.release_s, "trigger": ev.trigger_s}


def describe_detected(detected: dict) -> str:
    """``detected`` in words: ``start 0.300 s, steady 0.98-3.29 s, switch_off not found``."""
    parts = []
    for k, v in detected.items():
        if v is None:
            parts.append(f"{k} not found")
        elif isinstance(v, (list, tuple)):
            parts.append(f"{k} {v[0]:.3f}-{v[1]:.3f} s")
        else:
            parts.append(f"{k} {v:.4f} s")
    return ", ".join(parts)


def first_instant(run, detected: dict, kind: str) -> float | None:
    """The first ``kind`` event of the file, else the instant found in the signal."""
    times = run.event_times(kind)
    if times:
        return times[0]
    v = detected.get(kind)
    return v if isinstance(v, (int, float)) else None
