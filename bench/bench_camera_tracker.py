#!/usr/bin/env python3
"""Camera tracker accuracy and speed on rendered frames of known truth.

Frames of the simulated camera (stand-in; 640x480, tilted 4°, lens distortion) at random
states over the Fig. 6.16 range: φ uniform in 0-80°, s the model's static extension for
that φ (thesis_sec6_2_40deg) ± 0.2 mm, φ̇ up to 2 rad/s (motion blur), defocus blur,
sensor noise, lighting drift + gradient, and occlusions (a dark bar) in 5 % of frames.
Two calibrations: the renderer's exact one, and one obtained *from images only* with the
calibration procedure (checkerboard views → calibrateCamera, board on the cap → solvePnP,
rest frames → ring scale + zero).  Figures: RMS / max error of rotation and extension
over the tracked frames, detection rate, occluded frames rejected vs accepted.

Tilt: the same frames (no occlusion) from cameras tilted 3°, 4° and 5° (the mount's
tolerance) through the calibration from images (cap-plane pose from the board on the cap)
and through one that ignores the tilt (camera assumed square to the cap): rotation RMS / max
of each — what the plane pose removes, measured, not the α²/4 estimate.

Speed: ``CapTracker.track`` on one core (``cv2.setNumThreads(1)``), 640x480 mono8,
frames per second of process CPU time and of wall time (the wall figure drops with the
machine's load; the CPU figure much less).

    python bench/bench_camera_tracker.py [--frames 400] [--speed-frames 300] [--tilt-frames 120]
Targets: rotation ≤ 0.2° RMS, extension ≤ 0.05 mm RMS, ≥ 60 frames/s.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
for pkg in ('free_common', 'free_sim', 'free_vision'):
    sys.path.insert(0, str(ROOT / 'src' / pkg))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import figure  # noqa: E402
from free_vision.calibration import (  # noqa: E402
    Calibration,
    CapGeometry,
    calibrate_intrinsics,
    calibration_from_dict,
    plane_pose_from_board,
)
from free_vision.cap_calibration import calibrate_cap
from free_vision.tracker import CapTracker  # noqa: E402
from machine import machine_line  # noqa: E402

from free_sim.camera_render import CapRenderer, SimCamera, render_checkerboard, true_calibration  # noqa: E402
from free_sim.model import load_parameter_set, static_equilibrium  # noqa: E402

DEG = math.pi / 180


def extension_of_rotation():
    """s(φ) of the static model (thesis_sec6_2_40deg), by a pressure sweep."""
    p = load_parameter_set('thesis_sec6_2_40deg')
    table, x0 = [], None
    for pa in np.linspace(0.0, 34e3, 60):
        s, phi = static_equilibrium(p, pa, x0)
        x0 = (s, phi)
        table.append((phi, s))
    phis, ss = np.array(table).T
    return lambda phi: float(np.interp(phi, phis, ss))


def procedure_calibration(cam: SimCamera, seed=3) -> Calibration:
    R, t, _ = cam.pose()
    board, sq = (9, 6), 0.004
    centre = np.array([5 * sq, 3.5 * sq, 0.0])
    rng = np.random.default_rng(seed)
    views = []
    for i in range(12):
        ax = rng.normal(size=3)
        rb = cv2.Rodrigues(ax / np.linalg.norm(ax) * rng.uniform(10, 35) * DEG)[0]
        tb = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.11, 0.16)])
        views.append(render_checkerboard(cam, cv2.Rodrigues(rb)[0], tb - rb @ centre, board, sq, seed=i))
    k, dist, rms, _ = calibrate_intrinsics(views, board, sq)
    plane = render_checkerboard(cam, cv2.Rodrigues(R)[0], t - R @ centre, board, sq, seed=99)
    rvec, tvec = plane_pose_from_board(plane, k, dist, board, sq)
    cal = Calibration(image_size=(cam.width, cam.height), camera_matrix=k, dist_coeffs=dist, plane_rvec=rvec,
                      plane_tvec=tvec, cap=CapGeometry(), source=f'procedure (reprojection {rms:.3f} px)')
    rest = CapRenderer(cam.replace(occlusion_probability=0.0), seed=seed + 1)
    return calibrate_cap(cal, [rest.render(0.0, 0.0, t=i / 30, index=i)[0] for i in range(5)])


def accuracy(cam, cal, n, seed, s_of_phi):
    r = CapRenderer(cam, seed=seed)
    tr = CapTracker(cal)
    rng = np.random.default_rng(seed)
    er, es = [], []
    occ_rejected = occ_accepted = clean_missed = 0
    for i in range(n):
        phi = rng.uniform(0, 80) * DEG
        s = s_of_phi(phi) + rng.uniform(-0.2e-3, 0.2e-3)
        img, info = r.render(phi, s, t=i / 30, index=i, phi_dot=rng.uniform(-2, 2))
        res = tr.track(img)
        if info['occluded']:
            occ_rejected += not res.found
            occ_accepted += res.found
        elif not res.found:
            clean_missed += 1
        if res.found:
            er.append(res.rotation - phi)
            es.append(res.extension - s)
    er, es = np.degrees(er), np.array(es) * 1e3
    if not len(er):
        er = es = np.array([math.nan])
    return {'tracked': len(er), 'frames': n, 'rot_rms': math.sqrt(np.mean(er ** 2)), 'rot_max': np.abs(er).max(),
            'ext_rms': math.sqrt(np.mean(es ** 2)), 'ext_max': np.abs(es).max(), 'occ_rejected': occ_rejected,
            'occ_accepted': occ_accepted, 'clean_missed': clean_missed, 'counts': tr.counts.as_dict()}


def tilt_figures(n, seed, s_of_phi) -> bool:
    """Rotation error with the plane pose vs a calibration that ignores the tilt, 3-5°."""
    ok = True
    for tilt in (3.0, 4.0, 5.0):
        cam = SimCamera(tilt=tilt * DEG, blur_sigma=1.2, noise_sigma=3.0, light_gain_amplitude=0.25,
                        light_gradient=0.2, occlusion_probability=0.0)
        naive = calibration_from_dict(true_calibration(cam.replace(tilt=0.0, roll=cam.roll)))
        m = accuracy(cam, procedure_calibration(cam), n, seed, s_of_phi)
        u = accuracy(cam, naive, n, seed, s_of_phi)
        ok &= m['rot_rms'] <= 0.2 and m['ext_rms'] <= 0.05
        print(f'tilt {tilt:g}°: calibrated from images (plane pose): rotation RMS {m["rot_rms"]:.4f}° '
              f'(max {m["rot_max"]:.4f}°), extension RMS {m["ext_rms"]:.4f} mm, tracked {m["tracked"]}/{n}; '
              f'tilt ignored: rotation RMS {u["rot_rms"]:.4f}° (max {u["rot_max"]:.4f}°), extension RMS '
              f'{u["ext_rms"]:.4f} mm, tracked {u["tracked"]}/{n}')
        lab = f'camera tracker, camera tilted {tilt:g}°, {n} frames'
        figure(f'camera.tilt{tilt:g}.plane.rot_rms', f'{lab}, calibrated from images (cap-plane pose): rotation RMS',
               m['rot_rms'], '°', digits=4, target=('<=', 0.2))
        figure(f'camera.tilt{tilt:g}.ignored.rot_rms', f'{lab}, tilt ignored: rotation RMS', u['rot_rms'], '°',
               digits=4)
    return ok


def speed(cam, cal, n):
    cv2.setNumThreads(1)
    r = CapRenderer(cam.replace(occlusion_probability=0.0), seed=9)
    frames = [r.render(phi * DEG, 0.0, index=i)[0] for i, phi in enumerate(np.linspace(0, 80, 30))]
    tr = CapTracker(cal)
    for f in frames[:5]:
        tr.track(f)
    c0, w0 = time.process_time(), time.perf_counter()
    per = []
    for i in range(n):
        t = time.perf_counter()
        tr.track(frames[i % len(frames)])
        per.append(time.perf_counter() - t)
    cpu, wall = time.process_time() - c0, time.perf_counter() - w0
    per.sort()
    return n / cpu, n / wall, per[len(per) // 2] * 1e3, per[int(0.99 * (len(per) - 1))] * 1e3


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--frames', type=int, default=400)
    ap.add_argument('--speed-frames', type=int, default=300)
    ap.add_argument('--seed', type=int, default=1)
    ap.add_argument('--tilt-frames', type=int, default=120, help='frames per tilt (3°, 4°, 5°)')
    a = ap.parse_args(argv)
    print(machine_line())
    cam = SimCamera(tilt=4 * DEG, blur_sigma=1.2, noise_sigma=3.0, light_gain_amplitude=0.25,
                    light_gradient=0.2, occlusion_probability=0.05)
    print(f'camera (stand-in): {cam.width}x{cam.height}, f {cam.focal_px:g} px, tilt {math.degrees(cam.tilt):g}°, '
          f'blur σ {cam.blur_sigma:g} px + motion blur, noise σ {cam.noise_sigma:g}, '
          f'light ±{cam.light_gain_amplitude:g} + gradient {cam.light_gradient:g}, '
          f'occlusion {cam.occlusion_probability:g}')
    s_of_phi = extension_of_rotation()
    print(f'range: φ 0-80°, s = s_static(φ) ± 0.2 mm (s_static(80°) = {s_of_phi(80 * DEG) * 1e3:.3f} mm)')
    ok = True
    for name, cal in (('exact calibration', calibration_from_dict(true_calibration(cam))),
                      ('calibrated from images', procedure_calibration(cam))):
        m = accuracy(cam, cal, a.frames, a.seed, s_of_phi)
        ok &= m['rot_rms'] <= 0.2 and m['ext_rms'] <= 0.05
        print(f'{name:24s}: rotation RMS {m["rot_rms"]:.4f}° (max {m["rot_max"]:.4f}°), extension RMS '
              f'{m["ext_rms"]:.4f} mm (max {m["ext_max"]:.4f} mm); tracked {m["tracked"]}/{m["frames"]}; '
              f'occluded frames rejected {m["occ_rejected"]}, accepted {m["occ_accepted"]}; clean frames missed '
              f'{m["clean_missed"]}; not found {m["counts"]}')
        k = 'exact' if name.startswith('exact') else 'images'
        lab = f'camera tracker, {a.frames} rendered frames over 0-80°, {name}'
        figure(f'camera.{k}.rot_rms', f'{lab}: rotation RMS', m['rot_rms'], '°', digits=4, target=('<=', 0.2))
        figure(f'camera.{k}.ext_rms', f'{lab}: extension RMS', m['ext_rms'], 'mm', digits=4, target=('<=', 0.05))
        figure(f'camera.{k}.clean_missed', f'{lab}: clean frames not tracked', m['clean_missed'], '', digits=0)
    ok &= tilt_figures(a.tilt_frames, a.seed + 1, s_of_phi)
    fps_cpu, fps_wall, med, p99 = speed(cam, calibration_from_dict(true_calibration(cam)), a.speed_frames)
    print(f'tracker speed, 640x480, one core: {fps_cpu:.0f} frames/s of CPU time, {fps_wall:.0f} frames/s wall '
          f'(median {med:.2f} ms, p99 {p99:.2f} ms per frame)')
    ok &= fps_cpu >= 60
    figure('camera.fps_cpu', 'camera tracker speed, 640x480 on one core: frames per second of CPU time', fps_cpu,
           'frames/s', digits=0, target=('>=', 60))
    figure('camera.fps_wall', 'camera tracker speed, 640x480 on one core: frames per second of wall time', fps_wall,
           'frames/s', digits=0)
    print(machine_line())
    print('targets (≤ 0.2° RMS, ≤ 0.05 mm RMS, ≥ 60 frames/s): ' + ('met' if ok else 'NOT met'))
    return 0 if ok else 1


if __name__ == '__main__':
    raise SystemExit(main())
