"""Every node's parameters through the real rcl_interfaces services.

For each node (simulator, controller, pressure schedule, regulator driver, an IMU driver,
module commander, recorder, player) a client node walks the parameters the way
``ros2 param`` does — ``list_parameters``, ``describe_parameters``, ``get_parameters``,
``set_parameters``, ``set_parameters_atomically`` over DDS — and checks, per parameter:

* ``read_only`` in its descriptor → a set is refused with a reason and the value stays;
* ``use_sim_time`` (rclpy's own, fixed once the node runs: ``free_common.params.fix_use_sim_time``,
  installed by ``run_node`` and here as there) → a change is refused with a reason;
* otherwise it is live → the set succeeds, ``get`` returns the new value and the node's
  runtime shows the effect (a probe of the running node; a live parameter without a probe
  fails this test, so a new parameter cannot be added without deciding);
* a double parameter also takes an integer (``ros2 param set … kp 100``), stored as double;
* an atomic batch of a live and a read-only parameter is refused as a whole.

The nodes run in this process (their effect is probed on the Python objects) but every
parameter request goes through the real parameter services of rclpy over Fast DDS.
"""
import math
import threading
import time

import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.parameter import Parameter

from free_common.units import PSI

T_SVC = 10.0


# ------------------------------------------------------------------ probes of the running nodes
def _gain(attr, conv=lambda v: v):
    return lambda n: conv(getattr(n.control_loop.pid.gains, attr))


def _chan(attr):
    return lambda n: getattr(n.bank[n.bank.channels[0]], attr)


def _lim(attr):
    return lambda n: getattr(n.bank[n.bank.channels[0]].limiter, attr)


PROBES = {
    'simulator': {'p_max': lambda n: n.stepper.p_max, 'command_timeout': lambda n: n.command_timeout,
                  'lockstep_warn_after': lambda n: n.lockstep_warn_after},
    'controller': {
        'kp': _gain('kp'), 'ki': _gain('ki'), 'kd': _gain('kd'), 'p_max': _gain('output_max'),
        'anti_windup': _gain('anti_windup', lambda v: v.value),
        'derivative_mode': _gain('derivative_mode', lambda v: v.value),
        'derivative_filter_time_constant': _gain('derivative_filter_time_constant'),
        'tracking_time_constant': _gain('tracking_time_constant', lambda v: v or 0.0),
        'i_min': _gain('i_min'), 'i_max': _gain('i_max'), 'feedforward_gain': _gain('feedforward_gain'),
        'sensor_timeout': lambda n: n.control_loop.sensor_timeout},
    'pressure_schedule': {},
    'regulator': {'p_max': _lim('p_max'), 'v_max': _lim('v_max'), 'command_timeout': _chan('timeout'),
                  # read by the loop every cycle (_loop / _daq_failure), so the stored value is the effect
                  'frame_id': lambda n: n._p('frame_id'), 'max_daq_errors': lambda n: n._p('max_daq_errors')},
    'bno055_imu': {'frame_id': lambda n: n.frame_id, 'data_timeout': lambda n: n.data_timeout,
                   'reopen_after': lambda n: n.reopen_after,
                   'orientation_covariance': lambda n: n.cov['orientation'],
                   'angular_velocity_covariance': lambda n: n.cov['angular_velocity'],
                   'linear_acceleration_covariance': lambda n: n.cov['linear_acceleration']},
    'module_commander': {'ramp_rate': lambda n: n.cmd.ramp_rate, 'motion_pressure': lambda n: n.motion_pressure,
                         'rest_pressure': lambda n: n.rest_pressure,
                         'orientation_relative': lambda n: n.relative, 'motion': lambda n: n.cmd.motion},
    'recorder': {},
    'free_player': {},
}

# values for live parameters where "another valid value" needs domain knowledge
VALUES = {
    'controller': {'anti_windup': 'back_calculation', 'i_min': 100.0, 'i_max': 5.0 * PSI, 'p_max': 8.0 * PSI,
                   'tracking_time_constant': 0.05, 'derivative_filter_time_constant': 0.01,
                   'feedforward_gain': 0.5, 'sensor_timeout': 0.5},
    'simulator': {'p_max': 8.0 * PSI, 'command_timeout': 0.5},
    'regulator': {'p_max': 5.0 * PSI, 'v_max': 0.5, 'command_timeout': 0.5},
    'module_commander': {'motion': 'vent', 'motion_pressure': 4.0 * PSI, 'rest_pressure': 1.0 * PSI},
}


# ------------------------------------------------------------------ the nodes
def _make(name, ctx, tmp_path):
    from free_common.params import fix_use_sim_time
    node = _construct(name, ctx, tmp_path)
    fix_use_sim_time(node)     # as run_node does for every bench node
    return node


