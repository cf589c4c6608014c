"""FREE rotation from an IMU quaternion, and the winding-handedness mapping.  No rclpy.

Rotation angle
--------------
The end cap rotates about the FREE axis (IMU z axis by default).  :func:`twist_angle`
extracts the rotation about that axis with a swing-twist decomposition
``q = q_swing * q_twist``: the twist is the quaternion ``(w, (v.a) a)`` (normalised), so the
angle is ``2 atan2(v.a, w)``, wrapped to (-pi, pi].  A small swing (the FREE bending or
the IMU mounted slightly tilted) changes the result only to second order.  The twist is
undefined when the rotation is a half turn about an axis perpendicular to the FREE axis
(``w`` and ``v.a`` both ~0): that raises ValueError.

:class:`RotationEstimator` unwraps the angle across +-pi, captures the zero at activation
(the thesis's Arduino sketch subtracts the initial Euler angle, Appendix B - but then takes
``abs()`` of the result, which folds negative rotations onto positive ones; we do not) and
gives phi_dot from the gyro component along the axis when available, else from a finite
difference.

Winding handedness (DESIGN.md: handled explicitly, not by a sign hack)
--------------------------------------------------------------------
Model convention (free_sim): the winding angle Gamma is signed and
``I phi'' = -2 pi r^3 P cot(gamma) - k_t phi - ...`` (Eq. 2.18), with gamma carrying the sign
of Gamma.  Hence ``d phi / d P`` has the sign of ``-sign(Gamma)``:

=================  ==============  ==========================  ================
winding_handedness Gamma           pressure rotates phi         plant_sign
=================  ==============  ==========================  ================
``'right'``        Gamma > 0       negatively (thesis Fig 2.14)  -1
``'left'``         Gamma < 0       positively (thesis Sec. 6.2)  +1
=================  ==============  ==========================  ================

('right' = the fibre is a right-handed helix about the +z axis that points from the fixed
end to the end cap: the fibre's azimuth grows with z, as ``L tan(Gamma)/R > 0`` in Eq. 2.2.)

The controller therefore tracks the *actuated coordinate* ``u = plant_sign * phi``: in u
the plant gain is positive and the PID (:mod:`free_control.pid`) with its output clamp
``[0, p_max]`` works unchanged.  ``u_d = plant_sign * phi_d``; a reference the FREE cannot
reach (u_d < 0: the wrong direction) simply saturates the pressure at 0.
"""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

from free_control.checks import finite as _finite

HANDEDNESS = ('left', 'right')
_TWIST_EPS = 1e-9




def wrap_angle(a: float) -> float:
    """Wrap to (-pi, pi]."""
    w = math.fmod(a + math.pi, 2.0 * math.pi)
    if w <= 0.0:
        w += 2.0 * math.pi
    return w - math.pi


def _unit(name: str, vec: Sequence[float]) -> Tuple[float, float, float]:
    try:
        x, y, z = (_finite(name, c) for c in vec)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'{name} must be 3 finite numbers: {exc}') from None
    n = math.sqrt(x * x + y * y + z * z)
    if n < 1e-12:
        raise ValueError(f'{name} must be non-zero')
    return x / n, y / n, z / n


def twist_angle(q_wxyz: Sequence[float], axis: Sequence[float] = (0.0, 0.0, 1.0)) -> float:
    """Rotation (rad, in (-pi, pi]) of quaternion ``(w, x, y, z)`` about ``axis``
    (swing-twist decomposition).  ValueError for malformed or degenerate input."""
    try:
        w, x, y, z = (_finite('quaternion', c) for c in q_wxyz)
    except (TypeError, ValueError) as exc:
        raise ValueError(f'quaternion must be 4 finite numbers (w, x, y, z): {exc}') from None
    return _twist(w, x, y, z, _unit('axis', axis))


