"""Camera chain over real processes and real DDS (camera → tracker → fusion, no controller).

* a video file (written here with cv2.VideoWriter from rendered frames of known truth)
  through the ``camera`` node → ``camera_tracker``: the angles on ``camera/rotation`` are
  the offline processing of the same file, frame for frame, and match the truth;
* ``camera_sim`` (the stand-in) fed a published ``sim/state`` → tracker → ``rotation_fusion``
  with a drifting, offset IMU: ``imu/fused`` carries the true rotation at the IMU's stamps;
* the camera stops delivering (end of file; a missing device) → the fusion logs a
  warning, reports "IMU only" in /diagnostics and keeps publishing from the IMU.

Waits are on conditions with generous bounds (shared 2-core machine); what is asserted is
what the code guarantees (values, stamps, modes), not timing.
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import time
from pathlib import Path

import cv2
import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from free_vision.calibration import calibration_from_dict
from free_vision.tracker import CapTracker
from geometry_msgs.msg import PoseWithCovarianceStamped
from sensor_msgs.msg import Imu, JointState

from free_common import contract
from free_common.imu_types import twist_angle
from free_sim.camera_render import CapRenderer, SimCamera, true_calibration

pytestmark = pytest.mark.system
WAIT = 60.0
DEG = math.pi / 180
INSTALL = Path(os.environ.get('FREE_ROOT', Path(__file__).resolve().parents[1])) / 'ros2_ws' / 'install'


class Proc:
    def __init__(self, pkg, exe, params, tmp: Path, name, node_name=None):
        path = INSTALL / pkg / 'lib' / pkg / exe
        if not os.access(path, os.X_OK):
            pytest.fail(f'{path} not installed: run the tests through ./free test (it builds ros2_ws)')
        pf = tmp / f'{name}.params.yaml'
        pf.write_text(yaml.safe_dump({'/**': {'ros__parameters': params}}))
        self.log_path = tmp / f'{name}.log'
        self._log = open(self.log_path, 'wb')
        extra = ['-r', f'__node:={node_name}'] if node_name else []
        self.proc = subprocess.Popen([str(path), '--ros-args', '--params-file', str(pf), *extra], stdout=self._log,
                                     stderr=subprocess.STDOUT, env=dict(os.environ), start_new_session=True)

    def log(self) -> str:
        self._log.flush()
        return self.log_path.read_text(errors='replace')

    def alive(self):
        return self.proc.poll() is None

    def stop(self) -> int | None:
        if self.alive():
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(timeout=15)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5)
        self._log.close()
        return self.proc.returncode


@pytest.fixture
def spawn(ros_domain, tmp_path):
    procs = []

    def _spawn(pkg, exe, params, name=None):
        p = Proc(pkg, exe, params, tmp_path, name or exe, node_name=name)
        procs.append(p)
        return p
    yield _spawn
    for p in procs:
        p.stop()


class Probe:
    def __init__(self, ctx):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        self.node = Node(f'camera_probe_{os.getpid()}', context=ctx)
        self.ex = SingleThreadedExecutor(context=ctx)
        self.ex.add_node(self.node)
        self.subs = {}

    def collect(self, typ, topic, qos=None):
        out = []
        self.subs[topic] = self.node.create_subscription(typ, topic, lambda m: out.append(m),
                                                         qos or contract.BENCH_QOS)
        return out

    def wait_matched(self, topic, timeout=WAIT):
        """Until a publisher matched our subscription (volatile QoS: else the first samples are lost)."""
        self.spin_until(lambda: self.subs[topic].get_publisher_count() >= 1, timeout, f'a publisher of {topic}')

    def spin_until(self, cond, timeout, what, tick=None):
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if tick is not None:
                tick()
            if cond():
                return
            self.ex.spin_once(timeout_sec=0.01)
        raise AssertionError(f'timed out after {timeout:g} s waiting for {what}')

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context)
    yield p
    p.close()


def _stamp(m) -> float:
    return m.header.stamp.sec + m.header.stamp.nanosec * 1e-9


def _diag(arrs, part):
    for arr in reversed(arrs):
        for st in arr.status:
            if part in st.name:
                return {kv.key: kv.value for kv in st.values} | {'_level': st.level[0] if isinstance(
                    st.level, bytes) else st.level, '_message': st.message}
    return {}


def _write_video(path: Path, cam: SimCamera, states, fps=10.0):
    r = CapRenderer(cam, seed=4)
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*'FFV1'), fps, (cam.width, cam.height), isColor=False)
    assert w.isOpened()
    for i, (phi, s) in enumerate(states):
        w.write(r.render(phi, s, t=i / fps, index=i)[0])
    w.release()


def _offline(path: Path, cal) -> list:
    tr = CapTracker(cal)
    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        res = tr.track(cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame)
        out.append(res.rotation if res.found else None)
    return out


def _imu_msg(node, phi, t=None):
    m = Imu()
    m.header.stamp = node.get_clock().now().to_msg() if t is None else t
    m.header.frame_id = 'cap_imu'
    m.orientation.w, m.orientation.z = math.cos(phi / 2), math.sin(phi / 2)
    m.orientation_covariance = [1e-4, 0, 0, 0, 1e-4, 0, 0, 0, 1e-4]
    return m


def test_video_file_live_equals_offline(spawn, probe, tmp_path):
    cam = SimCamera(occlusion_probability=0.0)
    states = [(phi * DEG, s * 1e-3) for phi, s in zip(np.linspace(0, 80, 20), np.linspace(0, -0.8, 20))]
    video = tmp_path / 'cap.avi'
    _write_video(video, cam, states)
    calib = tmp_path / 'camera.yaml'
    calib.write_text(yaml.safe_dump(true_calibration(cam)))
    offline = _offline(video, calibration_from_dict(true_calibration(cam)))
    assert len(offline) == 20 and all(v is not None for v in offline)
    assert max(abs(o - s[0]) for o, s in zip(offline, states)) < 0.1 * DEG

    rot = probe.collect(JointState, contract.CAMERA_ROTATION)
    ext = probe.collect(JointState, contract.CAMERA_EXTENSION)
    tracker = spawn('free_vision', 'camera_tracker', {'calibration': str(calib), 'queue_depth': 30})
    probe.wait_matched(contract.CAMERA_ROTATION)
    probe.wait_matched(contract.CAMERA_EXTENSION)
    camera = spawn('free_vision', 'camera', {'source': 'file', 'path': str(video), 'fps': 10.0,
                                              'wait_for_subscribers': 1, 'calibration': str(calib)})
    try:
        probe.spin_until(lambda: len(rot) >= 20 and len(ext) >= 20, WAIT, '20 camera/rotation + extension samples')
    except AssertionError as exc:
        raise AssertionError(f'{exc}; got {len(rot)}\n--- camera\n{camera.log()}\n'
                             f'--- tracker\n{tracker.log()}') from None
    probe.spin_until(lambda: 'no more frames' in camera.log(), WAIT, 'end of file logged')
    live = [m.position[0] for m in rot]
    assert live == pytest.approx(offline, abs=1e-9)                 # the same angles, frame for frame
    stamps = [_stamp(m) for m in rot]
    assert np.allclose(np.diff(stamps), 0.1, atol=1e-6)             # the file's timeline, 10 fps
    assert [_stamp(m) for m in ext] == stamps
    assert [m.position[0] for m in ext] == pytest.approx([s for _, s in states], abs=0.05e-3)
    assert camera.alive() and tracker.alive()                       # end of file is not a crash
    assert 'Traceback' not in camera.log() + tracker.log()
    assert camera.stop() == 0 and tracker.stop() == 0


def test_camera_sim_tracker_fusion_publish_the_true_rotation(spawn, probe, tmp_path):
    calib = tmp_path / 'sim_camera.yaml'
    phi, s = 0.5, -0.3e-3
    offset = 0.2                                                # IMU mount offset + accumulated drift
    drift = 1.0 * DEG / 60.0
    sim = spawn('free_sim', 'camera_sim', {'fps': 30.0, 'calibration_out': str(calib), 'seed': 3})
    probe.spin_until(lambda: calib.exists() and calib.stat().st_size > 0, WAIT, 'calibration written')
    spawn('free_vision', 'camera_tracker', {'calibration': str(calib)})
    fusion = spawn('free_vision', 'rotation_fusion', {'camera_timeout': 0.5})
    pub_state = probe.node.create_publisher(JointState, contract.SIM_STATE, contract.BENCH_QOS)
    pub_imu = probe.node.create_publisher(Imu, contract.IMU, contract.BENCH_QOS)
    cam_rot = probe.collect(JointState, contract.CAMERA_ROTATION)
    cam_ext = probe.collect(JointState, contract.CAMERA_EXTENSION)
    poses = probe.collect(PoseWithCovarianceStamped, contract.CAMERA_CAP_POSE)
    fused = probe.collect(Imu, contract.IMU_FUSED)
    states_sent = set()
    t0 = time.monotonic()
    nxt = [t0]

    def tick():                                                 # 100 Hz sim/state + imu/data
        now = time.monotonic()
        if now < nxt[0]:
            return
        nxt[0] = now + 0.01
        st = probe.node.get_clock().now().to_msg()
        js = JointState()
        js.header.stamp = st
        js.name = [contract.JOINT_EXTENSION, contract.JOINT_ROTATION]
        js.position, js.velocity = [s, phi], [0.0, 0.0]
        pub_state.publish(js)
        pub_imu.publish(_imu_msg(probe.node, phi + offset + drift * (now - t0), st))
        states_sent.add((st.sec, st.nanosec))

    probe.spin_until(lambda: len(cam_rot) >= 30 and len(fused) >= 200, WAIT, 'camera + fused rotation',
                     tick=tick)
    probe.spin_until(lambda: len(fused) >= 400, WAIT, 'settled fusion', tick=tick)
    assert np.median([m.position[0] for m in cam_rot]) == pytest.approx(phi, abs=0.2 * DEG)
    assert np.median([m.position[0] for m in cam_ext]) == pytest.approx(s, abs=0.05e-3)
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) in states_sent for m in cam_rot)   # state stamps
    assert all(0 < p.pose.covariance[35] < (0.2 * DEG) ** 2 for p in poses)
    late = fused[-100:]
    err = [abs(twist_angle((m.orientation.w, m.orientation.x, m.orientation.y, m.orientation.z)) - phi)
           for m in late]
    assert max(err) < 0.3 * DEG, (max(err), fusion.log())      # the IMU alone is 0.2 rad off
    assert all((m.header.stamp.sec, m.header.stamp.nanosec) in states_sent for m in late)   # IMU stamps kept
    assert 'stand-in' in sim.log()
    assert 'Traceback' not in sim.log() + fusion.log()


def test_camera_that_stops_degrades_fusion_to_imu_only(spawn, probe, tmp_path):
    cam = SimCamera(occlusion_probability=0.0)
    phi, offset = 0.4, 0.1
    video = tmp_path / 'static.avi'
    _write_video(video, cam, [(phi, 0.0)] * 15)
    calib = tmp_path / 'camera.yaml'
    calib.write_text(yaml.safe_dump(true_calibration(cam)))
    diags = probe.collect(DiagnosticArray, '/diagnostics', contract.DIAG_QOS)
    fused = probe.collect(Imu, contract.IMU_FUSED)
    pub_imu = probe.node.create_publisher(Imu, contract.IMU, contract.BENCH_QOS)
    fusion = spawn('free_vision', 'rotation_fusion', {'camera_timeout': 0.5, 'diagnostics_period': 0.2})
    spawn('free_vision', 'camera_tracker', {'calibration': str(calib)})
    imu_angle = [phi + offset]
    nxt = [0.0]

    def tick():
        now = time.monotonic()
        if now >= nxt[0]:
            nxt[0] = now + 0.01
            pub_imu.publish(_imu_msg(probe.node, imu_angle[0]))

    def fused_angle():
        o = fused[-1].orientation
        return twist_angle((o.w, o.x, o.y, o.z))

    # The file is 1.5 s long: start it only once the fusion takes IMU samples and has matched
    # the tracker's camera/cap_pose (its own diagnostics say so).  Before, the probe's match
    # was taken as the fusion's: on a loaded machine the fusion matched late or had no IMU
    # history yet, every frame of the file was rejected and "fused" never came.
    probe.spin_until(lambda: len(fused) > 10 and int(_diag(diags, 'rotation fusion').get('camera_publishers', '0'))
                     >= 1, WAIT, 'the fusion fed by the IMU and matched to the tracker', tick=tick)
    camera = spawn('free_vision', 'camera', {'source': 'file', 'path': str(video), 'fps': 10.0,
                                              'wait_for_subscribers': 1, 'diagnostics_period': 0.2})
    missing = spawn('free_vision', 'camera', {'source': 'device', 'device': '/dev/video-free-missing',
                                               'reconnect_period': 0.2, 'diagnostics_period': 0.2},
                    name='camera_missing')

    probe.spin_until(lambda: any(_diag([a], 'rotation fusion').get('mode') == 'fused' for a in diags), WAIT,
                     'fused mode', tick=tick)
    probe.spin_until(lambda: abs(fused_angle() - phi) < 0.3 * DEG, WAIT, 'fused angle = camera angle', tick=tick)
    # the file ends: the fusion warns, reports IMU only, and goes on from the IMU
    probe.spin_until(lambda: 'no more frames' in camera.log(), WAIT, 'end of file', tick=tick)
    probe.spin_until(lambda: _diag(diags, 'rotation fusion').get('mode') == 'imu_only', WAIT, 'IMU-only mode',
                     tick=tick)
    d = _diag(diags, 'rotation fusion')
    assert d['_level'] == 1 and 'IMU only' in d['_message']
    assert 'rotation from the IMU only' in fusion.log()
    n = len(fused)
    imu_angle[0] = 0.6 + offset                                # the FREE turns; only the IMU sees it
    probe.spin_until(lambda: len(fused) > n + 50 and abs(fused_angle() - 0.6) < 0.3 * DEG, WAIT,
                     'IMU-only output follows the IMU', tick=tick)
    assert fusion.alive() and camera.alive()
    # a missing device: one clear error line, diagnostics ERROR, retries, no crash
    probe.spin_until(lambda: int(_diag(diags, 'camera_missing').get('open_failures', '0')) >= 3, WAIT,
                     'missing device retried', tick=tick)
    d = _diag(diags, 'camera_missing')
    assert d['_level'] == 2 and d['state'] == 'disconnected' and 'does not exist' in d['_message']
    log = missing.log()
    assert log.count('does not exist') == 1, log              # logged once, retried silently
    assert missing.alive()
    assert 'Traceback' not in log + fusion.log() + camera.log()
    assert missing.stop() == 0 and fusion.stop() == 0
