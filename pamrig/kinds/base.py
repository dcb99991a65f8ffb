"""What an experiment kind declares: its parameters, its name grammar, its figures.

A kind (:class:`Kind`) is one unit: the name grammar (``claims``/``parse``; the parsed
name formats itself back), the declared :class:`Parameter` s (unit, type, default,
bounds, help, and the operator's prompt), the protocol it runs (an object of
``experiments/``), its analysis glue and headline, and its report sections. The CLI
options, the checks and their messages, the prompts, the run file's ``parameters``
and the tables of docs/cli.md are generated from these declarations
(:mod:`pamrig.kinds.registry`); no code outside a kind branches on a protocol's name.

This module imports nothing heavy: the CLI builds its options from it at start-up.
"""

from __future__ import annotations

import dataclasses
import math
import re
from abc import ABC, abstractmethod
from dataclasses import dataclass
from pathlib import Path
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar, Protocol

if TYPE_CHECKING:  # pragma: no cover
    from experiments.base import Experiment
    from pamrig.analyze import FileAnalysis, Figures
    from pamrig.runfile import Recording, RunFile

#: how a headline formats a figure: ``f("omega0_rpm", ".1f")`` -> ``"853.9"`` or ``"n/a"``
Formatter = Callable[[str, str], str]


class NameError_(ValueError):
    """Not a valid experiment name; the message says what is wrong and what is allowed."""


class ParameterError(ValueError):
    """A parameter value outside its declaration; the message says what is allowed."""


#: the types a parameter may have: a number, a whole number, a file, or one of named ``choices``
PARAMETER_TYPES = ("float", "int", "path", "choice")


@dataclass(frozen=True)
class Parameter:
    """One declared parameter of a kind, in the manner of PyMeasure's ``FloatParameter``.

    ``option``: the operator sets it with ``--<name>`` (``rest_s`` -> ``--rest-s``);
    otherwise it comes from the experiment's name or is fixed by the protocol, and is
    only checked, recorded and documented. ``prompt``: a line for the operator on real
    hardware, formatted with every parameter of the run (``{pressure_bar:g}``).
    """

    name: str
    unit: str
    default: float | int | str | None
    help: str
    minimum: float | None = None
    maximum: float | None = None
    type: str = "float"
    option: bool = True
    #: the minimum itself is not allowed (``above 0``)
    exclusive_minimum: bool = False
    #: the maximum itself is not allowed (``0 to below 360``)
    exclusive_maximum: bool = False
    prompt: str = ""
    #: the allowed values of a ``choice`` parameter (the default among them)
    choices: tuple[str, ...] = ()
    #: how a value reads in a campaign plot's legend (``"{:g} bar"`` -> ``7 bar``); empty:
    #: ``name=value`` (``rest_s=0.5``)
    legend: str = ""

    def __post_init__(self) -> None:
        if not self.name.isidentifier():
            raise ValueError(f"parameter name {self.name!r} is not an identifier")
        if self.type not in PARAMETER_TYPES:
            raise ValueError(f"parameter {self.name}: type {self.type!r}; allowed: {', '.join(PARAMETER_TYPES)}")
        if (self.type == "choice") != bool(self.choices) or (self.choices and self.default not in self.choices):
            raise ValueError(f"parameter {self.name}: a choice parameter needs choices, its default among them")

    @property
    def flag(self) -> str:
        """The CLI option: ``--rest-s``."""
        return "--" + self.name.replace("_", "-")

    def allowed(self) -> str:
        """The allowed values in words: ``0 to 60``, ``above 0 up to 8`` or ``0 to below 360``."""
        if self.type == "path":
            return "a file"
        if self.type == "choice":
            return ", ".join(self.choices)
        lo, hi = self.minimum, self.maximum
        if hi is not None:
            top = f"below {hi:g}" if self.exclusive_maximum else f"up to {hi:g}"
            if lo is None:
                return top
            if self.exclusive_minimum:
                return f"above {lo:g} {top}"
            return f"{lo:g} to below {hi:g}" if self.exclusive_maximum else f"{lo:g} to {hi:g}"
        if lo is not None:
            return f"above {lo:g}" if self.exclusive_minimum else f"{lo:g} or more"
        return "any number"

    def check(self, value: Any) -> Any:
        """The value as its type, or :class:`ParameterError` naming the option and the bounds."""
        if self.type == "path":
            from ..inputs import input_problem
            why = input_problem(value)
            if why is not None:   # a named pipe would block the run's set-up, a device read for ever
                raise ParameterError(f"{self.flag} {value}: {why}")
            return Path(value)
        if self.type == "choice":
            if value not in self.choices:
                raise ParameterError(f"{self.flag} {value}: allowed {self.allowed()}")
            return value
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
        if ok and self.type == "int":
            ok = float(value).is_integer()
        if ok and self.minimum is not None:
            ok = value > self.minimum if self.exclusive_minimum else value >= self.minimum
        if ok and self.maximum is not None:
            ok = value < self.maximum if self.exclusive_maximum else value <= self.maximum
        if not ok:
            raise ParameterError(f"{self.flag} {value}: allowed {self.allowed()}"
                                 + (" (a whole number)" if self.type == "int" else ""))
        return int(value) if self.type == "int" else float(value)

    def default_text(self) -> str:
        """The default as the docs show it (``0.2``, ``predictive``); empty when there is none."""
        if self.default is None:
            return ""
        return self.default if isinstance(self.default, str) else f"{self.default:g}"

    def describe(self) -> str:
        """``rest before the start [s] (0.2)``: the help line of the option."""
        unit = f" [{self.unit}]" if self.unit and self.unit != "1" else ""
        if self.type == "choice":
            unit = f": {self.allowed()}"
        default = "" if self.default is None else f" ({self.default_text()})"
        return f"{self.help}{unit}{default}"