def _twist(w: float, x: float, y: float, z: float, unit_axis: Tuple[float, float, float]) -> float:
    """:func:`twist_angle` of finite floats about an already normalised axis."""
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if n < 1e-9:
        raise ValueError('quaternion has zero norm')
    ax, ay, az = unit_axis
    proj = (x * ax + y * ay + z * az) / n
    w /= n
    if math.hypot(w, proj) < _TWIST_EPS:
        raise ValueError('twist undefined: half-turn swing perpendicular to the axis')
    return wrap_angle(2.0 * math.atan2(proj, w))


# ---------------------------------------------------------------------- handedness
def winding_sign(winding_angle: float) -> int:
    """``+1`` for Gamma > 0 ('right'), ``-1`` for Gamma < 0 ('left'); ValueError for 0."""
    g = _finite('winding_angle', winding_angle)
    if g == 0.0:
        raise ValueError('winding angle 0 has no handedness (no rotation with pressure)')
    return 1 if g > 0.0 else -1


def handedness_from_winding(winding_angle: float) -> str:
    return 'right' if winding_sign(winding_angle) > 0 else 'left'


def plant_sign(winding_handedness: Optional[str] = None,
               winding_angle: Optional[float] = None) -> int:
    """Sign of d(phi)/dP: ``-sign(Gamma)``; ``+1`` for 'left', ``-1`` for 'right'.

    Give the handedness, the signed winding angle, or both (they must agree).
    """
    s_h = s_g = None
    if winding_handedness is not None:
        h = str(winding_handedness).strip().lower()
        if h not in HANDEDNESS:
            raise ValueError(f"winding_handedness must be 'left' or 'right', got {winding_handedness!r}")
        s_h = 1 if h == 'left' else -1
    if winding_angle is not None:
        s_g = -winding_sign(winding_angle)
    if s_h is None and s_g is None:
        raise ValueError('need winding_handedness or winding_angle')
    if s_h is not None and s_g is not None and s_h != s_g:
        raise ValueError(f'winding_handedness {winding_handedness!r} contradicts winding angle '
                         f'{winding_angle} rad (Gamma<0 is left-handed)')
    return s_h if s_h is not None else s_g


def to_actuated(phi: float, sign: int) -> float:
    """Rotation coordinate -> actuated coordinate ``u = plant_sign * phi`` (also for rates)."""
    return sign * phi


def from_actuated(u: float, sign: int) -> float:
    """Inverse of :func:`to_actuated` (sign is +-1)."""
    return sign * u


