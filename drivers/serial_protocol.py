"""The pamrig serial-board protocol, versions 1 and 2 (docs/serial-protocol.md): frames and codec.

Frame::

    0xA5 | type u8 | seq u8 | length u16 LE | payload (length bytes) | CRC-16 u16 LE

The CRC (CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF) covers type, seq, length and
payload. Each side numbers its frames with ``seq`` (0..255, wrapping); a jump is a lost
frame. A decoder resynchronises on the next 0xA5 after a bad frame and counts the bytes
it had to drop, so garbage is detected, never mistaken for data.

Version 2 adds encoder inputs (their count in the sample stream, their presence and
lines in HELLO_ACK) and firmware commutation (SET_COMMUTATION, COMMUTATE). A version 1
exchange is a version 2 exchange without them: the host says the highest version it
speaks in HELLO, the board answers with the version both use.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

SYNC = 0xA5
#: the highest version this host speaks, and every version it accepts from a board
VERSION = 2
VERSIONS = (1, 2)
MAX_PAYLOAD = 8192
#: the highest sample rate a CONFIGURE frame can ask for (u32) [S/s]; a board's own maximum is its HELLO_ACK's
MAX_RATE_HZ = 2**32 - 1
HEADER = struct.Struct("<BBBH")   # sync, type, seq, length

# host -> board
HELLO, CONFIGURE, START, STOP, SET_OUTPUTS, GET_INPUTS, PING = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
# host -> board, version 2
SET_COMMUTATION, COMMUTATE = 0x08, 0x09
# board -> host
HELLO_ACK, ACK, INPUTS, SAMPLES, ERROR = 0x81, 0x82, 0x86, 0x90, 0xEE

NAMES = {HELLO: "HELLO", CONFIGURE: "CONFIGURE", START: "START", STOP: "STOP", SET_OUTPUTS: "SET_OUTPUTS",
         GET_INPUTS: "GET_INPUTS", PING: "PING", HELLO_ACK: "HELLO_ACK", ACK: "ACK", INPUTS: "INPUTS",
         SAMPLES: "SAMPLES", ERROR: "ERROR", SET_COMMUTATION: "SET_COMMUTATION", COMMUTATE: "COMMUTATE"}

# error codes of ERROR frames
ERR_BAD_FRAME, ERR_UNKNOWN_TYPE, ERR_BAD_CONFIG, ERR_OVERFLOW, ERR_WATCHDOG, ERR_NOT_CONFIGURED = 1, 2, 3, 4, 5, 6
# version 2
ERR_NO_WINDOWS = 7
ERROR_NAMES = {ERR_BAD_FRAME: "bad frame", ERR_UNKNOWN_TYPE: "unknown frame type", ERR_BAD_CONFIG: "bad configuration",
               ERR_OVERFLOW: "sample buffer overflow on the board", ERR_WATCHDOG: "watchdog: the host was silent",
               ERR_NOT_CONFIGURED: "not configured",
               ERR_NO_WINDOWS: "commutation switched on before any fill windows were set"}


def crc16(data: bytes, crc: int = 0xFFFF) -> int:
    """CRC-16/CCITT-FALSE, bit by bit as the protocol document states it: the tests' oracle
    for :func:`crc16_fast`, and the reference for a board's firmware."""
    for byte in data:
        crc ^= byte << 8
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1021) & 0xFFFF if crc & 0x8000 else (crc << 1) & 0xFFFF
    return crc


def crc16_fast(data: bytes) -> int:
    """CRC-16/CCITT-FALSE by the standard library (``binascii.crc_hqx`` from 0xFFFF)."""
    return binascii.crc_hqx(data, 0xFFFF)


@dataclass(frozen=True)
class Frame:
    type: int
    seq: int
    payload: bytes = b""

    @property
    def name(self) -> str:
        return NAMES.get(self.type, f"0x{self.type:02X}")


def encode(ftype: int, seq: int, payload: bytes = b"") -> bytes:
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"payload of {len(payload)} bytes; at most {MAX_PAYLOAD}")
    body = struct.pack("<BBH", ftype, seq & 0xFF, len(payload)) + payload
    return bytes([SYNC]) + body + struct.pack("<H", crc16_fast(body))


