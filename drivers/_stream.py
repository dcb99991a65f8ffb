"""What the hardware backends' analog streams share."""

from __future__ import annotations

from .describe import DataDescriptor, describe_channels


class HardwareStream:
    """Roles, rate and the running sample count of a rig's analog stream (``rig.ai_roles``)."""

    def __init__(self, rig):
        self._rig = rig
        self._read = 0

    @property
    def roles(self) -> tuple[str, ...]:
        return self._rig.ai_roles

    @property
    def sample_rate_hz(self) -> float:
        return self._rig.wiring.sample_rate_hz

    @property
    def samples_read(self) -> int:
        return self._read

    def describe(self) -> list[DataDescriptor]:
        """The recorded signals of this stream's roles."""
        return describe_channels(self._rig.wiring, self.roles, self.sample_rate_hz)
