"""regulator_driver as a process with the simulated backend (real rclpy + DDS + lifecycle).

"0 V" is observed from outside through the simulated backend's ``sim_volts_log`` — one
line per AO value actually written (and the final 0 V at close) — and through the
published feedback pressure.
"""
import math
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import FluidPressure

from free_common import contract
from free_common.units import PSI

pytestmark = pytest.mark.system
WAIT = 30.0      # s: generous (shared 2-core machine); a condition ends each wait early
FS = 145 * PSI
AO_LSB_PA = 20.0 / 4096 / 10.0 * FS


def volts_log(path):
    """[(channel, volts, event)] from the simulated backend's log."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return [(int(c), float(v), e) for _, c, v, e in (ln.split() for ln in text.splitlines() if ln.strip())]


def last_volts(path, ch=0):
    rows = [r for r in volts_log(path) if r[0] == ch]
    return rows[-1] if rows else None


def base_params(tmp_path, **kw):
    p = {'backend': 'simulated', 'autostart': True, 'channels': [0], 'sim_profile': 'ideal',
         'sim_volts_log': str(tmp_path / 'volts.log'), 'diagnostics_period': 0.25}
    p.update(kw)
    return p


class Commander:
    """Publishes pressure_cmd on /free0 at 50 Hz from the probe node."""

    def __init__(self, probe, value):
        self.value = value
        self.pub = probe.node.create_publisher(FluidPressure, '/free0/pressure_cmd', contract.BENCH_QOS)
        self.timer = probe.node.create_timer(0.02, self._tick)

    def _tick(self):
        if self.value is not None:
            m = FluidPressure()
            m.fluid_pressure = float(self.value)
            self.pub.publish(m)


def stamp(msg) -> float:
    return msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9


def pressure_now(msgs):
    return msgs[-1][1].fluid_pressure if msgs else None


def set_param(probe, name, value):
    pv = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=float(value))
    req = SetParameters.Request(parameters=[Parameter(name=name, value=pv)])
    return probe.call(SetParameters, '/regulator/set_parameters', req).results[0]


def test_clamps_nan_negative_and_parameter_ranges(spawn, probe, diag, tmp_path):
    pressure = probe.collect(FluidPressure, '/free0/pressure')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    node = spawn('regulator_driver', base_params(tmp_path))
    cmd = Commander(probe, 20 * PSI)                                 # above p_max = 10 psi
    probe.spin_until(lambda: pressure and abs(pressure_now(pressure) - 10 * PSI) < AO_LSB_PA, WAIT,
                     'pressure clamped at p_max')
    probe.spin_until(lambda: int(diag(diags, 'channel 0').get('pa_clamps', '0')) > 0, WAIT, 'pa_clamps')
    assert max(v for c, v, _ in volts_log(tmp_path / 'volts.log')) <= 10 * PSI / FS * 10 + AO_LSB_PA / FS * 10
    cmd.value = math.nan
    probe.spin_until(lambda: int(diag(diags, 'channel 0').get('nan_rejects', '0')) > 5, WAIT, 'nan_rejects')
    cmd.value = -3000.0
    probe.spin_until(lambda: pressure_now(pressure) < 100.0, WAIT, 'negative command → 0 Pa')
    probe.spin_until(lambda: int(diag(diags, 'channel 0').get('negative_clamps', '0')) > 0, WAIT,
                     'negative_clamps')
    # volt clamp tighter than the Pa clamp, changed at run time; out-of-range sets refused
    assert set_param(probe, 'v_max', 0.3).successful
    assert not set_param(probe, 'p_max', -1.0).successful
    assert not set_param(probe, 'p_max', 200 * PSI).successful
    assert not set_param(probe, 'v_max', 12.0).successful
    cmd.value = 8 * PSI
    probe.spin_until(lambda: abs(pressure_now(pressure) - 0.3 / 10 * FS) < AO_LSB_PA, WAIT,
                     'pressure clamped by v_max')
    probe.spin_until(lambda: int(diag(diags, 'channel 0').get('volt_clamps', '0')) > 0, WAIT, 'volt_clamps')
    assert 'Traceback' not in node.log()


COMMANDER = textwrap.dedent('''
    import rclpy, time
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure
    from free_common import contract
    rclpy.init()
    n = Node('killable_commander')
    pub = n.create_publisher(FluidPressure, '/free0/pressure_cmd', contract.BENCH_QOS)
    def tick():
        m = FluidPressure(); m.fluid_pressure = 5 * 6894.757293168361; pub.publish(m)
    n.create_timer(0.02, tick)
    rclpy.spin(n)
''')


def test_watchdog_vents_after_commander_sigkill(spawn, probe, diag, tmp_path):
    pressure = probe.collect(FluidPressure, '/free0/pressure')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    spawn('regulator_driver', base_params(tmp_path, sim_profile='enfield_tr'))
    commander = subprocess.Popen([sys.executable, '-c', COMMANDER])
    try:
        probe.spin_until(lambda: pressure and abs(pressure_now(pressure) - 5 * PSI) < AO_LSB_PA, WAIT,
                         'pressure from the commander')
        # a loaded machine can starve the commander past command_timeout once (a real trip):
        # count the trip the kill causes, not the trips since start
        trips_before = int(diag(diags, 'channel 0').get('watchdog_trips', '0'))
        commander.send_signal(signal.SIGKILL)
        commander.wait(WAIT)
        t_kill = time.time()
        probe.spin_until(lambda: pressure_now(pressure) < 50.0, WAIT, 'watchdog venting')
        # the driver's stamp (its publish time), not the arrival here: measures the driver
        vented_at = next(stamp(m) for _, m in pressure if stamp(m) > t_kill and m.fluid_pressure < 50.0)
        assert vented_at - t_kill < 2.0
        assert last_volts(tmp_path / 'volts.log')[1] == 0.0
        probe.spin_until(lambda: int(diag(diags, 'channel 0').get('watchdog_trips', '0')) > trips_before, WAIT,
                         'trip count')
        assert diag(diags, 'channel 0')['watchdog_venting'] == 'True'
    finally:
        if commander.poll() is None:
            commander.kill()


def _state(probe):
    return probe.call(GetState, '/regulator/get_state', GetState.Request()).current_state.id


def _change(probe, transition_id):
    return probe.call(ChangeState, '/regulator/change_state',
                      ChangeState.Request(transition=Transition(id=transition_id))).success


def test_zero_volts_on_deactivate_and_reactivate(spawn, probe, tmp_path):
    pressure = probe.collect(FluidPressure, '/free0/pressure')
    spawn('regulator_driver', base_params(tmp_path))
    cmd = Commander(probe, 4 * PSI)
    probe.spin_until(lambda: pressure and abs(pressure_now(pressure) - 4 * PSI) < AO_LSB_PA, WAIT, 'pressure')
    assert _state(probe) == State.PRIMARY_STATE_ACTIVE
    assert last_volts(tmp_path / 'volts.log')[1] > 0.2
    assert _change(probe, Transition.TRANSITION_DEACTIVATE)
    assert _state(probe) == State.PRIMARY_STATE_INACTIVE
    assert last_volts(tmp_path / 'volts.log')[1] == 0.0
    t_off = time.time()
    probe.spin_for(0.6)                        # commands keep coming, but nothing is written
    assert last_volts(tmp_path / 'volts.log')[1] == 0.0
    assert not [m for _, m in pressure if stamp(m) > t_off]  # lifecycle publisher is inactive
    assert _change(probe, Transition.TRANSITION_ACTIVATE)
    probe.spin_until(lambda: last_volts(tmp_path / 'volts.log')[1] > 0.2, WAIT, 'output after activate')
    assert _change(probe, Transition.TRANSITION_DEACTIVATE)
    assert _change(probe, Transition.TRANSITION_CLEANUP)
    assert _state(probe) == State.PRIMARY_STATE_UNCONFIGURED
    assert volts_log(tmp_path / 'volts.log')[-1] == (0, 0.0, 'close')
    cmd.value = None


def test_zero_volts_on_sigterm_and_sigint(spawn, probe, tmp_path):
    for sig in (signal.SIGTERM, signal.SIGINT):
        log = tmp_path / f'volts-{sig.name}.log'
        probe.collect(FluidPressure, '/free0/pressure', key=sig.name)
        node = spawn('regulator_driver', base_params(tmp_path, sim_volts_log=str(log)), name=sig.name)
        cmd = Commander(probe, 6 * PSI)
        probe.spin_until(lambda log=log: (last_volts(log) or (0, 0.0, ''))[1] > 0.3, WAIT, 'output volts > 0')
        cmd.value = 6 * PSI                        # still commanding when the signal arrives
        node.signal(sig)
        assert node.wait(10.0) == 0
        assert volts_log(log)[-1] == (0, 0.0, 'close')
        writes = [r for r in volts_log(log) if r[2] == 'write']
        assert writes[-1][1] == 0.0                # 0 V written before the DAQ was closed
        assert '0 V written' in node.log() and 'Traceback' not in node.log()
        cmd.value = None
        probe.node.destroy_timer(cmd.timer)


def test_missing_nidaqmx_driver_clear_error_and_node_stays_up(spawn, probe, diag):
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    node = spawn('regulator_driver', {'backend': 'nidaqmx', 'autostart': True, 'channels': [0, 1, 2, 3],
                                      'diagnostics_period': 0.25})
    probe.spin_until(lambda: 'NI-DAQmx' in node.log(), WAIT, 'the NI-DAQmx error')
    assert _state(probe) == State.PRIMARY_STATE_UNCONFIGURED
    assert not _change(probe, Transition.TRANSITION_CONFIGURE)      # still refuses, still alive
    assert node.alive() and _state(probe) == State.PRIMARY_STATE_UNCONFIGURED
    log = node.log()
    assert 'backend:=simulated' in log and 'driver' in log and 'Traceback' not in log
    probe.spin_until(lambda: 'NI-DAQmx' in diag(diags, 'driver').get('_message', ''), WAIT, 'diag message')
    assert diag(diags, 'driver')['_level'] == DiagnosticStatus.ERROR
    node.signal(signal.SIGTERM)
    assert node.wait(10.0) == 0


# ------------------------------------------------------------------ in-process (fast paths)
def _node(ctx, **params):
    from rclpy.parameter import Parameter as P

    from free_drivers.regulator.node import RegulatorNode
    return RegulatorNode(context=ctx, parameter_overrides=[P(k, value=v) for k, v in params.items()])


def test_rig_run_refuses_simulated_backend_unless_explicit(rclpy_context):
    from rclpy.lifecycle import TransitionCallbackReturn as R
    n = _node(rclpy_context, backend='simulated', rig_run=True)
    try:
        assert n.trigger_configure() == R.FAILURE
        assert 'rig run' in n.last_error and n.backend is None
    finally:
        n.destroy_node()
    n = _node(rclpy_context, backend='simulated', rig_run=True, allow_simulated_backend=True)
    try:
        assert n.trigger_configure() == R.SUCCESS
        assert n.trigger_shutdown() == R.SUCCESS and n.backend is None
    finally:
        n.destroy_node()


@pytest.mark.parametrize('params,match', [
    (dict(channels=[4]), 'need an entry for channel 4'),
    (dict(channels=[0], p_max=100 * PSI, full_scale_pa=50 * PSI), 'p_max'),   # p_max beyond full scale
    (dict(channels=[0, 1], ao_channels=['Dev1/ao0', 'Dev1/ao0'], ai_channels=['', '']), 'repeat'),
])
def test_configuration_errors_are_reported(rclpy_context, params, match):
    from rclpy.lifecycle import TransitionCallbackReturn as R
    n = _node(rclpy_context, backend='simulated', **params)
    try:
        assert n.trigger_configure() == R.FAILURE
        assert match in n.last_error
    finally:
        n.destroy_node()


def test_out_of_range_parameter_refused_at_start(rclpy_context):
    from rclpy.exceptions import InvalidParameterValueException
    with pytest.raises(InvalidParameterValueException):
        _node(rclpy_context, command_timeout=0.0)
    with pytest.raises(InvalidParameterValueException):
        _node(rclpy_context, backend='labview')


NAMED_COMMANDER = textwrap.dedent('''
    import sys, rclpy
    from rclpy.node import Node
    from sensor_msgs.msg import FluidPressure
    from free_common import contract
    rclpy.init()
    n = Node(sys.argv[1], namespace='/free0')
    pub = n.create_publisher(FluidPressure, '/free0/pressure_cmd', contract.BENCH_QOS)
    value = float(sys.argv[2])
    def tick():
        m = FluidPressure(); m.fluid_pressure = value; pub.publish(m)
    n.create_timer(0.02, tick)
    rclpy.spin(n)
''')


def test_only_the_command_source_drives_the_regulator(spawn, probe, diag, tmp_path):
    """A node that appears after launch and publishes p_max on pressure_cmd must not drive the
    AO: the driver refuses the channel's commands while it publishes (vents on its watchdog),
    says so in /diagnostics, and follows its command source again once it has gone."""
    pressure = probe.collect(FluidPressure, '/free0/pressure')
    diags = probe.collect(DiagnosticArray, '/diagnostics')
    spawn('regulator_driver', base_params(tmp_path, command_source='/free0/controller', command_timeout=0.25))
    procs = [subprocess.Popen([sys.executable, '-c', NAMED_COMMANDER, 'controller', str(2 * PSI)])]
    try:
        probe.spin_until(lambda: pressure and abs(pressure_now(pressure) - 2 * PSI) < AO_LSB_PA, WAIT,
                         'pressure from the command source')
        procs.append(subprocess.Popen([sys.executable, '-c', NAMED_COMMANDER, 'intruder', str(10 * PSI)]))
        t_intruder = time.time()
        probe.spin_until(lambda: 'intruder' in diag(diags, 'channel 0').get('foreign_publishers', '')
                         and int(diag(diags, 'channel 0').get('refused_commands', '0')) > 10, WAIT,
                         'the intruder refused, in /diagnostics')
        probe.spin_until(lambda: pressure_now(pressure) < 50.0, WAIT, 'the channel vented')
        assert diag(diags, 'channel 0')['command_source'] == '/free0/controller'
        assert diag(diags, 'channel 0')['_level'] == DiagnosticStatus.WARN
        # never above what the command source asked for (the AO, from the simulated backend's log)
        assert max(m.fluid_pressure for _, m in pressure if stamp(m) > t_intruder) < 2 * PSI + AO_LSB_PA
        procs[1].send_signal(signal.SIGINT)
        procs[1].wait(WAIT)
        probe.spin_until(lambda: abs(pressure_now(pressure) - 2 * PSI) < AO_LSB_PA, WAIT,
                         'the command source followed again')
        probe.spin_until(lambda: diag(diags, 'channel 0').get('foreign_publishers', 'x') == '', WAIT,
                         'the intruder gone from /diagnostics')
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
                p.wait(WAIT)
