"""End-cap tracker: indicator-line angle → rotation (rad), marker-ring scale → extension (m).

Plain Python (numpy / OpenCV).  Per frame (:meth:`CapTracker.track`):

1. **Rectify** onto the calibrated cap plane (one ``cv2.remap`` with maps precomputed from
   the intrinsics, the lens distortion and the plane pose): in the rectified image the
   cap face is seen as from straight above, so a tilted camera measures true angles
   (central projection between parallel planes is a similarity).
2. **Marker ring**: 180 radial intensity profiles around the predicted centre; the
   darkness-weighted centroid of the ring's dip on each ray (sub-pixel), rays with too
   little contrast or a too-wide dip (occluder, glare) rejected; robust circle fit
   (Kåsa, residuals > 3 MAD rejected), twice (the second pass re-centred).  The apparent
   radius r gives the scale k = r / r_rest and the extension
   ``s = H (1 − 1/k)`` (H: camera distance to the cap face, fixed by the ring's known
   radius at calibration), since a plane moving along its normal by s is, seen from the
   camera centre, the rest plane scaled by H/(H−s).
3. **Indicator line**: normalised darkness (1 − I/white, white from a max filter, so a
   lighting gradient cancels) inside the ring; principal axis of its second moments,
   refined in a band around the axis; the darkness profile along the axis finds the dot
   (the +end: sets the direction) and checks that the pattern is white where it must be
   (the gap before the dot, beyond the other end).
4. **Checks**: enough ring rays; the line's mass within 20 % of the expected value
   (ring darkness × printed area × k²); no dark pixels off the line inside the ring and
   none beyond the line's ends (an occluder, even one lying along the line).  A failed
   check → :class:`TrackResult` with ``found=False`` and the reason (counted in
   :attr:`CapTracker.counts`) — never a 0 for "not found".

Confidence / covariance: σ_φ from the moments (λ_minor / (λ_major N_eff)) and σ_s from
the circle-fit residuals, each with a floor; ``confidence`` ∈ (0, 1] from the ray
fraction and the mass ratio.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from free_common.counters import DropCounter
from free_vision.calibration import Calibration

try:
    import cv2
except ImportError:   # pragma: no cover
    cv2 = None

N_RAYS = 180
RADIAL_STEP = 0.5   # rectified px between samples of a ring profile
SIGMA_PHI_FLOOR = math.radians(0.03)
SIGMA_S_FLOOR = 10e-6


@dataclass
class TrackResult:
    found: bool
    reason: str = ''
    rotation: float = math.nan          # rad, relative to the calibrated zero
    extension: float = math.nan         # m, relative to rest
    var_rotation: float = math.nan      # rad²
    var_extension: float = math.nan     # m²
    confidence: float = 0.0
    scale: float = math.nan             # k = r / r_rest
    ray_fraction: float = 0.0
    mass_ratio: float = math.nan
    seconds: float = 0.0                # processing time


def wrap(a: float) -> float:
    return (a + math.pi) % (2 * math.pi) - math.pi


class CapTracker:
    """Tracks the cap in frames of the calibrated camera (see module doc)."""

    def __init__(self, cal: Calibration, oversample: float = 1.5, radius_search: float = 0.04,
                 check_mass: bool = True, min_ray_fraction: float = 0.5, max_off_line_dark: float = 0.01):
        if cv2 is None:
            raise ImportError('the camera tracker needs OpenCV (opencv-python-headless)')
        self.cal = cal
        self.radius_search = radius_search
        self.check_mass = check_mass
        self.min_ray_fraction = min_ray_fraction
        self.max_off_line_dark = max_off_line_dark
        self.counts = DropCounter()
        self.frames = 0
        self.found = 0
        cap = cal.cap
        f = 0.5 * (cal.camera_matrix[0, 0] + cal.camera_matrix[1, 1])
        self.res = cal.plane_height / f / oversample          # m per rectified pixel
        half = cap.ring_radius_rest * (1 + radius_search) + 2 * cap.ring_width + 6 * self.res
        self.n = int(math.ceil(2 * half / self.res)) | 1
        self.c0 = (self.n - 1) / 2.0                            # grid index of the cap centre at rest
        j = (np.arange(self.n) - self.c0) * self.res
        gx, gy = np.meshgrid(j + cap.center[0], j + cap.center[1])
        pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], 1)
        img, _ = cv2.projectPoints(pts, cal.plane_rvec, cal.plane_tvec, cal.camera_matrix, cal.dist_coeffs)
        img = img.reshape(self.n, self.n, 2).astype(np.float32)
        self.map1, self.map2 = cv2.convertMaps(img[..., 0], img[..., 1], cv2.CV_16SC2)
        w, h = cal.image_size
        inside = (img[..., 0] >= 0) & (img[..., 0] <= w - 1) & (img[..., 1] >= 0) & (img[..., 1] <= h - 1)
        self.grid_inside = inside
        self.grid_inside_u8 = inside.astype(np.uint8) * 255
        self.r_rest_px = cap.ring_radius_rest / self.res
        self.ring_w_px = cap.ring_width / self.res
        self.line_w_px = cap.line_width / self.res
        self.angles = np.linspace(0, 2 * math.pi, N_RAYS, endpoint=False)
        self.cos, self.sin = np.cos(self.angles), np.sin(self.angles)
        win = self.r_rest_px * radius_search + 1.5 * self.ring_w_px + 4
        self.radii = np.arange(self.r_rest_px - win, self.r_rest_px + win, RADIAL_STEP)
        self._kernel = cv2.getStructuringElement(cv2.MORPH_RECT, (int(3 * self.line_w_px) | 1,) * 2)
        self.center = np.array([self.c0, self.c0])
        self._axis = np.arange(-1.0, 1.0, 0.5 / max(self.r_rest_px, 1.0))     # axis profile, ×r_in
        self.cap_height = cal.cap_height
        self.sign = cal.angle_sign()
        printed = (2 * cap.line_half_length * cap.line_width + math.pi * cap.dot_radius ** 2)
        self.line_area_px = printed / self.res ** 2

    # ------------------------------------------------------------------ steps
    def rectify(self, gray: np.ndarray) -> np.ndarray:
        if gray.shape[1] != self.cal.image_size[0] or gray.shape[0] != self.cal.image_size[1]:
            raise ValueError(f'frame is {gray.shape[1]}x{gray.shape[0]}, calibration is for '
                             f'{self.cal.image_size[0]}x{self.cal.image_size[1]}')
        rect = cv2.remap(gray, self.map1, self.map2, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        return rect.astype(np.float32)

    def _ring(self, rect: np.ndarray, center):
        cx, cy = center
        mx = (cx + self.radii[None, :] * self.cos[:, None]).astype(np.float32)
        my = (cy + self.radii[None, :] * self.sin[:, None]).astype(np.float32)
        prof = cv2.remap(rect, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        m = prof.shape[1]
        q = max(3, m // 6)
        base = np.maximum(np.median(prof[:, :q], axis=1), np.median(prof[:, -q:], axis=1))
        d = base[:, None] - prof
        peak = d.max(axis=1)
        rel = peak / np.maximum(base, 1e-6)
        half = d > 0.5 * peak[:, None]
        width = half.sum(axis=1) * RADIAL_STEP
        ok = (rel > 0.4) & (width < 1.6 * self.ring_w_px + 4) & (width > 0.4 * self.ring_w_px)
        w = np.where(half, d - 0.5 * peak[:, None], 0.0)
        sw = w.sum(axis=1)
        ok &= sw > 0
        r = (w * self.radii[None, :]).sum(axis=1) / np.where(sw > 0, sw, 1)
        # the dip must be one contiguous run (no second dark object on the ray)
        runs = np.diff(half.astype(np.int8), axis=1).clip(min=0).sum(axis=1) + half[:, 0]
        ok &= runs == 1
        x, y = cx + r * self.cos, cy + r * self.sin
        darkness = float(np.median(rel[ok])) if ok.any() else 0.0
        return x[ok], y[ok], ok.mean(), darkness

    @staticmethod
    def _circle(x, y):
        a = np.stack([2 * x, 2 * y, np.ones_like(x)], 1)
        b = x * x + y * y
        sol, *_ = np.linalg.lstsq(a, b, rcond=None)
        cx, cy = sol[0], sol[1]
        r = math.sqrt(max(sol[2] + cx * cx + cy * cy, 0.0))
        res = np.hypot(x - cx, y - cy) - r
        return cx, cy, r, res

    def _fit_ring(self, rect):
        center = self.center
        for _ in range(2):
            x, y, frac, dark = self._ring(rect, center)
            if frac < self.min_ray_fraction or len(x) < 10:
                return None, frac
            cx, cy, r, res = self._circle(x, y)
            mad = 1.4826 * np.median(np.abs(res - np.median(res)))
            keep = np.abs(res) <= max(3 * mad, 0.3)
            if keep.sum() < self.min_ray_fraction * N_RAYS:
                return None, keep.mean() * frac
            cx, cy, r, res = self._circle(x[keep], y[keep])
            center = np.array([cx, cy])
        return (cx, cy, r, float(np.sqrt(np.mean(res ** 2))), int(keep.sum()), dark), frac

    @staticmethod
    def _pt(x, y):
        return (int(round(x * 16)), int(round(y * 16)))     # cv2 drawing with shift=4

    def _line(self, rect, cx, cy, k, dark):
        cap = self.cal.cap
        white = cv2.GaussianBlur(cv2.dilate(rect, self._kernel), (0, 0), 2.0)
        D = 1.0 - rect / np.maximum(white, 1e-3)
        Dm = cv2.threshold(D, 0.3, 0, cv2.THRESH_TOZERO)[1]
        r_in = (cap.ring_radius_rest - cap.ring_width) * k / self.res - 3
        disc = np.zeros(D.shape, np.uint8)
        cv2.circle(disc, self._pt(cx, cy), int(r_in * 16), 255, -1, cv2.LINE_8, 4)
        disc &= self.grid_inside_u8
        band = 0.5 * self.line_w_px * k + 4
        sel = disc
        theta = None
        for _ in range(3):
            if theta is not None:
                u = (math.cos(theta) * r_in, math.sin(theta) * r_in)
                bm = np.zeros(D.shape, np.uint8)
                cv2.line(bm, self._pt(cx - u[0], cy - u[1]), self._pt(cx + u[0], cy + u[1]), 255,
                         max(1, int(round(2 * band))), cv2.LINE_8, 4)
                sel = disc & bm
            w = cv2.bitwise_and(Dm, Dm, mask=sel)
            m = cv2.moments(w)
            sw = m['m00']
            if sw <= 0:
                return None
            theta = 0.5 * math.atan2(2 * m['mu11'], m['mu20'] - m['mu02'])
        mu20, mu02, mu11 = m['mu20'] / sw, m['mu02'] / sw, m['mu11'] / sw
        # direction and end check: darkness profile along the axis (averaged across the line)
        rd = cap.dot_offset * k / self.res
        c, sn = math.cos(theta), math.sin(theta)
        across = np.linspace(-0.25, 0.25, 3) * self.line_w_px * k
        mx = (cx + self._axis[None, :] * r_in * c - across[:, None] * sn).astype(np.float32)
        my = (cy + self._axis[None, :] * r_in * sn + across[:, None] * c).astype(np.float32)
        prof = cv2.remap(D, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).mean(axis=0)
        pos = self._axis * r_in
        ln = cap.line_half_length * k / self.res
        rdot = cap.dot_radius * k / self.res
        margin = 3.0 + 2.0 * self.line_w_px * 0.25
        dot_p = prof[np.abs(pos - rd) < 0.5 * rdot].mean()
        dot_m = prof[np.abs(pos + rd) < 0.5 * rdot].mean()
        if dot_m > dot_p:
            theta += math.pi
            prof, pos = prof[::-1], pos
        # + side: white gap, then the dot; - side: white from the line end to the ring
        gap = (pos > ln + margin) & (pos < rd - rdot - margin)
        beyond = (pos < -ln - margin)
        ends_ok = (max(dot_p, dot_m) > 0.5 and (not gap.any() or prof[gap].max() < 0.3)
                   and (not beyond.any() or prof[beyond].max() < 0.3))
        # off-line darkness inside the ring: an occluder
        clean = disc.copy()
        u = (math.cos(theta) * r_in, math.sin(theta) * r_in)
        cv2.line(clean, self._pt(cx - u[0], cy - u[1]), self._pt(cx + u[0], cy + u[1]), 0,
                 int(round(2 * (band + 2))), cv2.LINE_8, 4)
        cv2.circle(clean, self._pt(cx + rd * math.cos(theta), cy + rd * math.sin(theta)),
                   int((cap.dot_radius * k / self.res + 5) * 16), 0, -1, cv2.LINE_8, 4)
        n_clean = cv2.countNonZero(clean)
        dark_px = cv2.countNonZero(cv2.bitwise_and(cv2.compare(D, 0.3, cv2.CMP_GT), clean))
        off = dark_px / max(1, n_clean)
        if not ends_ok:
            off = max(off, 1.0)          # something dark where the pattern is white: an occluder
        common = 0.5 * (mu20 + mu02)
        diff = math.hypot(0.5 * (mu20 - mu02), mu11)
        l1, l2 = common + diff, max(common - diff, 1e-9)
        n_eff = sw * sw / max(float(np.dot(w.ravel(), w.ravel())), 1e-12)
        var = l2 / (l1 * n_eff)
        mass = sw / max(dark * self.line_area_px * k * k, 1e-9)
        return theta, var, off, mass

    def measure_plane(self, gray: np.ndarray):
        """Raw measurement in the plane frame (no zero, no checks): used by calibration."""
        rect = self.rectify(gray)
        ring, _ = self._fit_ring(rect)
        if ring is None:
            self.counts.add('ring_not_found')
            return None
        cx, cy, r, _, _, dark = ring
        ln = self._line(rect, cx, cy, r / self.r_rest_px, dark)
        if ln is None:
            self.counts.add('line_not_found')
            return None
        cap = self.cal.cap
        return {'center': (cap.center[0] + (cx - self.c0) * self.res, cap.center[1] + (cy - self.c0) * self.res),
                'ring_radius': r * self.res, 'angle': ln[0]}

    def track(self, gray: np.ndarray) -> TrackResult:
        """Rotation and extension in one frame (grayscale uint8/float), or ``found=False`` + reason."""
        t0 = time.perf_counter()
        self.frames += 1
        res = self._track(gray)
        res.seconds = time.perf_counter() - t0
        if res.found:
            self.found += 1
        else:
            self.counts.add(res.reason)
        return res

    def _track(self, gray) -> TrackResult:
        rect = self.rectify(gray)
        ring, frac = self._fit_ring(rect)
        if ring is None:
            self.center = np.array([self.c0, self.c0])   # re-acquire from the rest position
            return TrackResult(False, 'ring_not_found', ray_fraction=frac)
        cx, cy, r, rms, n_used, dark = ring
        k = r / self.r_rest_px
        ln = self._line(rect, cx, cy, k, dark)
        if ln is None:
            return TrackResult(False, 'line_not_found', ray_fraction=frac, scale=k)
        theta, var, off, mass = ln
        if off > self.max_off_line_dark:
            return TrackResult(False, 'occluded', ray_fraction=frac, scale=k, mass_ratio=mass)
        if self.check_mass and not 0.8 < mass < 1.25:
            return TrackResult(False, 'line_mass', ray_fraction=frac, scale=k, mass_ratio=mass)
        self.center = np.array([cx, cy])
        sign = self.sign
        rot = wrap(sign * (theta - self.cal.cap.zero_angle))
        ext = sign * self.cap_height * (1.0 - 1.0 / k)
        sig_k = rms / math.sqrt(max(n_used, 1)) / self.r_rest_px
        var_s = (self.cap_height * sig_k) ** 2 + SIGMA_S_FLOOR ** 2
        var_phi = var + SIGMA_PHI_FLOOR ** 2
        conf = float(max(0.0, min(1.0, frac * (1 - abs(mass - 1)))))
        return TrackResult(True, '', rot, ext, var_phi, var_s, max(conf, 1e-3), k, frac, mass)

    def stats(self) -> dict:
        return {'frames': self.frames, 'found': self.found, 'not_found': self.counts.total,
                **{f'not_found_{k}': v for k, v in self.counts.as_dict().items()}}
