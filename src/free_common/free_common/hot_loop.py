"""A node's kHz hot path in a thread of its own, outside the rclpy executor.

Why: every wake-up of rclpy's SingleThreadedExecutor rebuilds its wait set in Python
(every subscription, timer, service, guard condition and QoS-event handler of the node) and
dispatches through tasks: 270-460 µs of CPU per wake-up on the bench machine, so an empty
500 Hz timer alone costs 14-23 % of a core, and a controller woken twice per period (timer +
IMU sample) ~40 %.  ``rclpy.experimental.EventsExecutor`` would be cheaper but does not
work with the rclpy 7.1.6 wheels (see ``node_main``).

How: the hot-path subscription is created in :class:`PolledGroup`, a callback group the
executor never executes, so it never wakes the executor; the loop thread takes its
messages itself — either periodically (:meth:`HotLoop.start_periodic`: sleep to the next
tick on the monotonic clock, skipping missed ticks like an rcl timer) or event-driven
(:meth:`HotLoop.start_on_messages`: a private wait set holding only that subscription, the
pattern of ``rclpy.wait_for_message``).  One wake-up per period, ~80-150 µs of CPU.
Everything else (parameters, services, commands, slow timers) stays on the executor;
shared state is guarded by :attr:`HotLoop.lock`, which the loop holds while its body runs.

``priority`` > 0 runs the node's process with SCHED_FIFO at that priority, like ``chrt -f``
(1-99; needs root or CAP_SYS_NICE — otherwise a warning and normal scheduling): every
thread, including the DDS threads that receive the samples (a FIFO loop thread alone still
waits for a normally scheduled receive thread), except DDS's sender of the repairs other
processes' readers ask for (:data:`NORMAL_THREADS`: work without a bound, which must not
starve the machine).  On a machine busy with other work this is what keeps a 500 Hz loop
on time.  Default 0: normal scheduling.

``nice`` < 0 keeps normal scheduling (SCHED_OTHER) but gives every thread of the process
that nice value, like ``renice``: the kernel's fair scheduler (EEVDF since Linux 6.6)
weighs a nice −20 thread ~86× a nice-0 one and gives it an earlier virtual deadline, so a
loop that wakes 500 times per second preempts CPU-bound work at once instead of waiting
for a time slice to end (measured in docs/benchmarks.md beside two busy processes: 95.4 %
of the periods on time at nice 0, 97.5–99.6 % at nice −20 — better, but only SCHED_FIFO
held 99.5 % over 5 minutes).  Below 0 needs CAP_SYS_NICE or an RLIMIT_NICE grant
(``limits.conf``: ``@realtime - nice -20``), which many labs give where SCHED_FIFO is
not; otherwise a warning and nice 0.  Default 0: unchanged.

The loop starts when an executor first spins the node (a one-shot steady timer), so a node
built in a unit test and driven by direct method calls never gets a second thread.  An
exception in the loop body is re-raised on the executor thread (a guard condition), i.e. it
ends the process like an exception in an ordinary callback.
"""
from __future__ import annotations

import os
import threading
import time

from rclpy.callback_groups import CallbackGroup
from rclpy.clock import Clock, ClockType
from rclpy.guard_condition import GuardCondition

from free_common.rcl_waitset import SubscriptionWaiter


class PolledGroup(CallbackGroup):
    """Callback group whose entities the executor never waits on nor executes."""

    def can_execute(self, entity) -> bool:
        return False

    def beginning_execution(self, entity) -> bool:
        return False

    def ending_execution(self, entity) -> None:
        pass


# Threads that stay under normal scheduling when the process goes SCHED_FIFO: Fast DDS's
# flow-controller sender ("dds.asyn.<participant>.<controller>").  With synchronous publishing
# (rmw_fastrtps' default) a sample is sent by the thread that publishes it (the loop thread);
# this thread sends the repairs a reliable reader asks for.  Its work is set by the slowest
# reader of another process: a normally scheduled recorder starved on a loaded 2-core machine
# made the simulator's and the controller's sender threads spin at the real-time throttling
# limit (95 % of each core, measured per thread), which starved that reader further (the repairs
# never ended), the simulator's own loop thread (same priority, 0 %) and every other process.
NORMAL_THREADS = ('dds.asyn.',)


