"""``./free track VIDEO``: rotation / extension from a video file → CSV and a bag (no ROS needed).

    ./free track cap.avi --mode line                      # a line across a plain cap, from below
    ./free track side.avi --mode side --ref-distance 0.04 # marker dot + two marks 40 mm apart
    ./free track tag.avi --mode aruco --marker-size 0.016 [--focal-px 900]

The first ``--rest-frames`` frames (default 10) show the FREE at rest (0 psi): they calibrate
the tracker (zero, references, scale) from the one length you know; or ``--calibration FILE``
uses one saved with ``--save-calibration`` from another video.  Writes ``OUT/track.csv``
(``t`` s, ``rotation`` rad, ``extension`` m, ``quality`` 0..1, ``valid`` 0/1, ``reason``: one
row per frame, ``nan`` where a frame is not valid or the mode does not measure it) and the
bag ``OUT/bag`` (MCAP: ``camera/rotation`` and ``camera/extension`` for the valid frames,
``camera/quality`` for every frame, stamped at the frame's time).  ``OUT`` defaults to
``<video>_track`` beside the video.  Exit 2 with one line on stderr for a missing or
unreadable video, a failed calibration or an existing output; exit 1 for an output that
cannot be written (the CSV appears whole or not at all).
"""
from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

from free_vision.track_modes import (
    MODES,
    TrackError,
    load_video_calibration,
    measure_frame,
    save_video_calibration,
    to_gray,
)
from free_vision.trackers import make_tracker


def open_video(path: Path):
    """(cv2.VideoCapture, fps) or TrackError naming the problem."""
    import cv2
    if not path.exists():
        raise TrackError(f'cannot open video {path}: no such file')
    if not path.is_file():
        raise TrackError(f'cannot open video {path}: not a file')
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise TrackError(f'cannot read video {path}: not a video OpenCV can decode')
    return cap, float(cap.get(cv2.CAP_PROP_FPS) or 0.0)


def tracker_options(a) -> dict:
    if a.mode == 'line':
        return {'flip': a.flip, 'cap_distance': a.cap_distance}
    if a.mode == 'side':
        return {'ref_distance': a.ref_distance, 's_up': a.s_up,
                'marker_xy': None if a.marker_xy is None else a.marker_xy}
    return {'marker_size': a.marker_size, 'dictionary': a.dictionary, 'marker_id': a.marker_id,
            'focal_px': a.focal_px, 'flip': a.flip}


def _xy(text):
    try:
        x, y = (float(v) for v in text.split(','))
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected X,Y in px, got {text!r}') from None
    return x, y


def _positive(text):
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f'expected a number, got {text!r}') from None
    if not (v > 0 and math.isfinite(v)):
        raise argparse.ArgumentTypeError(f'must be > 0, got {text!r}')
    return v


