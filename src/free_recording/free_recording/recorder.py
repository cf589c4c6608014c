"""Recorder node: raw (serialized) subscriptions → a rosbag2 bag written with ``rosbags``.

* Storage MCAP (default, as rosbag2 Jazzy) or sqlite3.
* Topics: an explicit list (``topics``) and/or a regular expression (``regex``) matched
  against the live graph every ``discovery_period`` (like ``ros2 bag record -e``).
* Log time: ``header`` (default) uses the message's ``header.stamp`` when it has one —
  sim time in lockstep, so two lockstep runs give identical bags — else the node clock.
* Run metadata (JSON string) goes to the bag's ``custom_data['free_bench']``.
* Crash safety: every ``flush_period`` the pending MCAP chunk is closed and the file
  flushed (sqlite3: committed), so a SIGKILL loses at most that much;
  ``./free recover`` rebuilds the index/metadata.  SIGINT/SIGTERM close the bag cleanly.
* The output directory is checked for writability and free space at start, so a full
  disk is a clear error before the experiment, not after it.  A disk that fills up (or
  any other write error) mid-run stops the recording: the bag is kept as far as it reached
  the disk and the recorder exits (code 4) with one line, ``disk full at <path>, bag kept
  up to t = <s>, run `./free recover <bag>```, which the launcher shows as its death.
* Live feed (:mod:`free_common.live_feed`): for every recorded channel with
  console topics (``rotation``, ``reference``, ``pressure_cmd``, ``pressure``, ``extension``,
  ``controller/state``, ``imu/data``) the newest raw message of each is kept (one
  assignment per message, nothing else on the write path) and, at ``live_rate`` (50 Hz;
  0: off) and only while ``/free<i>/live`` has a subscriber, one decimated JointState is
  published there.  Why: Fast DDS delivers every 500 Hz message to every reader, ~40-50 µs
  of CPU per message measured, so a console reading the seven topics itself costs 10-20 %
  of a core per FREE; the recorder receives them anyway.  With no subscriber (no console)
  the feed costs a subscription count every ``discovery_period``.  A malformed source
  message is counted (a throttled warning; totals at close) and its field left NaN; the
  recording is never affected.  ``/free<i>/live`` is not matched by ``regex`` (name it in ``topics`` to record it).
"""
import functools
import importlib
import re
import struct
import sys
import threading
import time
from pathlib import Path

from free_analysis.bag.writer import BagWriter
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from free_common import live_feed
from free_common.node_main import NodeExit, run_node
from free_common.params import declare
from free_common.qos import LIVE_QOS
from free_common.writable_dir import check_free_space, check_writable_dir

RECORD_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10000,
                        reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.VOLATILE)
# Types whose serialized form starts with std_msgs/Header (stamp = first 8 bytes after CDR header).
_HEADER_TYPES = {
    'sensor_msgs/msg/FluidPressure', 'sensor_msgs/msg/Imu', 'sensor_msgs/msg/JointState',
    'trajectory_msgs/msg/JointTrajectory', 'diagnostic_msgs/msg/DiagnosticArray',
    'geometry_msgs/msg/Vector3Stamped', 'geometry_msgs/msg/PoseStamped',
    'geometry_msgs/msg/QuaternionStamped', 'std_msgs/msg/Header', 'sensor_msgs/msg/Temperature',
    'sensor_msgs/msg/CompressedImage', 'sensor_msgs/msg/Image', 'geometry_msgs/msg/PoseWithCovarianceStamped',
}
_STAMP = struct.Struct('<iI')
DRAIN_BATCH = 500   # queued messages taken per callback before other topics/timers get a turn


class RecorderError(NodeExit):
    """Clear, user-facing recorder start-up problem (bad path, full disk, ...): exit 3."""

    code = 3


class WriteFailed(NodeExit):
    """The bag cannot be written any more (disk full, I/O error) mid-run: exit 4."""

    code = 4


def check_output_dir(bag_path: Path, min_free_bytes: int) -> None:
    """Fail early if ``bag_path`` cannot be created or the disk is (nearly) full."""
    if bag_path.exists():
        raise RecorderError(f'bag path {bag_path} already exists (rosbag2 bags are never overwritten)')
    check_writable_dir(bag_path.parent, 'run directory', error=RecorderError)
    check_free_space(bag_path.parent, min_free_bytes, 'parameter min_free_mb', error=RecorderError)


