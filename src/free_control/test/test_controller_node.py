"""Controller node in-process: parameters with ranges, live gains, zeroing, handedness."""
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
    assert node.pid.gains.kp == 20000.0 and node.pid.gains.ki == 1000.0


@pytest.mark.parametrize('name,value', [('kp', -1.0), ('ki', 2e9), ('p_max', 1e7), ('anti_windup', 'bogus'),
                                        ('derivative_mode', 'sideways'), ('trigger', 'timer')])
def test_out_of_range_or_read_only_parameters_are_refused(node, name, value):
    before = node.pid.gains
    res = node.set_parameters([Parameter(name, value=value)])
    assert not res[0].successful
    assert node.pid.gains == before


def test_zero_captured_at_activation_and_command_clamped(node):
    node._on_imu(_imu(1_000_000_000, 0.3))          # FREE already twisted 0.3 rad at start
    assert node.mode == MODE_ACTIVE
    assert node.phi == pytest.approx(0.0)           # zeroed there
    node.reference.set_setpoint(1.0, math.radians(90.0))
    for k in range(1, 200):
        node._on_imu(_imu(1_000_000_000 + k * 2_000_000, 0.3))
    assert node.phi == pytest.approx(0.0)
    assert 0.0 < node.pid.state.output <= node.pid.gains.output_max


def test_malformed_imu_is_dropped_and_counted(node):
    node._on_imu(b'\x00\x01\x00\x00garbage')
    node._on_imu(_imu(1_000_000_000, float('nan')))
    assert node.bad_samples == 2
    assert node.last_sample_ns is None


def test_handedness_contradicting_the_model_is_refused(rclpy_context):
    with pytest.raises(ValueError, match='contradicts'):
        ControllerNode(context=rclpy_context, parameter_overrides=[
            Parameter('winding_handedness', value='right'), Parameter('params_set', value='thesis_sec6_2_40deg')])


def test_right_handed_free_is_driven_with_positive_pressure_towards_negative_rotation(rclpy_context):
    n = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('trigger', value='sample'), Parameter('params_set', value='thesis_sec3_2')])
    assert n.sigma == -1.0  # Γ = +40°: pressure rotates negatively
    n._on_imu(_imu(1_000_000_000, 0.0))
    n.reference.set_setpoint(1.0, math.radians(-30.0))
    n._on_imu(_imu(1_002_000_000, 0.0))
    assert n.pid.state.output > 0.0
    n.destroy_node()
