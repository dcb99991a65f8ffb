"""NI-DAQmx backend for the NI USB-6009, behind the driver Protocols.

- analog inputs: one continuous, hardware-timed task; blocks are read with nidaqmx's
  ``AnalogMultiChannelReader.read_many_sample`` into the caller's preallocated buffer;
  after every read the samples the device has acquired are compared with those
  delivered, so a lost sample is an error, never silent;
- digital outputs and inputs: software-timed, on demand, one line per role
  (``DigitalMultiChannelWriter.write_one_sample_one_line``), as the USB-6009's are;
- nidaqmx's errors are mapped onto the Protocols' (lost samples, overflow, timeout,
  device removed, driver missing).

The USB-6009 samples at 48 kS/s at most, aggregate over all its analog channels;
single-ended inputs have one range (+-10 V), differential ones eight.
"""

from __future__ import annotations

import logging

import numpy as np

from ._stream import HardwareStream
from .errors import (DeviceLostError, DeviceNotFoundError, DeviceTimeoutError, DriverError,
                     SamplesLostError, WiringError)
from .rigs import SAFE_OUTPUTS
from .usb6009 import MAX_AGGREGATE_RATE_HZ, ranges_v
from .wiring import Wiring

log = logging.getLogger(__name__)

NO_DRIVER = ("the NI-DAQmx driver is not installed on this PC (nidaqmx found no driver); "
             "install NI-DAQmx, or use --backend sim")
MAX_AGGREGATE_RATE = MAX_AGGREGATE_RATE_HZ
#: the host buffer of the continuous task, in seconds of samples
BUFFER_S = 2.0

#: what each DAQmx error (by its name in ``nidaqmx.error_codes.DAQmxErrors``) means here:
#: the Protocols' error class and the line that says what to do
_MAPPED: dict[str, tuple[type[DriverError], str]] = {
    "SAMPLES_NO_LONGER_AVAILABLE": (SamplesLostError, "samples lost: the USB-6009's buffer was overwritten "
                                    "before pamrig read it (DAQmx {code}); the PC is too slow or blocks too small"),
    "INPUT_FIFO_OVERFLOW": (SamplesLostError, "samples lost: the USB-6009's input FIFO overflowed (DAQmx {code}); "
                            "lower the sample rate or use a USB port without a hub"),
    "INPUT_FIFO_OVERFLOW_2": (SamplesLostError, "samples lost: the USB-6009's onboard memory overflowed "
                              "(DAQmx {code}); lower the sample rate or use a USB port without a hub"),
    "SAMPLES_NOT_YET_AVAILABLE": (DeviceTimeoutError, "timeout: the USB-6009 did not deliver the samples "
                                  "in time (DAQmx {code})"),
    "DEVICE_REMOVED": (DeviceLostError, "the USB-6009 went away (DAQmx {code}): is it still plugged in?"),
    "DEV_CANNOT_BE_ACCESSED": (DeviceLostError, "the USB-6009 went away (DAQmx {code}): is it still plugged in?"),
    "PAL_TRANSFER_ABORTED": (DeviceLostError, "the USB-6009 went away (DAQmx {code}): is it still plugged in?"),
}


def map_error(exc: Exception) -> DriverError:
    """The Protocols' error for a nidaqmx error (one line, with what to do)."""
    import nidaqmx.errors
    from nidaqmx.error_codes import DAQmxErrors

    if isinstance(exc, nidaqmx.errors.DaqNotFoundError):
        return DeviceNotFoundError(NO_DRIVER)
    code = getattr(exc, "error_code", None)
    first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    try:
        name = DAQmxErrors(code).name
    except ValueError:
        name = ""
    if name in _MAPPED:
        cls, line = _MAPPED[name]
        return cls(line.format(code=code))
    return DriverError(f"NI-DAQmx error {code}: {first}")


def _import():
    try:
        import nidaqmx  # noqa: F401
        import nidaqmx.constants
        import nidaqmx.errors
        import nidaqmx.stream_readers
        import nidaqmx.stream_writers
        import nidaqmx.system
    except ImportError as exc:  # pragma: no cover - nidaqmx is a dependency
        raise DeviceNotFoundError(f"the nidaqmx package is missing ({exc}); use --backend sim") from None
    return nidaqmx


def _system():
    nidaqmx = _import()
    try:
        system = nidaqmx.system.System.local()
        _ = system.driver_version  # touches the driver library
    except nidaqmx.errors.DaqNotFoundError:
        raise DeviceNotFoundError(NO_DRIVER) from None
    except nidaqmx.errors.DaqError as exc:
        raise map_error(exc) from None
    return system


def list_devices() -> list[str]:
    """One line per NI device: name, product type, serial number."""
    system = _system()
    return [f"{d.name}: {d.product_type} (serial {d.serial_num:X})" for d in system.devices]


