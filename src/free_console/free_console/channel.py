"""One FREE channel of the console: its live-data source, buffers, publishers and clients.

Live data comes from one of two sources, chosen per channel every ~1 s (:meth:`Channel.check_source`):

* ``feed`` (normal): ``/free<i>/live``, the recorder's decimated aggregate of the seven
  console topics at 50 Hz (:mod:`free_common.live_feed`).  Why: Fast DDS delivers every
  message of a topic to every reader — keep-last-1 and best effort only drop them after
  delivery — and delivery was measured at ~40-50 µs of CPU per message on the bench
  machine, so reading the seven 500 Hz topics of one FREE (3500 messages/s) costs the
  console 10-20 % of a core before it does anything; the recorder receives them anyway.
  Every queued feed message becomes one row per series (header stamp as time; NaN fields
  are not appended).
* ``direct`` (fallback, when ``/free<i>/live`` has no publisher: a graph with
  ``record: false``, no recorder, or ``live_rate: 0``; or when the feed has sent nothing for
  ``FEED_STALE`` s: a SIGKILLed recorder stays in the graph until its DDS lease ends, tens of
  seconds of no data otherwise): best-effort, keep-last-1 polled subscriptions of the seven
  topics, the newest sample of each taken per tick.  The feed stays subscribed meanwhile, so
  its first message (a live recorder publishes while it has a subscriber) switches back.

Both are polled subscriptions (``free_common.hot_loop``): the executor never wakes on them;
the console's loop thread takes them at ``sample_rate`` from :attr:`Channel.polled`.  A
switch builds the new list and swaps it under the loop's lock (the loop iterates it under
that lock), then destroys the direct subscriptions it no longer uses.
"""
from __future__ import annotations

import time

from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from free_common import contract
from free_common.cdr import CdrError, decode_fluid_pressure, decode_imu, decode_joint_state, decode_stamp
from free_common.live_feed import live_topic
from free_console.buffers import ChannelBuffers
from free_console.livefeed import mode_tag

SAMPLE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.BEST_EFFORT,
                        durability=DurabilityPolicy.VOLATILE)
MODES = {0.0: 'waiting', 1.0: 'active', 2.0: 'FAULT'}
DIRECT_LIMIT = 4       # takes per direct subscription and tick (keep-last 1: normally one)
FEED_LIMIT = 50        # feed messages per tick (keep-last 10 on the wire)
FEED_STALE = 3.0       # s without a feed message: its publisher is taken as gone
_F = contract.LIVE_FIELDS
# feed fields -> console series (buffers.CHANNEL_SERIES)
FEED_SERIES = tuple((series, tuple(_F.index(f) for f in fields)) for series, fields in (
    ('rotation', ('rotation',)), ('reference', ('reference',)), ('pressure_cmd', ('pressure_cmd',)),
    ('pressure', ('pressure',)), ('extension', ('extension',)),
    ('terms', ('p_term', 'i_term', 'd_term', 'feedforward', 'mode')),
    ('quaternion', ('q_w', 'q_x', 'q_y', 'q_z'))))


