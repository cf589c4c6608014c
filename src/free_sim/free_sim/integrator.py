"""Time integration of the FREE equations of motion (2.17)/(2.18).

* ``FreeModel`` -- fast fixed-step RK4 for real-time simulation: the pressure is held
  constant over each ``step(pressure, dt)`` (zero-order hold, as a DAQ does) and the step
  is split into equal substeps ≤ ``max_substep``.  Hand-written with plain floats.
* ``simulate`` -- reference solution with ``scipy.integrate.solve_ivp`` (tests, offline tools).

Trig-free form used by FreeModel.  With c = cosγ = (L+s)cosΓ/L (2.1) and
D = L·tanΓ/R + φ (2.2), r = L·tanγ/D gives r² = L²(1-c²)/(c²D²), hence

    π r² P (1 - 2cot²γ) = π P L² (1 - 3c²) / (c² D²)
    2π r³ P cotγ        = 2π P L³ (1 - c²) / (c² D³)

exactly (sinγ enters only squared, so the sign of γ drops out).  No acos/tan/sqrt per
evaluation; ``accelerations`` (literal trig form) cross-checks it in the tests.
"""
from __future__ import annotations

import inspect
import math
from typing import Callable, Tuple, Union

import numpy as np

from free_sim.equations import ModelDomainError, accelerations, fiber_angle, radius
from free_sim.params import FreeParams


def _constants(p: FreeParams) -> tuple:
    m, inertia = p.end_cap_mass, p.inertia
    c0 = math.cos(p.winding_angle)
    return (c0,                                   # cosΓ
            c0 / p.length,                        # dc/ds
            p.length * math.tan(p.winding_angle) / p.radius,   # D at φ = 0
            p.force_load / m, p.k_e / m, p.c_e / m,
            p.external_moment / inertia, p.k_t / inertia, p.c_t / inertia,
            math.pi * p.length ** 2 / m,          # × P → axial pressure term scale
            -2.0 * math.pi * p.length ** 3 / inertia)  # × P → moment term scale


def _as_state(state) -> Tuple[float, float, float, float]:
    if state is None:
        return 0.0, 0.0, 0.0, 0.0
    try:
        vals = tuple(float(x) for x in np.asarray(state, dtype=float).reshape(-1))
    except (TypeError, ValueError):
        raise ValueError(f'state must be 4 numbers [s, phi, s_dot, phi_dot], '
                         f'got {state!r}') from None
    if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
        raise ValueError(f'state must be 4 finite numbers [s, phi, s_dot, phi_dot], got {state!r}')
    return vals


