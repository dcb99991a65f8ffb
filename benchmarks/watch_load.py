"""The watcher's load on a paced run: the run's CPU share and lost samples, with and without it.

Twice the same paced 47 kS/s running test (``pamrig run p7a15sp86 --realtime``, about
``--seconds`` of rig time): once alone, once with ``pamrig watch`` following it and a
client polling the page's endpoints as the page does (``/api/state`` every 0.5 s, and
``/api/plot`` whenever the state shows new samples), or with ``--browser`` the page itself
open in headless chromium. The runs alternate (``--repeats``), so a change in the
machine's load hits both alike. Printed side by side: the run's CPU share of one core
while streaming (from /proc, from 2 s after the file appears to the end), samples lost
(acquired by the stream minus written), the watcher's own CPU share, and the requests
served.

    python benchmarks/watch_load.py [--seconds 60] [--repeats 1] [--browser]
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from pamrig.runfile import RunFile
from bench_args import Parser, count, positive  # benchmarks/, beside this script

RATE = 47000
TICK = os.sysconf("SC_CLK_TCK")
PAMRIG = [sys.executable, "-m", "pamrig"]
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def tree_cpu_s(pid: int) -> float:
    """CPU of a process and its children still alive (chromium runs several processes)."""
    total = 0.0
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            fields = (p / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(p.name) == pid or int(fields[1]) == pid:
            total += (int(fields[11]) + int(fields[12])) / TICK
    return total


class Poller(threading.Thread):
    """Polls like the page: the state every 0.5 s, the plot when there are new samples."""

    def __init__(self, url: str):
        super().__init__(daemon=True)
        self.url, self.stop, self.requests, self.errors = url, threading.Event(), 0, 0

    def get(self, path: str):
        with urllib.request.urlopen(self.url + path, timeout=5) as r:
            self.requests += 1
            return r.read()

    def run(self) -> None:
        last = None
        while not self.stop.is_set():
            try:
                s = json.loads(self.get("api/state"))
                if s.get("samples_total") != last:
                    self.get("api/plot")
                    last = s.get("samples_total")
            except OSError:
                self.errors += 1
            self.stop.wait(0.5)


def one_run(seconds: float, watch: str | None) -> dict:
    steady = max(1.0, seconds - 0.2 - 1.1 - 3.0)
    with tempfile.TemporaryDirectory() as tmp:
        runs = Path(tmp) / "runs"
        runs.mkdir()
        watcher = poller = browser = None
        if watch:
            watcher = subprocess.Popen([*PAMRIG, "watch", str(runs), "--port", "0", "--no-browser"],
                                       stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True, cwd=tmp)
            url = watcher.stdout.readline().strip()
            if watch == "browser":
                exe = shutil.which("chromium") or shutil.which("chromium-browser")
                browser = subprocess.Popen([exe, *CHROMIUM_FLAGS, f"--user-data-dir={tmp}/profile",
                                            "--remote-debugging-port=0", url],
                                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            else:
                poller = Poller(url)
                poller.start()
        run = subprocess.Popen([*PAMRIG, "run", "p7a15sp86", "--realtime", "--seed", "1", "--steady-s",
                                f"{steady:g}", "--runout-s", "3"], cwd=tmp, stdout=subprocess.PIPE,
                               stderr=subprocess.PIPE, text=True)
        path = runs / "p7a15sp86v1.h5"
        samples = []   # (wall, run cpu, watcher cpu)
        t0 = time.monotonic()
        stream_start = None
        while run.poll() is None:
            try:
                w_cpu = cpu_s(watcher.pid) if watcher else 0.0
                b_cpu = tree_cpu_s(browser.pid) if browser else 0.0
                samples.append((time.monotonic() - t0, cpu_s(run.pid), w_cpu + b_cpu))
            except (FileNotFoundError, ProcessLookupError):
                break
            if stream_start is None and path.exists():
                stream_start = time.monotonic() - t0
            time.sleep(0.5)
        out, err = run.communicate()
        if poller:
            poller.stop.set()
            poller.join(timeout=10)
        for p in (browser, watcher):
            if p is not None:
                p.terminate()
                p.wait(timeout=20)
        with RunFile(path) as r:
            written = r.n_samples()
            end = [e for e in r.events if e.kind == "end"]
            acquired = int(end[0].detail.split()[0]) if end else None
            status = r.status
    i0 = next(i for i, s in enumerate(samples) if stream_start is not None and s[0] >= stream_start + 2)
    (w0, c0, x0), (w1, c1, x1) = samples[i0], samples[-1]
    return {"status": status, "rig_s": written / RATE, "acquired": acquired,
            "lost": (acquired - written) if acquired is not None else None,
            "share": (c1 - c0) / (w1 - w0), "watch_share": (x1 - x0) / (w1 - w0), "span_s": w1 - w0,
            "requests": poller.requests if poller else None, "errors": poller.errors if poller else None,
            "exit": run.returncode, "err": err.strip().splitlines()[-1:] if run.returncode else []}


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=positive, default=60.0)
    ap.add_argument("--repeats", type=count, default=1)
    ap.add_argument("--browser", action="store_true", help="the page in headless chromium instead of a poller")
    a = ap.parse_args()
    mode = "browser" if a.browser else "poller"
    alone, watched = [], []
    for _ in range(a.repeats):
        alone.append(one_run(a.seconds, None))
        watched.append(one_run(a.seconds, mode))
    print(f"paced run p7a15sp86 at {RATE} S/s, {alone[0]['rig_s']:.1f} s of rig time, {a.repeats} pair(s), "
          f"alone / with the watcher and {'the page in headless chromium' if a.browser else 'a client polling like the page'}")
    print(f"{'':34}{'alone':>14}{'watched':>14}")

    def row(label, key, fmt):
        vals = [fmt(statistics.median(r[key] for r in rs)) if all(r[key] is not None for r in rs) else "n/a"
                for rs in (alone, watched)]
        print(f"  {label:<32}{vals[0]:>14}{vals[1]:>14}")
    row("run CPU share of one core [%]", "share", lambda v: f"{100 * v:.1f}")
    row("samples lost", "lost", lambda v: f"{v:.0f}")
    row("watcher CPU share [%]", "watch_share", lambda v: f"{100 * v:.1f}")
    print(f"  {'status':<32}{'/'.join(r['status'] for r in alone):>14}{'/'.join(r['status'] for r in watched):>14}")
    if not a.browser:
        served = ", ".join(f"{r['requests']} ({r['errors']})" for r in watched)
        spans = ", ".join(f"{r['span_s']:.0f} s" for r in watched)
        print(f"  requests served (errors): {served} over {spans}")
    shares = [(w["share"] - s["share"]) * 100 for s, w in zip(alone, watched)]
    print(f"  run CPU share, watched minus alone: {', '.join(f'{d:+.1f}' for d in shares)} points "
          f"(median {statistics.median(shares):+.1f})")
    for r in alone + watched:
        if r["exit"]:
            print(f"  a run exited {r['exit']}: {' '.join(r['err'])}")


if __name__ == "__main__":
    main()