def _thread_name(tid: str) -> str:
    try:
        with open(f'/proc/self/task/{tid}/comm') as fh:
            return fh.read().strip()
    except OSError:
        return ''


def set_process_fifo(priority: int) -> int:
    """SCHED_FIFO ``priority`` (0: back to SCHED_OTHER) for every thread of this process
    except :data:`NORMAL_THREADS`; threads created later inherit their creator's policy,
    child processes do not (SCHED_RESET_ON_FORK).  Returns the number of threads set to
    ``priority``."""
    policy = (os.SCHED_FIFO if priority > 0 else os.SCHED_OTHER) | os.SCHED_RESET_ON_FORK
    param = os.sched_param(int(priority))
    normal = os.sched_param(0)
    n = 0
    for tid in os.listdir('/proc/self/task'):
        try:
            if priority > 0 and _thread_name(tid).startswith(NORMAL_THREADS):
                os.sched_setscheduler(int(tid), os.SCHED_OTHER | os.SCHED_RESET_ON_FORK, normal)
                continue
            os.sched_setscheduler(int(tid), policy, param)
            n += 1
        except ProcessLookupError:   # thread ended meanwhile
            pass
    return n


def set_process_nice(nice: int) -> int:
    """Nice value ``nice`` for every thread of this process (Linux nice is per thread;
    threads created later inherit their creator's).  Returns the number of threads changed."""
    n = 0
    for tid in os.listdir('/proc/self/task'):
        try:
            os.setpriority(os.PRIO_PROCESS, int(tid), int(nice))
            n += 1
        except ProcessLookupError:   # thread ended meanwhile
            pass
    return n


def apply_schedule(logger, name: str, priority: int = 0, nice: int = 0) -> None:
    """SCHED_FIFO ``priority`` (> 0) and/or ``nice`` (!= 0) for this process, each logged, or
    a warning and the default where not permitted (never an exception: the loop runs)."""
    if priority > 0:
        try:
            n = set_process_fifo(priority)
            logger.info(f'{name}: SCHED_FIFO priority {priority} ({n} threads)')
        except (OSError, AttributeError) as exc:
            logger.warning(f'{name}: cannot use SCHED_FIFO priority {priority} ({exc}); normal scheduling')
    if nice:
        try:
            n = set_process_nice(nice)
            logger.info(f'{name}: nice {nice} ({n} threads)')
        except OSError as exc:
            logger.warning(f'{name}: cannot use nice {nice} ({exc}; needs CAP_SYS_NICE or RLIMIT_NICE); '
                           f'nice {os.getpriority(os.PRIO_PROCESS, 0)}')


def _never(_msg):   # a polled subscription's callback is never called by an executor
    pass


