"""``./free report RUN_OR_BAG``: metrics.json and plot.png re-derived from the bag alone.

Rig bags and simulated bags get the same report.  The plot follows the thesis figures
(Figs. 6.16-6.18 and App. C): rotation vs reference, elongation and pressure vs time.

A static pressure sweep (run metadata ``kind: sweep``, or ``sweep=True``) is reported as
per-level statistics instead of step metrics (``metrics['sweep']``, see
:func:`free_analysis.sweep.sweep_statistics`): ``plot.png`` is then rotation and elongation
vs pressure with std error bars, up and down (thesis Figs. 6.1-6.5), and the time series
goes to ``timeseries.png``.

Output directory: ``out_dir`` if given; else the run directory (the directory holding
``bag/``); for a stand-alone bag directory, the bag directory itself.
No rclpy; matplotlib is used through the Agg canvas (no GUI, no global backend change).
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from free_analysis.bag.data import BagError
from free_analysis.bag.paths import find_bag
from free_analysis.bag.reader import read_bag
from free_analysis.metrics import DEG, experiment_time_zero, run_metrics
from free_analysis.outputs import clean_json, decimate, new_figure, save_figure, write_json  # noqa: F401
from free_analysis.signals import (
    COMPRESSED_IMAGES,
    camera_imu_fused,
    extension_signal,
    pressure_signal,
    rotation_signal,
)
from free_common.units import PSI

SCHEMA = 'free_bench.metrics/1'


def output_dir(path, out_dir=None) -> Path:
    if out_dir is not None:
        return Path(out_dir)
    p = Path(path).expanduser()
    if p.is_dir() and (p / 'bag').is_dir():
        return p
    bag = find_bag(p)
    bag_dir = bag if bag.is_dir() else bag.parent
    return bag_dir.parent if bag_dir.name == 'bag' else bag_dir


def report_run(path, out_dir=None, plot: bool = True, sweep: bool | None = None, on_metrics=None) -> dict:
    """Compute the run's metrics from its bag, write metrics.json (+ plot.png); return the metrics.

    ``path``: a run directory (containing ``bag/``) or a bag (directory or file).  A damaged
    bag gives a partial report (``partial: true`` and ``warnings``); an unreadable one
    raises :class:`free_analysis.bag.data.BagError`.  ``sweep``: report as a static sweep
    (None: when the run metadata says ``kind: sweep``).  ``on_metrics(metrics)``: called once
    the metrics are computed, before the plots are drawn (the experiment prints its table
    then: drawing the PNGs takes longer than computing what they show).
    """
    bag_path = find_bag(path)
    out = output_dir(path, out_dir)
    bag = read_bag(bag_path)
    if not any(len(td) for td in bag.values()):
        raise BagError(f'{bag_path}: the bag holds no messages')
    metrics = {'schema': SCHEMA, 'bag': str(bag_path), 'storage': bag.storage}
    metrics.update(run_metrics(bag))
    metrics['p_max_pa'] = metrics['pressure'].get('p_max_pa')
    metrics['partial'] = bool(bag.truncated) or bool(metrics.get('truncated_steps'))
    metrics['warnings'] = list(bag.warnings)
    if sweep is None:
        sweep = metrics.get('kind') == 'sweep'
    if sweep:
        _add_sweep(bag, metrics)
    out.mkdir(parents=True, exist_ok=True)
    files = {'metrics': str(out / 'metrics.json')}
    if on_metrics is not None:
        on_metrics(metrics)
    if plot:
        plots = [('plot', plot_run)]
        if metrics.get('sweep'):
            plots = [('plot', _plot_sweep), ('timeseries', plot_run)]
        td = bag.topic(COMPRESSED_IMAGES)
        if td is not None and len(td):
            plots.append(('frames', plot_frames))
        for key, fn in plots:
            png = out / f'{key}.png'
            try:
                fn(bag, metrics, png)
                files[key] = str(png)
            except Exception as exc:  # noqa: BLE001 - a plotting problem must not lose the metrics
                metrics['warnings'].append(f'{key} plot failed: {exc}')
    metrics['files'] = files
    write_json(out / 'metrics.json', metrics)
    return metrics


def _add_sweep(bag, metrics: dict) -> None:
    """Per-level sweep statistics (``metrics['sweep']``) in place of step metrics."""
    from free_analysis.sweep import sweep_statistics
    meta = bag.meta if isinstance(bag.meta, dict) else {}
    settings = meta.get('sweep') if isinstance(meta.get('sweep'), dict) else {}
    try:
        sf = float(settings.get('settle_fraction', 0.5))
    except (TypeError, ValueError):
        sf = 0.5
    try:
        metrics['sweep'] = sweep_statistics(bag, settle_fraction=sf)
    except ValueError as exc:       # e.g. no pressure_cmd: keep the rest of the report
        metrics['sweep'] = None
        metrics['warnings'].append(f'sweep statistics failed: {exc}')
        return
    metrics['sweep']['settings'] = settings
    if str(metrics.get('note', '')).startswith('no reference topic'):
        metrics.pop('note')         # expected: an open-loop sweep has no controller reference


def _plot_sweep(bag, metrics: dict, png: Path) -> None:
    from free_analysis.sweep import plot_sweep
    title = metrics.get('experiment') or Path(str(metrics.get('bag', ''))).name
    st = metrics['sweep']
    if st.get('rotation_source'):
        title += f'   (rotation: {st["rotation_source"]})'
    plot_sweep(st, png, title)


def _psi_axis(ax):
    ax.secondary_yaxis('right', functions=(lambda p: p * PSI / 1000.0, lambda k: k * 1000.0 / PSI)) \
        .set_ylabel('kPa')


def plot_run(bag, metrics: dict, png: Path) -> None:
    """Rotation vs reference, elongation and pressure vs time (thesis Fig. 6.16 layout)."""
    t0 = metrics.get('time_zero_s', experiment_time_zero(bag)) or 0.0
    fig, axes = new_figure(3)
    ax_r, ax_s, ax_p = axes[0]
    rot = rotation_signal(bag)
    ref = bag.topic('reference')
    if ref is not None and len(ref) and 'rotation' in ref:
        tr, xr = decimate(ref.t - t0, np.degrees(ref['rotation']))
        ax_r.plot(tr, xr, color='red', lw=1.2, label='reference')
    if rot is not None:
        ax_r.plot(*decimate(rot[0] - t0, np.degrees(rot[1])), color='C0', lw=1.5, label=f'measured ({rot[2]})')
    cam = camera_imu_fused(bag)
    if 'camera' in cam:     # a camera run: camera vs IMU (drifting) vs fused rotation
        styles = {'imu': dict(color='C2', lw=0.9, ls='--', label='IMU (imu/data, zeroed)'),
                  'fused': dict(color='C3', lw=0.9, label='fused (imu/fused)'),
                  'camera': dict(color='k', lw=0, marker='.', ms=2.5, label='camera (camera/rotation)')}
        for key in ('imu', 'fused', 'camera'):
            if key in cam:
                ax_r.plot(*decimate(cam[key][0] - t0, np.degrees(cam[key][1])), **styles[key])
    ax_r.set_xlabel('Time (s)')
    ax_r.set_ylabel('Rotation (°)')
    ax_r.legend(loc='best', fontsize=8)
    ext = extension_signal(bag)
    if ext is not None:
        ax_s.plot(*decimate(ext[0] - t0, ext[1] * 1000.0), color='C0', lw=1.5)
    else:
        ax_s.text(0.5, 0.5, 'no elongation data', ha='center', va='center', transform=ax_s.transAxes)
    ax_s.set_xlabel('Time (s)')
    ax_s.set_ylabel('Elongation (mm)')
    for which, style in (('pressure_cmd', dict(color='C1', lw=1.0, label='pressure_cmd')),
                         ('pressure', dict(color='C0', lw=1.5, label='pressure (measured)'))):
        sig = pressure_signal(bag, which)
        if sig is not None:
            ax_p.plot(*decimate(sig[0] - t0, sig[1] / PSI), **style)
    p_max = metrics.get('pressure', {}).get('p_max_pa')
    if p_max:
        ax_p.axhline(p_max / PSI, color='k', ls='--', lw=0.8, label='p_max')
    ax_p.set_xlabel('Time (s)')
    ax_p.set_ylabel('Pressure (psi)')
    _psi_axis(ax_p)
    ax_p.legend(loc='best', fontsize=8)
    for ax in axes[0]:
        ax.grid(True, alpha=0.4)
    title = metrics.get('experiment') or Path(str(metrics.get('bag', ''))).name
    gains = metrics.get('gains') or {}
    if isinstance(gains, dict) and gains:
        title += '   ' + ', '.join(f'{k.upper()}={v:g}' for k, v in gains.items() if isinstance(v, (int, float)))
    if metrics.get('partial'):
        title += '   [PARTIAL: run cut short]' if metrics.get('truncated_steps') else '   [PARTIAL: damaged bag]'
    fig.suptitle(title)
    fig.tight_layout()
    save_figure(fig, png)


def plot_frames(bag, metrics: dict, png: Path, n: int = 6) -> None:
    """``n`` recorded camera frames (camera/image_raw/compressed) spread over the run, each
    with its time and the tracked angle (camera/rotation nearest in time) drawn as a line
    through the image centre (direction only: the tracker works in the rectified image)."""
    from free_common.image_msg import compressed_to_numpy
    td = bag.topic(COMPRESSED_IMAGES)
    msgs = td.messages or []
    idx = [i for i in np.linspace(0, len(msgs) - 1, min(n, len(msgs))).round().astype(int) if msgs[i] is not None]
    if not idx:
        raise ValueError('no decodable compressed frames')
    t0 = metrics.get('time_zero_s', experiment_time_zero(bag)) or 0.0
    rot = bag.topic('camera/rotation')
    fig, axes = new_figure(len(idx), 1, size=(2.8 * len(idx), 3.2))
    for ax, i in zip(axes[0], idx):
        img = compressed_to_numpy(msgs[i])
        ax.imshow(img, cmap='gray' if img.ndim == 2 else None, vmin=0, vmax=255)
        label = f't = {td.t[i] - t0:.2f} s'
        if rot is not None and len(rot) and 'rotation' in rot:
            j = int(np.argmin(np.abs(rot.t - td.t[i])))
            if abs(rot.t[j] - td.t[i]) < 0.2:
                phi = float(rot['rotation'][j])
                h, w = img.shape[:2]
                r = 0.3 * min(h, w)
                ax.plot([w / 2 - r * np.cos(phi), w / 2 + r * np.cos(phi)],
                        [h / 2 + r * np.sin(phi), h / 2 - r * np.sin(phi)], color='red', lw=1.2)
                label += f', φ_cam = {np.degrees(phi):.1f}°'
        ax.set_title(label, fontsize=8)
        ax.set_axis_off()
    fig.suptitle(f'camera frames ({COMPRESSED_IMAGES}, {len(msgs)} recorded)', fontsize=9)
    fig.tight_layout()
    save_figure(fig, png)


def _f(x, scale=1.0, fmt='{:.3f}'):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return '-'
    return fmt.format(x * scale)


def format_table(metrics: dict) -> str:
    """Short text table of a report (what ``./free experiment`` prints after a run)."""
    lines = []
    head = metrics.get('experiment') or Path(str(metrics.get('bag', ''))).name
    kind = metrics.get('kind')
    sched = metrics.get('scheduled_duration_s')
    cut = metrics.get('truncated_steps')
    why = ''
    if metrics.get('partial'):
        why = ' [PARTIAL: damaged bag]'
        if cut:
            why = (f' [PARTIAL: run cut short{f" (scheduled {sched:.2f} s)" if sched else ""}, step '
                   f'{", ".join(map(str, cut))} truncated]')
    lines.append(f'{head}{f" ({kind})" if kind else ""}: {metrics.get("duration_s", 0):.2f} s of data{why}')
    steps = metrics.get('steps') or []
    if steps:
        lines.append(f'{"#":>2} {"kind":<4} {"from→to (°)":>14} {"rise s":>7} {"over %":>7} {"settle2% s":>10} '
                     f'{"settle1° s":>10} {"ss err °":>8} {"peak cmd kPa":>12} {"ok":>3}')
        for s in steps:
            frm = s.get('initial_rad', s.get('reference_from_rad'))
            lines.append(
                f'{s.get("index", ""):>2} {s.get("kind", ""):<4} '
                f'{_f(frm, 1 / DEG, "{:.1f}"):>6}→{_f(s.get("target_rad"), 1 / DEG, "{:.1f}"):<7} '
                f'{_f(s.get("rise_time_s")):>7} {_f(s.get("overshoot_pct"), 1, "{:.1f}"):>7} '
                f'{_f(s.get("settling_time_s")):>10} {_f(s.get("settling_time_1deg_s")):>10} '
                f'{_f(s.get("steady_state_error_rad"), 1 / DEG, "{:.2f}"):>8} '
                f'{_f(s.get("peak_pressure_cmd_pa"), 1e-3, "{:.1f}"):>12} '
                f'{"cut" if s.get("truncated") else "yes" if s.get("ok", s.get("reached")) else "no":>3}'
                + (f'  truncated: data end at {s["data_end_s"]:.2f} s, scheduled to {s["scheduled_end_s"]:.2f} s'
                   if s.get('truncated') else ''))
    for words in metrics.get('summary') or []:
        lines.append(f'NOT OK {words}')
    if metrics.get('sweep'):
        lines += format_sweep(metrics['sweep'])
    tr = metrics.get('tracking') or {}
    if tr.get('rms_error_rad') is not None:
        lines.append(f'tracking |φ−φ_d|: RMS {_f(tr["rms_error_rad"], 1 / DEG, "{:.2f}")}°, '
                     f'max {_f(tr["max_abs_error_rad"], 1 / DEG, "{:.2f}")}°')
    p = metrics.get('pressure') or {}
    if 'cmd_max_pa' in p:
        s = f'pressure_cmd max {p["cmd_max_pa"] / 1000:.1f} kPa ({p["cmd_max_pa"] / PSI:.2f} psi)'
        if p.get('p_max_pa'):
            ok = p.get('cmd_within_p_max')
            s += f', p_max {p["p_max_pa"] / PSI:.2f} psi: {"within" if ok else "EXCEEDED"}'
        lines.append(s)
    if metrics.get('note'):
        lines.append(f'note: {metrics["note"]}')
    for w in metrics.get('warnings') or []:
        lines.append(f'warning: {w}')
    return '\n'.join(lines)


def format_sweep(st: dict) -> list[str]:
    """Rows of a sweep report: mean ± std per level and direction, then the hysteresis."""
    lines = [f'static sweep: rotation from {st.get("rotation_source") or "-"}, elongation from '
             f'{st.get("extension_source") or "-"}, statistics over the last '
             f'{100 * (1 - float(st.get("settle_fraction") or 0.0)):.0f} % of each hold',
             f'{"dir":<4} {"P cmd psi":>9} {"P meas psi":>10} {"rotation °":>17} {"elongation mm":>19} {"holds":>5}']
    for branch in ('up', 'down'):
        for r in st.get(branch) or []:
            def pm(key, scale, fmt, r=r):
                mu, sd = r.get(f'{key}_mean'), r.get(f'{key}_std')
                return '-' if mu is None else f'{fmt.format(mu * scale)} ± {fmt.format((sd or 0.0) * scale)}'
            lines.append(f'{branch:<4} {r["pressure_cmd_pa"] / PSI:9.2f} '
                         f'{_f(r.get("pressure_mean"), 1 / PSI, "{:.2f}"):>10} '
                         f'{pm("rotation", 1 / DEG, "{:.2f}"):>17} {pm("extension", 1e3, "{:.4f}"):>19} '
                         f'{r.get("n_holds", 0):>5}')
    from free_analysis.sweep import rejected_lines
    lines += rejected_lines(st)
    hy = st.get('hysteresis') or {}
    for key, scale, unit in (('rotation', 1 / DEG, '°'), ('extension', 1e3, ' mm')):
        h = hy.get(key)
        if h:
            lines.append(f'hysteresis {key} (down − up): max {h["max_abs_down_minus_up"] * scale:.3g}{unit} '
                         f'at {h["at_pressure_pa"] / PSI:.2f} psi')
    return lines


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free report', description=__doc__.split('\n')[0])
    ap.add_argument('path', help='run directory (with bag/) or bag directory / .mcap / .db3')
    ap.add_argument('--out', help='output directory (default: the run directory)')
    ap.add_argument('--json', action='store_true', help='print metrics.json instead of the table')
    ap.add_argument('--no-plot', action='store_true')
    ap.add_argument('--sweep', action='store_true', default=None,
                    help='report as a static pressure sweep (default: when the run metadata says so)')
    a = ap.parse_args(argv)
    try:
        m = report_run(a.path, a.out, plot=not a.no_plot, sweep=a.sweep)
    except BagError as exc:
        print(f'report: {exc}', file=sys.stderr)
        return 1
    except OSError as exc:
        print(f'report: {exc}', file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps(clean_json(m), indent=1))
    else:
        print(format_table(m))
        for k, v in m.get('files', {}).items():
            print(f'{k}: {v}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
