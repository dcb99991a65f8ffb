"""Campaigns: a grid of named experiments, run in parallel on the simulated rig.

``expand("p{5..8}a05sp{43,57}")`` gives the names and :func:`plan` the ones without a
run file yet; :mod:`pamrig.cluster` runs them on long-lived workers (a local process
pool or Dask), :func:`sequential` one after another on real hardware.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Callable
from pathlib import Path

from .names import NameError_, existing_versions, parse

_GROUP = re.compile(r"\{([^{}]*)\}")
_RANGE = re.compile(r"^(-?\d+)\.\.(-?\d+)(?:\.\.(\d+))?$")
MAX_RUNS = 1000


class PatternError(ValueError):
    """A pattern that cannot be expanded; the message says why."""


def _alternatives(body: str, pattern: str) -> list[str]:
    m = _RANGE.match(body)
    if m:
        a, b = int(m[1]), int(m[2])
        step = int(m[3]) if m[3] else 1
        if step <= 0:
            raise PatternError(f"{pattern}: the step of {{{body}}} must be positive")
        width = len(m[1]) if m[1].startswith("0") and len(m[1]) > 1 else 0
        values = range(a, b + 1, step) if a <= b else range(a, b - 1, -step)
        return [str(v).zfill(width) for v in values]
    items = body.split(",")
    if len(items) < 2 or any(i == "" for i in items):
        raise PatternError(f"{pattern}: {{{body}}} must be a range a..b or a list x,y")
    return items


def expand(pattern: str) -> list[str]:
    """Brace expansion as in the shell: ``{a..b}``, ``{a..b..step}``, ``{x,y,z}``."""
    parts = _GROUP.split(pattern)
    if "{" in "".join(parts[0::2]) or "}" in "".join(parts[0::2]):
        raise PatternError(f"{pattern}: unbalanced or nested braces")
    choices = [[p] if i % 2 == 0 else _alternatives(p, pattern) for i, p in enumerate(parts)]
    names = ["".join(c) for c in itertools.product(*choices)]
    if len(names) > MAX_RUNS:
        raise PatternError(f"{pattern}: {len(names)} runs; at most {MAX_RUNS} in one sweep")
    return names


def plan(patterns: list[str], out_dir: Path) -> tuple[list[str], list[str]]:
    """The names to run and those skipped because a run file exists (any version)."""
    names: list[str] = []
    for p in patterns:
        for n in expand(p):
            try:
                parsed = parse(n)
            except NameError_ as exc:
                raise PatternError(str(exc)) from None
            if parsed.suffix:
                raise PatternError(f"{n}: suffixes name parts of a recording; a sweep records whole runs")
            if n not in names:
                names.append(n)
    todo: list[str] = []
    skipped: list[str] = []
    for n in names:
        parsed = parse(n)
        exists = (out_dir / f"{n}.h5").exists() if parsed.version else bool(existing_versions(out_dir, parsed.base))
        (skipped if exists else todo).append(n)
    return todo, skipped


def sequential(names: list[str], run_one: Callable[[str], int],
               progress: Callable[[int, int, str, int], None]) -> list[tuple[str, int, str]]:
    """Run one after another in this process (real hardware: the operator is prompted)."""
    failed = []
    for k, n in enumerate(names, 1):
        code = run_one(n)
        if code != 0:
            failed.append((n, code, ""))
        progress(k, len(names), n, code)
        if code == 130:
            break
    return failed

