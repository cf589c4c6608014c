"""``bno055_imu``: Bosch BNO055 in UART mode (register protocol, NDOF fusion).

On every (re)connect: CHIP_ID check → CONFIG → UNIT_SEL → NDOF (status 0x07 retried);
then one burst read (accel, mag, gyro, Euler, quaternion) per cycle at ``rate`` Hz and
the calibration/system status every second (in ``/diagnostics``: ``calibration_sys``,
``_gyr``, ``_acc``, ``_mag`` 0–3).  Device parameters: ``rate`` (Hz, fusion output is
100 Hz), ``response_timeout`` (s), ``retries``.  Common parameters: :mod:`imu_node`.
"""
from free_common.node_main import run_node

from .bno055 import Bno055Session
from .imu_node import SerialImuNode


class Bno055Node(SerialImuNode):
    device = 'bno055'
    default_port = '/dev/ttyUSB0'

    def __init__(self, **kwargs):
        super().__init__('bno055_imu', **kwargs)

    def declare_device_params(self, P):
        self.poll_rate = P.declare('rate', 100.0, 'poll rate, Hz (NDOF output is 100 Hz)',
                                   lo=0.1, hi=200.0, frozen=True)
        self.resp_timeout = P.declare('response_timeout', 0.1, 'UART response timeout, s',
                                      lo=0.005, hi=2.0, frozen=True)
        self.retries = P.declare('retries', 5, 'retries of a transaction (bus over-run 0x07, timeout)',
                                 lo=0, hi=50, frozen=True)
        return Bno055Session.default_baud

    def make_session(self, P):
        return Bno055Session(self.poll_rate, self.resp_timeout, self.retries, logger=self.dlog)


def main(args=None):
    return run_node(Bno055Node, 'bno055_imu', args)


if __name__ == '__main__':
    raise SystemExit(main())
