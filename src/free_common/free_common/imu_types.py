"""IMU sample type and quaternion helpers (pure Python, no rclpy).

Quaternions are (w, x, y, z) tuples here, the order every device on the bench reports;
the nodes map them to ``geometry_msgs/Quaternion`` (x, y, z, w).  Orientation follows
REP 145: the rotation from the sensor frame to the (device's) world frame.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Tuple

Vec3 = Tuple[float, float, float]
Quat = Tuple[float, float, float, float]


@dataclass
class ImuSample:
    """One decoded IMU reading in SI units; ``None`` for a field the device did not report."""
    orientation: Optional[Quat] = None          # (w, x, y, z), unit norm
    angular_velocity: Optional[Vec3] = None     # rad/s, sensor frame
    linear_acceleration: Optional[Vec3] = None  # m/s², sensor frame, gravity included
    device_time: Optional[float] = None         # s, the device's own clock if it sends one
    host_time: Optional[float] = None           # s, time.monotonic() the sample was taken at
    extras: dict = field(default_factory=dict)  # device-specific values (e.g. setpoint)


def quat_norm(q: Quat) -> float:
    return math.sqrt(sum(c * c for c in q))


def quat_normalize(q: Quat) -> Quat:
    n = quat_norm(q)
    if not math.isfinite(n) or n == 0.0:
        raise ValueError(f'cannot normalise quaternion {q}')
    return tuple(c / n for c in q)  # type: ignore[return-value]


def quat_multiply(a: Quat, b: Quat) -> Quat:
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw)


def quat_from_axis_angle(axis: Vec3, angle: float) -> Quat:
    n = math.sqrt(sum(c * c for c in axis))
    if n == 0.0:
        raise ValueError('zero rotation axis')
    s = math.sin(angle / 2.0) / n
    return (math.cos(angle / 2.0), axis[0] * s, axis[1] * s, axis[2] * s)


def quat_from_euler_zyx(yaw: float, pitch: float, roll: float) -> Quat:
    """Aerospace Z-Y-X (yaw, pitch, roll) angles in rad → quaternion q = qz·qy·qx."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy)


def euler_zyx_from_quat(q: Quat) -> Tuple[float, float, float]:
    """(roll, pitch, yaw) in rad of a unit quaternion, Z-Y-X convention (inverse of the above)."""
    w, x, y, z = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    sp = max(-1.0, min(1.0, 2.0 * (w * y - z * x)))
    pitch = math.asin(sp)
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def twist_angle(q: Quat, axis: Vec3 = (0.0, 0.0, 1.0)) -> float:
    """Angle (rad, in (-π, π]) of the swing-twist "twist" of ``q`` about the unit ``axis``."""
    w, x, y, z = q
    n = math.sqrt(sum(c * c for c in axis))
    proj = (x * axis[0] + y * axis[1] + z * axis[2]) / n
    ang = 2.0 * math.atan2(proj, w)
    if ang > math.pi:
        ang -= 2.0 * math.pi
    elif ang <= -math.pi:
        ang += 2.0 * math.pi
    return ang


AXES = {'x': (1.0, 0.0, 0.0), 'y': (0.0, 1.0, 0.0), 'z': (0.0, 0.0, 1.0)}


def axis_vector(name: str) -> Vec3:
    """'x' | 'y' | 'z' (optionally prefixed '-') → unit vector."""
    sign = -1.0 if name.startswith('-') else 1.0
    key = name.lstrip('+-').lower()
    if key not in AXES:
        raise ValueError(f"axis must be one of x, y, z (optionally signed), got {name!r}")
    return tuple(sign * c for c in AXES[key])  # type: ignore[return-value]
