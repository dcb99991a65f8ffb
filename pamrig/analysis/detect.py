"""The instants of a run found in the speed signal alone (arrays in, dataclasses out).

For recordings that do not carry pamrig's events (imports, other loggers, runs whose
steady phase was never reached). The rules follow what the runner does on line:

- **start**: where the speed leaves rest. Rest is the level of the first blocks; the
  speed has left it when a 1 ms block mean is more than :data:`START_RPM` (20 rpm, the
  vibration test's trigger level) or 10 times the rest noise away; the start is then
  walked back, on the 200 Hz low-passed speed, to the last sample within 3 times the
  low-passed noise of rest. What the signal cannot show is the time between the
  optocoupler supply going on and the shaft moving (valve and muscle filling, the shaft
  leaving its dead point): the detected start is the motion's onset, 15-40 ms after the
  runner's ``start`` on the simulated rig (docs/cli.md).
- **steady window**: the longest span of blocks whose means stay within
  ``tolerance`` (1 %, the runner's) of each other: ``max - min <= tolerance * (max +
  min) / 2``, every block above 30 rpm (the runner's floor). A block spans whole
  revolutions (at least 0.1 s, at least two revolutions of the running speed), so the
  ripple does not move its mean.
- **switch-off**: the last decay to the run-out: the first time after the running part
  that the speed falls back to rest or reverses, walked back to the last 1 ms block at or
  above the running level (the steady mean, else the largest revolution mean before it).
- **release / trigger** (vibration test): ``trigger`` where the low-passed speed first
  differs from rest by more than ``trigger_rpm`` (the runner's 20 rpm); ``release``
  where it left rest (walked back as for the start).

The signal may be any sliceable 1-D array (numpy, an HDF5 dataset, a memory map): it is
read in chunks, so a recording of any length is detected in bounded memory.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .ringdown import lowpass

#: the speed has left rest when it is this far from it [rpm] (the runner's trigger level)
START_RPM = 20.0
#: a steady block's mean must be above this [rpm] (the runner's floor)
MIN_STEADY_RPM = 30.0
#: fine block for the coarse search [s]
FINE_S = 0.001
#: samples read at once
CHUNK_SAMPLES = 1 << 20


def block_means(x, n_block: int, scale: float = 1.0) -> np.ndarray:
    """Means of consecutive blocks of ``n_block`` samples of ``scale * x`` (a last partial
    block is left out), read chunk by chunk."""
    n = len(x)
    nb = n // n_block
    out = np.empty(nb)
    per = max(1, CHUNK_SAMPLES // n_block)
    for b0 in range(0, nb, per):
        b1 = min(nb, b0 + per)
        seg = np.asarray(x[b0 * n_block:b1 * n_block], dtype=float)
        out[b0:b1] = seg.reshape(b1 - b0, n_block).mean(axis=1) * scale
    return out


def longest_steady_span(means: np.ndarray, tolerance: float, min_level: float = MIN_STEADY_RPM,
                        lo: int = 0, hi: int | None = None) -> tuple[int, int] | None:
    """``(i, j)``: the longest run ``means[i:j]`` (within ``lo:hi``) with every value above
    ``min_level`` and ``max - min <= tolerance * (max + min) / 2``; None if no run of two.

    Two pointers with monotonic queues: O(n).
    """
    hi = len(means) if hi is None else min(hi, len(means))
    best = None
    qmax: deque[int] = deque()
    qmin: deque[int] = deque()
    i = lo
    for j in range(lo, hi):
        v = means[j]
        if not (v > min_level and math.isfinite(v)):
            qmax.clear(); qmin.clear()
            i = j + 1
            continue
        while qmax and means[qmax[-1]] <= v:
            qmax.pop()
        qmax.append(j)
        while qmin and means[qmin[-1]] >= v:
            qmin.pop()
        qmin.append(j)
        while True:
            mx, mn = means[qmax[0]], means[qmin[0]]
            if mx - mn <= tolerance * (mx + mn) / 2:
                break
            i += 1
            while qmax[0] < i:
                qmax.popleft()
            while qmin[0] < i:
                qmin.popleft()
        if j + 1 - i >= 2 and (best is None or j + 1 - i > best[1] - best[0]):
            best = (i, j + 1)
    return best


@dataclass(frozen=True)
class Rest:
    """The level and noise of the speed before anything moves."""

    level_rpm: float
    noise_rpm: float      # of the 1 ms block means
    n_fine: int           # fine blocks of rest at the start of the recording


def _rest(fine: np.ndarray, first_s: float = 0.05) -> Rest | None:
    n0 = max(5, int(round(first_s / FINE_S)))
    head = fine[:n0]
    if len(head) < 5:
        return None
    level = float(np.median(head))
    d = np.diff(head)
    noise = float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))
    threshold = max(START_RPM, 10.0 * noise)
    away = np.flatnonzero(np.abs(fine - level) > threshold)
    return Rest(level, noise, int(away[0]) if away.size else len(fine))


def samples(t_s: float, fs: float) -> int:
    """The whole number of samples nearest to ``t_s`` seconds at ``fs``: the same for a rate
    written to 8 digits (46999.9996 Hz) as for the rate itself (47000 Hz), where
    ``int(t_s * fs)`` would give one sample less."""
    return int(round(t_s * fs))


def block_index(t_s: float, block_s: float) -> int:
    """The block (of ``block_s`` seconds) holding the time ``t_s``, which may stand a
    rounding error before the block's first sample."""
    return int(math.floor(t_s / block_s + 1e-9))