class ExperimentName(Protocol):
    """A parsed experiment name: it formats itself and names its kind."""

    @property
    def version(self) -> int | None: ...

    @property
    def suffix(self) -> str: ...

    @property
    def protocol(self) -> str: ...

    @property
    def base(self) -> str: ...

    @property
    def pressure_bar(self) -> float | None: ...

    def format(self) -> str: ...

    def with_version(self, version: int) -> Any: ...

    def parameters(self) -> dict: ...


def fmt_number(x: float) -> str:
    return f"{x:g}"


#: the highest version a name may carry
MAX_VERSION = 99999


def check_version(text: str | None, name: str) -> int | None:
    if text is None:
        return None
    if len(text) > len(str(MAX_VERSION)) or not 1 <= int(text) <= MAX_VERSION:
        raise NameError_(f"{name[:40]}{'...' if len(name) > 40 else ''}: version v{text[:12]}"
                         f"{'...' if len(text) > 12 else ''}; allowed: v1 to v{MAX_VERSION}")
    return int(text)


def version_suffix(version: int | None) -> str:
    return f"v{version}" if version is not None else ""


class VersionedName:
    """What every parsed name does alike (a mixin of the kinds' frozen name dataclasses):
    format itself as ``base``, the version and the suffix, and give a copy at another version."""

    version: int | None
    suffix: str = ""

    if TYPE_CHECKING:  # pragma: no cover - every name defines its own
        @property
        def base(self) -> str: ...

    def format(self) -> str:
        return f"{self.base}{version_suffix(self.version)}{self.suffix}"

    def with_version(self, version: int) -> Any:
        return dataclasses.replace(self, version=version)  # type: ignore[type-var]


