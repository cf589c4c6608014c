"""Step responses of the linear closed loop: fast partial fractions on a pole-adapted
time grid, metrics from :mod:`free_control.step_metrics`, and python-control's step_info."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Dict, Optional

import numpy as np

from free_control import step_metrics
from free_control.pid import PSI
from free_control.tuning.plant import (
    _ct,
    _gains,
    _plant,
    characteristic_polynomial,
    closed_loop_poles,
    closed_loop_tf,
    pressure_tf,
)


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
    """Rise (10-90 %, crossings interpolated), settling (band ``settle``), overshoot (%) of a
    response from 0 to ``y_final`` (:func:`free_control.step_metrics.step_info`)."""
    return step_metrics.step_info(t, y, y_final, 0.0, settling_threshold=settle, interpolate=True)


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
