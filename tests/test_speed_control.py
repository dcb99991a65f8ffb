"""The speed-controlled running test's parts: the encoder speed, the window schedule, the PI
law and its anti-wind-up, the analysis, the name grammar, and the protocol on a stand-in plant
(a first-order speed response to the windows, in this file only)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drivers import default_wiring
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation
from experiments.base import MemorySink, Session
from experiments.speed_control import (DEFAULT_SCHEDULE, HALF_DISC, SCHEDULES, SpeedControlledRun,
                                       SpeedController, TurnSpeed, WindowSchedule, windows_of)
from pamrig.analysis.speed import revolutions, settling_time_s, speed_error_rpm
from pamrig.kinds import NameError_, parse

FS = 47000.0


def counts_at(t: np.ndarray, turns: np.ndarray) -> np.ndarray:
    return np.floor(turns * COUNTS_PER_REV)


# ---------------------------------------------------------------- the measured speed
def test_turn_speed_is_the_mean_over_the_last_half_turn_whatever_the_ripple():
    t = np.arange(int(0.6 * FS)) / FS
    mean_rps = 10.0                                    # 600 rpm
    angle = mean_rps * t                               # turns
    # a ripple of two strokes per turn: +-5 % of the speed, periodic in the angle
    turns = angle + 0.05 / (4 * math.pi) * np.sin(4 * math.pi * angle)
    ts = TurnSpeed(FS)
    speeds = [ts.add(counts_at(t[a:a + 2350], turns[a:a + 2350])) for a in range(0, len(t), 2350)]
    assert speeds[-1] == pytest.approx(600.0, abs=0.5)
    # the block mean of the speed swings with the ripple; the half-turn mean does not
    assert max(abs(s - 600.0) for s in speeds[2:]) < 0.5


def test_turn_speed_at_the_start_averages_what_it_has():
    ts = TurnSpeed(FS)
    assert ts.add(np.zeros(1)) is None
    t = np.arange(2350) / FS
    speed = ts.add(np.floor(0.5 * t * COUNTS_PER_REV))   # 30 rpm: less than a half-turn in the block
    assert speed == pytest.approx(30.0, rel=0.02)


# ---------------------------------------------------------------- the windows
@pytest.mark.parametrize("beta", [0.0, 16.0, 48.0, 80.0])
def test_an_advance_with_a_half_turn_fill_is_the_half_disc(beta):
    assert windows_of(beta, 180.0).counts() == Commutation.half_disc(beta).counts()


def test_schedule_interpolates_its_path_and_clips_u():
    s = WindowSchedule(((0.0, 60.0), (40.0, 180.0)))
    assert s.point(0.5) == pytest.approx((20.0, 120.0))
    assert s.point(-1.0) == (0.0, 60.0) and s.point(2.0) == (40.0, 180.0)
    w = s.windows(1.0)
    assert (w.on_2_deg, w.off_2_deg, w.on_1_deg, w.off_1_deg) == pytest.approx((320.0, 140.0, 140.0, 320.0))
    with pytest.raises(ValueError, match="length 1 to 359"):
        WindowSchedule(((0.0, 0.0), (40.0, 180.0)))


# ---------------------------------------------------------------- the PI law on a stand-in plant
def strength(c: Commutation) -> float:
    """The stand-in plant's drive from the windows: advance plus length, 0 to 1 along the default path."""
    advance = (-c.on_2_deg) % 360.0
    advance = advance - 360.0 if advance > 180.0 else advance
    length = (c.off_2_deg - c.on_2_deg) % 360.0
    return (advance + length + 60.0) / 215.0


def first_order(n: float, n_ss: float, dt: float, tau: float = 0.6) -> float:
    return n_ss + (n - n_ss) * math.exp(-dt / tau)


def test_the_controller_holds_its_set_speed_on_a_first_order_plant():
    ctl = SpeedController(600.0)
    n = 0.0
    for _ in range(int(6 / 0.05)):
        ctl.update(n, 0.05)
        n = first_order(n, 1200.0 * strength(ctl.windows()), 0.05)
    assert n == pytest.approx(600.0, rel=0.005)
    assert ctl.saturation == 0


