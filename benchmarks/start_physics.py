"""What shapes the motor's start in the model, and whether the supply line would change it.

Prints, for the ``lab`` set (or ``--params``):

1. the pressures, flows and forces of both muscles in the first 0.2 s at p8a05sp57 and
   p8a05sp100 (the start at t = 0);
2. the first and second switch after the start at p8a1sp100 and the speed 0.16 s after
   the start, with one parameter changed at a time (compiled plant);
3. a what-if: the model's supply line between the regulator and the throttle (a volume
   ``V_L`` filled by the regulator through a sonic conductance ``C_reg``, docs/model.md)
   with other regulators than the set's, on the compiled plant. It prints the first switch and the steady speed at sp57 and sp100 (no refit of
   the other parameters).

    nice -n 5 python benchmarks/start_physics.py [--params NAME|FILE] [--quick]
"""

from __future__ import annotations

import math
import time

import numpy as np


def first_0p2s(params) -> None:
    from sim_backend.motor import simulate
    print("1. the first 0.2 s at p8a05 (relative pressures; m = mass flow into the muscle)")
    for sp in (57, 100):
        r = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=sp, beta_deg=16,
                     on_s=0.0, duration_s=0.21)
        print(f"  sp{sp}: switches at {', '.join(f'{t:.3f}' for t in r.edge_times_s[:3])} s")
        print(f"  {'t [s]':>7}{'alpha':>8}{'n [rpm]':>9}{'p1 [bar]':>10}{'p2 [bar]':>10}{'m1 [g/s]':>10}"
              f"{'m2 [g/s]':>10}{'F1 [N]':>8}{'F2 [N]':>8}")
        for t in (0.005, 0.01, 0.02, 0.04, 0.06, 0.08, 0.1, 0.12, 0.14, 0.16, 0.2):
            i = int(round(t * r.sample_rate_hz))
            pa = params.ambient_pa
            print(f"  {t:>7.3f}{math.degrees(r.alpha_rad[i]):>8.1f}{r.speed_rpm[i]:>9.0f}"
                  f"{(r.p1_pa[i] - pa) / 1e5:>10.2f}{(r.p2_pa[i] - pa) / 1e5:>10.2f}{r.mdot1_kg_s[i] * 1e3:>10.2f}"
                  f"{r.mdot2_kg_s[i] * 1e3:>10.2f}{r.force1_n[i]:>8.0f}{r.force2_n[i]:>8.0f}")


def sensitivity(params) -> None:
    from sim_backend.motor import simulate
    print("\n2. one change at a time: p8a1sp100 first / second switch [s]; p8a05 n(0.16 s) at sp57 / sp100 [rpm]")
    cases = {"as set": {}}
    for key, factor in (("outlet_conductance_m3_per_s_pa", 0.5), ("outlet_conductance_m3_per_s_pa", 2.0),
                        ("inlet_conductance_m3_per_s_pa", 0.5), ("needle_conductance_max_m3_per_s_pa", 0.5),
                        ("hose_volume_m3", 3.0), ("coulomb_n_m", 3.0), ("switching_delay_s", 5.0)):
        cases[f"{key} x{factor:g}"] = {key: getattr(params, key) * factor}
    for e in (3.0, 1.0, 0.1):
        cases[f"crank_phase_error_deg = {e:g}"] = {"crank_phase_error_deg": e}
    for label, change in cases.items():
        p = params.replace(**change)
        a = simulate("running", parameters=p, supply_pressure_bar=8, spindle_pct=100, beta_deg=32, on_s=0.0,
                     duration_s=0.3, derived=False)
        n = []
        for sp in (57, 100):
            b = simulate("running", parameters=p, supply_pressure_bar=8, spindle_pct=sp, beta_deg=16, on_s=0.0,
                         duration_s=0.2, derived=False)
            n.append(np.interp(0.16, b.t_s, b.speed_rpm))
        e = [f"{t:.3f}" for t in a.edge_times_s[:2]] + ["-", "-"]   # "-": not within the 0.3 s simulated
        print(f"  {label:<46}{e[0]:>7} /{e[1]:>6}{n[0]:>9.0f} /{n[1]:>5.0f}")


