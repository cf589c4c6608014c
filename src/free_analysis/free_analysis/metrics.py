"""Step-response and tracking metrics of a run, and the normalised RMSD of thesis Eq. (6.3).

Pure numpy, no rclpy.  Rise time, overshoot and the settling times come from
:mod:`free_control.step_metrics` (the definitions of python-control's ``step_info``,
checked against it in the tests).

Definitions (all times in s from the start of the step, angles in rad):

* Segments come from the ``reference`` topic: every change of φ_d starts a segment that
  lasts until the next change.  A change completed within two samples is a ``step``; a
  longer one (cubic trajectory, Eq. 3.29) is a ``move`` of that duration.
* rise time: 10 % → 90 % of the change from the measured rotation at the start of the
  segment to the new target (first sample at/above 10 % to first at/above 90 %).
* overshoot: largest excursion beyond the target, % of the change.
* settling time: time after which |φ − target| stays inside the band until the end of the
  segment; two bands are reported: 2 % of the change (``settling_time_s``, the classic
  definition) and ±1° (``settling_time_1deg_s``, the bench's "reached"
  tolerance).  NaN (JSON null) when the response never settles within the segment.
* steady-state error: target − mean(φ) over the last 20 % of the segment (signed).
* oscillation (``oscillation``): φ − target over the second half of the hold (a step: the
  segment; a move: the part after the move ends), by
  :func:`free_control.step_metrics.oscillation` -- peak-to-peak (``peak_to_peak_rad``:
  at the end of the hold if growing, else the window's mean per cycle), frequency (Hz),
  envelope growth factor over the window,
  ``oscillating`` (sustained or growing: SNR >= 5 and >= 0.25° p-p, not decaying by more
  than 30 %) and ``growing`` (envelope up by more than 40 %).  None: hold too short.
* ok: the step is reached (|steady-state error| <= 1°), settled (inside ±1° from
  ``settling_time_1deg_s`` on, and that at the latest when the last 20 % of the segment
  begin: a response that only re-enters the band in the final samples has not settled)
  and not oscillating; in a
  simulated (SIL) bag the same on the simulator's true rotation (``sim/state``, in
  ``truth``) too -- the controller's measured rotation can look calm while the FREE is
  not.  ``problems`` says in words what is wrong (``summary`` of the run collects them).
* peak pressure: max of ``pressure_cmd`` (and of measured ``pressure``) in the segment.
* truncated: a segment whose data end before its scheduled end (run metadata ``commands``
  / ``duration``; a killed simulator, a run stopped early) is ``truncated: true``; its
  settling times and steady-state error are not available (None) and ``reached`` is None.
* tracking: RMS and max |φ − φ_d| over the run, φ_d taken at the rotation samples
  (zero-order hold of the reference).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from free_control import step_metrics as step_metrics_core

DEG = math.pi / 180.0
SSE_FRACTION = 0.2          # last part of the hold used for the steady-state error
SETTLE_FRACTION = 0.02      # 2 % band
SETTLE_ABS = 1.0 * DEG      # ±1° band
RISE_LIMITS = step_metrics_core.RISE_LIMITS


# ---------------------------------------------------------------------------- Eq. (6.3)
def rmsd_normalised(x_exp, x_sim, x_max: float | None = None) -> float:
    """Normalised root-mean-square deviation, thesis Eq. (6.3):

        error = sqrt( (1/n) Σ ((X_exp^i − X_sim^i) / X_max)² )

    with X_max the maximum experimentally measured value (here max |X_exp|, so the measure
    is sign-independent for FREEs that rotate negatively).  Pairs with a NaN are ignored.
    Returns a fraction (0.04 = the thesis's "4 %"); NaN if nothing to compare or X_max = 0.
    """
    a = np.asarray(x_exp, dtype=float).ravel()
    b = np.asarray(x_sim, dtype=float).ravel()
    if a.shape != b.shape:
        raise ValueError(f'x_exp and x_sim need the same length, got {a.size} and {b.size}')
    ok = np.isfinite(a) & np.isfinite(b)
    if not ok.any():
        return float('nan')
    a, b = a[ok], b[ok]
    xm = float(np.max(np.abs(a))) if x_max is None else abs(float(x_max))
    if xm == 0.0 or not math.isfinite(xm):
        return float('nan')
    return float(np.sqrt(np.mean(((a - b) / xm) ** 2)))


# ---------------------------------------------------------------------------- helpers
def zoh(t_src, x_src, t):
    """Zero-order hold of samples (t_src, x_src) at times t (value of the last sample ≤ t).

    Before the first sample the first value is used."""
    t_src = np.asarray(t_src, dtype=float)
    x_src = np.asarray(x_src, dtype=float)
    if t_src.size == 0:
        return np.full(np.shape(t), np.nan)
    i = np.searchsorted(t_src, t, side='right') - 1
    return x_src[np.clip(i, 0, t_src.size - 1)]


def interp(t_src, x_src, t):
    """Linear interpolation, NaN outside the sampled interval."""
    t_src = np.asarray(t_src, dtype=float)
    if t_src.size == 0:
        return np.full(np.shape(t), np.nan)
    return np.interp(t, t_src, np.asarray(x_src, dtype=float), left=np.nan, right=np.nan)


def _finite(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


@dataclass
class RefSegment:
    index: int
    kind: str            # 'step' | 'move'
    t_start: float       # start of the change, s
    t_reached: float     # end of the change (= t_start for a step), s
    t_end: float         # start of the next change or end of data, s
    value_from: float    # reference before the change, rad
    value_to: float      # reference after the change, rad


def segment_reference(t, ref, tol: float | None = None) -> list[RefSegment]:
    """Split a reference signal into steps / moves (see module docstring)."""
    t = np.asarray(t, dtype=float)
    ref = np.asarray(ref, dtype=float)
    if t.size < 2:
        return []
    span = float(np.nanmax(ref) - np.nanmin(ref)) if ref.size else 0.0
    if tol is None:
        tol = max(1e-9, 1e-7 * span)
    changing = np.abs(np.diff(ref)) > tol        # change between sample i and i+1
    idx = np.nonzero(changing)[0]
    segs: list[RefSegment] = []
    if idx.size == 0:
        return segs
    # group consecutive changes (allow single-sample pauses inside a move)
    groups = []
    start = prev = int(idx[0])
    for i in idx[1:]:
        i = int(i)
        if i - prev > 2:
            groups.append((start, prev))
            start = i
        prev = i
    groups.append((start, prev))
    starts = []
    for a, b in groups:
        kind = 'step' if b - a + 1 <= 2 else 'move'
        starts.append((kind, float(t[a + 1]) if kind == 'step' else float(t[a])))
    for k, ((a, b), (kind, t0)) in enumerate(zip(groups, starts)):
        t_end = starts[k + 1][1] if k + 1 < len(groups) else float(t[-1])
        segs.append(RefSegment(k, kind, t0, float(t[b + 1]), t_end, float(ref[a]), float(ref[b + 1])))
    return segs


def initial_segment(t_ref, ref, t_y, y, tol: float = 0.5 * DEG) -> RefSegment | None:
    """A step at the first reference sample when φ_d starts away from the measured φ."""
    if len(t_ref) == 0 or len(t_y) == 0:
        return None
    y0 = float(zoh(t_y, y, t_ref[0]))
    if abs(float(ref[0]) - y0) <= tol:
        return None
    return RefSegment(0, 'step', float(t_ref[0]), float(t_ref[0]), float('nan'), y0, float(ref[0]))


# ---------------------------------------------------------------------------- step metrics
def step_metrics(t, y, t_start: float, t_end: float, target: float, y0: float | None = None,
                 t_p=None, p_cmd=None, t_pm=None, p_meas=None, kind: str = 'step',
                 t_reached: float | None = None, band_abs: float = SETTLE_ABS) -> dict:
    """Metrics of one step (or move) of the response y(t) towards ``target`` in [t_start, t_end]."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    sel = (t >= t_start) & (t <= t_end) & np.isfinite(y)
    tt, yy = t[sel], y[sel]
    out = {'kind': kind, 't_start_s': t_start, 't_end_s': t_end, 'target_rad': target,
           'rise_time_s': None, 'overshoot_pct': None, 'settling_time_s': None,
           'settling_time_1deg_s': None, 'steady_state_error_rad': None, 'peak_pressure_cmd_pa': None,
           'peak_pressure_pa': None, 'reached': False, 'oscillation': None, 'samples': int(tt.size)}
    if t_reached is not None and kind == 'move':
        out['move_time_s'] = t_reached - t_start
    if tt.size < 3:
        return out
    if y0 is None:
        y0 = float(yy[0])
    out['initial_rad'] = y0
    delta = target - y0
    n_tail = max(1, int(math.ceil(SSE_FRACTION * tt.size)))
    sse = target - float(np.mean(yy[-n_tail:]))
    out['steady_state_error_rad'] = sse
    out['reached'] = bool(abs(sse) <= band_abs)
    inner = tt < t_end          # the sample at t_end already belongs to the next segment
    if int(inner.sum()) >= 3 and not inner.all():
        tt, yy = tt[inner], yy[inner]
    if abs(delta) > 1e-12:
        T = tt - t_start
        yn = (yy - y0) / delta
        info = _step_info(yn, T)
        out['rise_time_s'] = info['rise']
        out['overshoot_pct'] = info['overshoot']
        out['settling_time_s'] = _settling(T, yn, SETTLE_FRACTION)
        out['settling_time_1deg_s'] = _settling(T, yn, band_abs / abs(delta))
    else:   # no change (a hold at the current rotation): settled when inside the band
        out['settling_time_1deg_s'] = step_metrics_core.settling_time(tt - t_start, np.abs(yy - target), band_abs)
    hold_from = t_reached if (kind == 'move' and t_reached is not None) else t_start
    out['oscillation'] = oscillation_metrics(tt, yy, target, hold_from, band_abs)
    for key, ts_, xs in (('peak_pressure_cmd_pa', t_p, p_cmd), ('peak_pressure_pa', t_pm, p_meas)):
        if ts_ is not None and xs is not None and len(ts_):
            ts_ = np.asarray(ts_, float)
            m = (ts_ >= t_start) & (ts_ <= t_end)
            if m.any():
                out[key] = float(np.max(np.asarray(xs, float)[m]))
    return out


def oscillation_metrics(t, y, target: float, t_hold: float, band_abs: float = SETTLE_ABS) -> dict | None:
    """Oscillation of y about ``target`` over the second half of the hold that starts at
    ``t_hold`` (see :func:`free_control.step_metrics.oscillation`), angles in rad; None when
    the hold is too short to tell."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    m = t >= t_hold
    o = step_metrics_core.oscillation(t[m], y[m] - target, band_abs)
    if o is None:
        return None
    return {'oscillating': o['oscillating'], 'growing': o['growing'], 'decaying': o['decaying'],
            'peak_to_peak_rad': o['peak_to_peak'], 'peak_to_peak_last_rad': o['peak_to_peak_last'],
            'peak_to_peak_mean_rad': o['peak_to_peak_mean'],
            'frequency_hz': o['frequency_hz'], 'growth_factor': o['growth_factor'],
            'growth_rate_per_s': o['growth_rate_per_s'], 'snr': o['snr'],
            'window_s': [o['t_from'], o['t_to']]}


def describe_oscillation(o: dict | None) -> str | None:
    """'oscillating, 1.9 deg p-p at 4.1 Hz, growing' (None when not oscillating)."""
    if not o or not o.get('oscillating'):
        return None
    return (f'oscillating, {o["peak_to_peak_rad"] / DEG:.2g} deg p-p at {o["frequency_hz"]:.2g} Hz, '
            f'{"growing" if o.get("growing") else "sustained"}')


def judge_step(m: dict, band_abs: float = SETTLE_ABS) -> None:
    """Set ``ok`` and ``problems`` (words) of a step's metrics in place (module docstring).
    A truncated step is not judged (``ok`` None)."""
    problems, truth_problems = [], []
    if m.get('truncated'):
        m['ok'], m['problems'] = None, ['truncated: the data end before the step does']
        return
    if m.get('samples', 0) < 3:
        problems.append('no rotation data in the step')
    for d, into in ((m, problems), (m.get('truth'), truth_problems)):
        if d is None:
            continue
        words = describe_oscillation(d.get('oscillation'))
        if words:
            into.append(words)
        sse = d.get('steady_state_error_rad')
        if sse is not None and abs(sse) > band_abs:
            into.append(f'steady-state error {sse / DEG:.2g} deg, outside ±{band_abs / DEG:g} deg')
        elif d.get('samples', 0) >= 3 and not _settled(d.get('settling_time_1deg_s'), m):
            into.append(f'not settled: outside ±{band_abs / DEG:g} deg in the last '
                        f'{100 * SSE_FRACTION:.0f} % of the step')
    if truth_problems:
        problems.append('true rotation (sim/state): ' + ', '.join(truth_problems))
    m['problems'] = problems
    m['ok'] = not problems


def _settled(t_settle, m: dict) -> bool:
    """Settled within the band for (at least) the last SSE_FRACTION of the segment: a
    settling time that falls in the segment's last few samples (an oscillation that
    happens to be near a zero crossing when the hold ends) is not settling."""
    if t_settle is None:
        return False
    span = float(m.get('t_end_s', 0.0)) - float(m.get('t_start_s', 0.0))
    return not (span > 0.0 and t_settle > (1.0 - SSE_FRACTION) * span + 1e-9)


def truth_metrics(t, y, t_start: float, t_end: float, target: float, y0: float, kind: str,
                  t_reached: float | None, band_abs: float = SETTLE_ABS) -> dict:
    """The judged figures of one step on the simulator's true rotation (sim/state)."""
    m = step_metrics(t, y, t_start, t_end, target, y0=y0, kind=kind, t_reached=t_reached, band_abs=band_abs)
    return {k: m.get(k) for k in ('settling_time_1deg_s', 'steady_state_error_rad', 'overshoot_pct',
                                  'oscillation', 'samples')}


