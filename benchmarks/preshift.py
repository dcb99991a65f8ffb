"""The steady speed against the pre-shift: where the rig is fastest, and why the model is not.

The lab found the steady-state speed highest "near 57 % throttle opening and beta near 17
degrees" (docs/model.md "What the lab observed on the rig"). The ``lab`` set (or ``--params``)
has the throttle's optimum but gets faster with every step of pre-shift. This script prints,
none of it fitted to:

1. the steady speed (the twin's ``omega0_rpm``, as ``pamrig calibrate`` computes it) at 8 bar
   against the pre-shift a = 0 .. 2.5 at 57 % and 100 %, and against the throttle at a0.5;
   then the fastest pre-shift at every pressure (5-8 bar) and opening (43-100 %);
2. the muscles' pressures over one steady revolution at p8a05sp57 and p8a05sp100 (how far a
   muscle vents in its half-turn off supply), with the set's outlet and with one ten times wider;
3. one what-if per fitted value, no refit: the value halved and doubled (and the valve's
   switching delay at datasheet-like 2 and 5 ms), with the throttle's optimum and the
   pre-shift's beside the set itself, measured in the same run; then pneumatics ten times
   faster (every conductance of the air's path: the regulator, the inlet, the throttle's
   needle, the outlet), alone and with a viscous loss thirty times the fitted one;
4. with ``--scan``, the fastest opening and pre-shift over a grid of the needle (x0.5 .. x8),
   the inlet (x1, x4), the outlet (x0.5 .. x10) and the switching delay (x1 .. x30): 150 sets,
   about 160 s with -j 2 on a 2-core machine.

A speed that is still rising when the twin's steady window is taken (a2 and a2.5 at 8 bar and
57 %) is given as the window measures it.

    PYTHONPATH=. nice -n 5 python benchmarks/preshift.py [--params NAME|FILE] [-j N] [--scan]
"""

from __future__ import annotations

import itertools
import math
import time
from concurrent.futures import ProcessPoolExecutor

import numpy as np

from bench_args import Parser, count, motor_parameters
from fidelity import PRESHIFT_SETTINGS as PRESHIFT, TARGETS  # benchmarks/, beside this script

THROTTLE = (43, 57, 71, 86, 100)
#: the fitted values of the lab set, by field name, and the switching delays of the what-if
FITTED = ("attached_kg_m2", "viscous_n_m_s_per_rad", "coulomb_n_m", "braid_friction_n_per_pa", "hose_volume_m3",
          "inlet_conductance_m3_per_s_pa", "outlet_conductance_m3_per_s_pa", "switching_delay_s",
          "needle_conductance_max_m3_per_s_pa", "spindle_dead_opening", "crank_phase_error_deg", "line_volume_m3")
DELAYS_S = (0.002, 0.005)
#: pneumatics ten times faster: every conductance on the air's path, supply to muscle to ambient
CONDUCTANCES = ("regulator_conductance_m3_per_s_pa", "inlet_conductance_m3_per_s_pa",
                "needle_conductance_max_m3_per_s_pa", "outlet_conductance_m3_per_s_pa")
#: the scan's factors: the needle, the inlet, the outlet, the switching delay
SCAN = ((0.5, 1, 2, 4, 8), (1, 4), (0.5, 1, 2, 5, 10), (1, 10, 30))


def rig_throttle() -> list[float]:
    """The lab's steady speeds against the throttle at p8a05 (the ``lab`` set's targets file)."""
    from pamrig.calibrate import read_targets
    speeds = {t.name: t.measured for t in read_targets([TARGETS]) if t.key == "omega0_rpm"}
    return [speeds[f"p8a05sp{sp}"] for sp in THROTTLE]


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


#: the tacho's full scale with the set's ``rpm_per_volt`` (main() sets it): a faster shaft reads as this
FULL_SCALE = {"rpm": math.inf}


