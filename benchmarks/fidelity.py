"""How closely the simulated rig reproduces the lab's measured tables, set against set.

Prints one table: run, figure, measured, the ``report`` set (the published model),
the ``lab`` set (calibrated) or the sets of ``--sets``, each with its relative error, whether
the last set is within each tolerance, and the mean |relative error| per set, over the
targets in ``sim_backend/data/lab_targets.csv`` (the lab's vibration, run-out and throttle
tables and the first switch of p8a1sp100v1, docs/model.md). Each figure is what
``pamrig analyze`` computes from the simulated twin of the experiment, timed as
``pamrig run`` runs it (``pamrig.twin``, the same path ``pamrig calibrate`` fits on).

Then a second table: the behaviour no set was fitted to (docs/model.md "What the lab
observed on the rig": the qualitative findings and the report's analysed start), each
with pass/fail for the last set, and, with ``--calibrate``, the wall time of the
documented calibration that produces the lab set (``-j 2``, or each of ``--jobs 2,1``),
with the machine's load average, and how far its result is from the shipped values.
``--sets`` compares other sets (shipped names or .toml files), the last one judged: for
example ``--sets lab,benchmarks/first_stroke_sets/motor_force075.toml``.

    nice -n 5 python benchmarks/fidelity.py [--sets report,lab] [--calibrate [--jobs 2,1]]
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from bench_args import Parser, counts, motor_parameters  # benchmarks/, beside this script

ROOT = Path(__file__).resolve().parents[1]
TARGETS = ROOT / "sim_backend" / "data" / "lab_targets.csv"
#: the command that produces the shipped lab set (docs/model.md "The lab set"), run from the tree's root
LAB_FREE = ("inertia.attached_kg_m2,losses.viscous_n_m_s_per_rad,losses.coulomb_n_m,muscle.braid_friction_n_per_pa,"
            "muscle.hose_volume_m3,valve.inlet_conductance_m3_per_s_pa,valve.outlet_conductance_m3_per_s_pa,"
            "valve.switching_delay_s,throttle.needle_conductance_max_m3_per_s_pa,throttle.spindle_dead_opening,"
            "geometry.crank_phase_error_deg=0.01..20,supply.line_volume_m3")
CALIBRATION = ["calibrate", "sim_backend/data/lab_targets.csv", "--params", "prior", "-j", "2", "--free", LAB_FREE]
#: what each figure must meet (issue's targets): relative tolerance
TOLERANCE = {"frequency_hz": 0.10, "runout_frequency_hz": 0.10, "damping_ratio": 0.25,
             "runout_damping_ratio": 0.25, "omega0_rpm": 0.15, "first_switch_s": 0.10}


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


def label(name: str) -> str:
    """A set's column heading: its name, or a file's stem without ``motor_``."""
    return Path(name).stem.removeprefix("motor_") if name.endswith(".toml") else name


def _rel(v, m):
    return None if v is None else (v - m) / abs(m)


def print_table(rows, sets=("report", "lab")) -> dict:
    w = max(12, 2 + max(len(label(n)) for n in sets))
    head = f"{'run':<14}{'figure':<22}{'measured':>10}" + "".join(f"{label(n):>{w}}{'err':>8}" for n in sets) + "  within"
    print(head)
    print("-" * len(head))
    errs = {n: [] for n in sets}
    misses = []
    for name, key, meas, *vals in rows:
        line = f"{name:<14}{key:<22}{meas:>10.4g}"
        for n, v in zip(sets, vals):
            e = _rel(v, meas)
            errs[n].append(1.0 if e is None else abs(e))
            line += f"{'n/a' if v is None else format(v, '.4g'):>{w}}{'n/a' if e is None else format(e, '+.1%'):>8}"
        e_last = _rel(vals[-1], meas)
        ok = e_last is not None and abs(e_last) <= TOLERANCE[key]
        if not ok:
            misses.append(f"{name} {key}")
        print(line + f"  {'yes' if ok else 'NO'} (+-{TOLERANCE[key]:.0%})")
    print("-" * len(head))
    print(f"{'mean |relative error|':<46}" + "".join(f"{np.mean(errs[n]):>{w}.1%}{'':>8}" for n in sets)
          + "  (a figure the set cannot produce, n/a, counts as 100 %)")
    print(f"{label(sets[-1])} set outside its tolerance: {', '.join(misses) if misses else 'none'}")
    return {n: float(np.mean(errs[n])) for n in sets}


def throttle_optimum(rows, judged: str = "lab") -> None:
    speeds = {int(name.split("sp")[1]): vals[-1] for name, key, _m, *vals in rows if key == "omega0_rpm"}
    best = max(speeds, key=lambda k: speeds[k] or -1)
    print(f"steady state against the throttle at p8a05, {label(judged)} set: optimum at {best} % "
          f"({', '.join(f'{k} %: {v:.0f}' for k, v in sorted(speeds.items()))} rpm; measured optimum 57 %)")


#: the report's analysed example (docs/model.md "What the lab observed on the rig"): the valve first switches
#: at t = 0.155 s after the start, at alpha = 129.9 deg (so the half-disc setting was about a15, beta 48 deg),
#: and the shaft reaches 180 deg, decelerating, at t = 0.1795 s; its pressure and throttle are not given: it is
#: compared here at p8a15sp100 (the report: "about 0.16 s at 8 bar"); tolerance on each time
EXAMPLE_SWITCH_S, EXAMPLE_180_S, SWITCH_TOL = 0.155, 0.1795, 0.10
#: the last 50 deg before 180 deg, between the two times (how fast the first stroke ends): a difference of two
#: readings, so a wider tolerance
STROKE_TOL = 0.25


def _increasing(values) -> bool:
    return all(v is not None for v in values) and all(b > a for a, b in zip(values, values[1:]))


def _slash(values, fmt="{:.0f}") -> str:
    return "/".join("n/a" if v is None else fmt.format(v) for v in values)


def start_run(params, bar=8, spindle_pct=100, beta_deg=32.0):
    """The first 0.6 s after the start (true states, the start at t = 0)."""
    from sim_backend.motor import simulate
    return simulate("running", parameters=params, supply_pressure_bar=bar, spindle_pct=spindle_pct,
                    beta_deg=beta_deg, on_s=0.0, duration_s=0.6, derived=False)


def switch_s(run, k: int) -> float:
    """Time from the start to the ``k``-th optocoupler edge (1: the first switch of the valve)."""
    return float(run.edge_times_s[k - 1]) if len(run.edge_times_s) >= k else math.nan


def time_to_angle_s(run, angle_rad: float) -> float:
    """Time from the start until the shaft has turned ``angle_rad`` from its rest position."""
    reach = np.flatnonzero(run.alpha_rad - run.alpha_rad[0] >= angle_rad)
    return float(run.t_s[reach[0]]) if reach.size else math.nan


def time_to_rpm(run, rpm: float = 500.0) -> float | None:
    """Time from the start until the true speed first reaches ``rpm``."""
    reach = np.flatnonzero(run.speed_rpm >= rpm)
    return float(run.t_s[reach[0]]) if reach.size else None


def _near(value: float, target: float) -> bool:
    return math.isfinite(value) and abs(value / target - 1) <= SWITCH_TOL


#: the pre-shift settings of the check on the steady speed against the pre-shift, and the one nearest
#: the lab's best, "beta near 17 degrees" (a = 0.5: 16 deg), at the throttle's best, 57 %
PRESHIFT_SETTINGS, PRESHIFT_BEST = ("0", "05", "1", "15", "2", "25"), "05"


def preshift_check(fig) -> tuple[str, str, str, bool]:
    """The lab's "the steady-state speed is highest near ... beta near 17 degrees", at 8 bar and 57 %."""
    omega = {a: fig(f"p8a{a}sp57")["omega0_rpm"] for a in PRESHIFT_SETTINGS}
    best = max((a for a in omega if omega[a] is not None), key=lambda a: omega[a], default=None)
    label = "/".join(a if len(a) == 1 else f"{a[0]}.{a[1:]}" for a in PRESHIFT_SETTINGS)
    return (f"omega0 at p8 a{label} sp57 [rpm]", "highest at a0.5 (beta 16 deg)",
            _slash([omega[a] for a in PRESHIFT_SETTINGS]), best == PRESHIFT_BEST)


