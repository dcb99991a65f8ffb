"""Serial microcontroller-board backend (pyserial), protocol in drivers/serial_protocol.py.

Every byte crosses at one boundary (:meth:`SerialBoard._send` / :meth:`_receive`),
logged at debug level. Every wait has a deadline of its own: pyserial's ``read``
returns after its short timeout, and the loops here end at their deadline whatever
arrives (pyserial's ``readline`` would not: it never times out while bytes keep coming).

Opening a port pulses DTR on most USB-serial chips, which resets an Arduino-style
board into its bootloader for a second or two: pamrig opens the port with DTR and RTS
low and repeats its HELLO until the board answers or the deadline passes.

The host speaks versions 1 and 2 and says 2 in its HELLO; the board answers with the one
both use. A version 1 board drives the 5/2 motor and the arm; the two-valve motor
(``motor-2v``: an encoder in the stream, firmware commutation) needs version 2
(:class:`SerialMotor2VRig`).
"""

from __future__ import annotations

import logging
import re
import time
from collections import deque

import numpy as np

from . import serial_protocol as sp
from ._stream import HardwareStream
from .errors import (DeviceLostError, DeviceNotFoundError, DeviceTimeoutError, DriverError,
                     SamplesLostError, WiringError)
from .rigs import BOARD_PINS, SAFE_OUTPUTS, motor2v
from .rigs.motor2v import Commutation
from .wiring import Wiring

log = logging.getLogger(__name__)

HANDSHAKE_S = 4.0
REPLY_S = 0.5
#: a board may take longer to set up its acquisition (the emulated one builds its simulated rig)
CONFIGURE_S = 5.0
WATCHDOG_MS = 500
KEEPALIVE_S = 0.15
#: board pins of each role when the wiring names USB-6009 channels instead of board pins
DEFAULT_PINS = BOARD_PINS
_PIN = re.compile(r"^(adc|out|in|enc)(\d+)$")


def board_pin(rig: str, role: str, channel: str, kind: str) -> int:
    """The pin number of a role: from ``adcN``/``outN``/``inN``/``encN``, or the board's default."""
    m = _PIN.match(channel) or _PIN.match(DEFAULT_PINS.get(rig, {}).get(role, ""))
    want = {"ai": "adc", "do": "out", "di": "in", "ci": "enc"}[kind]
    if not m or m[1] != want:
        raise WiringError(f"{rig}.{role}: channel {channel!r} is not a board pin; use {want}0, {want}1, ...")
    return int(m[2])


def _board_info(payload: bytes) -> sp.BoardInfo:
    """The board's HELLO_ACK, in a version this host speaks, or one line."""
    try:
        info = sp.BoardInfo.unpack(payload)
    except ValueError as exc:
        raise DriverError(f"the board's HELLO_ACK is malformed: {exc}") from None
    if info.version not in sp.VERSIONS:
        raise DriverError(f"the board speaks protocol version {info.version}; "
                          f"pamrig speaks {' and '.join(map(str, sp.VERSIONS))}")
    return info


