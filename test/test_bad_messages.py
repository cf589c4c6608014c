"""One bad message must never kill a node (real processes, real DDS).

Every subscription of the simulator, the controller, the recorder, the module commander
and the regulator driver gets structurally valid but semantically bad messages —
empty / mismatched arrays, wrong joint names, NaN / ±inf everywhere, zero and huge
quaternions, huge stamps, stamps in the past — and undecodable (truncated) CDR.  Each
node must stay alive, count the drops (``/diagnostics``), log them at a bounded rate,
never print a traceback, and keep working afterwards.

A 10 kHz flood of bad ``pressure_cmd`` (simulator) / bad ``imu/data`` (controller) must
not stop the 500 Hz loops: the drop path is cheap (no rclpy logging per message).
"""
from __future__ import annotations

import math
import os
import re
import sys
import time

import pytest
from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64, Float64MultiArray, String
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

sys.path.insert(0, os.path.dirname(__file__))
from test_faults import Probe, diag_values, realtime_sim_cfg, state_mode  # noqa: E402

from free_bringup.graph.launcher import GraphRunner  # noqa: E402
from free_bringup.graph.sim import sim_graph  # noqa: E402
from free_bringup.graph.spec import NodeSpec  # noqa: E402
from free_common import contract  # noqa: E402
from free_common.cdr import encode_fluid_pressure, encode_imu  # noqa: E402

pytestmark = pytest.mark.system
NS = '/free0'
PSI = 6894.757293168
NAN, INF = math.nan, math.inf
HUGE_SEC, PAST_SEC = 2**31 - 1, -2**31   # int32 extremes of builtin_interfaces/Time.sec
MAX_LOG_LINES_PER_S = 12                 # per node, all reasons together: "bounded rate" with margin


@pytest.fixture
def probe(rclpy_context):
    p = Probe(rclpy_context, 'bad_input_probe')
    yield p
    p.close()


def _stamp(sec, nsec=0):
    return Time(sec=int(sec), nanosec=int(nsec))


def _bad_stamps():
    return [_stamp(HUGE_SEC, 999_999_999), _stamp(PAST_SEC), _stamp(0, 0), _stamp(1)]


def _pressures():
    out = []
    for p in (NAN, INF, -INF):
        out.append(FluidPressure(fluid_pressure=p))
    for st in _bad_stamps():
        m = FluidPressure(fluid_pressure=NAN, variance=NAN)
        m.header.stamp = st
        out.append(m)
    return out


def _imus():
    out = []
    quats = [(0.0, 0.0, 0.0, 0.0), (NAN, 0.0, 0.0, 1.0), (INF, 0.0, 0.0, 0.0), (1e300, 1e300, 1e300, 1e300),
             (1e-200, 0.0, 0.0, 1e-200)]
    for x, y, z, w in quats:
        m = Imu()
        m.header.stamp = _stamp(time.time())
        m.orientation.x, m.orientation.y, m.orientation.z, m.orientation.w = x, y, z, w
        out.append(m)
    for g in (NAN, INF, -INF, 1e300):
        m = Imu()
        m.header.stamp = _stamp(time.time())
        m.orientation.w = 1.0
        m.angular_velocity.z = g
        m.linear_acceleration.x = NAN
        m.orientation_covariance = [NAN] * 9
        out.append(m)
    return out


def _trajectories(joint=contract.JOINT_ROTATION):
    def traj(names, points, stamp=None):
        m = JointTrajectory(joint_names=names)
        if stamp is not None:
            m.header.stamp = stamp
        for t, pos in points:
            sec = math.floor(t) if math.isfinite(t) else 0
            m.points.append(JointTrajectoryPoint(positions=list(pos), time_from_start=Duration(
                sec=int(sec), nanosec=int((t - sec) * 1e9) if math.isfinite(t) else 0)))
        return m
    out = [
        traj([joint], []),                                    # no points
        traj([joint], [(1.0, [])]),                           # a point without positions
        traj([], [(1.0, [])]),
        traj(['wrong'], [(1.0, [0.5])]),                      # wrong joint name
        traj([joint, 'other'], [(1.0, [0.5])]),               # mismatched arrays
        traj([joint, joint], [(1.0, [0.5, 0.5])]),            # duplicate names
        traj([joint], [(1.0, [NAN])]),
        traj([joint], [(1.0, [INF])]),
        traj([joint], [(2.0, [0.1]), (1.0, [0.2])]),          # times not increasing
        traj([joint], [(-3.0, [0.1])]),                       # negative time_from_start
        traj([joint], [(1.0, [0.1])], stamp=_stamp(PAST_SEC)),
        traj([joint], [(0.1 * k, [0.01 * k]) for k in range(1, 3000)]),   # too many points
    ]
    return out


