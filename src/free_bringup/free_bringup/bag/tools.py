"""Bag tools: ``./free info``, ``./free export``, ``./free recover`` (no rclpy).

info     topics, types, counts, rates, duration, run metadata -- text or ``--json``.
export   chosen topics to CSV on one time base (a topic's sample times or a fixed rate;
         the other topics zero-order held -- or linearly interpolated -- onto it).
         Parquet is not offered (it would need pyarrow, a large extra dependency).
recover  make a bag left by a killed recorder readable again:
         * MCAP without summary/footer (or with a torn last chunk): every complete message
           record -- including the readable part of a partially written chunk -- is
           rewritten into a valid MCAP file with rosbags' Writer (messages byte-identical,
           same log times), then ``metadata.yaml`` is regenerated.
         * sqlite3: a hot rollback journal or a WAL is applied (sqlite's own recovery);
           a damaged database file is salvaged page by page (every intact table-leaf page,
           see ``free_bringup.bag.salvage.salvage_sqlite``) into a fresh db3; ``metadata.yaml`` is regenerated
           from the database contents.
         Run metadata (``custom_data``) comes from the old metadata.yaml, the MCAP metadata
         record, or the run directory's ``run.yaml`` -- in that order.  The originals are
         kept as ``*.orig`` unless ``--no-backup``.
"""
from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import shutil
import sqlite3
import sys
import tempfile
from io import StringIO
from pathlib import Path

import numpy as np

from free_bringup.analysis.metrics import experiment_time_zero, interp, zoh
from free_common.units import positive_finite

from .data import BagError, Conn
from .mcap_scan import McapScan
from .paths import custom_from_run_dir, load_metadata, resolve_bag
from .reader import BagReader, read_bag
from .types import ensure_type, typestore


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
        note = '' if t.get('playable', True) else f'  [not ROS 2 ({t.get("encoding")}): not playable]'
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
        from .atomic import OutputError, atomic_output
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
class RecoverError(BagError):
    pass


def _custom_data(bag_dir: Path, scans) -> dict:
    mpath = bag_dir / 'metadata.yaml'
    if mpath.is_file():
        meta, _ = load_metadata(mpath)
        if meta and isinstance(meta.get('custom_data'), dict) and meta['custom_data']:
            return dict(meta['custom_data'])
    for s in scans:
        if isinstance(s, McapScan) and 'rosbag2' in s.metadata:
            try:
                import yaml
                info = yaml.safe_load(s.metadata['rosbag2'].get('serialized_metadata', '')) or {}
                if info.get('custom_data'):
                    return dict(info['custom_data'])
            except Exception:  # noqa: BLE001
                pass
    return custom_from_run_dir(bag_dir)


