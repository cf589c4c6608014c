"""Simulator node: a drop-in for the rig (regulator driver + FREE + IMU) on one channel.

Subscribes ``pressure_cmd`` and publishes exactly what the rig's drivers publish
(``pressure``, ``imu/data``) plus the ground truth ``sim/state`` and ``extension``.

Clock modes
-----------
``realtime``
    Wall-clock timer at ``step_rate``; commands are applied as they arrive (zero-order
    hold), a command watchdog vents like the real regulator driver.
``lockstep``
    The simulator owns ``/clock``.  For sample k it publishes ``/clock`` = t_k and the
    sensor messages stamped t_k, then waits for the ``pressure_cmd`` stamped t_k (the
    controller echoes the sample stamp) before integrating one control period.  Nothing
    depends on wall time, so two runs give identical data and a loaded machine only
    slows the run down.  With ``start_paused`` the first sample is published when
    ``sim/run`` (std_msgs/Bool, latched) becomes true; ``duration`` stops the run.

The stepping itself (wait for the command t_k, step regulator and model, produce the
sensor outputs, /clock decimation, run/pause, duration) is :class:`free_sim.lockstep.Stepper`
(pure Python); this node decodes commands, calls it and encodes its samples.
"""
import dataclasses
import math
import sys

from rcl_interfaces.msg import SetParametersResult
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Bool

from free_common import contract
from free_common.cdr import (
    CdrError,
    JointStateEncoder,
    decode_fluid_pressure,
    encode_clock,
    encode_fluid_pressure,
    encode_imu,
)
from free_common.diagnostics import OK, WARN, StatusPublisher
from free_common.hot_loop import HotLoop
from free_common.hot_loop_node import HotLoopNode
from free_common.node_main import run_node
from free_common.params import declare_table
from free_sim.imu_model import ImuModel, ImuNoise
from free_sim.lockstep import SensorSample, Stepper
from free_sim.model import FreeModel, load_parameter_set
from free_sim.node_params import IMU_OVERRIDES, REGULATOR_OVERRIDES, SIMULATOR_OWN
from free_sim.regulator import RegulatorModel

DIAGNOSTICS_PERIOD = 1.0   # s, /diagnostics: rejected / malformed / stale commands, watchdog trips


