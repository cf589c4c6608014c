"""``camera_calibrate``: write the tracker's calibration YAML from images (no ROS needed).

    camera_calibrate --views 'calib/view*.png' --plane calib/plane.png --rest 'calib/rest*.png' \\
        --board 9x6 --square 0.004 --ring-radius 0.016 -o camera.yaml

1. ``--views``: ≥ 5 photos of the checkerboard in varied poses → intrinsics (calibrateCamera);
2. ``--plane``: one photo of the checkerboard lying flat on the end cap at rest → cap-plane
   pose (solvePnP), so a tilted camera still measures true angles;
3. ``--rest``: photos of the cap at rest (0 psi) → centre, the marker ring's apparent radius
   (its printed radius ``--ring-radius`` is the known-length reference: pixel → m scale),
   and the zero angle of the indicator.

``--intrinsics FILE`` reuses the lens part of an earlier calibration instead of ``--views``.
(The simulated camera's exact calibration: ``free_sim camera_sim_calibration -o FILE``.)
Exit code 2 with one line on stderr when a step fails (board not found, bad file, ...).
"""
from __future__ import annotations

import argparse
import glob
import math
import sys

from free_vision.calibration import (
    Calibration,
    CalibrationError,
    CapGeometry,
    calibrate_intrinsics,
    load_calibration,
    plane_pose_from_board,
    save_calibration,
)
from free_vision.cap_calibration import calibrate_cap


def _images(pattern: str):
    import cv2
    files = sorted(glob.glob(pattern))
    if not files:
        raise CalibrationError(f'no files match {pattern!r}')
    out = []
    for f in files:
        im = cv2.imread(f, cv2.IMREAD_GRAYSCALE)
        if im is None:
            raise CalibrationError(f'cannot read image {f}')
        out.append(im)
    return out


def _board(text: str):
    try:
        c, r = (int(v) for v in text.lower().split('x'))
    except ValueError:
        raise argparse.ArgumentTypeError(f'board must be COLSxROWS of inner corners, got {text!r}') from None
    return c, r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='camera_calibrate', description=__doc__.split('\n\n')[0])
    ap.add_argument('-o', '--output', required=True, help='calibration YAML to write')
    ap.add_argument('--views', help='glob of checkerboard views (intrinsics)')
    ap.add_argument('--intrinsics', help='reuse camera_matrix/dist_coeffs of this calibration YAML')
    ap.add_argument('--plane', help='checkerboard lying on the cap at rest (cap-plane pose)')
    ap.add_argument('--rest', help='glob of photos of the cap at rest (centre, scale, zero angle)')
    ap.add_argument('--board', type=_board, default=(9, 6), help='inner corners COLSxROWS (default 9x6)')
    ap.add_argument('--square', type=float, default=0.004, help='checkerboard square, m (default 0.004)')
    ap.add_argument('--ring-radius', type=float, default=CapGeometry.ring_radius,
                    help='printed radius of the marker ring, m')
    ap.add_argument('--s-away-from-camera', action='store_true',
                    help='+s (fixed end → cap) points away from the camera (camera above the cap)')
    a = ap.parse_args(argv)
    try:
        if not a.plane or not a.rest or not (a.views or a.intrinsics):
            ap.error('need --plane, --rest and one of --views / --intrinsics '
                     "(the simulated camera's calibration: free_sim camera_sim_calibration)")
        if a.intrinsics:
            prev = load_calibration(a.intrinsics)
            k, dist, rms, n = prev.camera_matrix, prev.dist_coeffs, math.nan, 0
            size = prev.image_size
        else:
            views = _images(a.views)
            k, dist, rms, n = calibrate_intrinsics(views, a.board, a.square)
            size = (views[0].shape[1], views[0].shape[0])
            print(f'intrinsics: {n} views, reprojection RMS {rms:.3f} px, f = {k[0, 0]:.1f} px')
        plane = _images(a.plane)[0]
        rvec, tvec = plane_pose_from_board(plane, k, dist, a.board, a.square)
        cal = Calibration(image_size=size, camera_matrix=k, dist_coeffs=dist, plane_rvec=rvec,
                          plane_tvec=tvec, s_axis_toward_camera=not a.s_away_from_camera,
                          cap=CapGeometry(ring_radius=a.ring_radius), source='camera_calibrate')
        print(f'cap plane: tilt {math.degrees(cal.tilt):.2f}°, distance {cal.plane_height * 1e3:.1f} mm')
        calibrate_cap(cal, _images(a.rest))
        print(f'cap: ring radius at rest {cal.cap.ring_radius_rest * 1e3:.3f} mm in the plane '
              f'(printed {cal.cap.ring_radius * 1e3:.3f} mm), cap distance {cal.cap_height * 1e3:.1f} mm, '
              f'{cal.meters_per_pixel * 1e3:.4f} mm/px, zero angle {math.degrees(cal.cap.zero_angle):.3f}°')
        path = save_calibration(cal, a.output)
        print(f'wrote {path}')
        return 0
    except CalibrationError as exc:
        print(f'camera_calibrate: {exc}', file=sys.stderr)
        return 2


if __name__ == '__main__':
    raise SystemExit(main())
