"""Rotation fusion (drift removal, latency by stamps, camera timeout) and the frame sources."""
import math

import cv2
import numpy as np
import pytest
from free_vision.fusion import FUSED, IMU_ONLY, WAITING, RotationFusion

from free_vision import capture

DEG = math.pi / 180
DRIFT = 1.0 * DEG / 60.0          # 1 °/min


def truth(t):
    return 0.6 * math.sin(0.4 * t) + 0.3


def _run(fusion, t_end, imu_rate=200.0, cam_rate=30.0, cam_latency=0.04, cam_until=None, cam_noise=0.0,
         seed=0, delay_delivery=True):
    """Feed an IMU drifting 1 °/min and a camera stamped at exposure, delivered ``cam_latency`` late."""
    rng = np.random.default_rng(seed)
    out, queue = [], []
    n_cam = 0
    for k in range(int(t_end * imu_rate)):
        t = k / imu_rate
        while t >= n_cam / cam_rate:
            tc = n_cam / cam_rate
            if cam_until is None or tc < cam_until:
                queue.append((tc + (cam_latency if delay_delivery else 0.0), tc,
                              truth(tc) + rng.normal(0, cam_noise)))
            n_cam += 1
        for item in [q for q in queue if q[0] <= t]:
            fusion.add_camera(item[1], item[2], max(cam_noise, 1e-3) ** 2)
            queue.remove(item)
        out.append((t, fusion.add_imu(t, truth(t) + 0.2 + DRIFT * t)))
    return out


def test_fusion_removes_drift_and_compensates_latency():
    f = RotationFusion()
    out = _run(f, 300.0, cam_noise=0.05 * DEG)
    err = [abs(s.rotation - truth(t)) for t, s in out if t > 5.0]
    assert max(err) < 0.1 * DEG          # vs 5° of IMU drift after 300 s
    assert out[-1][1].mode == FUSED
    assert f.x[1] == pytest.approx(DRIFT, rel=0.1)
    # the same camera delivered 40 ms late gives the same estimate: stamps, not arrival
    f2 = RotationFusion()
    out2 = _run(f2, 20.0, cam_noise=0.0, delay_delivery=False)
    f3 = RotationFusion()
    out3 = _run(f3, 20.0, cam_noise=0.0, delay_delivery=True)
    assert out3[-1][1].rotation == pytest.approx(out2[-1][1].rotation, abs=0.01 * DEG)
    assert out3[-1][1].rotation == pytest.approx(truth(out3[-1][0]), abs=0.01 * DEG)


def test_fusion_waits_zeroed_then_degrades_to_imu_only_on_camera_timeout():
    f = RotationFusion(camera_timeout=0.5)
    s0 = f.add_imu(0.0, 1.0)
    assert s0.mode == WAITING and s0.rotation == pytest.approx(0.0)      # zeroed IMU until the camera
    f2 = RotationFusion(camera_timeout=0.5)
    out = _run(f2, 60.0, cam_until=40.0)
    modes = {round(t, 3): s.mode for t, s in out}
    assert modes[39.9] == FUSED and modes[40.6] == IMU_ONLY and modes[59.995] == IMU_ONLY
    # IMU only: the output goes on following the IMU, offset still extrapolated with the drift rate
    late = [(t, s) for t, s in out if t > 41]
    assert max(abs(s.rotation - truth(t)) for t, s in late) < 0.05 * DEG
    assert late[-1][1].variance > out[int(39 * 200)][1].variance
    assert f2.status()['mode'] == IMU_ONLY


def test_fusion_rejects_outliers_and_bad_samples():
    f = RotationFusion()
    _run(f, 5.0)
    assert f.add_camera(4.9, truth(4.9) + 0.5, 1e-6) == 'outlier'
    assert f.add_camera(4.9, float('nan'), 1e-6) == 'invalid'
    assert f.add_camera(1.0, truth(1.0), 1e-6) == 'older_than_imu_history'
    assert f.add_camera(10.0, truth(10.0), 1e-6) == 'pending'
    assert f.counts['outlier'] == 1 and f.counts['invalid'] == 1


def _video(path, n=8, size=(64, 48)):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'FFV1'), 20.0, size, isColor=False)
    assert w.isOpened()
    for i in range(n):
        w.write(np.full((size[1], size[0]), 20 * i, np.uint8))
    w.release()


def test_video_file_source_reads_all_frames_then_end_of_file(tmp_path):
    _video(tmp_path / 'v.avi')
    src = capture.make_source('file', path=str(tmp_path / 'v.avi'))
    assert src.open() and src.fps == pytest.approx(20.0)
    frames = []
    while True:
        f, st = src.read()
        if st != capture.OK:
            break
        frames.append(int(f.mean()))
    assert st == capture.END and 'end of video file' in src.last_error
    assert frames == [20 * i for i in range(8)]
    missing = capture.make_source('file', path=str(tmp_path / 'nope.avi'))
    assert not missing.open() and 'does not exist' in missing.last_error


def test_folder_source_natural_order_and_unreadable_photo(tmp_path):
    for i in (1, 2, 10):
        cv2.imwrite(str(tmp_path / f'img{i}.png'), np.full((10, 12), i, np.uint8))
    (tmp_path / 'img3.png').write_bytes(b'not a png')
    src = capture.make_source('folder', path=str(tmp_path))
    assert src.open()
    got = []
    while True:
        f, st = src.read()
        if st == capture.END:
            break
        got.append(st if st != capture.OK else int(f[0, 0]))
    assert got == [1, 2, capture.UNREADABLE, 10]
    empty = tmp_path / 'empty'
    empty.mkdir()
    assert not capture.make_source('folder', path=str(empty)).open()


def test_missing_device_reports_instead_of_raising():
    src = capture.make_source('device', device='/dev/video-free-test-missing')
    assert not src.open() and 'does not exist' in src.last_error
    assert src.read() == (None, capture.DISCONNECTED)
    with pytest.raises(ValueError, match='needs the parameter'):
        capture.make_source('file')