# ---------------------------------------------------------------------- estimator
class RotationEstimator:
    """Unwrapped FREE rotation phi (rad) and rate (rad/s) relative to a captured zero.

    ``axis``: FREE axis in the IMU frame.  ``handedness_sign``: +1 when that axis points from
    the fixed end to the end cap (the direction phi is measured about), -1 when the IMU is
    mounted upside down.  This is the *sensor* mounting, not the winding handedness.
    ``rate_filter_time_constant``: optional first-order low-pass (s) on the finite-difference
    rate (not applied to a gyro rate).
    ``capture_on_first_sample``: the first sample after construction / :meth:`reset`
    defines phi = 0 (call :meth:`capture_zero` at activation to re-zero explicitly).
    """

    def __init__(self, axis: Sequence[float] = (0.0, 0.0, 1.0), handedness_sign: float = 1.0,
                 rate_filter_time_constant: float = 0.0, capture_on_first_sample: bool = True):
        self._auto_zero = bool(capture_on_first_sample)
        self._axis = _unit('axis', axis)
        if handedness_sign not in (1, -1, 1.0, -1.0):
            raise ValueError(f'handedness_sign must be +1 or -1, got {handedness_sign!r}')
        self._sign = float(handedness_sign)
        tf = _finite('rate_filter_time_constant', rate_filter_time_constant)
        if tf < 0.0:
            raise ValueError('rate_filter_time_constant must be >= 0')
        self._tf = tf
        self.reset()

    def reset(self) -> None:
        self._raw_prev: Optional[float] = None
        self._unwrapped = 0.0
        self._zero: Optional[float] = None
        self._capture_pending = self._auto_zero
        self._t_prev: Optional[float] = None
        self._phi = 0.0
        self._phi_dot = 0.0
        self.samples = 0

    @property
    def axis(self) -> Tuple[float, float, float]:
        return self._axis

    @property
    def auto_zero(self) -> bool:
        """The zero is captured from the first sample after construction / :meth:`reset`."""
        return self._auto_zero

    @property
    def zero_captured(self) -> bool:
        return self._zero is not None

    @property
    def has_sample(self) -> bool:
        return self._raw_prev is not None

    @property
    def phi(self) -> float:
        return self._phi

    @property
    def phi_dot(self) -> float:
        return self._phi_dot

    def capture_zero(self) -> None:
        """Make the current angle phi = 0 (at the next sample if there is none yet)."""
        if self._raw_prev is None:
            self._capture_pending = True
            return
        self._zero = self._unwrapped
        self._capture_pending = False
        self._phi = 0.0

    def update(self, t: float, q_wxyz: Sequence[float],
               angular_velocity: Optional[Sequence[float]] = None) -> Tuple[float, float]:
        """New IMU sample; returns ``(phi, phi_dot)``.  ValueError for bad input (state kept)."""
        isfinite = math.isfinite
        try:   # fast path (once per sample): 4 + 3 finite floats; else the checks that say what is wrong
            w, x, y, z = q_wxyz
            ok = isfinite(w) and isfinite(x) and isfinite(y) and isfinite(z)
            if ok and angular_velocity is not None:
                gx, gy, gz = angular_velocity
                ok = isfinite(gx) and isfinite(gy) and isfinite(gz)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            angle = twist_angle(q_wxyz, self._axis)
            if angular_velocity is not None:
                try:
                    gx, gy, gz = (_finite('angular_velocity', c) for c in angular_velocity)
                except (TypeError, ValueError) as exc:
                    raise ValueError(f'angular_velocity must be 3 finite numbers: {exc}') from None
        else:
            angle = _twist(float(w), float(x), float(y), float(z), self._axis)
        rate = None
        if angular_velocity is not None:
            ax, ay, az = self._axis
            rate = float(gx) * ax + float(gy) * ay + float(gz) * az
        return self.update_angle(t, angle, rate)

    def update_angle(self, t: float, angle: float, rate: Optional[float] = None) -> Tuple[float, float]:
        """Same as :meth:`update` for a sensor angle (rad, any range) about the axis in the
        IMU frame, and optionally its rate along the axis."""
        isfinite = math.isfinite
        try:
            ok = isfinite(t) and isfinite(angle) and (rate is None or isfinite(rate))
        except TypeError:
            ok = False
        if ok:
            t, angle = float(t), float(angle)
            rate = None if rate is None else float(rate)
        else:
            t = _finite('t', t)
            angle = _finite('angle', angle)
            if rate is not None:
                rate = _finite('rate', rate)
        raw = wrap_angle(angle)
        if rate is None and self._t_prev is not None and t <= self._t_prev:
            raise ValueError(f'sample time {t} not after the previous one {self._t_prev}')
        if self._raw_prev is None:
            unwrapped = raw
        else:
            unwrapped = self._unwrapped + wrap_angle(raw - self._raw_prev)
        if rate is not None:
            phi_dot = self._sign * rate
        elif self._t_prev is None:
            phi_dot = 0.0
        else:
            dt = t - self._t_prev
            fd = self._sign * (unwrapped - self._unwrapped) / dt
            phi_dot = fd if self._tf <= 0.0 else self._phi_dot + dt / (self._tf + dt) * (fd - self._phi_dot)
        # commit
        self._raw_prev = raw
        self._unwrapped = unwrapped
        self._t_prev = t if self._t_prev is None else max(t, self._t_prev)
        if self._capture_pending:
            self._zero = unwrapped
            self._capture_pending = False
        self._phi = self._sign * (unwrapped - (self._zero if self._zero is not None else 0.0))
        self._phi_dot = phi_dot
        self.samples += 1
        return self._phi, self._phi_dot


__all__ = ['twist_angle', 'wrap_angle', 'winding_sign', 'handedness_from_winding', 'plant_sign',
           'to_actuated', 'from_actuated', 'RotationEstimator', 'HANDEDNESS']
