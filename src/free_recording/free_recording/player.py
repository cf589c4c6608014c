"""``./free play BAG``: play a bag into a live ROS 2 graph (for labs without rosbag2).

Safety: command topics (``pressure_cmd``, ``rotation_setpoint``, ``rotation_trajectory``,
``pressure_schedule``, ``motion``) are not replayed while a driver is on the graph (a driver node,
or any non-bench subscriber of a command topic); the player says which it left out, and
``--allow-commands`` replays them.  Before the first message the player discovers the graph
(``--discovery``: at least that long, longer while the graph is still changing; see
:meth:`PlayerNode.discover`); a driver found later blocks the rest.

Features (the rosbag2 ``play`` options a bench needs): topic selection (``--topics``,
``--exclude``, ``--regex``), remapping (``--remap FROM:=TO``, FROM an exact topic or a
namespace prefix such as ``/free0:=/free1``), ``--rate`` factor, ``--loop``,
``--start-offset`` (s from the bag start), ``/clock`` publishing (``--clock [HZ]``, bag
time; combine with ``use_sim_time`` in the receiving nodes), pause/resume through a
``std_msgs/Bool`` on ``~/pause`` (true = pause, false = resume) or the space bar on a
terminal (``q`` quits).

Timing: each message is published when the wall clock since the start, times ``rate``
and minus paused time, reaches its recorded log time since the start -- the recorder's
clock (sim time in lockstep runs).  Messages are published as the raw CDR bytes from the
bag (``publisher.publish(bytes)``), so nothing is re-serialised.

The timing core (:class:`Playback`) is plain Python with an injectable clock so it can be
tested deterministically; rclpy is imported only by :class:`PlayerNode` and :func:`main`.
"""
from __future__ import annotations

import argparse
import importlib
import re
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Iterable, Iterator

from free_analysis.bag.data import BagError
from free_analysis.bag.reader import BagReader

from free_common import contract
from free_common.units import positive_finite


# ---------------------------------------------------------------------------- selection
def parse_remaps(specs: Iterable[str]) -> list[tuple[str, str]]:
    out = []
    for s in specs or ():
        if ':=' not in s:
            raise ValueError(f'remap {s!r}: expected FROM:=TO')
        a, b = s.split(':=', 1)
        a, b = a.strip(), b.strip()
        if not a.startswith('/') or not b.startswith('/'):
            raise ValueError(f'remap {s!r}: use absolute names (/free0/pressure:=/free1/pressure or /free0:=/free1)')
        out.append((a.rstrip('/') or '/', b.rstrip('/') or '/'))
    return out


def remap_topic(topic: str, remaps: list[tuple[str, str]]) -> str:
    """First matching rule wins: exact topic, else namespace prefix (``/free0`` matches ``/free0/x``)."""
    for a, b in remaps:
        if topic == a:
            return b
    for a, b in remaps:
        if topic.startswith(a + '/'):
            return b + topic[len(a):]
    return topic


def select_topics(available: Iterable[str], topics=None, exclude=None, regex: str | None = None) -> list[str]:
    avail = list(available)
    chosen = [t for t in avail if (not topics or t in topics) and (not regex or re.search(regex, t))
              and t not in set(exclude or ())]
    if topics:
        missing = [t for t in topics if t not in avail]
        if missing:
            raise BagError(f'topics not in the bag: {", ".join(missing)} (have: {", ".join(avail)})')
    return chosen


# ---------------------------------------------------------------------------- command guard
# Topics that move the rig: replayed into a live rig they would drive the regulators from a
# recording.  Refused by default while a driver is on the graph (``--allow-commands`` replays them).
COMMAND_TOPICS = (contract.PRESSURE_CMD, contract.ROTATION_SETPOINT, contract.ROTATION_TRAJECTORY,
                  contract.PRESSURE_SCHEDULE, 'motion')
# Nodes that act on hardware (bench node names) ...
DRIVER_NODES = ('regulator', 'regulator_driver', 'module_commander', 'arduino_bridge')
# ... and bench nodes that may subscribe to a command topic without touching hardware themselves.
NON_ACTUATING_NODES = ('recorder', 'simulator', 'controller', 'pressure_schedule')


def is_command_topic(topic: str) -> bool:
    return any(topic == '/' + c or topic.endswith('/' + c) for c in COMMAND_TOPICS)


