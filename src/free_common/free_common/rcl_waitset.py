"""The one place the bench uses a private rclpy API: a wait set on one subscription.

rclpy 7 (Jazzy) has no public wait-set class; ``rclpy.wait_for_message`` itself builds one
from ``rclpy.impl.implementation_singleton.rclpy_implementation.WaitSet`` (the C extension),
and so does this module, for the hot loop's event-driven mode (:mod:`free_common.hot_loop`).
The executor's own wait set would rebuild itself in Python at every wake-up (every
subscription, timer, service and QoS-event handler of the node): hundreds of µs each.

``test/test_rclpy_private_api.py`` (free_common) checks the API this depends on, so a change
of the pinned rclpy fails there with a message naming this module, not deep in a node.
"""
from __future__ import annotations

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy

#: what :class:`SubscriptionWaiter` calls on the extension's WaitSet
REQUIRED_WAITSET_METHODS = ('clear_entities', 'add_subscription', 'add_guard_condition', 'wait')


class SubscriptionWaiter:
    """Block until one subscription has data or a guard condition is triggered."""

    def __init__(self, context, subscription, guard_condition):
        # WaitSet(subscriptions, guard_conditions, timers, clients, services, events, context)
        self._ws = _rclpy.WaitSet(1, 1, 0, 0, 0, 0, context.handle)
        self._sub = subscription
        self._guard = guard_condition

    def wait(self, timeout_ns: int) -> None:
        """Return when the subscription has a message, the guard fired, or after timeout_ns."""
        ws = self._ws
        with self._sub.handle, self._guard.handle:
            ws.clear_entities()
            ws.add_subscription(self._sub.handle)
            ws.add_guard_condition(self._guard.handle)
            ws.wait(timeout_ns)
