"""Rolling time series for the live view (plain Python + numpy, no rclpy).

The console samples each topic at its display rate (``sample_rate``, default 50 Hz) and
appends (t, values) rows here; a page asks for the last ``window`` seconds, thinned to at
most ``max_points`` rows so that a chart update stays small whatever the window.
"""
from __future__ import annotations

import threading

import numpy as np


class RollingSeries:
    """Fixed-capacity ring of rows ``(t, v0, v1, ...)``; thread-safe append / window."""

    def __init__(self, names: tuple[str, ...], capacity: int = 6000):
        self.names = tuple(names)
        self.capacity = int(capacity)
        self._data = np.zeros((self.capacity, 1 + len(self.names)))
        self._n = 0          # rows ever appended
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return min(self._n, self.capacity)

    def append(self, t: float, *values: float) -> None:
        if len(values) != len(self.names):
            raise ValueError(f'expected {len(self.names)} values, got {len(values)}')
        with self._lock:
            row = self._data[self._n % self.capacity]
            row[0] = t
            row[1:] = values
            self._n += 1

    def last(self):
        """(t, values...) of the newest row, or None."""
        with self._lock:
            if not self._n:
                return None
            return tuple(float(x) for x in self._data[(self._n - 1) % self.capacity])

    def rows(self) -> np.ndarray:
        """All stored rows, oldest first (a copy)."""
        with self._lock:
            n = min(self._n, self.capacity)
            if self._n <= self.capacity:
                return self._data[:n].copy()
            k = self._n % self.capacity
            return np.concatenate((self._data[k:], self._data[:k]))

    @property
    def appended(self) -> int:
        """Rows ever appended (a cursor for :meth:`since`)."""
        return self._n

    def since(self, cursor: int) -> tuple[np.ndarray, int]:
        """Rows appended after ``cursor`` (a former :attr:`appended`), oldest first, and the
        new cursor.  Rows already overwritten by the ring are gone: at most ``capacity``."""
        with self._lock:
            n = self._n
            k = min(n - max(int(cursor), 0), self.capacity, n)
            if k <= 0:
                return self._data[:0].copy(), n
            lo, hi = (n - k) % self.capacity, n % self.capacity or self.capacity
            if lo < hi:         # one slice (a copy: the ring goes on): no index array per call
                return self._data[lo:hi].copy(), n
            return np.concatenate((self._data[lo:], self._data[:hi])), n

    def window(self, seconds: float, now: float | None = None, max_points: int = 400) -> np.ndarray:
        """Rows with t ≥ now − seconds (now: newest t), thinned to ≤ ``max_points`` rows
        (every k-th row, newest kept)."""
        rows = self.rows()
        if not len(rows):
            return rows
        end = rows[-1, 0] if now is None else now
        rows = rows[rows[:, 0] >= end - float(seconds)]
        if len(rows) > max_points:
            step = int(np.ceil(len(rows) / max_points))
            rows = rows[::-1][::step][::-1]
        return rows


# What the console keeps per FREE channel: series name -> value names.
CHANNEL_SERIES = {
    'rotation': ('phi',),                    # rad (controller's rotation)
    'reference': ('phi_d',),                 # rad
    'pressure_cmd': ('p',),                  # Pa
    'pressure': ('p',),                      # Pa
    'extension': ('s',),                     # m
    'terms': ('p_term', 'i_term', 'd_term', 'feedforward', 'mode'),   # Pa (controller/state)
    'quaternion': ('w', 'x', 'y', 'z'),      # imu/data orientation
}


class ChannelBuffers:
    """The rolling series of one channel plus receive bookkeeping (per-topic counts)."""

    def __init__(self, channel: int, capacity: int = 6000):
        self.channel = int(channel)
        self.series = {k: RollingSeries(v, capacity) for k, v in CHANNEL_SERIES.items()}
        self.counts = {k: 0 for k in CHANNEL_SERIES}

    def add(self, name: str, t: float, *values: float) -> None:
        self.series[name].append(t, *values)
        self.counts[name] += 1

    def latest_time(self) -> float | None:
        ts = [s.last()[0] for s in self.series.values() if len(s)]
        return max(ts) if ts else None
