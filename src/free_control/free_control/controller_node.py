"""Controller node: PID / cubic-trajectory control of FREE rotation (thesis ch. 3).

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

Safety: sensor silent longer than ``sensor_timeout`` → command 0 Pa, state FAULT, logged;
control resumes only after an explicit ``~/enable`` (std_srvs/SetBool true).
"""
import math
import sys

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64
from std_srvs.srv import SetBool
from trajectory_msgs.msg import JointTrajectory

from free_common import contract
from free_common.cdr import CdrError, JointStateEncoder, decode_imu, encode_fluid_pressure
from free_common.hot_loop import HotLoop
from free_common.msgs import stamp_to_ns
from free_common.node_main import run_node
from free_common.params import declare
from free_common.units import PSI
from free_control.pid import AntiWindup, DerivativeMode, PidController, PidGains
from free_control.rotation import RotationEstimator, plant_sign
from free_control.trajectory import ReferenceGenerator
from free_sim.model import load_parameter_set, pressure_for_rotation

STATE_NAMES = ['error', 'error_rate', 'p_term', 'i_term', 'd_term', 'feedforward',
               'output_unclamped', 'output', 'saturated', 'mode']
MODE_WAITING, MODE_ACTIVE, MODE_FAULT = 0.0, 1.0, 2.0

_GAIN_PARAMS = ('kp', 'ki', 'kd', 'p_max', 'anti_windup', 'derivative_mode',
                'derivative_filter_time_constant', 'tracking_time_constant', 'i_min', 'i_max',
                'feedforward_gain')


