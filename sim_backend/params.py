"""Parameter sets of the simulated rigs: declared once, read from and written to TOML.

Every parameter is a field of :class:`MotorParameters` (or the arm's
``ArmParameters``) declared once with :func:`declare`: its TOML table, its unit,
its physical bounds and the kind of its provenance (:data:`KINDS`). Everything
else is read from that declaration: the loader's checks (an unknown key, a value
out of bounds, a wrong unit: one line naming the key), the writer
(:meth:`ParameterSet.to_toml`, each value with its provenance note and bounds),
the fitter's bounds (``pamrig calibrate``) and ``pamrig params show``.

A parameter *set* is a TOML file: the shipped ones in ``sim_backend/data``
(``motor_<name>.toml``, ``arm_<name>.toml``), or a user's own. Each value's
provenance note is the comment after it (``key = 0.022  # published: r = 22 mm``)
or, in the fields form, ``key = {value = 0.022, unit = "m", provenance = "..."}``.
A note that starts with a kind (``published:``, ``fitted:`` ...) gives the value's
kind in this set; otherwise the declared kind holds.

``load_motor_parameters("lab")``, ``("prior")`` or ``("report")`` reads a shipped set
(``"default"`` stands for the motor's ``lab`` set, :data:`DEFAULT_SETS`); a path reads a
user's own file (same keys; start from ``pamrig params show lab``).
``MotorParameters.replace(...)`` changes single values in code.
"""

from __future__ import annotations

import dataclasses
import difflib
import json
import math
import re
import sys
import stat
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar, TypeVar

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

#: where a value comes from: the lab's report, a maker's datasheet, a standard, the
#: lab's measured tables, our engineering choice (with the reason), or a fit
KINDS = ("published", "datasheet", "standard", "measured", "chosen", "fitted")
THROTTLE_MODELS = ("spindle", "needle", "factor")
#: the rigs that have parameter sets, and the prefix of their shipped files
RIGS = ("motor", "arm")
#: the set the name ``default`` stands for, per rig: the motor's is the calibrated ``lab`` set
DEFAULT_SETS = {"motor": "lab", "arm": "default"}


def resolve_set_name(rig: str, name: str) -> str:
    """The shipped set's own name for ``name`` (``default`` is the rig's default set)."""
    return DEFAULT_SETS.get(rig, name) if name == "default" else name


class ParameterError(ValueError):
    """A parameter file is missing a key, has an unknown one, or a value out of range."""


@dataclass(frozen=True)
class Spec:
    """The declaration of one parameter (see :func:`declare`)."""

    key: str
    section: str
    unit: str
    low: float | None
    high: float | None
    kind: str
    doc: str
    choices: tuple[str, ...] = ()
    default: object = None
    #: in the default list of ``pamrig calibrate --free``: True whenever the set uses it, or the
    #: throttle models for whose sets it is (``("spindle",)``)
    fit: bool | tuple[str, ...] = False
    #: the throttle models (``throttle.model``) that use it; () for a parameter every model uses
    models: tuple[str, ...] = ()
    #: the smallest value above ``low`` that is allowed: ``low`` itself switches the element off
    #: (``supply.line_volume_m3`` = 0: no line, ``off_means``), values between are refused
    floor: float | None = None
    off_means: str = ""

    @property
    def dotted(self) -> str:
        return f"{self.section}.{self.key}"

    def used_by(self, model: str | None) -> bool:
        """Whether a set with this throttle model (None: a rig without one) uses the parameter."""
        return not self.models or model in self.models

    def fits_by_default(self, model: str | None) -> bool:
        """In the default list of ``pamrig calibrate --free`` for a set with this throttle model."""
        return self.used_by(model) and (self.fit is True or (isinstance(self.fit, tuple) and model in self.fit))

    @property
    def numeric(self) -> bool:
        return not self.choices

    @property
    def fittable(self) -> bool:
        """A number with finite bounds: ``pamrig calibrate --free`` may vary it."""
        return (self.numeric and self.low is not None and self.high is not None
                and math.isfinite(self.low) and math.isfinite(self.high) and self.high > self.low)

    @property
    def limits(self) -> tuple[float, float]:
        """The bounds of a numeric parameter (a parameter that takes one of its choices has none)."""
        if self.low is None or self.high is None:
            raise ParameterError(f"{self.dotted} takes one of: {', '.join(self.choices)}; it has no numeric bounds")
        return self.low, self.high

    def bounds_text(self) -> str:
        if self.choices:
            return "one of: " + ", ".join(self.choices)
        return f"{self.unit}; {self._range(' .. ')}"

    def _range(self, to: str) -> str:
        low, high = self.limits
        if self.floor is None:
            return f"{_num(low)}{to}{_num(high)}"
        return f"{_num(low)} ({self.off_means}) or {_num(self.floor)}{to}{_num(high)}"

    def check(self, value, source: str = "parameters"):
        """The value as stored (a float, or one of the choices); one line if it is wrong."""
        where = f"{source}: {self.dotted}" if source else self.dotted
        if self.choices:
            if value not in self.choices:
                raise ParameterError(f"{where} is {value!r}; allowed: {', '.join(self.choices)}")
            return value
        if isinstance(value, str):
            raise ParameterError(f"{where} must be a number in {self.unit} (the unit is in the key), got {value!r}")
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ParameterError(f"{where} must be a number in {self.unit}, got {value!r}")
        v = float(value)
        low, high = self.limits
        if not math.isfinite(v) or not low <= v <= high or (self.floor is not None and low < v < self.floor):
            unit = "" if self.unit == "1" else f" {self.unit}"
            raise ParameterError(f"{where} = {value!r} is out of its bounds; allowed: {self._range(' to ')}{unit}")
        return v


