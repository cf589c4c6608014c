"""``regulator_driver``: lifecycle node for 1–4 Enfield TR regulators on NI USB-6001 DAQs.

Lifecycle (managed node, services ``~/change_state``, ``~/get_state``, …):

* configure — read parameters, open the DAQ backend (AO + AI tasks), write 0 V;
* activate  — start the ``rate`` Hz loop: commands → limiter → watchdog → AO; AI →
  feedback (optionally smoothed) → ``/free<i>/pressure``;
* deactivate / cleanup / shutdown / error — write 0 V (cleanup/shutdown/error also close).

``autostart`` (default false) configures and activates at start (the bench launcher
relies on it).  SIGINT/SIGTERM → shutdown transition → 0 V before exit.  After
``max_daq_errors`` consecutive DAQ failures the node vents, deactivates and cleans up
(diagnostics ERROR); a SIGKILL of this process leaves the AO at its last value — that
cannot be helped in software (USB-6001 has no AO watchdog).

Topics (absolute, per channel i in ``channels``): subscribes ``/free<i>/pressure_cmd``
(sensor_msgs/FluidPressure, gauge Pa), publishes ``/free<i>/pressure`` (regulator
feedback, gauge Pa) and ``/diagnostics`` (rate, clamps, NaN rejects, watchdog trips, DAQ
errors, volts).  Parameters: see ``_declare`` (descriptors with ranges; out-of-range sets
are refused; hardware parameters are read at configure).

Command ownership: with ``command_source`` (a fully qualified node name; the graph builders
set the graph's commander: ``/free<i>/controller``, ``/module/module_commander``) the driver
follows the ``pressure_cmd`` messages of that node only
(:class:`free_drivers.regulator.logic.CommandOwner`): per message by the publisher GID where
rclpy's MessageInfo carries it, else by the graph — while any other node publishes the
channel's ``pressure_cmd`` every command there is refused (counted, logged once per
appearance, in ``/diagnostics``), so the channel vents on its watchdog instead of following
a command it cannot attribute.  Empty: any publisher (a driver run on its own).
"""
from __future__ import annotations

import math
import time

from diagnostic_msgs.msg import DiagnosticArray
from rcl_interfaces.msg import SetParametersResult
from rclpy.lifecycle import Node as LifecycleNode
from rclpy.lifecycle import State, TransitionCallbackReturn
from sensor_msgs.msg import FluidPressure

from free_common import contract
from free_common.diagnostics import (
    DIAG_QOS,
    DIAGNOSTICS_TOPIC,
    ERROR,
    OK,
    WARN,
    RateLimitedLog,
    RateMeter,
    diag_array,
    diag_status,
)
from free_common.msgs import fluid_pressure
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.units import PSI
from free_drivers.regulator.daq import BACKEND_NAMES, DaqError, NidaqmxBackend, backend_class
from free_drivers.regulator.logic import CommandOwner, RegulatorBank, fq_name
from free_drivers.regulator.scaling import (
    AO_MAX_VOLTS,
    DEFAULT_FULL_SCALE_PA,
    DEFAULT_P_MAX,
    DEFAULT_V_MAX,
    DEFAULT_VOLTS_FULL_SCALE,
    PressureScaling,
)

SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE
RIG_AO = ['Dev1/ao0', 'Dev1/ao1', 'Dev2/ao0', 'Dev2/ao1']
RIG_AI = ['Dev1/ai0', 'Dev1/ai1', 'Dev2/ai0', 'Dev2/ai1']
_RUNTIME = ('p_max', 'v_max', 'command_timeout')


