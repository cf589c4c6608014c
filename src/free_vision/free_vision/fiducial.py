"""Rotation (and extension) from a standard ArUco marker on the end cap (``cv2.aruco``).

Plain Python (numpy / OpenCV), no rclpy; mode ``aruco`` of :mod:`free_vision.track_modes`.
A printed marker of a standard dictionary (default ``DICT_4X4_50``) lies on the cap face,
facing the camera.  Per frame:

1. **Corners**: ``cv2.aruco.ArucoDetector`` finds the marker of ``marker_id`` (default: the
   one seen in the rest frames); its corners are then the intersections of its four outer
   edges, each a line fitted to sub-pixel edge points (a blurred corner is biased, a
   straight edge is not, and perspective keeps it straight).
2. **Rotation without intrinsics**: the rest frames give the homography H₀ from the marker's
   own square (side ``marker_size``) to the image.  A cap that turns about its axis and moves
   along it keeps the marker in planes parallel to the rest plane, and central projection
   between parallel planes is a similarity; so H₀⁻¹ maps the marker's corners of any frame
   to a similar copy of the square in the rest plane: the least-squares similarity fit
   (Umeyama) gives the rotation φ exactly, whatever the camera's tilt and lens (after any
   distortion correction), and the scale k.
3. **Extension** (with ``focal_px``, or the camera matrix of a calibration): the rest pose
   from ``cv2.solvePnP`` (IPPE_SQUARE) gives the camera's distance H to the marker plane;
   s = H (1 − 1/k).
4. **Checks**: the marker found (a hand over it: not found); the similarity fit's residual
   below ``max_residual`` px-equivalent; the marker's size within ``size_tolerance`` of rest.
"""
from __future__ import annotations

import math

import numpy as np

from free_vision.track_modes import Measurement, TrackError, edge_positions, invalid

try:
    import cv2
except ImportError:   # pragma: no cover
    cv2 = None


def _similarity(q, p):
    """Least-squares p ≈ k R(θ) q + t (2-D points, rows): (k, θ, rms residual)."""
    qm, pm = q.mean(0), p.mean(0)
    q0, p0 = q - qm, p - pm
    a = float((q0 * p0).sum())
    b = float((q0[:, 0] * p0[:, 1] - q0[:, 1] * p0[:, 0]).sum())
    th = math.atan2(b, a)
    k = math.hypot(a, b) / float((q0 * q0).sum())
    c, s = math.cos(th), math.sin(th)
    fit = k * q0 @ np.array([[c, s], [-s, c]]) + pm
    return k, th, float(np.sqrt(np.mean(np.sum((fit - p) ** 2, 1))))


