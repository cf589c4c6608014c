"""Camera chain → controller over real processes (the loop closed on the fused rotation).

``./free experiment fig6.16 --set camera=true``: camera_sim (stand-in) → camera_tracker →
rotation_fusion → controller (``imu/data:=imu/fused``), with the simulator's IMU drifting
(``simulator.imu_gyro_bias``, 0.5 °/s: 4.5° over the run, ~10x the margin below).

* distributed lockstep: the FREE's true rotation (``sim/state``) holds each set-point within
  1° at the end of its hold, while the zeroed IMU is > 3° off there (the drift is real and
  the loop does not see it); the bag holds JPEG frames at ≤ 5 Hz of state time and no raw
  frames; the report writes frames.png and overlays camera / IMU / fused rotation;
* realtime: killing camera_sim mid-run degrades the fusion to IMU only (warning line,
  diagnostics WARN "IMU only") while the controller keeps running to the end of the run.
"""
from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytestmark = pytest.mark.system
DEG = math.pi / 180
BIAS = 0.5 * DEG            # rad/s gyro bias: 4.5° of heading drift over the 9 s run
ROOT = Path(__file__).resolve().parents[1]


def _experiment(out: Path, *extra) -> subprocess.Popen:
    cmd = [sys.executable, '-m', 'free_bringup.cli', 'experiment', 'fig6.16', '--out', str(out),
           '--set', 'camera=true', '--set', f'simulator.imu_gyro_bias={BIAS}',
           '--set', 'simulator.imu_profile=ideal', *extra]
    return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT)


def _twist(td):
    from free_analysis.signals import quaternion_yaw
    return quaternion_yaw(td['orientation.w'], td['orientation.x'], td['orientation.y'], td['orientation.z'])


def test_fig6_16_closes_the_loop_on_fused_rotation(ros_domain, tmp_path):
    out = tmp_path / 'run'
    proc = _experiment(out, '--distributed')
    log, _ = proc.communicate(timeout=600)
    assert proc.returncode == 0, log
    assert 'running the distributed lockstep graph' not in log      # asked for distributed
    from free_analysis.bag.reader import read_bag
    bag = read_bag(out / 'bag')
    truth = bag.topic('sim/state')
    imu = bag.topic('imu/data')
    fused = bag.topic('imu/fused')
    cam = bag.topic('camera/rotation')
    frames = bag.topic('camera/image_raw/compressed')
    assert bag.topic('camera/image_raw') is None                     # never the raw frames
    for name, td in (('imu/fused', fused), ('camera/rotation', cam), ('fusion/state', bag.topic('fusion/state')),
                     ('camera/extension', bag.topic('camera/extension'))):
        assert td is not None and len(td), name
    assert len(cam) > 50, len(cam)                                   # the camera really measured
    assert frames.msgtype == 'sensor_msgs/msg/CompressedImage'
    assert frames.messages[0].format == 'mono8; jpeg compressed mono8'
    assert len(frames) >= 20 and np.min(np.diff(frames.t)) >= 0.2 - 1e-6     # ≤ 5 Hz of state time
    # the controller's measurement is the fused rotation: its input was imu/fused
    imu_zeroed = _twist(imu) - _twist(imu)[0]
    for k, (sp, t_end) in enumerate(((50.0, 3.0), (20.0, 6.0), (80.0, 9.0))):
        w = (truth.t > t_end - 0.3) & (truth.t < t_end - 0.05)
        err = np.degrees(np.mean(truth['rotation'][w])) - sp
        wi = (imu.t > t_end - 0.3) & (imu.t < t_end - 0.05)
        drift = np.degrees(np.mean(imu_zeroed[wi]) - np.mean(truth['rotation'][w]))
        assert abs(err) < 1.0, f'set-point {sp}°: true rotation {err:+.2f}° off (IMU drift {drift:+.2f}°)'
        if k == 2:
            assert abs(drift) > 3.0, drift                           # the IMU alone would be this far off
    metrics = json.loads((out / 'metrics.json').read_text())
    assert (out / 'frames.png').stat().st_size > 10_000, metrics.get('warnings')
    assert 'frames' in metrics['files'] and not [w for w in metrics['warnings'] if 'plot failed' in w]


