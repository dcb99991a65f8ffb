"""Serial protocol version 2: the encoder in the stream, firmware commutation, and the
version a board and the host agree on (a version 1 board still drives the 5/2 motor and
the arm, and is refused for the two-valve motor)."""

import json
import queue
import signal
import subprocess
import threading
import time
from contextlib import contextmanager

import numpy as np
import pytest
from click.testing import CliRunner
from hypothesis import given
from hypothesis import strategies as st

from drivers import serial_protocol as sp
from drivers.errors import DriverError, WiringError
from drivers.protocols import SupportsCommutation
from drivers.rigs import motor2v
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation
from drivers.serial_board import WATCHDOG_MS, SerialMotor2VRig, SerialRig, open_rig
from drivers.wiring import default_wiring
from pamrig.cli import main
from pamrig.runfile import RunFile
from sim_backend import emulator as emulator_module
from sim_backend.emulator import BoardEmulator

from .conftest import pamrig_process, run_pamrig
from .test_serial import SETTINGS, expected_protocol

INFO_V2 = sp.BoardInfo(2, 4, 4, 1, 50000, 16, 10.0, "scripted v2", n_enc=1, encoder_lines=1000)
INFO_V1 = sp.BoardInfo(1, 4, 4, 1, 50000, 16, 10.0, "scripted v1")


# ---------------------------------------------------------------- the codec
def test_hello_ack_layouts_of_both_versions():
    v2 = INFO_V2.pack()
    assert v2[:13] == INFO_V1.pack()[:13].replace(b"\x01", b"\x02", 1)   # the version 1 fields first
    assert v2[13:16] == b"\x01\xe8\x03"                                   # u8 encoders, u16 lines
    assert sp.BoardInfo.unpack(v2) == INFO_V2
    assert sp.BoardInfo.unpack(INFO_V1.pack()) == INFO_V1 and INFO_V1.n_enc == 0
    with pytest.raises(ValueError, match="expected at least 16"):
        sp.BoardInfo.unpack(v2[:14])


def test_configure_payload_is_version_1s_without_encoders():
    v1 = sp.Config(47000, (0, 1), 470, 500)
    assert v1.pack() == b"\x98\xb7\x00\x00\x02\x00\x01\xd6\x01\xf4\x01"
    v2 = sp.Config(47000, (0,), 470, 500, enc_pins=(0,))
    assert v2.pack() == b"\x98\xb7\x00\x00\x01\x00\xd6\x01\xf4\x01\x01\x00"
    assert sp.Config.unpack(v2.pack()) == v2 and v2.n_channels == 2
    assert sp.Config.unpack(v1.pack()) == v1
    with pytest.raises(ValueError, match="names 2 encoder pins but holds 1"):
        sp.Config.unpack(v1.pack() + b"\x02\x00")


def test_windows_payload():
    w = sp.Windows(0, ((0, 3467, 1467), (1, 1467, 3467)))
    assert w.pack() == b"\x00\x02" + b"\x00\x8b\x0d\xbb\x05" + b"\x01\xbb\x05\x8b\x0d"
    assert sp.Windows.unpack(w.pack()) == w
    with pytest.raises(ValueError, match="does not hold its windows"):
        sp.Windows.unpack(w.pack()[:-1])


@given(st.integers(0, COUNTS_PER_REV - 1),
       st.lists(st.integers(-32767, 32767), max_size=200),
       st.lists(st.integers(1, 40), min_size=1, max_size=10))
def test_counts_survive_wrapping_and_any_framing(start, steps, cuts):
    """Any count sequence that moves by less than half the i16 range per sample comes back
    whole, however the samples are cut into frames."""
    counts = start + np.cumsum([0, *steps])
    wire = sp.wrap_counts(counts)
    back, last, pos, i = [], None, 0, 0
    while pos < len(wire):
        got, last = sp.unwrap_counts(wire[pos:pos + cuts[i % len(cuts)]], last)
        back.append(got)
        pos, i = pos + cuts[i % len(cuts)], i + 1
    assert np.array_equal(np.concatenate(back), counts)


def test_count_steps_of_half_the_range_or_more_are_taken_the_short_way():
    # the rule's limit: a step of 2**15 or more cannot be told from one the other way round
    counts, _ = sp.unwrap_counts(sp.wrap_counts(np.array([0, 40000])), None)
    assert counts.tolist() == [0, 40000 - 65536]


# ---------------------------------------------------------------- scripted exchanges
def _ack(seq, ftype):
    return sp.encode(sp.ACK, seq, bytes([ftype]))


