"""The simulated rig behind the driver Protocols.

``open_rig(wiring)`` returns a :class:`SimMotorRig` whose analog stream advances
the plant by exactly the samples it returns (the contract of ``drivers.protocols.AnalogInputStream``): ``read_into``
of ``n`` samples integrates ``n`` sample periods with the outputs as they were
last written, so a write between two blocks acts from the first sample of the
next one. Lockstep (default) runs as fast as the model; ``realtime=True`` returns
each block no earlier than the real DAQ would, and overflows like it if the reader
falls more than the device buffer behind.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from drivers.errors import DeviceTimeoutError, SamplesLostError, WiringError
from drivers import usb6009
from drivers.describe import DataDescriptor, describe_channels
from drivers.rigs import SAFE_OUTPUTS
from drivers.rigs import arm as arm_facts
from drivers.rigs import motor as motor_facts
from drivers.rigs.arm import ArmManualSettings
from drivers.rigs.motor import MotorManualSettings
from drivers.rigs.motor2v import Commutation
from drivers.wiring import Wiring

from .arm import VALVES, ArmParameters, ArmPlant, load_arm_parameters
from .motor import RAD_S_TO_RPM, MotorPlant, MotorSettings
from .motor import STATE_COLUMNS as MOTOR_STATE_COLUMNS
from .motor2v import STATE_COLUMNS as MOTOR2V_STATE_COLUMNS
from .motor2v import Motor2VPlant, supply_mass_flow
from .params import MotorParameters, load_motor_parameters

#: resolution of the USB-6009's analog inputs in differential mode
ADC_BITS = usb6009.ADC_BITS
#: the optocoupler output when lit [V]
OPTO_HIGH_V = 5.0
#: onboard + host buffer of a continuous task, in seconds of samples (NI's default for this rate range is larger)
DEVICE_BUFFER_S = 1.0

SIM_UNITS = {
    "crank_angle_rad": "rad", "speed_rad_s": "rad/s", "p1_pa": "Pa", "p2_pa": "Pa",
    "mdot1_kg_s": "kg/s", "mdot2_kg_s": "kg/s", "force1_n": "N", "force2_n": "N", "valve": "1",
    "mdot_supply_kg_s": "kg/s", "p_line_pa": "Pa",
}


def quantise(volts: np.ndarray, range_v: float, bits: int = ADC_BITS) -> np.ndarray:
    """An ADC of ``bits`` over ``[-range_v, +range_v)``: round to the code, clip at the rails."""
    lsb = 2.0 * range_v / (1 << bits)
    codes = np.clip(np.rint(volts / lsb), -(1 << (bits - 1)), (1 << (bits - 1)) - 1)
    return codes * lsb


class _Pacer:
    """Real-time pacing of a simulated stream: a block is returned no earlier than the
    DAQ would deliver it, and a reader more than the device buffer behind loses samples."""

    def __init__(self, rate: float):
        self.rate = rate
        self.t0 = 0.0

    def start(self) -> None:
        self.t0 = time.monotonic()

    def wait(self, samples_done: int, n: int, timeout_s: float) -> None:
        due = self.t0 + (samples_done + n) / self.rate
        now = time.monotonic()
        behind = now - due
        if behind > DEVICE_BUFFER_S:
            raise SamplesLostError(
                f"samples lost: the reader fell {behind:.2f} s behind the {self.rate:.0f} S/s stream "
                f"(device buffer {DEVICE_BUFFER_S:.1f} s)")
        if due - now > timeout_s:
            raise DeviceTimeoutError(f"{n} samples need {due - now:.2f} s, more than the {timeout_s} s timeout")
        if due > now:
            time.sleep(due - now)


class _SimStream:
    """What every simulated analog stream shares: roles, the count, start, pacing."""

    allowed_roles: tuple[str, ...] = ()

    def __init__(self, rig):
        self._rig = rig
        self._channels = self._wired(rig.wiring)
        for c in self._channels:
            if c.role not in self.allowed_roles:
                raise WiringError(f"the simulated {rig.rig} has no analog signal for role {c.role!r}; "
                                  f"it has: {', '.join(self.allowed_roles)}")
        self._rate = rig.wiring.sample_rate_hz
        self._read = 0
        self._pacer = _Pacer(self._rate)
        self._started = False

    @staticmethod
    def _wired(wiring: Wiring) -> tuple:
        """The channels this stream delivers, in the wiring's order (the analog inputs)."""
        return wiring.of_kind("ai")

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(c.role for c in self._channels)

    @property
    def sample_rate_hz(self) -> float:
        return self._rate

    @property
    def samples_read(self) -> int:
        return self._read

    def describe(self) -> list[DataDescriptor]:
        """The recorded signals of this stream's roles (as a real DAQ's would be)."""
        return describe_channels(self._rig.wiring, self.roles, self._rate)

    def start(self) -> None:
        self._rig._ensure_plant()
        self._pacer.start()
        self._started = True

    def stop(self) -> None:
        self._started = False

    def read_into(self, buffer: np.ndarray, timeout_s: float = 10.0) -> int:
        if not self._started:
            raise WiringError("read before start(): start the analog stream first")
        if buffer.ndim != 2 or buffer.shape[0] != len(self._channels):
            raise ValueError(f"buffer must have shape ({len(self._channels)}, n), got {buffer.shape}")
        n = buffer.shape[1]
        if self._rig.realtime:
            self._pacer.wait(self._read, n, timeout_s)
        self._fill(buffer, n)
        self._read += n
        return n

    def _fill(self, buffer: np.ndarray, n: int) -> None:  # pragma: no cover - overridden
        raise WiringError("no signals")


