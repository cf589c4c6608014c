"""Bench signals of a read bag: rotation (controller topic, simulator truth or IMU
quaternion), elongation and pressure as ``(t, x, source topic)``.  No rclpy."""
from __future__ import annotations

from typing import Sequence

import numpy as np

from free_analysis.bag.data import BagData


def quaternion_yaw(w, x, y, z) -> np.ndarray:
    """Rotation about z (rad) of unit quaternions, unwrapped (bench IMU convention)."""
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return np.unwrap(yaw) if yaw.size else yaw


def rotation_signal(bag: BagData, prefer: Sequence[str] = ('rotation', 'sim/state', 'imu/data')):
    """(t, φ, source) of the FREE rotation: the controller's ``rotation`` topic, else the
    simulator's ground truth, else the IMU quaternion (relative to its first sample)."""
    for src in prefer:
        td = bag.topic(src)
        if td is None or not len(td):
            continue
        if src == 'imu/data':
            if 'orientation.w' not in td:
                continue
            phi = quaternion_yaw(td['orientation.w'], td['orientation.x'], td['orientation.y'],
                                 td['orientation.z'])
            return td.t, phi - phi[0], bag.namespace + '/imu/data'
        if 'rotation' in td:
            return td.t, td['rotation'], td.topic
    return None


def true_rotation_signal(bag: BagData):
    """(t, φ, source) of the simulator's ground-truth rotation (``sim/state``): only in
    simulated (SIL) bags, None otherwise.  The report judges every step on it too."""
    return rotation_signal(bag, prefer=('sim/state',))


def extension_signal(bag: BagData, prefer: Sequence[str] = ('extension', 'sim/state')):
    for src in prefer:
        td = bag.topic(src)
        if td is not None and len(td) and 'extension' in td:
            return td.t, td['extension'], td.topic
    return None


def pressure_signal(bag: BagData, which: str = 'pressure'):
    td = bag.topic(which)
    if td is None or not len(td) or 'fluid_pressure' not in td:
        return None
    return td.t, td['fluid_pressure'], td.topic



COMPRESSED_IMAGES = 'camera/image_raw/compressed'


def camera_imu_fused(bag: BagData) -> dict:
    """The rotation traces of a camera run, each ``(t, φ)``: ``camera`` (camera/rotation,
    vs its calibrated zero), ``imu`` (imu/data twist, zeroed at its first sample: the drift
    shows) and ``fused`` (imu/fused twist).  Only those in the bag."""
    out = {}
    td = bag.topic('camera/rotation')
    if td is not None and len(td) and 'rotation' in td:
        out['camera'] = (td.t, td['rotation'])
    for key, topic in (('imu', 'imu/data'), ('fused', 'imu/fused')):
        td = bag.topic(topic)
        if td is None or not len(td) or 'orientation.w' not in td:
            continue
        phi = quaternion_yaw(td['orientation.w'], td['orientation.x'], td['orientation.y'], td['orientation.z'])
        out[key] = (td.t, phi - phi[0] if key == 'imu' else phi)
    return out