def find_drivers(nodes: Iterable[tuple[str, str]], subscribers: dict, own: str) -> list[str]:
    """Drivers on a graph: driver-named nodes, and any other node subscribing to a command topic.

    ``nodes`` are (name, namespace) pairs; ``subscribers`` maps command topics on the graph
    to the (name, namespace) pairs of their subscribers.  Returns fully qualified names.
    """
    def fq(name, ns):
        return f'{ns.rstrip("/")}/{name}'
    found = {fq(n, ns) for n, ns in nodes if n in DRIVER_NODES}
    for topic, subs in subscribers.items():
        for n, ns in subs:
            if n not in NON_ACTUATING_NODES and n != own and not n.startswith('_'):
                found.add(f'{fq(n, ns)} (subscribes to {topic})')
    return sorted(found)


# ---------------------------------------------------------------------------- timing core
@dataclass
class PlayStats:
    published: int = 0
    per_topic: dict = field(default_factory=dict)
    loops: int = 0
    clock_published: int = 0
    max_lateness_s: float = 0.0
    wall_s: float = 0.0
    stopped: bool = False


class Playback:
    """Publish time-stamped messages at their recorded pace (rate factor, pause, loop, /clock).

    ``source()`` returns an iterator of (t_ns, topic, data) in time order; it is called
    again for every loop.  ``publish(topic, data)`` and ``clock(t_ns)`` are callbacks.
    """

    def __init__(self, source: Callable[[], Iterator[tuple]], publish: Callable[[str, bytes], None],
                 rate: float = 1.0, start_offset: float = 0.0, loop: bool = False,
                 clock: Callable[[int], None] | None = None, clock_hz: float = 100.0, paused: bool = False,
                 now: Callable[[], float] = time.monotonic, sleep: Callable[[float], None] = time.sleep,
                 max_sleep: float = 0.05, bag_start_ns: int | None = None):
        if not rate > 0:
            raise ValueError(f'rate must be > 0, got {rate!r}')
        if start_offset < 0:
            raise ValueError(f'start offset must be >= 0 s, got {start_offset!r}')
        self.source = source
        self.publish = publish
        self.rate = float(rate)
        self.offset_ns = int(round(start_offset * 1e9))
        self.loop = loop
        self.clock = clock
        self.clock_period = 1.0 / clock_hz if clock and clock_hz > 0 else None
        self.now = now
        self.sleep = sleep
        self.max_sleep = max_sleep
        self.bag_start_ns = bag_start_ns
        self._paused = paused
        self._pause_started = now() if paused else None
        self._paused_total = 0.0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self.stats = PlayStats()
        self._wall0 = None
        self._bag0 = None
        self._next_clock = None

    # -- control (thread-safe)
    @property
    def paused(self) -> bool:
        return self._paused

    def pause(self):
        with self._lock:
            if not self._paused:
                self._paused = True
                self._pause_started = self.now()

    def resume(self):
        with self._lock:
            if self._paused:
                self._paused_total += self.now() - self._pause_started
                self._paused = False
                self._pause_started = None

    def toggle(self):
        (self.resume if self._paused else self.pause)()

    def stop(self):
        self._stop.set()

    @property
    def stop_requested(self) -> bool:
        return self._stop.is_set()

    # -- time mapping
    def bag_time_now(self) -> int:
        """Current playback position on the bag's clock (ns)."""
        if self._wall0 is None:
            return self._bag0 or 0
        with self._lock:
            paused = self._paused_total + ((self.now() - self._pause_started) if self._paused else 0.0)
        return self._bag0 + int(round((self.now() - self._wall0 - paused) * self.rate * 1e9))

    def _wall_for(self, t_ns: int) -> float:
        with self._lock:
            return self._wall0 + (t_ns - self._bag0) * 1e-9 / self.rate + self._paused_total

    def _wait_until(self, t_ns: int) -> bool:
        """Sleep until message time t_ns is due; publish /clock meanwhile. False if stopped."""
        while not self._stop.is_set():
            if self._paused:
                self._tick_clock(paused=True)
                self.sleep(self.max_sleep)
                continue
            now = self.now()
            due = self._wall_for(t_ns)
            self._tick_clock()
            if now >= due:
                late = now - due
                if late > self.stats.max_lateness_s:
                    self.stats.max_lateness_s = late
                return True
            wait = due - now
            if self.clock_period is not None:
                wait = min(wait, max(0.0, self._next_clock - now))
            self.sleep(min(wait, self.max_sleep))
        return False

    def _tick_clock(self, paused: bool = False):
        if self.clock_period is None:
            return
        now = self.now()
        if now >= self._next_clock:
            self.clock(self.bag_time_now())
            self.stats.clock_published += 1
            self._next_clock = now + self.clock_period

    def run(self) -> PlayStats:
        t_start = self.now()
        while not self._stop.is_set():
            it = self.source()
            first = True
            for t_ns, topic, data in it:
                if first:
                    base = self.bag_start_ns if self.bag_start_ns is not None else t_ns
                    self._bag0 = base + self.offset_ns
                    self._wall0 = self.now()
                    with self._lock:
                        self._paused_total = 0.0
                        if self._paused:
                            self._pause_started = self._wall0
                    self._next_clock = self._wall0
                    first = False
                if t_ns < self._bag0:
                    continue
                if not self._wait_until(t_ns):
                    break
                if self.publish(topic, data) is False:   # held back (the player's command guard)
                    continue
                self.stats.published += 1
                self.stats.per_topic[topic] = self.stats.per_topic.get(topic, 0) + 1
            if first or not self.loop or self._stop.is_set():
                break
            self.stats.loops += 1
        self.stats.stopped = self._stop.is_set()
        self.stats.wall_s = self.now() - t_start
        return self.stats


