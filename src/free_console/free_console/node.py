"""Console node: joins the graph like any other node and serves the console page.

The node is the adapter between the graph and the page (:mod:`.page`, NiceGUI):

* Live data (:mod:`.channel`): per channel ``/free<i>`` the recorder's decimated feed
  ``/free<i>/live`` (50 Hz, one JointState of the seven console topics,
  :mod:`free_common.live_feed`), or — when no recorder publishes it (``record: false``) —
  the seven contract topics themselves, each a best-effort keep-last-1 subscription.  Why
  the feed: Fast DDS delivers every 500 Hz message to every reader (~40-50 µs of CPU per
  delivered message measured, 10-20 % of a core per FREE for the seven topics), whatever
  the reader keeps.  Both are polled subscriptions the executor never wakes on (a
  ``free_common.hot_loop`` polled group); the node's own thread takes them at
  ``sample_rate`` (50 Hz) into rolling buffers (:mod:`.buffers`).  A best-effort reader
  never makes a publisher wait — the console cannot slow or block the graph.
* Status: node list, ``/diagnostics``, the recorder's ``~/received`` count and ``bag_path``.
* Operate (token-checked, :mod:`.safety`): ``rotation_setpoint``, ``rotation_trajectory``
  (cubic move), gains through the controller's real parameter services (its refusal is
  shown), a named experiment (:mod:`.program`), and vent-all (see :meth:`vent_all`).

Vent-all: latch; publish 0 Pa on every channel's ``pressure_cmd`` at once; disable every
controller through its ``~/enable`` service (std_srvs/SetBool false: the controller itself
then commands 0 Pa every cycle, and answers every IMU sample with 0 Pa stamped with it);
keep publishing 0 Pa at 20 Hz, and on a channel whose controller does not report FAULT (gone,
or not yet disabled) answer every IMU sample with a 0 Pa command carrying its stamp (so a
lockstep simulator keeps stepping, vented).
Re-arm: set-point 0 rad (the vented rest), ``~/enable`` true, then stop the 0 Pa stream.
The drivers remain the last word on safety (clamp, watchdog, 0 V on exit); the console
never commands a pressure other than 0 Pa and refuses a controller ``p_max`` above its own
``p_max`` (the drivers' limit).  The console dying (SIGKILL) leaves the graph as it was.
"""
from __future__ import annotations

import math
import os
import socket
import sys
import threading
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
from rcl_interfaces.srv import GetParameters, SetParameters
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from sensor_msgs.msg import Imu
from std_msgs.msg import Float64, Header, UInt64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from free_common import contract
from free_common.cdr import CdrError, decode_imu, encode_fluid_pressure
from free_common.diagnostics import DIAG_QOS, DIAGNOSTICS_TOPIC, diag_array, diag_status
from free_common.hot_loop import HotLoop
from free_common.node_main import NodeExit, run_node
from free_common.params import declare
from free_common.units import PSI
from free_console.channel import MODES, Channel
from free_console.program import ExperimentProgram
from free_console.safety import Refused, TokenGuard, VentLatch, parse_number

GAINS = ('kp', 'ki', 'kd', 'p_max', 'feedforward_gain')
SERVICE_TIMEOUT = 3.0
VENT_PERIOD = 0.05     # s, the 0 Pa stream while latched
RATE_WINDOW_MIN = 0.5  # s, the shortest window the /diagnostics rates are computed over
REARM_CONFIRM = 3.0    # s, re-arm waits this long for the controller's state to say active
# the executor's wait when nothing is ready: each return rebuilds rclpy's wait set over all the
# console's entities (~0.5 ms of CPU here; at 0.1 s, 10 a second were half of its main thread);
# a signal is handled when the wait returns, so this is also the added stop latency
IDLE_SPIN = 0.5
STATUS_PERIOD = 0.2    # s, /diagnostics and the recorder's count are taken this often (queued meanwhile)
FEED_POLL_MIN_HZ = 10.0  # the feed (50 Hz, keep-last 10) is taken at least this often


