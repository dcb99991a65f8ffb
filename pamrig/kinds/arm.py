"""What the arm's kinds share: the name ``arm-<kind>[m<deg>|<deg>][v<n>]``, the valve-switch
figure, the operator's set-up and the report's plot of angle, pressures and valves.

The kinds themselves: :mod:`.arm_sequence`, :mod:`.arm_step`, :mod:`.arm_sine`.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from drivers.rigs.arm import MAX_ANGLE_DEG

from .base import Kind, NameError_, Parameter, VersionedName, check_version, fmt_number

if TYPE_CHECKING:  # pragma: no cover
    from pamrig.analyze import FileAnalysis, Figures
    from pamrig.runfile import Recording, RunFile

_NAME = re.compile(r"^arm-(?P<kind>[a-z]+?)(?P<m>m)?(?P<deg>\d+(?:\.\d+)?)?(?:v(?P<v>\d+))?$", re.ASCII)
#: the largest target a name may ask for, a degree inside the arm's reach [deg]
MAX_ARM_DEG = 27.0

TARGET = Parameter("target_deg", "deg", None, "target angle (m for minus in the name)", -MAX_ARM_DEG, MAX_ARM_DEG,
                   option=False)
SETUP = ("Open the supply to the arm's valve block; all four valves closed; arm free to move.",)
SWITCHES = {"valve_switches_per_s": "valve switches per s"}


@dataclass(frozen=True)
class ArmName(VersionedName):
    """``arm-sequence``, ``arm-step<deg>``, ``arm-sine<deg>`` (``m`` = minus) ``[v<n>]``."""

    kind: str
    target_deg: float | None = None
    version: int | None = None

    rig = "arm"
    suffix = ""
    #: the arm's supply is the configured one, below the muscles' rating
    pressure_bar = None

    @property
    def protocol(self) -> str:
        return f"arm-{self.kind}"

    @property
    def base(self) -> str:
        if self.target_deg is None:
            return f"arm-{self.kind}"
        sign = "m" if self.target_deg < 0 else ""
        return f"arm-{self.kind}{sign}{fmt_number(abs(self.target_deg))}"


    def parameters(self) -> dict:
        return {"kind": self.kind, "target_deg": self.target_deg, "version": self.version}


class ArmKind(Kind):
    """An arm kind: ``arm-<short>`` with a target angle when ``takes_angle``."""

    rig = "arm"
    family = "arm experiment"
    short: str = ""
    takes_angle = True
    setup_prompts = SETUP

    def claims(self, text: str) -> bool:
        return text.startswith(f"arm-{self.short}")

    def resembles(self, text: str) -> bool:
        return text.startswith("arm")

    def parse(self, text: str) -> ArmName:
        m = _NAME.match(text)
        if m is None or m["kind"] != self.short:
            angle = f" (m for minus, up to {MAX_ARM_DEG:g} deg)" if self.takes_angle else ""
            raise NameError_(f"not an {self.family} name: {text!r}; allowed: {self.grammar}{angle}")
        version = check_version(m["v"], text)
        if not self.takes_angle:
            if m["deg"] or m["m"]:
                raise NameError_(f"{text}: {self.name} takes no angle")
            return ArmName(self.short, None, version)
        if not m["deg"]:
            raise NameError_(f"{text}: {self.name} needs a target angle, e.g. {self.name}20 or {self.name}m20")
        deg = float(m["deg"]) * (-1 if m["m"] else 1)
        if deg == 0:
            raise NameError_(f"{text}: {self.name} to 0 deg moves nothing; allowed: a target above 0 up to "
                             f"{MAX_ARM_DEG:g} deg, e.g. {self.name}20 or {self.name}m20")
        if abs(deg) > MAX_ARM_DEG:
            raise NameError_(f"{text}: target {deg:g} deg; allowed: {TARGET.allowed()} deg "
                             f"(the arm reaches +-{MAX_ANGLE_DEG:.1f} deg at most)")
        return ArmName(self.short, deg, version)

    # -- analysis
    def analyze(self, run: "Recording", source: str, fig: "Figures") -> None:
        from pamrig.analyze import MIN_SAMPLES

        if "angle_deg" not in run.signal_names:
            fig.why(fig.keys, "no angle_deg signal in the file")
            return
        if run.n_samples("angle_deg") < MIN_SAMPLES:
            fig.why(fig.keys, f"only {run.n_samples('angle_deg')} sample(s) recorded")
            return
        import numpy as np

        a = run.signal("angle_deg").astype(float)
        t = np.arange(len(a)) / run.sample_rate("angle_deg")
        switches = np.array(run.event_times("valve"))
        targets = [e for e in run.events if e.kind == "target"]
        fig.attempt(fig.keys, lambda: self.arm_figures(run, t, a, switches, targets, fig))

    def arm_figures(self, run: "Recording", t: Any, angle: Any, switches: Any, targets: list, fig: "Figures") -> None:
        """The figures from the angle ``angle(t)``, the valve-event times and the target events."""

    def target(self, run: "Recording", t: Any) -> Any:
        """The target angle at the times ``t``, or None when the run has no target."""
        return None

    def report_sections(self, run: "RunFile", fa: "FileAnalysis") -> list[str]:
        from pamrig import report as rp
        return ["<h2>Angle, pressures, valves</h2>" + rp.arm_plot(run, self.target)]


def first_target(run: "Recording") -> tuple[float, float] | None:
    """``(t_s, degrees)`` of the run's first target event."""
    targets = [e for e in run.events if e.kind == "target"]
    return (targets[0].t_s, float(targets[0].detail)) if targets else None