class SerialBoard:
    """The protocol over one port: handshake, commands with replies, the sample stream."""

    def __init__(self, port: str, baud: int = 115200, handshake_s: float | None = None):
        try:
            import serial
        except ImportError as exc:  # pragma: no cover - pyserial is a dependency
            raise DeviceNotFoundError(f"the pyserial package is missing ({exc})") from None
        self._serial_mod = serial
        self.port_name = port
        self._ser = serial.Serial()
        self._ser.port = port
        self._ser.baudrate = baud
        self._ser.timeout = 0.02
        self._ser.write_timeout = 1.0
        self._ser.dtr = False   # before open: no reset pulse on boards that honour it
        self._ser.rts = False
        try:
            self._ser.open()
        except (serial.SerialException, OSError) as exc:
            raise DeviceNotFoundError(f"cannot open the serial port {port}: {exc}") from None
        self._decoder = sp.Decoder()
        self._seq_out = 0
        self._seq_in: int | None = None
        self.samples: deque = deque()
        self.replies: deque = deque()
        self.last_sent = 0.0
        self.streaming = False
        try:
            self.info = self._handshake(HANDSHAKE_S if handshake_s is None else handshake_s)
        except BaseException:
            self._ser.close()
            raise

    # -- the one boundary
    def _send(self, ftype: int, payload: bytes = b"") -> None:
        data = sp.encode(ftype, self._seq_out, payload)
        self._seq_out = (self._seq_out + 1) & 0xFF
        log.debug("-> %s seq %d %s", sp.NAMES.get(ftype, ftype), self._seq_out, data.hex())
        try:
            self._ser.write(data)
        except (self._serial_mod.SerialException, OSError) as exc:
            raise DeviceLostError(f"the serial port {self.port_name} went away: {exc}") from None
        self.last_sent = time.monotonic()

    def _receive(self) -> list[sp.Frame]:
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))
        except (self._serial_mod.SerialException, OSError, TypeError) as exc:
            raise DeviceLostError(f"the serial port {self.port_name} went away: {exc}") from None
        if data:
            log.debug("<- %d bytes %s", len(data), data[:64].hex())
        return self._decoder.feed(data)

    # -- dispatch
    def _check_stream(self, frame: sp.Frame) -> None:
        if self._seq_in is not None and frame.seq != (self._seq_in + 1) & 0xFF:
            previous, self._seq_in = self._seq_in, frame.seq
            raise SamplesLostError(f"sequence gap on the serial link: frame {frame.seq} after {previous} "
                                   f"({(frame.seq - previous - 1) & 0xFF} frames lost)")
        self._seq_in = frame.seq

    def _pump(self, strict: bool = True) -> None:
        frames = self._receive()
        if strict and (self._decoder.dropped or self._decoder.bad_frames):
            dropped, bad = self._decoder.dropped, self._decoder.bad_frames
            self._decoder.dropped = self._decoder.bad_frames = 0   # so the safe state can still be sent
            raise DriverError(f"garbage on the serial link: {dropped} bytes that are not frames "
                              f"({bad} with a bad checksum)")
        for f in frames:
            if strict:
                self._check_stream(f)
            else:
                self._seq_in = f.seq
            if f.type == sp.SAMPLES:
                self.samples.append(f)
            elif f.type == sp.ERROR:
                code, msg = sp.unpack_error(f.payload)
                raise DriverError(f"the board reports: {sp.ERROR_NAMES.get(code, f'error {code}')}"
                                  f"{': ' + msg if msg else ''}")
            else:
                self.replies.append(f)

    def request(self, ftype: int, payload: bytes = b"", reply: int = sp.ACK, timeout_s: float = REPLY_S,
                strict: bool = True) -> sp.Frame:
        """Send a command and wait for its reply. ``strict=False`` (the safe state after a
        link fault) tolerates garbage and gaps on the way, to get the command through."""
        self._send(ftype, payload)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            self._pump(strict)
            while self.replies:
                f = self.replies.popleft()
                # an ACK answers the command it names: a late ACK of a PING is not this command's
                if f.type == reply and (reply != sp.ACK or f.payload[:1] == bytes([ftype])):
                    return f
                log.debug("%s while waiting for the %s of %s", f.name, sp.NAMES.get(reply), sp.NAMES.get(ftype))
        raise DeviceTimeoutError(f"the board did not answer {sp.NAMES.get(ftype)} within {timeout_s:g} s "
                                 f"(port {self.port_name})")

    def _handshake(self, timeout_s: float) -> sp.BoardInfo:
        deadline = time.monotonic() + timeout_s
        self._ser.reset_input_buffer()
        while time.monotonic() < deadline:
            self._send(sp.HELLO, bytes([sp.VERSION]))
            wait = min(deadline, time.monotonic() + REPLY_S)
            while time.monotonic() < wait:
                for f in self._receive():   # boot messages and garbage are allowed here
                    if f.type == sp.HELLO_ACK:
                        info = _board_info(f.payload)
                        self._decoder = sp.Decoder()   # from here on, every byte must be a frame
                        self._seq_in = f.seq
                        log.info("board %s on %s: %s", info.name, self.port_name, info)
                        return info
        raise DeviceTimeoutError(f"no pamrig board answers on {self.port_name} within {timeout_s:g} s "
                                 f"(is it the right port, and is the board's firmware running?)")

    def keepalive(self) -> None:
        if time.monotonic() - self.last_sent > KEEPALIVE_S:
            self._send(sp.PING)

    def close(self) -> None:
        try:
            if self._ser.is_open:
                self._ser.close()
        except Exception as exc:  # the port may already be gone
            log.debug("closing %s: %s", self.port_name, exc)


