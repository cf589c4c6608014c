"""``./free recover``: make a bag left by a killed recorder readable again (no rclpy).

* MCAP without summary/footer (or with a torn last chunk, a corrupt record or chunk):
  every complete message record -- including the readable part of a partially written
  chunk -- is rewritten into a valid MCAP file with rosbags' Writer (messages
  byte-identical, same log times), then ``metadata.yaml`` is regenerated.
* sqlite3: a hot rollback journal or a WAL is applied (sqlite's own recovery); a damaged
  database file is salvaged page by page (every intact table-leaf page, see
  ``free_analysis.bag.salvage.salvage_sqlite``) into a fresh db3; ``metadata.yaml`` is
  regenerated from the database contents.
* A complete storage file without (or with a malformed) ``metadata.yaml``: only
  ``metadata.yaml`` is written.

Everything is built in a work directory beside the bag and verified there with rosbags'
own Reader (it must read every message we wrote) before anything in the bag directory is
touched: a recover that fails -- refused, a file nothing can be read from, a check that
does not add up -- leaves the bag as it was (and no ``metadata.yaml`` it did not have).
When the storage file looked complete but rosbags cannot read it, it is rewritten.

Run metadata (``custom_data``) comes from the old metadata.yaml, the MCAP metadata record,
or the run directory's ``run.yaml`` -- in that order.  The originals are kept as
``*.orig`` unless ``--no-backup``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import sys
import tempfile
from io import StringIO
from pathlib import Path

from free_analysis.bag.data import BagError, Conn
from free_analysis.bag.mcap_scan import McapScan
from free_analysis.bag.paths import custom_from_run_dir, load_metadata, resolve_bag
from free_analysis.bag.reader import BagReader
from free_analysis.bag.types import ensure_type, typestore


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
                if isinstance(info, dict) and isinstance(info.get('custom_data'), dict) and info['custom_data']:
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
    from free_analysis.bag.atomic import atomic_output
    out = bag_dir / 'metadata.yaml'
    with atomic_output(out, 'w', encoding='utf-8') as fh:
        fh.write(s.getvalue())
    return out


def _qos(c: Conn):
    from rosbags.rosbag2.metadata import parse_qos
    try:
        return parse_qos(c.qos) if c.qos else []
    except Exception:  # noqa: BLE001
        return []


def _add_connection(writer, c: Conn):
    ts = typestore()
    if ensure_type(ts, c):
        return writer.add_connection(c.topic, c.msgtype, typestore=ts, serialization_format=c.encoding or 'cdr',
                                     offered_qos_profiles=_qos(c))
    return writer.add_connection(c.topic, c.msgtype, msgdef=c.msgdef or '', rihs01='RIHS01_' + '0' * 64,
                                 serialization_format=c.encoding or 'cdr', offered_qos_profiles=_qos(c))


def _rewrite(r: BagReader, storage: str, out_dir: Path) -> Path:
    """Write every readable message of reader ``r`` into a fresh bag in ``out_dir``; return its file."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    plugin = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}[storage]
    w = Writer(out_dir, version=9, storage_plugin=plugin)
    w.open()
    conns = {}
    try:
        for t_ns, topic, _msgtype, data in r.iter_raw():
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = _add_connection(w, r.connections[topic])
            w.write(conn, t_ns, data)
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
    return next(out_dir.glob('*.mcap' if storage == 'mcap' else '*.db3'))


def _time_range(r: BagReader):
    lo, hi = None, None
    for _, seg in r._segments(list(r.connections)):
        if seg.lt.size:
            a, b = int(seg.lt.min()), int(seg.lt.max())
            lo = a if lo is None else min(lo, a)
            hi = b if hi is None else max(hi, b)
    return lo or 0, hi or 0


