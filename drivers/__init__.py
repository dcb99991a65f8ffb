"""pamrig's hardware abstraction: capability Protocols, wiring, typed errors, backends."""

from .errors import (BackendUnavailableError, DeviceLostError, DeviceNotFoundError,
                     DeviceTimeoutError, DriverError, SamplesLostError, WiringError)
from .protocols import (AnalogInputStream, DigitalInputs, DigitalOutputs, Rig,
                        SupportsManualSettings, SupportsTrueStates)
from .registry import open_backend
from .wiring import Channel, Wiring, default_wiring

__all__ = [
    "AnalogInputStream", "BackendUnavailableError", "Channel", "DeviceLostError",
    "DeviceNotFoundError", "DeviceTimeoutError", "DigitalInputs", "DigitalOutputs",
    "DriverError", "Rig", "SamplesLostError", "SupportsManualSettings", "SupportsTrueStates",
    "Wiring", "WiringError", "default_wiring", "open_backend",
]
