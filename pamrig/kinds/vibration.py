"""The vibration test ``p<bar>a<degrees>[v<n>]``, e.g. ``p8a40v1``: one muscle as an air spring.

Here ``a`` is the initial displacement in degrees. The protocol is
:class:`experiments.vibration.VibrationTest` (a triggered ring-down); the figures are
the ring-down's logarithmic decrement, Lehr damping and natural frequency.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from drivers.rigs import motor as facts

from .base import (
    Kind,
    NameError_,
    Parameter,
    ParameterError,
    VersionedName,
    check_version,
    fmt_number,
)
from .running import NUM, PRESSURE, check_pressure

if TYPE_CHECKING:  # pragma: no cover
    from experiments.vibration import VibrationTest
    from pamrig.analyze import Figures, FileAnalysis
    from pamrig.runfile import Recording, RunFile

    from .base import Formatter

_NAME = re.compile(rf"^p(?P<p>{NUM})a(?P<a>\d+)(?:v(?P<v>\d+))?$", re.ASCII)
#: how much of a recording the ring-down analysis reads at most [s]
RINGDOWN_S = 20.0
#: how long before the wait for the release ends the simulated operator must let go: the slowest
#: release the test takes (16 deg at 4 bar) passes the trigger 7 ms after it (chosen) [s]
RELEASE_MARGIN_S = 0.1

#: the largest initial displacement: at 180 deg the crank is at its other dead point [deg]
MAX_DISPLACEMENT_DEG = 179
#: the initial displacement, from the name: its floor is what the ring-down needs (drivers.rigs.motor)
DISPLACEMENT = Parameter(
    "displacement_deg", "deg", None,
    f"initial displacement of the shaft (below {facts.MIN_DISPLACEMENT_DEG} deg the swing back of a "
    f"release at {facts.VIBRATION_PRESSURES_BAR[0]:g} bar is lost in the tacho's noise: no decrement)",
    facts.MIN_DISPLACEMENT_DEG, MAX_DISPLACEMENT_DEG, type="int", option=False, legend="a{:g}",
    prompt="Turn the shaft by {displacement_deg:g} deg and hold it; let go once the trigger is armed.")


@dataclass(frozen=True)
class VibrationName(VersionedName):
    """``p<bar>a<degrees>[v<n>]``."""

    pressure_bar: float
    displacement_deg: int
    version: int | None = None

    protocol = "vibration"
    rig = "motor"
    suffix = ""

    @property
    def base(self) -> str:
        return f"p{fmt_number(self.pressure_bar)}a{self.displacement_deg}"


    def parameters(self) -> dict:
        return {"pressure_bar": self.pressure_bar, "displacement_deg": self.displacement_deg,
                "version": self.version}


class VibrationKind(Kind):
    name = "vibration"
    rig = "motor"
    rigs = ("motor", "motor-2v")
    title = "Vibration test"
    grammar = "p<bar>a<degrees>[v<n>]"
    example = "p8a40"
    setup_prompts = ("Remove muscle 2 and the flywheel; optocoupler supply off (muscle 1 on supply).",)
    #: motor-2v: no optocoupler; the run energises valve 1 to put muscle 1 on supply
    rig_setup_prompts = {"motor-2v": ("Remove muscle 2 and the flywheel; both valves de-energised "
                                      "(the run puts muscle 1 on supply through valve 1).",)}
    parameters = (
        PRESSURE,
        DISPLACEMENT,
        Parameter("pre_trigger_s", "s", 0.1, "kept before the trigger", 0.0, 5.0),
        Parameter("ringdown_s", "s", 1.5, "recorded after the trigger", 0.1, 60.0),
        Parameter("wait_s", "s", 120.0, "longest wait for the release", 0.1, 3600.0),
        Parameter("release_after_s", "s", 0.5, "simulated rig: the operator lets go after", 0.0, 3600.0),
        Parameter("trigger_rpm", "rpm", 20.0, "trigger level of the speed's magnitude", 0.0, 1000.0, option=False),
    )
    figures = {"theta": "theta (log decrement)", "damping_ratio": "D (Lehr)", "frequency_hz": "f [Hz]"}
    #: a ring-down without its figures is no vibration test: the run is failed, with the reason
    essential_figures = ("theta", "damping_ratio", "frequency_hz")

    # -- names
    def claims(self, text: str) -> bool:
        return _NAME.match(text) is not None

    def parse(self, text: str) -> VibrationName:
        m = _NAME.match(text)
        if m is None:
            raise NameError_(f"not a vibration-test name: {text!r}; allowed: {self.grammar} (e.g. {self.example})")
        p = check_pressure(m["p"], text)
        d = int(m["a"])
        if not facts.MIN_DISPLACEMENT_DEG <= d <= MAX_DISPLACEMENT_DEG:
            raise NameError_(f"{text}: displacement a{m['a']} deg; allowed: {DISPLACEMENT.allowed()} deg "
                             f"(below {facts.MIN_DISPLACEMENT_DEG} deg the swing back of a release at "
                             f"{facts.VIBRATION_PRESSURES_BAR[0]:g} bar is lost in the tacho's noise; at 180 deg "
                             f"the crank is at its other dead point)")
        return VibrationName(p, d, check_version(m["v"], text))

    def check_simulated(self, values: dict) -> None:
        """The simulated operator lets go before the wait for the release ends, with time for
        the swing to pass the trigger (:data:`RELEASE_MARGIN_S`)."""
        release, wait = values["release_after_s"], values["wait_s"]
        if release > wait - RELEASE_MARGIN_S:
            raise ParameterError(f"--release-after-s {release:g} with --wait-s {wait:g}: the simulated operator "
                                 f"lets go too late for the wait for the release; allowed: --release-after-s "
                                 f"up to --wait-s minus {RELEASE_MARGIN_S:g} s ({max(0.0, wait - RELEASE_MARGIN_S):g})")

    # -- the protocol
    def protocol(self, name, values: dict) -> "VibrationTest":
        return self.protocol_on(self.rig, name, values)

    def protocol_on(self, rig: str, name, values: dict) -> "VibrationTest":
        """On motor-2v valve 1 puts muscle 1 on supply (the 5/2 valve does it de-energised)."""
        from experiments.vibration import VibrationTest
        return VibrationTest(values["pressure_bar"], values["displacement_deg"],
                             pre_trigger_s=values["pre_trigger_s"], ringdown_s=values["ringdown_s"],
                             wait_s=values["wait_s"], trigger_rpm=values["trigger_rpm"],
                             release_after_s=values["release_after_s"], two_valves=rig == "motor-2v")

    # -- analysis
    def analyze(self, run: "Recording", source: str, fig: "Figures") -> None:
        from pamrig import analysis as an
        from pamrig.analyze import RING_KEYS, ring_figures, ring_reason, tacho_source
        from pamrig.instants import vibration_trigger

        src = tacho_source(run, source, fig)
        if src is None:
            return
        t0, fig.detected = vibration_trigger(run, src)   # the file's event, or found in the signal
        if t0 is None:
            why = [e.detail for e in run.events if e.kind == "no_trigger"]
            fig.why(fig.keys, "no release: " + (why[0] if why else "no trigger in the file's events nor in the signal"))
            return

        def ring():
            t, v = src.window(t0, t0 + RINGDOWN_S)
            rest = an.rest_level(src.window(0.0, min(t0, an.REST_S))[1], src.fs)
            r = an.analyze_ringdown(t, v, fs=src.fs, rest_level=rest, first_swing=True)
            fig.metrics.update(ring_figures("", r))
            fig.details["ringdown"] = r
            fig.why(RING_KEYS, ring_reason(r, "ring-down"))
        fig.attempt(RING_KEYS, ring)

    def unfinished(self, fa: FileAnalysis, values: dict) -> str | None:
        """A ring-down that gave none of its figures: why, and below the lab's pressures that the
        muscle's spring may be too weak against the shaft's friction."""
        if super().unfinished(fa, values) is None:
            return None
        why = "; ".join(dict.fromkeys(fa.reasons.get(k, "not found") for k in self.essential_figures))
        low = facts.VIBRATION_PRESSURES_BAR[0]
        weak = (f" (below {low:g} bar the muscle's spring is weak against the shaft's friction: the lab rings "
                f"it down at {low:g} to {facts.VIBRATION_PRESSURES_BAR[1]:g} bar)"
                if values.get("pressure_bar", low) < low else "")
        return f"the ring-down gave no theta, D nor f: {why}{weak}"

    def headline(self, f: "Formatter") -> str:
        return f"theta {f('theta', '.3f')}, D {f('damping_ratio', '.4f')}, f {f('frequency_hz', '.2f')} Hz"

    # -- report
    def report_sections(self, run: "RunFile", fa: "FileAnalysis") -> list[str]:
        from pamrig import report as rp
        from pamrig.instants import first_instant

        parts = ["<h2>Speed</h2>" + rp.speed_plot(run)]
        if "ringdown" in fa.details:
            trig = first_instant(run, fa.detected, "trigger")
            t0 = trig if trig is not None else 0.0
            end = min(run.n_samples() / run.sample_rate("tacho_v"), t0 + 60.0)
            parts.append("<h2>Ring-down</h2>" + rp.ringdown_plot(run, fa.details["ringdown"], t0, end, "ring-down"))
            img, peaks = rp.spectrum_plot(run, t0, end)
            parts.append(img + rp.peaks_line(peaks))
        return parts

    def campaign_plot(self, rows: list) -> str | None:
        from pamrig import report as rp
        return rp.campaign_plot(rows, self, "pressure_bar", ("frequency_hz", "damping_ratio"),
                                "pressure [bar]", ("f [Hz]", "D"))


KIND = VibrationKind()
