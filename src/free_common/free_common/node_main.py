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
import queue
import signal
import sys
import threading
import time

import rclpy
from rclpy.duration import Duration
from rclpy.exceptions import ParameterException
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions

from free_common.params import check_overrides, fix_use_sim_time

FLUSH_TIMEOUT = 2.5   # s, for all of a process's nodes together; below the launcher's SIGINT grace (5 s)
PARENT_ENV = 'FREE_PARENT_PID'   # set by the launcher: the pid a node must not outlive
PARENT_POLL = 0.2                # s between parent-pid checks
# s an orphaned node may take to shut down before it kills itself: nobody is left to do it
# (the launcher kills what is still running 4.6 s after its stop, GraphRunner.STOP_DEADLINE)
ORPHAN_DEADLINE = 4.6
READY_ENV = 'FREE_READY_FD'      # set by the launcher: the write end of its start-up pipe
GO_ENV = 'FREE_GO_FD'            # set by the launcher for an armed start: the read end of its go pipe
_PR_SET_PDEATHSIG = 1


class ReadyPipe:
    """The node's side of the launcher's start-up handshake.

    The launcher passes each process the write end of a pipe (its number in
    ``FREE_READY_FD``) and declares the graph running only when every process has written
    ``up`` on it: after the node was constructed and its parameter overrides were checked,
    so a node that refuses its configuration (exit 2) never counts as started.  A process
    that exits without writing closes the pipe, which the launcher sees at once.  The
    descriptor is taken out of the environment and made non-inheritable, so a process the
    node starts neither gets it nor keeps the pipe open.  Without ``FREE_READY_FD`` (a node
    started by hand or by ``ros2 launch``) :meth:`up` does nothing."""

    def __init__(self, environ=None):
        env = os.environ if environ is None else environ
        self.fd = -1
        try:
            fd = int(env.pop(READY_ENV, '') or -1)
        except ValueError:
            return
        if fd < 0:
            return
        try:
            os.set_inheritable(fd, False)
        except OSError:   # not open: started by something that only copied the environment
            return
        self.fd = fd

    def up(self) -> None:
        """Tell the launcher this process is configured and about to run (once)."""
        if self.fd < 0:
            return
        fd, self.fd = self.fd, -1
        try:
            os.write(fd, b'up\n')
        except OSError:   # the launcher is gone: ParentWatch stops the node
            pass
        finally:
            os.close(fd)


def wait_for_go(environ=None) -> bool:
    """An armed start: wait for the launcher's ``go`` before joining the ROS graph.

    The launcher starts a graph's processes before its own last check (another bench on the
    domain, :func:`free_bringup.graph.liveness.find_other_bench`) so that their imports — a
    second or more per process — overlap it; a node joins DDS (``rclpy.init``) only once the
    launcher wrote ``go`` on the pipe whose read end is ``FREE_GO_FD``.  End of file instead
    (the launcher refused to start the graph, or died): False, and the process exits having
    never been on the domain.  Without ``FREE_GO_FD`` (a node started by hand, by ``ros2
    launch``, or a launcher that did not arm it): True at once."""
    env = os.environ if environ is None else environ
    try:
        fd = int(env.pop(GO_ENV, '') or -1)
    except ValueError:
        return True
    if fd < 0:
        return True
    try:
        os.set_inheritable(fd, False)
        got = b''
        while not got.endswith(b'\n'):
            chunk = os.read(fd, 16)
            if not chunk:
                break
            got += chunk
    except OSError:   # not open: started by something that only copied the environment
        return True
    except KeyboardInterrupt:   # the launcher's SIGINT before its go: not started, nothing to stop
        return False
    finally:
        try:
            os.close(fd)
        except OSError:
            pass
    return got.startswith(b'go')


def set_parent_death_signal(sig: int = signal.SIGTERM) -> bool:
    """``prctl(PR_SET_PDEATHSIG, sig)``: the kernel sends ``sig`` to this process when the
    thread that forked it exits (Linux only; False elsewhere or on failure)."""
    if not sys.platform.startswith('linux'):
        return False
    try:
        import ctypes
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