def _construct(name, ctx, tmp_path):
    if name == 'simulator':
        from free_sim.simulator_node import SimulatorNode
        return SimulatorNode(context=ctx)
    if name == 'controller':
        from free_control.controller_node import ControllerNode
        return ControllerNode(context=ctx)
    if name == 'pressure_schedule':
        from free_control.pressure_schedule_node import PressureScheduleNode
        return PressureScheduleNode(context=ctx)
    if name == 'regulator':
        from free_drivers.regulator.node import RegulatorNode
        return RegulatorNode(context=ctx, parameter_overrides=[
            Parameter('backend', value='simulated'), Parameter('autostart', value=True)])
    if name == 'bno055_imu':
        from free_drivers.bno055.node import Bno055Node
        return Bno055Node(context=ctx, parameter_overrides=[
            Parameter('port', value=str(tmp_path / 'no-such-tty'))])
    if name == 'module_commander':
        from free_drivers.module.node import ModuleNode
        return ModuleNode(context=ctx)
    if name == 'recorder':
        from free_recording.recorder import RecorderNode
        return RecorderNode(context=ctx, parameter_overrides=[
            Parameter('bag_path', value=str(tmp_path / 'rec')), Parameter('topics', value=['/free0/pressure'])])
    if name == 'free_player':
        from free_analysis.bag import synth as sb
        from free_analysis.bag.writer import BagWriter
        from free_recording.player import PlayerNode
        with BagWriter(tmp_path / 'play') as w:
            w.add('/free0/pressure', sb.FLUID_PRESSURE, 1, sb.encode_fluid_pressure(1, 1.0))
        player = PlayerNode(tmp_path / 'play', context=ctx)
        player.node._free_owner = player
        return player.node
    raise KeyError(name)


class Walker:
    """A client node with rclpy's AsyncParameterClient (the services ros2 param uses)."""

    def __init__(self, ctx, target):
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter_client import AsyncParameterClient
        self.target = target
        self.node = Node('param_walker', context=ctx)
        self.client = AsyncParameterClient(self.node, target.get_fully_qualified_name())
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self.executor.add_node(target)
        self._stop = False
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()
        assert self.client.wait_for_services(timeout_sec=T_SVC), 'parameter services not discovered'

    def _spin(self):
        while not self._stop:
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, future):
        deadline = time.monotonic() + T_SVC
        while not future.done():
            assert time.monotonic() < deadline, 'parameter service did not answer'
            time.sleep(0.005)
        return future.result()

    def close(self):
        self._stop = True
        self.thread.join(5.0)
        self.executor.remove_node(self.target)
        self.node.destroy_node()


def _value(msg_value):
    from rclpy.parameter import parameter_value_to_python
    return parameter_value_to_python(msg_value)


def _choices(desc):
    c = desc.additional_constraints
    return [x.strip() for x in c[len('one of: '):].split(',')] if c.startswith('one of: ') else []


def _other(desc, value):
    """Another value of the same type (inside the range, another choice if there are choices)."""
    t = desc.type
    if t == ParameterType.PARAMETER_BOOL:
        return not value
    if t == ParameterType.PARAMETER_INTEGER:
        hi = desc.integer_range[0].to_value if desc.integer_range else value + 1
        return value + 1 if value + 1 <= hi else value - 1
    if t == ParameterType.PARAMETER_DOUBLE:
        if desc.floating_point_range:
            r = desc.floating_point_range[0]
            cand = value * 1.5 if value > 0 else (value + 1.0 if value < 0 else 0.5)
            return min(max(cand, r.from_value), r.to_value) if cand != r.to_value else (r.from_value + value) / 2
        return value + 1.0
    if t == ParameterType.PARAMETER_STRING:
        others = [c for c in _choices(desc) if c != value]
        return others[0] if others else value + '_x'
    if t == ParameterType.PARAMETER_DOUBLE_ARRAY:
        return [float(x) + 0.5 for x in value]
    if t == ParameterType.PARAMETER_INTEGER_ARRAY:
        return [int(x) + 1 for x in value]
    if t == ParameterType.PARAMETER_STRING_ARRAY:
        return list(value) + ['x']
    if t == ParameterType.PARAMETER_BOOL_ARRAY:
        return [not x for x in value]
    raise AssertionError(f'unhandled parameter type {t}')


def _same(a, b):
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, float) or isinstance(b, float):
        return math.isclose(float(a), float(b), rel_tol=1e-9, abs_tol=1e-12)
    return a == b


