"""The running test ``p<bar>a<setting>sp<percent>[v<n>][suffix]``, e.g. ``p7a15sp86v1``.

The ``a`` digits carry an implied decimal point after the first digit (``a05`` = 0.5,
``a15`` = 1.5) and the half-disc pre-shift is ``beta = a * 32`` degrees. The protocol
is :class:`experiments.running.RunningTest`: start, acceleration, steady state,
switch-off and run-out; the figures are the acceleration's, the steady state's and the
run-out's.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from drivers.rigs import MAX_PRESSURE_BAR
from drivers.rigs import motor as facts

from .base import Kind, NameError_, Parameter, ParameterError, VersionedName, check_version, fmt_number

if TYPE_CHECKING:  # pragma: no cover
    from experiments.running import RunningTest
    from pamrig.analyze import FileAnalysis, Figures

    from .base import Formatter
    from pamrig.runfile import Recording, RunFile

#: suffixes name parts of a recording (acceleration, steady state, run-out; f = filtered)
SUFFIXES = ("acc", "ss", "ro", "f", "accf", "ssf", "rof")
NUM = r"\d+(?:\.\d+)?"
_NAME = re.compile(rf"^p(?P<p>{NUM})a(?P<a>\d+)sp(?P<sp>\d+)(?:v(?P<v>\d+))?(?P<suffix>[a-z]+)?$", re.ASCII)

#: the supply pressure of a motor run, named by ``p<bar>``
PRESSURE = Parameter("pressure_bar", "bar", None, "supply pressure (relative)", 0.0, MAX_PRESSURE_BAR,
                     option=False, exclusive_minimum=True, legend="{:g} bar",
                     prompt="Set the supply pressure to {pressure_bar:g} bar (relative).")


def check_pressure(text: str, name: str) -> float:
    """The pressure of a name, within the muscles' rating."""
    p = float(text)
    if not 0 < p <= MAX_PRESSURE_BAR:
        raise NameError_(f"{name}: pressure {text} bar is outside the muscles' rating; "
                         f"allowed: {PRESSURE.allowed()} bar")
    return p


@dataclass(frozen=True)
class RunningName(VersionedName):
    """``p<bar>a<setting>sp<percent>[v<n>][suffix]``."""

    pressure_bar: float
    setting: float
    spindle_pct: int
    version: int | None = None
    suffix: str = ""

    protocol = "running"
    rig = "motor"

    @property
    def beta_deg(self) -> float:
        return facts.beta_deg(self.setting)

    @property
    def spindle_turns(self) -> float:
        return facts.spindle_turns(self.spindle_pct)

    @property
    def base(self) -> str:
        digits = fmt_number(self.setting).replace(".", "")
        return f"p{fmt_number(self.pressure_bar)}a{digits}sp{self.spindle_pct}"


    def parameters(self) -> dict:
        return {"pressure_bar": self.pressure_bar, "setting": self.setting,
                "beta_deg": self.beta_deg, "spindle_pct": self.spindle_pct,
                "spindle_turns": self.spindle_turns, "version": self.version}


#: how much of a recording each analysis reads at most [s]
ACCEL_S, RUNOUT_S = 10.0, 30.0


#: the two-valve motor's fill windows (``--on-1-deg`` ...): all four or none (the half-disc's)
WINDOW_KEYS = ("on_1_deg", "off_1_deg", "on_2_deg", "off_2_deg")
_WINDOW_HELP = {"on_1_deg": "muscle 1's fill window opens", "off_1_deg": "muscle 1's fill window closes",
                "on_2_deg": "muscle 2's fill window opens", "off_2_deg": "muscle 2's fill window closes"}
WINDOWS = tuple(Parameter(k, "deg", None, f"motor-2v: {_WINDOW_HELP[k]} at this crank angle "
                          "(all four or none: the half-disc's at the name's beta)", 0.0, 360.0,
                          exclusive_maximum=True)
                for k in WINDOW_KEYS)


#: the half-disc setting of the lab's throttle table, which the ``lab`` set is calibrated to
PRESHIFT_CALIBRATED = 0.5


