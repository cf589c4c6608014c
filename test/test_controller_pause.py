"""The controller's state after a pause, over real processes.

* A 1 s SIGSTOP/SIGCONT of the controller in the middle of a step, in a running realtime
  sim graph: the integrator must not integrate over the gap (integrating over it gives 0.985 rad for
  a 0.873 rad target), and the first command after it continues from the last before (bumpless:
  within one period of I).
* The regulator's ``p_max`` lowered live through its parameter service (the driver clamps
  below what the controller wants) and restored: the controller must not have wound up to its
  own clamp (10 psi) meanwhile; it holds near the measured pressure + ``saturation_tolerance``.

Both compare against the same graph with the protection switched off (``--set`` of the
controller's read-only parameters), which shows the defect, so the test has teeth.
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time

import pytest

sys.path.insert(0, os.path.dirname(__file__))
from test_lifetime import FrontEnd, graph_pids, rig_simulated  # noqa: E402

pytestmark = pytest.mark.system
PSI = 6894.757
TARGET = 0.873          # rad (50 deg)


class Probe:
    """Set-point publisher and rotation / pressure_cmd / pressure recorder in the test process."""

    def __init__(self, context):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from sensor_msgs.msg import FluidPressure, JointState
        from std_msgs.msg import Float64

        from free_common import contract
        from free_control.loop import STATE_NAMES
        self.node = Node(f'probe_{os.getpid()}', context=context)
        self.rot, self.cmd, self.meas, self.iterm = [], [], [], []
        i_term = STATE_NAMES.index('i_term')
        self.node.create_subscription(JointState, '/free0/controller/state',
                                      lambda m: self.iterm.append((time.monotonic(), m.position[i_term])),
                                      contract.BENCH_QOS)
        self.node.create_subscription(JointState, '/free0/rotation',
                                      lambda m: self.rot.append((time.monotonic(), m.position[0])), contract.BENCH_QOS)
        self.cmd_stamped = []   # (the controller's stamp of the cycle, s; Pa): every command, in order

        def on_cmd(m):
            self.cmd.append((time.monotonic(), m.fluid_pressure))
            self.cmd_stamped.append((m.header.stamp.sec + 1e-9 * m.header.stamp.nanosec, m.fluid_pressure))
        self.node.create_subscription(FluidPressure, '/free0/pressure_cmd', on_cmd, contract.BENCH_QOS)
        self.node.create_subscription(FluidPressure, '/free0/pressure',
                                      lambda m: self.meas.append((time.monotonic(), m.fluid_pressure)),
                                      contract.BENCH_QOS)
        self.pub = self.node.create_publisher(Float64, '/free0/rotation_setpoint', contract.BENCH_QOS)
        self.Float64 = Float64
        self.ex = SingleThreadedExecutor(context=context)
        self.ex.add_node(self.node)
        self.stop = False
        self.th = threading.Thread(target=self._spin, daemon=True)
        self.th.start()

    def _spin(self):
        while not self.stop:
            self.ex.spin_once(timeout_sec=0.01)

    def setpoint(self, value):
        self.pub.publish(self.Float64(data=float(value)))

    def wait(self, cond, timeout, what):
        end = time.monotonic() + timeout
        while not cond():
            assert time.monotonic() < end, f'timed out waiting for {what}'
            time.sleep(0.01)

    def close(self):
        self.stop = True
        self.th.join(5)
        self.ex.shutdown()
        self.node.destroy_node()


def _node_pid(out, name):
    for pid in graph_pids(str(out)):
        if f'__node:={name}' in open(f'/proc/{pid}/cmdline').read().replace('\0', ' '):
            return pid
    raise AssertionError(f'no {name} process')


def _pause_run(ctx, tmp_path, protect: bool, after: float = 4.0):
    out = tmp_path / ('on' if protect else 'off')
    sets = [] if protect else ['--set', 'controller.long_period_factor=1000']
    fe = FrontEnd(['launch', 'sim', '--no-record', '--out', str(out)] + sets)
    probe = Probe(ctx)
    try:
        fe.wait_for(lambda: 'graph running' in fe.text(), 120.0, 'the sim graph running')
        probe.wait(lambda: len(probe.rot) > 50 and probe.pub.get_subscription_count() > 0, 30.0, 'rotation')
        ctl = _node_pid(out, 'controller')
        probe.setpoint(TARGET)
        # mid-step: stop the controller while the FREE is still on its way to the target
        probe.wait(lambda: probe.rot[-1][1] > 0.3 * TARGET, 10.0, 'the step under way')
        os.kill(ctl, signal.SIGSTOP)
        try:
            time.sleep(1.0)
        finally:
            os.kill(ctl, signal.SIGCONT)
        t_cont = time.monotonic()
        # (pressure_cmd, not rotation: the wound-up run may drive the FREE past its fold, and
        # the controller's plant fault then publishes only pressure_cmd and controller/state)
        probe.wait(lambda: probe.cmd[-1][0] > t_cont + after, 30.0, f'{after:g} s after the pause')
        i_after = [v for t, v in probe.iterm if t > t_cont]
        i_final = sorted(v for t, v in probe.iterm if t > t_cont + after - 1.0) or [0.0]
        return max(i_after), i_final[len(i_final) // 2], list(probe.cmd_stamped)

    finally:
        probe.close()
        fe.kill()


def test_controller_pause_does_not_wind_up_the_integrator(rclpy_context, tmp_path):
    """The integral term after the pause never goes far above where it settles (the pressure
    that holds the target, ~3.4 psi): the 1 s gap is not integrated over (Ki e 1 s would add
    ~8 psi), and the controller does not take its own stall for a silent IMU (it faulted).
    The rotation itself is not asserted on: on a loaded machine the realtime simulator's
    own stalls ring the FREE by a few degrees, which is not what this test is about."""
    peak, final, *_ = _pause_run(rclpy_context, tmp_path, protect=True)
    print(f'pause: i_term peak {peak:.0f}, settles {final:.0f} Pa')
    assert final > 1.0 * PSI, f'the controller did not hold the target after the pause (i_term {final:.0f} Pa)'
    assert peak < final + 1.0 * PSI, f'integral overshoot after a 1 s pause: {peak / PSI:.2f} psi, settles at ' \
                                     f'{final / PSI:.2f} psi'
    # the same pause with the gap integrated (protection off) winds up: the test sees the defect
    peak_off, final_off, *_ = _pause_run(rclpy_context, tmp_path, protect=False)
    assert peak_off > final + 3.0 * PSI, (peak_off, final_off, final)


def _sim_gains():
    import yaml
    from ament_index_python.packages import get_package_share_directory
    cfg = os.path.join(get_package_share_directory('free_bringup'), 'config', 'sim.yaml')
    ctl = yaml.safe_load(open(cfg))['controller']
    return float(ctl['kp']), float(ctl['ki']), float(ctl['kd']), float(ctl['rate'])


def test_controller_resumes_bumpless_after_a_freeze(rclpy_context, tmp_path):
    """After a 1 s SIGSTOP mid-step the commands continue from the last one before the stop.

    What the loop guarantees (its PI law, thesis Eq. 3.1, u = Kp e + sum Ki e T): after a
    freeze it holds the last command until a sample received after the freeze is fresh,
    then re-initialises the integral so that the P term of the new error does not step the
    output, and that transfer cycle adds one nominal period of I.  So the first command that
    differs from the last one before the freeze differs by at most Ki |e| T, with |e| at most
    the target plus the sensor's noise (the FREE lies between rest and the target), T = 1/rate.
    (They jumped 23.7 -> 33 kPa: the new error's P term on the held integral.)  Commands are
    told apart by the controller's own stamps, so a late test process cannot merge cycles."""
    kp, ki, kd, rate = _sim_gains()
    assert kd == 0.0          # a PI here (a D term would add Kd times the rate change)
    _peak, _final, cmds = _pause_run(rclpy_context, tmp_path, protect=True, after=0.5)
    gaps = [k for k in range(1, len(cmds)) if cmds[k][0] - cmds[k - 1][0] > 0.5]
    assert len(gaps) == 1, f'expected one gap of the freeze in the command stamps, found {len(gaps)}'
    last = cmds[gaps[0] - 1][1]
    after = [v for _, v in cmds[gaps[0]:]]
    held = next((k for k, v in enumerate(after) if v != last), len(after))
    assert held < len(after), 'no command after the freeze differed from the last one before it'
    first = after[held]
    bound = ki * (TARGET + 0.05) / rate
    print(f'pause: last command {last:.0f} Pa, held for {held} cycles, then {first:.0f} Pa '
          f'(step {first - last:+.0f} Pa, bound Ki |e| T = {bound:.0f} Pa)')
    assert abs(first - last) <= bound, \
        f'a {first - last:+.0f} Pa step at the resume after the freeze ({last:.0f} -> {first:.0f} Pa; ' \
        f'a bumpless transfer adds at most {bound:.0f} Pa)'


def _set_param(ctx, node_name, name, value):
    from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
    from rcl_interfaces.srv import SetParameters
    from rclpy.node import Node
    n = Node(f'param_{os.getpid()}', context=ctx)
    try:
        cli = n.create_client(SetParameters, f'{node_name}/set_parameters')
        assert cli.wait_for_service(timeout_sec=20.0)
        fut = cli.call_async(SetParameters.Request(parameters=[Parameter(
            name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value)))]))
        end = time.monotonic() + 20
        from rclpy.executors import SingleThreadedExecutor
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(n)
        while not fut.done() and time.monotonic() < end:
            ex.spin_once(timeout_sec=0.05)
        ex.shutdown()
        assert fut.done() and fut.result().results[0].successful, fut.result()
    finally:
        n.destroy_node()


