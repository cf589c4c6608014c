"""``module_commander``: open-loop commander of a four-FREE module (replaces the LabVIEW
module VI of thesis Sec. 5.3).

Commands (relative names; the module graph runs it in namespace ``/module``):

* ``motion`` (std_msgs/String): one of the 15 motions of Sec. 4.8 — ``case1_1234``,
  ``case2_13``, ``case2_24``, ``case3_1`` … ``case3_4``, ``case4_12``, ``case4_23``,
  ``case4_34``, ``case4_14``, ``case5_234``, ``case5_134``, ``case5_124``, ``case5_123`` —
  or ``vent``; optionally followed by a pressure in Pa (``"case2_13 34473"``), else
  ``motion_pressure``.  The same names work through the ``motion`` parameter.  An unknown
  name is refused with a warning naming the known motions (at most one line per second)
  and counted on ``/diagnostics`` (``dropped_unknown_motion``; malformed commands:
  ``dropped_bad_motion``).
* ``pressures`` (std_msgs/Float64MultiArray): four individual pressures, Pa, FREE 1–4.

Targets are approached at ``ramp_rate`` Pa/s (0: step; ``vent`` is immediate) and sent at
``rate`` Hz on ``/free<c>/pressure_cmd`` for the channels ``free_channels`` (continuously,
so the regulator driver's watchdog only trips if this node dies).  The end-cap IMU
(``imu_topic``) is turned into roll, pitch, yaw (rad, Z-Y-X, from the quaternion — not
the firmware's Euler angles) on ``orientation`` (geometry_msgs/Vector3Stamped: x roll,
y pitch, z yaw), relative to the first sample when ``orientation_relative``.  ``state``
(sensor_msgs/JointState ``free1``…``free4``) carries position = commanded Pa and
effort = target Pa.
"""
from __future__ import annotations

import math
import time

from geometry_msgs.msg import Vector3Stamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64MultiArray, String

from free_common import contract
from free_common.diagnostics import OK, WARN, InputDrops, StatusPublisher
from free_common.msgs import fluid_pressure
from free_common.node_main import run_node
from free_common.params import ParamHelper
from free_common.units import PSI
from free_drivers.module.motions import ModuleCommander, UnknownMotion, module_orientation

DIAGNOSTICS_PERIOD = 1.0   # s: dropped motion / pressures / IMU messages per reason
MAX_MOTION_CHARS = 200     # a longer motion command is refused unparsed


def _short(value, n: int = 120) -> str:
    """repr() bounded to ``n`` characters: a log line never carries a whole bad message."""
    r = repr(value)
    return r if len(r) <= n else r[:n] + f'... ({len(r)} chars)'


