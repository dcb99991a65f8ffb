"""How the runs of a campaign are told apart: the settings each run was made with, those
that differ between the runs, and the campaign plot's lines.

A campaign's rows are ``(FileAnalysis, settings)``: ``settings`` is the run file's
``parameters`` with the run's backend, rig and simulated parameter set
(:func:`run_settings`). A plot draws one :class:`Line` per combination of every setting
but its x axis; the line's label names only the settings that differ between the runs
(``a05`` and ``a2``; ``a05, lab`` and ``a05, prior``). The version and the seed are
not settings: runs that differ only in them are repeats, drawn on one line.

Pure functions of the rows: no file I/O, no plotting (``pamrig.report`` draws).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from pamrig.analyze import FileAnalysis
    from pamrig.kinds import Kind
    from pamrig.runfile import RunFile

#: settings of a run that are not its kind's parameters: how and where it was made
RUN_SETTINGS = ("backend", "rig", "parameter_set")

Row = tuple["FileAnalysis", dict]


def run_settings(run: RunFile) -> dict:
    """The run file's parameters, its ``backend`` and ``rig``, and the name of the simulated
    rig's parameter set (``parameter_set``, None on real hardware) with its SHA-256."""
    made = (run.provenance or {}).get("parameter_set") or {}
    return {**run.parameters, "backend": run.backend, "rig": run.rig,
            "parameter_set": made.get("name"), "parameter_set_sha256": made.get("sha256")}


def name_parameter_sets(settings: Sequence[dict]) -> None:
    """Two sets of one name but other values (an edited set file) are told apart by the
    start of their SHA-256: ``mine 3f2a9c1`` and ``mine 77d0e4b``."""
    shas: dict[Any, set] = {}
    for s in settings:
        shas.setdefault(s.get("parameter_set"), set()).add(s.get("parameter_set_sha256"))
    for s in settings:
        name, sha = s.get("parameter_set"), s.get("parameter_set_sha256")
        if name is not None and sha and len(shas[name]) > 1:
            s["parameter_set"] = f"{name} {sha[:7]}"


def setting_keys(kind: Kind | None, x_key: str | None = None) -> tuple[str, ...]:
    """Every setting of a run of ``kind`` (its declared parameters, then :data:`RUN_SETTINGS`)
    but ``x_key``."""
    declared = tuple(p.name for p in kind.parameters) if kind is not None else ()
    return tuple(k for k in (*declared, *RUN_SETTINGS) if k != x_key)


def table_keys(kind: Kind | None) -> tuple[str, ...]:
    """The settings a campaign table shows where they differ: :func:`setting_keys` and the
    ``seed`` (it tells repeats apart; a plot draws repeats on one line)."""
    return (*setting_keys(kind), "seed")


def _value(v: Any) -> Any:
    """A setting's value as a dictionary key (an array or list as a tuple)."""
    if isinstance(v, np.ndarray):
        v = v.tolist()
    return tuple(v) if isinstance(v, list) else v


def differing(rows: Sequence[Row], keys: Sequence[str]) -> tuple[list[str], dict]:
    """(the keys whose value differs between the runs, in the order of ``keys``;
    ``{key: value}`` of the others, where the runs have one)."""
    values = {k: [_value(s.get(k)) for _, s in rows] for k in keys}
    differ = [k for k in keys if len(set(values[k])) > 1]
    shared = {k: v[0] for k, v in values.items() if k not in differ and v and v[0] is not None}
    return differ, shared


@dataclass(frozen=True)
class Line:
    """The runs of a campaign that share every setting but the x axis, in the campaign's
    order; several runs may have one x (v1 and v2, or other seeds)."""

    label: str
    runs: tuple[Row, ...]

    def points(self, x_key: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """Each run's x and figure ``key`` (NaN where it has none), by x; runs without an x are left out."""
        pts = sorted((float(s[x_key]), np.nan if fa.metrics.get(key) is None else float(fa.metrics[key]))
                     for fa, s in self.runs if s.get(x_key) is not None)
        return np.array([x for x, _ in pts]), np.array([y for _, y in pts])

    def means(self, x_key: str, key: str) -> tuple[np.ndarray, np.ndarray]:
        """Each distinct x and the mean of the runs' figure there (NaN where no run has one)."""
        xs, ys = self.points(x_key, key)
        at = np.unique(xs)
        means = []
        for x in at:
            y = ys[(xs == x) & ~np.isnan(ys)]
            means.append(float(np.mean(y)) if len(y) else np.nan)
        return at, np.array(means)


def _label(kind: Kind, keys: Sequence[str], values: Sequence, missing: bool) -> str:
    """The settings in words; a setting a run does not have is left out, or (``missing``) ``key n/a``."""
    return ", ".join(kind.setting_label(k, v) if v is not None else f"{k} n/a"
                     for k, v in zip(keys, values) if v is not None or missing)


def campaign_lines(rows: Sequence[Row], kind: Kind, x_key: str) -> list[Line]:
    """One line per combination of the settings but ``x_key`` that differ between the runs,
    labelled by them (a campaign of one line: by the settings its name gives)."""
    keys, _ = differing(rows, setting_keys(kind, x_key))
    groups: dict[tuple, list[Row]] = {}
    for fa, s in rows:
        groups.setdefault(tuple(_value(s.get(k)) for k in keys), []).append((fa, s))
    if not keys:
        named = [p.name for p in kind.parameters if not p.option and p.default is None and p.name != x_key]
        first = rows[0][1] if rows else {}
        return [Line(_label(kind, named, [first.get(k) for k in named], False), tuple(rows))] if rows else []
    labels = [_label(kind, keys, g, False) for g in groups]
    if len(set(labels)) < len(labels) or "" in labels:   # told apart only by a setting some runs lack
        labels = [_label(kind, keys, g, True) for g in groups]
    return [Line(label, tuple(runs)) for label, runs in zip(labels, groups.values())]