class ControllerNode(Node):

    def __init__(self, **kwargs):
        super().__init__('controller', **kwargs)
        d = declare
        d(self, 'kp', 10342.0, 'proportional gain K_p, Pa/rad', lo=0.0, hi=1e8)
        d(self, 'ki', 94803.0, 'integral gain K_i, Pa/(rad s)', lo=0.0, hi=1e9)
        d(self, 'kd', 0.0, 'derivative gain K_d, Pa s/rad', lo=0.0, hi=1e7)
        d(self, 'p_max', 10.0 * PSI, 'output clamp (the driver clamps too), Pa', lo=0.0, hi=145.0 * PSI)
        d(self, 'anti_windup', 'conditional', 'anti-windup mode', choices=[m.value for m in AntiWindup])
        d(self, 'derivative_mode', 'measurement', 'derivative on measurement or error',
          choices=[m.value for m in DerivativeMode])
        d(self, 'derivative_filter_time_constant', 0.0, 'low-pass on the derivative, s', lo=0.0, hi=10.0)
        d(self, 'tracking_time_constant', 0.0, 'back-calculation tracking time constant (0: auto), s',
          lo=0.0, hi=100.0)
        d(self, 'i_min', 0.0, 'integral-term clamp low (integral_clamp mode), Pa', lo=-1e7, hi=1e7)
        d(self, 'i_max', 10.0 * PSI, 'integral-term clamp high (integral_clamp mode), Pa', lo=-1e7, hi=1e7)
        d(self, 'feedforward_gain', 0.0, 'scale of the static model feed-forward (0: off, 1: full)',
          lo=0.0, hi=2.0)
        self.params_set = d(self, 'params_set', 'thesis_sec6_2_40deg',
                            'FREE parameter set (feed-forward, auto direction)')
        self.params_file = d(self, 'params_file', '', 'YAML with parameter sets (empty: package default)')
        handedness = d(self, 'winding_handedness', 'auto',
                       "fiber winding handedness: 'left' (Γ<0, turns positive under pressure), 'right', "
                       "or 'auto' (from the parameter set's signed Γ)", choices=['auto', 'left', 'right'])
        self.trigger = d(self, 'trigger', 'timer', 'timer (rig, realtime) or sample (lockstep)',
                         choices=['timer', 'sample'])
        self.rate = d(self, 'rate', 500.0, 'control rate in timer mode, Hz', lo=1.0, hi=10000.0)
        self.sensor_timeout = d(self, 'sensor_timeout', 0.1, 'IMU silence that trips a fault, s', lo=0.001, hi=60.0)
        axis = d(self, 'rotation_axis', [0.0, 0.0, 1.0], 'FREE axis in the IMU frame')

        self.free_params = load_parameter_set(self.params_set, self.params_file or None)
        # σ = dφ/dP sign; an explicit handedness that contradicts the model is an error.
        self.sigma = float(plant_sign(None if handedness == 'auto' else handedness,
                                      self.free_params.winding_angle))
        self.pid = PidController(self._gains_from(self._param_values()))
        self.reference = ReferenceGenerator()
        self.estimator = RotationEstimator(axis=tuple(axis))
        self.pending = []          # [(start_ns, JointTrajectory)] sorted by start
        self.mode = MODE_WAITING
        self.last_sample_ns = None  # stamp of the latest IMU sample
        self.last_sample_rx = None  # node-clock time it arrived
        self.phi = 0.0
        self.phi_dot = 0.0
        self.last_update_ns = None
        self.faults = 0
        self.bad_samples = 0
        self._silence_seen = False  # the previous sensor check already saw a silence

        q = contract.BENCH_QOS
        self.pub_cmd = self.create_publisher(FluidPressure, contract.PRESSURE_CMD, q)
        self.pub_rot = self.create_publisher(JointState, contract.ROTATION, q)
        self.pub_ref = self.create_publisher(JointState, contract.REFERENCE, q)
        self.pub_state = self.create_publisher(JointState, contract.CONTROLLER_STATE, q)
        # hot path: raw CDR (free_common.cdr) — rclpy's Imu deserialisation alone costs ~90 µs —
        # taken by the control loop's own thread (free_common.hot_loop), not by the executor
        prio = declare(self, 'loop_priority', 0, 'SCHED_FIFO priority of the loop thread '
                       '(1-99; needs root or CAP_SYS_NICE), 0: normal scheduling', lo=0, hi=99)
        self.loop = HotLoop(self, 'control_loop', priority=prio)
        self._stamp_is_clock = self.trigger == 'sample' and bool(self.get_parameter('use_sim_time').value)
        self._imu_sub = self.loop.subscription(Imu, contract.IMU, q)
        self._enc_joint = JointStateEncoder(b'', [contract.JOINT_ROTATION])
        self._enc_state = JointStateEncoder(b'', STATE_NAMES)
        self.create_subscription(Float64, contract.ROTATION_SETPOINT, self._on_setpoint, q)
        self.create_subscription(JointTrajectory, contract.ROTATION_TRAJECTORY, self._on_trajectory,
                                 contract.SCHEDULE_QOS)
        self.create_service(SetBool, '~/enable', self._on_enable)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        if self.trigger == 'timer':
            if self.get_parameter('use_sim_time').value:   # sim-time ticks: an rclpy timer
                self.create_timer(1.0 / self.rate, self._tick)
            else:                                          # wall clock: one thread wake-up per tick
                self.loop.start_periodic(1.0 / self.rate, self._tick)
        else:
            self.loop.start_on_messages(self._imu_sub, self._on_imu)
            self.create_timer(max(self.sensor_timeout / 2.0, 0.01), self._check_sensor)
        self.get_logger().info(
            f'controller: {self.trigger} trigger, Kp={self.pid.gains.kp:g} Ki={self.pid.gains.ki:g} '
            f'Kd={self.pid.gains.kd:g}, p_max={self.pid.gains.output_max:.0f} Pa, σ={self.sigma:+.0f}')

    # ------------------------------------------------------------ parameters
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
        changed = {p.name: p.value for p in params if p.name in _GAIN_PARAMS}
        if not changed:
            names = {p.name for p in params}
            if names & {'params_set', 'params_file', 'winding_handedness', 'trigger', 'rate', 'rotation_axis',
                         'loop_priority'}:
                return SetParametersResult(successful=False, reason='read-only after start; restart the node')
            return SetParametersResult(successful=True)
        try:
            gains = self._gains_from(self._param_values(changed))
        except (ValueError, TypeError) as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.pid.set_gains(gains)
        self.get_logger().info('gains updated: ' + ', '.join(f'{k}={v}' for k, v in changed.items()))
        return SetParametersResult(successful=True)

    # ------------------------------------------------------------ commands
    def _now_ns(self) -> int:
        if self.trigger == 'sample' and self.last_sample_ns is not None:
            return self.last_sample_ns
        return self.get_clock().now().nanoseconds

    def _on_setpoint(self, msg: Float64):
        if not math.isfinite(msg.data):
            self.get_logger().warn('non-finite rotation_setpoint ignored')
            return
        with self.loop.lock:
            self.reference.set_setpoint(self._now_ns() * 1e-9, float(msg.data))

    def _on_trajectory(self, msg: JointTrajectory):
        with self.loop.lock:
            self._add_trajectory(msg)

    def _add_trajectory(self, msg: JointTrajectory):
        if msg.joint_names and contract.JOINT_ROTATION not in msg.joint_names:
            self.get_logger().warn(f'rotation_trajectory for joints {list(msg.joint_names)} ignored')
            return
        start = stamp_to_ns(msg.header.stamp)
        self.pending.append((start, msg))
        self.pending.sort(key=lambda x: x[0])
        self._activate_due(self._now_ns())

    def _activate_due(self, now_ns: int):
        while self.pending and self.pending[0][0] <= now_ns:
            start, msg = self.pending.pop(0)
            t0 = max(start, 0) * 1e-9 if start > 0 else now_ns * 1e-9
            idx = list(msg.joint_names).index(contract.JOINT_ROTATION) if msg.joint_names else 0
            waypoints = []
            for pt in msg.points:
                tfs = pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9
                waypoints.append((tfs, float(pt.positions[idx])))
            try:
                if len(waypoints) == 1 and waypoints[0][0] == 0.0:
                    self.reference.set_setpoint(t0, waypoints[0][1])
                else:
                    self.reference.set_trajectory(t0, waypoints)
            except ValueError as exc:
                self.get_logger().error(f'rotation_trajectory rejected: {exc}')

    def _on_enable(self, request, response):
        with self.loop.lock:
            return self._enable(request, response)

    def _enable(self, request, response):
        if request.data:
            if self.mode == MODE_FAULT:
                self.pid.reset()
                self.mode = MODE_WAITING if self.last_sample_ns is None else MODE_ACTIVE
                self.get_logger().info('re-enabled by request')
            response.success = True
            response.message = 'enabled'
        else:
            self._fault('disabled by request')
            response.success = True
            response.message = 'disabled: commanding 0 Pa'
        return response

    # ------------------------------------------------------------ sensing
    def _on_imu(self, raw: bytes):
        try:
            sec, nsec, q, gyro = decode_imu(raw)
        except CdrError as exc:
            self.bad_samples += 1
            self.get_logger().warn(f'malformed IMU message dropped ({self.bad_samples}): {exc}',
                                   throttle_duration_sec=1.0)
            return
        t_ns = sec * 1_000_000_000 + nsec
        if not all(math.isfinite(v) for v in q + gyro) or math.fsum(v * v for v in q) < 1e-6:
            self.bad_samples += 1
            self.get_logger().warn(f'bad IMU sample dropped ({self.bad_samples})', throttle_duration_sec=1.0)
            return
        try:  # the estimator zeroes itself on its first sample (activation)
            phi, phi_dot = self.estimator.update(t_ns * 1e-9, q, gyro)
        except ValueError as exc:
            self.bad_samples += 1
            self.get_logger().warn(f'IMU sample dropped ({self.bad_samples}): {exc}', throttle_duration_sec=1.0)
            return
        self.phi, self.phi_dot = phi, phi_dot
        self.last_sample_ns = t_ns
        now_ns = self.get_clock().now().nanoseconds
        # lockstep: the sample stamp *is* sim time, and this (loop) thread may see the /clock
        # the executor thread processes a little behind the samples
        self.last_sample_rx = max(now_ns, t_ns) if self._stamp_is_clock else now_ns
        if self.mode == MODE_WAITING:
            self.mode = MODE_ACTIVE
            self.get_logger().info('first IMU sample: rotation zero captured, control active')
        if self.trigger == 'sample':
            self._control(t_ns)

    def _sensor_silent(self) -> bool:
        """IMU silent for more than ``sensor_timeout``, seen on two consecutive checks.

        When this process itself was not scheduled for a while (a loaded machine), the
        executor runs the overdue timer *before* the IMU samples that queued up meanwhile,
        so the first check sees a silence that is really our own stall.  Those samples are
        taken right after that callback: silence at the next check too is the sensor's.
        Call once per check (timer tick)."""
        if self.last_sample_rx is None:
            return False
        silent = (self.get_clock().now().nanoseconds - self.last_sample_rx) * 1e-9 > self.sensor_timeout
        confirmed = silent and self._silence_seen
        self._silence_seen = silent
        return confirmed

    def _silence_report(self) -> str:
        age = (self.get_clock().now().nanoseconds - (self.last_sample_rx or 0)) * 1e-9
        return (f'IMU silent for more than {self.sensor_timeout:g} s (last sample {age:.3f} s ago, '
                f'{self.bad_samples} bad samples so far)')

    def _fault(self, why: str):
        if self.mode != MODE_FAULT:
            self.faults += 1
            self.get_logger().error(f'{why}: commanding 0 Pa until ~/enable')
        self.mode = MODE_FAULT
        self.pid.reset()
        self.last_update_ns = None   # no PID step over the fault's length after ~/enable
        self._publish_safe()

    def _publish_safe(self):
        """0 Pa and a controller/state with mode FAULT, so the fault is visible every cycle."""
        sec, nsec = divmod(self.get_clock().now().nanoseconds, 1_000_000_000)
        self.pub_cmd.publish(encode_fluid_pressure(sec, nsec, b'', 0.0))
        self.pub_state.publish(self._enc_state.encode(sec, nsec, (0.0,) * 9 + (self.mode,)))

    def _check_sensor(self):
        with self.loop.lock:
            self._check_sensor_locked()

    def _check_sensor_locked(self):
        if self.mode == MODE_ACTIVE and self._sensor_silent():
            self._fault(self._silence_report())

    # ------------------------------------------------------------ control
    def _tick(self):
        """One control period (timer trigger): the samples received since the last tick, then
        control with the newest.  Taking them here, not via the executor, also means that a
        stall of this process cannot look like a silent sensor."""
        HotLoop.take_all(self._imu_sub, self._on_imu)
        self._on_timer()

    def _on_timer(self):
        if self.mode == MODE_ACTIVE and self._sensor_silent():
            self._fault(self._silence_report())
        if self.mode == MODE_FAULT:
            self._publish_safe()
            return
        if self.mode != MODE_ACTIVE:
            return
        self._control(self.get_clock().now().nanoseconds)

    def _control(self, t_ns: int):
        if self.mode != MODE_ACTIVE:
            return
        self._activate_due(t_ns)
        t = t_ns * 1e-9
        phi_d, phi_d_dot, _ = self.reference.sample(t)
        dt = (t_ns - self.last_update_ns) * 1e-9 if self.last_update_ns is not None else 0.0
        self.last_update_ns = t_ns
        sec, nsec = divmod(t_ns, 1_000_000_000)
        ff = 0.0
        g = self.pid.gains
        if g.feedforward_gain > 0.0:
            ff = pressure_for_rotation(self.free_params, phi_d)
        s = self.sigma
        if dt > 0.0:
            out = self.pid.update(s * phi_d, s * self.phi, dt, setpoint_rate=s * phi_d_dot,
                                  measurement_rate=s * self.phi_dot, feedforward=ff)
        else:  # first cycle: no dt yet, command from feed-forward only
            out = min(max(ff * g.feedforward_gain, g.output_min), g.output_max)
        self.pub_cmd.publish(encode_fluid_pressure(sec, nsec, b'', out))
        self.pub_rot.publish(self._enc_joint.encode(sec, nsec, (self.phi,), (self.phi_dot,)))
        self.pub_ref.publish(self._enc_joint.encode(sec, nsec, (phi_d,), (phi_d_dot,)))
        st = self.pid.state
        self.pub_state.publish(self._enc_state.encode(sec, nsec, (
            st.error, st.error_rate, st.p_term, st.i_term, st.d_term, st.feedforward,
            st.output_unclamped, st.output, float(st.saturated), self.mode)))


    def on_exit(self):
        """Process exit (free_common.node_main): stop the loop before the publishers are flushed."""
        self.loop.stop()

    def destroy_node(self):
        self.loop.stop()
        super().destroy_node()


def main(args=None):
    return run_node(ControllerNode, 'controller', args)


if __name__ == '__main__':
    sys.exit(main())
