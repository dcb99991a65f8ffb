"""Streaming a run to disk: paced logging at 47 kS/s, and a lockstep run end to end.

Paced: ``pamrig run p7a15sp86 --realtime`` for about ``--seconds`` of rig time as a real
process; every second it reads the process's CPU time and resident memory from
/proc. At the end it compares the samples the stream acquired (the ``end`` event)
and the samples expected from the wall clock with those written to the file.

Lockstep: the wall time of ``pamrig run p8a05sp100`` for a 10 s test (median of repeats).

    python benchmarks/run_logging.py [--seconds 60] [--repeats 5]
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pamrig.runfile import RunFile
from bench_args import Parser, count, positive  # benchmarks/, beside this script

RATE = 47000
TICK = os.sysconf("SC_CLK_TCK")
EXE = shutil.which("pamrig", path=str(Path(sys.executable).parent)) or "pamrig"


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def rss_mib(pid: int, key: str = "VmRSS") -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(key + ":"):
            return int(line.split()[1]) / 1024
    return float("nan")


def paced(seconds: float) -> None:
    steady = max(1.0, seconds - 0.2 - 1.5 - 3.0)
    with tempfile.TemporaryDirectory() as tmp:
        args = [EXE, "run", "p7a15sp86", "--realtime", "--seed", "1", "--steady-s", f"{steady:g}",
                "--runout-s", "3"]
        proc = subprocess.Popen(args, cwd=tmp, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        path = Path(tmp) / "runs" / "p7a15sp86v1.h5"
        samples = []   # (wall, cpu, rss)
        t0 = time.monotonic()
        stream_start = None
        while proc.poll() is None:
            try:
                samples.append((time.monotonic() - t0, cpu_s(proc.pid), rss_mib(proc.pid)))
                peak = rss_mib(proc.pid, "VmHWM")
            except (FileNotFoundError, ProcessLookupError):
                break
            if stream_start is None and path.exists():
                stream_start = time.monotonic() - t0
            time.sleep(1.0)
        proc.communicate()
        with RunFile(path) as r:
            written = r.n_samples()
            sim_written = len(r.sim("speed_rad_s"))
            end = [e for e in r.events if e.kind == "end"]
            acquired = int(end[0].detail.split()[0]) if end else None
            status = r.status
    wall, cpu, rss = zip(*samples)
    # CPU share while streaming: from the first sample after start-up to the last
    i0 = next(i for i, w in enumerate(wall) if stream_start is not None and w >= stream_start + 2)
    share = (cpu[-1] - cpu[i0]) / (wall[-1] - wall[i0])
    print(f"paced run p7a15sp86, {written / RATE:.1f} s of rig time at {RATE} S/s, status {status}")
    print(f"  samples acquired by the stream {acquired}, written {written} (tacho) and {sim_written} (sim): "
          f"{'equal' if acquired == written == sim_written else 'DIFFERENT'}; lost {acquired - written if acquired else 'n/a'}")
    print(f"  CPU share of one core while streaming: {100 * share:.1f} % (mean over {wall[-1] - wall[i0]:.0f} s)")
    steps = [f"{w:.0f}s:{m:.0f}" for w, m in list(zip(wall, rss))[::max(1, len(wall) // 8)]]
    print(f"  resident memory over time [MiB]: {' '.join(steps)}; peak {peak:.0f} MiB")
    def at(frac: float) -> float:
        return next(m for w, m in zip(wall, rss) if w >= frac * wall[-1])
    print(f"  memory growth while streaming, from 25 % to 90 % of the run: {at(0.9) - at(0.25):+.1f} MiB "
          f"(the peak includes the figures computed after the run)")

def lockstep(repeats: int) -> None:
    times, rig_s = [], None
    for k in range(repeats + 1):
        with tempfile.TemporaryDirectory() as tmp:
            t0 = time.perf_counter()
            subprocess.run([EXE, "run", "p8a05sp100", "--seed", "1", "--steady-s", "5", "--runout-s", "3"],
                           cwd=tmp, check=True, capture_output=True)
            dt = time.perf_counter() - t0
            with RunFile(Path(tmp) / "runs" / "p8a05sp100v1.h5") as r:
                rig_s = r.n_samples() / RATE
        if k:  # the first run may fill numba's cache
            times.append(dt)
    med = statistics.median(times)
    print(f"lockstep 'pamrig run p8a05sp100' ({rig_s:.1f} s of rig time, whole process): median {med:.2f} s "
          f"of {repeats} (min {min(times):.2f}, max {max(times):.2f}) = {rig_s / med:.1f}x real time")


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=positive, default=60.0)
    ap.add_argument("--repeats", type=count, default=5)
    a = ap.parse_args()
    lockstep(a.repeats)
    paced(a.seconds)


if __name__ == "__main__":
    main()
