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

Beyond step_info: :func:`oscillation` detects a sustained or growing oscillation about
the set-point in the second half of a hold (a limit cycle, or an unstable loop that is
still inside the band when the hold ends).  Method and thresholds in its docstring.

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


# ---------------------------------------------------------------------------- oscillation
OSC_HOLD_FRACTION = 0.5      # analyse the second half of the hold (the transient is over)
OSC_MIN_CYCLES = 2.0         # at least two periods in the analysed window
OSC_MIN_SAMPLES = 16
OSC_SNR_MIN = 5.0            # fitted amplitude / its standard error
OSC_PP_MIN_FRACTION = 0.25   # peak-to-peak floor, fraction of the settle band's half-width
OSC_GROWING = 1.4            # envelope growth factor over the window: growing above ...
OSC_DECAYING = 0.7           # ... decaying below; sustained in between
OSC_HARMONICS = 3            # a limit cycle is not a pure sine: its p-p from 3 harmonics


def _sine_fit(t, r, f: float, trend: bool, harmonics: int = 1):
    """Least-squares fit of a periodic wave at f (harmonics 1..``harmonics`` below the
    Nyquist frequency) plus an offset (and a slope): (amplitude of the fundamental,
    peak-to-peak of the fitted wave, residual std)."""
    w = 2.0 * math.pi * f
    nyq = 0.5 / float(np.median(np.diff(t))) if t.size > 1 else 0.0
    hs = [h for h in range(1, max(1, harmonics) + 1) if h == 1 or h * f < 0.8 * nyq]
    cols = []
    for h in hs:
        cols += [np.sin(h * w * t), np.cos(h * w * t)]
    cols.append(np.ones_like(t))
    if trend:
        cols.append(t - float(np.mean(t)))
    X = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(X, r, rcond=None)
    res = r - X @ coef
    dof = max(1, t.size - X.shape[1])
    if len(hs) > 1:
        ph = np.linspace(0.0, 1.0 / f, 200, endpoint=False)
        wave = sum(coef[2 * i] * np.sin(h * w * ph) + coef[2 * i + 1] * np.cos(h * w * ph) for i, h in enumerate(hs))
        pp = float(np.max(wave) - np.min(wave))
    else:
        pp = 2.0 * float(math.hypot(coef[0], coef[1]))
    return float(math.hypot(coef[0], coef[1])), pp, float(math.sqrt(float(res @ res) / dof))