class ArucoTracker:
    mode = 'aruco'

    def __init__(self, marker_size: float = 0.02, dictionary: str = 'DICT_4X4_50', marker_id: int | None = None,
                 focal_px: float | None = None, flip: bool = False, max_residual: float = 0.6,
                 size_tolerance: float = 0.1, camera_matrix=None, dist_coeffs=None):
        if cv2 is None or not hasattr(cv2, 'aruco'):
            raise TrackError('aruco mode needs OpenCV with its aruco module')
        if not (marker_size > 0 and math.isfinite(marker_size)):
            raise TrackError(f'aruco mode: marker_size must be > 0 m, got {marker_size!r}')
        d = getattr(cv2.aruco, str(dictionary), None)
        if not isinstance(d, int) or not str(dictionary).startswith('DICT_'):
            raise TrackError(f'aruco mode: unknown dictionary {dictionary!r} (e.g. DICT_4X4_50, DICT_APRILTAG_36h11)')
        self.dictionary = str(dictionary)
        params = cv2.aruco.DetectorParameters()
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        params.cornerRefinementWinSize = 5
        params.cornerRefinementMaxIterations = 50
        params.cornerRefinementMinAccuracy = 0.01
        self.detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(d), params)
        self.marker_size = float(marker_size)
        self.marker_id = marker_id
        self.focal_px = focal_px
        self.camera_matrix = None if camera_matrix is None else np.asarray(camera_matrix, float).reshape(3, 3)
        self.dist_coeffs = None if dist_coeffs is None else np.asarray(dist_coeffs, float).ravel()
        self.sign = -1.0 if flip else 1.0
        self.max_residual = max_residual
        self.size_tolerance = size_tolerance
        m = self.marker_size
        # the marker's own square, corners in ArUco order (TL, TR, BR, BL), x right, y down
        self.square = np.array([[0, 0], [m, 0], [m, m], [0, m]], float)
        self.ref = None
        self.h0_inv = None

    def _corners(self, gray):
        g = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
        corners, ids, _ = self.detector.detectMarkers(g)
        if ids is None or len(ids) == 0:
            return None, None
        ids = ids.ravel()
        if self.marker_id is None:
            i = int(np.argmin(ids))
        else:
            hit = np.nonzero(ids == self.marker_id)[0]
            if len(hit) == 0:
                return None, [int(x) for x in ids]
            i = int(hit[0])
        c = self._refine_edges(g, corners[i].reshape(4, 2).astype(np.float64))
        if c is None:
            return None, None
        if self.camera_matrix is not None and self.dist_coeffs is not None and np.any(self.dist_coeffs):
            c = cv2.undistortPoints(c.reshape(-1, 1, 2), self.camera_matrix, self.dist_coeffs,
                                    P=self.camera_matrix).reshape(4, 2)
        return c, int(ids[i])

    @staticmethod
    def _refine_edges(g, c):
        """Corners as the intersections of the four outer edges, each a line fitted to ~24
        sub-pixel edge points (maximum of the gradient across the edge): a straight edge stays
        straight under perspective, and its blurred step is located without the bias of a
        blurred corner."""
        centre = c.mean(0)
        lines = []
        t = np.linspace(0.15, 0.85, 24)
        off = np.arange(-4.0, 4.01, 0.25)
        gf = g.astype(np.float32)
        for k in range(4):
            p0, p1 = c[k], c[(k + 1) % 4]
            d = (p1 - p0) / max(np.linalg.norm(p1 - p0), 1e-9)
            n = np.array([-d[1], d[0]])
            if np.dot(n, (p0 + p1) / 2 - centre) < 0:
                n = -n                                  # outward
            base = p0[None, :] + t[:, None] * (p1 - p0)[None, :]
            pts = base[:, None, :] + off[None, :, None] * n[None, None, :]
            prof = cv2.remap(gf, pts[..., 0].astype(np.float32), pts[..., 1].astype(np.float32),
                             cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
            grad = prof[:, 2:] - prof[:, :-2]           # dark inside → bright outside: > 0
            e, g1 = edge_positions(grad, off[1:-1], 8)
            ok = np.isfinite(e) & (g1 > 0.5 * np.median(g1))
            e_ok = e[ok]
            if len(e_ok) < 8:
                return None
            ok &= np.abs(e - np.median(e_ok)) < 1.0
            q = base[ok] + e[ok, None] * n[None, :]
            # total least squares line: centroid and principal direction
            m = q.mean(0)
            _, _, vt = np.linalg.svd(q - m)
            lines.append((m, vt[0]))
        out = []
        for k in range(4):
            (m0, d0), (m1, d1) = lines[k - 1], lines[k]
            a = np.column_stack([d0, -d1])
            if abs(np.linalg.det(a)) < 1e-6:
                return None
            u = np.linalg.solve(a, m1 - m0)
            out.append(m0 + u[0] * d0)
        return np.array(out)

    def _k(self, w, h):
        if self.camera_matrix is not None:
            return self.camera_matrix
        if self.focal_px is None:
            return None
        return np.array([[self.focal_px, 0, w / 2], [0, self.focal_px, h / 2], [0, 0, 1.0]])

    def calibrate(self, frames) -> None:
        """H₀ (and the camera's distance, given a focal length) from frames at rest."""
        got, ids = [], set()
        for f in frames:
            c, mid = self._corners(f)
            if c is not None:
                got.append(c)
                ids.add(mid)
        if len(got) < max(1, len(frames) / 2):
            raise TrackError(f'aruco mode: no {self.dictionary} marker'
                             f'{"" if self.marker_id is None else f" id {self.marker_id}"} in '
                             f'{len(frames) - len(got)} of {len(frames)} rest frame(s)')
        if self.marker_id is None:
            self.marker_id = min(ids)
        c = np.median(np.array(got), axis=0)
        ref = {'corners': c.tolist(), 'marker_id': int(self.marker_id), 'marker_size': self.marker_size,
               'dictionary': self.dictionary, 'distance': None}
        h, w = frames[0].shape[:2]
        k = self._k(w, h)
        if k is not None:
            obj = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * self.marker_size / 2
            ok, rvec, tvec = cv2.solvePnP(obj, c.reshape(4, 1, 2), k, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            if ok:
                r = cv2.Rodrigues(rvec)[0]
                ref['distance'] = float(abs(r[:, 2] @ tvec.ravel()))
        self._set(ref)

    def _set(self, ref):
        self.ref = ref
        self.h0_inv = np.linalg.inv(cv2.getPerspectiveTransform(self.square.astype(np.float32),
                                                                np.asarray(ref['corners'], np.float32)))
        self.side_px = float(np.mean(np.linalg.norm(np.roll(ref['corners'], -1, 0) - np.asarray(ref['corners']),
                                                    axis=1)))

    def calibration(self) -> dict:
        if self.ref is None:
            raise TrackError('aruco mode: not calibrated')
        return {'aruco': dict(self.ref), 'flip': self.sign < 0}

    def load_calibration(self, d: dict) -> None:
        try:
            ref = dict(d['aruco'])
            c = np.asarray(ref['corners'], float)
            if c.shape != (4, 2):
                raise ValueError
            ref['corners'] = c.tolist()
            self.marker_id = int(ref['marker_id'])
            self.marker_size = float(ref.get('marker_size', self.marker_size))
        except (KeyError, TypeError, ValueError):
            raise TrackError('aruco calibration: needs aruco: {corners (4x2), marker_id}') from None
        m = self.marker_size
        self.square = np.array([[0, 0], [m, 0], [m, m], [0, m]], float)
        self._set(ref)

    def measure(self, gray) -> Measurement:
        if self.ref is None:
            raise TrackError('aruco mode: calibrate first (frames at rest)')
        c, _ = self._corners(gray)
        if c is None:
            return invalid('marker_not_found')
        p = cv2.perspectiveTransform(c.reshape(-1, 1, 2), self.h0_inv).reshape(4, 2)
        k, th, res = _similarity(self.square, p)
        res_px = res / self.marker_size * self.side_px / max(k, 1e-9)
        side = float(np.mean(np.linalg.norm(np.roll(c, -1, 0) - c, axis=1))) / self.side_px
        q = min(1.0 - min(1.0, res_px / (2 * self.max_residual)),
                1.0 - min(1.0, abs(side - 1) / (2 * self.size_tolerance)))
        if res_px > self.max_residual:
            return invalid('marker_shape', q)
        if abs(side - 1) > self.size_tolerance:
            return invalid('marker_size', q)
        ext, var_ext = math.nan, math.nan
        H = self.ref.get('distance')
        if H:
            ext = H * (1.0 - 1.0 / k)
            var_ext = (H * 0.1 / (self.side_px * 2)) ** 2
        var_rot = (0.1 / self.side_px) ** 2            # ~0.1 px corner precision over the side
        # the marker's y axis points down in the image: counter-clockwise on screen is −θ
        return Measurement(True, float(max(q, 1e-3)), -self.sign * th, ext, '', var_rot, var_ext)