def test_saturated_the_integrator_waits_and_the_speed_comes_back_without_wind_up():
    """A load that the strongest windows cannot beat for 4 s (500 rpm at most), then gone: a PI
    that integrated on would hold an integrator far above 1 and stay saturated long after; this
    one stops where the output meets its limit (u = I + k_p e = 1) and comes off it at once."""
    ctl = SpeedController(600.0)
    n, trace = 0.0, []
    for k in range(int(10 / 0.05)):
        ctl.update(n, 0.05)
        gain = 500.0 if 2.0 <= k * 0.05 < 6.0 else 1200.0       # the load: 500 rpm at full windows
        n = first_order(n, gain * strength(ctl.windows()), 0.05)
        trace.append((k * 0.05, n, ctl.u, ctl.integral, ctl.saturation))
    during = [r for r in trace if 3.5 <= r[0] < 6.0]
    assert all(r[2] > 0.99 and r[4] == 1 for r in during)
    # held at 1 - k_p e with e = (600 - 500) / 600
    assert max(r[3] for r in during) == pytest.approx(1.0 - ctl.gain * 100.0 / 600.0, abs=0.01)
    after = [r for r in trace if r[0] >= 6.0]
    first_off = next(r[0] for r in after if r[4] == 0)
    assert first_off <= 6.3                              # off the limit within a few blocks
    assert max(r[1] for r in after) < 600.0 * 1.15 and after[-1][1] == pytest.approx(600.0, rel=0.01)


# ---------------------------------------------------------------- the analysis
def test_revolutions_and_the_figures_of_a_known_speed():
    t = np.arange(int(4.0 * FS)) / FS
    # from rest towards 600 rpm with a 0.3 s time constant, plus a ripple of two strokes per turn
    v = 600.0 * (1 - np.exp(-t / 0.3)) * (1 + 0.03 * np.sin(2 * math.pi * 20 * t))
    revs = revolutions(t, v)
    assert len(revs.speed_rpm) == pytest.approx(4.0 * 10 - 3, abs=1.5)
    assert revs.speed_rpm[-1] == pytest.approx(600.0, rel=0.005)
    settle = settling_time_s(revs, 600.0, 0.02)
    # 2 % of the step at t = 0.3 ln 50 = 1.17 s, decided to within one revolution
    assert 1.17 - 0.05 <= settle <= 1.17 + 0.2
    assert speed_error_rpm(revs, 600.0, 2.0, 4.0) < 1.0
    assert speed_error_rpm(revs, 590.0, 2.0, 4.0) == pytest.approx(10.0, abs=1.0)
    assert speed_error_rpm(revs, 600.0, 3.95, 4.0) is None
    assert settling_time_s(revs, 700.0, 0.02) is None     # never in the band at the end


# ---------------------------------------------------------------- names
def test_names_and_their_refusals():
    n = parse("p7sp86n600v2")
    assert (n.protocol, n.format(), n.parameters()["speed_setpoint_rpm"]) == ("speed", "p7sp86n600v2", 600)
    for bad, says in (("p7sp86n5000", "allowed: n100 to n3000 rpm"), ("p7sp86n20", "allowed: n100"),
                      ("p7sp101n600", "allowed: sp0 to sp100"), ("p9sp86n600", "muscles' rating"),
                      ("p7sp86n" + "9" * 5000, "allowed: n100")):
        with pytest.raises(NameError_, match=says):
            parse(bad)


# ---------------------------------------------------------------- the protocol on a stand-in rig
class StandInMotor:
    """A rig of the two-valve motor's roles whose speed follows the windows' strength (tests only)."""

    backend = "stand-in"
    rig = "motor-2v"

    def __init__(self, top_rpm: float = 1200.0):
        self.wiring = default_wiring("motor-2v")
        self.analog = self.outputs = self.inputs = self
        self.roles = ("tacho", "encoder")
        self.sample_rate_hz = self.wiring.sample_rate_hz
        self.samples_read = 0
        self.top_rpm = top_rpm
        self.n = self.turns = 0.0
        self.drive = 0.0
        self.on = False
        self.windows: Commutation | None = None
        self.log: list[str] = []

    def start(self) -> None: ...

    def stop(self) -> None: ...

    def close(self) -> None: ...

    def read_into(self, buffer: np.ndarray, timeout_s: float = 10.0) -> int:
        k = buffer.shape[1]
        t = np.arange(1, k + 1) / self.sample_rate_hz
        n_ss = self.top_rpm * self.drive
        n = n_ss + (self.n - n_ss) * np.exp(-t / 0.6)
        turns = self.turns + np.cumsum(n) / self.sample_rate_hz / 60.0
        buffer[0] = n / self.wiring.rpm_per_volt
        buffer[1] = np.floor(turns * COUNTS_PER_REV)
        self.n, self.turns = float(n[-1]), float(turns[-1])
        self.samples_read += k
        return k

    def write(self, role: str, value: bool) -> None:
        self.log.append(f"{role}={value}")

    def safe_state(self) -> None:
        self.on, self.drive = False, 0.0

    def set_commutation(self, c: Commutation) -> None:
        self.windows = c
        if self.on:                      # new windows act at once while commutating
            self.drive = strength(c)

    def commutate(self, on: bool) -> None:
        self.log.append(f"commutate={on}")
        self.on = on
        self.drive = strength(self.windows) if on and self.windows is not None else 0.0


