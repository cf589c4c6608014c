"""Rotation from a line or stripe drawn across a plain round end cap seen from below.

Plain Python (numpy / OpenCV), no rclpy; mode ``line`` of :mod:`free_vision.track_modes`.
The thesis measured the rotation "by tracking the angle of the straight line" of an
indicator on the end cap in photos taken from below (Sec. 4.6, Fig. 4.10).  Per frame:

1. **Cap rim.**  The bright cap against its background: Otsu threshold, the largest blob and
   the blobs beside it (a dark line drawn edge to edge cuts the disc in two), their convex
   hull → a first ellipse; then 120 rays from its centre, the rim on each at the sub-pixel
   maximum of the intensity gradient, rays with a weak edge rejected, a robust ellipse fit
   (residuals beyond 3 MAD rejected, twice).  The last valid rim is the next frame's start.
2. **Rectification.**  A tilted camera sees the round cap as an ellipse; the symmetric
   affine map that turns that ellipse into a circle undoes the tilt (exactly for an affine
   camera; for a pinhole the residual is of order (cap radius / distance)·tilt).  The angle
   it leaves is the same in every frame of a fixed camera, so it cancels against the zero.
3. **Line.**  In the rectified disc: the lighting (a quadratic fit to the cap's bright
   pixels, so a gradient across the cap cancels) → darkness D = 1 − I/lighting; the
   principal axis of D's second moments, refined in a band around the axis (3 passes).
4. **Checks** against the rest frames: rim rays found; rim size and shape; the line's mass
   and width; no dark pixels off the line inside the cap; the line dark along its whole
   length; a step from the last valid frame below ``max_step``.  A failed check → not valid
   with the reason; the quality value says how far the frame is from its references.

A line has two equal ends: the 180° ambiguity is resolved by continuity from the rest
frames (the branch nearest the last valid rotation), so the rotation between two valid
frames must stay below 90°.  With ``cap_distance`` (camera to cap face, m) the rim's
apparent size k = r/r_rest also gives the extension s = H (1 − 1/k) (a plane moving by s
along its normal is the rest plane scaled by H/(H−s) as seen from the camera).
"""
from __future__ import annotations

import math

import numpy as np

from free_vision.track_modes import Measurement, TrackError, edge_positions, invalid

try:
    import cv2
except ImportError:   # pragma: no cover
    cv2 = None

RECT_R = 64.0            # radius of the rectified disc, px
N_RIM = 120
SIGMA_FLOOR = math.radians(0.05)


def _ellipse_affine(cx, cy, a, b, th, r_out, c_out):
    """2x3 affine: the ellipse (centre, semi-axes a along th, b across) → circle r_out at c_out."""
    c, s = math.cos(th), math.sin(th)
    rot = np.array([[c, -s], [s, c]])
    m = r_out * rot @ np.diag([1.0 / a, 1.0 / b]) @ rot.T
    t = np.array([c_out, c_out]) - m @ np.array([cx, cy])
    return np.hstack([m, t[:, None]])


