"""Backends by name: ``sim``, ``daqmx``, ``serial`` (and any registered by a plug-in), and board emulators.

Backends register under the entry-point group ``pamrig.backends``; each entry
point names a callable ``open(wiring, **options) -> Rig``. The registry imports a
backend only when it is opened, so the driver layer never imports one itself.
"""

from __future__ import annotations

import importlib
from importlib.metadata import entry_points

from typing import TYPE_CHECKING

from .errors import BackendUnavailableError
from .wiring import Wiring

if TYPE_CHECKING:  # pragma: no cover - the Protocols import numpy; the registry stays light
    from .protocols import Rig

#: the backends shipped with pamrig, used when the package metadata is not installed
BUILTIN = {
    "sim": "sim_backend.backend:open_rig",
    "daqmx": "drivers.daqmx:open_rig",
    "serial": "drivers.serial_board:open_rig",
}


#: the board emulators shipped with pamrig: a simulated rig behind a serial board on a pty
BUILTIN_EMULATORS = {"sim": "sim_backend.emulator:BoardEmulator"}
BACKENDS_GROUP, EMULATORS_GROUP = "pamrig.backends", "pamrig.emulators"


def _known(group: str, builtin: dict[str, str]) -> dict[str, str]:
    found = dict(builtin)
    for ep in entry_points(group=group):
        found[ep.name] = ep.value
    return found


def _load(known: dict[str, str], name: str, what: str):
    if name not in known:
        raise BackendUnavailableError(f"unknown {what} {name!r}; allowed: {', '.join(sorted(known))}")
    module_name, _, attr = known[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendUnavailableError(f"{what} {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, attr)


def available() -> dict[str, str]:
    """Name -> ``module:callable`` of every known backend (built-in and plug-in)."""
    return _known(BACKENDS_GROUP, BUILTIN)


def open_backend(name: str, wiring: Wiring, **options) -> "Rig":
    """Open the rig through the backend ``name``; raises a one-line error if it cannot."""
    return _load(available(), name, "backend")(wiring, **options)


def available_emulators() -> dict[str, str]:
    """Name -> ``module:callable`` of every board emulator (``pamrig.emulators`` entry points)."""
    return _known(EMULATORS_GROUP, BUILTIN_EMULATORS)


def open_emulator(name: str, rig: str, **options):
    """A board emulator (not started) for ``rig``: ``.start()``, ``.port``, ``.stop()``."""
    return _load(available_emulators(), name, "emulator")(rig, **options)
