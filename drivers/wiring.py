"""Roles of a rig mapped to physical channels, with ranges and limits."""

from __future__ import annotations

from dataclasses import dataclass, field

from . import rigs
from .rigs import RIG_ROLES, SAFE_OUTPUTS

#: analog input, digital input, digital output, counter input (an encoder)
KINDS = ("ai", "di", "do", "ci")
TERMINALS = ("diff", "rse", "nrse")

#: the roles each rig knows and the safe outputs: the rigs' facts (drivers/rigs/)
__all__ = ["KINDS", "TERMINALS", "RIG_ROLES", "SAFE_OUTPUTS", "Channel", "Wiring", "default_wiring"]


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
    sample_rate_hz: float = rigs.motor.TACHO_RATE_HZ
    block_s: float = rigs.motor.BLOCK_S
    rpm_per_volt: float = rigs.motor.RPM_PER_VOLT
    limits: dict[str, float] = field(default_factory=dict)

    def of_kind(self, kind: str) -> tuple[Channel, ...]:
        return tuple(c for c in self.channels.values() if c.kind == kind)

    @property
    def block_samples(self) -> int:
        return max(1, int(round(self.sample_rate_hz * self.block_s)))


def default_wiring(rig: str = "motor") -> Wiring:
    """The lab's wiring on the USB-6009 (docs/wiring.md), from the rig's facts."""
    facts = rigs.RIGS.get(rig)
    if facts is None:
        raise ValueError(f"unknown rig {rig!r}; allowed: {', '.join(RIG_ROLES)}")
    channels = {role: Channel(role, **spec) for role, spec in facts.DEFAULT_CHANNELS.items()}
    return Wiring(rig, channels, sample_rate_hz=facts.SAMPLE_RATE_HZ, block_s=facts.BLOCK_S)