class RunningKind(Kind):
    name = "running"
    rig = "motor"
    rigs = ("motor", "motor-2v")
    title = "Running test"
    family = "running-test"
    grammar = "p<bar>a<setting>sp<percent>[v<n>]"
    example = "p7a15sp86"
    setup_prompts = ("Mount both muscles and the flywheel; optocoupler supply off.",)
    #: motor-2v: no optocoupler, no half-disc (the fill windows are software, set by the run)
    rig_setup_prompts = {"motor-2v": ("Mount both muscles and the flywheel; both valves de-energised.",)}
    unprompted = {"motor-2v": ("setting",)}
    parameters = (
        PRESSURE,
        Parameter("spindle_pct", "%", None, "throttle spindle opening", 0, 100, type="int", option=False,
                  legend="sp{:g}",
                  prompt="Set the throttle spindle to {spindle_pct:g} % = {spindle_turns:.1f} turns open "
                         f"({facts.SPINDLE_TURNS:g} turns = 100 %)."),
        Parameter("setting", "1", None, "half-disc setting a (beta = a x "
                  f"{facts.BETA_DEG_PER_SETTING:g} deg)", 0.0, facts.MAX_SETTING, option=False,
                  prompt="Set the half-disc to {setting:g} (pre-shift beta = {beta_deg:g} deg)."),
        Parameter("rest_s", "s", 0.2, "rest before the start", 0.0, 60.0),
        Parameter("max_accel_s", "s", 5.0, "longest acceleration before steady", 0.1, 120.0),
        Parameter("steady_s", "s", 2.0, "steady recording window", 0.1, 600.0),
        Parameter("runout_s", "s", 3.0, f"run-out after switch-off (its figures need {facts.RUNOUT_FIGURES_S:g} s)", 0.0, 120.0),
        *WINDOWS,
    )
    figures = {
        "omega0_rpm": "omega0 [rpm]", "ripple_rpm": "delta-omega [rpm]", "non_uniformity": "lambda",
        "cycles_to_500rpm": "cycles to 500 rpm", "speed_rpm_at_0p16s": "n at 0.16 s [rpm]",
        "first_switch_s": "first switch after the start [s]",
        "half_turn_s": "shaft at 180 deg after the start [s]",
        "runout_theta": "run-out theta", "runout_damping_ratio": "run-out D",
        "runout_frequency_hz": "run-out f [Hz]",
        "air_per_rev_nl": "air per revolution [NL], --source sim",
    }
    sim_figures = ("air_per_rev_nl",)

    # -- names
    def claims(self, text: str) -> bool:
        return _NAME.match(text) is not None

    def resembles(self, text: str) -> bool:
        return "sp" in text

    def parse(self, text: str) -> RunningName:
        m = _NAME.match(text)
        if m is None:
            raise NameError_(f"not a running-test name: {text!r}; allowed: {self.grammar} (e.g. {self.example})")
        p = check_pressure(m["p"], text)
        digits = m["a"]
        setting = float(digits[0] + ("." + digits[1:] if len(digits) > 1 else ""))
        if setting > facts.MAX_SETTING:
            raise NameError_(f"{text}: half-disc setting a{digits} = {setting:g}; allowed: a0 to a25 "
                             f"(0 to {facts.MAX_SETTING:g}, beta 0 to {facts.beta_deg(facts.MAX_SETTING):g} deg)")
        sp = int(m["sp"])
        if sp > 100:
            raise NameError_(f"{text}: spindle opening sp{m['sp']} %; allowed: sp0 to sp100")
        suffix = m["suffix"] or ""
        if suffix and suffix not in SUFFIXES:
            raise NameError_(f"{text}: unknown suffix {suffix!r}; allowed: {', '.join(SUFFIXES)}")
        return RunningName(p, setting, sp, check_version(m["v"], text), suffix)

    # -- the protocol
    def protocol(self, name, values: dict) -> "RunningTest":
        return self.protocol_on(self.rig, name, values)

    def protocol_on(self, rig: str, name, values: dict) -> "RunningTest":
        """On the 5/2 motor the half-disc commutates; on motor-2v the windows (all four
        options, or none: the half-disc's at the name's beta) go to the rig."""
        from experiments.running import RunningTest
        return RunningTest(values["pressure_bar"], values["setting"], values["spindle_pct"],
                           rest_s=values["rest_s"], max_accel_s=values["max_accel_s"],
                           steady_s=values["steady_s"], runout_s=values["runout_s"],
                           commutation=commutation_of(rig, values))

    def recorded(self, values: dict, experiment) -> dict:
        """The run file's parameters: on motor-2v the windows used, on the 5/2 motor none."""
        out = {k: v for k, v in super().recorded(values, experiment).items() if k not in WINDOW_KEYS}
        windows = getattr(experiment, "commutation", None)
        return {**out, **windows.as_dict()} if windows is not None else out

    # -- analysis
    def analyze(self, run: "Recording", source: str, fig: "Figures") -> None:
        from pamrig.analyze import tacho_source
        from pamrig.instants import running_instants

        src = tacho_source(run, source, fig)
        if src is None:
            return
        ins = running_instants(run, src)   # the file's events, or found in the signal
        fig.detected = ins.detected
        _acceleration(run, src, ins, fig)
        steady_figures(run, src, ins, fig)
        air_figures(run, source, ins, fig)
        runout_figures(src, ins.switch_off_s, fig)

    def simulated_notes(self, values: dict, rig: str = "") -> list[str]:
        """The crank motor's model is faster with every step of pre-shift (docs/model.md): said at
        any half-disc setting but the lab's a05, where it is calibrated."""
        if (rig or self.rig) != "motor" or values.get("setting", PRESHIFT_CALIBRATED) == PRESHIFT_CALIBRATED:
            return []
        return ["the simulated rig runs faster with every step of pre-shift up to a25, the real rig is "
                "fastest near a05: speeds away from a05 are the model's, not the real rig's (docs/model.md)"]

    def headline(self, f: "Formatter") -> str:
        return (f"omega0 {f('omega0_rpm', '.1f')} rpm, ripple {f('ripple_rpm', '.1f')} rpm, "
                f"lambda {f('non_uniformity', '.4f')}, cycles to 500 rpm {f('cycles_to_500rpm', 'd')}, "
                f"n(0.16 s) {f('speed_rpm_at_0p16s', '.0f')} rpm, first switch {f('first_switch_s', '.3f')} s, "
                f"run-out theta {f('runout_theta', '.3f')} "
                f"D {f('runout_damping_ratio', '.4f')} f {f('runout_frequency_hz', '.2f')} Hz")

    # -- report
    def report_sections(self, run: "RunFile", fa: "FileAnalysis") -> list[str]:
        from pamrig import report as rp
        from pamrig.instants import first_instant

        parts = ["<h2>Speed</h2>" + rp.speed_plot(run)]
        ss = fa.details.get("steady")
        if ss is not None and ss.omega0_rpm is not None:
            parts.append("<h2>Steady state</h2>" + rp.steady_plot(run, ss))
            if run.has_sim:
                parts.append("<h2>Inside the simulated rig</h2>" + rp.internal_plot(run, ss.t_from_s, ss.omega0_rpm))
        t_off = first_instant(run, fa.detected, "switch_off")
        ro = fa.details.get("runout")
        if t_off is not None and ro is not None:
            end = min(run.n_samples() / run.sample_rate("tacho_v"), t_off + 60.0)
            parts.append("<h2>Run-out</h2>" + rp.ringdown_plot(run, ro, t_off, end, "run-out after switch-off"))
            img, peaks = rp.spectrum_plot(run, t_off, end)
            parts.append(img + rp.peaks_line(peaks))
        return parts

    def campaign_plot(self, rows: list) -> str | None:
        from pamrig import report as rp
        return rp.campaign_plot(rows, self, "spindle_pct", ("omega0_rpm", "non_uniformity"),
                                "throttle opening [%]", ("omega0 [rpm]", "lambda"))

    def setting_label(self, key: str, value) -> str:
        """The half-disc setting as the name writes it (``a05``, ``a2``); the others as declared."""
        if key == "setting" and isinstance(value, (int, float)):
            return "a" + fmt_number(value).replace(".", "")
        return super().setting_label(key, value)


