"""Ring-downs: logarithmic decrement, Lehr damping and natural frequency.

Arrays in, dataclasses out; no file I/O (docs/cli.md "Analyzing").
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np
from scipy import signal


def log_decrement(x_n: float, x_nk: float, k: int) -> float:
    """``theta = (1/k) ln(x_n / x_(n+k))`` between two peaks ``k`` periods apart."""
    if k < 1:
        raise ValueError("k must be >= 1")
    if x_n <= 0 or x_nk <= 0:
        raise ValueError("peaks must be positive")
    return math.log(x_n / x_nk) / k


def damping_ratio(theta: float) -> float:
    """Lehr's damping ratio ``D = theta / sqrt(4 pi^2 + theta^2)``."""
    return theta / math.sqrt(4.0 * math.pi**2 + theta**2)


def natural_frequency(t_n: float, t_nk: float, k: int) -> float:
    """``f = k / (t_(n+k) - t_n)`` [Hz]."""
    if t_nk <= t_n:
        raise ValueError("the later peak must come later")
    return k / (t_nk - t_n)


@functools.lru_cache(maxsize=32)
def _butter_sos(order: int, cutoff_hz: float, fs: float) -> np.ndarray:
    """The filter's design, once per (order, cutoff, rate): a long recording is filtered in chunks."""
    sos = signal.butter(order, cutoff_hz, fs=fs, output="sos")
    return sos


def lowpass(x: np.ndarray, fs: float, cutoff_hz: float = 200.0, order: int = 4) -> np.ndarray:
    """Zero-phase Butterworth low-pass (``sosfiltfilt``), the lab's 200 Hz by default."""
    if cutoff_hz >= fs / 2:
        return np.asarray(x, dtype=float)
    sos = _butter_sos(order, float(cutoff_hz), float(fs))
    if len(x) <= 3 * (2 * sos.shape[0] + 1):
        return np.asarray(x, dtype=float)
    return signal.sosfiltfilt(sos, x)


def noise_rms(x: np.ndarray) -> float:
    """Robust noise level of a signal from its first differences (MAD, Gaussian-scaled)."""
    if len(x) < 3:
        return 0.0
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / math.sqrt(2.0))


def dominant_frequency(x: np.ndarray, fs: float, fmin: float = 0.5) -> float | None:
    """Frequency of the largest spectral peak above ``fmin`` (Hann window)."""
    n = len(x)
    if n < 16:
        return None
    spec = np.abs(np.fft.rfft((x - np.mean(x)) * np.hanning(n)))
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    ok = freqs >= fmin
    if not ok.any() or spec[ok].max() <= 0:
        return None
    i = np.flatnonzero(ok)[np.argmax(spec[ok])]
    if 0 < i < len(spec) - 1:  # parabolic interpolation of the peak
        a, b, c = np.log(spec[i - 1:i + 2] + 1e-300)
        denom = a - 2 * b + c
        if denom != 0:
            return float((i + 0.5 * (a - c) / denom) * fs / n)
    return float(freqs[i])


@dataclass(frozen=True)
class Spectrum:
    freqs_hz: np.ndarray
    amplitude: np.ndarray
    peak_freqs_hz: np.ndarray


#: a spectral peak counts if it stands this many times above the spectrum's median (the noise
#: floor): white noise's highest bin is about 3 times its median over a few thousand bins, a
#: ring-down's fundamental 30 to 500 times (p5a20 to p8a40 on the simulated rig)
PEAK_OVER_FLOOR = 6.0


