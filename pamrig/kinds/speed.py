"""The speed-controlled running test ``p<bar>sp<percent>n<rpm>[v<n>]``, e.g. ``p7sp86n600``.

On the two-valve motor (rig ``motor-2v``) only: the host's speed controller moves the
fill windows to hold ``n`` rpm at ``p`` bar and a throttle opening of ``sp`` %. The
protocol is :class:`experiments.speed_control.SpeedControlledRun`: start, reach, hold,
switch-off and run-out; the figures are how well the set speed was held, the hold's
steady-state figures (as the running test computes them) and the run-out's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from drivers.rigs import motor as facts
from drivers.rigs import motor2v
from drivers.rigs.motor2v import COUNTS_PER_REV

from .base import (ExperimentName, Kind, NameError_, Parameter, ParameterError, VersionedName,
                   check_version, fmt_number)
from .running import KIND as RUNNING
from .running import AIR_KEYS, NUM, PRESSURE, RO_KEYS, SS_KEYS, check_pressure

if TYPE_CHECKING:  # pragma: no cover
    from experiments.speed_control import SpeedControlledRun
    from pamrig.analyze import FileAnalysis, Figures, SpeedSource
    from pamrig.runfile import Recording, RunFile

    from .base import Formatter

_NAME = re.compile(rf"^p(?P<p>{NUM})sp(?P<sp>\d+)n(?P<n>\d+)(?:v(?P<v>\d+))?$", re.ASCII)

#: chosen: the set speeds a name may ask for [rpm]; below 100 rpm a power stroke takes
#: longer than six of the controller's blocks, and no pressure the muscles are rated for
#: turns the motor at 3000 rpm (the simulated rig's strongest windows: 2088 rpm at 7 bar
#: and 86 %, 2417 rpm at 8 bar and 100 %, lab set, steady)
MIN_RPM, MAX_RPM = 100, 3000
SETPOINT = Parameter("speed_setpoint_rpm", "rpm", None, "set speed", MIN_RPM, MAX_RPM, type="int", option=False,
                     legend="n{:g}")
#: the running test's own declarations, shared
SPINDLE, REST, RUNOUT = (RUNNING.parameter(k) for k in ("spindle_pct", "rest_s", "runout_s"))

#: the hold's figures (the speed error, omega0, the ripple, lambda) are taken over its whole
#: revolutions, so it lasts at least this many turns at the set speed: a window of two turns
#: holds a whole one wherever it starts
HOLD_TURNS = 2
#: the shortest hold: two turns at 600 rpm (docs/control.md's example; at 7 bar and 86 % a
#: 0.1 s hold had no whole revolution and none of the hold's figures, measured); a slower set
#: speed needs more [s]
MIN_HOLD_S = HOLD_TURNS * 60.0 / 600
HOLD = Parameter("hold_s", "s", 3.0, f"time at the set speed (at least {HOLD_TURNS} turns of it: its figures "
                 "are over whole revolutions)", MIN_HOLD_S, 600.0)

#: the names of ``experiments.speed_control.SCHEDULES`` (a test keeps them equal; this module stays light)
WINDOWS = Parameter("windows", "", "short-fill", "the fill windows' path (docs/control.md): short fills along the "
                    "least air per turn, or the half-disc's half-turn fills for comparison", type="choice",
                    choices=("short-fill", "half-disc"))


@dataclass(frozen=True)
class SpeedName(VersionedName):
    """``p<bar>sp<percent>n<rpm>[v<n>]``."""

    pressure_bar: float
    spindle_pct: int
    setpoint_rpm: int
    version: int | None = None

    protocol = "speed"

    @property
    def base(self) -> str:
        return f"p{fmt_number(self.pressure_bar)}sp{self.spindle_pct}n{self.setpoint_rpm}"

    def parameters(self) -> dict:
        return {"pressure_bar": self.pressure_bar, "spindle_pct": self.spindle_pct,
                "spindle_turns": facts.spindle_turns(self.spindle_pct),
                "speed_setpoint_rpm": self.setpoint_rpm, "version": self.version}


class SpeedKind(Kind):
    name = "speed"
    rig = "motor-2v"
    title = "Speed-controlled running test"
    family = "running-test"
    grammar = "p<bar>sp<percent>n<rpm>[v<n>]"
    example = "p7sp86n600"
    setup_prompts = ("Mount both muscles and the flywheel; both valves de-energised.",)
    parameters = (
        PRESSURE, SPINDLE, SETPOINT,
        REST,
        Parameter("max_reach_s", "s", 10.0, "longest time to reach the set speed", 0.5, 120.0),
        HOLD,
        RUNOUT,
        Parameter("speed_tolerance_pct", "%", 2.0, "band around the set speed that counts as reached",
                  0.1, 20.0),
        Parameter("speed_kp", "1", 1.4, "speed controller's gain at 600 rpm (in proportion to the set speed): "
                  "windows (0 to 1) per relative speed error", 0.0, 50.0, exclusive_minimum=True),
        Parameter("speed_ti_s", "s", 0.35, "speed controller's integral time", 0.01, 60.0),
        WINDOWS,
    )
    figures = {
        "speed_setpoint_rpm": "set speed [rpm]", "speed_error_rpm": "speed error (mean abs) [rpm]",
        "settling_time_s": "settling time (+-2 %) [s]",
        **{k: RUNNING.figures[k] for k in (*SS_KEYS, *AIR_KEYS, *RO_KEYS)},
    }
    sim_figures = AIR_KEYS
    required_figures = ("speed_error_rpm", "settling_time_s", *SS_KEYS)

    # -- names
    def claims(self, text: str) -> bool:
        return _NAME.match(text) is not None

    def resembles(self, text: str) -> bool:
        return "sp" in text

    def parse(self, text: str) -> SpeedName:
        m = _NAME.match(text)
        if m is None:
            raise NameError_(f"not a speed-controlled running-test name: {text!r}; allowed: {self.grammar} "
                             f"(e.g. {self.example})")
        p = check_pressure(m["p"], text)
        sp = int(m["sp"]) if len(m["sp"]) <= 3 else 999
        if sp > 100:
            raise NameError_(f"{text}: spindle opening sp{m['sp']} %; allowed: sp0 to sp100")
        n = int(m["n"]) if len(m["n"]) <= 5 else MAX_RPM + 1
        if not MIN_RPM <= n <= MAX_RPM:
            raise NameError_(f"{text}: set speed n{m['n'][:8]} rpm is not one the motor can be held at; "
                             f"allowed: n{MIN_RPM} to n{MAX_RPM} rpm")
        return SpeedName(p, sp, n, check_version(m["v"], text))

    def values(self, name: ExperimentName, given: dict) -> dict:
        """As every kind's, and the hold at least :data:`HOLD_TURNS` turns at the set speed."""
        values = super().values(name, given)
        need = HOLD_TURNS * 60.0 / values["speed_setpoint_rpm"]
        if values["hold_s"] < need - 1e-9:
            raise ParameterError(f"--hold-s {values['hold_s']:g}: allowed {need:.3g} to {HOLD.maximum:g} at "
                                 f"{values['speed_setpoint_rpm']:g} rpm (the hold's figures need {HOLD_TURNS} "
                                 f"whole turns at the set speed)")
        return values

    # -- the protocol
    def protocol(self, name, values: dict) -> "SpeedControlledRun":
        from experiments.speed_control import SCHEDULES, SpeedControlledRun
        return SpeedControlledRun(name.format(), values["pressure_bar"], values["spindle_pct"],
                                  values["speed_setpoint_rpm"], rest_s=values["rest_s"],
                                  max_reach_s=values["max_reach_s"], hold_s=values["hold_s"],
                                  runout_s=values["runout_s"], tolerance=values["speed_tolerance_pct"] / 100.0,
                                  kp=values["speed_kp"], ti_s=values["speed_ti_s"],
                                  schedule=SCHEDULES[values["windows"]])

    # -- analysis
    def analyze(self, run: "Recording", source: str, fig: "Figures") -> None:
        from pamrig.analyze import tacho_source

        from .running import air_figures, runout_figures, steady_figures

        src = tacho_source(run, source, fig)
        if src is None:
            return
        ins = hold_instants(run, src)
        fig.detected = ins.detected
        setpoint = run.parameters.get("speed_setpoint_rpm")
        if setpoint is None:
            fig.why(("speed_setpoint_rpm", *HELD_KEYS), "no set speed among the file's parameters")
        else:
            fig.metrics["speed_setpoint_rpm"] = float(setpoint)
            tolerance = float(run.parameters.get("speed_tolerance_pct", 2.0)) / 100.0
            _held(run, src, source, ins, float(setpoint), tolerance, fig)
        steady_figures(run, src, ins, fig)
        air_figures(run, source, ins, fig)
        runout_figures(src, ins.switch_off_s, fig)

    def headline(self, f: "Formatter") -> str:
        return (f"set {f('speed_setpoint_rpm', '.0f')} rpm: error {f('speed_error_rpm', '.1f')} rpm, "
                f"settled after {f('settling_time_s', '.2f')} s, omega0 {f('omega0_rpm', '.1f')} rpm, "
                f"lambda {f('non_uniformity', '.4f')}, run-out theta {f('runout_theta', '.3f')} "
                f"D {f('runout_damping_ratio', '.4f')} f {f('runout_frequency_hz', '.2f')} Hz")

    # -- report: the running test's plots (speed, steady state, run-out)
    def report_sections(self, run: "RunFile", fa: "FileAnalysis") -> list[str]:
        return RUNNING.report_sections(run, fa)

    def campaign_plot(self, rows: list) -> str | None:
        from pamrig import report as rp
        return rp.campaign_plot(rows, self, "speed_setpoint_rpm", ("speed_error_rpm", "settling_time_s"),
                                "set speed [rpm]", ("speed error [rpm]", "settling time [s]"))