def _describe(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f'{exc.__class__.__name__}: {text[0]}' if text else exc.__class__.__name__


def _rosbags_problem(bag_dir: Path, want: int) -> str | None:
    """None if rosbags reads ``want`` messages from the bag, else what is wrong."""
    from rosbags.rosbag2 import Reader
    try:
        with Reader(bag_dir) as rr:
            got = sum(1 for _ in rr.messages())
    except Exception as exc:  # noqa: BLE001 - rosbags on a damaged file: any of its errors
        return f'rosbags cannot read it ({_describe(exc)})'
    return None if got == want else f'rosbags reads {got} messages, the bag has {want}'


def _stage_metadata(work: Path, storage: str, f: Path, custom: dict) -> int:
    """metadata.yaml for storage file ``f`` in ``work``; check that rosbags reads every message."""
    with BagReader(f) as r2:
        counts = r2.counts()
        conns = list(r2.connections.values())
        lo, hi = _time_range(r2)
    write_metadata_yaml(work, storage, [f], conns, counts, lo, hi, custom)
    want = int(sum(counts.values()))
    problem = _rosbags_problem(work, want)
    if problem:
        raise RecoverError(problem)
    return want


def _link_or_copy(src: Path, dst: Path):
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def _backup_or_remove(p: Path, backup: bool, res: dict):
    if backup:
        dst = Path(str(p) + '.orig')
        k = 1
        while dst.exists():
            dst = Path(f'{p}.orig{k}')
            k += 1
        shutil.move(str(p), str(dst))
        res['actions'].append(f'kept {p.name} as {dst.name}')
    else:
        p.unlink()


def recover_bag(path, backup: bool = True, dry_run: bool = False) -> dict:
    """Repair the bag at ``path`` in place (see module docstring); return a summary dict.

    Raises :class:`RecoverError` (a :class:`BagError`, one line) when it cannot; the bag
    directory is then unchanged."""
    ref = resolve_bag(path)
    bag_dir = ref.path
    if ref.files and ref.files[0].parent != bag_dir:
        bag_dir = ref.files[0].parent
    if len(ref.files) != 1:
        raise RecoverError(f'{bag_dir}: recover handles one storage file per bag, found {len(ref.files)}')
    f = ref.files[0]
    if f.name.endswith('.zstd'):
        raise RecoverError(f'{f}: file-compressed bags are not recoverable (zstd stream)')
    if f.stat().st_size == 0:
        raise RecoverError(f'{f} is empty (the recorder wrote nothing): nothing to recover')
    res = {'bag': str(bag_dir), 'storage': ref.storage, 'file': str(f), 'actions': [], 'warnings': []}
    sides = [Path(str(f) + s) for s in ('-wal', '-journal', '-shm') if Path(str(f) + s).exists()]
    with BagReader(f, check=True) as r:
        res['warnings'] = list(r.warnings)
        scan = r.scans[0]
        needs_rewrite = bool(scan.truncated) or (isinstance(scan, McapScan) and not scan.summary_ok)
        journal = ref.storage == 'sqlite3' and any(s.name.endswith(('-wal', '-journal')) for s in sides)
        custom = _custom_data(bag_dir, r.scans)
        if not custom:
            res['warnings'].append('run metadata (custom_data) not found: the recovered bag has none')
        res['messages_readable'] = int(sum(r.counts().values()))
        if ref.metadata is not None and not needs_rewrite and not journal:
            problem = _rosbags_problem(bag_dir, res['messages_readable'])
            if problem is None:
                res['actions'].append('nothing to do: the bag is complete')
                res['ok'] = True
                return res
            res['warnings'].append(f'{f.name} looks complete but {problem}; rewriting it')
            needs_rewrite = True
        if dry_run:
            res['actions'].append('rewrite storage file' if needs_rewrite else 'regenerate metadata.yaml')
            res['ok'] = True
            return res
        if not res['messages_readable'] and not r.connections:
            raise RecoverError(f'{f}: no readable messages or topics: nothing to recover')
        work = Path(tempfile.mkdtemp(prefix='.recover-', dir=bag_dir.parent))
        try:
            stage = work / 'bag'
            new_file, what = None, ''
            if not needs_rewrite:
                stage.mkdir()
                # the file itself is fine (or sqlite applies its journal): only metadata.yaml is new
                if journal:
                    new_file = stage / f.name
                    shutil.copy2(f, new_file)
                    for sp in sides:
                        shutil.copy2(sp, stage / sp.name)
                    db = sqlite3.connect(str(new_file))
                    try:
                        db.execute('SELECT count(*) FROM messages').fetchone()   # rolls a hot journal back
                        db.execute('PRAGMA wal_checkpoint(TRUNCATE)')
                        db.execute('PRAGMA journal_mode=DELETE')
                        db.commit()
                    finally:
                        db.close()
                    what = 'applied the journal/WAL left by the killed writer'
                else:
                    _link_or_copy(f, stage / f.name)
                try:
                    n = _stage_metadata(stage, ref.storage, stage / f.name, custom)
                except (RecoverError, BagError, sqlite3.Error) as exc:
                    # looked complete to us, but not to rosbags: rewrite it after all
                    res['warnings'].append(f'{f.name} is not readable as it is ({exc}); rewriting it')
                    shutil.rmtree(stage)
                    needs_rewrite, new_file = True, None
            if needs_rewrite:
                try:
                    written = _rewrite(r, ref.storage, stage)
                except BagError:
                    raise
                except Exception as exc:  # noqa: BLE001 - rosbags' writer on damaged input
                    raise RecoverError(f'{f}: cannot rewrite the readable messages ({_describe(exc)}); '
                                       'the bag is left unchanged') from None
                new_file = stage / f.name
                os.replace(written, new_file)
                (stage / 'metadata.yaml').unlink(missing_ok=True)    # rosbags' own: ours replaces it
                try:
                    n = _stage_metadata(stage, ref.storage, new_file, custom)
                except RecoverError as exc:
                    raise RecoverError(f'{f}: the rewritten bag does not check out ({exc}); '
                                       'the bag is left unchanged') from None
                what = f'rewrote {f.name} from {n} readable messages'
            r.close()
            # install: the storage file first, metadata.yaml last (a bag is never left with a
            # metadata.yaml that does not describe its file)
            if new_file is not None:
                _backup_or_remove(f, backup, res)
                for sp in sides:
                    _backup_or_remove(sp, backup, res)
                os.replace(new_file, f)
                res['actions'].append(what)
            mpath = bag_dir / 'metadata.yaml'
            if mpath.exists():
                _backup_or_remove(mpath, backup, res)
            os.replace(stage / 'metadata.yaml', mpath)
            res['actions'].append('wrote metadata.yaml')
        finally:
            shutil.rmtree(work, ignore_errors=True)
    res['messages_recovered'] = int(n)
    res['ok'] = True
    return res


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
