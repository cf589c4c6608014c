"""Thesis Appendix B Arduino bridge lines (no ROS)."""
import math

import pytest

from free_common.imu_types import twist_angle
from free_drivers.arduino.protocol import ArduinoLineParser, ArduinoSession


def test_three_field_pid_sketch_line():
    p = ArduinoLineParser()
    s = p.parse_line('12.50  ,  50.00  ,  3456')
    assert twist_angle(s.orientation) == pytest.approx(math.radians(12.5))
    assert s.extras['setpoint_rad'] == pytest.approx(math.radians(50.0))
    assert s.device_time == pytest.approx(3.456)
    assert s.angular_velocity is None and s.linear_acceleration is None


def test_two_field_trajectory_sketch_line_and_axis_sign():
    p = ArduinoLineParser(axis=(0.0, 0.0, -1.0))
    s = p.parse_line('40.00  ,  40.00')
    assert s.device_time is None
    assert twist_angle(s.orientation, (0, 0, 1)) == pytest.approx(-math.radians(40.0))


@pytest.mark.parametrize('line,reason', [
    ('1.0', 'field_count'),
    ('1 , 2 , 3 , 4', 'field_count'),
    ('1.0  ,  x.0  ,  3', 'garbage'),
    ('1.0  ,  2.0  ,  3.5', 'garbage'),
    ('1.0  ,  2.0  ,  -3', 'garbage'),
    ('1e9  ,  2.0', 'implausible'),
    ('nan  ,  2.0', 'garbage'),
])
def test_bad_lines_counted(line, reason):
    p = ArduinoLineParser()
    assert p.parse_line(line) is None
    assert p.drops[reason] == 1


def test_not_connected_message_is_reported():
    s = ArduinoSession()

    class L:
        connected = True
        chunks = [b'\r\nNot connected.\r\n0.00  ,  50.00  ,  10\r\n']

        def read(self):
            return self.chunks.pop(0) if self.chunks else b''
    link = L()
    s.on_connect(link)
    out = s.poll(link)
    assert len(out) == 1
    assert s.status()['sensor_missing_reports'] == 1