def check_wiring(wiring: Wiring) -> None:
    """Refuse what the USB-6009 cannot do, with a line saying why."""
    ai = wiring.of_kind("ai")
    if not ai:
        raise WiringError(f"the {wiring.rig} needs at least one analog input; none is wired")
    aggregate = wiring.sample_rate_hz * len(ai)
    if aggregate > MAX_AGGREGATE_RATE:
        raise WiringError(f"{len(ai)} analog channels at {wiring.sample_rate_hz:g} S/s need {aggregate:g} S/s; "
                          f"the USB-6009 samples {MAX_AGGREGATE_RATE:g} S/s at most, shared by its channels "
                          f"(at most {MAX_AGGREGATE_RATE / len(ai):g} S/s each)")
    for c in ai:
        allowed = ranges_v(c.terminal)
        if c.range_v not in allowed:
            raise WiringError(f"{wiring.rig}.{c.role}: range +-{c.range_v:g} V is not one of the USB-6009's "
                              f"{'differential' if c.terminal == 'diff' else 'single-ended'} ranges "
                              f"({', '.join(f'{r:g}' for r in allowed)} V)")


class DaqmxAnalogStream(HardwareStream):
    def __init__(self, rig: "DaqmxRig"):
        super().__init__(rig)
        self._started = False

    def start(self) -> None:
        try:
            self._rig.ai_task.start()
        except Exception as exc:
            raise self._rig.mapped(exc) from None
        self._started = True

    def stop(self) -> None:
        if self._started:
            self._started = False
            try:
                self._rig.ai_task.stop()
            except Exception as exc:  # stopping a removed device: nothing left to stop
                log.debug("stopping the analog task: %s", exc)

    def read_into(self, buffer: np.ndarray, timeout_s: float = 10.0) -> int:
        if buffer.ndim != 2 or buffer.shape[0] != len(self.roles):
            raise ValueError(f"buffer must have shape ({len(self.roles)}, n), got {buffer.shape}")
        if not buffer.flags.c_contiguous or buffer.dtype != np.float64:
            raise ValueError("buffer must be a C-contiguous float64 array")
        n = buffer.shape[1]
        rig = self._rig
        try:
            got = rig.ai_reader.read_many_sample(buffer, number_of_samples_per_channel=n, timeout=timeout_s)
            acquired = int(rig.ai_task.in_stream.total_samp_per_chan_acquired)
        except Exception as exc:
            raise rig.mapped(exc) from None
        if got != n:
            raise DeviceTimeoutError(f"the USB-6009 delivered {got} of {n} samples")
        self._read += n
        behind = acquired - self._read
        if behind > rig.buffer_samples:
            raise SamplesLostError(f"samples lost: the device acquired {acquired} samples, pamrig read "
                                   f"{self._read}; {behind - rig.buffer_samples} were overwritten")
        log.debug("read %d samples (acquired %d, %d waiting)", n, acquired, behind)
        return n


class DaqmxOutputs:
    def __init__(self, rig: "DaqmxRig"):
        self._rig = rig
        self._state = np.zeros(len(rig.do_roles), dtype=bool)

    @property
    def roles(self) -> tuple[str, ...]:
        return self._rig.do_roles

    def _write(self) -> None:
        log.debug("digital outputs %s", dict(zip(self.roles, self._state.tolist())))
        try:
            self._rig.do_writer.write_one_sample_one_line(self._state.reshape(-1, 1), timeout=2.0)
        except Exception as exc:
            raise self._rig.mapped(exc) from None

    def write(self, role: str, value: bool) -> None:
        if role not in self.roles:
            raise WiringError(f"role {role!r} is not wired to an output; wired: {', '.join(self.roles) or 'none'}")
        self._state[self.roles.index(role)] = bool(value)
        self._write()

    def safe_state(self) -> None:
        if not self.roles:
            return
        for k, role in enumerate(self.roles):
            if role in SAFE_OUTPUTS:
                self._state[k] = SAFE_OUTPUTS[role]
        self._write()


class DaqmxInputs:
    def __init__(self, rig: "DaqmxRig"):
        self._rig = rig

    @property
    def roles(self) -> tuple[str, ...]:
        return self._rig.di_roles

    def read(self, role: str) -> bool:
        if role not in self.roles:
            raise WiringError(f"role {role!r} is not wired to a digital input; wired: {', '.join(self.roles) or 'none'}")
        data = np.zeros((len(self.roles), 1), dtype=bool)
        try:
            self._rig.di_reader.read_one_sample_one_line(data, timeout=2.0)
        except Exception as exc:
            raise self._rig.mapped(exc) from None
        return bool(data[self.roles.index(role), 0])


