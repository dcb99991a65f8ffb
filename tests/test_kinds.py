"""Experiment kinds: declared once, generated everywhere; a new kind is one module.

The toy kind below lives in a temporary module that registers itself by entry point
(``pamrig.kinds``), the way a kind in another package would: no file of pamrig is touched.
"""

import json
import os
import re
import subprocess
import textwrap

import pytest
from click.testing import CliRunner

from pamrig.cli import main
from pamrig.kinds import Kind, Parameter, ParameterError, get, kinds, options, parse, register

from .conftest import PAMRIG, tree_env

TOY = '''
"""A toy kind: ``toy<seconds>`` runs the motor for that long, lets it coast, and reports its peak speed."""
from dataclasses import dataclass, replace

from drivers.rigs.motor import MotorManualSettings
from pamrig.kinds import Kind, NameError_, Parameter


@dataclass(frozen=True)
class ToyName:
    seconds: int
    version: int | None = None
    suffix = ""
    protocol = "toy"
    pressure_bar = 6.0

    @property
    def base(self):
        return f"toy{self.seconds}"

    def format(self):
        return self.base + (f"v{self.version}" if self.version else "")

    def with_version(self, version):
        return replace(self, version=version)

    def parameters(self):
        return {"spin_s": float(self.seconds), "version": self.version}


@dataclass
class ToyRun:
    spin_s: float
    coast_s: float
    protocol = "toy"
    rig = "motor"

    def manual_settings(self):
        return MotorManualSettings(configuration="running", pressure_bar=6.0, spindle_pct=100.0, beta_deg=16.0,
                                   displacement_deg=0.0, release_after_s=None)

    def run(self, s):
        s.start()
        s.enter("spin")
        s.set_output("optocoupler_supply", True, kind="start")
        s.read_for(self.spin_s)
        s.set_output("optocoupler_supply", False, kind="switch_off")
        s.enter("coast")
        s.read_for(self.coast_s)


class ToyKind(Kind):
    name = "toy"
    rig = "motor"
    title = "Toy run"
    grammar = "toy<seconds>"
    example = "toy1"
    setup_prompts = ("Stand back.",)
    parameters = (
        Parameter("spin_s", "s", None, "time the motor runs", 1, 9, option=False,
                  prompt="Let it run for {spin_s:g} s."),
        Parameter("coast_s", "s", 0.5, "coasting after switch-off", 0.0, 5.0),
    )
    figures = {"toy_peak_rpm": "peak speed [rpm]"}

    def claims(self, text):
        return text.startswith("toy")

    def parse(self, text):
        digits = text[3:].split("v")[0]
        if not digits.isdigit() or not 1 <= int(digits) <= 9:
            raise NameError_(f"{text}: allowed toy1 to toy9")
        return ToyName(int(digits))

    def protocol(self, name, values):
        return ToyRun(values["spin_s"], values["coast_s"])

    def analyze(self, run, source, fig):
        tacho = run.signal("tacho_v") * run.signal_attrs("tacho_v")["rpm_per_volt"]
        fig.metrics["toy_peak_rpm"] = float(tacho.max())

    def headline(self, f):
        return f"toy peak {f('toy_peak_rpm', '.0f')} rpm"


KIND = ToyKind()
'''


@pytest.fixture
def toy_site(tmp_path):
    """A folder holding the toy kind's module and its entry point, as an installed package would."""
    site = tmp_path / "site"
    (site / "toykind-0.1.dist-info").mkdir(parents=True)
    (site / "toykind.py").write_text(textwrap.dedent(TOY))
    (site / "toykind-0.1.dist-info" / "METADATA").write_text("Metadata-Version: 2.1\nName: toykind\nVersion: 0.1\n")
    (site / "toykind-0.1.dist-info" / "entry_points.txt").write_text("[pamrig.kinds]\ntoy = toykind:KIND\n")
    return site


