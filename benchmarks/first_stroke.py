"""Why the model's first stroke carries about twice the rig's speed, and what could change it.

The report's example (compared at p8a15sp100, docs/model.md "What the lab observed on the rig")
covers the last 50 deg before 180 deg in 24.5 ms after the first switch (about 340 rpm); the
``lab`` set in about 12.7 ms (about 640 rpm at the switch). This script prints, for the ``lab``
set (or ``--params``):

1. the energy budget of the model's first stroke at p8a15sp100 (muscle 2's work, muscle 1's,
   the losses, the kinetic energy at the first switch), beside the kinetic energy the rig's
   24.5 ms allow;
2. one what-if per candidate mechanism, no refit: the first switch at p8a1sp100 and p8a15sp100,
   the first stroke's last 50 deg (first switch to 180 deg) and the speed at the switch, the
   cycles to 500 rpm and the highest speed of the first half-turn at p5/6/7/8 a1sp100, and, where
   the mechanism acts in steady running, the steady speed at p8a05sp57 / sp100 (the twin's
   ``omega0_rpm``, as ``pamrig calibrate`` computes it);
3. how far from muscle 1's dead point the shaft can stick after a run-out (the Coulomb band), and
   the first switch from either edge of it;
4. (not with ``--quick``) a regulator shut at rest that opens after the start, on
   ``start_physics.py``'s supply line.

The start-only what-ifs that are not parameters of the model are done on the compiled plant from
outside, changing it every millisecond: a rest angle off muscle 1's dead point (the plant's angle
set before the start), a supply pressure that rises after the start as ``p_set (1 - exp(-t /
tau))``, and a spool that opens slowly on its first stroke (the valve's conductances scaled by
``1 - exp(-t / tau)`` until the first optocoupler edge). None of them is part of the model; the
dead time before the first energisation is (``valve.start_latency_s``, off in every shipped set).
The sets of ``benchmarks/first_stroke_sets`` are refits with the crank phase error free or held
(``--params benchmarks/first_stroke_sets/motor_e18_latency.toml``), or with a weaker muscle
(``motor_force075.toml``: ``muscle.force_scale`` free, started from 0.6).

    PYTHONPATH=. nice -n 5 python benchmarks/first_stroke.py [--params NAME|FILE] [--quick]
"""

from __future__ import annotations

import math
import time

import numpy as np

RATE = 47000.0
RIG_STROKE_MS = 24.5


def start(params, bar, spindle_pct, beta_deg, rest_deg=None, tau_supply_s=0.0, tau_spool_s=0.0,
          duration_s=0.6):
    """The first ``duration_s`` after the start: ``(t, states, edge times)``.

    ``rest_deg``: the shaft's angle at the start (None: the model's rest, muscle 1's dead point
    ``e``); ``tau_supply_s`` > 0: the supply pressure rises from ambient as ``1 - exp(-t / tau)``;
    ``tau_spool_s`` > 0: until the first optocoupler edge, the 5/2 valve's inlet and outlet
    conductances are scaled by ``1 - exp(-t / tau)`` (a spool that opens slowly on its first stroke:
    muscle 2 fills and muscle 1 vents through the same, slowly opening spool)."""
    from sim_backend.motor import C_IN_FWD, C_IN_REV, C_OUT, PAMB, PSUP, STATE_COLUMNS, MotorPlant, MotorSettings

    plant = MotorPlant(params, MotorSettings(supply_pressure_bar=bar, spindle_pct=spindle_pct, beta_deg=beta_deg))
    if rest_deg is not None:
        plant.x[0] = math.radians(rest_deg)
    p_set, p_amb = plant.P[PSUP], plant.P[PAMB]
    if tau_supply_s > 0:
        plant.x[4] = p_amb   # the supply line rises with the supply
    valve = [C_IN_FWD, C_IN_REV, C_OUT]
    full = plant.P[valve].copy()
    block = int(RATE / 1000)
    blocks = int(round(duration_s * 1000))
    out = np.empty((blocks * block, len(STATE_COLUMNS)))
    plant.set_optocoupler_supply(True)
    for k in range(blocks):
        t_mid = (k + 0.5) * 1e-3
        if tau_supply_s > 0:
            plant.P[PSUP] = p_amb + (p_set - p_amb) * (1.0 - math.exp(-t_mid / tau_supply_s))
        if tau_spool_s > 0:
            opening = max(1e-3, 1.0 - math.exp(-t_mid / tau_spool_s)) if not plant.edge_times_s else 1.0
            plant.P[valve] = full * opening
        out[k * block:(k + 1) * block] = plant.advance(block)
    return np.arange(blocks * block) / RATE, out, np.asarray(plant.edge_times_s)


