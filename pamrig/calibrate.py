"""System identification of the simulated motor: ``pamrig calibrate``.

Targets are figures: from run files (their figures as ``pamrig analyze`` computes
them, :data:`RUN_TARGET_KEYS`) and from tables in CSV ``name,key,value[,weight]``
(the form the lab's tables come in). Each distinct experiment is simulated once per
parameter vector by the twin (:mod:`pamrig.twin`), its figures computed by the same
code as ``pamrig analyze``'s.

The fit is :func:`scipy.optimize.least_squares` (trust-region reflective, within
the declared bounds) on the weighted relative errors ``sqrt(w) (sim - meas) / |meas|``
with a robust loss (soft L1 with a scale of 10 %, so one figure the model cannot
reach does not drag the others). A parameter is varied as ``ln(value)`` when its
bounds are positive (a relative step; a lower bound of 0 becomes 1e-4 times the
start), linearly otherwise. The Jacobian is forward differences with a 5 %
step, its simulations run ``jobs`` at a time on an executor (long-lived local
worker processes or Dask workers, :mod:`pamrig.executors`; any object with
``submit(fn, arg)`` returning futures, or with ``map(fn, iterable)``, will do). Before the fit a free parameter with no influence
on the targets is reported and kept at its value; after it, pairs that trade off
(correlation of the estimates above 0.95, from ``(J^T J)^-1``) are reported.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .inputs import input_problem
from .twin import FIGURE_KEYS, Setup, SetupError, setup_from_name, setup_from_run, twin_figures

if TYPE_CHECKING:
    from sim_backend.params import Spec, _Parameters

#: figures of a run file used as targets (cycles to 500 rpm is an integer, with no gradient;
#: theta and lambda repeat D and the ripple)
RUN_TARGET_KEYS = {
    "vibration": ("damping_ratio", "frequency_hz"),
    "running": ("omega0_rpm", "ripple_rpm", "speed_rpm_at_0p16s", "first_switch_s", "half_turn_s",
                "runout_damping_ratio", "runout_frequency_hz"),
    # the speed it holds and how closely are the controller's doing (and the settling time
    # steps with its blocks): the model shows in the ripple at the set speed and the run-out
    "speed": ("ripple_rpm", "runout_damping_ratio", "runout_frequency_hz"),
}
#: robust loss of the fit and its scale (relative error)
LOSS, F_SCALE = "soft_l1", 0.1
#: relative error counted for a figure the twin cannot compute (e.g. no ring-down to measure)
MISSING_ERROR = 1.0
#: forward-difference step of the Jacobian in the fit's variables (5 % of the value): figures found from
#: peaks (a ring-down with dry friction) change in small jumps with the parameters, which a
#: smaller step would take for the slope
JAC_STEP = 0.05
#: a free parameter whose Jacobian column is below this (relative errors per e-fold change) has no influence
NO_INFLUENCE = 5e-3
#: estimates whose correlation exceeds this trade off against each other
TRADE_OFF = 0.95
MAX_EVALUATIONS = 60
FTOL, XTOL = 1e-4, 1e-3


class CalibrationInput(ValueError):
    """Bad targets or keys: one line, exit 2, nothing written."""


@dataclass(frozen=True)
class Target:
    name: str          # as given (p7a20v3, or the run file's name)
    key: str
    measured: float
    weight: float
    setup: Setup
    source: str        # the table or run file it came from

    @property
    def label(self) -> str:
        return f"{self.name} {self.key}"


# ---------------------------------------------------------------- targets
def read_targets(paths: list[str | Path]) -> list[Target]:
    """Every target of the given run files and tables, or one line saying what is wrong."""
    targets: list[Target] = []
    for p in map(Path, paths):
        if p.suffix.lower() == ".csv":
            targets += _table_targets(p)
        elif p.suffix.lower() in (".h5", ".hdf5"):
            targets += _run_targets(p)
        else:
            raise CalibrationInput(f"{p}: a target is a run file (.h5) or a table (.csv: name,key,value[,weight])")
    if not targets:
        raise CalibrationInput("no targets: give run files or tables with at least one figure")
    return targets


def _number(text: str, what: str, where: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise CalibrationInput(f"{where}: {what} {text!r} is not a number") from None
    if not math.isfinite(v):
        raise CalibrationInput(f"{where}: {what} {text!r} is not finite")
    return v


def _table_targets(path: Path) -> list[Target]:
    why = input_problem(path)
    if why is not None:
        raise CalibrationInput(f"{path}: {why}")
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise CalibrationInput(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise CalibrationInput(f"{path}: not a text table (name,key,value[,weight])") from None
    out = []
    setups: dict[str, Setup] = {}
    for lineno, row in enumerate(csv.reader(text.splitlines()), start=1):
        where = f"{path}:{lineno}"
        cells = [c.strip() for c in row]
        if not cells or not any(cells) or cells[0].startswith("#"):
            continue
        if [c.lower() for c in cells[:2]] == ["name", "key"]:
            continue  # a header row
        if len(cells) not in (3, 4):
            raise CalibrationInput(f"{where}: {len(cells)} fields; a target line is name,key,value[,weight] "
                                   f"(e.g. p7a20,frequency_hz,14.6)")
        name, key = cells[0], cells[1]
        if name not in setups:
            try:
                setups[name] = setup_from_name(name)
            except SetupError as exc:
                raise CalibrationInput(f"{where}: {exc}") from None
        setup = setups[name]
        if key not in FIGURE_KEYS[setup.protocol]:
            raise CalibrationInput(f"{where}: {key!r} is not a figure of a {setup.protocol} test; pamrig analyze "
                                   f"gives: {', '.join(FIGURE_KEYS[setup.protocol])}")
        value = _number(cells[2], "value", where)
        if value == 0:
            raise CalibrationInput(f"{where}: value 0; the fit uses relative errors, so a target must not be 0")
        weight = _number(cells[3], "weight", where) if len(cells) == 4 and cells[3] else 1.0
        if weight <= 0:
            raise CalibrationInput(f"{where}: weight {cells[3]}; allowed: above 0")
        out.append(Target(name, key, value, weight, setup, path.name))
    if not out:
        raise CalibrationInput(f"{path}: no target lines (name,key,value[,weight])")
    return out


def _run_targets(path: Path) -> list[Target]:
    from .analyze import analyze_run
    from .compare import failure
    from .runfile import RunFile, RunFileError
    try:
        with RunFile(path) as run:
            if failure(run):
                raise CalibrationInput(f"{path}: {failure(run)}: it did not do the experiment its name says, "
                                       f"so it is no target")
            setup = setup_from_run(run)
            fa = analyze_run(run)
    except (RunFileError, SetupError) as exc:
        raise CalibrationInput(str(exc)) from None
    out = [Target(fa.name, k, float(fa.metrics[k]), 1.0, setup, path.name)
           for k in RUN_TARGET_KEYS[setup.protocol]
           if fa.metrics.get(k) is not None and math.isfinite(fa.metrics[k]) and fa.metrics[k] != 0]
    if not out:
        raise CalibrationInput(f"{path}: pamrig analyze finds none of its figures "
                               f"({', '.join(RUN_TARGET_KEYS[setup.protocol])}) to fit to")
    return out


# ---------------------------------------------------------------- free parameters
def default_free(params: _Parameters) -> list[str]:
    """The keys fitted without ``--free``: those declared ``fit`` that the starting set uses
    (its throttle model's own keys, not another model's)."""
    return params.default_fit()


def free_specs(keys: list[str], of: _Parameters | type[_Parameters]) -> list[Spec]:
    """The declarations of the free keys, or one line naming the key that cannot be fitted. A
    key may narrow its bounds for the fit, ``KEY=LOW..HIGH`` (within the declared ones).
    ``of``: the starting set's values (a key its throttle model does not use is refused), or
    the parameter class (the declarations only)."""
    from sim_backend.params import _suggest, spec_map, specs
    cls = of if isinstance(of, type) else type(of)
    start = None if isinstance(of, type) else of
    m = spec_map(cls)
    out: list[Spec] = []
    for item in keys:
        k, _, fit_range = item.partition("=")
        if not k.strip():
            raise CalibrationInput("--free: an empty key (two commas in a row, or one at an end); give "
                                   "comma-separated dotted keys, e.g. losses.viscous_n_m_s_per_rad")
        if k not in m:
            raise CalibrationInput(f"--free: unknown key {k!r}{_suggest(k.split('.')[-1], cls)}")
        s = m[k]
        if not s.fittable:
            raise CalibrationInput(f"--free: {s.dotted} has no numeric bounds to fit within "
                                   f"({s.bounds_text()}); a fit varies numbers only")
        unused = start.why_unused(s) if start is not None else None
        if unused:
            raise CalibrationInput(f"--free: {unused}, so it changes no figure")
        if any(x.dotted == s.dotted for x in out):
            raise CalibrationInput(f"--free: {s.dotted} is given twice")
        out.append(_narrowed(s, fit_range) if fit_range else s)
    if not out:
        allowed = [x.dotted for x in specs(cls) if x.fittable and (start is None or start.why_unused(x) is None)]
        raise CalibrationInput(f"--free: no keys; allowed: any of {', '.join(allowed)}")
    return out


def _narrowed(s: Spec, text: str) -> Spec:
    """``s`` with the fit's bounds ``LOW..HIGH`` (inside its declared bounds), or one line."""
    low, high = s.limits
    try:
        a, b = (float(x) for x in text.split(".."))
    except ValueError:
        raise CalibrationInput(f"--free: {s.dotted}={text}: give the fit's bounds as LOW..HIGH, within "
                               f"the declared bounds ({s.bounds_text()})") from None
    if not (low <= a < b <= high) or (s.floor is not None and low < a < s.floor):
        raise CalibrationInput(f"--free: {s.dotted}={text}: the fit's bounds must lie within the declared "
                               f"bounds ({s.bounds_text()}), the lower below the upper")
    # from the floor up the fit's range has no gap left in it
    return replace(s, low=a, high=b, floor=None if s.floor is not None and a >= s.floor else s.floor)


