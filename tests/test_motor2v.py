"""The simulated two-valve motor (rig motor-2v): the rig behind the Protocols, the encoder,
the commutation windows at encoder resolution, and the plant against the scipy reference."""

import math

import numpy as np
import pytest

from drivers import WiringError, default_wiring, open_backend
from drivers.protocols import Rig, SupportsCommutation, SupportsManualSettings, SupportsTrueStates
from drivers.rigs.motor import MotorManualSettings
from drivers.rigs.motor2v import COUNTS_PER_REV, Commutation
from sim_backend.motor2v import COUNTS_PER_RAD, simulate_2v
from sim_backend.params import load_motor_parameters

FS = 47_000.0
RUNNING = MotorManualSettings("running", 7.0, 86.0, 0.0, 0.0, None)


def _rig(**kw):
    rig = open_backend("sim", default_wiring("motor-2v"), seed=1, **kw)
    rig.apply_manual_settings(RUNNING)
    return rig


def _read(rig, blocks: int) -> tuple[np.ndarray, dict]:
    """``blocks`` blocks of the stream and the true states of all of them."""
    n = rig.wiring.block_samples
    data, states = [], []
    for _ in range(blocks):
        buf = np.empty((len(rig.analog.roles), n))
        rig.analog.read_into(buf)
        data.append(buf)
        states.append({k: v.copy() for k, v in rig.true_states().items()})
    return np.hstack(data), {k: np.concatenate([s[k] for s in states]) for k in states[0]}


def test_open_rig_gives_the_two_valve_motor_with_its_protocols():
    with _rig() as rig:
        assert rig.rig == "motor-2v" and rig.backend == "sim"
        for proto in (Rig, SupportsCommutation, SupportsManualSettings, SupportsTrueStates):
            assert isinstance(rig, proto)
        assert rig.analog.roles == ("tacho", "encoder")
        described = {d.name: d for d in rig.analog.describe()}
        assert described["encoder_counts"].units == "count" and described["encoder_counts"].dtype == "<f8"
        assert dict(described["encoder_counts"].attrs)["counts_per_rev"] == COUNTS_PER_REV
        assert dict(described["tacho_v"].attrs)["rpm_per_volt"] == 713.0
        names = {d.name for d in rig.describe_true_states()}
        assert {"crank_angle_rad", "speed_rad_s", "p1_pa", "p2_pa", "valve_1", "valve_2",
                "mdot_supply_kg_s"} <= names and "valve" not in names


def test_the_encoder_is_the_quantised_unwrapped_count_and_the_tacho_the_speed():
    with _rig() as rig:
        rig.analog.start()
        rig.outputs.write("valve_1", True)
        _read(rig, 4)
        rig.set_commutation(Commutation.half_disc(48.0))
        rig.commutate(True)
        data, true = _read(rig, 20)
        enc = data[rig.analog.roles.index("encoder")]
        assert np.array_equal(enc, np.floor(true["crank_angle_rad"] * COUNTS_PER_REV / (2 * math.pi)))
        assert enc[-1] - enc[0] > 2 * COUNTS_PER_REV    # it runs: more than two turns in a second
        assert np.all(np.diff(enc) >= 0)
        rpm = data[0] * 713.0
        assert abs(np.mean(rpm[-4700:]) - np.mean(true["speed_rad_s"][-4700:]) * 30 / math.pi) < 5.0


def test_writes_are_refused_while_commutating_and_the_safe_state_stops_it():
    with _rig() as rig:
        rig.analog.start()
        rig.commutate(True)
        with pytest.raises(WiringError, match="commutate") as e:
            rig.outputs.write("valve_2", True)
        assert "\n" not in str(e.value)
        _read(rig, 2)
        rig.outputs.safe_state()
        assert not rig.plant.commutating and rig.plant.coils == (False, False)
        rig.outputs.write("valve_2", True)   # accepted again
        assert rig.plant.coils == (False, True)


def test_a_write_moves_its_valve_after_the_switching_delay_and_the_other_stays():
    td = load_motor_parameters("default").switching_delay_s
    with _rig() as rig:
        rig.analog.start()
        _read(rig, 1)
        rig.outputs.write("valve_1", True)
        _, true = _read(rig, 2)
        first = int(np.flatnonzero(true["valve_1"] > 0.5)[0])
        assert first == math.ceil(td * FS - 1e-9)
        assert not true["valve_2"].any()
        # muscle 1 on supply: all the supply's air goes into it
        assert np.array_equal(true["mdot_supply_kg_s"], true["valve_1"] * true["mdot1_kg_s"])
        assert true["p1_pa"][-1] > true["p1_pa"][first] > true["p2_pa"][-1]


