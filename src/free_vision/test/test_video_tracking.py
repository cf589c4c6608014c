"""Video tracking modes (line / side / aruco) on footage of the thesis's kind, rendered here.

The footage generators below are written for these tests only (OpenCV drawing on a flat
scene, a pinhole camera's homography, Gaussian blur, an illumination gradient, noise and a
"hand" polygon passing in front); they share nothing with the trackers nor with free_sim's
renderer.  30 fps, known rotation and extension per frame.
"""
import csv
import math
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest
from free_vision.track_modes import (
    TrackError,
    load_video_calibration,
    save_video_calibration,
)
from free_vision.trackers import make_tracker

DEG = math.pi / 180
FPS = 30.0
W, H = 480, 360
ROOT = Path(__file__).resolve().parents[3]
_yy, _xx = np.mgrid[0:H, 0:W]
LIGHT = ((0.7 + 0.5 * _xx / W) * (0.9 + 0.2 * _yy / H)).astype(np.float32)   # uneven light


# ----------------------------------------------------------------- independent footage
def camera_homography(f, tilt, distance, s, offset, mm_per_px, centre, roll=0.0):
    """Canvas px (a flat scene drawn at ``mm_per_px``, origin ``centre``) → image px of a pinhole
    camera (focal f px, principal point at the image centre) looking at the scene plane tilted
    by ``tilt`` about x and ``roll`` about the optical axis, the plane moved by ``s`` mm
    towards the camera along its normal."""
    k = np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])
    ca, sa = math.cos(tilt), math.sin(tilt)
    r = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    cr, sr = math.cos(roll), math.sin(roll)
    r = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1]]) @ r
    t = np.array([offset[0], offset[1], distance]) - s * r[:, 2]
    c = np.array([[mm_per_px, 0, -centre[0] * mm_per_px], [0, mm_per_px, -centre[1] * mm_per_px], [0, 0, 1]])
    return k @ np.column_stack([r[:, 0], r[:, 1], t]) @ c


def project(scene, hom, border, image_px_per_scene_px):
    """The scene seen through the homography, each pixel the mean over its area (rendered at
    twice the resolution after a Gaussian prefilter, then averaged 2x2), so that edges do not
    snap to the pixel grid."""
    sigma = 0.5 / (2 * image_px_per_scene_px)
    if sigma > 0.3:
        scene = cv2.GaussianBlur(scene, (0, 0), sigma)
    up = np.array([[2.0, 0, 0.5], [0, 2.0, 0.5], [0, 0, 1]]) @ hom
    big = cv2.warpPerspective(scene, up, (2 * W, 2 * H), flags=cv2.INTER_LINEAR, borderValue=border)
    return cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)


def finish(img, rng, hand=None, blur=1.2, noise=3.0, hand_level=120):
    """Uneven light (a gradient), a hand polygon in front, blur, sensor noise → uint8."""
    img = img * LIGHT
    if hand is not None:
        cv2.fillPoly(img, [np.round(np.asarray(hand) * 16).astype(np.int32)], hand_level, cv2.LINE_AA, 4)
    img = cv2.GaussianBlur(img.astype(np.float32), (0, 0), blur)
    return np.clip(img + rng.standard_normal(img.shape, np.float32) * noise, 0, 255).astype(np.uint8)


def hand_polygon(x, y, scale=1.0):
    """A palm with three fingers, centred at (x, y) px."""
    pts = [(-40, 60), (-45, -10), (-35, -70), (-22, -72), (-18, -20), (-8, -90), (6, -90), (8, -22),
           (18, -80), (32, -78), (30, -10), (55, -30), (62, -20), (40, 30), (35, 60)]
    return [(x + scale * px, y + scale * py) for px, py in pts]


def hand_path(i, first, last):
    """The hand sweeps across the image from left to right between frames first..last."""
    if not first <= i <= last:
        return None
    u = (i - first) / max(1, last - first)
    return hand_polygon(-60 + u * (W + 120), H / 2 + 20)