class DaqmxRig:
    """The rig on an NI USB-6009: one analog-input task, one digital-output, one digital-input."""

    backend = "daqmx"

    def __init__(self, wiring: Wiring):
        check_wiring(wiring)
        nidaqmx = _import()
        c = nidaqmx.constants
        self.wiring = wiring
        self.rig = wiring.rig
        self.ai_roles = tuple(ch.role for ch in wiring.of_kind("ai"))
        self.do_roles = tuple(ch.role for ch in wiring.of_kind("do"))
        self.di_roles = tuple(ch.role for ch in wiring.of_kind("di"))
        self.buffer_samples = max(int(BUFFER_S * wiring.sample_rate_hz), 10 * wiring.block_samples)
        self._tasks: list = []
        terminals = {"diff": c.TerminalConfiguration.DIFF, "rse": c.TerminalConfiguration.RSE,
                     "nrse": c.TerminalConfiguration.NRSE}
        try:
            self.ai_task = self._task(nidaqmx, "pamrig-ai")
            for ch in wiring.of_kind("ai"):
                assert ch.range_v is not None   # check_wiring refused an analog input without a range
                self.ai_task.ai_channels.add_ai_voltage_chan(
                    ch.channel, name_to_assign_to_channel=ch.role, terminal_config=terminals[ch.terminal],
                    min_val=-ch.range_v, max_val=ch.range_v, units=c.VoltageUnits.VOLTS)
            self.ai_task.timing.cfg_samp_clk_timing(
                wiring.sample_rate_hz, sample_mode=c.AcquisitionType.CONTINUOUS,
                samps_per_chan=self.buffer_samples)
            self.ai_reader = nidaqmx.stream_readers.AnalogMultiChannelReader(self.ai_task.in_stream)
            self.ai_reader.verify_array_shape = False   # read_into checks the shape itself
            self.do_task, self.do_writer = self._digital(nidaqmx, "do", nidaqmx.stream_writers.DigitalMultiChannelWriter)
            self.di_task, self.di_reader = self._digital(nidaqmx, "di", nidaqmx.stream_readers.DigitalMultiChannelReader)
            self.analog = DaqmxAnalogStream(self)
            self.outputs = DaqmxOutputs(self)
            self.inputs = DaqmxInputs(self)
            self.outputs.safe_state()   # the lines come up as inputs with pull-ups: drive them now
        except DriverError:
            self._close_tasks()
            raise
        except Exception as exc:
            self._close_tasks()
            raise self.mapped(exc) from None

    def _task(self, nidaqmx, name: str):
        task = nidaqmx.Task(name)
        self._tasks.append(task)
        return task

    def _digital(self, nidaqmx, kind: str, stream_class):
        """A software-timed task with one line per role of ``kind`` ("do"/"di"), and its stream
        writer or reader; ``(None, None)`` when no role of that kind is wired."""
        channels = self.wiring.of_kind(kind)
        if not channels:
            return None, None
        task = self._task(nidaqmx, f"pamrig-{kind}")
        lines = task.do_channels if kind == "do" else task.di_channels
        add = lines.add_do_chan if kind == "do" else lines.add_di_chan
        for ch in channels:
            add(ch.channel, name_to_assign_to_lines=ch.role,
                line_grouping=nidaqmx.constants.LineGrouping.CHAN_PER_LINE)
        stream = stream_class(task.out_stream if kind == "do" else task.in_stream)
        stream.verify_array_shape = False   # our arrays have the task's shape by construction
        return task, stream

    def device_info(self) -> dict:
        """Product type and serial number of the NI device(s) the wiring uses."""
        nidaqmx = _import()
        names = sorted({ch.channel.split("/", 1)[0] for ch in self.wiring.channels.values() if "/" in ch.channel})
        found = []
        for name in names:
            try:
                d = nidaqmx.system.Device(name)
                found.append({"name": name, "product_type": d.product_type, "serial_number": f"{d.serial_num:X}"})
            except Exception as exc:  # recorded, never fatal: the run goes on
                found.append({"name": name, "error": str(exc)})
        return found[0] if len(found) == 1 else {"devices": found}

    def mapped(self, exc: Exception) -> DriverError:
        return exc if isinstance(exc, DriverError) else map_error(exc)

    def _close_tasks(self) -> None:
        for task in reversed(self._tasks):
            try:
                task.close()
            except Exception as exc:  # a removed device cannot be closed cleanly
                log.debug("closing %s: %s", task, exc)
        self._tasks.clear()

    def close(self) -> None:
        """Safe state, stop, release every task (on every exit path)."""
        try:
            self.outputs.safe_state()
        except DriverError as exc:
            log.warning("could not set the safe state: %s", exc)
        finally:
            self.analog.stop()
            self._close_tasks()

    def __enter__(self) -> "DaqmxRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: why the two-valve motor does not run on the USB-6009 (docs/wiring.md)
NO_MOTOR_2V = ("the USB-6009 cannot count a fast encoder and its software-timed lines are too slow to "
               "commutate: wire the two-valve motor to a serial board (docs/wiring.md)")


def open_rig(wiring: Wiring, **_options) -> DaqmxRig:
    if wiring.rig == "motor-2v":
        raise WiringError(NO_MOTOR_2V)
    return DaqmxRig(wiring)
