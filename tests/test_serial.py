"""The serial board: the codec, scripted exchanges, and the backend against an emulated
board on a real pty (hardware in the loop), with faults."""

import threading
import time
from contextlib import contextmanager
from unittest import mock

import numpy as np
import pytest
import serial
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from drivers import serial_protocol as sp
from drivers.errors import DeviceTimeoutError, DriverError
from drivers.rigs.motor import MotorManualSettings
from drivers.serial_board import WATCHDOG_MS, SerialRig
from drivers.wiring import default_wiring
from pamrig.cli import main
from pamrig.runfile import RunFile
from sim_backend.emulator import BoardEmulator

SETTINGS = MotorManualSettings(configuration="running", pressure_bar=7, spindle_pct=86, beta_deg=48,
                               displacement_deg=0.0, release_after_s=None)


def test_crc_check_value():
    assert sp.crc16(b"123456789") == 0x29B1 == sp.crc16_fast(b"123456789")


@given(st.binary(max_size=300))
def test_crc_of_the_standard_library_is_the_protocol_crc(data):
    assert sp.crc16_fast(data) == sp.crc16(data)


@given(st.lists(st.tuples(st.integers(0, 255), st.binary(max_size=300)), max_size=8),
       st.lists(st.integers(1, 50), min_size=1, max_size=20))
def test_frames_survive_any_chunking(frames, cuts):
    wire = b"".join(sp.encode(t, k, p) for k, (t, p) in enumerate(frames))
    d, got, pos, i = sp.Decoder(), [], 0, 0
    while pos < len(wire):
        step = cuts[i % len(cuts)]
        got += d.feed(wire[pos:pos + step])
        pos, i = pos + step, i + 1
    assert [(f.type, f.seq, f.payload) for f in got] == [(t, k & 0xFF, p) for k, (t, p) in enumerate(frames)]
    assert d.dropped == 0 and d.pending == 0


def test_decoder_detects_garbage_and_resyncs():
    good = sp.encode(sp.ACK, 7, b"\x05")
    d = sp.Decoder()
    frames = d.feed(b"noise" + good[:-1] + b"\x00" + good)   # a corrupted copy, then a good one
    assert [f.seq for f in frames] == [7]
    assert d.dropped > 0 and d.bad_frames == 1
    half = sp.encode(sp.SAMPLES, 1, b"x" * 40)
    assert sp.Decoder().feed(half[:20]) == []


def test_samples_payload_roundtrip():
    codes = np.arange(12, dtype=np.int16).reshape(6, 2) - 6
    first, back = sp.unpack_samples(sp.pack_samples(1234, codes), 2)
    assert first == 1234 and np.array_equal(back, codes)
    with pytest.raises(ValueError, match="holds"):
        sp.unpack_samples(sp.pack_samples(0, codes), 3)


# ---------------------------------------------------------------- scripted exchanges
class ScriptedPort:
    """A stand-in for serial.Serial: each write must be the next expected frame; the
    reply is queued for reading (PyMeasure's expected_protocol, for pyserial)."""

    script: list = []

    def __init__(self):
        self.port = None
        self.timeout = None
        self.is_open = False
        self._inbox = bytearray()
        self.dtr_at_open = None

    def open(self):
        self.is_open = True
        self.dtr_at_open = self.dtr

    def close(self):
        self.is_open = False

    def reset_input_buffer(self):
        self._inbox.clear()

    @property
    def in_waiting(self):
        return len(self._inbox)

    def write(self, data):
        expected, reply = ScriptedPort.script.pop(0)
        assert data == expected, f"sent {data.hex()}, expected {expected.hex()}"
        self._inbox += reply
        return len(data)

    def read(self, n):
        out = bytes(self._inbox[:n])
        del self._inbox[:n]
        return out


@contextmanager
def expected_protocol(pairs):
    ScriptedPort.script = list(pairs)
    with mock.patch.object(serial, "Serial", ScriptedPort):
        yield
    assert ScriptedPort.script == [], "not every expected frame was sent"


#: a version 1 board: the host says version 2 in its HELLO, the board answers with its own
INFO = sp.BoardInfo(1, 4, 4, 1, 50000, 16, 10.0, "scripted")


def test_handshake_configure_and_outputs_as_scripted_with_a_version_1_board():
    w = default_wiring("motor")
    cfg = sp.Config(47000, (0,), 470, 500).pack()
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), b"boot message\r\n" + sp.encode(sp.HELLO_ACK, 0, INFO.pack())),
        (sp.encode(sp.CONFIGURE, 1, cfg), sp.encode(sp.ACK, 1, bytes([sp.CONFIGURE]))),
        (sp.encode(sp.SET_OUTPUTS, 2, b"\x00\x00"), sp.encode(sp.ACK, 2, bytes([sp.SET_OUTPUTS]))),
        (sp.encode(sp.SET_OUTPUTS, 3, b"\x01\x00"), sp.encode(sp.ACK, 3, bytes([sp.SET_OUTPUTS]))),
        (sp.encode(sp.SET_OUTPUTS, 4, b"\x00\x00"), sp.encode(sp.ACK, 4, bytes([sp.SET_OUTPUTS]))),
    ]
    with expected_protocol(pairs):
        rig = SerialRig(w, "/dev/scripted")
        assert rig.board._ser.dtr_at_open is False      # opened without the reset pulse
        assert rig.board.info.name == "scripted" and rig.board.info.version == 1
        rig.outputs.write("optocoupler_supply", True)
        rig.close()                                       # the safe state is sent on close