def _settling(T, yn, threshold: float):
    """First time after which |yn − 1| < threshold until the end (None if never)."""
    return step_metrics_core.settling_time(T, np.abs(yn - 1.0), threshold)


def _step_info(yn, T) -> dict:
    """Rise time (10-90 %) and overshoot of a normalised response (final value 1), from
    free_control.step_metrics (python-control ``step_info`` definitions; None: never at 90 %)."""
    rise = step_metrics_core.rise_time(T, yn, RISE_LIMITS)
    return {'rise': float(rise) if math.isfinite(rise) else None, 'overshoot': step_metrics_core.overshoot(yn)}


def tracking_metrics(t, y, t_ref, ref, t_start: float | None = None, t_end: float | None = None) -> dict:
    """RMS and max |φ − φ_d| over [t_start, t_end] at the rotation samples (ZOH reference)."""
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if t.size == 0 or len(t_ref) == 0:
        return {'rms_error_rad': None, 'max_abs_error_rad': None, 'samples': 0}
    a = float(t_ref[0]) if t_start is None else t_start
    b = float(t[-1]) if t_end is None else t_end
    m = (t >= a) & (t <= b)
    err = y[m] - zoh(t_ref, ref, t[m])
    err = err[np.isfinite(err)]
    if err.size == 0:
        return {'rms_error_rad': None, 'max_abs_error_rad': None, 'samples': 0}
    return {'rms_error_rad': float(np.sqrt(np.mean(err ** 2))), 'max_abs_error_rad': float(np.max(np.abs(err))),
            't_start_s': a, 't_end_s': b, 'samples': int(err.size)}


