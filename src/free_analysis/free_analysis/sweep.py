"""Static pressure sweep (thesis Sec. 6.1, Figs. 6.1-6.5): schedule and statistics. No rclpy.

The experiment: ramp the pressure 0 → p_max → 0 in equal steps, hold each level, repeat;
report mean ± std of rotation and elongation per pressure level, separately for the
loading (up) and unloading (down) branch -- the difference is the hysteresis.  The thesis
measured each FREE twice "by ramping up the pressure and then back down" at 0-10 psi and
plotted the averages with standard-deviation bars.

* :func:`sweep_schedule` -- the command sequence for the experiment runner (open loop:
  publish ``pressure_cmd`` = level from each time on).
* :func:`sweep_statistics` -- per-level statistics from a recorded bag (BagData).
* :func:`plot_sweep` -- Fig. 6.1-style plot.
"""
from __future__ import annotations

import math

import numpy as np

from free_common.units import PSI


def sweep_levels(p_max: float, n_steps: int) -> list[float]:
    """Pressure levels of one up-down cycle: 0, p_max/n, ..., p_max, ..., p_max/n, 0."""
    if not (math.isfinite(p_max) and p_max > 0):
        raise ValueError(f'p_max must be > 0 Pa, got {p_max!r}')
    n_steps = int(n_steps)
    if n_steps < 1:
        raise ValueError(f'n_steps must be >= 1, got {n_steps!r}')
    up = [p_max * k / n_steps for k in range(n_steps + 1)]
    return up + up[-2::-1]


def sweep_schedule(p_max: float, n_steps: int, hold_s: float, repeats: int = 1) -> list[tuple[float, float]]:
    """[(t, pressure_pa), ...]: from time t on, command pressure_pa (held ``hold_s``).

    One cycle is 0 → p_max → 0 in ``n_steps`` equal steps each way; later cycles do not
    repeat the 0 level the previous one ended on.  The run lasts ``len(schedule) * hold_s``
    (see :func:`sweep_duration`); the last level is 0 Pa (vented)."""
    if not (math.isfinite(hold_s) and hold_s > 0):
        raise ValueError(f'hold_s must be > 0 s, got {hold_s!r}')
    repeats = int(repeats)
    if repeats < 1:
        raise ValueError(f'repeats must be >= 1, got {repeats!r}')
    cycle = sweep_levels(p_max, n_steps)
    seq = list(cycle)
    for _ in range(repeats - 1):
        seq += cycle[1:]
    return [(i * float(hold_s), float(p)) for i, p in enumerate(seq)]


def sweep_duration(schedule, hold_s: float) -> float:
    return len(schedule) * float(hold_s)


def pressure_at(schedule, t: float) -> float:
    """Commanded pressure at time t (zero-order hold of the schedule; 0 before it starts)."""
    p = 0.0
    for ts, ps in schedule:
        if ts <= t:
            p = ps
        else:
            break
    return p


def find_holds(t, p_cmd, rel_tol: float = 1e-3) -> list[dict]:
    """Constant-command intervals [t_start, t_end) of a pressure_cmd signal with their direction."""
    t = np.asarray(t, float)
    p = np.asarray(p_cmd, float)
    if t.size == 0:
        return []
    tol = rel_tol * max(float(np.max(np.abs(p))), 1.0)
    cuts = np.nonzero(np.abs(np.diff(p)) > tol)[0] + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [t.size]])
    holds = []
    prev = None
    for a, b in zip(starts, ends):
        level = float(np.median(p[a:b]))
        if prev is None:
            direction = 'up'
        else:
            direction = 'up' if level > prev + tol else 'down' if level < prev - tol else 'same'
        t_end = float(t[b]) if b < t.size else float(t[-1]) + 1e-9   # half-open [start, end)
        holds.append({'t_start_s': float(t[a]), 't_end_s': t_end, 'pressure_cmd_pa': level,
                      'direction': direction})
        prev = level
    return holds


def _stats(t, x, a, b):
    if x is None:
        return None, None, 0
    m = (x[0] >= a) & (x[0] < b)
    v = x[1][m]
    if v.size == 0:
        return None, None, 0
    return float(np.mean(v)), float(np.std(v)), int(v.size)


MIN_HOLD_FRACTION = 0.5     # a hold shorter than half the median hold was cut short
DRIFT_FRACTION = 0.02       # drift over the averaging window > 2 % of the sweep's range: unsettled


