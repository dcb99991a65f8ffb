"""Facts of the lab's two rigs, one module each (:mod:`.motor`, :mod:`.arm`; the motor's
two-valve variant :mod:`.motor2v`).

Roles and the kinds of channel each may be wired to, the safe value of every output,
the default wiring on the USB-6009 and on a serial board, the manual settings an
operator makes, and the rig's own constants. Everything else imports them from here:
this is the lowest layer that needs them (pure Python, no numpy).
"""

from __future__ import annotations

from . import arm, motor, motor2v

#: the muscles are rated 0 to 8 bar relative (datasheet; docs/model.md "The rig as built"): no supply
#: pressure above this is accepted anywhere, configured, named or simulated [bar]
MAX_PRESSURE_BAR = 8.0

RIGS = {"motor": motor, "motor-2v": motor2v, "arm": arm}
#: the variants of the crank motor: the 5/2 valve with its half-disc, or two 3/2 valves and an encoder
MOTOR_RIGS = ("motor", "motor-2v")

#: the roles each rig knows, with the kinds of channel each may be wired to
RIG_ROLES: dict[str, dict[str, tuple[str, ...]]] = {name: m.ROLES for name, m in RIGS.items()}

#: the value each output role takes in the safe state (docs/wiring.md "a safe power-up"):
#: optocoupler supply and valve coil off, the arm's inlets closed; roles not listed keep theirs
SAFE_OUTPUTS: dict[str, bool] = {**motor.SAFE_OUTPUTS, **motor2v.SAFE_OUTPUTS, **arm.SAFE_OUTPUTS}

#: board pins of each role when the wiring names USB-6009 channels instead of board pins
BOARD_PINS: dict[str, dict[str, str]] = {name: m.BOARD_PINS for name, m in RIGS.items()}
