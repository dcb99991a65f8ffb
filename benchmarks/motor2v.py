"""The simulated two-valve motor (motor-2v) against the 5/2 motor and against its scipy reference.

Prints, measured in this one run on this machine:
- the warm speed of a running test on both plants (median of repeats; the 5/2 motor is the baseline);
- the two-valve fast path against ``simulate_reference_2v`` (RK45, rtol 1e-9): speed, pressures,
  valve edges, and its speed-up over that baseline;
- the half-disc's windows on motor-2v against the 5/2 motor: the mean speed and the air drawn
  per revolution (normal litres, DIN 1343) over one steady window, at a few settings.

    python benchmarks/motor2v.py [--repeats 5] [--duration 10]
"""

from __future__ import annotations

import statistics
import time

import numpy as np

from drivers.rigs.motor2v import Commutation
from pamrig.analysis.air import air_per_revolution
from sim_backend.motor import simulate
from sim_backend.motor2v import simulate_2v
from sim_backend.reference import simulate_reference_2v
from sim_speed import speed_agreement   # benchmarks/, run as a script from the tree's root
from bench_args import Parser, count, positive  # benchmarks/, beside this script

RATE = 47_000.0
#: windows no half-disc gives: muscle 1's overlaps muscle 2's by 20 deg, a 30 deg gap after muscle 2's
ODD = Commutation(on_1_deg=150.0, off_1_deg=340.0, on_2_deg=320.0, off_2_deg=120.0)
SETTINGS = ((7, 1.5, 86), (5, 1.5, 86), (7, 0.5, 57), (8, 2.0, 100))


def _median_s(fn, repeats: int) -> float:
    fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def speeds(duration: float, repeats: int) -> None:
    case = dict(supply_pressure_bar=7, spindle_pct=86, on_s=0.2, off_s=0.7 * duration, duration_s=duration)
    five = _median_s(lambda: simulate("running", beta_deg=48, **case), repeats)
    two = _median_s(lambda: simulate_2v(Commutation.half_disc(48), **case), repeats)
    print(f"running test p7a15sp86, {duration:g} s of rig time, all true states (median of {repeats}):")
    print(f"  5/2 motor (baseline)   {five * 1e3:8.1f} ms  {duration / five:6.0f}x real time")
    print(f"  motor-2v               {two * 1e3:8.1f} ms  {duration / two:6.0f}x real time  "
          f"({two / five:.2f}x the baseline's time)")


def agreement() -> None:
    kw = dict(supply_pressure_bar=7, spindle_pct=86, on_s=0.05, off_s=1.5, duration_s=2.0)
    t0 = time.perf_counter()
    fast = simulate_2v(ODD, **kw)
    tf = time.perf_counter() - t0
    t0 = time.perf_counter()
    ref = simulate_reference_2v(ODD, **kw)
    tr = time.perf_counter() - t0
    rms, mean, largest = speed_agreement(fast.speed_rpm, ref.speed_rpm)
    print("motor-2v fast path against solve_ivp (windows 150-340 / 320-120 deg, 2 s, commutation 0.05-1.5 s):")
    print(f"  RMS speed difference {rms:.4f} rpm = {100 * rms / mean:.5f} % of the mean ({mean:.1f} rpm); "
          f"largest {largest:.4f} rpm")
    print(f"  pressures: largest difference p1 {np.abs(fast.p1_pa - ref.p1_pa).max():.0f} Pa, "
          f"p2 {np.abs(fast.p2_pa - ref.p2_pa).max():.0f} Pa")
    same = len(fast.edges) == len(ref.edges) and np.array_equal(fast.edges[:, 1:], ref.edges[:, 1:])
    if same:
        de = np.abs(fast.edges[:, 0] - ref.edges[:, 0]) * RATE
        print(f"  coil edges: {len(de)} in both, same valves at the same counts; instants differ by at most "
              f"{de.max():.4f} samples")
    else:
        print(f"  coil edges differ: {len(fast.edges)} fast, {len(ref.edges)} reference")
    print(f"  time: fast {tf:.3f} s (first call in this process), solve_ivp {tr:.2f} s")


def air_table() -> None:
    print("half-disc windows on motor-2v against the 5/2 motor, window 2.5-4.5 s (supply on at 0.2 s):")
    print(f"  {'run':14s} {'5/2 rpm':>8s} {'2v rpm':>8s} {'5/2 NL/rev':>10s} {'2v NL/rev':>10s}")
    a, b = int(2.5 * RATE), int(4.5 * RATE)
    for p, setting, sp in SETTINGS:
        beta = setting * 32.0
        r5 = simulate("running", supply_pressure_bar=p, spindle_pct=sp, beta_deg=beta, on_s=0.2, duration_s=4.5)
        m5 = np.where(r5.valve < 0.5, r5.mdot1_kg_s, r5.mdot2_kg_s)
        r2 = simulate_2v(Commutation.half_disc(beta), supply_pressure_bar=p, spindle_pct=sp, on_s=0.2,
                         duration_s=4.5)
        air5 = air_per_revolution(m5[a:b], r5.alpha_rad[a:b], RATE).air_per_rev_nl
        air2 = air_per_revolution(r2.mdot_supply_kg_s[a:b], r2.alpha_rad[a:b], RATE).air_per_rev_nl
        name = f"p{p}a{str(setting).replace('.', '')}sp{sp}"
        print(f"  {name:14s} {np.mean(r5.speed_rpm[a:b]):8.1f} {np.mean(r2.speed_rpm[a:b]):8.1f} "
              f"{air5:10.4f} {air2:10.4f}")


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=count, default=5)
    ap.add_argument("--duration", type=positive, default=10.0, help="rig time of the speed comparison [s]")
    a = ap.parse_args()
    speeds(a.duration, a.repeats)
    agreement()
    air_table()


if __name__ == "__main__":
    main()
