"""Which way the shaft turned: a running motor that starts backwards says so."""

from __future__ import annotations

import numpy as np

#: a shaft faster than this the wrong way has turned backwards [rpm] (the runner's "moving", 30 rpm)
BACKWARDS_RPM = 30.0


def backwards(speed_rpm) -> str:
    """``": the shaft turned backwards (negative speed, down to -878 rpm)"`` when the speed
    goes further negative than ``BACKWARDS_RPM`` and than it goes positive (a motor that
    starts the wrong way), else an empty string."""
    v = np.asarray(speed_rpm, dtype=float)
    if not len(v) or not v.min() < -max(BACKWARDS_RPM, v.max()):
        return ""
    return f": the shaft turned backwards (negative speed, down to {v.min():.0f} rpm)"