# ---------------------------------------------------------------------------- whole runs
def experiment_time_zero(bag) -> float:
    """Time (on the bag's time base) of the experiment's zero.

    The experiment runner stamps each rotation_trajectory command with t0 + start; the
    first command therefore gives t0 (an open-loop run: its pressure_schedule program,
    stamped t0).  Otherwise: 0 for sim-time bags (lockstep), else the earliest sample."""
    td = bag.topic('rotation_trajectory')
    cmds = (bag.meta or {}).get('commands') if isinstance(bag.meta, dict) else None
    if td is None or not len(td):
        td, cmds = bag.topic('pressure_schedule'), None
    if td is not None and len(td) and td.time_source == 'header':
        start0 = 0.0
        if cmds:
            try:
                start0 = float(cmds[0].get('start', 0.0))
            except (AttributeError, TypeError, ValueError):
                start0 = 0.0
        return float(td.t[0]) - start0
    t0 = bag.start_time()
    return 0.0 if t0 < 1e6 else t0


def run_metrics(bag) -> dict:
    """All metrics of one run (BagData from free_analysis.bag.reader.read_bag)."""
    from free_analysis.signals import extension_signal, pressure_signal, rotation_signal, true_rotation_signal
    meta = bag.meta if isinstance(bag.meta, dict) else {}
    t_zero = experiment_time_zero(bag)
    rot = rotation_signal(bag)
    truth = true_rotation_signal(bag)
    if truth is not None and rot is not None and truth[2] == rot[2]:
        truth = None                # the judged rotation is the truth already
    refd = bag.topic('reference')
    cmd = pressure_signal(bag, 'pressure_cmd')
    meas = pressure_signal(bag, 'pressure')
    ext = extension_signal(bag)
    p_max = meta.get('p_max')
    try:
        p_max = float(p_max) if p_max is not None else None
    except (TypeError, ValueError):
        p_max = None
    out: dict = {
        'experiment': meta.get('experiment'), 'kind': meta.get('kind'), 'channel': meta.get('channel'),
        'params_set': meta.get('params_set'), 'gains': meta.get('gains'), 'clock_mode': meta.get('clock_mode'),
        'time_zero_s': t_zero, 'rotation_source': rot[2] if rot else None,
        'steps': [], 'tracking': None, 'pressure': {}, 'extension': None,
    }
    t_all = [td.t for td in bag.values() if len(td)]
    out['duration_s'] = float(max(x[-1] for x in t_all) - min(x[0] for x in t_all)) if t_all else 0.0
    out['topics'] = {name: _topic_stats(td) for name, td in bag.items()}
    if cmd is not None:
        pc = cmd[1]
        out['pressure']['cmd_max_pa'] = float(np.max(pc))
        out['pressure']['cmd_min_pa'] = float(np.min(pc))
    if meas is not None:
        out['pressure']['measured_max_pa'] = float(np.max(meas[1]))
    if p_max is not None:
        out['pressure']['p_max_pa'] = p_max
        if cmd is not None:
            n_over = int(np.sum(cmd[1] > p_max * (1 + 1e-9) + 1e-9))
            out['pressure']['cmd_samples_above_p_max'] = n_over
            out['pressure']['cmd_within_p_max'] = n_over == 0
    if ext is not None:
        out['extension'] = {'min_m': float(np.min(ext[1])), 'max_m': float(np.max(ext[1])), 'source': ext[2]}
    if rot is None:
        out['note'] = 'no rotation signal in the bag (rotation, sim/state or imu/data)'
        return out
    t_y, y = rot[0] - t_zero, rot[1]
    if refd is None or not len(refd) or 'rotation' not in refd:
        out['note'] = 'no reference topic: step metrics need the controller reference'
        return out
    t_r, r = refd.t - t_zero, refd['rotation']
    segs = segment_reference(t_r, r)
    first = initial_segment(t_r, r, t_y, y)
    if first is not None:
        first.t_end = segs[0].t_start if segs else float(t_r[-1])
        segs = [first] + segs
    tp = (cmd[0] - t_zero, cmd[1]) if cmd is not None else (None, None)
    tm = (meas[0] - t_zero, meas[1]) if meas is not None else (None, None)
    ends = scheduled_ends(meta)
    if ends:
        out['scheduled_duration_s'] = ends[-1]
    data_end = float(t_y[-1])
    tol = _end_tolerance(t_y)
    for k, sg in enumerate(segs):
        y0 = float(zoh(t_y, y, sg.t_start))
        m = step_metrics(t_y, y, sg.t_start, sg.t_end, sg.value_to, y0=y0, t_p=tp[0], p_cmd=tp[1],
                         t_pm=tm[0], p_meas=tm[1], kind=sg.kind, t_reached=sg.t_reached)
        m['index'] = k + 1
        m['reference_from_rad'] = sg.value_from
        mark_truncated(m, sg.t_start, min(sg.t_end, data_end), ends, tol)
        if truth is not None:
            tt_ = truth[0] - t_zero
            m['truth'] = truth_metrics(tt_, truth[1], sg.t_start, sg.t_end, sg.value_to,
                                       float(zoh(tt_, truth[1], sg.t_start)), sg.kind, sg.t_reached)
            if m['truncated']:
                m['truth']['settling_time_1deg_s'] = m['truth']['steady_state_error_rad'] = None
        judge_step(m)
        if sg.kind == 'move':
            m['tracking'] = tracking_metrics(t_y, y, t_r, r, sg.t_start, sg.t_end)
        out['steps'].append(m)
    out['tracking'] = tracking_metrics(t_y, y, t_r, r, float(t_r[0]), float(t_y[-1]))
    out['truncated_steps'] = [m['index'] for m in out['steps'] if m.get('truncated')]
    out['truth_source'] = truth[2] if truth is not None else None
    out['summary'] = [f'step {m["index"]}: {"; ".join(m["problems"])}' for m in out['steps']
                      if m.get('ok') is False]
    out['all_steps_ok'] = bool(out['steps']) and all(m.get('ok') for m in out['steps'])
    return out


