"""Gain tuning of the FREE rotation PID (thesis Sec. 3.2): root loci, step metrics, gain
search and a nonlinear closed-loop check.  Pure Python (python-control, numpy, matplotlib
with the Agg backend); no rclpy.  CLI: ``./free tune ...`` (see :func:`main`).

Linear model and handedness
---------------------------
The linearised rotation equation, Eq. (3.17) without the controller, is ::

    I_l phi'' + c_t phi' + k_t phi = -C2 P,      C2 = 2 pi R^3 cot(Gamma)   (Eq. 3.19)

with the *signed* winding angle Gamma (free_sim convention), so the plant gain
``b = -C2`` has the sign ``-sign(Gamma)``.  The controller works in the actuated
coordinate ``u = sigma * phi``, ``sigma = -sign(Gamma)`` (:mod:`free_control.rotation`), in
which the plant gain is ``b_u = sigma * b = |C2| > 0`` for either handedness.  The PID with
derivative on measurement, Eq. (3.1), ``P = Kp e + Ki int(e) - Kd u'``, then gives the
closed-loop characteristic polynomial (Eq. 3.21 multiplied by s) ::

    D(s) = I_l s^3 + (c_t + b_u Kd) s^2 + (k_t + b_u Kp) s + b_u Ki .

This is the thesis's Eq. (3.21) with ``C2 -> -b_u``: the thesis equations are literally
right only for C2 < 0, i.e. Gamma < 0 - which is what every MATLAB script of Appendix A
uses (Gamma = -40 deg for the PID/trajectory simulations, -20 deg in the root-locus
script) although the text says "Gamma = 40 deg".  Plugging C2(+40 deg) > 0 into the
printed equations gives a negative constant coefficient ``-C2 Ki`` (unstable for any
Ki > 0).  :func:`characteristic_polynomial` with ``literal_thesis=True`` reproduces that.

Eq. (3.25) forms ``1 + K num/den = 0`` for one gain K with the other two fixed
(Eqs. 3.22-3.24 generalised to a non-zero third gain):

=====  ===============  ==================================================
 K      num              den
=====  ===============  ==================================================
 Kp     b_u s            I s^3 + (c_t + b_u Kd) s^2 + k_t s + b_u Ki
 Ki     b_u              I s^3 + (c_t + b_u Kd) s^2 + (k_t + b_u Kp) s
 Kd     b_u s^2          I s^3 + c_t s^2 + (k_t + b_u Kp) s + b_u Ki
=====  ===============  ==================================================

(The printed Eq. 3.24 has ``-C2 s`` in the Kd numerator; the MATLAB script's
``num=[-c2 0 0]`` = ``-C2 s^2`` is the right one.  Eq. 3.21 also prints ``Kp - Kd s``.)

Closed loops (derivative on measurement): ``Y/Yd = b_u (Kp s + Ki) / D(s)`` and the
commanded pressure ``P/Yd = (Kp s + Ki)(I s^2 + c_t s + k_t) / D(s)``.

Gain search (:func:`search_gains`)
---------------------------------
Grid search over (Kp, Ki) (log-spaced) for each Kd in a list, followed by one local
refinement grid around the best point.  A candidate is *feasible* when, for a step of
``step`` rad from rest in the linear model: all closed-loop poles are in the open left
half-plane, the overshoot is <= ``overshoot_tol`` percent (default 0.1 %: "no
overshoot" up to numerical noise), and the commanded pressure stays within
``[0, p_max]`` (so the clamp of the real controller is never active and the linear
analysis holds).  The fastest feasible candidate - the smallest 2 % settling time, ties
broken by the rise time - wins.  Optionally (``control_period``; the CLI uses ``--dt``)
the *sampled* loop as the controller node runs it (:func:`sampled_closed_loop_poles`) must
be stable at that period, with the plant gain at phi = 0 and at the step target.  The
linear model has no regulator lag, so check the result with :func:`verify_nonlinear`
(``--check``), through the real lockstep node graph (``./free tune --check-lockstep``,
added by ``free_bringup.experiment.tune``: simulator with regulator and IMU stand-ins + controller
processes) and on the rig.

Sampling matters: the Sec. 6.2 FREE has a lightly damped torsional mode
(``sqrt(k_t/I_l)`` ~ 250 rad/s, zeta ~ 0.06); with the thesis's gains the sampled loop is
stable only below a few ms of control period (:func:`max_stable_period`).
"""
from __future__ import annotations

import argparse
import functools
import math
import os
import sys
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np

from .pid import DEFAULT_OUTPUT_MAX, PSI, AntiWindup, DerivativeMode, PidController, PidGains
from .rotation import plant_sign
from .trajectory import ReferenceGenerator

GAIN_NAMES = ('kp', 'ki', 'kd')

# Gains the thesis reports for each parameter set (Pa/rad, Pa/(rad s), Pa s/rad).
THESIS_GAINS = {
    'thesis_sec3_2': (32000.0, 1.2e6, 0.0),          # Sec. 3.2, Figs. 3.3-3.8
    'thesis_sec6_2_40deg': (10342.0, 94803.0, 0.0),  # Sec. 6.2 Fig. 6.16 (= 0.6 / 5.5 psi/rad)
}


def _ct():
    import control as ct
    return ct


# ---------------------------------------------------------------------- the linear plant
@dataclass(frozen=True)
class RotationPlant:
    """Linearised rotation plant, Eq. (3.17): ``I phi'' + c phi' + k phi = gain * P``.

    ``gain = -C2`` (signed, Eq. 3.19); ``sign = -sign(Gamma)``; ``actuated_gain = sign *
    gain = |C2|`` is the plant gain seen by the PID in the actuated coordinate.
    """

    inertia: float
    damping: float
    stiffness: float
    gain: float
    sign: int

    @property
    def actuated_gain(self) -> float:
        return self.sign * self.gain

    def static_pressure(self, angle: float) -> float:
        """Pressure (Pa) that holds ``|angle|`` (rad) in the linear model: k_t |phi| / b_u."""
        return self.stiffness * abs(angle) / self.actuated_gain


def resolve_params(params):
    """A FreeParams, or the name of a parameter set (free_sim.params.load_parameter_set)."""
    if isinstance(params, str):
        from free_sim.params import load_parameter_set
        return load_parameter_set(params)
    return params