def start_figures(params, rest_deg=None, tau_supply_s=0.0, tau_spool_s=0.0) -> dict:
    t, x, edges = start(params, 8, 100, 48.0, rest_deg, tau_supply_s, tau_spool_s)
    turned = x[:, 0] - x[0, 0]
    k180 = int(np.flatnonzero(turned >= math.pi)[0])
    i_sw = int(round(edges[0] * RATE))
    fig = {"switch_a15_s": edges[0], "stroke_ms": (t[k180] - edges[0]) * 1e3,
           "n_switch_rpm": x[i_sw, 1] * 30 / math.pi}
    cycles, peak, first_a1 = [], [], []
    for bar in (5, 6, 7, 8):
        t, x, edges = start(params, bar, 100, 32.0, rest_deg, tau_supply_s, tau_spool_s)
        rpm = x[:, 1] * 30 / math.pi
        fast = np.flatnonzero(rpm >= 500)
        cycles.append(int(np.sum(edges < t[fast[0]])) if fast.size else None)
        half = np.flatnonzero(x[:, 0] - x[0, 0] >= math.pi)
        peak.append(float(rpm[:half[0]].max()) if half.size else math.nan)
        first_a1.append(edges[0] if edges.size else math.nan)
    fig.update(switch_a1_s=first_a1[-1], cycles=cycles, peak_rpm=peak)
    return fig


def steady(params) -> str:
    from pamrig.twin import setup_from_name, twin_figures
    return " / ".join(f"{twin_figures(setup_from_name(f'p8a05sp{sp}'), params)['omega0_rpm']:.0f}" for sp in (57, 100))


def energy_budget(params) -> None:
    """Work of each muscle and the losses from the start to the first switch at p8a15sp100."""
    from sim_backend.motor import simulate
    from sim_backend import physics as ph

    r = simulate("running", parameters=params, supply_pressure_bar=8, spindle_pct=100, beta_deg=48, on_s=0.0,
                 duration_s=0.3)
    i = int(round(r.edge_times_s[0] * r.sample_rate_hz))
    a, w = r.alpha_rad[:i + 1], r.omega_rad_s[:i + 1]
    e = math.radians(params.crank_phase_error_deg)
    _s1, ds1, _s2, ds2 = ph.crank_strokes_cs(np.cos(a), np.sin(a), params.crank_radius_m, math.cos(e), math.sin(e))
    dt = 1.0 / r.sample_rate_hz
    w1 = float(np.sum(r.force1_n[:i + 1] * ds1 * w) * dt)
    w2 = float(np.sum(r.force2_n[:i + 1] * ds2 * w) * dt)
    torque = np.array([ph.loss_torque(float(x), params.viscous_n_m_s_per_rad, params.coulomb_n_m,
                                      params.coulomb_smoothing_rad_per_s) for x in w])
    loss = float(np.sum(torque * w) * dt)
    inertia = ph.shaft_inertia(params.running_kg_m2, params.attached_kg_m2, params.linkage_per_muscle_kg_m2, 2.0)
    ke = 0.5 * inertia * w[-1] ** 2
    # the rig: 50 deg in 24.5 ms while decelerating; its speed at 180 deg is at most the mean, and the most
    # that can brake it over those 50 deg is muscle 1 at full supply pressure from the switch on (muscle 2
    # pulling nothing): an upper bound on the rig's kinetic energy at the switch
    mean = math.radians(50) / (RIG_STROKE_MS * 1e-3)
    from sim_backend import motor as M
    P = M.pack_parameters(params, M.MotorSettings(supply_pressure_bar=8, spindle_pct=100, beta_deg=48))
    grid = np.linspace(math.radians(130), math.pi, 400)
    brake = []
    for a_ in grid:
        ds1_, f1_, *_r = M.muscle_forces(a_, 0.0, P[M.PSUP], P[M.PAMB], P)
        brake.append(-f1_ * ds1_)
    brake_j = float(np.sum(0.5 * (np.array(brake[1:]) + np.array(brake[:-1])) * np.diff(grid)))
    print(f"1. energy of the first stroke, start to first switch at p8a15sp100 (set {params.name})")
    print(f"  muscle 2's work {w2:6.2f} J, muscle 1's {w1:6.2f} J, losses (shaft) {-loss:6.2f} J, "
          f"kinetic energy at the switch {ke:6.2f} J ({w[-1] * 30 / math.pi:.0f} rpm; "
          f"braid friction is in the pulls)")
    print(f"  the rig: 50 deg in {RIG_STROKE_MS} ms is a mean of {mean * 30 / math.pi:.0f} rpm; at that speed the "
          f"kinetic energy is {0.5 * inertia * mean ** 2:.2f} J, {0.5 * inertia * mean ** 2 / ke:.0%} of the model's")
    top = 0.5 * inertia * mean ** 2 + brake_j
    print(f"  muscle 1 at full pressure brakes the last 50 deg with at most {brake_j:.2f} J, so the rig's kinetic energy "
          f"at the switch was at most {top:.2f} J ({math.sqrt(2 * top / inertia) * 30 / math.pi:.0f} rpm), "
          f"{top / ke:.0%} of the model's")


