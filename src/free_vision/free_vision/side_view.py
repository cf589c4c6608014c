"""Extension from a side view: a marker dot on the end cap against two reference marks.

Plain Python (numpy / OpenCV), no rclpy; mode ``side`` of :mod:`free_vision.track_modes`.
The thesis measured the elongation from images of a marker on the end cap against a scale
(Sec. 4.6).  The scale here is two reference marks a known distance apart (two dots or two
ticks of a ruler beside the FREE, parallel to its axis, fixed to the frame): they give the
image scale (m per px) and the axis direction in every frame, so a camera that is moved or
zoomed between videos needs no new calibration.  Per frame:

1. **Dark blobs.**  Darkness against the local background (a morphological closing larger
   than the dots, so uneven light cancels): D = 1 − I/closing; components with D > 0.3,
   each located by its darkness-weighted centroid (sub-pixel).
2. **Identification.**  On the rest frames: of the three most prominent blobs, the two
   reference marks are the pair most parallel to the image's vertical (or ``axis``), the
   marker is the third.  Later frames: each is the blob nearest its last position, within a
   gate.
3. **Extension.**  s = ((m − A) − (m₀ − A₀))·u × (L / |B − A|): the marker's displacement
   relative to mark A since rest, along the unit vector u from A to B, scaled by the known
   distance L between the marks (``scale='calibration'``: the rest frames' scale instead).
   +s points from the upper mark to the lower one (a hanging FREE extends downward);
   ``s_up`` reverses it.
4. **Checks.**  All three blobs found, each of the area and darkness of its rest frames
   (a hand over a dot merges with it or hides it; the marker's extent along the axis, since
   it foreshortens across it as the cap turns), the marks' distance unchanged; a frame
   that fails one is not valid, with the reason.
"""
from __future__ import annotations

import math

import numpy as np

from free_vision.track_modes import Measurement, TrackError, invalid

try:
    import cv2
except ImportError:   # pragma: no cover
    cv2 = None

NAMES = ('mark_a', 'mark_b', 'marker')