def test_board_error_reply_is_one_line():
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO.pack())),
        (sp.encode(sp.CONFIGURE, 1, sp.Config(47000, (0,), 470, 500).pack()),
         sp.encode(sp.ERROR, 1, sp.pack_error(sp.ERR_BAD_CONFIG, "rate too high"))),
    ]
    with expected_protocol(pairs), pytest.raises(DriverError, match="bad configuration: rate too high"):
        SerialRig(default_wiring("motor"), "/dev/scripted")


class SilentPort(ScriptedPort):
    def write(self, data):
        return len(data)


def test_silent_port_times_out():
    with mock.patch("drivers.serial_board.HANDSHAKE_S", 0.3), mock.patch.object(serial, "Serial", SilentPort):
        t0 = time.monotonic()
        with pytest.raises(DeviceTimeoutError, match="no pamrig board answers"):
            SerialRig(default_wiring("motor"), "/dev/scripted")
        assert time.monotonic() - t0 < 1.0


def test_missing_port_is_one_line():
    from drivers.errors import DeviceNotFoundError, WiringError
    with pytest.raises(DeviceNotFoundError, match="cannot open the serial port /dev/nonexistent"):
        SerialRig(default_wiring("motor"), "/dev/nonexistent")
    with pytest.raises(WiringError, match="needs a port"):
        SerialRig(default_wiring("motor"), None)


# ---------------------------------------------------------------- hardware in the loop
def _run(emu, *extra):
    return CliRunner().invoke(main, ["run", "p7a15sp86", "--backend", "serial", "--port", emu.port, "--yes",
                                     "--rest-s", "0.1", "--steady-s", "0.5", "--runout-s", "0.5",
                                     "--max-accel-s", "4", *extra])


def test_run_over_the_serial_link(in_tmp):
    with BoardEmulator("motor", SETTINGS, seed=1) as emu:
        res = _run(emu)
        assert res.exit_code == 0, res.output
        assert emu.outputs_mask == 0                     # left in the safe state
    with RunFile(in_tmp / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "complete" and r.backend == "serial" and not r.has_sim
        n = r.n_samples()
        end = [e for e in r.events if e.kind == "end"][0]
        assert int(end.detail.split()[0]) == n
        rpm = r.signal("tacho_v") * 713.0
        t_off = r.event_times("switch_off")[0]
        steady = rpm[int((t_off - 0.4) * 47000):int(t_off * 47000)]
        assert 1030 < steady.mean() < 1250              # the simulated rig (lab set) runs p7a15sp86 at ~1141 rpm


@pytest.mark.parametrize("fault, says", [
    ("garbage", "garbage on the serial link"),
    ("gap", "sequence gap"),
    ("truncate", "truncated frame"),
    ("stall", "sent no samples"),
    ("vanish", "went away"),
])
@pytest.mark.timeout(60)
def test_link_faults_are_one_line_and_leave_the_rig_safe(in_tmp, fault, says):
    with BoardEmulator("motor", SETTINGS, seed=1, fault=fault, fault_after=30) as emu:
        result = []
        worker = threading.Thread(target=lambda: result.append(_run(emu)), daemon=True)
        worker.start()
        worker.join(timeout=20)                            # the bound holds while the call runs
        assert not worker.is_alive(), f"pamrig run still running 20 s after a {fault} fault"
        res = result[0]
        assert res.exit_code == 1, res.output
        errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
        assert len(errors) == 1 and says in errors[0], res.output
        # every fault ends with the board's outputs off: the host's safe state over the link,
        # or the board's own (its watchdog, or the firmware stopping) where the link is gone
        deadline = time.monotonic() + 2.0
        while emu.outputs_mask != 0 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert emu.outputs_mask == 0
    with RunFile(in_tmp / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "failed"


def test_watchdog_puts_the_board_in_the_safe_state():
    with BoardEmulator("motor", SETTINGS, seed=1) as emu:
        rig = SerialRig(default_wiring("motor"), emu.port)
        rig.analog.start()
        rig.outputs.write("optocoupler_supply", True)
        assert emu.outputs_mask == 1
        silent = time.monotonic()                         # the host says nothing from here on
        while not emu.watchdog_tripped and time.monotonic() < silent + 10.0:
            time.sleep(0.02)
        assert emu.watchdog_tripped and emu.outputs_mask == 0
        assert time.monotonic() - silent >= 0.8 * WATCHDOG_MS / 1000   # not before the host fell silent for long
        rig.board.close()


def test_a_late_ack_of_a_ping_does_not_answer_the_next_command():
    """The keepalive's PING is not waited for: its ACK may arrive while the host waits for
    another command's, and must not be taken for it."""
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO.pack())),
        (sp.encode(sp.CONFIGURE, 1, sp.Config(47000, (0,), 470, 500).pack()),
         sp.encode(sp.ACK, 1, bytes([sp.CONFIGURE]))),
        (sp.encode(sp.SET_OUTPUTS, 2, b"\x00\x00"), sp.encode(sp.ACK, 2, bytes([sp.SET_OUTPUTS]))),
        (sp.encode(sp.PING, 3), b""),
        (sp.encode(sp.SET_OUTPUTS, 4, b"\x01\x00"), sp.encode(sp.ACK, 3, bytes([sp.PING]))),
    ]
    with expected_protocol(pairs), mock.patch("drivers.serial_board.REPLY_S", 0.2):
        rig = SerialRig(default_wiring("motor"), "/dev/scripted")
        rig.board.last_sent = 0.0
        rig.board.keepalive()
        with pytest.raises(DeviceTimeoutError, match="did not answer SET_OUTPUTS"):
            rig.outputs.write("optocoupler_supply", True)
        rig.board.close()