def _unsettled(h: dict, signals: dict, median_len: float, ranges: dict) -> str | None:
    """Why hold ``h`` is not a static level (None: it is one).

    * shorter than ``MIN_HOLD_FRACTION`` of the median hold (the run stopped in it, or a
      command was replaced early): its window holds the transient, not the static value;
    * a signal drifts over the averaging window by more than ``DRIFT_FRACTION`` of its
      range over the whole sweep: |mean of the window's last quarter − mean of its first
      quarter| (robust to sensor noise, unlike max − min), with a noise allowance of
      4 standard errors of those means."""
    length = h['t_end_s'] - h['t_start_s']
    a, b = h['window_s']
    why = []
    if median_len > 0 and length < MIN_HOLD_FRACTION * median_len:
        why.append(f'{length:.2f} s long (the median hold is {median_len:.2f} s)')
    for key, (sig, unit, scale) in signals.items():
        if sig is None:
            continue
        m = (sig[0] >= h['t_start_s']) & (sig[0] < h['t_end_s'])
        spread = float(np.ptp(sig[1][m])) if m.any() else 0.0
        w = sig[1][(sig[0] >= a) & (sig[0] < b)]
        if w.size >= 8:
            q = max(2, w.size // 4)
            drift = abs(float(np.mean(w[-q:]) - np.mean(w[:q])))
            noise = 4.0 * float(np.std(np.diff(w))) / math.sqrt(q)   # 4 standard errors (white noise)
            if drift > DRIFT_FRACTION * ranges.get(key, 0.0) + noise and ranges.get(key, 0.0) > 0:
                why.append(f'{key} drifts {drift * scale:.3g}{unit} over its averaging window '
                           f'(spread {spread * scale:.3g}{unit} over the hold)')
                continue
        if why and not any(key in x for x in why):
            why.append(f'{key} spread {spread * scale:.3g}{unit} over the hold')
    return '; '.join(why) if why else None


def sweep_statistics(bag, settle_fraction: float = 0.5, settle_s: float | None = None,
                     level_tol: float = 0.01) -> dict:
    """Per-level statistics of a static sweep bag (BagData).

    Each hold of ``pressure_cmd`` contributes the mean (and within-hold std) of rotation,
    elongation and measured pressure over its settled part: the last ``1 - settle_fraction``
    of the hold, or everything after ``settle_s`` seconds when given.  Holds are grouped by
    level (within ``level_tol`` of p_max) and direction; ``*_mean`` is the mean of the hold
    means, ``*_std`` their standard deviation across repetitions (the thesis's error bars)
    or, for a single hold, the within-hold standard deviation (sensor noise).
    The top level belongs to the up branch; the ``combined`` rows pool both directions.
    A hold that is not a static level (:func:`_unsettled`: cut short, or still drifting)
    is left out of the statistics: ``rejected: <why>`` on the hold, and listed (with
    ``index``, level, duration and reason) in ``rejected_holds``.
    """
    from free_analysis.signals import extension_signal, pressure_signal, rotation_signal
    cmd = pressure_signal(bag, 'pressure_cmd')
    if cmd is None:
        raise ValueError('the bag has no pressure_cmd topic: not a sweep recording')
    # a camera run (camera: true) measures with the camera, as the thesis's Fig. 4.10 photos
    rot = rotation_signal(bag, prefer=('camera/rotation', 'rotation', 'sim/state', 'imu/data'))
    ext = extension_signal(bag)
    meas = pressure_signal(bag, 'pressure')
    holds = find_holds(cmd[0], cmd[1])
    p_top = max(h['pressure_cmd_pa'] for h in holds) if holds else 0.0
    for h in holds:
        a, b = h['t_start_s'], h['t_end_s']
        a = a + settle_s if settle_s is not None else a + settle_fraction * (b - a)
        h['window_s'] = [a, b]
        for key, sig in (('rotation', rot), ('extension', ext), ('pressure', meas)):
            mu, sd, n = _stats(None, None if sig is None else (sig[0], sig[1]), a, b)
            h[f'{key}_mean'], h[f'{key}_std'], h[f'{key}_samples'] = mu, sd, n
        if h['direction'] == 'same':
            h['direction'] = 'up'
        if abs(h['pressure_cmd_pa'] - p_top) <= level_tol * max(p_top, 1.0):
            h['direction'] = 'up'
    tol = level_tol * max(p_top, 1.0)
    lengths = [h['t_end_s'] - h['t_start_s'] for h in holds]
    median_len = float(np.median(lengths)) if lengths else 0.0
    ranges = {}
    for key in ('rotation', 'extension'):
        means = [h[f'{key}_mean'] for h in holds if h[f'{key}_mean'] is not None]
        ranges[key] = float(np.ptp(means)) if len(means) > 1 else 0.0
    signals = {'rotation': (rot, ' deg', 180.0 / math.pi), 'extension': (ext, ' mm', 1e3)}
    rejected = []
    for i, h in enumerate(holds):
        why = _unsettled(h, signals, median_len, ranges)
        if why:
            h['rejected'] = why
            rejected.append({'index': i + 1, 'pressure_cmd_pa': h['pressure_cmd_pa'], 'direction': h['direction'],
                             'duration_s': h['t_end_s'] - h['t_start_s'], 'reason': why})

    def group(direction):
        rows = []
        for h in holds:
            if h.get('rejected') or (direction is not None and h['direction'] != direction):
                continue
            for r in rows:
                if abs(r['pressure_cmd_pa'] - h['pressure_cmd_pa']) <= tol:
                    r['_holds'].append(h)
                    break
            else:
                rows.append({'pressure_cmd_pa': h['pressure_cmd_pa'], 'direction': direction or 'both',
                             '_holds': [h]})
        out = []
        for r in sorted(rows, key=lambda r: r['pressure_cmd_pa']):
            hs = r.pop('_holds')
            r['n_holds'] = len(hs)
            for key in ('rotation', 'extension', 'pressure'):
                means = [h[f'{key}_mean'] for h in hs if h[f'{key}_mean'] is not None]
                if not means:
                    r[f'{key}_mean'] = r[f'{key}_std'] = None
                    continue
                r[f'{key}_mean'] = float(np.mean(means))
                r[f'{key}_std'] = float(np.std(means, ddof=1)) if len(means) > 1 else \
                    float(hs[0][f'{key}_std'] or 0.0)
            out.append(r)
        return out

    up, down, both = group('up'), group('down'), group(None)
    hyst = {}
    for key in ('rotation', 'extension'):
        diffs = []
        for u in up:
            for d in down:
                if abs(u['pressure_cmd_pa'] - d['pressure_cmd_pa']) <= tol and u[f'{key}_mean'] is not None \
                        and d[f'{key}_mean'] is not None:
                    diffs.append((u['pressure_cmd_pa'], d[f'{key}_mean'] - u[f'{key}_mean']))
        if diffs:
            k = int(np.argmax([abs(x[1]) for x in diffs]))
            hyst[key] = {'max_abs_down_minus_up': abs(diffs[k][1]), 'at_pressure_pa': diffs[k][0],
                         'per_level': [{'pressure_cmd_pa': p, 'down_minus_up': v} for p, v in diffs]}
    return {'up': up, 'down': down, 'combined': both, 'hysteresis': hyst, 'holds': holds,
            'rejected_holds': rejected,
            'rotation_source': rot[2] if rot else None, 'extension_source': ext[2] if ext else None,
            'settle_fraction': settle_fraction, 'settle_s': settle_s}


def rejected_lines(st: dict) -> list[str]:
    """One line per hold left out of the statistics: which hold, its level, duration, why."""
    return [f'hold {r["index"]} ({r["pressure_cmd_pa"] / PSI:.2f} psi, {r["direction"]}, '
            f'{r["duration_s"]:.2f} s) rejected, not settled: {r["reason"]}' for r in st.get('rejected_holds') or []]


def plot_sweep(stats: dict, png, title: str = '') -> None:
    """Rotation and elongation vs pressure with std error bars, up and down (Figs. 6.1-6.5)."""
    from free_analysis.outputs import new_figure, save_figure
    fig, axes = new_figure(2, size=(11.0, 4.4))
    ax_r, ax_s = axes[0]
    for branch, marker, color in (('up', 'o-', 'C0'), ('down', 's--', 'C1')):
        rows = stats.get(branch) or []
        if not rows:
            continue
        p = np.array([r['pressure_cmd_pa'] for r in rows]) / PSI
        for ax, key, scale in ((ax_r, 'rotation', 180 / math.pi), (ax_s, 'extension', 1000.0)):
            mu = np.array([np.nan if r[f'{key}_mean'] is None else r[f'{key}_mean'] for r in rows]) * scale
            sd = np.array([np.nan if r[f'{key}_std'] is None else r[f'{key}_std'] for r in rows]) * scale
            if np.isfinite(mu).any():
                ax.errorbar(p, mu, yerr=sd, fmt=marker, color=color, capsize=3, label=f'pressure {branch}')
    ax_r.set_ylabel('Rotation (°)')
    ax_s.set_ylabel('Elongation (mm)')
    for ax in (ax_r, ax_s):
        ax.set_xlabel('Pressure (psi)')
        ax.grid(True, alpha=0.4)
        ax.legend(loc='best', fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, png)
