import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from pamrig.analysis import (analyze_ringdown, damping_ratio, log_decrement, natural_frequency,
                             steady_state)


def test_the_labs_worked_example_p7a40v1():
    theta = log_decrement(641.2, 14.92, 8)
    assert theta == pytest.approx(0.4701, abs=1e-4)
    assert damping_ratio(theta) == pytest.approx(0.0746, abs=1e-4)
    assert natural_frequency(0.09889, 0.5734, 8) == pytest.approx(16.9, abs=0.05)


def _ringdown(d, f, fs=47000.0, amp=600.0, noise=1.0, offset=1.0, duration=None, seed=0):
    wn = 2 * math.pi * f / math.sqrt(1 - d * d)
    wd = wn * math.sqrt(1 - d * d)
    duration = duration or min(3.0, 6.0 / (d * wn))
    t = np.arange(int(duration * fs)) / fs
    x = amp * np.exp(-d * wn * t) * np.sin(wd * t)
    rng = np.random.default_rng(seed)
    return t, x + offset + rng.normal(0, noise, t.size)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.02, 0.25), st.floats(3.0, 25.0), st.integers(0, 1000))
def test_recovers_damping_and_frequency_of_noisy_ringdowns(d, f, seed):
    t, x = _ringdown(d, f, seed=seed)
    r = analyze_ringdown(t, x)
    assert r.damping_ratio == pytest.approx(d, rel=0.04)
    assert r.frequency_hz == pytest.approx(f, rel=0.01)
    assert r.n_periods >= 2
    # the lab's two-point method leans on the smallest peak used: looser
    theta = 2 * math.pi * d / math.sqrt(1 - d * d)
    assert r.theta_two_point == pytest.approx(theta, rel=0.15)


def test_coulomb_stick_is_detected_and_its_peaks_not_used():
    f, d = 10.0, 0.05
    t, x = _ringdown(d, f, noise=0.5, offset=0.0, duration=2.0)
    # friction stops the shaft after 0.8 s: flat from there
    x = np.where(t < 0.8, x, 0.0) + np.random.default_rng(1).normal(0, 0.5, t.size) * (t >= 0.8)
    r = analyze_ringdown(t, x)
    assert r.stick_time_s == pytest.approx(0.8, abs=0.1)
    assert np.all(r.peak_times_s[r.used] < 0.8)
    assert r.damping_ratio == pytest.approx(d, rel=0.05)


def test_the_noise_of_a_stick_does_not_set_the_period():
    """A run-out that sticks, its noise crossing zero for seconds, and a small creep that
    lifts the signal above the threshold later (seen at 5 kS/s in a p5a05sp43 run-out: the
    noise's crossings made the period 10 ms, f 97 Hz instead of 2.9)."""
    f, d, fs = 3.0, 0.06, 5000.0
    t, x = _ringdown(d, f, fs=fs, noise=0.0, offset=0.0, amp=200.0, duration=5.0)
    x = np.where(t < 2.0, x, 0.0) + np.random.default_rng(2).normal(0, 1.0, t.size)
    x += 12.0 * np.exp(-0.5 * ((t - 4.5) / 0.01) ** 2)   # a creep, above 8x the noise
    r = analyze_ringdown(t, x, fs=fs)
    assert r.frequency_hz == pytest.approx(f, rel=0.02)
    assert r.damping_ratio == pytest.approx(d, rel=0.1)


def test_the_filters_ends_do_not_set_the_period():
    """A two-swing release at 5 kS/s whose last raw samples stand out of the noise: there the
    zero-phase filter follows them above the threshold, which made one swing of the whole
    record (a period of 1.5 s: the second peak out of reach, no figures; seen in a p5a18 run)."""
    d, f, fs = 0.232, 9.7, 5000.0
    t, x = _release(d, f, fs=fs, amp=150.0, noise=0.0, duration=1.6)
    stick = 0.05 + 1.5 / f   # the shaft stops after its second swing back
    x = np.where(t < stick, x, 0.0) + np.random.default_rng(8).normal(0, 1.4, t.size)
    x[-2:] += 8.0
    t, x = t[t >= 0.05], x[t >= 0.05]
    r = analyze_ringdown(t, x, fs=fs, first_swing=True)
    assert r.frequency_hz == pytest.approx(f, rel=0.05)
    assert r.theta == pytest.approx(2 * math.pi * d / math.sqrt(1 - d * d), rel=0.1)


def _release(d, f, fs=47000.0, amp=300.0, noise=0.3, sign=-1.0, duration=1.0):
    """A release from rest: flat, then a swing of sign ``sign`` first (the speed of a shaft let go)."""
    wn = 2 * math.pi * f / math.sqrt(1 - d * d)
    wd = wn * math.sqrt(1 - d * d)
    t = np.arange(int(duration * fs)) / fs
    tr = np.clip(t - 0.05, 0.0, None)
    x = sign * amp * np.exp(-d * wn * tr) * np.sin(wd * tr) * (t >= 0.05)
    return t, x + np.random.default_rng(3).normal(0, noise, t.size)


