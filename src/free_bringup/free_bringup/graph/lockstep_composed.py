"""Composed lockstep: simulator, controller (and recorder) nodes in one process, stepped
without a DDS round trip per step and without the stock executor on the hot path.

Why: a distributed lockstep step is two DDS hops in series (``imu/data`` to the
controller, ``pressure_cmd`` back) plus the recorder's takes of eight messages, which
bounds it to a few times real time at 500 Hz on the 2-core bench machine (docs/benchmarks.md,
the lockstep rows: composed against distributed);
two nodes in one process on rclpy's SingleThreadedExecutor are no faster (252 µs median
ping-pong measured).  Here one loop thread hands the two hot messages over in-process:

* the nodes are the ordinary :class:`~free_sim.simulator_node.SimulatorNode` and
  :class:`~free_control.controller_node.ControllerNode` (same parameters, services,
  ``sim/run``, ``rotation_trajectory``, ``~/enable``, /clock, the same CDR encoding), with
  ``HOT_LOOP = False``: no ``pressure_cmd`` / ``imu/data`` subscription, no loop thread;
* their publishers are wrapped (:class:`_Tee`): every message is still published on its
  contract topic (the graph and tools see the same topics and stamps; with no remote
  reader a publish costs ~4 µs) and the two hot ones are also queued in-process;
* :class:`Loopback`'s thread feeds each queued IMU sample to the controller's
  ``_on_imu`` and each command to the simulator's ``_on_command`` — the very code the
  distributed nodes run on a received message, so the two modes compute the same
  messages with the same stamps (``test/test_composed_lockstep.py``);
* recording is off the critical path: the process's own eight topics go straight into
  the hosted recorder's bag (:meth:`RecorderNode.write_batch`, one batch per
  :data:`BATCH_STEPS` steps, log time by the recorder's own rule), while that recorder
  still subscribes (DDS, executor) to the rest (``rotation_trajectory``,
  ``rotation_setpoint``).

``loop_priority`` (simulator or controller; the higher if both) runs the process with
SCHED_FIFO, and ``loop_nice`` (the lower if both) gives its threads that nice value, like
the distributed nodes' loop threads do (free_common.hot_loop), applied by the loopback
thread as it starts.

Lockstep only (``simulator.clock_mode: lockstep``, ``controller.trigger: sample``).
Selected with ``composed: true`` in the graph config (``./free experiment fig6.16
--composed``); the recorder is hosted when ``FREE_COMPOSED_RECORDER=1`` (set by the graph).
"""
from __future__ import annotations

import collections
import os
import sys
import threading

from free_recording.recorder import RecorderNode

from free_common.hot_loop import apply_schedule
from free_common.node_main import run_node
from free_control.controller_node import ControllerNode
from free_sim.simulator_node import SimulatorNode

BATCH_STEPS = 250          # lockstep steps per batch (both node locks held, then one bag write)
RECORDER_ENV = 'FREE_COMPOSED_RECORDER'


class _Tee:
    """A publisher that also hands every message to this process: ``queue`` (loopback)
    and/or ``batch`` (``(topic, log time, data)`` for the bag)."""

    __slots__ = ('pub', 'topic', 'queue', 'batch', 'log_time', 'wake')

    def __init__(self, pub, queue=None, batch=None, log_time=None, wake=None):
        self.pub, self.topic = pub, pub.topic_name
        self.queue, self.batch, self.log_time, self.wake = queue, batch, log_time, wake

    def publish(self, data: bytes):
        self.pub.publish(data)
        if self.batch is not None:
            self.batch.append((self.topic, self.log_time(data), data))
        if self.queue is not None:
            self.queue.append(data)
            self.wake.set()

    def __getattr__(self, name):
        return getattr(self.pub, name)


