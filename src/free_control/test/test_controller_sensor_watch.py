"""The controller's IMU-silence fault, in process and without timing: callbacks are called
directly, the silence is made by ageing the last reception time."""
import pytest

from free_common.cdr import encode_imu

ZERO9 = [0.0] * 9


def _imu_raw(sec: int) -> bytes:
    return encode_imu(sec, 0, b'imu', (0.0, 0.0, 0.0, 1.0), ZERO9, (0.0, 0.0, 0.0), ZERO9,
                      (0.0, 0.0, 9.81), ZERO9)


@pytest.fixture
def controller(rclpy_context):
    from free_control.controller_node import ControllerNode
    node = ControllerNode(context=rclpy_context)
    yield node
    node.destroy_node()


def _age_last_sample(node, seconds: float):
    node.last_sample_rx = node.get_clock().now().nanoseconds - int(seconds * 1e9)


def test_own_stall_is_not_a_sensor_fault(controller):
    """After this process stalls, the overdue tick runs before the queued samples: no fault."""
    from free_control.controller_node import MODE_ACTIVE
    c = controller
    c._on_imu(_imu_raw(1))
    assert c.mode == MODE_ACTIVE
    _age_last_sample(c, 5 * c.sensor_timeout)    # looks silent: the samples are still queued
    c._on_timer()
    assert c.mode == MODE_ACTIVE
    c._on_imu(_imu_raw(2))                        # the executor takes the queued sample
    c._on_timer()
    c._on_timer()
    assert c.mode == MODE_ACTIVE and c.faults == 0


def test_silent_sensor_faults_on_the_next_tick(controller):
    from free_control.controller_node import MODE_ACTIVE, MODE_FAULT
    c = controller
    c._on_imu(_imu_raw(1))
    _age_last_sample(c, 5 * c.sensor_timeout)
    c._on_timer()
    assert c.mode == MODE_ACTIVE
    c._on_timer()                                 # still nothing: the sensor really is silent
    assert c.mode == MODE_FAULT and c.faults == 1
    c._on_imu(_imu_raw(2))                        # latched until ~/enable
    c._on_timer()
    assert c.mode == MODE_FAULT


def test_sample_trigger_check_confirms_too(rclpy_context):
    from rclpy.parameter import Parameter

    from free_control.controller_node import MODE_ACTIVE, MODE_FAULT, ControllerNode
    c = ControllerNode(context=rclpy_context, parameter_overrides=[Parameter('trigger', value='sample')])
    try:
        c._on_imu(_imu_raw(1))
        _age_last_sample(c, 5 * c.sensor_timeout)
        c._check_sensor()
        assert c.mode == MODE_ACTIVE
        c._check_sensor()
        assert c.mode == MODE_FAULT
    finally:
        c.destroy_node()
