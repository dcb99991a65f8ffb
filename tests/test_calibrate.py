"""pamrig calibrate and pamrig compare: the twin, recovery of known parameters, refusals."""

import json

import h5py
import numpy as np
import pytest
from click.testing import CliRunner

from pamrig import calibrate as cal
from pamrig.analyze import analyze_path
from pamrig.cli import main
from pamrig.runfile import FORMAT, FORMAT_VERSION
from pamrig.twin import setup_from_name, twin_figures
from sim_backend.params import load_motor_parameters, load_set, specs

from .conftest import run_pamrig

DEFAULT = load_set("default")
# the dry friction, not the viscous loss: in the lab set the shaft's loss is mostly dry, and the
# viscous part (0.002 N m s/rad) is weakly determined by one run; x0.7, less friction, not more:
# with x1.3 or x1.5 this one run's figures have a second minimum that the fit from the lab set
# stops in (Coulomb 0.046 N m for the true 0.071, 0.059 for 0.082, the run-out frequency 2-3 %
# off): towards the stall at the dead point (muscle 2's torque there is about twice the lab
# set's friction at 8 bar) the start's figures change steeply with the friction
TRUE_COULOMB = 0.7 * DEFAULT.values.coulomb_n_m
# the exhaust, not the inlet: in the lab set the spindle in series with the inlet leaves the
# inlet conductance weakly determined by one run at 100 % (it trades off with the spindle)
TRUE_OUTLET = 0.6 * DEFAULT.values.outlet_conductance_m3_per_s_pa


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Simulated recordings (with tacho noise): the default set, and a perturbed set's
    "measured" runs (dry friction x0.7, exhaust conductance x0.6)."""
    root = tmp_path_factory.mktemp("runs")
    perturbed = DEFAULT.with_values({"losses.coulomb_n_m": TRUE_COULOMB,
                                     "valve.outlet_conductance_m3_per_s_pa": TRUE_OUTLET}, name="perturbed")
    (root / "perturbed.toml").write_text(perturbed.to_toml())
    for args in (["p8a05sp100", "--out", "default"], ["p7a20", "--out", "default"],
                 ["p8a05sp100", "--out", "perturbed", "--params", "perturbed.toml"]):
        res = run_pamrig(["run", *args, "--seed", "3"], root)
        assert res.returncode == 0, res.stderr
    return root


def test_recovers_known_parameters_from_measured_runs(runs):
    out = runs / "fitted.toml"
    res = run_pamrig(["calibrate", "perturbed/p8a05sp100v1.h5", "--free",
                      "losses.coulomb_n_m,valve.outlet_conductance_m3_per_s_pa",
                      "--out", "fitted.toml", "--json", "-j", "2"], runs, timeout=240)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert set(doc) == {"parameters", "cost_before", "cost_after", "converged", "targets"}
    assert doc["converged"] is True and doc["cost_after"] < 0.01 * doc["cost_before"]
    p = doc["parameters"]
    assert p["losses.coulomb_n_m"] == pytest.approx(TRUE_COULOMB, rel=0.05)
    assert p["valve.outlet_conductance_m3_per_s_pa"] == pytest.approx(TRUE_OUTLET, rel=0.05)
    for t in doc["targets"]:
        assert set(t) == {"name", "key", "measured", "before", "after"}
        assert t["after"] == pytest.approx(t["measured"], rel=0.02), t
    # the written file: usable as --params, each fitted value says so, the rest keeps its source
    fitted = load_set(out)
    assert fitted.values.coulomb_n_m == pytest.approx(p["losses.coulomb_n_m"], rel=1e-12)
    for key in p:
        note = fitted.note(key)
        assert fitted.kind(key) == "fitted" and "p8a05sp100v1" in note and "converged" in note
        assert "final cost" in note and "UTC" in note
    assert fitted.note("geometry.crank_radius_m") == DEFAULT.note("geometry.crank_radius_m")
    assert "(converged)" in fitted.header.splitlines()[0]
    assert load_motor_parameters(out).outlet_conductance_m3_per_s_pa == pytest.approx(TRUE_OUTLET, rel=0.05)


def test_twin_figures_equal_analyze_and_compare_is_near_zero(runs):
    for path in ("default/p8a05sp100v1.h5", "default/p7a20v1.h5"):
        res = CliRunner().invoke(main, ["compare", str(runs / path), "--json"])
        assert res.exit_code == 0, res.output
        doc = json.loads(res.output)
        analysed = analyze_path(runs / path).metrics
        assert doc["name"] == path.split("/")[1][:-3]
        assert len(doc["figures"]) >= 3
        for fig in doc["figures"]:
            assert set(fig) == {"key", "measured", "simulated", "rel_error"}
            assert fig["measured"] == analysed[fig["key"]]
            assert fig["rel_error"] is not None and abs(fig["rel_error"]) < 0.01, fig
    # with another parameter set the twin differs: the comparison can fail
    res = CliRunner().invoke(main, ["compare", str(runs / "perturbed/p8a05sp100v1.h5"), "--json"])
    errors = {f["key"]: f["rel_error"] for f in json.loads(res.output)["figures"]}
    assert abs(errors["omega0_rpm"]) > 0.2 and abs(errors["runout_damping_ratio"]) > 0.05, errors


def _foreign_copy(src, dest, name, protocol, events=True, tacho=None):
    """A run file as another program might write it: the format's attributes, the tacho
    with its rate, the events or none, no parameters, no /sim group."""
    with h5py.File(src, "r") as a, h5py.File(dest, "w") as b:
        b.attrs.update({"format": FORMAT, "format_version": FORMAT_VERSION, "name": name,
                        "protocol": protocol, "rig": "motor", "backend": "other", "status": "complete"})
        ds = b.create_dataset("signals/tacho_v", data=a["signals/tacho_v"][...] if tacho is None else tacho)
        ds.attrs["sample_rate_hz"] = 47000.0
        ds.attrs["rpm_per_volt"] = 713.0
        ds.attrs["units"] = "V"
        if events:
            b.create_dataset("events", data=a["events"][...])


def test_compare_reads_a_file_pamrig_did_not_record_and_writes_the_page(runs, tmp_path):
    foreign = tmp_path / "p7a20v9.h5"
    _foreign_copy(runs / "default/p7a20v1.h5", foreign, "p7a20v9", "vibration")
    page = tmp_path / "cmp.html"
    res = CliRunner().invoke(main, ["compare", str(foreign), "-o", str(page), "--json"])
    assert res.exit_code == 0, res.output
    errors = {f["key"]: f["rel_error"] for f in json.loads(res.output.splitlines()[0])["figures"]}
    assert max(abs(e) for e in errors.values()) < 0.01
    assert page.read_text().count("<img") >= 2
    # without events: the trigger, start and switch-off are found in the signal, and said so
    for src, name, protocol in (("p7a20v1", "p7a20v8", "vibration"), ("p8a05sp100v1", "p8a05sp100v8", "running")):
        bare = tmp_path / f"{name}.h5"
        _foreign_copy(runs / f"default/{src}.h5", bare, name, protocol, events=False)
        res = CliRunner().invoke(main, ["compare", str(bare)])
        assert res.exit_code == 0, res.output
        assert "found in the signal" in res.output
        assert "omega0_rpm" in res.output if protocol == "running" else "frequency_hz" in res.output
    # a signal with nothing in it cannot be lined up: one line, exit 2
    flat = tmp_path / "p7a20v7.h5"
    _foreign_copy(runs / "default/p7a20v1.h5", flat, "p7a20v7", "vibration", events=False,
                  tacho=np.zeros(47000, dtype="<f4"))
    res = CliRunner().invoke(main, ["compare", str(flat)])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
    assert len(errors) == 1 and "no trigger" in errors[0]


def _table(tmp_path, text: str):
    p = tmp_path / "targets.csv"
    p.write_text(text)
    return p


BAD = [
    (["t.csv"], "p7a20,frequency_hz\n", "2 fields"),
    (["t.csv"], "p9a20,frequency_hz,14.6\n", "pressure 9"),
    (["t.csv"], "hello,frequency_hz,14.6\n", "not an experiment name"),
    (["t.csv"], "p7a20,omega0_rpm,500\n", "'omega0_rpm' is not a figure of a vibration test"),
    (["t.csv"], "p7a20,frequency_hz,fast\n", "'fast' is not a number"),
    (["t.csv"], "p7a20,frequency_hz,14.6,-1\n", "weight -1"),
    (["t.csv"], "# nothing\n", "no target lines"),
    (["t.csv", "--free", "losses.braid"], "p7a20,frequency_hz,14.6\n", "unknown key 'losses.braid'"),
    (["t.csv", "--free", "throttle.model"], "p7a20,frequency_hz,14.6\n", "no numeric bounds"),
    (["t.csv", "--params", "nonsense"], "p7a20,frequency_hz,14.6\n", "no parameter set 'nonsense'"),
    (["t.csv", "--out", "missing/x.toml"], "p7a20,frequency_hz,14.6\n", "does not exist"),
    (["t.txt"], "p7a20,frequency_hz,14.6\n", "a target is a run file"),
]


@pytest.mark.parametrize("args,table,says", BAD, ids=[b[2] for b in BAD])
def test_bad_targets_and_keys_exit_2_in_one_line_and_write_nothing(in_tmp, args, table, says):
    (in_tmp / args[0]).write_text(table)
    res = CliRunner().invoke(main, ["calibrate", *args])
    assert res.exit_code == 2, res.output
    errors = [ln for ln in res.output.splitlines() if ln.startswith("Error")]
    assert len(errors) == 1 and says in errors[0], res.output
    assert sorted(p.name for p in in_tmp.iterdir() if p.name != "xdg") == [args[0]]


def test_a_parameter_without_influence_is_reported_not_fitted(in_tmp):
    # the vibration test runs with the throttle fully open, where the spindle's exponent does nothing
    # (C_max at 100 % whatever the power); one damping figure cannot tell the viscous loss from the
    # Coulomb friction
    (in_tmp / "t.csv").write_text("p7a20,damping_ratio,0.09\np7a20,frequency_hz,19.0\n")
    res = CliRunner().invoke(main, ["calibrate", "t.csv", "-j", "1", "--free",
                                    "throttle.spindle_exponent,losses.viscous_n_m_s_per_rad,losses.coulomb_n_m"])
    assert res.exit_code in (0, 1), res.output
    assert "throttle.spindle_exponent: no influence" in res.output
    assert "losses.viscous_n_m_s_per_rad and losses.coulomb_n_m trade off" in res.output
    written = load_set(in_tmp / "calibrated.toml")
    assert written.values.spindle_exponent == DEFAULT.values.spindle_exponent
    assert written.kind("throttle.spindle_exponent") == DEFAULT.kind("throttle.spindle_exponent")


def test_recovery_from_a_table_and_a_fit_that_stops_early_says_so(tmp_path):
    setup = setup_from_name("p6a40")
    truth = DEFAULT.values.replace(viscous_n_m_s_per_rad=0.007)
    figs = twin_figures(setup, truth)
    table = _table(tmp_path, "name,key,value,weight\n" + "".join(
        f"p6a40v1,{k},{figs[k]!r},2\n" for k in ("damping_ratio", "frequency_hz")))
    targets = cal.read_targets([table])
    assert [t.weight for t in targets] == [2.0, 2.0]
    free = cal.free_specs(["losses.viscous_n_m_s_per_rad"], type(DEFAULT.values))
    good = cal.calibrate(targets, DEFAULT.values, free, cal.InProcess())
    assert good.converged and good.values["losses.viscous_n_m_s_per_rad"] == pytest.approx(0.007, rel=0.01)
    short = cal.calibrate(targets, DEFAULT.values, free, cal.InProcess(), max_evaluations=1)
    assert not short.converged
    ps = cal.calibrated_set(short, DEFAULT, tmp_path / "short.toml", "pamrig calibrate t.csv", "today")
    assert "(NOT CONVERGED)" in ps.header.splitlines()[0] and "NOT CONVERGED" in ps.note("losses.viscous_n_m_s_per_rad")


def test_the_default_free_list_is_declared_and_fittable():
    keys = cal.default_free(DEFAULT.values)
    assert "losses.viscous_n_m_s_per_rad" in keys and len(keys) >= 4
    assert all(s.fittable for s in specs(type(DEFAULT.values)) if s.dotted in keys)


def test_free_may_narrow_a_keys_bounds_for_the_fit(tmp_path):
    """``--free KEY=LOW..HIGH``: the fit stays within the narrower bounds (a log variable when
    they are positive) and the written value's note says so; bounds outside the declared ones,
    reversed, unreadable, or not holding the start are refused in one line."""
    cls = type(DEFAULT.values)
    (s,) = cal.free_specs(["geometry.crank_phase_error_deg=0.01..20"], cls)
    assert s.limits == (0.01, 20.0) and cal.Free.of(s, 3.0).log
    for bad in ("=5..30", "=5..3", "=a..3", "=3"):
        with pytest.raises(cal.CalibrationInput, match="geometry.crank_phase_error_deg"):
            cal.free_specs(["geometry.crank_phase_error_deg" + bad], cls)
    (s,) = cal.free_specs(["geometry.crank_phase_error_deg=5..10"], cls)
    with pytest.raises(cal.CalibrationInput, match="starts at"):
        cal.Free.of(s, 3.0)
    table = tmp_path / "t.csv"
    table.write_text("p6a40v1,frequency_hz,12.3\n")
    res = run_pamrig(["calibrate", str(table), "--free", "geometry.crank_phase_error_deg=5..10",
                      "--out", "x.toml"], tmp_path, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.toml").exists()
    assert "starts at" in res.stderr
    shipped = load_set("lab")
    assert shipped.note("geometry.crank_phase_error_deg").endswith("within the fit's bounds 0.01 .. 20")


def test_a_failed_run_is_no_target(tmp_path):
    """A run that did not do its experiment (here the motor does not start at 3 bar, 20 %) is
    refused as a target in one line naming why it failed, and nothing is written."""
    res = run_pamrig(["run", "p3a15sp20", "--seed", "1"], tmp_path)
    assert res.returncode == 1, res.stderr
    res = run_pamrig(["calibrate", "runs/p3a15sp20v1.h5", "--out", "x.toml"], tmp_path, timeout=60)
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1
    assert "the run failed (the motor did not start" in res.stderr and not (tmp_path / "x.toml").exists()


def test_an_existing_out_file_is_kept_unless_forced(tmp_path):
    """A fitted set is a result: a second calibration does not replace it without --force."""
    (tmp_path / "t.csv").write_text("p7a20,frequency_hz,14.6\n")
    (tmp_path / "fit.toml").write_text("# an earlier fit\n")
    res = run_pamrig(["calibrate", "t.csv", "--free", "inertia.attached_kg_m2", "-j", "1", "--out", "fit.toml"],
                     tmp_path, timeout=120)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "--out fit.toml: the file exists" in lines[0] and "--force" in lines[0], lines
    assert (tmp_path / "fit.toml").read_text() == "# an earlier fit\n"
    res = run_pamrig(["calibrate", "t.csv", "--free", "inertia.attached_kg_m2", "-j", "1", "--out", "fit.toml",
                      "--force"], tmp_path, timeout=240)
    assert res.returncode in (0, 1), res.stderr
    assert "fitted" in (tmp_path / "fit.toml").read_text()


# ---------------------------------------------------------------- the free list and the throttle model
def _other_value(spec, value: float) -> float:
    """A value within the declared bounds away from ``value`` (a perturbation motor.py must see)."""
    low, high = spec.limits
    mid = 0.5 * (low + high)
    return mid if abs(mid - value) > 1e-3 * (high - low) else low + 0.25 * (high - low)


def _sets_of_every_model():
    lab = DEFAULT.values
    return {"lab": lab, "prior": load_set("prior").values, "report": load_set("report").values,
            "needle": lab.replace(name="needle", model="needle")}


@pytest.mark.parametrize("name", ["lab", "prior", "report", "needle"])
def test_the_default_free_list_holds_only_keys_the_sets_throttle_model_reads(name):
    """Every key of the default list changes what the compiled model reads (motor.pack_parameters)
    for a throttled running test of that set; a throttle key is declared used by exactly the
    models whose packed vector it changes."""
    from sim_backend.motor import MotorSettings, pack_parameters

    p = _sets_of_every_model()[name]
    settings = MotorSettings("running", 7.0, 57.0, 15.0)
    base = pack_parameters(p, settings)
    keys = cal.default_free(p)
    for s in specs(type(p)):
        if not s.fittable or (s.dotted not in keys and s.section != "throttle"):
            continue
        read = not np.array_equal(pack_parameters(p.replace(**{s.key: _other_value(s, getattr(p, s.key))}),
                                                  settings), base)
        if s.dotted in keys:
            assert read, f"{s.dotted} is in the {name} set's default list but the model does not read it"
        if s.section == "throttle":
            assert (p.why_unused(s) is None) == read, s.dotted


def test_the_default_free_list_follows_the_throttle_model():
    sets = _sets_of_every_model()
    throttle = {n: {k for k in cal.default_free(p) if k.startswith("throttle.")} for n, p in sets.items()}
    assert throttle == {"lab": {"throttle.spindle_dead_opening", "throttle.needle_conductance_max_m3_per_s_pa"},
                        "prior": {"throttle.spindle_dead_opening", "throttle.needle_conductance_max_m3_per_s_pa"},
                        "report": set(),
                        "needle": {"throttle.needle_opening_scale", "throttle.needle_exponent"}}
    common = {"losses.viscous_n_m_s_per_rad", "losses.coulomb_n_m", "valve.inlet_conductance_m3_per_s_pa",
              "valve.outlet_conductance_m3_per_s_pa"}
    assert all(common <= set(cal.default_free(p)) for p in sets.values())


UNUSED = [
    ([], "throttle.needle_exponent", "the 'needle' throttle model only", "lab set's throttle.model is 'spindle'"),
    ([], "throttle.needle_opening_scale", "the 'needle' throttle model only", "'spindle'"),
    (["--params", "report"], "throttle.needle_conductance_max_m3_per_s_pa",
     "the 'needle' and 'spindle' throttle models only", "report set's throttle.model is 'factor'"),
    (["--params", "report"], "throttle.spindle_dead_opening", "the 'spindle' throttle model only", "'factor'"),
]


@pytest.mark.parametrize("params,key,users,model", UNUSED, ids=[f"{u[1]}-{u[3][-9:]}" for u in UNUSED])
def test_a_free_key_the_sets_throttle_model_does_not_use_is_refused_in_one_line(tmp_path, params, key, users,
                                                                                model):
    (tmp_path / "t.csv").write_text("p8a05sp57v1,omega0_rpm,819,2\np8a05sp100,omega0_rpm,548\n")
    res = run_pamrig(["calibrate", "t.csv", *params, "--free", f"losses.coulomb_n_m,{key}", "--out", "rd.toml",
                      "-j", "1"], tmp_path, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and key in lines[0] and users in lines[0] and model in lines[0], res.stderr
    assert res.stdout == "" and sorted(p.name for p in tmp_path.iterdir() if p.name != "xdg") == ["t.csv"]


@pytest.mark.parametrize("out", ["out.csv", "out.toml.bak", "out"])
def test_an_out_that_is_not_a_toml_file_is_refused_in_one_line(tmp_path, out):
    (tmp_path / "t.csv").write_text("p7a20,frequency_hz,14.6\n")
    res = run_pamrig(["calibrate", "t.csv", "--out", out, "-j", "1"], tmp_path, timeout=60)
    assert res.returncode == 2, res.stderr
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and f"--out {out}" in lines[0] and ".toml" in lines[0], res.stderr
    assert sorted(p.name for p in tmp_path.iterdir() if p.name != "xdg") == ["t.csv"]
