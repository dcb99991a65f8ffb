"""The arm's three-position controller on the simulated rig: accuracy and switching rate
against the block length (how often the valves can be set) and the pressure deadband.

    python benchmarks/arm_control.py
"""

from __future__ import annotations

import dataclasses

import numpy as np

from drivers import default_wiring, open_backend
from experiments.arm import ArmClosedLoop, ThreePositionController
from experiments.base import MemorySink, Session
from pamrig.kinds.arm_sine import PERIOD
from pamrig.kinds.arm_step import PRE


def run(kind: str, target: float, block_s: float, deadband_bar: float) -> tuple[float, float, float]:
    wiring = dataclasses.replace(default_wiring("arm"), block_s=block_s)
    rig = open_backend("sim", wiring, seed=1)
    sink = MemorySink()
    session = Session(rig, sink)
    exp = ArmClosedLoop(kind, target, pre_s=float(PRE.default), hold_s=8.0 if kind == "sine" else 4.0,
                        period_s=float(PERIOD.default), controller=ThreePositionController(deadband_bar=deadband_bar))
    exp.run(session)
    rig.close()
    scale = wiring.channels["angle"].scale
    angle = np.concatenate([b[session.roles.index("angle")] for b in sink.blocks]) * scale
    t = np.arange(len(angle)) / wiring.sample_rate_hz
    switches = sum(1 for e in sink.events if e[1] == "valve") / (t[-1] - exp.pre_s)
    if kind == "sine":
        sel = t >= exp.pre_s + exp.period_s / 2
        err = angle[sel] - target * np.sin(2 * np.pi * (t[sel] - exp.pre_s) / exp.period_s)
        return float(np.sqrt(np.mean(err**2))), float(np.max(np.abs(err))), switches
    tail = angle[-int(wiring.sample_rate_hz):] - target
    return float(np.mean(np.abs(tail))), float(np.max(np.abs(tail))), switches


def main() -> None:
    print("block [ms]  deadband [bar]  | step +20: mean|e|, max|e| last 1 s [deg], switches/s "
          "| step -10: same | sine 15 deg, 4 s: rms, max error [deg], switches/s")
    for block_s in (0.005, 0.002):
        for band in (0.015, 0.025, 0.04):
            cells = []
            for kind, target in (("step", 20.0), ("step", -10.0), ("sine", 15.0)):
                a, b, sw = run(kind, target, block_s, band)
                cells.append(f"{a:5.2f} {b:5.2f} {sw:5.0f}")
            print(f"{block_s * 1e3:6.0f}      {band:8.3f}        | " + " | ".join(cells))


if __name__ == "__main__":
    main()