def _pmax_run(ctx, tmp_path, protect: bool):
    out = tmp_path / ('on' if protect else 'off')
    sets = [] if protect else ['--set', 'controller.saturation_tolerance=0']
    fe = FrontEnd(['launch', 'rig', '--config', rig_simulated(), '--no-record', '--out', str(out)] + sets)
    probe = Probe(ctx)
    try:
        fe.wait_for(lambda: 'graph running' in fe.text(), 120.0, 'the rig graph running')
        probe.wait(lambda: len(probe.rot) > 20 and probe.pub.get_subscription_count() > 0, 30.0, 'rotation')
        _set_param(ctx, '/regulator', 'p_max', 1.0 * PSI)   # the driver now clamps below the set-point's need
        probe.setpoint(TARGET)
        t0 = time.monotonic()
        probe.wait(lambda: probe.cmd and probe.cmd[-1][0] > t0 + 3.0, 30.0, '3 s of limited commands')
        limited = max(p for t, p in probe.cmd if t > t0 + 1.0)
        t_restore = time.monotonic()
        _set_param(ctx, '/regulator', 'p_max', 10.0 * PSI)
        probe.wait(lambda: probe.cmd[-1][0] > t_restore + 0.3, 30.0, 'commands after the restore')
        first = max(p for t, p in probe.cmd if t_restore < t <= t_restore + 0.3)
        return limited, first
    finally:
        probe.close()
        fe.kill()


def test_controller_does_not_step_to_its_clamp_after_a_driver_limit(rclpy_context, tmp_path):
    limited, first = _pmax_run(rclpy_context, tmp_path, protect=True)
    # capped at measured (<= 1 psi) + saturation_tolerance (0.5 psi), with margin
    assert limited < 2.0 * PSI, f'controller wound up to {limited / PSI:.2f} psi against a 1 psi driver limit'
    # the PI rises towards the ~3.4 psi the target needs; a step would be to the 10 psi clamp
    assert first < 6.0 * PSI, f'controller stepped to {first / PSI:.2f} psi after p_max was restored'
    limited_off, first_off = _pmax_run(rclpy_context, tmp_path, protect=False)
    assert limited_off > 9.0 * PSI and first_off > 9.0 * PSI, (limited_off, first_off)   # the defect, unprotected
