"""One ``main()`` for every bench node: init, spin, clean shutdown, clear errors.

Nodes spin on the SingleThreadedExecutor.  ``FREE_EXECUTOR=events`` used to select
``rclpy.experimental.EventsExecutor``; with the rclpy 7.1.6 wheels that executor never
fires timers (a timer-triggered controller publishes nothing), busy-spins a core and
ignores SIGINT/SIGTERM, so it is refused with a clear error instead (exit code 2).
After start-up the heap is frozen (``gc.freeze()``) so Python's full collections do not
stall a kHz loop for 10-20 ms.

SIGINT/SIGTERM end the spin (rclpy's own signal handling is off, so the context stays
valid); then ``node.on_exit()`` (e.g. stop a hot loop) and — before the node is destroyed —
every publisher waits (at most ``FLUSH_TIMEOUT`` s in all) until its reliable subscribers
have acknowledged everything published: a recorder lagging behind a fast lockstep run
otherwise loses the samples still in flight when the writers disappear.
"""
import gc
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy.exceptions import ParameterException
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

FLUSH_TIMEOUT = 3.0   # s; below the launcher's SIGINT grace (5 s)


class ExecutorChoiceError(ValueError):
    """``FREE_EXECUTOR`` names an executor the bench cannot use."""


def make_executor(context=None):
    """The bench executor (SingleThreadedExecutor); ``FREE_EXECUTOR`` other than
    ``single`` raises :class:`ExecutorChoiceError` — never a silent substitute."""
    kind = os.environ.get('FREE_EXECUTOR', '').strip() or 'single'
    if kind == 'events':
        raise ExecutorChoiceError(
            'FREE_EXECUTOR=events: rclpy.experimental.EventsExecutor (rclpy 7.1.6) does not fire '
            'timers, busy-spins and ignores SIGINT/SIGTERM; unset FREE_EXECUTOR')
    if kind != 'single':
        raise ExecutorChoiceError(f"FREE_EXECUTOR={kind!r}: unknown executor (only 'single')")
    return SingleThreadedExecutor(context=context)


def run_node(factory, name: str, args=None,
             user_errors=(ValueError, KeyError, ParameterException)) -> int:
    """Create the node with ``factory()`` and spin it until shutdown (SIGINT/SIGTERM).

    Exceptions in ``user_errors`` raised while constructing the node (bad parameters,
    parameters outside their declared ranges, unknown parameter set, ...) print one
    clear line and return exit code 2.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = threading.Event()

    def _handler(signum, frame):
        stop.set()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, _handler)
    node = None
    try:
        try:
            executor = make_executor()
            node = factory()
        except user_errors as exc:
            print(f'{name}: configuration error: {exc}', file=sys.stderr, flush=True)
            return 2
        executor.add_node(node)
        gc.collect()
        gc.freeze()
        while not stop.is_set() and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            on_exit = getattr(node, 'on_exit', None)
            if on_exit is not None:
                on_exit()
            flush_publishers(node, FLUSH_TIMEOUT)
            node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()
    return 0


def flush_publishers(node, timeout: float) -> bool:
    """Wait until every matched reliable subscriber acknowledged all samples (bounded)."""
    if not node.context.ok():
        return False
    deadline = time.monotonic() + timeout
    ok = True
    for pub in list(node.publishers):
        left = deadline - time.monotonic()
        if left <= 0:
            return False
        try:
            if pub.get_subscription_count():
                ok = pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9))) and ok
        except Exception:  # noqa: BLE001 - a publisher already gone: nothing to flush
            pass
    return ok
