"""A campaign of simulated runs three ways: one process per run, a warm local pool, Dask.

The 20-run campaign ``p{5..8}a05sp{43,57,71,86,100}`` (the lab's durations unless
``--quick``), each way in a fresh folder with the same seed and ``--jobs`` at once:

- one process per run: ``python -m pamrig run NAME --out DIR`` per run, ``jobs`` at a
  time (pamrig's sweep before the warm workers; the baseline of this run);
- the warm local pool (``pamrig sweep -j``): long-lived processes of this machine;
- a local Dask cluster of ``jobs`` workers (``pamrig sweep --scheduler local``), if
  ``distributed`` is installed.

Wall times include starting the workers. The overhead per task is the core time a
task costs beyond its run: ``(jobs x wall - work) / runs``, with ``work`` the sum of the
runs' own times measured inside the warm pool's workers (20 x their median).

    python benchmarks/sweep_speed.py [--jobs 2] [--repeats 1] [--quick]
"""

from __future__ import annotations

import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from pamrig.cluster import run_campaign, worker_start  # noqa: E402
from pamrig.runner import RunRequest  # noqa: E402
from pamrig.sweep import expand  # noqa: E402
from bench_args import Parser, count  # noqa: E402  (benchmarks/, beside this script)

PATTERN = "p{5..8}a05sp{43,57,71,86,100}"
SEED = 11


def one_process_per_run(names, out: Path, jobs: int, durations: dict) -> None:
    flags = [f for k, v in durations.items() for f in (f"--{k.replace('_', '-')}", str(v))]

    def one(name):
        cmd = [sys.executable, "-m", "pamrig", "run", name, "--out", str(out), "--seed", str(SEED), *flags]
        res = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
        if res.returncode:
            raise SystemExit(f"{name}: exit {res.returncode}: {res.stderr.strip()[-300:]}")

    with ThreadPoolExecutor(max_workers=jobs) as pool:
        list(pool.map(one, names))


def on_executor(executor, names, out: Path, durations: dict):
    template = RunRequest(name="", backend="sim", out_dir=out, seed=SEED, durations=durations)
    results = run_campaign(names, template, executor, lambda *a: None, lambda m: print("  " + m))
    bad = [r for r in results if r.code != 0]
    if bad:
        raise SystemExit(f"{bad[0].name}: exit {bad[0].code}: {bad[0].message}")
    return results


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--jobs", type=count, default=2)
    ap.add_argument("--repeats", type=count, default=1,
                    help="rounds of the three ways, interleaved (the load of a shared machine drifts)")
    ap.add_argument("--quick", action="store_true", help="0.5 s steady and run-out instead of 2 s and 3 s")
    args = ap.parse_args()
    durations = {"steady_s": 0.5, "runout_s": 0.5} if args.quick else {}
    names = expand(PATTERN)
    try:
        import distributed  # noqa: F401
        dask = True
    except ImportError:
        print("(distributed not installed: pip install '.[cluster]' for the Dask row)")
        dask = False
    from functools import partial

    from pamrig.executors import DaskExecutor, LocalPool

    labels = [f"one process per run (-j {args.jobs})", f"warm local pool (-j {args.jobs})"]
    labels += [f"Dask local cluster ({args.jobs} workers)"] if dask else []
    walls: dict[str, list[float]] = {k: [] for k in labels}
    run_seconds: list[float] = []
    root = Path(tempfile.mkdtemp(prefix="pamrig-sweep-bench-"))
    try:
        for r in range(args.repeats):
            out = root / f"processes{r}"
            t0 = time.perf_counter()
            one_process_per_run(names, out, args.jobs, durations)
            walls[labels[0]].append(time.perf_counter() - t0)

            out = root / f"pool{r}"
            out.mkdir()
            t0 = time.perf_counter()
            with LocalPool(args.jobs, say=print, initializer=partial(worker_start, str(out))) as pool:
                results = on_executor(pool, names, out, durations)
            walls[labels[1]].append(time.perf_counter() - t0)
            run_seconds += [x.seconds for x in results]

            if dask:
                out = root / f"dask{r}"
                out.mkdir()
                t0 = time.perf_counter()
                with DaskExecutor("local", args.jobs, say=print) as cluster:
                    on_executor(cluster, names, out, durations)
                walls[labels[2]].append(time.perf_counter() - t0)
    finally:
        shutil.rmtree(root, ignore_errors=True)

    what = "0.5 s steady and run-out" if args.quick else "the lab's phase durations"
    per_run = statistics.median(run_seconds)
    work = per_run * len(names)
    print(f"{len(names)} runs of {PATTERN} ({what}), {args.jobs} at a time, "
          f"{args.repeats} round{'s' if args.repeats > 1 else ''} (medians)")
    print(f"one run inside a warm worker: median {per_run:.2f} s; work = {len(names)} x median = {work:.1f} s")
    base = statistics.median(walls[labels[0]])
    print(f"{'way':<34} {'wall [s]':>9} {'speed-up':>9} {'overhead per task [core-s]':>27}")
    for label in labels:
        wall = statistics.median(walls[label])
        overhead = (args.jobs * wall - work) / len(names)
        print(f"{label:<34} {wall:9.1f} {base / wall:8.2f}x {overhead:27.2f}")


if __name__ == "__main__":
    main()
