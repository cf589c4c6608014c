"""What the front ends check over ROS before and after they start a graph (uses rclpy).

* :func:`find_other_bench` — before any node starts: another bench already runs on this
  ROS domain with the same node names or publishes on the same command topic.  Two
  experiments on one domain deadlock the lockstep and mix their bags, so the second one
  refuses with a clear message (use another ``ROS_DOMAIN_ID`` or channel).
* :func:`check_came_up` — after the graph started: every process said it is configured
  (the launcher's start-up handshake), every node joined the graph, every managed
  (lifecycle, ``autostart``) node reached *active* (``get_state``), every IMU driver
  streams ``imu/data``.  A rig graph whose regulator driver stayed unconfigured (no
  NI-DAQmx, no device) or whose IMU never streams must say so on the console, not only in
  its log.

A :class:`GraphProbe` is one in-process rclpy node in a private context.
"""
from __future__ import annotations

import os
import signal
import time

from free_bringup.graph.spec import NodeSpec, hosted
from free_common import contract

IMU_EXECUTABLES = {'razor_imu', 'bno055_imu', 'vmu931_imu', 'arduino_bridge'}
# publishers that command a pressure (another bench driving "our" FREE)
CONSOLE = '/console'   # free_console console (./free console, graph.spec.console_spec)
COMMANDERS = {'controller', 'pressure_schedule', 'module_commander', 'free_player'}


def command_topics(specs: list[NodeSpec]) -> set[str]:
    """The ``pressure_cmd`` topics the graph's nodes publish or take."""
    out = set()
    for s in specs:
        if s.executable == 'regulator_driver':
            out |= {f'{contract.channel_namespace(int(c))}/{contract.PRESSURE_CMD}'
                    for c in s.parameters.get('channels', [0])}
        elif s.namespace and s.executable in ('simulator', 'controller', 'pressure_schedule'):
            out.add(f'{s.namespace.rstrip("/")}/{contract.PRESSURE_CMD}')
        elif s.executable == 'module_commander':
            out |= {f'{contract.channel_namespace(int(c))}/{contract.PRESSURE_CMD}'
                    for c in s.parameters.get('free_channels', [0, 1, 2, 3])}
    return out


class GraphProbe:
    """A private rclpy context + node for the front end's graph checks."""

    def __init__(self, name: str = 'free_launch'):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        # the nodes get LOCALHOST from the launcher; the probe must see what they see
        os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
        self.rclpy = rclpy
        self.context = Context()
        rclpy.init(context=self.context)
        self.node = Node(f'{name}_{os.getpid()}', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float):
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=min(0.05, max(0.0, end - time.monotonic())))

    def close(self):
        try:
            self.node.destroy_node()
        finally:
            self.rclpy.try_shutdown(context=self.context)


def _fq(ns: str, name: str) -> str:
    ns = ns.rstrip('/')
    return f'{ns}/{name}'


def find_other_bench(node, specs: list[NodeSpec], settle: float = 1.5, spin=None) -> str | None:
    """A sentence naming what of another bench is on this domain, or None.

    Waits up to ``settle`` s for discovery (returns at once on a hit): three of the bench's
    participant announcement periods (0.5 s, free_common.dds), so a peer whose first
    announcements this process missed is still heard twice.  ``node``: an rclpy
    node of the front end (it is ignored itself); ``spin(seconds)`` spins it meanwhile."""
    nodes = hosted(specs)    # a composed process: the nodes it hosts, each with its own name
    names = {s.fq_name for s in nodes}
    cmd_topics = sorted(command_topics(nodes))
    own = node.get_fully_qualified_name()
    end = time.monotonic() + settle
    while True:
        live = {_fq(ns, n) for n, ns in node.get_node_names_and_namespaces()} - {own}
        same = sorted(names & live)
        if same:
            return (f'another bench is running on ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}: '
                    f'node(s) {", ".join(same)} already exist; stop it, or use another ROS_DOMAIN_ID '
                    '(or channel) for this run')
        for t in cmd_topics:
            # the bench console publishes pressure_cmd only to vent (0 Pa): it sits beside a graph
            pubs = [i for i in node.get_publishers_info_by_topic(t)
                    if _fq(i.node_namespace, i.node_name) not in (own, CONSOLE)]
            known = [i for i in pubs if 'UNKNOWN' not in i.node_name]
            if pubs and not known and time.monotonic() < end:
                continue   # discovered the writer before its node: name it once known
            if pubs:
                pubs = known or pubs
                who = ', '.join(sorted({_fq(i.node_namespace, i.node_name) for i in pubs}))
                return (f'another bench is running on ROS_DOMAIN_ID={os.environ.get("ROS_DOMAIN_ID", "0")}: '
                        f'{who} already publishes {t}; stop it, or use another ROS_DOMAIN_ID '
                        '(or channel) for this run')
        if time.monotonic() >= end:
            return None
        if spin is not None:
            spin(0.1)
        else:
            time.sleep(0.1)


def describe_death(p) -> str:
    """One line on how the node process ``p`` (launcher.NodeProcess) died, then its log's last lines."""
    rc = p.popen.returncode
    how = f'killed by signal {signal.Signals(-rc).name}' if rc is not None and rc < 0 else f'exit code {rc}'
    tail = p.tail()
    return f'node {p.spec.fq_name} ({p.spec.package}/{p.spec.executable}) died: {how}' + (
        f'\n--- last lines of {p.log_path} ---\n{tail}' if tail else '')


