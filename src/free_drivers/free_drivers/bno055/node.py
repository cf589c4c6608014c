"""``bno055_imu``: Bosch BNO055 in UART mode (register protocol, NDOF fusion).

On every (re)connect: CHIP_ID check → CONFIG → UNIT_SEL → NDOF (status 0x07 retried);
then one burst read (accel, mag, gyro, Euler, quaternion) per cycle at ``rate`` Hz and
the calibration/system status every second (in ``/diagnostics``: ``calibration_sys``,
``_gyr``, ``_acc``, ``_mag`` 0–3).  Device parameters: ``rate`` (Hz, fusion output is
100 Hz), ``response_timeout`` (s), ``retries``, ``mode`` ('ndof' | 'imu': relative
heading), ``axis_map_config`` / ``axis_map_sign`` (mounting remap, datasheet §3.4,
written in CONFIG mode and read back).  Samples are stamped at their request; EE 07 is
backed off; duplicate fusion samples are dropped; a USB-serial latency timer that caps
the rate is warned about at connect, with the fix.  Common parameters: :mod:`imu_node`.
"""
from free_common.node_main import run_node
from free_drivers.bno055.protocol import AXIS_MAP_CONFIG_DEFAULT, AXIS_MAP_SIGN_DEFAULT, Bno055Session
from free_drivers.imu_node import SerialImuNode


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
        self.mode = P.declare('mode', 'ndof', "fusion mode: 'ndof' (absolute heading) or 'imu' (no "
                              'magnetometer: relative heading)', choices=['ndof', 'imu'], frozen=True)
        self.axis_map_config = P.declare('axis_map_config', AXIS_MAP_CONFIG_DEFAULT,
                                         'AXIS_MAP_CONFIG (datasheet §3.4; 0x24 = default P1 mounting)',
                                         lo=0, hi=0x3F, frozen=True)
        self.axis_map_sign = P.declare('axis_map_sign', AXIS_MAP_SIGN_DEFAULT,
                                       'AXIS_MAP_SIGN (datasheet §3.4; bit 2 X, 1 Y, 0 Z negated)',
                                       lo=0, hi=7, frozen=True)
        return Bno055Session.default_baud

    def make_session(self, P):
        return Bno055Session(self.poll_rate, self.resp_timeout, self.retries, logger=self.dlog,
                             mode=self.mode, axis_map=(self.axis_map_config, self.axis_map_sign),
                             port=self.port)


def main(args=None):
    return run_node(Bno055Node, 'bno055_imu', args)


if __name__ == '__main__':
    raise SystemExit(main())