class SideTracker:
    mode = 'side'

    def __init__(self, ref_distance: float | None = None, s_up: bool = False, axis=(0.0, 1.0),
                 scale: str = 'marks', blob_max_px: int = 0, area_tolerance: float = 0.35,
                 distance_tolerance: float = 0.02, gate: float = 0.2, marker_xy=None):
        if cv2 is None:
            raise TrackError('the side tracker needs OpenCV')
        if ref_distance is not None and not (ref_distance > 0 and math.isfinite(ref_distance)):
            raise TrackError(f'side mode: ref_distance must be > 0 m, got {ref_distance!r}')
        if scale not in ('marks', 'calibration'):
            raise TrackError(f"side mode: scale must be 'marks' or 'calibration', got {scale!r}")
        self.ref_distance = ref_distance
        self.sign = -1.0 if s_up else 1.0
        self.axis = np.asarray(axis, float) / np.linalg.norm(axis)
        self.scale = scale
        self.blob_max_px = int(blob_max_px)
        self.area_tolerance = area_tolerance
        self.distance_tolerance = distance_tolerance
        self.gate = gate
        self.marker_xy = None if marker_xy is None else np.asarray(marker_xy, float)
        self.ref = None
        self.pos = None

    def _blobs(self, gray):
        g = gray if gray.dtype == np.uint8 else np.clip(gray, 0, 255).astype(np.uint8)
        k = self.blob_max_px or max(15, min(g.shape) // 10)
        k |= 1
        gf = cv2.GaussianBlur(g.astype(np.float32), (0, 0), 0.8)
        close = cv2.morphologyEx(g, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_RECT, (k, k)))
        close = cv2.blur(close, (5, 5)).astype(np.float32)
        d = np.clip(1.0 - gf / np.maximum(close, 1.0), 0.0, 1.0)
        mask = (d > 0.3).astype(np.uint8)
        n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
        out = []
        for i in range(1, n):
            x, y, w, h, area = stats[i]
            if area < 6 or w >= k or h >= k:
                continue
            x0, y0 = max(0, x - 2), max(0, y - 2)
            x1, y1 = min(g.shape[1], x + w + 2), min(g.shape[0], y + h + 2)
            sub = d[y0:y1, x0:x1].astype(np.float64)
            wgt = np.where(sub > 0.1, sub - 0.1, 0.0)
            # only this component (and its soft edge): not a neighbour inside the box
            own = cv2.dilate((lab[y0:y1, x0:x1] == i).astype(np.uint8), np.ones((5, 5), np.uint8)) > 0
            wgt = np.where(own, wgt, 0.0)
            sw = wgt.sum()
            if sw <= 0:
                continue
            yy, xx = np.mgrid[y0:y1, x0:x1]
            cx, cy = (wgt * xx).sum() / sw, (wgt * yy).sum() / sw
            dx, dy = xx - cx, yy - cy
            cov = np.array([[(wgt * dx * dx).sum(), (wgt * dx * dy).sum()],
                            [(wgt * dx * dy).sum(), (wgt * dy * dy).sum()]]) / sw
            out.append({'xy': np.array([cx, cy]), 'area': float(area), 'mass': float(sw), 'cov': cov})
        return out

    def calibrate(self, frames) -> None:
        """Marks, marker and scale from frames at rest (needs ``ref_distance``)."""
        if self.ref_distance is None:
            raise TrackError('side mode: the reference marks\' distance is needed (ref_distance, m)')
        found = []
        for f in frames:
            b = sorted(self._blobs(f), key=lambda x: -x['mass'])[:6]
            if len(b) >= 3:
                found.append(b)
        if len(found) < max(1, len(frames) / 2):
            raise TrackError(f'side mode: three dark marks found in {len(found)} of {len(frames)} rest frame(s) '
                             '(a marker dot on the cap and two reference marks)')
        first = found[0]
        if self.marker_xy is not None:
            im = int(np.argmin([np.linalg.norm(b['xy'] - self.marker_xy) for b in first]))
            rest = [b for i, b in enumerate(first) if i != im][:2]
            marker = first[im]
            pair = rest
        else:
            top = first[:3]
            best = None
            for i in range(3):
                for j in range(i + 1, 3):
                    v = top[j]['xy'] - top[i]['xy']
                    par = abs(float(np.dot(v, self.axis))) / max(np.linalg.norm(v), 1e-9)
                    if best is None or par > best[0]:
                        best = (par, i, j)
            _, i, j = best
            pair = [top[i], top[j]]
            marker = top[3 - i - j]
        a, b = sorted(pair, key=lambda x: float(np.dot(x['xy'], self.axis)))
        self.pos = {'mark_a': a['xy'], 'mark_b': b['xy'], 'marker': marker['xy']}
        per = {n: [] for n in NAMES}
        for blobs in found:
            got = self._match(blobs, self.pos, gate_px=0.25 * np.linalg.norm(b['xy'] - a['xy']))
            if got is None:
                continue
            for n in NAMES:
                per[n].append(got[n])
        if len(per['marker']) < max(1, len(frames) / 2):
            raise TrackError('side mode: the marks move between the rest frames (is the FREE at rest?)')
        ref = {}
        for n in NAMES:
            ref[n] = {'xy': [float(v) for v in np.median([x['xy'] for x in per[n]], axis=0)],
                      'area': float(np.median([x['area'] for x in per[n]])),
                      'mass': float(np.median([x['mass'] for x in per[n]]))}
        ab = np.subtract(ref['mark_b']['xy'], ref['mark_a']['xy'])
        dist = float(np.linalg.norm(ab))
        along, across = self._spread(per['marker'], ab / dist)
        ref['marker'].update({'along': along, 'across': across})
        ref['mark_distance_px'] = dist
        ref['m_per_px'] = self.ref_distance / dist
        self.ref = ref
        self.pos = {n: np.array(ref[n]['xy']) for n in NAMES}

    def calibration(self) -> dict:
        if self.ref is None:
            raise TrackError('side mode: not calibrated')
        return {'side': self.ref, 'ref_distance': float(self.ref_distance), 's_up': self.sign < 0,
                'scale': self.scale}

    def load_calibration(self, d: dict) -> None:
        try:
            ref = d['side']
            self.ref = {n: {'xy': [float(v) for v in ref[n]['xy']], 'area': float(ref[n]['area']),
                            'mass': float(ref[n]['mass'])} for n in NAMES}
            self.ref['marker'].update({'along': float(ref['marker']['along']),
                                       'across': float(ref['marker']['across'])})
            self.ref['mark_distance_px'] = float(ref['mark_distance_px'])
            self.ref['m_per_px'] = float(ref['m_per_px'])
            if self.ref_distance is None:
                self.ref_distance = float(d['ref_distance'])
        except (KeyError, TypeError, ValueError):
            raise TrackError('side calibration: needs side: {mark_a, mark_b, marker: {xy, area, mass}, '
                             'mark_distance_px, m_per_px} and ref_distance') from None
        self.pos = {n: np.array(self.ref[n]['xy']) for n in NAMES}

    @staticmethod
    def _spread(blobs, u):
        """Median rms extent (px) of blobs along u and across it."""
        v = np.array([-u[1], u[0]])
        along = np.median([math.sqrt(max(u @ b['cov'] @ u, 0.0)) for b in blobs])
        across = np.median([math.sqrt(max(v @ b['cov'] @ v, 0.0)) for b in blobs])
        return float(along), float(across)

    @staticmethod
    def _match(blobs, pos, gate_px):
        got = {}
        for n in NAMES:
            near = [b for b in blobs if np.linalg.norm(b['xy'] - pos[n]) < gate_px]
            if len(near) != 1:
                return None
            got[n] = near[0]
        return got

    def measure(self, gray) -> Measurement:
        if self.ref is None:
            raise TrackError('side mode: calibrate first (frames at rest)')
        ref = self.ref
        blobs = self._blobs(gray)
        gate = self.gate * ref['mark_distance_px']
        got = {}
        for n in NAMES:
            g = 0.05 * ref['mark_distance_px'] if n != 'marker' else gate
            near = [b for b in blobs if np.linalg.norm(b['xy'] - self.pos[n]) < g]
            if not near:
                return invalid(f'{n}_not_found')
            if len(near) > 1:
                return invalid(f'{n}_ambiguous')
            got[n] = near[0]
        a, b, m = (got[n]['xy'] for n in NAMES)
        ab = b - a
        dist = float(np.linalg.norm(ab))
        u = ab / dist
        q = 1.0
        for n in NAMES:
            if n == 'marker':
                # the marker on the turning cap foreshortens across the axis, never along it;
                # a hand touching it makes it longer or wider
                along, across = self._spread([got[n]], u)
                dev = max(abs(along / ref[n]['along'] - 1), across / ref[n]['across'] - 1)
            else:
                dev = max(abs(got[n]['area'] / ref[n]['area'] - 1), abs(got[n]['mass'] / ref[n]['mass'] - 1))
            q = min(q, 1.0 - min(1.0, dev / (2 * self.area_tolerance)))
            if dev > self.area_tolerance:
                return invalid(f'{n}_shape', q)
        dd = abs(dist / ref['mark_distance_px'] - 1)
        q = min(q, 1.0 - min(1.0, dd / (2 * self.distance_tolerance)))
        if dd > self.distance_tolerance:
            return invalid('mark_distance', q)
        m_per_px = self.ref_distance / dist if self.scale == 'marks' else ref['m_per_px']
        rest = np.subtract(ref['marker']['xy'], ref['mark_a']['xy'])
        ext = self.sign * float(np.dot((m - a) - rest, u)) * m_per_px
        self.pos = {'mark_a': a, 'mark_b': b, 'marker': m}
        var = (0.05 * m_per_px) ** 2           # ~0.05 px centroid precision
        return Measurement(True, float(max(q, 1e-3)), math.nan, ext, '', math.nan, var)