@dataclass(frozen=True)
class Free:
    """One free parameter and the fit's variable for it: ``z = ln(v / v0)`` or ``(v - v0) / scale``."""

    spec: Spec
    start: float
    log: bool
    scale: float

    @classmethod
    def of(cls, spec: Spec, start: float) -> "Free":
        low, high = spec.limits
        if spec.floor is not None and start == low:
            raise CalibrationInput(f"--free: {spec.dotted} is {start:g} ({spec.off_means}) in the start set, and "
                                   f"a fit does not switch it on; start from a --params file that gives it a "
                                   f"value within {spec.floor:g} .. {high:g} {spec.unit}")
        if not low <= start <= high:
            raise CalibrationInput(f"--free: {spec.dotted} starts at {start:g}, outside the fit's bounds "
                                   f"({spec.bounds_text()})")
        if start > 0 and low >= 0:
            return cls(spec, start, True, 1.0)
        return cls(spec, start, False, max(abs(start), 1e-3 * (high - low)))

    def value(self, z: float) -> float:
        low, high = self.spec.limits
        v = self.start * math.exp(z) if self.log else self.start + z * self.scale
        if self.spec.floor is not None:   # never into the gap above an element switched off
            low = self.spec.floor
        return min(max(v, low), high)

    def bounds(self) -> tuple[float, float]:
        low, high = self.spec.limits
        if self.log:
            lo = max(low, 1e-4 * self.start)
            return math.log(lo / self.start), math.log(high / self.start)
        return (low - self.start) / self.scale, (high - self.start) / self.scale