def oscillation(t, deviation, band: float, hold_fraction: float = OSC_HOLD_FRACTION) -> Optional[dict]:
    """Oscillation of ``deviation`` (y - set-point, any unit) over the last ``hold_fraction``
    of the hold ``t``; None when that window is too short to tell (fewer than
    ``OSC_MIN_SAMPLES`` samples).

    Method: the window is resampled on a uniform grid (median sample period) and a straight
    line is removed (a slow creep or IMU heading drift is not an oscillation).  The
    frequency is the peak of the Hann-windowed periodogram above ``OSC_MIN_CYCLES`` periods
    per window, refined by maximising the amplitude of a least-squares sine fit within
    one periodogram bin.  The amplitude A of that sine (fitted with offset and slope) and
    its standard error ``σ_res·sqrt(2/N)`` give the SNR; the envelope is the sine amplitude
    fitted in consecutive sub-windows of two periods each (at least two), and a log-linear
    fit of those amplitudes against time gives the growth rate and the growth factor over
    the window.  Peak-to-peak is that of the fitted periodic wave (fundamental and
    ``OSC_HARMONICS`` - 1 overtones: a limit cycle is not a pure sine, and raw max - min
    would count the sensor noise).  Returned (units of ``deviation``, Hz, s):

    ``peak_to_peak`` (that of the last sub-window when growing: the oscillation the hold
    ends with, else of the whole window: a mean over its cycles), ``peak_to_peak_last``,
    ``peak_to_peak_mean``, ``frequency_hz``, ``growth_factor``,
    ``growth_rate_per_s``, ``snr``, ``t_from``/``t_to``; ``oscillating`` (sustained or
    growing), ``growing``, ``decaying``.

    Thresholds and why:

    * SNR >= ``OSC_SNR_MIN`` (5): for white noise the ratio is Rayleigh-distributed;
      the largest of the ~N/2 periodogram bins exceeds 5 with probability
      ``N/2·exp(-12.5)`` (1e-3 for N = 300), so noise alone (e.g. the BNO055 stand-in's
      0.1° heading noise) does not trigger; with N = 150 samples (1.5 s at 100 Hz) a
      sine of amplitude 0.6 × the noise std is found.
    * peak-to-peak >= ``OSC_PP_MIN_FRACTION`` × band (0.25° for the bench's ±1° band):
      smaller periodic motion is well inside the "reached" band and below what the IMUs
      resolve reliably (0.1-0.2° heading noise); a limit cycle of a quarter of the band
      is a loop on the edge of stability and is reported.
    * growth factor over the window > ``OSC_GROWING`` (1.4) is growing, < ``OSC_DECAYING``
      (0.7) decaying (a ringing but stable loop: not an oscillation here; the settle band
      judges it).  The margins cover the scatter of the two-period amplitude estimates
      (about 1/SNR each, so at SNR 5 a constant amplitude gives factors within 0.8-1.25).
    """
    t, r = _arrays(t, deviation)
    ok = np.isfinite(t) & np.isfinite(r)
    t, r = t[ok], r[ok]
    if t.size < OSC_MIN_SAMPLES:
        return None
    t_from = float(t[0] + (1.0 - hold_fraction) * (t[-1] - t[0]))
    sel = t >= t_from
    tw, rw = t[sel], r[sel]
    if tw.size < OSC_MIN_SAMPLES:
        return None
    dt = float(np.median(np.diff(tw)))
    if not dt > 0.0:
        return None
    n = int(math.floor((tw[-1] - tw[0]) / dt)) + 1
    if n < OSC_MIN_SAMPLES:
        return None
    tu = tw[0] + dt * np.arange(n)
    ru = np.interp(tu, tw, rw)
    ru = ru - np.polyval(np.polyfit(tu - tu[0], ru, 1), tu - tu[0])
    T = n * dt
    spec = np.abs(np.fft.rfft(ru * np.hanning(n))) ** 2
    freqs = np.fft.rfftfreq(n, dt)
    cand = np.nonzero(freqs >= OSC_MIN_CYCLES / T)[0]
    if cand.size == 0:
        return None
    k = int(cand[np.argmax(spec[cand])])
    df = 1.0 / T
    grid = np.linspace(max(freqs[k] - df, OSC_MIN_CYCLES / T), freqs[k] + df, 41)
    amps = [_sine_fit(tu, ru, f, True)[0] for f in grid]
    f0 = float(grid[int(np.argmax(amps))])
    amp, pp_all, sd = _sine_fit(tu, ru, f0, True, OSC_HARMONICS)
    se = sd * math.sqrt(2.0 / n)
    snr = amp / se if se > 0.0 else math.inf
    # envelope: amplitude in consecutive two-period sub-windows
    m = int(max(2, min(8, math.floor(T * f0 / 2.0))))
    edges = np.linspace(0, n, m + 1).astype(int)
    env_t, env_a, env_pp = [], [], []
    for a, b in zip(edges[:-1], edges[1:]):
        if b - a >= 8:
            a1, pp1, _ = _sine_fit(tu[a:b], ru[a:b], f0, False, OSC_HARMONICS)
            env_t.append(float(np.mean(tu[a:b])))
            env_a.append(max(a1, 1e-300))
            env_pp.append(pp1)
    if len(env_a) >= 2:
        rate = float(np.polyfit(env_t, np.log(env_a), 1)[0])
    else:
        rate = 0.0
    growth = math.exp(max(-50.0, min(50.0, rate * T)))
    pp_last = env_pp[-1] if env_pp else pp_all
    significant = snr >= OSC_SNR_MIN and max(pp_last, pp_all) >= OSC_PP_MIN_FRACTION * band
    growing = significant and growth > OSC_GROWING
    decaying = growth < OSC_DECAYING
    return {'peak_to_peak': pp_last if growing else pp_all, 'peak_to_peak_last': pp_last,
            'peak_to_peak_mean': pp_all, 'frequency_hz': f0,
            'growth_factor': growth, 'growth_rate_per_s': rate, 'snr': snr,
            't_from': float(tu[0]), 't_to': float(tu[-1]),
            'oscillating': bool(significant and not decaying), 'growing': bool(growing),
            'decaying': bool(decaying)}


__all__ = ['RISE_LIMITS', 'SETTLING_THRESHOLD', 'first_crossing', 'rise_time', 'overshoot', 'undershoot',
           'settling_index', 'settling_time', 'step_info', 'oscillation']
