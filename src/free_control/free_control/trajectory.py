"""Reference generation for the FREE rotation: steps and cubic trajectories (thesis Sec. 3.3).

Pure Python (no rclpy).  Times are in seconds on the caller's clock (the node uses its ROS
clock, so ``use_sim_time`` works), angles in rad.

* :func:`cubic_segment` is thesis Eq. (3.29) *corrected*: the printed equation drops the
  ``t**2`` and ``t**3`` factors; the correct rest-to-rest cubic, which the MATLAB script of
  Appendix A also implements, is ::

      phi(t) = phi0 + 3 (phif - phi0) t^2 / tf^2 - 2 (phif - phi0) t^3 / tf^3

  (constraints Eq. 3.28: phi(0)=phi0, phi(tf)=phif, zero rates at both ends).  Note the
  MATLAB script's reference *rate* ``ddphi`` has a second typo (``t^2/t_d^2`` instead of
  ``t^2/t_d^3``); here the rate is the exact derivative.
* :func:`hermite_segment` is the general cubic of Eq. (3.27) with given end rates; it is
  used when a segment starts with a non-zero rate, i.e. when a new goal arrives mid-motion
  and the new trajectory must start from the current reference position *and* rate (as
  ros2_control's joint_trajectory_controller does).
* :class:`CubicTrajectory` chains segments through timed waypoints.
* :class:`ReferenceGenerator` holds the active command (hold / step / trajectory).
"""
from __future__ import annotations

import bisect
from typing import NamedTuple, Optional, Sequence, Tuple

from free_control.checks import finite as _finite


class Reference(NamedTuple):
    """A reference sample: angle (rad), rate (rad/s), acceleration (rad/s^2)."""

    phi: float
    phi_dot: float
    phi_ddot: float




def cubic_segment(phi0: float, phif: float, tf: float, t: float) -> Reference:
    """Rest-to-rest cubic, corrected thesis Eq. (3.29); clamped to the ends outside [0, tf].

    Returns ``(phi, phi_dot, phi_ddot)`` at time ``t`` from the segment start.
    """
    phi0 = _finite('phi0', phi0)
    phif = _finite('phif', phif)
    tf = _finite('tf', tf)
    t = _finite('t', t)
    if tf <= 0.0:
        raise ValueError(f'tf must be > 0, got {tf}')
    if t <= 0.0:
        return Reference(phi0, 0.0, 0.0)
    if t >= tf:
        return Reference(phif, 0.0, 0.0)
    d = phif - phi0
    tau = t / tf
    return Reference(phi0 + d * (3.0 * tau ** 2 - 2.0 * tau ** 3),
                     d * (6.0 * tau - 6.0 * tau ** 2) / tf,
                     d * (6.0 - 12.0 * tau) / tf ** 2)


def hermite_coefficients(p0: float, v0: float, p1: float, v1: float,
                         T: float) -> Tuple[float, float, float, float]:
    """Coefficients ``(a0, a1, a2, a3)`` of Eq. (3.27) for phi(0)=p0, phi'(0)=v0,
    phi(T)=p1, phi'(T)=v1.  With v0 = v1 = 0 this reduces to Eq. (3.29)."""
    if T <= 0.0:
        raise ValueError(f'segment duration must be > 0, got {T}')
    d = p1 - p0
    a2 = (3.0 * d - (2.0 * v0 + v1) * T) / T ** 2
    a3 = (-2.0 * d + (v0 + v1) * T) / T ** 3
    return p0, v0, a2, a3


def hermite_segment(p0: float, v0: float, p1: float, v1: float, T: float, t: float) -> Reference:
    """General cubic (Eq. 3.27) with end rates; ``t`` clamped to [0, T]."""
    a0, a1, a2, a3 = hermite_coefficients(p0, v0, p1, v1, T)
    t = min(max(t, 0.0), T)
    return Reference(a0 + t * (a1 + t * (a2 + t * a3)),
                     a1 + t * (2.0 * a2 + 3.0 * a3 * t),
                     2.0 * a2 + 6.0 * a3 * t)


