"""Geometry and equations of motion of one FREE: thesis Eqs. (2.1), (2.2), (2.17), (2.18).

Pure Python (no rclpy); SI units.  State y = [s, φ, ṡ, φ̇]: s = l - L elongation of the
free end (m, +s from the fixed end towards the end cap), φ rotation of the end cap (rad,
right-handed about +s).

Sign convention.  The thesis writes γ = acos(l cosΓ / L) (2.1), which is always positive;
with Γ < 0 the MATLAB code (App. A) then gets a *negative* radius from (2.2), and the two
sign errors cancel in r³·cotγ.  Here γ carries the sign of Γ,

    γ = sign(Γ) · acos((L + s) cosΓ / L),

so r > 0 and cotγ < 0 for Γ < 0.  Every force and moment is identical to the MATLAB
freefunction (r² and r³·cotγ are invariant under the change), i.e. with Γ < 0 a positive
pressure gives a positive rotation -- no sign hack anywhere.

Domain.  The fibres are inextensible: the FREE cannot get longer than the fibre,
(L + s)·|cosΓ| / L < 1, nor shorter than zero, and (2.2) is singular when the fibres are
unwound, φ = -L·tanΓ / R.  Outside that domain the functions raise ModelDomainError.
"""
from __future__ import annotations

import math
from typing import Tuple

import numpy as np

from free_sim.params import FreeParams


class ModelDomainError(ValueError):
    """State outside the domain of Eqs. (2.1)/(2.2): l ≥ fibre length, l ≤ 0 or r ≤ 0."""


def _cos_gamma(p: FreeParams, s):
    return (p.length + s) * math.cos(p.winding_angle) / p.length


def fiber_angle(p: FreeParams, s):
    """Fibre angle γ of the deformed FREE, Eq. (2.1), signed like Γ (rad).

    γ = sign(Γ)·acos((L + s)·cosΓ / L).  Accepts a float or an array of s.
    """
    c = _cos_gamma(p, np.asarray(s, dtype=float) if np.ndim(s) else float(s))
    if np.ndim(c):
        if not np.all((c > 0.0) & (c < 1.0)):
            raise ModelDomainError(f'elongation outside the fibre-length domain '
                                   f'-L < s < L(1/cos|Γ| - 1) = {_s_max(p):.6g} m')
        return math.copysign(1.0, p.winding_angle) * np.arccos(c)
    if not 0.0 < c < 1.0:
        raise ModelDomainError(f'elongation s = {s!r} m outside the fibre-length domain '
                               f'-L < s < L(1/cos|Γ| - 1) = {_s_max(p):.6g} m')
    return math.copysign(math.acos(c), p.winding_angle)


def _s_max(p: FreeParams) -> float:
    return p.length * (1.0 / math.cos(p.winding_angle) - 1.0)


def twist_denominator(p: FreeParams, phi):
    """L·tanΓ/R + φ, the total fibre wrap angle (rad) that appears in Eq. (2.2)."""
    return p.length * math.tan(p.winding_angle) / p.radius + phi


def radius(p: FreeParams, s, phi):
    """Radius r of the deformed FREE, Eq. (2.2): r = L·tanγ / (L·tanΓ/R + φ), m (> 0).

    Accepts floats or arrays.  Raises ModelDomainError past the unwinding singularity
    φ = -L·tanΓ/R (where r would change sign).
    """
    gamma = fiber_angle(p, s)
    den = twist_denominator(p, np.asarray(phi, dtype=float) if np.ndim(phi) else float(phi))
    if np.ndim(gamma) or np.ndim(den):
        r = p.length * np.tan(gamma) / den
        if not np.all(r > 0.0):
            raise ModelDomainError('rotation past the fibre-unwinding singularity φ = -L·tanΓ/R '
                                   f'= {-twist_denominator(p, 0.0):.6g} rad')
        return r
    if den == 0.0 or (den > 0.0) != (p.winding_angle > 0.0):
        raise ModelDomainError(f'rotation φ = {phi!r} rad past the fibre-unwinding singularity '
                               f'φ = -L·tanΓ/R = {-twist_denominator(p, 0.0):.6g} rad')
    return p.length * math.tan(gamma) / den


def pressure_loads(p: FreeParams, s: float, phi: float, pressure: float) -> Tuple[float, float]:
    """Net axial force and moment of pressure + fibres on the end cap, Eqs. (2.5), (2.12)-(2.14).

    F = F_P + T_net·cosγ = π r² P (1 - 2cot²γ),   M = -r·T_net·sinγ = -2π r³ P cotγ.
    """
    gamma = fiber_angle(p, s)
    r = radius(p, s, phi)
    cot = 1.0 / math.tan(gamma)
    return (math.pi * r * r * pressure * (1.0 - 2.0 * cot * cot),
            -2.0 * math.pi * r ** 3 * pressure * cot)


def accelerations(p: FreeParams, s: float, phi: float, s_dot: float, phi_dot: float,
                  pressure: float) -> Tuple[float, float]:
    """(s̈, φ̈) from the equations of motion, Eqs. (2.17) and (2.18).

    m_l s̈ = F_l - k_e s - c_e ṡ + π r² P (1 - 2 cot²γ)
    I_l φ̈ = M_l - k_t φ - c_t φ̇ - 2π r³ P cotγ
    with γ, r from Eqs. (2.1), (2.2).  This is the literal (trigonometric) form, used by
    the reference integrator ``simulate``; FreeModel uses an algebraically identical
    trig-free form for speed.
    """
    f_p, m_p = pressure_loads(p, s, phi, pressure)
    s_ddot = (p.force_load - p.k_e * s - p.c_e * s_dot + f_p) / p.end_cap_mass
    phi_ddot = (p.external_moment - p.k_t * phi - p.c_t * phi_dot + m_p) / p.inertia
    return s_ddot, phi_ddot


def mechanical_energy(p: FreeParams, state) -> float:
    """Kinetic + elastic + load potential energy (J) for P = 0:

    E = ½ m_l ṡ² + ½ I_l φ̇² + ½ k_e s² + ½ k_t φ² - F_l s - M_l φ.
    With P = 0, dE/dt = -c_e ṡ² - c_t φ̇² ≤ 0 (Eqs. 2.17, 2.18).
    """
    s, phi, v, w = (float(x) for x in state)
    return (0.5 * p.end_cap_mass * v * v + 0.5 * p.inertia * w * w
            + 0.5 * p.k_e * s * s + 0.5 * p.k_t * phi * phi
            - p.force_load * s - p.external_moment * phi)