def write_metadata_yaml(bag_dir: Path, storage: str, files: list, conns: list, counts: dict,
                        start_ns: int, end_ns: int, custom_data: dict | None) -> Path:
    """metadata.yaml as rosbags' Writer (version 9) writes it."""
    from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos
    from ruamel.yaml import YAML
    total = int(sum(counts.get(c.topic, 0) for c in conns))
    start = int(start_ns) if total else 0
    duration = max(0, int(end_ns) - int(start_ns)) if total else 0
    ts = typestore()
    topics = []
    for c in conns:
        try:
            qos = dump_qos_v9(parse_qos(c.qos)) if c.qos else []
        except Exception:  # noqa: BLE001
            qos = []
        try:
            digest = ts.hash_rihs01(c.msgtype)
        except Exception:  # noqa: BLE001
            digest = ''
        topics.append({'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                          'serialization_format': c.encoding or 'cdr',
                                          'offered_qos_profiles': qos, 'type_description_hash': digest},
                       'message_count': int(counts.get(c.topic, 0))})
    info = {'rosbag2_bagfile_information': {
        'version': 9, 'storage_identifier': storage, 'relative_file_paths': [f.name for f in files],
        'duration': {'nanoseconds': duration}, 'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': total, 'topics_with_message_count': topics, 'compression_format': '',
        'compression_mode': '',
        'files': [{'path': f.name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': duration}, 'message_count': total} for f in files],
        'custom_data': dict(custom_data) if custom_data else None, 'ros_distro': 'rosbags'}}
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    s = StringIO()
    yaml.dump(info, s)
    out = bag_dir / 'metadata.yaml'
    tmp = bag_dir / 'metadata.yaml.tmp'
    tmp.write_text(s.getvalue(), 'utf8')
    os.replace(tmp, out)
    return out


def _add_connection(writer, c: Conn):
    ts = typestore()
    if ensure_type(ts, c):
        return writer.add_connection(c.topic, c.msgtype, typestore=ts, serialization_format=c.encoding or 'cdr',
                                     offered_qos_profiles=_qos(c))
    return writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef or '', rihs01='RIHS01_' + '0' * 64,
                                 serialization_format=c.encoding or 'cdr', offered_qos_profiles=_qos(c))


def _qos(c: Conn):
    from rosbags.rosbag2.metadata import parse_qos
    try:
        return parse_qos(c.qos) if c.qos else []
    except Exception:  # noqa: BLE001
        return []


def _rewrite(r: BagReader, storage: str, tmp_dir: Path) -> tuple:
    """Write every readable message of reader ``r`` into a fresh bag in tmp_dir; return stats."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    w = Writer(tmp_dir, version=9, storage_plugin=plugin)
    w.open()
    conns = {}
    counts: dict = {}
    lo, hi = None, None
    try:
        for t_ns, topic, _msgtype, data in r.iter_raw():
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = _add_connection(w, r.connections[topic])
            w.write(conn, t_ns, data)
            counts[topic] = counts.get(topic, 0) + 1
            lo = t_ns if lo is None else min(lo, t_ns)
            hi = t_ns if hi is None else max(hi, t_ns)
        for topic, c in r.connections.items():   # topics without messages keep their connection
            if topic not in conns and c.msgtype:
                try:
                    conns[topic] = _add_connection(w, c)
                except Exception:  # noqa: BLE001
                    pass
        w.close()
    except BaseException:
        w.abort()
        raise
    return counts, lo or 0, hi or 0


def recover_bag(path, backup: bool = True, dry_run: bool = False) -> dict:
    """Repair the bag at ``path`` in place (see module docstring); return a summary dict."""
    ref = resolve_bag(path)
    bag_dir = ref.path
    if ref.files and ref.files[0].parent != bag_dir:
        bag_dir = ref.files[0].parent
    if len(ref.files) != 1:
        raise RecoverError(f'{bag_dir}: recover handles one storage file per bag, found {len(ref.files)}')
    f = ref.files[0]
    if f.name.endswith('.zstd'):
        raise RecoverError(f'{f}: file-compressed bags are not recoverable (zstd stream)')
    res = {'bag': str(bag_dir), 'storage': ref.storage, 'file': str(f), 'actions': [], 'warnings': []}
    with BagReader(f) as r:
        res['warnings'] = list(r.warnings)
        scan = r.scans[0]
        damaged = bool(scan.truncated)
        if isinstance(scan, McapScan):
            needs_rewrite = damaged or not scan.summary_ok
        else:
            needs_rewrite = damaged
            wal = [Path(str(f) + s) for s in ('-wal', '-journal') if Path(str(f) + s).exists()]
        custom = _custom_data(bag_dir, r.scans)
        if not custom:
            res['warnings'].append('run metadata (custom_data) not found: the recovered bag has none')
        counts_before = r.counts()
        res['messages_readable'] = int(sum(counts_before.values()))
        if ref.metadata is not None and not needs_rewrite and not (ref.storage == 'sqlite3' and wal):
            res['actions'].append('nothing to do: the bag is complete')
            res['ok'] = True
            return res
        if dry_run:
            res['actions'].append('rewrite storage file' if needs_rewrite else 'regenerate metadata.yaml')
            res['ok'] = True
            return res
        if needs_rewrite:
            tmp_parent = Path(tempfile.mkdtemp(prefix='.recover-', dir=bag_dir.parent))
            try:
                counts, lo, hi = _rewrite(r, ref.storage, tmp_parent / 'bag')
                r.close()
                new_file = next((tmp_parent / 'bag').glob('*.mcap' if ref.storage == 'mcap' else '*.db3'))
                _backup_or_remove(f, backup, res)
                if ref.storage == 'sqlite3':
                    for side in ('-wal', '-journal', '-shm'):
                        sp = Path(str(f) + side)
                        if sp.exists():
                            _backup_or_remove(sp, backup, res)
                shutil.move(str(new_file), str(f))
            finally:
                shutil.rmtree(tmp_parent, ignore_errors=True)
            res['actions'].append(f'rewrote {f.name} from {sum(counts.values())} readable messages')
        else:
            counts = counts_before
            if ref.storage == 'sqlite3' and wal:
                r.close()
                for sp in wal:
                    if backup:
                        shutil.copy2(sp, Path(str(sp) + '.orig'))
                if backup:
                    shutil.copy2(f, Path(str(f) + '.orig'))
                    res['actions'].append('kept the originals as *.orig')
                db = sqlite3.connect(str(f))
                try:
                    db.execute('SELECT count(*) FROM messages').fetchone()   # rolls a hot journal back
                    db.execute('PRAGMA wal_checkpoint(TRUNCATE)')
                    db.execute('PRAGMA journal_mode=DELETE')
                    db.commit()
                finally:
                    db.close()
                res['actions'].append('applied the journal/WAL left by the killed writer')
            lo, hi = _time_range(f)
    # metadata.yaml from the repaired file
    with BagReader(f) as r2:
        counts = r2.counts()
        conns = [c for c in r2.connections.values()]
        mpath = bag_dir / 'metadata.yaml'
        if mpath.exists():
            _backup_or_remove(mpath, backup, res, copy=False)
        write_metadata_yaml(bag_dir, ref.storage, [f], conns, counts, lo, hi, custom)
    res['actions'].append('wrote metadata.yaml')
    # verify with rosbags itself
    from rosbags.rosbag2 import Reader
    with Reader(bag_dir) as rr:
        n = sum(1 for _ in rr.messages())
    res['messages_recovered'] = int(n)
    res['ok'] = n == sum(counts.values())
    return res


def _time_range(f: Path):
    with BagReader(f) as r:
        lo, hi = None, None
        for _, seg in r._segments(list(r.connections)):
            if seg.lt.size:
                a, b = int(seg.lt.min()), int(seg.lt.max())
                lo = a if lo is None else min(lo, a)
                hi = b if hi is None else max(hi, b)
    return lo or 0, hi or 0


def _backup_or_remove(p: Path, backup: bool, res: dict, copy: bool = False):
    if backup:
        dst = Path(str(p) + '.orig')
        k = 1
        while dst.exists():
            dst = Path(f'{p}.orig{k}')
            k += 1
        (shutil.copy2 if copy else shutil.move)(str(p), str(dst))
        res['actions'].append(f'kept {p.name} as {dst.name}')
    else:
        p.unlink()


def recover_main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free recover', description='Make a bag from a killed recorder readable again.')
    ap.add_argument('bag', help='run directory or bag directory')
    ap.add_argument('--no-backup', action='store_true', help='do not keep the damaged originals as *.orig')
    ap.add_argument('--dry-run', action='store_true', help='only say what would be done')
    ap.add_argument('--json', action='store_true')
    a = ap.parse_args(argv)
    try:
        res = recover_bag(a.bag, backup=not a.no_backup, dry_run=a.dry_run)
    except (BagError, OSError, sqlite3.Error) as exc:
        print(f'recover: {exc}', file=sys.stderr)
        return 1
    if a.json:
        print(json.dumps(res, indent=1, default=str))
    else:
        print(f'{res["bag"]} ({res["storage"]}): {res["messages_readable"]} readable messages')
        for act in res['actions']:
            print(f'  {act}')
        if 'messages_recovered' in res:
            print(f'  rosbags now reads {res["messages_recovered"]} messages')
        for w in res['warnings']:
            print(f'warning: {w}', file=sys.stderr)
    return 0 if res.get('ok') else 1
