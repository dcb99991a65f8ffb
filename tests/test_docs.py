"""What the docs show must work: the wiring guide's pamrig.toml loads and validates."""

import re
import sys
from pathlib import Path

from pamrig.config import config_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def test_wiring_guide_config_loads():
    text = (DOCS / "wiring.md").read_text()
    cfg = config_from_dict(tomllib.loads(re.search(r"```toml\n(.*?)```", text, re.S)[1]), "wiring.md")
    assert cfg.backend == "daqmx"
    assert cfg.wiring["motor"].channels["tacho"].terminal == "diff"
    assert set(cfg.wiring["arm"].channels) == {"angle", "p1", "p2", "SV_i1", "SV_o1", "SV_i2", "SV_o2"}


def test_readme_shows_the_two_commands():
    readme = (DOCS.parent / "README.md").read_text()
    first_screen = "\n".join(readme.splitlines()[:25])
    assert "pip install . && pamrig run p7a15sp86" in first_screen
    assert 'pip install ".[test]" && python -m pytest' in first_screen


def test_cli_docs_hold_the_kinds_tables_as_generated():
    from pamrig.kinds.docs import builtin_tables, current

    assert current((DOCS / "cli.md").read_text()) == builtin_tables(), \
        "docs/cli.md is out of date: run python -m pamrig.kinds.docs --write"


def test_no_file_holds_a_merge_conflict():
    """Docs and code are read as they are: a conflict left in one shows two versions of it."""
    marker = re.compile(r"^(<{7}|={7}|>{7})( |$)", re.M)
    texts = [p for d in ("docs", "pamrig", "sim_backend", "drivers", "experiments", "tests", "benchmarks")
             for p in (ROOT / d).rglob("*") if p.suffix in {".md", ".py", ".toml", ".csv", ".html", ".js", ".txt"}]
    texts += [ROOT / "README.md", ROOT / "pyproject.toml"]
    assert len(texts) > 50
    conflicted = [str(p.relative_to(ROOT)) for p in texts if marker.search(p.read_text(errors="replace"))]
    assert not conflicted


# ---------------------------------------------------------------- docs/file-format.md against the code
def _file_format_section(start: str, end: str) -> str:
    text = (DOCS / "file-format.md").read_text()
    return text[text.index(start):text.index(end, text.index(start))]


def test_file_format_names_every_protocol_and_rig():
    from drivers.rigs import RIGS
    from pamrig.kinds import kinds

    rows = {line.split("|")[1].strip(): line for line in (DOCS / "file-format.md").read_text().splitlines()
            if line.startswith("| `")}
    for kind in kinds():
        assert f'`"{kind.name}"`' in rows["`protocol`"], kind.name
    for rig in RIGS:
        assert f'`"{rig}"`' in rows["`rig`"], rig


def test_file_format_lists_every_event_kind_and_phase_the_protocols_record():
    code = "".join(p.read_text() for p in [*sorted((ROOT / "experiments").glob("*.py")), ROOT / "pamrig" / "runner.py"])
    kinds = set(re.findall(r'\bevent\("(\w+)"', code)) | set(re.findall(r', kind="(\w+)"', code))
    phases = set(re.findall(r'\benter\("([\w-]+)"', code))
    phases |= {p for pair in re.findall(r'\benter\("([\w-]+)" if [^)]* else "([\w-]+)"\)', code) for p in pair}
    assert {"valve", "target", "control", "phase"} <= kinds and {"settle", "step", "track", "hold"} <= phases
    listed = set(re.findall(r"`([\w-]+)`", _file_format_section("Event kinds:", "Readers accept")))
    assert kinds - listed == set() and phases - listed == set()


def test_file_format_lists_every_signal_the_rigs_record():
    from drivers.rigs import RIGS

    table = _file_format_section("## Datasets", "Event kinds:")
    for rig, facts in RIGS.items():
        named = getattr(facts, "SIGNAL_NAMES", {})
        for role, ch in facts.DEFAULT_CHANNELS.items():
            if ch["kind"] in ("ai", "ci"):
                name = named.get(role, f"{role}_{ch.get('units', 'V').lower()}")
                assert f"`/signals/{name}`" in table, (rig, name)
        for name in named.values():
            assert f"`/signals/{name}`" in table, (rig, name)


def _keys(text: str) -> set[str]:
    return set(re.findall(r"`([a-z]+\.[a-z0-9_]+)`", text))


def test_cli_docs_give_calibrates_default_free_list_per_throttle_model():
    from pamrig.calibrate import default_free
    from sim_backend.params import load_set

    text = (DOCS / "cli.md").read_text()
    part = text[text.index("`--free` lists the parameters"):text.index("A key the starting set's throttle model")]
    common = _keys(part.split("\n- ")[0]) - {"throttle.model"}
    bullets = {line.split()[2]: _keys(line) for line in part.replace("\n  ", " ").splitlines()
               if line.startswith("- the ")}
    lab = load_set("lab").values
    assert set(bullets) == {"spindle", "needle", "factor"}
    for model, keys in bullets.items():
        assert common | keys == set(default_free(lab.replace(model=model))), model


def test_model_docs_give_the_throttle_the_default_set_uses_and_the_needles_exponent_as_a_parameter():
    from sim_backend.params import load_set

    text = (DOCS / "model.md").read_text()
    bullet = text[text.index("- Inlet path:"):].split("\n- ")[0]
    bullet = " ".join(bullet.split())
    default_sentence = next(s for s in bullet.split(". ") if "default" in s)
    assert f"the {load_set('default').values.model} model" in default_sentence, default_sentence
    assert "`throttle.needle_exponent`" in bullet and "`throttle.needle_opening_scale`" in bullet
    assert not re.search(r"\(o/[0-9.]+\)\^[0-9]", bullet), "the needle's scale and exponent are a set's parameters"
