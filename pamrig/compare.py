"""``pamrig compare``: a measured motor run beside its simulated twin.

The twin runs the same experiment with the same settings (the file's parameters,
else its name) and the same timing (the file's events), so it lines up with the
recording at the start (running test) or the trigger (vibration test). Both are
analysed by :func:`pamrig.analyze.analyze_run`: the measured column is exactly
what ``pamrig analyze`` prints for the file.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .analyze import FileAnalysis, analyze_run, speed_source
from .runfile import RunFile
from .twin import FIGURE_KEYS, Setup, SetupError, TwinRun, setup_from_run, twin_analysis


@dataclass
class Comparison:
    name: str
    protocol: str
    setup: Setup
    parameter_set: str
    measured: FileAnalysis
    simulated: FileAnalysis
    twin: TwinRun
    #: "the run failed (REASON)" for a recording that did not do its experiment, else ""
    recording_failed: str = ""

    @property
    def keys(self) -> tuple[str, ...]:
        return FIGURE_KEYS[self.protocol]

    def rows(self) -> list[dict]:
        out = []
        for k in self.keys:
            m, s = _num(self.measured.metrics.get(k)), _num(self.simulated.metrics.get(k))
            if m is None or s is None or (m == 0 and s != 0):
                rel = None
            else:
                rel = 0.0 if m == s else (s - m) / abs(m)
            out.append({"key": k, "measured": m, "simulated": s, "rel_error": rel})
        return out

    def as_json(self) -> dict:
        return {"name": self.name, "figures": self.rows(), "recording_failed": self.recording_failed or None}


def _num(v):
    if v is None:
        return None
    v = float(v)
    return v if np.isfinite(v) else None


def failure(run: RunFile) -> str | None:
    """"the run failed (REASON)" for a run that did not do its experiment, else None."""
    if run.status != "failed":
        return None
    why = [e.detail for e in run.events if e.kind == "error"]
    return f"the run failed ({why[-1] if why else 'no reason recorded'})"


def compare_run(run: RunFile, parameter_set) -> Comparison:
    """The comparison of an open motor run file with its twin (``parameter_set``: a ParameterSet)."""
    setup = setup_from_run(run)
    measured = analyze_run(run)
    twin, simulated = twin_analysis(setup, parameter_set.values)
    return Comparison(run.name, run.protocol, setup, parameter_set.name, measured, simulated, twin,
                      failure(run) or "")


def text_lines(c: Comparison) -> list[str]:
    def f(v):
        return "n/a" if v is None else f"{v:.5g}"
    lines = [f"{c.name}  ({c.protocol}; twin: parameter set {c.parameter_set})",
             f"  {'figure':<22} {'measured':>11} {'simulated':>11} {'rel. error':>11}"]
    if c.setup.detected:
        lines.insert(1, f"  found in the signal (the file's events lack them): {c.setup.detected}")
    failure = twin_failure(c)
    if failure:
        lines.insert(1, f"  {failure}")
    if c.recording_failed:
        lines.insert(1, f"  the recording: {c.recording_failed}: its figures are those of what it holds")
    if c.setup.rig == "motor-2v":
        lines.insert(1, f"  twin: {_described(c.setup)}")
    if c.setup.assumed:
        lines.insert(1, f"  not in the file, so the twin assumes: {c.setup.assumed}")
    for r in c.rows():
        rel = "n/a" if r["rel_error"] is None else f"{r['rel_error']:+.1%}"
        lines.append(f"  {r['key']:<22} {f(r['measured']):>11} {f(r['simulated']):>11} {rel:>11}")
    return lines


def twin_failure(c: Comparison) -> str:
    """Why the twin's run failed (a speed-controlled twin may, as its recording may), or ""."""
    if c.twin.status != "failed":
        return ""
    why = next((e.detail for e in c.twin.events if e.kind == "error"), "no reason recorded")
    return f"the twin's run failed ({'as' if c.measured.status == 'failed' else 'unlike'} the recording): {why}"


# ---------------------------------------------------------------- the page
def _overlay(run: RunFile, twin: TwinRun, t_from: float, t_to: float, title: str, events: list) -> str:
    from matplotlib.figure import Figure

    from .report import _png, _reduce
    src = speed_source(run)
    t, v = src.window(t_from, t_to)
    a, b = (int(max(0, round(x * twin.sample_rate_hz))) for x in (t_from, t_to))
    ts = np.arange(a, min(b, len(twin.tacho_v))) / twin.sample_rate_hz
    vs = twin.speed_rpm[a:b]
    fig = Figure(figsize=(10, 3.4))
    ax = fig.add_subplot()
    ax.plot(*_reduce(t, v), lw=0.6, color="#1f77b4", label="measured")
    ax.plot(*_reduce(ts, vs), lw=0.8, color="#d62728", alpha=0.8, label="simulated twin")
    for t_e, kind in events:
        if t_from <= t_e <= t_to:
            ax.axvline(t_e, color="k", lw=0.8, ls="--")
            ax.annotate(kind, (t_e, 1.0), xycoords=("data", "axes fraction"), fontsize=7, va="top")
    ax.set_title(title)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [rpm]")
    ax.legend(fontsize=8, loc="upper right")
    ax.grid(alpha=0.3)
    return _png(fig)