def rotation_plant(params) -> RotationPlant:
    """The linear rotation plant of a FREE from free_sim's Eqs. (3.18)/(3.19)."""
    from free_sim.model import linear_constants
    p = resolve_params(params)
    _c1, c2 = linear_constants(p)
    sigma = plant_sign(winding_angle=p.winding_angle)
    gain = -float(c2)
    if gain == 0.0 or (gain > 0) != (sigma > 0):
        raise ValueError(f'linear_constants gives C2 = {c2!r} for Gamma = '
                         f'{math.degrees(p.winding_angle):.3g} deg; expected sign(C2) = sign(Gamma) '
                         '(C2 = 2 pi R^3 cot(Gamma), Eq. 3.19)')
    return RotationPlant(float(p.inertia), float(p.c_t), float(p.k_t), gain, sigma)


def _plant(params) -> RotationPlant:
    return params if isinstance(params, RotationPlant) else rotation_plant(params)


def _gains(kp, ki, kd) -> Tuple[float, float, float]:
    out = []
    for n, v in zip(GAIN_NAMES, (kp, ki, kd)):
        v = float(v)
        if not math.isfinite(v) or v < 0.0:
            raise ValueError(f'{n} must be finite and >= 0, got {v}')
        out.append(v)
    return tuple(out)


def characteristic_polynomial(params, kp: float, ki: float, kd: float = 0.0,
                              literal_thesis: bool = False) -> np.ndarray:
    """Closed-loop characteristic polynomial (coefficients, highest power first).

    Default: the actuated-coordinate form (see module doc)
    ``I s^3 + (c_t + b_u Kd) s^2 + (k_t + b_u Kp) s + b_u Ki``.
    ``literal_thesis=True``: Eq. (3.21) exactly as printed (times s, Kd sign corrected)
    with the signed C2 = -gain: ``I s^3 + (c_t - C2 Kd) s^2 + (k_t - C2 Kp) s - C2 Ki`` -
    identical for Gamma < 0, unstable for Gamma > 0.
    """
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    # literal Eq. 3.21 has -C2 where the actuated form has b_u; -C2 = gain (signed)
    b = pl.gain if literal_thesis else pl.actuated_gain
    return np.array([pl.inertia, pl.damping + b * kd, pl.stiffness + b * kp, b * ki])


def plant_tf(params):
    """Open-loop actuated plant ``U(s)/P(s) = b_u / (I s^2 + c_t s + k_t)``."""
    ct = _ct()
    pl = _plant(params)
    return ct.tf([pl.actuated_gain], [pl.inertia, pl.damping, pl.stiffness])


def rotation_loop_for_gain(params, which: str, kp: float = 0.0, ki: float = 0.0, kd: float = 0.0):
    """``num/den`` (a ct.TransferFunction) with ``1 + K num/den = 0`` the closed-loop
    characteristic equation, K the gain ``which`` ('kp', 'ki' or 'kd'), Eqs. (3.22)-(3.25).
    The value passed for ``which`` itself is ignored."""
    ct = _ct()
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    b, I, c, k = pl.actuated_gain, pl.inertia, pl.damping, pl.stiffness
    if which == 'kp':
        return ct.tf([b, 0.0], [I, c + b * kd, k, b * ki])
    if which == 'ki':
        return ct.tf([b], [I, c + b * kd, k + b * kp, 0.0])
    if which == 'kd':
        return ct.tf([b, 0.0, 0.0], [I, c, k + b * kp, b * ki])
    raise ValueError(f"which must be one of {GAIN_NAMES}, got {which!r}")


def controller_tf(kp: float, ki: float, kd: float = 0.0):
    """PID ``C(s) = (Kd s^2 + Kp s + Ki)/s`` (on the error)."""
    ct = _ct()
    kp, ki, kd = _gains(kp, ki, kd)
    return ct.tf([kd, kp, ki], [1.0, 0.0])


def closed_loop_tf(params, kp: float, ki: float, kd: float = 0.0,
                   derivative_mode: str = DerivativeMode.MEASUREMENT):
    """Reference-to-output ``U(s)/U_d(s)`` of the actuated loop.

    MEASUREMENT (Eq. 3.1): ``b_u (Kp s + Ki)/D(s)``; ERROR: ``b_u (Kd s^2 + Kp s + Ki)/D(s)``.
    """
    ct = _ct()
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    den = characteristic_polynomial(pl, kp, ki, kd)
    b = pl.actuated_gain
    if DerivativeMode(derivative_mode) is DerivativeMode.MEASUREMENT:
        return ct.tf([b * kp, b * ki], den)
    return ct.tf([b * kd, b * kp, b * ki], den)


def pressure_tf(params, kp: float, ki: float, kd: float = 0.0):
    """Reference-to-commanded-pressure ``P(s)/U_d(s)`` (derivative on measurement)."""
    ct = _ct()
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    num = np.polymul([kp, ki], [pl.inertia, pl.damping, pl.stiffness])
    return ct.tf(num, characteristic_polynomial(pl, kp, ki, kd))


def closed_loop_poles(params, kp: float, ki: float, kd: float = 0.0) -> np.ndarray:
    """Closed-loop poles from python-control: ``feedback(C(s) G(s), 1)``, sorted by real part."""
    ct = _ct()
    cl = ct.feedback(controller_tf(kp, ki, kd) * plant_tf(params), 1)
    poles = np.asarray(cl.poles(), dtype=complex)
    return poles[np.lexsort((poles.imag, poles.real))]


@functools.lru_cache(maxsize=4096)
def _zoh(I: float, c: float, k: float, b: float, dt: float):
    """ZOH discretisation of ``I u'' + c u' + k u = b P`` (state [u, u']): (Ad, Bd).
    Closed form by diagonalisation (2x2), scipy's expm when the poles (nearly) coincide."""
    A = np.array([[0.0, 1.0], [-k / I, -c / I]])
    B = np.array([[0.0], [b / I]])
    lam = np.roots([I, c, k])
    if k > 0.0 and abs(lam[0] - lam[1]) > 1e-6 * max(abs(lam[0]), 1.0):
        V = np.array([[1.0, 1.0], lam], dtype=complex)
        Ad = (V @ np.diag(np.exp(lam * dt)) @ np.linalg.inv(V)).real
        Bd = np.linalg.solve(A, (Ad - np.eye(2)) @ B)
    else:
        from scipy.linalg import expm
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2:] = A, B
        E = expm(M * dt)
        Ad, Bd = E[:2, :2], E[:2, 2:3]
    return Ad, Bd


