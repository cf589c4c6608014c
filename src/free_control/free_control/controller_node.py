"""Controller node: PID / cubic-trajectory control of FREE rotation (thesis ch. 3).

A thin adapter around :class:`free_control.loop.ControlLoop`, which holds the whole
runtime (modes, pending goals, sensor-silence check, σ, first cycle, PID and reference):
this node decodes messages, calls the loop and encodes what it returns.

Reads ``imu/data``, zeroes rotation at activation (as the thesis's Arduino sketch does),
tracks the reference from ``rotation_setpoint`` (steps) or ``rotation_trajectory``
(timed waypoints, cubic segments) and publishes ``pressure_cmd``, ``rotation``,
``reference`` and ``controller/state`` (PID terms every cycle, like ros2_controllers'
pid_controller).

Triggers: ``timer`` runs at ``rate`` on the node clock using the latest IMU sample (the
rig); ``sample`` computes once per IMU sample and stamps the command with the sample's
stamp (lockstep simulation, where the simulator waits for exactly that command).  Either
way the loop runs in its own thread (``free_common.hot_loop``): one wake-up per period instead
of two trips through the executor, ~5x less CPU (a sim-time ``timer`` uses an rclpy timer).

Winding handedness is explicit: ``winding_handedness`` ('left': Γ < 0, the FREE turns
positive when pressurised; 'right'; 'auto' derives it from the parameter set's signed Γ;
a contradiction is refused at start).  The PID works on the actuated coordinate u = σ·φ with σ = ±1, so it
always sees a plant whose rotation grows with pressure — no sign hacks in the gains.

``JointTrajectory`` messages whose ``header.stamp`` lies in the future are queued and
start at that time (as joint_trajectory_controller does); a new goal starts from the
current reference, position and rate, so the reference never jumps.  A point with
``time_from_start`` 0 is a step.

Reachable range: set-points and trajectory waypoints outside the rotations the FREE can
hold with [0, ``p_max``] (``free_sim.linear.reachable_rotation`` of the parameter set,
recomputed when ``p_max`` changes) are clamped to it, counted (``clamped_targets``) and
logged at a bounded rate.

Safety: sensor silent longer than ``sensor_timeout``, or a plant fault (the rotation far
outside the reachable range, or the command at its limit without the rotation following:
see :mod:`free_control.loop`), or ``~/enable`` false (the console's VENT ALL) → command
0 Pa, state FAULT, logged, in ``/diagnostics``; control resumes only after an explicit
``~/enable`` (std_srvs/SetBool true).  The measured state keeps flowing while vented:
every IMU sample (sample trigger) or tick with a fresh sample (timer trigger) still
publishes ``rotation`` (the measurement, the FREE deflating to rest) and ``reference``
(the one control resumes on ``~/enable``: the last set-point, or the running trajectory),
with ``controller/state`` (last field: the mode) and the 0 Pa ``pressure_cmd``.  Without a
fresh sample (a silent sensor, the fault's own out-of-band 0 Pa) only ``pressure_cmd``
and ``controller/state`` are published.
"""
import math
import sys
import time

from rcl_interfaces.msg import SetParametersResult
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64, Header
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from free_common import contract
from free_common.cdr import CdrError, JointStateEncoder, decode_fluid_pressure, decode_imu, encode_fluid_pressure
from free_common.diagnostics import OK, WARN, StatusPublisher
from free_common.hot_loop import HotLoop
from free_common.hot_loop_node import HotLoopNode
from free_common.msgs import stamp_to_ns
from free_common.node_main import run_node
from free_common.params import declare_table
from free_control.link import CommandDeadline, LinkGuard
from free_control.loop import MODE_ACTIVE, MODE_FAULT, MODE_WAITING, STATE_NAMES, ControlLoop, ControlOutput
from free_control.node_params import CONTROLLER_FIXED, CONTROLLER_LIVE
from free_control.pid import AntiWindup, DerivativeMode, PidGains
from free_control.rotation import plant_sign
from free_sim.model import load_parameter_set, pressure_for_rotation, reachable_rotation

__all__ = ['ControllerNode', 'MODE_ACTIVE', 'MODE_FAULT', 'MODE_WAITING', 'STATE_NAMES', 'main']

MAX_TRAJECTORY_POINTS = 1000   # a longer rotation_trajectory is refused (bounded work per goal)
DIAGNOSTICS_PERIOD = 1.0         # s, /diagnostics: dropped inputs per reason, faults