def spectrum(x: np.ndarray, fs: float, n_peaks: int = 5, fmax_hz: float = 200.0) -> Spectrum:
    """Amplitude spectrum (Hann window) with its strongest peaks below ``fmax_hz`` that stand
    :data:`PEAK_OVER_FLOOR` times above its median (none in a signal of noise alone)."""
    n = len(x)
    w = np.hanning(n)
    amp = 2.0 * np.abs(np.fft.rfft((x - np.mean(x)) * w)) / max(w.sum(), 1e-300)
    freqs = np.fft.rfftfreq(n, 1.0 / fs)
    keep = freqs <= fmax_hz
    freqs, amp = freqs[keep], amp[keep]
    if len(amp) < 3:
        return Spectrum(freqs, amp, np.empty(0))
    idx, props = signal.find_peaks(amp, prominence=0.05 * amp.max(), height=PEAK_OVER_FLOOR * np.median(amp))
    order = np.argsort(props["prominences"])[::-1][:n_peaks]
    return Spectrum(freqs, amp, np.sort(freqs[idx[order]]))


def _frequency_estimate(y: np.ndarray, fs: float, threshold: float, cutoff_hz: float | None) -> float | None:
    """The ring's frequency, roughly (it spaces the peaks): from its swings' zero crossings
    without the low-pass's ends, where the zero-phase filter follows the raw samples, noise and
    all; else the spectrum's peak."""
    ends = min(len(y) // 4, int(FILTER_EDGE_PERIODS * fs / cutoff_hz)) if cutoff_hz else 0
    f_est = _crossing_frequency(y[ends:len(y) - ends], fs, threshold)
    if f_est is None:
        f_est = dominant_frequency(y, fs, fmin=max(0.5, 3.0 * fs / len(y)))
    return f_est


def _crossing_frequency(y: np.ndarray, fs: float, threshold: float) -> float | None:
    """Frequency from the upward zero crossings of the swings that run from below ``-threshold``
    to above ``threshold`` (a Schmitt trigger): the noise about zero while the shaft sticks
    crosses zero many times, but never both thresholds, so it does not count as a period."""
    loud = np.flatnonzero(np.abs(y) > threshold)
    if loud.size < 2:
        return None
    side = y[loud] > 0
    rise = np.flatnonzero(~side[:-1] & side[1:])   # below -threshold, next above +threshold
    if rise.size < 2:
        return None
    up = np.flatnonzero((y[:-1] < 0) & (y[1:] >= 0))
    # each such swing's last upward zero crossing before it is above the threshold
    cross = up[np.searchsorted(up, loud[rise + 1]) - 1]
    return float(fs / np.median(np.diff(cross)))


@dataclass(frozen=True)
class RingDown:
    """Result of :func:`analyze_ringdown`. Figures are None when they could not be found."""

    theta: float | None                 # least-squares fit of ln(peak) against period number
    theta_two_point: float | None       # the lab's method: first and last peak used
    damping_ratio: float | None
    frequency_hz: float | None
    n_periods: int                      # k: periods between the first and last peak used
    peak_times_s: np.ndarray = field(default_factory=lambda: np.empty(0))
    peak_values: np.ndarray = field(default_factory=lambda: np.empty(0))
    used: np.ndarray = field(default_factory=lambda: np.empty(0, bool))
    baseline: float = 0.0
    stick_time_s: float | None = None   # where the oscillation ends in a stick (None: it does not)
    polarity: int = 1                   # the side of the peaks: +1 the maxima, -1 the minima (values keep their sign)
    envelope_a0: float | None = None    # fitted envelope a0 * exp(-theta * f * (t - t0))
    envelope_t0: float | None = None
    min_peaks: int = 2                  # the fewest usable peaks the figures were asked to come from


#: the fewest peaks a decrement is taken from: two, one period apart, as the lab's formula needs
#: (a heavily damped ring-down, theta above 1, has no more above the noise) when the second
#: stands :data:`CLEAR` times the noise threshold clear
MIN_PEAKS = 2
#: how far above the noise threshold a peak is "well clear" of it (the lab's two-point decrement
#: ends at the last such peak; a decrement from two peaks needs its second one so) [1]
CLEAR = 3.0
#: how much of a period a peak must have after it before the recording's end [periods]
EDGE_PERIODS = 0.25
#: how much of each end of a filtered recording the period estimate leaves out, in periods of the
#: low-pass's cut-off (10 ms at 200 Hz): there the zero-phase filter follows the raw samples [1]
FILTER_EDGE_PERIODS = 2.0
#: the span at a recording's beginning its rest level is taken from [s]
REST_S = 0.05


def analyze_ringdown(t: np.ndarray, x: np.ndarray, *, fs: float | None = None,
                     cutoff_hz: float | None = 200.0, min_snr: float = 8.0,
                     min_peaks: int = MIN_PEAKS, rest_level: float | None = None,
                     first_swing: bool = False) -> RingDown:
    """Log decrement, damping and frequency of a ring-down ``x(t)`` (e.g. speed in rpm).

    Steps: zero-phase low-pass; baseline: ``rest_level`` (the sensor's reading at rest, when
    the recording shows the shaft at rest before it moved), else from the tail; peaks one period
    apart (the period from the spectrum); peaks below ``min_snr`` times the noise
    are not used, nor those after the oscillation ends in a stick (Coulomb
    friction: the peaks stop shrinking geometrically, the signal goes flat), nor one less
    than a quarter period before the recording's end (the filter's edge, a cut mid-swing).
    With ``first_swing`` the peaks are those on the side of the largest swing, maxima or
    minima (a release: its first swing is its largest, and the lab's decrement starts from
    it), so the figures do not depend on the sign of the signal; else the maxima.
    """
    t = np.asarray(t, dtype=float)
    x = np.asarray(x, dtype=float)
    if fs is None:
        fs = 1.0 / np.median(np.diff(t)) if len(t) > 1 else 1.0
    empty = RingDown(None, None, None, None, 0)
    if len(x) < 16:
        return empty
    noise = noise_rms(x)
    y = lowpass(x, fs, cutoff_hz) if cutoff_hz else x
    baseline = float(np.median(y[-max(8, len(y) // 10):])) if rest_level is None else rest_level
    # the filter lowers white noise by sqrt(bandwidth ratio)
    noise_f = noise * math.sqrt(min(1.0, 2.0 * (cutoff_hz or fs / 2) / fs)) if cutoff_hz else noise
    threshold = max(min_snr * noise_f, 1e-12)
    f_est = _frequency_estimate(y - baseline, fs, threshold, cutoff_hz)
    if f_est is None or f_est <= 0:
        return RingDown(None, None, None, None, 0, baseline=baseline)
    # the offset: mean over the last whole periods (or the flat tail after a stick)
    span = int(round(2 * fs / f_est))
    if len(y) > 3 * span and rest_level is None:
        baseline = float(np.mean(y[-span:]))
    y = y - baseline
    polarity = _largest_swing_sign(y) if first_swing else 1
    y = polarity * y
    idx, stick = _peaks_and_stick(t, y, fs / f_est, threshold)
    peaks_t, peaks_v = t[idx], y[idx]
    used = _usable_peaks(peaks_t, peaks_v, stick)
    if used.sum() == 2 and peaks_v[np.flatnonzero(used)[1]] < CLEAR * threshold:
        used[np.flatnonzero(used)[1]] = False   # two peaks only with the second well clear of the noise
    if used.sum() < min_peaks:
        return RingDown(None, None, None, None, 0, peak_times_s=peaks_t, peak_values=polarity * peaks_v,
                        used=used, baseline=baseline, stick_time_s=stick, polarity=polarity, min_peaks=min_peaks)
    return _fit_peaks(peaks_t, peaks_v, used, baseline, stick, threshold, polarity, min_peaks)


def _peaks_and_stick(t: np.ndarray, y: np.ndarray, period: float, threshold: float):
    """The maxima of ``y`` one ``period`` [samples] apart above ``threshold``, and where the
    oscillation ends in a stick (None: it does not)."""
    idx, _ = signal.find_peaks(y, distance=max(1, int(0.6 * period)), height=threshold)
    # a peak needs a quarter period of signal after it to be one: at the recording's end the
    # zero-phase filter's edge (or a cut mid-swing) makes maxima that are not
    idx = idx[idx < len(y) - int(EDGE_PERIODS * period)]
    # the oscillation ends where |y| stays below the threshold for good
    above = np.flatnonzero(np.abs(y) > threshold)
    stick = float(t[above[-1]]) if above.size and above[-1] < len(y) - int(0.5 * period) else None
    return idx, stick


def _largest_swing_sign(y: np.ndarray) -> int:
    """+1 or -1: the sign of ``y``'s largest excursion (a release's first swing; neither a
    small disturbance before it nor the zero-phase filter's ringing ahead of it)."""
    return 1 if y.size == 0 or y[np.argmax(np.abs(y))] > 0 else -1


def rest_level(x: np.ndarray, fs: float, rest_rpm: float = 20.0) -> float | None:
    """The speed signal's level while the shaft rests, from ``x`` (its first samples, before
    anything moved): their median, if they are at rest (within ``rest_rpm`` of zero, and
    their 1 ms means within ``rest_rpm`` of each other); else None."""
    per = max(1, int(round(1e-3 * fs)))
    n = (len(x) // per) * per
    if n < 5 * per:
        return None
    means = np.asarray(x[:n], dtype=float).reshape(-1, per).mean(axis=1)
    level = float(np.median(means))
    if abs(level) > rest_rpm or float(np.ptp(means)) > rest_rpm:
        return None
    return level


def _usable_peaks(peaks_t: np.ndarray, peaks_v: np.ndarray, stick: float | None) -> np.ndarray:
    """Which peaks the figures use: none after the stick, none after the Coulomb friction's
    faster than geometric drop."""
    used = np.ones(len(peaks_t), bool)
    if stick is not None:
        used &= peaks_t <= stick
    # with Coulomb friction the last peaks drop faster than geometric: stop where the
    # ratio of successive peaks falls well below the median ratio
    if used.sum() >= 4:
        v = peaks_v[used]
        ratios = v[1:] / v[:-1]
        med = np.median(ratios)
        bad = np.flatnonzero(ratios < 0.5 * med)
        if bad.size:
            cut = np.flatnonzero(used)[bad[0] + 1]
            used[cut:] = False
    return used


def _fit_peaks(peaks_t: np.ndarray, peaks_v: np.ndarray, used: np.ndarray, baseline: float,
               stick: float | None, threshold: float, polarity: int = 1, min_peaks: int = MIN_PEAKS) -> RingDown:
    """The figures from the used peaks (``peaks_v`` positive: the signal times ``polarity``):
    the decrement fitted over all and the lab's two-point one."""
    ut, uv = peaks_t[used], peaks_v[used]
    # period numbers from the times (robust to a missed peak)
    period = np.median(np.diff(ut))
    k = np.rint((ut - ut[0]) / period).astype(int)
    # ln(peak) has an error of about noise / peak: weight each peak by its size
    slope, intercept = np.polyfit(k, np.log(uv), 1, w=uv / uv.max())
    theta = float(-slope)
    n_periods = int(k[-1])
    # the lab's two-point method, from the first peak to the last one well clear of the noise
    clear = np.flatnonzero(uv >= CLEAR * threshold)
    last = clear[-1] if clear.size and k[clear[-1]] >= 1 else len(uv) - 1
    theta2 = log_decrement(uv[0], uv[last], int(k[last])) if k[last] >= 1 else None
    ft, _ = np.polyfit(k, ut, 1, w=uv / uv.max())
    freq = float(1.0 / ft) if ft > 0 else None
    return RingDown(theta, theta2, damping_ratio(theta), freq, n_periods, peak_times_s=peaks_t,
                    peak_values=polarity * peaks_v, used=used, baseline=baseline, stick_time_s=stick,
                    polarity=polarity, envelope_a0=polarity * float(math.exp(intercept)),
                    envelope_t0=float(ut[0]), min_peaks=min_peaks)
