"""The pamrig serial-board protocol, version 1 (docs/serial-protocol.md): frames and codec.

Frame::

    0xA5 | type u8 | seq u8 | length u16 LE | payload (length bytes) | CRC-16 u16 LE

The CRC (CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF) covers type, seq, length and
payload. Each side numbers its frames with ``seq`` (0..255, wrapping); a jump is a lost
frame. A decoder resynchronises on the next 0xA5 after a bad frame and counts the bytes
it had to drop, so garbage is detected, never mistaken for data.
"""

from __future__ import annotations

import binascii
import struct
from dataclasses import dataclass

import numpy as np

SYNC = 0xA5
VERSION = 1
MAX_PAYLOAD = 8192
HEADER = struct.Struct("<BBBH")   # sync, type, seq, length

# host -> board
HELLO, CONFIGURE, START, STOP, SET_OUTPUTS, GET_INPUTS, PING = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06, 0x07
# board -> host
HELLO_ACK, ACK, INPUTS, SAMPLES, ERROR = 0x81, 0x82, 0x86, 0x90, 0xEE

NAMES = {HELLO: "HELLO", CONFIGURE: "CONFIGURE", START: "START", STOP: "STOP", SET_OUTPUTS: "SET_OUTPUTS",
         GET_INPUTS: "GET_INPUTS", PING: "PING", HELLO_ACK: "HELLO_ACK", ACK: "ACK", INPUTS: "INPUTS",
         SAMPLES: "SAMPLES", ERROR: "ERROR"}

# error codes of ERROR frames
ERR_BAD_FRAME, ERR_UNKNOWN_TYPE, ERR_BAD_CONFIG, ERR_OVERFLOW, ERR_WATCHDOG, ERR_NOT_CONFIGURED = 1, 2, 3, 4, 5, 6
ERROR_NAMES = {ERR_BAD_FRAME: "bad frame", ERR_UNKNOWN_TYPE: "unknown frame type", ERR_BAD_CONFIG: "bad configuration",
               ERR_OVERFLOW: "sample buffer overflow on the board", ERR_WATCHDOG: "watchdog: the host was silent",
               ERR_NOT_CONFIGURED: "not configured"}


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
    version: int
    n_adc: int
    n_out: int
    n_in: int
    max_rate_hz: int
    adc_bits: int
    adc_range_v: float
    name: str

    _fmt = struct.Struct("<BBBBIBf")

    def pack(self) -> bytes:
        return self._fmt.pack(self.version, self.n_adc, self.n_out, self.n_in, self.max_rate_hz,
                              self.adc_bits, self.adc_range_v) + self.name.encode("ascii", "replace")

    @classmethod
    def unpack(cls, payload: bytes) -> "BoardInfo":
        if len(payload) < cls._fmt.size:
            raise ValueError(f"HELLO_ACK of {len(payload)} bytes; expected at least {cls._fmt.size}")
        version, n_adc, n_out, n_in, rate, bits, range_v = cls._fmt.unpack_from(payload)
        return cls(version, n_adc, n_out, n_in, rate, bits, range_v, payload[cls._fmt.size:].decode("ascii", "replace"))


@dataclass(frozen=True)
class Config:
    rate_hz: int
    adc_pins: tuple[int, ...]
    samples_per_frame: int
    watchdog_ms: int

    def pack(self) -> bytes:
        return (struct.pack("<IB", self.rate_hz, len(self.adc_pins)) + bytes(self.adc_pins)
                + struct.pack("<HH", self.samples_per_frame, self.watchdog_ms))

    @classmethod
    def unpack(cls, payload: bytes) -> "Config":
        rate, n = struct.unpack_from("<IB", payload)
        pins = tuple(payload[5:5 + n])
        spf, wd = struct.unpack_from("<HH", payload, 5 + n)
        return cls(rate, pins, spf, wd)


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