# ---------------------------------------------------------------------------- rclpy side
def message_class(type_name: str):
    """'sensor_msgs/msg/FluidPressure' -> the generated Python class (importlib)."""
    if not type_name or type_name.count('/') != 2:
        raise BagError(f'message type {type_name!r} is not a ROS 2 type name (package/msg/Name)')
    try:
        pkg, kind, name = type_name.split('/')
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ValueError, ImportError, AttributeError) as exc:
        raise BagError(f'message type {type_name} is not available in this ROS 2 environment ({exc})') from None


def _qos_for(conn, depth: int):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    reliability, durability = ReliabilityPolicy.RELIABLE, DurabilityPolicy.VOLATILE
    if conn.qos:
        try:
            from rosbags.rosbag2.metadata import parse_qos
            q = parse_qos(conn.qos)
            if q:
                if q[0].reliability.name.lower() == 'best_effort':
                    reliability = ReliabilityPolicy.BEST_EFFORT
                if q[0].durability.name.lower() == 'transient_local':
                    durability = DurabilityPolicy.TRANSIENT_LOCAL
        except Exception:  # noqa: BLE001 - unknown QoS text: keep the defaults
            pass
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=reliability, durability=durability)


@dataclass
class PlayOptions:
    topics: list | None = None
    exclude: list | None = None
    regex: str | None = None
    remap: list = field(default_factory=list)   # ['FROM:=TO', ...]
    rate: float = 1.0
    loop: bool = False
    start_offset: float = 0.0
    clock_hz: float = 0.0                        # 0: no /clock
    paused: bool = False
    qos_depth: int = 100
    wait_for_subscribers: float = 0.0            # s to wait until every publisher is matched
    delay: float = 0.0                           # s before the first message
    allow_commands: bool = False                 # replay command topics even with a driver on the graph
    discovery: float = 4.0                       # s (from the node's creation) to discover the graph before
                                                 # the first message, at least (see PlayerNode.discover)


# Discovery before the first message (PlayerNode.discover): the graph counts as settled when
# nothing in it changed for SETTLE_S; the wait ends at DISCOVERY_CAP x the discovery time.
SETTLE_S = 1.0
DISCOVERY_CAP = 3.0


