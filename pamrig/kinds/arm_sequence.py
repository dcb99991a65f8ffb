"""``arm-sequence``: the open-loop valve schedule (the published run by default, or ``--schedule``).

The protocol is :class:`experiments.arm.ArmSequence`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .arm import SWITCHES, ArmKind
from .base import Parameter, ParameterError

if TYPE_CHECKING:  # pragma: no cover
    from experiments.arm import ArmSequence
    from pamrig.analyze import Figures
    from pamrig.runfile import Recording

    from .base import Formatter


class ArmSequenceKind(ArmKind):
    name = "arm-sequence"
    short = "sequence"
    takes_angle = False
    title = "arm-sequence"
    grammar = "arm-sequence[v<n>]"
    example = "arm-sequence"
    parameters = (
        Parameter("duration_s", "s", 10.0, "length of the run", 0.1, 3600.0),
        Parameter("schedule", "", None, "a valve schedule file (lines 't_s, valve, open|close')", type="path"),
    )
    figures = SWITCHES

    def protocol(self, name, values: dict) -> "ArmSequence":
        from experiments.arm import ArmSequence, load_schedule

        exp = ArmSequence(duration_s=values["duration_s"])
        if values.get("schedule") is not None:
            try:
                exp.schedule = tuple(load_schedule(values["schedule"]))
            except (OSError, ValueError) as exc:
                raise ParameterError(f"--schedule: {exc}") from None
        late = [t for t, _valve, _open in exp.schedule if t >= exp.duration_s]
        if late:
            which = "--schedule" if values.get("schedule") is not None else "the published schedule"
            raise ParameterError(f"{which}: a command at t = {late[0]:g} s, after the run's end "
                                 f"(--duration-s {exp.duration_s:g}); allowed: commands before the end, "
                                 f"or a --duration-s above {max(late):g}")
        return exp

    def recorded(self, values: dict, experiment: Any) -> dict:
        return {**super().recorded(values, experiment), "schedule": [list(r) for r in experiment.schedule]}

    def arm_figures(self, run: "Recording", t: Any, angle: Any, switches: Any, targets: list, fig: "Figures") -> None:
        if len(t):
            fig.metrics["valve_switches_per_s"] = float(len(switches) / (len(t) / run.sample_rate("angle_deg")))

    def headline(self, f: "Formatter") -> str:
        return f"{f('valve_switches_per_s', '.2f')} valve commands/s"


KIND = ArmSequenceKind()
