"""``pamrig watch``: the live page and its endpoints, beside real runs, in a real browser."""

import http.client
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest

from pamrig.analyze import analyze_path
from pamrig.runfile import RunWriter, SignalSpec
from pamrig.watch import live
from pamrig.watch.live import Envelope, Follower, RunTracker
from pamrig.watch.server import BindRefused, WatchServer, inside, loopback

from .conftest import PAMRIG, pamrig_process, run_pamrig, tree_env

RATE = 47000


# ---------------------------------------------------------------- helpers
def get(url_or_port, path="/", host=None):
    """``(status, body)`` of a GET on 127.0.0.1 (``host``: the Host header to send)."""
    port = url_or_port if isinstance(url_or_port, int) else int(url_or_port.rstrip("/").rsplit(":", 1)[1])
    conn = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
    try:
        conn.putrequest("GET", path, skip_host=host is not None)
        if host is not None:
            conn.putheader("Host", host)
        conn.endheaders()
        r = conn.getresponse()
        return r.status, r.read()
    finally:
        conn.close()


def get_json(port, path):
    status, body = get(port, path)
    assert status == 200, body
    return json.loads(body)


def wait_for(pred, timeout, what, step=0.1):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = pred()
        if value:
            return value
        time.sleep(step)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


@pytest.fixture
def serve_folder():
    """Serve a folder in this process; yields a function ``start(folder) -> port``."""
    started = []

    def start(target, poll_s=0.2):
        follower = Follower(Path(target), poll_s=poll_s)
        server = WatchServer(follower, 0)
        stop = threading.Event()
        reader = threading.Thread(target=follower.run, args=(stop,), daemon=True)
        reader.start()
        threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.1}, daemon=True).start()
        started.append((server, stop, reader))
        return server.server_port

    yield start
    for server, stop, reader in started:
        stop.set()
        server.shutdown()
        server.server_close()
        reader.join(timeout=30)    # its file handles closed before another test reads the file


@pytest.fixture(scope="module")
def complete_run(tmp_path_factory):
    """A complete running test (lockstep, short)."""
    tmp = tmp_path_factory.mktemp("watch")
    r = run_pamrig(["run", "p7a15sp86", "--seed", "3", "--steady-s", "1", "--runout-s", "2"], tmp)
    assert r.returncode == 0, r.stderr
    return tmp / "runs" / "p7a15sp86v1.h5"


def stop_process(proc):
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)


