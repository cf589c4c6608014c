"""``./free compare A B``: overlay two runs and their normalised RMSD (thesis Eq. 6.3).

Typical uses: rig vs simulation of the same experiment (thesis Figs. 6.16/6.17: "RMSD
4 % / 3 % over the total duration of the maneuver"), or a run before vs after a change.

Both runs are put on their experiment time (t = 0 at the first command, see
``metrics.experiment_time_zero``) and resampled by linear interpolation onto one uniform
grid over the overlap of the two runs (step = the finer of the two median sample
periods).  A is the reference ("experiment" in Eq. 6.3, X_max = max |A|), B the
comparison.  No rclpy.
"""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from free_analysis.bag.data import BagError
from free_analysis.bag.paths import find_bag
from free_analysis.bag.reader import read_bag
from free_analysis.metrics import DEG, experiment_time_zero, interp, rmsd_normalised
from free_analysis.outputs import clean_json, new_figure, save_figure, write_json
from free_analysis.report import output_dir
from free_analysis.signals import extension_signal, pressure_signal, rotation_signal
from free_common.units import PSI


def _median_dt(t) -> float:
    d = np.diff(np.asarray(t, float))
    d = d[d > 0]
    return float(np.median(d)) if d.size else float('nan')


def common_grid(ta, tb, dt: float | None = None) -> np.ndarray:
    """Uniform grid over the overlap of two sample-time arrays."""
    a0, a1 = float(ta[0]), float(ta[-1])
    b0, b1 = float(tb[0]), float(tb[-1])
    lo, hi = max(a0, b0), min(a1, b1)
    if not hi > lo:
        return np.zeros(0)
    if dt is None:
        dt = np.nanmin([_median_dt(ta), _median_dt(tb)])
    if not np.isfinite(dt) or dt <= 0:
        dt = (hi - lo) / 1000.0
    n = int(np.floor((hi - lo) / dt + 1e-6)) + 1
    return np.minimum(lo + dt * np.arange(n), hi)


def compare_signals(ta, xa, tb, xb, dt: float | None = None) -> dict:
    """RMSD (Eq. 6.3, A as the measured data) of two signals on a common grid."""
    grid = common_grid(ta, tb, dt)
    if grid.size < 2:
        return {'rmsd': None, 'samples': 0, 'note': 'the two runs do not overlap in time'}
    a = interp(ta, xa, grid)
    b = interp(tb, xb, grid)
    ok = np.isfinite(a) & np.isfinite(b)
    err = (a - b)[ok]
    return {'rmsd': rmsd_normalised(a, b), 'x_max': float(np.max(np.abs(a[ok]))) if ok.any() else None,
            'rms_diff': float(np.sqrt(np.mean(err ** 2))) if err.size else None,
            'max_abs_diff': float(np.max(np.abs(err))) if err.size else None,
            'samples': int(ok.sum()), 't_start_s': float(grid[0]), 't_end_s': float(grid[-1]),
            'dt_s': float(grid[1] - grid[0])}


def _shift(sig, t0):
    return None if sig is None else (sig[0] - t0, sig[1], sig[2])


