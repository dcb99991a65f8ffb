"""Parameter sets: declarations, the loader's refusals, the writer's round trip."""

import math
from importlib import resources

import pytest
from click.testing import CliRunner

from pamrig.cli import main
from sim_backend.arm import ArmParameters, load_arm_parameters
from sim_backend.params import (KINDS, MotorParameters, ParameterError, load_motor_parameters, load_set,
                                read_notes, shipped_sets, spec_map, specs)

DEFAULT = load_set("default")


def _edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new, 1)


def test_every_parameter_is_declared_with_unit_bounds_and_provenance():
    for cls in (MotorParameters, ArmParameters):
        declared = {s.key for s in specs(cls)}
        # every field but the set's name is declared
        assert declared == {f for f in cls.__dataclass_fields__} - {"name"}
        for s in specs(cls):
            assert s.kind in KINDS and s.doc
            assert s.choices or (s.unit and s.low <= s.high and math.isfinite(s.low) and math.isfinite(s.high))


def test_every_shipped_set_loads_within_its_bounds_and_names_its_sources():
    sets = shipped_sets()
    assert ("motor", "lab") in sets and ("motor", "prior") in sets and ("motor", "report") in sets and ("arm", "default") in sets
    for rig, name in sets:
        ps = load_set(name, rig)
        for s in specs(type(ps.values)):
            assert ps.note(s.dotted), f"{rig} {name}: {s.dotted} has no provenance note"
            assert ps.kind(s.dotted) in KINDS
    assert DEFAULT.kind("geometry.crank_radius_m") == "published"
    assert DEFAULT.note("geometry.crank_radius_m").startswith("published: r = 22 mm")
    assert load_set("report").kind("losses.viscous_n_m_s_per_rad") == "published"


@pytest.mark.parametrize("rig,name", shipped_sets())
def test_written_set_loads_back_identically(tmp_path, rig, name):
    ps = load_set(name, rig)
    text = ps.to_toml()
    path = tmp_path / "mine.toml"
    path.write_text(text)
    back = load_set(path, None)   # the rig is found from the tables
    assert back.rig == rig and back.values == ps.values
    assert back.notes == ps.notes and back.header == ps.header
    assert back.to_toml() == text
    # each value line carries its note and its declared bounds
    line = next(ln for ln in text.splitlines() if ln.startswith(specs(type(ps.values))[0].key + " "))
    assert "#" in line and ".." in line.split("#", 1)[1]


def test_with_values_replaces_the_note_of_a_changed_value():
    ps = DEFAULT.with_values({"losses.viscous_n_m_s_per_rad": 0.008},
                             notes={"losses.viscous_n_m_s_per_rad": "fitted: to p7a20 (test)"})
    assert ps.values.viscous_n_m_s_per_rad == 0.008 and ps.kind("losses.viscous_n_m_s_per_rad") == "fitted"
    assert ps.note("geometry.crank_radius_m") == DEFAULT.note("geometry.crank_radius_m")


BAD_FILES = [
    # (edit of the prior set's file, what the one line must name)
    (("viscous_n_m_s_per_rad = 0.004", "viscous_n_m_s_per_rad = -0.5"), "losses.viscous_n_m_s_per_rad"),
    (("crank_radius_m = 0.022", "crank_radius_m = 22.0"), "geometry.crank_radius_m"),
    (("crank_radius_m = 0.022", "crank_radius_mm = 22.0"), "crank_radius_mm"),
    (("crank_radius_m = 0.022", 'crank_radius_m = "22 mm"'), "geometry.crank_radius_m"),
    (("crank_radius_m = 0.022", 'crank_radius_m = {value = 22, unit = "mm"}'), "geometry.crank_radius_m"),
    (("coulomb_n_m = 0.01", "coulomb_n_m = 0.01\nbraid_friction = 1.0"), "losses.braid_friction"),
    (("[tacho]", "[tachometer]"), "[tachometer]"),
    (("model = \"spindle\"", "model = \"magic\""), "throttle.model"),
    (("polytropic_exponent = 1.26", "polytropic_exponent = 1.6"), "gas.polytropic_exponent"),
    (("laminar_ratio = 0.999", "laminar_ratio = 0.2"), "valve.laminar_ratio"),
    (("rpm_per_volt = 713.0", ""), "tacho.rpm_per_volt"),
]


