"""Serial microcontroller-board backend — not in this release yet."""

from __future__ import annotations

from .errors import BackendUnavailableError
from .wiring import Wiring


def open_rig(wiring: Wiring, **_options):
    raise BackendUnavailableError("the serial board backend is not in this pamrig release yet; "
                                  "use --backend sim")
