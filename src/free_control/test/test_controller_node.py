"""Controller node in-process, thin adapter only: parameters with ranges, live gains,
handedness at start, and the decode → loop path.  The runtime itself is tested on
free_control.loop.ControlLoop (test_loop.py, test_controller_sensor_watch.py)."""
import math

import pytest
from rclpy.parameter import Parameter

from free_common import cdr
from free_control.controller_node import MODE_ACTIVE, ControllerNode


def _imu(t_ns, phi, rate=0.0):
    sec, nsec = divmod(t_ns, 1_000_000_000)
    return cdr.encode_imu(sec, nsec, b'imu', (0.0, 0.0, math.sin(phi / 2), math.cos(phi / 2)), [0.0] * 9,
                          (0.0, 0.0, rate), [0.0] * 9, (0.0, 0.0, -9.81), [0.0] * 9)


@pytest.fixture
def node(rclpy_context):
    n = ControllerNode(context=rclpy_context, parameter_overrides=[Parameter('trigger', value='sample')])
    yield n
    n.destroy_node()


def test_live_gain_change_reaches_the_pid(node):
    res = node.set_parameters([Parameter('kp', value=20000.0), Parameter('ki', value=1000.0)])
    assert all(r.successful for r in res)
    assert node.control_loop.pid.gains.kp == 20000.0 and node.control_loop.pid.gains.ki == 1000.0


@pytest.mark.parametrize('name,value', [('kp', -1.0), ('ki', 2e9), ('p_max', 1e7), ('anti_windup', 'bogus'),
                                        ('derivative_mode', 'sideways'), ('trigger', 'timer')])
def test_out_of_range_or_read_only_parameters_are_refused(node, name, value):
    before = node.control_loop.pid.gains
    res = node.set_parameters([Parameter(name, value=value)])
    assert not res[0].successful
    assert node.control_loop.pid.gains == before


def test_node_configures_the_loop_from_its_parameters(node):
    loop = node.control_loop
    assert loop.lockstep and loop.sigma == 1.0 and loop.sensor_timeout == pytest.approx(0.5)
    assert loop.pid.gains.kp == 10342.0 and loop.pid.gains.output_max == pytest.approx(10 * 6894.757, rel=1e-6)


def test_decoded_imu_reaches_the_loop_and_malformed_is_dropped(node):
    node._on_imu(b'\x00\x01\x00\x00garbage')          # undecodable CDR: counted by the loop
    assert node.control_loop.bad_samples == 1 and node.control_loop.last_sample_ns is None
    node._on_imu(_imu(1_000_000_000, 0.3))
    assert node.control_loop.mode == MODE_ACTIVE and node.control_loop.last_sample_ns == 1_000_000_000


def test_handedness_contradicting_the_model_is_refused(rclpy_context):
    with pytest.raises(ValueError, match='contradicts'):
        ControllerNode(context=rclpy_context, parameter_overrides=[
            Parameter('winding_handedness', value='right'), Parameter('params_set', value='thesis_sec6_2_40deg')])


def test_right_handed_parameter_set_gives_negative_sigma(rclpy_context):
    n = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('trigger', value='sample'), Parameter('params_set', value='thesis_sec3_2')])
    try:
        assert n.sigma == -1.0 and n.control_loop.sigma == -1.0  # Γ = +40°: pressure rotates negatively
    finally:
        n.destroy_node()


def test_clock_ns_is_the_node_clock(node, rclpy_context):
    """_clock_ns reads the node clock's rcl handle (no Time object per sample): the same
    time as get_clock().now(), on the system clock and with the sim-time override."""
    a = node.get_clock().now().nanoseconds
    b = node._clock_ns()
    c = node.get_clock().now().nanoseconds
    assert a <= b <= c
    sim = ControllerNode(context=rclpy_context, parameter_overrides=[Parameter('trigger', value='sample'),
                                                                     Parameter('use_sim_time', value=True)])
    try:
        assert sim._clock_ns() == sim.get_clock().now().nanoseconds == 0   # no /clock received yet
    finally:
        sim.destroy_node()


def test_sensor_check_takes_samples_queued_for_a_late_loop_thread(node, rclpy_context):
    """Sample trigger: the sensor check (executor) first takes what waits on the IMU
    subscription — here the loop thread never runs (the node is not spun), like a starved
    one — so queued samples count as received, not as silence."""
    import time

    from rclpy.node import Node
    from sensor_msgs.msg import Imu

    from free_common import contract
    src = Node('imu_source', context=rclpy_context)
    try:
        pub = src.create_publisher(Imu, contract.IMU, contract.BENCH_QOS)
        deadline = time.monotonic() + 20
        while pub.get_subscription_count() == 0 and time.monotonic() < deadline:
            time.sleep(0.02)
        assert pub.get_subscription_count() > 0
        pub.publish(_imu(5_000_000_000, 0.2))
        while node.control_loop.last_sample_ns is None and time.monotonic() < deadline:
            node._check_sensor()
            time.sleep(0.02)
        assert node.control_loop.last_sample_ns == 5_000_000_000 and node.mode == MODE_ACTIVE
    finally:
        src.destroy_node()