class Kind(ABC):
    """The declaration of one experiment kind. Subclass it, fill in the class attributes
    and the methods, and register an instance (:func:`pamrig.kinds.registry.register`,
    or the entry-point group ``pamrig.kinds`` for a kind in another package)."""

    #: the protocol's name, recorded as the run file's ``protocol`` (e.g. ``"running"``)
    name: ClassVar[str]
    #: which rig it runs on (``drivers.rigs``: ``"motor"``, ``"motor-2v"``, ``"arm"``)
    rig: ClassVar[str]
    #: every rig it can run on, ``rig`` first (e.g. the running test: ``("motor", "motor-2v")``);
    #: the runner picks the one the configuration mounts (:meth:`pamrig.config.Config.rig_for`)
    rigs: ClassVar[tuple[str, ...]] = ()
    #: how the CLI help and the docs call it (``"Running test"``)
    title: ClassVar[str]
    #: its name grammar in words, e.g. ``p<bar>a<setting>sp<percent>[v<n>]``
    grammar: ClassVar[str]
    example: ClassVar[str]
    #: a family of kinds whose names look alike (for messages: "not an arm experiment name")
    family: ClassVar[str] = ""
    #: every parameter: from the name, fixed, or set by an option
    parameters: ClassVar[tuple[Parameter, ...]] = ()
    #: the figures it computes, in the order they are shown: key -> label
    figures: ClassVar[dict[str, str]] = {}
    #: those of ``figures`` without which a run did not do its experiment: a run whose protocol
    #: ends normally but whose file lacks one of them is recorded ``failed``, with the reason
    #: the analysis gives (e.g. an arm step that never settled)
    required_figures: ClassVar[tuple[str, ...]] = ()
    #: figures of which one at least must come out: when every one of them is missing once the
    #: protocol ended normally, the run is ``failed`` with their reason (:meth:`unfinished`;
    #: the vibration test: its ring-down's theta, D and f)
    essential_figures: ClassVar[tuple[str, ...]] = ()
    #: those of ``figures`` only a simulated run's true states give (``--source sim``): no
    #: measurement has them, so a twin does not compare them (e.g. the air use)
    sim_figures: ClassVar[tuple[str, ...]] = ()
    #: lines for the operator before any parameter-specific prompt
    setup_prompts: ClassVar[tuple[str, ...]] = ()
    #: per rig of :attr:`rigs`, the lines that replace ``setup_prompts`` there (e.g. motor-2v
    #: has no optocoupler)
    rig_setup_prompts: ClassVar[dict[str, tuple[str, ...]]] = {}
    #: per rig, the parameters whose prompt does not apply there (e.g. the half-disc on motor-2v)
    unprompted: ClassVar[dict[str, tuple[str, ...]]] = {}

    # -- names
    @abstractmethod
    def claims(self, text: str) -> bool:
        """True when ``text`` has this kind's form (its errors are then this kind's)."""

    def resembles(self, text: str) -> bool:
        """True when ``text`` looks like a misspelt name of this kind (for the message)."""
        return False

    @abstractmethod
    def parse(self, text: str) -> ExperimentName:
        """The parsed name; :class:`NameError_` with one line when it is not valid."""

    # -- parameters
    @property
    def options(self) -> tuple[Parameter, ...]:
        return tuple(p for p in self.parameters if p.option)

    def parameter(self, name: str) -> Parameter:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def values(self, name: ExperimentName, given: dict) -> dict:
        """Every parameter of a run: the name's, then each option as given or its default.
        An option this kind does not take is a :class:`ParameterError` listing those it does."""
        opts = {p.name: p for p in self.options}
        for key in given:
            if key not in opts:
                takes = ", ".join(p.flag for p in sorted(opts.values(), key=lambda p: p.name)) or "no options"
                article = "an" if self.name[:1] in "aeiou" else "a"
                raise ParameterError(f"--{key.replace('_', '-')} does not apply to {article} {self.name} test; "
                                     f"it takes: {takes}")
        values = dict(name.parameters())
        for p in self.parameters:
            if p.option:
                values[p.name] = p.check(given[p.name]) if given.get(p.name) is not None else p.default
            elif p.name not in values:
                values[p.name] = p.default
        return values

    def check_simulated(self, values: dict) -> None:
        """Checks across the parameters of a run on the simulated rig (its simulated operator's
        timing, say): :class:`ParameterError` with one line. By default none."""

    def simulated_notes(self, values: dict, rig: str = "") -> list[str]:
        """What the simulated rig is known to get wrong in this run on ``rig`` (docs/model.md,
        "What the model leaves out"): one line each, said with the run's figures. By default none."""
        return []

    def prompts(self, values: dict, rig: str = "") -> list[str]:
        """What the operator sets by hand on real hardware for a run on ``rig`` (by default
        the kind's own), from the declarations."""
        rig = rig or self.rig
        skip = self.unprompted.get(rig, ())
        return [*self.rig_setup_prompts.get(rig, self.setup_prompts),
                *(p.prompt.format(**values) for p in self.parameters if p.prompt and p.name not in skip)]

    def recorded(self, values: dict, experiment: "Experiment") -> dict:
        """The run file's ``parameters``: every declared value (files as their content)."""
        return {k: v for k, v in values.items() if not isinstance(v, Path)}

    # -- the protocol
    @abstractmethod
    def protocol(self, name: ExperimentName, values: dict) -> "Experiment":
        """The protocol object (``experiments/``) that runs this experiment."""

    @property
    def runs_on(self) -> tuple[str, ...]:
        """The rigs it can run on, its own ``rig`` first."""
        return self.rigs or (self.rig,)

    def protocol_on(self, rig: str, name: ExperimentName, values: dict) -> "Experiment":
        """The protocol object for ``rig`` (one of :attr:`runs_on`); a kind that runs on
        several rigs overrides this. By default, :meth:`protocol`."""
        return self.protocol(name, values)

    # -- analysis and report
    def analyze(self, run: "Recording", source: str, fig: "Figures") -> None:
        """Compute this kind's figures of a run file into ``fig`` (``fig.metrics`` by the
        keys of ``figures``, ``fig.details``, ``fig.detected``); ``fig.why(keys, reason)``
        for each figure that cannot be found, ``fig.attempt(keys, fn)`` around a step that
        may fail. ``source="sim"``: the simulated true speed instead of the tacho."""
        fig.why(fig.keys, f"the {self.name} kind computes no figures")

    def unfinished(self, fa: FileAnalysis, values: dict) -> str | None:
        """Why a run whose protocol ended normally did not do its experiment, judged by its
        figures ``fa``: one of :attr:`required_figures` is missing, or every one of
        :attr:`essential_figures`; with the labels of those missing and the analysis's reasons.
        None: it did."""
        missing = [k for k in self.required_figures if fa.metrics.get(k) is None]
        keys = self.essential_figures
        if not missing and keys and all(fa.metrics.get(k) is None for k in keys):
            missing = list(keys)
        if not missing:
            return None
        reasons = dict.fromkeys(fa.reasons.get(k, "not found in the recording") for k in missing)
        labels = ", ".join(re.sub(r" \[[^]]*\]$", "", self.figures.get(k, k)) for k in missing)   # no units
        return f"the run has no {labels}: {'; '.join(reasons)}"

    def headline(self, f: "Formatter") -> str:
        """One line of the figures that matter most; ``f(key, format)`` formats a figure
        (``n/a`` when missing, and the reason is added after the line)."""
        return ", ".join(f"{label} {f(key, 'g')}" for key, label in self.figures.items())

    def report_sections(self, run: "RunFile", fa: "FileAnalysis") -> list[str]:
        """HTML sections of a run's page after the figures (plots)."""
        return []

    def campaign_plot(self, rows: list) -> str | None:
        """An HTML plot of a campaign's runs of this kind, or None."""
        return None

    def setting_label(self, key: str, value: Any) -> str:
        """How a setting of a run reads in a campaign plot's legend: by its parameter's
        ``legend`` (``7 bar``), else ``key=value`` (``rest_s=0.5``); a word as it is
        (a parameter set ``lab``, a rig ``motor-2v``)."""
        if isinstance(value, str):
            return value
        legend = next((p.legend for p in self.parameters if p.name == key), "")
        try:
            return legend.format(value) if legend else f"{key}={value:g}"
        except (TypeError, ValueError):   # not a number: as it is
            return f"{key}={value}"
