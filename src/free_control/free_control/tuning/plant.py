"""The linearised rotation plant of a FREE and its closed loops with the PID (thesis
Eqs. 3.17-3.25; see the package docstring for the handedness correction)."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Tuple

import numpy as np

from free_control.pid import DerivativeMode
from free_control.rotation import plant_sign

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