class Loopback:
    """The lockstep round trip in-process (module docstring): a thread that passes queued
    samples to the controller and queued commands to the simulator until both are empty
    (run finished, paused, or the controller gave no command), then waits for a wake-up."""

    def __init__(self, sim: SimulatorNode, ctl: ControllerNode, recorder: RecorderNode | None = None):
        self.sim, self.ctl, self.recorder = sim, ctl, recorder
        self.samples: collections.deque = collections.deque()
        self.commands: collections.deque = collections.deque()
        self.pressures: collections.deque = collections.deque()   # measured pressure → controller
        self.batch: collections.deque | None = collections.deque() if recorder is not None else None
        self.wake = threading.Event()
        self.stopping = threading.Event()
        self.steps = 0
        self._exc = None
        self._crash = sim.create_guard_condition(self._reraise)
        log_time = None
        if recorder is not None:
            has_header = recorder.log_time == 'header'
            now = recorder._now_ns
            log_time = lambda data: recorder.log_time_of(has_header, data, now)   # noqa: E731
        hot = {'pub_imu': self.samples, 'pub_cmd': self.commands, 'pub_pressure': self.pressures}
        for node, names in ((sim, ('pub_imu', 'pub_pressure', 'pub_state', 'pub_ext')),
                            (ctl, ('pub_cmd', 'pub_rot', 'pub_ref', 'pub_state'))):
            for name in names:
                pub = getattr(node, name)
                if recorder is not None:
                    recorder.add_own_topic(pub.topic_name, _type_name(pub.msg_type))
                setattr(node, name, _Tee(pub, hot.get(name), self.batch, log_time, self.wake))
        self._thread = threading.Thread(target=self._run, name='lockstep_loopback', daemon=True)

    def start(self):
        self._thread.start()
        self.wake.set()   # a sample published before the thread existed

    def request_stop(self):
        self.stopping.set()
        self.wake.set()

    def stop(self, timeout: float = 5.0):
        self.request_stop()
        if self._thread.is_alive() and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        self._write_batch()

    # ---------------------------------------------------------------- the thread
    def schedule(self):
        """(loop, nice) of this process: the node loop with the higher ``loop_priority`` (its
        name and node log the line) and the lower ``loop_nice`` of the simulator's and the
        controller's (both per process here, as in a distributed node: every thread, the DDS
        ones included)."""
        loops = (self.sim.loop, self.ctl.loop)
        return max(loops, key=lambda lp: lp.priority), min(lp.nice for lp in loops)

    def _run(self):
        try:
            # loop_priority / loop_nice as the distributed nodes apply them (same log lines, same refusals)
            loop, nice = self.schedule()
            apply_schedule(loop.node.get_logger(), loop.name, loop.priority, nice)
            while not self.stopping.is_set():
                self.wake.wait(0.1)
                self.wake.clear()
                while not self.stopping.is_set() and self._steps(BATCH_STEPS):
                    self._write_batch()
                self._write_batch()
        except BaseException as exc:  # noqa: BLE001 - handed to the executor thread
            self._exc = exc
            self.sim.get_logger().fatal(f'lockstep loopback failed: {exc!r}')
            self._crash.trigger()

    def _steps(self, limit: int) -> int:
        """Up to ``limit`` round trips under both nodes' locks; returns how many ran."""
        samples, commands, pressures = self.samples, self.commands, self.pressures
        on_imu, on_command, on_pressure = self.ctl._on_imu, self.sim._on_command, self.ctl._on_pressure
        n = 0
        with self.sim.loop.lock, self.ctl.loop.lock:
            while n < limit and (samples or commands):
                while pressures:         # the measured pressure before the sample (anti-windup)
                    on_pressure(pressures.popleft())
                while samples:
                    on_imu(samples.popleft())
                while commands:          # the reply publishes the next sample (or nothing)
                    on_command(commands.popleft())
                n += 1
        self.steps += n
        return n

    def _write_batch(self):
        batch = self.batch
        if batch and self.recorder is not None:
            items = []
            while batch:
                items.append(batch.popleft())
            self.recorder.write_batch(items)

    def _reraise(self):
        if self._exc is not None:
            raise RuntimeError('lockstep loopback thread failed') from self._exc


def _type_name(cls) -> str:
    mod = cls.__module__.split('.')   # e.g. sensor_msgs.msg._imu
    return f'{mod[0]}/msg/{cls.__name__}'


class ComposedSimulator(SimulatorNode):
    HOT_LOOP = False
    loopback: Loopback | None = None
    _early = None

    def _publish_sample(self, x):
        if self.loopback is None:   # not paused: the first sample, before the loopback exists
            self._early = x
            return
        super()._publish_sample(x)

    def publish_early_sample(self):
        with self.loop.lock:
            early, self._early = self._early, None
            if early is not None:
                self._publish_sample(early)

    def request_stop(self):
        if self.loopback is not None:
            self.loopback.request_stop()

    def on_exit(self):
        if self.loopback is not None:   # the last batch goes into the bag before it closes
            self.loopback.stop()
        super().on_exit()


class ComposedController(ControllerNode):
    HOT_LOOP = False


def make_nodes() -> list:
    sim = ComposedSimulator()
    if sim.clock_mode != 'lockstep':
        raise ValueError('lockstep_composed runs lockstep only (simulator clock_mode: lockstep)')
    ctl = ComposedController()
    if ctl.trigger != 'sample':
        raise ValueError('lockstep_composed needs controller trigger: sample')
    rec = RecorderNode() if os.environ.get(RECORDER_ENV) == '1' else None
    sim.loopback = Loopback(sim, ctl, rec)
    sim.publish_early_sample()
    sim.loopback.start()
    sim.get_logger().info('composed lockstep: simulator + controller' + (' + recorder' if rec else '') +
                          ' in one process, in-process loopback of imu/data and pressure_cmd')
    return [sim, ctl] + ([rec] if rec is not None else [])


def main(args=None):
    return run_node(make_nodes, 'lockstep_composed', args)


if __name__ == '__main__':
    sys.exit(main())