def test_setpoints_are_clamped_to_what_the_free_can_reach_with_p_max(node):
    """thesis_sec6_2_40deg (the default set): its fold lies below 10 psi, so the range ends
    below 200 deg (the rotation at the fold); with p_max 2 psi it ends where 2 psi holds it
    (the nonlinear model, integrated until it settles at 2 psi)."""
    from std_msgs.msg import Float64

    from free_sim.model import PSI, FreeModel, load_parameter_set
    lo, hi = node.control_loop.rotation_limits
    assert lo == 0.0 and math.radians(90.0) < hi < math.radians(200.0)
    node._on_imu(_imu(1_000_000_000, 0.0))
    node._on_setpoint(Float64(data=1e6))
    assert node.control_loop.reference.target == hi and node.control_loop.clamped_targets == 1
    node._on_setpoint(Float64(data=float('nan')))           # dropped and counted, target kept
    assert node.drops.total == 1 and node.control_loop.reference.target == hi
    assert all(r.successful for r in node.set_parameters([Parameter('p_max', value=2.0 * PSI)]))
    lo2, hi2 = node.control_loop.rotation_limits
    p = load_parameter_set('thesis_sec6_2_40deg')
    m = FreeModel(p)
    for _ in range(2000):
        m.step(2.0 * PSI, 0.002)
    assert lo2 == 0.0 and hi2 == pytest.approx(m.state[1], rel=1e-3)


class _Capture(list):
    """Stands in for a publisher: keeps what is published."""
    def publish(self, raw):
        self.append(raw)


def test_vented_node_keeps_publishing_rotation_and_reference_per_sample(node):
    """~/enable false (the console's VENT ALL) latches FAULT: every later IMU sample is still
    answered with one 0 Pa pressure_cmd and one rotation / reference / state, the rotation
    that sample's (the FREE deflating to rest), the state's last field FAULT."""
    from std_msgs.msg import Float64
    from std_srvs.srv import SetBool

    from free_control.controller_node import MODE_FAULT
    for name in ('pub_cmd', 'pub_rot', 'pub_ref', 'pub_state'):
        setattr(node, name, _Capture())
    node._on_imu(_imu(1_000_000_000, 0.0))
    node._on_setpoint(Float64(data=0.7))
    node._enable(SetBool.Request(data=False), SetBool.Response())
    assert node.mode == MODE_FAULT
    before = {name: len(getattr(node, name)) for name in ('pub_cmd', 'pub_rot', 'pub_ref', 'pub_state')}
    n = 200
    phis = [0.6 * math.exp(-k / 40.0) for k in range(n)]
    stamps = [1_000_000_000 + (k + 1) * 2_000_000 for k in range(n)]
    for t, phi in zip(stamps, phis):
        node._on_imu(_imu(t, phi))
    for name in before:
        assert len(getattr(node, name)) - before[name] == n, name
    cmds = [cdr.decode_fluid_pressure(r) for r in node.pub_cmd[before['pub_cmd']:]]
    assert [s * 1_000_000_000 + ns for s, ns, _ in cmds] == stamps and all(p == 0.0 for *_, p in cmds)
    rots = [cdr.decode_joint_state(r) for r in node.pub_rot[before['pub_rot']:]]
    refs = [cdr.decode_joint_state(r) for r in node.pub_ref[before['pub_ref']:]]
    states = [cdr.decode_joint_state(r) for r in node.pub_state[before['pub_state']:]]
    assert [r[0] for r in rots] == pytest.approx([t * 1e-9 for t in stamps], abs=1e-9)
    assert [r[1][0] for r in rots] == pytest.approx(phis, abs=1e-6)
    assert all(r[1] == (0.7,) and r[2] == (0.0,) for r in refs)      # the set-point resumed on enable
    assert all(st[1][-1] == MODE_FAULT for st in states)


def test_late_setpoint_is_refused_and_counted_in_diagnostics(rclpy_context):
    """command_max_age 0.5 s: a set-point whose DDS source timestamp is 2 s old is refused
    (target unchanged) and counted; a fresh one is taken."""
    import time

    from std_msgs.msg import Float64
    n = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('trigger', value='sample'), Parameter('command_max_age', value=0.5)])
    try:
        n._on_imu(_imu(1_000_000_000, 0.0))
        n._on_setpoint(Float64(data=0.3), {'source_timestamp': time.time_ns()})
        assert n.control_loop.reference.target == pytest.approx(0.3)
        n._on_setpoint(Float64(data=0.9), {'source_timestamp': time.time_ns() - 2_000_000_000})
        assert n.control_loop.reference.target == pytest.approx(0.3)
        assert n.deadline.late == 1 and n.drops.as_dict().get('dropped_late_rotation_setpoint') == 1
    finally:
        n.destroy_node()


def test_link_loss_vent_policy_faults_the_loop(rclpy_context):
    """operator_timeout 0.2 s, policy vent: heard once, then silent → FAULT at the next cycle."""
    import time

    from free_control.controller_node import MODE_FAULT
    n = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('trigger', value='sample'), Parameter('operator_timeout', value=0.2)])
    try:
        for name in ('pub_cmd', 'pub_rot', 'pub_ref', 'pub_state'):
            setattr(n, name, _Capture())
        n._on_imu(_imu(1_000_000_000, 0.0))
        n.link.heartbeat(time.monotonic() - 0.5)      # the last heartbeat 0.5 s ago
        n._on_imu(_imu(1_002_000_000, 0.0))
        assert n.mode == MODE_FAULT and n.link.losses == 1
        assert 'operator heartbeat' in n.control_loop.last_fault
    finally:
        n.destroy_node()
