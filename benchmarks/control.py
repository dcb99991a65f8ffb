"""Closed-loop control on the simulated rigs, against the targets of the control issue.

The arm: steps to +-10 and +-20 deg (2 s at 0 deg, then 4 s on the target) and a 15 deg
sine of period 4 s (8 s), with each controller on the nominal plant, then the default
controller with the plant's dead time and muscle volumes 20 % off its model, then with
other noise seeds and with 2 ms blocks.

The two-valve motor (``motor-2v``, 7 bar, throttle 86 %): the speed-controlled running
test ``p7sp86n<rpm>`` through ``pamrig run`` (the runner, a run file, ``pamrig analyze``)
at 600 and 400 rpm, at the highest speed 7 bar allows (1 % below the steady speed of the
strongest windows) and above it (refused); a sweep of the fill windows (advance and
length) against the half-disc's settings (beta 0 to 80 deg): the top speed of each and
the air per turn at the same speeds (both held by the controller, ``--windows short-fill``
and ``--windows half-disc``); then the plant's valve delay and chamber volumes off.

    python benchmarks/control.py            # both rigs (a few minutes)
    python benchmarks/control.py --motor    # the motor only; --arm: the arm only
    python benchmarks/control.py --quick    # a coarser sweep, fewer plants

Targets: arm, a step within +-1 deg in under 0.5 s, then at most 5 valve switches per
second over the hold; the sine within 1.0 deg rms at no more than 50 switches per second.
Motor: within +-2 % of the set speed after settling, ``speed_error_rpm`` <= 10, at 400,
600 rpm and the highest speed; a one-line refusal above it; the best software
commutation faster than the best half-disc setting, or less air per turn at the same speed.
"""

from __future__ import annotations

import dataclasses
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from drivers import default_wiring, open_backend
from experiments.arm import ArmClosedLoop
from experiments.arm_control import CONTROLLERS, DEFAULT_CONTROLLER, make_controller, record_in_memory
from pamrig.analysis.arm import sine_tracking, step_response
from pamrig.kinds.arm_step import PRE
from sim_backend import arm as sim_arm
from bench_args import Parser  # benchmarks/, beside this script

STEPS = (10.0, -10.0, 20.0, -20.0)
SINE_DEG, SINE_PERIOD_S = 15.0, 4.0
SETTLE_TARGET_S, HOLD_SWITCH_TARGET, RMS_TARGET_DEG, SINE_SWITCH_TARGET = 0.5, 5.0, 1.0, 50.0


