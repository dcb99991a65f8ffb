"""The steady speed against the pre-shift: where the rig is fastest, and why the model is not.

The lab found the steady-state speed highest "near 57 % throttle opening and beta near 17
degrees" (docs/model.md "What the lab observed on the rig"). The ``lab`` set (or ``--params``)
has the throttle's optimum but gets faster with every step of pre-shift. This script prints,
none of it fitted to:

1. the steady speed (the twin's ``omega0_rpm``, as ``pamrig calibrate`` computes it) at 8 bar
   against the pre-shift a = 0 .. 2.5 at 57 % and 100 %, and against the throttle at a0.5;
2. the muscles' pressures over one steady revolution at p8a05sp57 and p8a05sp100 (how far a
   muscle vents in its half-turn off supply);
3. one what-if per fitted value, no refit: the value halved and doubled (and the valve's
   switching delay at datasheet-like 2 and 5 ms), with the throttle's optimum and the
   pre-shift's beside the set itself, measured in the same run; then pneumatics ten times
   faster, alone and with a viscous loss thirty times the fitted one.

    PYTHONPATH=. nice -n 5 python benchmarks/preshift.py [--params NAME|FILE] [-j N]
"""

from __future__ import annotations

import math
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench_args import Parser, count, motor_parameters

PRESHIFT = ("0", "05", "1", "15", "2", "25")
THROTTLE = (43, 57, 71, 86, 100)
RIG_THROTTLE = (359, 819, 689, 639, 548)   # the lab's table at p8a05 (sim_backend/data/lab_targets.csv)
#: the fitted values of the lab set, by field name, and the switching delays of the what-if
FITTED = ("attached_kg_m2", "viscous_n_m_s_per_rad", "coulomb_n_m", "braid_friction_n_per_pa", "hose_volume_m3",
          "inlet_conductance_m3_per_s_pa", "outlet_conductance_m3_per_s_pa", "switching_delay_s",
          "needle_conductance_max_m3_per_s_pa", "spindle_dead_opening", "crank_phase_error_deg", "line_volume_m3")
DELAYS_S = (0.002, 0.005)
#: pneumatics ten times faster: the inlet, the outlet and the throttle's largest conductance
CONDUCTANCES = ("inlet_conductance_m3_per_s_pa", "outlet_conductance_m3_per_s_pa", "needle_conductance_max_m3_per_s_pa")


def _params(source: str, changes: dict):
    from sim_backend.params import load_motor_parameters
    return load_motor_parameters(source).replace(**changes)


def omega0(job) -> float | None:
    """One steady speed: ``job = (set, changes, name)``."""
    from pamrig.twin import setup_from_name, twin_figures
    source, changes, name = job
    return twin_figures(setup_from_name(name), _params(source, changes))["omega0_rpm"]


def _setting(a: str) -> str:
    return a if len(a) == 1 else f"{a[0]}.{a[1:]}"


def table(pool, source: str, changes: dict) -> dict:
    """omega0 at p8, against the pre-shift at sp57 and sp100 and against the throttle at a0.5."""
    names = ([f"p8a{a}sp57" for a in PRESHIFT] + [f"p8a{a}sp100" for a in PRESHIFT]
             + [f"p8a05sp{sp}" for sp in THROTTLE])
    return dict(zip(names, pool.map(omega0, [(source, changes, n) for n in names])))


def _best(values: dict):
    known = {k: v for k, v in values.items() if v is not None}
    return max(known, key=known.get) if known else None


def optima(speeds: dict) -> tuple[str, str]:
    """(the throttle opening and the pre-shift at sp57 where ``speeds`` is fastest)."""
    throttle = _best({sp: speeds[f"p8a05sp{sp}"] for sp in THROTTLE})
    preshift = _best({a: speeds[f"p8a{a}sp57"] for a in PRESHIFT})
    return f"{throttle} %", "n/a" if preshift is None else f"a{_setting(preshift)}"


def _row(values) -> str:
    return " ".join("  n/a" if v is None else f"{v:5.0f}" for v in values)


