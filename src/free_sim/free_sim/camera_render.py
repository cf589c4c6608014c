"""Simulated camera (stand-in): renders the FREE end cap from the model state (φ, s).

Pure numpy/OpenCV, no rclpy.  Deterministic: frame ``index`` with ``seed`` always gives
the same image (every per-frame draw comes from ``default_rng([seed, index])``; sensor noise
is a bank of 4 noise frames from ``seed``, each frame taking one at a random shift).

Scene (thesis Fig. 4.10: photos of the end cap from below, angle of a straight indicator
line).  The *cap frame* has its origin at the cap centre at rest and z along +s (from the
fixed end to the cap, i.e. toward a camera below a hanging FREE); φ is right-handed
about z.  At state (φ, s) a cap point (x, y) of the face pattern is at
``Rz(φ)·(x, y) + (0, 0, s)``.  The face pattern (:class:`CapPattern`): a white disc, a
dark *marker ring* of known radius (its apparent size gives the axial position s — the
camera's "axial marker"), a dark indicator line through the centre and a dot at its
+x end (tells the line's direction, so angles are unambiguous over ±180°).

Camera (:class:`SimCamera`): pinhole + radial distortion, at ``distance`` from the cap
centre along a direction tilted ``tilt`` from the axis (azimuth ``tilt_azimuth``),
looking at the cap centre, rolled ``roll`` about its optical axis.  Imaging effects:
Gaussian defocus blur, motion blur along the indicator's motion, sensor noise, lighting
change (global gain drifting in time + a linear gradient), occasional occlusion (a dark
bar — a hand or a tube — crossing the view).  :func:`true_calibration` is the exact
calibration of this camera in the YAML schema of ``free_vision.calibration``.

Rendering is by ray casting with analytic anti-aliasing: each pixel's ray meets the cap
plane at z = s; the signed distances to the pattern's edges, over the pixel's footprint,
give its coverage.  Only the cap's bounding box is ray cast (fast: a few ms per frame).
"""
from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass, field

import numpy as np

try:
    import cv2
except ImportError:   # pragma: no cover - cv2 is a declared dependency
    cv2 = None


@dataclass(frozen=True)
class CapPattern:
    """Geometry (m) and albedos (0..1) of the printed end-cap face."""
    disc_radius: float = 0.020
    ring_radius: float = 0.016          # centre line of the marker ring (reference of known length)
    ring_width: float = 0.0012
    line_half_length: float = 0.011
    line_width: float = 0.0015
    dot_offset: float = 0.0135          # dot centre on +x
    dot_radius: float = 0.0012
    white: float = 0.85
    dark: float = 0.08
    background: float = 0.30

    def as_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclass(frozen=True)