def declare(section: str, unit: str, low: float, high: float, kind: str, doc: str,
            default: float | None = None, fit: bool | tuple[str, ...] = False, models: tuple[str, ...] = (),
            floor: tuple[float, str] | None = None):
    """A dataclass field declaring a numeric parameter: TOML table, unit, physical
    bounds (inclusive), provenance kind, one line of meaning. ``default``: the value a
    file without this key gets (for keys added after files were written). ``fit``: in
    the default list of ``pamrig calibrate --free`` (True: whenever the set uses it; a
    tuple: for sets with those throttle models). ``models``: the throttle models that
    use it (none given: every one). ``floor``: ``(value, what low means)``, the smallest value
    allowed above ``low``, which switches the element off (``(1e-6, "no line")``)."""
    if kind not in KINDS:
        raise ValueError(f"provenance kind {kind!r}; allowed: {', '.join(KINDS)}")
    if not low <= high:
        raise ValueError(f"bounds {low} .. {high}")
    named = set(models) | set(fit if isinstance(fit, tuple) else ())
    if not named <= set(THROTTLE_MODELS):
        raise ValueError(f"throttle models {sorted(named)}; allowed: {', '.join(THROTTLE_MODELS)}")
    if isinstance(fit, tuple) and models and not set(fit) <= set(models):
        raise ValueError(f"fit for {fit}: a model that does not use it (used by {models})")
    if floor is not None and not low < floor[0] < high:
        raise ValueError(f"floor {floor[0]} outside the bounds {low} .. {high}")
    floor_value, off_means = (None, "") if floor is None else (float(floor[0]), floor[1])
    return field(metadata={"spec": dict(section=section, unit=unit, low=float(low), high=float(high),
                                        kind=kind, doc=doc, default=default, fit=fit, models=tuple(models),
                                        floor=floor_value, off_means=off_means)})


def declare_choice(section: str, choices: tuple[str, ...], kind: str, doc: str, default: str | None = None):
    """A dataclass field declaring a parameter that takes one of ``choices``."""
    return field(metadata={"spec": dict(section=section, unit="", low=None, high=None, kind=kind,
                                        doc=doc, choices=tuple(choices), default=default)})


_SPECS: dict[type, tuple[Spec, ...]] = {}


def specs(cls: type[_Parameters]) -> tuple[Spec, ...]:
    """The declared parameters of a parameter class, in declaration order (read once per class)."""
    if cls not in _SPECS:
        _SPECS[cls] = tuple(Spec(key=f.name, **f.metadata["spec"]) for f in fields(cls) if "spec" in f.metadata)
    return _SPECS[cls]


def spec_map(cls: type[_Parameters]) -> dict[str, Spec]:
    """Declared parameters by key and by dotted key."""
    m = {}
    for s in specs(cls):
        m[s.key] = s
        m[s.dotted] = s
    return m


