"""Open-loop pressure commander: publishes ``pressure_cmd`` from a timed pressure program.

Takes the controller's place in open-loop experiments (the static sweep of thesis
Sec. 6.1, Figs. 6.1-6.5): no feedback, the FREE just gets the scheduled levels.
Programs arrive latched on ``pressure_schedule`` (trajectory_msgs/JointTrajectory, joint
``pressure``, ``header.stamp`` = start, points held as a staircase — see
:mod:`free_control.pressure_program`).

Triggers (as the controller's):

``sample`` (lockstep)
    One command per ``imu/data`` sample, stamped with the sample's stamp, so the lockstep
    simulator — which waits for the ``pressure_cmd`` stamped t_k — advances.  Only the
    stamp is read (raw CDR); the level is the program's value at that stamp.
``timer`` (realtime, rig)
    A command every 1/``rate`` s on the node clock; it also feeds the regulator driver's
    command watchdog.

Commands are clamped to [0, ``p_max``] (the regulator driver clamps too); before any
program, and when a malformed program is rejected (logged, counted), the output is
whatever was commanded before — 0 Pa at start.
"""
import sys

from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu
from trajectory_msgs.msg import JointTrajectory

from free_common import contract
from free_common.cdr import CdrError, decode_stamp, encode_fluid_pressure
from free_common.msgs import stamp_to_ns
from free_common.node_main import run_node
from free_common.params import declare_table
from free_control.node_params import PRESSURE_SCHEDULE
from free_control.pressure_program import PSI, PressureScheduler

SCHEDULE_QOS = contract.SCHEDULE_QOS


class PressureScheduleNode(Node):

    def __init__(self, **kwargs):
        super().__init__('pressure_schedule', **kwargs)
        v = declare_table(self, PRESSURE_SCHEDULE)   # free_control.node_params (all read-only)
        self.trigger, self.rate, p_max = v['trigger'], v['rate'], v['p_max']
        self.scheduler = PressureScheduler(p_max=p_max)
        self.rejected_programs = 0
        self.bad_samples = 0
        q = contract.BENCH_QOS
        self.pub_cmd = self.create_publisher(FluidPressure, contract.PRESSURE_CMD, q)
        self.create_subscription(JointTrajectory, contract.PRESSURE_SCHEDULE, self._on_schedule, SCHEDULE_QOS)
        if self.trigger == 'sample':
            self.create_subscription(Imu, contract.IMU, self._on_imu, q, raw=True)
        else:
            self.create_timer(1.0 / self.rate, self._on_timer)
        self.get_logger().info(f'pressure_schedule: {self.trigger} trigger'
                               + (f' at {self.rate:g} Hz' if self.trigger == 'timer' else '')
                               + f', p_max={p_max:.0f} Pa; waiting for {contract.PRESSURE_SCHEDULE}')

    def _on_schedule(self, msg: JointTrajectory):
        names = list(msg.joint_names)
        try:
            if names and contract.JOINT_PRESSURE not in names:
                raise ValueError(f'joints {names} do not include {contract.JOINT_PRESSURE!r}')
            idx = names.index(contract.JOINT_PRESSURE) if names else 0
            points = []
            for k, pt in enumerate(msg.points):
                if len(pt.positions) <= idx:
                    raise ValueError(f'point {k} has no position for joint {idx}')
                points.append((pt.time_from_start.sec + pt.time_from_start.nanosec * 1e-9,
                               float(pt.positions[idx])))
            prog = self.scheduler.add(stamp_to_ns(msg.header.stamp), points)
        except ValueError as exc:
            self.rejected_programs += 1
            self.get_logger().error(f'pressure_schedule rejected ({self.rejected_programs} so far): {exc}')
            return
        top = max(prog.pressures)
        self.get_logger().info(
            f'pressure program: {len(prog.pressures)} levels from t={prog.start_ns * 1e-9:.3f} s '
            f'for {prog.times_ns[-1] * 1e-9:g} s, max {top:.0f} Pa ({top / PSI:.2f} psi)')
        if prog.clamped:
            self.get_logger().warn(f'{prog.clamped} level(s) outside [0, p_max] clamped')

    def _publish(self, t_ns: int):
        sec, nsec = divmod(t_ns, 1_000_000_000)
        self.pub_cmd.publish(encode_fluid_pressure(sec, nsec, b'', self.scheduler.value(t_ns)))

    def _on_imu(self, raw: bytes):
        try:
            sec, nsec = decode_stamp(raw)
        except CdrError as exc:
            self.bad_samples += 1
            self.get_logger().warn(f'malformed IMU message dropped ({self.bad_samples}): {exc}',
                                   throttle_duration_sec=1.0)
            return
        self._publish(sec * 1_000_000_000 + nsec)

    def _on_timer(self):
        self._publish(self.get_clock().now().nanoseconds)


def main(args=None):
    return run_node(PressureScheduleNode, 'pressure_schedule', args)


if __name__ == '__main__':
    sys.exit(main())
