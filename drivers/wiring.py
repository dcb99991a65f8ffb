"""Roles of a rig mapped to physical channels, with ranges and limits."""

from __future__ import annotations

from dataclasses import dataclass, field

KINDS = ("ai", "di", "do")
TERMINALS = ("diff", "rse", "nrse")

#: The roles each rig knows, with the kinds of channel each may be wired to.
RIG_ROLES: dict[str, dict[str, tuple[str, ...]]] = {
    "motor": {
        "tacho": ("ai",),
        "optocoupler": ("ai", "di"),
        "optocoupler_supply": ("do",),
        "valve": ("do",),
    },
    "arm": {
        "angle": ("ai",),
        "p1": ("ai",),
        "p2": ("ai",),
        "SV_i1": ("do",),
        "SV_i2": ("do",),
        "SV_o1": ("do",),
        "SV_o2": ("do",),
    },
}


#: the value each output role takes in the safe state (DESIGN.md "Safety"): optocoupler
#: supply and valve coil off, the arm's inlets closed; roles not listed keep their state
SAFE_OUTPUTS = {"optocoupler_supply": False, "valve": False, "SV_i1": False, "SV_i2": False}


@dataclass(frozen=True)
class Channel:
    """One role's physical channel: ``"Dev1/ai0"``, ``"Dev1/port0/line1"`` or a board pin."""

    role: str
    kind: str
    channel: str
    range_v: float | None = None
    terminal: str = "diff"
    #: physical value = scale * volts + offset (e.g. bar per volt of a pressure transducer)
    scale: float = 1.0
    offset: float = 0.0
    units: str = "V"

    @property
    def calibrated(self) -> bool:
        """True when the role is recorded in physical units rather than volts."""
        return self.units != "V"

    def physical(self, volts):
        """``scale * volts + offset``: the physical value of a reading."""
        return volts * self.scale + self.offset

    def volts(self, physical):
        """The reading that a physical value gives (the inverse of :meth:`physical`)."""
        return (physical - self.offset) / self.scale


@dataclass(frozen=True)
class Wiring:
    """All wired roles of one rig, and the acquisition settings."""

    rig: str
    channels: dict[str, Channel]
    sample_rate_hz: float = 47_000.0
    block_s: float = 0.1
    rpm_per_volt: float = 713.0
    limits: dict[str, float] = field(default_factory=dict)

    def of_kind(self, kind: str) -> tuple[Channel, ...]:
        return tuple(c for c in self.channels.values() if c.kind == kind)

    @property
    def block_samples(self) -> int:
        return max(1, int(round(self.sample_rate_hz * self.block_s)))


def default_wiring(rig: str = "motor") -> Wiring:
    """The lab's wiring on the USB-6009 (docs/wiring.md)."""
    if rig == "motor":
        return Wiring("motor", {
            "tacho": Channel("tacho", "ai", "Dev1/ai0", range_v=5.0, terminal="diff"),
            "optocoupler_supply": Channel("optocoupler_supply", "do", "Dev1/port0/line0"),
        })
    if rig == "arm":
        return Wiring("arm", {
            "angle": Channel("angle", "ai", "Dev1/ai0", range_v=10.0, terminal="rse", scale=10.0, units="deg"),
            "p1": Channel("p1", "ai", "Dev1/ai1", range_v=10.0, terminal="rse", scale=1.0, units="bar"),
            "p2": Channel("p2", "ai", "Dev1/ai2", range_v=10.0, terminal="rse", scale=1.0, units="bar"),
            "SV_i1": Channel("SV_i1", "do", "Dev1/port0/line0"),
            "SV_i2": Channel("SV_i2", "do", "Dev1/port0/line1"),
            "SV_o1": Channel("SV_o1", "do", "Dev1/port0/line2"),
            "SV_o2": Channel("SV_o2", "do", "Dev1/port0/line3"),
        }, sample_rate_hz=1000.0, block_s=0.005)
    raise ValueError(f"unknown rig {rig!r}; allowed: {', '.join(RIG_ROLES)}")