KIND = RunningKind()


def commutation_of(rig: str, values: dict):
    """The fill windows of a run on ``rig`` (None on the 5/2 motor), or a one-line ParameterError."""
    from drivers.rigs.motor2v import Commutation

    given = [k for k in WINDOW_KEYS if values.get(k) is not None]
    flags = ", ".join("--" + k.replace("_", "-") for k in WINDOW_KEYS)
    if rig != "motor-2v":
        if given:
            raise ParameterError(f"--{given[0].replace('_', '-')}: the fill windows apply to the two-valve "
                                 f"motor (motor-2v) only; this run is on the {rig} (its half-disc sets them)")
        return None
    if not given:
        return Commutation.half_disc(facts.beta_deg(values["setting"]))
    if len(given) != len(WINDOW_KEYS):
        missing = [k for k in WINDOW_KEYS if k not in given]
        raise ParameterError(f"--{missing[0].replace('_', '-')} missing: give all four of {flags}, or none "
                             f"(the half-disc's windows)")
    try:
        return Commutation(*(float(values[k]) for k in WINDOW_KEYS))
    except ValueError as exc:
        raise ParameterError(str(exc)) from None


# ---------------------------------------------------------------- the analysis, section by section
ACC_KEYS = ("cycles_to_500rpm", "speed_rpm_at_0p16s", "first_switch_s", "half_turn_s")
SS_KEYS = ("omega0_rpm", "ripple_rpm", "non_uniformity")
RO_KEYS = ("runout_theta", "runout_damping_ratio", "runout_frequency_hz")


