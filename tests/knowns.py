"""Known-answer recordings: tacho signals built from closed forms, with the figures they
must give (for detection, import and export tests).

Running test (speed in rpm): rest at ``offset`` until ``t_start``; then the envelope
``W (1 - exp(-s / tau))`` with a ripple ``(A/2) (env / W) sin(2 pi 2 theta_env)`` at twice the
shaft frequency (theta_env: the envelope's angle in turns); at ``t_off`` the speed rings
down as ``W exp(-theta f s) cos(2 pi f s)``. In the steady state whole revolutions are
whole ripple periods, so omega0 = W and the ripple (peak to peak) = A exactly.

Vibration test: rest until ``t_release``, then ``-X exp(-theta f s) sin(2 pi f s)``.
Both with an offset of 1 rpm and white noise of 1.5 rpm.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

RPM_PER_VOLT = 713.0
NOISE_RPM, OFFSET_RPM = 1.5, 1.0


def lehr(theta: float) -> float:
    return theta / math.sqrt(4 * math.pi**2 + theta**2)


@dataclass
class Known:
    name: str
    fs: float
    speed_rpm: np.ndarray
    figures: dict
    instants: dict = field(default_factory=dict)

    @property
    def volts(self) -> np.ndarray:
        return (self.speed_rpm / RPM_PER_VOLT).astype(np.float32)

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.speed_rpm)) / self.fs


def running_speed(t: np.ndarray, *, W: float = 850.0, A: float = 90.0, tau: float = 0.15,
                  t_start: float = 0.3, t_off: float = 3.3, theta_r: float = 0.15,
                  f_r: float = 4.25) -> np.ndarray:
    """The running test's speed [rpm] at the times ``t``, without offset and noise."""
    s = np.clip(t - t_start, 0.0, None)
    env = np.where(t >= t_start, W * (1.0 - np.exp(-s / tau)), 0.0)
    turns_env = np.where(t >= t_start, W / 60.0 * (s - tau * (1.0 - np.exp(-s / tau))), 0.0)
    speed = env + 0.5 * A * (env / W) * np.sin(2 * math.pi * 2 * turns_env)
    after = t >= t_off
    so = t[after] - t_off
    speed[after] = W * np.exp(-theta_r * f_r * so) * np.cos(2 * math.pi * f_r * so)
    return speed


def running(fs: float = 10000.0, W: float = 850.0, A: float = 90.0, tau: float = 0.15,
            t_start: float = 0.3, t_off: float = 3.3, theta_r: float = 0.15, f_r: float = 4.25,
            t_end: float = 5.5, seed: int = 0) -> Known:
    t = np.arange(int(round(t_end * fs))) / fs
    speed = running_speed(t, W=W, A=A, tau=tau, t_start=t_start, t_off=t_off, theta_r=theta_r, f_r=f_r)
    rng = np.random.default_rng(seed)
    speed = speed + OFFSET_RPM + rng.normal(0.0, NOISE_RPM, t.size)
    # acceleration figures from the closed forms
    s_reach = -tau * math.log(1.0 - 500.0 / W)   # the envelope reaches 500 rpm (ripple aside)
    turns_reach = W / 60.0 * (s_reach - tau * (1.0 - math.exp(-s_reach / tau)))
    env16 = W * (1.0 - math.exp(-0.16 / tau))
    turns16 = W / 60.0 * (0.16 - tau * (1.0 - math.exp(-0.16 / tau)))
    n16 = env16 + 0.5 * A * env16 / W * math.sin(2 * math.pi * 2 * turns16) + OFFSET_RPM
    figures = {"omega0_rpm": W + OFFSET_RPM, "ripple_rpm": A, "non_uniformity": A / (W + OFFSET_RPM),
               "cycles_to_500rpm": int(math.floor(2 * turns_reach)), "speed_rpm_at_0p16s": n16,
               "runout_theta": theta_r, "runout_damping_ratio": lehr(theta_r), "runout_frequency_hz": f_r}
    return Known("p7a15sp86v1", fs, speed, figures, {"start": t_start, "switch_off": t_off})


def ringdown(fs: float = 10000.0, X: float = 600.0, theta: float = 0.42, f: float = 20.0,
             t_release: float = 0.1, t_end: float = 1.6, seed: int = 1) -> Known:
    t = np.arange(int(round(t_end * fs))) / fs
    s = np.clip(t - t_release, 0.0, None)
    speed = np.where(t >= t_release, -X * np.exp(-theta * f * s) * np.sin(2 * math.pi * f * s), 0.0)
    speed = speed + OFFSET_RPM + np.random.default_rng(seed).normal(0.0, NOISE_RPM, t.size)
    figures = {"theta": theta, "damping_ratio": lehr(theta), "frequency_hz": f}
    return Known("p8a40v1", fs, speed, figures, {"release": t_release})


#: how close each figure must come (the analysis's own accuracy, tests/test_analysis.py)
TOLERANCE = {
    "omega0_rpm": dict(rel=0.002), "ripple_rpm": dict(rel=0.03, abs=0.4),
    "non_uniformity": dict(rel=0.03, abs=0.001), "speed_rpm_at_0p16s": dict(rel=0.01),
    "runout_theta": dict(rel=0.04), "runout_damping_ratio": dict(rel=0.04), "runout_frequency_hz": dict(rel=0.01),
    "theta": dict(rel=0.04), "damping_ratio": dict(rel=0.04), "frequency_hz": dict(rel=0.01),
    "cycles_to_500rpm": dict(abs=0), "first_switch_s": dict(abs=0.001), "half_turn_s": dict(abs=0.001),
}


def check_figures(metrics: dict, known: Known) -> None:
    import pytest
    for key, want in known.figures.items():
        got = metrics[key]
        assert got is not None, f"{key}: not found"
        assert got == pytest.approx(want, **TOLERANCE[key]), f"{key}: {got} vs {want}"


def write_run(path, known: Known, protocol: str, events=(), backend: str = "sim"):
    """``known`` as a pamrig run file with only the ``events`` given ``(t_s, kind, detail)``."""
    from pamrig.runfile import RunWriter, SignalSpec
    w = RunWriter(path, name=known.name, protocol=protocol, rig="motor", backend=backend,
                  parameters={}, config={},
                  signals=[SignalSpec("tacho_v", "V", known.fs, attrs=(("rpm_per_volt", RPM_PER_VOLT),))])
    v = known.volts
    for a in range(0, len(v), 4700):
        w.append_block(v[None, a:a + 4700])
    for e in events:
        w.append_event(*e)
    w.close("complete")
    return path