def sections(cls: type[_Parameters]) -> tuple[str, ...]:
    return tuple(dict.fromkeys(s.section for s in specs(cls)))


def validate_declared(p: _Parameters) -> None:
    """Every declared value within its declaration (for :meth:`replace` and the loader)."""
    for s in specs(type(p)):
        s.check(getattr(p, s.key), "")


def _num(x: float) -> str:
    return format(x, ".6g")


_P = TypeVar("_P", bound="_Parameters")


class _Parameters:
    """What both rigs' parameter classes share (each is a frozen dataclass with a ``name``)."""

    __dataclass_fields__: ClassVar[dict[str, Any]]
    name: str

    def replace(self: _P, **changes) -> _P:
        """A copy with some values changed (validated like a file)."""
        new = dataclasses.replace(self, **changes)
        new.validate()
        return new

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        validate_declared(self)
        self.check_relations()

    def check_relations(self) -> None:
        """Constraints between values that no single bound states (overridden)."""

    def throttle_model(self) -> str | None:
        """The set's throttle model (``throttle.model``), which decides the keys only some
        models use (:attr:`Spec.models`); None for a rig without a throttle (overridden)."""
        return None

    def why_unused(self, spec: Spec) -> str | None:
        """Why the model does not read this parameter with these values (a throttle model's
        own key in a set with another throttle model), or None when it does."""
        model = self.throttle_model()
        if spec.used_by(model):
            return None
        users = " and ".join(f"{m!r}" for m in spec.models)
        return (f"{spec.dotted} is used by the {users} throttle model{'s' if len(spec.models) > 1 else ''} only; "
                f"the {self.name} set's throttle.model is {model!r}")

    def default_fit(self) -> list[str]:
        """The dotted keys ``pamrig calibrate`` fits without ``--free``: those declared ``fit``
        for this set (its throttle model's own keys, not another model's)."""
        model = self.throttle_model()
        return [s.dotted for s in specs(type(self)) if s.fits_by_default(model)]


