"""Closed-loop control on the simulated rigs, against the targets of the control issue.

The arm: steps to +-10 and +-20 deg (2 s at 0 deg, then 4 s on the target) and a 15 deg
sine of period 4 s (8 s), with each controller on the nominal plant, then the default
controller with the plant's dead time and muscle volumes 20 % off its model, then with
other noise seeds and with 2 ms blocks.

    python benchmarks/control.py

Targets: a step within +-1 deg in under 0.5 s, then at most 5 valve switches per second
over the hold; the sine within 1.0 deg rms at no more than 50 switches per second.
"""

from __future__ import annotations

import dataclasses
import sys
import time

import numpy as np

from drivers import default_wiring, open_backend
from experiments.arm import ArmClosedLoop
from experiments.arm_control import CONTROLLERS, DEFAULT_CONTROLLER, make_controller, record_in_memory
from pamrig.analysis.arm import sine_tracking, step_response
from sim_backend import arm as sim_arm

STEPS = (10.0, -10.0, 20.0, -20.0)
SINE_DEG, SINE_PERIOD_S = 15.0, 4.0
SETTLE_TARGET_S, HOLD_SWITCH_TARGET, RMS_TARGET_DEG, SINE_SWITCH_TARGET = 0.5, 5.0, 1.0, 50.0


def run_one(controller: str, kind: str, target: float, parameters, seed: int = 1, block_s: float | None = None):
    wiring = default_wiring("arm")
    if block_s is not None:
        wiring = dataclasses.replace(wiring, block_s=block_s)
    rig = open_backend("sim", wiring, parameters=parameters, seed=seed)
    exp = ArmClosedLoop(kind, target, hold_s=8.0 if kind == "sine" else 4.0, period_s=SINE_PERIOD_S,
                        controller=make_controller(controller))
    try:
        t, angle, switches = record_in_memory(rig, exp)
    finally:
        rig.close()
    if kind == "sine":
        return sine_tracking(t, angle, exp.pre_s, target, SINE_PERIOD_S, switches)
    return step_response(t, angle, exp.pre_s, target, switches)


def row(controller: str, parameters, **kw) -> tuple[str, bool]:
    cells, ok = [], True
    for target in STEPS:
        r = run_one(controller, "step", target, parameters, **kw)
        st, hold = r.settling_time_s, r.hold_switches_per_s
        ok &= st is not None and st < SETTLE_TARGET_S and hold is not None and hold <= HOLD_SWITCH_TARGET
        cells.append(f"{_f(st, '5.2f')} {_f(hold, '5.1f')}")
    tr = run_one(controller, "sine", SINE_DEG, parameters, **kw)
    ok &= tr.rms_deg is not None and tr.rms_deg <= RMS_TARGET_DEG and tr.valve_switches_per_s <= SINE_SWITCH_TARGET
    cells.append(f"{_f(tr.rms_deg, '5.2f')} {_f(tr.max_error_deg, '5.2f')} {_f(tr.valve_switches_per_s, '5.0f')}")
    return " | ".join(cells), ok


def _f(v, fmt: str) -> str:
    return "  n/a" if v is None else format(v, fmt)


def main() -> None:
    p0 = sim_arm.load_arm_parameters()
    t0 = time.perf_counter()
    header = ("step +10: settle [s], hold switches/s | step -10 | step +20 | step -20 "
              "| sine 15 deg 4 s: rms, max [deg], switches/s | targets met")
    print("arm, nominal plant, each controller (the three-position controller is the baseline)")
    print(f"{'controller':14s} | {header}")
    for name in sorted(CONTROLLERS, key=lambda n: n != "threeposition"):
        cells, ok = row(name, p0)
        print(f"{name:14s} | {cells} | {'yes' if ok else 'NO'}")
    at_3bar = 3.0 * sim_arm.BAR + p0.ambient_pa
    ratio = (sim_arm.effective_volume(at_3bar, sim_arm.pack_arm(p0.with_volume_scale(1.2)))[0]
             / sim_arm.effective_volume(at_3bar, sim_arm.pack_arm(p0))[0])
    print(f"\narm, {DEFAULT_CONTROLLER} controller (model: dead time 20 ms, default volumes), plant off its model "
          f"(volume +20 % checked: effective volume ratio {ratio:.3f} at 3 bar)")
    print(f"{'plant':14s} | {header}")
    variants = (("nominal", p0),
                ("dead time -20%", p0.replace(dead_time_s=p0.dead_time_s * 0.8)),
                ("dead time +20%", p0.replace(dead_time_s=p0.dead_time_s * 1.2)),
                ("volumes -20%", p0.with_volume_scale(0.8)),
                ("volumes +20%", p0.with_volume_scale(1.2)))
    for label, parameters in variants:
        cells, ok = row(DEFAULT_CONTROLLER, parameters)
        print(f"{label:14s} | {cells} | {'yes' if ok else 'NO'}")
    print(f"\narm, {DEFAULT_CONTROLLER} controller, nominal plant: other noise seeds, 2 ms blocks")
    print(f"{'set-up':14s} | {header}")
    for label, kw in (("seed 2", {"seed": 2}), ("seed 3", {"seed": 3}), ("block 2 ms", {"block_s": 0.002})):
        cells, ok = row(DEFAULT_CONTROLLER, p0, **kw)
        print(f"{label:14s} | {cells} | {'yes' if ok else 'NO'}")
    print(f"\n({time.perf_counter() - t0:.0f} s; python {sys.version.split()[0]}, numpy {np.__version__})")


if __name__ == "__main__":
    main()
