"""A pamrig serial board, emulated on a real pseudo-terminal, driving the simulated rig.

Hardware in the loop over a real serial link: the emulator opens a pty pair, speaks the
board protocol (drivers/serial_protocol.py) on the master side, and runs the simulated
plant — its outputs are the rig's inputs (out0 = optocoupler supply, out1 = valve; on
the arm out0..out3 = SV_i1, SV_o1, SV_i2, SV_o2), its ADC channels sample the rig's
sensors, paced by the wall clock. Point the serial backend at ``emulator.port``.

Like real firmware it has a watchdog: when the host is silent for the configured time
while streaming, the outputs go to the safe state and an ERROR frame says so.
For tests it can misbehave on purpose (``fault=...``, after ``fault_after`` frames).

It speaks protocol version 2 (``version=1`` emulates a version 1 board): for the
two-valve motor (``motor-2v``) it streams the encoder count and forwards the
commutation commands to the simulated rig, which commutates inside its plant at
encoder resolution, as the board's firmware does.
"""

from __future__ import annotations

import logging
import os
import select
import threading
import time
import tty
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from drivers import serial_protocol as sp
from drivers.protocols import SupportsCommutation
from drivers.rigs import RIGS, motor2v
from drivers.rigs.arm import ArmManualSettings
from drivers.rigs.motor import MotorManualSettings
from drivers.rigs.motor2v import Commutation
from drivers.wiring import Channel, Wiring

from . import backend
from .backend import SimArmRig, SimMotorRig

log = logging.getLogger(__name__)

FAULTS = ("garbage", "truncate", "stall", "vanish", "gap")
ADC_BITS = 16
ADC_RANGE_V = 10.0
MAX_RATE = 50_000
OUTBOX_LIMIT = 256 * 1024

#: the board's ADC channels, outputs and encoder inputs of each rig, in pin order
PINS = {name: {"adc": facts.BOARD_ADC, "out": facts.BOARD_OUT,
               "enc": tuple(r for r, pin in sorted(facts.BOARD_PINS.items(), key=lambda rp: rp[1])
                            if pin.startswith("enc"))}
        for name, facts in RIGS.items()}
MOTOR_PINS, ARM_PINS = PINS["motor"], PINS["arm"]
VERSIONS = sp.VERSIONS


def _transfer(rig_name: str, role: str) -> dict:
    """The sensor's volts-to-physical transfer of a role (``scale``, ``offset``, ``units``), as
    the rig's wiring has it: the board's ADC sees the sensor's volts, so the emulated sensor
    must put out what the host's wiring reads back (the arm's angle sensor gives 10 deg/V:
    without it the host read ten times the angle)."""
    facts = RIGS[rig_name].DEFAULT_CHANNELS.get(role, {})
    return {k: facts[k] for k in ("scale", "offset", "units") if k in facts}


@dataclass
class _Session:
    """What the board holds between frames: its configuration, the rig, the stream's clock."""

    decoder: sp.Decoder
    last_heard: float
    cfg: sp.Config | None = None
    rig: Any = None
    buf: np.ndarray | None = None
    streaming: bool = False
    t0: float = 0.0
    sent: int = 0
    #: the protocol version agreed in the last HELLO
    version: int = 1
    #: rows of the rig's stream that feed the configured ADC pins, then the encoder pins
    rows: tuple[int, ...] = ()
    #: whole turns taken off the encoder count at START (the stream begins within the first turn)
    enc_offset: int | None = None