def compare_runs(a, b, out_dir=None, plot: bool = True, dt: float | None = None) -> dict:
    """Compare runs/bags ``a`` (reference) and ``b``; write compare.json/.png; return the result.

    Raises :class:`BagError` when a bag has no messages or no signal can be compared (the
    command then exits 1 with that line); two runs of different experiments are compared
    with a warning."""
    bag_a, bag_b = read_bag(find_bag(a)), read_bag(find_bag(b))
    for label, path, bag in (('A', a, bag_a), ('B', b, bag_b)):
        if not sum(len(td) for td in bag.values()):
            raise BagError(f'{label} ({find_bag(path)}) has 0 messages: nothing to compare')
    za, zb = experiment_time_zero(bag_a), experiment_time_zero(bag_b)
    res = {'a': str(find_bag(a)), 'b': str(find_bag(b)),
           'a_experiment': bag_a.meta.get('experiment'), 'b_experiment': bag_b.meta.get('experiment'),
           'definition': 'thesis Eq. (6.3): sqrt(mean(((A-B)/max|A|)^2)), A = first run',
           'warnings': [f'A: {w}' for w in bag_a.warnings] + [f'B: {w}' for w in bag_b.warnings]}
    ea, eb = res['a_experiment'], res['b_experiment']
    if ea and eb and ea != eb:
        res['warnings'].insert(0, f'A is a run of {ea}, B of {eb}: different experiments (different commands), '
                                  'the RMSD compares unlike manoeuvres')
    sig = {}
    for name, getter in (('rotation', rotation_signal), ('elongation', extension_signal)):
        sa, sb = _shift(getter(bag_a), za), _shift(getter(bag_b), zb)
        sig[name] = (sa, sb)
        if sa is None or sb is None:
            res[name] = {'rmsd': None, 'note': f'{name} missing in ' + ('A' if sa is None else 'B')}
            continue
        res[name] = compare_signals(sa[0], sa[1], sb[0], sb[1], dt)
        res[name]['a_source'], res[name]['b_source'] = sa[2], sb[2]
    pa, pb = _shift(pressure_signal(bag_a), za), _shift(pressure_signal(bag_b), zb)
    if pa is not None and pb is not None:
        res['pressure'] = compare_signals(pa[0], pa[1], pb[0], pb[1], dt)
    if all((res.get(n) or {}).get('rmsd') is None for n in ('rotation', 'elongation', 'pressure')):
        why = '; '.join(f'{n}: {res[n]["note"]}' for n in ('rotation', 'elongation') if res[n].get('note'))
        raise BagError(f'nothing to compare between A and B ({why or "no common signal"})')
    out = output_dir(a, out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f'compare-vs-{_label(b)}'
    files = {'json': str(out / f'{stem}.json')}
    if plot:
        try:
            _plot(bag_a, bag_b, za, zb, sig, (pa, pb), res, out / f'{stem}.png')
            files['plot'] = str(out / f'{stem}.png')
        except Exception as exc:  # noqa: BLE001
            res['warnings'].append(f'plot failed: {exc}')
    res['files'] = files
    write_json(out / f'{stem}.json', res)
    return res


def _label(path) -> str:
    p = find_bag(path)
    p = p.parent if p.name in ('bag',) or p.is_file() else p
    return p.name.replace(' ', '_') or 'B'


def _plot(bag_a, bag_b, za, zb, sig, pres, res, png):
    fig, axes = new_figure(3)
    ax_r, ax_s, ax_p = axes[0]
    for bag, z, lab, ls in ((bag_a, za, 'A', '-'), (bag_b, zb, 'B', '--')):
        ref = bag.topic('reference')
        if ref is not None and len(ref) and 'rotation' in ref:
            ax_r.plot(ref.t - z, np.degrees(ref['rotation']), color='red', ls=ls, lw=0.8, label=f'{lab} reference')
    for (sa, sb), ax, scale in ((sig['rotation'], ax_r, 1 / DEG), (sig['elongation'], ax_s, 1000.0)):
        if sa is not None:
            ax.plot(sa[0], sa[1] * scale, color='C0', lw=1.5, label='A')
        if sb is not None:
            ax.plot(sb[0], sb[1] * scale, color='C1', ls='--', lw=1.5, label='B')
    for s, lab, ls in ((pres[0], 'A', '-'), (pres[1], 'B', '--')):
        if s is not None:
            ax_p.plot(s[0], s[1] / PSI, ls=ls, lw=1.2, label=f'{lab} pressure')
    r = res.get('rotation', {}).get('rmsd')
    e = res.get('elongation', {}).get('rmsd')
    ax_r.set_title('rotation' + (f'  RMSD {100 * r:.1f} %' if r is not None else ''))
    ax_s.set_title('elongation' + (f'  RMSD {100 * e:.1f} %' if e is not None else ''))
    ax_r.set_ylabel('Rotation (°)')
    ax_s.set_ylabel('Elongation (mm)')
    ax_p.set_ylabel('Pressure (psi)')
    for ax in axes[0]:
        ax.set_xlabel('Time (s)')
        ax.grid(True, alpha=0.4)
        ax.legend(loc='best', fontsize=8)
    fig.suptitle(f'A: {res["a"]}\nB: {res["b"]}', fontsize=9)
    fig.tight_layout()
    save_figure(fig, png)


def format_compare(res: dict) -> str:
    lines = [f'A: {res["a"]}', f'B: {res["b"]}']
    for name in ('rotation', 'elongation', 'pressure'):
        r = res.get(name)
        if not r:
            continue
        if r.get('rmsd') is None:
            lines.append(f'{name:<10} RMSD -    ({r.get("note", "")})')
        else:
            unit, scale = {'rotation': ('°', 1 / DEG), 'elongation': ('mm', 1000.0), 'pressure': ('kPa', 1e-3)}[name]
            lines.append(f'{name:<10} RMSD {100 * r["rmsd"]:6.2f} %  '
                         f'(Eq. 6.3; max |A| {r["x_max"] * scale:.3g} {unit}, '
                         f'max |A-B| {r["max_abs_diff"] * scale:.3g} {unit}, {r["samples"]} samples)')
    for w in res.get('warnings', []):
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free compare', description=__doc__.split('\n')[0])
    ap.add_argument('a', help='reference run (run dir or bag)')
    ap.add_argument('b', help='run to compare with A')
    ap.add_argument('--out', help='output directory (default: run directory of A)')
    ap.add_argument('--dt', type=float, help='common time step, s (default: finer median period)')
    ap.add_argument('--json', action='store_true')
    ap.add_argument('--no-plot', action='store_true')
    a = ap.parse_args(argv)
    try:
        res = compare_runs(a.a, a.b, a.out, plot=not a.no_plot, dt=a.dt)
    except (BagError, OSError) as exc:
        print(f'compare: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(clean_json(res), indent=1) if a.json else format_compare(res))
    return 0


if __name__ == '__main__':
    sys.exit(main())
