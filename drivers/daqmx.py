"""NI-DAQmx backend (NI USB-6009) — device discovery.

The acquisition backend itself is not in this release yet: opening it says so in
one line. Device discovery works wherever the NI-DAQmx driver is installed.
"""

from __future__ import annotations

from .errors import BackendUnavailableError, DeviceNotFoundError
from .wiring import Wiring

NO_DRIVER = ("the NI-DAQmx driver is not installed on this PC (nidaqmx found no driver); "
             "install NI-DAQmx, or use --backend sim")


def _system():
    try:
        import nidaqmx.errors
        import nidaqmx.system
    except ImportError as exc:  # pragma: no cover - nidaqmx is a dependency
        raise DeviceNotFoundError(f"the nidaqmx package is missing ({exc}); use --backend sim") from None
    try:
        system = nidaqmx.system.System.local()
        system.driver_version  # touches the driver library
    except nidaqmx.errors.DaqNotFoundError:
        raise DeviceNotFoundError(NO_DRIVER) from None
    except nidaqmx.errors.DaqError as exc:
        raise DeviceNotFoundError(f"NI-DAQmx: {exc}") from None
    return system


def list_devices() -> list[str]:
    """One line per NI device: name, product type, serial number."""
    system = _system()
    return [f"{d.name}: {d.product_type} (serial {d.serial_num:X})" for d in system.devices]


def open_rig(wiring: Wiring, **_options):
    _system()
    raise BackendUnavailableError("the NI-DAQmx acquisition backend is not in this pamrig release yet; "
                                  "use --backend sim")
