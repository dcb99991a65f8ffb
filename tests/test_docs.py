"""What the docs show must work: the wiring guide's pamrig.toml loads and validates."""

import re
import sys
from pathlib import Path

from pamrig.config import config_from_dict

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

DOCS = Path(__file__).resolve().parents[1] / "docs"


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
