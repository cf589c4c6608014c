"""One ``main()`` for every bench node: init, spin, clean shutdown, clear errors.

Nodes spin on the SingleThreadedExecutor.  ``FREE_EXECUTOR=events`` selects
``rclpy.experimental.EventsExecutor`` (cheaper per callback), but with rclpy 7.1.6 it was
seen here to leave TRANSIENT_LOCAL commands unacknowledged and to ignore SIGTERM, so it
is opt-in for experiments only.  After start-up the heap is frozen
(``gc.freeze()``) so Python's full collections do not stall a kHz loop for 10-20 ms.
"""
import gc
import os
import sys

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor


def make_executor(context=None):
    kind = os.environ.get('FREE_EXECUTOR', 'single')
    if kind == 'events':
        try:
            from rclpy.experimental import EventsExecutor
            return EventsExecutor(context=context)
        except ImportError:  # older rclpy: fall back silently to the classic executor
            pass
    return SingleThreadedExecutor(context=context)


def run_node(factory, name: str, args=None, user_errors=(ValueError, KeyError)) -> int:
    """Create the node with ``factory()`` and spin it until shutdown (SIGINT/SIGTERM).

    Exceptions in ``user_errors`` raised while constructing the node (bad parameters,
    unknown parameter set, ...) print one clear line and return exit code 2.
    """
    rclpy.init(args=args)
    node = None
    try:
        try:
            node = factory()
        except user_errors as exc:
            print(f'{name}: {exc}', file=sys.stderr)
            return 2
        executor = make_executor()
        executor.add_node(node)
        gc.collect()
        gc.freeze()
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            on_exit = getattr(node, 'on_exit', None)
            if on_exit is not None:
                on_exit()
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0