class SimCamera:
    """Pinhole camera + imaging effects of the simulated camera."""
    width: int = 640
    height: int = 480
    focal_px: float = 800.0
    principal_offset: tuple = (3.0, -2.0)   # (cx, cy) - image centre, px
    k1: float = -0.05                       # radial distortion (OpenCV model)
    k2: float = 0.01
    distance: float = 0.15                  # m, camera centre to cap centre at rest
    tilt: float = math.radians(4.0)         # rad, optical axis vs FREE axis
    tilt_azimuth: float = math.radians(30.0)
    roll: float = math.radians(10.0)
    blur_sigma: float = 1.0                 # px, defocus
    motion_blur_exposure: float = 0.004     # s; blur length = |φ̇|·exposure·(line half-length)
    noise_sigma: float = 2.0                # grey levels (0..255)
    light_gain_amplitude: float = 0.15      # ± relative brightness drift
    light_period: float = 7.0               # s
    light_gradient: float = 0.15            # relative change across the image
    occlusion_probability: float = 0.03     # per frame
    pattern: CapPattern = field(default_factory=CapPattern)

    def replace(self, **kw) -> 'SimCamera':
        return dataclasses.replace(self, **kw)

    # ---- geometry
    def camera_matrix(self) -> np.ndarray:
        cx = (self.width - 1) / 2.0 + self.principal_offset[0]
        cy = (self.height - 1) / 2.0 + self.principal_offset[1]
        return np.array([[self.focal_px, 0.0, cx], [0.0, self.focal_px, cy], [0.0, 0.0, 1.0]])

    def dist_coeffs(self) -> np.ndarray:
        return np.array([self.k1, self.k2, 0.0, 0.0, 0.0])

    def pose(self):
        """(R, t): cap frame -> camera frame (x_cam = R x_cap + t) and camera centre C (cap frame)."""
        u = np.array([math.sin(self.tilt) * math.cos(self.tilt_azimuth),
                      math.sin(self.tilt) * math.sin(self.tilt_azimuth), math.cos(self.tilt)])
        c = self.distance * u
        zc = -u
        xc = np.array([1.0, 0.0, 0.0]) - zc[0] * zc
        xc /= np.linalg.norm(xc)
        yc = np.cross(zc, xc)
        cr, sr = math.cos(self.roll), math.sin(self.roll)
        xr, yr = cr * xc + sr * yc, -sr * xc + cr * yc
        r = np.vstack([xr, yr, zc])
        return r, -r @ c, c


def true_calibration(cam: SimCamera) -> dict:
    """The exact calibration of ``cam`` in the calibration YAML schema (stand-in truth)."""
    r, t, c = cam.pose()
    import cv2 as _cv2
    rvec = _cv2.Rodrigues(r)[0].ravel()
    return {
        'version': 1,
        'source': 'simulated camera (stand-in): exact geometry',
        'image_width': cam.width, 'image_height': cam.height,
        'camera_matrix': cam.camera_matrix().tolist(),
        'dist_coeffs': cam.dist_coeffs().tolist(),
        'plane_rvec': rvec.tolist(), 'plane_tvec': t.tolist(),
        's_axis_toward_camera': True,
        'cap': {'center': [0.0, 0.0], 'ring_radius': cam.pattern.ring_radius,
                'ring_radius_rest': cam.pattern.ring_radius, 'zero_angle': 0.0,
                'ring_width': cam.pattern.ring_width, 'line_half_length': cam.pattern.line_half_length,
                'line_width': cam.pattern.line_width, 'dot_offset': cam.pattern.dot_offset,
                'dot_radius': cam.pattern.dot_radius},
    }