def compare_html(path: Path, run: RunFile, c: Comparison) -> str:
    """The page: the figures side by side, the speed overlaid over the whole run and per phase."""
    from .kinds import figure_labels
    from .report import _page, esc
    labels = figure_labels()

    def f(v):
        return "n/a" if v is None else f"{v:.4g}"
    rows = "".join(
        f"<tr><td class='l'>{esc(labels.get(r['key'], r['key']))}</td><td>{f(r['measured'])}</td>"
        f"<td>{f(r['simulated'])}</td><td>{'n/a' if r['rel_error'] is None else format(r['rel_error'], '+.1%')}</td></tr>"
        for r in c.rows())
    s, failure = c.setup, twin_failure(c)
    end = len(c.twin.tacho_v) / c.twin.sample_rate_hz
    events = [(e.t_s, e.kind if e.kind != "phase" else e.detail) for e in c.twin.events
              if e.kind in ("start", "switch_off", "trigger")
              or (e.kind == "phase" and e.detail in ("steady", "hold"))]
    parts = [f"<h1>{esc(c.name)}: measured and simulated</h1>",
             f"<p>File <code>{esc(path.name)}</code>; twin: parameter set <code>{esc(c.parameter_set)}</code>, "
             f"{esc(_described(s))}.</p>"
             + (f"<p>Not in the file, so the twin assumes: {esc(s.assumed)}.</p>" if s.assumed else "")
             + (f"<p>The recording: {esc(c.recording_failed)}: its figures are those of what it holds.</p>"
                if c.recording_failed else "")
             + (f"<p>{esc(failure[:1].upper() + failure[1:])}.</p>" if failure else ""),
             "<h2>Figures</h2><table><tr><th class='l'>figure</th><th>measured</th><th>simulated</th>"
             "<th>relative error</th></tr>" + rows + "</table>",
             "<h2>Speed over the whole run</h2>" + _overlay(run, c.twin, 0.0, end, "whole run", events)]
    try:
        phases = _phases(s, events, end)
    except SetupError as exc:   # setup_from_run gives every time the phases need; said, never guessed
        parts.append(f"<p>No plots per phase: {esc(str(exc))}.</p>")
        phases = []
    for title, a, b in phases:
        if b > a:
            parts.append(f"<h2>{esc(title)}</h2>" + _overlay(run, c.twin, a, b, title, events))
    return _page(f"{esc(c.name)} compared", parts)


def _described(s: Setup) -> str:
    """The experiment the twin ran, in words (the rig, the settings, where it is lined up)."""
    rig = " on the two-valve motor" if s.rig == "motor-2v" else ""
    if s.protocol == "vibration":
        return (f"vibration test{rig} at {s.pressure_bar:g} bar, displacement {s.displacement_deg:g} deg, "
                f"lined up at the trigger")
    if s.protocol == "speed":
        v = dict(s.values)
        return (f"speed-controlled test{rig} at {s.pressure_bar:g} bar, throttle {s.spindle_pct:g} %, set speed "
                f"{v.get('speed_setpoint_rpm')} rpm, windows {v.get('windows')}, k_p {v.get('speed_kp')}, "
                f"T_i {v.get('speed_ti_s')} s (the protocol and its controller run on the simulated rig), "
                f"lined up at the start")
    how = (f"fill windows {windows_text(s.windows)}" if s.windows is not None else f"pre-shift {s.beta_deg:g} deg")
    return f"running test{rig} at {s.pressure_bar:g} bar, throttle {s.spindle_pct:g} %, {how}, lined up at the start"


def windows_text(w) -> str:
    """A motor-2v run's fill windows in words."""
    return f"muscle 1 {w.on_1_deg:g}-{w.off_1_deg:g} deg, muscle 2 {w.on_2_deg:g}-{w.off_2_deg:g} deg"


def _phases(s: Setup, events: list, end: float) -> list[tuple[str, float, float]]:
    """The windows plotted per phase (title, from, to) [s]."""
    if s.protocol == "speed":
        t = {k: t for t, k in events}
        t_start, t_off = t.get("start", s.t_start), t.get("switch_off", s.t_off)
        if t_start is None or t_off is None:
            raise SetupError("the twin's run has no start or no switch-off to plot the phases from")
        t_hold = t.get("hold", min(t_off, t_start + 1.0))
        return [("reach", t_start - 0.05, t_hold), ("hold", t_hold, min(t_off, t_hold + 0.5)),
                ("run-out", t_off, min(end, t_off + 3.0))]
    if s.protocol == "running":
        t_start, t_off = s.need("t_start", "t_off")
        t_steady = next((t for t, k in events if k == "steady"), t_start + 1.0)
        return [("acceleration", t_start - 0.05, min(t_steady, t_start + 1.0)),
                ("steady state", t_steady, min(t_off, t_steady + 0.5)),
                ("run-out", t_off, min(end, t_off + 3.0))]
    (t_trigger,) = s.need("t_trigger")
    return [("ring-down", max(0.0, t_trigger - 0.05), min(end, t_trigger + 1.0))]