def qualitative_checks(params) -> list[tuple[str, str, str, bool | None]]:
    """The lab's qualitative findings and the report's analysed example (docs/model.md), none fitted to:
    ``(check, what the rig does, what this set gives, pass)``; pass None: shown, not counted."""
    from pamrig.twin import setup_from_name, twin_figures

    fig = lambda name: twin_figures(setup_from_name(name), params)  # noqa: E731
    throttle = {sp: fig(f"p8a05sp{sp}") for sp in (43, 57, 71, 86, 100)}
    pressure = {bar: fig(f"p{bar}a1sp100") for bar in (5, 6, 7, 8)}
    n016_thr = [throttle[sp]["speed_rpm_at_0p16s"] for sp in (57, 71, 86, 100)]
    n016_bar = [pressure[b]["speed_rpm_at_0p16s"] for b in (5, 6, 7, 8)]
    omega_bar = [pressure[b]["omega0_rpm"] for b in (5, 6, 7, 8)]
    cycles = [pressure[b]["cycles_to_500rpm"] for b in (5, 6, 7, 8)]
    # the lab does not say at which throttle opening; the check is at 100 % (its p8a1sp100v1); the
    # count at its optimum, 57 %, is shown beside it, not counted (it was added after the check)
    cycles57 = [fig(f"p{b}a1sp57")["cycles_to_500rpm"] for b in (5, 6, 7, 8)]
    lam = {sp: throttle[sp]["non_uniformity"] for sp in throttle}
    smoothest = min((sp for sp in lam if lam[sp] is not None), key=lambda sp: lam[sp], default=None)
    start = start_run(params, 8, 100, 48.0)
    t1, t180 = switch_s(start, 1), time_to_angle_s(start, math.pi)
    t500 = [time_to_rpm(start_run(params, 8, sp, 16.0)) for sp in (57, 71, 86, 100)]
    def one_more(c):
        return None not in c and min(c[:2]) >= max(c[2:]) + 1
    return [
        ("n(0.16 s) at p8a05, sp57/71/86/100 [rpm]", "rises with the opening", _slash(n016_thr),
         _increasing(n016_thr)),
        ("time to 500 rpm at p8a05, sp57/71/86/100 [s]", "falls with the opening", _slash(t500, "{:.3f}"),
         all(t is not None for t in t500) and all(b < a for a, b in zip(t500, t500[1:]))),
        ("n(0.16 s) at p5/6/7/8 a1sp100 [rpm]", "rises with the pressure", _slash(n016_bar), _increasing(n016_bar)),
        ("omega0 at p5/6/7/8 a1sp100 [rpm]", "rises with the pressure", _slash(omega_bar), _increasing(omega_bar)),
        ("cycles to 500 rpm at p5/6/7/8 a1sp100", "one more at 5-6 than at 7-8 bar",
         _slash(cycles, "{:.0f}"), one_more(cycles)),
        ("cycles to 500 rpm at p5/6/7/8 a1sp57", "one more at 5-6 than at 7-8 bar",
         _slash(cycles57, "{:.0f}") + (" (as the rig)" if one_more(cycles57) else ""), None),
        ("smoothest (least lambda) at p8a05, sp43..100", "between 57 and 71 %",
         "n/a" if smoothest is None else f"{smoothest} %", smoothest in (57, 71)),
        preshift_check(fig),
        ("example: first switch, at p8a15sp100 [s]", f"{EXAMPLE_SWITCH_S:.3f} (+-{SWITCH_TOL:.0%})",
         f"{t1:.3f}", _near(t1, EXAMPLE_SWITCH_S)),
        ("example: 180 deg reached, at p8a15sp100 [s]", f"{EXAMPLE_180_S:.4f} (+-{SWITCH_TOL:.0%})",
         f"{t180:.4f}", _near(t180, EXAMPLE_180_S)),
        ("example: first switch to 180 deg [ms]", f"{(EXAMPLE_180_S - EXAMPLE_SWITCH_S) * 1e3:.1f} (+-{STROKE_TOL:.0%})",
         f"{(t180 - t1) * 1e3:.1f}", abs((t180 - t1) / (EXAMPLE_180_S - EXAMPLE_SWITCH_S) - 1) <= STROKE_TOL),
    ]