def line_cap_frame(phi, s, rng, hand=None, tilt=12 * DEG, line_width_mm=2.6):
    """A plain white round cap (r 15 mm) with a dark stripe across it, seen from below by a
    camera 120 mm away tilted 12°; the stripe at ``phi`` counter-clockwise as seen."""
    n, mm = 400, 0.1
    c = n / 2
    radius = 15.0 / mm
    scene = np.full((n, n), 70, np.float32)
    cap = np.full((n, n), 215, np.float32)
    d = np.array([math.cos(phi), -math.sin(phi)])
    p = np.array([-d[1], d[0]])
    half_len, half_w = 1.2 * radius, 0.5 * line_width_mm / mm
    poly = np.array([c + half_len * d + half_w * p, c + half_len * d - half_w * p,
                     c - half_len * d - half_w * p, c - half_len * d + half_w * p])
    cv2.fillPoly(cap, [np.round(poly * 16).astype(np.int32)], 40, cv2.LINE_AA, 4)
    disc = np.zeros((n, n), np.float32)
    cv2.circle(disc, (int(c * 16), int(c * 16)), int(radius * 16), 1.0, -1, cv2.LINE_AA, 4)
    scene = scene * (1 - disc) + cap * disc
    hom = camera_homography(450.0, tilt, 120.0, s * 1e3, (4.0, -3.0), mm, (c, c))
    img = project(scene, hom, 70, 450.0 / 120.0 * mm)
    return finish(img, rng, hand)


def line_footage(n=60, seed=0, hand=(30, 50), rest=8):
    """Rest frames, then φ rising 0 → 85° and s 0 → 1.5 mm (towards the camera), a hand across."""
    rng = np.random.default_rng(seed)
    frames, truth = [], []
    for i in range(n):
        u = max(0.0, (i - rest) / (n - rest - 1))
        phi = 85 * DEG * (0.5 - 0.5 * math.cos(math.pi * u))
        s = 1.5e-3 * u
        frames.append(line_cap_frame(phi, s, rng, hand_path(i, *hand) if hand else None))
        truth.append((i / FPS, phi, s))
    return frames, np.array(truth)


def side_frame(s, phi, rng, hand=None):
    """Side view: a FREE (grey tube) hanging from the top, its cap with a marker dot (which
    moves sideways and foreshortens as the cap turns), a ruler beside it with two reference
    dots 40 mm apart; a camera 250 mm away, slightly rolled and tilted."""
    n, mm = 500, 0.2
    scene = np.full((n, n), 190, np.float32)
    cx = 200.0
    cap_bottom = 350 + s * 1e3 / mm
    cap_top = cap_bottom - 60
    cv2.rectangle(scene, (int(cx - 35), 0), (int(cx + 35), int(cap_top)), 150, -1)        # the tube
    cv2.rectangle(scene, (int(cx - 45) * 16, int(cap_top * 16)), (int(cx + 45) * 16, int(cap_bottom * 16)),
                  225, -1, cv2.LINE_AA, 4)                                                  # the cap
    dot_r = 3.0 / mm
    dx = 40 * math.sin(phi)
    axes = (max(1, int(dot_r * abs(math.cos(phi)) * 16)), int(dot_r * 16))
    cv2.ellipse(scene, (int((cx + dx) * 16), int((cap_top + 30) * 16)), axes, 0, 0, 360, 30, -1, cv2.LINE_AA, 4)
    rx = 360
    cv2.rectangle(scene, (rx - 30, 75), (rx + 30, 450), 235, -1)                            # the ruler
    for y in (150.0, 150.0 + 40.0 / mm):
        cv2.circle(scene, (rx * 16, int(y * 16)), int(dot_r * 16), 30, -1, cv2.LINE_AA, 4)
    hom = camera_homography(600.0, 4 * DEG, 250.0, 0.0, (-5.0, 0.0), mm, (280.0, 250.0), roll=2 * DEG)
    img = project(scene, hom, 190, 600.0 / 250.0 * mm)
    return finish(img, rng, hand)