def run_one(controller: str, kind: str, target: float, parameters, seed: int = 1, block_s: float | None = None):
    wiring = default_wiring("arm")
    if block_s is not None:
        wiring = dataclasses.replace(wiring, block_s=block_s)
    rig = open_backend("sim", wiring, parameters=parameters, seed=seed)
    exp = ArmClosedLoop(kind, target, pre_s=float(PRE.default), hold_s=8.0 if kind == "sine" else 4.0, period_s=SINE_PERIOD_S,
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


def arm_main() -> None:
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


# ================================================================ the two-valve motor
P_BAR, SP_PCT = 7.0, 86
MOTOR_BAND, MOTOR_ERROR_TARGET = 0.02, 10.0


def motor_run(name: str, out: Path, params: Path | None = None, **options) -> dict:
    """``pamrig run NAME`` in-process (the runner, a run file), then its figures (``pamrig
    analyze``: the encoder's revolutions; ``--source sim``: the air per turn over the hold)."""
    from pamrig.analyze import analyze_run
    from pamrig.kinds.speed import _hold_phase
    from pamrig.runfile import RunFile
    from pamrig.runner import RunRequest, run

    res = run(RunRequest(name, out_dir=out, parameters=str(params) if params else None, durations=options),
              echo=lambda *a: None)
    with RunFile(res.path) as f:
        fa = analyze_run(f, "tacho")
        hold, off = _hold_phase(f), (f.event_times("switch_off") or [None])[0]
        row = {"status": res.status, "message": res.message, **fa.metrics, "hold_max_rpm": None,
               "air_nl": analyze_run(f, "sim").metrics["air_per_rev_nl"]}
        revs = fa.details.get("revolutions")
        if revs is not None and hold is not None:
            set_rpm = fa.metrics["speed_setpoint_rpm"]
            starts = np.concatenate([[revs.t0_s], revs.t_end_s[:-1]])
            inside = (starts >= hold) & (revs.t_end_s <= off)
            if inside.any():
                row["hold_max_rpm"] = float(np.max(np.abs(revs.speed_rpm[inside] - set_rpm)))
    return row


#: how long the strongest windows run before their speed is the top [s]: the flywheel is still
#: coming up after the steady maps' 4 s (lab set, 7 bar, 86 %: 2051 rpm after 4 s, 2088 after 10 s)
TOP_S = 10.0


def steady_windows(windows, parameters=None, spin_s: float = 1.5, each_s: float = 4.0, mean_s: float = 1.5):
    """Steady speed [rpm] and air per turn [NL] of fixed fill windows on the simulated plant,
    after ``each_s`` on a motor first spun up with the strongest short fills (so windows
    that would not start it from rest are measured too)."""
    from experiments.speed_control import SHORT_FILL
    from pamrig.analysis.air import air_per_revolution
    from sim_backend.motor import MotorSettings
    from sim_backend.motor2v import STATE_COLUMNS, Motor2VPlant, supply_mass_flow

    fs = 47000.0
    plant = Motor2VPlant(parameters or "default", MotorSettings(configuration="running",
                         supply_pressure_bar=P_BAR, spindle_pct=SP_PCT), fs)
    plant.set_commutation(SHORT_FILL.windows(1.0))
    plant.commutate(True)
    plant.advance(int(spin_s * fs))
    plant.set_commutation(windows)
    n = int(each_s * fs)
    s, d = np.empty((n, len(STATE_COLUMNS))), np.empty((n, 4))
    plant.advance(n, out=s, derived=d)
    k = n - int(mean_s * fs)
    air = air_per_revolution(supply_mass_flow(s[k:], d[k:]), s[k:, 0], fs).air_per_rev_nl
    return float(np.mean(s[k:, 1])) * 30 / math.pi, air


def motor_sweep(quick: bool) -> tuple[tuple, tuple]:
    """The sweep of the fill windows against the half-disc's settings; the best of each."""
    from drivers.rigs.motor2v import Commutation
    from experiments.speed_control import windows_of

    advances = range(-90, 81, 20 if quick else 10)
    lengths = range(30, 211, 30 if quick else 15)
    grid = {(a, L): steady_windows(windows_of(a, L)) for a in advances for L in lengths}
    print(f"\nmotor-2v, {P_BAR:g} bar, {SP_PCT} %: steady speed [rpm] / air per turn [NL] of fixed fill windows "
          f"(rows: advance [deg], columns: length [deg]; muscle 2 filled on [-advance, length - advance))")
    print("advance | " + " | ".join(f"{L:>11d}" for L in lengths))
    for a in advances:
        print(f"{a:7d} | " + " | ".join(_cell(*grid[(a, L)]) for L in lengths))
    betas = range(0, 81, 16 if quick else 8)
    half = {b: steady_windows(Commutation.half_disc(b)) for b in betas}
    print("\nthe half-disc (5/2 valve, half-turn fills) at beta [deg]: steady speed [rpm] / air per turn [NL]")
    print(" | ".join(f"{b:>11d}" for b in betas))
    print(" | ".join(_cell(*half[b]) for b in betas))
    best = max(grid, key=lambda k: grid[k][0])
    best_half = max(half, key=lambda k: half[k][0])
    return (best, grid[best]), (best_half, half[best_half])


def _cell(n: float, air: float | None) -> str:
    return f"{n + 0.0:5.0f}/{'  n/a' if air is None else format(air, '.3f')}"


def motor_targets(out: Path, top_rpm: float) -> tuple[list[str], bool]:
    """The controller's targets: 600, 400 rpm, the highest speed and above it."""
    hold, above = _hold_and_above(top_rpm)
    lines, ok = [], True
    for n, want in ((600, "hold"), (400, "hold"), (hold, "hold"), (above, "refuse")):
        r = motor_run(f"p{P_BAR:g}sp{SP_PCT}n{n}", out)
        lines.append(_target_line(n, r, want))
        ok &= _target_met(r, want)
    return lines, ok


def _hold_and_above(top_rpm: float) -> tuple[int, int]:
    """The highest set speed to hold (1 % below the top, in tens of rpm) and one above the top
    (3 %, within the kind's bounds)."""
    from pamrig.kinds.speed import MAX_RPM
    return int(math.floor(0.99 * top_rpm / 10.0) * 10), min(MAX_RPM, int(math.ceil(1.03 * top_rpm / 10.0) * 10))


def _target_line(n: int, r: dict, want: str) -> str:
    if r["status"] != "complete":
        return f"n{n:<5d} | {r['status']:8s} | {r['message']} | {'yes' if _target_met(r, want) else 'NO'}"
    settled = r["hold_max_rpm"] is not None and r["hold_max_rpm"] <= MOTOR_BAND * n
    return (f"n{n:<5d} | {r['status']:8s} | settled within 2 %: {'yes' if settled else 'no '} (hold max "
            f"{_f(r['hold_max_rpm'], '5.1f')} rpm) | speed_error_rpm {_f(r['speed_error_rpm'], '5.2f')} | "
            f"settling_time_s {_f(r['settling_time_s'], '5.2f')} | omega0 {_f(r['omega0_rpm'], '7.1f')} | "
            f"air {_f(r['air_nl'], '5.3f')} NL/turn | {'yes' if _target_met(r, want) else 'NO'}")


def _target_met(r: dict, want: str) -> bool:
    if want == "refuse":
        return r["status"] == "failed" and "out of reach" in r["message"] and "\n" not in r["message"]
    n = r["speed_setpoint_rpm"]
    return (r["status"] == "complete" and r["hold_max_rpm"] is not None and r["hold_max_rpm"] <= MOTOR_BAND * n
            and r["speed_error_rpm"] is not None and r["speed_error_rpm"] <= MOTOR_ERROR_TARGET)


def motor_air(out: Path, speeds) -> list[str]:
    """Air per turn at the same speed: the controller holding it with each window path."""
    lines = []
    for n in speeds:
        short = motor_run(f"p{P_BAR:g}sp{SP_PCT}n{n}", out, windows="short-fill")
        half = motor_run(f"p{P_BAR:g}sp{SP_PCT}n{n}", out, windows="half-disc")
        ratio = (short["air_nl"] / half["air_nl"]) if short["air_nl"] and half["air_nl"] else None
        lines.append(f"n{n:<5d} | short fills {_f(short['air_nl'], '5.3f')} NL/turn (error "
                     f"{_f(short['speed_error_rpm'], '4.1f')} rpm) | half-disc {_f(half['air_nl'], '5.3f')} NL/turn "
                     f"(error {_f(half['speed_error_rpm'], '4.1f')} rpm) | ratio {_f(ratio, '4.2f')}"
                     + ("" if half["status"] == "complete" else f" | half-disc: {half['message']}"))
    return lines



def plant_variants(out: Path, quick: bool) -> list[tuple[str, Path | None, object]]:
    """The plant off nominal, as parameter files (the controller knows none of these values):
    the valves' switching delay (the dead time) 20 % off; the chamber 20 % larger (the muscle's
    own volume is MuscleSim's table, not a parameter, so 20 % of the mean chamber volume is
    added to the hose's dead volume); and no hose at all (the chamber's smallest)."""
    from sim_backend.muscle import volume_table
    from sim_backend.params import load_set

    base = load_set("default", "motor")
    v = base.values
    lengths, volumes = volume_table()
    stroke = np.linspace(v.nominal_length_m - 2 * v.crank_radius_m, v.nominal_length_m, 101)
    chamber = float(np.mean(np.interp(stroke, lengths[::-1], volumes[::-1]))) + v.hose_volume_m3
    changes = [("valve delay -20%", {"switching_delay_s": 0.8 * v.switching_delay_s}),
               ("valve delay +20%", {"switching_delay_s": 1.2 * v.switching_delay_s}),
               ("chamber +20%", {"hose_volume_m3": v.hose_volume_m3 + 0.2 * chamber}),
               (f"no hose ({-100 * v.hose_volume_m3 / chamber:.0f}%)", {"hose_volume_m3": 0.0})]
    found: list[tuple[str, Path | None, object]] = [("nominal", None, v)]
    for label, ch in changes[::2] if quick else changes:
        s = base.with_values(ch, name=label)
        path = out / f"plant{len(found)}.toml"
        path.write_text(s.to_toml(), encoding="utf-8")
        found.append((label, path, s.values))
    return found


def motor_robust(out: Path, quick: bool) -> list[str]:
    """The targets on each plant variant, the highest speed found on that plant."""
    from experiments.speed_control import SHORT_FILL

    lines = []
    for label, path, values in plant_variants(out, quick):
        top = steady_windows(SHORT_FILL.windows(1.0), values, each_s=TOP_S)[0]
        hold, above = _hold_and_above(top)
        cells, ok = [], True
        for n, want in ((400, "hold"), (600, "hold"), (hold, "hold"), (above, "refuse")):
            r = motor_run(f"p{P_BAR:g}sp{SP_PCT}n{n}", out, path)
            ok &= _target_met(r, want)
            cells.append(f"n{n}: " + ("refused" if r["status"] == "failed" and "out of reach" in r["message"] else
                                      f"{_f(r['settling_time_s'], '4.2f')} s {_f(r['speed_error_rpm'], '4.1f')} rpm"
                                      if r["status"] == "complete" else r["status"]))
        lines.append(f"{label:18s} | top {top:6.0f} | " + " | ".join(cells) + f" | {'yes' if ok else 'NO'}")
    return lines


def motor_main(quick: bool = False) -> None:
    t0 = time.perf_counter()
    (best, (n_best, air_best)), (beta, (n_half, air_half)) = motor_sweep(quick)
    print(f"\nbest software commutation: advance {best[0]} deg, length {best[1]} deg: {n_best:.0f} rpm, "
          f"{_f(air_best, '.3f')} NL/turn; best half-disc: beta {beta} deg: {n_half:.0f} rpm, "
          f"{_f(air_half, '.3f')} NL/turn; top speed ratio {n_best / n_half:.2f} "
          f"({'faster' if n_best > n_half else 'NOT faster'})")
    from experiments.speed_control import SHORT_FILL
    top = steady_windows(SHORT_FILL.windows(1.0), each_s=TOP_S)[0]
    print(f"the controller's strongest windows (short fills, u = 1): {top:.0f} rpm steady, the highest speed "
          f"{P_BAR:g} bar and {SP_PCT} % allow with its windows")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print(f"\nmotor-2v, {P_BAR:g} bar, {SP_PCT} %: speed-controlled running test (pamrig run; figures of "
              f"pamrig analyze; air: its air_per_rev_nl with --source sim, over the hold)")
        lines, ok = motor_targets(out, top)
        print("\n".join(lines))
        print(f"targets met: {'yes' if ok else 'NO'}")
        print("\nair per turn at the same speed, held by the controller (--windows short-fill | half-disc)")
        print("\n".join(motor_air(out, (600, 1000) if quick else (600, 800, 1000, 1200))))
        print("\nplant off nominal (the controller's gains and steady map unchanged): settling_time_s, "
              "speed_error_rpm; above the plant's top: refused")
        print("\n".join(motor_robust(out, quick)))
    print(f"\n(motor: {time.perf_counter() - t0:.0f} s; python {sys.version.split()[0]}, numpy {np.__version__})")

def main() -> None:
    ap = Parser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a coarser sweep of the windows and fewer plants (motor)")
    ap.add_argument("--motor", action="store_true", help="the two-valve motor only")
    ap.add_argument("--arm", action="store_true", help="the arm only")
    args = ap.parse_args()
    t0 = time.perf_counter()
    if not args.motor:
        arm_main()
    if not args.arm:
        motor_main(quick=args.quick)
    print(f"\n(all: {time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
