"""Camera calibration for the end-cap tracker: intrinsics, cap-plane pose, scale, zero angle.

Plain Python (numpy / OpenCV).  Three steps, each from images, saved together to one
YAML file that the tracker loads at start (:func:`save_calibration` / :func:`load_calibration`):

1. **Lens intrinsics** — :func:`calibrate_intrinsics`: ``cv2.calibrateCamera`` on views of
   a checkerboard (``board`` = inner corners, ``square`` = square size in m).
2. **Cap-plane pose** — :func:`plane_pose_from_board`: ``cv2.solvePnP`` on one view of the
   checkerboard lying flat on the end cap at rest.  This is what makes a camera mounted at
   a tilt measure true angles: the tracker rectifies every frame onto this plane.  The
   plane frame is normalised so that its z axis points toward the camera.
3. **Cap reference** — :func:`free_vision.cap_calibration.calibrate_cap`: on frames of the cap at rest (0 psi), the
   marker ring (a reference of *known* radius) and the indicator line are measured in the
   plane: the cap centre, the ring's apparent radius (which fixes the camera's distance to
   the cap face, so a board thickness or a printing error does not bias the extension),
   and the zero angle.

Conventions (SI units): lengths in m, angles in rad.  ``s_axis_toward_camera`` is true
when +s (fixed end → end cap) points toward the camera (camera below a hanging FREE);
rotation is then right-handed about the plane's z axis, else about −z.

YAML schema (version 1)::

    version: 1
    image_width, image_height: int
    camera_matrix: 3x3            dist_coeffs: [k1, k2, p1, p2, k3, ...]
    plane_rvec, plane_tvec: 3     (plane frame -> camera frame, OpenCV convention)
    s_axis_toward_camera: bool
    cap: {center: [x, y], ring_radius, ring_radius_rest, zero_angle, ring_width,
          line_half_length, line_width, dot_offset, dot_radius}
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

try:
    import cv2
except ImportError:   # pragma: no cover - a declared dependency
    cv2 = None

VERSION = 1


class CalibrationError(ValueError):
    """A calibration file or a calibration step that cannot be used (with the reason)."""


@dataclass
class CapGeometry:
    """The printed cap face (m) and what the rest frames measured."""
    center: tuple = (0.0, 0.0)          # cap centre in the plane frame at rest, m
    ring_radius: float = 0.016          # known (printed) radius of the marker ring, m
    ring_radius_rest: float = 0.016     # its apparent radius in the plane frame at rest, m
    zero_angle: float = 0.0             # indicator angle in the plane frame at rest, rad
    ring_width: float = 0.0012
    line_half_length: float = 0.011
    line_width: float = 0.0015
    dot_offset: float = 0.0135
    dot_radius: float = 0.0012


@dataclass
class Calibration:
    image_size: tuple                   # (width, height) px
    camera_matrix: np.ndarray           # 3x3
    dist_coeffs: np.ndarray             # (n,)
    plane_rvec: np.ndarray              # (3,) plane -> camera
    plane_tvec: np.ndarray              # (3,)
    s_axis_toward_camera: bool = True
    cap: CapGeometry = field(default_factory=CapGeometry)
    source: str = ''

    def __post_init__(self):
        self.camera_matrix = np.asarray(self.camera_matrix, float).reshape(3, 3)
        self.dist_coeffs = np.asarray(self.dist_coeffs, float).ravel()
        self.plane_rvec = np.asarray(self.plane_rvec, float).reshape(3)
        self.plane_tvec = np.asarray(self.plane_tvec, float).reshape(3)
        self._normalise_plane()

    def _normalise_plane(self):
        """Flip the plane frame (π about x) if its z axis points away from the camera."""
        r = self.rotation_matrix()
        c = -r.T @ self.plane_tvec
        if c[2] < 0:
            flip = np.diag([1.0, -1.0, -1.0])
            r = r @ flip
            self.plane_rvec = cv2.Rodrigues(r)[0].ravel()
            cx, cy = self.cap.center
            self.cap.center = (cx, -cy)
            self.cap.zero_angle = -self.cap.zero_angle

    def rotation_matrix(self) -> np.ndarray:
        return cv2.Rodrigues(self.plane_rvec)[0]

    @property
    def camera_center(self) -> np.ndarray:
        """Camera centre in the plane frame (z > 0), m."""
        return -self.rotation_matrix().T @ self.plane_tvec

    @property
    def plane_height(self) -> float:
        """Camera distance to the calibration plane along its normal, m."""
        return float(self.camera_center[2])

    @property
    def cap_height(self) -> float:
        """Camera distance to the cap face along the axis, m (from the known ring radius)."""
        return self.plane_height * self.cap.ring_radius / self.cap.ring_radius_rest

    @property
    def tilt(self) -> float:
        """Angle between the optical axis and the plane normal, rad (for reports)."""
        z_cam_in_plane = self.rotation_matrix().T @ np.array([0.0, 0.0, 1.0])
        return float(math.acos(min(1.0, abs(z_cam_in_plane[2]))))

    @property
    def meters_per_pixel(self) -> float:
        """Scale at the cap face (m per image pixel), from the known-length reference."""
        f = 0.5 * (self.camera_matrix[0, 0] + self.camera_matrix[1, 1])
        return self.cap_height / f

    def angle_sign(self) -> float:
        return 1.0 if self.s_axis_toward_camera else -1.0

    def to_dict(self) -> dict:
        c = self.cap
        return {
            'version': VERSION, 'source': self.source,
            'image_width': int(self.image_size[0]), 'image_height': int(self.image_size[1]),
            'camera_matrix': self.camera_matrix.tolist(), 'dist_coeffs': self.dist_coeffs.tolist(),
            'plane_rvec': self.plane_rvec.tolist(), 'plane_tvec': self.plane_tvec.tolist(),
            's_axis_toward_camera': bool(self.s_axis_toward_camera),
            'cap': {'center': [float(c.center[0]), float(c.center[1])],
                    'ring_radius': float(c.ring_radius), 'ring_radius_rest': float(c.ring_radius_rest),
                    'zero_angle': float(c.zero_angle), 'ring_width': float(c.ring_width),
                    'line_half_length': float(c.line_half_length), 'line_width': float(c.line_width),
                    'dot_offset': float(c.dot_offset), 'dot_radius': float(c.dot_radius)},
            'derived': {'cap_height': float(self.cap_height), 'tilt_deg': float(math.degrees(self.tilt)),
                        'meters_per_pixel': float(self.meters_per_pixel)},
        }


# ------------------------------------------------------------------- YAML
def _num(d: dict, key: str, where: str, shape=None, positive=False):
    if key not in d:
        raise CalibrationError(f'{where}: missing key {key!r}')
    try:
        a = np.asarray(d[key], dtype=float)
    except (TypeError, ValueError):
        raise CalibrationError(f'{where}: {key} must be numeric, got {d[key]!r}') from None
    if shape is not None and a.size != int(np.prod(shape)):
        raise CalibrationError(f'{where}: {key} needs {int(np.prod(shape))} values, got {a.size}')
    if not np.all(np.isfinite(a)):
        raise CalibrationError(f'{where}: {key} has non-finite values')
    if positive and np.any(a <= 0):
        raise CalibrationError(f'{where}: {key} must be > 0, got {d[key]!r}')
    return a.reshape(shape) if shape is not None else a


def calibration_from_dict(d, where: str = 'calibration') -> Calibration:
    """Validate a calibration mapping (see module doc); :class:`CalibrationError` says what is wrong."""
    if not isinstance(d, dict):
        raise CalibrationError(f'{where}: expected a mapping at top level, got {type(d).__name__}')
    if d.get('version') != VERSION:
        raise CalibrationError(f'{where}: version must be {VERSION}, got {d.get("version")!r}')
    w = int(_num(d, 'image_width', where, (), positive=True))
    h = int(_num(d, 'image_height', where, (), positive=True))
    k = _num(d, 'camera_matrix', where, (3, 3))
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationError(f'{where}: camera_matrix focal lengths must be > 0')
    dist = _num(d, 'dist_coeffs', where)
    if dist.size not in (4, 5, 8, 12, 14):
        raise CalibrationError(f'{where}: dist_coeffs needs 4, 5, 8, 12 or 14 values, got {dist.size}')
    rvec = _num(d, 'plane_rvec', where, (3,))
    tvec = _num(d, 'plane_tvec', where, (3,))
    capd = d.get('cap')
    if not isinstance(capd, dict):
        raise CalibrationError(f'{where}: missing mapping "cap" (run the cap step of the calibration)')
    cw = f'{where}: cap'
    center = _num(capd, 'center', cw, (2,))
    cap = CapGeometry(center=(float(center[0]), float(center[1])),
                      zero_angle=float(_num(capd, 'zero_angle', cw, ())),
                      **{key: float(_num(capd, key, cw, (), positive=True))
                         for key in ('ring_radius', 'ring_radius_rest', 'ring_width', 'line_half_length',
                                     'line_width', 'dot_offset', 'dot_radius')})
    if abs(cap.ring_radius_rest / cap.ring_radius - 1) > 0.3:
        raise CalibrationError(f'{cw}: ring_radius_rest {cap.ring_radius_rest} is not within 30 % of the '
                               f'known ring_radius {cap.ring_radius} (wrong units or wrong plane?)')
    if np.linalg.norm(tvec) == 0:
        raise CalibrationError(f'{where}: plane_tvec is zero (camera in the cap plane)')
    return Calibration(image_size=(w, h), camera_matrix=k, dist_coeffs=dist, plane_rvec=rvec,
                       plane_tvec=tvec, s_axis_toward_camera=bool(d.get('s_axis_toward_camera', True)),
                       cap=cap, source=str(d.get('source', '')))


def load_calibration(path) -> Calibration:
    import yaml
    p = Path(path)
    try:
        text = p.read_text()
    except OSError as exc:
        raise CalibrationError(f'cannot read calibration file {p}: {exc.strerror or exc}') from None
    try:
        d = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise CalibrationError(f'calibration file {p} is not valid YAML: {exc}') from None
    return calibration_from_dict(d, str(p))


def save_calibration(cal: Calibration, path) -> Path:
    import yaml
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text('# FREE bench camera calibration (free_vision.calibration)\n'
                 + yaml.safe_dump(cal.to_dict(), sort_keys=False))
    return p


# ------------------------------------------------------------------- steps
def find_board(gray: np.ndarray, board) -> np.ndarray | None:
    """Sub-pixel inner corners of a checkerboard (``board`` = (cols, rows)), or None."""
    ok, corners = cv2.findChessboardCorners(gray, tuple(board),
                                            cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE)
    if not ok:
        return None
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    return cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1), crit)


def board_points(board, square: float) -> np.ndarray:
    xs, ys = np.meshgrid(np.arange(board[0]), np.arange(board[1]))
    return np.stack([xs.ravel() * square, ys.ravel() * square, np.zeros(xs.size)], 1).astype(np.float32)


def calibrate_intrinsics(images, board=(9, 6), square: float = 0.004, min_views: int = 5):
    """(camera_matrix, dist_coeffs, rms_px, views_used) from checkerboard views."""
    obj, img, size = [], [], None
    for im in images:
        g = im if im.ndim == 2 else cv2.cvtColor(im, cv2.COLOR_BGR2GRAY)
        size = (g.shape[1], g.shape[0])
        c = find_board(g, board)
        if c is not None:
            obj.append(board_points(board, square))
            img.append(c)
    if len(obj) < min_views:
        raise CalibrationError(f'checkerboard {board[0]}x{board[1]} found in {len(obj)} image(s); '
                               f'need at least {min_views}')
    rms, k, dist, _, _ = cv2.calibrateCamera(obj, img, size, None, None)
    return k, dist.ravel(), float(rms), len(obj)


def plane_pose_from_board(image, camera_matrix, dist_coeffs, board=(9, 6), square: float = 0.004):
    """(rvec, tvec) of a checkerboard lying on the cap (plane frame -> camera)."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    c = find_board(g, board)
    if c is None:
        raise CalibrationError(f'checkerboard {board[0]}x{board[1]} not found in the cap-plane image')
    ok, rvec, tvec = cv2.solvePnP(board_points(board, square), c, camera_matrix, dist_coeffs,
                                  flags=cv2.SOLVEPNP_ITERATIVE)
    if not ok:
        raise CalibrationError('solvePnP failed on the cap-plane image')
    return rvec.ravel(), tvec.ravel()


def pixel_to_plane(cal: Calibration, uv) -> np.ndarray:
    """Plane-frame point (x, y) (m) seen at pixel ``uv`` (distortion removed)."""
    n = cv2.undistortPoints(np.asarray(uv, float).reshape(1, 1, 2), cal.camera_matrix, cal.dist_coeffs)
    d = cal.rotation_matrix().T @ np.array([n[0, 0, 0], n[0, 0, 1], 1.0])
    c = cal.camera_center
    lam = -c[2] / d[2]
    return (c + lam * d)[:2]