def side_footage(n=60, seed=1, hand=(30, 42), rest=6):
    rng = np.random.default_rng(seed)
    frames, truth = [], []
    for i in range(n):
        u = max(0.0, (i - rest) / (n - rest - 1))
        s = 4.0e-3 * u + 0.3e-3 * math.sin(7 * u) * (u > 0)
        phi = 60 * DEG * u
        frames.append(side_frame(s, phi, rng, hand_path(i, *hand) if hand else None))
        truth.append((i / FPS, phi, s))
    return frames, np.array(truth)


def aruco_frame(phi, s, rng, marker_id=7, occlude=False):
    """An ArUco marker (DICT_4X4_50, 16 mm) on a white cap, camera 150 mm away tilted 15°."""
    n, mm = 600, 0.05
    side = int(16.0 / mm)
    marker = cv2.aruco.generateImageMarker(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50),
                                           marker_id, side).astype(np.float32)
    marker = 30 + marker * (190 / 255)              # black 30, white 220 (the cap's white)
    rot = cv2.getRotationMatrix2D((side / 2, side / 2), math.degrees(phi), 1.0)   # + = counter-clockwise
    rot[:, 2] += n / 2 - side / 2
    cap = cv2.warpAffine(marker, rot, (n, n), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=220)
    disc = np.zeros((n, n), np.float32)
    cv2.circle(disc, (n // 2 * 16, n // 2 * 16), 280 * 16, 1.0, -1, cv2.LINE_AA, 4)
    scene = 80 * (1 - disc) + cap * disc
    hom = camera_homography(500.0, 15 * DEG, 150.0, s * 1e3, (3.0, 2.0), mm, (n / 2, n / 2))
    img = project(scene, hom, 80, 500.0 / 150.0 * mm)
    hand = hand_polygon(W / 2 - 10, H / 2 + 10, 0.9) if occlude else None
    return finish(img, rng, hand, blur=1.0, noise=2.0)


# ----------------------------------------------------------------- helpers
def track(tracker, frames, rest):
    tracker.calibrate(frames[:rest])
    return [tracker.measure(f) for f in frames]


def rms(x):
    return float(np.sqrt(np.mean(np.square(x))))


def hand_over(i, hand, region):
    """Does the hand polygon of frame i overlap the region (x0, y0, x1, y1) of the image?"""
    poly = hand_path(i, *hand)
    if poly is None:
        return False
    xs, ys = zip(*poly)
    x0, y0, x1, y1 = region
    return max(xs) > x0 and min(xs) < x1 and max(ys) > y0 and min(ys) < y1


# ----------------------------------------------------------------- line mode
LINE_HAND = (30, 50)


@pytest.fixture(scope='module')
def line_video():
    return line_footage(hand=LINE_HAND)


def test_line_mode_measures_rotation_and_flags_the_hand(line_video):
    hand = LINE_HAND
    frames, truth = line_video
    res = track(make_tracker('line'), frames, rest=8)
    region = (160, 90, 350, 250)      # the cap's image (and a margin)
    covered = [i for i in range(len(frames)) if hand_over(i, hand, region)]
    clear = [i for i in range(len(frames)) if i not in covered]
    assert len(covered) >= 5
    err = np.degrees([res[i].rotation - truth[i, 1] for i in clear if res[i].valid])
    assert sum(res[i].valid for i in clear) >= 0.95 * len(clear)
    assert rms(err) <= 0.2, err
    for i in covered:                 # flagged, or (a hand beside the cap) still right
        r = res[i]
        if r.valid:
            assert abs(r.rotation - truth[i, 1]) < 0.5 * DEG, (i, r)
        else:
            assert math.isnan(r.rotation) and r.reason and 0 <= r.quality < 1
    assert sum(not res[i].valid for i in covered) >= len(covered) // 2
    assert all(math.isnan(r.extension) for r in res)        # no cap distance given: not measured


def test_line_mode_turns_past_90_degrees_and_honours_flip():
    rng = np.random.default_rng(4)
    phis = [0.0] * 3 + [x * DEG for x in range(0, 200, 25)]
    frames = [line_cap_frame(p, 0.0, rng) for p in phis]
    a = track(make_tracker('line'), frames, 3)
    b = track(make_tracker('line', flip=True), frames, 3)
    assert all(r.valid for r in a)
    for p, ra, rb in zip(phis, a, b):
        assert ra.rotation == pytest.approx(p, abs=0.3 * DEG)
        assert rb.rotation == pytest.approx(-ra.rotation, abs=1e-9)


def test_line_mode_refuses_footage_without_a_cap():
    rng = np.random.default_rng(5)
    blank = [finish(np.full((H, W), 90, np.float32), rng) for _ in range(3)]
    with pytest.raises(TrackError, match='rest frame'):
        make_tracker('line').calibrate(blank)


# ----------------------------------------------------------------- side mode
def test_side_mode_measures_extension_against_the_scale():
    hand = (30, 42)
    frames, truth = side_footage(hand=hand)
    res = track(make_tracker('side', ref_distance=0.040), frames, rest=6)
    covered = [i for i in range(len(frames))      # over the marker's or the marks' image
               if hand_over(i, hand, (170, 190, 220, 235)) or hand_over(i, hand, (250, 115, 285, 245))]
    clear = [i for i in range(len(frames)) if not hand_over(i, hand, (0, 0, W, H))]
    err = np.array([res[i].extension - truth[i, 2] for i in clear if res[i].valid])
    assert sum(res[i].valid for i in clear) == len(clear)
    assert rms(err) <= 0.05e-3, err * 1e3
    assert len(covered) >= 3
    for i in covered:
        r = res[i]
        assert not r.valid or abs(r.extension - truth[i, 2]) < 0.1e-3, (i, r)
    assert sum(not res[i].valid for i in covered) >= 2
    # the same extension, the other way up
    up = track(make_tracker('side', ref_distance=0.040, s_up=True), frames[:12], rest=6)
    assert all(u.extension == pytest.approx(-r.extension, abs=1e-12) for u, r in zip(up, res[:12]) if u.valid)


def test_side_mode_needs_the_reference_distance():
    frames, _ = side_footage(n=3, hand=None)
    with pytest.raises(TrackError, match='distance'):
        make_tracker('side').calibrate(frames)
    with pytest.raises(TrackError, match='> 0'):
        make_tracker('side', ref_distance=-1.0)


# ----------------------------------------------------------------- aruco mode
def test_aruco_mode_rotation_and_extension_from_a_warped_marker():
    rng = np.random.default_rng(6)
    truth = [(0.0, 0.0)] * 4 + [(x * DEG, 0.8e-3 * x / 100) for x in np.linspace(5, 170, 22)]
    frames = [aruco_frame(p, s, rng) for p, s in truth]
    res = track(make_tracker('aruco', marker_size=0.016, focal_px=500.0), frames, rest=4)
    assert all(r.valid for r in res)
    er = np.degrees([r.rotation - p for r, (p, _) in zip(res, truth)])
    es = np.array([r.extension - s for r, (_, s) in zip(res, truth)])
    assert rms(er) <= 0.2, er
    assert rms(es) <= 0.15e-3, es * 1e3          # from the marker's scale: coarser than a side view
    hidden = make_tracker('aruco', marker_size=0.016)
    hidden.calibrate(frames[:4])
    r = hidden.measure(aruco_frame(0.5, 0.0, rng, occlude=True))
    assert not r.valid and r.reason == 'marker_not_found' and math.isnan(r.rotation)
    assert math.isnan(hidden.measure(frames[10]).extension)      # no focal length: not measured
    with pytest.raises(TrackError, match='id 3'):
        make_tracker('aruco', marker_size=0.016, marker_id=3).calibrate(frames[:2])
    with pytest.raises(TrackError, match='unknown dictionary'):
        make_tracker('aruco', dictionary='DICT_NOPE')


# ----------------------------------------------------------------- calibration from a video
def test_calibration_saved_from_one_video_tracks_another(tmp_path):
    frames, truth = side_footage(n=14, hand=None, rest=6)
    a = make_tracker('side', ref_distance=0.040)
    a.calibrate(frames[:6])
    p = save_video_calibration(a, tmp_path / 'side.yaml')
    d = load_video_calibration(p)
    b = make_tracker(d['mode'])
    b.load_calibration(d)
    res = [b.measure(f) for f in frames[6:]]
    assert all(r.valid for r in res)
    assert rms([r.extension - s for r, s in zip(res, truth[6:, 2])]) <= 0.05e-3
    (tmp_path / 'bad.yaml').write_text('version: 1\nmode: squares\n')
    with pytest.raises(TrackError, match='not a video-tracking calibration'):
        load_video_calibration(tmp_path / 'bad.yaml')
    with pytest.raises(TrackError, match='mode must be one of'):
        make_tracker('squares')


# ----------------------------------------------------------------- ./free track
def write_video(path, frames):
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'MJPG'), FPS, (W, H), isColor=False)
    assert vw.isOpened()
    for f in frames:
        vw.write(f)
    vw.release()


