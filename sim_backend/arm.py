"""The antagonistic arm actuator (Rig B): two muscles, four on/off valves, one arm.

State ``x = (p1, p2, phi)``: absolute muscle pressures [Pa] and the arm angle [rad].
Inputs: the four valves SV_i1, SV_o1, SV_i2, SV_o2 (inlet and outlet of each
muscle), each acting after the dead time ``T_d`` of the lines.

Equations (the published model, docs/arm.md; one function each):

- valve as a nozzle, ``Q = C_a A_v sqrt(p_in - p_out)``, below ``laminar_dp_pa`` linear
  in the pressure difference (matched in value) so the equations stay smooth where a
  muscle settles at supply or ambient pressure;
- pressure ``P' = (P_a f_v Q - P V') / V`` with ``f_v`` = +1 filling, -1 venting; the
  volume follows the pressure through the contraction, ``V' = dV/dkappa dkappa/dP P'``,
  so ``P' = P_a (Q_in - Q_out) / (V + P dV/dP)``;
- volume ``V = (b^2 l0 (1 - kappa) - l0^3 (1 - kappa)^3) / (4 pi N^2)``;
- contraction under the load ``F_L`` at relative pressure ``p``:
  ``kappa = 1 - sqrt(F_L 4 pi N^2 / (p 3 l0^2) + b^2 / (3 l0^2))``, clamped to
  ``[0, kappa_max]`` (at low pressure the load stretches the muscle to its full length);
- the measured static characteristic, used as an odd function of ``dp = p1 - p2`` [bar]:
  ``phi = sign(dp) g(|dp|)``, ``g(x) = 28.1225 - 27.1489 e^-x + 4.658 x e^-x`` [deg].
  As printed it is not odd; the published results are symmetric (+-28.1 deg), so it is
  used as ``sign(dp) g(|dp|)``. That leaves a 0.97 deg step at ``dp = 0``, smoothed here
  by a linear ramp over ``|dp| < dp_smooth_bar``;
- the arm follows the characteristic with a first-order lag ``tau_arm`` (the arm's
  inertia and damping are not published; the lag keeps the angle continuous).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit
from numba.extending import register_jitable

from drivers.rigs import MAX_PRESSURE_BAR
from drivers.rigs import arm as facts

from .params import ParameterError, _Parameters, declare, load_set

BAR = 1e5
VALVES = facts.VALVES
#: the measured characteristic g(|dp|), from the rig's facts, callable from compiled code
_characteristic_g = register_jitable(facts.characteristic_g)


@dataclass(frozen=True)
class ArmParameters(_Parameters):
    """Every parameter of the arm model (SI unless the name says)."""

    name: str
    # muscle
    nominal_length_m: float = declare("muscle", "m", 0.02, 1.0, "chosen", "muscle nominal length l0")
    thread_length_m: float = declare("muscle", "m", 0.02, 2.0, "chosen", "braid thread length b")
    thread_turns: float = declare("muscle", "1", 0.1, 20.0, "chosen", "turns N of a braid thread")
    max_contraction: float = declare("muscle", "1", 0.01, 0.5, "datasheet", "largest contraction kappa_max")
    load_n: float = declare("muscle", "N", 1.0, 5000.0, "chosen", "pretension F_L of the antagonistic pair")
    # valves
    discharge_m_per_s_sqrt_pa: float = declare("valves", "m/(s Pa^0.5)", 0.01, 10.0, "chosen",
                                               "C_a = C_d sqrt(2 / rho) of the nozzle equation")
    valve_area_m2: float = declare("valves", "m^2", 1e-8, 1e-4, "chosen", "orifice area A_v of a valve")
    laminar_dp_pa: float = declare("valves", "Pa", 1.0, 1e5, "chosen", "linear flow below this pressure difference")
    dead_time_s: float = declare("valves", "s", 0.0, 1.0, "chosen", "transport delay of the supply lines")
    # supply
    supply_pressure_bar: float = declare("supply", "bar", 0.01, MAX_PRESSURE_BAR, "chosen",
                                         "relative supply pressure (up to the muscles' rating)")
    ambient_pa: float = declare("supply", "Pa", 5e4, 1.2e5, "standard", "ambient pressure")
    # arm
    tau_arm_s: float = declare("arm", "s", 1e-4, 5.0, "chosen", "lag of the arm behind its static characteristic")
    dp_smooth_bar: float = declare("arm", "bar", 1e-4, 1.0, "chosen", "ramp of the characteristic's step at dp = 0")
    # sensors
    pressure_noise_bar: float = declare("sensors", "bar", 0.0, 1.0, "chosen", "rms noise of the pressure transducers")
    angle_noise_deg: float = declare("sensors", "deg", 0.0, 10.0, "chosen", "rms noise of the angle sensor")

    def check_relations(self) -> None:
        if self.thread_length_m <= self.nominal_length_m:
            raise ParameterError("muscle.thread_length_m must exceed muscle.nominal_length_m "
                                 "(b > l0: the braid is at an angle)")

    def with_volume_scale(self, s: float) -> "ArmParameters":
        """The same arm with every muscle volume ``s`` times this one's at every pressure
        and the same contraction (robustness studies): the volume goes as ``1/N^2`` and the
        contraction depends on ``F_L N^2`` only, so ``N -> N / sqrt(s)``, ``F_L -> s F_L``."""
        if not s > 0:
            raise ParameterError(f"volume scale must be > 0, got {s!r}")
        return self.replace(thread_turns=self.thread_turns / math.sqrt(s), load_n=self.load_n * s)


def load_arm_parameters(name_or_path: str = "default") -> ArmParameters:
    """Read an arm parameter set: ``"default"`` or a TOML path."""
    values = load_set(name_or_path, "arm").values
    assert isinstance(values, ArmParameters)
    return values


# ---------------------------------------------------------------- equations
@register_jitable
def nozzle_flow(p_in, p_out, c_a, area, dp_lam):
    """Volume flow [m^3/s, ambient reference] ``Q = C_a A_v sqrt(p_in - p_out)``, zero if
    ``p_in <= p_out`` (an on/off valve into or out of a muscle does not reverse here:
    supply is the highest and ambient the lowest pressure), linear below ``dp_lam``."""
    dp = p_in - p_out
    if dp <= 0.0:
        return 0.0
    if dp < dp_lam:
        return c_a * area * math.sqrt(dp_lam) * dp / dp_lam
    return c_a * area * math.sqrt(dp)


@register_jitable
def contraction(p_rel, load, l0, b, turns, kappa_max):
    """``kappa = 1 - sqrt(F_L 4 pi N^2 / (p 3 l0^2) + b^2 / (3 l0^2))``, clamped to ``[0, kappa_max]``."""
    if p_rel <= 0.0:
        return 0.0
    k = 1.0 - math.sqrt(load * 4.0 * math.pi * turns * turns / (p_rel * 3.0 * l0 * l0) + b * b / (3.0 * l0 * l0))
    if k < 0.0:
        return 0.0
    if k > kappa_max:
        return kappa_max
    return k


@register_jitable
def muscle_volume_arm(kappa, l0, b, turns):
    """``V = (b^2 l0 (1 - kappa) - l0^3 (1 - kappa)^3) / (4 pi N^2)``."""
    length = l0 * (1.0 - kappa)
    return (b * b * length - length * length * length) / (4.0 * math.pi * turns * turns)


@register_jitable
def characteristic_deg(dp_bar, smooth_bar):
    """Static arm angle [deg] for ``dp = p1 - p2`` [bar]: ``sign(dp) g(|dp|)``, ramped near 0."""
    x = abs(dp_bar)
    g = _characteristic_g(x)
    if x < smooth_bar:
        g *= x / smooth_bar
    return g if dp_bar >= 0.0 else -g


# parameter vector
(A_L0, A_B, A_N, A_KMAX, A_LOAD, A_CA, A_AREA, A_DPLAM, A_PSUP, A_PAMB, A_TAU, A_SMOOTH,
 A_NPARAMS) = range(13)


def pack_arm(p: ArmParameters) -> np.ndarray:
    v = np.zeros(A_NPARAMS)
    v[A_L0], v[A_B], v[A_N], v[A_KMAX] = p.nominal_length_m, p.thread_length_m, p.thread_turns, p.max_contraction
    v[A_LOAD], v[A_CA], v[A_AREA], v[A_DPLAM] = p.load_n, p.discharge_m_per_s_sqrt_pa, p.valve_area_m2, p.laminar_dp_pa
    v[A_PAMB] = p.ambient_pa
    v[A_PSUP] = p.ambient_pa + p.supply_pressure_bar * BAR
    v[A_TAU], v[A_SMOOTH] = p.tau_arm_s, p.dp_smooth_bar
    return v


@register_jitable
def effective_volume(p, P):
    """``V + P dV/dP`` of a muscle at absolute pressure ``p`` (numerical slope of the
    contraction law; the clamps make it piecewise smooth)."""
    pr = p - P[A_PAMB]
    k = contraction(pr, P[A_LOAD], P[A_L0], P[A_B], P[A_N], P[A_KMAX])
    v = muscle_volume_arm(k, P[A_L0], P[A_B], P[A_N])
    h = 100.0
    k2 = contraction(pr + h, P[A_LOAD], P[A_L0], P[A_B], P[A_N], P[A_KMAX])
    v2 = muscle_volume_arm(k2, P[A_L0], P[A_B], P[A_N])
    return v + p * (v2 - v) / h, v, k


@register_jitable
def arm_derivatives(p1, p2, phi, i1, o1, i2, o2, P):
    """``(p1', p2', phi')`` with the four effective valve states (1 open, 0 closed)."""
    q1 = i1 * nozzle_flow(P[A_PSUP], p1, P[A_CA], P[A_AREA], P[A_DPLAM]) \
        - o1 * nozzle_flow(p1, P[A_PAMB], P[A_CA], P[A_AREA], P[A_DPLAM])
    q2 = i2 * nozzle_flow(P[A_PSUP], p2, P[A_CA], P[A_AREA], P[A_DPLAM]) \
        - o2 * nozzle_flow(p2, P[A_PAMB], P[A_CA], P[A_AREA], P[A_DPLAM])
    ve1, _v1, _k1 = effective_volume(p1, P)
    ve2, _v2, _k2 = effective_volume(p2, P)
    dp1 = P[A_PAMB] * q1 / ve1
    dp2 = P[A_PAMB] * q2 / ve2
    target = math.radians(characteristic_deg((p1 - p2) / 1e5, P[A_SMOOTH]))
    dphi = (target - phi) / P[A_TAU]
    return dp1, dp2, dphi


@njit(cache=True)
def arm_advance(x, valves, P, n, dt, substeps, out):
    """RK4 over ``n`` samples with the valves constant; ``out[j] = (p1, p2, phi, q1, q2)``
    at the start of sample ``j``."""
    i1, o1, i2, o2 = valves[0], valves[1], valves[2], valves[3]
    h = dt / substeps
    for j in range(n):
        p1, p2, phi = x[0], x[1], x[2]
        out[j, 0] = p1
        out[j, 1] = p2
        out[j, 2] = phi
        out[j, 3] = i1 * nozzle_flow(P[A_PSUP], p1, P[A_CA], P[A_AREA], P[A_DPLAM]) \
            - o1 * nozzle_flow(p1, P[A_PAMB], P[A_CA], P[A_AREA], P[A_DPLAM])
        out[j, 4] = i2 * nozzle_flow(P[A_PSUP], p2, P[A_CA], P[A_AREA], P[A_DPLAM]) \
            - o2 * nozzle_flow(p2, P[A_PAMB], P[A_CA], P[A_AREA], P[A_DPLAM])
        for _ in range(substeps):
            a1, b1, c1 = arm_derivatives(p1, p2, phi, i1, o1, i2, o2, P)
            a2, b2, c2 = arm_derivatives(p1 + 0.5 * h * a1, p2 + 0.5 * h * b1, phi + 0.5 * h * c1, i1, o1, i2, o2, P)
            a3, b3, c3 = arm_derivatives(p1 + 0.5 * h * a2, p2 + 0.5 * h * b2, phi + 0.5 * h * c2, i1, o1, i2, o2, P)
            a4, b4, c4 = arm_derivatives(p1 + h * a3, p2 + h * b3, phi + h * c3, i1, o1, i2, o2, P)
            p1 += h / 6.0 * (a1 + 2 * a2 + 2 * a3 + a4)
            p2 += h / 6.0 * (b1 + 2 * b2 + 2 * b3 + b4)
            phi += h / 6.0 * (c1 + 2 * c2 + 2 * c3 + c4)
        x[0], x[1], x[2] = p1, p2, phi


class ArmPlant:
    """The arm as a stateful object advancing in sample periods.

    ``set_valve(name, open)`` commands a valve now; it acts ``dead_time_s`` later
    (rounded to the sample grid), opening and closing alike: the lines delay the air.
    """

    def __init__(self, parameters: ArmParameters | str = "default", sample_rate_hz: float = 1000.0,
                 substeps: int = 2):
        if isinstance(parameters, str):
            parameters = load_arm_parameters(parameters)
        self.parameters = parameters
        self.P = pack_arm(parameters)
        self.sample_rate_hz = float(sample_rate_hz)
        self.dt = 1.0 / self.sample_rate_hz
        self.substeps = substeps
        self.x = np.array([parameters.ambient_pa, parameters.ambient_pa, 0.0])
        self.commanded = np.zeros(4)
        self.effective = np.zeros(4)
        self.delay_samples = int(round(parameters.dead_time_s * self.sample_rate_hz))
        self._queue: list[tuple[int, int, float]] = []  # (sample, valve index, value)
        self.samples = 0
        arm_advance(self.x.copy(), self.effective.copy(), self.P, 0, self.dt, 1, np.empty((0, 5)))

    def set_valve(self, name: str, is_open: bool) -> None:
        i = VALVES.index(name)
        value = 1.0 if is_open else 0.0
        if self.commanded[i] == value:
            return
        self.commanded[i] = value
        self._queue.append((self.samples + self.delay_samples, i, value))

    def advance(self, n: int) -> np.ndarray:
        """True states of the next ``n`` samples: columns p1, p2, phi, q1, q2, and the four
        effective valve states."""
        out = np.empty((n, 9))
        done = 0
        while done < n:
            now = self.samples + done
            for item in [q for q in self._queue if q[0] <= now]:
                self.effective[item[1]] = item[2]
                self._queue.remove(item)
            nxt = min([q[0] for q in self._queue] + [self.samples + n])
            m = max(1, min(n - done, nxt - now))
            arm_advance(self.x, self.effective, self.P, m, self.dt, self.substeps, out[done:done + m, :5])
            out[done:done + m, 5:] = self.effective
            done += m
        self.samples += n
        return out
