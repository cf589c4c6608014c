"""``razor_imu``: SparkFun 9DoF Razor IMU M0 (stock firmware CSV, or ``#YPR=`` Razor AHRS).

Publishes ``imu/data`` (see :mod:`free_drivers.imu_node` for the common parameters).
Device parameters: ``format`` ('csv' stock M0 firmware, 'ypr' older Razor AHRS),
``layout`` ('auto' = inferred from each line, or e.g. 'time,accel,gyro,mag,quat'),
``enable_quaternion`` (send 'q' once if the inferred layout has no quaternion — the
setting persists in the Razor's flash).  Default port /dev/ttyACM0 (native USB CDC).
"""
from free_common.node_main import run_node

from .imu_node import SerialImuNode
from .razor import RazorSession, parse_layout


class RazorNode(SerialImuNode):
    device = 'razor'
    default_port = '/dev/ttyACM0'

    def __init__(self, **kwargs):
        super().__init__('razor_imu', **kwargs)

    def declare_device_params(self, P):
        self.fmt = P.declare('format', 'csv', "'csv' (stock M0 firmware) or 'ypr' (Razor AHRS #YPR=)",
                             choices=['csv', 'ypr'], frozen=True)
        self.layout = P.declare('layout', 'auto', "'auto' or the enabled groups in firmware order, "
                                "e.g. 'time,accel,gyro,mag,quat'", frozen=True)
        parse_layout(self.layout)   # ValueError → clear start-up error
        self.enable_q = P.declare('enable_quaternion', True,
                                  "send 'q' once if the inferred layout lacks the quaternion", frozen=True)
        return RazorSession.baud_for(self.fmt)

    def make_session(self, P):
        return RazorSession(self.fmt, self.layout, self.enable_q, logger=self.dlog)


def main(args=None):
    return run_node(RazorNode, 'razor_imu', args)


if __name__ == '__main__':
    raise SystemExit(main())
