"""Streams that describe their data (in the manner of ophyd-async's ``describe()``).

A stream's :meth:`describe` says, for each row it delivers, the dataset it becomes in
a run file: name, units, dtype, per-sample shape, rate, where it comes from, the
attributes to store, and ``scale``/``offset`` (the recorded value is
``scale * reading + offset``: a calibrated channel is recorded in its physical units).
The runner writes what is described; it never guesses from role names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from .rigs import RIGS
from .wiring import Wiring


@dataclass(frozen=True)
class DataDescriptor:
    """One recorded signal: its dataset ``name`` and what its values are."""

    name: str
    units: str
    sample_rate_hz: float
    source: str
    dtype: str = "<f4"
    #: the shape of one sample (``()``: a scalar per sample)
    shape: tuple[int, ...] = ()
    attrs: tuple[tuple[str, Any], ...] = ()
    scale: float = 1.0
    offset: float = 0.0

    @property
    def identity(self) -> bool:
        """True when the reading is recorded as it is."""
        return self.scale == 1.0 and self.offset == 0.0


def describe_channels(wiring: Wiring, roles: tuple[str, ...], rate: float) -> list[DataDescriptor]:
    """The descriptors of the analog roles ``roles`` as wired: a role the rig's facts name
    (``SIGNAL_NAMES``, e.g. the tacho as ``tacho_v``) under that name with the facts' attributes
    and dtype (``SIGNAL_DTYPES``; single precision unless named);
    any other as ``<role>_<units>`` with its calibration (``volts_scale``, ``volts_offset``)."""
    facts = RIGS.get(wiring.rig)
    named: dict[str, str] = getattr(facts, "SIGNAL_NAMES", {})
    dtypes: dict[str, str] = getattr(facts, "SIGNAL_DTYPES", {})
    out = []
    for role in roles:
        ch = wiring.channels[role]
        scale, offset = (ch.scale, ch.offset) if ch.calibrated else (1.0, 0.0)
        if role in named:
            attrs = tuple(facts.signal_attrs(role, wiring)) if facts is not None else ()
            out.append(DataDescriptor(named[role], ch.units, rate, role, dtype=dtypes.get(role, "<f4"),
                                      attrs=attrs, scale=scale, offset=offset))
        else:
            out.append(DataDescriptor(f"{role}_{ch.units.lower()}", ch.units, rate, role,
                                      attrs=(("volts_scale", ch.scale), ("volts_offset", ch.offset)),
                                      scale=scale, offset=offset))
    return out


def describe_stream(stream: Any, wiring: Wiring) -> list[DataDescriptor]:
    """What a stream describes, or (a plug-in stream without ``describe()``) its channels'."""
    own = getattr(stream, "describe", None)
    if callable(own):
        return list(own())
    return describe_channels(wiring, tuple(stream.roles), float(stream.sample_rate_hz))
