"""Typed errors of the driver layer. Every backend maps its own failures onto these."""

from __future__ import annotations


class DriverError(Exception):
    """Base class: something went wrong talking to a rig."""


class DeviceNotFoundError(DriverError):
    """The device is not there, or the driver it needs is not installed."""


class BackendUnavailableError(DeviceNotFoundError):
    """The named backend cannot be used on this machine (with the reason)."""


class WiringError(DriverError):
    """A role is not wired, or wired to a channel the backend cannot use."""


class SamplesLostError(DriverError):
    """Samples were lost: the device's buffer overflowed or the stream has a gap."""


class DeviceTimeoutError(DriverError):
    """A read or a reply did not arrive within its deadline."""


class DeviceLostError(DriverError):
    """The device went away during a run (unplugged, port vanished)."""
