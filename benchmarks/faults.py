"""Faults, measured: damaged files, concurrent runs, kill -9 at random instants, a sweep killed and resumed.

    nice -n 5 python benchmarks/faults.py [--quick]

Prints one line per target (issue "Never hang, never lie"):

- damaged files: the corpus of tests/corpus.py (truncations, bit flips, wrong types,
  missing parts, foreign files), each given to ``pamrig analyze --json`` and ``pamrig
  report`` in a forked child with a 5 s deadline: tracebacks, hangs, and figures that
  differ from the undamaged file's without the file being refused or a reason given
  ("wrong figures silently"; a flipped bit in the raw samples changes the data, so such
  files are counted apart);
- 8 ``pamrig run`` started together into one folder: complete files, distinct versions;
- 20 ``pamrig run --realtime`` killed with SIGKILL at random instants (also before the
  file exists): files left, how many ``pamrig analyze`` reads, samples flushed before
  the kill and missing after it, and what the kill lost, in blocks, as a reader watching
  the file saw it;
- a sweep killed with SIGKILL and run again: runs complete at the end, and complete
  runs that were redone.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.corpus import corpus  # noqa: E402
from bench_args import Parser  # noqa: E402  (benchmarks/, beside this script)

PAMRIG = [sys.executable, "-m", "pamrig"]
ENV = dict(os.environ, PYTHONPATH=str(ROOT), PYTHONUNBUFFERED="1")
RATE, BLOCK = 47000, 4700
DEADLINE_S = 5.0
#: the machine is shared: a child that waits for a CPU is not hung; one that has not ended
#: after this long is (whatever it is doing) [s]
WALL_BACKSTOP_S = 30.0
FIGURES = ("omega0_rpm", "ripple_rpm", "non_uniformity", "cycles_to_500rpm", "runout_theta", "runout_frequency_hz")


def _forked(args: list[str], deadline_s: float) -> tuple[str, int | None, str, str, float, float]:
    """``pamrig ARGS`` in a forked child of this (warm) process: (state, code, out, err,
    wall s, CPU s). A hang: more than ``deadline_s`` of CPU, or no end within the wall-clock
    backstop (a call blocked inside HDF5 sleeps: it uses no CPU)."""
    from pamrig.cli import main
    with tempfile.TemporaryFile() as out, tempfile.TemporaryFile() as err:
        t0 = time.monotonic()
        pid = os.fork()
        if pid == 0:
            code = 99
            try:
                os.dup2(out.fileno(), 1)
                os.dup2(err.fileno(), 2)
                try:
                    main(args, prog_name="pamrig")
                except SystemExit as exc:
                    code = exc.code if isinstance(exc.code, int) else 1
                except BaseException:
                    import traceback
                    traceback.print_exc()
                    code = 98
                sys.stdout.flush()
                sys.stderr.flush()
            finally:
                os._exit(code)
        while True:
            done, status, usage = os.wait4(pid, os.WNOHANG)
            if done:
                break
            if time.monotonic() - t0 > WALL_BACKSTOP_S:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
                return "hang", None, "", "", time.monotonic() - t0, WALL_BACKSTOP_S
            time.sleep(0.01)
        seconds = time.monotonic() - t0
        cpu = usage.ru_utime + usage.ru_stime
        out.seek(0)
        err.seek(0)
        state = "hang" if cpu > deadline_s else "done"
        return state, os.waitstatus_to_exitcode(status), out.read().decode(), err.read().decode(), seconds, cpu


def _same(a: dict, b: dict, rel: float) -> bool:
    for k in FIGURES:
        x, y = a.get(k), b.get(k)
        if (x is None) != (y is None):
            return False
        if x is not None and abs(x - y) > rel * max(1.0, abs(y)):
            return False
    return True


def damaged_files(work: Path, quick: bool) -> str:
    import matplotlib
    matplotlib.use("Agg")
    import pamrig.report  # noqa: F401  (imported before the forks: each child starts warm)
    base, files = corpus(work / "corpus", n_truncations=24 if quick else 60, n_flips=24 if quick else 80)
    state, code, out, err, _, _ = _forked(["analyze", "--json", str(base)], 60)
    ref = json.loads(out)
    tried = tracebacks = hangs = wrong = refused = flipped_other = over_wall = 0
    slowest = slowest_cpu = 0.0
    for label, path, kind in files:
        for args in (["analyze", "--json", str(path)], ["report", str(path), "-o", str(work / "r.html")]):
            tried += 1
            state, code, out, err, seconds, cpu = _forked(args, DEADLINE_S)
            slowest, slowest_cpu = max(slowest, seconds), max(slowest_cpu, cpu)
            over_wall += seconds > DEADLINE_S
            if state == "hang":
                hangs += 1
                print(f"  HANG: {label}: pamrig {args[0]}", file=sys.stderr)
                continue
            if "Traceback" in err or code in (98, 99):
                tracebacks += 1
                print(f"  TRACEBACK: {label}: pamrig {args[0]}: {err.strip().splitlines()[-1:]}", file=sys.stderr)
                continue
            if args[0] != "analyze":
                continue
            if code != 0:
                refused += 1
                if kind in ("same", "close"):
                    wrong += 1
                    print(f"  REFUSED, but readable: {label}: {err.strip()}", file=sys.stderr)
                continue
            got = json.loads(out)
            close = _same(got, ref, 1e-6 if kind != "close" else 0.02)
            missing_without_reason = [k for k in FIGURES if got.get(k) is None and not got["reasons"].get(k)]
            if missing_without_reason:
                wrong += 1
                print(f"  n/a WITHOUT A REASON: {label}: {missing_without_reason}", file=sys.stderr)
            elif kind == "refuse" or (kind in ("same", "close") and not close):
                wrong += 1
                print(f"  WRONG FIGURES: {label}: {got}", file=sys.stderr)
            elif kind == "any" and not close and label.startswith("bit"):
                flipped_other += 1
    from pamrig.validate import bounded_open_available
    how = "bounded SWMR read attempts" if bounded_open_available() else "forked open under a deadline"
    return (f"damaged files ({how}): {len(files)} files, {tried} tried (analyze and report), {tracebacks} tracebacks, "
            f"{hangs} hangs (each under {DEADLINE_S:g} s of CPU, none left after {WALL_BACKSTOP_S:g} s; slowest "
            f"{slowest_cpu:.2f} s CPU, {slowest:.2f} s wall, {over_wall} over {DEADLINE_S:g} s wall on this shared "
            f"machine), {wrong} wrong figures "
            f"silently; analyze refused {refused} in one line; {flipped_other} with a flipped sample bit "
            f"read as the data they now hold")


def concurrent_runs(work: Path, n: int = 8) -> str:
    folder = work / "same"
    t0 = time.monotonic()
    procs = [subprocess.Popen([*PAMRIG, "run", "p8a20", "--ringdown-s", "0.3", "--out", str(folder)], env=ENV,
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True) for _ in range(n)]
    codes = [p.wait(timeout=600) for p in procs]
    from pamrig.runfile import RunFile
    statuses = {}
    for p in sorted(folder.glob("*.h5")):
        with RunFile(p) as r:
            statuses[p.name] = r.status
    versions = {p.split("v")[-1] for p in statuses}
    complete = sum(s == "complete" for s in statuses.values())
    left = [p.name for p in folder.iterdir() if p.name.startswith(".")]
    return (f"{n} concurrent runs into one folder: {complete} complete files, {len(versions)} distinct versions, "
            f"exit codes {sorted(set(codes))}, {len(left)} set-up files left ({time.monotonic() - t0:.0f} s)")


def _count(path: Path) -> int | None:
    from pamrig.runfile import RunFile
    try:
        with RunFile(path) as r:
            return r.n_samples()
    except Exception:
        return None


def kills(work: Path, n: int, rng: random.Random) -> str:
    exist = readable = flushed_lost = 0
    lost_blocks: list[float] = []
    for k in range(n):
        folder = work / f"kill{k}"
        path = folder / "p7a15sp86v1.h5"
        proc = subprocess.Popen([*PAMRIG, "run", "p7a15sp86", "--realtime", "--steady-s", "30", "--out", str(folder)],
                                env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        # a random instant: from the start-up (no file yet) to 3 s into the recording
        t_start = time.monotonic()
        appear = None
        kill_after = rng.uniform(0.0, 3.0)
        early = rng.random() < 0.2
        last_seen, t_seen = None, None
        while True:
            now = time.monotonic()
            if early and now - t_start > kill_after:
                break
            if appear is None and path.exists():
                appear = now
            if appear is not None:
                c = _count(path)
                if c is not None and c != last_seen:
                    last_seen, t_seen = c, time.monotonic()
                if now - appear > kill_after:
                    break
            if now - t_start > 60:
                break
            time.sleep(0.01)
        proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        proc.wait()
        if not path.exists():
            leftovers = [p.name for p in folder.iterdir()] if folder.exists() else []
            assert not [p for p in leftovers if not p.startswith(".")], leftovers
            continue
        exist += 1
        res = subprocess.run([*PAMRIG, "analyze", "--json", str(path)], env=ENV, capture_output=True, text=True,
                             timeout=120)
        if res.returncode == 0 and "Traceback" not in res.stderr:
            readable += 1
        else:
            print(f"  NOT READABLE after kill {k}: {res.stderr.strip()}", file=sys.stderr)
        after = _count(path) or 0
        if last_seen is not None:
            if after < last_seen:
                flushed_lost += 1
            # what the stream had delivered at the kill, at most: the samples seen flushed,
            # plus the wall time since that flush
            delivered = last_seen + (t_kill - t_seen) * RATE
            lost_blocks.append(max(0.0, delivered - after) / BLOCK)
    worst = max(lost_blocks) if lost_blocks else 0.0
    med = sorted(lost_blocks)[len(lost_blocks) // 2] if lost_blocks else 0.0
    return (f"{n} kill -9 at random instants: {exist} files exist, {readable} readable by pamrig analyze, "
            f"{flushed_lost} lost samples a reader had seen flushed; lost at the kill (samples delivered by "
            f"the wall clock since the last flush seen, less those in the file): median {med:.2f}, "
            f"max {worst:.2f} blocks of {BLOCK}")


def sweep_killed(work: Path, rng: random.Random) -> str:
    from tests.test_cluster import statuses as run_statuses
    out = work / "campaign"
    args = [*PAMRIG, "sweep", "p{5..8}a20", "p{6,8}a40", "-j", "2", "--seed", "1", "--out", str(out), "--no-report",
            "--ringdown-s", "0.5", "--yes"]
    proc = subprocess.Popen(args, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    def statuses():
        return run_statuses(out)
    t_end = time.monotonic() + 300
    target = rng.randint(1, 4)
    while time.monotonic() < t_end and list(statuses().values()).count("complete") < target:
        time.sleep(0.2)
    time.sleep(rng.uniform(0.0, 1.5))
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    time.sleep(2.0)
    before = statuses()
    complete = {n: os.stat(out / n).st_mtime_ns for n, s in before.items() if s == "complete"}
    res = subprocess.run(args, env=ENV, capture_output=True, text=True, timeout=600)
    after = statuses()
    bases = {n.split("v")[0] for n in after}
    done = {n.split("v")[0] for n, s in after.items() if s == "complete"}
    redone = sum(os.stat(out / n).st_mtime_ns != m for n, m in complete.items())
    redone += sum(1 for b in {n.split("v")[0] for n in complete}
                  if sum(1 for n, s in after.items() if n.split("v")[0] == b and s == "complete") > 1)
    return (f"sweep killed and resumed: killed with {len(complete)} of 6 runs complete and "
            f"{len(before) - len(complete)} unfinished; after the rerun (exit {res.returncode}) {len(done)} of "
            f"{len(bases)} runs complete, {redone} redone that was complete")


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="a smaller corpus and 8 kills")
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = random.Random(a.seed)
    with tempfile.TemporaryDirectory(prefix="pamrig-faults-") as tmp:
        work = Path(tmp)
        for line in (damaged_files(work, a.quick), concurrent_runs(work), kills(work, 8 if a.quick else 20, rng),
                     sweep_killed(work, rng)):
            print(line, flush=True)


if __name__ == "__main__":
    main()