# ---------------------------------------------------------------- the envelope
@pytest.mark.parametrize("chunks", [[1] * 50 + [7, 3000, 1, 12345, 5], [100000], [3] * 4000, [999, 1, 70001]])
def test_envelope_is_the_min_max_of_its_buckets(chunks):
    rng = np.random.default_rng(1)
    x = rng.normal(size=sum(chunks)).cumsum()
    env = Envelope(max_buckets=50)
    i = 0
    for n in chunks:
        env.add(x[i:i + n])
        i += n
    mn, mx = env.buckets()
    k = env.k
    assert env.samples == len(x)
    assert len(mn) <= 2 * 50 + 1
    assert len(mn) == -(-len(x) // k)           # every sample is in one bucket
    for b in range(len(mn)):
        seg = x[b * k:(b + 1) * k]
        assert mn[b] == seg.min() and mx[b] == seg.max(), b
    assert mn.min() == x.min() and mx.max() == x.max()   # no peak lost


# ---------------------------------------------------------------- safety of the server
def test_the_server_binds_the_loopback_address_only(tmp_path):
    assert loopback("127.0.0.1") == "127.0.0.1" and loopback("localhost") == "127.0.0.1"
    for host in ("0.0.0.0", "::", "192.168.1.20", "", "example.org", "127.0.0.2"):
        with pytest.raises(BindRefused):
            WatchServer(Follower(tmp_path), 0, host)
    r = run_pamrig(["watch", str(tmp_path), "--host", "0.0.0.0", "--no-browser", "--port", "0"], tmp_path, timeout=60)
    assert r.returncode == 2
    assert "127.0.0.1 only" in r.stderr and r.stdout == ""
    assert "Traceback" not in r.stderr


def test_paths_outside_the_watched_folder_are_refused(tmp_path, complete_run, serve_folder):
    folder = complete_run.parent
    (tmp_path / "secret.h5").write_bytes(b"not yours")
    link = folder / "link.h5"
    if not link.exists():
        link.symlink_to(tmp_path / "secret.h5")
    assert inside(folder, "p7a15sp86v1.h5") == complete_run.resolve()
    for bad in ("../../etc/passwd", "/etc/passwd", "..", "../" + complete_run.parent.name + "/../x", "link.h5", ""):
        assert inside(folder, bad) is None, bad
    port = serve_folder(folder)
    for query in ("../../etc/passwd", "%2e%2e%2f%2e%2e%2fetc%2fpasswd", "/etc/passwd", "..%2F..%2Fetc%2Fpasswd",
                  "link.h5", "sub/../../x.h5"):
        status, body = get(port, f"/api/file?path={query}")
        assert status == 403, (query, body)
        assert b"root:" not in body and b"not yours" not in body
        assert "inside the watched folder" in json.loads(body)["error"]
    status, body = get(port, "/api/file?path=p7a15sp86v1.h5")
    assert status == 200 and json.loads(body)["status"] == "complete"
    assert get(port, "/api/file?path=nothere.h5")[0] == 404
    assert get(port, "/etc/passwd")[0] == 404
    # a request addressed to another name (DNS rebinding) is refused
    assert get(port, "/api/state", host="evil.example:80")[0] == 403


# ---------------------------------------------------------------- what it shows
def test_a_vibration_tests_live_figures_are_its_analysis(tmp_path, serve_folder):
    """Its first swing runs backwards: the live view takes the same side's peaks as the analysis."""
    r = run_pamrig(["run", "p6a20", "--seed", "2"], tmp_path)
    assert r.returncode == 0, r.stderr
    path = tmp_path / "runs" / "p6a20v1.h5"
    fa = analyze_path(path)
    assert fa.details["ringdown"].polarity == -1 and fa.metrics["damping_ratio"] is not None
    port = serve_folder(path)
    s = wait_for(lambda: (lambda s: s if s.get("status") == "complete" and s.get("figures", {}).get("theta")
                          else None)(get_json(port, "/api/state")), 30, "the figures")
    for key in ("theta", "damping_ratio", "frequency_hz"):
        assert s["figures"][key] == pytest.approx(fa.metrics[key], rel=1e-9), key


def test_state_of_a_complete_run_has_the_analysis_figures(complete_run, serve_folder):
    fa = analyze_path(complete_run)         # first: see live.FILE_LOCK
    port = serve_folder(complete_run)       # a file: followed as it is
    s = wait_for(lambda: (lambda s: s if s.get("status") == "complete" and s.get("figures", {}).get("runout_theta")
                          else None)(get_json(port, "/api/state")), 30, "the figures")
    for key in ("omega0_rpm", "ripple_rpm", "non_uniformity", "runout_theta", "runout_damping_ratio",
                "runout_frequency_hz"):
        assert s["figures"][key] == pytest.approx(fa.metrics[key], rel=1e-9), key
    assert s["figures_provisional"] == [] and s["figures_pending"] == {}
    assert s["name"] == "p7a15sp86v1" and s["shown_status"] == "complete" and s["phase"] == "run-out"
    assert s["lost"] == 0
    n = s["samples"]["tacho_v"]
    assert n == s["samples_total"] and n == pytest.approx(RATE * s["recorded_s"])
    assert s["updated_utc"].endswith("+00:00")
    plot = get_json(port, "/api/plot")
    assert plot["samples"] == n and plot["units"] == "rpm"
    w = plot["whole"]
    assert len(w["min"]) * w["samples_per_bucket"] >= n > (len(w["min"]) - 1) * w["samples_per_bucket"]
    assert max(w["max"]) > 800 and len(plot["recent"]["min"]) <= 1000
    page = get(port, "/")[1].decode()
    assert 'id="plot-whole"' in page and "<script src=\"/watch.js\">" in page
    assert "http" not in re.sub(r"http://127\.0\.0\.1", "", page.split("<body>")[1])   # no CDN
    assert get(port, "/watch.js")[0] == 200 and get(port, "/watch.css")[0] == 200


def test_failed_and_aborted_files_show_their_status_and_reason(tmp_path):
    live.preload_analysis()
    assert live.ANALYSIS_READY.wait(60)
    for status, kind, reason in (("failed", "error", "samples lost: the device's buffer overflowed"),
                                 ("aborted", "abort", "terminated (SIGTERM)")):
        path = tmp_path / f"p7a15sp86v{1 if status == 'failed' else 2}.h5"
        w = RunWriter(path, name=path.stem, protocol="running", rig="motor", backend="sim", parameters={},
                      config={}, signals=[SignalSpec("tacho_v", "V", RATE, attrs=(("rpm_per_volt", 713.0),))])
        w.append_block(np.full((1, 4700), 1.0, dtype=np.float32))
        w.append_event(0.1, kind, reason)
        w.close(status)
        tr = RunTracker(path, tmp_path)
        tr.poll()
        s = tr.state()
        tr.close()
        assert s["status"] == s["shown_status"] == status
        assert s["messages"] == [f"{kind}: {reason}"]
        assert s["samples"] == {"tacho_v": 4700}
        assert s["figures"] == {} and "omega0_rpm" in s["figures_pending"]
        if status == "failed":
            assert s["lost"] is None and "samples lost" in s["lost_note"]


@pytest.mark.timeout(60)
def test_a_reader_open_in_another_process_does_not_stop_the_writer_closing(tmp_path):
    path = tmp_path / "p7a15sp86v1.h5"
    w = RunWriter(path, name=path.stem, protocol="running", rig="motor", backend="sim", parameters={},
                  config={}, signals=[SignalSpec("tacho_v", "V", RATE, attrs=(("rpm_per_volt", 713.0),))])
    w.append_block(np.ones((1, 470), dtype=np.float32))
    code = ("import sys, time; from pamrig.runfile import RunFile; r = RunFile(sys.argv[1]); "
            "r.n_samples(); print('open', flush=True); time.sleep(60)")
    reader = subprocess.Popen([sys.executable, "-c", code, str(path)], cwd=tmp_path, env=tree_env(tmp_path),
                              stdout=subprocess.PIPE, text=True)
    try:
        assert reader.stdout.readline().strip() == "open"
        w.close("complete")       # reopens the file to set the status: a reader's lock would refuse it
    finally:
        stop_process(reader)
        reader.communicate()
    from pamrig.runfile import RunFile
    with RunFile(path) as r:
        assert r.status == "complete" and r.finished_utc


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="telling a killed writer needs Linux /proc")
@pytest.mark.timeout(90)
def test_a_killed_run_is_shown_killed(tmp_path, monkeypatch):
    monkeypatch.setattr(live, "STALE_S", 0.5)
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--steady-s", "30"], tmp_path)
    path = tmp_path / "runs" / "p7a15sp86v1.h5"
    try:
        wait_for(path.exists, 60, "the run file")
        tr = RunTracker(path, path.parent)
        wait_for(lambda: (tr.poll(), tr.samples.get("tacho_v", 0) > RATE // 5)[1], 30, "samples")
        assert tr.state()["shown_status"] == "running"
        proc.kill()
        proc.wait(timeout=10)

        def killed():
            tr.poll()
            s = tr.state()
            return s if s["shown_status"] == "killed" else None
        s = wait_for(killed, 20, "the killed status")
        tr.close()
    finally:
        stop_process(proc)
        proc.communicate()
    assert s["status"] == "running" and "killed" in s["note"]


# ---------------------------------------------------------------- beside a run
@pytest.mark.timeout(120)
def test_run_watch_starts_a_watcher_and_a_killed_watcher_changes_nothing(tmp_path):
    proc = pamrig_process(["run", "p7a15sp86", "--realtime", "--watch", "--no-browser", "--seed", "2",
                           "--steady-s", "2", "--runout-s", "1"], tmp_path)
    watcher = None
    try:
        line = proc.stderr.readline()
        while line and "watch:" not in line:
            line = proc.stderr.readline()
        m = re.search(r"watch: (http://127\.0\.0\.1:(\d+)/)\s+\(watcher pid (\d+)", line)
        assert m, line
        port, watcher = int(m.group(2)), int(m.group(3))
        s = wait_for(lambda: (lambda s: s if s.get("samples_total", 0) > 0 else None)(get_json(port, "/api/state")),
                     60, "samples on the page")
        assert s["name"] == "p7a15sp86v1" and s["status"] == "running"
        os.kill(watcher, signal.SIGKILL)     # the watcher crashes: the run goes on
        out, err = proc.communicate(timeout=60)
    finally:
        stop_process(proc)
        if watcher is not None:
            try:
                os.kill(watcher, signal.SIGKILL)
            except ProcessLookupError:
                pass
    assert proc.returncode == 0, err
    assert "(complete)" in out.splitlines()[0]
    fa = analyze_path(tmp_path / "runs" / "p7a15sp86v1.h5")
    assert fa.status == "complete" and fa.metrics["omega0_rpm"] > 800


def test_watch_refuses_bad_targets(tmp_path):
    r = run_pamrig(["watch", str(tmp_path / "nothere"), "--no-browser"], tmp_path, timeout=60)
    assert r.returncode == 2 and "no such run file or folder" in r.stderr
    (tmp_path / "notes.txt").write_text("x")
    r = run_pamrig(["watch", str(tmp_path / "notes.txt"), "--no-browser"], tmp_path, timeout=60)
    assert r.returncode == 2 and "not a run file" in r.stderr


# ---------------------------------------------------------------- in a real browser
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync",
                  "--hide-scrollbars"]


def chromium() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        exe = shutil.which(name)
        if exe:
            return exe
    if os.environ.get("CI") == "true":
        pytest.fail("chromium is not installed (.ci/run installs it): the browser test must run in CI")
    pytest.skip("no chromium found (apt-get install chromium); in CI this test runs")


class _Dom(HTMLParser):
    """Elements by id: their attributes and text (the page's ids are on leaf-ish elements)."""

    def __init__(self):
        super().__init__()
        self.ids: dict[str, dict] = {}
        self.stack: list[str | None] = []
        self.rows: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        if "id" in a:
            self.ids[a["id"]] = {**a, "text": "", "tag": tag}
        if tag == "tr" and "data-key" in a:
            self.rows.append(a["data-key"])
        if tag not in ("meta", "link", "br", "img", "input"):
            self.stack.append(a.get("id"))

    def handle_endtag(self, tag):
        if self.stack:
            self.stack.pop()

    def handle_data(self, data):
        for i in self.stack:
            if i is not None:
                self.ids[i]["text"] += data


def look(exe, url, profile, *, screenshot=None):
    """The DOM after the page has run a few seconds of its (virtual) time."""
    args = [exe, *CHROMIUM_FLAGS, f"--user-data-dir={profile}", "--virtual-time-budget=2500",
            "--window-size=1280,1100"]
    args += [f"--screenshot={screenshot}", url] if screenshot else ["--dump-dom", url]
    r = subprocess.run(args, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-2000:]
    if screenshot:
        return None
    dom = _Dom()
    dom.feed(r.stdout)
    return dom


@pytest.mark.timeout(240)
def test_the_page_in_a_headless_browser_follows_a_paced_run(tmp_path):
    exe = chromium()
    runs = tmp_path / "runs"
    runs.mkdir()
    # paced at 10 kS/s: a 47 kS/s paced simulation can fall behind its clock (and fail, samples
    # lost) on a machine loaded far beyond its cores; benchmarks/watch_load.py measures 47 kS/s
    rate = 10000
    (tmp_path / "pamrig.toml").write_text(f"[motor]\nsample_rate_hz = {rate}\n")
    watcher = subprocess.Popen([*PAMRIG, "watch", "runs", "--port", "0", "--no-browser"], cwd=tmp_path,
                               env=tree_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    run = None
    profile = tempfile.mkdtemp(prefix="chromium-", dir=tmp_path)
    try:
        url = watcher.stdout.readline().strip()
        assert re.fullmatch(r"http://127\.0\.0\.1:\d+/", url), url
        port = int(url.rstrip("/").rsplit(":", 1)[1])
        waiting = look(exe, url, profile)
        assert waiting.ids["status"]["text"] == "waiting"
        # about 23 s of paced run: time for two looks while it runs, even on a loaded machine
        run = pamrig_process(["run", "p7a15sp86", "--realtime", "--seed", "4", "--steady-s", "20",
                              "--runout-s", "2"], tmp_path)
        wait_for(lambda: get_json(port, "/api/state").get("samples_total", 0) > rate // 2, 60, "samples")
        first = look(exe, url, profile)
        seen = int(first.ids["samples"]["data-count"])
        # the second look once the watcher has read more (on a loaded machine it may lag a moment)
        wait_for(lambda: get_json(port, "/api/state").get("samples_total", 0) > seen + rate // 4, 30,
                 "more samples")
        second = look(exe, url, profile)
        n1, n2 = (int(d.ids["plot-whole"]["data-samples"]) for d in (first, second))
        c1, c2 = (int(d.ids["samples"]["data-count"]) for d in (first, second))
        assert first.ids["status"]["text"] == "running", first.ids["status"]
        assert first.ids["name"]["text"] == "p7a15sp86v1"
        assert 0 < n1 < n2 and 0 < c1 < c2, (n1, n2, c1, c2)
        assert int(second.ids["plot-recent"]["data-buckets"]) > 0
        assert second.ids["phase"]["text"] in ("acceleration", "steady", "run-out")
        out, err = run.communicate(timeout=60)
        assert run.returncode == 0, err
        wait_for(lambda: get_json(port, "/api/state").get("status") == "complete", 30, "the final status")
        final = look(exe, url, profile)
        assert final.ids["status"]["text"] == "complete"
        assert final.ids["status"]["data-status"] == "complete"
        assert {"omega0_rpm", "runout_damping_ratio", "runout_frequency_hz"} <= set(final.rows)
        assert final.ids["lost"]["text"] == "0"
        n3 = int(final.ids["plot-whole"]["data-samples"])
        assert n3 >= n2 and n3 == int(final.ids["samples"]["data-count"])
        shot = tmp_path / "watch.png"
        look(exe, url, profile, screenshot=shot)
        assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
        target = os.environ.get("PAMRIG_WATCH_SCREENSHOT")   # docs/watch.png is made this way
        if target:
            shutil.copy(shot, target)
    finally:
        if run is not None:
            stop_process(run)
            run.communicate()
        stop_process(watcher)
        watcher.communicate()


def test_a_run_the_page_computes_no_figures_for_says_so(tmp_path):
    """An arm run (or a speed-controlled one) has no live figures: the state and the page say why."""
    notes = {}
    for protocol, rig, signal, units in (("arm-step", "arm", "angle_deg", "deg"), ("running", "motor", "tacho_v", "V")):
        path = tmp_path / f"{protocol}.h5"
        attrs = (("rpm_per_volt", 713.0),) if signal == "tacho_v" else ()
        w = RunWriter(path, name=path.stem, protocol=protocol, rig=rig, backend="sim", parameters={}, config={},
                      signals=[SignalSpec(signal, units, 1000.0, attrs=attrs)])
        w.append_block(np.zeros((1, 100), dtype=np.float32))
        w.close("complete")
        tr = RunTracker(path, tmp_path)
        tr.poll()
        notes[protocol] = tr.state()
        tr.close()
    arm = notes["arm-step"]
    assert arm["figures"] == {} and arm["figures_note"] == (
        "the page computes live figures for the running and vibration tests only, not for arm-step: "
        "`pamrig analyze arm-step.h5` gives this run's figures")
    assert notes["running"]["figures_note"] == ""
    page = (Path(live.__file__).parent / "static")
    assert 'id="figures-note"' in (page / "index.html").read_text()
    assert "s.figures_note" in (page / "watch.js").read_text()