class BoardEmulator:
    """Run with ``with BoardEmulator(...) as emu: ... emu.port ...`` or ``start()``/``stop()``."""

    def __init__(self, rig: str = "motor", settings: MotorManualSettings | ArmManualSettings | None = None,
                 parameters=None, seed: int | None = None,
                 fault: str | None = None, fault_after: int = 20, version: int = sp.VERSION):
        if fault is not None and fault not in FAULTS:
            raise ValueError(f"fault {fault!r}; allowed: {', '.join(FAULTS)}")
        if version not in VERSIONS:
            raise ValueError(f"board protocol version {version}; allowed: {', '.join(map(str, VERSIONS))}")
        #: the highest protocol version the emulated board speaks
        self.version = version
        self.rig_name = rig
        #: the operator's settings (None: the simulated plant's own defaults)
        self.settings = settings
        self.parameters = parameters
        self.seed = seed
        self.fault = fault
        self.fault_after = fault_after
        self.pins = PINS[rig]
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        #: bytes waiting to go out: a board's transmit buffer (it never blocks on a slow host)
        self._outbox = bytearray()
        self.overflowed = False
        self.port = os.ttyname(self.slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._seq = 0
        self.frames_sent = 0
        self.outputs_mask = 0
        self.watchdog_tripped = False
        self.safe_states = 0
        self.received: list[sp.Frame] = []
        #: the firmware's commutation: the windows loaded, and whether the valves follow them
        self.windows: Commutation | None = None
        self.commutating = False
        #: the simulated rig behind the board (made at each CONFIGURE)
        self.sim_rig: Any = None
        self.info = self.info_for(version)

    def info_for(self, version: int) -> sp.BoardInfo:
        """The HELLO_ACK of the board answering in ``version`` (encoders exist from version 2)."""
        n_enc = len(self.pins["enc"]) if version >= 2 else 0
        return sp.BoardInfo(version, len(self.pins["adc"]), len(self.pins["out"]), 1, MAX_RATE, ADC_BITS,
                            ADC_RANGE_V, f"pamrig-emulator ({self.rig_name})", n_enc,
                            motor2v.ENCODER_LINES if n_enc else 0)

    # -- lifetime
    def start(self) -> "BoardEmulator":
        # the plant's first set-up compiles it (seconds): done now, so the host's CONFIGURE,
        # which a real board answers at once, does not time out on the first run
        self._make_rig(sp.Config(rate_hz=1000, samples_per_frame=10, adc_pins=(0,), watchdog_ms=1000))
        self._thread = threading.Thread(target=self._serve, name="pamrig-board-emulator", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5)
        for fd in (self.master, self.slave):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self) -> "BoardEmulator":
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # -- the board
    def _send(self, ftype: int, payload: bytes = b"") -> None:
        if ftype == sp.SAMPLES and len(self._outbox) > OUTBOX_LIMIT:
            # the host does not read: like firmware, drop the frame (the host sees the gap)
            if not self.overflowed:
                self.overflowed = True
                log.warning("emulated board: transmit buffer full, dropping samples")
            self._seq = (self._seq + 1) & 0xFF
            return
        data = sp.encode(ftype, self._seq, payload)
        self._seq = (self._seq + 1) & 0xFF
        self.frames_sent += 1
        self._raw(data)

    def _raw(self, data: bytes) -> None:
        self._outbox += data
        self._flush()

    def _flush(self) -> None:
        while self._outbox and self.master >= 0:
            try:
                n = os.write(self.master, self._outbox)
            except BlockingIOError:
                return
            del self._outbox[:n]

    def _make_rig(self, cfg: sp.Config):
        adc_roles = [self.pins["adc"][p] for p in cfg.adc_pins]
        channels = {r: Channel(r, "ai", f"adc{self.pins['adc'].index(r)}", range_v=ADC_RANGE_V, terminal="rse",
                               **_transfer(self.rig_name, r))
                    for r in adc_roles}
        for p in cfg.enc_pins:
            channels[self.pins["enc"][p]] = Channel(self.pins["enc"][p], "ci", f"enc{p}", units="count")
        for k, r in enumerate(self.pins["out"]):
            channels[r] = Channel(r, "do", f"out{k}")
        wiring = Wiring(self.rig_name, channels, sample_rate_hz=float(cfg.rate_hz))
        rig: Any
        if self.rig_name == "motor":
            rig = SimMotorRig(wiring, parameters=self.parameters or "default", seed=self.seed)
        elif self.rig_name == "arm":
            rig = SimArmRig(wiring, seed=self.seed)
        else:
            rig = backend.open_rig(wiring, parameters=self.parameters, seed=self.seed)
        if self.settings is not None:
            rig.apply_manual_settings(self.settings)  # checked by the rig
        return rig

    def _commutated(self) -> tuple[str, ...]:
        return motor2v.BOARD_OUT if self.commutating else ()

    def _apply_outputs(self, rig) -> None:
        for k, role in enumerate(self.pins["out"]):
            if role in rig.outputs.roles and role not in self._commutated():
                rig.outputs.write(role, bool(self.outputs_mask >> k & 1))

    def _serve(self) -> None:
        """The board's main loop: answer frames, watch the host, stream samples."""
        state = _Session(sp.Decoder(), time.monotonic())
        try:
            while not self._stop.is_set():
                self._flush()
                r, _, _ = select.select([self.master], [], [], 0.002)
                if r and not self._receive(state):
                    return
                if state.streaming and self._watchdog_expired(state):
                    continue
                if state.streaming and not self._stream(state):
                    return
        finally:
            if state.rig is not None:
                self._go_safe(state.rig)

    def _receive(self, state: "_Session") -> bool:
        """Read what the host sent and answer each frame; False when the port is gone."""
        try:
            data = os.read(self.master, 65536)
        except BlockingIOError:
            data = b""
        except OSError:
            return False
        for f in state.decoder.feed(data):
            state.last_heard = time.monotonic()
            self.received.append(f)
            self._answer(f, state)
        return True

    def _answer(self, f: sp.Frame, state: "_Session") -> None:
        if f.type == sp.HELLO:
            state.version = min(f.payload[0] if f.payload else 1, self.version)
            self.info = self.info_for(state.version)
            self._send(sp.HELLO_ACK, self.info.pack())
        elif f.type == sp.CONFIGURE:
            self._configure(f, state)
        elif f.type == sp.START:
            self._start(state)
        elif f.type == sp.STOP:
            state.streaming = False
            self._send(sp.ACK, bytes([sp.STOP]))
        elif f.type == sp.SET_OUTPUTS:
            self.outputs_mask = int.from_bytes(f.payload[:2], "little")
            if state.rig is not None:
                self._apply_outputs(state.rig)
            self._send(sp.ACK, bytes([sp.SET_OUTPUTS]))
        elif f.type == sp.GET_INPUTS:
            self._send(sp.INPUTS, (0).to_bytes(2, "little"))
        elif f.type == sp.PING:
            self._send(sp.ACK, bytes([sp.PING]))
        elif f.type in (sp.SET_COMMUTATION, sp.COMMUTATE) and state.version >= 2:
            self._commutation_frame(f, state)
        else:
            self._send(sp.ERROR, sp.pack_error(sp.ERR_UNKNOWN_TYPE, f"type 0x{f.type:02X}"))

    def _start(self, state: "_Session") -> None:
        if state.rig is None:
            self._send(sp.ERROR, sp.pack_error(sp.ERR_NOT_CONFIGURED))
            return
        state.rig.analog.start()
        self._apply_outputs(state.rig)
        state.streaming, state.t0, state.sent, state.enc_offset = True, time.monotonic(), 0, None
        self._send(sp.ACK, bytes([sp.START]))

    def _configure(self, f: sp.Frame, state: "_Session") -> None:
        try:
            cfg = sp.Config.unpack(f.payload)
            if not 0 < cfg.rate_hz <= MAX_RATE or any(p >= self.info.n_adc for p in cfg.adc_pins):
                raise ValueError("rate or pins out of range")
            if any(p >= self.info.n_enc for p in cfg.enc_pins):
                raise ValueError(f"encoder pins out of range (the board has {self.info.n_enc})")
            self.commutating, self.windows = False, None
            state.rig = self.sim_rig = self._make_rig(cfg)
            state.cfg = cfg
            roles = tuple(state.rig.analog.roles)
            state.rows = tuple(roles.index(r) for r in [*(self.pins["adc"][p] for p in cfg.adc_pins),
                                                        *(self.pins["enc"][p] for p in cfg.enc_pins)])
            state.buf = np.empty((len(roles), cfg.samples_per_frame))
            self._send(sp.ACK, bytes([sp.CONFIGURE]))
        except (ValueError, IndexError, struct.error) as exc:
            self._send(sp.ERROR, sp.pack_error(sp.ERR_BAD_CONFIG, str(exc)))

    def _commutation_frame(self, f: sp.Frame, state: "_Session") -> None:
        """SET_COMMUTATION and COMMUTATE (version 2), forwarded to the simulated rig."""
        rig = state.rig
        if not isinstance(rig, SupportsCommutation):
            self._send(sp.ERROR, sp.pack_error(sp.ERR_NOT_CONFIGURED, f"the emulated {self.rig_name} "
                                               f"does not commutate" if rig is not None else ""))
            return
        if f.type == sp.SET_COMMUTATION:
            try:
                windows = self._commutation_of(sp.Windows.unpack(f.payload))
            except ValueError as exc:
                self._send(sp.ERROR, sp.pack_error(sp.ERR_BAD_CONFIG, str(exc)))
                return
            rig.set_commutation(windows)
            self.windows = windows
        else:
            on = bool(f.payload[:1] and f.payload[0])
            if on and self.windows is None:
                self._send(sp.ERROR, sp.pack_error(sp.ERR_NO_WINDOWS))
                return
            rig.commutate(on)
            self.commutating = on
            for k, role in enumerate(self.pins["out"]):
                if role in motor2v.BOARD_OUT:
                    self.outputs_mask &= ~(1 << k)   # handed back de-energised
        self._send(sp.ACK, bytes([f.type]))

    def _commutation_of(self, windows: sp.Windows) -> Commutation:
        """The firmware's windows (output pins, counts) as the rig's Commutation (degrees: the
        middle of each count, so that every window falls on the same counts)."""
        if windows.encoder >= self.info.n_enc:
            raise ValueError(f"encoder {windows.encoder}: the board has {self.info.n_enc}")
        by_role: dict[str, tuple[int, int]] = {}
        for pin, on, off in windows.outputs:
            if pin >= len(self.pins["out"]) or max(on, off) >= motor2v.COUNTS_PER_REV:
                raise ValueError(f"window of out{pin} [{on}, {off}): pins 0 to {len(self.pins['out']) - 1}, "
                                 f"counts 0 to {motor2v.COUNTS_PER_REV - 1}")
            by_role[self.pins["out"][pin]] = (on, off)
        if set(by_role) != set(motor2v.BOARD_OUT):
            raise ValueError(f"windows for {', '.join(sorted(by_role)) or 'no output'}; "
                             f"the board commutates {' and '.join(motor2v.BOARD_OUT)}")
        deg = [(c + 0.5) * 360.0 / motor2v.COUNTS_PER_REV for role in motor2v.BOARD_OUT for c in by_role[role]]
        return Commutation(*deg)

    def _watchdog_expired(self, state: "_Session") -> bool:
        """Like firmware: a silent host while streaming puts the outputs in the safe state."""
        cfg = state.cfg
        if cfg is None or time.monotonic() - state.last_heard <= cfg.watchdog_ms / 1000.0:
            return False
        self._go_safe(state.rig)
        state.streaming = False
        self.watchdog_tripped = True
        self._send(sp.ERROR, sp.pack_error(sp.ERR_WATCHDOG, f"no frame for {cfg.watchdog_ms} ms"))
        return True

    def _stream(self, state: "_Session") -> bool:
        """Send the sample frames that are due by the wall clock; False when a fault ends the link."""
        cfg, rig, buf = state.cfg, state.rig, state.buf
        if cfg is None or rig is None or buf is None:
            return True
        due = int((time.monotonic() - state.t0) * cfg.rate_hz)
        while state.sent + cfg.samples_per_frame <= due:
            rig.analog.read_into(buf)
            codes = self._codes(state, buf)
            if self._misbehave(state.sent, codes):
                if self.fault in ("stall", "vanish"):
                    return False
            else:
                self._send(sp.SAMPLES, sp.pack_samples(state.sent, codes))
            state.sent += cfg.samples_per_frame
        return True

    def _codes(self, state: "_Session", buf: np.ndarray) -> np.ndarray:
        """One frame's values as the board sends them: ADC codes, then encoder counts
        (i16, wrapping; whole turns before START taken off, so the stream begins in the first)."""
        assert state.cfg is not None
        n_adc = len(state.cfg.adc_pins)
        codes = np.empty((buf.shape[1], len(state.rows)), dtype="<i2")
        adc = buf[list(state.rows[:n_adc])].T
        codes[:, :n_adc] = np.clip(np.rint(adc / ADC_RANGE_V * (1 << (ADC_BITS - 1))), -32768, 32767)
        if len(state.rows) > n_adc:
            counts = np.rint(buf[list(state.rows[n_adc:])].T).astype(np.int64)
            if state.enc_offset is None:
                state.enc_offset = int(counts[0, 0]) // motor2v.COUNTS_PER_REV * motor2v.COUNTS_PER_REV
            codes[:, n_adc:] = sp.wrap_counts(counts - state.enc_offset)
        return codes

    def _go_safe(self, rig) -> None:
        """Every output off and (the two-valve motor) commutation off, as the firmware's watchdog does."""
        self.outputs_mask = 0
        self.commutating = False
        self.safe_states += 1
        if rig is not None:
            rig.outputs.safe_state()

    def _misbehave(self, first: int, codes: np.ndarray) -> bool:
        """Do the configured fault once, after ``fault_after`` sample frames; True if the
        frame was not sent normally."""
        if self.fault is None or self.frames_sent < self.fault_after:
            return False
        fault, self.fault = self.fault, "done"
        if fault == "done":
            return False
        if fault == "garbage":
            self._raw(b"\x00\x13garbage\xff" * 3)
            return False
        if fault == "truncate":
            frame = sp.encode(sp.SAMPLES, self._seq, sp.pack_samples(first, codes))
            self._raw(frame[: len(frame) // 2])
            self.fault = "stall"
            return True
        if fault == "gap":
            self._seq = (self._seq + 3) & 0xFF
            return False
        if fault == "vanish":
            self.fault = "vanish"
            os.close(self.slave)
            os.close(self.master)
            self.master = self.slave = -1
            return True
        self.fault = "stall"   # stall: stop sending, keep the port open
        return True
