"""Campaigns: a grid of named experiments, run in parallel on the simulated rig.

``expand("p{5..8}a05sp{43,57}")`` gives the names; :func:`run_sweep` runs the ones
without a run file yet, each in its own ``pamrig run`` process (so a crash or a
Ctrl-C in one run leaves the others and their files alone), then writes the
campaign report.
"""

from __future__ import annotations

import itertools
import re
import subprocess
import sys
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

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
    """The names to run and those done (:func:`pamrig.resume.plan_runs`; by default a run
    is done when a file of it is complete with the default seed and durations)."""
    names = names_of(patterns)
    result = plan_runs(names, out_dir, wanted_of or default_wanted, redo)
    return result.todo, result.done + list(result.kept)


def default_wanted(name: str) -> Wanted:
    from .runner import build_experiment
    return Wanted(seed=None, durations=build_experiment(parse(name), {}).durations())


def campaign_wanted(cfg, backend: str, seed: int | None, parameters: str | None, durations: dict):
    """``(wanted_of, durations_of)``: how the campaign asks each run to be made, and the
    phase durations given that apply to that run's protocol (the others are not passed)."""
    from .runner import UsageProblem, build_experiment
    sha = None
    if backend == "sim":
        from sim_backend.params import ParameterError, load_set

        from .provenance import parameter_set
        try:
            values = load_set(parameters or cfg.sim_parameters, "motor").values
        except ParameterError as exc:
            raise PatternError(f"--params: {exc}") from None
        sha = (parameter_set({"parameters": values.as_dict()}) or {}).get("sha256")

    def durations_of(name: str) -> dict:
        own = build_experiment(parse(name), {}).durations()
        return {k: v for k, v in durations.items() if k in own}

    def wanted_of(name: str) -> Wanted:
        parsed = parse(name)
        try:
            exp = build_experiment(parsed, durations_of(name))
        except UsageProblem as exc:
            raise PatternError(str(exc)) from None
        return Wanted(seed=seed if seed is not None else cfg.sim_seed, durations=exp.durations(),
                      parameter_set_sha256=sha if parsed.rig == "motor" else None)
    return wanted_of, durations_of


#: what a run file holds per second of recording on the simulated rig (the tacho and the
#: plant's states, measured on a p7a15sp86 run) [bytes]; on hardware, the tacho alone
BYTES_PER_S_SIM, BYTES_PER_S_HW = 1.1e6, 0.2e6
#: simulated seconds per second of wall-clock time of one run on one core (measured, rounded down)
SIM_SPEED = 1.5


def estimate(names: list[str], durations: dict, backend: str, jobs: int) -> tuple[float, float]:
    """About how many bytes and seconds a campaign takes (for the question before a large one)."""
    from .runner import build_experiment
    total_s = 0.0
    for n in names:
        d = build_experiment(parse(n), {}).durations()
        d.update({k: v for k, v in durations.items() if k in d})
        if "steady_s" in d:
            total_s += d["rest_s"] + 2.0 + d["steady_s"] + d["runout_s"]   # about 2 s to the steady state
        elif "ringdown_s" in d:
            total_s += d["pre_trigger_s"] + d["ringdown_s"]
        else:
            total_s += sum(v for v in d.values() if isinstance(v, (int, float)))
    if backend == "sim":
        return total_s * BYTES_PER_S_SIM, total_s / SIM_SPEED / max(1, jobs)
    return total_s * BYTES_PER_S_HW, total_s + 60.0 * len(names)   # plus the operator's settings


#: set in a sweep's runs: end the run (safe state, file kept) when the sweep dies
DIE_WITH_PARENT = "PAMRIG_DIE_WITH_PARENT"


def die_with_parent() -> None:
    """In a run started by a sweep: a SIGTERM when the sweep process dies (even by kill -9),
    so a run never goes on alone after its campaign is gone (Linux; elsewhere nothing)."""
    import ctypes
    import os
    import signal
    expected = os.environ.get(DIE_WITH_PARENT, "")
    if not expected.isdigit() or not sys.platform.startswith("linux"):
        return
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, int(signal.SIGTERM), 0, 0, 0)   # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    if os.getppid() != int(expected):   # the sweep died before the call
        os.kill(os.getpid(), signal.SIGTERM)


def run_sweep(names: list[str], out_dir: Path, jobs: int, extra_args,
              progress: Callable[[int, int, str, int], None]) -> list[tuple[str, int, str]]:
    """Run ``pamrig run NAME --out OUT_DIR EXTRA...`` for each name, ``jobs`` at a time
    (``extra_args``: a list, or a function of the name giving one)."""
    failed: list[tuple[str, int, str]] = []
    total = len(names)
    done = 0

    import os
    env = dict(os.environ, **{DIE_WITH_PARENT: str(os.getpid())})

    def one(name: str) -> tuple[str, int, str]:
        extra = extra_args(name) if callable(extra_args) else extra_args
        cmd = [sys.executable, "-m", "pamrig", "run", name, "--out", str(out_dir), *extra]
        res = subprocess.run(cmd, capture_output=True, text=True, env=env, stdin=subprocess.DEVNULL)
        last = (res.stderr.strip().splitlines() or [""])[-1] if res.returncode else ""
        return name, res.returncode, last

    with ThreadPoolExecutor(max_workers=max(1, jobs)) as pool:
        futures = [pool.submit(one, n) for n in names]
        try:
            for fut in as_completed(futures):
                name, code, message = fut.result()
                done += 1
                if code != 0:
                    failed.append((name, code, message))
                progress(done, total, name, code)
        except KeyboardInterrupt:
            for f in futures:
                f.cancel()
            raise
    return failed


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

