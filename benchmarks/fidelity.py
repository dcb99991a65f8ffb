"""How closely the simulated rig reproduces the lab's measured tables, set against set.

Prints one table: run, figure, measured, the ``report`` set (the published model),
the ``lab`` set (calibrated), each with its relative error, and the mean |relative
error| per set, over the targets in ``sim_backend/data/lab_targets.csv`` (the lab's
vibration, run-out and throttle tables, docs/model.md). Each figure is what
``pamrig analyze`` computes from the simulated twin of the experiment, timed as
``pamrig run`` runs it (``pamrig.twin``, the same path ``pamrig calibrate`` fits on).

Then the behaviour the lab set was *not* fitted to (docs/model.md "What the lab observed"
and the report's first-switch observation), and, with ``--calibrate``, the wall
time of the documented calibration that produces the lab set (``-j 2``) and how far
its result is from the shipped values.

    nice -n 5 python benchmarks/fidelity.py [--calibrate]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ROOT / "sim_backend" / "data" / "lab_targets.csv"
#: the command that produces the shipped lab set (docs/model.md "The lab set"), run from the tree's root
LAB_FREE = ("inertia.attached_kg_m2,losses.viscous_n_m_s_per_rad,losses.coulomb_n_m,muscle.braid_friction_n_per_pa,"
            "muscle.hose_volume_m3,valve.inlet_conductance_m3_per_s_pa,valve.outlet_conductance_m3_per_s_pa,"
            "valve.switching_delay_s,throttle.needle_conductance_max_m3_per_s_pa,throttle.spindle_dead_opening")
CALIBRATION = ["calibrate", "sim_backend/data/lab_targets.csv", "--params", "prior", "-j", "2", "--free", LAB_FREE]
#: what each figure must meet (issue's targets): relative tolerance
TOLERANCE = {"frequency_hz": 0.10, "runout_frequency_hz": 0.10, "damping_ratio": 0.25,
             "runout_damping_ratio": 0.25, "omega0_rpm": 0.15}


def fidelity_table(sets=("report", "lab")):
    from pamrig.calibrate import read_targets
    from pamrig.twin import twin_figures
    from sim_backend.params import load_motor_parameters

    targets = read_targets([TARGETS])
    setups = list(dict.fromkeys(t.setup for t in targets))
    sim = {}
    for name in sets:
        params = load_motor_parameters(name)
        sim[name] = {s: twin_figures(s, params) for s in setups}
    rows = []
    for t in targets:
        rows.append((t.name, t.key, t.measured, *(sim[n][t.setup].get(t.key) for n in sets)))
    return rows


def _rel(v, m):
    return None if v is None else (v - m) / abs(m)


def print_table(rows, sets=("report", "lab")) -> dict:
    head = f"{'run':<14}{'figure':<22}{'measured':>10}" + "".join(f"{n:>12}{'err':>8}" for n in sets) + "  within"
    print(head)
    print("-" * len(head))
    errs = {n: [] for n in sets}
    misses = []
    for name, key, meas, *vals in rows:
        line = f"{name:<14}{key:<22}{meas:>10.4g}"
        for n, v in zip(sets, vals):
            e = _rel(v, meas)
            errs[n].append(1.0 if e is None else abs(e))
            line += f"{'n/a' if v is None else format(v, '.4g'):>12}{'n/a' if e is None else format(e, '+.1%'):>8}"
        e_lab = _rel(vals[-1], meas)
        ok = e_lab is not None and abs(e_lab) <= TOLERANCE[key]
        if not ok:
            misses.append(f"{name} {key}")
        print(line + f"  {'yes' if ok else 'NO'} (+-{TOLERANCE[key]:.0%})")
    print("-" * len(head))
    print(f"{'mean |relative error|':<46}" + "".join(f"{np.mean(errs[n]):>12.1%}{'':>8}" for n in sets)
          + "  (a figure the set cannot produce, n/a, counts as 100 %)")
    print(f"lab set outside its tolerance: {', '.join(misses) if misses else 'none'}")
    return {n: float(np.mean(errs[n])) for n in sets}


def throttle_optimum(rows) -> None:
    speeds = {int(name.split("sp")[1]): vals[-1] for name, key, _m, *vals in rows if key == "omega0_rpm"}
    best = max(speeds, key=lambda k: speeds[k] or -1)
    print(f"steady state against the throttle at p8a05, lab set: optimum at {best} % "
          f"({', '.join(f'{k} %: {v:.0f}' for k, v in sorted(speeds.items()))} rpm; measured optimum 57 %)")


def not_fitted(sets=("report", "lab")) -> None:
    """The lab's observed behaviour (docs/model.md) and the report's first switch, neither fitted to."""
    from pamrig.twin import setup_from_name, twin_figures
    from sim_backend.motor import simulate
    from sim_backend.params import load_motor_parameters

    print("\nnot fitted to (the lab's qualitative findings; the report's observations):")
    for n in sets:
        p = load_motor_parameters(n)
        n016 = [twin_figures(setup_from_name(f"p8a05sp{sp}"), p)["speed_rpm_at_0p16s"] for sp in (57, 71, 86, 100)]
        cyc = {bar: twin_figures(setup_from_name(f"p{bar}a1sp100"), p)["cycles_to_500rpm"] for bar in (5, 6, 7, 8)}
        acc = [twin_figures(setup_from_name(f"p{bar}a1sp100"), p)["speed_rpm_at_0p16s"] for bar in (5, 6, 7, 8)]
        run = simulate("running", parameters=p, supply_pressure_bar=8, spindle_pct=100, beta_deg=32, on_s=0.05,
                       duration_s=0.4, sample_rate_hz=47000.0, derived=False)
        t1 = run.edge_times_s[0] if len(run.edge_times_s) else math.nan
        a1 = math.degrees(np.interp(t1, run.t_s, run.alpha_rad)) if math.isfinite(t1) else math.nan
        rising = all(b > a for a, b in zip(n016, n016[1:]))
        print(f"  {n:>6}: speed 0.16 s after the start at p8a05, 57/71/86/100 %: "
              f"{'/'.join(f'{v:.0f}' for v in n016)} rpm (rises with the opening: {'yes' if rising else 'NO'})")
        print(f"  {'':>6}  speed 0.16 s after the start at p5/6/7/8 a1sp100: {'/'.join(f'{v:.0f}' for v in acc)} rpm "
              f"(rises with the pressure: {'yes' if all(b > a for a, b in zip(acc, acc[1:])) else 'NO'})")
        print(f"  {'':>6}  cycles to 500 rpm at p5/6/7/8 a1sp100: {'/'.join(str(cyc[b]) for b in (5, 6, 7, 8))} "
              f"(lab: a cycle more at 5-6 bar than at 7-8 bar)")
        print(f"  {'':>6}  first switch at p8a1sp100: {t1 - 0.05:.3f} s after the start at alpha {a1:.0f} deg "
              f"(report: 0.155 s at 129.9 deg)")


def calibration() -> None:
    from sim_backend.params import load_motor_parameters
    from sim_backend.params import load_set

    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "lab.toml"
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pamrig", *CALIBRATION, "--out", str(out)], cwd=ROOT,
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        print(f"\nlab calibration: pamrig {' '.join(CALIBRATION[:-2])} --free (the {len(LAB_FREE.split(','))} keys "
              f"of docs/model.md) --out lab.toml")
        print(f"  wall time {wall:.0f} s on this machine (exit {proc.returncode})")
        if proc.returncode not in (0, 1):
            print("  " + (proc.stderr.strip().splitlines() or ["(no message)"])[-1])
            return
        fitted, shipped = load_motor_parameters(out), load_set("lab")
        worst = 0.0
        for key, note in shipped.notes.items():
            if note.startswith("fitted"):
                a, b = shipped.value(key), getattr(fitted, shipped.spec(key).key)
                d = abs(a - b) / max(abs(a), 1e-300)
                worst = max(worst, d)
        print(f"  largest relative difference of a fitted value from the shipped lab set: {worst:.2%}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--calibrate", action="store_true", help="also run the lab calibration and time it")
    args = ap.parse_args()
    t0 = time.perf_counter()
    rows = fidelity_table()
    print_table(rows)
    throttle_optimum(rows)
    not_fitted()
    print(f"\n(table and checks: {time.perf_counter() - t0:.0f} s)")
    if args.calibrate:
        calibration()


if __name__ == "__main__":
    main()
