"""The cap part of a calibration, measured with the tracker itself on frames of the cap at rest
(0 psi): the cap centre (Hough transform, then refined), the marker ring's radius at rest
(the known-length reference) and the indicator's zero angle.  Step 3 of
:mod:`free_vision.calibration`; a module of its own because it needs :class:`CapTracker`,
which needs the calibration.  No rclpy."""
from __future__ import annotations

import math

import numpy as np

from free_vision.calibration import Calibration, CalibrationError, pixel_to_plane
from free_vision.tracker import CapTracker

try:
    import cv2
except ImportError:  # pragma: no cover - opencv-python-headless is a pinned dependency
    cv2 = None


def find_cap_center(cal: Calibration, image, guess=None) -> np.ndarray:
    """Coarse cap centre (plane frame, m): the circle of the marker ring's expected size
    (Hough transform) nearest to ``guess`` (default: the projection of the plane origin)."""
    g = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    f = 0.5 * (cal.camera_matrix[0, 0] + cal.camera_matrix[1, 1])
    r_exp = f * cal.cap.ring_radius / cal.plane_height
    circles = cv2.HoughCircles(cv2.GaussianBlur(g, (0, 0), 1.5), cv2.HOUGH_GRADIENT, dp=1, minDist=r_exp / 2,
                               param1=80, param2=30, minRadius=int(0.75 * r_exp), maxRadius=int(1.3 * r_exp) + 1)
    if circles is None:
        raise CalibrationError('marker ring not found in the rest image (no circle of the expected '
                               f'radius ≈ {r_exp:.0f} px)')
    guess = np.zeros(2) if guess is None else np.asarray(guess, float)
    centres = [pixel_to_plane(cal, c[:2]) for c in circles[0]]
    radii = circles[0][:, 2]
    # the ring and the cap's outer edge are both circles: prefer the one of the ring's size
    score = [np.linalg.norm(c - guess) / cal.cap.ring_radius + abs(r / r_exp - 1) * 5 for c, r in zip(centres, radii)]
    return centres[int(np.argmin(score))]


def calibrate_cap(cal: Calibration, rest_images, search: float = 0.06, center_guess=None) -> Calibration:
    """Fill ``cal.cap`` (centre, ring_radius_rest, zero_angle) from frames of the cap at rest.

    ``cal.cap`` must hold the printed geometry; the centre is found first with a Hough
    transform (the ring nearest ``center_guess``, default the plane origin), then refined;
    ``search`` is the relative search range of the ring radius.  Medians over the frames;
    raises :class:`CalibrationError` if the cap is not found in at least half of them."""
    if not rest_images:
        raise CalibrationError('no rest images')
    cal.cap.ring_radius_rest = cal.cap.ring_radius
    cal.cap.zero_angle = 0.0
    c = find_cap_center(cal, rest_images[0], center_guess)
    cal.cap.center = (float(c[0]), float(c[1]))
    centres, radii, angles = [], [], []
    for _ in range(2):   # second pass centred on the first estimate
        tr = CapTracker(cal, radius_search=search, check_mass=False)
        centres, radii, angles = [], [], []
        for im in rest_images:
            m = tr.measure_plane(im)
            if m is not None:
                centres.append(m['center']), radii.append(m['ring_radius']), angles.append(m['angle'])
        if len(radii) < max(1, len(rest_images) / 2):
            raise CalibrationError(f'cap not found in {len(rest_images) - len(radii)} of {len(rest_images)} '
                                   f'rest image(s) (reasons: {tr.counts.as_dict()})')
        c = np.median(np.array(centres), axis=0)
        cal.cap.center = (float(c[0]), float(c[1]))
    cal.cap.ring_radius_rest = float(np.median(radii))
    a = np.array(angles)
    cal.cap.zero_angle = float(math.atan2(np.median(np.sin(a)), np.median(np.cos(a))))
    return cal
