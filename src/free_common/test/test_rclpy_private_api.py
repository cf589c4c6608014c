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



def test_node_parameter_overrides_private_api(rclpy_context):
    """free_common/params.py rewrites ``Node._parameter_overrides`` (private in rclpy 7.1) so an
    integer start-up value of a double parameter (``-p step_rate:=1000``) becomes a double."""
    from rclpy.node import Node
    from rclpy.parameter import Parameter

    from free_common import params
    node = Node('overrides_test', context=rclpy_context,
                parameter_overrides=[Parameter('rate', Parameter.Type.INTEGER, 1000)])
    try:
        ov = getattr(node, '_parameter_overrides', None)
        assert isinstance(ov, dict) and isinstance(ov.get('rate'), Parameter), (
            'rclpy changed Node._parameter_overrides (expected a dict name -> Parameter): '
            'free_common/params.py (_coerce_override) must find start-up overrides another way')
        assert ov['rate'].value == 1000
        ov['probe'] = Parameter('probe', Parameter.Type.DOUBLE, 2.5)   # a replaced entry must take effect
        assert node.declare_parameter('probe', 0.0).value == 2.5, (
            'rclpy no longer reads Node._parameter_overrides in declare_parameter: '
            'free_common/params.py integer->double coercion has no effect')
        params.declare(node, 'rate', 500.0, 'rate, Hz', lo=1.0, hi=5000.0)
        value = node.get_parameter('rate').value
        assert isinstance(value, float) and value == 1000.0, (
            f'free_common/params.py no longer turns the integer override into a double (got {value!r})')
    finally:
        node.destroy_node()