def _dry_release(f=10.0, d=0.03, amp_deg=20.0, coulomb=40.0, fs=47000.0, rest_s=0.05, duration=1.2, noise=0.3):
    """The speed [rpm] of a shaft let go at ``amp_deg`` on a spring with a viscous and a dry
    (Coulomb, ``coulomb`` [rad/s^2]) loss: the dry part takes a fixed amplitude per swing, so
    the decrement grows as the swings shrink and the two sides' peaks give different decrements."""
    w, h = 2 * math.pi * f, 1.0 / fs
    n_rest, n = int(rest_s * fs), int(duration * fs)
    x, v, out = math.radians(amp_deg), 0.0, np.zeros(n)
    for k in range(n_rest, n):   # semi-implicit Euler at 47 kHz (accurate enough at 10 Hz)
        a = -w * w * x - 2 * d * w * v - (coulomb * math.copysign(1.0, v) if abs(v) > 1e-9 else
                                          max(-coulomb, min(coulomb, -w * w * x)))
        v += a * h
        x += v * h
        out[k] = v * 30 / math.pi
    t = np.arange(n) / fs
    return t, out + np.random.default_rng(3).normal(0, noise, n)


def test_a_release_is_read_from_its_first_swing_whatever_its_sign():
    t_all, x_all = _dry_release()    # let go forwards of the dead point: the first swing runs backwards
    t, x = t_all[t_all >= 0.05], x_all[t_all >= 0.05]   # from the release, as the vibration test takes it
    first = analyze_ringdown(t, x, first_swing=True)
    mirrored = analyze_ringdown(t, -x, first_swing=True)
    assert first.polarity == -1 and mirrored.polarity == 1
    # (not to the last digit: the period estimate counts upward zero crossings, a mirror's downward ones)
    assert first.damping_ratio == pytest.approx(mirrored.damping_ratio, rel=1e-3)
    assert first.frequency_hz == pytest.approx(mirrored.frequency_hz, rel=1e-3)
    # the peaks keep the signal's sign; the first one is the release swing's, a quarter period in
    assert np.all(first.peak_values[first.used] < 0)
    assert first.peak_times_s[0] == pytest.approx(0.05 + 0.25 / 10.0, abs=0.01)
    # the maxima alone start half a period later, at the second swing, and with the dry loss
    # their decrement differs: the side matters
    maxima = analyze_ringdown(t, x)
    assert maxima.polarity == 1 and maxima.peak_times_s[0] > first.peak_times_s[0] + 0.04
    assert abs(maxima.damping_ratio / first.damping_ratio - 1) > 0.05, (maxima.damping_ratio, first.damping_ratio)
    # a small disturbance before the release (the operator's hand) does not choose the side
    nudged = x_all.copy()
    nudged[(t_all > 0.01) & (t_all < 0.02)] += 6.0
    assert analyze_ringdown(t_all, nudged, first_swing=True).polarity == -1


def test_a_second_peak_within_the_noise_gives_no_two_peak_decrement():
    # theta about 5 (D 0.62, the report set's vibration test): the second swing is a hundredth
    # of the first, above the peak threshold but not clear of it
    d, f = 0.62, 14.0
    for amp, noise, expect in ((300.0, 1.0, False), (3000.0, 1.0, True)):
        t, x = _release(d, f, amp=amp, noise=noise, sign=1.0)
        t, x = t[t >= 0.05], x[t >= 0.05]
        r = analyze_ringdown(t, x, first_swing=True)
        assert (r.theta is not None) is expect, (amp, r.peak_values, r.used)
        if not expect:
            assert r.min_peaks == 2 and int(r.used.sum()) == 1 and len(r.peak_values) >= 2


def test_two_peaks_one_period_apart_give_the_labs_decrement():
    # theta about 1.5 (D 0.23, the lab's p5a20v1): the third peak is within the noise
    d, f = 0.23, 9.6
    t, x = _release(d, f, amp=170.0, noise=12.0, sign=1.0)
    t, x = t[t >= 0.05], x[t >= 0.05]
    r = analyze_ringdown(t, x, first_swing=True)
    assert int(r.used.sum()) == 2 and r.n_periods == 1
    v, ts = r.peak_values[r.used], r.peak_times_s[r.used]
    assert r.theta == pytest.approx(log_decrement(v[0], v[1], 1), rel=1e-9)
    assert r.frequency_hz == pytest.approx(natural_frequency(ts[0], ts[1], 1), rel=1e-9)
    assert r.damping_ratio == pytest.approx(d, rel=0.1)
    # one peak is no decrement: no figures, and why
    single = analyze_ringdown(t[t < 0.05 + 1.0 / f], x[t < 0.05 + 1.0 / f], first_swing=True)
    assert single.theta is None and int(single.used.sum()) == 1