class Decoder:
    """Feed bytes, take frames. ``dropped`` counts bytes that were not part of a good frame;
    ``bad_frames`` counts frames whose CRC or length was wrong."""

    def __init__(self):
        self._buf = bytearray()
        self.dropped = 0
        self.bad_frames = 0

    @property
    def pending(self) -> int:
        """Bytes held back waiting for the rest of a frame (a truncated frame stays here)."""
        return len(self._buf)

    def feed(self, data: bytes) -> list[Frame]:
        self._buf += data
        frames = []
        buf = self._buf
        while True:
            start = buf.find(SYNC)
            if start < 0:
                self.dropped += len(buf)
                buf.clear()
                break
            if start:
                self.dropped += start
                del buf[:start]
            if len(buf) < HEADER.size:
                break
            _, ftype, seq, length = HEADER.unpack_from(buf)
            if length > MAX_PAYLOAD:
                self.bad_frames += 1
                self.dropped += 1
                del buf[:1]
                continue
            total = HEADER.size + length + 2
            if len(buf) < total:
                break
            body = bytes(buf[1:HEADER.size + length])
            (crc,) = struct.unpack_from("<H", buf, HEADER.size + length)
            if crc != crc16_fast(body):
                self.bad_frames += 1
                self.dropped += 1
                del buf[:1]
                continue
            frames.append(Frame(ftype, seq, bytes(buf[HEADER.size:HEADER.size + length])))
            del buf[:total]
        return frames


# ---------------------------------------------------------------- payloads
@dataclass(frozen=True)
class BoardInfo:
    """HELLO_ACK: what the board is. ``n_enc`` and ``encoder_lines`` exist from version 2 on
    (a version 1 board has no encoder inputs)."""

    version: int
    n_adc: int
    n_out: int
    n_in: int
    max_rate_hz: int
    adc_bits: int
    adc_range_v: float
    name: str
    n_enc: int = 0
    encoder_lines: int = 0

    _fmt = struct.Struct("<BBBBIBf")
    _fmt_v2 = struct.Struct("<BH")   # after the version 1 fields: u8 encoders, u16 lines per encoder

    def pack(self) -> bytes:
        head = self._fmt.pack(self.version, self.n_adc, self.n_out, self.n_in, self.max_rate_hz,
                              self.adc_bits, self.adc_range_v)
        if self.version >= 2:
            head += self._fmt_v2.pack(self.n_enc, self.encoder_lines)
        return head + self.name.encode("ascii", "replace")

    @classmethod
    def unpack(cls, payload: bytes) -> "BoardInfo":
        size = cls._fmt.size + (cls._fmt_v2.size if payload[:1] and payload[0] >= 2 else 0)
        if len(payload) < size:
            raise ValueError(f"HELLO_ACK of {len(payload)} bytes; expected at least {size}")
        version, n_adc, n_out, n_in, rate, bits, range_v = cls._fmt.unpack_from(payload)
        n_enc, lines = cls._fmt_v2.unpack_from(payload, cls._fmt.size) if version >= 2 else (0, 0)
        return cls(version, n_adc, n_out, n_in, rate, bits, range_v,
                   payload[size:].decode("ascii", "replace"), n_enc, lines)


@dataclass(frozen=True)
class Config:
    """CONFIGURE. ``enc_pins`` (version 2): the encoder inputs streamed after the ADC
    channels of each sample; without encoders the payload is version 1's."""

    rate_hz: int
    adc_pins: tuple[int, ...]
    samples_per_frame: int
    watchdog_ms: int
    enc_pins: tuple[int, ...] = ()

    def pack(self) -> bytes:
        tail = bytes([len(self.enc_pins), *self.enc_pins]) if self.enc_pins else b""
        return (struct.pack("<IB", self.rate_hz, len(self.adc_pins)) + bytes(self.adc_pins)
                + struct.pack("<HH", self.samples_per_frame, self.watchdog_ms) + tail)

    @classmethod
    def unpack(cls, payload: bytes) -> "Config":
        rate, n = struct.unpack_from("<IB", payload)
        pins = tuple(payload[5:5 + n])
        spf, wd = struct.unpack_from("<HH", payload, 5 + n)
        rest = payload[9 + n:]
        enc = tuple(rest[1:1 + rest[0]]) if rest else ()
        if rest and len(enc) != rest[0]:
            raise ValueError(f"CONFIGURE names {rest[0]} encoder pins but holds {len(enc)}")
        return cls(rate, pins, spf, wd, enc)

    @property
    def n_channels(self) -> int:
        """Values per sample in a SAMPLES frame: the ADC channels, then the encoders."""
        return len(self.adc_pins) + len(self.enc_pins)


