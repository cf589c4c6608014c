"""Video tracking modes for footage of the thesis's kind (no printed cap face, no checkerboard).

Plain Python (numpy / OpenCV), no rclpy.  Three trackers share one interface:

* ``line``  — :class:`free_vision.plain_cap.LineTracker`: a plain round end cap seen from
  below with a line or stripe drawn across it (thesis Fig. 4.10) → rotation (and, given the
  camera's distance to the cap, extension from the cap's apparent size);
* ``side``  — :class:`free_vision.side_view.SideTracker`: a side view of a marker dot on the
  cap and two reference marks a known distance apart (a scale) → extension;
* ``aruco`` — :class:`free_vision.fiducial.ArucoTracker`: a standard ArUco marker on the cap
  (OpenCV's ``cv2.aruco``) → rotation (and extension, given the focal length).

Each tracker is calibrated from frames of the FREE at rest (0 psi) — the first frames of the
video, or a calibration saved from another video — with only a length the user knows (the
reference marks' distance, the marker's size): no checkerboard.  ``measure(gray)`` returns a
:class:`Measurement` for every frame: ``valid`` False with a ``reason`` for a frame that fails
a check (occluded, marker lost, shape or contrast off), never a guessed value.

Conventions (SI units): rotation in rad, positive counter-clockwise as seen in the image
(camera below a hanging FREE: right-handed about +s, fixed end → cap, as the IMU's z axis;
``flip`` negates it); extension in m, relative to rest.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

VERSION = 1
MODES = ('line', 'side', 'aruco')


class TrackError(ValueError):
    """A tracker cannot be set up or calibrated (one line saying why)."""


@dataclass
class Measurement:
    valid: bool
    quality: float = 0.0                 # 0..1; valid frames are above the mode's checks
    rotation: float = math.nan           # rad vs the rest zero (nan: not measured)
    extension: float = math.nan          # m vs rest (nan: not measured)
    reason: str = ''                     # why the frame is not valid
    var_rotation: float = math.nan       # rad²
    var_extension: float = math.nan      # m²


def invalid(reason: str, quality: float = 0.0) -> Measurement:
    return Measurement(False, float(max(0.0, min(1.0, quality))), reason=reason)


def measure_frame(tracker, gray) -> Measurement:
    """``tracker.measure(gray)``; an OpenCV error on a frame it cannot handle (a degenerate
    fit on a blank or tiny image) is a flagged frame with the reason, not an exception."""
    import cv2
    try:
        return tracker.measure(gray)
    except (cv2.error, np.linalg.LinAlgError) as exc:
        return invalid(f'tracker_error: {str(exc).strip().splitlines()[-1][:80]}')


def wrap_pi(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


def edge_positions(grad, pos, half: int):
    """Sub-pixel edge position on each row of ``grad`` (gradient samples at ``pos``): the
    centroid of the gradient above a quarter of its maximum, within ``half`` samples of the
    maximum.  (A parabola through three samples of a bilinearly interpolated profile snaps
    to the pixel grid: its gradient is piecewise constant.)  → (positions, peak gradients)."""
    import numpy as np
    rows = np.arange(grad.shape[0])
    k = np.argmax(grad, axis=1)
    peak = grad[rows, k]
    idx = k[:, None] + np.arange(-half, half + 1)[None, :]
    inside = (idx >= 0) & (idx < grad.shape[1])
    idx = np.clip(idx, 0, grad.shape[1] - 1)
    g = np.where(inside, grad[rows[:, None], idx], 0.0)
    w = np.clip(g - 0.25 * peak[:, None], 0.0, None)
    sw = w.sum(axis=1)
    e = (w * pos[idx]).sum(axis=1) / np.where(sw > 0, sw, 1.0)
    return np.where(sw > 0, e, np.nan), peak


def to_gray(frame):
    import cv2
    if frame.ndim == 3:
        frame = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY if frame.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return np.ascontiguousarray(frame)


def save_video_calibration(tracker, path) -> Path:
    """Write the tracker's calibration (YAML) whole or not at all; OSError names the file."""
    import yaml
    from free_analysis.bag.atomic import atomic_output
    p = Path(path)
    d = {'version': VERSION, 'mode': tracker.mode, **tracker.calibration()}
    with atomic_output(p) as fh:
        fh.write('# FREE bench video-tracking calibration (free_vision.track_modes)\n'
                 + yaml.safe_dump(d, sort_keys=False))
    return p


def load_video_calibration(path) -> dict:
    """The mapping saved by :func:`save_video_calibration`; :class:`TrackError` says what is wrong."""
    import yaml
    p = Path(path)
    try:
        d = yaml.safe_load(p.read_text())
    except OSError as exc:
        raise TrackError(f'cannot read calibration {p}: {exc.strerror or exc}') from None
    except yaml.YAMLError:
        raise TrackError(f'calibration {p} is not valid YAML') from None
    if not isinstance(d, dict) or d.get('version') != VERSION or d.get('mode') not in MODES:
        raise TrackError(f'calibration {p}: not a video-tracking calibration (version {VERSION}, '
                         f'mode one of {", ".join(MODES)})')
    return d
