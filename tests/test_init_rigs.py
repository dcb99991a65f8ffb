"""`pamrig init --rig motor|motor-2v|arm`: each file loads and mounts the rig it says."""

import re
import sys
from pathlib import Path

import pytest
from click.testing import CliRunner

from drivers.rigs import arm, motor, motor2v
from drivers.wiring import default_wiring
from pamrig.cli import main
from pamrig.config import TEMPLATE, ConfigError, config_from_dict, load_config, template

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib


@pytest.mark.parametrize("rig, mounted, rate, block_s", [
    ("motor", "motor", motor.SAMPLE_RATE_HZ, motor.BLOCK_S),
    ("motor-2v", "motor-2v", motor2v.SAMPLE_RATE_HZ, motor2v.BLOCK_S),
    ("arm", None, arm.SAMPLE_RATE_HZ, arm.BLOCK_S),
])
def test_init_writes_a_configuration_that_mounts_its_rig(in_tmp, rig, mounted, rate, block_s):
    res = CliRunner().invoke(main, ["init", "--rig", rig, "-o", f"{rig}.toml"])
    assert res.exit_code == 0, res.output
    assert res.output.strip() == f"wrote {rig}.toml ({rig})"
    cfg = load_config(in_tmp / f"{rig}.toml")
    assert cfg.mounted_motor == mounted and cfg.backend == "sim"
    w = cfg.wiring[rig]
    assert w.channels == default_wiring(rig).channels       # every role, channel, range, calibration
    assert (w.sample_rate_hz, w.block_s) == (rate, block_s)


def test_default_rig_is_todays_motor_file(in_tmp):
    assert CliRunner().invoke(main, ["init"]).exit_code == 0
    assert (in_tmp / "pamrig.toml").read_text() == TEMPLATE == template("motor")
    assert "[motor]" in TEMPLATE and "[motor-2v]" not in TEMPLATE and "[arm]" not in TEMPLATE


def test_the_two_valve_motor_file_says_it_needs_a_serial_board():
    text = template("motor-2v")
    assert 'backend = "serial"' in text and "USB-6009 cannot count" in text
    assert "\n[motor-2v.encoder]\nchannel = \"enc0\"" in text and "\n[motor]\n" not in text
    cfg = config_from_dict({"motor-2v": {}})
    assert cfg.rig_for(("motor", "motor-2v")) == "motor-2v"


def test_an_unknown_rig_is_refused(in_tmp):
    res = CliRunner().invoke(main, ["init", "--rig", "crane"])
    assert res.exit_code == 2 and "'crane' is not one of 'motor', 'motor-2v', 'arm'" in res.output
    assert not (in_tmp / "pamrig.toml").exists()
    with pytest.raises(ValueError, match="allowed: motor, motor-2v, arm"):
        template("crane")


def test_an_encoder_is_recorded_in_counts():
    cfg = config_from_dict({"motor-2v": {"encoder": {"channel": "enc0"}}})
    assert cfg.wiring["motor-2v"].channels["encoder"].units == "count"
    with pytest.raises(ConfigError, match=r"motor-2v.encoder.units = 'V'; a counter input is recorded in counts"):
        config_from_dict({"motor-2v": {"encoder": {"channel": "enc0", "units": "V"}}})


def test_the_wiring_guides_two_valve_motor_config_loads():
    text = (Path(__file__).resolve().parents[1] / "docs" / "wiring.md").read_text()
    block = text[text.index("## The two-valve motor on the serial board"):]
    cfg = config_from_dict(tomllib.loads(re.search(r"```toml\n(.*?)```", block, re.S)[1]), "wiring.md")
    assert cfg.backend == "serial" and cfg.mounted_motor == "motor-2v" and cfg.serial_port == "/dev/ttyACM0"
    assert cfg.wiring["motor-2v"].channels == default_wiring("motor-2v").channels