@dataclass(frozen=True)
class MotorParameters(_Parameters):
    """Every physical parameter of the crank-motor model (SI unless the name says)."""

    name: str
    # geometry
    crank_radius_m: float = declare("geometry", "m", 0.005, 0.1, "published", "crank radius r")
    nominal_length_m: float = declare("geometry", "m", 0.05, 1.0, "datasheet", "muscle nominal length l0")
    crank_phase_error_deg: float = declare("geometry", "deg", -20.0, 20.0, "chosen",
                                           "muscle 1 rests this far past alpha = 0 (assembly tolerance)")
    # inertia
    running_kg_m2: float = declare("inertia", "kg m^2", 1e-5, 0.1, "published", "shaft with flywheel (running test)")
    shaft_kg_m2: float = declare("inertia", "kg m^2", 1e-6, 0.01, "published", "shaft alone (vibration test)")
    attached_kg_m2: float = declare("inertia", "kg m^2", 0.0, 1e-3, "chosen",
                                    "turns with the shaft in both configurations: tacho rotor and coupling",
                                    default=0.0)
    linkage_per_muscle_kg_m2: float = declare("inertia", "kg m^2", 0.0, 1e-4, "chosen",
                                              "each mounted muscle's moving end and linkage, m r^2", default=0.0)
    # losses
    viscous_n_m_s_per_rad: float = declare("losses", "N m s/rad", 0.0, 1.0, "chosen", "viscous loss coefficient d", fit=True)
    coulomb_n_m: float = declare("losses", "N m", 0.0, 1.0, "chosen", "Coulomb friction torque Tc", fit=True)
    coulomb_smoothing_rad_per_s: float = declare("losses", "rad/s", 1e-4, 10.0, "chosen",
                                                 "tanh regularisation speed of the Coulomb part")
    # muscle
    braid_friction_n_per_pa: float = declare("muscle", "N/Pa", 0.0, 1e-4, "chosen",
                                             "braid friction per relative pressure (muscle hysteresis)", default=0.0)
    braid_friction_smoothing_m_per_s: float = declare("muscle", "m/s", 1e-4, 0.1, "chosen",
                                                      "tanh regularisation speed of the braid friction",
                                                      default=0.005)
    force_scale: float = declare("muscle", "1", 0.2, 1.5, "chosen",
                                 "factor on MuscleSim's static force (1: its table as it is)", default=1.0)
    hose_volume_m3: float = declare("muscle", "m^3", 0.0, 1e-4, "chosen",
                                    "dead volume of each muscle's hose and fittings (valve to muscle)", default=0.0)
    # gas
    polytropic_exponent: float = declare("gas", "1", 1.0, 1.4, "published",
                                         "polytropic exponent chi (isothermal 1 to adiabatic 1.4)")
    gas_constant_j_per_kg_k: float = declare("gas", "J/(kg K)", 250.0, 320.0, "published", "specific gas constant of air R_s")
    temperature_k: float = declare("gas", "K", 250.0, 350.0, "published", "gas temperature T")
    ambient_pa: float = declare("gas", "Pa", 5e4, 1.2e5, "standard", "ambient pressure")
    # supply line: regulator to the 5/2 valve
    # Below 1 cm^3 a line is no line (the valve's own passages and one fitting hold about that),
    # and its pneumatic mode needs steps far shorter than the sample interval (the lab set at
    # 7 bar: 0.12 s per simulated second at 1 cm^3, 1 s at 0.1 cm^3, 12 s at 0.01 cm^3). 0 is the
    # ideal supply.
    line_volume_m3: float = declare("supply", "m^3", 0.0, 5e-4, "chosen",
                                    "volume of the supply line from the pressure regulator to the 5/2 valve "
                                    "(0: an ideal supply, the set pressure at the valve)", default=0.0,
                                    floor=(1e-6, "no line"))
    regulator_conductance_m3_per_s_pa: float = declare("supply", "m^3/(s Pa)", 1e-10, 1e-6, "chosen",
                                                       "ISO 6358 sonic conductance of the regulator's main seat, "
                                                       "into the line", default=3e-8)
    regulator_relief_conductance_m3_per_s_pa: float = declare("supply", "m^3/(s Pa)", 0.0, 1e-6, "chosen",
                                                              "the regulator's relief seat, from the line down to the "
                                                              "set pressure (0: non-relieving)", default=0.0)
    # valve
    inlet_conductance_m3_per_s_pa: float = declare("valve", "m^3/(s Pa)", 1e-10, 1e-6, "chosen",
                                                   "ISO 6358 sonic conductance C of the 5/2 valve, supply to muscle", fit=True)
    inlet_critical_ratio: float = declare("valve", "1", 0.0, 0.9, "chosen", "ISO 6358 critical pressure ratio b, inlet")
    outlet_conductance_m3_per_s_pa: float = declare("valve", "m^3/(s Pa)", 1e-10, 1e-6, "chosen",
                                                    "ISO 6358 sonic conductance C, muscle to exhaust (valve and silencer)", fit=True)
    outlet_critical_ratio: float = declare("valve", "1", 0.0, 0.9, "chosen", "ISO 6358 critical pressure ratio b, outlet")
    switching_delay_s: float = declare("valve", "s", 0.0, 0.1, "chosen", "delay of the spool after the coil")
    start_latency_s: float = declare("valve", "s", 0.0, 0.2, "chosen",
                                     "from the optocoupler supply going on to the coil's energisation (5/2 valve)",
                                     default=0.0)
    laminar_ratio: float = declare("valve", "1", 0.5, 0.99999, "standard",
                                   "pressure ratio above which the flow is linear (laminar branch)")
    # throttle
    # (which model uses which key: motor.set_inputs; the factor model uses none of the numbers)
    model: str = declare_choice("throttle", THROTTLE_MODELS, "chosen",
                                "throttle model: spindle or needle conductance in series, or the report's factor")
    needle_conductance_max_m3_per_s_pa: float = declare("throttle", "m^3/(s Pa)", 1e-10, 1e-6, "chosen",
                                                        "needle valve's conductance fully open",
                                                        fit=("spindle",), models=("needle", "spindle"))
    needle_opening_scale: float = declare("throttle", "1", 0.05, 2.0, "chosen",
                                          "opening (0..1) at which the needle's conductance is 63 % of its maximum",
                                          fit=True, models=("needle",))
    needle_exponent: float = declare("throttle", "1", 0.5, 20.0, "chosen", "steepness of the needle's rise with the opening",
                                     fit=True, models=("needle",))
    spindle_dead_opening: float = declare("throttle", "1", 0.0, 0.9, "chosen",
                                          "spindle model: opening (0..1) at which the needle leaves its seat",
                                          default=0.0, fit=True, models=("spindle",))
    spindle_exponent: float = declare("throttle", "1", 0.5, 5.0, "chosen",
                                      "spindle model: power of the conductance's rise with the lift", default=1.0,
                                      models=("spindle",))
    # tacho
    rpm_per_volt: float = declare("tacho", "rpm/V", 100.0, 5000.0, "published", "tachogenerator constant k_n")
    noise_v: float = declare("tacho", "V", 0.0, 0.5, "chosen", "rms noise of the tacho signal")
    offset_v: float = declare("tacho", "V", -0.5, 0.5, "chosen", "offset of the tacho signal")

    def throttle_model(self) -> str | None:
        return self.model

    def check_relations(self) -> None:
        if not max(self.inlet_critical_ratio, self.outlet_critical_ratio) < self.laminar_ratio < 1:
            raise ParameterError(f"valve.laminar_ratio must lie between the critical ratios and 1, "
                                 f"got {self.laminar_ratio!r}")