def sampled_closed_loop_poles(params, kp: float, ki: float, kd: float, dt: float) -> np.ndarray:
    """Poles (z-plane) of the loop as :class:`~free_control.pid.PidController` runs it:
    the pressure is held over each period ``dt`` (ZOH, as the DAQ does), the integral is
    the backward rectangle ``i_k = i_{k-1} + Ki e_k dt`` and the derivative uses the
    measured rate (gyro) at the sample.  Stable iff all ``|z| < 1``.

    The continuous analysis (Eq. 3.21) ignores sampling; for the lightly damped torsional
    mode of the Sec. 6.2 FREE the control period matters (see :func:`max_stable_period`).
    """
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError('dt must be > 0')
    Ad, Bd = _zoh(pl.inertia, pl.damping, pl.stiffness, pl.actuated_gain, dt)
    # z = [u, u_dot, i_{k-1}];  P_k = -(Kp + Ki dt) u_k - Kd u_dot_k + i_{k-1}  (r = 0)
    K = np.array([[-(kp + ki * dt), -kd, 1.0]])
    cl = np.zeros((3, 3))
    cl[:2, :2] = Ad
    cl[:2, :] += Bd @ K
    cl[2, 0], cl[2, 2] = -ki * dt, 1.0
    return np.linalg.eigvals(cl)


def max_stable_period(params, kp: float, ki: float, kd: float = 0.0,
                      lo: float = 1e-6, hi: float = 0.1, n: int = 300) -> float:
    """Largest control period (s) below which the sampled loop is stable for *every*
    shorter period (:func:`sampled_closed_loop_poles`).  Stability is not monotonic in the
    period (aliasing of the torsional mode), so the range ``[lo, hi]`` is scanned
    (log-spaced, ``n`` points) up to the first unstable period, then refined by bisection.
    Returns ``hi`` if stable throughout and 0 if unstable even at ``lo``."""
    pl = _plant(params)

    def stable(dt):
        return float(np.max(np.abs(sampled_closed_loop_poles(pl, kp, ki, kd, dt)))) < 1.0
    grid = np.geomspace(lo, hi, n)
    if not stable(grid[0]):
        return 0.0
    prev = grid[0]
    for dt in grid[1:]:
        if not stable(dt):
            a, b = prev, dt
            for _ in range(40):
                mid = math.sqrt(a * b)
                if stable(mid):
                    a = mid
                else:
                    b = mid
                if b / a < 1.0005:
                    break
            return float(a)
        prev = dt
    return float(hi)


# ---------------------------------------------------------------------- root locus
@dataclass
class RootLocus:
    which: str
    gains: np.ndarray                 # (n,)
    loci: np.ndarray                  # (n, 3) closed-loop poles for each gain
    open_loop_poles: np.ndarray
    open_loop_zeros: np.ndarray
    fixed: Dict[str, float]           # the two other gains
    loop: object = None               # the ct.TransferFunction num/den
    break_points: List[Tuple[float, float]] = field(default_factory=list)  # (s, K) on the real axis


def break_points(loop) -> List[Tuple[float, float]]:
    """Real break-away / break-in points ``(s, K)`` (K >= 0) of ``1 + K num/den = 0``:
    real roots of ``num den' - num' den = 0`` with ``K = -den(s)/num(s)``.  At a break-in
    point the branches become real: for the Kp locus it is the smallest Kp without
    oscillatory dominant poles."""
    num = np.asarray(loop.num[0][0], dtype=float)
    den = np.asarray(loop.den[0][0], dtype=float)
    poly = np.polysub(np.polymul(num, np.polyder(den)), np.polymul(np.polyder(num), den))
    out = []
    for r in np.roots(poly):
        if abs(r.imag) > 1e-6 * max(1.0, abs(r)):
            continue
        x = float(r.real)
        nv = np.polyval(num, x)
        if nv == 0.0:
            continue
        k = -np.polyval(den, x) / nv
        if k >= 0.0:
            out.append((x, float(k)))
    return sorted(out, key=lambda sk: sk[1])


def default_gain_range(which: str, nominal: float, n: int = 2000) -> np.ndarray:
    """0 plus log-spaced gains over six decades around ``nominal`` (or a generic range)."""
    centre = nominal if nominal > 0 else {'kp': 3e4, 'ki': 1e6, 'kd': 1e2}[which]
    return np.concatenate([[0.0], np.geomspace(centre * 1e-3, centre * 1e3, n)])


def root_locus(params, which: str, gains: Optional[Sequence[float]] = None,
               kp: float = 0.0, ki: float = 0.0, kd: float = 0.0) -> RootLocus:
    """Closed-loop poles as ``which`` varies over ``gains`` (ct.root_locus_map, Eq. 3.25)."""
    ct = _ct()
    loop = rotation_loop_for_gain(params, which, kp, ki, kd)
    nominal = {'kp': kp, 'ki': ki, 'kd': kd}[which]
    g = default_gain_range(which, nominal) if gains is None else np.asarray(gains, dtype=float)
    if g.ndim != 1 or g.size == 0 or not np.all(np.isfinite(g)) or np.any(g < 0):
        raise ValueError('gains must be a non-empty 1-D array of finite values >= 0')
    rl = ct.root_locus_map(loop, gains=g)
    fixed = {n: v for n, v in zip(GAIN_NAMES, (kp, ki, kd)) if n != which}
    return RootLocus(which, np.asarray(rl.gains, dtype=float), np.asarray(rl.loci, dtype=complex),
                     np.asarray(loop.poles()), np.asarray(loop.zeros()), fixed, loop,
                     break_points(loop))


# ---------------------------------------------------------------------- step responses
def _poly_step_response(num, den, t: np.ndarray) -> np.ndarray:
    """Unit-step response of the proper num/den: partial fractions of num/(s den) over
    distinct, non-zero poles; python-control's step_response for (near) repeated poles."""
    num = np.atleast_1d(np.asarray(num, dtype=float))
    den = np.atleast_1d(np.asarray(den, dtype=float))
    poles = np.roots(den)
    scale = max(1.0, float(np.max(np.abs(poles)))) if poles.size else 1.0
    distinct = poles.size < 2 or np.min(np.abs(poles[:, None] - poles[None, :])
                                        + np.eye(poles.size) * 1e300) > 1e-6 * scale
    if np.all(poles != 0) and distinct and len(num) <= len(den):
        dden = np.polyder(den)
        y = np.full(t.shape, np.polyval(num, 0.0) / np.polyval(den, 0.0), dtype=complex)
        for p in poles:
            y += np.polyval(num, p) / (p * np.polyval(dden, p)) * np.exp(p * t)
        return y.real
    ct = _ct()
    return np.asarray(ct.step_response(ct.tf(num, den), t).outputs, dtype=float).reshape(-1)


def _time_grid(poles: np.ndarray, t_end: Optional[float] = None) -> np.ndarray:
    sig = -poles.real
    t_end = t_end or min(1e3, 12.0 / max(float(np.min(sig)), 1e-3))
    parts = [np.linspace(0.0, t_end, 4001),
             np.geomspace(min(1e-3 / max(float(np.max(np.abs(poles))), 1e-9), t_end / 10), t_end, 1001)]
    for p in poles:
        if p.imag > 1e-9:
            t_osc = min(t_end, 8.0 / max(-p.real, 1e-6))
            n = int(min(200000, max(50, math.ceil(t_osc * p.imag * 12.0 / math.pi))))
            parts.append(np.linspace(0.0, t_osc, n))
    return np.unique(np.concatenate(parts))


