"""RateLimitedLog on a real rclpy logger: warnings and errors through one limiter.

rclpy keys a logger call's state by the caller's source line and raises "Logger severity
cannot be changed between calls" when that line logs with a second severity: the controller
died of it after a 1 s pause (a long-period warning, then the sensor-silence error).
"""
from rclpy.impl.rcutils_logger import RcutilsLogger

from free_common.diagnostics import RateLimitedLog


def test_warn_then_error_through_one_limiter_on_an_rclpy_logger():
    log = RateLimitedLog(RcutilsLogger('free_test_rate_limited_log'), period=0.0)
    log('warn', 'control period 1.002 s: not integrated over the gap')
    log('error', 'IMU silent for 1.0 s: commanding 0 Pa until ~/enable')
    log('warn', 'again a warning')
    log('info', 'and info')