# ---------------------------------------------------------------- reading
def _rig_class(rig: str) -> type[_Parameters]:
    if rig == "motor":
        return MotorParameters
    if rig == "arm":
        from .arm import ArmParameters
        return ArmParameters
    raise ParameterError(f"no rig {rig!r}; allowed: {', '.join(RIGS)}")


def _comment(line: str) -> str | None:
    """The comment of a TOML line (after a ``#`` outside a string), or None."""
    quote = None
    i = 0
    while i < len(line):
        c = line[i]
        if quote:
            if c == "\\" and quote == '"':
                i += 1
            elif c == quote:
                quote = None
        elif c in "\"'":
            quote = c
        elif c == "#":
            return line[i + 1:].strip()
        i += 1
    return None


_BOUNDS_SUFFIX = re.compile(r"\s*\[(?:[^\[\]]*;[^\[\]]*\.\.[^\[\]]*|one of: [^\[\]]*)\]\s*$")


def read_notes(text: str) -> tuple[str, dict[str, str]]:
    """The header (the comment lines before the first key) and the comment after each
    value, by dotted key. A bounds suffix ``[unit; lo .. hi]`` that
    :meth:`ParameterSet.to_toml` adds is dropped."""
    header: list[str] = []
    notes: dict[str, str] = {}
    section = ""
    seen_key = False
    for raw in text.splitlines():
        line = raw.strip()
        if not line:
            continue
        if line.startswith("#"):
            if not seen_key:
                header.append(line[1:].strip())
            continue
        seen_key = True
        if line.startswith("["):
            section = line.strip("[] ").split("#")[0].strip().strip("]").strip()
            continue
        if "=" in line:
            key = line.split("=", 1)[0].strip().strip('"')
            note = _comment(line)
            if note:
                notes[f"{section}.{key}" if section else key] = _BOUNDS_SUFFIX.sub("", note)
    return "\n".join(header), notes


def note_kind(note: str | None) -> str | None:
    """The provenance kind a note starts with (``published: ...``, ``chosen, as ...``)."""
    if not note:
        return None
    m = re.match(r"([A-Za-z]+)", note)
    word = m.group(1).lower() if m else ""
    return word if word in KINDS else None


