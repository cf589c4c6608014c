"""Fails loudly when the pinned rclpy changes the private API free_common.rcl_waitset uses."""
def test_rclpy_waitset_extension_api_is_there():
    from rclpy.impl.implementation_singleton import rclpy_implementation as ext

    from free_common import rcl_waitset
    ws_cls = getattr(ext, 'WaitSet', None)
    assert ws_cls is not None, ('rclpy_implementation.WaitSet is gone: free_common/rcl_waitset.py needs a '
                                'new way to wait on one subscription (see rclpy.wait_for_message)')
    missing = [m for m in rcl_waitset.REQUIRED_WAITSET_METHODS if not hasattr(ws_cls, m)]
    assert not missing, f'rclpy WaitSet lost {missing}: update free_common/rcl_waitset.py'


def test_waiter_times_out_and_wakes_on_the_guard(rclpy_context):
    import time

    from rclpy.guard_condition import GuardCondition
    from rclpy.node import Node
    from std_msgs.msg import Float64

    from free_common.hot_loop import PolledGroup
    from free_common.rcl_waitset import SubscriptionWaiter
    node = Node('waiter_test', context=rclpy_context)
    try:
        sub = node.create_subscription(Float64, 'w', lambda m: None, 10, callback_group=PolledGroup())
        guard = GuardCondition(None, None, rclpy_context)
        waiter = SubscriptionWaiter(rclpy_context, sub, guard)
        t0 = time.monotonic()
        waiter.wait(50_000_000)                  # nothing there: returns after the timeout
        assert time.monotonic() - t0 >= 0.04
        guard.trigger()
        t0 = time.monotonic()
        waiter.wait(5_000_000_000)               # the guard wakes it at once
        assert time.monotonic() - t0 < 2.0
    finally:
        node.destroy_node()

