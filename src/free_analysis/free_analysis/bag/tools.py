"""Bag tools: ``./free info``, ``./free export``, ``./free recover`` (no rclpy).

info     topics, types, counts, rates, duration, run metadata -- text or ``--json``.
export   chosen topics to CSV on one time base (a topic's sample times or a fixed rate;
         the other topics zero-order held -- or linearly interpolated -- onto it).
         Parquet is not offered (it would need pyarrow, a large extra dependency).
recover  make a bag left by a killed recorder readable again (free_analysis.bag.recover).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import sys
from pathlib import Path

import numpy as np

from free_analysis.bag.data import BagError
from free_analysis.bag.reader import BagReader, read_bag
from free_analysis.metrics import experiment_time_zero, interp, zoh
from free_common.units import positive_finite


# ---------------------------------------------------------------------------- info
def bag_info(path) -> dict:
    """Everything ``./free info`` shows, as a dict."""
    with BagReader(path) as r:
        counts = r.counts()
        times = _log_times(r)
        files = [{'path': str(f), 'size_bytes': f.stat().st_size} for f in r.ref.files if f.exists()]
        starts = [t[0] for t in times.values() if t.size]
        ends = [t[-1] for t in times.values() if t.size]
        start = int(min(starts)) if starts else None
        end = int(max(ends)) if ends else None
        topics = []
        foreign = r.not_ros()
        for name, c in r.connections.items():
            t = times.get(name, np.zeros(0, np.int64))
            n = counts.get(name, 0)
            d = {'name': name, 'type': c.msgtype, 'count': int(n), 'encoding': c.encoding or 'cdr',
                 'playable': name not in foreign}
            if name in foreign:
                d['not_playable'] = foreign[name]
            if t.size >= 2 and t[-1] > t[0]:
                d['rate_hz'] = (t.size - 1) / ((t[-1] - t[0]) * 1e-9)
            if t.size:
                d['first_s'] = t[0] * 1e-9
                d['last_s'] = t[-1] * 1e-9
            topics.append(d)
        return {
            'path': str(r.path), 'storage': r.storage, 'files': files,
            'size_bytes': sum(f['size_bytes'] for f in files),
            'complete': not r.truncated, 'has_metadata_yaml': r.ref.metadata is not None,
            'message_count': int(sum(counts.values())),
            'start_ns': start, 'end_ns': end,
            'duration_s': (end - start) * 1e-9 if start is not None else 0.0,
            'topics': topics, 'custom_data': r.custom_data, 'run_metadata': r.meta,
            'warnings': list(r.warnings),
        }


def _log_times(r: BagReader) -> dict:
    out: dict = {}
    for topic, seg in r._segments(list(r.connections)):
        out.setdefault(topic, []).append(seg.lt)
    return {k: np.sort(np.concatenate(v)) for k, v in out.items()}


def _fmt_time(ns) -> str:
    if ns is None:
        return '-'
    s = ns * 1e-9
    if s > 1e8:  # wall clock
        return _dt.datetime.fromtimestamp(s).isoformat(sep=' ', timespec='milliseconds') + f' ({s:.9f})'
    return f'{s:.9f} s (sim time)'


def format_info(info: dict) -> str:
    size = info['size_bytes']
    lines = [f'Bag:            {info["path"]}',
             f'Storage:        {info["storage"]}' + ('' if info['complete'] else '   [INCOMPLETE: see warnings]'),
             'Files:          ' + ', '.join(f'{Path(f["path"]).name} ({f["size_bytes"] / 1e6:.1f} MB)'
                                             for f in info['files']),
             f'Size:           {size / 1e6:.2f} MB',
             f'Duration:       {info["duration_s"]:.3f} s',
             f'Start:          {_fmt_time(info["start_ns"])}',
             f'End:            {_fmt_time(info["end_ns"])}',
             f'Messages:       {info["message_count"]}',
             'Topics:']
    w = max([len(t['name']) for t in info['topics']] + [5])
    for t in info['topics']:
        rate = f'{t["rate_hz"]:8.1f} Hz' if t.get('rate_hz') else '        - '
        why = t.get('not_playable', '')
        note = '' if t.get('playable', True) else (
            f'  [{why}: not playable]' if why.startswith('no schema') else
            f'  [not ROS 2 ({t.get("encoding")}): not playable]')
        lines.append(f'  {t["name"]:<{w}}  {t["count"]:>8}  {rate}  {t["type"]}{note}')
    meta = info.get('run_metadata') or {}
    if meta:
        lines.append('Run metadata:')
        for k in ('experiment', 'kind', 'channel', 'params_set', 'gains', 'p_max', 'setpoints', 'clock_mode', 'graph'):
            if k in meta:
                lines.append(f'  {k}: {json.dumps(meta[k], default=str)}')
    others = {k: v for k, v in (info.get('custom_data') or {}).items() if k != 'free_bench'}
    for k, v in others.items():
        lines.append(f'custom_data {k}: {v}')
    for wmsg in info['warnings']:
        lines.append(f'warning: {wmsg}')
    return '\n'.join(lines)


def info_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free info', description='Topics, types, counts, duration, run metadata.')
    ap.add_argument('bag', help='run directory or bag (directory, .mcap, .db3)')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args(argv)
    try:
        info = bag_info(a.bag)
    except (BagError, OSError) as exc:
        print(f'info: {exc}', file=sys.stderr)
        return 1
    print(json.dumps(info, indent=1, default=str) if a.json else format_info(info))
    return 0


# ---------------------------------------------------------------------------- export
def export_table(path, topics=None, base: str | None = None, rate: float | None = None,
                 method: str = 'zoh', absolute: bool = False, start: float | None = None,
                 end: float | None = None):
    """(header list, 2-D float array) of the chosen topics on one time base."""
    if method not in ('zoh', 'linear'):
        raise ValueError(f'method must be zoh or linear, got {method!r}')
    bag = read_bag(path, topics)
    chosen = [t for t in bag if len(bag[t])]
    if topics:
        missing = [t for t in topics if bag.topic(t) is None]
        if missing:
            raise BagError(f'topics not in the bag: {", ".join(missing)} (have: {", ".join(bag.connections)})')
    if not chosen:
        raise BagError('nothing to export (no messages on the chosen topics)')
    z = 0.0 if absolute else experiment_time_zero(bag)
    if rate:
        lo = min(bag[t].t[0] for t in chosen)
        hi = max(bag[t].t[-1] for t in chosen)
        grid = lo + np.arange(int(np.floor((hi - lo) * rate + 1e-9)) + 1) / rate
        base_name = f'{rate:g} Hz'
    else:
        btd = bag.topic(base) if base else max((bag[t] for t in chosen), key=len)
        if btd is None or not len(btd):
            raise BagError(f'base topic {base!r} has no messages')
        grid = btd.t.copy()
        base_name = btd.topic
    if start is not None:
        grid = grid[grid - z >= start]
    if end is not None:
        grid = grid[grid - z <= end]
    header = ['t']
    cols = [grid - z]
    for t in chosen:
        td = bag[t]
        for name, arr in td.columns.items():
            arr = np.asarray(arr)
            if arr.dtype.kind not in 'fiub':
                continue
            arr = arr.astype(float)
            parts = [(name, arr)] if arr.ndim == 1 else [(f'{name}[{i}]', arr[:, i]) for i in range(arr.shape[1])]
            for cname, x in parts:
                header.append(f'{t}:{cname}')
                if td.topic == base_name and not rate:
                    cols.append(x if start is None and end is None else interp(td.t, x, grid))
                elif method == 'zoh':
                    y = zoh(td.t, x, grid)
                    y[grid < td.t[0]] = np.nan
                    cols.append(y)
                else:
                    cols.append(interp(td.t, x, grid))
    return header, np.column_stack(cols), {'base': base_name, 'time_zero_s': z, 'warnings': bag.warnings}


def export_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free export', description='Export topics to CSV on one time base.')
    ap.add_argument('bag')
    ap.add_argument('-t', '--topics', nargs='+', help='topics (absolute, or relative to the run namespace); '
                                                      'default: all')
    ap.add_argument('-o', '--out', help='CSV file (default: stdout)')
    g = ap.add_mutually_exclusive_group()
    g.add_argument('--base', help='time base = the sample times of this topic (default: the busiest topic)')
    g.add_argument('--rate', type=positive_finite, help='time base = a uniform grid at this rate, Hz')
    ap.add_argument('--method', choices=['zoh', 'linear'], default='zoh',
                    help='resampling of the other topics (default zoh: last sample, never invented)')
    ap.add_argument('--absolute', action='store_true', help='bag time instead of experiment time')
    ap.add_argument('--start', type=float, help='first time to export, s')
    ap.add_argument('--end', type=float, help='last time to export, s')
    a = ap.parse_args(argv)
    try:
        header, table, info = export_table(a.bag, a.topics, a.base, a.rate, a.method, a.absolute, a.start, a.end)
    except (BagError, OSError, ValueError) as exc:
        print(f'export: {exc}', file=sys.stderr)
        return 1
    for w in info['warnings']:
        print(f'warning: {w}', file=sys.stderr)
    # bag (wall-clock) time needs ns digits: %.10g would round 1.7e9 s to whole seconds
    fmt = ['%.9f' if a.absolute else '%.10g'] + ['%.10g'] * (table.shape[1] - 1)
    if a.out:
        from free_analysis.bag.atomic import OutputError, atomic_output
        try:
            with atomic_output(a.out, 'w', newline='') as out:
                out.write(','.join(header) + '\n')
                np.savetxt(out, table, delimiter=',', fmt=fmt)
        except OutputError as exc:
            print(f'export: {exc}', file=sys.stderr)
            return 1
    else:
        sys.stdout.write(','.join(header) + '\n')
        np.savetxt(sys.stdout, table, delimiter=',', fmt=fmt)
    if a.out:
        print(f'{table.shape[0]} rows x {table.shape[1]} columns -> {a.out} (time base: {info["base"]})',
              file=sys.stderr)
    return 0


# ---------------------------------------------------------------------------- recover
from free_analysis.bag.recover import RecoverError, recover_bag, recover_main, write_metadata_yaml  # noqa: E402,F401 - front end