class ConsoleNode(Node):

    def __init__(self, **kwargs):
        super().__init__('console', **kwargs)
        d = declare
        self.bind = d(self, 'bind', '127.0.0.1', 'address the page is served on (beyond loopback '
                      'needs the operate token)', read_only=True)
        self.port = d(self, 'port', 8080, 'TCP port of the page (0: any free port)', lo=0, hi=65535,
                      read_only=True)
        token = d(self, 'token', '', 'operate token when not on loopback (empty: a random one, printed '
                  'at start)', read_only=True)
        channels = d(self, 'channels', [0, 1, 2, 3], 'FREE channels (/free<i>) shown and vented',
                     read_only=True)
        self.sample_rate = d(self, 'sample_rate', 50.0, 'live-view sampling rate per topic, Hz',
                             lo=1.0, hi=500.0, read_only=True)
        self.fps = d(self, 'fps', 25.0, 'live frames per second sent to each page, Hz', lo=1.0, hi=60.0, read_only=True)
        self.p_max = d(self, 'p_max', 10.0 * PSI, "the drivers' pressure limit, Pa: the console refuses a "
                       'controller p_max above it', lo=0.0, hi=145.0 * PSI, read_only=True)
        self.vent_priority = d(self, 'vent_priority', 0, "SCHED_FIFO priority of the vent listener's thread "
                               '(1-99; needs root or CAP_SYS_NICE), 0: normal scheduling', lo=0, hi=99,
                               read_only=True)
        runs_dir = d(self, 'runs_dir', '', 'run directories listed on the Runs tab (empty: $FREE_ROOT/runs '
                     'or ./runs)', read_only=True)
        self.recorder_name = d(self, 'recorder', '/recorder', 'recorder node (count, bag path)',
                               read_only=True)
        self.runs_dir = Path(runs_dir or os.path.join(os.environ.get('FREE_ROOT', os.getcwd()), 'runs'))
        try:
            self.guard = TokenGuard(self.bind, token)
        except ValueError as exc:
            raise NodeExit(str(exc), 2) from None
        self.latch = VentLatch()
        self.loop = HotLoop(self, 'console_sampler')
        self.channels = {int(c): Channel(self, int(c)) for c in channels}
        self.bad_samples = 0
        self.diagnostics: dict = {}      # status name -> (level, message, monotonic)
        self.diag_values: dict = {}      # status name -> {key: value}
        self.recorder_count = None
        self.recorder_rx = 0.0
        self.bag_path = ''
        self.nodes: list[str] = []
        self.program: ExperimentProgram | None = None
        self.events: list[str] = []      # operator log shown on every page
        self._lock = threading.RLock()
        # status topics taken by the sampling thread too (polled): each executor wake-up costs
        # ~0.5-1 ms of CPU here, and /diagnostics + the recorder count were ~10 of them a second
        self._diag_sub = self.loop.subscription(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAG_QOS, raw=False)
        self.pub_diag = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAG_QOS)
        self._rate_base = (time.monotonic(), {})
        self._rates: dict = {}         # the last rates published (_publish_diagnostics)
        self.pages = 0                 # pages connected (page.py counts)
        self.frames_sent = 0           # live frames sent to all pages (page.py counts)
        self.live_feeds = {}           # NiceGUI client id -> that tab's LiveFeed (page.py, live_socket.py)
        self.frames_held = 0           # frame ticks held back: the browser had not answered
        self._status_due = 0.0
        # /operator/heartbeat from the sampling thread (no executor wake-ups): a rig controller
        # with operator_timeout > 0 applies its link-loss policy when it stops (docs/deployment.md)
        self.pub_heartbeat = self.create_publisher(Header, contract.OPERATOR_HEARTBEAT, contract.HEARTBEAT_QOS)
        self._heartbeat_due = 0.0
        self._host = socket.gethostname()
        self._received_sub = self.loop.subscription(UInt64, f'{self.recorder_name}/received', 10, raw=False)
        self.cli_rec = self.create_client(GetParameters, f'{self.recorder_name}/get_parameters')
        steady = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(1.0, self._slow_tick, clock=steady)
        # the 0 Pa stream and experiment commands; runs only while latched or an experiment
        # runs (an idle 20 Hz executor timer alone costs ~1 % of a core)
        self._fast = self.create_timer(VENT_PERIOD, self._fast_tick, clock=steady)
        self._fast.cancel()
        self._vent_gc = self.create_guard_condition(self._sync_echo)
        self.loop.start_periodic(self._sample_period, self._sample)
        self.server = None

    # ------------------------------------------------------------ sampling (loop thread)
    def _sample_period(self) -> float:
        """``1 / sample_rate`` while a channel samples its topics directly; while every
        channel reads its recorder's feed, one take per live frame (``fps``, at least
        FEED_POLL_MIN_HZ so that the feed's queue never overflows between two takes): the
        feed's rows wait in its queue, and each wake-up of this thread costs (the sampler
        was the console's largest thread at 1.5 % of a core, taking at 50 Hz)."""
        if all(c.source == 'feed' for c in self.channels.values()):
            return 1.0 / max(min(self.fps, self.sample_rate), FEED_POLL_MIN_HZ)
        return 1.0 / self.sample_rate

    def _sample(self):
        for chan in self.channels.values():
            for sub, handler, limit in chan.polled:
                HotLoop.take_all(sub, lambda raw, h=handler: self._safe(h, raw), limit=limit)
        now = time.monotonic()
        if now >= self._status_due:      # the status topics (~1-5 Hz each): a take per STATUS_PERIOD
            self._status_due = now + STATUS_PERIOD
            HotLoop.take_all(self._diag_sub, self._on_diag, limit=100)
            HotLoop.take_all(self._received_sub, self._on_received, limit=100)
        if now >= self._heartbeat_due:   # the operator's liveness, for a rig's link-loss policy
            self._heartbeat_due = now + contract.OPERATOR_HEARTBEAT_PERIOD
            hb = Header(frame_id=self._host)
            hb.stamp.sec, hb.stamp.nanosec = divmod(time.time_ns(), 1_000_000_000)
            self.pub_heartbeat.publish(hb)

    def _safe(self, handler, raw):
        try:
            handler(raw)
        except (CdrError, ValueError, IndexError) as exc:
            self.bad_samples += 1
            self.get_logger().warn(f'malformed sample dropped ({self.bad_samples}): {exc}',
                                   throttle_duration_sec=5.0)

    # ------------------------------------------------------------ status (executor)
    def _on_diag(self, msg: DiagnosticArray):
        now = time.monotonic()
        for st in msg.status:
            self.diagnostics[st.name] = (int.from_bytes(st.level, 'little') if isinstance(st.level, bytes)
                                         else int(st.level), st.message, now)
            self.diag_values[st.name] = {kv.key: kv.value for kv in st.values}

    def _on_received(self, msg: UInt64):
        self.recorder_count = int(msg.data)
        self.recorder_rx = time.monotonic()

    def _slow_tick(self):
        for chan in self.channels.values():
            chan.check_source()
        self._publish_diagnostics()
        self.nodes = sorted(f'{ns.rstrip("/")}/{n}' for n, ns in self.get_node_names_and_namespaces())
        if not self.bag_path and self.cli_rec.service_is_ready():
            fut = self.cli_rec.call_async(GetParameters.Request(names=['bag_path']))
            fut.add_done_callback(self._on_bag_path)
        for chan in self.channels.values():
            if chan.cli_get.service_is_ready():
                fut = chan.cli_get.call_async(GetParameters.Request(names=list(GAINS)))
                fut.add_done_callback(lambda f, c=chan: self._on_gains(c, f))

    def _publish_diagnostics(self):
        """``/console`` status: samples/s taken per channel and series (the live view's
        real rate), each channel's live-data source (``feed`` / ``direct``), pages
        connected, latch, malformed samples."""
        now = time.monotonic()
        t0, base = self._rate_base
        counts = {(c.ch, k): n for c in self.channels.values() for k, n in c.buf.counts.items()}
        dt = now - t0
        if dt >= RATE_WINDOW_MIN or not self._rates:
            # a late 1-Hz tick followed at once by the next one would divide a few rows by a
            # few ms (seen: 180 rows/s of a 50 Hz feed): rates over at least RATE_WINDOW_MIN
            dt = max(dt, 1e-6)
            rates = {'frames_sent_hz': round((self.frames_sent - base.get('frames', 0)) / dt, 1),
                     'frames_held_hz': round((self.frames_held - base.get('held', 0)) / dt, 1)}
            for (ch, k), n in counts.items():
                if n:
                    rates[f'free{ch}.{k}_hz'] = round((n - base.get((ch, k), 0)) / dt, 1)
            self._rates = rates
            self._rate_base = (now, dict(counts, frames=self.frames_sent, held=self.frames_held))
        vals = {'pages': self.pages, 'vent_latched': self.latch.latched, 'bad_samples': self.bad_samples}
        vals.update(self._rates)
        for chan in self.channels.values():
            vals[f'free{chan.ch}.source'] = chan.source
        level = 1 if self.latch.latched else 0
        self.pub_diag.publish(diag_array(self, [diag_status(
            '/console', level, 'vent-all latched' if level else 'ok', vals)]))

    def _on_bag_path(self, fut):
        try:
            vals = fut.result().values
            self.bag_path = vals[0].string_value if vals else ''
        except Exception:  # noqa: BLE001 - recorder gone meanwhile: try again next tick
            pass

    def _on_gains(self, chan: Channel, fut):
        try:
            vals = fut.result().values
        except Exception:  # noqa: BLE001 - controller gone meanwhile
            return
        if len(vals) == len(GAINS):
            chan.gains = {n: v.double_value for n, v in zip(GAINS, vals)}

    def _fast_tick(self):
        if self.latch.latched:
            for chan in self.channels.values():
                self._publish_zero(chan)
                if self._needs_echo(chan) != (chan.echo_sub is not None):
                    self._vent_gc.trigger()
        prog = self.program
        if prog is not None and not self.latch.latched:
            now = time.monotonic()
            for cmd in prog.due(now):
                chan = self.channels[min(self.channels)]
                chan.pub_traj.publish(self._trajectory(cmd.waypoints))
            if prog.finished(now) and not prog.stopped:
                self.log_event(prog.progress(now))
                self.program = None
        with self._lock:          # vent_all / start_experiment set their state and reset under it
            if not self.latch.latched and self.program is None:
                self._fast.cancel()

    # ------------------------------------------------------------ vent
    def _publish_zero(self, chan: Channel, stamp=None):
        if stamp is None:
            stamp = chan.last_imu_stamp or divmod(time.time_ns(), 1_000_000_000)
        chan.pub_cmd.publish(encode_fluid_pressure(stamp[0], stamp[1], b'console_vent', 0.0))

    ECHO_NOT_NEEDED_AGE = 0.5   # s: a controller state this recent saying FAULT answers the samples itself

    def _needs_echo(self, chan: Channel) -> bool:
        """Latched, and no controller on the channel reports FAULT now: a controller in FAULT
        answers every IMU sample with 0 Pa stamped with it (free_control.loop), so the
        console's own answer (~40 % of a core at 500 Hz: every sample delivered to and
        answered from Python) is only for a channel whose controller is gone or has not
        faulted yet."""
        if not self.latch.latched:
            return False
        last = chan.buf.series['terms'].last()
        fresh = time.monotonic() - chan.last_rx.get('terms', -math.inf) <= self.ECHO_NOT_NEEDED_AGE
        return not (last is not None and fresh and MODES.get(last[5]) == 'FAULT')

    def _sync_echo(self):
        """(executor thread) the IMU echo subscriptions follow the latch and the controllers
        (:meth:`_needs_echo`)."""
        for chan in self.channels.values():
            need = self._needs_echo(chan)
            if need and chan.echo_sub is None:
                chan.echo_sub = self.create_subscription(
                    Imu, f'{chan.ns}/{contract.IMU}', lambda raw, c=chan: self._echo(c, raw),
                    contract.BENCH_QOS, raw=True)
            elif not need and chan.echo_sub is not None:
                self.destroy_subscription(chan.echo_sub)
                chan.echo_sub = None

    def _echo(self, chan: Channel, raw: bytes):
        if not self.latch.latched:
            return
        try:
            sec, nsec, _, _ = decode_imu(raw)
        except CdrError:
            return
        self._publish_zero(chan, (sec, nsec))

    def vent_all(self, by: str = 'page') -> str:
        """Latch, 0 Pa on every channel now, disable every controller (no token needed:
        anyone may make the bench safe)."""
        t_wall = time.time()
        with self._lock:
            first = self.latch.vent(by)
            self._fast.reset()
        for chan in self.channels.values():
            self._publish_zero(chan)
        if self.program is not None:
            self.program.stop()
            self.program = None
        for chan in self.channels.values():
            if chan.cli_enable.service_is_ready():
                chan.cli_enable.call_async(SetBool.Request(data=False))
            self._publish_zero(chan)
        self._vent_gc.trigger()
        msg = 'VENT ALL: 0 Pa on ' + ', '.join(c.ns for c in self.channels.values()) + '; latched'
        if first:
            self.log_event(msg)
            self.get_logger().warn(msg)
            print(f'console: vent-all at {t_wall:.3f}', flush=True)
        return msg

    def rearm(self, token: str | None) -> str:
        self.guard.check(token, 're-arm')
        if not self.latch.latched:
            return 'not latched'
        replies = []
        for chan in self.channels.values():
            chan.pub_setpoint.publish(Float64(data=0.0))
            if chan.cli_enable.service_is_ready():
                replies.append(f'{chan.ns}: {self._enable_and_confirm(chan)}')
        self.latch.rearm()
        self._vent_gc.trigger()
        msg = 're-armed (set-point 0 rad): ' + ('; '.join(replies) or 'no controller')
        self.log_event(msg)
        return msg

    def _enable_and_confirm(self, chan: Channel, timeout: float = REARM_CONFIRM) -> str:
        """``~/enable`` true, then wait for a ``controller/state`` sample taken *after* the
        reply that says active (the controller really controls again); a FAULT seen then is
        enabled once more.  The vent's own disable requests were sent asynchronously before
        (same client, so the controller serves them first); this closes the loop on what
        the controller does, not on what it replied."""
        resp = None
        for attempt in range(2):
            resp = self.call(chan.cli_enable, SetBool.Request(data=True))
            t_reply = time.monotonic()
            deadline = t_reply + timeout
            mode = None
            while time.monotonic() < deadline:
                last = chan.buf.series['terms'].last()
                if last is not None and chan.last_rx.get('terms', 0.0) > t_reply + 0.05:
                    mode = MODES.get(last[5], '?')
                    if mode == 'active':
                        return f'{resp.message if resp else "no reply"}, control active' + (
                            ' (second enable)' if attempt else '')
                time.sleep(0.02)
            if mode is None:        # no state sample: nothing to confirm (e.g. a silent controller)
                return f'{resp.message if resp else "no reply"}, no controller state seen'
        return f'{resp.message if resp else "no reply"}, but the controller still reports {mode}'

    # ------------------------------------------------------------ operate
    def call(self, client, request, timeout: float = SERVICE_TIMEOUT):
        """Blocking service call from a page worker thread (the executor completes it)."""
        if not client.wait_for_service(timeout_sec=min(timeout, 1.0)):
            raise Refused(f'service {client.srv_name} not available')
        fut = client.call_async(request)
        done = threading.Event()
        fut.add_done_callback(lambda _f: done.set())
        if not done.wait(timeout):
            client.remove_pending_request(fut)
            raise Refused(f'service {client.srv_name}: no reply after {timeout:g} s')
        return fut.result()

    def channel(self, ch) -> Channel:
        try:
            return self.channels[int(ch)]
        except (KeyError, ValueError, TypeError):
            raise Refused(f'unknown channel {ch!r}') from None

    def send_setpoint(self, ch, deg_text, token) -> str:
        self.guard.check(token, 'set-point')
        self.latch.check_may_pressurise('set-point')
        chan = self.channel(ch)
        deg = parse_number(deg_text, 'set-point (deg)', -720.0, 720.0)
        chan.pub_setpoint.publish(Float64(data=math.radians(deg)))
        return self.log_event(f'{chan.ns}: set-point {deg:g}°')

    @staticmethod
    def _trajectory(waypoints) -> JointTrajectory:
        from builtin_interfaces.msg import Duration
        msg = JointTrajectory()          # stamp 0: the controller starts it at once
        msg.joint_names = [contract.JOINT_ROTATION]
        for tfs, pos in waypoints:
            ns = int(round(float(tfs) * 1e9))
            msg.points.append(JointTrajectoryPoint(
                positions=[float(pos)], velocities=[0.0],
                time_from_start=Duration(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)))
        return msg

    def send_trajectory(self, ch, deg_text, time_text, token) -> str:
        self.guard.check(token, 'trajectory')
        self.latch.check_may_pressurise('trajectory')
        chan = self.channel(ch)
        deg = parse_number(deg_text, 'target (deg)', -720.0, 720.0)
        tf = parse_number(time_text, 'move time (s)', 0.0, 600.0)
        chan.pub_traj.publish(self._trajectory([(tf, math.radians(deg))]))
        return self.log_event(f'{chan.ns}: cubic move to {deg:g}° in {tf:g} s')

    def set_gain(self, ch, name: str, text, token) -> str:
        """Through the controller's real set_parameters service; its refusal is raised."""
        self.guard.check(token, 'gain change')
        chan = self.channel(ch)
        if name not in GAINS:
            raise Refused(f'{name}: not a console-editable gain ({", ".join(GAINS)})')
        value = parse_number(text, name, hi=self.p_max if name == 'p_max' else None)
        req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_DOUBLE, double_value=value))])
        resp = self.call(chan.cli_set, req)
        res = resp.results[0]
        if not res.successful:
            raise Refused(f'{chan.ns}/controller refused {name}={value:g}: {res.reason}')
        chan.gains[name] = value
        return self.log_event(f'{chan.ns}/controller: {name} = {value:g}')

    def experiment_names(self) -> list[str]:
        try:
            from free_bringup.experiment.config import load_experiments
            return [n for n, e in load_experiments().items() if e.get('kind', 'steps') != 'sweep']
        except Exception:  # noqa: BLE001 - no table installed: nothing to offer
            return []

    def start_experiment(self, name: str, token) -> str:
        self.guard.check(token, 'experiment')
        self.latch.check_may_pressurise('experiment')
        from free_bringup.experiment.config import ExperimentError, load_experiments, resolve
        from free_bringup.experiment.schedules import from_config
        try:
            exp_name, entry = resolve(str(name), load_experiments())
            exp = from_config(exp_name, entry)
        except (ExperimentError, ValueError) as exc:
            raise Refused(str(exc)) from None
        if self.program is not None and not self.program.finished(time.monotonic()):
            raise Refused(f'experiment {self.program.name} is running; stop it first')
        prog = ExperimentProgram.start(exp, time.monotonic())
        ch = min(self.channels)
        for gname, val in exp.controller.items():
            if gname in GAINS:
                self.set_gain(ch, gname, val, token)
        with self._lock:
            self.program = prog
            self._fast.reset()
        return self.log_event(f'experiment {exp.name} started ({exp.duration:g} s): {exp.description}')

    def stop_experiment(self, token) -> str:
        self.guard.check(token, 'stop experiment')
        prog = self.program
        if prog is None:
            return 'no experiment running'
        prog.stop()
        self.program = None
        chan = self.channels[min(self.channels)]
        ref = chan.buf.series['reference'].last()
        if ref is not None:       # hold where the reference is now
            chan.pub_setpoint.publish(Float64(data=ref[1]))
        return self.log_event(prog.progress(time.monotonic()) + ' (reference held)')

    def log_event(self, text: str) -> str:
        with self._lock:
            self.events.append(time.strftime('%H:%M:%S ') + text)
            del self.events[:-50]
        return text

    # ------------------------------------------------------------ web server
    def _open_socket(self) -> socket.socket:
        family = socket.AF_INET6 if ':' in self.bind else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_STREAM)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((self.bind, self.port))
        except OSError as exc:
            sock.close()
            raise NodeExit(f'cannot serve on {self.bind}:{self.port}: {exc.strerror or exc}', 2) from None
        sock.listen(64)
        sock.set_inheritable(True)
        return sock

    def start_server(self):
        import asyncio

        import uvicorn
        from fastapi import FastAPI
        from nicegui import ui

        from free_console.page import register
        sock = self._open_socket()
        port = sock.getsockname()[1]
        from free_console.vent_server import VentServer
        try:
            self.vent_server = VentServer(self.bind, self.vent_all, priority=self.vent_priority).start()
        except OSError as exc:
            raise NodeExit(f'cannot open the vent listener on {self.bind}: {exc}', 2) from None
        app = FastAPI()
        register(self)
        ui.run_with(app, title='FREE bench console', show_welcome_message=False, reconnect_timeout=30.0,
                    favicon='🌀')
        # no per-message deflate: frames of a few kB on a local socket; zlib was ~12 % of the
        # page thread's CPU (cProfile)
        config = uvicorn.Config(app, log_level='warning', lifespan='on', ws='auto', ws_per_message_deflate=False)
        self.server = uvicorn.Server(config)
        self._server_thread = threading.Thread(
            target=lambda: asyncio.run(self.server.serve(sockets=[sock])), name='console_web', daemon=True)
        self._server_thread.start()
        host = f'[{self.bind}]' if ':' in self.bind else self.bind
        print(f'console: serving http://{host}:{port}/', flush=True)
        if self.guard.required:
            print(f'console: operate token: {self.guard.token}  (bound to {self.bind}: operate actions '
                  f'need it; open http://{host}:{port}/?token=<token>)', flush=True)
        self.get_logger().info(f'console on http://{host}:{port}/ (channels '
                               f'{", ".join(c.ns for c in self.channels.values())})')

    def run(self, executor, stop_event) -> int:
        self.start_server()
        while not stop_event.is_set():
            executor.spin_once(timeout_sec=IDLE_SPIN)
            if not self._server_thread.is_alive():
                raise NodeExit('web server stopped', 1)
        return 0

    def on_exit(self):
        self.loop.stop()
        if getattr(self, 'vent_server', None) is not None:
            self.vent_server.stop()
        if self.server is not None:
            self.server.should_exit = True
            self._server_thread.join(timeout=2.0)

    def destroy_node(self):
        self.loop.stop()
        super().destroy_node()


