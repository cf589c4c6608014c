"""Statics and the linearised FREE model, thesis Sec. 3.2, Eqs. (3.16)-(3.19).

Linearising Eqs. (2.17)/(2.18) about s = φ = 0 (Eqs. 3.7-3.15) every geometry-dependent
term multiplies P, so to first order the pressure terms are evaluated at the undeformed
geometry (Eqs. 3.16, 3.17, open loop):

    m_l s̈ = C1 P - k_e s - c_e ṡ + F_l,      C1 = π R² (1 - 2 cot²Γ)   (3.18)
    I_l φ̈ = -C2 P - k_t φ - c_t φ̇ + M_l,     C2 = 2π R³ cotΓ           (3.19)

(Eq. (3.11) in the thesis is missing a square: cot²γ ≈ cot²Γ(1 + 2s/(L sin²Γ)); it does not
enter (3.16)-(3.19).)  For Γ < 0, C2 < 0: pressure rotates positively.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import numpy as np

from free_sim.equations import accelerations
from free_sim.params import FreeParams


def linear_constants(p: FreeParams) -> Tuple[float, float]:
    """(C1, C2) of Eqs. (3.18), (3.19): C1 = πR²(1 - 2cot²Γ) (m²), C2 = 2πR³cotΓ (m³)."""
    cot = 1.0 / math.tan(p.winding_angle)
    return (math.pi * p.radius ** 2 * (1.0 - 2.0 * cot * cot),
            2.0 * math.pi * p.radius ** 3 * cot)


def _need_stiffness(p: FreeParams, which: str) -> None:
    if 'e' in which and p.k_e <= 0.0:
        raise ValueError('no static equilibrium with k_e = 0 (axial motion is unbounded)')
    if 't' in which and p.k_t <= 0.0:
        raise ValueError('no static equilibrium with k_t = 0 (rotation is unbounded)')


def linear_static(p: FreeParams, pressure):
    """Static (s, φ) of the linearised model, Eqs. (3.16)/(3.17) with K = 0 and ṡ = φ̇ = 0:

    k_e s = C1 P + F_l,   k_t φ = -C2 P + M_l.   Works with float or array pressure.
    """
    _need_stiffness(p, 'et')
    c1, c2 = linear_constants(p)
    return ((c1 * pressure + p.force_load) / p.k_e,
            (-c2 * pressure + p.external_moment) / p.k_t)


def pressure_for_rotation(p: FreeParams, phi):
    """Static feed-forward pressure (Pa) that holds rotation φ in the linear model (3.17).

    P = (M_l - k_t φ) / C2.  Negative when φ has the wrong sign for the winding handedness
    (the regulator cannot deliver it -- the caller clamps).
    """
    _, c2 = linear_constants(p)
    return (p.external_moment - p.k_t * phi) / c2


def _position_jacobian(p: FreeParams, s: float, phi: float, pressure: float) -> np.ndarray:
    """∂(s̈, φ̈)/∂(s, φ) at zero velocity (central differences of Eqs. 2.17/2.18)."""
    jac = np.zeros((2, 2))
    for j, scale in enumerate((p.length, 1.0)):
        h = 1e-6 * scale
        xp = [s, phi]
        xm = [s, phi]
        xp[j] += h
        xm[j] -= h
        ap = accelerations(p, xp[0], xp[1], 0.0, 0.0, pressure)
        am = accelerations(p, xm[0], xm[1], 0.0, 0.0, pressure)
        jac[0, j] = (ap[0] - am[0]) / (2 * h)
        jac[1, j] = (ap[1] - am[1]) / (2 * h)
    return jac


def _is_stable(p: FreeParams, s: float, phi: float, pressure: float) -> bool:
    lam = np.linalg.eigvals(_position_jacobian(p, s, phi, pressure))
    return bool(np.all(lam.real < 0.0) and np.all(np.abs(lam.imag) <= 1e-9 * np.abs(lam)))


def _solve_static(p: FreeParams, P: float, start) -> Optional[np.ndarray]:
    from scipy.optimize import root

    m, inertia = p.end_cap_mass, p.inertia

    def residual(x):
        try:
            sa, pa = accelerations(p, x[0], x[1], 0.0, 0.0, P)
        except ValueError:  # outside the geometric domain
            return np.array((1.0, 1.0)) * 1e3
        # net load / stiffness: a displacement (m, rad)
        return np.array((sa * m / p.k_e, pa * inertia / p.k_t))

    sol = root(residual, np.asarray(start, dtype=float), method='hybr', options={'xtol': 1e-14})
    if np.all(np.abs(residual(sol.x)) <= 1e-12 * (1.0 + np.abs(sol.x))):
        return sol.x
    return None


def static_equilibrium(p: FreeParams, pressure: float,
                       x0: Optional[Tuple[float, float]] = None) -> Tuple[float, float]:
    """Stable nonlinear static equilibrium (s, φ) of Eqs. (2.17)/(2.18) at constant ``pressure``.

    Solves F_l - k_e s + π r²P(1 - 2cot²γ) = 0 and M_l - k_t φ - 2π r³P cotγ = 0 with
    scipy.optimize.root, starting from ``linear_static`` (or ``x0``); if that fails or
    lands on an unstable branch, by continuation in P from 0.

    RuntimeError if there is none: as the fibres unwind, r of Eq. (2.2) grows and the
    pressure moment outgrows k_t·φ, so above ``critical_pressure(p)`` the lumped model has
    no equilibrium (rotation runs away) -- ≈ 48 kPa (7.0 psi) for thesis_sec6_2_40deg.
    """
    _need_stiffness(p, 'et')
    P = float(pressure)
    if not math.isfinite(P):
        raise ValueError(f'pressure must be finite, got {pressure!r}')
    start = linear_static(p, P) if x0 is None else x0
    x = _solve_static(p, P, start)
    if x is not None and _is_stable(p, x[0], x[1], P):
        return float(x[0]), float(x[1])
    for n in (16, 256):
        x = np.array(linear_static(p, 0.0))
        for k in range(1, n + 1):
            x = _solve_static(p, P * k / n, x)
            if x is None:
                break
        if x is not None and _is_stable(p, x[0], x[1], P):
            return float(x[0]), float(x[1])
    raise RuntimeError(f'no stable static equilibrium at P = {P:.6g} Pa: above the critical '
                       f'pressure the unwinding fibres (Eq. 2.2) make the rotation run away')


def critical_pressure(p: FreeParams, p_max: float = 1e6, rtol: float = 1e-6) -> float:
    """Highest pressure (Pa, ≤ p_max) with a stable static equilibrium (bisection).

    Returns ``p_max`` if the equilibrium exists all the way up to it.
    """
    def ok(P):
        try:
            static_equilibrium(p, P)
            return True
        except RuntimeError:
            return False

    if ok(p_max):
        return float(p_max)
    lo, hi = 0.0, float(p_max)
    while hi - lo > rtol * hi:
        mid = 0.5 * (lo + hi)
        if ok(mid):
            lo = mid
        else:
            hi = mid
    return lo


FOLD_MARGIN = 0.95   # reachable_rotation: stay this fraction of the critical pressure below the fold


def reachable_rotation(p: FreeParams, p_max: float, fold_margin: float = FOLD_MARGIN) -> Tuple[float, float]:
    """Rotations (rad, relative to the rest rotation at 0 Pa) the FREE can hold statically
    with a pressure in [0, p_max]: ``(lo, hi)``, lo ≤ 0 ≤ hi (one of them 0, by the winding
    handedness: Γ < 0 turns positive).

    The end is the nonlinear static equilibrium (Eqs. 2.17/2.18, :func:`static_equilibrium`)
    at P_top = p_max, or — when ``critical_pressure`` lies below p_max — at ``fold_margin`` x
    the critical pressure: at the fold itself the equilibrium is only neutrally stable, so
    any overshoot there makes the rotation run away out of the model's domain
    (thesis_sec6_2_40deg: P_crit ≈ 48 kPa, φ(P_crit) ≈ 3.50 rad, φ(0.95 P_crit) ≈ 2.7 rad).
    ValueError without an equilibrium at all (k_e or k_t = 0) or for a bad p_max.
    """
    p_max = float(p_max)
    if not (p_max >= 0.0 and math.isfinite(p_max)):
        raise ValueError(f'p_max must be a finite pressure >= 0 (Pa), got {p_max!r}')
    if not 0.0 < fold_margin <= 1.0:
        raise ValueError(f'fold_margin must be in (0, 1], got {fold_margin!r}')
    _need_stiffness(p, 'et')
    x0 = np.array(static_equilibrium(p, 0.0))
    # continuation in P from 0 (warm starts: fast, and it stays on the stable branch); at the
    # first pressure without a stable equilibrium, bisect for the fold
    steps = 64
    x, p_ok, p_bad = x0, 0.0, None
    for k in range(1, steps + 1):
        P = p_max * k / steps
        xn = _solve_static(p, P, x)
        if xn is None or not _is_stable(p, xn[0], xn[1], P):
            p_bad = P
            break
        x, p_ok = xn, P
    if p_bad is not None:
        while p_bad - p_ok > 1e-5 * p_bad:
            mid = 0.5 * (p_ok + p_bad)
            xn = _solve_static(p, mid, x)
            if xn is None or not _is_stable(p, xn[0], xn[1], mid):
                p_bad = mid
            else:
                x, p_ok = xn, mid
        p_top = fold_margin * p_ok
        x = x0
        for k in range(1, steps + 1):   # back along the branch to the margin below the fold
            x = _solve_static(p, p_top * k / steps, x)
            if x is None:
                raise RuntimeError(f'no static equilibrium at {p_top * k / steps:.6g} Pa below the fold')
    d = float(x[1] - x0[1])
    return (min(d, 0.0), max(d, 0.0))


def linear_state_space(p: FreeParams, operating_pressure: Optional[float] = None):
    """Open-loop linear plant (A, B, C, D): states [s, φ, ṡ, φ̇], input P (Pa), outputs s, φ.

    ``operating_pressure=None`` -> the thesis linearisation about s = φ = 0, Eqs. (3.16),
    (3.17) without the controller (F_l, M_l are constant disturbances, not in B):

        A = [[0, 0, 1, 0], [0, 0, 0, 1], [-k_e/m, 0, -c_e/m, 0], [0, -k_t/I, 0, -c_t/I]]
        B = [0, 0, C1/m, -C2/I]ᵀ,  C = [I₂ 0],  D = 0

    A number -> linearised about the nonlinear static equilibrium at that pressure
    (central differences of Eqs. 2.17/2.18; B exact since they are linear in P); the states
    are then deviations from that equilibrium.
    """
    m, inertia = p.end_cap_mass, p.inertia
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    A[2, 2] = -p.c_e / m
    A[3, 3] = -p.c_t / inertia
    B = np.zeros((4, 1))
    C = np.zeros((2, 4))
    C[0, 0] = C[1, 1] = 1.0
    D = np.zeros((2, 1))
    if operating_pressure is None:
        c1, c2 = linear_constants(p)
        A[2, 0] = -p.k_e / m
        A[3, 1] = -p.k_t / inertia
        B[2, 0] = c1 / m
        B[3, 0] = -c2 / inertia
        return A, B, C, D
    P0 = float(operating_pressure)
    s0, phi0 = static_equilibrium(p, P0)
    A[2:, :2] = _position_jacobian(p, s0, phi0, P0)
    a1 = accelerations(p, s0, phi0, 0.0, 0.0, 1.0)
    a0 = accelerations(p, s0, phi0, 0.0, 0.0, 0.0)
    B[2, 0] = a1[0] - a0[0]
    B[3, 0] = a1[1] - a0[1]
    return A, B, C, D
