"""``arm-sine<deg>``: closed-loop tracking of ``deg sin(2 pi t / period_s)``, e.g. ``arm-sine15``.

The protocol is :class:`experiments.arm.ArmClosedLoop` with the controller ``--controller``
names (the predictive one by default).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

from .arm import SWITCHES, TARGET
from .arm_step import CONTROLLER, HOLD, PRE, ArmStepKind
from .base import ExperimentName, Parameter, ParameterError

if TYPE_CHECKING:  # pragma: no cover
    from pamrig.analyze import Figures
    from pamrig.runfile import Recording

    from .base import Formatter

DEFAULT_PERIOD_S = 4.0
#: the shortest period whose figures hold (chosen): the tracking figures leave out the first
#: half period as the start-up, which has to hold the arm's settling from rest (under 0.5 s,
#: docs/arm.md's target); measured at 15 deg: 0.72 deg rms at 1 s, 8.2 deg at 0.5 s [s]
MIN_PERIOD_S = 1.0
PERIOD = Parameter("period_s", "s", DEFAULT_PERIOD_S, "period of the sine (the first half period is the "
                   "start-up, left out of the figures)", MIN_PERIOD_S, 600.0)


class ArmSineKind(ArmStepKind):
    name = "arm-sine"
    short = "sine"
    title = "arm-sine"
    grammar = "arm-sine<deg>[v<n>]"
    example = "arm-sine15"
    parameters = (TARGET, PRE, HOLD, PERIOD, CONTROLLER)
    figures = {"tracking_rms_deg": "tracking error rms [deg]", "tracking_max_error_deg": "tracking error max [deg]",
               **SWITCHES}

    required_figures = ("tracking_rms_deg", "tracking_max_error_deg")

    def values(self, name: ExperimentName, given: dict) -> dict:
        """As every kind's, and the hold at least one period: the figures are taken after the
        first half period and need the next one, a whole swing (at 4 s and 15 deg: 0.10 deg
        rms over a quarter period, 0.115 over a half, 0.110 over 1.5 periods)."""
        values = super().values(name, given)
        if values["hold_s"] < values["period_s"]:
            default = " (the default)" if given.get("period_s") is None else ""
            raise ParameterError(f"--hold-s {values['hold_s']:g}: allowed {values['period_s']:g} to "
                                 f"{HOLD.maximum:g} with --period-s {values['period_s']:g}{default} (the tracking "
                                 f"figures start after the first half period and need the next half period)")
        return values

    def _period(self, run: "Recording") -> float:
        return float(run.parameters.get("period_s", DEFAULT_PERIOD_S))

    def arm_figures(self, run: "Recording", t: Any, angle: Any, switches: Any, targets: list, fig: "Figures") -> None:
        from pamrig import analysis as an

        if not targets:
            fig.why(fig.keys, "no target event in the file")
            return
        t0, amp, period = targets[0].t_s, float(targets[0].detail), self._period(run)
        tr = an.sine_tracking(t, angle, t0, amp, period, switches)
        fig.metrics.update(tracking_rms_deg=tr.rms_deg, tracking_max_error_deg=tr.max_error_deg,
                           valve_switches_per_s=tr.valve_switches_per_s)
        fig.why(("tracking_rms_deg", "tracking_max_error_deg"), "the recording ends within the first half period")
        fig.details["tracking"] = tr

    def target(self, run: "Recording", t: Any) -> Any:
        import numpy as np

        targets = [e for e in run.events if e.kind == "target"]
        if not targets:
            return None
        t0, amp = targets[0].t_s, float(targets[0].detail)
        return np.where(t >= t0, amp * np.sin(2 * np.pi * (t - t0) / self._period(run)), 0.0)

    def headline(self, f: "Formatter") -> str:
        return (f"tracking error {f('tracking_rms_deg', '.2f')} deg rms, "
                f"{f('valve_switches_per_s', '.1f')} valve switches/s")


KIND = ArmSineKind()