def _cov(sd: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Coverage of a shape from its signed distance (negative inside) over a pixel footprint."""
    return np.clip(0.5 - sd / fp, 0.0, 1.0)


class CapRenderer:
    """Renders frames of :class:`SimCamera` looking at the cap; ``render(phi, s, ...)``."""

    def __init__(self, cam: SimCamera | None = None, seed: int = 0):
        if cv2 is None:
            raise ImportError('the simulated camera needs OpenCV (opencv-python-headless)')
        self.cam = cam or SimCamera()
        self.seed = int(seed)
        c = self.cam
        self.K = c.camera_matrix()
        self.dist = c.dist_coeffs()
        self.R, self.t, self.C = c.pose()
        # rays of every pixel (undistorted, cap frame), computed once
        v, u = np.mgrid[0:c.height, 0:c.width].astype(np.float64)
        pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        n = cv2.undistortPoints(pts, self.K, self.dist).reshape(c.height, c.width, 2)
        rays_cam = np.dstack([n[..., 0], n[..., 1], np.ones((c.height, c.width))])
        self.rays = rays_cam @ self.R               # (h, w, 3) in the cap frame (Rᵀ·r)
        self.ray_len = np.linalg.norm(rays_cam, axis=2)
        self._bbox_cache: dict = {}

    def _bbox(self, s: float):
        key = round(s, 4)
        if key not in self._bbox_cache:
            rad = self.cam.pattern.disc_radius * 1.1
            ang = np.linspace(0, 2 * math.pi, 64, endpoint=False)
            pts = np.stack([rad * np.cos(ang), rad * np.sin(ang), np.full_like(ang, s)], axis=1)
            img, _ = cv2.projectPoints(pts, cv2.Rodrigues(self.R)[0], self.t, self.K, self.dist)
            img = img.reshape(-1, 2)
            x0, y0 = np.floor(img.min(axis=0)).astype(int) - 4
            x1, y1 = np.ceil(img.max(axis=0)).astype(int) + 4
            c = self.cam
            self._bbox_cache[key] = (max(0, x0), max(0, y0), min(c.width, x1), min(c.height, y1))
            if len(self._bbox_cache) > 512:
                self._bbox_cache.clear()
        return self._bbox_cache[key]

    def project(self, phi: float, s: float, cap_xy) -> np.ndarray:
        """Pixel coordinates of cap-face points (cap body frame, m) at state (φ, s)."""
        xy = np.asarray(cap_xy, dtype=float).reshape(-1, 2)
        c, sn = math.cos(phi), math.sin(phi)
        pts = np.stack([c * xy[:, 0] - sn * xy[:, 1], sn * xy[:, 0] + c * xy[:, 1], np.full(len(xy), s)], 1)
        img, _ = cv2.projectPoints(pts, cv2.Rodrigues(self.R)[0], self.t, self.K, self.dist)
        return img.reshape(-1, 2)

    def render_clean(self, phi: float, s: float) -> np.ndarray:
        """Noise-free float image (0..1) before blur/lighting/occlusion."""
        c, p = self.cam, self.cam.pattern
        img = np.full((c.height, c.width), p.background, dtype=np.float64)
        x0, y0, x1, y1 = self._bbox(s)
        if x1 <= x0 or y1 <= y0:
            return img
        rays = self.rays[y0:y1, x0:x1]
        lam = (s - self.C[2]) / rays[..., 2]
        X = self.C[0] + lam * rays[..., 0]
        Y = self.C[1] + lam * rays[..., 1]
        fp = np.abs(lam) * self.ray_len[y0:y1, x0:x1] / c.focal_px     # m per pixel
        cph, sph = math.cos(phi), math.sin(phi)
        xb = cph * X + sph * Y          # body frame: Rz(-φ)
        yb = -sph * X + cph * Y
        rho = np.hypot(xb, yb)
        disc = _cov(rho - p.disc_radius, fp)
        ring = _cov(np.abs(rho - p.ring_radius) - p.ring_width / 2, fp)
        line_sd = np.maximum(np.abs(yb) - p.line_width / 2, np.abs(xb) - p.line_half_length)
        line = _cov(line_sd, fp)
        dot = _cov(np.hypot(xb - p.dot_offset, yb) - p.dot_radius, fp)
        marks = np.maximum(np.maximum(ring, line), dot)
        face = p.white - (p.white - p.dark) * marks
        img[y0:y1, x0:x1] = p.background * (1 - disc) + face * disc
        return img

    def render(self, phi: float, s: float, t: float = 0.0, index: int = 0, phi_dot: float = 0.0,
               effects: bool = True) -> tuple[np.ndarray, dict]:
        """uint8 mono image of the cap at (φ, s) at time ``t`` (lighting), frame ``index``.

        Returns (image, info); info['occluded'] tells whether an occluder was drawn."""
        c = self.cam
        img = self.render_clean(phi, s).astype(np.float32)
        info = {'occluded': False}
        if not effects:
            return np.clip(img * 255.0 + 0.5, 0, 255).astype(np.uint8), info
        rng = np.random.default_rng([self.seed, int(index) & 0x7FFFFFFF])
        if c.motion_blur_exposure > 0 and abs(phi_dot) > 0:
            length = abs(phi_dot) * c.motion_blur_exposure * c.pattern.line_half_length / max(
                c.distance, 1e-6) * c.focal_px
            if length > 0.5:
                img = _motion_blur(img, length, phi + math.pi / 2)
        if c.blur_sigma > 0:     # the background is uniform: blurring the cap's box is enough
            x0, y0, x1, y1 = self._bbox(s)
            m = int(4 * c.blur_sigma) + 2
            x0, y0, x1, y1 = max(0, x0 - m), max(0, y0 - m), min(c.width, x1 + m), min(c.height, y1 + m)
            if x1 > x0 and y1 > y0:
                img[y0:y1, x0:x1] = cv2.GaussianBlur(img[y0:y1, x0:x1], (0, 0), c.blur_sigma,
                                                     borderType=cv2.BORDER_REPLICATE)
        gain = 1.0 + c.light_gain_amplitude * math.sin(2 * math.pi * t / c.light_period)
        if c.light_gradient:
            gx = np.linspace(-0.5, 0.5, c.width, dtype=np.float32)[None, :]
            gy = np.linspace(-0.5, 0.5, c.height, dtype=np.float32)[:, None]
            a = 2 * math.pi * (t / (3 * c.light_period))
            img = img * np.float32(gain) * (1.0 + np.float32(c.light_gradient) * (
                np.float32(math.cos(a)) * gx + np.float32(math.sin(a)) * gy))
        else:
            img = img * gain
        if c.occlusion_probability > 0 and rng.random() < c.occlusion_probability:
            info['occluded'] = True
            self._occlude(img, rng)
        img = img * 255.0
        if c.noise_sigma > 0:   # a bank of noise frames, shifted by a random offset per frame
            bank = self._noise_bank()
            k = int(rng.integers(len(bank)))
            off = int(rng.integers(bank[k].size))
            flat = bank[k].ravel()
            img += np.concatenate([flat[off:], flat[:off]]).reshape(img.shape) * c.noise_sigma
        return np.clip(img + 0.5, 0, 255).astype(np.uint8), info

    def _noise_bank(self):
        if getattr(self, '_bank', None) is None:
            rng = np.random.default_rng([self.seed, 0x5EED])
            self._bank = [rng.standard_normal((self.cam.height, self.cam.width), dtype=np.float32) for _ in range(4)]
        return self._bank

    def _occlude(self, img: np.ndarray, rng) -> None:
        """A dark bar (finger / tube) from outside the frame across part of the cap."""
        c = self.cam
        centre = self.project(0.0, 0.0, [[0.0, 0.0]])[0]
        r_px = c.pattern.disc_radius / c.distance * c.focal_px
        ang = rng.uniform(0, 2 * math.pi)
        reach = rng.uniform(0.2, 0.9) * r_px            # how far past the cap centre the tip comes
        tip = centre + (r_px - reach) * np.array([math.cos(ang), math.sin(ang)]) * 1.0
        far = centre + 4 * r_px * np.array([math.cos(ang), math.sin(ang)])
        width = int(rng.uniform(0.15, 0.35) * r_px)
        mask = np.zeros(img.shape, np.uint8)
        cv2.line(mask, tuple(int(v) for v in tip), tuple(int(v) for v in far), 255, max(2, width), cv2.LINE_AA)
        m = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), 1.5)
        img *= (1 - m)
        img += m * 0.12


def _motion_blur(img: np.ndarray, length: float, direction: float) -> np.ndarray:
    n = int(math.ceil(length)) | 1
    k = np.zeros((n, n))
    cx = n // 2
    for i in np.linspace(-length / 2, length / 2, 4 * n):
        k[int(round(cx + i * math.sin(direction))), int(round(cx + i * math.cos(direction)))] += 1
    return cv2.filter2D(img, -1, k / k.sum(), borderType=cv2.BORDER_REPLICATE)


def render_checkerboard(cam: SimCamera, rvec, tvec, board=(9, 6), square: float = 0.004,
                        noise_sigma: float = 1.0, seed: int = 0) -> np.ndarray:
    """A checkerboard (``board`` inner corners, ``square`` m) at pose (rvec, tvec) of the
    board frame in the camera frame, seen by ``cam`` (with its distortion): for testing the
    calibration procedure on images of known truth."""
    r = cv2.Rodrigues(np.asarray(rvec, float))[0]
    tv = np.asarray(tvec, float).ravel()
    v, u = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    pts = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
    n = cv2.undistortPoints(pts, cam.camera_matrix(), cam.dist_coeffs()).reshape(cam.height, cam.width, 2)
    rays = np.dstack([n[..., 0], n[..., 1], np.ones((cam.height, cam.width))]) @ r   # board frame
    cb = -r.T @ tv                                                                     # camera centre
    lam = -cb[2] / rays[..., 2]
    X, Y = cb[0] + lam * rays[..., 0], cb[1] + lam * rays[..., 1]
    fp = np.abs(lam) * np.linalg.norm(rays, axis=2) / cam.focal_px
    nx, ny = board[0] + 1, board[1] + 1
    # squares are [i*sq, (i+1)*sq) with the inner corners at 1..board; white border around
    gx, gy = X / square, Y / square
    fx, fy = gx - np.floor(gx), gy - np.floor(gy)
    parity = ((np.floor(gx) + np.floor(gy)) % 2 == 0)
    # anti-aliasing: distance to the nearest grid line, in pixels
    d = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)) * square / fp
    val = np.where(parity, 0.1, 0.9)
    edge = np.clip(d + 0.5, 0, 1)
    img = 0.5 + (val - 0.5) * edge
    inside = (gx >= 0) & (gx < nx) & (gy >= 0) & (gy < ny)
    border = (gx >= -1) & (gx < nx + 1) & (gy >= -1) & (gy < ny + 1)
    out = np.where(inside, img, np.where(border, 0.9, 0.4)) * 255
    rng = np.random.default_rng(seed)
    out = cv2.GaussianBlur(out, (0, 0), 0.7) + rng.normal(0, noise_sigma, out.shape)
    return np.clip(out + 0.5, 0, 255).astype(np.uint8)


def board_object_points(board=(9, 6), square: float = 0.004) -> np.ndarray:
    """Inner-corner coordinates (board frame, m) in the order cv2.findChessboardCorners reports
    for :func:`render_checkerboard` (row-major from corner (1, 1))."""
    xs, ys = np.meshgrid(np.arange(1, board[0] + 1), np.arange(1, board[1] + 1))
    return np.stack([xs.ravel() * square, ys.ravel() * square, np.zeros(xs.size)], 1).astype(np.float32)


def write_true_calibration(cam: SimCamera, out) -> str:
    """Write :func:`true_calibration` of ``cam`` as the tracker's calibration YAML, atomically
    (a tracker may be waiting for the file); returns the path."""
    from pathlib import Path

    import yaml
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + '.tmp')
    tmp.write_text('# simulated camera (stand-in): exact calibration\n'
                   + yaml.safe_dump(true_calibration(cam), sort_keys=False))
    tmp.replace(out)
    return str(out)


def calibration_main(argv=None) -> int:
    """``camera_sim_calibration -o FILE``: the simulated camera's (stand-in) exact calibration, for
    a tracker run against the stand-in outside a launched graph.  (A real camera's comes from
    ``free_vision camera_calibrate``.)"""
    import argparse
    ap = argparse.ArgumentParser(prog='camera_sim_calibration', description=calibration_main.__doc__.split('\n')[0])
    ap.add_argument('-o', '--output', required=True, help='calibration YAML to write')
    a = ap.parse_args(argv)
    try:
        print(f'wrote {write_true_calibration(SimCamera(), a.output)}')
    except OSError as exc:
        print(f'camera_sim_calibration: cannot write {a.output}: {exc.strerror or exc}', file=sys.stderr)
        return 2
    return 0
