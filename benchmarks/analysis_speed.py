"""Analyzing a long recording: a 10-minute running test at 47 kS/s.

Writes the recording once (the simulated plant, the tacho with noise and 14-bit
quantisation, a run file without /sim), then analyzes it in a fresh process and
prints the wall time and the memory the analysis took (peak resident memory less
what the process held after its imports), against the size of the signal.

    python benchmarks/analysis_speed.py [--minutes 10] [--repeats 3]
"""

from __future__ import annotations

import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from bench_args import Parser, count, positive  # benchmarks/, beside this script

RATE = 47000

CHILD = """
import resource, sys, time
def rss():
    for line in open('/proc/self/status'):
        if line.startswith('VmRSS'):
            return int(line.split()[1]) / 1024
from pamrig.analyze import analyze_path
import pamrig.analysis, scipy.signal, h5py
base = rss()
t0 = time.perf_counter()
fa = analyze_path(sys.argv[1])
dt = time.perf_counter() - t0
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(dt, base, peak, fa.metrics['omega0_rpm'], fa.metrics['ripple_rpm'], fa.metrics['runout_theta'])
"""


def write_recording(path: Path, minutes: float) -> int:
    from pamrig.runfile import RunWriter, SignalSpec
    from sim_backend.backend import quantise
    from sim_backend.motor import RAD_S_TO_RPM, MotorPlant, MotorSettings

    total = int(minutes * 60 * RATE)
    t_on, t_off = 0.2, minutes * 60 - 5.0
    plant = MotorPlant("default", MotorSettings(supply_pressure_bar=7, spindle_pct=86, beta_deg=48))
    rng = np.random.default_rng(0)
    w = RunWriter(path, name="p7a15sp86v1", protocol="running", rig="motor", backend="sim",
                  parameters={"pressure_bar": 7}, config={},
                  signals=[SignalSpec("tacho_v", "V", RATE, attrs=(("rpm_per_volt", 713.0),))])
    w.append_event(0.0, "phase", "rest")
    block = RATE // 10
    done = 0
    while done < total:
        n = min(block, total - done)
        t = done / RATE
        if abs(t - t_on) < 0.5 / RATE * block and not plant.optocoupler_supply and t < t_off:
            plant.set_optocoupler_supply(True)
            w.append_event(t, "start", "optocoupler supply on")
        if t >= t_off and plant.optocoupler_supply:
            plant.set_optocoupler_supply(False)
            w.append_event(t, "switch_off", "optocoupler supply off")
            w.append_event(t, "phase", "run-out")
        if abs(t - 3.0) < 0.5 / RATE * block:
            w.append_event(t, "phase", "steady")
        s = plant.advance(n)
        v = s[:, 1] * RAD_S_TO_RPM / 713.0 + 0.0015 + rng.normal(0, 0.002, n)
        w.append_block(quantise(v, 5.0)[None, :])
        done += n
    w.close("complete")
    return total


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=positive, default=10.0)
    ap.add_argument("--repeats", type=count, default=3)
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "p7a15sp86v1.h5"
        n = write_recording(path, a.minutes)
        size_mib = n * 4 / 2**20
        print(f"recording: {a.minutes:g} min at {RATE} S/s = {n} samples, float32 signal {size_mib:.0f} MiB, "
              f"file {path.stat().st_size / 2**20:.0f} MiB")
        runs = []
        for _ in range(a.repeats):
            out = subprocess.run([sys.executable, "-c", CHILD, str(path)], capture_output=True, text=True, check=True)
            runs.append([float(x) if x != "None" else float("nan") for x in out.stdout.split()])
    dt = statistics.median(r[0] for r in runs)
    used = statistics.median(r[2] - r[1] for r in runs)
    last = runs[-1]
    print(f"pamrig analysis of the whole file (fresh process, median of {a.repeats}): {dt:.2f} s wall")
    print(f"  memory: {used:.0f} MiB above the {last[1]:.0f} MiB after imports (peak {last[2]:.0f} MiB) "
          f"= {used / size_mib:.2f}x the signal's size")
    print(f"  figures: omega0 {last[3]:.1f} rpm, ripple {last[4]:.1f} rpm, run-out theta {last[5]:.3f}")


if __name__ == "__main__":
    main()