def test_the_5_2_motor_records_its_supply_mass_flow_too():
    with open_backend("sim", default_wiring("motor"), seed=1) as rig:
        rig.apply_manual_settings(MotorManualSettings("running", 7.0, 86.0, 48.0, 0.0, None))
        rig.analog.start()
        rig.outputs.write("optocoupler_supply", True)
        _, true = _read(rig, 5)
        spool = true["valve"]
        assert (spool > 0.5).any() and (spool < 0.5).any()
        want = np.where(spool < 0.5, true["mdot1_kg_s"], true["mdot2_kg_s"])
        assert np.array_equal(true["mdot_supply_kg_s"], want)


def _valve_edges(run, k: int, td: float):
    """(coil edge time, new state) of valve ``k``, from the spool's true state less the delay."""
    v = getattr(run, f"valve_{k}")
    idx = np.flatnonzero(np.diff(v) != 0) + 1
    # the spool moved between samples idx-1 and idx: the coil at most one sample before that, less the delay
    return run.t_s[idx] - td, v[idx]


@pytest.fixture(scope="module")
def odd_windows_run():
    """Windows no half-disc gives: muscle 1's overlapping muscle 2's, a gap after muscle 2's."""
    c = Commutation(on_1_deg=150.0, off_1_deg=340.0, on_2_deg=320.0, off_2_deg=120.0)
    run = simulate_2v(c, supply_pressure_bar=7, spindle_pct=86, on_s=0.05, duration_s=1.2)
    return c, run


def test_commutation_windows_are_honoured_within_one_encoder_count(odd_windows_run):
    c, run = odd_windows_run
    td = load_motor_parameters("default").switching_delay_s
    on1, off1, on2, off2 = c.counts()
    turns = (run.alpha_rad[-1] - run.alpha_rad[0]) / (2 * math.pi)
    assert turns > 8   # it runs on these windows
    for k, on, off in ((1, on1, off1), (2, on2, off2)):
        t_coil, state = _valve_edges(run, k, td)
        later = t_coil > 0.06    # the edges of commutation proper (not the start at rest)
        t_coil, state = t_coil[later], state[later]
        assert len(t_coil) > 2 * (turns - 2)
        # the encoder count at the coil's edge (the crank angle there, interpolated from the true states)
        count = np.floor(np.interp(t_coil, run.t_s, run.alpha_rad) * COUNTS_PER_RAD) % COUNTS_PER_REV
        boundary = np.where(state > 0.5, on, off)
        miss = (count - boundary + COUNTS_PER_REV / 2) % COUNTS_PER_REV - COUNTS_PER_REV / 2
        # one sample of spool timing at 1000 rpm is 0.5 count: the edge is within one count
        assert np.max(np.abs(miss)) <= 1.0, (k, miss)


def test_overlapping_windows_fill_both_muscles_at_once_and_a_gap_neither(odd_windows_run):
    _, run = odd_windows_run
    steady = run.t_s > 0.3
    both = (run.valve_1 > 0.5) & (run.valve_2 > 0.5) & steady
    neither = (run.valve_1 < 0.5) & (run.valve_2 < 0.5) & steady
    assert both.any() and neither.any()
    # 20 of 360 degrees overlap, 30 degrees are a gap (the windows above)
    assert both.sum() / steady.sum() == pytest.approx(20 / 360, abs=0.01)
    assert neither.sum() / steady.sum() == pytest.approx(30 / 360, abs=0.01)


def test_the_two_valve_plant_agrees_with_the_reference_integration():
    from sim_backend.reference import simulate_reference_2v

    c = Commutation(on_1_deg=150.0, off_1_deg=340.0, on_2_deg=320.0, off_2_deg=120.0)
    kw = dict(supply_pressure_bar=7, spindle_pct=86, on_s=0.05, off_s=0.6, duration_s=0.8)
    fast, ref = simulate_2v(c, **kw), simulate_reference_2v(c, **kw)
    diff = fast.speed_rpm - ref.speed_rpm
    assert np.sqrt(np.mean(diff**2)) < 1e-3 * np.mean(np.abs(ref.speed_rpm))   # measured: 7e-6
    assert np.max(np.abs(fast.p1_pa - ref.p1_pa)) < 1e-3 * 8e5                  # measured: 135 Pa
    assert np.max(np.abs(fast.p2_pa - ref.p2_pa)) < 1e-3 * 8e5
    assert len(fast.edges) == len(ref.edges) > 15
    assert np.array_equal(fast.edges[:, 1:], ref.edges[:, 1:])   # the same valves at the same counts
    assert np.max(np.abs(fast.edges[:, 0] - ref.edges[:, 0])) < 0.5 / FS
    assert np.array_equal(fast.valve_1, ref.valve_1) and np.array_equal(fast.valve_2, ref.valve_2)