def full_scale_rpm(source: str) -> float:
    from pamrig.twin import TACHO_RANGE_V
    return TACHO_RANGE_V * _params(source, {}).rpm_per_volt


def _best(values: dict) -> str | None:
    """The key of the largest value; marked ``(n/a beside)`` when some values are missing, and
    none when the largest is the tacho's full scale (no optimum: the shaft is faster than it reads)."""
    known = {k: v for k, v in values.items() if v is not None}
    if not known:
        return None
    best = max(known, key=known.get)
    if known[best] >= 0.999 * FULL_SCALE["rpm"]:
        return "none (full scale)"
    return f"{best}{'' if len(known) == len(values) else ' (n/a beside)'}"


def optima(speeds: dict) -> tuple[str, str]:
    """(the throttle opening and the pre-shift at sp57 where ``speeds`` is fastest)."""
    throttle = _best({f"{sp} %": speeds[f"p8a05sp{sp}"] for sp in THROTTLE})
    preshift = _best({f"a{_setting(a)}": speeds[f"p8a{a}sp57"] for a in PRESHIFT})
    return throttle or "n/a", preshift or "n/a"


def _row(values) -> str:
    return " ".join("  n/a" if v is None else f"{v:5.0f}" for v in values)


def print_speeds(speeds: dict) -> None:
    print(f"{'steady speed at 8 bar [rpm]':<34}" + " ".join(f"{'a' + _setting(a):>5}" for a in PRESHIFT))
    for sp in (57, 100):
        print(f"{f'  against the pre-shift, sp{sp}':<34}" + _row(speeds[f"p8a{a}sp{sp}"] for a in PRESHIFT))
    print(f"{'':<34}" + " ".join(f"{f'sp{sp}':>5}" for sp in THROTTLE))
    print(f"{'  against the throttle, a0.5':<34}" + _row(speeds[f"p8a05sp{sp}"] for sp in THROTTLE))
    print(f"{'  the rig (the lab table)':<34}" + _row(rig_throttle()))
    throttle, preshift = optima(speeds)
    print(f"fastest: throttle {throttle} (rig 57 %), pre-shift {preshift} at sp57 (rig near a0.5, beta 16-17 deg)")


def print_grid(pool, source: str) -> None:
    """The fastest pre-shift at every pressure and opening the lab used."""
    settings = list(itertools.product((5, 6, 7, 8), THROTTLE))
    names = [f"p{bar}a{a}sp{sp}" for bar, sp in settings for a in PRESHIFT]
    speeds = dict(zip(names, pool.map(omega0, [(source, {}, n) for n in names])))
    print(f"\nfastest pre-shift at{'':<26}" + " ".join(f"{f'sp{sp}':>12}" for sp in THROTTLE))
    for bar in (5, 6, 7, 8):
        best = [_best({f"a{_setting(a)}": speeds[f"p{bar}a{a}sp{sp}"] for a in PRESHIFT}) for sp in THROTTLE]
        print(f"{f'  {bar} bar':<46}" + " ".join(f"{b or 'n/a':>12}" for b in best))


def print_venting(source: str) -> None:
    """How far the muscles vent: their pressures over one steady revolution, with the set's outlet
    and with one ten times wider (which vents them, and still leaves the model fastest at a2.5)."""
    from sim_backend.motor import simulate
    base = _params(source, {})
    print("\nmuscle pressures over the last whole revolution before 3 s after the start [bar, relative]")
    for label, factor in (("", 1.0), (", outlet x10", 10.0)):
        params = base.replace(outlet_conductance_m3_per_s_pa=base.outlet_conductance_m3_per_s_pa * factor)
        for sp in (57, 100):
            run = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=sp, beta_deg=16.0,
                           on_s=0.0, duration_s=3.0, sample_rate_hz=20000, derived=False)
            turns = run.alpha_rad / (2 * math.pi)
            last = (turns >= math.floor(turns[-1]) - 1) & (turns < math.floor(turns[-1]))
            p1 = (run.p1_pa[last] - params.ambient_pa) / 1e5
            p2 = (run.p2_pa[last] - params.ambient_pa) / 1e5
            print(f"  p8a05sp{sp}{label}: muscle 1 {p1.min():.1f} .. {p1.max():.1f}, muscle 2 {p2.min():.1f} .. "
                  f"{p2.max():.1f} (supply 8.0; {np.mean(run.omega_rad_s[last]) * 30 / math.pi:.0f} rpm)")


