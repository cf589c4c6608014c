"""The experiment's own in-process rclpy node: waits until the graph is wired, sends the
timed commands (latched, acknowledged), starts the simulator and watches clock, data and
driver diagnostics.  Used by :func:`free_bringup.experiment.runner.run_experiment`."""
from __future__ import annotations

import os
import time
from typing import TYPE_CHECKING

from free_bringup.experiment.config import ExperimentError
from free_bringup.graph.launcher import describe_death
from free_common import contract

if TYPE_CHECKING:
    from free_bringup.experiment.schedules import Experiment
    from free_bringup.graph.launcher import GraphRunner


class Orchestrator:
    """In-process rclpy node that wires, starts and watches an experiment."""

    def __init__(self, namespace: str, lockstep: bool, open_loop: bool = False):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Bool
        from trajectory_msgs.msg import JointTrajectory
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node('experiment', namespace=namespace, context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        latched = contract.SCHEDULE_QOS
        self.pub_traj = self.node.create_publisher(JointTrajectory, 'rotation_trajectory', latched)
        # open loop: the pressure program for free_control's pressure_schedule node
        self.pub_schedule = self.node.create_publisher(JointTrajectory, 'pressure_schedule', latched) \
            if open_loop else None
        self.pub_run = self.node.create_publisher(Bool, 'sim/run', contract.COMMAND_LATCHED_QOS)
        self.sim_time = None
        self.last_clock_wall = time.monotonic()
        self.driver_error = None
        if lockstep:
            self.node.create_subscription(Clock, '/clock', self._on_clock, 10)

    def watch_drivers(self, status_names: list[str]):
        """Fail the run when one of these diagnostics statuses (a driver's own status, e.g.
        ``/regulator: driver``) reports ERROR — e.g. its DAQ did not open at configure."""
        from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        names = set(status_names)
        if not names:
            return

        self.driver_commands = {}   # '<driver fq name>: channel <i>' -> commands the driver took

        def _on_diag(arr):
            for st in arr.status:
                if st.name in names and st.level == DiagnosticStatus.ERROR and self.driver_error is None:
                    self.driver_error = f'{st.name}: {st.message}'
                if ': channel ' in st.name and st.name.split(': channel ')[0] + ': driver' in names:
                    for kv in st.values:
                        if kv.key == 'commands':
                            try:
                                self.driver_commands[st.name] = int(kv.value)
                            except ValueError:
                                pass
        self.node.create_subscription(DiagnosticArray, '/diagnostics', _on_diag,
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))

    def check(self, runner: GraphRunner):
        """Raise if a required node died or a watched driver reported an error."""
        dead = runner.dead_required()
        if dead is not None:
            raise ExperimentError(describe_death(dead))
        if self.driver_error is not None:
            fq_name = self.driver_error.split(':', 1)[0]
            procs = [p for p in runner.procs if p.spec.fq_name == fq_name]
            tail = procs[0].tail(3) if procs else ''
            raise ExperimentError(f'driver error: {self.driver_error}' + (
                f'\n--- last lines of {procs[0].log_path} ---\n{tail}' if tail else
                f' (node logs in {runner.log_dir})'))

    def _on_clock(self, msg):
        self.sim_time = msg.clock.sec + msg.clock.nanosec * 1e-9
        self.last_clock_wall = time.monotonic()

    def watch_recorder(self, recorder_fq_name: str):
        from std_msgs.msg import UInt64
        self.recorder_count = None
        self.recorder_changed = time.monotonic()

        def _on(msg):
            if msg.data != self.recorder_count:
                self.recorder_count = msg.data
                self.recorder_changed = time.monotonic()
        self.node.create_subscription(UInt64, f'{recorder_fq_name}/received', _on, 10)

    def watch_camera(self, info_topic: str):
        """Follow the stamps of the camera's frames (``camera/camera_info``: one per frame,
        stamped like the frame, small — not the 300 kB images)."""
        from sensor_msgs.msg import CameraInfo

        from free_common.qos import IMAGE_QOS
        self.camera_stamp = None
        self.camera_changed = time.monotonic()

        def _on(msg):
            self.camera_stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
            self.camera_changed = time.monotonic()
        self.node.create_subscription(CameraInfo, info_topic, _on, IMAGE_QOS)

    def wait_camera_caught_up(self, stamp: float, alive, stalled: float = 30.0) -> str:
        """Spin until a frame stamped ≥ ``stamp`` was seen; '' then, else why not (the
        camera process is gone, ``alive()`` false, or no new frame for ``stalled`` s)."""
        self.camera_changed = time.monotonic()
        while self.camera_stamp is None or self.camera_stamp < stamp:
            if not alive():
                return 'the simulated camera is gone'
            if time.monotonic() - self.camera_changed > stalled:
                return f'no new camera frame for {stalled:.0f} s'
            self.spin(0.05)
        return ''

    def wait_recorder_quiet(self, quiet: float, timeout: float):
        """Spin until the recorder's message count has not changed for ``quiet`` s."""
        if not hasattr(self, 'recorder_count'):
            self.spin(1.0)
            return
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            self.spin(0.05)
            if self.recorder_count is not None and time.monotonic() - self.recorder_changed >= quiet:
                return

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.02, max(0.0, end - time.monotonic())))

    def wait_wired(self, expected: list[tuple[str, str]], runner: GraphRunner, timeout: float):
        """Wait until every process said it is configured (the launcher's start-up handshake,
        ``GraphRunner.wait_ready``, within ``runner.START_TIMEOUT`` s of the call) and each
        (topic, node name) subscription exists (within ``timeout`` s of the last "up")."""
        start_end = time.monotonic() + runner.START_TIMEOUT
        deadline = None    # set when every process is up
        missing = expected
        names = {n.fq_name for p in runner.procs for n in (p.spec.nodes or [p.spec])}
        starting = runner.procs
        while deadline is None or time.monotonic() < deadline:
            # a node subscribes while it is constructed, before its overrides are checked: a
            # wired graph may still lose a node to its configuration — only "up" counts
            starting = runner.wait_ready(0.0)
            if starting and time.monotonic() >= start_end:
                raise ExperimentError(f'graph not up after {runner.START_TIMEOUT:.0f} s: '
                                      f'{", ".join(p.spec.fq_name for p in starting)} still starting '
                                      f'(imports, configuration; see logs in {runner.log_dir})')
            if not starting and deadline is None:
                deadline = time.monotonic() + timeout
            self.check(runner)
            for p in runner.procs:
                if p.ready is False:   # exited during start-up (a process that is not required)
                    head, _, tail = describe_death(p).partition('\n')
                    raise ExperimentError(f'{head}, before the graph was wired' + (f'\n{tail}' if tail else ''))
            # a second bench on this domain that the start-up check missed (slow discovery):
            # every node name of our graph twice
            live = [f'{ns.rstrip("/")}/{n}' for n, ns in self.node.get_node_names_and_namespaces()]
            twice = sorted(n for n in names if live.count(n) > 1)
            if twice:
                dom = os.environ.get('ROS_DOMAIN_ID', '0')
                raise ExperimentError(f'another bench is running on ROS_DOMAIN_ID={dom}: node(s) {", ".join(twice)} '
                                      'exist twice; stop it, or use another ROS_DOMAIN_ID (or channel)')
            missing = [(t, n) for t, n in expected
                       if n not in {i.node_name for i in self.node.get_subscriptions_info_by_topic(t)}]
            if not missing and not starting:
                return
            # a node (required or not) that died before its subscriptions were seen: say so
            # now, not as a wiring timeout naming its topic
            for p in runner.procs:
                if p.spec.name in {n for _, n in missing} and p.popen.poll() is not None:
                    head, _, tail = describe_death(p).partition('\n')
                    raise ExperimentError(f'{head}, before the graph was wired' + (f'\n{tail}' if tail else ''))
            self.spin(0.1)
        raise ExperimentError('graph not wired after %.0f s; missing subscriptions: %s' % (
            timeout, ', '.join(f'{n} on {t}' for t, n in missing)))

    # Handshake limits: a base plus a share per message and reader, times the machine's load
    # per core (at least 1): a loaded machine delays DDS acknowledgements and executors by its
    # run queue, so a fixed short deadline failed a start at load 3.5 on 2 cores.
    HANDSHAKE_BASE = 10.0       # s
    HANDSHAKE_PER_MESSAGE = 0.5  # s per message and matched reader
    PROGRESS_EVERY = 5.0        # s between progress lines while a handshake waits

    def handshake_limit(self, messages: int = 1, readers: int = 1) -> float:
        """The limit (s) for a handshake of ``messages`` to ``readers`` on this machine now."""
        load = os.getloadavg()[0] / max(os.cpu_count() or 1, 1)
        return (self.HANDSHAKE_BASE + self.HANDSHAKE_PER_MESSAGE * max(messages, 1) * max(readers, 1)) * max(1.0, load)

    def _wait_handshake(self, done, what: str, limit: float, runner: GraphRunner | None, progress=print):
        """Wait until ``done()`` (polled, spinning between), up to ``limit`` s; a dead node of
        the graph fails at once (the readiness it was to give will not come), a progress line
        every :data:`PROGRESS_EVERY` s says what is awaited; over the limit, one-line error."""
        t0 = time.monotonic()
        note = t0 + self.PROGRESS_EVERY
        while not done():
            now = time.monotonic()
            if runner is not None:
                self.check(runner)
            if now - t0 > limit:
                raise ExperimentError(f'{what}: no answer within {limit:.0f} s (the limit for this handshake at '
                                      f'load {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores)')
            if now >= note:
                progress(f'  waiting for {what} ({now - t0:.0f} s of at most {limit:.0f} s)', flush=True)
                note += self.PROGRESS_EVERY
            self.spin(0.02)

    def _wait_acked(self, pub, what: str, messages: int, runner: GraphRunner | None):
        from rclpy.duration import Duration as RclDuration
        limit = self.handshake_limit(messages, pub.get_subscription_count())
        self._wait_handshake(lambda: pub.wait_for_all_acked(RclDuration(seconds=0.2)), what, limit, runner)

    def send_commands(self, exp: Experiment, t0_ns: int, runner: GraphRunner | None = None):
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from free_common.msgs import stamp_from_ns
        for cmd in exp.commands:
            msg = JointTrajectory()
            msg.header.stamp = stamp_from_ns(t0_ns + int(round(cmd.start * 1e9)))
            msg.joint_names = ['rotation']
            for tfs, pos in cmd.waypoints:
                pt = JointTrajectoryPoint()
                pt.positions = [float(pos)]
                pt.velocities = [0.0]
                pt.time_from_start = Duration(sec=int(tfs), nanosec=int(round((tfs % 1.0) * 1e9)))
                msg.points.append(pt)
            self.pub_traj.publish(msg)
        self._wait_acked(self.pub_traj, f'controller/recorder to acknowledge the {len(exp.commands)} experiment '
                         'commands', len(exp.commands), runner)
        self.barrier('controller', runner=runner)

    def barrier(self, node_name: str, timeout: float | None = None, runner: GraphRunner | None = None):
        """Return once ``node_name`` (in this namespace) has *handled* what it has received.

        ``wait_for_all_acked`` means the goals are in the node's DDS reader, not that its
        executor ran the callback: on a loaded machine that can come after ``sim/run`` and
        the first lockstep steps, so a goal due at t = 0 starts late and two runs differ.
        A parameter-service round trip is answered by the same executor, which takes a
        node's ready subscriptions before its services (rclpy's executor order), so its
        reply comes after the goals were queued."""
        from rcl_interfaces.srv import GetParameters
        cli = self.node.create_client(GetParameters, f'{node_name}/get_parameters')
        limit = self.handshake_limit() if timeout is None else float(timeout)
        try:
            self._wait_handshake(cli.service_is_ready, f'{node_name} to offer its parameter service', limit, runner)
            fut = cli.call_async(GetParameters.Request(names=[]))
            self._wait_handshake(fut.done, f'{node_name} to answer after the commands (it has handled them)',
                                 limit, runner)
        finally:
            self.node.destroy_client(cli)

    def send_pressure_schedule(self, exp: Experiment, t0_ns: int, runner: GraphRunner | None = None):
        """The open-loop program (``exp.pressure_schedule``) as one latched JointTrajectory
        (joint ``pressure``, stamp = t0, levels held from each point's time_from_start on)."""
        from builtin_interfaces.msg import Duration
        from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

        from free_common.msgs import stamp_from_ns
        msg = JointTrajectory()
        msg.header.stamp = stamp_from_ns(t0_ns)
        msg.joint_names = ['pressure']
        for t, p in exp.pressure_schedule:
            ns = int(round(float(t) * 1e9))
            msg.points.append(JointTrajectoryPoint(
                positions=[float(p)], time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        self.pub_schedule.publish(msg)
        self._wait_acked(self.pub_schedule, 'pressure_schedule/recorder to acknowledge the pressure program', 1, runner)
        self.barrier('pressure_schedule', runner=runner)

    def wait_streaming(self, topics: list[tuple[str, type]], runner: GraphRunner, timeout: float):
        """Wait until a message arrived on each (topic, type): the devices really stream."""
        seen = set()
        subs = [self.node.create_subscription(typ, topic, lambda _m, t=topic: seen.add(t),
                                              contract.BENCH_QOS, raw=True) for topic, typ in topics]
        try:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                self.check(runner)
                if len(seen) == len(topics):
                    return
                self.spin(0.1)
            raise ExperimentError('no data after %.0f s on: %s (see the node logs in %s)' % (
                timeout, ', '.join(t for t, _ in topics if t not in seen), runner.log_dir))
        finally:
            for sub in subs:
                self.node.destroy_subscription(sub)

    def wait_commands_reach_driver(self, channel_status: str, runner: GraphRunner, timeout: float):
        """Wait until the regulator driver's diagnostics show commands arriving on the channel
        (``<driver>: channel <i>``, its ``commands`` counter rising).  Seeing the driver's
        subscription in the graph is not enough: on a loaded machine the controller's writer
        can match it seconds later, and a set-point sent before that would wind the integrator
        up against a vented regulator (measured: 2.5 s of 10 psi commands lost, then a runaway)."""
        deadline = time.monotonic() + timeout
        first = None
        while time.monotonic() < deadline:
            self.check(runner)
            n = self.driver_commands.get(channel_status)
            if n is not None:
                if first is None:
                    first = n
                elif n > first:
                    return
            self.spin(0.1)
        raise ExperimentError(f'the regulator driver took no pressure_cmd within {timeout:.0f} s '
                              f'({channel_status}: {self.driver_commands.get(channel_status)} commands); '
                              f'see the controller and regulator logs in {runner.log_dir}')

    def start_sim(self):
        from std_msgs.msg import Bool
        self.pub_run.publish(Bool(data=True))

    def close(self):
        self.node.destroy_node()
        self.rclpy.shutdown(context=self.context)
