// pamrig watch: polls /api/state and /api/plot and draws on plain canvases (no library, works offline).
"use strict";

const LABELS = {
  omega0_rpm: ["omega0", "rpm", 1], ripple_rpm: ["ripple delta-omega", "rpm", 1],
  non_uniformity: ["lambda", "", 4], runout_theta: ["run-out theta", "", 4],
  runout_damping_ratio: ["run-out D (Lehr)", "", 4], runout_frequency_hz: ["run-out f", "Hz", 2],
  theta: ["theta (log decrement)", "", 4], damping_ratio: ["D (Lehr)", "", 4], frequency_hz: ["f", "Hz", 2],
};
const MARKS = { start: "#2a2", steady: "#0aa", switch_off: "#d22", trigger: "#a2a", stop: "#000",
                target: "#a60", abort: "#d80", error: "#d00" };
const $ = (id) => document.getElementById(id);
let lastKey = null;
let lastPlot = null;

function fmt(v, digits) {
  if (v === null || v === undefined || Number.isNaN(v)) return "-";
  return Number(v).toFixed(digits);
}

function setText(id, text) {
  const el = $(id);
  if (el.textContent !== text) el.textContent = text;
}

function row(tbody, cells, key) {
  const tr = document.createElement("tr");
  if (key) tr.dataset.key = key;
  cells.forEach(([text, cls]) => {
    const td = document.createElement("td");
    td.textContent = text;
    if (cls) td.className = cls;
    tr.appendChild(td);
  });
  tbody.appendChild(tr);
}

function render(s) {
  setText("name", s.name || "pamrig watch");
  const badge = $("status");
  const shown = s.shown_status || s.status || "-";
  setText("status", shown);
  badge.className = "badge status-" + shown.replace(/[^a-z]/g, "");
  badge.dataset.status = s.status || "";
  setText("protocol", s.protocol ? `${s.protocol} (${s.rig}, ${s.backend})` : "");
  setText("phase", s.phase || "-");
  setText("note", [s.note, s.error].filter(Boolean).join("; "));
  const live = s.live || {};
  if ("speed_rpm" in live) { setText("now-label", "speed"); setText("now", fmt(live.speed_rpm, 1) + " rpm"); }
  else if ("angle_deg" in live) { setText("now-label", "angle"); setText("now", fmt(live.angle_deg, 2) + " deg"); }
  else setText("now", "-");
  setText("samples", (s.samples_total || 0).toLocaleString("en"));
  $("samples").dataset.count = s.samples_total || 0;
  setText("recorded", fmt(s.recorded_s || 0, 1) + " s");
  setText("lost", s.lost === null || s.lost === undefined ? "unknown" : String(s.lost));
  $("lost").title = s.lost_note || "";
  setText("updated", (s.updated_utc || "").replace("T", " ").replace(/\+00:00$/, ""));
  setText("watching", s.watching || "");
  setText("following", s.following || "");

  $("arm").hidden = s.rig !== "arm";
  if (s.rig === "arm") {
    setText("arm-angle", fmt(live.angle_deg, 2) + " deg");
    setText("arm-target", "target_deg" in live ? fmt(live.target_deg, 2) + " deg" : "-");
    setText("arm-p1", fmt(live.p1_bar, 2) + " bar");
    setText("arm-p2", fmt(live.p2_bar, 2) + " bar");
    const valves = $("valves");
    valves.replaceChildren();
    Object.entries(live.valves || {}).forEach(([name, state]) => {
      const v = document.createElement("span");
      v.className = "valve " + state;
      v.dataset.valve = name;
      v.textContent = `${name} ${state}`;
      valves.appendChild(v);
    });
  }

  const figures = $("figures").tBodies[0];
  figures.replaceChildren();
  const provisional = new Set(s.figures_provisional || []);
  const order = Object.keys(LABELS);
  const rank = (k) => (order.indexOf(k) + order.length + 1) % (order.length + 1);
  Object.entries(s.figures || {}).sort((a, b) => rank(a[0]) - rank(b[0])).forEach(([k, v]) => {
    const [label, unit, digits] = LABELS[k] || [k, "", 4];
    row(figures, [[label], [fmt(v, digits), "v"], [unit], [provisional.has(k) ? "so far" : "", "note"]], k);
  });
  setText("figures-note", s.figures_note || "");
  const pending = $("pending");
  pending.replaceChildren();
  Object.entries(s.figures_pending || {}).forEach(([k, why]) => {
    const li = document.createElement("li");
    li.textContent = `${(LABELS[k] || [k])[0]}: ${why}`;
    pending.appendChild(li);
  });
  const events = $("events").tBodies[0];
  events.replaceChildren();
  (s.events || []).forEach((e) => row(events, [[fmt(e.t_s, 3) + " s", "v"], [e.kind], [e.detail]]));
  const messages = $("messages");
  messages.replaceChildren();
  (s.messages || []).forEach((m) => {
    const li = document.createElement("li");
    li.textContent = m;
    messages.appendChild(li);
  });
  document.title = `${s.name || "pamrig"} ${shown} - pamrig watch`;
}