class SerialAnalogStream(HardwareStream):
    """The board's sample stream: the ADC channels in volts, then (version 2) the
    encoders as continuous counts, unwrapped from the i16 values the frames carry."""

    def __init__(self, rig: "SerialRig"):
        super().__init__(rig)
        self._next_index = 0
        self._n_adc = len(rig.adc_roles)
        self._pending = np.empty((0, len(rig.ai_roles)))
        self._lsb = rig.board.info.adc_range_v / (1 << (rig.board.info.adc_bits - 1))
        self._last: list[tuple[int, int] | None] = [None] * len(rig.enc_roles)

    def start(self) -> None:
        self._last = [None] * len(self._last)
        self._rig.board.request(sp.START)
        self._rig.board.streaming = True

    def stop(self) -> None:
        board = self._rig.board
        if board.streaming:
            board.streaming = False
            try:
                board._send(sp.STOP)
            except DriverError as exc:
                log.debug("stop: %s", exc)

    def _values(self, codes: np.ndarray) -> np.ndarray:
        """One frame's codes as values: volts of the ADC channels, counts of the encoders."""
        out = np.empty(codes.shape)
        out[:, :self._n_adc] = codes[:, :self._n_adc] * self._lsb
        for j in range(len(self._last)):
            out[:, self._n_adc + j], self._last[j] = sp.unwrap_counts(codes[:, self._n_adc + j], self._last[j])
        return out

    def read_into(self, buffer: np.ndarray, timeout_s: float = 10.0) -> int:
        if buffer.ndim != 2 or buffer.shape[0] != len(self.roles):
            raise ValueError(f"buffer must have shape ({len(self.roles)}, n), got {buffer.shape}")
        n = buffer.shape[1]
        board = self._rig.board
        deadline = time.monotonic() + timeout_s
        have = self._pending.shape[0]
        chunks = [self._pending] if have else []
        while have < n:
            if time.monotonic() > deadline:
                held = board._decoder.pending
                why = f" ({held} bytes of a truncated frame)" if held else ""
                raise DeviceTimeoutError(f"the board sent no samples for {timeout_s:g} s{why}: "
                                         f"stalled, or the link is broken")
            board.keepalive()
            board._pump()
            while board.samples:
                first, codes = sp.unpack_samples(board.samples.popleft().payload, len(self.roles))
                if first != self._next_index & 0xFFFFFFFF:
                    raise SamplesLostError(f"samples lost on the serial link: expected sample {self._next_index}, "
                                           f"the board sent {first}")
                self._next_index += codes.shape[0]
                chunks.append(self._values(codes))
                have += codes.shape[0]
        data = np.concatenate(chunks) if len(chunks) > 1 else chunks[0]
        buffer[:] = data[:n].T
        self._pending = data[n:]
        self._read += n
        return n


class SerialOutputs:
    def __init__(self, rig: "SerialRig"):
        self._rig = rig
        self._mask = 0

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self._rig.out_pins)

    def _write(self, strict: bool = True) -> None:
        self._rig.board.request(sp.SET_OUTPUTS, self._mask.to_bytes(2, "little"), strict=strict)

    def clear(self, roles: tuple[str, ...]) -> None:
        """Forget that ``roles`` were on (the board switched them off itself)."""
        for role in roles:
            self._mask &= ~(1 << self._rig.out_pins[role])

    def write(self, role: str, value: bool) -> None:
        if role not in self._rig.out_pins:
            raise WiringError(f"role {role!r} is not wired to an output; wired: {', '.join(self.roles) or 'none'}")
        if role in self._rig.commutated():
            raise WiringError(f"{role} follows the encoder while the board commutates; "
                              f"commutate(False) hands it back")
        bit = 1 << self._rig.out_pins[role]
        self._mask = (self._mask | bit) if value else (self._mask & ~bit)
        self._write()

    def safe_state(self) -> None:
        """Commutation off (a rig that commutates), then every output to its safe value; the
        outputs are sent even when stopping the commutation failed (the first error is raised)."""
        failed: DriverError | None = None
        try:
            self._rig.stop_commutating()
        except DriverError as exc:
            failed = exc
        for role, pin in self._rig.out_pins.items():
            if role in SAFE_OUTPUTS and not SAFE_OUTPUTS[role]:
                self._mask &= ~(1 << pin)
        self._write(strict=False)
        if failed is not None:
            raise failed