def _metrics(t: np.ndarray, y: np.ndarray, y_final: float, settle: float = 0.02) -> Dict[str, float]:
    """Rise (10-90 %), settling (band ``settle``), overshoot (%) of a response to ``y_final``."""
    yf = float(y_final)
    if yf == 0.0:
        raise ValueError('step metrics need a non-zero final value')
    yn = y / yf
    peak = float(np.max(yn))
    overshoot = max(0.0, (peak - 1.0) * 100.0)
    undershoot = max(0.0, -float(np.min(yn)) * 100.0)

    def first_cross(level):
        idx = np.nonzero(yn >= level)[0]
        if idx.size == 0:
            return math.nan
        k = int(idx[0])
        if k == 0:
            return float(t[0])
        return float(np.interp(level, [yn[k - 1], yn[k]], [t[k - 1], t[k]]))

    rise = first_cross(0.9) - first_cross(0.1)
    outside = np.nonzero(np.abs(yn - 1.0) > settle)[0]
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == len(t) - 1:
        settling = math.inf
    else:
        settling = float(t[outside[-1] + 1])
    return {'RiseTime': rise, 'SettlingTime': settling, 'Overshoot': overshoot,
            'Undershoot': undershoot, 'Peak': peak * yf, 'PeakTime': float(t[int(np.argmax(yn))]),
            'SteadyStateValue': yf}


@dataclass
class StepAnalysis:
    """Linear step response of the actuated loop for a step of ``step`` rad."""

    kp: float
    ki: float
    kd: float
    step: float
    poles: np.ndarray
    stable: bool
    rise_time: float
    settling_time: float
    overshoot: float          # percent
    peak_pressure: float      # Pa, from rest
    min_pressure: float       # Pa
    final_pressure: float     # Pa

    def row(self) -> str:
        return (f'{self.kp:12.5g} {self.ki:12.5g} {self.kd:10.4g} {self.rise_time:9.4f} '
                f'{self.settling_time:9.4f} {self.overshoot:8.3f} {self.peak_pressure / PSI:8.3f}')


TABLE_HEADER = (f'{"Kp[Pa/rad]":>12} {"Ki[Pa/rad/s]":>12} {"Kd[Pa s/rad]":>10} {"rise[s]":>9} '
                f'{"settle[s]":>9} {"OS[%]":>8} {"Pmax[psi]":>8}')


def analyze_step(params, kp: float, ki: float, kd: float = 0.0, step: float = 1.0,
                 t: Optional[np.ndarray] = None) -> StepAnalysis:
    """Fast linear step analysis (partial fractions on a pole-adapted time grid)."""
    pl = _plant(params)
    kp, ki, kd = _gains(kp, ki, kd)
    step = float(step)
    if not math.isfinite(step) or step == 0.0:
        raise ValueError('step must be finite and non-zero')
    den = characteristic_polynomial(pl, kp, ki, kd)
    poles = np.roots(den)
    stable = bool(np.all(poles.real < 0.0)) and ki > 0.0
    if not stable:
        nan = math.nan
        return StepAnalysis(kp, ki, kd, step, poles, False, nan, math.inf, math.inf, nan, nan, nan)
    t = _time_grid(poles) if t is None else np.asarray(t, dtype=float)
    b = pl.actuated_gain
    y = _poly_step_response([b * kp, b * ki], den, t)
    m = _metrics(t, y, 1.0)
    pnum = np.polymul([kp, ki], [pl.inertia, pl.damping, pl.stiffness])
    pr = _poly_step_response(pnum, den, t) * abs(step)
    return StepAnalysis(kp, ki, kd, step, poles, True, m['RiseTime'], m['SettlingTime'],
                        m['Overshoot'], float(np.max(pr)), float(np.min(pr)),
                        pl.static_pressure(step))


def step_info(params, kp: float, ki: float, kd: float = 0.0, step: float = 1.0,
              timepts=None) -> Dict[str, float]:
    """``ct.step_info`` of the linear closed loop U/U_d (derivative on measurement), plus
    ``PeakPressure`` / ``FinalPressure`` (Pa) of the commanded pressure for a step of
    ``step`` rad from rest, and ``Poles``."""
    ct = _ct()
    T = closed_loop_tf(params, kp, ki, kd)
    info = dict(ct.step_info(T, timepts) if timepts is not None else ct.step_info(T))
    Pt = pressure_tf(params, kp, ki, kd)
    poles = closed_loop_poles(params, kp, ki, kd)
    resp = ct.step_response(Pt) if timepts is None else ct.step_response(Pt, timepts)
    pr = np.asarray(resp.outputs, dtype=float).reshape(-1) * abs(step)
    info['PeakPressure'] = float(np.max(pr))
    info['FinalPressure'] = float(ct.dcgain(Pt)) * abs(step)
    info['Poles'] = poles
    return info


# ---------------------------------------------------------------------- gain search
@dataclass
class SearchResult:
    best: Optional[StepAnalysis]
    feasible: List[StepAnalysis]          # sorted, fastest first
    evaluated: int
    criteria: Dict[str, float] = field(default_factory=dict)


def _feasible(a: StepAnalysis, p_max: float, overshoot_tol: float, p_min: float,
              min_damping_ratio: float = 0.0) -> bool:
    if not (a.stable and math.isfinite(a.settling_time) and a.overshoot <= overshoot_tol
            and a.peak_pressure <= p_max and a.min_pressure >= p_min - 1e-9 * p_max):
        return False
    if min_damping_ratio > 0.0:
        zeta = -a.poles.real / np.abs(a.poles)
        if float(np.min(zeta)) < min_damping_ratio:
            return False
    return True


def target_gain_ratio(params, step: float) -> float:
    """Plant gain at the step target relative to phi = 0: ``(r(0, phi)/R)^3`` with r from
    Eq. (2.2) at ``phi = sign * |step|`` (the fibres unwind, r and the moment grow)."""
    from free_sim.model import radius
    p = resolve_params(params)
    sigma = plant_sign(winding_angle=p.winding_angle)
    return float(radius(p, 0.0, sigma * abs(step)) / p.radius) ** 3