class ParentWatch:
    """A node never outlives its launcher (design: node rules).

    The launcher puts its pid into ``FREE_PARENT_PID``.  Two mechanisms, either suffices:

    * ``PR_SET_PDEATHSIG`` = SIGTERM (the kernel signals us when the launcher's forking
      thread exits, also on SIGKILL) — the ordinary shutdown path then runs (0 V, bag closed);
    * a daemon thread polling ``os.getppid()`` every :data:`PARENT_POLL` s: when we have been
      re-parented (the launcher is gone, e.g. PDEATHSIG lost because the forking thread was
      not the one that died first, or the launcher died between fork and prctl) it calls
      ``on_orphan`` once.

    Once orphaned, the node has :data:`ORPHAN_DEADLINE` s to shut down; then it kills itself
    (SIGKILL), as the launcher would have: a shutdown that hangs (a driver's port, a peer's
    acknowledgements) must not keep a node of a dead launcher alive.

    Without ``FREE_PARENT_PID`` (a node started by hand or by ``ros2 launch``) nothing is armed."""

    def __init__(self, name: str, on_orphan, environ=None):
        env = os.environ if environ is None else environ
        self.name = name
        self.on_orphan = on_orphan
        self.fired = threading.Event()
        try:
            self.parent = int(env.get(PARENT_ENV, '') or 0)
        except ValueError:
            self.parent = 0
        self.armed = self.parent > 0
        self.pdeathsig = False
        if not self.armed:
            return
        self.pdeathsig = set_parent_death_signal(signal.SIGTERM)
        if os.getppid() != self.parent:   # the launcher died before the prctl took effect
            self._orphaned()
            return
        threading.Thread(target=self._watch, name='parent_watch', daemon=True).start()

    def _watch(self):
        while not self.fired.is_set():
            if os.getppid() != self.parent:
                self._orphaned()
                return
            time.sleep(PARENT_POLL)

    def _orphaned(self):
        if self.fired.is_set():
            return
        self.fired.set()
        print(f'{self.name}: launcher (pid {self.parent}) is gone: shutting down',
              file=sys.stderr, flush=True)
        threading.Thread(target=self._deadline, name='orphan_deadline', daemon=True).start()
        self.on_orphan()

    def _deadline(self):
        time.sleep(ORPHAN_DEADLINE)
        print(f'{self.name}: still shutting down {ORPHAN_DEADLINE:g} s after the launcher died: killed',
              file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)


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
    and ignored, so shutdown always completes (SIGKILL still ends it at once).

    The Python-level handler runs in the main thread between any two bytecodes — also
    while the main thread holds a lock, e.g. inside the ``Event.set`` of the handler that
    a first signal started.  Signals do come in bursts: when the launcher dies, the kernel
    may send the parent-death SIGTERM more than once (the node is re-parented to the
    launcher's other threads as they exit, and each hand-over signals it again).  A
    handler that takes the Event's lock there deadlocks the node (it never exited: "still
    running 30 s after SIGKILL"), one that prints raises "reentrant call" if it interrupted
    a write to stderr.  So the handler only puts the signal on a :class:`queue.SimpleQueue`
    (its ``put`` is safe in a signal handler), and a thread of its own does the rest."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, name: str):
        self.name = name
        self.event = threading.Event()
        self.received: list[int] = []
        self.on_first: list = []
        self._once = threading.Lock()    # taken by the first stop request, never released
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        threading.Thread(target=self._serve, name='shutdown_signals', daemon=True).start()
        for sig in self.SIGNALS:
            signal.signal(sig, self._handler)

    def _handler(self, signum, frame):
        self._queue.put(signum)

    def _serve(self):
        while True:
            signum = self._queue.get()
            self.received.append(signum)
            if self._once.locked():
                if len(self.received) == 2:
                    print(f'{self.name}: shutting down, signal {signal.Signals(signum).name} ignored',
                          file=sys.stderr, flush=True)
                continue
            self.trigger()

    def trigger(self):
        """First stop request (a signal, or the launcher gone): set the event, run ``on_first``
        (once, whichever thread asks first)."""
        if not self._once.acquire(blocking=False):
            return
        self.event.set()
        for cb in list(self.on_first):
            try:
                cb()
            except Exception as exc:  # noqa: BLE001 - the stop goes on: the node still shuts down
                print(f'{self.name}: stop request failed: {exc}', file=sys.stderr, flush=True)


def run_node(factory, name: str, args=None,
             user_errors=(ValueError, TypeError, KeyError, ParameterException)) -> int:
    """The one ``main`` of every bench node: create it with ``factory()``, run it until
    SIGINT/SIGTERM/SIGHUP, then shut it down completely.

    * exceptions in ``user_errors`` while constructing the node (bad parameters, values
      outside their declared ranges, unknown parameter set, ...) print
      ``<name>: configuration error: <reason>`` and return 2 (:data:`CONFIG_ERROR`);
    * :class:`NodeExit` (any time) prints ``<name>: <reason>`` and returns its code;
    * ``use_sim_time`` is then fixed on every node (:func:`free_common.params.fix_use_sim_time`:
      a later set is refused with a reason);
    * once constructed and checked, the process says ``up`` to the launcher
      (:class:`ReadyPipe`);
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
    ready = ReadyPipe()
    if not wait_for_go():   # armed start, and the launcher called it off: never joined the domain
        return 0
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = ShutdownSignals(name)
    ParentWatch(name, signals.trigger)
    nodes = []
    rc = 0
    try:
        try:
            executor = make_executor()
            made = factory()
            nodes = list(made) if isinstance(made, (list, tuple)) else [made]
            for node in nodes:     # a parameter the node does not have is refused, not ignored
                check_overrides(node)
                fix_use_sim_time(node)   # the graph's clock cannot change while it runs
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
        ready.up()    # configured (overrides checked): the launcher may count this process as started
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
        # one flush budget for the whole process (a composed process hosts several nodes):
        # the launcher's stop and "no node outlives its launcher by 5 s" both count on it
        _shut_down(nodes, time.monotonic() + FLUSH_TIMEOUT)
        rclpy.try_shutdown()
    return rc


def _shut_down(nodes: list, flush_deadline: float) -> None:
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
            # its readers go first: a peer's flush (below, in its own process) waits for every
            # matched reliable reader, and a reader that no longer takes would hold it until
            # the flush budget ran out — two stopping nodes waiting on each other's acks
            # (controller ↔ simulator) made a graph's stop last seconds longer under load
            _drop_subscriptions(node)
            _shut_down(rest, flush_deadline)
    finally:
        flush_publishers(node, max(0.0, flush_deadline - time.monotonic()))
        node.destroy_node()


def _drop_subscriptions(node) -> None:
    """Destroy ``node``'s subscriptions (after its loop stopped: nothing waits on them)."""
    for sub in list(node.subscriptions):
        try:
            node.destroy_subscription(sub)
        except Exception:  # noqa: BLE001 - already gone with its context: nothing to drop
            pass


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
