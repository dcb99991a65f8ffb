"""Backends by name: ``sim``, ``daqmx``, ``serial`` (and any registered by a plug-in).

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


def available() -> dict[str, str]:
    """Name -> ``module:callable`` of every known backend."""
    found = dict(BUILTIN)
    for ep in entry_points(group="pamrig.backends"):
        found[ep.name] = ep.value
    return found


def open_backend(name: str, wiring: Wiring, **options) -> "Rig":
    """Open the rig through the backend ``name``; raises a one-line error if it cannot."""
    known = available()
    if name not in known:
        raise BackendUnavailableError(f"unknown backend {name!r}; allowed: {', '.join(sorted(known))}")
    module_name, _, attr = known[name].partition(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise BackendUnavailableError(f"backend {name!r} cannot be loaded: {exc}") from exc
    return getattr(module, attr)(wiring, **options)