class CubicTrajectory:
    """Cubic segments through timed waypoints, starting from a given reference state.

    ``waypoints``: sequence of ``(time_from_start, position)`` (s, rad), times strictly
    increasing and > 0 (the start point is ``(t0, phi0)``, not a waypoint).
    ``velocities``: optional rates at the waypoints (default: 0 at every waypoint, i.e.
    the thesis's rest-to-rest Eq. 3.29 segments); the last one must be 0 because the
    FREE holds the final waypoint after ``end_time``.  The first segment starts with
    ``phi_dot0``: non-zero -> general (Hermite) cubic, so the reference is C1-continuous
    with whatever was active before.
    """

    def __init__(self, waypoints: Sequence[Sequence[float]], t0: float = 0.0,
                 phi0: float = 0.0, phi_dot0: float = 0.0,
                 velocities: Optional[Sequence[float]] = None):
        t0 = _finite('t0', t0)
        phi0 = _finite('phi0', phi0)
        phi_dot0 = _finite('phi_dot0', phi_dot0)
        pts = list(waypoints)
        if not pts:
            raise ValueError('trajectory needs at least one waypoint')
        times, pos = [], []
        for k, wp in enumerate(pts):
            try:
                tk, pk = wp
            except (TypeError, ValueError):
                raise ValueError(f'waypoint {k} must be (time_from_start, position), got {wp!r}') from None
            tk = _finite(f'waypoint {k} time', tk)
            pk = _finite(f'waypoint {k} position', pk)
            prev = times[-1] if times else 0.0
            if tk <= prev:
                raise ValueError(
                    f'waypoint times must be strictly increasing and > 0: waypoint {k} at '
                    f'{tk} s after {prev} s')
            times.append(tk)
            pos.append(pk)
        if velocities is None:
            vel = [0.0] * len(times)
        else:
            vel = [_finite(f'waypoint {k} velocity', v) for k, v in enumerate(velocities)]
            if len(vel) != len(times):
                raise ValueError(f'{len(vel)} velocities for {len(times)} waypoints')
            if vel[-1] != 0.0:
                raise ValueError('the last waypoint velocity must be 0 (the reference holds it)')
        self._t0 = t0
        self._knots = [t0] + [t0 + tk for tk in times]        # absolute times
        self._pos = [phi0] + pos
        self._vel = [phi_dot0] + vel
        self._coef = [hermite_coefficients(self._pos[k], self._vel[k], self._pos[k + 1],
                                           self._vel[k + 1], self._knots[k + 1] - self._knots[k])
                      for k in range(len(times))]

    @property
    def start_time(self) -> float:
        return self._t0

    @property
    def end_time(self) -> float:
        return self._knots[-1]

    @property
    def final_position(self) -> float:
        return self._pos[-1]

    @property
    def waypoints(self) -> list:
        """Absolute ``(time, position, velocity)`` of start and waypoints."""
        return list(zip(self._knots, self._pos, self._vel))

    def is_done(self, t: float) -> bool:
        return t >= self.end_time

    def sample(self, t: float) -> Reference:
        """Reference at absolute time ``t`` (clamped to [start_time, end_time])."""
        t = _finite('t', t)
        if t >= self._knots[-1]:
            return Reference(self._pos[-1], 0.0, 0.0)
        if t <= self._t0:
            t = self._t0
        k = min(bisect.bisect_right(self._knots, t) - 1, len(self._coef) - 1)
        a0, a1, a2, a3 = self._coef[k]
        tau = t - self._knots[k]
        return Reference(a0 + tau * (a1 + tau * (a2 + tau * a3)),
                         a1 + tau * (2.0 * a2 + 3.0 * a3 * tau),
                         2.0 * a2 + 6.0 * a3 * tau)


class ReferenceGenerator:
    """The command the controller tracks now: hold, step set-point or cubic trajectory.

    * :meth:`set_setpoint` - a step, like the thesis's PID experiments (Sec. 6.2): the
      reference jumps to ``phi`` with zero rate.
    * :meth:`set_trajectory` - cubic segments through waypoints, starting from the
      reference sampled at ``t`` (position *and* rate), so a new goal mid-motion does
      not make the reference jump.
    * :meth:`hold` - freeze at the current reference position (rate set to 0: a defined
      stop, like a cancelled goal in joint_trajectory_controller).
    Invalid input raises ValueError and keeps the active command.
    """

    HOLD = 'hold'
    SETPOINT = 'setpoint'
    TRAJECTORY = 'trajectory'

    def __init__(self, phi: float = 0.0, t: float = 0.0):
        self._mode = self.HOLD
        self._phi = _finite('phi', phi)
        self._t_cmd = _finite('t', t)
        self._traj: Optional[CubicTrajectory] = None

    @property
    def mode(self) -> str:
        return self._mode

    @property
    def trajectory(self) -> Optional[CubicTrajectory]:
        return self._traj

    @property
    def command_time(self) -> float:
        """Time the active command was set."""
        return self._t_cmd

    @property
    def target(self) -> float:
        """Final angle of the active command."""
        return self._traj.final_position if self._mode == self.TRAJECTORY else self._phi

    def is_done(self, t: float) -> bool:
        """True when the reference has reached its target (always true for hold/step)."""
        return self._mode != self.TRAJECTORY or self._traj.is_done(t)

    def sample(self, t: float) -> Reference:
        t = _finite('t', t)
        if self._mode == self.TRAJECTORY:
            return self._traj.sample(t)
        return Reference(self._phi, 0.0, 0.0)

    def set_setpoint(self, t: float, phi: float) -> Reference:
        t = _finite('t', t)
        self._phi = _finite('phi', phi)
        self._mode, self._traj, self._t_cmd = self.SETPOINT, None, t
        return self.sample(t)

    def set_trajectory(self, t: float, waypoints: Sequence[Sequence[float]],
                       velocities: Optional[Sequence[float]] = None) -> CubicTrajectory:
        """Start a trajectory at ``t`` from the current reference; waypoint times are
        relative to ``t``.  Returns the new :class:`CubicTrajectory`."""
        t = _finite('t', t)
        start = self.sample(t)
        traj = CubicTrajectory(waypoints, t0=t, phi0=start.phi, phi_dot0=start.phi_dot,
                               velocities=velocities)
        self._mode, self._traj, self._t_cmd = self.TRAJECTORY, traj, t
        return traj

    def hold(self, t: float) -> Reference:
        t = _finite('t', t)
        self._phi = self.sample(t).phi
        self._mode, self._traj, self._t_cmd = self.HOLD, None, t
        return self.sample(t)


__all__ = ['Reference', 'cubic_segment', 'hermite_coefficients', 'hermite_segment',
           'CubicTrajectory', 'ReferenceGenerator']