def _acceleration(run, src, ins, fig) -> None:
    """Section I: cycles to 500 rpm, the speed 0.16 s after the start, the first switch, the first half-turn."""
    from dataclasses import replace

    from pamrig import analysis as an
    from pamrig.analysis.direction import backwards
    from pamrig.analyze import optocoupler_edges

    if ins.start_s is None:
        fig.why(ACC_KEYS, "no start: not in the file's events, and the speed never leaves rest")
        return
    t_start, t_off = ins.start_s, ins.switch_off_s

    def accel():
        steady_from = ins.steady_from_s if ins.steady_from_s is not None else math.inf
        t_end = min(t_start + ACCEL_S, t_off if t_off is not None else math.inf, max(steady_from, t_start + 1.0))
        t, v = src.window(max(0.0, t_start - 0.05), t_end)
        switch_deg, no_switch = first_switch_angle_deg(run)
        acc = an.acceleration(t, v, t_start, src.fs, half_turn_times_s=optocoupler_edges(run, t[0], t_end),
                              switch_angle_deg=switch_deg)
        back = backwards(v if acc.t_to_500rpm_s is None else v[t <= t_start + acc.t_to_500rpm_s])
        if back and acc.cycles_to_500rpm is not None:   # the half-turns counted ran the wrong way
            acc = replace(acc, cycles_to_500rpm=None, t_to_500rpm_s=None)
            fig.why(("cycles_to_500rpm",), "no forward start to count" + back + " before it reached 500 rpm")
        fig.metrics.update(cycles_to_500rpm=acc.cycles_to_500rpm, speed_rpm_at_0p16s=acc.speed_rpm_at_0p16s,
                           first_switch_s=acc.first_switch_s, half_turn_s=acc.half_turn_s)
        fig.details["acceleration"] = acc
        fig.why(("cycles_to_500rpm",), "the speed never reached 500 rpm" + back)
        fig.why(("speed_rpm_at_0p16s",), "the recording ends before 0.16 s after the start")
        fig.why(("first_switch_s",), no_switch or f"the shaft never turned {switch_deg:g} deg forwards "
                                                  f"within {t_end - t_start:.2g} s of the start" + back)
        fig.why(("half_turn_s",), f"the shaft never turned 180 deg forwards within {t_end - t_start:.2g} s "
                                  f"of the start" + back)
    fig.attempt(ACC_KEYS, accel)


def windows_of(parameters: dict):
    """The fill windows (a :class:`drivers.rigs.motor2v.Commutation`) a two-valve running test's
    parameters give, None if they give none; ValueError, one line, if they give some of the
    four but not all, or windows that are none (a value that is not a number counts as not given)."""
    from drivers.rigs.motor2v import Commutation

    def number(v) -> bool:
        return isinstance(v, (int, float)) and not isinstance(v, bool)
    given = [k for k in WINDOW_KEYS if number(parameters.get(k))]
    if not given:
        return None
    if len(given) != len(WINDOW_KEYS):
        raise ValueError(f"{', '.join(given)} given but not {', '.join(k for k in WINDOW_KEYS if k not in given)}: "
                         f"the fill windows are all four or none")
    return Commutation(*(float(parameters[k]) for k in WINDOW_KEYS))