def test_new_windows_take_effect_at_the_next_count_while_commutating():
    from sim_backend.motor import MotorSettings
    from sim_backend.motor2v import Motor2VPlant

    plant = Motor2VPlant("default", MotorSettings(supply_pressure_bar=7, spindle_pct=86),
                         commutation=Commutation.half_disc(0.0))
    plant.set_valve(1, True)
    plant.advance(2350)
    plant.commutate(True)
    plant.advance(9400)
    while plant.coils != (True, False):   # inside muscle 1's half-turn
        plant.advance(47)
    n0 = len(plant.edges)
    # muscle 2 alone for all but one count of the turn: the coils follow at the next count, not before
    plant.set_commutation(Commutation(on_1_deg=0.0, off_1_deg=0.09, on_2_deg=0.09, off_2_deg=0.0))
    count = int(np.floor(plant.x[0] * COUNTS_PER_RAD))
    assert plant.coils == (True, False)
    plant.advance(200)
    assert [(v, coil, c) for _, v, coil, c in plant.edges[n0:n0 + 2]] == [(1, 0, count + 1), (2, 1, count + 1)]
    assert plant.coils == (False, True)


def test_the_half_disc_windows_make_the_two_valves_the_5_2_valve():
    """Both valves switched at the same count are the 5/2 valve's one spool: the plant is the
    5/2 motor's with the switch points where the counts put them (count 1466 starts at 131.94
    deg, not 132: beta 48.06 instead of 48 deg), the same to rounding."""
    from sim_backend.motor import simulate

    c = Commutation.half_disc(48.0)
    beta_at_counts = 180.0 - c.counts()[0] * 360.0 / COUNTS_PER_REV
    assert beta_at_counts == pytest.approx(48.06)
    # on the same RK4 grid: the two-valve plant's stable step allows for both muscles on the
    # supply line at once, the 5/2 plant's for one, so by default their grids differ
    kw = dict(supply_pressure_bar=7, spindle_pct=86, on_s=0.2, off_s=2.0, duration_s=3.0, samples_per_step=4)
    five, two = simulate("running", beta_deg=beta_at_counts, **kw), simulate_2v(c, **kw)
    after = two.t_s >= 0.2   # before, valve 1 fills muscle 1 (the 5/2 motor's starts full)
    assert np.max(np.abs(five.speed_rpm - two.speed_rpm)[after]) < 1e-6
    assert np.max(np.abs(five.p1_pa - two.p1_pa)[after]) < 1e-3   # muscle 1 is full by then
    assert np.max(np.abs(five.p2_pa - two.p2_pa)[after]) < 1e-3
    assert np.array_equal(five.valve[after], two.valve_2[after])
    on = after & (two.t_s < 2.0)
    assert np.all(two.valve_1[on] + two.valve_2[on] == 1)
    supply = np.where(five.valve < 0.5, five.mdot1_kg_s, five.mdot2_kg_s)
    assert np.max(np.abs(supply - two.mdot_supply_kg_s)[after]) < 1e-9


def test_the_valve_switch_log_holds_a_fast_shaft_at_one_sample_a_second():
    """The two-valve motor near its top speed (8 bar, lab set, about 2200 rpm): one-sample
    blocks at 1 S/s hold their 140 valve switches each (the log had 16 + n // 10 slots)."""
    from sim_backend.motor import MotorSettings
    from sim_backend.motor2v import Motor2VPlant

    c = Commutation(on_1_deg=120, off_1_deg=240, on_2_deg=300, off_2_deg=60)
    plant = Motor2VPlant("default", MotorSettings(supply_pressure_bar=8.0), 1.0, commutation=c)
    plant.set_valve(1, True)
    plant.commutate(True)
    for _ in range(3):
        plant.advance(1)
    assert float(plant.x[1]) * 30.0 / math.pi > 2000
    assert len(plant.edges) > 300   # 4 a turn, about 110 turns in 3 s