class ModuleNode(Node):
    def __init__(self, **kwargs):
        super().__init__('module_commander', **kwargs)
        P = ParamHelper(self)
        d = P.declare
        chans = list(d('free_channels', [0, 1, 2, 3], 'bench channel of FREE 1..4', frozen=True))
        order = list(d('free_order', [1, 2, 3, 4], 'FREE numbers in cyclic order around the square '
                       '(Fig. 4.26 convention, unconfirmed)', frozen=True))
        p_max = d('p_max', 10.0 * PSI, 'largest target pressure, Pa (the driver clamps too)',
                  lo=0.0, hi=145.0 * PSI, frozen=True)
        ramp = d('ramp_rate', 2.0 * PSI, 'ramp rate of target changes, Pa/s (0: step)', lo=0.0, hi=1e7)
        self.motion_pressure = d('motion_pressure', 5.0 * PSI, 'pressure of the pressurised FREEs, Pa',
                                 lo=0.0, hi=145.0 * PSI)
        self.rest_pressure = d('rest_pressure', 0.0, 'pressure of the other FREEs, Pa (thesis FEA used '
                               '2 psi to avoid buckling of slack FREEs)', lo=0.0, hi=145.0 * PSI)
        rate = d('rate', 50.0, 'command publish rate, Hz (≥ 4/command_timeout of the driver)',
                 lo=5.0, hi=500.0, frozen=True)
        imu_topic = d('imu_topic', 'imu/data', 'end-cap IMU topic', frozen=True)
        self.relative = d('orientation_relative', False, 'orientation relative to the first IMU sample')
        d('motion', '', 'set to a motion name (or vent) to command it')
        self.cmd = ModuleCommander(chans, order, p_max, ramp)
        self.pubs = {c: self.create_publisher(
            FluidPressure, f'{contract.channel_namespace(c)}/{contract.PRESSURE_CMD}', contract.BENCH_QOS)
            for c in chans}
        self.pub_orient = self.create_publisher(Vector3Stamped, 'orientation', contract.BENCH_QOS)
        self.pub_state = self.create_publisher(JointState, 'state', contract.BENCH_QOS)
        self.drops = InputDrops(self.get_logger().warning)
        self.status_pub = StatusPublisher(self, 'module commander')
        self.create_timer(DIAGNOSTICS_PERIOD, self._publish_diagnostics)
        self.create_subscription(String, 'motion', self._on_motion, contract.BENCH_QOS)
        self.create_subscription(Float64MultiArray, 'pressures', self._on_pressures, contract.BENCH_QOS)
        self.create_subscription(Imu, imu_topic, self._on_imu, contract.BENCH_QOS)
        self.add_on_set_parameters_callback(self._on_params)
        self.q_ref = None
        self._t_last = time.monotonic()
        self.create_timer(1.0 / rate, self._tick)
        self.get_logger().info(f'module commander: FREE 1-4 → channels {chans}, motions: '
                               f'{", ".join(self.cmd.motions)}, vent')

    def _apply(self, text: str):
        if len(text) > MAX_MOTION_CHARS:
            raise ValueError(f'motion command of {len(text)} characters (at most {MAX_MOTION_CHARS})')
        parts = text.split()
        if not parts:
            raise ValueError('empty motion command')
        name = parts[0]
        pressure = float(parts[1]) if len(parts) > 1 else self.motion_pressure
        if len(parts) > 2:
            raise ValueError(f'motion command is "<name> [pressure_pa]", got {text!r}')
        targets = self.cmd.set_motion(name, pressure, self.rest_pressure)
        self.get_logger().info(f'motion {self.cmd.motion}: targets ' +
                               ', '.join(f'FREE{f} {p:.0f} Pa' for f, p in targets.items()))

    def _on_motion(self, msg: String):
        try:
            self._apply(msg.data)
        except UnknownMotion as exc:   # the warning names the known motions; /diagnostics counts it apart
            self.drops.drop('unknown motion', f'motion {_short(msg.data)} refused: {exc}')
        except ValueError as exc:
            self.drops.drop('bad motion', f'motion {_short(msg.data)} refused: {exc}')

    def _on_params(self, params):
        for p in params:
            if p.name == 'motion' and p.value:
                try:
                    self._apply(p.value)
                except ValueError as exc:
                    return SetParametersResult(successful=False, reason=str(exc))
            elif p.name == 'ramp_rate':
                self.cmd.ramp_rate = float(p.value)
            elif p.name == 'motion_pressure':
                self.motion_pressure = float(p.value)
            elif p.name == 'rest_pressure':
                self.rest_pressure = float(p.value)
            elif p.name == 'orientation_relative':
                self.relative = bool(p.value)
                self.q_ref = None
        return SetParametersResult(successful=True)

    def _on_pressures(self, msg: Float64MultiArray):
        data = msg.data
        if len(data) != 4:
            self.drops.drop('bad pressures', f'pressures refused: need 4 (Pa) for FREE 1-4, got {len(data)}')
            return
        try:
            self.cmd.set_pressures(data)
        except ValueError as exc:
            self.drops.drop('bad pressures', f'pressures refused: {str(exc)[:200]}')
            return
        self.get_logger().info('individual targets: ' + ', '.join(f'{p:.0f}' for p in data) + ' Pa')

    def _on_imu(self, msg: Imu):
        if msg.orientation_covariance[0] == -1.0:
            return
        o = msg.orientation
        q = (o.w, o.x, o.y, o.z)
        n = math.sqrt(sum(c * c for c in q))
        if not math.isfinite(n) or n < 0.5:
            self.drops.drop('bad imu', lambda: f'imu sample dropped: orientation {_short(q)} is not a unit quaternion')
            return
        q = tuple(c / n for c in q)
        if self.relative and self.q_ref is None:
            self.q_ref = q
        roll, pitch, yaw = module_orientation(q, self.q_ref if self.relative else None)
        out = Vector3Stamped()
        out.header = msg.header
        out.vector.x, out.vector.y, out.vector.z = roll, pitch, yaw
        self.pub_orient.publish(out)

    def _publish_diagnostics(self):
        vals = {'motion': self.cmd.motion, 'rejected_commands': self.cmd.rejected,
                'dropped_inputs': self.drops.total}
        vals.update(self.drops.as_dict())
        bad = self.drops.total
        self.status_pub.publish(WARN if bad else OK, f'{bad} bad inputs dropped' if bad else 'ok', vals)

    def _tick(self):
        now = time.monotonic()
        cmds = self.cmd.step(now - self._t_last)
        self._t_last = now
        stamp = self.get_clock().now().to_msg()
        for ch, p in cmds.items():
            self.pubs[ch].publish(fluid_pressure(stamp, p))
        js = JointState()
        js.header.stamp = stamp
        js.name = [f'free{f}' for f in range(1, 5)]
        js.position = [float(self.cmd.current[f]) for f in range(1, 5)]
        js.effort = [float(self.cmd.targets[f]) for f in range(1, 5)]
        self.pub_state.publish(js)

    def stop(self):
        """Exit: command 0 Pa once on every channel (the driver's watchdog would vent anyway)."""
        self.cmd.vent()
        stamp = self.get_clock().now().to_msg()
        for p in self.pubs.values():
            p.publish(fluid_pressure(stamp, 0.0))


def main(args=None):
    return run_node(ModuleNode, 'module_commander', args)


if __name__ == '__main__':
    raise SystemExit(main())
