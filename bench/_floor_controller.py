"""The floor of a controller's cost on this stack (used by ``bench/profile_controller.py --floor``).

    python bench/_floor_controller.py [--publishes N] --ros-args ...   (the controller's remaps / params)

A node named like the controller that does only what any controller of the graph must do
per control period, with the controller's own mechanisms: one ``free_common.hot_loop``
thread woken by each ``imu/data`` sample (raw CDR), the queued ``pressure`` samples taken,
and one ``pressure_cmd`` (the sample's stamp, 0 Pa) published; with ``--publishes 4`` also
``rotation``, ``reference`` and ``controller/state`` as the controller publishes them.  No
decoding, no control law: its CPU is what rclpy + Fast DDS cost for the controller's
traffic, the floor that the controller's own Python is measured against.  A bench tool,
never part of a graph (it ignores the controller's parameters).
"""
from __future__ import annotations

import sys

import rclpy
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from sensor_msgs.msg import FluidPressure, Imu, JointState
from std_msgs.msg import Float64

from free_common import contract
from free_common.cdr import JointStateEncoder, decode_stamp, encode_fluid_pressure
from free_common.hot_loop import HotLoop


class FloorController(Node):
    def __init__(self, publishes: int):
        super().__init__('controller')
        q = contract.BENCH_QOS
        self.loop = HotLoop(self, 'control_loop')
        self.imu = self.loop.subscription(Imu, contract.IMU, q)
        self.p = self.loop.subscription(FluidPressure, contract.PRESSURE, q)
        self.pub_cmd = self.create_publisher(FluidPressure, contract.PRESSURE_CMD, q)
        self.extra = []
        if publishes > 1:
            self.extra = [self.create_publisher(JointState, t, q)
                          for t in (contract.ROTATION, contract.REFERENCE, contract.CONTROLLER_STATE)]
        self.enc = JointStateEncoder(b'', [contract.JOINT_ROTATION])
        self.create_subscription(Float64, contract.ROTATION_SETPOINT, lambda _m: None, q)  # the bench waits for it
        self.loop.start_on_messages(self.imu, self._on_imu)

    def _on_imu(self, raw: bytes):
        HotLoop.take_all(self.p, lambda _raw: None)
        sec, nsec = decode_stamp(raw)
        self.pub_cmd.publish(encode_fluid_pressure(sec, nsec, b'', 0.0))
        for pub in self.extra:
            pub.publish(self.enc.encode(sec, nsec, (0.0,), (0.0,)))


def main() -> int:
    args = sys.argv[1:]
    publishes = 1
    if args[:1] == ['--publishes']:
        publishes, args = int(args[1]), args[2:]
    rclpy.init(args=[sys.argv[0]] + args)
    node = FloorController(publishes)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    try:
        ex.spin()
    except (KeyboardInterrupt, rclpy.executors.ExternalShutdownException):
        pass
    finally:
        node.loop.stop()
    return 0


if __name__ == '__main__':
    sys.exit(main())