class RegulatorNode(LifecycleNode):

    def __init__(self, **kwargs):
        super().__init__('regulator', **kwargs)
        self.P = ParamHelper(self)
        self._declare()
        self.add_on_set_parameters_callback(self._on_set_runtime)
        self.state_label = 'unconfigured'
        self.backend = None
        self.bank = None
        self.timer = None
        self.pubs = {}
        self.subs = []
        self.loop_rate = RateMeter()
        self.daq_errors = 0
        self.consecutive_errors = 0
        self.inactive_commands = 0
        self.stale_commands = 0          # pressure_cmd older than command_timeout when taken (a backlog)
        self.last_error = ''
        self.last_volts = {}
        self.owners = {}                 # channel -> CommandOwner (configure)
        self._sub_of = {}                # channel -> its pressure_cmd subscription
        self._owner_matched = {}         # channel -> matched publisher count at the last graph look-up
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS_TOPIC, DIAG_QOS)
        self._cmd_log = RateLimitedLog(self.get_logger(), period=2.0, key_chars=40)
        self.create_timer(self.get_parameter('diagnostics_period').value, self._publish_diagnostics)
        if self.get_parameter('autostart').value:
            if self.trigger_configure() == SUCCESS:
                self.trigger_activate()

    # ------------------------------------------------------------------ parameters
    def _declare(self):
        """Live: p_max, v_max, command_timeout (_on_set_runtime), frame_id, max_daq_errors (read
        every cycle).  Everything read at configure is frozen (read_only: refused with a reason)."""
        d = self.P.declare
        d('channels', [0], 'bench channels driven by this node (0-3); /free<i>/… topics', frozen=True)
        d('backend', 'nidaqmx', "'nidaqmx' (NI USB-6001) or 'simulated' (stand-in, no hardware)",
          choices=list(BACKEND_NAMES), frozen=True)
        d('rig_run', False, 'the config is a real rig run: refuse the simulated backend unless '
          'allow_simulated_backend is true', frozen=True)
        d('allow_simulated_backend', False, 'explicitly allow the simulated backend in a rig_run config', frozen=True)
        d('ao_channels', list(RIG_AO), 'AO physical channel per bench channel number (index = channel)', frozen=True)
        d('ai_channels', list(RIG_AI), "AI (RSE) feedback channel per bench channel number ('' = none)", frozen=True)
        d('full_scale_pa', DEFAULT_FULL_SCALE_PA, 'command pressure at volts_full_scale, Pa '
          '(thesis: 145 psi; datasheet unconfirmed)', lo=1.0, hi=2e6, frozen=True)
        d('volts_full_scale', DEFAULT_VOLTS_FULL_SCALE, 'command volts at full_scale_pa, V',
          lo=0.1, hi=AO_MAX_VOLTS, frozen=True)
        d('feedback_full_scale_pa', 0.0, 'feedback pressure at feedback_volts_full_scale, Pa '
          '(0: same as full_scale_pa)', lo=0.0, hi=2e6, frozen=True)
        d('feedback_volts_full_scale', 0.0, 'feedback volts at feedback_full_scale_pa, V '
          '(0: same as volts_full_scale)', lo=0.0, hi=10.0, frozen=True)
        d('p_max', DEFAULT_P_MAX, 'commanded pressure clamp, Pa (default 10 psi)', lo=0.0, hi=145.0 * PSI)
        d('v_max', DEFAULT_V_MAX, 'commanded voltage clamp, V (independent of the Pa clamp)',
          lo=0.0, hi=AO_MAX_VOLTS)
        d('command_timeout', 0.25, 'no accepted pressure_cmd for this long → vent to 0 Pa, s',
          lo=0.02, hi=60.0)
        d('rate', 100.0, 'output / feedback loop rate, Hz', lo=1.0, hi=1000.0, frozen=True)
        d('smoother_half_width', 0, 'feedback rectangular moving average half-width, samples '
          '(0 off; the LabVIEW VI used 12)', lo=0, hi=500, frozen=True)
        d('ai_min_volts', -10.0, 'AI task range low, V', lo=-10.0, hi=10.0, frozen=True)
        d('ai_max_volts', 10.0, 'AI task range high, V', lo=-10.0, hi=10.0, frozen=True)
        d('max_daq_errors', 10, 'consecutive DAQ errors before venting and deactivating', lo=1, hi=10000)
        d('frame_id', 'regulator', 'frame_id of the pressure messages')
        d('autostart', False, 'configure and activate at start-up', frozen=True)
        d('command_source', '', 'fully qualified node whose pressure_cmd this driver follows (others are '
          "refused and counted; while one publishes, the channel's commands are refused); '' = any",
          frozen=True)
        d('diagnostics_period', 1.0, 'diagnostics period, s', lo=0.1, hi=60.0, frozen=True)
        d('sim_profile', 'enfield_tr', "simulated regulator profile ('enfield_tr', 'ideal')",
          choices=['enfield_tr', 'ideal'], frozen=True)
        d('sim_ao_bits', 12, 'simulated AO resolution over ±10 V, bits (unconfirmed)', lo=0, hi=24, frozen=True)
        d('sim_ai_bits', 14, 'simulated AI resolution over ±10 V, bits (unconfirmed)', lo=0, hi=24, frozen=True)
        d('sim_ai_noise_volts', 0.0, 'simulated feedback noise σ, V', lo=0.0, hi=1.0, frozen=True)
        d('sim_seed', 0, 'simulated noise seed', lo=0, hi=2**31 - 1, frozen=True)
        d('sim_volts_log', '', 'simulated backend: append every changed AO value to this file', frozen=True)

    def _p(self, name):
        return self.get_parameter(name).value

    def _on_set_runtime(self, params):
        vals = {p.name: p.value for p in params if p.name in _RUNTIME}
        if not vals or self.bank is None:
            return SetParametersResult(successful=True)
        p_max = vals.get('p_max', self._p('p_max'))
        v_max = vals.get('v_max', self._p('v_max'))
        timeout = vals.get('command_timeout', self._p('command_timeout'))
        try:
            for ch in self.bank.channels:
                c = self.bank[ch]
                type(c.limiter)(c.limiter.scaling, p_max, v_max)   # validate first
            for ch in self.bank.channels:
                c = self.bank[ch]
                c.limiter.p_max, c.limiter.v_max = float(p_max), float(v_max)
                c.timeout = float(timeout)
        except ValueError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.get_logger().info(f'limits now p_max={p_max:.0f} Pa, v_max={v_max:.3f} V, '
                               f'command_timeout={timeout:g} s')
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------------ lifecycle
    def on_configure(self, state: State) -> TransitionCallbackReturn:
        log = self.get_logger()
        try:
            channels = [int(c) for c in self._p('channels')]
            if not channels or any(not 0 <= c <= 15 for c in channels):
                raise ValueError(f'channels must be numbers 0..15, got {channels}')
            ao_map, ai_map = list(self._p('ao_channels')), list(self._p('ai_channels'))
            if max(channels) >= len(ao_map) or max(channels) >= len(ai_map):
                raise ValueError(f'ao_channels/ai_channels need an entry for channel {max(channels)} '
                                 f'(have {len(ao_map)}/{len(ai_map)})')
            scaling = PressureScaling(self._p('full_scale_pa'), self._p('volts_full_scale'))
            fb = PressureScaling(self._p('feedback_full_scale_pa') or scaling.full_scale_pa,
                                 self._p('feedback_volts_full_scale') or scaling.volts_full_scale)
            bank = RegulatorBank(channels, scaling, self._p('p_max'), self._p('v_max'),
                                 self._p('command_timeout'), fb, self._p('smoother_half_width'))
        except ValueError as exc:
            return self._fail(f'configuration error: {exc}')
        backend_name = self._p('backend')
        if backend_name == 'simulated':
            if self._p('rig_run') and not self._p('allow_simulated_backend'):
                return self._fail(
                    "this is a rig run (rig_run: true) but backend is 'simulated': the simulated DAQ is "
                    'a stand-in and would fake the measurements. Use backend: nidaqmx, or set '
                    'allow_simulated_backend: true to dry-run the rig config on purpose.')
            try:
                simulated = backend_class('simulated')
            except DaqError as exc:
                return self._fail(str(exc))
            backend = simulated(
                profile=self._p('sim_profile'), device_full_scale_pa=scaling.full_scale_pa,
                device_volts_full_scale=scaling.volts_full_scale, ao_bits=self._p('sim_ao_bits'),
                ai_bits=self._p('sim_ai_bits'), ai_noise_volts=self._p('sim_ai_noise_volts'),
                seed=self._p('sim_seed'), volts_log=self._p('sim_volts_log'))
        else:
            backend = NidaqmxBackend(self._p('ai_min_volts'), self._p('ai_max_volts'))
        ao = [ao_map[c] for c in channels]
        ai = [ai_map[c] for c in channels]
        try:
            backend.open(ao, ai)
        except DaqError as exc:
            return self._fail(f'{backend.name} backend: {exc}')
        self.backend, self.bank = backend, bank
        self.pubs = {c: self.create_lifecycle_publisher(
            FluidPressure, f'{contract.channel_namespace(c)}/{contract.PRESSURE}', contract.BENCH_QOS)
            for c in channels}
        source = str(self._p('command_source') or '')
        self.owners = {c: CommandOwner(source) for c in channels}
        self._owner_matched = {c: -1 for c in channels}
        # (msg, info): the message info, for the publisher GID where rclpy provides it
        self.subs = [self.create_subscription(
            FluidPressure, f'{contract.channel_namespace(c)}/{contract.PRESSURE_CMD}',
            lambda msg, info, c=c: self._on_command(c, msg, info), contract.BENCH_QOS) for c in channels]
        self._sub_of = dict(zip(channels, self.subs))
        if not source:
            log.warning('command_source is empty: following pressure_cmd from any publisher')
        self.last_volts = {c: 0.0 for c in channels}
        self.last_error = ''
        self.consecutive_errors = 0
        eff = bank[channels[0]].limiter.effective_p_max
        if eff < self._p('p_max') - 1e-6:
            log.warning(f'v_max {self._p("v_max"):.3f} V allows only {eff:.0f} Pa < p_max '
                        f'{self._p("p_max"):.0f} Pa at this scaling: the volt clamp is the tighter one')
        if backend.name == 'simulated':
            log.warning('SIMULATED DAQ backend: a stand-in for the USB-6001s and TR regulators, '
                        'no hardware is driven')
        log.info(f'configured {backend.name} backend: ' + ', '.join(
            f'ch{c} AO {a} AI {i or "-"}' for c, a, i in zip(channels, ao, ai)))
        self.state_label = 'inactive'
        return SUCCESS

    def _fail(self, msg: str) -> TransitionCallbackReturn:
        self.last_error = msg
        self.get_logger().error(msg)
        return FAILURE

    def on_activate(self, state: State) -> TransitionCallbackReturn:
        self.bank.reset()
        self.consecutive_errors = 0
        self.timer = self.create_timer(1.0 / self._p('rate'), self._loop)
        self.state_label = 'active'
        self.get_logger().info(f'active: {self._p("rate"):g} Hz, p_max {self._p("p_max"):.0f} Pa, '
                               f'v_max {self._p("v_max"):.3f} V, watchdog {self._p("command_timeout"):g} s')
        return super().on_activate(state)

    def on_deactivate(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._vent('deactivate')
        self.state_label = 'inactive'
        return super().on_deactivate(state)

    def on_cleanup(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close('cleanup')
        self.state_label = 'unconfigured'
        return SUCCESS

    def on_shutdown(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close('shutdown')
        self.state_label = 'finalized'
        return SUCCESS

    def on_error(self, state: State) -> TransitionCallbackReturn:
        self._stop_loop()
        self._close('error')
        self.state_label = 'unconfigured'
        return SUCCESS

    def _stop_loop(self):
        if self.timer is not None:
            self.timer.cancel()
            self.destroy_timer(self.timer)
            self.timer = None

    def _vent(self, why: str) -> bool:
        if self.backend is None or not self.backend.is_open:
            return True
        try:
            self.backend.zero_all()
            self.last_volts = {c: 0.0 for c in self.last_volts}
            self.get_logger().info(f'{why}: 0 V written to all outputs')
            return True
        except DaqError as exc:
            self.daq_errors += 1
            self.last_error = f'{why}: could not write 0 V: {exc}'
            self.get_logger().error(self.last_error)
            return False

    def _close(self, why: str):
        if self.bank is not None:
            self.bank.reset()
        for s in self.subs:
            self.destroy_subscription(s)
        self.subs = []
        self._sub_of = {}
        self.owners = {}
        for p in self.pubs.values():
            self.destroy_lifecycle_publisher(p)
        self.pubs = {}
        if self.backend is not None:
            try:
                self.backend.close()
                self.last_volts = {c: 0.0 for c in self.last_volts}
                self.get_logger().info(f'{why}: 0 V written, DAQ closed')
            except DaqError as exc:
                self.daq_errors += 1
                self.last_error = f'{why}: {exc}'
                self.get_logger().error(self.last_error)
            self.backend = None

    # ------------------------------------------------------------------ data path
    def _refresh_owner(self, ch: int) -> None:
        """Look the channel's pressure_cmd publishers up on the graph (node names, GIDs)."""
        sub = self._sub_of.get(ch)
        owner = self.owners.get(ch)
        if sub is None or owner is None:
            return
        matched = sub.get_publisher_count()
        infos = self.get_publishers_info_by_topic(sub.topic_name)
        pubs = [(fq_name(i.node_name, i.node_namespace), bytes(i.endpoint_gid)[:16]) for i in infos]
        new = owner.update(pubs, matched)
        self._owner_matched[ch] = matched
        for name in new:
            self.get_logger().warning(
                f'/free{ch}: {name} publishes pressure_cmd but the command source is {owner.source}: '
                'refusing every pressure_cmd on this channel while it does (the watchdog vents)')

    def _command_allowed(self, ch: int, pressure, info) -> bool:
        owner = self.owners.get(ch)
        if owner is None:
            return True
        sub = self._sub_of[ch]
        if sub.get_publisher_count() != self._owner_matched.get(ch):   # a writer came or went
            self._refresh_owner(ch)
        gid = info.get('publisher_gid') if isinstance(info, dict) else None
        if isinstance(gid, dict):
            gid = gid.get('data')
        if gid is not None:   # rmw_gid_t: the first 16 bytes are the DDS GUID (= endpoint_gid)
            gid = bytes(gid)[:16]
        ok = owner.accept(pressure, gid)
        if not ok:
            why = ('from a foreign publisher' if owner.foreign or gid is not None else 'from an unidentified publisher')
            self._cmd_log('warn', f'/free{ch}: pressure_cmd refused ({why}; the command source is {owner.source}; '
                                  f'{owner.refused_total} refused so far)')
        return ok

    def _on_command(self, ch: int, msg: FluidPressure, info=None):
        if self.state_label != 'active' or self.bank is None:
            self.inactive_commands += 1
            return
        if not self._command_allowed(ch, msg.fluid_pressure, info):
            return
        now = time.monotonic()
        src_ns = info.get('source_timestamp') if isinstance(info, dict) else None
        if src_ns:   # the watchdog counts from when the command was published, not received: a
            # backlog drained after its commander died (a late executor) must not keep it fed
            age = time.time() - src_ns * 1e-9
            if age > 0.0:
                now -= age
            if age > self._p('command_timeout'):
                self.stale_commands += 1
        lim = self.bank.command(ch, msg.fluid_pressure, now)
        # counted in the bank (diagnostics); logged ≤ once per 2 s per kind, checked before
        # rclpy's logger is called at all (a 10 kHz flood must not cost the loop its period)
        if not lim.accepted:
            self._cmd_log('warn', f'/free{ch}: non-finite pressure_cmd {msg.fluid_pressure!r} rejected')
        elif 'p_max' in lim.reasons or 'v_max' in lim.reasons:
            self._cmd_log('warn', f'/free{ch}: pressure_cmd {msg.fluid_pressure:.0f} Pa clamped to '
                                  f'{lim.pa:.0f} Pa ({lim.volts:.3f} V)')

    def _loop(self):
        now = time.monotonic()
        volts, events = self.bank.output(now)
        for ch, ev in events:
            if ev == 'trip':
                self.get_logger().warning(f'/free{ch}: no pressure_cmd for {self.bank[ch].timeout:g} s '
                                          '→ watchdog vents to 0 Pa')
            else:
                self.get_logger().info(f'/free{ch}: commands resumed')
        try:
            self.backend.write_all(volts)
            self.last_volts = dict(zip(self.bank.channels, volts))
            fb = self.backend.read_all()
        except DaqError as exc:
            self._daq_failure(exc)
            return
        self.consecutive_errors = 0
        self.loop_rate.tick()
        pa = self.bank.feedback(fb)
        stamp = self.get_clock().now().to_msg()
        frame = self._p('frame_id')
        for ch, p in zip(self.bank.channels, pa):
            if math.isfinite(p):
                self.pubs[ch].publish(fluid_pressure(stamp, p, frame))

    def _daq_failure(self, exc):
        self.daq_errors += 1
        self.consecutive_errors += 1
        self.last_error = str(exc)
        self.get_logger().error(f'DAQ error ({self.consecutive_errors} in a row): {exc}',
                                throttle_duration_sec=1.0)
        if self.consecutive_errors >= self._p('max_daq_errors'):
            self.get_logger().error(f'{self.consecutive_errors} consecutive DAQ errors: venting, '
                                    'deactivating and closing the DAQ (configure again to retry)')
            self.trigger_deactivate()
            self.trigger_cleanup()

    # ------------------------------------------------------------------ diagnostics
    def _publish_diagnostics(self):
        rate = self.loop_rate.sample()
        name = self.get_fully_qualified_name()
        backend = self._p('backend')
        top_vals = {'state': self.state_label, 'backend': backend, 'loop_rate_hz': rate,
                    'daq_errors': self.daq_errors, 'inactive_commands': self.inactive_commands,
                    'stale_commands': self.stale_commands,
                    'last_error': self.last_error}
        if self.state_label == 'active':
            level, msg = (WARN, 'active, DAQ errors') if self.consecutive_errors else (OK, 'active')
            if backend == 'simulated':
                level, msg = max(level, WARN), msg + ' (SIMULATED backend)'
        elif self.last_error:
            level, msg = ERROR, self.last_error[:200]
        else:
            level, msg = OK, self.state_label
        statuses = [diag_status(f'{name}: driver', level, msg, top_vals)]
        if self.bank is not None:
            ao_map = list(self._p('ao_channels'))
            for ch in self.bank.channels:
                c = self.bank[ch]
                vals = {'command_pa': c.cmd_pa, 'output_volts': self.last_volts.get(ch, 0.0),
                        'feedback_pa': c.feedback_pa, 'raw_feedback_pa': c.raw_feedback_pa,
                        'commands': c.commands, 'watchdog_trips': c.watchdog_trips,
                        'watchdog_venting': c.tripped, 'p_max': c.limiter.p_max, 'v_max': c.limiter.v_max,
                        'effective_p_max': c.limiter.effective_p_max}
                vals.update(c.limiter.counters.as_dict())
                owner = self.owners.get(ch)
                if owner is not None:
                    self._refresh_owner(ch)   # also catches a publisher that left without a message since
                    vals.update({'command_source': owner.source or '(any)',
                                 'foreign_publishers': ', '.join(owner.foreign),
                                 'accepted_commands': owner.accepted,
                                 'refused_commands': owner.refused_total})
                    vals.update({f'refused_{k}': v for k, v in owner.refused.items()})
                foreign = owner is not None and owner.foreign
                lvl = WARN if c.tripped or foreign else OK
                text = (f'refusing pressure_cmd: foreign publisher {", ".join(owner.foreign)}' if foreign
                        else 'watchdog venting' if c.tripped else self.state_label)
                statuses.append(diag_status(f'{name}: channel {ch}', lvl, text,
                                            vals, ao_map[ch] if ch < len(ao_map) else ''))
        self.diag_pub.publish(diag_array(self, statuses))

    def stop(self):
        """Process exit (SIGINT/SIGTERM): shutdown transition → 0 V, DAQ closed."""
        try:
            if self.state_label != 'finalized':
                self.trigger_shutdown()
        except Exception as exc:  # noqa: BLE001 - fall through to the direct close
            self.get_logger().error(f'shutdown transition failed: {exc}')
        if self.backend is not None:
            self._stop_loop()
            self._close('exit')


def main(args=None):
    return run_node(RegulatorNode, 'regulator_driver', args)


if __name__ == '__main__':
    raise SystemExit(main())