class SimAnalogStream(_SimStream):
    """The tacho (and the optocoupler, when wired to an analog input) of the simulated motor."""

    allowed_roles = tuple(r for r, kinds in motor_facts.ROLES.items() if "ai" in kinds)

    def _fill(self, buffer: np.ndarray, n: int) -> None:
        rig = self._rig
        supply = rig.plant.optocoupler_supply
        states = rig.advance_plant(n)
        for row, c in enumerate(self._channels):
            if c.role == "tacho":
                v = tacho_volts(rig, states[:, 1])
            else:
                lit = rig.plant.optocoupler_lit(states[:, 0]) if supply else np.zeros(n, bool)
                v = np.where(lit, OPTO_HIGH_V, 0.0) + rig.rng.normal(0.0, 0.002, n)
            buffer[row] = quantise(v, c.range_v or 10.0)


def tacho_volts(rig: "_SimCrankMotor", omega_rad_s: np.ndarray) -> np.ndarray:
    """The tachogenerator's voltage at these speeds, with its offset and noise (unquantised)."""
    p: MotorParameters = rig.parameters
    v = omega_rad_s * (RAD_S_TO_RPM / p.rpm_per_volt) + p.offset_v
    if p.noise_v > 0:
        v = v + rig.rng.normal(0.0, p.noise_v, omega_rad_s.shape[0])
    return v


class _SimOutputs:
    """Digital outputs of a simulated rig: the roles it has, each write acting on the plant."""

    allowed: tuple[str, ...] = ()

    def __init__(self, rig):
        self._rig = rig
        for c in rig.wiring.of_kind("do"):
            if c.role not in self.allowed:
                raise WiringError(f"the simulated {rig.rig} has no output for role {c.role!r}; "
                                  f"it has: {', '.join(self.allowed)}")
        self._roles = tuple(c.role for c in rig.wiring.of_kind("do"))

    @property
    def roles(self) -> tuple[str, ...]:
        return self._roles

    def write(self, role: str, value: bool) -> None:
        if role not in self._roles:
            raise WiringError(f"role {role!r} is not wired to an output; wired: {', '.join(self._roles) or 'none'}")
        self._apply(self._rig._ensure_plant(), role, bool(value))

    def _apply(self, plant, role: str, value: bool) -> None:  # pragma: no cover - overridden
        raise WiringError(role)

    def safe_state(self) -> None:
        """Every input of the plant that has a safe value (``drivers.wiring.SAFE_OUTPUTS``)
        to it, wired or not; the other roles keep their state."""
        plant = self._rig.plant
        if plant is not None:
            for role in self.allowed:
                if role in SAFE_OUTPUTS:
                    self._apply(plant, role, SAFE_OUTPUTS[role])


class SimOutputs(_SimOutputs):
    allowed = tuple(r for r, kinds in motor_facts.ROLES.items() if "do" in kinds)

    def _apply(self, plant, role: str, value: bool) -> None:
        if role == "optocoupler_supply":
            plant.set_optocoupler_supply(value)
        else:
            plant.set_valve_direct(value)


