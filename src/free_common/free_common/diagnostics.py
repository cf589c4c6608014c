"""Diagnostics and logging helpers shared by nodes: ``/diagnostics`` statuses and a node's
status publisher, rate meters, a de-duplicating logger adapter for the pure-Python protocol
sessions, rate-limited logging of dropped inputs."""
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


class StatusPublisher:
    """A node's own status on ``/diagnostics``: :meth:`publish` sends one ``DiagnosticArray``
    (stamped with the node clock) holding one status named ``'<fully qualified node name>:
    <component>'``.

    Why one piece: every bench node reports itself the same way — the same topic and QoS
    (:data:`DIAGNOSTICS_TOPIC`, ``DIAG_QOS``) and a name (namespace included) that tells
    the nodes of a graph apart.  The node calls :meth:`publish` from its own diagnostics
    timer."""

    def __init__(self, node, component: str):
        self.node = node
        self.component = component
        self.pub = node.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAG_QOS)

    def publish(self, level: int, message: str, values: dict, hardware_id: str = '') -> None:
        name = f'{self.node.get_fully_qualified_name()}: {self.component}'
        self.pub.publish(diag_array(self.node, [diag_status(name, level, message, values, hardware_id)]))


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


class InputDrops:
    """Dropped-input bookkeeping for a node's subscriptions: count per reason, log rarely.

    ``drop(reason, detail)`` costs one dict update and one ``time.monotonic()`` unless a
    line is due (≤ one per reason per ``period`` s, saying how many were not logged), so a
    10 kHz flood of bad messages cannot starve a node's loop through its logging (rclpy's
    own ``throttle_duration_sec`` inspects the caller's frame on every call, ~30 µs).
    The line logged is ``detail`` (the whole message; default: the reason) plus the count;
    ``detail`` may be a callable, evaluated only when the line is logged.
    ``counts`` (reason → n) and ``total`` are what ``/diagnostics`` publish.
    """

    def __init__(self, warn, period: float = 1.0):
        self._warn = warn
        self.period = float(period)
        self.counts: dict = {}
        self._next: dict = {}
        self._quiet: dict = {}

    @property
    def total(self) -> int:
        return sum(dict.copy(self.counts).values())

    def drop(self, reason: str, detail='') -> None:
        n = self.counts.get(reason, 0) + 1
        self.counts[reason] = n
        now = time.monotonic()
        if now < self._next.get(reason, 0.0):
            self._quiet[reason] = self._quiet.get(reason, 0) + 1
            return
        self._next[reason] = now + self.period
        quiet = self._quiet.pop(reason, 0)
        if callable(detail):
            try:
                detail = detail()
            except Exception as exc:  # noqa: BLE001 - a log line must never raise
                detail = f'<{exc!r}>'
        more = f', {quiet} more not logged' if quiet else ''
        self._warn(f'{detail or reason} ({reason}: {n} dropped{more})')

    def as_dict(self, prefix: str = 'dropped_') -> dict:
        return {prefix + k.replace(' ', '_'): v for k, v in sorted(dict.copy(self.counts).items())}


class RateLimitedLog:
    """``log(level, msg)`` for the pure-Python cores (Stepper, ControlLoop): info always,
    warnings / errors with the same start ≤ once per ``period`` s, checked before rclpy's
    logger is called at all (see :class:`InputDrops`)."""

    def __init__(self, logger, period: float = 1.0, key_chars: int = 24):
        self._l = logger
        self.period = float(period)
        self.key_chars = key_chars
        self._next: dict = {}

    def __call__(self, level: str, msg: str) -> None:
        if level in ('warn', 'error'):
            key = (level, msg[:self.key_chars])
            now = time.monotonic()
            if now < self._next.get(key, 0.0):
                return
            if len(self._next) > 256:
                self._next.clear()
            self._next[key] = now + self.period
            # one call site per severity: rclpy's logger keys its state by the caller's line and
            # raises "Logger severity cannot be changed between calls" on a second severity
            if level == 'warn':
                self._l.warning(msg)
            else:
                self._l.error(msg)
        else:
            self._l.info(msg)
