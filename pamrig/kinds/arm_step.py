"""``arm-step<deg>``: closed-loop position control to a step, e.g. ``arm-step20``, ``arm-stepm20``.

The protocol is :class:`experiments.arm.ArmClosedLoop` with the controller ``--controller``
names (``experiments.arm_control.CONTROLLERS``; the predictive one by default).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, ClassVar

from .arm import SWITCHES, TARGET, ArmKind, first_target
from .base import Parameter

if TYPE_CHECKING:  # pragma: no cover
    from experiments.arm import ArmClosedLoop
    from pamrig.analyze import Figures
    from pamrig.runfile import Recording

    from .base import Formatter

PRE = Parameter("pre_s", "s", 2.0, "settling at 0 deg before the target", 0.0, 60.0)
#: the shortest hold that holds a step's figures (chosen): a step settles in under 0.5 s
#: (docs/arm.md's target; at the defaults 0.26 s at 27 deg, the largest target, measured),
#: and it counts as settled once the arm has then stayed in the band for
#: pamrig.analysis.arm.MIN_HELD_S (0.5 s), the window of the steady-state error and the
#: hold's switching rate; a 0.5 s hold at +20 deg (settled at 0.19 s) has none of these [s]
MIN_HOLD_S = 1.0
HOLD = Parameter("hold_s", "s", 4.0, "time on the target (a step's figures need the arm settled, then 0.5 s "
                 "held; a sine's, one period)", MIN_HOLD_S, 600.0)
#: the names of ``experiments.arm_control.CONTROLLERS`` (a test keeps them equal; this module stays light)
CONTROLLER = Parameter("controller", "", "predictive", "the valve controller (docs/arm.md)", type="choice",
                       choices=("predictive", "threeposition"))


class ArmStepKind(ArmKind):
    name = "arm-step"
    short = "step"
    title = "arm-step"
    grammar = "arm-step<deg>[v<n>]"
    example = "arm-stepm20"
    parameters: ClassVar[tuple[Parameter, ...]] = (TARGET, PRE, HOLD, CONTROLLER)
    figures = {"rise_time_s": "rise time [s]", "overshoot_deg": "overshoot [deg]",
               "steady_state_error_deg": "steady-state error [deg]",
               "settling_time_s": "settling time (+-1 deg) [s]", **SWITCHES,
               "hold_switches_per_s": "valve switches per s over the hold"}
    required_figures: ClassVar[tuple[str, ...]] = ("settling_time_s", "steady_state_error_deg", "hold_switches_per_s")

    def protocol(self, name, values: dict) -> "ArmClosedLoop":
        from experiments.arm import ArmClosedLoop
        from experiments.arm_control import make_controller
        return ArmClosedLoop(self.short, values["target_deg"], pre_s=values["pre_s"], hold_s=values["hold_s"],
                             controller=make_controller(values["controller"]),
                             **{k: values[k] for k in ("period_s",) if k in values})

    def arm_figures(self, run: "Recording", t: Any, angle: Any, switches: Any, targets: list, fig: "Figures") -> None:
        from pamrig import analysis as an
        from pamrig.analysis.arm import MIN_HELD_S

        if not targets:
            fig.why(fig.keys, "no target event in the file")
            return
        r = an.step_response(t, angle, targets[0].t_s, float(targets[0].detail), switches)
        fig.metrics.update(rise_time_s=r.rise_time_s, overshoot_deg=r.overshoot_deg,
                           steady_state_error_deg=r.steady_state_error_deg, settling_time_s=r.settling_time_s,
                           valve_switches_per_s=r.valve_switches_per_s, hold_switches_per_s=r.hold_switches_per_s)
        fig.why(("settling_time_s", "steady_state_error_deg", "hold_switches_per_s"),
                f"the arm did not settle: it did not stay within +-1 deg of the target for the last "
                f"{MIN_HELD_S:g} s or more of the recording")
        fig.details["step"] = r

    def target(self, run: "Recording", t: Any) -> Any:
        import numpy as np

        first = first_target(run)
        return None if first is None else np.where(t >= first[0], first[1], 0.0)

    def headline(self, f: "Formatter") -> str:
        return (f"rise time {f('rise_time_s', '.3f')} s, overshoot {f('overshoot_deg', '.2f')} deg, "
                f"steady-state error {f('steady_state_error_deg', '.2f')} deg, settled after "
                f"{f('settling_time_s', '.2f')} s, {f('valve_switches_per_s', '.1f')} valve switches/s, "
                f"{f('hold_switches_per_s', '.1f')}/s over the hold")


KIND = ArmStepKind()