@pytest.mark.timeout(120)
@pytest.mark.parametrize('name', list(PROBES))
def test_every_parameter_is_applied_live_or_refused(rclpy_context, tmp_path, name):
    target = _make(name, rclpy_context, tmp_path)
    w = Walker(rclpy_context, target)
    try:
        c = w.client
        names = list(w.call(c.list_parameters()).result.names)
        assert 'use_sim_time' in names and len(names) >= 2
        descs = {d.name: d for d in w.call(c.describe_parameters(names)).descriptors}
        values = dict(zip(names, (_value(v) for v in w.call(c.get_parameters(names)).values)))
        probes = PROBES[name]
        live, fixed, problems = [], [], []
        for pname in names:
            d, v = descs[pname], values[pname]
            if pname == 'use_sim_time':   # the graph's clock: fixed while the node runs
                res = w.call(c.set_parameters([Parameter(pname, value=not v)])).results[0]
                after = _value(w.call(c.get_parameters([pname])).values[0])
                if res.successful or 'use_sim_time' not in res.reason or after != v \
                        or target.get_clock().ros_time_is_active != v:
                    problems.append(f'use_sim_time: set to {not v} answered {res.successful} {res.reason!r}, '
                                    f'get {after!r}')
                continue
            if d.read_only:
                fixed.append(pname)
                res = w.call(c.set_parameters([Parameter(pname, value=_other(d, v))])).results[0]
                after = _value(w.call(c.get_parameters([pname])).values[0])
                if res.successful or not res.reason or not _same(after, v):
                    problems.append(f'{pname}: read_only but set answered {res.successful} {res.reason!r}')
                continue
            live.append(pname)
            if pname not in probes:
                problems.append(f'{pname}: not read_only and no probe of its effect (apply it live and add a '
                                'probe here, or declare it read_only)')
                continue
            new = VALUES.get(name, {}).get(pname, _other(d, v))
            res = w.call(c.set_parameters([Parameter(pname, value=new)])).results[0]
            got = _value(w.call(c.get_parameters([pname])).values[0])
            if not res.successful or not _same(got, new):
                problems.append(f'{pname}: live set to {new!r} answered {res.successful} {res.reason!r}, get {got!r}')
                continue
            if not _same(probes[pname](target), new):
                problems.append(f'{pname}: set to {new!r} but the node runs with {probes[pname](target)!r}')
            if d.type == ParameterType.PARAMETER_DOUBLE:   # `ros2 param set … NAME 2` sends an INTEGER
                iv = int(new) if int(new) != 0 or new == 0 else 1
                if d.floating_point_range and not (d.floating_point_range[0].from_value <= iv
                                                   <= d.floating_point_range[0].to_value):
                    continue
                res = w.call(c.set_parameters([Parameter(pname, Parameter.Type.INTEGER, iv)])).results[0]
                msg = w.call(c.get_parameters([pname])).values[0]
                if not res.successful or msg.type != ParameterType.PARAMETER_DOUBLE or msg.double_value != iv:
                    problems.append(f'{pname}: integer {iv} answered {res.successful} {res.reason!r}, '
                                    f'stored as type {msg.type}')
                elif not _same(probes[pname](target), float(iv)):
                    problems.append(f'{pname}: integer {iv} accepted but the node runs with {probes[pname](target)!r}')
        assert not problems, f'{name}:\n  ' + '\n  '.join(problems)
        assert 'start_type_description_service' in fixed
        # an atomic batch with a read-only parameter is refused as a whole
        lv = live
        if lv and fixed:
            p_live, p_fixed = lv[0], [p for p in fixed if p != 'start_type_description_service'][0] \
                if len(fixed) > 1 else fixed[0]
            before = _value(w.call(c.get_parameters([p_live])).values[0])
            before_probe = probes[p_live](target)
            new = _other(descs[p_live], before)
            res = w.call(c.set_parameters_atomically([
                Parameter(p_live, value=new),
                Parameter(p_fixed, value=_other(descs[p_fixed], values[p_fixed]))])).result
            assert not res.successful and res.reason
            assert _same(_value(w.call(c.get_parameters([p_live])).values[0]), before)
            assert _same(probes[p_live](target), before_probe)
    finally:
        w.close()
        target.destroy_node()


def test_controller_atomic_gain_and_rate_is_refused_and_the_loop_keeps_its_rate(rclpy_context):
    """{kp, rate=100} set atomically must be refused: accepting it would leave the loop at 500 Hz."""
    from free_control.controller_node import ControllerNode
    target = ControllerNode(context=rclpy_context)
    w = Walker(rclpy_context, target)
    try:
        res = w.call(w.client.set_parameters_atomically([Parameter('kp', value=20000.0),
                                                         Parameter('rate', value=100.0)])).result
        assert not res.successful and 'read-only' in res.reason
        vals = w.call(w.client.get_parameters(['kp', 'rate'])).values
        assert (vals[0].double_value, vals[1].double_value) == (10342.0, 500.0)
        assert target.control_loop.pid.gains.kp == 10342.0
    finally:
        w.close()
        target.destroy_node()


def test_integer_overrides_for_double_parameters_are_converted(rclpy_context):
    """`-p kp:=100`, `--set controller.kp=20000`, `rotation_axis:=[0,0,1]` used to abort start-up."""
    from free_control.controller_node import ControllerNode
    n = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('kp', Parameter.Type.INTEGER, 100),
        Parameter('rotation_axis', Parameter.Type.INTEGER_ARRAY, [0, 0, 1]),
        Parameter('sensor_timeout', Parameter.Type.INTEGER, 2)])
    try:
        assert n.get_parameter('kp').type_ == Parameter.Type.DOUBLE and n.control_loop.pid.gains.kp == 100.0
        assert n.get_parameter('rotation_axis').type_ == Parameter.Type.DOUBLE_ARRAY
        assert n.control_loop.sensor_timeout == 2.0
    finally:
        n.destroy_node()