class SimulatorNode(HotLoopNode):
    # False: no pressure_cmd subscription nor loop thread; whoever hosts the node calls
    # _on_command itself (free_bringup.graph.lockstep_composed)
    HOT_LOOP = True

    def __init__(self, **kwargs):
        super().__init__('simulator', **kwargs)
        # free_sim.node_params (the front end checks --set against the same table);
        # read_only: fixed at start-up (the parameter service refuses later sets with a reason);
        # the others are applied live by _on_set_parameters
        v = declare_table(self, SIMULATOR_OWN)
        for name in ('params_set', 'params_file', 'clock_mode', 'step_rate', 'imu_rate', 'imu_profile',
                     'imu_seed', 'imu_frame_id', 'regulator_profile', 'p_max', 'command_timeout',
                     'start_paused', 'duration', 'clock_period', 'lockstep_warn_after'):
            setattr(self, name, v[name])
        # overrides of the stand-ins' profiles (negative: keep the profile's value)
        reg_over = {field: v[name] for name, field in REGULATOR_OVERRIDES.items() if v[name] >= 0.0}
        # the FREE's parameter file may carry its regulator's identified lag (below the node's own)
        from free_sim.params_file import regulator_settings
        reg_over = {**regulator_settings(self.params_set, self.params_file or None), **reg_over}
        self.regulator_settings = dict(reg_over)
        imu_over = {field: v[name] for name, field in IMU_OVERRIDES.items() if v[name] >= 0.0}

        self.free_params = load_parameter_set(self.params_set, self.params_file or None)
        self.model = FreeModel(self.free_params)
        self.regulator = RegulatorModel.from_profile(self.regulator_profile, **reg_over)
        self.imu = ImuModel(dataclasses.replace(ImuNoise.profile(self.imu_profile), **imu_over), seed=self.imu_seed)

        q = contract.BENCH_QOS
        self.pub_pressure = self.create_publisher(FluidPressure, contract.PRESSURE, q)
        self.pub_imu = self.create_publisher(Imu, contract.IMU, q)
        self.pub_state = self.create_publisher(JointState, contract.SIM_STATE, q)
        self.pub_ext = self.create_publisher(JointState, contract.EXTENSION, q)
        # hot path: raw CDR in and out (free_common.cdr; rclpy message objects cost 40-90 µs each),
        # run by the loop's own thread (free_common.hot_loop), not by the executor
        self.declare_hot_loop('sim_loop')
        # (a composed lockstep process hands the commands over in-process: no subscription)
        self._cmd_sub = self.loop.subscription(FluidPressure, contract.PRESSURE_CMD, q) if self.HOT_LOOP else None
        self._frame = self.imu_frame_id.encode()
        self._enc_state = JointStateEncoder(b'', [contract.JOINT_EXTENSION, contract.JOINT_ROTATION])
        self._enc_ext = JointStateEncoder(b'', [contract.JOINT_EXTENSION])

        self.dt_ns = int(round(1e9 / self.step_rate))
        self.dt = self.dt_ns * 1e-9
        clock_every = 1
        if self.clock_mode == 'lockstep' and self.clock_period > 0:
            clock_every = max(1, int(round(self.clock_period / self.dt)))
        self.stepper = Stepper(self.model, self.regulator, self.imu, self.dt_ns, self.p_max,
                               clock_every=clock_every, duration_ns=int(round(self.duration * 1e9)),
                               running=not self.start_paused, log=self._log)
        self.watchdog_trips = 0
        self._final_clock_sent = False

        if self.clock_mode == 'lockstep':
            self.pub_clock = self.create_publisher(
                Clock, '/clock', contract.CLOCK_QOS)
            self.wait_started = None
            self.create_timer(0.5, self._lockstep_watch)  # wall-clock (this node never uses sim time)
            if self.HOT_LOOP:
                self.loop.start_on_messages(self._cmd_sub, self._on_command)
        else:
            self.last_command_time = None
            self.rt_origin_ns = None    # wall time of step 0: the physics follows the wall clock
            self.catch_ups = 0
            self.imu_every = max(1, int(round(self.step_rate / self.imu_rate)))
            self.loop.start_periodic(self.dt, self._realtime_loop_tick)
        self.create_subscription(
            Bool, 'sim/run', self._on_run, contract.COMMAND_LATCHED_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.status_pub = StatusPublisher(self, 'simulator')
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self.get_logger().info(
            f'simulator: {self.clock_mode}, {self.step_rate:g} Hz, params {self.params_set!r}, '
            f'Γ={math.degrees(self.free_params.winding_angle):.1f}°, IMU {self.imu_profile!r}, '
            f'regulator {self.regulator_profile!r}'
            + (f' {self.regulator_settings}' if self.regulator_settings else '')
            + (' (paused until sim/run)' if not self.running else ''))
        if self.clock_mode == 'lockstep':
            if self.running:
                self._publish_sample(self.stepper.sample())
            else:  # give sim-time nodes a defined time while paused
                self.pub_clock.publish(encode_clock(0, 0))

    # ---------------------------------------------------------------- the stepper's state
    k = property(lambda self: self.stepper.k)
    command = property(lambda self: self.stepper.command_pa)
    running = property(lambda self: self.stepper.running)
    finished = property(lambda self: self.stepper.finished)
    waiting_for = property(lambda self: self.stepper.waiting_for)
    rejected_commands = property(lambda self: self.stepper.rejected_commands)
    stale_commands = property(lambda self: self.stepper.stale_commands)
    model_faults = property(lambda self: self.stepper.model_faults)

    # ---------------------------------------------------------------- parameters
    LIVE_PARAMS = ('p_max', 'command_timeout', 'lockstep_warn_after')

    def _on_set_parameters(self, params):
        """Apply the live parameters (:data:`LIVE_PARAMS`); every other one is read-only
        (refused by the parameter service before this is called)."""
        vals = {p.name: p.value for p in params if p.name in self.LIVE_PARAMS}
        if vals:
            with self.loop.lock:
                if 'p_max' in vals:
                    self.p_max = self.stepper.p_max = float(vals['p_max'])
                    self.stepper.command_pa = min(self.stepper.command_pa, self.p_max)
                if 'command_timeout' in vals:
                    self.command_timeout = float(vals['command_timeout'])
                if 'lockstep_warn_after' in vals:
                    self.lockstep_warn_after = float(vals['lockstep_warn_after'])
            self.get_logger().info('parameters applied: ' + ', '.join(f'{k}={v:g}' for k, v in vals.items()))
        return SetParametersResult(successful=True)

    # ---------------------------------------------------------------- common
    def _on_run(self, msg: Bool):
        with self.loop.lock:
            self._set_running(msg)

    def _set_running(self, msg: Bool):
        if self.clock_mode == 'lockstep':
            first = self.stepper.set_running(bool(msg.data))
            if first is not None:
                self._publish_sample(first)
        elif msg.data and not self.stepper.running:
            self.stepper.running = True
            self.get_logger().info('sim/run: starting')
        elif not msg.data:
            self.stepper.running = False

    def _publish_sample(self, x: SensorSample):
        sec, nsec = divmod(x.t_ns, 1_000_000_000)
        if x.clock:
            self.pub_clock.publish(encode_clock(sec, nsec))
        self._publish_sensors(sec, nsec, x)
        self.wait_started = self.get_clock().now()

    def _publish_sensors(self, sec: int, nsec: int, x: SensorSample):
        if x.imu is not None:  # first: in lockstep the controller's reply (the critical path) starts from it
            m = x.imu
            w, qx, qy, qz = m.orientation
            self.pub_imu.publish(encode_imu(
                sec, nsec, self._frame, (qx, qy, qz, w), m.orientation_covariance, m.angular_velocity,
                m.angular_velocity_covariance, m.linear_acceleration, m.linear_acceleration_covariance))
        self.pub_pressure.publish(encode_fluid_pressure(sec, nsec, b'regulator', x.pressure))
        # effort carries radius r (m) and fiber angle γ (rad) of Eqs. (2.1)/(2.2)
        self.pub_state.publish(self._enc_state.encode(
            sec, nsec, (x.s, x.phi), (x.s_dot, x.phi_dot), (x.radius, x.fiber_angle)))
        self.pub_ext.publish(self._enc_ext.encode(sec, nsec, (x.s,), (x.s_dot,)))

    # ---------------------------------------------------------------- lockstep
    def _on_command(self, raw: bytes):
        try:
            sec, nsec, p = decode_fluid_pressure(raw)
        except CdrError as exc:
            self.stepper.rejected_commands += 1          # rejected_commands: non-finite + malformed
            self.drops.drop('malformed pressure_cmd', f'malformed pressure_cmd dropped: {exc}')
            return
        if self.clock_mode != 'lockstep':
            if self.stepper.accept(p):
                self.last_command_time = self.get_clock().now()
            return
        nxt = self.stepper.command(sec * 1_000_000_000 + nsec, p)
        if nxt is not None:
            self._publish_sample(nxt)
        elif self.stepper.finished and self.stepper.waiting_for is None and not self._final_clock_sent:
            # final /clock = end time, so sim-time listeners see the end
            self._final_clock_sent = True
            self.pub_clock.publish(encode_clock(*divmod(self.stepper.t_ns, 1_000_000_000)))

    def _publish_diagnostics(self):
        st = self.stepper
        vals = {'step': st.k, 'command_pa': st.command_pa, 'rejected_commands': st.rejected_commands,
                'stale_commands': st.stale_commands, 'model_faults': st.model_faults,
                'watchdog_trips': self.watchdog_trips, 'malformed_commands': self.drops.total}
        bad = st.rejected_commands + st.model_faults
        msg = (f'FREE model left its domain {st.model_faults} times (vented, restarted from rest)'
               if st.model_faults else f'{bad} bad commands dropped' if bad else 'ok')
        self.status_pub.publish(WARN if bad else OK, msg, vals)

    def _lockstep_watch(self):
        with self.loop.lock:
            waiting_for, wait_started = self.stepper.waiting_for, self.wait_started
        if waiting_for is None or wait_started is None:
            return
        late = (self.get_clock().now() - wait_started).nanoseconds * 1e-9
        if late > self.lockstep_warn_after:
            self.get_logger().warn(
                f'lockstep: no pressure_cmd for t={waiting_for * 1e-9:.3f} s after {late:.1f} s wall '
                '(is the controller running in trigger:=sample mode?)', throttle_duration_sec=5.0)

    # ---------------------------------------------------------------- realtime
    MAX_CATCH_UP = 50   # periods integrated at most in one late tick (beyond: time is dropped)

    def _realtime_loop_tick(self):
        HotLoop.take_all(self._cmd_sub, self._on_command)   # commands since the last tick (ZOH)
        self._realtime_tick()

    def _realtime_tick(self):
        if not self.stepper.running or self.stepper.done():
            self.rt_origin_ns = None
            return
        now = self.get_clock().now()
        if self.command_timeout > 0 and self.last_command_time is not None and self.stepper.command_pa > 0.0:
            if (now - self.last_command_time).nanoseconds * 1e-9 > self.command_timeout:
                self.stepper.command_pa = 0.0
                self.watchdog_trips += 1
                self.get_logger().warn('command watchdog: no pressure_cmd, venting to 0 Pa')
        # the physics follows the wall clock: a late tick (loaded machine) integrates the
        # periods it missed instead of slowing the simulated FREE down
        now_ns = now.nanoseconds
        if self.rt_origin_ns is None:
            self.rt_origin_ns = now_ns - self.k * self.dt_ns - self.dt_ns // 2   # ±T/2 of jitter: 1 step
        steps = (now_ns - self.rt_origin_ns) // self.dt_ns - self.k + 1
        if steps > self.MAX_CATCH_UP:
            self.get_logger().warn(f'realtime: {steps} periods late, dropping {steps - 1} of them',
                                   throttle_duration_sec=5.0)
            self.rt_origin_ns += (steps - 1) * self.dt_ns
            steps = 1
        k_before = self.k
        for _ in range(max(1, steps)):
            self.stepper.advance()
        if steps > 1:
            self.catch_ups += 1
        sec, nsec = divmod(now_ns, 1_000_000_000)
        imu = self.k // self.imu_every != k_before // self.imu_every
        self._publish_sensors(sec, nsec, self.stepper.measure(imu=imu, imu_dt=self.dt * self.imu_every))


def main(args=None):
    return run_node(SimulatorNode, 'simulator', args)


if __name__ == '__main__':
    sys.exit(main())
