"""Diagnostics and logging helpers shared by nodes: ``/diagnostics`` statuses, rate
meters, a de-duplicating logger adapter for the pure-Python protocol sessions."""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

DIAGNOSTICS_TOPIC = '/diagnostics'
from free_common.qos import DIAG_QOS  # noqa: E402,F401  (re-exported for the drivers)

OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


def diag_status(name: str, level: int, message: str, values: dict, hardware_id: str = '') -> DiagnosticStatus:
    st = DiagnosticStatus()
    st.level = level if isinstance(level, bytes) else bytes([int(level)])
    st.name = name
    st.message = message
    st.hardware_id = hardware_id
    st.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    return st


def _fmt(v) -> str:
    if isinstance(v, float):
        return f'{v:.6g}'
    return str(v)


def diag_array(node, statuses) -> DiagnosticArray:
    arr = DiagnosticArray()
    arr.header.stamp = node.get_clock().now().to_msg()
    arr.status = list(statuses)
    return arr


class RateMeter:
    """Messages per second over the last diagnostics period (monotonic clock)."""

    def __init__(self):
        self.count = 0
        self.total = 0
        self._t0 = time.monotonic()
        self.rate = 0.0

    def tick(self, n: int = 1):
        self.count += n
        self.total += n

    def sample(self) -> float:
        now = time.monotonic()
        dt = now - self._t0
        if dt > 0:
            self.rate = self.count / dt
        self.count = 0
        self._t0 = now
        return self.rate


class DedupLogger:
    """Adapter for the pure-Python sessions: rclpy logger, identical warnings ≤ once/period."""

    def __init__(self, logger, period: float = 10.0):
        self._l = logger
        self.period = period
        self._last: dict = {}

    def _ok(self, msg):
        now = time.monotonic()
        t = self._last.get(msg)
        if t is not None and now - t < self.period:
            return False
        self._last[msg] = now
        if len(self._last) > 256:
            self._last.clear()
        return True

    def debug(self, msg):
        self._l.debug(msg)

    def info(self, msg):
        self._l.info(msg)

    def warning(self, msg):
        if self._ok(msg):
            self._l.warning(msg)

    def error(self, msg):
        if self._ok(msg):
            self._l.error(msg)