def search_gains(params, p_max: float = DEFAULT_OUTPUT_MAX, step: float = math.radians(25.0),
                 kp_values: Optional[Sequence[float]] = None,
                 ki_values: Optional[Sequence[float]] = None,
                 kd_values: Sequence[float] = (0.0,), overshoot_tol: float = 0.1,
                 refine: bool = True, p_min: float = 0.0,
                 control_period: Optional[float] = None,
                 min_damping_ratio: float = 0.0) -> SearchResult:
    """Fastest (Kp, Ki[, Kd]) without overshoot whose pressure stays in [p_min, p_max]
    for a step of ``step`` rad from rest (see module doc for the procedure).

    ``control_period``: also require the sampled loop (:func:`sampled_closed_loop_poles`)
    to be stable at that period, both with the plant gain at phi = 0 and at the step target
    (:func:`target_gain_ratio`; needs FreeParams, not a bare RotationPlant).
    ``min_damping_ratio``: reject closed-loop poles less damped than this (default off).
    """
    pl = _plant(params)
    p_max = float(p_max)
    if not p_max > 0.0:
        raise ValueError('p_max must be > 0')
    kp_values = np.geomspace(1e2, 1e6, 41) if kp_values is None else np.asarray(kp_values, float)
    ki_values = np.geomspace(1e3, 1e8, 51) if ki_values is None else np.asarray(ki_values, float)
    kd_values = [float(k) for k in kd_values]
    for name, arr in (('kp', kp_values), ('ki', ki_values), ('kd', np.asarray(kd_values))):
        if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f'{name} values must be finite, >= 0 and non-empty')
    plants = [pl]
    if control_period is not None:
        control_period = float(control_period)
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError('control_period must be > 0')
        if not isinstance(params, RotationPlant):
            ratio = target_gain_ratio(params, step)
            plants.append(RotationPlant(pl.inertia, pl.damping, pl.stiffness, pl.gain * ratio, pl.sign))
    results: List[StepAnalysis] = []
    feas: List[StepAnalysis] = []

    def ok(a):
        if not _feasible(a, p_max, overshoot_tol, p_min, min_damping_ratio):
            return False
        if control_period is None:
            return True
        return all(float(np.max(np.abs(sampled_closed_loop_poles(q, a.kp, a.ki, a.kd, control_period)))) < 1.0
                   for q in plants)

    def run(kps, kis, kds):
        for kd in kds:
            for kp in kps:
                for ki in kis:
                    a = analyze_step(pl, kp, ki, kd, step)
                    results.append(a)
                    if ok(a):
                        feas.append(a)

    run(kp_values, ki_values, kd_values)
    key = (lambda a: (a.settling_time, a.rise_time))
    if refine and feas:
        b = min(feas, key=key)
        run(_local(kp_values, b.kp), _local(ki_values, b.ki), [b.kd])
    feas.sort(key=key)
    return SearchResult(feas[0] if feas else None, feas, len(results),
                        {'p_max': p_max, 'step': step, 'overshoot_tol': overshoot_tol, 'p_min': p_min,
                         'control_period': control_period, 'min_damping_ratio': min_damping_ratio})


def _local(grid: np.ndarray, centre: float, n: int = 11) -> np.ndarray:
    if centre <= 0.0:
        return np.array([0.0])
    g = np.sort(grid[grid > 0])
    ratio = float(np.exp(np.mean(np.diff(np.log(g))))) if g.size > 1 else 2.0
    return np.geomspace(centre / ratio, centre * ratio, n)


# ---------------------------------------------------------------------- nonlinear check
@dataclass
class StepMetrics:
    t_start: float
    start: float              # phi at the step start (rad)
    target: float             # rad
    final_error: float        # rad, at the end of the step window
    overshoot: float          # rad past the target in the direction of the step (>= 0)
    settling_time: Optional[float]  # s after t_start to stay within the band; None: never
    max_pressure: float       # Pa
    saturated_fraction: float

    def row(self) -> str:
        st = f'{self.settling_time:8.3f}' if self.settling_time is not None else '   never'
        return (f'{self.t_start:7.2f} {math.degrees(self.target):8.2f} {math.degrees(self.final_error):9.3f} '
                f'{math.degrees(self.overshoot):9.3f} {st} {self.max_pressure / PSI:8.3f} '
                f'{100 * self.saturated_fraction:6.1f}')


NL_HEADER = (f'{"t0[s]":>7} {"target":>8} {"err[deg]":>9} {"OS[deg]":>9} {"settle":>8} '
             f'{"Pmax[psi]":>8} {"sat[%]":>6}')


@dataclass
class NonlinearResult:
    t: np.ndarray
    phi: np.ndarray
    phi_ref: np.ndarray
    s: np.ndarray
    pressure: np.ndarray
    steps: List[StepMetrics]
    band: float
    gains: PidGains
    diverged: Optional[str] = None    # why the run stopped early (model domain left), or None

    def passed(self, overshoot_limit: Optional[float] = None) -> bool:
        lim = self.band if overshoot_limit is None else overshoot_limit
        return self.diverged is None and all(
            m.settling_time is not None and m.overshoot <= lim for m in self.steps)


def _model_dt(p) -> float:
    """A quarter of the fastest time constant of the plant (RK4 substep)."""
    rates = [p.c_t / p.inertia, math.sqrt(p.k_t / p.inertia),
             p.c_e / p.end_cap_mass, math.sqrt(p.k_e / p.end_cap_mass)]
    return 0.25 / max(max(rates), 1e-9)