# ---------------------------------------------------------------------------- cut-short runs
def scheduled_ends(meta: dict) -> list:
    """Experiment times (s) at which the scheduled segments end: each command's start after
    the first, then the run's ``duration`` -- from the run metadata (empty: no schedule)."""
    cmds = meta.get('commands') if isinstance(meta, dict) else None
    try:
        starts = sorted(float(c['start']) for c in cmds or [])
        dur = float(meta['duration']) if meta.get('duration') is not None else None
    except (KeyError, TypeError, ValueError, AttributeError):
        return []
    if dur is None or not math.isfinite(dur):
        return []
    return [x for x in starts[1:] if x < dur] + [dur]


def _end_tolerance(t) -> float:
    """How much earlier than scheduled a segment may end and still be whole: a few sample
    periods (the last sample is one period before the end), at least 50 ms."""
    dt = float(np.median(np.diff(t))) if len(t) > 2 else 0.0
    return max(0.05, 5.0 * dt if math.isfinite(dt) else 0.0)


def mark_truncated(m: dict, t_start: float, t_data_end: float, ends: list, tol: float) -> None:
    """A segment whose data end before its scheduled end (simulator killed, run stopped):
    ``truncated: true`` and no settling time / steady-state error (not available -- the
    response may still have left the band in the part that is missing)."""
    sched = next((e for e in ends if e > t_start + tol), None)
    m['scheduled_end_s'] = sched
    m['truncated'] = bool(sched is not None and t_data_end < sched - tol)
    if m['truncated']:
        m['data_end_s'] = t_data_end
        for key in ('settling_time_s', 'settling_time_1deg_s', 'steady_state_error_rad'):
            m[key] = None
        m['reached'] = None


def _topic_stats(td) -> dict:
    n = len(td)
    d = {'type': td.msgtype, 'count': n, 'time_source': td.time_source}
    if n >= 2:
        span = float(td.t[-1] - td.t[0])
        d['rate_hz'] = (n - 1) / span if span > 0 else None
    return d