def not_fitted(sets=("report", "lab")) -> dict:
    """The second table: the behaviour no set was fitted to, with pass/fail for the last set."""
    from sim_backend.params import load_motor_parameters

    checks = {n: qualitative_checks(load_motor_parameters(n)) for n in sets}
    w = max(26, 2 + max(len(c[2]) for n in sets for c in checks[n]), 2 + max(len(label(n)) for n in sets))
    head = f"{'not fitted to (the lab, the report)':<46}{'the rig':<34}" + "".join(f"{label(n):<{w}}" for n in sets) + "pass"
    print("\n" + head)
    print("-" * len(head))
    last = checks[sets[-1]]
    for i, (what, rig, _v, ok) in enumerate(last):
        print(f"{what:<46}{rig:<34}" + "".join(f"{checks[n][i][2]:<{w}}" for n in sets)
              + ("info" if ok is None else "yes" if ok else "NO"))
    print("-" * len(head))
    counted = [ok for *_r, ok in last if ok is not None]
    print(f"{label(sets[-1])} set: {sum(counted)} of {len(counted)} qualitative checks pass ('info': shown, not counted)")
    return checks


def _load() -> str:
    """The machine's load average over 1, 5 and 15 minutes (what else was running)."""
    return ", ".join(f"{x:.2f}" for x in os.getloadavg())


