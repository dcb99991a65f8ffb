"""How fast the simulated crank motor runs, against a straightforward scipy baseline.

Prints, measured in this one run on this machine:
- the real-time factor of a 10 s running test (47 kHz output, all true states kept),
  warm (median of repeats), first call in a fresh process (numba cache present),
  and cold (numba cache empty: compile from scratch);
- the same for ``solve_ivp`` with a Python right-hand side (RK45, rtol 1e-9), the baseline;
- how far the fast path is from that baseline: RMS speed difference over the run
  (relative to the mean speed), optocoupler switching instants, valve states;
- the cold-start cost of one ``pamrig`` process.

    python benchmarks/sim_speed.py [--repeats 7] [--duration 10]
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

import numpy as np

from sim_backend.motor import simulate
from sim_backend.reference import simulate_reference
from bench_args import Parser, count, positive  # benchmarks/, beside this script

RATE = 47_000.0
CASE = dict(supply_pressure_bar=7, spindle_pct=86, beta_deg=48, on_s=0.2)  # p7a15sp86


def run_fast(duration: float, derived: bool = True):
    return simulate("running", off_s=0.7 * duration, duration_s=duration, derived=derived, **CASE)


FIRST_CALL = """
import time, sys
t0 = time.perf_counter()
from sim_backend.motor import simulate
t1 = time.perf_counter()
simulate("running", supply_pressure_bar=7, spindle_pct=86, beta_deg=48, on_s=0.2, off_s={off},
         duration_s={dur})
t2 = time.perf_counter()
print(t1 - t0, t2 - t1)
"""


def first_call(duration: float, cache_dir: str | None) -> tuple[float, float]:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    code = FIRST_CALL.format(off=0.7 * duration, dur=duration)
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    imp, call = (float(x) for x in out.stdout.split())
    return imp, call


def process_cost(args: list[str], repeats: int) -> float:
    exe = shutil.which("pamrig", path=str(Path(sys.executable).parent)) or "pamrig"
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([exe, *args], capture_output=True, check=True)
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def speed_agreement(fast_rpm, ref_rpm) -> tuple[float, float, float]:
    """How closely a fast path's speed follows the reference's: (RMS difference, the reference's
    mean |speed|, largest difference) [rpm]."""
    d = np.asarray(fast_rpm) - np.asarray(ref_rpm)
    return float(np.sqrt(np.mean(d**2))), float(np.mean(np.abs(ref_rpm))), float(np.abs(d).max())


def phases(fast, ref, dur: float) -> None:
    """Where the two part: the speed's RMS difference per phase, and the run-out's figures as
    ``pamrig analyze`` takes them (a time shift near a stall grows into a large speed difference
    while the ring-down is the same)."""
    from pamrig.analysis import runout

    t = np.arange(len(ref.speed_rpm)) / RATE
    on, off = CASE["on_s"], 0.7 * dur
    for label, a, b in (("start to switch-off", on, off), ("run-out", off, dur)):
        k = (t >= a) & (t < b)
        rms, _mean, largest = speed_agreement(fast.speed_rpm[k], ref.speed_rpm[k])
        print(f"  {label}: RMS speed difference {rms:.3f} rpm, largest {largest:.3f} rpm")
    fr, rr = (runout(t, x.speed_rpm, off, RATE) for x in (fast, ref))
    if fr.damping_ratio is not None and rr.damping_ratio is not None:
        print(f"  run-out: D {fr.damping_ratio:.5f} / {rr.damping_ratio:.5f}, f {fr.frequency_hz:.4f} / "
              f"{rr.frequency_hz:.4f} Hz (fast / baseline); its first peak {1e3 * (fr.peak_times_s[0] - rr.peak_times_s[0]):+.2f} ms apart")


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=count, default=7)
    ap.add_argument("--duration", type=positive, default=10.0, help="rig time of the running test [s]")
    a = ap.parse_args()
    dur = a.duration
    print(f"simulated running test p7a15sp86: {dur:g} s of rig time, {RATE:.0f} S/s, "
          f"supply on at {CASE['on_s']} s, off at {0.7 * dur:g} s")

    run_fast(0.05)  # compile / load the cache in this process
    warm_states, warm_all = [], []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        run_fast(dur, derived=False)
        warm_states.append(time.perf_counter() - t0)
        t0 = time.perf_counter()
        fast = run_fast(dur, derived=True)
        warm_all.append(time.perf_counter() - t0)
    ws, wa = statistics.median(warm_states), statistics.median(warm_all)
    print(f"fast path, warm (median of {a.repeats}):")
    print(f"  states (angle, speed, p1, p2, valve, p_L) {ws * 1e3:8.1f} ms   {dur / ws:7.0f}x real time")
    print(f"  + flows and forces (all true states)      {wa * 1e3:8.1f} ms   {dur / wa:7.0f}x real time")

    imp, call = first_call(dur, None)
    print(f"fast path, first call in a new process (numba cache present): import {imp:.2f} s, "
          f"run {call:.3f} s = {dur / call:.0f}x real time")
    with tempfile.TemporaryDirectory() as empty:
        imp_c, call_c = first_call(dur, empty)
    print(f"fast path, cold (empty numba cache, compiles): import {imp_c:.2f} s, run {call_c:.2f} s "
          f"= {dur / call_c:.1f}x real time")

    t0 = time.perf_counter()
    ref = simulate_reference("running", off_s=0.7 * dur, duration_s=dur, **CASE)
    tb = time.perf_counter() - t0
    print(f"baseline solve_ivp (RK45, rtol 1e-9, Python right-hand side): {tb:.2f} s = "
          f"{dur / tb:.1f}x real time")
    print(f"speed-up, warm fast path (all true states) over the baseline: {tb / wa:.0f}x")

    rms, mean_speed, largest = speed_agreement(fast.speed_rpm, ref.speed_rpm)
    print("agreement with the baseline over the whole run:")
    print(f"  RMS speed difference {rms:.3f} rpm = {100 * rms / mean_speed:.4f} % of the mean speed "
          f"({mean_speed:.1f} rpm); largest {largest:.3f} rpm")
    if len(fast.edge_times_s) == len(ref.edge_times_s):
        de = np.abs(fast.edge_times_s - ref.edge_times_s) * RATE
        print(f"  optocoupler edges: {len(de)} in both; switching instants differ by at most "
              f"{de.max():.4f} samples (median {np.median(de):.4f})")
    else:
        print(f"  optocoupler edges: {len(fast.edge_times_s)} fast vs {len(ref.edge_times_s)} baseline")
    print(f"  valve state differs on {int(np.sum(fast.valve != ref.valve))} of {len(fast.valve)} samples")
    print(f"  largest pressure difference {np.abs(fast.p1_pa - ref.p1_pa).max():.1f} Pa")
    phases(fast, ref, dur)

    print(f"one pamrig process (median of {a.repeats}): "
          f"'pamrig --version' {process_cost(['--version'], a.repeats) * 1e3:.0f} ms, "
          f"'pamrig --help' {process_cost(['--help'], a.repeats) * 1e3:.0f} ms")


if __name__ == "__main__":
    main()