class PlayerNode:
    """An rclpy node that plays a bag (see module docstring). ``play()`` blocks."""

    def __init__(self, bag_path, options: PlayOptions | None = None, context=None, node_name: str = 'free_player'):
        from rclpy.node import Node
        from std_msgs.msg import Bool
        self.options = o = options or PlayOptions()
        self.reader = BagReader(bag_path)
        self.warnings = list(self.reader.warnings)
        names = select_topics(self.reader.connections, o.topics, o.exclude, o.regex)
        foreign = self.reader.not_ros()
        skipped = [t for t in names if t in foreign]
        self.notes = []
        if skipped:   # e.g. an MCAP's json channel or a channel without schema: play the ROS ones
            names = [t for t in names if t not in foreign]
            self.notes.append(f'play: skipping {len(skipped)} channel{"s" * (len(skipped) > 1)} that are not '
                              'ROS 2 messages: ' + '; '.join(f'{t} ({foreign[t]})' for t in skipped))
            if not names:
                self.reader.close()
                raise BagError(f'nothing to play: {", ".join(skipped)} cannot be played as ROS 2 messages')
        self.remaps = parse_remaps(o.remap)
        if o.clock_hz:
            names = [t for t in names if t != '/clock']   # we publish our own clock
        self.topics = names
        self.command_topics = [t for t in names if is_command_topic(t) or is_command_topic(remap_topic(t, self.remaps))]
        self.blocked: set = set()
        self.held = 0                     # command messages held back: a matched reader not yet identified
        self._matched: dict = {}          # command topic -> (matched readers, all identified as non-drivers)
        self.node_name = node_name
        owner = self

        class _PlayerRosNode(Node):
            """The ROS node of the player; ``run_node`` drives it through these hooks."""

            def run(self, executor, stop_event):
                owner._executor = executor
                stats = owner.play()
                print(f'published {stats.published} messages in {stats.wall_s:.2f} s'
                      + (f', {owner.held} command messages held (no reader, or not identified yet)'
                         if owner.held else '')
                      + (f', {stats.loops} loops' if stats.loops else '') + (' (stopped)' if stats.stopped else ''),
                      file=sys.stderr)
                return 0

            def request_stop(self):
                owner.stop()

            def on_exit(self):
                owner._stopping = True
                owner.reader.close()

        self.node = _PlayerRosNode(node_name, context=context)
        self._created = time.monotonic()
        self.publishers = {}
        self.out_names = {}
        for t in names:
            conn = self.reader.connections[t]
            out = remap_topic(t, self.remaps)
            self.out_names[t] = out
            self.publishers[t] = self.node.create_publisher(message_class(conn.msgtype), out,
                                                            _qos_for(conn, o.qos_depth))
        self.clock_pub = None
        if o.clock_hz:
            from rosgraph_msgs.msg import Clock
            self.clock_pub = self.node.create_publisher(Clock, '/clock', contract.CLOCK_QOS)
        self.node.create_subscription(Bool, '~/pause', self._on_pause, 10)
        if self.command_topics and not o.allow_commands:
            self.node.create_timer(0.25, self._guard_commands)   # a driver that joins later is caught too
        starts = [self._first_time()]
        self.playback = Playback(self._source, self._publish, rate=o.rate, start_offset=o.start_offset,
                                 loop=o.loop, clock=self._publish_clock if o.clock_hz else None,
                                 clock_hz=o.clock_hz or 100.0, paused=o.paused, bag_start_ns=starts[0])
        self._context = context
        self._executor = None
        self._spin_thread = None

    def _first_time(self):
        lo = None
        for _, seg in self.reader._segments(self.topics):
            if seg.lt.size:
                m = int(seg.lt.min())
                lo = m if lo is None else min(lo, m)
        return lo

    def _source(self):
        return ((t, topic, data) for t, topic, _, data in self.reader.iter_raw(self.topics)
                if topic not in self.blocked)

    def _publish(self, topic: str, data: bytes):
        if topic in self.blocked:
            return False
        pub = self.publishers[topic]
        if topic in self.command_topics and not self.options.allow_commands and not self._readers_known(topic, pub):
            self.held += 1
            return False
        pub.publish(data)
        return True

    def _readers_known(self, topic: str, pub) -> bool:
        """A command message goes out only to readers we have identified: whenever the number
        of matched readers changes, the graph is checked again (a driver among them blocks the
        topic); while DDS has matched a reader the graph does not show (or name) yet, or no
        reader at all, hold the message.
        Discovery on a loaded machine can take seconds, so a timer alone is not enough."""
        n = pub.get_subscription_count()
        state = self._matched.get(topic)
        if state is None or state[0] != n or not state[1]:
            self._guard_commands()
            if topic in self.blocked:
                return False
            try:
                infos = self.node.get_subscriptions_info_by_topic(self.out_names.get(topic, topic))
            except Exception:  # noqa: BLE001 - graph query during shutdown
                infos = []
            # identified = its node is known: DDS reports an endpoint before its participant's
            # node names (then '_NODE_NAME_UNKNOWN_'), and such a reader may be the driver's
            seen = sum(1 for i in infos if not i.node_name.startswith('_NODE_'))
            # no matched reader: nothing would be delivered now, but a reader matching between
            # this check and the publish would get it unidentified — hold until one is matched
            state = (n, n > 0 and seen >= n)
            self._matched[topic] = state
        return state[1]

    def graph(self) -> tuple[list, dict]:
        """The graph as this node sees it: its nodes ((name, namespace) pairs) and the
        subscribers of every command topic on it (topic -> sorted (name, namespace) pairs)."""
        node = self.node
        subs = {}
        for topic, _types in node.get_topic_names_and_types():
            if is_command_topic(topic):
                infos = node.get_subscriptions_info_by_topic(topic)
                subs[topic] = sorted((i.node_name, i.node_namespace) for i in infos)
        return sorted(node.get_node_names_and_namespaces()), subs

    def drivers_on_graph(self) -> list[str]:
        return find_drivers(*self.graph(), self.node_name)

    def discover(self):
        """Wait, before the first message, until the graph shows whether a driver is on it.

        DDS cannot tell when discovery is complete: a process started next to a running graph
        sees its nodes one participant at a time, the first after 0.4-3.5 s on the loaded 2-core
        machine (a missed first exchange waits for the next periodic announcement, 3 s in Fast
        DDS).  So the wait lasts at least ``discovery`` s from the node's creation, and longer
        while the graph is still changing (a node, a command-topic reader or a match within the
        last SETTLE_S) or a matched command reader is not identified by its node yet; at most
        DISCOVERY_CAP x ``discovery``.  A driver ends it at once: the command topics are blocked
        before any message is played.  Playback checks again later (a driver that joins late).
        """
        o = self.options
        begin, end = self._created + max(o.discovery, 0.0), self._created + DISCOVERY_CAP * max(o.discovery, 0.0)
        last, changed = None, time.monotonic()
        while not self.blocked and not self._stopping and not self.playback.stop_requested:
            try:
                nodes, subs = self.graph()
                matched = [self.publishers[t].get_subscription_count() for t in self.command_topics]
            except Exception:  # noqa: BLE001 - graph query during shutdown
                return
            if self._guard_commands((nodes, subs)):
                return
            now = time.monotonic()
            view = (nodes, sorted(subs.items()), matched)
            if view != last:
                last, changed = view, now
            # DDS reports a reader before its participant's node names ('_NODE_NAME_UNKNOWN_')
            unnamed = any(n > sum(1 for name, _ in subs.get(self.out_names[t], ()) if not name.startswith('_'))
                          for t, n in zip(self.command_topics, matched))
            if now >= end or (now >= begin and now - changed >= SETTLE_S and not unnamed):
                return
            time.sleep(0.05)

    def _guard_commands(self, graph=None) -> list[str]:
        """Block the command topics while a driver is on the graph; says so once. Returns the drivers."""
        if self.options.allow_commands or not self.command_topics or self.blocked:
            return []
        try:
            drivers = find_drivers(*(graph or self.graph()), self.node_name)
        except Exception:  # noqa: BLE001 - graph query during shutdown
            return []
        if drivers:
            self.blocked = set(self.command_topics)
            outs = ', '.join(self.out_names.get(t, t) for t in self.command_topics)
            print(f'play: not replaying command topics {outs}: a driver is on the graph ({"; ".join(drivers)}); '
                  'pass --allow-commands to replay them', file=sys.stderr, flush=True)
        return drivers

    def _publish_clock(self, t_ns: int):
        from builtin_interfaces.msg import Time
        from rosgraph_msgs.msg import Clock
        self.clock_pub.publish(Clock(clock=Time(sec=int(t_ns // 1_000_000_000), nanosec=int(t_ns % 1_000_000_000))))

    def _on_pause(self, msg):
        if msg.data:
            self.playback.pause()
            self.node.get_logger().info('paused')
        else:
            self.playback.resume()
            self.node.get_logger().info('resumed')

    def _spin(self):
        if self._executor is None:   # in-process use (tests); under run_node the node is already added
            from rclpy.executors import SingleThreadedExecutor
            self._executor = SingleThreadedExecutor(context=self._context)
            self._executor.add_node(self.node)
        self._spin_thread = threading.Thread(target=self._spin_loop, daemon=True)
        self._spin_thread.start()

    def _spin_loop(self):
        try:
            while not self._stopping:
                self._executor.spin_once(timeout_sec=0.05)
        except Exception:  # noqa: BLE001 - context shut down under us
            pass

    _stopping = False

    def wait_for_subscribers(self, timeout: float) -> bool:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if all(p.get_subscription_count() > 0 for t, p in self.publishers.items() if t not in self.blocked):
                return True
            time.sleep(0.02)
        return False

    def play(self) -> PlayStats:
        self._stopping = False
        self._spin()
        try:
            if self.command_topics and not self.options.allow_commands:
                self.discover()
            if self.options.wait_for_subscribers > 0:
                self.wait_for_subscribers(self.options.wait_for_subscribers)
            if self.options.delay > 0:
                time.sleep(self.options.delay)
            return self.playback.run()
        finally:
            self._stopping = True
            if self._spin_thread is not None:
                self._spin_thread.join(timeout=2.0)

    def stop(self):
        self.playback.stop()

    def close(self):
        self._stopping = True
        try:
            self.node.destroy_node()
        finally:
            self.reader.close()


def _keyboard(playback: Playback, done: threading.Event):
    """Space toggles pause, q quits (only when stdin is a terminal)."""
    import select
    import termios
    import tty
    fd = sys.stdin.fileno()
    old = termios.tcgetattr(fd)
    try:
        tty.setcbreak(fd)
        while not done.is_set():
            r, _, _ = select.select([sys.stdin], [], [], 0.1)
            if not r:
                continue
            ch = sys.stdin.read(1)
            if ch == ' ':
                playback.toggle()
                print('[paused]' if playback.paused else '[playing]', file=sys.stderr, flush=True)
            elif ch in ('q', '\x03'):
                playback.stop()
                return
    finally:
        termios.tcsetattr(fd, termios.TCSADRAIN, old)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free play', description='Play a bag into a live ROS 2 graph.')
    ap.add_argument('bag')
    ap.add_argument('--topics', nargs='+', help='only these topics (absolute names)')
    ap.add_argument('--exclude', nargs='+', help='not these topics')
    ap.add_argument('--regex', help='only topics matching this regular expression')
    ap.add_argument('--remap', nargs='+', default=[], metavar='FROM:=TO',
                    help='rename a topic or a namespace prefix, e.g. /free0:=/free1')
    ap.add_argument('-r', '--rate', type=positive_finite, default=1.0, help='rate factor (2 = twice as fast)')
    ap.add_argument('-l', '--loop', action='store_true')
    ap.add_argument('--start-offset', type=float, default=0.0, help='start this many s into the bag')
    ap.add_argument('--clock', nargs='?', type=float, const=100.0, default=0.0, metavar='HZ',
                    help='publish /clock (bag time) at HZ (default 100 when given)')
    ap.add_argument('--paused', action='store_true', help='start paused (resume: space or ~/pause false)')
    ap.add_argument('--delay', type=float, default=0.5, help='wait before playing, s (discovery), default 0.5')
    ap.add_argument('--wait-subscribers', type=float, default=0.0, metavar='S',
                    help='wait up to S s until every topic has a subscriber')
    ap.add_argument('--qos-depth', type=int, default=100)
    ap.add_argument('--no-keyboard', action='store_true', help='ignore the terminal keys')
    ap.add_argument('--allow-commands', action='store_true',
                    help='replay command topics (pressure_cmd, rotation_setpoint, rotation_trajectory, '
                         'pressure_schedule, motion) even when a driver is on the graph')
    ap.add_argument('--discovery', type=float, default=PlayOptions.discovery, metavar='S',
                    help='with command topics: look for drivers on the graph for at least S s before playing '
                         f'(longer while the graph still changes, at most {DISCOVERY_CAP:g} x S; ends when a '
                         f'driver is found), default {PlayOptions.discovery:g}')
    a = ap.parse_args(argv)
    opts = PlayOptions(topics=a.topics, exclude=a.exclude, regex=a.regex, remap=a.remap, rate=a.rate, loop=a.loop,
                       start_offset=a.start_offset, clock_hz=a.clock, paused=a.paused, qos_depth=a.qos_depth,
                       wait_for_subscribers=a.wait_subscribers, delay=a.delay, allow_commands=a.allow_commands,
                       discovery=a.discovery)
    from free_common.node_main import run_node
    done = threading.Event()

    def factory():
        player = PlayerNode(a.bag, opts)
        for w in player.warnings:
            print(f'warning: {w}', file=sys.stderr)
        for n in player.notes:
            print(n, file=sys.stderr)
        keyboard = sys.stdin.isatty() and not a.no_keyboard
        print(f'playing {len(player.topics)} topics from {player.reader.path} at {a.rate:g}x'
              + (' (loop)' if a.loop else '') + (f', /clock at {a.clock:g} Hz' if a.clock else '')
              + ('; space = pause/resume, q = quit' if keyboard else ''), file=sys.stderr)
        if keyboard:
            threading.Thread(target=_keyboard, args=(player.playback, done), daemon=True).start()
        return player.node

    try:
        return run_node(factory, 'play', user_errors=(BagError, ValueError, OSError))
    finally:
        done.set()


if __name__ == '__main__':
    sys.exit(main())