def _samples(seq, first, tacho_codes, counts):
    codes = np.column_stack([np.asarray(tacho_codes, dtype=np.int16), sp.wrap_counts(np.asarray(counts))])
    return sp.encode(sp.SAMPLES, seq, sp.pack_samples(first, codes))


def test_motor_2v_exchange_as_scripted():
    """Handshake in version 2, the encoder configured, commutation set and switched, the
    encoder's count unwrapped across the i16 boundaries, and commutation off in the safe state."""
    c = Commutation.half_disc(48.0)
    on1, off1, on2, off2 = c.counts()
    windows = sp.Windows(0, ((0, on1, off1), (1, on2, off2))).pack()
    cfg = sp.Config(47000, (0,), 470, 500, enc_pins=(0,)).pack()
    counts = 1000 + 9000 * np.arange(8)          # through 32767 and 65535 (fast, to test the arithmetic)
    counts[-1] = counts[-2] - 5                  # and a step back
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO_V2.pack())),
        (sp.encode(sp.CONFIGURE, 1, cfg), _ack(1, sp.CONFIGURE)),
        (sp.encode(sp.COMMUTATE, 2, b"\x00"), _ack(2, sp.COMMUTATE)),       # the safe state at open
        (sp.encode(sp.SET_OUTPUTS, 3, b"\x00\x00"), _ack(3, sp.SET_OUTPUTS)),
        (sp.encode(sp.SET_COMMUTATION, 4, windows), _ack(4, sp.SET_COMMUTATION)),
        (sp.encode(sp.COMMUTATE, 5, b"\x01"), _ack(5, sp.COMMUTATE)),
        (sp.encode(sp.START, 6), _ack(6, sp.START) + _samples(7, 0, [100, 200, 300, 400], counts[:4])
         + _samples(8, 4, [500, 600, 700, 800], counts[4:])),
        (sp.encode(sp.COMMUTATE, 7, b"\x00"), _ack(9, sp.COMMUTATE)),       # close: the safe state
        (sp.encode(sp.SET_OUTPUTS, 8, b"\x00\x00"), _ack(10, sp.SET_OUTPUTS)),
        (sp.encode(sp.STOP, 9), b""),
    ]
    with expected_protocol(pairs):
        rig = open_rig(default_wiring("motor-2v"), port="/dev/scripted")
        assert isinstance(rig, SerialMotor2VRig) and isinstance(rig, SupportsCommutation)
        assert rig.analog.roles == ("tacho", "encoder")
        rig.set_commutation(c)
        rig.commutate(True)
        with pytest.raises(WiringError, match="valve_1 follows the encoder while the board commutates"):
            rig.outputs.write("valve_1", True)
        rig.analog.start()
        buf = np.empty((2, 8))
        assert rig.analog.read_into(buf, timeout_s=2.0) == 8
        assert np.array_equal(buf[1], counts.astype(float))
        assert np.allclose(buf[0], np.arange(1, 9) * 100 * 10.0 / 32768)
        assert rig.device_info()["encoder_lines"] == 1000
        rig.close()


def test_the_5_2_motor_on_a_version_2_board_speaks_version_1s_frames():
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO_V2.pack())),
        (sp.encode(sp.CONFIGURE, 1, sp.Config(47000, (0,), 470, 500).pack()), _ack(1, sp.CONFIGURE)),
        (sp.encode(sp.SET_OUTPUTS, 2, b"\x00\x00"), _ack(2, sp.SET_OUTPUTS)),
        (sp.encode(sp.SET_OUTPUTS, 3, b"\x00\x00"), _ack(3, sp.SET_OUTPUTS)),
    ]
    with expected_protocol(pairs):
        rig = open_rig(default_wiring("motor"), port="/dev/scripted")
        assert type(rig) is SerialRig and not isinstance(rig, SupportsCommutation)
        rig.close()


def test_a_version_1_board_is_refused_for_the_two_valve_motor_in_one_line():
    pairs = [(sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO_V1.pack()))]
    with expected_protocol(pairs), pytest.raises(WiringError) as e:
        open_rig(default_wiring("motor-2v"), port="/dev/scripted")
    assert str(e.value) == "the two-valve motor needs a version-2 board; this board speaks version 1"