function niceStep(span, n) {
  const raw = span / Math.max(1, n);
  const p = Math.pow(10, Math.floor(Math.log10(raw || 1)));
  const m = raw / p;
  return (m < 1.5 ? 1 : m < 3 ? 2 : m < 7 ? 5 : 10) * p;
}

function draw(canvas, env, events, units) {
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth || 800, h = canvas.clientHeight || 220;
  if (canvas.width !== Math.round(w * dpr)) canvas.width = Math.round(w * dpr);
  if (canvas.height !== Math.round(h * dpr)) canvas.height = Math.round(h * dpr);
  const g = canvas.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const n = env && env.min ? env.min.length : 0;
  canvas.dataset.buckets = n;
  canvas.dataset.samples = n ? env.samples : 0;
  if (!n) {
    g.fillStyle = "#888";
    g.fillText("no samples yet", 10, 20);
    return;
  }
  const L = 56, R = 10, T = 8, B = 24;
  const t0 = env.t0_s, t1 = env.t0_s + n * env.dt_s;
  let lo = Infinity, hi = -Infinity;
  for (let i = 0; i < n; i++) { lo = Math.min(lo, env.min[i]); hi = Math.max(hi, env.max[i]); }
  if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
  const pad = 0.05 * (hi - lo); lo -= pad; hi += pad;
  const X = (t) => L + (t - t0) / (t1 - t0 || 1) * (w - L - R);
  const Y = (v) => T + (hi - v) / (hi - lo) * (h - T - B);
  g.font = "11px system-ui, sans-serif";
  g.strokeStyle = "#eee"; g.fillStyle = "#555"; g.lineWidth = 1;
  const ys = niceStep(hi - lo, 5);
  for (let v = Math.ceil(lo / ys) * ys; v <= hi; v += ys) {
    g.beginPath(); g.moveTo(L, Y(v)); g.lineTo(w - R, Y(v)); g.stroke();
    g.fillText(v.toFixed(ys < 1 ? 2 : 0), 4, Y(v) + 4);
  }
  const xs = niceStep(t1 - t0, 8);
  for (let t = Math.ceil(t0 / xs) * xs; t <= t1; t += xs) {
    g.beginPath(); g.moveTo(X(t), T); g.lineTo(X(t), h - B); g.stroke();
    g.fillText(t.toFixed(xs < 1 ? 1 : 0), X(t) - 8, h - 8);
  }
  g.fillText(`t [s]`, w - R - 30, h - 8);
  g.save(); g.translate(12, T + 40); g.rotate(-Math.PI / 2); g.fillText(units ? `[${units}]` : "", 0, 0); g.restore();
  (events || []).forEach((e) => {
    if (e.t_s < t0 || e.t_s > t1) return;
    g.strokeStyle = MARKS[e.kind] || "#999"; g.setLineDash([4, 3]);
    g.beginPath(); g.moveTo(X(e.t_s), T); g.lineTo(X(e.t_s), h - B); g.stroke();
    g.setLineDash([]); g.fillStyle = g.strokeStyle; g.fillText(e.kind, X(e.t_s) + 3, T + 10);
  });
  // the envelope: a band from min to max, its edges drawn so that a thin band stays visible
  g.fillStyle = "rgba(31,119,180,0.35)"; g.strokeStyle = "#1f77b4"; g.lineWidth = 1;
  g.beginPath();
  for (let i = 0; i < n; i++) g.lineTo(X(t0 + (i + 0.5) * env.dt_s), Y(env.max[i]));
  for (let i = n - 1; i >= 0; i--) g.lineTo(X(t0 + (i + 0.5) * env.dt_s), Y(env.min[i]));
  g.closePath(); g.fill(); g.stroke();
}

function drawPlots(p) {
  const label = p.label || "signal", units = p.units || "";
  setText("recent-title", `${label}, last 10 s`);
  setText("whole-title", `${label}, whole run (min/max envelope)`);
  draw($("plot-recent"), p.recent, p.events, units);
  draw($("plot-whole"), p.whole, p.events, units);
  $("plot-whole").dataset.recorded = p.samples || 0;
}

async function getJSON(url) {
  const r = await fetch(url, { cache: "no-store" });
  if (!r.ok) throw new Error(`${url}: HTTP ${r.status}`);
  return r.json();
}

async function tick() {
  let final = false;
  try {
    const s = await getJSON("/api/state");
    render(s);
    final = ["complete", "aborted", "failed", "killed"].includes(s.shown_status);
    const key = `${s.path}|${s.samples_total}|${s.events_total}`;
    // the plot is built by the watcher one poll behind at most: ask again until it has caught up
    const recorded = lastPlot && lastPlot.signal ? (s.samples || {})[lastPlot.signal] || 0 : s.samples_total || 0;
    const behind = !lastPlot || (lastPlot.samples || 0) < recorded;
    if (key !== lastKey || behind) {
      lastPlot = await getJSON("/api/plot");
      drawPlots(lastPlot);
      lastKey = key;
    }
    setText("conn", "");
  } catch (e) {
    setText("conn", "the watcher does not answer: the page shows its last state");
  }
  setTimeout(tick, document.hidden || final ? 2000 : 500);
}

window.addEventListener("resize", () => { lastKey = null; });
tick();
