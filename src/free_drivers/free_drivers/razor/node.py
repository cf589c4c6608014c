"""``razor_imu``: SparkFun 9DoF Razor IMU M0 (stock firmware CSV, or ``#YPR=`` Razor AHRS).

Publishes ``imu/data`` (see :mod:`free_drivers.imu_node` for the common parameters).
Device parameters: ``format`` ('csv' stock M0 firmware, 'ypr' Razor AHRS ``#YPR=`` /
``#YPRAG=``, published in ENU/FLU), ``layout`` ('auto': found at connect by toggling each
group and watching the field count, then set to ``groups``; or the groups the device is
known to print, e.g. 'time,accel,gyro,quat' — nothing is then written to it), ``groups``
(what 'auto' configures; every toggle is stored in the Razor's flash), ``rate`` (Hz, one
of 1, 10, 20 … 100, set with the firmware's ``r`` command; 0 = leave as is), and
``clock_max_drift`` (device-clock drift allowance of the stamps, s/s).
Default port /dev/ttyACM0 (native USB CDC).
"""
from free_common.node_main import run_node
from free_drivers.imu_node import SerialImuNode
from free_drivers.razor.protocol import DEFAULT_GROUPS, RazorSession, parse_layout


class RazorNode(SerialImuNode):
    device = 'razor'
    default_port = '/dev/ttyACM0'

    def __init__(self, **kwargs):
        super().__init__('razor_imu', **kwargs)

    def declare_device_params(self, P):
        self.fmt = P.declare('format', 'csv', "'csv' (stock M0 firmware) or 'ypr' (Razor AHRS #YPR=)",
                             choices=['csv', 'ypr'], frozen=True)
        self.layout = P.declare('layout', 'auto', "'auto' (found by toggling at connect) or the groups "
                                "the device prints, in firmware order, e.g. 'time,accel,gyro,quat'",
                                frozen=True)
        parse_layout(self.layout)   # ValueError → clear start-up error
        self.groups = P.declare('groups', ','.join(DEFAULT_GROUPS),
                                "groups layout='auto' switches on (the others off)", frozen=True)
        if parse_layout(self.groups) is None:
            raise ValueError("groups must name the Razor field groups, e.g. 'time,accel,gyro,quat'")
        self.dev_rate = P.declare('rate', 0, 'Razor M0 output rate, Hz (1, 10 … 100; 0: leave as is)',
                                  lo=0, hi=100, frozen=True)
        self.max_drift = P.declare('clock_max_drift', 500e-6, 'device clock drift allowance, s/s',
                                   lo=0.0, hi=0.01, frozen=True)
        return RazorSession.baud_for(self.fmt)

    def make_session(self, P):
        return RazorSession(self.fmt, self.layout, self.groups, self.dev_rate, logger=self.dlog,
                            max_drift=self.max_drift)


def main(args=None):
    return run_node(RazorNode, 'razor_imu', args)


if __name__ == '__main__':
    raise SystemExit(main())
