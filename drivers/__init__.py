"""pamrig's hardware abstraction: capability Protocols, wiring, typed errors, backends.

The names below are loaded on first use, so that ``import drivers.rigs`` (the rigs'
facts, pure Python) does not pull numpy into ``pamrig --help``.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

_WHERE = {
    "BackendUnavailableError": "errors", "DeviceLostError": "errors", "DeviceNotFoundError": "errors",
    "DeviceTimeoutError": "errors", "DriverError": "errors", "SamplesLostError": "errors",
    "WiringError": "errors",
    "AnalogInputStream": "protocols", "DigitalInputs": "protocols", "DigitalOutputs": "protocols",
    "Rig": "protocols", "SupportsManualSettings": "protocols", "SupportsTrueStates": "protocols",
    "open_backend": "registry",
    "Channel": "wiring", "Wiring": "wiring", "default_wiring": "wiring",
}

__all__ = sorted(_WHERE)

if TYPE_CHECKING:  # pragma: no cover
    from .errors import (BackendUnavailableError, DeviceLostError, DeviceNotFoundError,  # noqa: F401
                         DeviceTimeoutError, DriverError, SamplesLostError, WiringError)
    from .protocols import (AnalogInputStream, DigitalInputs, DigitalOutputs, Rig,  # noqa: F401
                            SupportsManualSettings, SupportsTrueStates)
    from .registry import open_backend  # noqa: F401
    from .wiring import Channel, Wiring, default_wiring  # noqa: F401


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'drivers' has no attribute {name!r}")
    return getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