class SimInputs:
    def __init__(self, rig: "_SimRig"):
        self._rig = rig
        self._roles = tuple(c.role for c in rig.wiring.of_kind("di"))

    @property
    def roles(self) -> tuple[str, ...]:
        return self._roles

    def read(self, role: str) -> bool:
        if role != "optocoupler" or role not in self._roles:
            raise WiringError(f"role {role!r} is not wired to a digital input; wired: {', '.join(self._roles) or 'none'}")
        plant = self._rig._ensure_plant()
        return bool(plant.optocoupler_supply and plant.optocoupler_lit(np.array([plant.x[0]]))[0])


class _SimRig:
    """What both simulated rigs share: wiring, noise, pacing, the plant's lifetime."""

    backend = "sim"
    rig = ""
    analog: Any
    outputs: Any
    inputs: Any

    def __init__(self, wiring: Wiring, seed: int | None, realtime: bool):
        if wiring.rig != self.rig:
            raise WiringError(f"the simulated {self.rig} needs the {self.rig}'s wiring, got {wiring.rig!r}")
        self.wiring = wiring
        self.rng = np.random.default_rng(seed)
        self.realtime = realtime
        self.plant: Any = None

    def _new_plant(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def _ensure_plant(self):
        if self.plant is None:
            self.plant = self._new_plant()
        return self.plant

    #: how each true state is stored: the crank angle in double precision (it grows
    #: without bound), switch states as 0/1 bytes, the rest in single precision
    true_state_dtypes: dict[str, str] = {}
    true_state_units: dict[str, str] = {}

    def describe_true_states(self) -> list[DataDescriptor]:
        """The plant's true states, recorded beside the signals (``/sim``)."""
        rate = self.wiring.sample_rate_hz
        return [DataDescriptor(k, u, rate, "plant", dtype=self.true_state_dtypes.get(k, "i1" if u == "1" else "<f4"))
                for k, u in self.true_state_units.items()]

    def close(self) -> None:
        self.outputs.safe_state()
        self.analog.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class _SimCrankMotor(_SimRig):
    """What both simulated crank motors share (the 5/2 valve's and the two valves'):
    the parameter set, the operator's settings, the true states of the shaft and muscles."""

    true_state_dtypes = {"crank_angle_rad": "<f8"}
    analog_stream: type[SimAnalogStream]
    digital_outputs: type[_SimOutputs]

    def __init__(self, wiring: Wiring, parameters: MotorParameters | str = "default",
                 seed: int | None = None, realtime: bool = False):
        super().__init__(wiring, seed, realtime)
        self.parameters = load_motor_parameters(parameters) if isinstance(parameters, str) else parameters
        self.settings = MotorSettings()
        self._last_states = np.empty((0, len(MOTOR_STATE_COLUMNS)))
        self._derived = np.empty((0, 4))
        self.analog = self.analog_stream(self)
        self.outputs = self.digital_outputs(self)
        self.inputs = SimInputs(self)

    # -- manual settings: the simulated operator does them
    def apply_manual_settings(self, settings: MotorManualSettings) -> None:
        """Set up the plant as the operator would (every field of the settings is used)."""
        if not isinstance(settings, MotorManualSettings):
            raise TypeError(f"the simulated motor takes MotorManualSettings, got {type(settings).__name__}")
        if self.plant is not None and self.plant.samples > 0:
            raise WiringError("manual settings must be applied before the acquisition starts")
        release_after = settings.release_after_s
        self.settings = MotorSettings(
            configuration=settings.configuration,
            supply_pressure_bar=float(settings.pressure_bar),
            spindle_pct=float(settings.spindle_pct),
            beta_deg=float(settings.beta_deg),
            displacement_deg=float(settings.displacement_deg),
            release_at_s=float(release_after) if release_after is not None else math.inf,
        )
        self.plant = self._new_plant()

    def advance_plant(self, n: int) -> np.ndarray:
        """Advance the plant by ``n`` samples, keeping their true states, flows and pulls."""
        if self._derived.shape[0] != n:
            self._derived = np.empty((n, 4))
        self._last_states = self.plant.advance(n, derived=self._derived)
        return self._last_states

    # -- true states for the run file
    def _shaft_states(self) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
        """The block last read: its states, flows and pulls, and the true states both motors have."""
        s = self._last_states
        der = self._derived[:s.shape[0]]
        return s, der, {
            "crank_angle_rad": s[:, 0], "speed_rad_s": s[:, 1], "p1_pa": s[:, 2], "p2_pa": s[:, 3],
            "mdot1_kg_s": der[:, 0], "mdot2_kg_s": der[:, 1], "force1_n": der[:, 2],
            "force2_n": der[:, 3],
        }

    def model_parameters(self) -> dict:
        return {"parameters": self.parameters.as_dict(),
                "settings": {k: (None if isinstance(v, float) and math.isinf(v) else v)
                             for k, v in vars(self.settings).items()},
                "samples_per_step": self._ensure_plant().samples_per_step}


class SimMotorRig(_SimCrankMotor):
    """The simulated crank motor as a :class:`drivers.Rig`."""

    rig = "motor"
    true_state_units = SIM_UNITS
    analog_stream = SimAnalogStream
    digital_outputs = SimOutputs

    def _new_plant(self) -> MotorPlant:
        return MotorPlant(self.parameters, self.settings, self.wiring.sample_rate_hz)

    def true_states(self) -> dict[str, np.ndarray]:
        s, der, out = self._shaft_states()
        on_supply = s[:, 4] < 0.5   # spool 0: muscle 1 on supply; spool 1: muscle 2
        return {**out, "valve": s[:, 4], "mdot_supply_kg_s": np.where(on_supply, der[:, 0], der[:, 1]),
                "p_line_pa": s[:, 5]}


# ---------------------------------------------------------------- the two-valve motor
MOTOR2V_SIM_UNITS = {**{k: u for k, u in SIM_UNITS.items() if k != "valve"}, "valve_1": "1", "valve_2": "1"}


class SimMotor2VStream(SimAnalogStream):
    """The tacho (volts) and the encoder (its quantised, unwrapped count as float64) of the
    simulated two-valve motor, in the wiring's order."""

    allowed_roles = ("tacho", "encoder")

    @staticmethod
    def _wired(wiring: Wiring) -> tuple:
        return tuple(c for c in wiring.channels.values() if c.kind in ("ai", "ci"))

    def _fill(self, buffer: np.ndarray, n: int) -> None:
        rig = self._rig
        states = rig.advance_plant(n)
        for row, c in enumerate(self._channels):
            if c.role == "encoder":
                buffer[row] = rig.plant.encoder_count(states[:, 0])
            else:
                buffer[row] = quantise(tacho_volts(rig, states[:, 1]), c.range_v or 10.0)


class SimMotor2VOutputs(_SimOutputs):
    """The two valves: written directly while the rig does not commutate, refused while it does."""

    allowed = ("valve_1", "valve_2")

    def write(self, role: str, value: bool) -> None:
        plant = self._rig.plant
        if plant is not None and plant.commutating:
            raise WiringError(f"{role}: the valves follow the encoder while the rig commutates; "
                              f"commutate(False) first")
        super().write(role, value)

    def _apply(self, plant, role: str, value: bool) -> None:
        plant.set_valve(1 if role == "valve_1" else 2, value)

    def safe_state(self) -> None:
        """Commutation off and both valves de-energised (both muscles vented)."""
        plant = self._rig.plant
        if plant is not None:
            plant.commutate(False)
        super().safe_state()


class SimMotor2VRig(_SimCrankMotor):
    """The simulated two-valve motor (``motor-2v``) as a :class:`drivers.Rig` that commutates
    its valves itself from its encoder (:class:`drivers.protocols.SupportsCommutation`), as
    the board's firmware does. ``beta_deg`` of the manual settings is not used (no half-disc)."""

    rig = "motor-2v"
    true_state_units = MOTOR2V_SIM_UNITS
    analog_stream = SimMotor2VStream
    digital_outputs = SimMotor2VOutputs

    def __init__(self, wiring: Wiring, parameters: MotorParameters | str = "default",
                 seed: int | None = None, realtime: bool = False):
        self.commutation = Commutation.half_disc(0.0)
        super().__init__(wiring, parameters, seed, realtime)
        self._last_states = np.empty((0, len(MOTOR2V_STATE_COLUMNS)))

    def _new_plant(self) -> Motor2VPlant:
        return Motor2VPlant(self.parameters, self.settings, self.wiring.sample_rate_hz,
                            commutation=self.commutation)

    def set_commutation(self, commutation: Commutation) -> None:
        """Load the fill windows (from the next encoder count, also while commutating)."""
        if not isinstance(commutation, Commutation):
            raise TypeError(f"set_commutation takes a Commutation, got {type(commutation).__name__}")
        self.commutation = commutation
        self._ensure_plant().set_commutation(commutation)

    def commutate(self, on: bool) -> None:
        """True: the valves follow the encoder windows; False: both de-energised, back to ``outputs.write``."""
        self._ensure_plant().commutate(bool(on))

    def true_states(self) -> dict[str, np.ndarray]:
        s, der, out = self._shaft_states()
        return {**out, "valve_1": s[:, 4], "valve_2": s[:, 5], "mdot_supply_kg_s": supply_mass_flow(s, der),
                "p_line_pa": s[:, 6]}


# ---------------------------------------------------------------- the arm
ARM_SIM_UNITS = {"p1_pa": "Pa", "p2_pa": "Pa", "angle_rad": "rad", "q1_m3_s": "m^3/s", "q2_m3_s": "m^3/s",
                 **{v: "1" for v in VALVES}}


class SimArmStream(_SimStream):
    """The arm's angle and pressure transducers: volts = (physical - offset) / scale."""

    allowed_roles = tuple(r for r, kinds in arm_facts.ROLES.items() if "ai" in kinds)

    def _fill(self, buffer: np.ndarray, n: int) -> None:
        rig = self._rig
        states = rig.plant.advance(n)
        rig._last_states = states
        p: ArmParameters = rig.parameters
        rng = rig.rng
        for row, c in enumerate(self._channels):
            if c.role == "angle":
                phys = np.degrees(states[:, 2]) + rng.normal(0.0, p.angle_noise_deg, n)
            else:
                col = 0 if c.role == "p1" else 1
                phys = (states[:, col] - p.ambient_pa) / 1e5 + rng.normal(0.0, p.pressure_noise_bar, n)
            buffer[row] = quantise(c.volts(phys), c.range_v or 10.0)


class SimArmOutputs(_SimOutputs):
    allowed = VALVES

    def _apply(self, plant, role: str, value: bool) -> None:
        plant.set_valve(role, value)


class SimArmRig(_SimRig):
    """The simulated antagonistic arm as a :class:`drivers.Rig`."""

    rig = "arm"
    true_state_units = ARM_SIM_UNITS

    def __init__(self, wiring: Wiring, parameters: ArmParameters | str = "default",
                 seed: int | None = None, realtime: bool = False):
        super().__init__(wiring, seed, realtime)
        self.parameters = load_arm_parameters(parameters) if isinstance(parameters, str) else parameters
        self._last_states = np.empty((0, 9))
        self.analog = SimArmStream(self)
        self.outputs = SimArmOutputs(self)
        self.inputs = SimInputs(self)

    def apply_manual_settings(self, settings: ArmManualSettings) -> None:
        """The arm has no manual settings but the supply pressure (``None``: the parameter set's)."""
        if not isinstance(settings, ArmManualSettings):
            raise TypeError(f"the simulated arm takes ArmManualSettings, got {type(settings).__name__}")
        if settings.pressure_bar is not None:
            self.parameters = self.parameters.replace(supply_pressure_bar=float(settings.pressure_bar))
        self.plant = self._new_plant()

    def _new_plant(self) -> ArmPlant:
        return ArmPlant(self.parameters, self.wiring.sample_rate_hz)

    def true_states(self) -> dict[str, np.ndarray]:
        s = self._last_states
        out = {"p1_pa": s[:, 0], "p2_pa": s[:, 1], "angle_rad": s[:, 2], "q1_m3_s": s[:, 3], "q2_m3_s": s[:, 4]}
        for k, v in enumerate(VALVES):
            out[v] = s[:, 5 + k]
        return out

    def model_parameters(self) -> dict:
        return {"parameters": self.parameters.as_dict()}


def open_rig(wiring: Wiring, *, parameters=None, seed: int | None = None,
             realtime: bool = False, **_ignored):
    """Open the simulated rig named by ``wiring.rig``. ``parameters``: a parameter set
    (name, path or object) of that rig; the motor's ``"default"`` when None."""
    if wiring.rig == "motor":
        return SimMotorRig(wiring, parameters=parameters or "default", seed=seed, realtime=realtime)
    if wiring.rig == "motor-2v":
        return SimMotor2VRig(wiring, parameters=parameters or "default", seed=seed, realtime=realtime)
    if wiring.rig == "arm":
        # the motor's set names ("default", "report") mean the arm's default set
        own = isinstance(parameters, ArmParameters) or (isinstance(parameters, str) and parameters.endswith(".toml"))
        return SimArmRig(wiring, parameters=parameters if own else "default", seed=seed, realtime=realtime)
    raise WiringError(f"the simulated backend has no {wiring.rig!r} rig; it has: motor, motor-2v, arm")
