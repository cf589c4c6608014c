"""``arduino_bridge``: the thesis's Arduino sketch (Appendix B) as an IMU source.

Lines ``angle , setpoint , millis`` (or ``angle , setpoint``) at 9600 baud.  The angle
(degrees, |euler.x − initial| as the sketch computes it) becomes ``imu/data`` orientation
about ``axis`` ('z'; '-z' flips the sign); rate and acceleration are unreported (−1).
The sketch's own set-point is republished on ``arduino/setpoint`` (std_msgs/Float64,
rad) so old sketches and recordings can be compared.  Common parameters: :mod:`imu_node`.
"""
from std_msgs.msg import Float64

from free_common import contract
from free_common.imu_types import axis_vector
from free_common.node_main import run_node
from free_drivers.arduino.protocol import ArduinoSession
from free_drivers.imu_node import SerialImuNode


class ArduinoNode(SerialImuNode):
    device = 'arduino'
    default_port = '/dev/ttyACM0'

    def __init__(self, **kwargs):
        super().__init__('arduino_bridge', **kwargs)

    def declare_device_params(self, P):
        self.axis = P.declare('axis', 'z', "rotation axis of the reported angle (x, y, z, -x, -y, -z)",
                              choices=['x', 'y', 'z', '-x', '-y', '-z'], frozen=True)
        return ArduinoSession.default_baud

    def make_session(self, P):
        return ArduinoSession(axis_vector(self.axis), logger=self.dlog)

    def create_extra_publishers(self):
        self.pub_sp = self.create_publisher(Float64, 'arduino/setpoint', contract.BENCH_QOS)

    def publish_extras(self, sample, stamp_msg):
        sp = sample.extras.get('setpoint_rad')
        if sp is not None:
            self.pub_sp.publish(Float64(data=float(sp)))


def main(args=None):
    return run_node(ArduinoNode, 'arduino_bridge', args)


if __name__ == '__main__':
    raise SystemExit(main())