def verify_nonlinear(params, gains: PidGains, setpoints: Sequence, dt: float = 1e-3,
                     hold_time: float = 3.0, trajectory_time: Optional[float] = None,
                     band: float = math.radians(1.0), model_dt: Optional[float] = None,
                     winding_handedness: Optional[str] = None) -> NonlinearResult:
    """Closed loop of free_sim's nonlinear FreeModel (Eqs. 2.1, 2.2, 2.17, 2.18) and
    :class:`PidController` at a fixed control period ``dt`` (pressure held between
    updates, FreeModel's RK4 substep ``model_dt``: default min(1e-4 s, a quarter of the
    fastest plant time constant)).

    ``setpoints``: angles phi_d (rad, FREE coordinates), each held ``hold_time`` s (like
    the thesis's 0 -> 50 -> 20 -> 80 deg experiment), or ``(t_start, phi_d)`` pairs.  With
    ``trajectory_time`` each change is a cubic (Eq. 3.29) of that duration instead of a
    step.  The PID runs in the actuated coordinate (handedness from Gamma, or the explicit
    ``winding_handedness`` which must agree) and uses phi_dot as measurement rate.
    If the rotation runs away out of the model's domain (fibres unwound - the lumped model
    has no equilibrium above ``free_sim.model.critical_pressure``) the run stops there and
    ``diverged`` says why.
    """
    from free_sim.model import FreeModel
    p = resolve_params(params)
    sigma = plant_sign(winding_handedness, p.winding_angle)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError('dt must be > 0')
    sched = _schedule(setpoints, hold_time)
    t_end = sched[-1][0] + float(hold_time)
    h = min(_model_dt(p), 1e-4) if model_dt is None else float(model_dt)
    if not (math.isfinite(h) and h > 0):
        raise ValueError('model_dt must be > 0')
    model = FreeModel(p, max_substep=h)
    pid = PidController(gains)
    ref = ReferenceGenerator(0.0, 0.0)
    n = int(round(t_end / dt))
    T = np.arange(n + 1) * dt
    PHI = np.empty(n + 1)
    REF = np.empty(n + 1)
    S = np.empty(n + 1)
    PR = np.empty(n + 1)
    sat = np.zeros(n + 1, dtype=bool)
    k_sched = 0
    diverged = None
    for k in range(n + 1):
        t = T[k]
        while k_sched < len(sched) and t >= sched[k_sched][0] - 1e-12:
            if trajectory_time:
                ref.set_trajectory(t, [(float(trajectory_time), sched[k_sched][1])])
            else:
                ref.set_setpoint(t, sched[k_sched][1])
            k_sched += 1
        r = ref.sample(t)
        st = model.state
        phi, phi_dot = float(st[1]), float(st[3])
        u = pid.update(sigma * r.phi, sigma * phi, dt, setpoint_rate=sigma * r.phi_dot,
                       measurement_rate=sigma * phi_dot)
        PHI[k], REF[k], S[k], PR[k], sat[k] = phi, r.phi, float(st[0]), u, pid.state.saturated
        if k < n:
            try:
                model.step(u, dt)
            except ValueError as exc:          # ModelDomainError: rotation ran away
                diverged = f't = {t + dt:.4g} s: {exc}'
                n = k
                break
    T, PHI, REF, S, PR, sat = T[:n + 1], PHI[:n + 1], REF[:n + 1], S[:n + 1], PR[:n + 1], sat[:n + 1]
    steps = []
    for j, (t0, target) in enumerate(sched):
        t1 = sched[j + 1][0] if j + 1 < len(sched) else t_end
        sel = (T >= t0 - 1e-12) & (T < t1 - 1e-12) if j + 1 < len(sched) else (T >= t0 - 1e-12)
        idx = np.nonzero(sel)[0]
        if idx.size == 0:
            steps.append(StepMetrics(float(t0), math.nan, float(target), math.nan, math.inf, None,
                                     math.nan, math.nan))
            continue
        start = PHI[idx[0]]
        direction = 1.0 if target >= start else -1.0
        over = max(0.0, float(np.max(direction * (PHI[idx] - target))))
        err = np.abs(PHI[idx] - target)
        outside = np.nonzero(err > band)[0]
        if diverged is not None and (j + 1 == len(sched) or sched[j + 1][0] > T[-1]):
            settle = None                      # the run stopped inside this step
        elif outside.size == 0:
            settle = 0.0
        elif outside[-1] == idx.size - 1:
            settle = None
        else:
            settle = float(T[idx[outside[-1] + 1]] - t0)
        steps.append(StepMetrics(float(t0), float(start), float(target), float(PHI[idx[-1]] - target),
                                 over, settle, float(np.max(PR[idx])), float(np.mean(sat[idx]))))
    return NonlinearResult(T, PHI, REF, S, PR, steps, float(band), gains, diverged)


def _schedule(setpoints, hold_time: float) -> List[Tuple[float, float]]:
    pts = list(setpoints)
    if not pts:
        raise ValueError('need at least one set-point')
    hold_time = float(hold_time)
    if not (math.isfinite(hold_time) and hold_time > 0):
        raise ValueError('hold_time must be > 0')
    out = []
    for k, sp in enumerate(pts):
        if isinstance(sp, (tuple, list)):
            t0, phi = float(sp[0]), float(sp[1])
        else:
            t0, phi = k * hold_time, float(sp)
        if not (math.isfinite(t0) and math.isfinite(phi)):
            raise ValueError(f'set-point {k} is not finite')
        if out and t0 <= out[-1][0]:
            raise ValueError('set-point times must increase')
        out.append((t0, phi))
    return out


# ---------------------------------------------------------------------- plots
def _pyplot():
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    return plt


def plot_root_locus(rl: RootLocus, path: str, mark: Optional[Dict[str, float]] = None,
                    title: Optional[str] = None) -> str:
    """Root-locus figure like thesis Figs. 3.3-3.5: full view and a zoom on the slow poles.
    ``mark``: {label: gain} closed-loop poles to highlight."""
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 5))
    loci = rl.loci
    ref_poles = np.asarray(rl.open_loop_poles)
    if mark:
        g0 = next(iter(mark.values()))
        ref_poles = np.roots(np.polyadd(rl.loop.den[0][0], g0 * np.asarray(rl.loop.num[0][0])))
    mags = np.sort(np.abs(ref_poles))
    zoom_r = 2.5 * max(float(mags[-2]) if mags.size > 1 else float(mags[-1]), 1.0)
    for ax, zoom in zip(axes, (False, True)):
        for j in range(loci.shape[1]):   # points, not lines: no branch-sorting artefacts
            ax.plot(loci[:, j].real, loci[:, j].imag, '.', ms=2.5)
        ax.plot(rl.open_loop_poles.real, rl.open_loop_poles.imag, 'kx', ms=9, label='open-loop poles')
        if rl.open_loop_zeros.size:
            ax.plot(rl.open_loop_zeros.real, rl.open_loop_zeros.imag, 'ko', mfc='none', ms=8, label='zeros')
        for label, g in (mark or {}).items():
            pts = np.roots(np.polyadd(rl.loop.den[0][0], g * np.asarray(rl.loop.num[0][0])))
            ax.plot(pts.real, pts.imag, 's', ms=7, label=f'{label} = {g:.4g}')
        ax.axvline(0, color='0.5', lw=0.8)
        ax.axhline(0, color='0.5', lw=0.8)
        ax.grid(True, alpha=0.4)
        ax.set_xlabel('Real axis (1/s)')
        ax.set_ylabel('Imaginary axis (1/s)')
        if zoom:
            r = zoom_r
            ax.set_xlim(-r, 0.2 * r)
            ax.set_ylim(-r, r)
            ax.set_title('zoom on the dominant poles')
        else:
            ax.set_title(title or f'root locus for {rl.which} '
                         + ', '.join(f'{k}={v:.4g}' for k, v in rl.fixed.items()))
    axes[0].legend(loc='best', fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_nonlinear(res: NonlinearResult, path: str, title: str = '') -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 3, figsize=(14, 4))
    axes[0].plot(res.t, np.degrees(res.phi), lw=2, label='rotation')
    axes[0].plot(res.t, np.degrees(res.phi_ref), 'r-', lw=1, label='reference')
    axes[0].set_ylabel('Rotation (deg)')
    axes[0].legend(loc='best')
    axes[1].plot(res.t, res.s * 1000.0, lw=2)
    axes[1].set_ylabel('Elongation (mm)')
    axes[2].plot(res.t, res.pressure / PSI, lw=2)
    axes[2].set_ylabel('Pressure (psi)')
    for ax in axes:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_linear_steps(params, gain_sets: Dict[str, Tuple[float, float, float]], step: float,
                      path: str) -> str:
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4))
    pl = _plant(params)
    for label, (kp, ki, kd) in gain_sets.items():
        den = characteristic_polynomial(pl, kp, ki, kd)
        poles = np.roots(den)
        if not np.all(poles.real < 0):
            continue
        t = np.linspace(0, min(20.0, 10.0 / max(float(np.min(-poles.real)), 1e-3)), 3000)
        y = _poly_step_response([pl.actuated_gain * kp, pl.actuated_gain * ki], den, t) * step
        pr = _poly_step_response(np.polymul([kp, ki], [pl.inertia, pl.damping, pl.stiffness]), den, t)
        axes[0].plot(t, np.degrees(y), label=label)
        axes[1].plot(t, pr * abs(step) / PSI, label=label)
    axes[0].set_ylabel('|rotation| (deg)')
    axes[1].set_ylabel('Pressure (psi), linear, unclamped')
    for ax in axes:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
        ax.legend(loc='best', fontsize=8)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


