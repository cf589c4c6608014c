"""rclpy glue shared by the driver nodes: parameters, diagnostics, logging, run loop.

Run loop (:func:`run_node`): rclpy is initialised *without* its signal handlers; SIGINT
and SIGTERM set an event, the executor is spun in short slices, and the node's
``stop()`` runs in ``finally`` — so a hardware node always gets to write 0 V / close its
port before the process exits, however it is asked to stop.
"""
from __future__ import annotations

import signal
import sys
import threading
import time

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

DIAGNOSTICS_TOPIC = '/diagnostics'
DIAG_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
OK, WARN, ERROR, STALE = (DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR,
                          DiagnosticStatus.STALE)


class ParamHelper:
    """Declare parameters with descriptors/ranges; refuse bad choices on later sets too."""

    def __init__(self, node):
        self.node = node
        self.choices: dict = {}
        self.frozen: set = set()        # names that cannot change after start
        node.add_on_set_parameters_callback(self._on_set)

    def declare(self, name, default, description, *, lo=None, hi=None, choices=None,
                read_only=False, frozen=False):
        desc = ParameterDescriptor(description=description, read_only=read_only)
        if choices:
            desc.additional_constraints = 'one of: ' + ', '.join(map(str, choices))
            self.choices[name] = list(choices)
        if (lo is not None or hi is not None) and not isinstance(default, bool):
            if isinstance(default, int):
                desc.integer_range = [IntegerRange(
                    from_value=int(lo if lo is not None else -2**31),
                    to_value=int(hi if hi is not None else 2**31 - 1), step=0)]
            elif isinstance(default, float):
                desc.floating_point_range = [FloatingPointRange(
                    from_value=float(lo if lo is not None else -1e300),
                    to_value=float(hi if hi is not None else 1e300), step=0.0)]
        value = self.node.declare_parameter(name, default, desc).value
        if choices and value not in choices:
            raise ValueError(f'parameter {name}={value!r} must be one of {list(choices)}')
        if frozen:
            self.frozen.add(name)
        return value

    def _on_set(self, params):
        for p in params:
            if p.name in self.frozen:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} is fixed at start-up (restart the node)')
            ch = self.choices.get(p.name)
            if ch is not None and p.value not in ch:
                return SetParametersResult(successful=False,
                                           reason=f'{p.name} must be one of {ch}, got {p.value!r}')
        return SetParametersResult(successful=True)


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


def run_node(factory, args=None) -> int:
    """Create the node with ``factory()``, spin until SIGINT/SIGTERM, always call ``stop()``."""
    rclpy.init(args=args if args is not None else sys.argv,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def _handler(signum, frame):
        stop.set()
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, _handler)
    node = None
    rc = 0
    try:
        try:
            node = factory()
        except (ValueError, TypeError, ParameterException) as exc:
            print(f'[{_exe()}] configuration error: {exc}', file=sys.stderr, flush=True)
            return 2
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            try:
                stop_fn = getattr(node, 'stop', None)
                if stop_fn is not None:
                    stop_fn()
            finally:
                node.destroy_node()
        rclpy.try_shutdown()
    return rc


def _exe() -> str:
    import os
    return os.path.basename(sys.argv[0]) if sys.argv else 'node'