class LineTracker:
    mode = 'line'

    def __init__(self, flip: bool = False, cap_distance: float | None = None, min_rim_fraction: float = 0.75,
                 max_off_line: float = 0.01, mass_tolerance: float = 0.25, size_tolerance: float = 0.08,
                 shape_tolerance: float = 0.03, max_step: float = math.radians(60.0)):
        if cv2 is None:
            raise TrackError('the line tracker needs OpenCV')
        self.sign = -1.0 if flip else 1.0
        self.cap_distance = cap_distance
        self.min_rim_fraction = min_rim_fraction
        self.max_off_line = max_off_line
        self.mass_tolerance = mass_tolerance
        self.size_tolerance = size_tolerance
        self.shape_tolerance = shape_tolerance
        self.max_step = max_step
        self.ref = None                 # rest references (calibration)
        self.ellipse = None             # last valid rim (start of the next search)
        self.last = 0.0                 # last valid rotation (rad, before the sign)
        n = int(2 * RECT_R * 1.15) | 1
        self.n = n
        self.c0 = (n - 1) / 2.0
        yy, xx = np.mgrid[0:n, 0:n].astype(np.float32)
        self.xx, self.yy = xx - self.c0, yy - self.c0
        self.rr = np.hypot(self.xx, self.yy)
        self.disc = self.rr < 0.85 * RECT_R
        self.light_disc = self.rr < 0.92 * RECT_R
        x, y = self.xx[self.light_disc] / RECT_R, self.yy[self.light_disc] / RECT_R
        self.light_basis = np.stack([np.ones_like(x), x, y, x * x, x * y, y * y], 1).astype(np.float64)
        self.psi = np.linspace(0, 2 * math.pi, N_RIM, endpoint=False)

    # ------------------------------------------------------------------ rim
    def _coarse_rim(self, g):
        _, mask = cv2.threshold(g, 0, 255, cv2.THRESH_BINARY + cv2.THRESH_OTSU)
        n, lab, stats, cent = cv2.connectedComponentsWithStats(mask, connectivity=8)
        if n < 2:
            return None
        areas = stats[1:, cv2.CC_STAT_AREA]
        big = 1 + int(np.argmax(areas))
        if areas[big - 1] < 200:
            return None
        r_eq = math.sqrt(areas[big - 1] / math.pi)
        keep = [big]
        for i in range(1, n):   # the other half of a disc cut by the line
            if i != big and stats[i, cv2.CC_STAT_AREA] > 0.2 * areas[big - 1] and \
                    np.hypot(*(cent[i] - cent[big])) < 2.0 * r_eq:
                keep.append(i)
        pts = np.column_stack(np.nonzero(np.isin(lab, keep)))[:, ::-1].astype(np.float32)
        hull = cv2.convexHull(pts)
        if len(hull) < 5:
            return None
        (cx, cy), (w, h), ang = cv2.fitEllipse(hull)
        return cx, cy, w / 2, h / 2, math.radians(ang)

    def _refine_rim(self, g, e):
        cx, cy, a, b, th = e
        c, s = math.cos(th), math.sin(th)
        ux, uy = np.cos(self.psi), np.sin(self.psi)
        # radius of the ellipse along each ray
        p, q = ux * c + uy * s, -ux * s + uy * c
        r_e = 1.0 / np.sqrt((p / a) ** 2 + (q / b) ** 2)
        steps = np.linspace(0.8, 1.2, 81)
        rad = r_e[:, None] * steps[None, :]
        mx = (cx + rad * ux[:, None]).astype(np.float32)
        my = (cy + rad * uy[:, None]).astype(np.float32)
        prof = cv2.remap(g, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        grad = prof[:, :-2] - prof[:, 2:]          # bright inside → positive at the rim
        rel, strength = edge_positions(grad, steps[1:-1], 8)
        inner = np.isfinite(rel) & (np.argmax(grad, axis=1) > 0) & (np.argmax(grad, axis=1) < grad.shape[1] - 1)
        r_edge = r_e * np.where(np.isfinite(rel), rel, 1.0)
        ok = inner & (strength > 0.5 * np.median(strength)) & (strength > 4.0)
        x, y = cx + r_edge * ux, cy + r_edge * uy
        fit = None
        for _ in range(3):
            if ok.sum() < 20:
                return None, ok.mean()
            pts = np.stack([x[ok], y[ok]], 1).astype(np.float32)
            (fx, fy), (w, h), ang = cv2.fitEllipseDirect(pts)
            fit = (fx, fy, w / 2, h / 2, math.radians(ang))
            res = self._residual(fit, x, y)
            mad = 1.4826 * np.median(np.abs(res[ok] - np.median(res[ok])))
            ok = ok & (np.abs(res) <= max(3 * mad, 0.3))
        return fit, ok.mean()

    @staticmethod
    def _residual(e, x, y):
        cx, cy, a, b, th = e
        c, s = math.cos(th), math.sin(th)
        p, q = (x - cx) * c + (y - cy) * s, -(x - cx) * s + (y - cy) * c
        rho = np.hypot(p / a, q / b)
        return (rho - 1.0) * np.hypot(p, q) / np.maximum(rho, 1e-9)

    def _rim(self, g):
        start = self.ellipse
        fit, frac = (None, 0.0)
        if start is not None:
            fit, frac = self._refine_rim(g, start)
        if fit is None or frac < self.min_rim_fraction:
            coarse = self._coarse_rim(g)
            if coarse is None:
                return None, frac
            fit, frac = self._refine_rim(g, coarse)
            if fit is not None and frac >= self.min_rim_fraction:
                fit, frac = self._refine_rim(g, fit)
        return fit, frac

    # ------------------------------------------------------------------ line
    def _line(self, g, e):
        m = _ellipse_affine(*e, RECT_R, self.c0)
        rect = cv2.warpAffine(g, m, (self.n, self.n), flags=cv2.INTER_LINEAR,
                              borderMode=cv2.BORDER_REPLICATE).astype(np.float64)
        vals = rect[self.light_disc]
        sub, vs = self.light_basis[::3], vals[::3]          # the fit on every third pixel
        keep = vs > np.percentile(vs, 30)
        for _ in range(3):
            bk = sub[keep]
            coef = np.linalg.solve(bk.T @ bk + 1e-9 * np.eye(6), bk.T @ vs[keep])
            keep = vs > 0.85 * (sub @ coef)
        fitv = self.light_basis @ coef
        light = np.zeros_like(rect)
        light[self.light_disc] = fitv
        with np.errstate(divide='ignore', invalid='ignore'):
            d = np.where(self.light_disc, 1.0 - rect / np.maximum(light, 1e-3), 0.0)
        d = np.clip(d, 0.0, 1.0)
        w = np.where(self.disc & (d > 0.25), d, 0.0)
        band = None
        theta = None
        for _ in range(3):
            ww = w if band is None else np.where(band, w, 0.0)
            sw = ww.sum()
            if sw <= 1.0:
                return None
            mx, my = (ww * self.xx).sum() / sw, (ww * self.yy).sum() / sw
            dx, dy = self.xx - mx, self.yy - my
            mu20, mu02, mu11 = (ww * dx * dx).sum() / sw, (ww * dy * dy).sum() / sw, (ww * dx * dy).sum() / sw
            theta = 0.5 * math.atan2(2 * mu11, mu20 - mu02)
            common, diff = 0.5 * (mu20 + mu02), math.hypot(0.5 * (mu20 - mu02), mu11)
            minor = max(common - diff, 1e-9)
            width = math.sqrt(12 * minor)
            across = -dx * math.sin(theta) + dy * math.cos(theta)
            band = np.abs(across) < 0.5 * width + 3.0
        along = dx * math.cos(theta) + dy * math.sin(theta)
        off_mask = self.disc & (np.abs(across) > 0.5 * width + 5.0)
        off = float(np.count_nonzero(d[off_mask] > 0.25)) / max(1, np.count_nonzero(off_mask))
        # the line dark along its whole chord: darkness profile in bins along the axis
        in_band = band & self.disc
        half = float(np.max(np.abs(along[in_band]))) if in_band.any() else 0.0
        bins = np.linspace(-half, half, 17)
        idx = np.digitize(along[in_band], bins)
        dv = d[in_band]
        prof = np.array([dv[idx == i].mean() if np.any(idx == i) else 0.0 for i in range(2, 16)])
        peak = np.percentile(prof, 80) if len(prof) else 0.0
        gaps = float(np.mean(prof < 0.5 * peak)) if peak > 0 else 1.0
        return {'theta': theta, 'mass': float(sw), 'width': width, 'off': off, 'gaps': gaps,
                'var': minor / max(common + diff, 1e-9) / max(float(np.count_nonzero(ww)), 1.0),
                'length': 2 * half}

    # ------------------------------------------------------------------ public
    def _raw(self, gray):
        g = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
        g = cv2.GaussianBlur(g, (0, 0), 1.0)
        e, frac = self._rim(g)
        if e is None:
            return None, 'cap_not_found', frac
        if frac < self.min_rim_fraction:
            return None, 'rim_occluded', frac
        ln = self._line(g, e)
        if ln is None:
            return None, 'line_not_found', frac
        return (e, frac, ln), '', frac

    def calibrate(self, frames) -> None:
        """References from frames of the cap at rest: rim size and shape, line mass and width, zero."""
        got = []
        for f in frames:
            self.ellipse = None
            raw, _, _ = self._raw(f)
            if raw is not None and raw[2]['off'] <= self.max_off_line and raw[2]['gaps'] < 0.1:
                got.append(raw)
        if len(got) < max(1, len(frames) / 2):
            raise TrackError(f'line mode: cap and line found in {len(got)} of {len(frames)} rest frame(s) '
                             '(a bright round cap with one dark line across it, seen from below?)')
        t = np.array([r[2]['theta'] for r in got])
        ref_t = t[0]
        t = ref_t + np.array([math.remainder(x - ref_t, math.pi) for x in t])
        es = np.array([r[0] for r in got])
        self.ref = {'zero_angle': float(np.median(t)),
                    'rim_size': float(np.median(np.sqrt(es[:, 2] * es[:, 3]))),
                    'rim_ratio': float(np.median(np.minimum(es[:, 2], es[:, 3]) / np.maximum(es[:, 2], es[:, 3]))),
                    'line_mass': float(np.median([r[2]['mass'] for r in got])),
                    'line_width': float(np.median([r[2]['width'] for r in got])),
                    'ellipse': [float(v) for v in np.median(es, axis=0)]}
        self.ellipse = tuple(self.ref['ellipse'])
        self.last = 0.0

    def calibration(self) -> dict:
        if self.ref is None:
            raise TrackError('line mode: not calibrated')
        return {'line': dict(self.ref), 'flip': self.sign < 0,
                'cap_distance': None if self.cap_distance is None else float(self.cap_distance)}

    def load_calibration(self, d: dict) -> None:
        try:
            ref = d['line']
            self.ref = {k: (float(ref[k]) if k != 'ellipse' else [float(v) for v in ref[k]])
                        for k in ('zero_angle', 'rim_size', 'rim_ratio', 'line_mass', 'line_width', 'ellipse')}
        except (KeyError, TypeError, ValueError):
            raise TrackError('line calibration: needs line: {zero_angle, rim_size, rim_ratio, line_mass, '
                             'line_width, ellipse}') from None
        if len(self.ref['ellipse']) != 5:
            raise TrackError('line calibration: ellipse needs 5 values')
        self.ellipse = tuple(self.ref['ellipse'])
        self.last = 0.0

    def measure(self, gray) -> Measurement:
        if self.ref is None:
            raise TrackError('line mode: calibrate first (frames at rest)')
        raw, reason, frac = self._raw(gray)
        if raw is None:
            return invalid(reason, frac)
        e, frac, ln = raw
        ref = self.ref
        size = math.sqrt(e[2] * e[3]) / ref['rim_size']
        ratio = (min(e[2], e[3]) / max(e[2], e[3])) / ref['rim_ratio']
        mass = ln['mass'] / ref['line_mass'] / size ** 2
        width = ln['width'] / ref['line_width']
        q = min(frac,
                1.0 - min(1.0, ln['off'] / (2 * self.max_off_line)),
                1.0 - min(1.0, abs(mass - 1) / (2 * self.mass_tolerance)),
                1.0 - min(1.0, abs(width - 1) / (2 * self.mass_tolerance)),
                1.0 - min(1.0, abs(ratio - 1) / (2 * self.shape_tolerance)),
                1.0 - ln['gaps'])
        checks = (('off_line_dark', ln['off'] > self.max_off_line),
                  ('line_gaps', ln['gaps'] > 0.1),
                  ('line_mass', abs(mass - 1) > self.mass_tolerance or abs(width - 1) > self.mass_tolerance),
                  ('rim_size', abs(size - 1) > self.size_tolerance),
                  ('rim_shape', abs(ratio - 1) > self.shape_tolerance))
        for name, failed in checks:
            if failed:
                return invalid(name, q)
        rel = ln['theta'] - ref['zero_angle']
        rel = self.last + math.remainder(rel - self.last, math.pi)     # the branch nearest the last
        if abs(rel - self.last) > self.max_step:
            return invalid('step', q)
        self.last = rel
        self.ellipse = e
        ext = math.nan
        var_ext = math.nan
        if self.cap_distance is not None:
            ext = self.cap_distance * (1.0 - 1.0 / size)
            var_ext = (self.cap_distance * 0.2 / (ref['rim_size'] * math.sqrt(N_RIM * frac))) ** 2
        # image y points down: counter-clockwise on screen is −θ
        return Measurement(True, float(max(q, 1e-3)), -self.sign * rel, ext, '',
                           ln['var'] + SIGMA_FLOOR ** 2, var_ext)