#: (label, parameter changes: a factor on the set's value, except the values of ABSOLUTE; the start-only
#: what-ifs: rest angle [deg], supply rise time, first spool stroke's opening time [s]; whether the change
#: acts in steady running, so that the steady speeds are recomputed)
ABSOLUTE = ("crank_phase_error_deg", "start_latency_s")
ROWS = (
    ("as set", {}, dict(), True),
    ("crank phase error e = 3 deg", {"crank_phase_error_deg": 3.0}, dict(), True),
    ("crank phase error e = 10 deg", {"crank_phase_error_deg": 10.0}, dict(), True),
    ("rest 5 deg past muscle 1's dead point", {}, dict(rest_deg=5.0), False),
    ("rest 20 deg past muscle 1's dead point", {}, dict(rest_deg=20.0), False),
    ("throttle C_max x 0.1 (slow filling)", {"needle_conductance_max_m3_per_s_pa": 0.1}, dict(), True),
    ("outlet C x 0.5 (slow venting)", {"outlet_conductance_m3_per_s_pa": 0.5}, dict(), True),
    ("viscous x 14 (rate-dependent loss)", {"viscous_n_m_s_per_rad": 14.0}, dict(), True),
    ("braid friction x 3 (force-proportional)", {"braid_friction_n_per_pa": 3.0}, dict(), True),
    ("muscle force x 0.75", {"force_scale": 0.75}, dict(), True),
    ("muscle force x 0.5", {"force_scale": 0.5}, dict(), True),
    ("start latency 70 ms", {"start_latency_s": 0.07}, dict(), False),
    ("e = 18 deg, start latency 83 ms", {"crank_phase_error_deg": 18.0, "start_latency_s": 0.083}, dict(), False),
    ("supply rising, tau 0.1 s", {}, dict(tau_supply_s=0.1), False),
    ("e = 10 deg, supply rising tau 0.15 s", {"crank_phase_error_deg": 10.0}, dict(tau_supply_s=0.15), False),
    ("first spool stroke opening, tau 0.1 s", {}, dict(tau_spool_s=0.1), False),
    ("e = 4 deg, first spool stroke tau 0.12 s", {"crank_phase_error_deg": 4.0}, dict(tau_spool_s=0.12), False),
)


def what_ifs(params) -> None:
    print("\n2. what-ifs, no refit. sw a1/a15: first switch at p8a1sp100 / p8a15sp100 [s] (rig 0.163 / 0.155);"
          " stroke: p8a15sp100's first switch to 180 deg [ms] (rig 24.5) and the speed at the switch [rpm];"
          " cycles to 500 rpm and the first half-turn's highest speed at p5/6/7/8 a1sp100 (rig: one more cycle"
          " at 5-6 than at 7-8 bar); omega0 at p8a05sp57/sp100 [rpm] (rig 819/548; '(as set)': the change acts"
          " at the start only)")
    print(f"  {'case':<42}{'sw a1':>7}{'sw a15':>8}{'stroke':>8}{'n_sw':>6}  {'cycles':<10}{'first half-turn max':<21}"
          f"{'omega0':<12}")
    for label, scale, at_start, steady_too in ROWS:
        change = {k: (v if k in ABSOLUTE else getattr(params, k) * v) for k, v in scale.items()}
        p = params.replace(**change)
        f = start_figures(p, **at_start)
        cyc = "/".join("-" if c is None else str(c) for c in f["cycles"])
        peak = "/".join(f"{v:.0f}" for v in f["peak_rpm"])
        om = steady(p) if steady_too else "(as set)"
        print(f"  {label:<42}{f['switch_a1_s']:>7.3f}{f['switch_a15_s']:>8.3f}{f['stroke_ms']:>8.1f}"
              f"{f['n_switch_rpm']:>6.0f}  {cyc:<10}{peak:<21}{om:<12}", flush=True)