KIND = SpeedKind()

HELD_KEYS = ("speed_error_rpm", "settling_time_s")
#: the encoder's signal in a run file (drivers.rigs.motor2v.SIGNAL_NAMES)
ENCODER = motor2v.SIGNAL_NAMES["encoder"]


def hold_instants(run: "Recording", src: "SpeedSource"):
    """Start, hold (the steady window) and switch-off from the file's events; what is
    missing is found in the signal as for a running test."""
    from pamrig.instants import RunningInstants, running_instants

    starts, offs, hold = run.event_times("start"), run.event_times("switch_off"), _hold_phase(run)
    if starts and offs and hold is not None and offs[0] > hold:
        return RunningInstants(starts[0], hold, offs[0], offs[0])
    return running_instants(run, src)


def _hold_phase(run: "Recording") -> float | None:
    holds = [e.t_s for e in run.events if e.kind == "phase" and e.detail == "hold"]
    return holds[0] if holds else None


def held_revolutions(run: "Recording", src: "SpeedSource", source: str, t_from: float, t_to: float):
    """The whole revolutions from ``t_from`` to ``t_to``: counted by the encoder when the file
    has its count and the source is the measurement (it is what the controller held, and
    exact), else from the speed (the tacho, or ``--source sim``: the simulated true speed)."""
    import numpy as np

    from pamrig.analysis.speed import revolutions, revolutions_of_turns

    if source == "sim" or ENCODER not in run.signal_names:
        return revolutions(*src.window(t_from, t_to))
    ds = run.dataset(ENCODER)
    fs = run.sample_rate(ENCODER)
    a, b = int(max(0, round(t_from * fs))), int(min(ds.shape[0], round(t_to * fs)))
    per_rev = float(run.signal_attrs(ENCODER).get("counts_per_rev", COUNTS_PER_REV))
    return revolutions_of_turns(np.arange(a, b) / fs, np.asarray(ds[a:b], dtype=float) / per_rev)