def calibration(jobs: int = 2) -> None:
    from sim_backend.params import load_motor_parameters
    from sim_backend.params import load_set

    command = [*CALIBRATION]
    command[command.index("-j") + 1] = str(jobs)
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp) / "lab.toml"
        load_before = _load()
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-m", "pamrig", *command, "--out", str(out)], cwd=ROOT,
                              capture_output=True, text=True)
        wall = time.perf_counter() - t0
        print(f"\nlab calibration: pamrig {' '.join(command[:-2])} --free (the {len(LAB_FREE.split(','))} keys "
              f"of docs/model.md) --out lab.toml")
        print(f"  wall time {wall:.0f} s on this machine with -j {jobs} (exit {proc.returncode}); load average "
              f"{load_before} before, {_load()} after, on {os.cpu_count()} cores")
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
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--calibrate", action="store_true", help="also run the lab calibration and time it")
    ap.add_argument("--jobs", type=counts, default=[2], help="with --calibrate: the -j values to time it with, e.g. 2,1")
    ap.add_argument("--sets", default="report,lab",
                    help="the sets to compare, separated by commas (shipped names or .toml files); the last is judged")
    args = ap.parse_args()
    sets = tuple(n.strip() for n in args.sets.split(","))
    if "" in sets:
        ap.error(f"--sets {args.sets!r}: a set's name is empty (names or .toml files, separated by commas)")
    for name in sets:
        motor_parameters(name, "fidelity")   # a set that does not load: one line, exit 2, before any work
    t0 = time.perf_counter()
    rows = fidelity_table(sets)
    print_table(rows, sets)
    throttle_optimum(rows, sets[-1])
    not_fitted(sets)
    print(f"\n(table and checks: {time.perf_counter() - t0:.0f} s)")
    if args.calibrate:
        for jobs in args.jobs:
            calibration(jobs)


if __name__ == "__main__":
    main()