def test_free_track_writes_csv_and_bag(tmp_path, capsys, line_video):
    from free_analysis.bag.reader import read_bag
    from free_vision.track_cli import main
    keep = list(range(8)) + list(range(30, 48))       # the rest frames, then the hand's passage
    frames = [line_video[0][i] for i in keep]
    truth = line_video[1][keep]
    covered = {k for k, i in enumerate(keep) if hand_over(i, LINE_HAND, (160, 90, 350, 250))}
    n = len(keep)
    video = tmp_path / 'cap.avi'
    write_video(video, frames)
    out = tmp_path / 'out'
    assert main([str(video), '--mode', 'line', '--rest-frames', '8', '-o', str(out),
                 '--save-calibration', str(tmp_path / 'cal.yaml')]) == 0
    rows = list(csv.DictReader(open(out / 'track.csv')))
    assert len(rows) == n and list(rows[0])[:4] == ['t', 'rotation', 'extension', 'quality']
    err = []
    for i, row in enumerate(rows):
        assert float(row['t']) == pytest.approx(i / FPS, abs=1e-6)
        if row['valid'] == '1':
            err.append(float(row['rotation']) - truth[i, 1])
            assert abs(err[-1]) < 0.5 * DEG
        else:
            assert row['rotation'] == 'nan' and row['reason']
            assert i in covered
    assert len(err) >= n - len(covered) and rms(np.degrees(err)) <= 0.25
    assert len(err) < n                                           # the hand was flagged
    bag = read_bag(out / 'bag')
    rot = bag.topic('/free0/camera/rotation')
    q = bag.topic('/free0/camera/quality')
    assert len(rot) == len(err) and len(q) == n
    assert (tmp_path / 'cal.yaml').exists()
    capsys.readouterr()
    # a second (short) video through the saved calibration: its first frames need not be at rest
    write_video(tmp_path / 'more.avi', frames[8:12])
    assert main([str(tmp_path / 'more.avi'), '--calibration', str(tmp_path / 'cal.yaml'),
                 '-o', str(tmp_path / 'o2')]) == 0
    rows2 = list(csv.DictReader(open(tmp_path / 'o2' / 'track.csv')))
    assert [float(r['rotation']) for r in rows2] == pytest.approx(truth[8:12, 1], abs=0.5 * DEG)
    # bad input: one line, exit 2, no traceback
    assert main([str(tmp_path / 'missing.avi')]) == 2
    err_text = capsys.readouterr().err
    assert err_text.count('\n') == 1 and 'missing.avi' in err_text and 'Traceback' not in err_text
    (tmp_path / 'junk.avi').write_text('not a video')
    assert main([str(tmp_path / 'junk.avi'), '-o', str(tmp_path / 'o3')]) == 2
    err_text = capsys.readouterr().err
    assert err_text.count('\n') == 1 and 'junk.avi' in err_text
    assert main([str(video), '-o', str(out)]) == 2                # the output exists: refused
    assert 'exists' in capsys.readouterr().err
    assert main([str(video), '-o', str(tmp_path / 'junk.avi' / 'sub')]) == 1   # cannot be written
    err_text = capsys.readouterr().err
    assert err_text.count('\n') == 1 and 'junk.avi' in err_text and 'Traceback' not in err_text