# ---------------------------------------------------------------------- CLI
def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='free tune',
        description='Root loci, linear step analysis, gain search and nonlinear check of the '
                    'FREE rotation PID (thesis Sec. 3.2).')
    ap.add_argument('--params', required=True,
                    help='FREE parameter set name (free_sim config/free_params.yaml)')
    ap.add_argument('--params-file', default=None,
                    help='YAML file with parameter_sets (default: free_sim\'s)')
    ap.add_argument('--kp', type=float, help='Pa/rad (default: the thesis gains for the set)')
    ap.add_argument('--ki', type=float, help='Pa/(rad s)')
    ap.add_argument('--kd', type=float, help='Pa s/rad')
    ap.add_argument('--root-locus', choices=('kp', 'ki', 'kd', 'all'), help='root locus for one gain')
    ap.add_argument('--gain-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                    help='root-locus gain range (log-spaced, plus 0)')
    ap.add_argument('--search', action='store_true', help='search the fastest gains without overshoot')
    ap.add_argument('--step-deg', type=float, default=25.0, help='step size for analysis/search (deg)')
    ap.add_argument('--p-max-psi', type=float, default=DEFAULT_OUTPUT_MAX / PSI,
                    help='pressure limit (psi), default 10')
    ap.add_argument('--overshoot-tol', type=float, default=0.1, help='max overshoot for "no overshoot" (%%)')
    ap.add_argument('--kp-range', type=float, nargs=3, metavar=('MIN', 'MAX', 'N'), default=(1e2, 1e6, 41))
    ap.add_argument('--ki-range', type=float, nargs=3, metavar=('MIN', 'MAX', 'N'), default=(1e3, 1e8, 51))
    ap.add_argument('--kd-values', type=float, nargs='+', default=[0.0])
    ap.add_argument('--control-period', type=float, default=None,
                    help='search: require the sampled loop to be stable at this period (s); '
                         'default: --dt; 0 disables')
    ap.add_argument('--min-damping', type=float, default=0.0,
                    help='search: minimum damping ratio of every closed-loop pole (default off)')
    ap.add_argument('--check', action='store_true',
                    help='verify the gains (searched ones with --search) in the nonlinear model; '
                         'exit 1 if a step overshoots by more than the band or does not settle')
    ap.add_argument('--setpoints-deg', type=float, nargs='+', default=None,
                    help='set-points for --check (deg, FREE coordinates; default: one step of '
                         '--step-deg in the direction pressure rotates the FREE)')
    ap.add_argument('--hold', type=float, default=3.0, help='seconds per set-point in --check')
    ap.add_argument('--band-deg', type=float, default=1.0, help='settling band for --check (deg)')
    ap.add_argument('--dt', type=float, default=1e-3, help='control period for --check (s)')
    ap.add_argument('--trajectory-time', type=float, default=None,
                    help='--check with cubic trajectories (Eq. 3.29) of this duration')
    ap.add_argument('--anti-windup', default=AntiWindup.CONDITIONAL.value,
                    choices=[a.value for a in AntiWindup])
    ap.add_argument('--out', default=None, help='directory for PNG plots')
    return ap


build_parser = _build_parser


def main(argv=None) -> int:
    ap = _build_parser()
    try:
        args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    return run(args)


def run(args, extra_check=None) -> int:
    """Run the CLI on parsed ``args`` (from :func:`build_parser`, possibly extended).

    ``extra_check``: see :func:`_run`.  free_bringup's ``./free tune`` front end passes its
    ``--check-lockstep`` (the real lockstep graph) this way, so this package never imports
    free_bringup, which depends on it."""
    try:
        return _run(args, extra_check)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f'free tune: error: {msg}', file=sys.stderr)
        return 2


