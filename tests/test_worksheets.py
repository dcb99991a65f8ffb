"""Every command of the lab worksheets runs, and every figure they state is what pamrig gives."""

import glob
import re
import shlex
from pathlib import Path

import pytest
from click.testing import CliRunner

from pamrig.analyze import analyze_path
from pamrig.cli import main

LABS = Path(__file__).resolve().parents[1] / "docs" / "labs"
SHEETS = sorted(LABS.glob("0*.md"))
CHECK = re.compile(r"<!-- check: (\S+) (\S+) (\S+) -->")
OUTPUT = re.compile(r"<!-- output: (.+?) -->")
EXIT = re.compile(r"#\s*exit (\d+)")


def commands(text: str) -> list[str]:
    cmds = []
    for block in re.findall(r"```console\n(.*?)```", text, re.S):
        cmds += [line[2:].strip() for line in block.splitlines() if line.startswith("$ ")]
    return cmds


def visible(text: str) -> str:
    return re.sub(r"<!--.*?-->", "", text, flags=re.S)


def test_there_are_four_worksheets_with_commands_and_checks():
    assert len(SHEETS) == 4
    for sheet in SHEETS:
        text = sheet.read_text()
        assert commands(text), sheet.name
        assert CHECK.findall(text), sheet.name
        for heading in ("## Goal", "## Background", "## Commands", "## Compute by hand", "## Questions",
                        "## Sample answers"):
            assert heading in text, f"{sheet.name}: {heading}"


@pytest.mark.parametrize("sheet", SHEETS, ids=[s.stem for s in SHEETS])
def test_worksheet(sheet, in_tmp):
    text = sheet.read_text()
    output = []
    for cmd in commands(text):
        args = shlex.split(cmd, comments=True)
        assert args[0] == "pamrig", cmd
        expanded = []
        for a in args[1:]:
            expanded += sorted(glob.glob(a)) if "*" in a else [a]
        res = CliRunner().invoke(main, expanded)
        exit_code = EXIT.search(cmd)   # a command the sheet says fails: "# exit 1: ..."
        assert res.exit_code == (int(exit_code[1]) if exit_code else 0), f"{cmd}\n{res.output}"
        output.append(res.output)
    out = "\n".join(output)
    for strings in OUTPUT.findall(text):
        for s in strings.split():
            assert s in out, f"{sheet.name}: {s!r} is not in the commands' output"
    shown = visible(text)
    cache = {}
    for path, key, stated in CHECK.findall(text):
        if path not in cache:
            cache[path] = analyze_path(in_tmp / path).metrics
        actual = cache[path][key]
        if stated == "null":
            assert actual is None, f"{sheet.name}: {path} {key} = {actual}, the sheet says n/a"
            continue
        assert stated in shown, f"{sheet.name}: {stated} is checked but not shown"
        assert actual is not None, f"{sheet.name}: {path} {key} not found"
        decimals = len(stated.split(".")[1]) if "." in stated else 0
        # the sheet shows the figure rounded (its runs are seeded): within half a unit of its last digit
        assert abs(actual - float(stated)) <= 0.5 * 10 ** -decimals * (1 + 1e-9), \
            f"{sheet.name}: {path} {key} = {actual}, sheet says {stated}"
