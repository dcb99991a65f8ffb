"""What a campaign counts as done, so that an interrupted one resumes honestly.

A run is done only when one of its files is ``complete`` and was made the way the
campaign asks now: the same seed, the same phase durations, the same parameter set
(by the SHA-256 of its values, from the file's provenance). Everything else is
redone, as the campaign's ``redo`` says: ``failed`` files, ``aborted`` ones (a
``running`` file is a run killed on the way: it counts as aborted), and always those
made another way or that cannot be read. The campaign's state is the run files
themselves, so it survives a kill -9 of the sweep and of its runs.

:func:`plan_runs` is what ``pamrig sweep`` (and any other executor) calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from .names import existing_versions, parse

#: the statuses a campaign may redo (``running``: a run killed on the way, counted as aborted)
REDO_CHOICES = ("failed", "aborted")


@dataclass(frozen=True)
class Wanted:
    """How the campaign asks a run to be made."""

    seed: int | None
    #: every phase duration of the run's protocol, as the run would record it
    durations: dict = field(default_factory=dict)
    #: SHA-256 of the simulated rig's parameter set (None: not a simulated run, not compared)
    parameter_set_sha256: str | None = None


@dataclass
class Verdict:
    name: str
    done: bool
    #: why it is (re)done, or which file makes it done
    why: str
    #: the status that decided (``complete``, ``failed``, ``aborted``, ``changed``, ``damaged``, ``new``)
    kind: str
    path: Path | None = None


@dataclass
class Plan:
    todo: list[str] = field(default_factory=list)
    done: list[str] = field(default_factory=list)
    #: not done, but left alone as ``redo`` asks (name -> why)
    kept: dict = field(default_factory=dict)
    verdicts: dict = field(default_factory=dict)

    def redone(self, kind: str) -> list[str]:
        return [n for n in self.todo if self.verdicts[n].kind == kind]


def _same(a, b) -> bool:
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


def differences(path: Path, wanted: Wanted) -> tuple[str | None, list[str]]:
    """``(status, [what differs])`` of one run file, or ``(None, [why it cannot be read])``."""
    from .runfile import RunFile, RunFileError
    try:
        with RunFile(path) as r:
            status, params, prov = r.status, r.parameters, r.provenance or {}
    except RunFileError as exc:
        return None, [str(exc)]
    except Exception as exc:  # any damage: the run is redone, never counted as done
        return None, [f"{path}: unreadable ({type(exc).__name__}: {exc})"]
    diffs = []
    if not _same(params.get("seed"), wanted.seed):
        diffs.append(f"seed {params.get('seed')} (wanted {wanted.seed})")
    for k, v in wanted.durations.items():
        if not _same(params.get(k), v):
            diffs.append(f"{k} {params.get(k)} (wanted {v:g})")
    if wanted.parameter_set_sha256 is not None:
        made = (prov.get("parameter_set") or {}).get("sha256")
        if made != wanted.parameter_set_sha256:
            diffs.append("another parameter set" if made else "no parameter set recorded")
    return status, diffs


def verdict(name: str, out_dir: Path, wanted: Wanted) -> Verdict:
    """Is the run ``name`` done in ``out_dir``? The latest file decides, unless an
    earlier one is complete and made the same way."""
    parsed = parse(name)
    if parsed.version is not None:
        candidates = [out_dir / f"{name}.h5"] if (out_dir / f"{name}.h5").exists() else []
    else:
        candidates = [out_dir / f"{parsed.base}v{v}.h5" for v in existing_versions(out_dir, parsed.base)]
    if not candidates:
        return Verdict(name, False, "no file yet", "new")
    first: Verdict | None = None
    for path in reversed(candidates):
        status, diffs = differences(path, wanted)
        if status == "complete" and not diffs:
            return Verdict(name, True, f"{path.name} complete", "complete", path)
        if first is None:
            if status is None:
                first = Verdict(name, False, diffs[0], "damaged", path)
            elif status == "complete":
                first = Verdict(name, False, f"{path.name} was made with {', '.join(diffs)}", "changed", path)
            else:
                kind = "aborted" if status in ("aborted", "running") else "failed"
                killed = " (killed while running)" if status == "running" else ""
                first = Verdict(name, False, f"{path.name} is {status}{killed}", kind, path)
    assert first is not None, "every candidate gives a verdict"
    return first


def plan_runs(names: list[str], out_dir: Path, wanted_of, redo=REDO_CHOICES) -> Plan:
    """Sort ``names`` into those to run and those done; ``wanted_of(name) -> Wanted``.

    Runs made another way, damaged files and new runs are always (re)done; failed and
    aborted ones when ``redo`` names their status, else kept as they are."""
    plan = Plan()
    for n in names:
        v = verdict(n, out_dir, wanted_of(n))
        plan.verdicts[n] = v
        if v.done:
            plan.done.append(n)
        elif v.kind in ("failed", "aborted") and v.kind not in redo:
            plan.kept[n] = v.why
        elif v.path is not None and parse(n).version is not None:
            plan.kept[n] = f"{v.why}; a run file is never overwritten: leave out the version to redo it"
        else:
            plan.todo.append(n)
    return plan
