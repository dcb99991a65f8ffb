"""The experiment kinds, one module each, and their registry.

Built-in kinds: :mod:`.running`, :mod:`.vibration`, :mod:`.arm_step`, :mod:`.arm_sine`, :mod:`.speed`,
:mod:`.arm_sequence`. A kind in another package registers under the entry-point group
``pamrig.kinds`` (an entry point naming a :class:`Kind` instance or subclass) and is then
known everywhere: names, ``pamrig run`` options, analysis, reports, docs. See docs/kinds.md.

Everything that used to branch on a protocol's name asks the registry instead:
:func:`parse` (a name to its kind's parsed name), :func:`get` (a protocol's kind),
:func:`options` (the CLI options of every kind), :func:`figure_labels`, :func:`grammar`.
"""

from __future__ import annotations

import importlib
import logging
from importlib.metadata import entry_points

from .base import ExperimentName, Kind, NameError_, Parameter, ParameterError

__all__ = ["ExperimentName", "Kind", "NameError_", "Parameter", "ParameterError", "register", "kinds", "get",
           "parse", "grammar", "options", "figure_labels", "metric_keys", "kind_of", "RESERVED"]

log = logging.getLogger(__name__)

#: the built-in kinds, in the order they are listed (names, options, figures, docs)
BUILTIN = ("running", "vibration", "arm_sequence", "arm_step", "arm_sine", "speed")
ENTRY_POINT_GROUP = "pamrig.kinds"
#: option names the commands use themselves: no kind may declare them
RESERVED = frozenset({"backend", "out", "out_dir", "config", "yes", "realtime", "seed", "params", "parameters",
                      "port", "jobs", "report", "json", "source", "peaks", "help", "version", "name"})

_KINDS: dict[str, Kind] = {}
_loaded = False


def register(kind: Kind | type[Kind]) -> Kind:
    """Add a kind; refused (ValueError) if its name is taken or a parameter clashes."""
    if isinstance(kind, type):
        kind = kind()
    if not isinstance(kind, Kind):
        raise ValueError(f"{kind!r} is not a pamrig.kinds.Kind")
    if kind.name in _KINDS and _KINDS[kind.name] is not kind:
        raise ValueError(f"experiment kind {kind.name!r} is registered twice")
    for p in kind.parameters:
        if p.name in RESERVED:
            raise ValueError(f"kind {kind.name}: parameter {p.name!r} clashes with a command's own option")
        for other in _KINDS.values():
            for q in other.options:
                if p.option and q.name == p.name and q.type != p.type:
                    raise ValueError(f"kind {kind.name}: option {p.flag} is a {p.type} here but a {q.type} "
                                     f"in {other.name}")
    _KINDS[kind.name] = kind
    return kind


def _load() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for module in BUILTIN:
        register(importlib.import_module(f"{__name__}.{module}").KIND)
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        try:
            register(ep.load())
        except Exception as exc:  # a broken plug-in must not take the built-in kinds down
            log.warning("experiment kind %s (%s) not loaded: %s", ep.name, ep.value, exc)


def kinds() -> list[Kind]:
    """Every registered kind, built-in ones first."""
    _load()
    return list(_KINDS.values())


def get(protocol: str) -> Kind | None:
    """The kind of a run file's ``protocol``, or None if no registered kind has that name."""
    _load()
    return _KINDS.get(protocol)


def kind_of(name: ExperimentName) -> Kind:
    kind = get(name.protocol)
    if kind is None:  # pragma: no cover - parse() only returns names of registered kinds
        raise NameError_(f"no experiment kind {name.protocol!r}")
    return kind


#: how a kind's grammar says that a name may carry a version
VERSION = "[v<n>]"


def grammar(of: list[Kind] | None = None, titles: bool = True) -> str:
    """The name grammar of the kinds ``of`` (every kind by default), in words, each form
    once (for messages and help); the optional version is said once when every form takes it."""
    of = kinds() if of is None else of
    versioned = all(k.grammar.endswith(VERSION) for k in of)

    def words(k: Kind) -> str:
        form = k.grammar[:-len(VERSION)] if versioned else k.grammar
        title = "" if not titles or form.startswith(k.title) else f"{k.title[:1].lower()}{k.title[1:]} "
        return title + form + (f" (e.g. {k.example})" if k.example != form else "")
    return ", ".join(words(k) for k in of) + ("; each may end in a version v<n>" if versioned else "")


def parse(text: str) -> ExperimentName:
    """Parse an experiment name; :class:`NameError_` with one line saying what is wrong."""
    name = text.strip()
    if not name:
        raise NameError_(f"empty experiment name; allowed: {grammar()}")
    if not name.isascii() or not name.isprintable():
        shown = name.encode("ascii", "backslashreplace").decode("ascii")
        raise NameError_(f"{shown[:60]}: names are plain ASCII letters and digits (a fullwidth or other "
                         f"non-ASCII digit is not a digit here); allowed: {grammar()}")
    for kind in kinds():
        if kind.claims(name):
            return kind.parse(name)
    alike = [k for k in kinds() if k.resembles(name)]
    if alike:
        families = " or ".join(dict.fromkeys(k.family or k.title for k in alike))
        article = "an" if families[0] in "aeiou" else "a"
        raise NameError_(f"not {article} {families} name: {name!r}; allowed: {grammar(alike, titles=len(alike) > 1)}")
    raise NameError_(f"not an experiment name: {name!r}; allowed: {grammar()}")


def options() -> dict[str, list[tuple[Kind, Parameter]]]:
    """Every option any kind takes: name -> the kinds that take it, with their declarations."""
    found: dict[str, list[tuple[Kind, Parameter]]] = {}
    for kind in kinds():
        for p in kind.options:
            found.setdefault(p.name, []).append((kind, p))
    return found


def option_help(takers: list[tuple[Kind, Parameter]]) -> str:
    """``arm-step/arm-sine: time on the target [s] (4).`` for the kinds that take an option."""
    groups: dict[str, list[str]] = {}
    for kind, p in takers:
        groups.setdefault(p.describe(), []).append(kind.title)
    return "; ".join(f"{'/'.join(titles)}: {text}" for text, titles in groups.items()) + "."


def figure_labels() -> dict[str, str]:
    """Every figure's label, by key (the kinds' declarations)."""
    labels: dict[str, str] = {}
    for kind in kinds():
        for key, label in kind.figures.items():
            labels.setdefault(key, label)
    return labels


def metric_keys() -> tuple[str, ...]:
    """The keys of ``pamrig analyze --json``: every figure of every kind."""
    return tuple(figure_labels())