def print_speeds(speeds: dict) -> None:
    print(f"{'steady speed at 8 bar [rpm]':<34}" + " ".join(f"{'a' + _setting(a):>5}" for a in PRESHIFT))
    for sp in (57, 100):
        print(f"{f'  against the pre-shift, sp{sp}':<34}" + _row(speeds[f"p8a{a}sp{sp}"] for a in PRESHIFT))
    print(f"{'':<34}" + " ".join(f"{f'sp{sp}':>5}" for sp in THROTTLE))
    print(f"{'  against the throttle, a0.5':<34}" + _row(speeds[f"p8a05sp{sp}"] for sp in THROTTLE))
    print(f"{'  the rig (the lab table)':<34}" + _row(RIG_THROTTLE))
    throttle, preshift = optima(speeds)
    print(f"fastest: throttle {throttle} (rig 57 %), pre-shift {preshift} at sp57 (rig near a0.5, beta 16-17 deg)")


def print_venting(source: str) -> None:
    """How far the muscles vent: their pressures over one steady revolution."""
    from sim_backend.motor import simulate
    params = _params(source, {})
    print("\nmuscle pressures over one steady revolution, 2-3 s after the start [bar, relative]")
    for sp in (57, 100):
        run = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=sp, beta_deg=16.0,
                       on_s=0.0, duration_s=3.0, sample_rate_hz=20000, derived=False)
        turns = run.alpha_rad / (2 * math.pi)
        last = (turns >= math.floor(turns[-1]) - 1) & (turns < math.floor(turns[-1]))
        p1 = (run.p1_pa[last] - params.ambient_pa) / 1e5
        p2 = (run.p2_pa[last] - params.ambient_pa) / 1e5
        print(f"  p8a05sp{sp}: muscle 1 {p1.min():.1f} .. {p1.max():.1f}, muscle 2 {p2.min():.1f} .. {p2.max():.1f} "
              f"(supply 8.0; {np.mean(run.omega_rad_s[last]) * 30 / math.pi:.0f} rpm)")


def what_ifs(pool, source: str) -> None:
    base = _params(source, {})
    variants = [("the set itself", {})]
    variants += [(f"{k} x{f:g}", {k: getattr(base, k) * f}) for k in FITTED for f in (0.5, 2.0)]
    variants += [(f"switching_delay_s = {d * 1e3:g} ms", {"switching_delay_s": d}) for d in DELAYS_S]
    fast = {k: getattr(base, k) * 10 for k in CONDUCTANCES}
    variants += [("conductances x10", fast),
                 ("conductances x10, viscous x30", {**fast, "viscous_n_m_s_per_rad": base.viscous_n_m_s_per_rad * 30})]
    print("\nwhat-ifs, no refit (omega0 at 8 bar, rpm)")
    print(f"{'':<46}{'sp43':>5} {'sp57':>5} {'sp71':>5} {'sp100':>5} | {'a0':>5} {'a1':>5} {'a1.5':>5}"
          f"   fastest: throttle, pre-shift")
    for label, changes in variants:
        s = table(pool, source, changes)
        throttle, preshift = optima(s)
        print(f"{label:<46}" + _row(s[f"p8a05sp{sp}"] for sp in (43, 57, 71, 100)) + " | "
              + _row(s[f"p8a{a}sp57"] for a in ("0", "1", "15")) + f"   {throttle:>5}, {preshift}", flush=True)
    from pamrig.twin import TACHO_RANGE_V
    print(f"({TACHO_RANGE_V * base.rpm_per_volt:.0f} rpm is the tacho's full scale, {TACHO_RANGE_V:g} V x "
          f"{base.rpm_per_volt:g} rpm/V: a faster shaft reads as that, and its optimum is not one)")


def main(argv=None) -> None:
    ap = Parser(prog="preshift.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="lab", help="a shipped set's name or a TOML file (default: lab)")
    ap.add_argument("-j", "--jobs", type=count, default=2, help="simulations at a time (default 2)")
    args = ap.parse_args(argv)
    motor_parameters(args.params, ap.prog)   # a set that does not load is one line, before the pool starts
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        print(f"set: {args.params}\n")
        print_speeds(table(pool, args.params, {}))
        print_venting(args.params)
        what_ifs(pool, args.params)
    print(f"\n({time.perf_counter() - t0:.0f} s with -j {args.jobs})")


if __name__ == "__main__":
    main()
