"""HTML reports of run files: one page per run, or a campaign over a folder.

Self-contained pages (PNG plots embedded as data URIs, matplotlib's Agg backend,
no pyplot state). Every string that comes from a file is escaped, so a name,
detail or parameter in a file cannot inject markup into a report.
"""

from __future__ import annotations

import base64
import csv
import html
import io
import json
import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from drivers.rigs.arm import VALVES

from . import analysis as an
from .analyze import FileAnalysis, analyze_run, speed_source
from .campaign import (
    campaign_lines,
    differing,
    name_parameter_sets,
    run_settings,
    table_keys,
)
from .instants import describe_detected
from .kinds import Kind, figure_labels, get
from .runfile import RunFile, RunFileError
from .validate import damaged

STYLE = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222}
h1{font-size:1.5em}h2{font-size:1.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0}td,th{border:1px solid #bbb;padding:.25em .6em;text-align:right}
th{background:#eee}td.l,th.l{text-align:left}img{max-width:100%}
.status-complete{color:#060}.status-aborted{color:#a60}.status-failed,.status-running{color:#a00}
code{background:#f4f4f4;padding:0 .2em}
"""

#: longest stretch of a signal drawn at full resolution; longer ones are reduced to min/max envelopes
MAX_POINTS = 20000


def esc(x) -> str:
    return html.escape(str(x), quote=True)


def _png(fig: Figure) -> str:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=96, bbox_inches="tight")
    return f'<img alt="" src="data:image/png;base64,{base64.b64encode(buf.getvalue()).decode()}">'


def _reduce(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS):
    """Min/max envelope of a long signal (so plots of long runs stay small and honest)."""
    if len(y) <= max_points:
        return t, y
    k = int(math.ceil(len(y) / (max_points // 2)))
    n = len(y) // k * k
    yy = y[:n].reshape(-1, k)
    tt = t[:n].reshape(-1, k)[:, 0]
    return np.repeat(tt, 2), np.column_stack([yy.min(1), yy.max(1)]).ravel()


def _fmt(v, reason: str | None = None) -> str:
    if v is None:
        return f"n/a ({esc(reason)})" if reason else "n/a"
    if isinstance(v, float):
        return f"{v:.4g}"
    return esc(v)


# ---------------------------------------------------------------- one run
def _envelope(src, max_points: int = MAX_POINTS, window: int = 1 << 20):
    """``(t, speed)`` of a whole recording, read window by window and reduced to min/max pairs."""
    n = len(src)
    if n <= max_points:
        return src.window(0.0, n / src.fs)
    k = int(math.ceil(n / (max_points // 2)))
    window = max(k, window // k * k)
    ts, ys = [], []
    for a in range(0, n - n % k, window):
        b = min(n - n % k, a + window)
        y = np.asarray(src.ds[a:b], dtype=float).reshape(-1, k) * src.scale
        ts.append(np.repeat(np.arange(a, b, k) / src.fs, 2))
        ys.append(np.column_stack([y.min(1), y.max(1)]).ravel())
    return np.concatenate(ts), np.concatenate(ys)


def speed_plot(run: RunFile) -> str:
    src = speed_source(run)
    fig = Figure(figsize=(10, 3.6))
    ax = fig.add_subplot()
    ax.plot(*_envelope(src), lw=0.6, color="#1f77b4", label="tacho")
    colours = {"start": "g", "switch_off": "r", "trigger": "m", "steady": "c", "stop": "k"}
    for e in run.events:
        if e.kind in colours:
            ax.axvline(e.t_s, color=colours[e.kind], lw=1, ls="--", label=e.kind)
    handles, labels = ax.get_legend_handles_labels()
    uniq = dict(zip(labels, handles))
    ax.legend(uniq.values(), uniq.keys(), loc="upper right", fontsize=8)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [rpm]")
    ax.grid(alpha=0.3)
    return _png(fig)


def ringdown_plot(run: RunFile, r: an.RingDown, t_from: float, t_to: float, title: str) -> str:
    src = speed_source(run)
    t, v = src.window(t_from, t_to)
    fig = Figure(figsize=(10, 3.4))
    ax = fig.add_subplot()
    ax.plot(*_reduce(t, v - r.baseline), lw=0.6, color="#1f77b4", label="speed - offset")
    if len(r.peak_times_s):
        ax.plot(r.peak_times_s[r.used], r.peak_values[r.used], "o", color="g", ms=4, label="peaks used")
        ax.plot(r.peak_times_s[~r.used], r.peak_values[~r.used], "x", color="r", ms=5, label="peaks not used")
    if r.theta is not None and r.frequency_hz and r.envelope_a0 and r.envelope_t0 is not None:
        te = np.linspace(r.envelope_t0, r.peak_times_s[r.used][-1], 200)
        ax.plot(te, r.envelope_a0 * np.exp(-r.theta * r.frequency_hz * (te - r.envelope_t0)),
                color="orange", label=f"envelope, theta = {r.theta:.3f}")
    if r.stick_time_s is not None:
        ax.axvline(r.stick_time_s, color="k", ls=":", label="stick")
    ax.set_title(title)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [rpm]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    return _png(fig)


def spectrum_plot(run: RunFile, t_from: float, t_to: float) -> tuple[str, np.ndarray]:
    src = speed_source(run)
    _, v = src.window(t_from, t_to)
    sp = an.spectrum(v, src.fs)
    fig = Figure(figsize=(10, 3.0))
    ax = fig.add_subplot()
    ax.plot(sp.freqs_hz, sp.amplitude, lw=0.8)
    for f in sp.peak_freqs_hz:
        ax.axvline(f, color="r", lw=0.6, ls="--")
    ax.set_xlabel("f [Hz]")
    ax.set_ylabel("amplitude [rpm]")
    ax.set_title("spectrum of the ring-down; harmonic peaks: "
                 + (", ".join(f"{f:.1f} Hz" for f in sp.peak_freqs_hz) or "none above the noise floor"))
    ax.grid(alpha=0.3)
    return _png(fig), sp.peak_freqs_hz


def steady_plot(run: RunFile, ss: an.SteadyState) -> str:
    """The first revolutions of the steady window, with omega0 and the ripple band."""
    if ss.omega0_rpm is None or ss.ripple_rpm is None or ss.t_from_s is None or ss.t_to_s is None:
        return "<p>No steady-state plot: no whole revolution in the steady window.</p>"
    src = speed_source(run)
    t0 = ss.t_from_s
    span = min(ss.t_to_s - t0, max(0.3, 4 * 60.0 / ss.omega0_rpm))
    t, v = src.window(t0, t0 + span)
    y = an.lowpass(v, src.fs)
    fig = Figure(figsize=(10, 3.2))
    ax = fig.add_subplot()
    ax.plot(t, v, lw=0.4, color="#bbb", label="tacho")
    ax.plot(t, y, lw=1.0, color="#1f77b4", label="200 Hz low-pass")
    ax.axhline(ss.omega0_rpm, color="g", label=f"omega0 = {ss.omega0_rpm:.1f} rpm")
    for s in (-0.5, 0.5):
        ax.axhline(ss.omega0_rpm + s * ss.ripple_rpm, color="orange", ls="--",
                   label=f"omega0 +- delta-omega/2 ({ss.ripple_rpm:.1f} rpm)" if s > 0 else None)
    ax.set_xlabel("t [s]")
    ax.set_ylabel("speed [rpm]")
    ax.set_title("steady state (first revolutions of the window)")
    ax.legend(fontsize=8, loc="lower right")
    ax.grid(alpha=0.3)
    return _png(fig)


def internal_plot(run: RunFile, t_from: float, omega0_rpm: float | None) -> str:
    fs = run.sample_rate("speed_rad_s", "sim")
    span = 60.0 / omega0_rpm if omega0_rpm else 0.2   # two cycles (half-turns) = one revolution
    a, b = int(t_from * fs), int((t_from + max(span, 0.02)) * fs)
    t = np.arange(a, b) / fs
    valves = [v for v in ("valve", "valve_1", "valve_2") if v in run.sim_names]   # 5/2 valve, or two 3/2
    g = {k: run.dataset(k, "sim")[a:b] for k in ("p1_pa", "p2_pa", "mdot1_kg_s", "mdot2_kg_s",
                                                 "force1_n", "force2_n", *valves)}
    amb = run.model_parameters.get("parameters", {}).get("ambient_pa", 101325.0)
    fig = Figure(figsize=(10, 7))
    axs = fig.subplots(4, 1, sharex=True)
    axs[0].plot(t, (g["p1_pa"] - amb) / 1e5, label="p1")
    axs[0].plot(t, (g["p2_pa"] - amb) / 1e5, label="p2")
    if "p_line_pa" in run.sim_names:   # files from before the supply line was in the model have none
        axs[0].plot(t, (run.dataset("p_line_pa", "sim")[a:b] - amb) / 1e5, label="supply line", color="0.5", lw=0.8)
    axs[0].set_ylabel("pressure [bar rel]")
    axs[1].plot(t, g["mdot1_kg_s"] * 1e3, label="muscle 1")
    axs[1].plot(t, g["mdot2_kg_s"] * 1e3, label="muscle 2")
    axs[1].set_ylabel("mass flow [g/s]")
    axs[2].plot(t, g["force1_n"], label="F1")
    axs[2].plot(t, g["force2_n"], label="F2")
    axs[2].set_ylabel("force [N]")
    for v in valves:
        axs[3].step(t, g[v], where="post", label=v.replace("_", " "), **({"color": "k"} if v == "valve" else {}))
    axs[3].set_ylabel("valve" if valves == ["valve"] else "valves")
    if len(valves) > 1:
        axs[3].legend(fontsize=8, loc="upper right")
    axs[3].set_xlabel("t [s]")
    for ax in axs[:3]:
        ax.legend(fontsize=8, loc="upper right")
    for ax in axs:
        ax.grid(alpha=0.3)
    axs[0].set_title("simulated internal signals over two cycles")
    return _png(fig)


def peaks_line(peaks: np.ndarray) -> str:
    if not len(peaks):
        return (f"<p>Spectrum: no peak stands {an.PEAK_OVER_FLOOR:g} times above the noise floor (the "
                f"spectrum's median): no ring to speak of.</p>")
    return f"<p>Spectrum: harmonic peaks at {', '.join(f'{f:.1f} Hz' for f in peaks)}.</p>"


def arm_plot(run: RunFile, target=None) -> str:
    """Angle (with ``target(run, t)`` when it gives one), pressures and valve commands of an arm run."""
    fs = run.sample_rate("angle_deg")
    angle = run.signal("angle_deg")
    t = np.arange(len(angle)) / fs
    fig = Figure(figsize=(10, 7.5))
    axs = fig.subplots(3, 1, sharex=True, gridspec_kw={"height_ratios": [3, 2, 1.6]})
    axs[0].plot(t, angle, lw=0.8, label="angle")
    wanted = target(run, t) if target is not None else None
    if wanted is not None:
        axs[0].plot(t, wanted, "k--", lw=1, label="target")
    axs[0].set_ylabel("angle [deg]")
    axs[0].legend(fontsize=8)
    for name in ("p1_bar", "p2_bar"):
        if name in run.signal_names:
            axs[1].plot(t, run.signal(name), lw=0.8, label=name.replace("_bar", ""))
    axs[1].set_ylabel("pressure [bar rel]")
    axs[1].legend(fontsize=8)
    state = {v: 0 for v in VALVES}
    times = {v: [0.0] for v in state}
    values = {v: [0] for v in state}
    for e in run.events:
        if e.kind == "valve" and "=" in e.detail:
            v, action = e.detail.split("=", 1)
            if v in state:
                times[v].append(e.t_s)
                values[v].append(1 if action == "open" else 0)
    for k, v in enumerate(state):
        times[v].append(t[-1] if len(t) else 0.0)
        values[v].append(values[v][-1])
        axs[2].step(times[v], np.array(values[v]) * 0.8 + 1.2 * k, where="post", lw=1)
    axs[2].set_yticks([1.2 * k + 0.4 for k in range(4)], list(state))
    axs[2].set_xlabel("t [s]")
    for ax in axs:
        ax.grid(alpha=0.3)
    axs[0].set_title("arm: angle, target, pressures and valve commands")
    return _png(fig)


def _table(rows: list[tuple[str, str]]) -> str:
    return "<table>" + "".join(f'<tr><th class="l">{esc(k)}</th><td class="l">{v}</td></tr>' for k, v in rows) + "</table>"


def _figures_table(protocol: str, fa: FileAnalysis) -> str:
    kind = get(protocol)
    if kind is None:
        return f"<p>No figures: this pamrig has no experiment kind {esc(protocol)}.</p>"
    if not kind.figures:
        return f"<p>The {esc(protocol)} kind computes no figures.</p>"
    labels = figure_labels()
    return _table([(labels[k], _fmt(fa.metrics[k], fa.reasons.get(k))) for k in kind.figures])


def file_report_html(path: Path) -> str:
    """The HTML page of one run file."""
    with RunFile(path) as run:
        fa = analyze_run(run)
        parts = [f"<h1>{esc(run.name)} &mdash; {esc(run.protocol)} test</h1>",
                 _table([("file", esc(path.name)), ("status", f'<span class="status-{esc(run.status)}">{esc(run.status)}</span>'),
                         ("rig", esc(run.rig)), ("backend", esc(run.backend)),
                         ("started (UTC)", esc(run.started_utc)), ("finished (UTC)", esc(run.finished_utc)),
                         ("pamrig", esc(run.pamrig_version)),
                         ("signals", esc(", ".join(run.signal_names)))])]
        kind = get(run.protocol)
        parts.append("<h2>Figures</h2>" + _figures_table(run.protocol, fa))
        if kind is not None and run.backend == "sim":   # what the simulated rig is known to get wrong here
            parts.extend(f"<p><b>Note:</b> {esc(note)}</p>" for note in kind.simulated_notes(run.parameters, run.rig))
        if fa.detected:
            parts.append("<p>Found in the signal (the file's events lack them): "
                         f"{esc(describe_detected(fa.detected))}</p>")
        if kind is not None:
            parts.extend(kind.report_sections(run, fa))
        parts.append("<h2>Events</h2><table><tr><th>t [s]</th><th class='l'>kind</th><th class='l'>detail</th></tr>"
                     + "".join(f"<tr><td>{e.t_s:.4f}</td><td class='l'>{esc(e.kind)}</td><td class='l'>{esc(e.detail)}</td></tr>"
                               for e in run.events) + "</table>")
        parts.append("<h2>Parameters</h2>" + _table([(k, esc(json.dumps(v))) for k, v in sorted(run.parameters.items())]))
        if run.has_sim:
            mp = run.model_parameters
            parts.append("<h2>Model parameters</h2>" + _table(
                [(k, esc(v)) for k, v in sorted(mp.get("parameters", {}).items())]
                + [(f"setting: {k}", esc(v)) for k, v in sorted(mp.get("settings", {}).items())]))
        parts.append("<h2>Configuration</h2><pre>" + esc(json.dumps(run.config, indent=2)) + "</pre>")
        title = esc(run.name)
    return _page(title, parts)


def _page(title: str, parts: list[str]) -> str:
    return (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{title}</title>"
            f"<style>{STYLE}</style></head><body>" + "\n".join(parts) + "</body></html>\n")


# ---------------------------------------------------------------- a campaign
def _sort_key(fa: FileAnalysis, params: dict):
    return (params.get("pressure_bar", 0), params.get("setting", params.get("displacement_deg", 0)),
            params.get("spindle_pct", 0), params.get("version") or 0, fa.name)


def _read_campaign(folder: Path) -> tuple[dict[str, list[tuple[FileAnalysis, dict]]], list[str]]:
    """Every run file of ``folder`` analysed, by protocol, with its settings
    (:func:`pamrig.campaign.run_settings`); and a line for each file that could not be read."""
    results: dict[str, list[tuple[FileAnalysis, dict]]] = {}
    skipped: list[str] = []
    for path in sorted(folder.glob("*.h5")):
        try:
            with RunFile(path) as run:
                fa = analyze_run(run)
                settings = run_settings(run)
        except RunFileError as exc:
            skipped.append(" ".join(str(exc).split()))
            continue
        except Exception as exc:  # one damaged file never stops the campaign's report
            skipped.append(" ".join(str(damaged(path, f"{type(exc).__name__}: {exc}")).split()))
            continue
        results.setdefault(fa.protocol, []).append((fa, settings))
    for rows in results.values():
        name_parameter_sets([s for _, s in rows])
        rows.sort(key=lambda r: _sort_key(*r))
    return results, skipped


def campaign_report(folder: Path, out: Path) -> tuple[Path, list[Path], list[str]]:
    """Write ``out`` (HTML) and one CSV per protocol beside it; returns (html, csvs, skipped)."""
    results, skipped = _read_campaign(folder)
    parts = [f"<h1>Campaign {esc(folder.name or folder.resolve().name)}</h1>",
             f"<p>{sum(len(v) for v in results.values())} run files in <code>{esc(folder)}</code>.</p>"]
    csvs = []
    for protocol, rows in sorted(results.items()):
        kind = get(protocol)
        keys = tuple(kind.figures) if kind is not None else ()
        settings, shared = differing(rows, table_keys(kind))
        parts.append(f"<h2>{esc(protocol)} tests</h2>" + _campaign_table(rows, keys, settings))
        if shared:
            parts.append("<p>The same in every run: "
                         + esc(", ".join(f"{k}={_setting_text(v)}" for k, v in shared.items())) + ".</p>")
        csv_path = out.with_name(f"{out.stem}_{protocol}.csv")
        _campaign_csv(csv_path, rows, keys, settings)
        csvs.append(csv_path)
        parts.append(f"<p>Table as CSV: <code>{esc(csv_path.name)}</code></p>")
        plot = kind.campaign_plot(rows) if kind is not None else None
        if plot:
            parts.append(plot)
    if skipped:
        parts.append("<h2>Files not read</h2><ul>" + "".join(f"<li>{esc(s)}</li>" for s in skipped) + "</ul>")
    out.write_text(_page(esc(f"campaign {folder}"), parts), encoding="utf-8")
    return out, csvs, skipped


def _setting_text(v) -> str:
    """A setting's value in a table or a sentence: a number by ``:g``, blank when the run has none."""
    if v is None:
        return ""
    try:
        return f"{v:g}"
    except (TypeError, ValueError):
        return str(v)


def _campaign_table(rows, keys: tuple[str, ...], settings: list[str]) -> str:
    """The protocol's table: a column per run; the settings that differ between the runs,
    the figures, the status."""
    labels = figure_labels()
    header = "".join(f"<th>{esc(fa.name)}</th>" for fa, _ in rows)
    given = "".join("<tr><th class='l'>" + esc(k) + "</th>"
                    + "".join(f"<td>{esc(_setting_text(s.get(k)))}</td>" for _, s in rows) + "</tr>"
                    for k in settings)
    body = "".join("<tr><th class='l'>" + esc(labels[k]) + "</th>"
                   + "".join(f"<td title='{esc(fa.reasons.get(k, ''))}'>{_fmt(fa.metrics[k])}</td>" for fa, _ in rows)
                   + "</tr>" for k in keys)
    status = "<tr><th class='l'>status</th>" + "".join(f"<td>{esc(fa.status)}</td>" for fa, _ in rows) + "</tr>"
    return f"<table><tr><th class='l'>figure</th>{header}</tr>{given}{body}{status}</table>"


def _campaign_csv(path: Path, rows, keys: tuple[str, ...], settings: list[str]) -> None:
    """The table as CSV: a row per setting that differs between the runs (by its key), per
    figure (a blank figure followed by ``why KEY is n/a``), and the status."""
    with open(path, "w", newline="", encoding="utf-8") as fh:
        w = csv.writer(fh)
        w.writerow(["figure", *[fa.name for fa, _ in rows]])
        for k in settings:
            w.writerow([k, *[_setting_text(s.get(k)) if isinstance(s.get(k), str) or s.get(k) is None
                             else s.get(k) for _, s in rows]])
        for k in keys:
            w.writerow([k, *["" if fa.metrics[k] is None else fa.metrics[k] for fa, _ in rows]])
            if any(fa.metrics[k] is None for fa, _ in rows):   # a blank figure says why, as the page does
                w.writerow([f"why {k} is n/a",
                            *["" if fa.metrics[k] is not None else fa.reasons.get(k, "") for fa, _ in rows]])
        w.writerow(["status", *[fa.status for fa, _ in rows]])


def campaign_plot(rows, kind: Kind, x_key: str, keys: tuple[str, str], xlabel: str,
                  ylabels: tuple[str, str]) -> str:
    """Two panels of figures against ``x_key``: one line per combination of the other
    settings that differ between the runs (:func:`pamrig.campaign.campaign_lines`), a marker
    per run, the line through the mean of the runs at each x."""
    fig = Figure(figsize=(10, 3.6))
    axes = fig.subplots(1, 2)
    lines = campaign_lines(rows, kind, x_key)
    for i, line in enumerate(lines):
        colour = f"C{i % 10}"
        for ax, key in zip(axes, keys):
            ax.plot(*line.points(x_key, key), "o", color=colour, ms=4, alpha=0.7)
            # a label is drawn as text, never as mathtext (a "$" from a file is a dollar sign)
            ax.plot(*line.means(x_key, key), "-", color=colour, label=line.label.replace("$", r"\$") or None)
    for ax, ylabel in zip(axes, ylabels):
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        if any(line.label for line in lines):
            ax.legend(fontsize=8)
    return (_png(fig) + "<p>A line per combination of the settings that differ between the runs (the legend), "
            "a marker per run; where runs share every setting and the x (v1, v2), the line goes through "
            "their mean.</p>")