class HotLoop:
    WAIT_NS = 100_000_000   # event-driven loop: re-check the stop flag at least this often

    def __init__(self, node, name: str = 'hot_loop', priority: int = 0, nice: int = 0):
        self.node = node
        self.name = name
        self.priority = int(priority)
        self.nice = int(nice)
        self.group = PolledGroup()
        self.lock = threading.RLock()
        self._stop = threading.Event()
        self._thread = None
        self._target = None
        self._exc = None
        self._wake = GuardCondition(None, None, context=node.context)   # not in the node: ours only
        self._crash = node.create_guard_condition(self._reraise)
        self._starter = None

    # ---------------------------------------------------------------- entities
    def subscription(self, msg_type, topic: str, qos, raw: bool = True):
        """A subscription the executor ignores; take its messages with :meth:`take_all`."""
        return self.node.create_subscription(msg_type, topic, _never, qos, raw=raw, callback_group=self.group)

    @staticmethod
    def take_all(sub, handler, limit: int = 1000) -> int:
        """Call ``handler(msg)`` for each message queued on ``sub`` (oldest first)."""
        handle, msg_type, raw = sub.handle, sub.msg_type, sub.raw
        n = 0
        while n < limit:
            with handle:
                got = handle.take_message(msg_type, raw)
            if got is None:
                break
            handler(got[0])
            n += 1
        return n

    # ---------------------------------------------------------------- loops
    def start_periodic(self, period_s, body):
        """Run ``body()`` every ``period_s`` (monotonic clock) under :attr:`lock`.

        ``period_s``: seconds, or a function returning them, called after each ``body()``
        (a rate that follows the node's state, e.g. the console's sampling)."""
        self._arm(self._periodic, (period_s if callable(period_s) else None,
                                   int(round(period_s * 1e9)) if not callable(period_s) else 0, body))

    def start_on_messages(self, sub, handler, check=None):
        """Run ``handler(msg)`` under :attr:`lock` for every message of polled ``sub``.

        ``check``: optional ``(period_s, fn)``; ``fn()`` then also runs in this thread under
        :attr:`lock` at least every ``period_s()`` seconds, after the messages of a wake-up or
        on the wait's timeout when none come — a watchdog (e.g. sensor silence) without a
        timer that wakes the executor (each executor wake-up costs ~200 µs of CPU here)."""
        self._arm(self._on_messages, (sub, handler, check))

    def _arm(self, fn, args):
        if self._target is not None:
            raise RuntimeError(f'{self.name}: already configured')
        self._target = (fn, args)
        self._starter = self.node.create_timer(0.0, self._start, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def _start(self):
        self.node.destroy_timer(self._starter)
        self._starter = None
        if self._thread is None and not self._stop.is_set():
            fn, args = self._target
            self._thread = threading.Thread(target=self._run, args=(fn, args), name=self.name, daemon=True)
            self._thread.start()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def apply_priority(self) -> None:
        """``priority`` > 0: SCHED_FIFO for this process; ``nice`` != 0: that nice value for
        its threads (each logged, or a warning and the default when not permitted).  Called
        by the loop thread as it starts; a process that runs the hot path in a thread of its
        own (``lockstep_composed``) calls :func:`apply_schedule` there."""
        apply_schedule(self.node.get_logger(), self.name, self.priority, self.nice)

    def _run(self, fn, args):
        try:
            self.apply_priority()
            fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the executor thread
            if self._stop.is_set():
                return
            self._exc = exc
            self.node.get_logger().fatal(f'{self.name} thread failed: {exc!r}')
            self._crash.trigger()

    def _reraise(self):
        if self._exc is not None:
            raise RuntimeError(f'{self.name} thread failed') from self._exc

    def _periodic(self, period_fn, period_ns: int, body):
        stop, lock, mono, sleep = self._stop, self.lock, time.monotonic_ns, time.sleep
        if period_fn is not None:
            period_ns = int(round(period_fn() * 1e9))
        next_t = mono() + period_ns
        while not stop.is_set():
            delay = next_t - mono()
            if delay > 0:
                sleep(delay * 1e-9)
            now = mono()
            if now - next_t >= period_ns:          # overran: skip the missed ticks
                next_t += (now - next_t) // period_ns * period_ns
            next_t += period_ns
            with lock:
                if stop.is_set():
                    break
                body()
                if period_fn is not None:
                    period_ns = int(round(period_fn() * 1e9))

    def _on_messages(self, sub, handler, check=None):
        ctx = self.node.context
        waiter = SubscriptionWaiter(ctx, sub, self._wake)
        stop, lock, take_all, mono = self._stop, self.lock, self.take_all, time.monotonic_ns
        period_s, check_fn = check if check is not None else (None, None)
        timeout, next_check = self.WAIT_NS, 0
        while not stop.is_set() and ctx.ok():
            waiter.wait(timeout)
            with lock:
                if stop.is_set():
                    break
                take_all(sub, handler)
                if check_fn is not None and mono() >= next_check:
                    period_ns = int(period_s() * 1e9)      # read each time: it may be set live
                    timeout = min(self.WAIT_NS, period_ns)
                    next_check = mono() + period_ns
                    check_fn()

    def stop(self, timeout: float = 2.0):
        """Stop the thread (before the node is destroyed)."""
        self._stop.set()
        try:
            self._wake.trigger()
        except Exception:  # noqa: BLE001 - context already shut down
            pass
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._starter is not None:
            try:
                self.node.destroy_timer(self._starter)
            except Exception:  # noqa: BLE001
                pass
            self._starter = None
        try:
            self._wake.destroy()
        except Exception:  # noqa: BLE001
            pass
