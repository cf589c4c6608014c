"""Simulated camera (stand-in) renderer: deterministic, geometry consistent with its calibration."""
import math

import numpy as np

from free_sim.camera_render import CapRenderer, SimCamera, true_calibration


def test_deterministic_per_seed_and_index():
    a = CapRenderer(SimCamera(), seed=4).render(0.3, 1e-4, t=0.5, index=7)[0]
    r = CapRenderer(SimCamera(), seed=4)
    r.render(1.0, 0.0, index=1)                          # history does not matter
    assert np.array_equal(r.render(0.3, 1e-4, t=0.5, index=7)[0], a)
    assert not np.array_equal(CapRenderer(SimCamera(), seed=5).render(0.3, 1e-4, t=0.5, index=7)[0], a)


def test_dot_is_drawn_where_the_calibration_projects_it():
    cam = SimCamera(noise_sigma=0.0, blur_sigma=0.0, light_gradient=0.0, light_gain_amplitude=0.0,
                    occlusion_probability=0.0)
    r = CapRenderer(cam)
    phi, s = 0.7, -0.5e-3
    img = r.render(phi, s)[0]
    import cv2
    cal = true_calibration(cam)
    p = cam.pattern
    pt = np.array([[p.dot_offset * math.cos(phi), p.dot_offset * math.sin(phi), s]])
    uv, _ = cv2.projectPoints(pt, np.array(cal['plane_rvec']), np.array(cal['plane_tvec']),
                              np.array(cal['camera_matrix']), np.array(cal['dist_coeffs']))
    u, v = np.round(uv.ravel()).astype(int)
    assert img[v, u] < 0.2 * 255                             # the dark dot
    far = r.project(phi, s, [[-p.dot_offset, 0.0]])[0]      # the other end: white face
    assert img[int(round(far[1])), int(round(far[0]))] > 0.7 * 255


def test_occlusion_rate_and_effects_change_the_image():
    r = CapRenderer(SimCamera(occlusion_probability=0.2), seed=1)
    occ = [r.render(0.2, 0.0, index=i)[1]['occluded'] for i in range(200)]
    assert 20 <= sum(occ) <= 60
    clean = r.render(0.2, 0.0, effects=False)[0]
    assert np.abs(r.render(0.2, 0.0, t=1.0, index=3)[0].astype(int) - clean).mean() > 1.0
