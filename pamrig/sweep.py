"""Campaigns: a grid of named experiments, run in parallel on the simulated rig.

``expand("p{5..8}a05sp{43,57}")`` gives the names and :func:`plan` the ones not done
yet (:mod:`pamrig.resume`); :mod:`pamrig.cluster` runs them on long-lived workers (a local process
pool or Dask), :func:`sequential` one after another on real hardware.
"""

from __future__ import annotations

import dataclasses

import itertools
import re
from collections.abc import Callable
from pathlib import Path

from drivers.rigs import MOTOR_RIGS

from .kinds import kind_of
from .names import NameError_, parse
from .resume import REDO_CHOICES, Wanted, plan_runs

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


def names_of(patterns: list[str]) -> list[str]:
    """The names of a campaign, each checked, in order, without repeats."""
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
    return names


def plan(patterns: list[str], out_dir: Path, wanted_of=None, redo=REDO_CHOICES) -> tuple[list[str], list[str]]:
    """The names to run and those not to (:func:`pamrig.resume.plan_runs`; by default a run
    is done when a file of it is complete, made with the default seed and options)."""
    result = plan_runs(names_of(patterns), out_dir, wanted_of or default_wanted, redo)
    return result.todo, result.done + list(result.kept)


def taken_options(name: str, given: dict) -> dict:
    """The options of ``given`` that run ``name`` takes: those its kind declares (a campaign
    of several kinds gives each run its own)."""
    own = {p.name for p in kind_of(parse(name)).options if p.option}
    return {k: v for k, v in given.items() if k in own}


def _options_of(name: str, given: dict, cfg=None) -> tuple[dict, dict]:
    """``(the given options this run's kind takes, every option value of the run)``, checked
    on the rig ``cfg`` mounts for it (without ``cfg``, the kind's own)."""
    from .runner import build_experiment
    rig = cfg.rig_for(kind_of(parse(name)).runs_on) if cfg is not None else None
    kind, _, _ = build_experiment(parse(name), {}, rig)
    own = {p.name for p in kind.options if p.option}
    applicable = taken_options(name, given)
    _, values, _ = build_experiment(parse(name), applicable, rig)
    return applicable, {k: values[k] for k in own if not isinstance(values.get(k), Path)}


def default_wanted(name: str) -> Wanted:
    return Wanted(seed=None, durations=_options_of(name, {})[1])


def campaign_wanted(cfg, backend: str, seed: int | None, parameters: str | None, given: dict):
    """How the campaign asks each run to be made (``name -> Wanted``): the seed, every
    option value (those given that apply to the run's kind, else the defaults) and, on
    the simulated motor (either variant), the SHA-256 of the parameter set."""
    from .runner import UsageProblem
    sha = None
    if backend == "sim":
        from sim_backend.params import ParameterError, load_set

        from .provenance import parameter_set
        try:
            values = load_set(parameters or cfg.sim_parameters, "motor").values
        except ParameterError as exc:
            raise PatternError(f"--params: {exc}") from None
        assert dataclasses.is_dataclass(values) and not isinstance(values, type)
        sha = (parameter_set({"parameters": dataclasses.asdict(values)}) or {}).get("sha256")

    def wanted_of(name: str) -> Wanted:
        try:
            _, options = _options_of(name, given, cfg)
        except UsageProblem as exc:
            raise PatternError(str(exc)) from None
        return Wanted(seed=seed if seed is not None else cfg.sim_seed, durations=options,
                      parameter_set_sha256=sha if kind_of(parse(name)).rig in MOTOR_RIGS else None)
    return wanted_of


#: what a run file holds per second of recording on the simulated rig (the tacho and the
#: plant's states; a p7a15sp86 run: 6.8 MB for 6.2 s) [bytes]; on hardware, the tacho alone
BYTES_PER_S_SIM, BYTES_PER_S_HW = 1.1e6, 0.2e6
#: simulated seconds per second of wall-clock time of one run on one core (measured, rounded down)
SIM_SPEED = 1.5
#: about how long a running test takes to reach its steady state [s]
ACCELERATION_S = 2.0


def estimate(names: list[str], given: dict, backend: str, jobs: int) -> tuple[float, float]:
    """About how many bytes and seconds a campaign takes (for the question before a large one)."""
    total_s = 0.0
    for n in names:
        _, d = _options_of(n, given)
        total_s += sum(v for k, v in d.items() if k.endswith("_s") and k not in ("max_accel_s", "wait_s")
                       and isinstance(v, (int, float)))
        total_s += ACCELERATION_S if "steady_s" in d else 0.0
    if backend == "sim":
        return total_s * BYTES_PER_S_SIM, total_s / SIM_SPEED / max(1, jobs)
    return total_s * BYTES_PER_S_HW, total_s + 60.0 * len(names)   # plus the operator's settings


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