def _pamrig(args, cwd, site, timeout=120):
    env = tree_env(cwd)
    env["PYTHONPATH"] = os.pathsep.join([str(site), env["PYTHONPATH"]])
    return subprocess.run([*PAMRIG, *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)


@pytest.mark.timeout(240)
def test_a_kind_in_its_own_module_runs_end_to_end(tmp_path, toy_site):
    work = tmp_path / "work"
    work.mkdir()
    help_text = _pamrig(["run", "--help"], work, toy_site).stdout
    assert "--coast-s" in help_text and "Toy run: coasting after switch-off [s] (0.5)." in " ".join(help_text.split())
    res = _pamrig(["run", "toy1", "--coast-s", "0.3", "--seed", "1"], work, toy_site)
    assert res.returncode == 0, res.stderr
    assert "runs/toy1v1.h5  (complete)" in res.stdout and "toy peak" in res.stdout
    out = _pamrig(["analyze", "runs/toy1v1.h5", "--json"], work, toy_site)
    figures = json.loads(out.stdout)
    assert figures["protocol"] == "toy" and figures["status"] == "complete"
    assert figures["toy_peak_rpm"] > 100            # the motor ran
    assert "omega0_rpm" in figures                   # and the built-in kinds' keys are all there
    import h5py
    with h5py.File(work / "runs" / "toy1v1.h5", "r") as f:
        params = json.loads(f.attrs["parameters"])
        assert params["spin_s"] == 1.0 and params["coast_s"] == 0.3 and params["seed"] == 1
        assert f["signals/tacho_v"].shape[0] == pytest.approx(1.3 * 47000, rel=0.1)
    refused = _pamrig(["run", "toy1", "--steady-s", "1"], work, toy_site)
    assert refused.returncode == 2 and "does not apply to a toy test; it takes: --coast-s" in refused.stderr
    bad = _pamrig(["run", "toy1", "--coast-s", "9"], work, toy_site)
    assert bad.returncode == 2 and "--coast-s 9.0: allowed 0 to 5" in bad.stderr


def test_parameters_check_their_bounds_and_types():
    p = Parameter("hold_s", "s", 4.0, "time on the target", 0.1, 600.0)
    assert p.check(2) == 2.0 and p.flag == "--hold-s"
    for bad in (0.0, 601, float("nan"), True, "x"):
        with pytest.raises(ParameterError, match="allowed 0.1 to 600"):
            p.check(bad)
    n = Parameter("spindle_pct", "%", None, "opening", 0, 100, type="int")
    assert n.check(86) == 86 and isinstance(n.check(86.0), int)
    with pytest.raises(ParameterError, match="whole number"):
        n.check(8.5)
    above = Parameter("pressure_bar", "bar", None, "supply", 0.0, 8.0, exclusive_minimum=True)
    assert above.allowed() == "above 0 up to 8"


def test_every_protocol_string_has_one_kind():
    names = [k.name for k in kinds()]
    assert names[:5] == ["running", "vibration", "arm-sequence", "arm-step", "arm-sine"]
    for text in ("p7a15sp86", "p8a40", "arm-sequence", "arm-step20", "arm-sinem12.5v2"):
        n = parse(text)
        assert get(n.protocol).name == n.protocol
    assert [k.name for k, _ in options()["hold_s"]] == ["arm-step", "arm-sine", "speed"]


def test_a_kind_may_not_take_a_command_option_or_a_taken_name():
    class Clash(Kind):
        name, rig, title, grammar, example = "clash", "motor", "Clash", "clash", "clash"
        parameters = (Parameter("seed", "1", 0, "a seed"),)

        def claims(self, text):
            return False

        def parse(self, text):
            raise AssertionError

        def protocol(self, name, values):
            raise AssertionError

    with pytest.raises(ValueError, match="clashes"):
        register(Clash())
    with pytest.raises(ValueError, match="twice"):
        register(type(get("running"))())


def test_prompts_come_from_the_declarations():
    running = get("running")
    values = running.values(parse("p7a15sp86"), {})
    assert running.prompts(values) == [
        "Mount both muscles and the flywheel; optocoupler supply off.",
        "Set the supply pressure to 7 bar (relative).",
        "Set the throttle spindle to 86 % = 12.0 turns open (14 turns = 100 %).",
        "Set the half-disc to 1.5 (pre-shift beta = 48 deg).",
    ]
    assert values["steady_s"] == 2.0 and values["beta_deg"] == pytest.approx(48.0)


def test_run_options_are_generated_with_their_kinds(in_tmp):
    res = CliRunner().invoke(main, ["run", "--help"])
    text = re.sub(r"(\w)- (\w)", r"\1-\2", " ".join(res.output.split()))   # help wraps after a hyphen too
    assert ("arm-step/arm-sine: time on the target (a step's figures need the arm settled, then 0.5 s held; a "
            "sine's, one period) [s] (4); Speed-controlled running test: time at the set speed (at least 2 turns "
            "of it: its figures are over whole revolutions) [s] (3).") in text
    assert "Running test: steady recording window [s] (2)." in text
    res = CliRunner().invoke(main, ["run", "arm-step20", "--period-s", "2"])
    assert res.exit_code == 2 and "does not apply to an arm-step test" in res.output
