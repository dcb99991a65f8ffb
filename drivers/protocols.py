"""The small capability Protocols a rig needs. Experiments know only these.

A rig is opened by a backend (:mod:`drivers.registry`) as a :class:`Rig`: one
hardware-timed :class:`AnalogInputStream` (the master clock of a run), and
software-timed :class:`DigitalOutputs` and :class:`DigitalInputs`, each addressed
by *role* (``"tacho"``, ``"optocoupler_supply"``, ...), never by channel.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np

from .describe import DataDescriptor
from .rigs.arm import ArmManualSettings
from .rigs.motor import MotorManualSettings
from .rigs.motor2v import Commutation
from .wiring import Wiring


@runtime_checkable
class AnalogInputStream(Protocol):
    """Continuous, hardware-timed acquisition of some roles, read in blocks.

    ``read_into(buffer)`` fills a preallocated ``float64`` array of shape
    ``(len(roles), n)`` with the next ``n`` samples of every role, in physical
    units (V), and returns ``n``. Samples are contiguous: ``samples_read`` counts
    every sample delivered since :meth:`start`; a gap raises
    :class:`drivers.errors.SamplesLostError`, never passes silently.
    """

    @property
    def roles(self) -> tuple[str, ...]: ...

    @property
    def sample_rate_hz(self) -> float: ...

    @property
    def samples_read(self) -> int: ...

    def start(self) -> None: ...

    def read_into(self, buffer: np.ndarray, timeout_s: float = 10.0) -> int: ...

    def stop(self) -> None: ...


@runtime_checkable
class DigitalOutputs(Protocol):
    """Software-timed digital outputs: a write takes effect now (at the sample the
    stream has reached, plus the bus latency)."""

    @property
    def roles(self) -> tuple[str, ...]: ...

    def write(self, role: str, value: bool) -> None: ...

    def safe_state(self) -> None:
        """Every output to its safe value (motor: supply off, coil off; arm: inlets closed)."""
        ...


@runtime_checkable
class DigitalInputs(Protocol):
    """Software-timed digital inputs, read now."""

    @property
    def roles(self) -> tuple[str, ...]: ...

    def read(self, role: str) -> bool: ...


@runtime_checkable
class Rig(Protocol):
    """An opened rig: its I/O by capability, closed with the rig in its safe state."""

    backend: str
    rig: str
    wiring: Wiring
    analog: AnalogInputStream
    outputs: DigitalOutputs
    inputs: DigitalInputs

    def close(self) -> None: ...

    def __enter__(self) -> "Rig": ...

    def __exit__(self, *exc) -> None: ...


@runtime_checkable
class SupportsManualSettings(Protocol):
    """A backend that applies the operator's manual settings itself (the simulated rig).

    On real hardware the runner prompts the operator instead.
    """

    def apply_manual_settings(self, settings: "MotorManualSettings | ArmManualSettings") -> None: ...


@runtime_checkable
class SupportsTrueStates(Protocol):
    """A backend that knows the plant's true states (the simulated rig).

    ``true_states()`` returns, for the block last read, ``{name: array}`` with one
    value per sample; ``true_state_units`` names the unit of each.
    """

    true_state_units: dict[str, str]

    def true_states(self) -> dict[str, np.ndarray]: ...

    def describe_true_states(self) -> list[DataDescriptor]: ...

    def model_parameters(self) -> dict: ...


@runtime_checkable
class SupportsDeviceInfo(Protocol):
    """A backend that can say which device it runs on (recorded in a run's provenance).

    ``device_info()`` returns a JSON-able dict (NI: product type and serial number;
    serial board: its name, protocol version, limits and port).
    """

    def device_info(self) -> dict: ...


@runtime_checkable
class SupportsCommutation(Protocol):
    """A rig that commutates its valves itself from its encoder (the two-valve motor,
    ``drivers.rigs.motor2v``: its serial board, ``pamrig emulate``, the simulated rig).

    ``set_commutation(c)`` loads the fill windows; they take effect at the next encoder
    count, also while commutating. ``commutate(True)`` hands the valves to the encoder
    (the motor runs); ``commutate(False)`` hands them back to ``outputs.write``, both
    valves de-energised. ``outputs.safe_state()`` also stops commutating.
    """

    def set_commutation(self, commutation: Commutation) -> None: ...

    def commutate(self, on: bool) -> None: ...