class FreeModel:
    """One FREE integrated in real time: state [s, φ, ṡ, φ̇], fixed-step RK4, ZOH pressure.

    ``state=None`` starts from rest at s = φ = 0 (the thesis initial condition, App. A).
    A step that would leave the geometric domain raises ModelDomainError and leaves the
    state unchanged (steps are atomic).
    """

    def __init__(self, params: FreeParams, state=None, max_substep: float = 1e-4):
        max_substep = float(max_substep)
        if not (max_substep > 0.0 and math.isfinite(max_substep)):
            raise ValueError(f'max_substep must be a positive finite time (s), got {max_substep!r}')
        self._h = max_substep
        self.params = params
        self.reset(state)

    # ------------------------------------------------------------------ configuration
    @property
    def params(self) -> FreeParams:
        return self._params

    @params.setter
    def params(self, params: FreeParams) -> None:
        """Change parameters live; the state is kept."""
        if not isinstance(params, FreeParams):
            raise TypeError(f'params must be FreeParams, got {type(params).__name__}')
        params.validate()
        self._params = params
        self._k = _constants(params)

    @property
    def max_substep(self) -> float:
        return self._h

    def reset(self, state=None, time: float = 0.0) -> np.ndarray:
        """Set the state (default: rest at s = φ = 0), time and last pressure (0)."""
        s, phi, v, w = _as_state(state)
        self._check_domain(s, phi)
        self._s, self._phi, self._v, self._w = s, phi, v, w
        self._time = float(time)
        self._pressure = 0.0
        return self.state

    # ------------------------------------------------------------------ state access
    @property
    def state(self) -> np.ndarray:
        """Copy of [s, φ, ṡ, φ̇] (m, rad, m/s, rad/s)."""
        return np.array((self._s, self._phi, self._v, self._w))

    @property
    def time(self) -> float:
        """Simulated time (s) since reset."""
        return self._time

    @property
    def pressure(self) -> float:
        """Pressure (Pa, gauge) applied during the last step."""
        return self._pressure

    @property
    def last_accelerations(self) -> Tuple[float, float]:
        """(s̈, φ̈) at the current state under the last applied pressure (for the IMU)."""
        return self._accel(self._s, self._phi, self._v, self._w, self._pressure)

    @property
    def current_fiber_angle(self) -> float:
        """γ at the current state, Eq. (2.1) (rad, signed like Γ)."""
        return fiber_angle(self._params, self._s)

    @property
    def current_radius(self) -> float:
        """r at the current state, Eq. (2.2) (m)."""
        return radius(self._params, self._s, self._phi)

    # ------------------------------------------------------------------ dynamics
    def _accel(self, s, phi, v, w, pressure):
        c0, kc, th0, fa, ka, ca, fb, kb, cb, As, Ap = self._k
        c = c0 + s * kc
        c2 = c * c
        d = th0 + phi
        g = 1.0 / (c2 * d * d)
        return (fa - ka * s - ca * v + pressure * As * (1.0 - 3.0 * c2) * g,
                fb - kb * phi - cb * w + pressure * Ap * (1.0 - c2) * g / d)

    def _check_domain(self, s, phi):
        c0, kc, th0 = self._k[:3]
        c = c0 + s * kc
        if not 0.0 < c < 1.0 or (th0 + phi) * th0 <= 0.0:
            raise ModelDomainError(
                f'FREE state s={s!r} m, phi={phi!r} rad is outside the model domain '
                f'(fibre length reached, non-positive length or fibres unwound)')

    def step(self, pressure: float, dt: float) -> np.ndarray:
        """Advance by ``dt`` (s) with ``pressure`` (Pa, gauge) held constant; return the new state.

        Fixed-step classical RK4 with n = ceil(dt / max_substep) equal substeps.
        Non-finite pressure or a negative / non-finite dt -> ValueError.
        """
        P = float(pressure)
        dt = float(dt)
        if not math.isfinite(P):
            raise ValueError(f'pressure must be finite (Pa), got {pressure!r}')
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a non-negative finite time (s), got {dt!r}')
        if dt == 0.0:
            self._pressure = P
            return self.state
        n = math.ceil(dt / self._h - 1e-9)
        if n < 1:
            n = 1
        h = dt / n
        h2 = 0.5 * h
        h6 = h / 6.0
        # constants as fast locals (LOAD_FAST is what makes this ~2x quicker)
        c0, kc, th0, fa, ka, ca, fb, kb, cb, As, Ap = self._k
        As = As * P
        As3 = 3.0 * As
        Ap = Ap * P
        s, phi, v, w = self._s, self._phi, self._v, self._w
        for _ in range(n):
            c = c0 + s * kc
            d = th0 + phi
            if not 0.0 < c < 1.0 or d * th0 <= 0.0:
                self._raise_domain(s, phi)
            c2 = c * c
            g = 1.0 / (c2 * d * d)
            a1 = fa - ka * s - ca * v + (As - As3 * c2) * g
            b1 = fb - kb * phi - cb * w + (Ap - Ap * c2) * g / d
            s2 = s + h2 * v
            p2 = phi + h2 * w
            v2 = v + h2 * a1
            w2 = w + h2 * b1
            c = c0 + s2 * kc
            c2 = c * c
            d = th0 + p2
            g = 1.0 / (c2 * d * d)
            a2 = fa - ka * s2 - ca * v2 + (As - As3 * c2) * g
            b2 = fb - kb * p2 - cb * w2 + (Ap - Ap * c2) * g / d
            s3 = s + h2 * v2
            p3 = phi + h2 * w2
            v3 = v + h2 * a2
            w3 = w + h2 * b2
            c = c0 + s3 * kc
            c2 = c * c
            d = th0 + p3
            g = 1.0 / (c2 * d * d)
            a3 = fa - ka * s3 - ca * v3 + (As - As3 * c2) * g
            b3 = fb - kb * p3 - cb * w3 + (Ap - Ap * c2) * g / d
            s4 = s + h * v3
            p4 = phi + h * w3
            v4 = v + h * a3
            w4 = w + h * b3
            c = c0 + s4 * kc
            c2 = c * c
            d = th0 + p4
            g = 1.0 / (c2 * d * d)
            a4 = fa - ka * s4 - ca * v4 + (As - As3 * c2) * g
            b4 = fb - kb * p4 - cb * w4 + (Ap - Ap * c2) * g / d
            s += h6 * (v + 2.0 * (v2 + v3) + v4)
            phi += h6 * (w + 2.0 * (w2 + w3) + w4)
            v += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            w += h6 * (b1 + 2.0 * (b2 + b3) + b4)
        if not math.isfinite(s + phi + v + w):
            raise ModelDomainError(f'FREE state became non-finite during a {dt} s step at '
                                   f't = {self._time} s (pressure {P} Pa)')
        self._check_domain(s, phi)
        self._s, self._phi, self._v, self._w = s, phi, v, w
        self._time += dt
        self._pressure = P
        return np.array((s, phi, v, w))

    def _raise_domain(self, s, phi):
        self._check_domain(s, phi)
        raise ModelDomainError(f'FREE state s={s!r}, phi={phi!r} outside the model domain')

    def __repr__(self) -> str:
        return (f'FreeModel(t={self._time:.6g} s, s={self._s:.6g} m, phi={self._phi:.6g} rad, '
                f'Γ={self._params.winding_angle_deg:.4g}°)')


