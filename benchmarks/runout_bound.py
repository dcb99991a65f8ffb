"""How fast the run-out can ring with the published inertias and an ideal supply, against the lab's table.

The run-out and the vibration test ring on the same spring: muscle 1 pulling the crank towards
its dead point. The vibration test has the shaft alone, the run-out the shaft with flywheel
(docs/model.md). This script takes the model's own equations (the crank's strokes, the fitted
MuscleSim force, the shaft inertia of the ``lab`` set or ``--params``) and holds muscle 1 at the
set pressure: an ideal supply, which takes back at once whatever air the swing pushes out of
the muscle. No losses (damping this light changes the frequency by < 0.1 %). It prints, per
pressure, the frequency of the free swing against its amplitude:

1. the vibration test (shaft alone) at the lab's 20 and 40 deg, beside the lab's table: this
   checks the spring;
2. the run-out (flywheel on) from 5 to 150 deg, its highest value over all amplitudes, the
   lab's figure and the set's own (simulated, as ``pamrig calibrate`` computes it, with the
   set's supply line), and the run-out inertia at which the highest frequency would be the lab's.

A run-out's peaks come at every amplitude from about 120 deg down, so with an ideal supply its
frequency lies below the highest one. Where the lab's figure is above it, no amplitude and no
damping gives it with the published flywheel and an ideal supply. A supply line that the
regulator does not take air back into (``supply.line_volume_m3``) does: the muscle, stretched by
the swing, pushes air into a closed volume, its pressure rises above the set pressure and the
spring stiffens with the amplitude (the set's column).

    PYTHONPATH=. nice -n 5 python benchmarks/runout_bound.py [--params NAME|FILE]
"""

from __future__ import annotations

import math
import time

import numpy as np
from scipy.integrate import solve_ivp

from sim_backend import physics as ph
from sim_backend.muscle import fit_force

from bench_args import Parser, motor_parameters  # benchmarks/, beside this script

#: the lab's tables (docs/model.md, "Measured on the rig"): f [Hz] by pressure [bar]
LAB_VIBRATION_HZ = {5: (9.6, 9.3), 6: (12.1, 12.3), 7: (14.6, 14.8), 8: (16.6, 16.4)}   # a20, a40
LAB_RUNOUT_HZ = {5: 3.3, 6: 4.1, 7: 4.5, 8: 5.1}
RUNOUT_AMPLITUDES_DEG = (5, 20, 40, 60, 90, 120, 150)
BAR = 1e5


def swing_frequency(amplitude_rad: float, p_rel_pa: float, inertia: float, p, coefficients,
                    muscle2: bool) -> float:
    """1 / period of the lossless swing from rest at ``amplitude_rad``, muscle 1 at ``p_rel_pa``
    (muscle 2, when mounted, vented: at 0 bar)."""
    cos_e, sin_e = math.cos(math.radians(p.crank_phase_error_deg)), math.sin(math.radians(p.crank_phase_error_deg))

    def rhs(t, y):
        s1, ds1, s2, ds2 = ph.crank_strokes(y[0], p.crank_radius_m, cos_e, sin_e)
        torque = ph.muscle_force(s1, p_rel_pa, *coefficients) * ds1
        if muscle2:
            torque += ph.muscle_force(s2, 0.0, *coefficients) * ds2
        return [y[1], torque / inertia]

    def back_at_rest(t, y):   # the speed crosses zero upwards: the far side of the swing
        return y[1] if t > 1e-4 else -1.0

    back_at_rest.terminal, back_at_rest.direction = True, 1
    sol = solve_ivp(rhs, (0.0, 10.0), [amplitude_rad, 0.0], events=back_at_rest, rtol=1e-9, atol=1e-12,
                    max_step=1e-3)
    # from one extreme to the other is half a period (the swing is symmetric but for e)
    return 1.0 / (2.0 * sol.t_events[0][0])


def simulated_runout_hz(params, bar: int) -> float | None:
    """The set's own run-out frequency at p{bar}a15sp100, as the calibration computes it."""
    from pamrig.twin import setup_from_name, twin_figures

    return twin_figures(setup_from_name(f"p{bar}a15sp100"), params).get("runout_frequency_hz")


def main() -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--params", default="lab", help="parameter set: lab, report, prior or a .toml path")
    args = ap.parse_args()
    t0 = time.perf_counter()
    p = motor_parameters(args.params, "runout_bound")
    coefficients = fit_force().scaled(p.force_scale).as_tuple()
    j_vib = ph.shaft_inertia(p.shaft_kg_m2, p.attached_kg_m2, p.linkage_per_muscle_kg_m2, 1.0)
    j_run = ph.shaft_inertia(p.running_kg_m2, p.attached_kg_m2, p.linkage_per_muscle_kg_m2, 2.0)
    print(f"parameter set {args.params!r}: inertia {j_vib * 1e4:.3f} kg cm^2 in the vibration test, "
          f"{j_run * 1e4:.2f} kg cm^2 in the run-out; muscle 1 held at the set pressure, no losses\n")

    print("vibration test (shaft alone): f [Hz] at 20 / 40 deg, model and lab")
    for bar, (lab20, lab40) in LAB_VIBRATION_HZ.items():
        f20, f40 = (swing_frequency(math.radians(a), bar * BAR, j_vib, p, coefficients, False) for a in (20, 40))
        print(f"  {bar} bar: {f20:6.2f} / {f40:6.2f}   lab {lab20:5.1f} / {lab40:5.1f}   "
              f"({100 * (f20 / lab20 - 1):+.1f} % / {100 * (f40 / lab40 - 1):+.1f} %)")

    head = "  ".join(f"{a:>5d}" for a in RUNOUT_AMPLITUDES_DEG)
    print(f"\nrun-out (flywheel on, muscle 2 vented): f [Hz] against the amplitude [deg]\n"
          f"  bar  {head}  highest   lab  set's run-out  inertia for the lab's f")
    for bar, lab in LAB_RUNOUT_HZ.items():
        row = [swing_frequency(math.radians(a), bar * BAR, j_run, p, coefficients, True)
               for a in RUNOUT_AMPLITUDES_DEG]
        fine = np.linspace(math.radians(60), math.radians(150), 19)
        highest = max(max(row), *(swing_frequency(a, bar * BAR, j_run, p, coefficients, True) for a in fine))
        sim = simulated_runout_hz(p, bar)
        sim_text = f"{sim:6.3f}" if sim is not None else "   n/a"
        print(f"  {bar:>3d}  {'  '.join(f'{f:5.2f}' for f in row)}  {highest:7.3f}  {lab:4.1f}  "
              f"{sim_text:>13s}  {j_run * (highest / lab) ** 2 * 1e4:6.1f} kg cm^2 "
              f"({100 * ((highest / lab) ** 2 - 1):+.0f} %)")
    print(f"\n(published: shaft with flywheel {p.running_kg_m2 * 1e4:.2f} kg cm^2; "
          f"{time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
