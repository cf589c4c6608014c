"""End-cap tracker and calibration on rendered frames of known truth (pure Python, no ROS)."""
import math

import cv2
import numpy as np
import pytest
from free_vision.calibration import (
    Calibration,
    CalibrationError,
    CapGeometry,
    calibrate_intrinsics,
    calibration_from_dict,
    load_calibration,
    plane_pose_from_board,
    save_calibration,
)
from free_vision.cap_calibration import calibrate_cap
from free_vision.tracker import CapTracker

from free_sim.camera_render import CapRenderer, SimCamera, render_checkerboard, true_calibration

DEG = math.pi / 180


def _errors(cam, cal, n=24, seed=0, s_range=(-1e-3, 0.5e-3), require_found=True, **render):
    r = CapRenderer(cam, seed=seed)
    tr = CapTracker(cal)
    rng = np.random.default_rng(seed)
    er, es = [], []
    for i in range(n):
        phi, s = rng.uniform(0, 80) * DEG, rng.uniform(*s_range)
        res = tr.track(r.render(phi, s, t=i / 30, index=i, **render)[0])
        if not res.found:
            assert not require_found, res
            continue
        er.append(res.rotation - phi)
        es.append(res.extension - s)
    return np.degrees(er), np.array(es)


def _naive(cam):
    """The calibration of a camera assumed square to the cap (tilt ignored)."""
    return calibration_from_dict(true_calibration(cam.replace(tilt=0.0, roll=cam.roll)))


@pytest.mark.parametrize('tilt_deg', [5.0, 20.0])
def test_tilted_camera_measures_true_angles(tilt_deg):
    cam = SimCamera(tilt=tilt_deg * DEG, occlusion_probability=0.0)
    er, es = _errors(cam, calibration_from_dict(true_calibration(cam)))
    assert np.abs(er).max() < 0.1, er
    assert np.abs(es).max() < 0.05e-3, es
    # the same frames through a calibration that ignores the tilt: the apparent angle bends
    er_naive, _ = _errors(cam, _naive(cam), require_found=False)
    assert len(er_naive) >= 12
    assert np.abs(er_naive).max() > (0.1 if tilt_deg < 10 else 1.0), er_naive
    assert np.abs(er_naive).max() > 3 * np.abs(er).max()


def test_blur_noise_lighting_within_the_issue_targets():
    cam = SimCamera(blur_sigma=1.5, noise_sigma=4.0, light_gain_amplitude=0.3, occlusion_probability=0.0)
    er, es = _errors(cam, calibration_from_dict(true_calibration(cam)), n=30, seed=3, phi_dot=1.0)
    assert math.sqrt(np.mean(er ** 2)) < 0.2 and math.sqrt(np.mean(es ** 2)) < 0.05e-3


def test_angles_beyond_90_degrees_keep_their_direction():
    cam = SimCamera(occlusion_probability=0.0)
    r, tr = CapRenderer(cam), CapTracker(calibration_from_dict(true_calibration(cam)))
    for phi in (100 * DEG, 179 * DEG, -120 * DEG, -30 * DEG):
        res = tr.track(r.render(phi, 0.0)[0])
        assert res.found and abs(math.remainder(res.rotation - phi, 2 * math.pi)) < 0.1 * DEG


def test_marker_not_found_is_counted_and_never_a_zero():
    cam = SimCamera(occlusion_probability=1.0)
    r, tr = CapRenderer(cam, seed=2), CapTracker(calibration_from_dict(true_calibration(cam)))
    blank = np.full((cam.height, cam.width), 90, np.uint8)
    res = tr.track(blank)
    assert not res.found and res.reason == 'ring_not_found'
    assert math.isnan(res.rotation) and math.isnan(res.extension)
    occluded = [tr.track(r.render(0.5, 0.0, index=i)[0]) for i in range(12)]
    missed = [x for x in occluded if not x.found]
    assert len(missed) >= 10            # a bar over the cap: rejected, not mis-measured
    for x in occluded:
        if x.found:                     # the rare bar that misses the line: still accurate
            assert abs(x.rotation - 0.5) < 0.2 * DEG
    st = tr.stats()
    assert st['frames'] == 13 and st['not_found'] == 1 + len(missed)
    assert st['not_found_ring_not_found'] >= 1
    with pytest.raises(ValueError, match='calibration is for'):
        tr.track(np.zeros((100, 100), np.uint8))


def test_yaml_round_trip(tmp_path):
    cam = SimCamera(tilt=3 * DEG)
    cal = calibration_from_dict(true_calibration(cam))
    cal.cap.zero_angle = 0.01
    back = load_calibration(save_calibration(cal, tmp_path / 'sub' / 'camera.yaml'))
    np.testing.assert_allclose(back.camera_matrix, cal.camera_matrix)
    np.testing.assert_allclose(back.dist_coeffs, cal.dist_coeffs)
    np.testing.assert_allclose(back.plane_rvec, cal.plane_rvec)
    np.testing.assert_allclose(back.plane_tvec, cal.plane_tvec)
    assert back.cap == cal.cap and back.image_size == (640, 480)
    assert back.tilt == pytest.approx(3 * DEG, abs=1e-9)
    assert back.cap_height == pytest.approx(cam.distance * math.cos(cam.tilt), rel=1e-9)   # along the axis