def _msg_class(type_name: str):
    pkg, kind, name = type_name.split('/')
    return getattr(importlib.import_module(f'{pkg}.{kind}'), name)


class RecorderNode(Node):

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        # every parameter is fixed at start-up (read_only: the parameter service refuses later sets)
        ro = functools.partial(declare, self, read_only=True)
        bag_path = ro('bag_path', '', 'output bag directory (must not exist)')
        storage = ro('storage', 'mcap', 'storage plugin', choices=['mcap', 'sqlite3'])
        self.topics = list(ro('topics', [''], 'topics to record (absolute names)'))
        self.topics = [t for t in self.topics if t]
        regex = ro('regex', '', 'also record topics matching this regular expression')
        metadata_json = ro('metadata_json', '{}', 'run metadata (JSON) stored as custom_data')
        self.log_time = ro('log_time', 'header', 'log time source', choices=['header', 'receive'])
        flush_period = ro('flush_period', 0.5, 'flush to disk at least this often, s (wall)',
                               lo=0.05, hi=60.0)
        min_free_mb = ro('min_free_mb', 50.0, 'refuse to start below this free space, MB',
                              lo=0.0, hi=1e7)
        fsync = ro('fsync', False, 'fsync at every flush (power-cut safety; may stall)')
        self.drain_quiet = ro('drain_quiet', 0.5, 'on stop: close after this long without messages, s',
                                   lo=0.0, hi=60.0)
        self.drain_max = ro('drain_max', 2.5, 'on stop: close after at most this long, s (with the '
                                 "launcher's 1 s of stages below its 4.6 s stop deadline)", lo=0.0, hi=600.0)
        discovery_period = ro('discovery_period', 0.2, 'graph scan period for new topics, s',
                                   lo=0.01, hi=60.0)
        self.live_rate = ro('live_rate', 50.0, 'live feed /free<i>/live (console) rate, Hz, published only '
                            'while subscribed; 0: off', lo=0.0, hi=500.0)
        if not bag_path:
            raise RecorderError('parameter bag_path is required')
        path = Path(bag_path).expanduser().resolve()
        check_output_dir(path, int(min_free_mb * 1e6))
        self.regex = re.compile(regex) if regex else None
        if not self.get_parameter('use_sim_time').value:
            self._now_ns = time.time_ns   # the ROS clock without sim time is the system clock
        self.sink = BagWriter(path, storage, custom_data={'free_bench': metadata_json}, fsync=fsync).open()
        # the sink is shared with a composed process's loop thread (write_batch)
        self.sink_lock = threading.Lock()
        self.subs = {}
        self.types = {}
        self.received = 0
        self.write_errors = 0
        self.bad_stamps = 0
        self.bag_path = path
        self.failed: str | None = None     # the one line saying why the recording stopped
        self._first_ns = None              # log time of the first message written
        self._last_ns = None               # ... of the last one written
        self._kept_ns = None               # ... of the last one on disk (after a flush)
        # wall-clock timers: with use_sim_time a paused or stalled sim clock must neither stop
        # topic discovery nor hold data in memory
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._live = {}                    # channel -> (ChannelFeed, publisher of /free<i>/live)
        self._live_slots = {}              # source topic -> (its channel's ChannelFeed.latest, source)
        self.live_errors = 0               # feed builds/publishes that failed (counted, skipped)
        self.live_published = 0            # feed messages published (all channels)
        self.live_cpu_s = 0.0              # CPU time of the feed's timer callbacks
        self._live_wanted: set = set()     # channels whose feed has a subscriber (_check_live)
        self._live_timer = None
        if self.live_rate > 0:             # runs only while a feed has a subscriber (_check_live)
            self._live_timer = self.create_timer(1.0 / self.live_rate, self._publish_live, clock=steady)
            self._live_timer.cancel()
        self._scan()
        self.create_timer(discovery_period, self._scan, clock=steady)
        self.create_timer(flush_period, self._flush, clock=steady)
        # progress for orchestrators: messages taken so far (an experiment waits until this
        # stops growing before it stops the graph, so nothing still in flight is lost)
        from std_msgs.msg import UInt64
        self._pub_received = self.create_publisher(UInt64, '~/received', 10)
        self.create_timer(0.2, lambda: self._pub_received.publish(UInt64(data=self.received)), clock=steady)
        self.get_logger().info(f'recording to {path} ({storage})')

    def _scan(self):
        live = dict(self.get_topic_names_and_types())
        for topic, types in live.items():
            if topic in self.subs or not types:
                continue
            wanted = topic in self.topics or (self.regex is not None and self.regex.search(topic)
                                              and not live_feed.LIVE_TOPIC_RE.match(topic))
            if wanted:
                self._subscribe(topic, types[0])
        self._check_live()

    # ---------------------------------------------------------------- live feed
    def _live_slot(self, topic: str):
        """(latest dict, source) when ``topic`` is a source of a live feed (its channel's
        publisher is created on the first one), else None."""
        src = live_feed.source_of(topic)
        if src is None or self._live_timer is None:
            return None
        ch, name = src
        if ch not in self._live:
            from sensor_msgs.msg import JointState
            self._live[ch] = (live_feed.ChannelFeed(),
                              self.create_publisher(JointState, live_feed.live_topic(ch), LIVE_QOS))
        slot = self._live_slots[topic] = (self._live[ch][0].latest, name)
        return slot

    def _check_live(self):
        """The feed timer runs only while some feed has a subscriber (an idle timer would
        wake the executor ``live_rate`` times a second for nothing)."""
        timer = self._live_timer
        if timer is None:
            return
        # which channels' feeds have a subscriber, refreshed here (every discovery_period), not
        # asked of the middleware at every feed tick
        self._live_wanted = {ch for ch, (_feed, pub) in self._live.items() if pub.get_subscription_count() > 0}
        wanted = bool(self._live_wanted)
        if wanted and timer.is_canceled():
            timer.reset()
        elif not wanted and not timer.is_canceled():
            timer.cancel()

    def _publish_live(self):
        t0 = time.thread_time()
        try:
            self._publish_live_feeds()
        finally:
            self.live_cpu_s += time.thread_time() - t0   # what the feed costs (bench_console reads it)

    def _publish_live_feeds(self):
        for ch, (feed, pub) in self._live.items():
            try:
                if ch not in self._live_wanted:
                    continue
                bad = feed.bad
                data = feed.build_new()
                if data is not None:
                    pub.publish(data)
                    self.live_published += 1
                if feed.bad != bad:
                    self.get_logger().warn(f'/free{ch}/live: malformed source message skipped '
                                           f'({feed.bad} so far)', throttle_duration_sec=5.0)
            except Exception as exc:  # noqa: BLE001 - the feed must never stop the recording
                self.live_errors += 1
                self.get_logger().warn(f'/free{ch}/live not published ({self.live_errors} so far): {exc!r}',
                                       throttle_duration_sec=5.0)

    def _subscribe(self, topic: str, msgtype: str):
        try:
            cls = _msg_class(msgtype)
        except (ImportError, AttributeError, ValueError):
            self.get_logger().warn(f'cannot record {topic}: message type {msgtype} not available')
            self.subs[topic] = None
            return
        self.sink.add_topic(topic, msgtype)
        has_header = msgtype in _HEADER_TYPES and self.log_time == 'header'
        holder = []
        slot = self._live_slot(topic)
        self.subs[topic] = sub = self.create_subscription(
            cls, topic, lambda data, t=topic, h=has_header: self._on_message(t, h, data, holder[0], slot),
            RECORD_QOS, raw=True)
        holder.append(sub)
        self.types[topic] = msgtype
        self.get_logger().info(f'recording {topic} [{msgtype}]')

    def _on_message(self, topic: str, has_header: bool, data: bytes, sub, live=None):
        """Write ``data``, then every message already queued on ``sub`` (up to DRAIN_BATCH);
        a live-feed source keeps the newest (``live``: (latest dict, source)).

        Taking the queued samples here instead of one per executor round trip cuts the
        per-message cost from ~90 µs (rclpy's wait-set rebuild and task machinery) to ~15 µs,
        so the recorder keeps up with bursts on a loaded machine.
        """
        handle, write, now_ns = sub.handle, self._write, self._now_ns
        with self.sink_lock:
            write(topic, has_header, data, now_ns)
            for _ in range(DRAIN_BATCH):
                with handle:
                    got = handle.take_message(sub.msg_type, True)
                if got is None:
                    break
                data = got[0]
                write(topic, has_header, data, now_ns)
        if live is not None:
            live[0][live[1]] = data

    def log_time_of(self, has_header: bool, data: bytes, now_ns) -> int:
        """The log time of ``data``: its ``header.stamp`` (``log_time: header``, non-zero
        stamp), else ``now_ns()``."""
        if has_header and len(data) >= 12:
            sec, nsec = _STAMP.unpack_from(data, 4)
            if sec > 0 or (sec == 0 and nsec):
                return sec * 1_000_000_000 + nsec
            if sec < 0:   # before 1970: not a log time a bag can hold (uint64); receive time instead
                self.bad_stamps += 1
        return now_ns()

    def _write(self, topic: str, has_header: bool, data: bytes, now_ns):
        self._write_at(topic, self.log_time_of(has_header, data, now_ns), data)

    def _write_at(self, topic: str, t_ns: int, data: bytes):
        self.received += 1
        if self.failed is not None:
            self.write_errors += 1       # the bag is closed for writing: counted, not written
            return
        try:
            self.sink.write(topic, t_ns, data)
        except Exception as exc:  # noqa: BLE001 - disk full mid-run etc.: stop, keep what is on disk
            self.write_errors += 1
            self._fail(exc)
            return
        if self._first_ns is None:
            self._first_ns = t_ns
        self._last_ns = t_ns if self._last_ns is None else max(self._last_ns, t_ns)

    def _fail(self, exc: BaseException):
        """First write error: stop writing, say once what was kept and what to do."""
        if self.failed is not None:
            return
        import errno
        where = getattr(exc, 'filename', None) or self.bag_path
        why = 'disk full' if getattr(exc, 'errno', None) == errno.ENOSPC else f'write failed ({exc})'
        kept = 0.0 if self._kept_ns is None or self._first_ns is None else (self._kept_ns - self._first_ns) * 1e-9
        self.failed = (f'{why} at {where}, bag kept up to t = {kept:.2f} s (from its first message), '
                       f'run `./free recover {self.bag_path}`')
        self.sink.abandon()
        self.get_logger().error(self.failed)
    # ---------------------------------------------------------------- composed process
    def add_own_topic(self, topic: str, msgtype: str):
        """A topic whose messages this process hands over itself (:meth:`write_batch`), not
        via a subscription (free_bringup.graph.lockstep_composed)."""
        with self.sink_lock:
            self.sink.add_topic(topic, msgtype)
            self.subs.setdefault(topic, None)
            self.types[topic] = msgtype
        self._live_slot(topic)

    def write_batch(self, items):
        """Write (topic, log time ns, raw CDR) items in order (topics from :meth:`add_own_topic`);
        live-feed sources keep their newest message."""
        slots = self._live_slots
        with self.sink_lock:
            for topic, t_ns, data in items:
                self._write_at(topic, t_ns, data)
                slot = slots.get(topic)
                if slot is not None:
                    slot[0][slot[1]] = data

    def _flush(self):
        with self.sink_lock:
            if self.failed is None:
                try:
                    self.sink.flush()
                    self._kept_ns = self._last_ns
                except Exception as exc:  # noqa: BLE001 - disk full mid-run etc.
                    self._fail(exc)
        if self.failed is not None:   # in the executor: ends the process with the one line
            raise WriteFailed(self.failed)

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def drain(self, executor):
        """On stop: a recorder that lags behind its publishers (loaded machine) keeps taking
        samples until the graph has been quiet for drain_quiet s (at most drain_max s)."""
        deadline = time.monotonic() + self.drain_max
        last_count, quiet_since = self.received, time.monotonic()
        while time.monotonic() < deadline and time.monotonic() - quiet_since < self.drain_quiet:
            executor.spin_once(timeout_sec=0.02)
            if self.received != last_count:
                last_count, quiet_since = self.received, time.monotonic()

    def on_exit(self):
        self.close()

    def close(self):
        with self.sink_lock:
            if self.failed is None:
                try:
                    self.sink.close()
                except Exception as exc:  # noqa: BLE001 - the disk filled up with the index
                    self._fail(exc)
        if self.failed is not None:
            # the last line of the log: the launcher's "last lines" always show it
            self.get_logger().error(f'{self.failed} ({self.write_errors} messages not written)')
            return
        self.get_logger().info(f'bag closed: {self.sink.count} messages')
        if self._live:
            bad = sum(feed.bad for feed, _pub in self._live.values())
            self.get_logger().info(f'live feed: {self.live_published} messages published on '
                                   f'{len(self._live)} channel(s), {bad} malformed source messages, '
                                   f'{self.live_errors} errors, {self.live_cpu_s * 1e3:.1f} ms of CPU')


def main(args=None):
    return run_node(RecorderNode, 'recorder', args)


if __name__ == '__main__':
    sys.exit(main())