def _run(args, extra_check=None) -> int:
    """The CLI.  ``extra_check(params, gains, setpoints, nonlinear, args) -> rc``, if given,
    runs after the in-process nonlinear check (which it implies) with the same gains and
    set-points, e.g. the same check through the real lockstep graph."""
    from free_sim.params import load_parameter_set
    p = load_parameter_set(args.params, args.params_file)
    pl = rotation_plant(p)
    defaults = THESIS_GAINS.get(args.params)
    given = (args.kp, args.ki, args.kd)
    if defaults is None and (args.kp is None or args.ki is None):
        raise ValueError(f'no thesis gains known for {args.params!r}: give --kp and --ki')
    kp, ki, kd = (g if g is not None else (defaults[i] if defaults else 0.0) for i, g in enumerate(given))
    kp, ki, kd = _gains(kp, ki, kd)
    if not args.p_max_psi > 0:
        raise ValueError('--p-max-psi must be > 0')
    if not 0.0 < abs(args.step_deg) < 360.0:
        raise ValueError('--step-deg must be non-zero and below 360')
    p_max = args.p_max_psi * PSI
    step = math.radians(abs(args.step_deg))
    out = args.out
    if out:
        os.makedirs(out, exist_ok=True)

    print(f'parameter set {args.params}: Gamma = {math.degrees(p.winding_angle):.1f} deg '
          f'({"left" if pl.sign > 0 else "right"}-handed: pressure rotates phi '
          f'{"positively" if pl.sign > 0 else "negatively"}), L = {p.length:.3g} m, R = {p.radius:.3g} m')
    print(f'  I_l = {pl.inertia:.4g} kg m^2, c_t = {pl.damping:.4g} N m s/rad, k_t = {pl.stiffness:.4g} '
          f'N m/rad, |C2| = {pl.actuated_gain:.4g} m^3 (Eq. 3.19)')
    print(f'  characteristic polynomial (actuated coordinate, Eq. 3.21): '
          f'{np.array2string(characteristic_polynomial(pl, kp, ki, kd), precision=5)}')
    a = analyze_step(pl, kp, ki, kd, step)
    print(f'\nlinear closed loop, step {math.degrees(step):.3g} deg, p_max {args.p_max_psi:.3g} psi:')
    print('  poles: ' + ', '.join(f'{z:.5g}' for z in closed_loop_poles(pl, kp, ki, kd)))
    print(TABLE_HEADER)
    print(a.row())
    print(f'  sampled loop (ZOH, as the controller node runs it): stable for control periods below '
          f'{1e3 * max_stable_period(pl, kp, ki, kd):.3g} ms (at phi = 0)')
    if a.stable and a.peak_pressure > p_max:
        print('  note: the linear pressure peak exceeds p_max -> the clamp is active and the '
              'linear result is optimistic')

    if args.root_locus:
        whichs = GAIN_NAMES if args.root_locus == 'all' else (args.root_locus,)
        for which in whichs:
            nominal = {'kp': kp, 'ki': ki, 'kd': kd}[which]
            gains = None
            if args.gain_range:
                lo, hi = args.gain_range
                if not 0 < lo < hi:
                    raise ValueError('--gain-range needs 0 < MIN < MAX')
                gains = np.concatenate([[0.0], np.geomspace(lo, hi, 2000)])
            rl = root_locus(pl, which, gains, kp, ki, kd)
            print(f'\nroot locus for {which} ({", ".join(f"{k}={v:.4g}" for k, v in rl.fixed.items())}):')
            print(f'  open-loop poles {np.array2string(rl.open_loop_poles, precision=4)}, zeros '
                  f'{np.array2string(rl.open_loop_zeros, precision=4)}')
            for sb, kb in rl.break_points:
                print(f'  break point on the real axis at s = {sb:.5g} 1/s for {which} = {kb:.5g}')
            print(f'{which:>12}   closed-loop poles')
            idx = np.unique(np.linspace(0, len(rl.gains) - 1, 13).astype(int))
            for i in idx:
                print(f'{rl.gains[i]:12.5g}   ' + '  '.join(f'{z:.5g}' for z in rl.loci[i]))
            if nominal > 0:
                poles = closed_loop_poles(pl, kp, ki, kd)
                print(f'{nominal:12.5g}*  ' + '  '.join(f'{z:.5g}' for z in poles))
            if out:
                path = plot_root_locus(rl, os.path.join(out, f'root_locus_{which}.png'),
                                       mark={which: nominal} if nominal > 0 else None)
                print(f'  plot: {path}')

    best = None
    if args.search:
        kpr, kir = args.kp_range, args.ki_range
        for name, (lo, hi, n) in (('--kp-range', kpr), ('--ki-range', kir)):
            if not (0 < lo < hi and n >= 2):
                raise ValueError(f'{name} needs 0 < MIN < MAX and N >= 2')
        period = args.dt if args.control_period is None else args.control_period
        if period < 0:
            raise ValueError('--control-period must be >= 0')
        res = search_gains(p, p_max, step, np.geomspace(kpr[0], kpr[1], int(kpr[2])),
                           np.geomspace(kir[0], kir[1], int(kir[2])), args.kd_values,
                           args.overshoot_tol, control_period=period or None,
                           min_damping_ratio=args.min_damping)
        print(f'\ngain search: {res.evaluated} candidates, {len(res.feasible)} feasible '
              f'(stable, overshoot <= {args.overshoot_tol} %, 0 <= P <= {args.p_max_psi:.3g} psi '
              f'for a {math.degrees(step):.3g} deg step'
              + (f', sampled loop stable at {period:g} s' if period else '')
              + (f', damping >= {args.min_damping:g}' if args.min_damping > 0 else '') + ')')
        if res.best is None:
            print('  no feasible gains in the search range')
            return 1
        print(TABLE_HEADER)
        for r in res.feasible[:10]:
            print(r.row())
        best = res.best
        print(f'best: Kp = {best.kp:.5g} Pa/rad, Ki = {best.ki:.5g} Pa/(rad s), Kd = {best.kd:.5g} Pa s/rad'
              f'  (max stable control period '
              f'{1e3 * max_stable_period(pl, best.kp, best.ki, best.kd):.3g} ms)')
        if out:
            sets = {'best': (best.kp, best.ki, best.kd), 'given': (kp, ki, kd)}
            print('  plot: ' + plot_linear_steps(pl, sets, step, os.path.join(out, 'linear_steps.png')))

    rc = 0
    if args.check or extra_check is not None:
        gk = (best.kp, best.ki, best.kd) if best is not None else (kp, ki, kd)
        gains = PidGains(kp=gk[0], ki=gk[1], kd=gk[2], output_max=p_max,
                         anti_windup=AntiWindup(args.anti_windup))
        sps = ([math.radians(v) for v in args.setpoints_deg] if args.setpoints_deg
               else [pl.sign * step])
        res_nl = verify_nonlinear(p, gains, sps, dt=args.dt, hold_time=args.hold,
                                  trajectory_time=args.trajectory_time,
                                  band=math.radians(args.band_deg))
        print(f'\nnonlinear check (FreeModel + PidController, dt = {args.dt:g} s, band '
              f'{args.band_deg:g} deg, Kp = {gk[0]:.5g}, Ki = {gk[1]:.5g}, Kd = {gk[2]:.5g}):')
        print(NL_HEADER)
        for m in res_nl.steps:
            print(m.row())
        if res_nl.diverged:
            print(f'  the rotation ran away and left the model domain at {res_nl.diverged}')
        ok = res_nl.passed()
        print('check: ' + ('PASS' if ok else 'FAIL') + ' (every step settles within the band and '
              'overshoots by less than the band)')
        if out:
            print('  plot: ' + plot_nonlinear(res_nl, os.path.join(out, 'nonlinear_check.png'),
                                              f'{args.params}: Kp={gk[0]:.4g} Ki={gk[1]:.4g} Kd={gk[2]:.4g}'))
        rc = 0 if ok else 1
        if extra_check is not None:
            rc = max(rc, int(extra_check(p, gains, sps, res_nl, args) or 0))
    return rc


if __name__ == '__main__':
    sys.exit(main())
