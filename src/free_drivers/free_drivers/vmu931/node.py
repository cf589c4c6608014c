"""``vmu931_imu``: Variense VMU931 (binary frames over USB CDC).

On every (re)connect the status frame is read and only the streams that differ from
``streams`` are toggled (≥ 1 ms between command characters), then verified.  Samples
are published on each quaternion frame, decimated to ``max_rate`` Hz by device time.
Common parameters: :mod:`free_drivers.imu_node`.
"""
from free_common.node_main import run_node
from free_drivers.imu_node import SerialImuNode
from free_drivers.vmu931.protocol import STREAM_NAMES, Vmu931Session, streams_mask


class Vmu931Node(SerialImuNode):
    device = 'vmu931'
    default_port = '/dev/ttyACM0'

    def __init__(self, **kwargs):
        super().__init__('vmu931_imu', **kwargs)

    def declare_device_params(self, P):
        self.streams = list(P.declare('streams', ['accel', 'gyro', 'quat'],
                                      f'streams to enable ({", ".join(STREAM_NAMES)}); others are '
                                      'switched off', frozen=True))
        streams_mask(self.streams)
        self.max_rate = P.declare('max_rate', 200.0, 'largest publish rate, Hz (device: 1 kHz)',
                                  lo=1.0, hi=1000.0, frozen=True)
        return Vmu931Session.default_baud

    def make_session(self, P):
        return Vmu931Session(self.streams, self.max_rate, logger=self.dlog)


def main(args=None):
    return run_node(Vmu931Node, 'vmu931_imu', args)


if __name__ == '__main__':
    raise SystemExit(main())
