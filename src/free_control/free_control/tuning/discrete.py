"""The sampled loop as the controller runs it: ZOH plant, backward-rectangle integral
(z-plane poles and the largest stable control period)."""
from __future__ import annotations

import functools
import math

import numpy as np

from free_control.tuning.plant import _gains, _plant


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
