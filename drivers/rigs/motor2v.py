"""The crank motor with two 3/2 valves and a quadrature encoder (rig A, variant ``motor-2v``).

The lab's report names it as the motor's future work: "independent triggering of each
muscle via two directional valves and a better measurement of the state of the
crankshaft". Each muscle has its own 3/2 valve (energised: the muscle on supply through
the throttle; de-energised: vented), and an incremental encoder on the crankshaft gives
its angle. The board (or the simulated rig) commutates the valves itself from the
encoder count, each muscle inside its fill window (:class:`Commutation`); the host sets
the windows and switches commutation on and off (:class:`drivers.protocols.SupportsCommutation`).

Angles are crank angles ``alpha`` as docs/model.md defines them (encoder count 0 at
``alpha = 0``, counting up in the direction of rotation).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from . import motor

#: roles, with the kinds of channel each may be wired to (``ci``: a counter input)
ROLES: dict[str, tuple[str, ...]] = {
    "tacho": ("ai",),
    "encoder": ("ci",),
    "valve_1": ("do",),
    "valve_2": ("do",),
}
#: safe state: both valves de-energised (both muscles vented; commutation off)
SAFE_OUTPUTS = {"valve_1": False, "valve_2": False}
#: the serial board's pins (docs/serial-protocol.md, version 2)
BOARD_PINS = {"tacho": "adc0", "encoder": "enc0", "valve_1": "out0", "valve_2": "out1"}
#: the variant runs on a serial board only (docs/wiring.md): its default wiring names board pins
DEFAULT_CHANNELS: dict[str, dict] = {
    "tacho": {"kind": "ai", "channel": "adc0", "range_v": 5.0, "terminal": "diff"},
    "encoder": {"kind": "ci", "channel": "enc0", "units": "count"},
    "valve_1": {"kind": "do", "channel": "out0"},
    "valve_2": {"kind": "do", "channel": "out1"},
}
SIGNAL_NAMES = {"tacho": "tacho_v", "encoder": "encoder_counts"}
#: the unwrapped count grows without bound: double precision holds every count exactly (to 2^53)
SIGNAL_DTYPES = {"encoder": "<f8"}


def signal_attrs(role: str, wiring) -> tuple[tuple[str, float], ...]:
    """Attributes stored with a named signal: the tacho's constant; the encoder's counts per turn."""
    if role == "tacho":
        return (("rpm_per_volt", wiring.rpm_per_volt),)
    if role == "encoder":
        return (("counts_per_rev", float(COUNTS_PER_REV)),)
    return ()


BOARD_ADC = ("tacho",)
BOARD_OUT = ("valve_1", "valve_2")

SAMPLE_RATE_HZ = motor.TACHO_RATE_HZ
#: the tacho's figures as on the 5/2 motor's (at 2 kS/s the held speed's ripple grows by 6 %, p7sp86n600) [Hz]
MIN_SAMPLE_RATE_HZ = motor.MIN_SAMPLE_RATE_HZ
MIN_SAMPLE_RATE_WHY = motor.MIN_SAMPLE_RATE_WHY
RPM_PER_VOLT = motor.RPM_PER_VOLT
#: the host reads 20 blocks a second: the speed controller's update rate [s]
BLOCK_S = 0.05
#: an incremental encoder of 1000 lines, counted on all four quadrature edges (chosen) [1/rev]
ENCODER_LINES = 1000
COUNTS_PER_REV = 4 * ENCODER_LINES
#: the configurations of the variant (the vibration test needs only muscle 1 on supply)
CONFIGURATIONS = motor.CONFIGURATIONS


def count_of(angle_deg: float) -> int:
    """The encoder count at or below ``angle_deg`` within one turn (0 to COUNTS_PER_REV - 1)."""
    return int(math.floor((angle_deg % 360.0) / 360.0 * COUNTS_PER_REV)) % COUNTS_PER_REV


@dataclass(frozen=True)
class Commutation:
    """Each muscle's fill window in crank angle [deg]: valve k energised for
    ``alpha`` in ``[on_k, off_k)`` modulo 360 (a window may wrap through 0).

    The 5/2 valve and the half-disc fill each muscle for exactly a half-turn, one after
    the other (:meth:`half_disc`); two valves may overlap the windows or leave a gap.
    Windows are honoured at encoder resolution (:meth:`counts`).
    """

    on_1_deg: float
    off_1_deg: float
    on_2_deg: float
    off_2_deg: float

    def __post_init__(self) -> None:
        for field_name in ("on_1_deg", "off_1_deg", "on_2_deg", "off_2_deg"):
            v = getattr(self, field_name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and 0.0 <= v < 360.0):
                raise ValueError(f"commutation {field_name} = {v!r}; allowed: 0 to below 360 deg")
        for k in (1, 2):
            if count_of(getattr(self, f"on_{k}_deg")) == count_of(getattr(self, f"off_{k}_deg")):
                raise ValueError(f"commutation: muscle {k}'s fill window is empty at encoder resolution "
                                 f"(on = off); allowed: a window of at least one count "
                                 f"({360.0 / COUNTS_PER_REV:g} deg)")

    @classmethod
    def half_disc(cls, beta_deg: float = 0.0) -> "Commutation":
        """What the 5/2 valve and the half-disc do at pre-shift ``beta``: muscle 2 filled
        on ``[-beta, 180 - beta)``, muscle 1 on the other half-turn (physics.optocoupler_lit)."""
        b = beta_deg % 360.0
        return cls(on_1_deg=(180.0 - b) % 360.0, off_1_deg=(360.0 - b) % 360.0,
                   on_2_deg=(360.0 - b) % 360.0, off_2_deg=(180.0 - b) % 360.0)

    def counts(self) -> tuple[int, int, int, int]:
        """The windows as encoder counts: ``(on_1, off_1, on_2, off_2)``."""
        return (count_of(self.on_1_deg), count_of(self.off_1_deg),
                count_of(self.on_2_deg), count_of(self.off_2_deg))

    def energised(self, count: int) -> tuple[bool, bool]:
        """Which valves are energised at encoder ``count`` (any integer; taken modulo a turn)."""
        c = count % COUNTS_PER_REV
        on1, off1, on2, off2 = self.counts()
        return _inside(c, on1, off1), _inside(c, on2, off2)

    def as_dict(self) -> dict[str, float]:
        return {"on_1_deg": self.on_1_deg, "off_1_deg": self.off_1_deg,
                "on_2_deg": self.on_2_deg, "off_2_deg": self.off_2_deg}


def _inside(c: int, on: int, off: int) -> bool:
    """``c`` in ``[on, off)`` on the circle of counts."""
    return on <= c < off if on < off else (c >= on or c < off)
