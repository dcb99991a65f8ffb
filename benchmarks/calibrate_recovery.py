"""Wall time and accuracy of ``pamrig calibrate`` recovering known parameters.

"Measured" runs are recorded by ``pamrig run`` on the simulated rig with a perturbed
parameter set (viscous loss x2, inlet conductance x0.6; tacho noise seed 3); the fit
starts from the default set. Prints, measured in this one run on this machine:

- the small case of the test suite (one running test, 2 free parameters), and a larger
  one (a running test at two throttle openings and two vibration tests, 4 free
  parameters: also the Coulomb friction and the outlet conductance, which are not
  perturbed and must stay where they are);
- for each: the wall time with the simulations in this process (``-j 1``, the baseline)
  and on 2 worker processes (``-j 2``, started beforehand and timed apart), the
  simulations run, the recovered values and their relative errors, the final cost and
  what the fit reports it cannot determine.

    python benchmarks/calibrate_recovery.py
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

from pamrig import calibrate as cal
from pamrig.runner import RunRequest, run
from sim_backend.params import load_set

BASE = load_set("default")
TRUTH = {"losses.viscous_n_m_s_per_rad": 2.0 * BASE.values.viscous_n_m_s_per_rad,
         "valve.inlet_conductance_m3_per_s_pa": 0.6 * BASE.values.inlet_conductance_m3_per_s_pa}
CASES = {
    "small": (["p8a05sp100"], ["losses.viscous_n_m_s_per_rad", "valve.inlet_conductance_m3_per_s_pa"]),
    "larger": (["p8a05sp100", "p8a05sp57", "p7a20", "p5a40"],
               ["losses.viscous_n_m_s_per_rad", "valve.inlet_conductance_m3_per_s_pa", "losses.coulomb_n_m",
                "valve.outlet_conductance_m3_per_s_pa"]),
}


def main() -> None:
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        perturbed = BASE.with_values(TRUTH, name="perturbed")
        (root / "perturbed.toml").write_text(perturbed.to_toml())
        names = sorted({n for c in CASES.values() for n in c[0]})
        for n in names:
            run(RunRequest(name=n, out_dir=root, seed=3, parameters=str(root / "perturbed.toml")),
                echo=lambda m: None)
        truth = {k: float(getattr(perturbed.values, BASE.spec(k).key)) for c in CASES.values() for k in c[1]}
        print(f"{'case':<7} {'jobs':>4} {'wall [s]':>9} {'sims':>5} {'converged':>9}  recovered (relative error)")
        for case, (experiments, free) in CASES.items():
            targets = cal.read_targets([root / f"{n}v1.h5" for n in experiments])
            specs = cal.free_specs(free, type(BASE.values))
            walls = {}
            for jobs in (1, 2):
                executor = cal.make_executor(jobs)
                if jobs > 1:  # start the workers (spawned processes import numpy, scipy, numba) apart
                    t0 = time.perf_counter()
                    for f in [executor.submit(cal._figures_batch, []) for _ in range(jobs)]:
                        f.result()
                    print(f"{case:<7} {jobs:>4} workers started in {time.perf_counter() - t0:.1f} s (not in the wall time)")
                t0 = time.perf_counter()
                try:
                    res = cal.calibrate(targets, BASE.values, specs, executor)
                finally:
                    executor.close()
                walls[jobs] = time.perf_counter() - t0
                errs = ", ".join(f"{k.split('.')[-1]} {res.values[k]:.4g} ({res.values[k] / truth[k] - 1:+.2%})"
                                 for k in free)
                print(f"{case:<7} {jobs:>4} {walls[jobs]:>9.1f} {res.simulations:>5} {str(res.converged):>9}  {errs}")
            print(f"{case:<7} cost {res.cost_before:.4g} -> {res.cost_after:.4g}, rms relative error "
                  f"{res.rms('before'):.2%} -> {res.rms():.2%}")
            for line in res.identifiability.lines():
                print(f"{case:<7} {line}")
            print(f"{case:<7} -j 2 against -j 1: {walls[1] / walls[2]:.2f}x  "
                  f"({len(targets)} figures of {len({t.setup for t in targets})} experiments)")


if __name__ == "__main__":
    main()
