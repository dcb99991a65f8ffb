"""``pamrig.toml``: which backend, how each role is wired, rates and limits.

Found via ``--config``, then ``./pamrig.toml``, then the user's config directory.
Absent means the simulated rig with the lab's defaults. Every error names the key.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import click

from drivers import registry, usb6009
from drivers import serial_protocol as sp
from drivers.rigs import MAX_PRESSURE_BAR, MOTOR_RIGS, RIGS, arm, motor, motor2v
from drivers.wiring import KINDS, RIG_ROLES, TERMINALS, Channel, Wiring, default_wiring

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

FILE_NAME = "pamrig.toml"
#: the USB-6009's analog-input ranges (differential); single-ended is +-10 V only
DAQ_RANGES_V = usb6009.DIFF_RANGES_V


class ConfigError(ValueError):
    """The configuration is wrong; the message names the key."""


@dataclass
class Config:
    backend: str = "sim"
    wiring: dict[str, Wiring] = field(default_factory=lambda: {r: default_wiring(r) for r in RIG_ROLES})
    max_pressure_bar: float = MAX_PRESSURE_BAR
    out_dir: Path = Path("runs")
    sim_parameters: str = "default"
    sim_seed: int | None = None
    serial_port: str | None = None
    serial_baud: int = 115200
    source: str = "built-in defaults (simulated rig)"
    #: the motor variant the file wires (a ``[motor]`` or a ``[motor-2v]`` table); None: neither
    mounted_motor: str | None = None

    def rig_for(self, runs_on: tuple[str, ...]) -> str | None:
        """The rig a kind that runs on ``runs_on`` (its own rig first) uses here: the motor
        variant the file mounts, or the kind's own when the file mounts none; None when the
        mounted variant is not among ``runs_on``."""
        if self.mounted_motor is not None and runs_on[0] in MOTOR_RIGS:
            return self.mounted_motor if self.mounted_motor in runs_on else None
        return runs_on[0]

    def as_dict(self) -> dict:
        return {
            "backend": self.backend, "source": self.source, "max_pressure_bar": self.max_pressure_bar,
            "mounted_motor": self.mounted_motor,
            "sim": {"parameters": self.sim_parameters, "seed": self.sim_seed},
            "serial": {"port": self.serial_port, "baud": self.serial_baud},
            "rigs": {rig: {"sample_rate_hz": w.sample_rate_hz, "block_s": w.block_s,
                           "rpm_per_volt": w.rpm_per_volt,
                           "channels": {r: vars(c) for r, c in w.channels.items()}}
                     for rig, w in self.wiring.items()},
        }


def find_config(explicit: str | Path | None) -> Path | None:
    if explicit:
        from .inputs import input_problem
        p = Path(explicit)
        why = input_problem(p)
        if why is not None:
            raise ConfigError(f"--config {p}: {why}")
        return p
    here = Path.cwd() / FILE_NAME
    if here.is_file():
        return here
    user = Path(click.get_app_dir("pamrig")) / FILE_NAME
    if user.is_file():
        return user
    return None


def load_config(explicit: str | Path | None = None, backend: str | None = None) -> Config:
    """The configuration; ``backend`` (``--backend``) in place of the file's, so the wiring is
    checked against the device that will drive it."""
    path = find_config(explicit)
    if path is None:
        cfg = Config()
        if backend is not None:
            cfg.backend = backend
        return cfg
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    return config_from_dict(doc, str(path), backend)


def _get(doc: dict, key: str, types, where: str, default=None):
    if key not in doc:
        return default
    v = doc[key]
    if isinstance(v, bool) and bool not in (types if isinstance(types, tuple) else (types,)):
        raise ConfigError(f"{where}{key}: expected {_type_names(types)}, got {v!r}")
    if not isinstance(v, types):
        raise ConfigError(f"{where}{key}: expected {_type_names(types)}, got {v!r}")
    return v


def _type_names(types) -> str:
    types = types if isinstance(types, tuple) else (types,)
    return " or ".join(dict.fromkeys({int: "a number", float: "a number", str: "a string", bool: "true/false",
                                      dict: "a table"}.get(t, t.__name__) for t in types))


TOP_KEYS = {"backend", "out_dir", "limits", "sim", "serial", *RIG_ROLES}


def config_from_dict(doc: dict, source: str = "config", backend_override: str | None = None) -> Config:
    """The configuration of a parsed ``pamrig.toml``; every error names the file and the key."""
    try:
        return _config_from_dict(doc, source, backend_override)
    except ConfigError as exc:
        msg = str(exc)
        raise ConfigError(msg if msg.startswith(f"{source}: ") else f"{source}: {msg}") from None


#: the seeds numpy's generators take (as --seed)
MAX_SEED = 2**32 - 1


def _check_parameter_set(name: str, source: str) -> None:
    """``sim.parameters``: a shipped set's name or a parameter file that exists (its content
    is checked where it is loaded, in messages that name the file)."""
    from sim_backend.params import rigs_with_set, shipped_listing

    path = Path(name)
    if path.suffix == ".toml" or path.is_file():
        if not path.is_file():
            raise ConfigError(f"{source}: sim.parameters = {name!r}: no such file")
    elif not rigs_with_set(name):
        raise ConfigError(f"{source}: sim.parameters = {name!r}; shipped: {shipped_listing()} (or a .toml path)")


def _config_from_dict(doc: dict, source: str, backend_override: str | None) -> Config:
    unknown = sorted(set(doc) - TOP_KEYS)
    if unknown:
        raise ConfigError(f"{source}: unknown key {unknown[0]!r}; allowed: {', '.join(sorted(TOP_KEYS))}")
    cfg = Config(source=source)
    backend = _get(doc, "backend", str, "", "sim")
    known = registry.available()
    if backend not in known:
        raise ConfigError(f"{source}: backend = {backend!r}; allowed: {', '.join(sorted(known))}")
    cfg.backend = backend_override or backend
    cfg.out_dir = Path(_get(doc, "out_dir", str, "", "runs"))
    limits = _get(doc, "limits", dict, "", {})
    for k in limits:
        if k != "max_pressure_bar":
            raise ConfigError(f"{source}: limits.{k} is unknown; allowed: limits.max_pressure_bar")
    mp = _get(limits, "max_pressure_bar", (int, float), "limits.", MAX_PRESSURE_BAR)
    if not 0 < mp <= MAX_PRESSURE_BAR:
        raise ConfigError(f"{source}: limits.max_pressure_bar = {mp}; "
                          f"allowed: above 0 up to {MAX_PRESSURE_BAR:g} (the muscles' rating)")
    cfg.max_pressure_bar = float(mp)
    sim = _get(doc, "sim", dict, "", {})
    for k in sim:
        if k not in ("parameters", "seed"):
            raise ConfigError(f"{source}: sim.{k} is unknown; allowed: sim.parameters, sim.seed")
    cfg.sim_parameters = _get(sim, "parameters", str, "sim.", "default")
    _check_parameter_set(cfg.sim_parameters, source)
    cfg.sim_seed = _get(sim, "seed", int, "sim.", None)
    if cfg.sim_seed is not None and not 0 <= cfg.sim_seed <= MAX_SEED:
        raise ConfigError(f"{source}: sim.seed = {cfg.sim_seed}; allowed: 0 to {MAX_SEED} (a whole number, as --seed)")
    serial = _get(doc, "serial", dict, "", {})
    for k in serial:
        if k not in ("port", "baud"):
            raise ConfigError(f"{source}: serial.{k} is unknown; allowed: serial.port, serial.baud")
    cfg.serial_port = _get(serial, "port", str, "serial.", None)
    cfg.serial_baud = _get(serial, "baud", int, "serial.", 115200)
    if not cfg.serial_baud > 0:
        raise ConfigError(f"{source}: serial.baud = {cfg.serial_baud}; allowed: a whole number above 0 (e.g. 115200)")
    motors = [rig for rig in MOTOR_RIGS if rig in doc]
    if len(motors) > 1:
        raise ConfigError(f"{source}: both [{motors[0]}] and [{motors[1]}]; a rig PC wires one motor "
                          f"(allowed: one of {', '.join(f'[{m}]' for m in MOTOR_RIGS)})")
    cfg.mounted_motor = motors[0] if motors else None
    for rig in RIG_ROLES:
        if rig in doc:
            cfg.wiring[rig] = _wiring(rig, _get(doc, rig, dict, ""), source, cfg.backend)
    return cfg


def _check_rate(where: str, rate: float, backend: str, rig: str = "motor") -> None:
    """The sample rate against what the rig's analysis needs (its facts' ``MIN_SAMPLE_RATE_HZ``)
    and the device's limit: a serial board's own maximum is only known from its HELLO_ACK
    (checked when it is opened), so here only what the protocol can carry."""
    facts = RIGS[rig]
    low = facts.MIN_SAMPLE_RATE_HZ
    why = f"below {low:g} {facts.MIN_SAMPLE_RATE_WHY}"
    if backend == "serial":
        if not (rate.is_integer() and low <= rate <= sp.MAX_RATE_HZ):
            raise ConfigError(f"{where} = {rate:g}; allowed: a whole number {low:g} to {sp.MAX_RATE_HZ} S/s ({why}; "
                              f"the serial protocol's CONFIGURE carries {sp.MAX_RATE_HZ} at most, the board's own "
                              f"maximum is checked against its HELLO_ACK when it is opened)")
    elif not low <= rate <= usb6009.MAX_AGGREGATE_RATE_HZ:
        raise ConfigError(f"{where} = {rate:g}; allowed: {low:g} to {usb6009.MAX_AGGREGATE_RATE_HZ:g} S/s ({why}; "
                          f"the USB-6009 samples {usb6009.MAX_AGGREGATE_RATE_HZ:g} S/s at most)")


def _check_range(where: str, range_v, backend: str) -> None:
    """An analog input's range: one of the USB-6009's, or (a serial board, whose one ADC range is
    its own, from its HELLO_ACK, and is not set by the host) any positive number of volts."""
    if backend == "serial":
        if not (isinstance(range_v, (int, float)) and range_v > 0):
            raise ConfigError(f"{where} = {range_v}; allowed: above 0 V (a serial board reads with its own "
                              f"ADC range, from its HELLO_ACK)")
    elif float(range_v) not in DAQ_RANGES_V:
        raise ConfigError(f"{where} = {range_v}; allowed: {', '.join(f'{r:g}' for r in DAQ_RANGES_V)} (USB-6009)")


def _wiring(rig: str, doc: dict, source: str, backend: str = "sim") -> Wiring:
    base = default_wiring(rig)
    roles = RIG_ROLES[rig]
    allowed = {"sample_rate_hz", "block_s", "rpm_per_volt", *roles}
    unknown = sorted(set(doc) - allowed)
    if unknown:
        raise ConfigError(f"{source}: {rig}.{unknown[0]} is unknown; allowed: {', '.join(sorted(allowed))}")
    rate = float(_get(doc, "sample_rate_hz", (int, float), f"{rig}.", base.sample_rate_hz))
    _check_rate(f"{source}: {rig}.sample_rate_hz", rate, backend, rig)
    block_s = float(_get(doc, "block_s", (int, float), f"{rig}.", base.block_s))
    if not 0.001 <= block_s <= 1.0:
        raise ConfigError(f"{source}: {rig}.block_s = {block_s:g}; allowed: 0.001 to 1 s (about 0.1 s is advised for the motor)")
    kn = float(_get(doc, "rpm_per_volt", (int, float), f"{rig}.", base.rpm_per_volt))
    if not kn > 0:
        raise ConfigError(f"{source}: {rig}.rpm_per_volt = {kn:g}; allowed: > 0")
    channels = dict(base.channels) if not any(r in doc for r in roles) else {}
    for role in roles:
        if role not in doc:
            continue
        channels[role] = _channel(rig, role, _get(doc, role, dict, f"{rig}."), roles[role], source, backend)
    return Wiring(rig, channels, sample_rate_hz=rate, block_s=block_s, rpm_per_volt=kn)


CHANNEL_KEYS = {"channel", "kind", "range_v", "terminal", "scale", "offset", "units"}


def _channel(rig: str, role: str, doc: dict, kinds: tuple[str, ...], source: str, backend: str = "sim") -> Channel:
    where = f"{rig}.{role}."
    unknown = sorted(set(doc) - CHANNEL_KEYS)
    if unknown:
        raise ConfigError(f"{source}: {where}{unknown[0]} is unknown; allowed: {', '.join(sorted(CHANNEL_KEYS))}")
    channel = _get(doc, "channel", str, where)
    if not channel:
        raise ConfigError(f"{source}: {where}channel is missing (e.g. \"Dev1/ai0\")")
    kind = _get(doc, "kind", str, where, kinds[0])
    if kind not in kinds:
        raise ConfigError(f"{source}: {where}kind = {kind!r}; allowed for {role}: {', '.join(kinds)}")
    assert kind in KINDS
    range_v = _get(doc, "range_v", (int, float), where, 10.0 if kind == "ai" else None)
    if kind == "ai":
        _check_range(f"{source}: {where}range_v", range_v, backend)
    terminal = _get(doc, "terminal", str, where, "diff")
    if terminal not in TERMINALS:
        raise ConfigError(f"{source}: {where}terminal = {terminal!r}; allowed: {', '.join(TERMINALS)}")
    units = _get(doc, "units", str, where, "count" if kind == "ci" else "V")
    if role in ("tacho", "optocoupler") and units != "V":
        raise ConfigError(f"{source}: {where}units = {units!r}; the {role} is recorded in volts (allowed: \"V\")")
    if kind == "ci" and units != "count":
        raise ConfigError(f"{source}: {where}units = {units!r}; a counter input is recorded in counts "
                          f"(allowed: \"count\")")
    return Channel(role, kind, channel, float(range_v) if range_v is not None else None, terminal,
                   float(_get(doc, "scale", (int, float), where, 1.0)),
                   float(_get(doc, "offset", (int, float), where, 0.0)), units)


_HEAD = '''\
# pamrig.toml: the rig PC's configuration (pamrig init --rig {rig} wrote this file).
# pamrig looks for it via --config, then in the working directory, then in the
# user's config directory. Without one, pamrig runs the simulated rig.

# Which backend drives the rig: "sim" (simulated), "daqmx" (NI USB-6009), "serial"
# (or a plug-in backend registered under the entry-point group "pamrig.backends").
{backend_note}backend = "sim"

# Where run files go (runs/<name>.h5).
out_dir = "runs"

[limits]
# Requests above this are refused before any output is touched (muscles: 0 to {max_bar:g} bar).
max_pressure_bar = {max_bar:.1f}

[sim]
# Parameter set of the simulated rig: "default", "report", or a path to a .toml.
parameters = "default"
# seed = 1          # fixes the simulated sensor noise

[serial]
# port = "/dev/ttyACM0"
baud = 115200
'''

_MOTOR = '''
[motor]
sample_rate_hz = {rate:.0f}      # the lab sampled the tacho at {rate_k:g} kHz (USB-6009: {max_k:g} kS/s at most;
                            # the analysis needs {min_k:g} kS/s at least)
block_s = {block_s:g}               # read about ten blocks a second (NI's advice)
rpm_per_volt = {kn:.1f}        # tachogenerator constant k_n

[motor.tacho]
channel = "Dev1/ai0"        # differential pair AI0+/AI0-
terminal = "diff"
range_v = 5.0               # +-5 V: 3500 rpm at {kn:g} rpm/V

[motor.optocoupler_supply]
channel = "Dev1/port0/line0"   # drives the optocoupler's 5 V supply: on = motor runs

# Record the optocoupler too (hardware-timed on an analog input):
# [motor.optocoupler]
# channel = "Dev1/ai1"
# kind = "ai"
# range_v = 10.0
'''

_MOTOR_2V_NOTE = '''\
# The two-valve motor runs on a serial board only (the USB-6009 cannot count its
# encoder nor commutate): on the rig PC write backend = "serial" and the board's port
# under [serial] (docs/wiring.md); "sim" runs the simulated two-valve motor.
'''

_MOTOR_2V = '''
# The crank motor with two 3/2 valves and a {lines}-line encoder (docs/wiring.md): this
# table mounts it ([motor] and [motor-2v] are never both in one file).
[motor-2v]
sample_rate_hz = {rate:.0f}      # the tacho and the encoder count, sampled together by the board
                            # ({min_k:g} kS/s at least: the tacho's analysis needs it)
block_s = {block_2v:g}              # {blocks_2v:.0f} blocks a second: the speed controller's update rate
rpm_per_volt = {kn:.1f}        # tachogenerator constant k_n

[motor-2v.tacho]
channel = "adc0"            # the board's analog input 0
terminal = "diff"
range_v = 5.0               # +-5 V: 3500 rpm at {kn:g} rpm/V

[motor-2v.encoder]
channel = "enc0"            # the board's encoder input 0: channels A, B and the index
kind = "ci"                 # a counter input, recorded in counts ({cpr} a turn, 0 at alpha = 0)

[motor-2v.valve_1]
channel = "out0"            # muscle 1's 3/2 valve: energised = on supply, off = vented

[motor-2v.valve_2]
channel = "out1"            # muscle 2's 3/2 valve
'''

_ARM = '''
# The antagonistic arm (docs/arm.md, docs/wiring.md): angle and both pressures on
# single-ended inputs, the four on/off valves on P0.0 to P0.3.
[arm]
sample_rate_hz = {arm_rate:.0f}      # 1 kS/s (at least: the controller is tuned at it)
block_s = {arm_block:g}             # 5 ms blocks: the controller's update rate

[arm.angle]
channel = "Dev1/ai0"        # the angle potentiometer, 0 to 10 V
terminal = "rse"
range_v = 10.0
scale = 10.0                # deg per volt (calibrate: physical = scale * volts + offset)
offset = 0.0
units = "deg"

[arm.p1]
channel = "Dev1/ai1"        # pressure transducer of muscle 1: 0 to 10 V = 0 to 10 bar
terminal = "rse"
range_v = 10.0
scale = 1.0
units = "bar"

[arm.p2]
channel = "Dev1/ai2"        # pressure transducer of muscle 2
terminal = "rse"
range_v = 10.0
scale = 1.0
units = "bar"

[arm.SV_i1]
channel = "Dev1/port0/line0"   # inlet valve of muscle 1
[arm.SV_i2]
channel = "Dev1/port0/line1"   # inlet valve of muscle 2
[arm.SV_o1]
channel = "Dev1/port0/line2"   # outlet valve of muscle 1
[arm.SV_o2]
channel = "Dev1/port0/line3"   # outlet valve of muscle 2
'''

_VALUES = dict(max_bar=MAX_PRESSURE_BAR, rate=motor.TACHO_RATE_HZ, rate_k=motor.TACHO_RATE_HZ / 1000,
               max_k=usb6009.MAX_AGGREGATE_RATE_HZ / 1000,
               min_k=motor.MIN_SAMPLE_RATE_HZ / 1000, block_s=motor.BLOCK_S, kn=motor.RPM_PER_VOLT,
               lines=motor2v.ENCODER_LINES, cpr=motor2v.COUNTS_PER_REV, block_2v=motor2v.BLOCK_S,
               blocks_2v=1.0 / motor2v.BLOCK_S, arm_rate=arm.SAMPLE_RATE_HZ, arm_block=arm.BLOCK_S)


def template(rig: str = "motor") -> str:
    """The commented pamrig.toml ``pamrig init --rig RIG`` writes (one of :data:`TEMPLATE_RIGS`)."""
    if rig not in TEMPLATE_RIGS:
        raise ValueError(f"no configuration template for rig {rig!r}; allowed: {', '.join(TEMPLATE_RIGS)}")
    body = {"motor": _MOTOR, "motor-2v": _MOTOR_2V, "arm": _ARM}[rig]
    note = _MOTOR_2V_NOTE if rig == "motor-2v" else ""
    return (_HEAD + body).format(rig=rig, backend_note=note, **_VALUES)


#: the rigs ``pamrig init --rig`` writes a configuration for
TEMPLATE_RIGS = ("motor", "motor-2v", "arm")
TEMPLATE = template("motor")
