"""The crank motor (rig A): its roles, safe outputs, wiring, manual settings and constants.

Sources: the lab's description of the rig (docs/model.md, docs/wiring.md).
"""

from __future__ import annotations

from dataclasses import dataclass

#: roles, with the kinds of channel each may be wired to
ROLES: dict[str, tuple[str, ...]] = {
    "tacho": ("ai",),
    "optocoupler": ("ai", "di"),
    "optocoupler_supply": ("do",),
    "valve": ("do",),
}
#: safe state: optocoupler supply off (the motor stops) and the valve coil off
SAFE_OUTPUTS = {"optocoupler_supply": False, "valve": False}
#: the serial board's pins (docs/serial-protocol.md)
BOARD_PINS = {"tacho": "adc0", "optocoupler": "adc1", "optocoupler_supply": "out0", "valve": "out1"}
#: the lab's wiring on the USB-6009 (docs/wiring.md): role -> Channel fields
DEFAULT_CHANNELS: dict[str, dict] = {
    "tacho": {"kind": "ai", "channel": "Dev1/ai0", "range_v": 5.0, "terminal": "diff"},
    "optocoupler_supply": {"kind": "do", "channel": "Dev1/port0/line0"},
}
#: the datasets of the roles recorded under a name of their own (others: ``<role>_<units>``)
SIGNAL_NAMES = {"tacho": "tacho_v", "optocoupler": "optocoupler"}


def signal_attrs(role: str, wiring) -> tuple[tuple[str, float], ...]:
    """Attributes stored with a named signal: the tacho's constant, to turn volts into rpm."""
    return (("rpm_per_volt", wiring.rpm_per_volt),) if role == "tacho" else ()


#: the order of the emulated board's ADC channels and outputs
BOARD_ADC = ("tacho", "optocoupler")
BOARD_OUT = ("optocoupler_supply", "valve")

#: the lab sampled the tacho at 47 kHz (measured setup; USB-6009: 48 kS/s at most) [Hz]
TACHO_RATE_HZ = 47_000.0
SAMPLE_RATE_HZ = TACHO_RATE_HZ
#: the slowest tacho rate the analysis honours: its figures come after a 200 Hz low-pass, and
#: the noise that leaves grows as the rate falls (fewer samples to average). At 5 kS/s every
#: figure of the running and vibration tests stays within 4 % of 47 kS/s's (the slowest run's
#: ripple, p5a05sp43, reads 4 % high; D and f of a 16 deg release at 5 bar within 2 and 5 %); at
#: 2 kS/s that ripple reads 8 % high and the second swing of a 14 deg release at 5 bar is lost in
#: the noise; at 1 S/s the ripple reads 0 (simulated rig, 8 to 16 noise seeds each) [Hz]
MIN_SAMPLE_RATE_HZ = 5_000.0
#: why, for the message that refuses a slower rate
MIN_SAMPLE_RATE_WHY = "the noise left after the tacho's 200 Hz low-pass changes its figures"
#: the tachogenerator's constant k_n (datasheet of the lab's tacho) [rpm/V]
RPM_PER_VOLT = 713.0
#: read about ten blocks a second (NI's advice for the USB-6009) [s]
BLOCK_S = 0.1
#: the throttle spindle: 14 turns from closed (0 %) to fully open (100 %) (measured) [turns]
SPINDLE_TURNS = 14.0
#: the shortest run-out after a switch-off that holds its figures (D and f from three usable
#: peaks) at the slowest ring the motor shows, about 3 Hz at 5 bar with the flywheel (chosen,
#: from simulated run-outs at 5-8 bar) [s]
RUNOUT_FIGURES_S = 2.0
#: the shortest ring-down after a vibration test's trigger that holds its figures: the lab's
#: worked example reads 8 periods, 0.86 s of the slowest ring (9.3 Hz at 5 bar) (chosen) [s]
RINGDOWN_FIGURES_S = 1.0
#: the pressures the lab rings the shaft down at; below them the muscle's spring is weak against
#: the shaft's dry friction (simulated: at 4 bar a 20 deg release gives no decrement, at 3 bar
#: not even a 90 deg one reaches a decrement, at 2 bar the shaft does not move) [bar]
VIBRATION_PRESSURES_BAR = (5.0, 8.0)
#: the smallest initial displacement of a vibration test whose ring-down gives its figures at
#: 5 to 8 bar. At 5 bar the friction takes the largest share of each swing: a 12 deg release has
#: no second swing above the tacho's noise at 47 kS/s, a 14 deg one loses it in 2 of 16 runs at
#: 5 kS/s (MIN_SAMPLE_RATE_HZ); from 16 deg every run at 5 to 8 bar and 5 to 47 kS/s has it, its
#: second swing (22 rpm at 5 bar) twice what a decrement needs at 5 kS/s. At 1 deg even the
#: release swing at 8 bar stays under the 20 rpm trigger (5 rpm) (simulated rig, lab set) [deg]
MIN_DISPLACEMENT_DEG = 16
#: the half-disc setting a = 0 to 2.5 spans the pre-shift beta = 0 to 80 deg [deg per unit]
BETA_DEG_PER_SETTING = 32.0
#: the half-disc scale's largest setting (beta = 80 deg)
MAX_SETTING = 2.5
#: the rig's configurations
CONFIGURATIONS = ("running", "vibration")


def spindle_turns(spindle_pct: float) -> float:
    """Turns of the throttle spindle open at ``spindle_pct`` percent."""
    return spindle_pct / 100.0 * SPINDLE_TURNS


def beta_deg(setting: float) -> float:
    """The half-disc pre-shift [deg] of a setting ``a``."""
    return setting * BETA_DEG_PER_SETTING


@dataclass(frozen=True)
class MotorManualSettings:
    """What the operator sets by hand on the motor before a run (every field is required).

    ``release_after_s``: the simulated operator lets go of the shaft this long after the
    trigger is armed (vibration test); ``None`` when nobody lets go (running test).
    """

    configuration: str
    pressure_bar: float
    spindle_pct: float
    beta_deg: float
    displacement_deg: float
    release_after_s: float | None

    def __post_init__(self) -> None:
        if self.configuration not in CONFIGURATIONS:
            raise ValueError(f"configuration {self.configuration!r}; allowed: {', '.join(CONFIGURATIONS)}")
