"""Facts of the NI USB-6009 (NI's specifications), shared by the configuration checks,
the NI-DAQmx backend and the simulated ADC."""

from __future__ import annotations

#: aggregate sample rate over all analog inputs [S/s]
MAX_AGGREGATE_RATE_HZ = 48_000.0
#: analog-input ranges, differential [+-V]
DIFF_RANGES_V = (1.0, 1.25, 2.0, 2.5, 4.0, 5.0, 10.0, 20.0)
#: analog-input range, single-ended (RSE, NRSE) [+-V]
RSE_RANGES_V = (10.0,)
#: resolution of the analog inputs in differential mode [bits]
ADC_BITS = 14


def ranges_v(terminal: str) -> tuple[float, ...]:
    """The input ranges of a terminal configuration (``diff``, ``rse``, ``nrse``)."""
    return DIFF_RANGES_V if terminal == "diff" else RSE_RANGES_V