# ---------------------------------------------------------------- evaluation
class InProcess:
    """An executor that runs in this process (``-j 1``)."""

    description = "this process"

    def map(self, fn, iterable):
        return map(fn, iterable)

    def close(self) -> None:
        pass


def make_executor(jobs: int, scheduler: str | None = None, say: Callable[[str], None] | None = None):
    """``jobs`` simulations at a time in long-lived worker processes of this machine (in
    this process for 1), or on Dask workers (``scheduler``, see :mod:`pamrig.executors`)."""
    if jobs <= 1 and scheduler is None:
        return InProcess()
    from .executors import make_executor as workers
    return workers(scheduler, jobs, say=say)


def _figures_task(task) -> dict:
    setup, params = task
    try:
        return twin_figures(setup, params)
    except (ValueError, RuntimeError, FloatingPointError) as exc:  # a parameter vector the plant refuses
        return {"_error": f"{type(exc).__name__}: {exc}"}


def _figures_batch(tasks: list) -> list[dict]:
    """Several simulations in one task: one round trip to a worker for many short runs."""
    return [_figures_task(t) for t in tasks]


@dataclass
class Evaluation:
    params: object
    figures: dict          # setup -> {key: value or None}
    residuals: np.ndarray


class Problem:
    """Targets, free parameters and the executor: residuals of parameter vectors, many at once."""

    def __init__(self, targets: list[Target], base_params, free: list[Free], executor,
                 progress: Callable[[str], None] = lambda s: None):
        self.targets = targets
        self.base = base_params
        self.free = free
        self.executor = executor
        self.progress = progress
        self.setups = list(dict.fromkeys(t.setup for t in targets))
        self.sqrt_w = np.sqrt([t.weight for t in targets])
        self.measured = np.array([t.measured for t in targets])
        self.evaluations = 0
        self.simulations = 0
        self.errors: list[str] = []

    def params_at(self, z: np.ndarray):
        return self.base.replace(**{f.spec.key: f.value(float(zi)) for f, zi in zip(self.free, z)})

    def evaluate(self, zs: list[np.ndarray]) -> list[Evaluation]:
        """Every target's figure at each of the parameter vectors (all simulations submitted at once)."""
        params = [self.params_at(z) for z in zs]
        tasks = [(s, p) for p in params for s in self.setups]
        if hasattr(self.executor, "submit"):   # pamrig.executors (local pool, Dask) or concurrent.futures
            # one batch per worker and call: a simulation takes some 50 ms, a round trip is not free
            n = max(1, min(len(tasks), int(getattr(self.executor, "jobs", len(tasks)) or len(tasks))))
            pending = [self.executor.submit(_figures_batch, tasks[i::n]) for i in range(n)]
            batches = [f.result() for f in pending]
            results = [batches[k % n][k // n] for k in range(len(tasks))]   # batch i holds tasks i, i + n, ...
        else:
            results = list(self.executor.map(_figures_task, tasks))
        self.simulations += len(tasks)
        self.evaluations += len(zs)
        out = []
        for i, p in enumerate(params):
            figs = dict(zip(self.setups, results[i * len(self.setups):(i + 1) * len(self.setups)]))
            for f in figs.values():
                if "_error" in f and f["_error"] not in self.errors:
                    self.errors.append(f["_error"])
            out.append(Evaluation(p, figs, self.residuals(figs)))
        return out

    def simulated(self, figs: dict) -> list[float | None]:
        return [figs[t.setup].get(t.key) for t in self.targets]

    def residuals(self, figs: dict) -> np.ndarray:
        sim = self.simulated(figs)
        rel = np.array([MISSING_ERROR if v is None else (v - m) / abs(m) for v, m in zip(sim, self.measured)])
        return self.sqrt_w * rel


def robust_cost(r: np.ndarray) -> float:
    """``least_squares``' cost of residuals ``r`` with the fit's loss: ``0.5 sum(F^2 rho((r / F)^2))``."""
    z = (np.asarray(r) / F_SCALE) ** 2
    return float(0.5 * F_SCALE ** 2 * np.sum(2.0 * (np.sqrt(1.0 + z) - 1.0)))


def jacobian(problem: Problem, z: np.ndarray, f0: np.ndarray, bounds: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Forward differences, steps of :data:`JAC_STEP` (backwards at an upper bound), in parallel."""
    steps = []
    for i in range(len(z)):
        h = JAC_STEP if z[i] + JAC_STEP <= bounds[1][i] else -JAC_STEP
        steps.append(h)
    zs = []
    for i, h in enumerate(steps):
        zi = z.copy()
        zi[i] += h
        zs.append(zi)
    evs = problem.evaluate(zs)
    return np.column_stack([(e.residuals - f0) / h for e, h in zip(evs, steps)]) if zs else np.zeros((len(f0), 0))


@dataclass
class Identifiability:
    no_influence: list[str] = field(default_factory=list)
    trade_offs: list[tuple[str, str, float]] = field(default_factory=list)
    sensitivity: dict = field(default_factory=dict)   # key -> Jacobian column norm

    def lines(self) -> list[str]:
        out = []
        for k in self.no_influence:
            out.append(f"{k}: no influence on these targets (changing it changes no figure); kept at its value, not fitted")
        for a, b, c in self.trade_offs:
            out.append(f"{a} and {b} trade off (correlation {c:+.2f}): these targets fix a combination of the "
                       f"two, not each; add targets that tell them apart or fix one")
        return out


def identifiability(J: np.ndarray, keys: list[str]) -> Identifiability:
    """No-influence parameters (small Jacobian columns) and trade-offs (correlated estimates)."""
    norms = np.linalg.norm(J, axis=0) if J.size else np.zeros(len(keys))
    top = float(norms.max()) if len(norms) else 0.0
    weak = [i for i, n in enumerate(norms) if n < NO_INFLUENCE or n < 1e-3 * top]
    ident = Identifiability([keys[i] for i in weak], [], {k: float(n) for k, n in zip(keys, norms)})
    keep = [i for i in range(len(keys)) if i not in weak]
    if len(keep) >= 2:
        Js = J[:, keep]
        cov = np.linalg.pinv(Js.T @ Js)
        d = np.sqrt(np.clip(np.diag(cov), 1e-300, None))
        corr = cov / np.outer(d, d)
        for a in range(len(keep)):
            for b in range(a + 1, len(keep)):
                if abs(corr[a, b]) > TRADE_OFF:
                    ident.trade_offs.append((keys[keep[a]], keys[keep[b]], float(corr[a, b])))
    return ident


@dataclass
class Result:
    targets: list[Target]
    free: list[Free]
    fitted: list[str]                 # dotted keys actually varied
    values: dict                      # dotted key -> value (every free key)
    before: list[float | None]
    after: list[float | None]
    cost_before: float
    cost_after: float
    converged: bool
    message: str
    identifiability: Identifiability
    params: object                    # the parameter object at the end
    evaluations: int
    simulations: int
    wall_s: float
    errors: list[str] = field(default_factory=list)

    def rel_errors(self, which: str) -> list[float | None]:
        vals = self.before if which == "before" else self.after
        return [None if v is None else (v - t.measured) / abs(t.measured) for v, t in zip(vals, self.targets)]

    def rms(self, which: str = "after") -> float:
        e = [MISSING_ERROR if x is None else x for x in self.rel_errors(which)]
        return float(math.sqrt(np.mean(np.square(e)))) if e else 0.0

    def as_json(self) -> dict:
        return {"parameters": dict(self.values), "cost_before": self.cost_before, "cost_after": self.cost_after,
                "converged": self.converged,
                "targets": [{"name": t.name, "key": t.key, "measured": t.measured, "before": b, "after": a}
                            for t, b, a in zip(self.targets, self.before, self.after)]}


def calibrate(targets: list[Target], base_params, free_keys: list, executor,
              progress: Callable[[str], None] = lambda s: None,
              max_evaluations: int = MAX_EVALUATIONS) -> Result:
    """Fit the free parameters (their declarations) of ``base_params`` to the targets."""
    t0 = time.monotonic()
    free_all = [Free.of(s, float(getattr(base_params, s.key))) for s in free_keys]
    problem = Problem(targets, base_params, free_all, executor, progress)
    keys_all = [f.spec.dotted for f in free_all]
    z0 = np.zeros(len(free_all))
    lb, ub = (np.array(b) for b in zip(*[f.bounds() for f in free_all]))
    start = problem.evaluate([z0])[0]
    J0 = jacobian(problem, z0, start.residuals, (lb, ub))
    progress(_status("start", start.residuals, problem, t0))
    first = identifiability(J0, keys_all)
    for line in first.lines()[:len(first.no_influence)]:
        progress(line)
    keep = [i for i, k in enumerate(keys_all) if k not in first.no_influence]
    problem.free = [free_all[i] for i in keep]
    if problem.free:
        fit = _Fit(problem, (lb[keep], ub[keep]), t0, z0[keep], start, J0[:, keep])
        outcome = fit.run(first, max_evaluations)
    else:
        outcome = _Outcome(base_params, start.residuals, start, False,
                           "no free parameter has an influence on the targets: nothing fitted", first)
    values = {f.spec.dotted: float(getattr(outcome.params, f.spec.key)) for f in free_all}
    return Result(targets, free_all, [f.spec.dotted for f in problem.free], values,
                  problem.simulated(start.figures), problem.simulated(outcome.evaluation.figures),
                  robust_cost(start.residuals), robust_cost(outcome.residuals), outcome.converged, outcome.message,
                  outcome.identifiability, outcome.params, problem.evaluations, problem.simulations,
                  time.monotonic() - t0, problem.errors)


def _status(what: str, residuals: np.ndarray, problem: Problem, t0: float) -> str:
    return (f"{what}: cost {robust_cost(residuals):.5g}, rms relative error {_rms(residuals):.2%}  "
            f"[{problem.simulations} simulations, {time.monotonic() - t0:.1f} s]")


@dataclass
class _Outcome:
    """Where the fit ended: the parameters, their residuals and figures, and what it says."""

    params: object
    residuals: np.ndarray
    evaluation: Evaluation
    converged: bool
    message: str
    identifiability: Identifiability


class _Fit:
    """``least_squares`` over the problem's free parameters, each vector evaluated once
    (its residuals and, when asked, its Jacobian kept)."""

    def __init__(self, problem: Problem, bounds: tuple[np.ndarray, np.ndarray], t0: float,
                 z0: np.ndarray, start: Evaluation, J0: np.ndarray):
        self.problem, self.bounds, self.t0, self.z0 = problem, bounds, t0, z0
        self.cache: dict[bytes, tuple[Evaluation, np.ndarray | None]] = {z0.tobytes(): (start, J0)}
        self.n = 0

    def fun(self, z: np.ndarray) -> np.ndarray:
        key = z.tobytes()
        if key in self.cache:
            return self.cache[key][0].residuals
        ev = self.problem.evaluate([z])[0]
        self.cache[key] = (ev, None)
        self.n += 1
        self.problem.progress(_status(f"evaluation {self.n}", ev.residuals, self.problem, self.t0))
        return ev.residuals

    def jac(self, z: np.ndarray, *args) -> np.ndarray:
        key = z.tobytes()
        J = self.cache[key][1] if key in self.cache else None
        if J is None:
            f0 = self.fun(z)
            J = jacobian(self.problem, z, f0, self.bounds)
            self.cache[key] = (self.cache[key][0], J)
        return J

    def run(self, first: Identifiability, max_evaluations: int) -> _Outcome:
        from scipy.optimize import least_squares

        res = least_squares(self.fun, self.z0, jac=self.jac, bounds=self.bounds, loss=LOSS, f_scale=F_SCALE,
                            method="trf", x_scale=1.0, ftol=FTOL, xtol=XTOL, gtol=1e-8,
                            max_nfev=max_evaluations)
        key = res.x.tobytes()
        final_res = self.cache[key][0].residuals if key in self.cache else res.fun
        after = identifiability(self.jac(res.x), [f.spec.dotted for f in self.problem.free])
        for line in after.lines():
            if "trade off" in line:
                self.problem.progress(line)
        final = self.cache[key][0] if key in self.cache else self.problem.evaluate([res.x])[0]
        return _Outcome(self.problem.params_at(res.x), final_res, final, bool(res.status > 0), res.message,
                        Identifiability(first.no_influence, after.trade_offs, first.sensitivity))


def _rms(r: np.ndarray) -> float:
    return float(math.sqrt(np.mean(np.square(r)))) if len(r) else 0.0


# ---------------------------------------------------------------- output
def _fit_bounds_note(spec: Spec, base_set) -> str:
    """``"; within the fit's bounds LOW .. HIGH"`` when ``--free`` narrowed the declared ones."""
    declared = base_set.spec(spec.dotted)
    if (spec.low, spec.high) == (declared.low, declared.high):
        return ""
    return f"; within the fit's bounds {spec.low:g} .. {spec.high:g}"


def calibrated_set(result: Result, base_set, out: Path, command: str, when: str):
    """The parameter set to write: the base set with the fitted values, each with its provenance."""
    names = sorted({t.name for t in result.targets})
    sources = sorted({t.source for t in result.targets})
    shown = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "")
    state = "converged" if result.converged else "NOT CONVERGED"
    notes = {}
    for f in result.free:
        k = f.spec.dotted
        if k not in result.fitted:
            continue
        notes[k] = (f"fitted: to {len(result.targets)} figures of {shown} ({', '.join(sources)}), {when}, "
                    f"{state}, final cost {result.cost_after:.4g} (rms relative error {result.rms():.1%}); "
                    f"started from {f.start:.6g} ({base_set.kind(k)}, set {base_set.name})"
                    + _fit_bounds_note(f.spec, base_set))
    header = [f"pamrig: parameters of the simulated crank motor (Rig A), {out.stem} set, calibrated from the "
              f"{base_set.name} set by pamrig calibrate ({state})."]
    if not result.converged:
        header.append(f"NOT CONVERGED: {result.message} The fitted values are where the fit stopped.")
    header += [f"Calibrated {when}: {command}",
               f"Fitted: {', '.join(result.fitted) or 'nothing'}; cost {result.cost_before:.4g} -> "
               f"{result.cost_after:.4g}, rms relative error {result.rms('before'):.1%} -> {result.rms():.1%}.",
               *[line for line in result.identifiability.lines()],
               "Every value says where it comes from (the comment after it): published, datasheet, standard,",
               "measured, chosen, or fitted (to what, when, with what residual)."]
    return base_set.with_values({k: result.values[k] for k in result.fitted}, notes=notes,
                                header="\n".join(header), name=out.stem)


def _value(v: float | None) -> str:
    return "n/a" if v is None else f"{v:.4g}"


def _pct(v: float | None) -> str:
    return "n/a" if v is None else f"{v:+.1%}"


def _target_rows(result: Result) -> list[tuple[str, str, str, str, str, str, str]]:
    """Per target: its run, its figure, measured, before, after, and the relative errors (text)."""
    return [(t.name, t.key, _value(t.measured), _value(b), _value(a), _pct(eb), _pct(ea))
            for t, b, a, eb, ea in zip(result.targets, result.before, result.after, result.rel_errors("before"),
                                       result.rel_errors("after"))]


def table_lines(result: Result) -> list[str]:
    """The before/after table: target, measured, before, after, relative errors."""
    rows: list[tuple[str, ...]] = [("target", "measured", "before", "after", "error before", "error after")]
    rows += [(f"{name} {key}", *cells) for name, key, *cells in _target_rows(result)]
    widths = [max(len(r[i]) for r in rows) for i in range(6)]
    lines = ["  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(zip(r, widths))) for r in rows]
    lines.append("")
    width = max([40, *(len(fr.spec.dotted) for fr in result.free)])
    lines.append("parameter".ljust(width + 1) + "before        after")
    for fr in result.free:
        k = fr.spec.dotted
        mark = "" if k in result.fitted else "   (not fitted: no influence)"
        lines.append(f"{k:<{width}} {fr.start:<13.6g} {result.values[k]:<13.6g}{mark}")
    return lines


def report_html(result: Result, out_toml: Path, command: str) -> str:
    """A page with the before/after table, the parameters, the identifiability notes and a plot."""
    from .report import _page, _png, esc

    rows = "".join("<tr>" + "".join(f"<td class='l'>{esc(c)}</td>" for c in cells[:2])
                   + "".join(f"<td>{c}</td>" for c in cells[2:]) + "</tr>" for cells in _target_rows(result))
    params = "".join(
        f"<tr><td class='l'>{esc(fr.spec.dotted)}</td><td class='l'>{esc(fr.spec.unit)}</td><td>{fr.start:.6g}</td>"
        f"<td>{result.values[fr.spec.dotted]:.6g}</td><td>{result.identifiability.sensitivity.get(fr.spec.dotted, 0):.3g}</td>"
        f"<td class='l'>{'fitted' if fr.spec.dotted in result.fitted else 'no influence: not fitted'}</td></tr>"
        for fr in result.free)
    state = "converged" if result.converged else f"NOT CONVERGED ({result.message})"
    notes = "".join(f"<li>{esc(line)}</li>" for line in result.identifiability.lines()) or "<li>none</li>"
    parts = [f"<h1>Calibration: {esc(out_toml.name)}</h1>",
             f"<p><code>{esc(command)}</code></p>",
             f"<p>{esc(state)}; cost {result.cost_before:.4g} &rarr; {result.cost_after:.4g}; rms relative error "
             f"{result.rms('before'):.1%} &rarr; {result.rms():.1%}; {result.simulations} simulations in "
             f"{result.wall_s:.1f} s.</p>",
             "<h2>Figures</h2><table><tr><th class='l'>run</th><th class='l'>figure</th><th>measured</th>"
             "<th>before</th><th>after</th><th>error before</th><th>error after</th></tr>" + rows + "</table>",
             _png(_errors_figure(result)),
             "<h2>Free parameters</h2><table><tr><th class='l'>key</th><th class='l'>unit</th><th>before</th>"
             "<th>after</th><th>sensitivity</th><th class='l'></th></tr>" + params + "</table>"
             "<p>Sensitivity: the norm of the parameter's Jacobian column (change of the weighted relative errors "
             "per e-fold change of the parameter) at the start.</p>",
             "<h2>What the targets cannot determine</h2><ul>" + notes + "</ul>"]
    return _page(f"calibration {esc(out_toml.name)}", parts)


def _errors_figure(result: Result):
    """Each target's relative error before and after the fit, as bars."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, max(2.5, 0.28 * len(result.targets) + 1)))
    ax = fig.add_subplot()
    y = np.arange(len(result.targets))
    eb = [np.nan if v is None else 100 * v for v in result.rel_errors("before")]
    ea = [np.nan if v is None else 100 * v for v in result.rel_errors("after")]
    ax.barh(y + 0.2, eb, height=0.4, color="#bbb", label="before")
    ax.barh(y - 0.2, ea, height=0.4, color="#1f77b4", label="after")
    ax.set_yticks(y, [t.label for t in result.targets], fontsize=7)
    ax.invert_yaxis()
    ax.axvline(0, color="k", lw=0.8)
    ax.set_xlabel("relative error [%]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, axis="x")
    return fig