def run_on_stand_in(setpoint: float, top_rpm: float = 1200.0, **kw) -> tuple[Session, MemorySink, StandInMotor]:
    rig = StandInMotor(top_rpm)
    sink = MemorySink()
    s = Session(rig, sink)  # type: ignore[arg-type]
    SpeedControlledRun(f"p7sp86n{setpoint:g}", 7.0, 86, setpoint, hold_s=1.0, runout_s=0.5, **kw).run(s)
    return s, sink, rig


def test_the_protocol_reaches_holds_and_switches_off():
    s, sink, rig = run_on_stand_in(600.0)
    kinds = [k for _, k, _ in sink.events]
    phases = [d for _, k, d in sink.events if k == "phase"]
    assert s.failure is None
    assert phases == ["rest", "reach", "hold", "run-out"]
    assert "settled" in kinds and kinds.index("start") < kinds.index("settled") < kinds.index("switch_off")
    assert rig.log[-2:] == ["commutate=False", "valve_1=True"]
    speeds = [float(d.split()[1]) for _, k, d in sink.events if k == "control"]
    hold_from = next(t for t, k, d in sink.events if k == "phase" and d == "hold")
    held = [float(d.split()[1]) for t, k, d in sink.events if k == "control" and t > hold_from]
    assert len(speeds) > len(held) > 15 and max(abs(n - 600.0) for n in held) < 12.0


def test_an_unreachable_set_speed_ends_the_reach_with_the_highest_speed():
    s, sink, rig = run_on_stand_in(1500.0)
    assert s.failure is not None
    assert s.failure.startswith("p7sp86n1500: 1500 rpm is out of reach at 7 bar and 86 %: the highest speed "
                                "reached was 1")
    highest = float(s.failure.rsplit("was ", 1)[1].split()[0])
    assert 1150 <= highest <= 1200
    t_off = next(t for t, k, _ in sink.events if k == "switch_off")
    assert t_off < 8.0                       # ended once steady at the limit, not at max_reach_s
    assert "hold" not in [d for _, k, d in sink.events if k == "phase"]
    assert rig.log[-2:] == ["commutate=False", "valve_1=True"]


# ---------------------------------------------------------------- end to end on the simulated two-valve motor
def test_the_kind_declares_the_controllers_defaults():
    from experiments.speed_control import SpeedController
    from pamrig.kinds.speed import KIND

    ctl = SpeedController(600.0)
    assert KIND.parameter("speed_kp").default == ctl.kp and KIND.parameter("speed_ti_s").default == ctl.ti_s
    run = KIND.protocol(parse("p7sp86n600"), KIND.values(parse("p7sp86n600"), {}))
    assert (run.kp, run.ti_s, run.tolerance, run.rig) == (ctl.kp, ctl.ti_s, 0.02, "motor-2v")
    assert KIND.parameter("windows").choices == tuple(SCHEDULES) and run.schedule is DEFAULT_SCHEDULE
    half = KIND.protocol(parse("p7sp86n600"), KIND.values(parse("p7sp86n600"), {"windows": "half-disc"}))
    # the integrator starts at the half-disc map's u for 600 rpm: between 529 rpm (0.125) and 668 rpm (0.25)
    assert half.schedule is HALF_DISC and half.controller().integral == pytest.approx(0.1888, abs=0.001)