def _onset(x, fs: float, scale: float, i_away: int, rest_level: float, back_s: float = 0.2) -> float:
    """The time where the speed left rest, walked back from ``i_away`` (a sample index
    already clear of rest) on the 200 Hz low-passed speed."""
    a = max(0, i_away - samples(back_s, fs))
    b = min(len(x), i_away + samples(0.02, fs))
    y = lowpass(np.asarray(x[a:b], dtype=float) * scale, fs, 200.0)
    k = i_away - a
    quiet = y[:max(8, k // 2)] - rest_level
    noise = float(np.std(quiet)) if len(quiet) > 8 else 0.0
    band = max(3.0 * noise, 0.2)
    near = np.flatnonzero(np.abs(y[:k + 1] - rest_level) <= band)
    j = int(near[-1]) if near.size else 0
    return (a + j) / fs


@dataclass(frozen=True)
class RunningEvents:
    """Instants of a running test found in the signal [s]; None where not found."""

    start_s: float | None
    steady_from_s: float | None
    steady_to_s: float | None
    switch_off_s: float | None
    rest_rpm: float | None = None
    steady_rpm: float | None = None   # the mean of the steady window's blocks
    block_s: float | None = None      # the steady search's block


def detect_running(x, fs: float, scale: float = 1.0, *, tolerance: float = 0.01,
                   start_s: float | None = None, switch_off_s: float | None = None) -> RunningEvents:
    """Start, steady window and switch-off of a running test in the speed ``scale * x``.

    ``start_s`` / ``switch_off_s``: instants already known (from the file's events): they
    are kept, and bound the search for the others.
    """
    n_fine = max(1, samples(FINE_S, fs))
    fine = block_means(x, n_fine, scale)
    fdt = n_fine / fs
    if len(fine) < 10:
        return RunningEvents(start_s, None, None, switch_off_s)
    rest = _rest(fine)
    rest_level = rest.level_rpm if rest else None
    # start
    if start_s is None and rest is not None and 0 < rest.n_fine < len(fine):
        start_s = _onset(x, fs, scale, rest.n_fine * n_fine, rest.level_rpm)
    i_start = block_index(start_s, fdt) if start_s is not None else 0
    i_stop = block_index(switch_off_s, fdt) if switch_off_s is not None else len(fine)
    # the steady search's block: whole revolutions of the running speed
    running = fine[i_start:i_stop]
    if not running.size:
        return RunningEvents(start_s, None, None, switch_off_s, rest_level)
    level = float(np.percentile(running, 90))
    rev_s = 60.0 / level if level > MIN_STEADY_RPM else 0.1
    k_rev = max(1, math.ceil(0.1 / rev_s), 2)
    per = max(1, int(round(k_rev * rev_s / fdt)))
    steady_from, steady_to, steady_rpm = _steady_window(fine, i_start, i_stop, per, fdt, tolerance)
    if switch_off_s is None and rest_level is not None:
        switch_off_s = _switch_off(fine, i_start, per, fdt, rest_level, steady_to, steady_rpm)
    if steady_to is not None and switch_off_s is not None:
        steady_to = min(steady_to, switch_off_s)
    return RunningEvents(start_s, steady_from, steady_to, switch_off_s, rest_level, steady_rpm,
                         k_rev * rev_s)


def _steady_window(fine: np.ndarray, i_start: int, i_stop: int, per: int, fdt: float,
                   tolerance: float) -> tuple[float | None, float | None, float | None]:
    """The longest steady span of the means of ``per`` fine blocks between start and stop:
    from, to [s] and its mean speed [rpm], or None each."""
    nb = (i_stop - i_start) // per
    if nb < 2:
        return None, None, None
    coarse = fine[i_start:i_start + nb * per].reshape(nb, per).mean(axis=1)
    span = longest_steady_span(coarse, tolerance)
    if span is None:
        return None, None, None
    i, j = span
    return (i_start + i * per) * fdt, (i_start + j * per) * fdt, float(coarse[i:j].mean())


def _switch_off(fine: np.ndarray, i_start: int, per: int, fdt: float, rest_level: float,
                steady_to: float | None, steady_rpm: float | None) -> float | None:
    """The switch-off: where the last decay to the run-out leaves the running level [s]."""
    if steady_to is not None:
        i_run, run_level = int(round(steady_to / fdt)), steady_rpm
    else:
        smooth = np.convolve(fine[i_start:], np.ones(per) / per, mode="same") if per > 1 else fine[i_start:]
        i_peak = int(np.argmax(smooth)) if smooth.size else 0
        i_run, run_level = i_start + i_peak, float(smooth[i_peak]) if smooth.size else None
    after = np.flatnonzero(fine[i_run:] < rest_level + START_RPM)
    if after.size and run_level is not None and run_level > MIN_STEADY_RPM:
        i_back = i_run + int(after[0])
        above = np.flatnonzero(fine[:i_back] >= run_level)
        if above.size and above[-1] >= i_start:
            return (int(above[-1]) + 1) * fdt
    return None


@dataclass(frozen=True)
class VibrationEvents:
    """Release (the shaft leaves rest) and trigger of a vibration test [s]; None if not found."""

    release_s: float | None
    trigger_s: float | None
    rest_rpm: float | None = None


def detect_vibration(x, fs: float, scale: float = 1.0, *, trigger_rpm: float = START_RPM) -> VibrationEvents:
    """Where the ring-down of a vibration test begins, in the speed ``scale * x``."""
    n_fine = max(1, samples(FINE_S, fs))
    fine = block_means(x, n_fine, scale)
    rest = _rest(fine)
    if rest is None or not 0 < rest.n_fine < len(fine):
        return VibrationEvents(None, None, rest.level_rpm if rest else None)
    i_away = rest.n_fine * n_fine
    a = max(0, i_away - samples(0.2, fs))
    b = min(len(x), i_away + samples(0.02, fs))
    y = lowpass(np.asarray(x[a:b], dtype=float) * scale, fs, 200.0) - rest.level_rpm
    over = np.flatnonzero(np.abs(y) > trigger_rpm)
    trigger = (a + int(over[0])) / fs if over.size else None
    release = _onset(x, fs, scale, i_away, rest.level_rpm)
    return VibrationEvents(release, trigger, rest.level_rpm)