# ---------------------------------------------------------------------- reference solver
PressureInput = Union[float, Callable[..., float]]


def _pressure_callable(pressure_fn: PressureInput) -> Callable[[float, np.ndarray], float]:
    if not callable(pressure_fn):
        value = float(pressure_fn)
        if not math.isfinite(value):
            raise ValueError(f'pressure must be finite, got {pressure_fn!r}')
        return lambda t, y: value
    try:
        inspect.signature(pressure_fn).bind(0.0, None)
        return pressure_fn
    except TypeError:
        return lambda t, y: pressure_fn(t)
    except ValueError:  # builtins without a signature: assume f(t)
        return lambda t, y: pressure_fn(t)


def simulate(p: FreeParams, pressure_fn: PressureInput, t_end: float, y0=None,
             rtol: float = 1e-8, atol: float = 1e-10, t_eval=None,
             method: str = 'DOP853', max_step: float = np.inf):
    """Reference solution of Eqs. (2.17)/(2.18) with scipy.integrate.solve_ivp.

    ``pressure_fn`` is a constant (Pa), ``f(t)`` or ``f(t, y)`` (closed loop offline).
    Returns solve_ivp's result (``.t``, ``.y`` with rows s, φ, ṡ, φ̇); RuntimeError if the
    solver fails.  Discontinuous pressures are best split into segments (max_step helps).
    """
    from scipy.integrate import solve_ivp

    p.validate()
    t_end = float(t_end)
    if not (t_end > 0.0 and math.isfinite(t_end)):
        raise ValueError(f't_end must be a positive finite time, got {t_end!r}')
    y0 = np.array(_as_state(y0))
    pfun = _pressure_callable(pressure_fn)

    def rhs(t, y):
        s_ddot, phi_ddot = accelerations(p, y[0], y[1], y[2], y[3], float(pfun(t, y)))
        return (y[2], y[3], s_ddot, phi_ddot)

    sol = solve_ivp(rhs, (0.0, t_end), y0, method=method, rtol=rtol, atol=atol,
                    t_eval=t_eval, max_step=max_step)
    if not sol.success:
        raise RuntimeError(f'solve_ivp failed: {sol.message}')
    return sol