@pytest.mark.parametrize("edit,named", BAD_FILES, ids=[b[1] for b in BAD_FILES])
def test_a_bad_file_is_refused_in_one_line_naming_the_key(tmp_path, edit, named):
    original = resources.files("sim_backend").joinpath("data").joinpath("motor_prior.toml").read_text()
    path = tmp_path / "bad.toml"
    path.write_text(_edit(original, *edit))
    with pytest.raises(ParameterError) as info:
        load_motor_parameters(path)
    msg = str(info.value)
    assert named in msg and "\n" not in msg and str(path) in msg


def test_a_wrong_unit_suffix_gets_the_declared_key_suggested(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(DEFAULT.to_toml().replace("crank_radius_m = ", "crank_radius_mm = "))
    with pytest.raises(ParameterError, match=r"did you mean geometry\.crank_radius_m \(in m\)"):
        load_motor_parameters(path)


def test_a_rig_configuration_given_as_a_parameter_set_is_named_for_what_it_is(tmp_path):
    (tmp_path / "pamrig.toml").write_text('backend = "sim"\n[limits]\nmax_pressure_bar = 8\n[motor-2v]\n')
    res = CliRunner().invoke(main, ["params", "show", str(tmp_path / "pamrig.toml")])
    assert res.exit_code == 2
    line = res.output.strip().splitlines()[-1]
    assert "not a parameter set (its tables [limits], [motor-2v] are none of a set's: geometry," in line
    assert "pamrig params show NAME > mine.toml" in line
    # a misspelt table of a set is still a misspelling, with its suggestion
    (tmp_path / "typo.toml").write_text("[geometri]\ncrank_radius_m = 0.02\n")
    with pytest.raises(ParameterError, match=r"unknown table \[geometri\] \(did you mean \[geometry\]\?\)"):
        load_motor_parameters(tmp_path / "typo.toml")


def test_fields_form_with_the_right_unit_and_provenance_loads(tmp_path):
    path = tmp_path / "f.toml"
    path.write_text(DEFAULT.to_toml().replace(
        "crank_radius_m = 0.022", 'crank_radius_m = {value = 0.023, unit = "m", provenance = "measured: 23 mm"}'))
    ps = load_set(path)
    assert ps.values.crank_radius_m == 0.023 and ps.kind("geometry.crank_radius_m") == "measured"


def test_replace_checks_the_declared_bounds():
    with pytest.raises(ParameterError, match="losses.coulomb_n_m"):
        load_motor_parameters("default").replace(coulomb_n_m=-1.0)
    with pytest.raises(ParameterError, match="supply.supply_pressure_bar"):
        load_arm_parameters("default").replace(supply_pressure_bar=9.0)


def test_a_line_smaller_than_a_cubic_centimetre_is_refused_and_none_is_allowed():
    """Below 1 cm^3 the line's pneumatic mode would make a run many times slower than real
    time (0.01 cm^3: about 12 s per simulated second); 0 is the ideal supply, no line."""
    lab = load_motor_parameters("lab")
    with pytest.raises(ParameterError) as info:
        lab.replace(line_volume_m3=1e-8)
    assert str(info.value) == ("supply.line_volume_m3 = 1e-08 is out of its bounds; allowed: "
                               "0 (no line) or 1e-06 to 0.0005 m^3")
    assert lab.replace(line_volume_m3=0.0).line_volume_m3 == 0.0
    assert lab.replace(line_volume_m3=1e-6).line_volume_m3 == 1e-6
    shown = load_set("lab").to_toml()
    assert "[m^3; 0 (no line) or 1e-06 .. 0.0005]" in shown
    # the written bounds are dropped again when the file is read back
    assert read_notes(shown)[1]["supply.line_volume_m3"].endswith("(chosen, set prior)")


def test_a_fit_does_not_switch_on_an_element_that_is_off():
    from pamrig.calibrate import CalibrationInput, Free, _narrowed

    spec = spec_map(MotorParameters)["supply.line_volume_m3"]
    with pytest.raises(CalibrationInput, match=r"is 0 \(no line\) in the start set, and a fit does not switch it on"):
        Free.of(spec, 0.0)
    free = Free.of(spec, 2.5e-5)
    assert free.log and free.value(free.bounds()[0]) == pytest.approx(1e-6)
    # a fit range of its own may start at the floor or above, not inside the gap
    with pytest.raises(CalibrationInput, match=r"must lie within the declared bounds \(m\^3; 0 \(no line\) or 1e-06"):
        _narrowed(spec, "1e-7..1e-4")
    narrowed = _narrowed(spec, "2e-6..1e-4")
    assert narrowed.floor is None and narrowed.bounds_text() == "m^3; 2e-06 .. 0.0001"


def test_run_refuses_a_parameter_file_out_of_bounds(in_tmp):
    (in_tmp / "mine.toml").write_text(DEFAULT.to_toml().replace("shaft_kg_m2 = 0.0002347", "shaft_kg_m2 = 5.0"))
    res = CliRunner().invoke(main, ["run", "p7a20", "--params", "mine.toml"])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
    assert len(errors) == 1 and "inertia.shaft_kg_m2" in errors[0]
    assert not (in_tmp / "runs").exists() or not any((in_tmp / "runs").iterdir())


def test_params_list_and_show_round_trip(in_tmp):
    res = CliRunner().invoke(main, ["params", "list"])
    assert res.exit_code == 0
    listed = {tuple(ln.split()[:2]) for ln in res.output.splitlines()}
    assert {(r, n) for r, n in shipped_sets()} <= listed
    res = CliRunner().invoke(main, ["params", "show", "report"])
    assert res.exit_code == 0 and "# published: d = 0.035" in res.output
    (in_tmp / "mine.toml").write_text(res.output)
    assert load_motor_parameters(in_tmp / "mine.toml") == load_motor_parameters("report")
    again = CliRunner().invoke(main, ["params", "show", "mine.toml"])
    assert again.exit_code == 0 and again.output == res.output
    bad = CliRunner().invoke(main, ["params", "show", "nonsense"])
    assert bad.exit_code == 2 and "no parameter set 'nonsense'" in bad.output


def _first_sentence_of_header(rig: str, name: str) -> str:
    """The shipped file's header comment up to its first full stop before a space or the end."""
    text = resources.files("sim_backend").joinpath("data", f"{rig}_{name}.toml").read_text(encoding="utf-8")
    header = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        header.append(line[1:].strip())
    joined = " ".join(header)
    end = joined.find(". ")
    return joined if end < 0 else joined[:end + 1]


def test_params_list_prints_each_sets_description_to_its_sentences_end(tmp_path):
    from .conftest import run_pamrig

    res = run_pamrig(["params", "list"], tmp_path)
    assert res.returncode == 0, res.stderr
    lines = {tuple(ln.split()[:2]): ln.split(None, 2)[2] for ln in res.stdout.splitlines()}
    assert set(lines) == set(shipped_sets())
    for (rig, name), description in lines.items():
        assert description.endswith("."), description
        assert "pamrig: " + description == _first_sentence_of_header(rig, name)
    assert lines[("motor", "prior")].endswith("prior set: the model's whole structure with engineering "
                                              "estimates, before calibration.")


def test_run_params_help_names_every_shipped_set(tmp_path):
    from .conftest import run_pamrig

    res = run_pamrig(["run", "--help"], tmp_path)
    assert res.returncode == 0, res.stderr
    text = " ".join(res.stdout.split())
    help_text = text[text.index("--params TEXT"):text.index("--port")]
    for rig, name in shipped_sets():
        assert f" {name}" in help_text, (name, help_text)
    assert ".toml" in help_text and "report" in help_text and "prior" in help_text and "lab" in help_text