def parser():
    ap = argparse.ArgumentParser(prog='free track', description=__doc__.split('\n\n')[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter,
                                 epilog='\n\n'.join(__doc__.split('\n\n')[1:]))
    ap.add_argument('video', type=Path)
    ap.add_argument('--mode', choices=MODES, default=None, help='what the video shows (default line, or '
                    "the mode of --calibration)")
    ap.add_argument('-o', '--output', type=Path, help='output directory (default <video>_track)')
    ap.add_argument('--rest-frames', type=int, default=10, help='frames at rest at the start (default 10)')
    ap.add_argument('--calibration', type=Path, help='calibration saved from another video (--save-calibration)')
    ap.add_argument('--save-calibration', type=Path, help='write the calibration from the rest frames')
    ap.add_argument('--fps', type=_positive, help="the video's frame rate (default: the file's)")
    ap.add_argument('--namespace', default='/free0', help='bag topic namespace (default /free0)')
    ap.add_argument('--flip', action='store_true', help='line/aruco: negate the rotation (camera above the cap)')
    ap.add_argument('--cap-distance', type=_positive, help='line: camera to cap face, m (then extension too)')
    ap.add_argument('--ref-distance', type=_positive, help='side: distance between the reference marks, m')
    ap.add_argument('--s-up', action='store_true', help='side: +s points up the image (default down)')
    ap.add_argument('--marker-xy', type=_xy, help='side: the cap marker is the dot nearest X,Y (px) at rest')
    ap.add_argument('--marker-size', type=_positive, default=0.02, help='aruco: marker side, m (default 0.02)')
    ap.add_argument('--dictionary', default='DICT_4X4_50', help='aruco: cv2.aruco dictionary (default DICT_4X4_50)')
    ap.add_argument('--marker-id', type=int, help='aruco: marker id (default: the one seen at rest)')
    ap.add_argument('--focal-px', type=_positive, help='aruco: focal length, px (then extension too)')
    return ap


def run(a) -> int:
    from free_analysis.bag.atomic import atomic_output
    from free_analysis.bag.synth import JOINT_STATE, BagBuilder, encode_joint_state

    from free_common import contract
    video = a.video
    cap, fps = open_video(video)
    fps = a.fps or fps
    if not (fps > 0 and math.isfinite(fps)):
        raise TrackError(f'video {video} does not say its frame rate: give --fps')
    cal = load_video_calibration(a.calibration) if a.calibration else None
    mode = a.mode or (cal['mode'] if cal else 'line')
    if cal and cal['mode'] != mode:
        raise TrackError(f'calibration {a.calibration} is for mode {cal["mode"]}, not {mode}')
    a.mode = mode
    out = a.output or video.with_name(video.stem + '_track')
    if (out / 'bag').exists() or (out / 'track.csv').exists():
        raise TrackError(f'output {out} exists (track.csv or bag): choose another -o')
    tracker = make_tracker(mode, **tracker_options(a))
    frames = []
    ok, frame = cap.read()
    if not ok:
        raise TrackError(f'cannot read video {video}: no frame could be decoded')
    first = [to_gray(frame)]
    if cal:
        tracker.load_calibration(cal)
    else:
        if a.rest_frames < 1:
            raise TrackError('--rest-frames must be >= 1 (or give --calibration)')
        while len(first) < a.rest_frames:
            ok, frame = cap.read()
            if not ok:
                break
            first.append(to_gray(frame))
        tracker.calibrate(first)
        if a.save_calibration:
            save_video_calibration(tracker, a.save_calibration)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OSError(f'cannot create {out}: {exc.strerror or exc}') from None
    ns = '/' + a.namespace.strip('/')
    meta = {'tool': 'track', 'mode': mode, 'video': str(video), 'fps': fps, 'channel': 0}
    n = valid = 0
    with atomic_output(out / 'track.csv', newline='') as fcsv, \
            BagBuilder(out / 'bag', metadata=meta) as bag:
        w = csv.writer(fcsv)
        w.writerow(['t', 'rotation', 'extension', 'quality', 'valid', 'reason'])
        frames = iter(first)
        while True:
            gray = next(frames, None)
            if gray is None:
                ok, frame = cap.read()
                if not ok:
                    break
                gray = to_gray(frame)
            t = n / fps
            m = measure_frame(tracker, gray)
            n += 1
            w.writerow([f'{t:.6f}', f'{m.rotation:.9g}', f'{m.extension:.9g}', f'{m.quality:.4f}',
                        int(m.valid), m.reason])
            t_ns = int(round(t * 1e9))
            bag.add(f'{ns}/{contract.CAMERA_QUALITY}', JOINT_STATE, t_ns,
                    encode_joint_state(t_ns, ['quality', 'valid'], [m.quality, float(m.valid)]))
            if not m.valid:
                continue
            valid += 1
            if math.isfinite(m.rotation):
                bag.add(f'{ns}/{contract.CAMERA_ROTATION}', JOINT_STATE, t_ns,
                        encode_joint_state(t_ns, [contract.JOINT_ROTATION], [m.rotation]))
            if math.isfinite(m.extension):
                bag.add(f'{ns}/{contract.CAMERA_EXTENSION}', JOINT_STATE, t_ns,
                        encode_joint_state(t_ns, [contract.JOINT_EXTENSION], [m.extension]))
    cap.release()
    print(f'track: {video} ({mode}): {valid} of {n} frames valid → {out / "track.csv"}, {out / "bag"}')
    return 0


def main(argv=None) -> int:
    a = parser().parse_args(argv)
    try:
        return run(a)
    except TrackError as exc:
        print(f'free track: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:          # an unwritable or full output (the CSV is written whole or not at all)
        print(f'free track: {exc}', file=sys.stderr)
        return 1
