"""Device clock → host clock: stamps from a device's own sample counter (pure Python).

Devices that count time themselves (Razor M0 ``imu.time`` column in ms, VMU931 uint32 ms
timestamps) give each sample its true spacing, even when the host reads a burst of
them at once (a stalled host, a USB packet of several samples).  The host time of a
sample is ``device_time + offset``, where ``offset`` is the smallest ``host_rx −
device_time`` seen so far (the lower envelope of the transport latency), allowed to grow
by ``max_drift`` (s/s, default 500 ppm: the crystals of these boards drift far less) so
that a device clock running slow against the host is followed too.

Guarantees: a stamp is never later than the sample's reception; stamps are
non-decreasing; a device counter that wraps (2³² ms) is unwrapped; one that jumps back
(device reset) restarts the estimate (counted in ``resets``).
"""
from __future__ import annotations

from typing import Optional


class DeviceClock:
    def __init__(self, wrap: Optional[float] = 2 ** 32 / 1000.0, max_drift: float = 500e-6):
        self.wrap = wrap
        self.max_drift = float(max_drift)
        self.resets = 0
        self.samples = 0
        self.reset()

    def reset(self) -> None:
        self._offset: Optional[float] = None
        self._ref = 0.0             # device time at which _offset was set
        self._last_raw: Optional[float] = None
        self._unwrap = 0.0
        self._last_stamp: Optional[float] = None

    @property
    def offset(self) -> Optional[float]:
        return self._offset

    def host_time(self, device_time: float, rx_time: float) -> float:
        """Host time (same clock as ``rx_time``) at which the device took the sample."""
        raw = float(device_time)
        if self._last_raw is not None and raw < self._last_raw:
            if self.wrap and self._last_raw - raw > self.wrap / 2:
                self._unwrap += self.wrap
            else:                   # counter went back: the device restarted
                self.resets += 1
                self.reset()
        self._last_raw = raw
        dev = raw + self._unwrap
        d = rx_time - dev
        self.samples += 1
        if self._offset is None:
            self._offset, self._ref = d, dev
        else:
            grown = self._offset + self.max_drift * max(0.0, dev - self._ref)
            if d < grown:
                self._offset, self._ref = d, dev
            else:
                self._offset, self._ref = grown, dev
        stamp = dev + self._offset
        if self._last_stamp is not None and stamp < self._last_stamp:
            stamp = self._last_stamp
        self._last_stamp = stamp
        return stamp