@pytest.mark.parametrize("info, says", [
    (sp.BoardInfo(3, 4, 4, 1, 50000, 16, 10.0, "future", 1, 1000), "speaks protocol version 3; pamrig speaks 1 and 2"),
    (sp.BoardInfo(2, 4, 4, 1, 50000, 16, 10.0, "no encoder", 0, 0), "'no encoder' has no encoder input"),
    (sp.BoardInfo(2, 4, 4, 1, 50000, 16, 10.0, "coarse", 1, 500), "encoder has 500 lines; the two-valve motor's has 1000"),
])
def test_boards_that_cannot_serve_the_two_valve_motor_are_refused(info, says):
    pairs = [(sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, info.pack()))]
    with expected_protocol(pairs), pytest.raises(DriverError, match=says):
        open_rig(default_wiring("motor-2v"), port="/dev/scripted")


def test_commutate_before_windows_is_refused_without_a_frame():
    pairs = [
        (sp.encode(sp.HELLO, 0, b"\x02"), sp.encode(sp.HELLO_ACK, 0, INFO_V2.pack())),
        (sp.encode(sp.CONFIGURE, 1, sp.Config(47000, (0,), 470, 500, (0,)).pack()), _ack(1, sp.CONFIGURE)),
        (sp.encode(sp.COMMUTATE, 2, b"\x00"), _ack(2, sp.COMMUTATE)),
        (sp.encode(sp.SET_OUTPUTS, 3, b"\x00\x00"), _ack(3, sp.SET_OUTPUTS)),
    ]
    with expected_protocol(pairs):
        rig = open_rig(default_wiring("motor-2v"), port="/dev/scripted")
        with pytest.raises(WiringError, match="before set_commutation"):
            rig.commutate(True)
        rig.board.close()


# ---------------------------------------------------------------- the emulated board on a pty
class _Stream:
    def __init__(self, rig):
        self.rig, self.roles, self.sample_rate_hz = rig, ("tacho", "encoder"), rig.wiring.sample_rate_hz
        self.samples_read = 0

    def start(self):
        pass

    def stop(self):
        pass

    def read_into(self, buffer, timeout_s=10.0):
        n = buffer.shape[1]
        counts = self.rig.start + self.rig.speed * (self.samples_read + np.arange(n))
        buffer[0], buffer[1] = 1.25, counts
        self.samples_read += n
        return n


class _Outputs:
    def __init__(self, rig):
        self.rig, self.roles, self.written = rig, ("valve_1", "valve_2"), {}

    def write(self, role, value):
        if self.rig.commutating:
            raise WiringError(f"{role} follows the encoder")
        self.written[role] = value

    def safe_state(self):
        self.rig.commutating = False
        self.written = {"valve_1": False, "valve_2": False}


class FakeMotor2V:
    """A stand-in for the simulated two-valve motor: the crank turns at a constant
    ``speed`` [counts per sample] from ``start`` counts (many turns in), and records what
    the board forwards to it."""

    def __init__(self, wiring, speed=5, start=7 * COUNTS_PER_REV + 123):
        self.wiring, self.rig, self.speed, self.start = wiring, "motor-2v", speed, start
        self.analog, self.outputs = _Stream(self), _Outputs(self)
        self.windows, self.commutating = None, False

    def apply_manual_settings(self, settings):
        self.settings = settings

    def set_commutation(self, commutation):
        self.windows = commutation

    def commutate(self, on):
        self.commutating = on


@pytest.fixture
def fake_plant(monkeypatch):
    made = []

    def open_fake(wiring, **_):
        made.append(FakeMotor2V(wiring))
        return made[-1]

    monkeypatch.setattr(emulator_module.backend, "open_rig", open_fake)
    return made


