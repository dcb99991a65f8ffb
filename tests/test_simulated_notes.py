"""``pamrig run`` on the simulated rig says, after the run's figures, what its model is known to
get wrong in them (docs/model.md "What the model leaves out"): the crank motor's speed against the
pre-shift, at any half-disc setting but the lab's a05."""

import html

import pytest

from pamrig.kinds import kind_of
from pamrig.runner import prepare_name
from tests.conftest import run_pamrig

NOTE = ("the simulated rig runs faster with every step of pre-shift up to a25, the real rig is fastest near a05: "
        "speeds away from a05 are the model's, not the real rig's (docs/model.md)")


def _notes(name: str, rig: str = "motor") -> list[str]:
    parsed = prepare_name(name)
    kind = kind_of(parsed)
    return kind.simulated_notes(kind.values(parsed, {}), rig)


@pytest.mark.parametrize("name,noted", [("p7a15sp86", True), ("p8a0sp57", True), ("p8a25sp100", True),
                                        ("p8a05sp57", False), ("p5a05sp100v3", False)])
def test_the_running_test_notes_the_pre_shift_away_from_a05(name, noted):
    notes = _notes(name)
    assert bool(notes) == noted, notes
    assert all(len(n.splitlines()) == 1 and "docs/model.md" in n for n in notes)


def test_no_note_where_the_model_is_not_known_to_part_from_a_rig():
    assert _notes("p7a15sp86", rig="motor-2v") == []   # no real two-valve motor to part from
    assert _notes("p8a40") == []                         # a vibration test


@pytest.mark.timeout(180)
def test_pamrig_run_says_the_note_once_after_the_figures(tmp_path):
    short = ["--seed", "1", "--steady-s", "0.5", "--runout-s", "0.5", "--out", "runs"]
    noted = run_pamrig(["run", "p8a1sp57", *short], tmp_path)
    assert noted.returncode == 0, noted.stderr
    assert noted.stdout.splitlines()[1].startswith("omega0 ")   # the figures it qualifies
    assert [ln for ln in noted.stderr.splitlines() if NOTE in ln] == [f"note: {NOTE}"]
    assert noted.stderr.splitlines()[-1] == f"note: {NOTE}"      # after the run's own lines
    plain = run_pamrig(["run", "p8a05sp57", *short], tmp_path)
    assert plain.returncode == 0, plain.stderr
    assert NOTE not in plain.stderr
    for name, noted in (("p8a1sp57v1", True), ("p8a05sp57v1", False)):   # the run's page says it too
        page = run_pamrig(["report", f"runs/{name}.h5", "-o", f"{name}.html"], tmp_path)
        assert page.returncode == 0, page.stderr
        assert (f"<b>Note:</b> {html.escape(NOTE)}" in (tmp_path / f"{name}.html").read_text()) == noted
    failed = run_pamrig(["run", "p8a1sp57", "--max-accel-s", "0.1", *short], tmp_path)
    assert failed.returncode == 1 and "no steady state within 0.1 s" in failed.stderr, failed.stderr
    assert NOTE not in failed.stderr                              # no figures, nothing to qualify


@pytest.mark.timeout(180)
def test_a_simulated_sweep_says_each_note_once_naming_its_runs(tmp_path):
    """Its runs go to workers, which print nothing of their own: the sweep says the note for them."""
    res = run_pamrig(["sweep", "p8a{05,1,15}sp57", "--seed", "1", "--steady-s", "0.3", "--runout-s", "0.3",
                      "--no-report", "--out", "c"], tmp_path)
    assert res.returncode == 0, res.stderr
    assert [ln for ln in res.stderr.splitlines() if NOTE in ln] == [f"note: p8a1sp57, p8a15sp57: {NOTE}"]