def test_free_track_command_line(tmp_path):
    p = subprocess.run([str(ROOT / 'free'), 'track', str(tmp_path / 'none.avi')], capture_output=True,
                       text=True, timeout=120)
    assert p.returncode == 2
    assert p.stderr.strip().count('\n') == 0 and 'none.avi' in p.stderr, p.stderr
    p = subprocess.run([sys.executable, '-m', 'free_bringup.cli', '--help'], capture_output=True, text=True,
                       timeout=60)
    assert 'track' in p.stdout


# ----------------------------------------------------------------- the live node
@pytest.mark.system
def test_tracker_node_modes(rclpy_context):
    """The node's ``mode`` parameter: an unknown mode refused at start naming the modes; mode
    line calibrates on its first frames, then publishes rotation and a quality per frame."""
    from builtin_interfaces.msg import Time
    from free_vision.camera_tracker_node import CameraTrackerNode
    from rclpy.parameter import Parameter

    from free_common.image_msg import numpy_to_image

    def node(**p):
        return CameraTrackerNode(context=rclpy_context, parameter_overrides=[Parameter(k, value=v)
                                                                             for k, v in p.items()])
    with pytest.raises(ValueError, match="'mode' must be one of cap, line, side, aruco, got 'squares'"):
        node(mode='squares')
    with pytest.raises(ValueError, match='ref_distance'):
        node(mode='side')
    n = node(mode='line', rest_frames=3)
    try:
        out = {'rot': [], 'q': [], 'pose': []}
        n.pub_rot.publish = out['rot'].append
        n.pub_quality.publish = out['q'].append
        n.pub_pose.publish = out['pose'].append
        rng = np.random.default_rng(8)
        phis = [0.0, 0.0, 0.0, 10 * DEG, 20 * DEG]
        for i, p in enumerate(phis):
            n._on_image(numpy_to_image(line_cap_frame(p, 0.0, rng), 'mono8', stamp=Time(sec=i)))
        assert len(out['q']) == 2 and all(q.position[1] == 1.0 for q in out['q'])
        assert [m.position[0] for m in out['rot']] == pytest.approx(phis[3:], abs=0.3 * DEG)
        assert [m.header.stamp.sec for m in out['rot']] == [3, 4]
        assert len(out['pose']) == 2 and out['pose'][0].pose.covariance[14] == pytest.approx(1e6)
    finally:
        n.destroy_node()


def test_every_mode_flags_frames_without_its_target():
    """Blank, white, noise and tiny frames after calibration: flagged with a reason, never raised."""
    from free_vision.track_modes import measure_frame
    rng = np.random.default_rng(9)
    rest = {'line': ([line_cap_frame(0.0, 0.0, rng) for _ in range(2)], {}),
            'side': (side_footage(n=2, hand=None)[0], {'ref_distance': 0.04}),
            'aruco': ([aruco_frame(0.0, 0.0, rng) for _ in range(2)], {'marker_size': 0.016})}
    bad = [np.zeros((H, W), np.uint8), np.full((H, W), 255, np.uint8),
           rng.integers(0, 256, (H, W)).astype(np.uint8), np.full((12, 10), 128, np.uint8)]
    for mode, (frames, opts) in rest.items():
        tr = make_tracker(mode, **opts)
        tr.calibrate(frames)
        for b in bad:
            m = measure_frame(tr, b)
            assert not m.valid and m.reason, (mode, m)
            assert math.isnan(m.rotation) and math.isnan(m.extension)