def regulator(params) -> None:
    from start_physics import with_supply_line   # benchmarks/, run as a script from the tree's root

    print("\n4. what-if regulator shut at rest, opening after the start (start_physics.py's supply line, compiled"
          " plant, no refit): line V_L, regulator C_reg, opening time; sw a1/a15 [s], stroke [ms], speed at the switch"
          " [rpm], cycles p5-8; mean speed 1.1-1.4 s at p8a05sp57 / sp100 [rpm] with the line's mean pressure [bar]"
          " (an ideal supply first)")
    pa = params.ambient_pa
    for vl, creg, tau in ((0.0, 3e-8, 0.0), (3e-5, 3e-8, 0.1), (1e-5, 1e-8, 0.15), (1e-5, 5e-9, 0.3)):
        label = "ideal supply" if vl == 0.0 else f"V_L {vl * 1e6:.0f} cm^3, C_reg {creg * 1e8:.1f} l/(s bar), {tau:g} s"
        e, t, n, _pl, a = with_supply_line(params, 8, 100, 48, vl, creg, 0.35, opening_s=tau)
        k = int(np.flatnonzero(a - a[0] >= math.pi)[0])
        i = int(np.searchsorted(t, e[0]))
        cycles, sw1 = [], math.nan
        for bar in (5, 6, 7, 8):
            e1, t1, n1, _p1, _a1 = with_supply_line(params, bar, 100, 32, vl, creg, 0.6, opening_s=tau)
            sw1 = e1[0]
            fast = np.flatnonzero(n1 >= 500)
            cycles.append(str(int(np.sum(e1 < t1[fast[0]]))) if fast.size else "-")
        cols = []
        for sp in (57, 100):
            _e, ts, ns, ps, _as = with_supply_line(params, 8, sp, 16, vl, creg, 1.4, opening_s=tau)
            late = ts > 1.1
            cols.append(f"{ns[late].mean():.0f} ({(ps[late].mean() - pa) / 1e5:.1f})")
        print(f"  {label:<42}{sw1:>7.3f}{e[0]:>8.3f}{(t[k] - e[0]) * 1e3:>8.1f}{n[i]:>6.0f}  "
              f"{'/'.join(cycles):<10}{' / '.join(cols)}", flush=True)


def stick_band(params) -> None:
    """How far from muscle 1's dead point the shaft can stick after a run-out, and what that does to the start."""
    from sim_backend import motor as M

    print("\n3. where the shaft can rest: muscle 1 on supply holds it at its dead point e, the Coulomb torque Tc within"
          " the angle where muscle 1's restoring torque is below Tc (a run-out ends there)")
    for bar in (5, 8):
        P = M.pack_parameters(params, M.MotorSettings(supply_pressure_bar=bar))
        lo, hi = 0.0, math.radians(20)
        for _ in range(50):
            mid = 0.5 * (lo + hi)
            ds1, f1, ds2, f2, *_r = M.muscle_forces(P[M.E] + mid, 0.0, P[M.PSUP], P[M.PAMB], P)
            lo, hi = (mid, hi) if -(f1 * ds1 + f2 * ds2) < params.coulomb_n_m else (lo, mid)
        band = math.degrees(hi)
        e = params.crank_phase_error_deg
        line = f"  p{bar}: e {e:.2f} deg +- {band:.2f} deg"
        if bar == 8:
            sw = []
            for rest in (e - band, e, e + band):
                _t, x, edges = start(params, 8, 100, 32.0, rest, duration_s=0.5)
                went = "backwards" if x[:, 0].min() < math.radians(rest) - 0.01 else "forwards"
                sw.append(f"{rest:.2f} deg: {went}, first switch " + (f"{edges[0]:.3f} s" if edges.size else "none"))
            line += "; p8a1sp100 from " + "; ".join(sw)
        print(line, flush=True)


def main() -> None:
    from bench_args import Parser, motor_parameters   # benchmarks/, beside this script

    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="lab")
    ap.add_argument("--quick", action="store_true", help="without the regulator what-if (a few seconds instead of about a minute)")
    args = ap.parse_args()
    params = motor_parameters(args.params, "first_stroke")
    t0 = time.perf_counter()
    energy_budget(params)
    what_ifs(params)
    stick_band(params)
    if not args.quick:
        regulator(params)
    print(f"\n({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