@pytest.mark.timeout(120)
def test_pamrig_run_holds_600_rpm_on_the_simulated_two_valve_motor(tmp_path):
    import json

    from pamrig.runfile import RunFile
    from tests.conftest import run_pamrig

    res = run_pamrig(["run", "p7sp86n600", "--hold-s", "1.5", "--runout-s", "2"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert "runs/p7sp86n600v1.h5  (complete)" in res.stdout and "set 600 rpm: error" in res.stdout
    with RunFile(tmp_path / "runs" / "p7sp86n600v1.h5") as run:
        assert (run.rig, run.protocol, run.status) == ("motor-2v", "speed", "complete")
        assert "encoder_counts" in run.signal_names
    out = json.loads(run_pamrig(["analyze", "runs/p7sp86n600v1.h5", "--json"], tmp_path).stdout)
    assert out["speed_setpoint_rpm"] == 600
    assert out["speed_error_rpm"] <= 10.0 and abs(out["omega0_rpm"] - 600.0) <= 12.0
    assert 0.0 < out["settling_time_s"] < 3.0
    assert out["non_uniformity"] > 0 and out["runout_frequency_hz"] > 0
    sim = json.loads(run_pamrig(["analyze", "runs/p7sp86n600v1.h5", "--json", "--source", "sim"],
                                tmp_path).stdout)
    assert sim["speed_error_rpm"] <= 10.0 and abs(sim["omega0_rpm"] - 600.0) <= 12.0
    assert 0.05 < sim["air_per_rev_nl"] < 0.5 and out["air_per_rev_nl"] is None   # the air: simulated only


@pytest.mark.timeout(120)
def test_an_unreachable_set_speed_fails_in_one_line_with_the_run_out_recorded(tmp_path):
    import json

    from tests.conftest import run_pamrig

    res = run_pamrig(["run", "p5sp86n2000", "--runout-s", "3"], tmp_path)
    assert res.returncode == 1
    line = [ln for ln in res.stderr.splitlines() if "out of reach" in ln]
    assert len(line) == 1 and "Traceback" not in res.stderr
    assert "p5sp86n2000: 2000 rpm is out of reach at 5 bar and 86 %: the highest speed reached was " in line[0]
    highest = float(line[0].rsplit("was ", 1)[1].split()[0])
    assert 1600 < highest < 2000
    out = json.loads(run_pamrig(["analyze", "runs/p5sp86n2000v1.h5", "--json"], tmp_path).stdout)
    assert out["status"] == "failed" and out["runout_frequency_hz"] > 0
    assert out["speed_error_rpm"] is None and out["settling_time_s"] is None


def test_an_absurd_set_speed_is_refused_before_anything_runs(tmp_path):
    from tests.conftest import run_pamrig

    res = run_pamrig(["run", "p7sp86n9000"], tmp_path, timeout=60)
    assert res.returncode == 2 and not (tmp_path / "runs").exists()
    assert res.stderr.strip().splitlines()[-1].endswith("set speed n9000 rpm is not one the motor can be held at; "
                                                        "allowed: n100 to n3000 rpm")


def test_a_stop_request_in_the_hold_still_switches_off_and_records_the_run_out():
    rig = StandInMotor()
    sink = MemorySink()
    s = Session(rig, sink)  # type: ignore[arg-type]
    read = rig.read_into

    def read_and_stop(buffer, timeout_s=10.0):   # the operator's first Ctrl-C 0.3 s into the hold
        holds = [t for t, k, d in sink.events if k == "phase" and d == "hold"]
        if holds and s.t_s >= holds[0] + 0.3:
            s.request_stop()
        return read(buffer, timeout_s)
    rig.read_into = read_and_stop  # type: ignore[method-assign]
    SpeedControlledRun("p7sp86n600", 7.0, 86, 600.0, hold_s=5.0, runout_s=0.5).run(s)
    phases = [d for _, k, d in sink.events if k == "phase"]
    t_off = next(t for t, k, _ in sink.events if k == "switch_off")
    hold = next(t for t, k, d in sink.events if k == "phase" and d == "hold")
    assert s.failure is None and s.stop_phase == "hold" and phases[-1] == "run-out"
    assert t_off < hold + 0.5 and sink.events[-1][2] == "safe state: both valves off"
    assert s.t_s == pytest.approx(t_off + 0.5, abs=0.06)      # the whole run-out, though stopped before
