"""Parameter sets of the simulated rigs, read from TOML files with provenance comments.

``load_motor_parameters("default")`` or ``("report")`` reads a set shipped in
``sim_backend/data``; a path reads a user's own file (same keys; start from a copy
of a shipped one). ``MotorParameters.replace(...)`` changes single values in code.
"""

from __future__ import annotations

import dataclasses
import sys
from dataclasses import dataclass, fields
from importlib import resources
from pathlib import Path

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

THROTTLE_MODELS = ("spindle", "needle", "factor")


class ParameterError(ValueError):
    """A parameter file is missing a key, has an unknown one, or a value out of range."""


@dataclass(frozen=True)
class MotorParameters:
    """Every physical parameter of the crank-motor model (SI unless the name says)."""

    name: str
    # geometry
    crank_radius_m: float
    nominal_length_m: float
    crank_phase_error_deg: float
    # inertia
    running_kg_m2: float
    shaft_kg_m2: float
    attached_kg_m2: float
    linkage_per_muscle_kg_m2: float
    # losses
    viscous_n_m_s_per_rad: float
    coulomb_n_m: float
    coulomb_smoothing_rad_per_s: float
    # muscle
    braid_friction_n_per_pa: float
    braid_friction_smoothing_m_per_s: float
    # gas
    polytropic_exponent: float
    gas_constant_j_per_kg_k: float
    temperature_k: float
    ambient_pa: float
    # valve
    inlet_conductance_m3_per_s_pa: float
    inlet_critical_ratio: float
    outlet_conductance_m3_per_s_pa: float
    outlet_critical_ratio: float
    switching_delay_s: float
    laminar_ratio: float
    # throttle
    model: str
    needle_conductance_max_m3_per_s_pa: float
    needle_opening_scale: float
    needle_exponent: float
    spindle_dead_opening: float
    spindle_exponent: float
    # tacho
    rpm_per_volt: float
    noise_v: float
    offset_v: float

    def replace(self, **changes) -> "MotorParameters":
        """A copy with some values changed (validated like a file)."""
        new = dataclasses.replace(self, **changes)
        new.validate()
        return new

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)

    def validate(self) -> None:
        if self.model not in THROTTLE_MODELS:
            raise ParameterError(f"throttle.model is {self.model!r}; allowed: {', '.join(THROTTLE_MODELS)}")
        positive = ("crank_radius_m", "nominal_length_m", "running_kg_m2", "shaft_kg_m2",
                    "coulomb_smoothing_rad_per_s", "polytropic_exponent", "gas_constant_j_per_kg_k",
                    "temperature_k", "ambient_pa", "inlet_conductance_m3_per_s_pa",
                    "outlet_conductance_m3_per_s_pa", "needle_conductance_max_m3_per_s_pa",
                    "needle_opening_scale", "needle_exponent", "rpm_per_volt",
                    "braid_friction_smoothing_m_per_s", "spindle_exponent")
        for key in positive:
            if not getattr(self, key) > 0:
                raise ParameterError(f"{key} must be > 0, got {getattr(self, key)!r}")
        for key in ("viscous_n_m_s_per_rad", "coulomb_n_m", "switching_delay_s", "noise_v",
                    "attached_kg_m2", "linkage_per_muscle_kg_m2", "braid_friction_n_per_pa"):
            if getattr(self, key) < 0:
                raise ParameterError(f"{key} must be >= 0, got {getattr(self, key)!r}")
        for key in ("inlet_critical_ratio", "outlet_critical_ratio", "spindle_dead_opening"):
            if not 0 <= getattr(self, key) < 1:
                raise ParameterError(f"{key} must be in [0, 1), got {getattr(self, key)!r}")
        if not max(self.inlet_critical_ratio, self.outlet_critical_ratio) < self.laminar_ratio < 1:
            raise ParameterError(f"laminar_ratio must lie between the critical ratios and 1, got {self.laminar_ratio!r}")


def _flatten(doc: dict) -> dict:
    flat = {}
    for key, value in doc.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                if sub in flat:
                    raise ParameterError(f"key {sub!r} appears twice")
                flat[sub] = v
        else:
            flat[key] = value
    return flat


def parameters_from_dict(doc: dict, cls=MotorParameters, source: str = "parameters"):
    flat = _flatten(doc)
    names = {f.name: f for f in fields(cls)}
    unknown = sorted(set(flat) - set(names))
    if unknown:
        raise ParameterError(f"{source}: unknown key {unknown[0]!r}; allowed: {', '.join(names)}")
    missing = [n for n in names if n not in flat]
    if missing:
        raise ParameterError(f"{source}: missing key {missing[0]!r}")
    values = {}
    for n, f in names.items():
        v = flat[n]
        if f.type in ("float", float):
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                raise ParameterError(f"{source}: {n} must be a number, got {v!r}")
            v = float(v)
        values[n] = v
    p = cls(**values)
    p.validate()
    return p


def read_parameter_toml(name_or_path: str | Path, prefix: str) -> tuple[dict, str]:
    path = Path(name_or_path)
    if path.suffix == ".toml" or path.exists():
        return tomllib.loads(path.read_text(encoding="utf-8")), str(path)
    shipped = resources.files("sim_backend").joinpath("data").joinpath(f"{prefix}_{name_or_path}.toml")
    if not shipped.is_file():
        raise ParameterError(f"no parameter set {name_or_path!r}; shipped: default, report (or give a .toml path)")
    return tomllib.loads(shipped.read_text(encoding="utf-8")), f"{prefix}_{name_or_path}.toml"


def load_motor_parameters(name_or_path: str | Path = "default") -> MotorParameters:
    """Read a crank-motor parameter set: ``"default"``, ``"report"`` or a TOML path."""
    doc, source = read_parameter_toml(name_or_path, "motor")
    return parameters_from_dict(doc, MotorParameters, source)