def _flatten(doc: dict, cls, source: str) -> tuple[dict, dict]:
    """``{key: value}`` and the provenance given in fields form, checking the tables."""
    smap = {s.key: s for s in specs(cls)}
    allowed_sections = sections(cls)
    flat: dict = {}
    given_notes: dict = {}
    tables = [k for k, v in doc.items() if isinstance(v, dict)]
    if tables and not any(difflib.get_close_matches(t, allowed_sections, n=1) for t in tables):
        raise ParameterError(f"{source}: not a parameter set (its tables {', '.join(f'[{t}]' for t in tables)} "
                             f"are none of a set's: {', '.join(allowed_sections)}); a set of your own starts "
                             f"as a copy of a shipped one: pamrig params show NAME > mine.toml")
    for key, value in doc.items():
        if not isinstance(value, dict):
            if key in smap:
                raise ParameterError(f"{source}: {key} belongs in the table [{smap[key].section}]")
            flat[key] = value
            continue
        if key not in allowed_sections:
            close = difflib.get_close_matches(key, allowed_sections, n=1)
            hint = f" (did you mean [{close[0]}]?)" if close else ""
            raise ParameterError(f"{source}: unknown table [{key}]{hint}; allowed: {', '.join(allowed_sections)}")
        for sub, v in value.items():
            dotted = f"{key}.{sub}"
            s = smap.get(sub)
            if s is None:
                hint = _suggest(sub, cls) or ("; allowed in [" + key + "]: "
                                              + ", ".join(x.key for x in specs(cls) if x.section == key))
                raise ParameterError(f"{source}: unknown key {dotted}{hint}")
            if s.section != key:
                raise ParameterError(f"{source}: {dotted} belongs in the table [{s.section}]")
            if isinstance(v, dict):  # fields form: {value = ..., unit = ..., provenance = ...}
                extra = sorted(set(v) - {"value", "unit", "provenance"})
                if extra or "value" not in v:
                    raise ParameterError(f"{source}: {dotted} as a table takes value, unit, provenance; "
                                         f"got {', '.join(sorted(v))}")
                if "unit" in v and s.numeric and _unit_norm(v["unit"]) != _unit_norm(s.unit):
                    raise ParameterError(f"{source}: {dotted} is given in {v['unit']!r}; its unit is {s.unit}")
                if "provenance" in v:
                    given_notes[s.dotted] = str(v["provenance"])
                v = v["value"]
            flat[sub] = v
    return flat, given_notes


def _unit_norm(u) -> str:
    return re.sub(r"[\s*·]", "", str(u)).lower()


def _suggest(key: str, cls) -> str:
    """``; did you mean X (unit U)?`` for a key close to a declared one (often a wrong unit)."""
    keys = [s.key for s in specs(cls)]
    close = difflib.get_close_matches(key, keys, n=1, cutoff=0.6)
    if not close:
        # same quantity, another unit suffix: the longest shared prefix of words
        words = key.split("_")
        best, best_n = None, 0
        for k in keys:
            kw = k.split("_")
            n = 0
            while n < min(len(words), len(kw)) and words[n] == kw[n]:
                n += 1
            if n > best_n:
                best, best_n = k, n
        close = [best] if best is not None else []   # best is set once a word is shared
    if not close:
        return ""
    s = spec_map(cls)[close[0]]
    return f"; did you mean {s.dotted} (in {s.unit or 'one of ' + ', '.join(s.choices)})?"


def parameters_from_dict(doc: dict, cls=MotorParameters, source: str = "parameters"):
    """A parameter object from a parsed TOML document, checked against the declarations."""
    return _from_dict(doc, cls, source)[0]


def _from_dict(doc: dict, cls, source: str):
    flat, given_notes = _flatten(doc, cls, source)
    declared = {s.key: s for s in specs(cls)}
    plain = [f.name for f in fields(cls) if f.name not in declared]   # e.g. name
    for k in flat:
        if k not in declared and k not in plain:
            raise ParameterError(f"{source}: unknown key {k!r}; allowed at the top: {', '.join(plain)}")
    values = {}
    defaulted = []
    for k in plain:
        if k not in flat:
            raise ParameterError(f"{source}: missing key {k!r}")
        if not isinstance(flat[k], str):
            raise ParameterError(f"{source}: {k} must be a string, got {flat[k]!r}")
        values[k] = flat[k]
    for k, s in declared.items():
        if k not in flat:
            if s.default is None:
                raise ParameterError(f"{source}: missing key {s.dotted} ({s.doc}, in {s.unit or 'one of ' + ', '.join(s.choices)})")
            defaulted.append(s.dotted)
            values[k] = s.default
            continue
        values[k] = s.check(flat[k], source)
    p = cls(**values)
    try:
        p.check_relations()
    except ParameterError as exc:
        raise ParameterError(f"{source}: {exc}") from None
    return p, given_notes, defaulted


def _shipped(rig: str, name: str):
    return resources.files("sim_backend").joinpath("data").joinpath(f"{rig}_{name}.toml")