def first_switch_angle_deg(run) -> tuple[float | None, str | None]:
    """The angle from the rest position at which the valve first switches after the start:
    180 deg - beta for the half-disc, the end of muscle 2's fill window on motor-2v (the
    run's parameters, else its name); else None and why."""
    p = run.parameters or {}
    windows = None
    if all(p.get(k) is not None for k in WINDOW_KEYS):
        try:
            windows = windows_of(p)   # None if none of them is a number: then as a half-disc run
        except ValueError as exc:
            return None, f"the run's fill windows: {exc}"
    if windows is not None:
        if not windows.energised(0)[1]:   # muscle 2 is filled from the rest position on
            return None, (f"muscle 2's fill window [{windows.on_2_deg:g}, {windows.off_2_deg:g}) deg "
                          f"does not hold the rest position")
        return windows.off_2_deg, None
    beta = p.get("beta_deg")
    if beta is None and p.get("setting") is not None:
        beta = facts.beta_deg(float(p["setting"]))
    if beta is None:
        try:
            beta = facts.beta_deg(KIND.parse(run.name).setting)
        except NameError_:
            return None, "neither the run's parameters nor its name give the half-disc's beta"
    return 180.0 - float(beta), None


def steady_figures(run, src, ins, fig) -> None:
    """Section II: omega0, the ripple and lambda over the steady window."""
    from pamrig import analysis as an

    s_from, s_to = ins.steady_from_s, ins.steady_to_s
    if s_from is None or s_to is None or s_to <= s_from:
        timeout = [e.detail for e in run.events if e.kind in ("steady_timeout", "error")]
        if timeout:
            fig.why(SS_KEYS, "no steady state: " + timeout[0])
        else:
            from pamrig.analysis.direction import backwards
            t0 = ins.start_s or 0.0
            fig.why(SS_KEYS, "no steady window: not in the file's events, and the speed is nowhere steady"
                    + backwards(src.window(t0, t0 + ACCEL_S)[1]))
        return

    def steady():
        ss = an.steady_state(src.view(s_from, s_to), src.fs, t0_s=s_from)
        fig.metrics.update(omega0_rpm=ss.omega0_rpm, ripple_rpm=ss.ripple_rpm, non_uniformity=ss.non_uniformity)
        fig.details["steady"] = ss
        fig.why(SS_KEYS, f"no whole revolution in the steady window ({ss.revolutions} found)")
    fig.attempt(SS_KEYS, steady)


AIR_KEYS = ("air_per_rev_nl",)


def air_figures(run, source: str, ins, fig) -> None:
    """Normal litres drawn from the supply per crank revolution over the steady window
    (the simulated supply mass flow and crank angle; pamrig.analysis.air)."""
    from pamrig.analysis.air import air_per_revolution

    if "mdot_supply_kg_s" not in getattr(run, "sim_names", ()):
        fig.why(AIR_KEYS, "the air use comes from the simulated supply mass flow (/sim/mdot_supply_kg_s), "
                          "which this recording does not hold")
        return
    if source != "sim":
        fig.why(AIR_KEYS, "the air use comes from the simulated supply mass flow: analyze with --source sim")
        return
    s_from, s_to = ins.steady_from_s, ins.steady_to_s
    if s_from is None or s_to is None or s_to <= s_from:
        fig.why(AIR_KEYS, "no steady window to take the air use over")
        return

    def air():
        fs = run.sample_rate("mdot_supply_kg_s", "sim")
        a, b = int(round(s_from * fs)), int(round(s_to * fs))
        use = air_per_revolution(run.dataset("mdot_supply_kg_s", "sim")[a:b],
                                 run.dataset("crank_angle_rad", "sim")[a:b], fs)
        fig.metrics["air_per_rev_nl"] = use.air_per_rev_nl
        fig.details["air"] = use
        fig.why(AIR_KEYS, f"less than one revolution in the steady window ({use.revolutions:.2f})")
    fig.attempt(AIR_KEYS, air)


def runout_figures(src, t_off, fig) -> None:
    """Section III: the run-out's damping and frequency after the switch-off."""
    from pamrig import analysis as an
    from pamrig.analyze import ring_figures, ring_reason

    if t_off is None:
        fig.why(RO_KEYS, "no switch_off: not in the file's events, nor found in the signal")
        return

    def runout():
        t, v = src.window(t_off, t_off + RUNOUT_S)
        ro = an.runout(t, v, t_off, src.fs, rest=an.rest_level(src.window(0.0, an.REST_S)[1], src.fs))
        fig.metrics.update(ring_figures("runout_", ro))
        fig.details["runout"] = ro
        recorded = len(src) / src.fs - t_off
        short = (f": the recording ends {recorded:.2f} s after the switch-off (a run-out holds its figures after "
                 f"about {facts.RUNOUT_FIGURES_S:g} s)" if recorded < facts.RUNOUT_FIGURES_S else "")
        fig.why(RO_KEYS, ring_reason(ro, "run-out") + short)
    fig.attempt(RO_KEYS, runout)
