"""Step-response metrics: rise time, overshoot, settling time (one implementation).

Pure numpy, no rclpy and no python-control import (importing python-control costs ~1 s,
and its ``step_info`` raises IndexError on a response that never reaches 90 %).  The
definitions are those of python-control's ``control.step_info`` for time-series data
(``control/timeresp.py``), checked against it in ``test/test_step_metrics.py``:

* rise time: first sample at or above 10 % of the final value to the first sample at or
  above 90 % (``interpolate=True`` interpolates both crossings linearly between samples,
  which the linear analysis of :mod:`free_control.tuning` uses on its pole-adapted grids);
* overshoot: ``100 (max(y) - y_final) / y_final`` if positive, else 0 (percent);
* undershoot: ``-100 min(y) / y_final`` if the response goes the wrong way, else 0;
* settling time: the time of the first sample after which ``|y - y_final|`` stays
  *below* the band (a sample at exactly the band counts as outside, as in step_info).

Users: :mod:`free_control.tuning` (linear step analysis and the nonlinear check) and
``free_analysis.metrics`` (per-step metrics of a recorded run).
"""
from __future__ import annotations

import math
from typing import Dict, Optional, Sequence

import numpy as np

RISE_LIMITS = (0.1, 0.9)
SETTLING_THRESHOLD = 0.02   # 2 % band (step_info's default)


def _arrays(t, y):
    t = np.asarray(t, dtype=float).reshape(-1)
    y = np.asarray(y, dtype=float).reshape(-1)
    if t.shape != y.shape:
        raise ValueError(f't and y need the same length, got {t.size} and {y.size}')
    return t, y


def first_crossing(t, yn, level: float, interpolate: bool = False) -> float:
    """Time of the first sample with ``yn >= level`` (NaN if none); with ``interpolate``
    the crossing is interpolated linearly from the previous sample."""
    t, yn = _arrays(t, yn)
    idx = np.nonzero(yn >= level)[0]
    if idx.size == 0:
        return math.nan
    k = int(idx[0])
    if k == 0 or not interpolate:
        return float(t[k])
    return float(np.interp(level, [yn[k - 1], yn[k]], [t[k - 1], t[k]]))


def rise_time(t, yn, limits: Sequence[float] = RISE_LIMITS, interpolate: bool = False) -> float:
    """Rise time of a normalised response (final value 1) between ``limits``; NaN if it
    never reaches the upper limit."""
    return first_crossing(t, yn, limits[1], interpolate) - first_crossing(t, yn, limits[0], interpolate)


def overshoot(yn) -> float:
    """Overshoot (%) of a normalised response: 100 (max - 1), or 0."""
    yn = np.asarray(yn, dtype=float)
    over = (float(np.max(yn)) - 1.0) * 100.0
    return over if over > 0.0 else 0.0


def undershoot(yn) -> float:
    """Undershoot (%) of a normalised response: -100 min, if it goes below 0, else 0."""
    low = float(np.min(np.asarray(yn, dtype=float)))
    return -100.0 * low if low < 0.0 else 0.0


def settling_index(deviation, band: float) -> Optional[int]:
    """Index of the first sample after which ``deviation`` (e.g. ``|y - target|``) stays
    below ``band`` until the end; None if the last sample is still outside."""
    dev = np.asarray(deviation, dtype=float).reshape(-1)
    outside = np.nonzero(dev >= band)[0]
    if outside.size == 0:
        return 0
    k = int(outside[-1]) + 1
    return k if k < dev.size else None


def settling_time(t, deviation, band: float) -> Optional[float]:
    """``t`` at :func:`settling_index` (on the caller's time axis); None if never settled."""
    t = np.asarray(t, dtype=float).reshape(-1)
    k = settling_index(deviation, band)
    return None if k is None else float(t[k])


def step_info(t, y, y_final: float, y_initial: float = 0.0,
              settling_threshold: float = SETTLING_THRESHOLD,
              rise_limits: Sequence[float] = RISE_LIMITS, interpolate: bool = False) -> Dict[str, float]:
    """The keys of ``control.step_info`` for a response ``y(t)`` going from ``y_initial``
    to ``y_final``.  RiseTime NaN if never at 90 %; SettlingTime inf if never settled.
    Times are on the caller's axis (``t[k]``, like step_info), values in y's units."""
    t, y = _arrays(t, y)
    delta = float(y_final) - float(y_initial)
    if delta == 0.0 or not math.isfinite(delta):
        raise ValueError('step metrics need a finite, non-zero change')
    yn = (y - float(y_initial)) / delta
    st = settling_time(t, np.abs(yn - 1.0), settling_threshold)
    k_peak = int(np.argmax(yn))
    return {'RiseTime': rise_time(t, yn, rise_limits, interpolate),
            'SettlingTime': math.inf if st is None else st,
            'Overshoot': overshoot(yn), 'Undershoot': undershoot(yn),
            'Peak': float(y[k_peak]), 'PeakTime': float(t[k_peak]),
            'SteadyStateValue': float(y_final)}


__all__ = ['RISE_LIMITS', 'SETTLING_THRESHOLD', 'first_crossing', 'rise_time', 'overshoot', 'undershoot',
           'settling_index', 'settling_time', 'step_info']