def shipped_sets(rig: str | None = None) -> list[tuple[str, str]]:
    """``(rig, name)`` of every shipped parameter set, sorted."""
    out = []
    data = resources.files("sim_backend").joinpath("data")
    for entry in data.iterdir():
        m = re.match(r"^([a-z]+)_([A-Za-z0-9_-]+)\.toml$", entry.name)
        if m and m[1] in RIGS and (rig is None or m[1] == rig):
            out.append((m[1], m[2]))
    return sorted(out)


def shipped_listing(rig: str | None = None) -> str:
    """The shipped sets in words, by rig: ``motor lab (the default), prior, report; arm default``."""
    by_rig: dict[str, list[str]] = {}
    for r, n in shipped_sets(rig):
        by_rig.setdefault(r, []).append(n + (" (the default)" if n == DEFAULT_SETS.get(r) != "default" else ""))
    return "; ".join(f"{r} {', '.join(by_rig[r])}" for r in RIGS if r in by_rig)


def rigs_with_set(name: str) -> list[str]:
    """The rigs that ship a set called ``name`` (``default`` names one of every rig), motor first."""
    have = set(shipped_sets())
    return [r for r in RIGS if (r, resolve_set_name(r, name)) in have]


def read_parameter_toml(name_or_path: str | Path, prefix: str) -> tuple[dict, str]:
    """The parsed TOML of a shipped set (``prefix_name.toml``) or a path, and its source."""
    doc, source, _text = _read_text(name_or_path, prefix)
    return doc, source


def _not_a_folder(path: Path) -> None:
    """A name that no rig ships but a folder has: say so (a shipped set's name wins over a folder)."""
    if path.is_dir():
        raise ParameterError(f"{str(path)!r} is a folder, not a parameter file (a .toml file or a shipped set's name)")


def _regular(path: Path) -> None:
    """Refuse a parameter file that is not a regular file: a named pipe would block the read
    until a writer comes, a device read for ever."""
    try:
        mode = path.stat().st_mode
    except OSError:
        return   # the read says what is wrong (no such file, permission)
    if not stat.S_ISREG(mode):
        what = "a folder" if stat.S_ISDIR(mode) else "a named pipe (FIFO)" if stat.S_ISFIFO(mode) else \
            "a device or a socket"
        raise ParameterError(f"the parameter file {path} is {what}, not a regular file")


