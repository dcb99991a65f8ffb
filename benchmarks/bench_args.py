"""What the benchmark scripts share on their command line: a bad value is one line, not a traceback.

Each script runs from the tree's root as ``python benchmarks/NAME.py``, so this module is found
beside it.
"""

from __future__ import annotations

import argparse
import math
import sys


class Parser(argparse.ArgumentParser):
    """argparse's parser, but a bad option is one line (``NAME: what is wrong``), as pamrig says it."""

    def error(self, message: str):
        self.exit(2, f"{self.prog}: {message}\n")


def _number(kind, text: str, *, low: float, what: str):
    try:
        value = kind(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if not (math.isfinite(value) and value >= low):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}")
    return value


def count(text: str) -> int:
    """argparse type: a whole number, 1 or more (repeats, jobs)."""
    return _number(int, text, low=1, what="a whole number of 1 or more")


def positive(text: str) -> float:
    """argparse type: a finite number above 0 (seconds, minutes)."""
    value = _number(float, text, low=0.0, what="a number above 0")
    if value == 0:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number above 0")
    return value


def motor_parameters(name: str, prog: str):
    """The motor's parameter set ``name`` (a shipped set or a .toml path), or exit 2 with pamrig's one line."""
    from sim_backend.params import ParameterError, load_motor_parameters

    try:
        return load_motor_parameters(name)
    except ParameterError as exc:
        print(f"{prog}: {exc}", file=sys.stderr)
        raise SystemExit(2) from None


def counts(text: str) -> list[int]:
    """argparse type: whole numbers of 1 or more, separated by commas (``2,1``)."""
    try:
        return [count(part.strip()) for part in text.split(",")]
    except argparse.ArgumentTypeError:
        raise argparse.ArgumentTypeError(f"{text!r} is not whole numbers of 1 or more, separated by commas") from None
