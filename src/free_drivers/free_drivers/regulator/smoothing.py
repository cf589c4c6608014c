"""Rectangular moving average of the regulator feedback (the LabVIEW VI's smoother).

Thesis Sec. 5.3: "Rectangular Moving average filter with half-width of 12".  LabVIEW's
smoother is centred (non-causal) over 2·h+1 samples; on-line the window can only trail,
so this is the mean of the last 2·h+1 samples — the same weights, delayed by h samples
(h = 12 at 100 Hz ≈ 0.12 s of lag: use it for display/logging, think twice before
closing a loop on it).  ``half_width`` 0 passes samples through.  No rclpy.
"""
from __future__ import annotations

from collections import deque


class MovingAverage:
    def __init__(self, half_width: int = 0):
        if half_width < 0:
            raise ValueError('half_width must be ≥ 0')
        self.half_width = int(half_width)
        self.window = 2 * self.half_width + 1
        self._buf: deque = deque(maxlen=self.window)

    def reset(self) -> None:
        self._buf.clear()

    def update(self, x: float) -> float:
        """Add a sample, return the mean of the last ≤ 2h+1 samples (no running-sum drift)."""
        if self.window == 1:
            return float(x)
        self._buf.append(float(x))
        return sum(self._buf) / len(self._buf)