@pytest.mark.timeout(60)
def test_the_emulated_board_streams_the_encoder_and_forwards_commutation(fake_plant):
    c = Commutation(on_1_deg=350.0, off_1_deg=170.0, on_2_deg=100.0, off_2_deg=280.0)   # overlapping windows
    with BoardEmulator("motor-2v", SETTINGS, seed=1) as emu:
        rig = open_rig(default_wiring("motor-2v"), port=emu.port)
        assert rig.board.info.version == 2 and rig.board.info.n_enc == 1
        rig.set_commutation(c)
        plant = fake_plant[-1]
        assert plant.windows.counts() == c.counts()          # the windows arrive count for count
        rig.commutate(True)
        rig.analog.start()
        buf = np.empty((2, 47000 * 3 // 10))                  # 0.3 s: 70500 counts, the i16 wraps
        rig.analog.read_into(buf, timeout_s=10.0)
        expected = 123 + 5 * np.arange(buf.shape[1])          # whole turns before START taken off
        assert np.array_equal(buf[1], expected) and np.allclose(buf[0], 1.25, atol=1e-3)
        assert plant.commutating and emu.commutating
        rig.outputs.safe_state()
        assert not plant.commutating and not emu.commutating and emu.outputs_mask == 0
        rig.outputs.write("valve_1", True)                    # handed back to the host
        assert plant.outputs.written["valve_1"] is True
        rig.close()


@pytest.mark.timeout(60)
def test_the_watchdog_stops_commutating(fake_plant):
    with BoardEmulator("motor-2v", SETTINGS, seed=1) as emu:
        rig = open_rig(default_wiring("motor-2v"), port=emu.port)
        rig.set_commutation(Commutation.half_disc(16.0))
        rig.commutate(True)
        rig.analog.start()
        assert emu.commutating
        silent = time.monotonic()                              # the host says nothing from here on
        while not emu.watchdog_tripped and time.monotonic() < silent + 10.0:
            time.sleep(0.02)
        assert time.monotonic() - silent >= 0.8 * WATCHDOG_MS / 1000   # not before the host fell silent for long
        assert emu.watchdog_tripped and not emu.commutating and not fake_plant[-1].commutating
        assert emu.outputs_mask == 0
        rig.board.close()


@pytest.mark.timeout(60)
def test_an_emulated_version_1_board_is_refused_for_motor_2v_and_knows_no_version_2_frames(fake_plant):
    with BoardEmulator("motor-2v", SETTINGS, seed=1, version=1) as emu:
        with pytest.raises(WiringError, match="^the two-valve motor needs a version-2 board; "
                                              "this board speaks version 1$"):
            open_rig(default_wiring("motor-2v"), port=emu.port)
        assert emu.info.version == 1 and emu.info.pack()[0] == 1
        assert all(f.type not in (sp.CONFIGURE, sp.COMMUTATE) for f in emu.received)


@pytest.mark.timeout(120)
@pytest.mark.parametrize("rig_name, name, extra", [
    ("motor", "p7a15sp86", ["--rest-s", "0.1", "--steady-s", "0.3", "--runout-s", "0.3", "--max-accel-s", "4"]),
    ("arm", "arm-step10", []),
])
def test_a_version_1_board_still_runs_the_5_2_motor_and_the_arm(in_tmp, rig_name, name, extra):
    from drivers.rigs.arm import ArmManualSettings
    settings = SETTINGS if rig_name == "motor" else ArmManualSettings(pressure_bar=None)
    with BoardEmulator(rig_name, settings, seed=1, version=1) as emu:
        res = CliRunner().invoke(main, ["run", name, "--backend", "serial", "--port", emu.port, "--yes", *extra])
        assert res.exit_code == 0, res.output
        assert emu.info.version == 1 and emu.outputs_mask == 0
    path = next((in_tmp / "runs").glob("*.h5"))
    with RunFile(path) as r:
        assert r.status == "complete" and r.backend == "serial"
        if rig_name == "arm":   # the board's angle is read as the sensor puts it out (10 deg/V)
            angle = r.signal("angle_deg")[:]
            assert abs(float(np.mean(angle[-500:])) - 10.0) < 1.0, angle[-500:]


def test_the_emulator_refuses_an_unknown_version():
    with pytest.raises(ValueError, match="board protocol version 3; allowed: 1, 2"):
        BoardEmulator("motor", version=3)


def test_the_emulators_windows_are_the_hosts_count_for_count():
    """Every count's window edge survives the trip counts -> degrees -> counts."""
    emu = BoardEmulator("motor-2v")
    try:
        for count in range(COUNTS_PER_REV):
            w = sp.Windows(0, ((0, count, (count + 1) % COUNTS_PER_REV), (1, (count + 2) % COUNTS_PER_REV, count)))
            c = emu._commutation_of(w)
            assert c.counts() == (count, (count + 1) % COUNTS_PER_REV, (count + 2) % COUNTS_PER_REV, count)
        with pytest.raises(ValueError, match="the board commutates valve_1 and valve_2"):
            emu._commutation_of(sp.Windows(0, ((0, 1, 2),)))
        with pytest.raises(ValueError, match="counts 0 to 3999"):
            emu._commutation_of(sp.Windows(0, ((0, 1, 4000), (1, 1, 2))))
    finally:
        emu.stop()


def test_motor2v_facts_used_by_the_board():
    assert motor2v.BOARD_PINS["encoder"] == "enc0" and emulator_module.PINS["motor-2v"]["enc"] == ("encoder",)


# ---------------------------------------------------------------- `pamrig emulate` as a process
@contextmanager
def emulate_process(args, cwd, timeout=90):
    """``pamrig emulate ARGS`` as a real process: yields the port it prints; Ctrl-C at the end."""
    proc = pamrig_process(["emulate", *args], cwd)
    lines: queue.Queue = queue.Queue()
    reader = threading.Thread(target=lambda: [lines.put(ln) for ln in proc.stdout], daemon=True)
    reader.start()
    try:
        try:
            first = lines.get(timeout=timeout)
        except queue.Empty:
            pytest.fail(f"pamrig emulate printed no port within {timeout} s")
        assert " on /dev/" in first, first
        yield first.rsplit(" on ", 1)[1].strip(), first
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        reader.join(timeout=5)
        proc.stdout.close()
        proc.stderr.close()


SHORT_RUN = ["--rest-s", "0.1", "--steady-s", "0.3", "--runout-s", "0.3", "--max-accel-s", "4"]


@pytest.mark.timeout(240)
@pytest.mark.parametrize("version", [1, 2])
def test_pamrig_emulate_serves_pamrig_run_over_a_pty(tmp_path, version):
    with emulate_process(["p7a15sp86", "--seed", "1", "--board-version", str(version)], tmp_path) as (port, said):
        assert f"(motor, protocol version {version}, set up for p7a15sp86)" in said
        res = run_pamrig(["run", "p7a15sp86", "--backend", "serial", "--port", port, "--yes", *SHORT_RUN],
                         tmp_path, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
    with RunFile(tmp_path / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "complete" and r.backend == "serial"
        assert r.provenance["device"]["protocol_version"] == version


@pytest.mark.timeout(90)
def test_the_simulated_two_valve_motor_runs_behind_the_emulated_board():
    """The real simulated plant: the host's windows reach it count for count, the motor
    runs on the board's commutation, and the encoder's speed is the tacho's."""
    c = Commutation.half_disc(48.0)
    with BoardEmulator("motor-2v", SETTINGS, seed=1) as emu:
        rig = open_rig(default_wiring("motor-2v"), port=emu.port)
        try:
            rig.set_commutation(c)
            assert emu.sim_rig.commutation.counts() == c.counts()
            rig.commutate(True)
            rig.analog.start()
            buf = np.empty((2, 47000 * 3 // 2))
            rig.analog.read_into(buf, timeout_s=10.0)
            last = buf[:, -47000 // 2:]                          # the last 0.5 s
            rpm_encoder = (last[1, -1] - last[1, 0]) / COUNTS_PER_REV / (last.shape[1] - 1) * 47000 * 60
            rpm_tacho = last[0].mean() * motor2v.RPM_PER_VOLT
            assert rpm_encoder > 300, rpm_encoder
            assert abs(rpm_encoder - rpm_tacho) < 0.05 * rpm_encoder, (rpm_encoder, rpm_tacho)
            assert np.all(np.diff(buf[1]) == np.rint(np.diff(buf[1])))   # whole counts
        finally:
            rig.close()
        assert not emu.commutating and emu.outputs_mask == 0


@pytest.mark.timeout(240)
def test_pamrig_emulate_runs_the_two_valve_motor_a_configuration_mounts(tmp_path):
    """`pamrig init --rig motor-2v`, then `pamrig emulate p7a15sp86` and `pamrig run` through it
    over the pty: the running test on the board's commutation, the encoder recorded."""
    assert run_pamrig(["init", "--rig", "motor-2v"], tmp_path, timeout=60).returncode == 0
    with emulate_process(["p7a15sp86", "--seed", "1"], tmp_path) as (port, said):
        assert "(motor-2v, protocol version 2, set up for p7a15sp86)" in said
        res = run_pamrig(["run", "p7a15sp86", "--backend", "serial", "--port", port, "--yes", *SHORT_RUN],
                         tmp_path, timeout=120)
        assert res.returncode == 0, res.stdout + res.stderr
    with RunFile(tmp_path / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "complete" and r.backend == "serial" and r.rig == "motor-2v" and not r.has_sim
        counts = r.signal("encoder_counts")
        assert counts.dtype == np.float64 and counts[-1] > 65536      # the i16 count wrapped, and was unwrapped
        assert np.all(np.abs(np.diff(counts)) < 10)                    # continuous: under 10 counts a sample
        rpm = r.signal("tacho_v") * 713.0
        t_off = r.event_times("switch_off")[0]
        steady = rpm[int((t_off - 0.3) * 47000):int(t_off * 47000)]
        assert 1030 < steady.mean() < 1250                              # the half-disc windows of beta = 48 deg (~1140 rpm)


@pytest.mark.timeout(240)
def test_pamrig_run_p7sp86n600_through_pamrig_emulate(tmp_path):
    """The issue's "done when": the speed-controlled running test through the emulated board."""
    with emulate_process(["p7sp86n600", "--seed", "1"], tmp_path) as (port, said):
        assert "(motor-2v, protocol version 2, set up for p7sp86n600)" in said
        res = run_pamrig(["run", "p7sp86n600", "--backend", "serial", "--port", port, "--yes", "--hold-s", "1.5",
                          "--runout-s", "0.5"], tmp_path, timeout=150)
        assert res.returncode == 0, res.stdout + res.stderr
    out = run_pamrig(["analyze", "runs/p7sp86n600v1.h5", "--json"], tmp_path, timeout=60)
    assert out.returncode == 0, out.stderr
    found = json.loads(out.stdout.strip().splitlines()[-1])
    assert found["status"] == "complete" and found["protocol"] == "speed"
    assert found["speed_setpoint_rpm"] == 600 and found["speed_error_rpm"] <= 10, found
    assert abs(found["omega0_rpm"] - 600) <= 12, found                   # within 2 % over the hold


def test_a_version_1_board_is_refused_for_motor_2v_by_pamrig_run(in_tmp, fake_plant):
    (in_tmp / "pamrig.toml").write_text("[motor-2v]\n")
    with BoardEmulator("motor-2v", SETTINGS, seed=1, version=1) as emu:
        res = CliRunner().invoke(main, ["run", "p7a15sp86", "--backend", "serial", "--port", emu.port, "--yes"])
    assert res.exit_code == 2, res.output
    assert "the two-valve motor needs a version-2 board; this board speaks version 1" in res.output
    assert not (in_tmp / "runs").exists()


def test_pamrig_run_on_daqmx_refuses_the_two_valve_motor_in_one_line(in_tmp):
    res = CliRunner().invoke(main, ["run", "p7sp86n600", "--backend", "daqmx", "--yes"])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if "Error" in ln]
    assert len(errors) == 1 and "the USB-6009 cannot count a fast encoder" in errors[0], res.output
    assert not (in_tmp / "runs").exists()


def test_pamrig_emulate_refuses_a_kind_the_mounted_motor_cannot_run(in_tmp):
    (in_tmp / "pamrig.toml").write_text("[motor]\n")
    res = CliRunner().invoke(main, ["emulate", "p7sp86n600"])
    assert res.exit_code == 2
    assert "runs on the motor-2v rig; " in res.output and "wires the motor (pamrig init --rig motor-2v" in res.output


@pytest.mark.parametrize("fault, says", [
    ("garbage", "garbage on the serial link"),
    ("stall", "sent no samples"),
    ("vanish", "went away"),
])
@pytest.mark.timeout(60)
def test_link_faults_stop_the_two_valve_motors_commutation(in_tmp, fault, says):
    """A fault mid-run ends it in one line, and the board (the host's safe state over the link,
    or the firmware itself where the link is gone) leaves both valves off and commutation off."""
    (in_tmp / "pamrig.toml").write_text("[motor-2v]\n")
    with BoardEmulator("motor-2v", SETTINGS, seed=1, fault=fault, fault_after=60) as emu:
        result: list = []
        worker = threading.Thread(target=lambda: result.append(CliRunner().invoke(
            main, ["run", "p7a15sp86", "--backend", "serial", "--port", emu.port, "--yes", *SHORT_RUN])), daemon=True)
        worker.start()
        worker.join(timeout=30)
        assert not worker.is_alive(), f"pamrig run still running 30 s after a {fault} fault"
        res = result[0]
        assert res.exit_code == 1, res.output
        errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
        assert len(errors) == 1 and says in errors[0], res.output
        plant = emu.sim_rig.plant
        deadline = time.monotonic() + 2.0
        while (emu.commutating or plant.commutating) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not emu.commutating and not plant.commutating and emu.outputs_mask == 0
    with RunFile(in_tmp / "runs" / "p7a15sp86v1.h5") as r:
        assert r.status == "failed" and r.rig == "motor-2v"
        assert r.event_times("start") and not r.event_times("switch_off")   # it failed while commutating