@dataclass(frozen=True)
class Windows:
    """SET_COMMUTATION (version 2): output ``pin`` k on while the count of encoder ``encoder``,
    modulo a turn, is in ``[on, off)`` (the window may wrap through 0)."""

    encoder: int
    #: ``(output pin, on count, off count)`` per commutated output
    outputs: tuple[tuple[int, int, int], ...]

    _item = struct.Struct("<BHH")

    def pack(self) -> bytes:
        return bytes([self.encoder, len(self.outputs)]) + b"".join(self._item.pack(*o) for o in self.outputs)

    @classmethod
    def unpack(cls, payload: bytes) -> "Windows":
        if len(payload) < 2 or len(payload) != 2 + payload[1] * cls._item.size:
            raise ValueError(f"SET_COMMUTATION of {len(payload)} bytes does not hold its windows")
        items = tuple(cls._item.unpack_from(payload, 2 + k * cls._item.size) for k in range(payload[1]))
        return cls(payload[0], items)


#: encoder counts travel as i16, wrapping modulo 2**16 (docs/serial-protocol.md, version 2)
COUNT_MODULUS = 1 << 16


def wrap_counts(counts: np.ndarray) -> np.ndarray:
    """The board's side: integer counts as the i16 values a SAMPLES frame carries."""
    c = np.asarray(counts, dtype=np.int64)
    return ((c + COUNT_MODULUS // 2) % COUNT_MODULUS - COUNT_MODULUS // 2).astype("<i2")


def unwrap_counts(wrapped: np.ndarray, last: tuple[int, int] | None) -> tuple[np.ndarray, tuple[int, int]]:
    """The host's side: continuous counts (int64) from the i16 values of consecutive samples,
    each step taken as the shortest way round modulo 2**16 (the count moves by less than
    5 per sample at 47 kS/s and 3000 rpm, so far less than 2**15). ``last``: the previous
    sample's ``(wrapped, unwrapped)`` value, None for the first sample of a stream (which
    the board sends within the first turn). Returns the counts and the new ``last``."""
    w = np.asarray(wrapped, dtype=np.int64)
    if w.size == 0:
        return w, last if last is not None else (0, 0)
    prev_w, prev_c = last if last is not None else (int(w[0]), int(w[0]))
    steps = np.diff(w, prepend=prev_w)
    steps = (steps + COUNT_MODULUS // 2) % COUNT_MODULUS - COUNT_MODULUS // 2
    counts = prev_c + np.cumsum(steps)
    return counts, (int(w[-1]), int(counts[-1]))


def pack_samples(first_index: int, codes: np.ndarray) -> bytes:
    """``codes``: int16 array of shape (n_samples, n_channels), interleaved per sample."""
    n = codes.shape[0]
    return struct.pack("<IH", first_index & 0xFFFFFFFF, n) + np.ascontiguousarray(codes, dtype="<i2").tobytes()


def unpack_samples(payload: bytes, n_channels: int) -> tuple[int, np.ndarray]:
    first, n = struct.unpack_from("<IH", payload)
    data = np.frombuffer(payload, dtype="<i2", offset=6)
    if data.size != n * n_channels:
        raise ValueError(f"SAMPLES frame says {n} samples of {n_channels} channels but holds {data.size} values")
    return first, data.reshape(n, n_channels)


def pack_error(code: int, message: str = "") -> bytes:
    return bytes([code]) + message.encode("ascii", "replace")


def unpack_error(payload: bytes) -> tuple[int, str]:
    code = payload[0] if payload else 0
    return code, payload[1:].decode("ascii", "replace")