def _malformed(kind):
    """Undecodable CDR for a typed or raw subscription: truncations of a valid message."""
    if kind == 'imu':
        good = encode_imu(1, 0, b'f', (0, 0, 0, 1), [0.0] * 9, (0, 0, 0), [0.0] * 9, (0, 0, 0), [0.0] * 9)
    else:
        good = encode_fluid_pressure(1, 0, b'f', 1000.0)
    return [good[:n] for n in (4, 8, 16, len(good) // 2, len(good) - 1)] + [b'\x00\x01\x00\x00' + b'\xff' * 40]


def _log_rate_ok(text: str, seconds: float) -> tuple[bool, int]:
    """Warning / error lines of a node log within the bound over ``seconds``."""
    n = sum(1 for ln in text.splitlines() if re.search(r'\[(WARN|ERROR)\]', ln))
    return n <= MAX_LOG_LINES_PER_S * max(seconds, 1.0), n


def _publish_all(probe, pub, msgs, repeat=1, pause=0.002):
    for _ in range(repeat):
        for m in msgs:
            pub.publish(m)
            probe.spin_for(pause)


def test_bad_messages_sim_controller_recorder(ros_domain, probe, tmp_path):
    bag = tmp_path / 'bag'
    cfg = realtime_sim_cfg(record=True, rate=200.0, recorder={'bag_path': str(bag)},
                           controller={'sensor_timeout': 2.0})   # a loaded machine: no silence FAULT
    q = contract.BENCH_QOS
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    states = probe.collect(JointState, f'{NS}/controller/state')
    sim_state = probe.collect(JointState, f'{NS}/sim/state')
    n = 0
    pubs = {
        'cmd': probe.node.create_publisher(FluidPressure, f'{NS}/pressure_cmd', q),
        'imu': probe.node.create_publisher(Imu, f'{NS}/imu/data', q),
        'sp': probe.node.create_publisher(Float64, f'{NS}/rotation_setpoint', q),
        'traj': probe.node.create_publisher(JointTrajectory, f'{NS}/rotation_trajectory', contract.SCHEDULE_QOS),
    }
    with GraphRunner(sim_graph(cfg), tmp_path / 'logs') as runner:
        probe.spin_until(lambda: probe.subscribed(f'{NS}/rotation_trajectory', 'controller')
                         and probe.subscribed(f'{NS}/pressure_cmd', 'recorder') and states and sim_state,
                         90.0, 'graph up')
        probe.spin_until(lambda: state_mode(states[-1][1]) == 1.0, 60.0, 'controller active')
        t0 = time.time()
        # every subscription, every kind of bad message, a few times over
        _publish_all(probe, pubs['cmd'], _pressures(), repeat=3)
        _publish_all(probe, pubs['cmd'], _malformed('fp'), repeat=2)
        _publish_all(probe, pubs['imu'], _imus(), repeat=3)
        _publish_all(probe, pubs['imu'], _malformed('imu'), repeat=2)
        _publish_all(probe, pubs['sp'], [Float64(data=v) for v in (NAN, INF, -INF)], repeat=3)
        _publish_all(probe, pubs['traj'], _trajectories(), pause=0.02)
        n = len(_trajectories())
        probe.spin_for(1.5)

        def ctl():
            return diag_values(diags, 'controller')

        def sim():
            return diag_values(diags, ': simulator')

        probe.spin_until(lambda: int(ctl().get('refused_goals', 0)) + int(ctl().get(
            'dropped_bad_rotation_trajectory', 0)) >= n, 30.0, f'{n} bad trajectories counted')
        probe.spin_until(lambda: int(ctl().get('dropped_bad_rotation_setpoint', 0)) >= 9, 30.0,
                         'bad set-points counted')
        # (DDS may discard the shortest raw payloads itself: ≥ 4 of the 6 malformed ones arrive)
        probe.spin_until(lambda: int(ctl().get('bad_imu_samples', 0)) >= 3 * 7 + 2 * 4, 30.0,
                         'bad IMU samples counted')
        probe.spin_until(lambda: int(sim().get('rejected_commands', 0)) >= 3 * 7
                         and int(sim().get('malformed_commands', 0)) >= 2 * 4, 30.0, 'bad commands counted')
        assert runner.dead_required() is None
        # ... and the loop keeps working: a good set-point is tracked
        target = 0.5
        probe.spin_until(lambda: sim_state and abs(sim_state[-1][1].position[1] - target) < 0.05, 60.0,
                         'rotation reaches a good set-point after the bad messages',
                         every=lambda: pubs['sp'].publish(Float64(data=target)))
        assert state_mode(states[-1][1]) == 1.0, 'controller left ACTIVE'
        good = JointTrajectory(joint_names=[contract.JOINT_ROTATION], points=[JointTrajectoryPoint(
            positions=[0.2], time_from_start=Duration(sec=1))])
        # set-points published just before may still be in flight on their own topic (no order
        # across topics): they would replace the trajectory, so it is sent again every 5 s
        sent = {'t': 0.0}

        def send_good():
            if time.monotonic() - sent['t'] > 5.0:
                pubs['traj'].publish(good)
                sent['t'] = time.monotonic()
        probe.spin_until(lambda: abs(sim_state[-1][1].position[1] - 0.2) < 0.05, 90.0, 'a good trajectory',
                         every=send_good)
        elapsed = time.time() - t0
        assert runner.dead_required() is None
        for name in ('controller', 'simulator', 'recorder'):
            log = runner.process(name).log_path.read_text(errors='replace')
            assert 'Traceback' not in log, f'{name}:\n{log[-3000:]}'
            ok, lines = _log_rate_ok(log, elapsed)
            assert ok, f'{name}: {lines} warning lines in {elapsed:.0f} s'
    # the recorder kept every bad message it received and closed a readable bag
    from free_analysis.bag.reader import BagReader
    with BagReader(bag) as r:
        assert r.counts().get(f'{NS}/pressure_cmd', 0) > 100


def test_bad_messages_module_commander_and_regulator(ros_domain, probe, tmp_path):
    q = contract.BENCH_QOS
    specs = [NodeSpec('free_drivers', 'module_commander', 'module_commander', '/module',
                      {'free_channels': [4, 5, 6, 7], 'rate': 20.0}),
             NodeSpec('free_drivers', 'regulator_driver', 'regulator', '', {
                 'backend': 'simulated', 'autostart': True, 'channels': [1], 'sim_profile': 'ideal',
                 'diagnostics_period': 0.25, 'command_timeout': 0.5})]
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    cmd4 = probe.collect(FluidPressure, '/free4/pressure_cmd')
    orient = probe.collect(JointState, '/module/state')
    fb = probe.collect(FluidPressure, '/free1/pressure')
    motion = probe.node.create_publisher(String, '/module/motion', q)
    pressures = probe.node.create_publisher(Float64MultiArray, '/module/pressures', q)
    imu = probe.node.create_publisher(Imu, '/module/imu/data', q)
    reg = probe.node.create_publisher(FluidPressure, '/free1/pressure_cmd', q)
    with GraphRunner(specs, tmp_path / 'logs') as runner:
        probe.spin_until(lambda: probe.subscribed('/module/pressures', 'module_commander')
                         and probe.subscribed('/free1/pressure_cmd', 'regulator') and cmd4 and fb, 60.0, 'nodes up')
        t0 = time.time()
        bad_motions = ['', '   ', 'bogus', 'case2_13 nan', 'case2_13 inf', 'case2_13 -inf', 'case2_13 1 2',
                       'case2_13 abc', 'x' * 100_000, '\u00ff\u2603 ☃', 'vent nan']
        _publish_all(probe, motion, [String(data=s) for s in bad_motions], repeat=2)
        bad_p = [[], [1.0, 2.0, 3.0], [NAN] * 4, [INF, 0.0, 0.0, 0.0], [1.0] * 5, [0.0] * 100_000]
        _publish_all(probe, pressures, [Float64MultiArray(data=v) for v in bad_p], repeat=2)
        _publish_all(probe, imu, _imus(), repeat=2)
        _publish_all(probe, reg, _pressures(), repeat=2)
        _publish_all(probe, reg, _malformed('fp'), repeat=2)

        def mod():
            return diag_values(diags, 'module commander')

        def ch1():
            return diag_values(diags, 'channel 1')

        # 'vent nan' is a valid vent (the pressure is ignored); 'case2_13 1 2' too many fields
        # a malformed motion (dropped_bad_motion) or an unknown name (dropped_unknown_motion: 'bogus', ...)
        probe.spin_until(lambda: int(mod().get('dropped_bad_motion', 0)) + int(mod().get('dropped_unknown_motion', 0))
                         >= 2 * (len(bad_motions) - 1) and int(mod().get('dropped_unknown_motion', 0)) >= 2
                         and int(mod().get('dropped_bad_pressures', 0)) >= 2 * len(bad_p)
                         and int(mod().get('dropped_bad_imu', 0)) >= 2 * 5, 30.0, 'module drops counted')
        probe.spin_until(lambda: int(ch1().get('nan_rejects', 0)) >= 2 * 7, 30.0, 'regulator NaN rejects counted')
        assert runner.dead_required() is None
        # both keep working
        probe.spin_until(lambda: abs(cmd4[-1][1].fluid_pressure - 1000.0) < 1.0, 30.0,
                         'module commands good pressures', every=lambda: pressures.publish(
                             Float64MultiArray(data=[1000.0, 0.0, 0.0, 0.0])))
        probe.spin_until(lambda: abs(fb[-1][1].fluid_pressure - 2 * PSI) < 0.05 * PSI, 30.0,
                         'regulator follows good commands',
                         every=lambda: reg.publish(FluidPressure(fluid_pressure=2 * PSI)))
        elapsed = time.time() - t0
        assert runner.dead_required() is None
        for name in ('module_commander', 'regulator'):
            log = runner.process(name).log_path.read_text(errors='replace')
            assert 'Traceback' not in log, f'{name}:\n{log[-3000:]}'
            ok, lines = _log_rate_ok(log, elapsed)
            assert ok, f'{name}: {lines} warning lines in {elapsed:.0f} s'
            assert max(len(ln) for ln in log.splitlines()) < 2000, f'{name}: a log line carries a whole message'
    assert orient is not None


_FLOOD = r'''
import sys, time, rclpy
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu
from free_common import contract
from free_common.cdr import encode_fluid_pressure, encode_imu
kind, topic, seconds, rate = sys.argv[1], sys.argv[2], float(sys.argv[3]), float(sys.argv[4])
rclpy.init()
node = Node('flood')
if kind == 'cmd':
    pub = node.create_publisher(FluidPressure, topic, contract.BENCH_QOS)
    raw = encode_fluid_pressure(1, 0, b'', float('nan'))
else:
    pub = node.create_publisher(Imu, topic, contract.BENCH_QOS)
    raw = encode_imu(1, 0, b'', (0.0, 0.0, 0.0, 0.0), [0.0] * 9, (0.0, 0.0, 0.0), [0.0] * 9, (0.0, 0.0, 0.0), [0.0] * 9)
time.sleep(2.0)                        # discovery
print('START', time.time(), flush=True)
t0, n = time.monotonic(), 0
while time.monotonic() - t0 < seconds:
    due = int((time.monotonic() - t0) * rate)
    while n < due:
        pub.publish(raw)
        n += 1
    time.sleep(0.0005)
print('END', time.time(), n, flush=True)
'''


@pytest.mark.parametrize('target', ['simulator', 'controller'])
def test_10khz_bad_message_flood_does_not_stop_the_500hz_loop(ros_domain, probe, tmp_path, target):
    import subprocess
    rate, flood_s, flood_hz = 500.0, 4.0, 10_000.0
    cfg = realtime_sim_cfg(record=False, rate=rate, controller={'sensor_timeout': 1.0})
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    states = probe.collect(JointState, f'{NS}/controller/state')
    # rates from topics the flood does not share (the probe cannot take 10 kHz itself)
    sim_st = probe.collect(JointState, f'{NS}/sim/state', raw=True)
    ctl_st = probe.collect(JointState, f'{NS}/controller/state', raw=True)
    sp = probe.node.create_publisher(Float64, f'{NS}/rotation_setpoint', contract.BENCH_QOS)
    from free_common.cdr import decode_stamp

    def stamped_in(msgs, a, b):
        n = 0
        for _, m in msgs:
            s, ns = decode_stamp(m)
            n += a <= s + ns * 1e-9 <= b
        return n

    with GraphRunner(sim_graph(cfg), tmp_path / 'logs') as runner:
        probe.spin_until(lambda: probe.subscribed(f'{NS}/rotation_setpoint', 'controller') and states
                         and state_mode(states[-1][1]) == 1.0, 90.0, 'controller active')
        probe.spin_until(lambda: ctl_st and stamped_in(ctl_st[-50:], time.time() - 1.0, time.time()) > 10, 30.0,
                         'commands', every=lambda: sp.publish(Float64(data=0.5)))
        # baseline: the loop rates on this (shared, loaded) machine just before the flood
        b0 = time.time()
        probe.spin_for(3.0)
        base_sim = stamped_in(sim_st, b0 + 0.5, b0 + 2.5) / 2.0
        base_ctl = stamped_in(ctl_st, b0 + 0.5, b0 + 2.5) / 2.0
        trips = int(diag_values(diags, ': simulator').get('watchdog_trips', 0))
        faults = int(diag_values(diags, 'controller').get('faults', 0))
        kind, topic = ('cmd', f'{NS}/pressure_cmd') if target == 'simulator' else ('imu', f'{NS}/imu/data')
        flood = subprocess.Popen([sys.executable, '-c', _FLOOD, kind, topic, str(flood_s), str(flood_hz)],
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            probe.spin_until(lambda: flood.poll() is not None, 60.0, 'flood finished')
        finally:
            if flood.poll() is None:
                flood.kill()
        out, err = flood.communicate()
        start = float(next(ln.split()[1] for ln in out.splitlines() if ln.startswith('START')))
        end_line = next(ln.split() for ln in out.splitlines() if ln.startswith('END'))
        end, sent = float(end_line[1]), int(end_line[2])
        achieved = sent / (end - start)
        if achieved < 0.5 * flood_hz:
            pytest.skip(f'this machine published only {achieved:.0f} Hz of flood')
        probe.spin_for(1.5)
        a, b = start + 0.5, end - 0.5
        sim_hz = stamped_in(sim_st, a, b) / (b - a)
        ctl_hz = stamped_in(ctl_st, a, b) / (b - a)
        d_sim, d_ctl = diag_values(diags, ': simulator'), diag_values(diags, 'controller')
        counted = int((d_sim if target == 'simulator' else d_ctl).get(
            'rejected_commands' if target == 'simulator' else 'bad_imu_samples', 0))
        # the loops kept their period (margin for two loaded cores) and nothing vented / faulted
        # (before the fix: 1-2 Hz, the watchdog vented)
        assert sim_hz > 0.5 * base_sim, f'simulator: {sim_hz:.0f} Hz during a {achieved:.0f} Hz flood, ' \
            f'{base_sim:.0f} Hz before'
        assert ctl_hz > 0.5 * base_ctl, f'controller: {ctl_hz:.0f} Hz during a {achieved:.0f} Hz flood, ' \
            f'{base_ctl:.0f} Hz before'
        # one trip may be a stall of the loaded machine (test_faults); a starved loop trips every 0.25 s
        assert int(d_sim.get('watchdog_trips', 0)) <= trips + 1, 'the simulator watchdog vented during the flood'
        assert int(d_ctl.get('faults', 0)) <= faults + 1, 'controller faulted (IMU starved) during the flood'
        assert counted >= 0.5 * sent, f'only {counted} of {sent} flood messages counted'
        for name in ('controller', 'simulator'):
            log = runner.process(name).log_path.read_text(errors='replace')
            ok, lines = _log_rate_ok(log, end - start + 5.0)
            assert ok and 'Traceback' not in log, f'{name}: {lines} warning lines\n{log[-2000:]}'
        assert runner.dead_required() is None
