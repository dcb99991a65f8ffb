"""The operator prompts on real hardware fit the rig the run uses: the two-valve motor has
no optocoupler and no half-disc, so its prompts do not mention them."""

import pytest

from pamrig.kinds import get, parse
from pamrig.runner import RunRequest, _set_up, prepare


def _prompts(tmp_path, name, rig_table):
    cfg = tmp_path / f"{rig_table}.toml"
    cfg.write_text(f"[{rig_table}]\n")
    plan = prepare(RunRequest(name=name, config=cfg, out_dir=tmp_path / "runs"))
    lines: list[str] = []
    _set_up(object(), plan, False, lines.append)   # a rig without manual settings: real hardware
    return plan.rig, lines


def test_running_test_prompts_on_the_5_2_motor_name_the_half_disc(tmp_path):
    rig, lines = _prompts(tmp_path, "p7a15sp86", "motor")
    assert rig == "motor"
    assert lines == ["Mount both muscles and the flywheel; optocoupler supply off.",
                     "Set the supply pressure to 7 bar (relative).",
                     "Set the throttle spindle to 86 % = 12.0 turns open (14 turns = 100 %).",
                     "Set the half-disc to 1.5 (pre-shift beta = 48 deg)."]


def test_running_test_prompts_on_motor_2v_have_no_optocoupler_nor_half_disc(tmp_path):
    rig, lines = _prompts(tmp_path, "p7a15sp86", "motor-2v")
    assert rig == "motor-2v"
    assert lines == ["Mount both muscles and the flywheel; both valves de-energised.",
                     "Set the supply pressure to 7 bar (relative).",
                     "Set the throttle spindle to 86 % = 12.0 turns open (14 turns = 100 %)."]
    assert not any("optocoupler" in x or "half-disc" in x for x in lines)


def test_vibration_test_prompts_on_motor_2v(tmp_path):
    rig, lines = _prompts(tmp_path, "p8a40", "motor-2v")
    assert rig == "motor-2v"
    assert not any("optocoupler" in x for x in lines)
    assert lines[0].startswith("Remove muscle 2 and the flywheel; both valves de-energised")
    assert "Turn the shaft by 40 deg and hold it; let go once the trigger is armed." in lines
    _, on_5_2 = _prompts(tmp_path, "p8a40", "motor")
    assert "optocoupler supply off" in on_5_2[0]


def test_prompts_default_to_the_kinds_own_rig():
    running = get("running")
    values = running.values(parse("p7a15sp86"), {})
    assert running.prompts(values) == running.prompts(values, "motor")
    assert len(running.prompts(values, "motor-2v")) == len(running.prompts(values)) - 1


@pytest.mark.timeout(90)
def test_the_operator_is_prompted_for_the_two_valve_motor_over_the_serial_board(in_tmp):
    """Real hardware (an emulated motor-2v board on a pty), no --yes: the prompts the operator sees."""
    from click.testing import CliRunner

    from pamrig.cli import main
    from sim_backend.emulator import BoardEmulator

    from .test_serial import SETTINGS

    (in_tmp / "pamrig.toml").write_text("[motor-2v]\n")
    with BoardEmulator("motor-2v", SETTINGS, seed=1) as emu:
        res = CliRunner().invoke(main, ["run", "p7a15sp86", "--backend", "serial", "--port", emu.port,
                                        "--rest-s", "0.1", "--steady-s", "0.3", "--runout-s", "0.3"], input="\n" * 5)
    assert res.exit_code == 0, res.output
    assert "Mount both muscles and the flywheel; both valves de-energised." in res.output
    assert "Set the throttle spindle to 86 %" in res.output
    assert "optocoupler" not in res.output and "half-disc" not in res.output