def _held(run: "Recording", src: "SpeedSource", source: str, ins, setpoint: float, tolerance: float,
          fig: "Figures") -> None:
    """The speed error over the hold and the settling time, from whole revolutions."""
    from pamrig.analysis.speed import settling_time_s, speed_error_rpm

    if ins.start_s is None or ins.switch_off_s is None:
        fig.why(HELD_KEYS, "no start or no switch_off: not in the file's events, nor found in the signal")
        return

    # a file of pamrig's has the hold in its events (none: the run never held the set speed);
    # a file without events (imported) has the steady window found in the signal
    hold_from = _hold_phase(run) if run.event_times("start") else ins.steady_from_s

    def held() -> None:
        revs = held_revolutions(run, src, source, ins.start_s, ins.switch_off_s)
        if hold_from is not None:
            fig.metrics["speed_error_rpm"] = speed_error_rpm(revs, setpoint, hold_from, ins.switch_off_s)
        fig.metrics["settling_time_s"] = settling_time_s(revs, setpoint, tolerance)
        fig.details["revolutions"] = revs
        failures = [e.detail for e in run.events if e.kind == "error"]
        fig.why(("speed_error_rpm",), ("no hold: " + failures[0]) if failures else "no whole revolution in the hold")
        fig.why(("settling_time_s",), f"the speed was not within {100 * tolerance:g} % of {setpoint:g} rpm "
                                      f"at the switch-off")
    fig.attempt(HELD_KEYS, held)