def with_supply_line(params, bar: float, spindle_pct: float, beta_deg: float, line_volume_m3: float,
                     regulator_conductance: float, duration_s: float, opening_s: float = 0.0):
    """The compiled plant with the model's supply line (``supply.line_volume_m3`` = ``line_volume_m3``,
    0 for an ideal supply; the regulator's conductance ``regulator_conductance``), started at t = 0:
    ``(edge times, t, speed_rpm, p_line, alpha)`` at 47 kS/s.

    ``opening_s`` > 0: the regulator is shut at rest and opens after the start, its conductance
    ``C_reg (1 - exp(-t / opening_s))``, set every millisecond (no parameter set says this)."""
    from sim_backend import motor as M

    rate = 47000.0
    p = params.replace(line_volume_m3=line_volume_m3, regulator_conductance_m3_per_s_pa=regulator_conductance)
    plant = M.MotorPlant(p, M.MotorSettings(supply_pressure_bar=bar, spindle_pct=spindle_pct, beta_deg=beta_deg),
                         rate)
    full = plant.P[M.C_REG]
    block, blocks = int(rate / 1000), int(round(duration_s * 1000))
    out = np.empty((blocks * block, len(M.STATE_COLUMNS)))
    plant.set_optocoupler_supply(True)
    for k in range(blocks):
        if opening_s > 0:
            plant.P[M.C_REG] = full * (1.0 - math.exp(-(k + 0.5) * 1e-3 / opening_s))
        out[k * block:(k + 1) * block] = plant.advance(block)
    t = np.arange(blocks * block) / rate
    return (np.asarray(plant.edge_times_s), t, out[:, 1] * M.RAD_S_TO_RPM,
            out[:, M.STATE_COLUMNS.index("p_line_pa")], out[:, 0])


def supply_line(params, quick: bool) -> None:
    print("\n3. what-if supply line (V_L, C_reg), no refit: p8a1sp100 first switch [s]; p8a05 n(0.16 s), "
          "steady mean speed (1.1-1.4 s) and the line's mean pressure there, at sp57 / sp100")
    own = (params.line_volume_m3, params.regulator_conductance_m3_per_s_pa)
    cases = [(0.0, 0.0), own, (own[0], 4e-9), (own[0], 2e-9)] if not quick else [(0.0, 0.0), own]
    pa = params.ambient_pa
    for vl, creg in cases:
        label = "ideal supply" if vl == 0 else f"V_L {vl * 1e6:.0f} cm^3, C_reg {creg * 1e8:.1f} l/(s bar)"
        label += " (the set's)" if (vl, creg) == own else ""
        if vl == 0:
            creg = 3e-8   # unused without a line
        e, *_ = with_supply_line(params, 8, 100, 32, vl, creg, 0.2)
        cols = []
        for sp in (57, 100):
            _e, t, n, pl, _a = with_supply_line(params, 8, sp, 16, vl, creg, 1.4)
            late = t > 1.1
            cols.append(f"{np.interp(0.16, t, n):.0f} rpm, {n[late].mean():.0f} rpm, {(pl[late].mean() - pa) / 1e5:.1f} bar")
        print(f"  {label:<48}{e[0]:>7.3f}   {' / '.join(cols)}", flush=True)


def main() -> None:
    from bench_args import Parser, motor_parameters   # benchmarks/, beside this script

    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="lab")
    ap.add_argument("--quick", action="store_true", help="two supply-line cases instead of four")
    args = ap.parse_args()
    params = motor_parameters(args.params, "start_physics")
    t0 = time.perf_counter()
    first_0p2s(params)
    sensitivity(params)
    supply_line(params, args.quick)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
