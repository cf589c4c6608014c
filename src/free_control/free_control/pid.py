"""PID controller for the FREE rotation (thesis Eq. 3.1), pure Python (no rclpy).

Modelled on ros2_control's ``control_toolbox::Pid``: output clamp, anti-windup strategies,
caller-supplied derivative (derivative on measurement), first-order derivative filter,
feed-forward, keep-integral-on-reset, live (bumpless) gain changes and a state record of
every cycle.

Control law (one :meth:`PidController.update` call, error ``e = r - y``)::

    p   = kp * e
    i  += ki * e * dt                    (backward rectangle; anti-windup may modify)
    d   = kd * D                         D: see DerivativeMode
    ff  = feedforward_gain * feedforward
    u   = clamp(p + i + d + ff, output_min, output_max)

* ``DerivativeMode.MEASUREMENT`` (default): ``D = r_dot - y_dot``.  With ``r_dot = 0``
  this is exactly the ``-K_d * phi_dot`` term of thesis Eq. (3.1); with the reference rate
  given it is the ``K_d (phi_dot_d - phi_dot)`` form of the thesis's MATLAB scripts
  (Appendix A, ``kd*(ddphi - y(4))``).  A set-point step does not kick the output.
  ``y_dot`` is the caller's ``measurement_rate`` (e.g. the gyro) when given, else a
  finite difference of the measurement.
* ``DerivativeMode.ERROR``: ``D`` is the finite difference of the error (a set-point step
  produces a derivative kick); ``setpoint_rate`` / ``measurement_rate`` are not used.

``D`` passes through a first-order low-pass ``T_f dD_f/dt = D - D_f`` (backward Euler,
``alpha = dt / (T_f + dt)``) when ``derivative_filter_time_constant`` ``T_f > 0``.

**The integral is stored as a term** (Pa), ``i = sum(ki * e * dt)``, not as ``sum(e*dt)``
multiplied by the current ki.  A change of ki therefore only changes the *rate* at which
the term grows and never makes the output jump (bumpless gain change).  This is the
convention of control_toolbox and differs from the Arduino sketch (Appendix B), which
stores ``errSum`` and multiplies by ``ki``.

Units on the bench: error in rad, output in Pa (gauge), gains Pa/rad, Pa/(rad s), Pa s/rad.
The controller assumes a *positive* plant (more output -> more measurement).  Winding
handedness is mapped by the caller (see :mod:`free_control.rotation`).

Invalid input (``dt <= 0``, non-finite numbers) raises :class:`ValueError` and leaves the
controller state untouched, so the caller can drop the cycle, count it and continue.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from enum import Enum
from typing import Optional

from free_common.units import PSI
from free_control.checks import finite as _finite

DEFAULT_OUTPUT_MAX = 68947.57  # 10 psi in Pa (thesis: maximum allowable controller pressure)


class AntiWindup(str, Enum):
    """Integrator anti-windup strategy.

    NONE
        Plain integration (the thesis's MATLAB simulations clamp only the pressure).
    CONDITIONAL
        Conditional integration (clamping): the integral term is not allowed to grow while
        the output is saturated and the error drives it further into saturation.  The
        increment is cut so that the unclamped output reaches the limit but does not pass
        it; an increment pulling the output back out of saturation is always applied.
    BACK_CALCULATION
        Back-calculation (Astrom & Hagglund): ``di/dt = ki e + (u_sat - u)/T_t`` with the
        tracking time constant ``T_t`` (``tracking_time_constant``; default
        ``sqrt(T_i T_d)`` with ``T_i = kp/ki``, ``T_d = kd/kp``, or ``T_i`` for a PI,
        or one sample for a pure I controller).  ``dt/T_t`` is capped at 1.
    INTEGRAL_CLAMP
        The Arduino sketch's scheme (Appendix B, ``errSum`` clamped to [0, 255]): the
        integral term is clamped to ``[i_min, i_max]`` (defaults: the output limits).
    """

    NONE = 'none'
    CONDITIONAL = 'conditional'
    BACK_CALCULATION = 'back_calculation'
    INTEGRAL_CLAMP = 'integral_clamp'


class DerivativeMode(str, Enum):
    """What the D term differentiates (see module docstring)."""

    MEASUREMENT = 'measurement'
    ERROR = 'error'




@dataclass
class PidGains:
    """PID gains and limits (SI: Pa/rad, Pa/(rad s), Pa s/rad, Pa, s).

    Defaults: output clamped to [0, 10 psi] (the regulator cannot produce suction, the
    thesis limits the controller to 10 psi), conditional-integration anti-windup and
    derivative on measurement.  Enum fields also accept their string values
    (``'back_calculation'``), which is convenient for ROS parameters.
    """

    kp: float = 0.0
    ki: float = 0.0
    kd: float = 0.0
    output_min: float = 0.0
    output_max: float = DEFAULT_OUTPUT_MAX
    anti_windup: AntiWindup = AntiWindup.CONDITIONAL
    derivative_mode: DerivativeMode = DerivativeMode.MEASUREMENT
    derivative_filter_time_constant: float = 0.0
    tracking_time_constant: Optional[float] = None
    i_min: Optional[float] = None
    i_max: Optional[float] = None
    feedforward_gain: float = 0.0

    def __post_init__(self):
        self.anti_windup = AntiWindup(self.anti_windup)
        self.derivative_mode = DerivativeMode(self.derivative_mode)

    def validate(self) -> 'PidGains':
        """Raise :class:`ValueError` for inconsistent gains; return ``self`` when valid."""
        for name in ('kp', 'ki', 'kd', 'derivative_filter_time_constant', 'feedforward_gain'):
            _finite(name, getattr(self, name))
        for name in ('kp', 'ki', 'kd'):
            if getattr(self, name) < 0.0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.derivative_filter_time_constant < 0.0:
            raise ValueError('derivative_filter_time_constant must be >= 0')
        for name in ('output_min', 'output_max'):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or math.isnan(v):
                raise ValueError(f'{name} must be a number (inf allowed), got {v!r}')
        if self.output_min > self.output_max:
            raise ValueError(f'output_min {self.output_min} > output_max {self.output_max}')
        if self.tracking_time_constant is not None:
            tt = _finite('tracking_time_constant', self.tracking_time_constant)
            if tt <= 0.0:
                raise ValueError('tracking_time_constant must be > 0')
        for name in ('i_min', 'i_max'):
            v = getattr(self, name)
            if v is not None and (not isinstance(v, (int, float)) or math.isnan(v)):
                raise ValueError(f'{name} must be a number or None, got {v!r}')
        lo, hi = self.integral_limits()
        if lo > hi:
            raise ValueError(f'i_min {lo} > i_max {hi}')
        return self

    def integral_limits(self) -> tuple:
        """``(i_min, i_max)`` used by INTEGRAL_CLAMP (None -> the output limit)."""
        lo = self.output_min if self.i_min is None else float(self.i_min)
        hi = self.output_max if self.i_max is None else float(self.i_max)
        return lo, hi

    def effective_tracking_time_constant(self, dt: float) -> float:
        """Tracking time constant T_t of back-calculation (explicit value or the default)."""
        if self.tracking_time_constant is not None:
            return float(self.tracking_time_constant)
        if self.kp > 0.0 and self.ki > 0.0:
            ti = self.kp / self.ki
            if self.kd > 0.0:
                return math.sqrt(ti * self.kd / self.kp)
            return ti
        return dt

    def copy(self, **changes) -> 'PidGains':
        return replace(self, **changes)


@dataclass
class PidState:
    """Everything about the last :meth:`PidController.update` (the node publishes it)."""

    error: float = 0.0
    error_rate: float = 0.0          # D after the filter (rad/s)
    p_term: float = 0.0
    i_term: float = 0.0
    d_term: float = 0.0
    feedforward: float = 0.0         # feedforward_gain * feedforward input
    output_unclamped: float = 0.0
    output: float = 0.0
    saturated: bool = False
    dt: float = 0.0

    FIELDS = ()  # filled below: names in publishing order

    def as_list(self) -> list:
        return [float(getattr(self, n)) for n in PidState.FIELDS]


PidState.FIELDS = tuple(f.name for f in fields(PidState))


class PidController:
    """PID with clamp, anti-windup, filtered derivative and feed-forward (see module doc)."""

    def __init__(self, gains: PidGains):
        self._gains = replace(gains).validate()
        self._i_term = 0.0
        self._d_filtered = 0.0
        self._prev_error: Optional[float] = None
        self._prev_measurement: Optional[float] = None
        self._state = PidState()
        self._updates = 0
        self._last_ff_input = 0.0

    # ------------------------------------------------------------------ accessors
    @property
    def gains(self) -> PidGains:
        """A copy of the active gains."""
        return replace(self._gains)

    @property
    def state(self) -> PidState:
        """State of the last update (a copy)."""
        return replace(self._state)

    # no-copy views for a per-sample caller (free_control.loop): read, never modify
    @property
    def active_gains(self) -> PidGains:
        """The active gains themselves (not a copy; replaced, never changed, by set_gains)."""
        return self._gains

    @property
    def last_state(self) -> PidState:
        """State of the last update itself (not a copy; a new object per update)."""
        return self._state

    @property
    def integral_term(self) -> float:
        return self._i_term

    @property
    def output(self) -> float:
        return self._state.output

    @property
    def updates(self) -> int:
        return self._updates

    # ------------------------------------------------------------------ commands
    def reset(self, keep_integral: bool = False) -> None:
        """Forget history (derivative memory, last state); keep the integral if asked."""
        if not keep_integral:
            self._i_term = 0.0
        self._d_filtered = 0.0
        self._prev_error = None
        self._prev_measurement = None
        self._state = PidState(i_term=self._i_term)

    def set_integral_term(self, value: float) -> None:
        """Set the integral term (Pa), e.g. to start bumplessly from a known output.

        With INTEGRAL_CLAMP the value is clamped to the integral limits.
        """
        v = _finite('integral term', value)
        if self._gains.anti_windup is AntiWindup.INTEGRAL_CLAMP:
            lo, hi = self._gains.integral_limits()
            v = min(max(v, lo), hi)
        self._i_term = v

    def initialize_output(self, output: float, setpoint: float, measurement: float,
                          feedforward: float = 0.0) -> None:
        """Bumpless start: choose the integral term so that an update with this error
        (and zero derivative) returns ``output`` (e.g. the pressure applied right now)."""
        out = _finite('output', output)
        e = _finite('setpoint', setpoint) - _finite('measurement', measurement)
        ff = self._gains.feedforward_gain * _finite('feedforward', feedforward)
        self.reset()
        self.set_integral_term(out - self._gains.kp * e - ff)

    def set_gains(self, gains: PidGains, bumpless_proportional: bool = False) -> None:
        """Install new gains without a jump of the integral term.

        Because the integral is stored as a term (``sum ki e dt``), a new ki only changes
        its future growth.  With ``bumpless_proportional`` (only meaningful when the new ki
        is > 0) the change of the P and D terms at the last error is absorbed into the
        integral term, so the output of the next cycle is continuous as well (classic
        bumpless parameter change); the integral then bleeds the difference off.
        Raises ValueError (and keeps the old gains) if ``gains`` is invalid.
        """
        new = replace(gains).validate()
        old = self._gains
        if bumpless_proportional and new.ki > 0.0 and self._updates > 0:
            s = self._state
            delta = ((new.kp - old.kp) * s.error + (new.kd - old.kd) * s.error_rate
                     + (new.feedforward_gain - old.feedforward_gain) * self._last_ff_input)
            self._i_term -= delta
        self._gains = new
        if new.anti_windup is AntiWindup.INTEGRAL_CLAMP:
            lo, hi = new.integral_limits()
            self._i_term = min(max(self._i_term, lo), hi)

    # ------------------------------------------------------------------ the loop
    def update(self, setpoint: float, measurement: float, dt: float,
               setpoint_rate: float = 0.0, measurement_rate: Optional[float] = None,
               feedforward: float = 0.0, output_max: Optional[float] = None) -> float:
        """One control cycle; returns the clamped output (Pa).

        ``measurement_rate`` (e.g. the gyro rate along the FREE axis) is used for the
        derivative on measurement when given; otherwise the measurement is differenced.
        ``output_max`` (optional) lowers the output clamp for this cycle (never below
        ``output_min``): an actuator limit known only at run time, e.g. the driver's own
        clamp seen in the measured pressure; anti-windup acts on it like on the gain's limit.
        Raises ValueError for ``dt <= 0`` or non-finite inputs (state unchanged).
        """
        g = self._gains
        isfinite = math.isfinite
        try:   # fast path (once per sample): all finite numbers; else the checks that name the input
            ok = (isfinite(setpoint) and isfinite(measurement) and isfinite(dt) and isfinite(setpoint_rate)
                  and isfinite(feedforward) and (measurement_rate is None or isfinite(measurement_rate)))
        except TypeError:
            ok = False
        if ok:
            r, y, dt, r_dot, ff_in = float(setpoint), float(measurement), float(dt), float(setpoint_rate), \
                float(feedforward)
            y_dot = None if measurement_rate is None else float(measurement_rate)
        else:
            r = _finite('setpoint', setpoint)
            y = _finite('measurement', measurement)
            dt = _finite('dt', dt)
            if dt <= 0.0:
                raise ValueError(f'dt must be > 0, got {dt}')
            r_dot = _finite('setpoint_rate', setpoint_rate)
            y_dot = None if measurement_rate is None else _finite('measurement_rate', measurement_rate)
            ff_in = _finite('feedforward', feedforward)
        if dt <= 0.0:
            raise ValueError(f'dt must be > 0, got {dt}')

        e = r - y
        # ---- derivative (raw), then first-order filter
        if g.derivative_mode is DerivativeMode.MEASUREMENT:
            if y_dot is None:
                y_dot = 0.0 if self._prev_measurement is None else (y - self._prev_measurement) / dt
            raw = r_dot - y_dot
        else:
            raw = 0.0 if self._prev_error is None else (e - self._prev_error) / dt
        tf = g.derivative_filter_time_constant
        if tf > 0.0 and self._updates > 0:
            d_f = self._d_filtered + dt / (tf + dt) * (raw - self._d_filtered)
        else:
            d_f = raw

        p = g.kp * e
        d = g.kd * d_f
        ff = g.feedforward_gain * ff_in
        rest = p + d + ff
        lo, hi = g.output_min, g.output_max
        if output_max is not None and math.isfinite(output_max):
            hi = max(lo, min(hi, float(output_max)))

        # ---- integral with anti-windup
        i_old = self._i_term
        inc = g.ki * e * dt
        i_new = i_old + inc
        if g.anti_windup is AntiWindup.CONDITIONAL:
            if inc > 0.0:
                i_new = max(i_old, min(i_new, hi - rest))
            elif inc < 0.0:
                i_new = min(i_old, max(i_new, lo - rest))
        elif g.anti_windup is AntiWindup.BACK_CALCULATION:
            v = rest + i_new
            u_sat = min(max(v, lo), hi)
            k = min(dt / g.effective_tracking_time_constant(dt), 1.0)
            i_new = i_new + k * (u_sat - v)
        elif g.anti_windup is AntiWindup.INTEGRAL_CLAMP:
            i_lo, i_hi = g.integral_limits()
            i_new = min(max(i_new, i_lo), i_hi)

        u_raw = rest + i_new
        u = min(max(u_raw, lo), hi)
        if not math.isfinite(u):
            raise ValueError('PID output is not finite (check gains / limits)')

        # ---- commit
        self._i_term = i_new
        self._d_filtered = d_f
        self._prev_error = e
        self._prev_measurement = y
        self._last_ff_input = ff_in
        self._updates += 1
        self._state = PidState(
            error=e, error_rate=d_f, p_term=p, i_term=i_new, d_term=d, feedforward=ff,
            output_unclamped=u_raw, output=u, saturated=(u != u_raw), dt=dt)
        return u


__all__ = ['AntiWindup', 'DerivativeMode', 'PidGains', 'PidState', 'PidController',
           'PSI', 'DEFAULT_OUTPUT_MAX']