def _child_pid(parent: int, name: str, timeout: float = 60.0) -> int:
    """The pid of ``parent``'s child process running ``name`` (the graph's launcher starts them)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        for d in Path('/proc').iterdir():
            if not d.name.isdigit():
                continue
            try:
                ppid = int((d / 'stat').read_text().rsplit(')', 1)[1].split()[1])
                cmd = (d / 'cmdline').read_bytes().replace(b'\0', b' ').decode(errors='replace')
            except (OSError, IndexError, ValueError):
                continue
            if ppid == parent and f'lib/free_sim/{name}' in cmd:
                return int(d.name)
        time.sleep(0.1)
    raise AssertionError(f'no {name} process under pid {parent}')


def test_camera_that_stops_degrades_to_imu_only_and_the_loop_goes_on(ros_domain, rclpy_context, tmp_path):
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from free_common import contract
    node = Node('camera_loop_probe', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    modes, estimates = [], set()

    def on_diag(arr):
        modes.extend((st.level, st.message, {kv.key: kv.value for kv in st.values}.get('mode'))
                     for st in arr.status if 'rotation fusion' in st.name)
        # which estimate the controller's phi is, as it tells the console
        estimates.update(kv.value for st in arr.status if st.name.endswith(': controller')
                         for kv in st.values if kv.key == 'estimate')
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, contract.DIAG_QOS)
    # The experiment's commands (latched) go out only once the runner has seen the graph wired.
    # In realtime the simulator and the camera chain run before that, so "fused" can come
    # first; killing camera_sim then (before the runner saw its sim/state subscription) made
    # the wiring check time out — the earlier failure.  The camera is stopped mid-run only.
    from trajectory_msgs.msg import JointTrajectory
    started = []
    node.create_subscription(JointTrajectory, f'{contract.channel_namespace(0)}/rotation_trajectory',
                             started.append, contract.SCHEDULE_QOS)
    out = tmp_path / 'rt'
    proc = _experiment(out, '--clock', 'realtime', '--set', 'rotation_fusion.diagnostics_period=0.2')
    try:
        end = time.monotonic() + 180
        while not started:
            assert time.monotonic() < end and proc.poll() is None, 'the experiment never started'
            ex.spin_once(timeout_sec=0.05)
        n = len(modes)
        while not any(m[2] == 'fused' for m in modes[n:]):
            assert time.monotonic() < end and proc.poll() is None, 'fusion never fused'
            ex.spin_once(timeout_sec=0.05)
        cam_pid = _child_pid(proc.pid, 'camera_sim')
        os.kill(cam_pid, signal.SIGKILL)                             # the camera stops, hard
        n = len(modes)
        while not any(m[2] == 'imu_only' for m in modes[n:]):
            assert time.monotonic() < end and proc.poll() is None, 'no IMU-only mode after the camera stopped'
            ex.spin_once(timeout_sec=0.05)
        level, message, _ = next(m for m in modes[n:] if m[2] == 'imu_only')
        assert (level[0] if isinstance(level, bytes) else level) == 1 and 'IMU only' in message
        t_kill = time.monotonic()
        # the controller's 1 Hz diagnostics say which estimate phi is: listen to the run's end
        end = time.monotonic() + 300
        while proc.poll() is None and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        log, _ = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
        node.destroy_node()
    assert proc.returncode == 0, log                                 # the run went on to its end
    assert estimates == {'camera+IMU fusion'}, estimates             # phi labelled: on imu/fused
    fusion_log = next((out / 'logs').glob('*rotation_fusion*')).read_text()
    assert 'rotation from the IMU only' in fusion_log
    assert 'Traceback' not in fusion_log
    from free_analysis.bag.reader import read_bag
    bag = read_bag(out / 'bag')
    ctl = bag.topic('rotation')
    fused = bag.topic('imu/fused')
    assert time.monotonic() - t_kill > 0.5
    # the controller kept computing on imu/fused after the camera died, up to the end
    cam = bag.topic('camera/rotation')
    assert ctl.t[-1] - cam.t[-1] > 1.0 and fused.t[-1] - cam.t[-1] > 1.0
    assert np.all(np.diff(ctl.t) < 0.5)                              # no gap: never faulted / stalled


def test_a_camera_that_dies_before_the_run_is_one_clear_error(ros_domain, tmp_path):
    """camera_sim refusing its configuration (fps 0): the run stops with the node's death and
    its last log line, not after the 60 s wiring timeout naming camera_sim's subscription."""
    out = tmp_path / 'dead'
    proc = _experiment(out, '--set', 'camera_sim.fps=0')
    log, _ = proc.communicate(timeout=300)
    assert proc.returncode == 1, log
    assert 'camera_sim (free_sim/camera_sim) died: exit code 2, before the graph was wired' in log, log
    assert 'fps out of range' in log and 'graph not wired' not in log and 'Traceback' not in log, log


def test_lockstep_camera_sweep_measures_every_level(ros_domain, tmp_path):
    """``./free experiment sweep --set camera=true`` (lockstep, open loop): the camera is the
    sweep's measurement (Fig. 4.10).  The simulator does not wait for the camera, so the
    stand-in renders every frame due in state time (late if need be) and the run ends when
    the last one is in: every hold's settle window has its frames (15 Hz × 0.75 s), and each
    level's camera rotation is the true one (sim/state over the same window)."""
    out = tmp_path / 'sweep'
    cmd = [sys.executable, '-m', 'free_bringup.cli', 'experiment', 'sweep', '--out', str(out),
           '--set', 'camera=true', '--set', 'sweep.repeats=1', '--set', 'sweep.n_steps=2', '--set', 'sweep.hold=1.5']
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT, timeout=600)
    assert r.returncode == 0, r.stdout
    assert 'camera frames of the last' not in r.stdout, r.stdout     # the camera caught up
    metrics = json.loads((out / 'metrics.json').read_text())
    sweep = metrics['sweep']
    assert sweep['rotation_source'].endswith('camera/rotation'), sweep['rotation_source']
    from free_analysis.bag.reader import read_bag
    truth = read_bag(out / 'bag').topic('sim/state')
    holds = sweep['holds']
    assert len(holds) == 5
    for h in holds:
        a, b = h['window_s']
        due = 15.0 * (b - a)                                         # frames due in the window
        assert h['rotation_samples'] >= 0.75 * due, h               # ≤ 3 % occluded (+ rounding)
        w = (truth.t >= a) & (truth.t < b)
        err = math.degrees(h['rotation_mean'] - float(np.mean(truth['rotation'][w])))
        assert abs(err) < 0.2, (h['pressure_cmd_pa'], err)
    assert all(row['rotation_mean'] is not None for row in sweep['up'] + sweep['down'])