def test_no_oscillation_gives_no_figures():
    t = np.arange(47000) / 47000
    r = analyze_ringdown(t, np.random.default_rng(0).normal(0, 1.0, t.size))
    assert r.theta is None and r.damping_ratio is None and r.frequency_hz is None


@pytest.mark.parametrize("omega0, ripple", [(600.0, 40.0), (1200.0, 60.0), (300.0, 5.0)])
def test_steady_state_of_a_synthetic_ripple(omega0, ripple):
    fs = 47000.0
    t = np.arange(int(2.0 * fs)) / fs
    rev_hz = omega0 / 60.0
    # two switching strokes per revolution: the ripple runs at twice the shaft frequency
    speed = omega0 + 0.5 * ripple * np.sin(2 * math.pi * 2 * rev_hz * t)
    speed += np.random.default_rng(0).normal(0, 1.0, t.size)
    ss = steady_state(speed, fs)
    assert ss.omega0_rpm == pytest.approx(omega0, rel=0.002)
    # peak-to-peak is biased up by the filtered noise (1 rpm white noise: a few tenths of an rpm)
    assert ss.ripple_rpm == pytest.approx(ripple, rel=0.03, abs=0.4)
    assert ss.non_uniformity == pytest.approx(ripple / omega0, rel=0.03, abs=0.4 / omega0)
    assert ss.revolutions == int(2.0 * rev_hz) or ss.revolutions == int(2.0 * rev_hz) - 1


def test_chunked_steady_state_equals_the_whole_signal_computation():
    """Chunks of 10 s with margins give what filtering the whole signal gives."""
    from scipy.integrate import cumulative_trapezoid

    from pamrig.analysis import lowpass

    fs = 47000.0
    t = np.arange(int(25.0 * fs)) / fs
    speed = 800 + 30 * np.sin(2 * math.pi * 26.7 * t) + 8 * np.sin(2 * math.pi * 3.1 * t)
    speed += np.random.default_rng(2).normal(0, 2.0, t.size)
    ss = steady_state(speed, fs)
    y = lowpass(speed, fs)
    turns = cumulative_trapezoid(y, t, initial=0) * math.pi / 30 / (2 * math.pi)
    edges = np.searchsorted(turns, np.arange(int(turns[-1]) + 1))
    p2p = [y[a:b].max() - y[a:b].min() for a, b in zip(edges[:-1], edges[1:])]
    assert ss.revolutions == len(p2p)
    assert ss.ripple_rpm == pytest.approx(np.mean(p2p), rel=1e-3)
    assert ss.omega0_rpm == pytest.approx(y[:edges[-1]].mean(), rel=1e-6)


def test_rest_level_only_of_a_shaft_at_rest():
    from pamrig.analysis import rest_level
    fs = 47000.0
    n = int(0.05 * fs)
    assert rest_level(np.full(n, -2.0), fs) == pytest.approx(-2.0)
    assert rest_level(np.full(n, 300.0), fs) is None                    # running
    assert rest_level(np.linspace(0.0, 200.0, n), fs) is None          # accelerating
    assert rest_level(np.full(10, 0.0), fs) is None                     # too short to tell


def test_the_spectrum_finds_no_peaks_in_noise_alone():
    """A ring-down that never rang (noise only) has no harmonic peaks to list: the strongest bins
    of white noise stand about 3 times above its median, under the floor."""
    from pamrig.analysis import PEAK_OVER_FLOOR, spectrum
    for seed in range(5):
        x = np.random.default_rng(seed).normal(0, 2.0, 47000)
        sp = spectrum(x, 47000.0)
        assert len(sp.peak_freqs_hz) == 0, sp.peak_freqs_hz
        assert sp.amplitude.max() < PEAK_OVER_FLOOR * np.median(sp.amplitude)


def test_the_spectrum_finds_a_ringing_fundamental_and_its_harmonic_above_the_noise():
    from pamrig.analysis import spectrum
    fs = 47000.0
    t = np.arange(int(fs)) / fs
    ring = np.exp(-3.0 * t) * (300 * np.sin(2 * np.pi * 14.0 * t) + 60 * np.sin(2 * np.pi * 28.0 * t))
    sp = spectrum(ring + np.random.default_rng(3).normal(0, 2.0, t.size), fs)
    assert any(abs(f - 14.0) < 1.5 for f in sp.peak_freqs_hz), sp.peak_freqs_hz
    assert any(abs(f - 28.0) < 1.5 for f in sp.peak_freqs_hz), sp.peak_freqs_hz


def test_the_report_says_when_no_spectral_peak_stands_above_the_noise():
    from pamrig.report import peaks_line
    assert "no peak stands" in peaks_line(np.empty(0)) and "harmonic peaks at" not in peaks_line(np.empty(0))
    assert "harmonic peaks at 14.0 Hz" in peaks_line(np.array([14.0]))