def main(args=None):
    return run_node(ConsoleNode, 'console', args)


def cli_main(argv) -> int:
    """``./free console [--bind ADDR] [--port N] [--token T] [--channels 0 1 ...] [--runs DIR]``."""
    import argparse
    ap = argparse.ArgumentParser(prog='free console', description='Bench console: live page for the '
                                 'running graph (see docs/console.md).')
    ap.add_argument('--bind', '--listen', dest='bind', default='127.0.0.1',
                    help='address to serve the page on (default 127.0.0.1; beyond loopback every operate '
                    'action needs the token: --token, else a random one printed at start)')
    ap.add_argument('--port', type=int, default=8080)
    ap.add_argument('--token', default='', help='operate token (default: random when not on loopback)')
    ap.add_argument('--channels', type=int, nargs='+', default=[0, 1, 2, 3])
    ap.add_argument('--runs', default='', help='runs directory (default $FREE_ROOT/runs)')
    ap.add_argument('--set', action='append', default=[], metavar='PARAM=VALUE',
                    help='any other console parameter (sample_rate, fps, p_max, recorder)')
    from free_common import network
    network.add_arguments(ap)
    a = ap.parse_args(argv)
    from free_console.safety import token_problem
    if token_problem(a.bind, a.token):
        print(f'console: {token_problem(a.bind, a.token)}', file=sys.stderr)
        return 2
    try:   # before rclpy starts in this process
        network.setup(a)
    except network.NetworkError as exc:
        print(f'console: {exc}', file=sys.stderr)
        return 2
    ros_args = ['--ros-args', '-p', f'bind:={a.bind}', '-p', f'port:={a.port}',
                '-p', f'channels:=[{",".join(str(c) for c in a.channels)}]']
    if a.token:
        ros_args += ['-p', f'token:={a.token}']
    if a.runs:
        ros_args += ['-p', f'runs_dir:={os.path.abspath(a.runs)}']
    for kv in a.set:
        k, _, v = kv.partition('=')
        ros_args += ['-p', f'{k}:={v}']
    return main(ros_args)


if __name__ == '__main__':
    sys.exit(main())