_GAIN_PARAMS = ('kp', 'ki', 'kd', 'p_max', 'anti_windup', 'derivative_mode',
                'derivative_filter_time_constant', 'tracking_time_constant', 'i_min', 'i_max',
                'feedforward_gain')


class ControllerNode(HotLoopNode):
    # False: no imu/data subscription nor loop thread; whoever hosts the node calls _on_imu
    # itself (free_bringup.graph.lockstep_composed)
    HOT_LOOP = True

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        # free_control.node_params (the front end checks --set against the same table);
        # read_only: fixed at start-up (the parameter service refuses later sets with a reason);
        # the gains and sensor_timeout are applied live (_on_set_parameters)
        v = declare_table(self, CONTROLLER_LIVE + CONTROLLER_FIXED)
        self.params_set, self.params_file = v['params_set'], v['params_file']
        handedness, self.trigger, self.rate = v['winding_handedness'], v['trigger'], v['rate']
        self.sensor_timeout, axis = v['sensor_timeout'], v['rotation_axis']
        long_factor, sat_tol, sat_time = v['long_period_factor'], v['saturation_tolerance'], v['saturation_time']

        range_margin, resp_timeout = v['range_fault_margin'], v['response_timeout']
        resp_motion = v['response_min_motion']
        # operator commands over a link: deadline, heartbeat, link-loss policy (free_control.link)
        self.deadline = CommandDeadline(v['command_max_age'], v['clock_tolerance'])
        self.link = LinkGuard(v['operator_timeout'], v['link_loss_policy'])
        self.safe_rotation = v['safe_rotation']

        self.free_params = load_parameter_set(self.params_set, self.params_file or None)
        # σ = dφ/dP sign; an explicit handedness that contradicts the model is an error.
        self.sigma = float(plant_sign(None if handedness == 'auto' else handedness,
                                      self.free_params.winding_angle))
        use_sim_time = bool(self.get_parameter('use_sim_time').value)
        self.control_loop = ControlLoop(
            self._gains_from(self._param_values()), self.sigma,
            feedforward=lambda phi_d: pressure_for_rotation(self.free_params, phi_d),
            sensor_timeout=self.sensor_timeout, axis=tuple(axis), lockstep=self.trigger == 'sample',
            stamp_is_clock=self.trigger == 'sample' and use_sim_time, log=self._log,
            nominal_period=1.0 / self.rate if self.trigger == 'timer' else None,
            long_period_factor=long_factor, saturation_tolerance=sat_tol, saturation_time=sat_time,
            rotation_limits=self._reachable(self.pid_p_max()), range_fault_margin=range_margin,
            response_timeout=resp_timeout, response_min_motion=resp_motion)

        q = contract.BENCH_QOS
        self.pub_cmd = self.create_publisher(FluidPressure, contract.PRESSURE_CMD, q)
        self.pub_rot = self.create_publisher(JointState, contract.ROTATION, q)
        self.pub_ref = self.create_publisher(JointState, contract.REFERENCE, q)
        self.pub_state = self.create_publisher(JointState, contract.CONTROLLER_STATE, q)
        # hot path: raw CDR (free_common.cdr) — rclpy's Imu deserialisation alone costs ~90 µs —
        # taken by the control loop's own thread (free_common.hot_loop), not by the executor
        self.declare_hot_loop('control_loop')
        # (a composed lockstep process hands the samples over in-process: no subscription)
        self._imu_sub = self.loop.subscription(Imu, contract.IMU, q) if self.HOT_LOOP else None
        # which estimate phi is: the IMU's own heading, or the camera + IMU fusion (the camera
        # graphs remap imu/data:=imu/fused; free_vision.rotation_fusion_node), in /diagnostics
        imu_topic = self.resolve_topic_name(contract.IMU)
        self._estimate = ESTIMATE_FUSED if imu_topic.endswith('/imu/fused') else ESTIMATE_IMU
        # measured pressure (regulator feedback / simulator): driver-side saturation
        # (composed: the simulator hands it over with the IMU sample, see lockstep_composed)
        self._p_sub = self.loop.subscription(FluidPressure, contract.PRESSURE, q) if self.HOT_LOOP else None
        self._enc_joint = JointStateEncoder(b'', [contract.JOINT_ROTATION])
        self._enc_state = JointStateEncoder(b'', STATE_NAMES)
        # (msg, info): the DDS source timestamp, for the command deadline
        self.create_subscription(Float64, contract.ROTATION_SETPOINT,
                                 lambda msg, info: self._on_setpoint(msg, info), q)
        self.create_subscription(JointTrajectory, contract.ROTATION_TRAJECTORY,
                                 lambda msg, info: self._on_trajectory(msg, info), contract.SCHEDULE_QOS)
        if self.link.timeout > 0.0:
            self.create_subscription(Header, contract.OPERATOR_HEARTBEAT,
                                     lambda _msg: self.link.heartbeat(time.monotonic()), contract.HEARTBEAT_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.status_pub = StatusPublisher(self, 'controller')
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.trigger == 'timer':
            if self.get_parameter('use_sim_time').value:   # sim-time ticks: an rclpy timer
                self.create_timer(1.0 / self.rate, self._tick)
            else:                                          # wall clock: one thread wake-up per tick
                self.loop.start_periodic(1.0 / self.rate, self._tick)
        else:
            if self.HOT_LOOP:   # the silence check runs in the loop thread: no executor wake-ups
                self.loop.start_on_messages(self._imu_sub, self._on_imu,
                                            check=(self._sensor_check_period, self._check_sensor))
            else:               # composed: the host hands the samples over; an executor timer checks
                self.create_timer(self._sensor_check_period(), self._check_sensor)
        self.get_logger().info(
            f'controller: {self.trigger} trigger, Kp={self.pid.gains.kp:g} Ki={self.pid.gains.ki:g} '
            f'Kd={self.pid.gains.kd:g}, p_max={self.pid.gains.output_max:.0f} Pa, σ={self.sigma:+.0f}')

    # ------------------------------------------------------------ the loop's state (read-only views)
    pid = property(lambda self: self.control_loop.pid)
    reference = property(lambda self: self.control_loop.reference)
    mode = property(lambda self: self.control_loop.mode)
    phi = property(lambda self: self.control_loop.phi)
    phi_dot = property(lambda self: self.control_loop.phi_dot)
    faults = property(lambda self: self.control_loop.faults)
    bad_samples = property(lambda self: self.control_loop.bad_samples)
    last_sample_ns = property(lambda self: self.control_loop.last_sample_ns)

    def _clock_ns(self) -> int:
        # the node clock's rcl handle: the same time as get_clock().now() (sim time too: the
        # override lives in rcl), without building a Time object twice per sample
        clock = self.get_clock()
        with clock.handle:
            return clock.handle.get_now().nanoseconds

    # ------------------------------------------------------------ parameters
    def pid_p_max(self) -> float:
        return float(self.get_parameter('p_max').value)

    def _reachable(self, p_max: float):
        """Reachable rotation range (rad, vs rest) with [0, p_max] for this FREE, or None."""
        try:
            lo, hi = reachable_rotation(self.free_params, p_max)
        except (ValueError, RuntimeError) as exc:
            self.get_logger().warning(f'no reachable rotation range ({exc}): set-points are not clamped')
            return None
        self.get_logger().info(f'reachable rotation with p_max {p_max:.0f} Pa: [{lo:.3f}, {hi:.3f}] rad '
                               f'([{math.degrees(lo):.1f}, {math.degrees(hi):.1f}] deg); set-points are clamped to it')
        return lo, hi

    def _param_values(self, overrides=None):
        vals = {n: self.get_parameter(n).value for n in _GAIN_PARAMS}
        vals.update(overrides or {})
        return vals

    @staticmethod
    def _gains_from(v) -> PidGains:
        gains = PidGains(
            kp=float(v['kp']), ki=float(v['ki']), kd=float(v['kd']),
            output_min=0.0, output_max=float(v['p_max']),
            anti_windup=AntiWindup(v['anti_windup']), derivative_mode=DerivativeMode(v['derivative_mode']),
            derivative_filter_time_constant=float(v['derivative_filter_time_constant']),
            tracking_time_constant=float(v['tracking_time_constant']) or None,
            i_min=float(v['i_min']), i_max=float(v['i_max']),
            feedforward_gain=float(v['feedforward_gain']))
        gains.validate()
        return gains

    def _on_set_parameters(self, params):
        with self.loop.lock:
            return self._set_parameters(params)

    def _set_parameters(self, params):
        """Live: the gains and ``sensor_timeout``.  The start-up parameters are read_only, so
        the parameter service refuses them (a whole atomic batch with one of them) before this."""
        changed = {p.name: p.value for p in params if p.name in _GAIN_PARAMS}
        timeout = {p.name: p.value for p in params if p.name == 'sensor_timeout'}
        gains = None
        if changed:
            try:
                gains = self._gains_from(self._param_values(changed))
            except (ValueError, TypeError) as exc:
                return SetParametersResult(successful=False, reason=str(exc))
        if gains is not None:
            self.control_loop.set_gains(gains)
            if 'p_max' in changed:
                self.control_loop.set_rotation_limits(self._reachable(float(changed['p_max'])))
        if timeout:
            self.sensor_timeout = self.control_loop.sensor_timeout = float(timeout['sensor_timeout'])
        changed.update(timeout)
        if changed:
            self.get_logger().info('parameters applied: ' + ', '.join(f'{k}={v}' for k, v in changed.items()))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ commands
    def _late(self, what: str, info) -> bool:
        """True (refused, counted, logged at a bounded rate) when the command missed its deadline."""
        src = info.get('source_timestamp') if isinstance(info, dict) else None
        why = self.deadline.check(src, time.time_ns())
        if why:
            self.drops.drop(f'late {what}', f'{what} refused: {why}')
        return bool(why)

    def _on_setpoint(self, msg: Float64, info=None):
        if self._late('rotation_setpoint', info):
            return
        with self.loop.lock:
            if not self.control_loop.set_setpoint(self._clock_ns(), float(msg.data)):
                self.drops.drop('bad rotation_setpoint', lambda: f'rotation_setpoint {msg.data!r} ignored: not finite')

    def _on_trajectory(self, msg: JointTrajectory, info=None):
        if self._late('rotation_trajectory', info):
            return
        with self.loop.lock:
            why = self._add_trajectory(msg)
        if why:
            self.drops.drop('bad rotation_trajectory', f'rotation_trajectory rejected: {why}')

    def _check_link(self):
        """Every control period (loop thread, lock held): the link-loss policy, once per loss."""
        ev = self.link.check(time.monotonic())
        if ev is None:
            return
        log = self.get_logger()
        if ev == 'restored':
            log.info('operator heartbeat back' + (' (vented: ~/enable to resume)'
                                                  if self.link.policy == 'vent' else ''))
            return
        what = f'no operator heartbeat for {self.link.timeout:g} s (link lost)'
        if self.link.policy == 'vent':
            self.control_loop.fault(what)
            log.warning(f'{what} → policy vent: 0 Pa, FAULT until ~/enable')
        elif self.link.policy == 'safe':
            self.control_loop.set_setpoint(self._clock_ns(), self.safe_rotation)
            log.warning(f'{what} → policy safe: set-point {self.safe_rotation:g} rad')
        else:
            log.warning(f'{what} → policy hold: keeping the last set-point')

    def _add_trajectory(self, msg: JointTrajectory):
        """Queue the goal; returns why it was refused ('' when accepted)."""
        names = list(msg.joint_names)
        if names and contract.JOINT_ROTATION not in names:
            return f'for joints {names[:8]}, not {contract.JOINT_ROTATION!r}'
        if len(names) != len(set(names)):
            return f'duplicate joint names {names[:8]}'
        if not msg.points:
            return 'no points'
        if len(msg.points) > MAX_TRAJECTORY_POINTS:
            return f'{len(msg.points)} points (at most {MAX_TRAJECTORY_POINTS})'
        idx = names.index(contract.JOINT_ROTATION) if names else 0
        waypoints = []
        for k, pt in enumerate(msg.points):
            if len(pt.positions) <= idx or (names and len(pt.positions) != len(names)):
                return f'point {k} has {len(pt.positions)} positions for {max(len(names), 1)} joints'
            waypoints.append((pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9, float(pt.positions[idx])))
        refused = []
        self.control_loop.add_trajectory(stamp_to_ns(msg.header.stamp), waypoints, self._clock_ns(),
                                         on_reject=refused.append)
        return refused[0] if refused else ''

    def _on_enable(self, request, response):
        with self.loop.lock:
            return self._enable(request, response)

    def _enable(self, request, response):
        if request.data:
            response.message = self.control_loop.enable()
        else:
            self.control_loop.fault('disabled by request')
            # at once, not at the next cycle; no sample with it: pressure_cmd and state only
            self._publish(self.control_loop.safe_output(self._clock_ns(), measured=False))
            response.message = 'disabled: commanding 0 Pa'
        response.success = True
        return response

    # ------------------------------------------------------------ sensing
    def _on_pressure(self, raw: bytes):
        try:
            _sec, _nsec, p = decode_fluid_pressure(raw)
        except CdrError as exc:
            self.control_loop.drop_sample(f'malformed pressure message dropped: {exc}')
            return
        self.control_loop.pressure_feedback(self._clock_ns(), p)

    def _on_imu(self, raw: bytes):
        try:
            sec, nsec, q, gyro = decode_imu(raw)
        except CdrError as exc:
            self.control_loop.drop_sample('malformed IMU message dropped', str(exc))
            return
        t_ns = sec * 1_000_000_000 + nsec
        if self.control_loop.imu_sample(t_ns, q, gyro, self._clock_ns()) and self.trigger == 'sample':
            if self._p_sub is not None:
                HotLoop.take_all(self._p_sub, self._on_pressure)
            # one answer per sample in every mode; FAULT: 0 Pa stamped with the sample (a lockstep
            # simulator steps on, vented) and the measured rotation (ControlLoop.safe_output)
            self._publish(self.control_loop.cycle(t_ns))

    def _publish_diagnostics(self):
        cl = self.control_loop
        vals = {'mode': {MODE_WAITING: 'waiting', MODE_ACTIVE: 'active', MODE_FAULT: 'fault'}.get(cl.mode, cl.mode),
                'faults': cl.faults, 'bad_imu_samples': cl.bad_samples, 'refused_goals': cl.refused_goals,
                'pending_goals': len(cl.pending), 'dropped_inputs': self.drops.total + cl.bad_samples,
                'clamped_targets': cl.clamped_targets, 'plant_faults': cl.plant_faults,
                'zero_recaptured': cl.rezeros, 'estimate': self._estimate,
                'late_commands': self.deadline.late, 'future_commands': self.deadline.future,
                'operator_link': ('lost' if self.link.lost else 'ok' if self.link.last is not None else 'unheard')
                if self.link.timeout > 0.0 else 'off',
                'operator_link_losses': self.link.losses,
                'last_fault': cl.last_fault[:200]}
        if cl.rotation_limits is not None:
            vals['reachable_min_rad'], vals['reachable_max_rad'] = cl.rotation_limits
        vals.update(self.drops.as_dict())
        bad = vals['dropped_inputs'] + cl.refused_goals + cl.clamped_targets
        level = WARN if cl.mode == MODE_FAULT or bad else OK
        msg = f'FAULT ({cl.last_fault[:120]}): commanding 0 Pa until ~/enable' if cl.mode == MODE_FAULT else (
            f'{bad} bad inputs dropped or clamped' if bad else 'ok')
        self.status_pub.publish(level, msg, vals)

    def _sensor_check_period(self) -> float:
        """Twice per ``sensor_timeout`` (read at each check: it may be set live)."""
        return max(self.sensor_timeout / 2.0, 0.01)

    def _check_sensor(self):
        """At least twice per ``sensor_timeout``: in the loop thread (distributed; it holds
        the lock already, an RLock) or on an executor timer (composed)."""
        with self.loop.lock:
            # sample trigger: samples already queued for a late loop thread are taken first
            # (and answered), so a starved loop thread cannot look like a silent sensor
            if self._imu_sub is not None:
                HotLoop.take_all(self._imu_sub, self._on_imu)
            if self.control_loop.check_sensor(self._clock_ns()):
                self._publish(self.control_loop.safe_output(self._clock_ns(), measured=False))

    # ------------------------------------------------------------ control
    def _tick(self):
        """One control period (timer trigger): the samples received since the last tick, then
        control with the newest.  Taking them here, not via the executor, also means that a
        stall of this process cannot look like a silent sensor."""
        if self._p_sub is not None:
            HotLoop.take_all(self._p_sub, self._on_pressure)
        if self._imu_sub is not None:
            HotLoop.take_all(self._imu_sub, self._on_imu)
        self._publish(self.control_loop.tick(self._clock_ns()))

    def _publish(self, out: ControlOutput):
        if self.link.timeout > 0.0:
            self._check_link()
        if out is None:
            return
        sec, nsec = divmod(out.t_ns, 1_000_000_000)
        self.pub_cmd.publish(encode_fluid_pressure(sec, nsec, b'', out.pressure))
        if out.measured:   # every sample / tick in every mode, FAULT too (the state while vented)
            self.pub_rot.publish(self._enc_joint.encode(sec, nsec, (out.phi,), (out.phi_dot,)))
            self.pub_ref.publish(self._enc_joint.encode(sec, nsec, (out.phi_d,), (out.phi_d_dot,)))
        self.pub_state.publish(self._enc_state.encode(sec, nsec, out.state))


ESTIMATE_IMU = 'IMU heading'            # the IMU's fused orientation about the FREE axis (drifts)
ESTIMATE_FUSED = 'camera+IMU fusion'    # imu/fused: the IMU corrected by the camera


def main(args=None):
    return run_node(ControllerNode, 'controller', args)


if __name__ == '__main__':
    sys.exit(main())
