"""One ``main()`` for every bench node: init, spin, clean shutdown, clear errors.

Nodes spin on the SingleThreadedExecutor.  ``FREE_EXECUTOR=events`` used to select
``rclpy.experimental.EventsExecutor``; with the rclpy 7.1.6 wheels that executor never
fires timers (a timer-triggered controller publishes nothing), busy-spins a core and
ignores SIGINT/SIGTERM, so it is refused with a clear error instead (exit code 2).
After start-up the heap is frozen (``gc.freeze()``) so Python's full collections do not
stall a kHz loop for 10-20 ms.

Every node (simulator, controller, pressure schedule, drivers, module commander,
recorder, player) runs through :func:`run_node`: same exit codes (0 stopped by a signal,
2 configuration error, a :class:`NodeExit`'s code otherwise), same one-line error
messages, same shutdown order.  rclpy's own signal handling is off (the context stays
valid while the node vents and flushes); see :class:`ShutdownSignals`.
"""
from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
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


class NodeExit(Exception):
    """Raised by a node (at construction or while running) to end its process with
    ``code`` and one line ``name: message`` on stderr — no traceback."""

    code = 1

    def __init__(self, message: str, code: int | None = None):
        super().__init__(message)
        if code is not None:
            self.code = code


CONFIG_ERROR = 2   # exit code of a configuration error (bad parameter, unknown set, ...)


class ShutdownSignals:
    """SIGINT, SIGTERM and SIGHUP end the node once; later ones are ignored.

    The first signal sets :attr:`event` and calls ``on_first`` callbacks (e.g. a player's
    ``stop``); a second Ctrl-C while the node vents, flushes or closes its bag is noted
    and ignored, so shutdown always completes (SIGKILL still ends it at once)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, name: str):
        self.name = name
        self.event = threading.Event()
        self.received: list[int] = []
        self.on_first: list = []
        for sig in self.SIGNALS:
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self.received.append(signum)
        if self.event.is_set():
            if len(self.received) == 2:
                print(f'{self.name}: shutting down, signal {signal.Signals(signum).name} ignored',
                      file=sys.stderr, flush=True)
            return
        self.event.set()
        for cb in list(self.on_first):
            cb()


def run_node(factory, name: str, args=None,
             user_errors=(ValueError, TypeError, KeyError, ParameterException)) -> int:
    """The one ``main`` of every bench node: create it with ``factory()``, run it until
    SIGINT/SIGTERM/SIGHUP, then shut it down completely.

    * exceptions in ``user_errors`` while constructing the node (bad parameters, values
      outside their declared ranges, unknown parameter set, ...) print
      ``<name>: configuration error: <reason>`` and return 2 (:data:`CONFIG_ERROR`);
    * :class:`NodeExit` (any time) prints ``<name>: <reason>`` and returns its code;
    * the node runs its own ``node.run(executor, stop_event)`` if it has one (the
      player), else the executor is spun in 0.1 s slices until a signal;
    * after the loop: ``node.drain(executor)`` if present (the recorder takes what is
      still queued), then ``node.on_exit()`` or ``node.stop()`` (stop a hot loop, write
      0 V, close a port or a bag) — always, even after an exception — then every
      publisher waits (≤ ``FLUSH_TIMEOUT`` s in all) until its reliable subscribers
      acknowledged everything, so a lagging recorder loses nothing in flight.

    ``factory()`` may return a list of nodes (a composed process: several nodes, one
    executor); each hook is then called on each node in list order.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = ShutdownSignals(name)
    nodes = []
    rc = 0
    try:
        try:
            executor = make_executor()
            made = factory()
            nodes = list(made) if isinstance(made, (list, tuple)) else [made]
        except NodeExit:
            raise
        except user_errors as exc:
            print(f'{name}: configuration error: {exc}', file=sys.stderr, flush=True)
            return CONFIG_ERROR
        for node in nodes:
            request_stop = getattr(node, 'request_stop', None)
            if request_stop is not None:
                signals.on_first.append(request_stop)
            executor.add_node(node)
        gc.collect()
        gc.freeze()   # start-up objects out of the collector's way: no 10-20 ms full-GC stalls
        run = next((r for r in (getattr(n, 'run', None) for n in nodes) if r is not None), None)
        if run is not None:
            rc = int(run(executor, signals.event) or 0)
        else:
            while not signals.event.is_set() and rclpy.ok():
                executor.spin_once(timeout_sec=0.1)
        for node in nodes:
            drain = getattr(node, 'drain', None)
            if drain is not None and rclpy.ok():
                drain(executor)
    except NodeExit as exc:
        print(f'{name}: {exc}', file=sys.stderr, flush=True)
        rc = exc.code
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        _shut_down(nodes)
        rclpy.try_shutdown()
    return rc


def _shut_down(nodes: list) -> None:
    """``on_exit`` (or ``stop``) of every node in order, then flush and destroy each —
    all of them, even when one raises (the first exception is re-raised at the end)."""
    if not nodes:
        return
    node, rest = nodes[0], nodes[1:]
    try:
        try:
            on_exit = getattr(node, 'on_exit', None) or getattr(node, 'stop', None)
            if on_exit is not None:
                on_exit()
        finally:
            _shut_down(rest)
    finally:
        flush_publishers(node, FLUSH_TIMEOUT)
        node.destroy_node()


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