def _lifecycle_state(probe: GraphProbe, fq_name: str, timeout: float) -> str | None:
    """The lifecycle state label of ``fq_name`` (None: no answer within ``timeout``)."""
    from lifecycle_msgs.srv import GetState
    cli = probe.node.create_client(GetState, f'{fq_name}/get_state')
    try:
        end = time.monotonic() + timeout
        while not cli.service_is_ready():
            if time.monotonic() >= end:
                return None
            probe.spin(0.05)
        fut = cli.call_async(GetState.Request())
        while not fut.done():
            if time.monotonic() >= end:
                return None
            probe.spin(0.05)
        return fut.result().current_state.label
    finally:
        probe.node.destroy_client(cli)


def check_came_up(probe: GraphProbe, runner, timeout: float = 15.0, should_stop=None,
                  start_timeout: float | None = None) -> list[str]:
    """Problems (one sentence each) of the drivers of ``runner``'s graph; [] when all are up.

    Every process must say it is configured (``GraphRunner.wait_ready``, within
    ``start_timeout`` s, default ``runner.START_TIMEOUT``); then, within ``timeout`` s of
    that, every node must join the graph, a managed node (``autostart``) must report
    *active* on ``get_state`` (its start-up configure/activate runs before its services
    answer), an IMU driver must publish ``imu/data``.  A required node dying meanwhile
    ends the wait (the caller reports the death); ``should_stop()`` true ends it too."""
    from sensor_msgs.msg import Imu
    if start_timeout is None:
        start_timeout = getattr(runner, 'START_TIMEOUT', timeout)
    problems = []
    seen = {}
    subs = []
    imus = [p for p in runner.procs if p.spec.executable in IMU_EXECUTABLES]
    for p in imus:
        topic = f'{p.spec.namespace.rstrip("/")}/{contract.IMU}'
        seen[p.spec.fq_name] = False
        subs.append(probe.node.create_subscription(
            Imu, topic, lambda _m, n=p.spec.fq_name: seen.__setitem__(n, True), contract.BENCH_QOS, raw=True))

    def stop_waiting():
        return runner.dead_required() is not None or (should_stop is not None and should_stop())
    try:
        # every process configured first (the start-up handshake: constructed, overrides
        # checked): a node that refuses its configuration (exit 2) may already have joined
        # the graph, so joining alone would let the launcher say "graph running" before it dies
        starting = runner.wait_ready(start_timeout, stop_waiting, idle=probe.spin)
        if stop_waiting():
            return problems
        end = time.monotonic() + timeout
        for p in starting:
            why = last_error(p)
            problems.append(f'{p.spec.fq_name} ({p.spec.executable}) did not finish its start-up (imports, '
                            f'configuration) within {start_timeout:g} s' + (f': {why}' if why else '')
                            + f' — see {p.log_path}')
        for p in runner.procs:   # a process that is not required exited during start-up
            if p.ready is False:
                head, _, _ = describe_death(p).partition('\n')
                why = last_error(p) or next((ln.strip() for ln in reversed(p.tail(5).splitlines()) if ln.strip()), '')
                problems.append(f'{head} during start-up' + (f': {why}' if why else '') + f' — see {p.log_path}')
        # then every node on the graph (the probe must see them for the checks below)
        missing = _wait_joined(probe, runner, end, stop_waiting)
        if stop_waiting():
            return problems
        for fq in missing:
            p = next((q for q in runner.procs if fq in {n.fq_name for n in (q.spec.nodes or [q.spec])}), None)
            why = last_error(p) if p is not None else ''
            problems.append(f'{fq} did not join the graph within {timeout:g} s' + (f': {why}' if why else '')
                            + (f' — see {p.log_path}' if p is not None else ''))
        for p in runner.procs:
            if not p.spec.parameters.get('autostart'):
                continue
            state = None
            while state is None and not stop_waiting() and time.monotonic() < end:
                state = _lifecycle_state(probe, p.spec.fq_name, min(1.0, max(0.05, end - time.monotonic())))
            if stop_waiting():
                return problems
            if state != 'active':
                why = last_error(p)
                problems.append(f'{p.spec.fq_name} ({p.spec.executable}) did not become active '
                                f'(state: {state or "no answer"})' + (f': {why}' if why else '')
                                + f' — see {p.log_path}')
        while not all(seen.values()) and not stop_waiting() and time.monotonic() < end:
            probe.spin(0.1)
        if stop_waiting():
            return problems
        for name, ok in seen.items():
            if not ok:
                p = next(q for q in imus if q.spec.fq_name == name)
                why = last_error(p)
                problems.append(f'{name} ({p.spec.executable}) published no imu/data within {timeout:g} s'
                                + (f': {why}' if why else '') + f' — see {p.log_path}')
        return problems
    finally:
        for s in subs:
            probe.node.destroy_subscription(s)


def _wait_joined(probe: GraphProbe, runner, end: float, stop_waiting) -> list[str]:
    """Wait until every node of ``runner``'s graph (the nodes a composed process hosts, each)
    is discovered, until ``end`` or ``stop_waiting()``; the names still missing."""
    want = {n.fq_name for p in runner.procs if p.ready for n in (p.spec.nodes or [p.spec])}
    while True:
        live = {_fq(ns, n) for n, ns in probe.node.get_node_names_and_namespaces()}
        missing = sorted(want - live)
        if not missing or stop_waiting() or time.monotonic() >= end:
            return missing
        probe.spin(0.1)


def last_error(p) -> str:
    """The last ERROR/WARN line of a node's log, shortened (the reason, in one line)."""
    for ln in reversed(p.tail(40).splitlines()):
        if '[ERROR]' in ln or '[WARN]' in ln:
            msg = ln.split(']: ', 1)[-1].strip()
            return msg[:600]
    return ''
