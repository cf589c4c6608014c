"""free_common.hot_loop: polled subscriptions stay out of the executor, the loop thread takes
them, starts only when spun, stops cleanly and hands its exceptions to the executor.
In process (one rclpy context), waits on conditions only."""
import threading
import time

import pytest
from std_msgs.msg import Float64

from free_common.hot_loop import HotLoop, PolledGroup


@pytest.fixture
def node_and_executor(rclpy_context):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    node = Node('hot_loop_test', context=rclpy_context)
    ex = SingleThreadedExecutor(context=rclpy_context)
    ex.add_node(node)
    yield node, ex
    ex.shutdown()
    node.destroy_node()


def _spin_until(ex, cond, timeout=20.0):
    end = time.monotonic() + timeout
    while time.monotonic() < end and not cond():
        ex.spin_once(timeout_sec=0.02)
    return cond()


def _publisher(node, topic):
    pub = node.create_publisher(Float64, topic, 100)
    return pub


def test_polled_group_is_never_executed():
    g = PolledGroup()
    assert g.can_execute(object()) is False and g.beginning_execution(object()) is False


def test_event_loop_takes_every_message_in_its_own_thread(node_and_executor):
    node, ex = node_and_executor
    loop = HotLoop(node, 'test_loop')
    sub = loop.subscription(Float64, '/hot_loop/in', 100, raw=False)
    got, threads = [], set()

    def handler(msg):
        got.append(msg.data)
        threads.add(threading.current_thread().name)
    loop.start_on_messages(sub, handler)
    assert not loop.running                          # not before the executor spins the node
    pub = _publisher(node, '/hot_loop/in')
    assert _spin_until(ex, lambda: pub.get_subscription_count() > 0 and loop.running)
    for k in range(20):
        pub.publish(Float64(data=float(k)))
    assert _spin_until(ex, lambda: len(got) == 20)
    assert got == [float(k) for k in range(20)] and threads == {'test_loop'}
    loop.stop()
    assert not loop.running


def test_executor_never_dispatches_a_polled_subscription(node_and_executor):
    node, ex = node_and_executor
    loop = HotLoop(node)
    sub = loop.subscription(Float64, '/hot_loop/polled', 10, raw=True)
    pub = _publisher(node, '/hot_loop/polled')
    assert _spin_until(ex, lambda: pub.get_subscription_count() > 0)
    for k in range(5):
        pub.publish(Float64(data=float(k)))
    got = []
    assert _spin_until(ex, lambda: HotLoop.take_all(sub, got.append) >= 0 and len(got) == 5)
    assert all(isinstance(raw, bytes) for raw in got)   # the executor left them all to us
    loop.stop()


def test_periodic_loop_runs_under_the_lock_and_stops(node_and_executor):
    node, ex = node_and_executor
    loop = HotLoop(node)
    ticks = []

    def body():
        assert loop.lock._is_owned()
        ticks.append(time.monotonic())
    loop.start_periodic(0.005, body)
    assert _spin_until(ex, lambda: len(ticks) >= 10)
    loop.stop()
    n = len(ticks)
    time.sleep(0.05)
    assert len(ticks) == n                           # no tick after stop()
    assert all(b > a for a, b in zip(ticks, ticks[1:]))


def test_periodic_loop_follows_a_period_function(node_and_executor):
    """``start_periodic(fn, body)``: the period is read after each tick.  The slow phase is
    checked from above only: the loop never runs faster than its period (a late tick is not
    made up), whatever the machine's load."""
    node, ex = node_and_executor
    loop = HotLoop(node)
    ticks = []
    period = {'s': 0.002}
    loop.start_periodic(lambda: period['s'], lambda: ticks.append(time.monotonic()))
    assert _spin_until(ex, lambda: len(ticks) >= 20)
    period['s'] = 0.1
    _spin_until(ex, lambda: False, 0.15)              # the tick in progress and the new period's first
    n0, t0 = len(ticks), time.monotonic()
    _spin_until(ex, lambda: False, 1.0)
    n1, t1 = len(ticks), time.monotonic()
    loop.stop()
    # ticks are due on an absolute 100-ms grid: at most one per grid point in the window, plus
    # one due before it that ran late (at 2 ms it would be ~500)
    assert 1 <= n1 - n0 <= (t1 - t0) / 0.1 + 2, (n1 - n0, t1 - t0)


def test_exception_in_the_loop_surfaces_on_the_executor(node_and_executor):
    node, ex = node_and_executor
    loop = HotLoop(node, 'failing_loop')

    def body():
        raise ZeroDivisionError('boom')
    loop.start_periodic(0.005, body)
    with pytest.raises(RuntimeError, match='failing_loop thread failed') as info:
        end = time.monotonic() + 20.0
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.02)
    assert isinstance(info.value.__cause__, ZeroDivisionError)
    loop.stop()
