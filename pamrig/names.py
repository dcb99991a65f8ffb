"""The lab's experiment names: parse, check and format them.

Running test ``p<bar>a<setting>sp<percent>[v<n>][suffix]``, e.g. ``p7a15sp86v1``:
the ``a`` digits carry an implied decimal point after the first digit (``a05`` =
0.5, ``a15`` = 1.5) and the half-disc pre-shift is ``beta = a * 32`` degrees.
Vibration test ``p<bar>a<degrees>[v<n>]``, e.g. ``p8a40v1``: there ``a`` is the
initial displacement in degrees. A name with ``sp`` is a running test.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, replace
from pathlib import Path


from drivers.rigs import MAX_PRESSURE_BAR
from drivers.rigs.arm import MAX_ANGLE_DEG
from drivers.rigs.motor import BETA_DEG_PER_SETTING, MAX_SETTING, SPINDLE_TURNS
SUFFIXES = ("acc", "ss", "ro", "f", "accf", "ssf", "rof")

_NUM = r"\d+(?:\.\d+)?"
_RUNNING = re.compile(rf"^p(?P<p>{_NUM})a(?P<a>\d+)sp(?P<sp>\d+)(?:v(?P<v>\d+))?(?P<suffix>[a-z]+)?$")
_ARM = re.compile(r"^arm-(?P<kind>sequence|step|sine)(?P<m>m)?(?P<deg>\d+(?:\.\d+)?)?(?:v(?P<v>\d+))?$")
_VIBRATION = re.compile(rf"^p(?P<p>{_NUM})a(?P<a>\d+)(?:v(?P<v>\d+))?$")

GRAMMAR = ("running test p<bar>a<setting>sp<percent>[v<n>] (e.g. p7a15sp86), "
           "vibration test p<bar>a<degrees>[v<n>] (e.g. p8a40), "
           "arm arm-sequence, arm-step<deg> or arm-sine<deg> (m for minus, e.g. arm-stepm20)")
MAX_ARM_DEG = 27.0


class NameError_(ValueError):
    """Not a valid experiment name; the message says what is wrong and what is allowed."""


def _fmt_number(x: float) -> str:
    return f"{x:g}"


def _check_pressure(text: str, name: str) -> float:
    p = float(text)
    if not 0 < p <= MAX_PRESSURE_BAR:
        raise NameError_(f"{name}: pressure {text} bar is outside the muscles' rating; allowed: above 0 up to {MAX_PRESSURE_BAR:g} bar")
    return p


def _check_version(text: str | None, name: str) -> int | None:
    if text is None:
        return None
    v = int(text)
    if v < 1:
        raise NameError_(f"{name}: version v{text}; allowed: v1 or higher")
    return v


@dataclass(frozen=True)
class RunningName:
    """``p<bar>a<setting>sp<percent>[v<n>][suffix]``."""

    pressure_bar: float
    setting: float
    spindle_pct: int
    version: int | None = None
    suffix: str = ""

    protocol = "running"
    rig = "motor"

    @property
    def beta_deg(self) -> float:
        return self.setting * BETA_DEG_PER_SETTING

    @property
    def spindle_turns(self) -> float:
        return self.spindle_pct / 100.0 * SPINDLE_TURNS

    @property
    def base(self) -> str:
        digits = _fmt_number(self.setting).replace(".", "")
        return f"p{_fmt_number(self.pressure_bar)}a{digits}sp{self.spindle_pct}"

    def format(self) -> str:
        v = f"v{self.version}" if self.version is not None else ""
        return f"{self.base}{v}{self.suffix}"

    def with_version(self, version: int) -> "RunningName":
        return replace(self, version=version)

    def parameters(self) -> dict:
        return {"pressure_bar": self.pressure_bar, "setting": self.setting,
                "beta_deg": self.beta_deg, "spindle_pct": self.spindle_pct,
                "spindle_turns": self.spindle_turns, "version": self.version}


@dataclass(frozen=True)
class VibrationName:
    """``p<bar>a<degrees>[v<n>]``."""

    pressure_bar: float
    displacement_deg: int
    version: int | None = None

    protocol = "vibration"
    rig = "motor"
    suffix = ""

    @property
    def base(self) -> str:
        return f"p{_fmt_number(self.pressure_bar)}a{self.displacement_deg}"

    def format(self) -> str:
        v = f"v{self.version}" if self.version is not None else ""
        return f"{self.base}{v}"

    def with_version(self, version: int) -> "VibrationName":
        return replace(self, version=version)

    def parameters(self) -> dict:
        return {"pressure_bar": self.pressure_bar, "displacement_deg": self.displacement_deg,
                "version": self.version}


@dataclass(frozen=True)
class ArmName:
    """``arm-sequence``, ``arm-step<deg>``, ``arm-sine<deg>`` (``m`` = minus) ``[v<n>]``."""

    kind: str
    target_deg: float | None = None
    version: int | None = None

    rig = "arm"
    suffix = ""

    @property
    def protocol(self) -> str:
        return f"arm-{self.kind}"

    @property
    def base(self) -> str:
        if self.target_deg is None:
            return f"arm-{self.kind}"
        sign = "m" if self.target_deg < 0 else ""
        return f"arm-{self.kind}{sign}{_fmt_number(abs(self.target_deg))}"

    def format(self) -> str:
        v = f"v{self.version}" if self.version is not None else ""
        return f"{self.base}{v}"

    def with_version(self, version: int) -> "ArmName":
        return replace(self, version=version)

    def parameters(self) -> dict:
        return {"kind": self.kind, "target_deg": self.target_deg, "version": self.version}

    @property
    def pressure_bar(self) -> float:
        return 0.0  # the arm's supply is the configured one, below the muscles' rating


ExperimentName = RunningName | VibrationName | ArmName


def parse(text: str) -> ExperimentName:
    """Parse a name; raises :class:`NameError_` with one line saying what is wrong."""
    name = text.strip()
    if not name:
        raise NameError_(f"empty experiment name; allowed: {GRAMMAR}")
    if name.startswith("arm"):
        m = _ARM.match(name)
        if not m:
            raise NameError_(f"not an arm experiment name: {name!r}; allowed: arm-sequence, arm-step<deg>, "
                             f"arm-sine<deg> (m for minus, up to {MAX_ARM_DEG:g} deg), optional v<n>")
        kind = m["kind"]
        version = _check_version(m["v"], name)
        if kind == "sequence":
            if m["deg"] or m["m"]:
                raise NameError_(f"{name}: arm-sequence takes no angle")
            return ArmName(kind, None, version)
        if not m["deg"]:
            raise NameError_(f"{name}: arm-{kind} needs a target angle, e.g. arm-{kind}20 or arm-{kind}m20")
        deg = float(m["deg"]) * (-1 if m["m"] else 1)
        if abs(deg) > MAX_ARM_DEG:
            raise NameError_(f"{name}: target {deg:g} deg; allowed: -{MAX_ARM_DEG:g} to {MAX_ARM_DEG:g} deg "
                             f"(the arm reaches +-{MAX_ANGLE_DEG:.1f} deg at most)")
        return ArmName(kind, deg, version)
    m = _RUNNING.match(name)
    if m:
        p = _check_pressure(m["p"], name)
        digits = m["a"]
        setting = float(digits[0] + ("." + digits[1:] if len(digits) > 1 else ""))
        if setting > MAX_SETTING:
            raise NameError_(f"{name}: half-disc setting a{digits} = {setting:g}; allowed: a0 to a25 (0 to {MAX_SETTING:g}, beta 0 to 80 deg)")
        sp = int(m["sp"])
        if sp > 100:
            raise NameError_(f"{name}: spindle opening sp{m['sp']} %; allowed: sp0 to sp100")
        suffix = m["suffix"] or ""
        if suffix and suffix not in SUFFIXES:
            raise NameError_(f"{name}: unknown suffix {suffix!r}; allowed: {', '.join(SUFFIXES)}")
        return RunningName(p, setting, sp, _check_version(m["v"], name), suffix)
    m = _VIBRATION.match(name)
    if m:
        p = _check_pressure(m["p"], name)
        d = int(m["a"])
        if not 0 < d < 180:
            raise NameError_(f"{name}: displacement a{m['a']} deg; allowed: 1 to 179 deg (at 180 deg the crank is at its other dead point)")
        return VibrationName(p, d, _check_version(m["v"], name))
    if "sp" in name:
        raise NameError_(f"not a running-test name: {name!r}; allowed: {GRAMMAR}")
    raise NameError_(f"not an experiment name: {name!r}; allowed: {GRAMMAR}")


def existing_versions(out_dir: Path, base: str) -> list[int]:
    """Versions of ``base`` that already have a run file in ``out_dir``."""
    pattern = re.compile(rf"^{re.escape(base)}v(\d+)\.h5$")
    if not out_dir.is_dir():
        return []
    return sorted(int(m[1]) for p in out_dir.iterdir() if (m := pattern.match(p.name)))


def next_version(out_dir: Path, base: str) -> int:
    versions = existing_versions(out_dir, base)
    return (versions[-1] + 1) if versions else 1