@pytest.mark.parametrize('text, why', [
    ('version: 1\nimage_width: [', 'not valid YAML'),
    ('- a list', 'expected a mapping'),
    ('version: 2', 'version must be 1'),
    (None, "missing key 'camera_matrix'"),
    ('dist_coeffs', 'dist_coeffs needs'),
    ('ring_radius_rest', 'within 30 %'),
])
def test_bad_yaml_says_what_is_wrong(tmp_path, text, why):
    import yaml
    good = true_calibration(SimCamera())
    if text is None:
        del good['camera_matrix']
        text = yaml.safe_dump(good)
    elif text == 'dist_coeffs':
        good['dist_coeffs'] = [0.1, 0.2, 0.3]
        text = yaml.safe_dump(good)
    elif text == 'ring_radius_rest':
        good['cap']['ring_radius_rest'] = 16.0        # mm instead of m
        text = yaml.safe_dump(good)
    p = tmp_path / 'bad.yaml'
    p.write_text(text)
    with pytest.raises(CalibrationError, match=why):
        load_calibration(p)
    with pytest.raises(CalibrationError, match='cannot read'):
        load_calibration(tmp_path / 'missing.yaml')


def test_calibration_procedure_on_rendered_checkerboards(tmp_path):
    """calibrateCamera + solvePnP + cap step from images only, then tracking with the result."""
    cam = SimCamera(tilt=5 * DEG)
    R, t, _ = cam.pose()
    board, sq = (9, 6), 0.004
    centre = np.array([5 * sq, 3.5 * sq, 0.0])          # board centred on the cap
    rng = np.random.default_rng(3)
    views = []
    for i in range(10):
        ax = rng.normal(size=3)
        rb = cv2.Rodrigues(ax / np.linalg.norm(ax) * rng.uniform(10, 35) * DEG)[0]
        tb = np.array([rng.uniform(-0.03, 0.03), rng.uniform(-0.02, 0.02), rng.uniform(0.11, 0.16)])
        views.append(render_checkerboard(cam, cv2.Rodrigues(rb)[0], tb - rb @ centre, board, sq, seed=i))
    k, dist, rms, n = calibrate_intrinsics(views, board, sq)
    assert n == 10 and rms < 0.5
    assert k[0, 0] == pytest.approx(cam.focal_px, rel=0.01)
    plane = render_checkerboard(cam, cv2.Rodrigues(R)[0], t - R @ centre, board, sq, seed=99)
    rvec, tvec = plane_pose_from_board(plane, k, dist, board, sq)
    cal = Calibration(image_size=(cam.width, cam.height), camera_matrix=k, dist_coeffs=dist,
                      plane_rvec=rvec, plane_tvec=tvec, cap=CapGeometry())
    assert cal.tilt == pytest.approx(5 * DEG, abs=0.3 * DEG)
    r = CapRenderer(cam.replace(occlusion_probability=0.0), seed=5)
    calibrate_cap(cal, [r.render(0.0, 0.0, t=i / 30, index=i)[0] for i in range(4)])
    cal = load_calibration(save_calibration(cal, tmp_path / 'cal.yaml'))
    er, es = _errors(cam.replace(occlusion_probability=0.0), cal, n=20, seed=7)
    assert math.sqrt(np.mean(er ** 2)) < 0.1 and math.sqrt(np.mean(es ** 2)) < 0.05e-3
    with pytest.raises(CalibrationError, match='not found'):
        plane_pose_from_board(np.full_like(plane, 128), k, dist, board, sq)
    with pytest.raises(CalibrationError, match='at least 5'):
        calibrate_intrinsics(views[:2], board, sq)


def test_calibrate_cli_writes_yaml_and_fails_clearly(tmp_path, capsys):
    from free_vision.calibrate_cli import main

    from free_sim.camera_render import calibration_main
    out = tmp_path / 'sim.yaml'
    assert calibration_main(['-o', str(out)]) == 0
    cal = load_calibration(out)
    assert cal.tilt == pytest.approx(SimCamera().tilt, abs=1e-9)
    assert calibration_main(['-o', str(tmp_path / 'no' / 'such' / 'dir' / 'x.yaml')]) in (0, 2)
    assert main(['--views', str(tmp_path / 'none*.png'), '--plane', 'x.png', '--rest', 'y.png',
                 '-o', str(tmp_path / 'c.yaml')]) == 2
    assert 'no files match' in capsys.readouterr().err
    assert not (tmp_path / 'c.yaml').exists()


def test_camera_on_the_other_side_flips_both_signs():
    """s_axis_toward_camera=false: +s points away from the camera, φ is right-handed about −z."""
    cam = SimCamera(occlusion_probability=0.0)
    d = true_calibration(cam)
    img = CapRenderer(cam).render(0.4, -0.6e-3)[0]
    a = CapTracker(calibration_from_dict(d)).track(img)
    d['s_axis_toward_camera'] = False
    b = CapTracker(calibration_from_dict(d)).track(img)
    assert a.found and b.found
    assert b.rotation == pytest.approx(-a.rotation) and b.extension == pytest.approx(-a.extension)
    assert a.rotation == pytest.approx(0.4, abs=0.1 * DEG) and a.extension == pytest.approx(-0.6e-3, abs=0.05e-3)