class SerialInputs:
    def __init__(self, rig: "SerialRig"):
        self._rig = rig

    @property
    def roles(self) -> tuple[str, ...]:
        return tuple(self._rig.in_pins)

    def read(self, role: str) -> bool:
        if role not in self._rig.in_pins:
            raise WiringError(f"role {role!r} is not wired to a digital input; wired: {', '.join(self.roles) or 'none'}")
        f = self._rig.board.request(sp.GET_INPUTS, reply=sp.INPUTS)
        return bool(int.from_bytes(f.payload[:2], "little") >> self._rig.in_pins[role] & 1)


class SerialRig:
    backend = "serial"

    def device_info(self) -> dict:
        """The board's own description (its HELLO_ACK) and the port it is on."""
        i = self.board.info
        return {"board": i.name, "protocol_version": i.version, "port": self.board.port_name,
                "n_adc": i.n_adc, "n_out": i.n_out, "n_in": i.n_in, "max_rate_hz": i.max_rate_hz,
                "adc_bits": i.adc_bits, "adc_range_v": i.adc_range_v,
                "n_enc": i.n_enc, "encoder_lines": i.encoder_lines}

    def __init__(self, wiring: Wiring, port: str | None, baud: int = 115200):
        if not port:
            raise WiringError("the serial backend needs a port: --port /dev/ttyACM0 (or [serial] port in pamrig.toml)")
        self.wiring = wiring
        self.rig = wiring.rig
        ai, ci = wiring.of_kind("ai"), wiring.of_kind("ci")
        self.adc_roles = tuple(c.role for c in ai)
        self.enc_roles = tuple(c.role for c in ci)
        #: the stream's roles: the ADC channels, then the encoders (as a SAMPLES frame holds them)
        self.ai_roles = self.adc_roles + self.enc_roles
        self.adc_pins = tuple(board_pin(self.rig, c.role, c.channel, "ai") for c in ai)
        self.enc_pins = tuple(board_pin(self.rig, c.role, c.channel, "ci") for c in ci)
        self.out_pins = {c.role: board_pin(self.rig, c.role, c.channel, "do") for c in wiring.of_kind("do")}
        self.in_pins = {c.role: board_pin(self.rig, c.role, c.channel, "di") for c in wiring.of_kind("di")}
        self.board = SerialBoard(port, baud)
        try:
            self._check_board(self.board.info)
            self._configure()
            self.analog = SerialAnalogStream(self)
            self.outputs = SerialOutputs(self)
            self.inputs = SerialInputs(self)
            self.outputs.safe_state()
        except BaseException:
            self.board.close()
            raise

    def _check_board(self, info: sp.BoardInfo) -> None:
        """Refuse, in one line, a board that cannot serve this wiring."""
        if self.wiring.sample_rate_hz > info.max_rate_hz:
            raise WiringError(f"{self.wiring.sample_rate_hz:g} S/s is more than the board {info.name!r} "
                              f"streams ({info.max_rate_hz} S/s at most)")
        if self.adc_pins and max(self.adc_pins) >= info.n_adc:
            raise WiringError(f"the board has {info.n_adc} analog inputs; the wiring uses adc{max(self.adc_pins)}")
        if self.out_pins and max(self.out_pins.values()) >= info.n_out:
            raise WiringError(f"the board has {info.n_out} outputs; the wiring uses out{max(self.out_pins.values())}")
        if self.enc_pins and info.version < 2:
            raise WiringError(f"the wiring streams an encoder ({', '.join(self.enc_roles)}), which needs a "
                              f"version-2 board; this board speaks version {info.version}")
        if self.enc_pins and max(self.enc_pins) >= info.n_enc:
            raise WiringError(f"the board has {info.n_enc} encoder inputs; the wiring uses enc{max(self.enc_pins)}")

    def _configure(self) -> None:
        n = max(1, len(self.ai_roles))
        per_frame = max(1, min(int(self.wiring.sample_rate_hz // 100), (sp.MAX_PAYLOAD - 6) // (2 * n)))
        cfg = sp.Config(int(self.wiring.sample_rate_hz), self.adc_pins, per_frame, WATCHDOG_MS, self.enc_pins)
        self.board.request(sp.CONFIGURE, cfg.pack(), timeout_s=CONFIGURE_S)

    def commutated(self) -> tuple[str, ...]:
        """The output roles the board drives from the encoder now (none: it does not commutate)."""
        return ()

    def stop_commutating(self) -> None:
        """Part of the safe state: a rig that commutates stops (this one never does)."""

    def close(self) -> None:
        """Safe state, stop the stream, close the port; if the board cannot be reached,
        its watchdog puts it in the safe state by itself."""
        try:
            self.outputs.safe_state()
        except DriverError as exc:
            log.warning("could not set the safe state over the link (%s); the board's watchdog will", exc)
        finally:
            self.analog.stop()
            self.board.close()

    def __enter__(self) -> "SerialRig":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


#: the valves the two-valve motor's board commutates, in the order of a Commutation's windows
VALVES_2V = ("valve_1", "valve_2")


class SerialMotor2VRig(SerialRig):
    """The two-valve motor on a version-2 board: the encoder in the stream, and the board
    commutating the valves from it (:class:`drivers.protocols.SupportsCommutation`)."""

    def __init__(self, wiring: Wiring, port: str | None, baud: int = 115200):
        for role in ("encoder", *VALVES_2V):
            if role not in wiring.channels:
                raise WiringError(f"motor-2v.{role} is not wired; the board commutates the valves "
                                  f"from the encoder (docs/wiring.md)")
        self._windows: Commutation | None = None
        self._commutating = False
        super().__init__(wiring, port, baud)

    def _check_board(self, info: sp.BoardInfo) -> None:
        if info.version < 2:
            raise WiringError(f"the two-valve motor needs a version-2 board; this board speaks version {info.version}")
        if info.n_enc == 0:
            raise WiringError(f"the board {info.name!r} has no encoder input; the two-valve motor's encoder "
                              f"needs one (enc0, docs/wiring.md)")
        if info.encoder_lines != motor2v.ENCODER_LINES:
            raise WiringError(f"the board's encoder has {info.encoder_lines} lines; the two-valve motor's has "
                              f"{motor2v.ENCODER_LINES} (drivers/rigs/motor2v.py)")
        super()._check_board(info)

    def commutated(self) -> tuple[str, ...]:
        return VALVES_2V if self._commutating else ()

    def set_commutation(self, commutation: Commutation) -> None:
        """Load the fill windows; the board applies them from the next encoder count."""
        if not isinstance(commutation, Commutation):
            raise TypeError(f"set_commutation takes a Commutation, not {type(commutation).__name__}")
        on1, off1, on2, off2 = commutation.counts()
        pins = [self.out_pins[v] for v in VALVES_2V]
        windows = sp.Windows(self.enc_pins[self.enc_roles.index("encoder")],
                             ((pins[0], on1, off1), (pins[1], on2, off2)))
        self.board.request(sp.SET_COMMUTATION, windows.pack())
        self._windows = commutation

    def commutate(self, on: bool) -> None:
        """True: the valves follow the encoder windows; False: back to ``outputs.write``, both off."""
        if on and self._windows is None:
            raise WiringError("commutate(True) before set_commutation: the board has no fill windows")
        self.board.request(sp.COMMUTATE, bytes([1 if on else 0]))
        self._commutating = bool(on)
        self.outputs.clear(VALVES_2V)

    def stop_commutating(self) -> None:
        """The safe state's first step, tolerant of a faulty link as the safe state is."""
        self._commutating = False
        self.board.request(sp.COMMUTATE, b"\x00", strict=False)
        self.outputs.clear(VALVES_2V)


def open_rig(wiring: Wiring, *, port: str | None = None, baud: int = 115200, **_options) -> SerialRig:
    if wiring.rig == "motor-2v":
        return SerialMotor2VRig(wiring, port, baud)
    return SerialRig(wiring, port, baud)