def _read_text(name_or_path: str | Path, prefix: str) -> tuple[dict, str, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.is_file():
        _regular(path)
        try:
            text = path.read_text(encoding="utf-8")
        except OSError as exc:
            raise ParameterError(f"cannot read the parameter file {path}: {exc.strerror or exc}") from None
        source = str(path)
    else:
        name_or_path = resolve_set_name(prefix, str(name_or_path))
        shipped = _shipped(prefix, name_or_path)
        if not shipped.is_file():
            _not_a_folder(path)
            raise ParameterError(f"no parameter set {str(name_or_path)!r} for the {prefix}; shipped: "
                                 f"{shipped_listing(prefix)} (or give a .toml path)")
        text = shipped.read_text(encoding="utf-8")
        source = f"{prefix}_{name_or_path}.toml"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ParameterError(f"{source}: not valid TOML: {exc}") from None
    return doc, source, text


def load_motor_parameters(name_or_path: str | Path = "default") -> MotorParameters:
    """Read a crank-motor parameter set: a shipped name (``"default"``, ``"report"``) or a TOML path."""
    values = load_set(name_or_path, "motor").values
    if not isinstance(values, MotorParameters):  # pragma: no cover - load_set reads the rig it is given
        raise ParameterError(f"{name_or_path}: not a crank-motor parameter set")
    return values


# ---------------------------------------------------------------- sets with their provenance
@dataclass(frozen=True)
class ParameterSet:
    """A parameter object with the provenance notes and the header of its file."""

    values: _Parameters
    notes: dict = field(default_factory=dict)
    header: str = ""
    source: str = ""
    rig: str = "motor"

    @property
    def name(self) -> str:
        return self.values.name

    @property
    def description(self) -> str:
        """The header's first sentence, whole (its lines joined), without the ``pamrig:`` prefix."""
        text = " ".join(line.strip() for line in self.header.splitlines() if line.strip())
        end = _SENTENCE_END.search(text)
        return (text[:end.end()] if end else text).removeprefix("pamrig: ")

    def spec(self, key: str) -> Spec:
        m = spec_map(type(self.values))
        if key not in m:
            raise ParameterError(f"unknown key {key!r}{_suggest(key.split('.')[-1], type(self.values))}")
        return m[key]

    def value(self, key: str):
        return getattr(self.values, self.spec(key).key)

    def note(self, key: str) -> str:
        return self.notes.get(self.spec(key).dotted, "")

    def kind(self, key: str) -> str:
        """The provenance kind of this set's value (its note's, else the declared one)."""
        return note_kind(self.note(key)) or self.spec(key).kind

    def with_values(self, values: dict, notes: dict | None = None, header: str | None = None,
                    name: str | None = None) -> "ParameterSet":
        """A copy with values (by key or dotted key) and their notes replaced."""
        changes = {self.spec(k).key: v for k, v in values.items()}
        if name is not None:
            changes["name"] = name
        new_values = self.values.replace(**changes)
        new_notes = dict(self.notes)
        for k in values:
            new_notes.pop(self.spec(k).dotted, None)
        for k, n in (notes or {}).items():
            new_notes[self.spec(k).dotted] = n
        return ParameterSet(new_values, new_notes, self.header if header is None else header, self.source, self.rig)

    def to_toml(self) -> str:
        """The set as TOML that loads back to the same values: the header, then each table,
        each value with its provenance note and its declared unit and bounds."""
        cls = type(self.values)
        lines = [f"# {h}".rstrip() for h in self.header.splitlines()] if self.header else []
        plain = [f.name for f in fields(cls) if f.name not in {s.key for s in specs(cls)}]
        for k in plain:
            lines.append(f"{k} = {_toml_value(getattr(self.values, k))}")
        for sec in sections(cls):
            lines += ["", f"[{sec}]"]
            for s in (s for s in specs(cls) if s.section == sec):
                assign = f"{s.key} = {_toml_value(getattr(self.values, s.key))}"
                note = self.notes.get(s.dotted) or f"{s.kind} (declared): {s.doc}"
                lines.append(f"{assign:<44} # {note}  [{s.bounds_text()}]")
        return "\n".join(lines) + "\n"


#: a sentence's end: a full stop (not of e.g. or i.e.), ! or ? before a space or the text's end
_SENTENCE_END = re.compile(r"(?<!e\.g)(?<!i\.e)[.!?](?=\s|$)")


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    if isinstance(v, int):
        return str(v)
    return json.dumps(str(v))


def rig_of_document(doc: dict) -> str:
    """Which rig a parsed parameter file is for, from its tables."""
    tables = {k for k, v in doc.items() if isinstance(v, dict)}
    scores = {rig: len(tables & set(sections(_rig_class(rig)))) for rig in RIGS}
    best = max(scores, key=lambda rig: scores[rig])
    return best if scores[best] else "motor"


def load_set(name_or_path: str | Path = "default", rig: str | None = "motor") -> ParameterSet:
    """A parameter set with its provenance. ``rig=None``: from the file's tables (a path),
    else the motor's shipped set of that name, else the arm's."""
    if rig is None:
        path = Path(name_or_path)
        if path.suffix == ".toml" or path.is_file():
            doc, _source, _text = _read_text(name_or_path, "motor")
            rig = rig_of_document(doc)
        else:
            have = rigs_with_set(str(name_or_path))
            if not have:
                _not_a_folder(path)
                raise ParameterError(f"no parameter set {str(name_or_path)!r}; shipped: {shipped_listing()} "
                                     "(or give a .toml path)")
            rig = have[0]
    cls = _rig_class(rig)
    doc, source, text = _read_text(name_or_path, rig)
    other = rig_of_document(doc)
    if other != rig:   # more of its tables are the other rig's: that rig's set
        raise ParameterError(f"{source}: is a parameter set of the {other} (its tables: "
                             f"{', '.join(k for k, v in doc.items() if isinstance(v, dict))}), not of the {rig}")
    values, given_notes, defaulted = _from_dict(doc, cls, source)
    header, notes = read_notes(text)
    notes = {k: v for k, v in notes.items() if k in spec_map(cls)}
    notes.update(given_notes)
    for k in defaulted:
        notes.setdefault(k, f"{spec_map(cls)[k].kind} (declared default; not in {source})")
    return ParameterSet(values, notes, header, source, rig)