class Channel:
    """Per ``/free<i>``: buffers, polled live-data subscriptions, publishers, controller clients."""

    def __init__(self, node, ch: int):
        self.node = node
        self.ch = ch
        self.ns = contract.channel_namespace(ch)
        self.buf = ChannelBuffers(ch)
        self.last_imu_stamp = None       # (sec, nsec)
        self.last_rx = {}                # series -> monotonic receive time
        self.gains: dict = {}
        self.enabled_reply = ''
        self.feed_topic = live_topic(ch)
        self.feed_rows = 0               # feed messages taken
        self.feed_rx = -1e9              # monotonic time of the last one
        self._feed = (node.loop.subscription(JointState, self.feed_topic, contract.LIVE_QOS),
                      self._on_live, FEED_LIMIT)
        self.source = 'direct'           # until a feed is seen (check_source)
        self.direct = self._direct_subscriptions()
        self.polled = [self._feed] + self.direct     # (sub, handler, limit): read by the loop thread
        q = contract.BENCH_QOS
        ns = self.ns
        self.pub_cmd = node.create_publisher(FluidPressure, f'{ns}/{contract.PRESSURE_CMD}', q)
        self.pub_setpoint = node.create_publisher(Float64, f'{ns}/{contract.ROTATION_SETPOINT}', q)
        self.pub_traj = node.create_publisher(JointTrajectory, f'{ns}/{contract.ROTATION_TRAJECTORY}',
                                              contract.COMMAND_LATCHED_QOS)
        self.cli_set = node.create_client(SetParameters, f'{ns}/controller/set_parameters')
        self.cli_get = node.create_client(GetParameters, f'{ns}/controller/get_parameters')
        self.cli_enable = node.create_client(SetBool, f'{ns}/controller/enable')
        self.echo_sub = None             # vent: answers every IMU sample with 0 Pa

    def _direct_subscriptions(self) -> list:
        sub, ns = self.node.loop.subscription, self.ns
        return [(sub(t, f'{ns}/{name}', SAMPLE_QOS), h, DIRECT_LIMIT) for t, name, h in (
            (JointState, contract.ROTATION, self._on_rotation),
            (JointState, contract.REFERENCE, self._on_reference),
            (FluidPressure, contract.PRESSURE_CMD, self._on_pressure_cmd),
            (FluidPressure, contract.PRESSURE, self._on_pressure),
            (JointState, contract.EXTENSION, self._on_extension),
            (JointState, contract.CONTROLLER_STATE, self._on_state),
            (Imu, contract.IMU, self._on_imu))]

    # ------------------------------------------------------------ source (executor thread)
    def check_source(self) -> str:
        """``feed`` while ``/free<i>/live`` has a publisher that sent within ``FEED_STALE`` s,
        else ``direct`` (switches logged)."""
        node = self.node
        published = node.count_publishers(self.feed_topic) > 0
        fresh = time.monotonic() - self.feed_rx < FEED_STALE
        has_feed = published and fresh
        if has_feed and self.source == 'direct':
            with node.loop.lock:
                old, self.direct = self.direct, []
                self.polled = [self._feed]
                self.source = 'feed'
            for sub, _h, _n in old:
                node.destroy_subscription(sub)
            node.get_logger().info(f'{self.ns}: live data from {self.feed_topic} (the recorder\'s feed)')
        elif not has_feed and self.source == 'feed':
            new = self._direct_subscriptions()
            with node.loop.lock:
                self.direct = new
                self.polled = [self._feed] + new
                self.source = 'direct'
            why = (f'{self.feed_topic} silent for {FEED_STALE:g} s (its recorder gone?)' if published
                   else f'no {self.feed_topic} publisher')
            node.get_logger().info(f'{self.ns}: {why}: sampling the topics directly')
        return self.source

    # ------------------------------------------------------------ handlers (loop thread)
    def _on_live(self, raw):
        t, pos, _ = decode_joint_state(raw)
        if len(pos) != len(_F):
            raise CdrError(f'{self.feed_topic}: {len(pos)} values, expected {len(_F)}')
        self.feed_rows += 1
        now = self.feed_rx = time.monotonic()
        for series, idx in FEED_SERIES:
            vals = [pos[i] for i in idx]
            if any(v != v for v in vals):          # NaN: not received or stale at the recorder
                continue
            self.buf.add(series, t, *vals)
            self.last_rx[series] = now
            if series == 'quaternion':
                self.last_imu_stamp = decode_stamp(raw)

    def _js(self, raw, name):
        t, pos, _ = decode_joint_state(raw)
        if pos:
            self.buf.add(name, t, pos[0])
            self.last_rx[name] = time.monotonic()

    def _on_rotation(self, raw):
        self._js(raw, 'rotation')

    def _on_reference(self, raw):
        self._js(raw, 'reference')

    def _on_extension(self, raw):
        self._js(raw, 'extension')

    def _on_state(self, raw):
        t, pos, _ = decode_joint_state(raw)
        if len(pos) >= 10:
            self.buf.add('terms', t, pos[2], pos[3], pos[4], pos[5], pos[9])
            self.last_rx['terms'] = time.monotonic()

    def _fp(self, raw, name):
        sec, nsec, p = decode_fluid_pressure(raw)
        self.buf.add(name, sec + nsec * 1e-9, p)
        self.last_rx[name] = time.monotonic()

    def _on_pressure_cmd(self, raw):
        self._fp(raw, 'pressure_cmd')

    def _on_pressure(self, raw):
        self._fp(raw, 'pressure')

    def _on_imu(self, raw):
        sec, nsec, q, _ = decode_imu(raw)
        self.last_imu_stamp = (sec, nsec)
        self.buf.add('quaternion', sec + nsec * 1e-9, *q)
        self.last_rx['quaternion'] = time.monotonic()

    def readout_status(self):
        """(mode tag, {series: s since last received}) for the live readout
        (:func:`free_console.livefeed.readout`): the controller's mode from its
        ``controller/state``, why when FAULT (the console's vent latch, else the controller's
        ``/diagnostics`` message), and how old each series' newest value is."""
        node = self.node
        prefix = f'{self.ns}/controller:'
        fault = next((msg for name, (_lvl, msg, _rx) in list(node.diagnostics.items())
                      if name.startswith(prefix)), '')
        now = time.monotonic()
        return (mode_tag(self.mode(), node.latch.latched, fault),
                {k: now - t for k, t in list(self.last_rx.items())}, self.estimate())

    def estimate(self) -> str:
        """Which estimate φ is and its health, from this channel's controller's and rotation
        fusion's /diagnostics: ``IMU heading`` (the IMU's own orientation: it drifts at rest;
        the controller re-captures the zero after a vent of >= REZERO_AFTER s, counted), or
        ``camera+IMU`` with the fusion's mode (``fused``; ``IMU only``: the camera lost, the
        drift no longer corrected; ``waiting`` for the camera).  '' before the controller's
        diagnostics arrived."""
        values = getattr(self.node, 'diag_values', {})
        ctl = next((v for name, v in list(values.items()) if name.startswith(f'{self.ns}/controller:')), None)
        if not ctl or 'estimate' not in ctl:
            return ''
        est = ctl['estimate']
        if est.startswith('camera'):
            fus = next((v for name, v in list(values.items()) if name.startswith(f'{self.ns}/rotation_fusion:')),
                       None)
            mode = (fus or {}).get('mode', 'no fusion diagnostics')
            health = {'fused': 'fused', 'imu_only': 'IMU only: camera lost, drift not corrected',
                      'waiting': 'waiting for the camera'}.get(mode, mode)
            return f'camera+IMU: {health}'
        n = ctl.get('zero_recaptured', '0')
        return f'{est}: drifts at rest' + (f'; zero re-captured {n}x' if n not in ('', '0') else '')

    def mode(self) -> str:
        last = self.buf.series['terms'].last()
        if last is None or time.monotonic() - self.last_rx.get('terms', 0.0) > 2.0:
            return 'no controller'
        return MODES.get(last[5], '?')