def what_ifs(pool, source: str) -> None:
    base = _params(source, {})
    variants = [("the set itself", {})]
    variants += [(f"{k} x{f:g}", {k: getattr(base, k) * f}) for k in FITTED for f in (0.5, 2.0)]
    variants += [(f"switching_delay_s = {d * 1e3:g} ms", {"switching_delay_s": d}) for d in DELAYS_S]
    fast = {k: getattr(base, k) * 10 for k in CONDUCTANCES}
    variants += [("conductances x10", fast),
                 ("conductances x10, viscous x30", {**fast, "viscous_n_m_s_per_rad": base.viscous_n_m_s_per_rad * 30})]
    print("\nwhat-ifs, no refit (omega0 at 8 bar, rpm: against the throttle at a0.5 | the pre-shift at sp57)")
    print(f"{'':<46}" + " ".join(f"{f'sp{sp}':>5}" for sp in THROTTLE) + " | "
          + " ".join(f"{'a' + _setting(a):>5}" for a in PRESHIFT) + "   fastest: throttle, pre-shift")
    for label, changes in variants:
        print_what_if(label, table(pool, source, changes))
    print(f"({FULL_SCALE['rpm']:.0f} rpm is the tacho's full scale: a faster shaft reads as that)")


def print_what_if(label: str, s: dict) -> None:
    throttle, preshift = optima(s)
    print(f"{label:<46}" + _row(s[f"p8a05sp{sp}"] for sp in THROTTLE) + " | "
          + _row(s[f"p8a{a}sp57"] for a in PRESHIFT) + f"   {throttle}, {preshift}", flush=True)


def scan(pool, source: str) -> None:
    base = _params(source, {})
    keys = ("needle_conductance_max_m3_per_s_pa", "inlet_conductance_m3_per_s_pa",
            "outlet_conductance_m3_per_s_pa", "switching_delay_s")
    print(f"\nscan: {np.prod([len(f) for f in SCAN])} sets (needle, inlet, outlet, delay)")
    for factors in itertools.product(*SCAN):
        label = " ".join(f"{k.split('_')[0]} x{f:g}" for k, f in zip(keys, factors))
        print_what_if(label, table(pool, source, {k: getattr(base, k) * f for k, f in zip(keys, factors)}))


def main(argv=None) -> None:
    ap = Parser(prog="preshift.py", description=__doc__.split("\n\n")[0])
    ap.add_argument("--params", default="lab", help="a shipped set's name or a TOML file (default: lab)")
    ap.add_argument("-j", "--jobs", type=count, default=2, help="simulations at a time (default 2)")
    ap.add_argument("--scan", action="store_true", help="also the 150-set scan of the conductances and the delay")
    args = ap.parse_args(argv)
    motor_parameters(args.params, ap.prog)   # a set that does not load is one line, before the pool starts
    FULL_SCALE["rpm"] = full_scale_rpm(args.params)
    t0 = time.perf_counter()
    with ProcessPoolExecutor(args.jobs) as pool:
        print(f"set: {args.params}\n")
        print_speeds(table(pool, args.params, {}))
        print_grid(pool, args.params)
        print_venting(args.params)
        what_ifs(pool, args.params)
        if args.scan:
            scan(pool, args.params)
    print(f"\n({time.perf_counter() - t0:.0f} s with -j {args.jobs})")


if __name__ == "__main__":
    main()
