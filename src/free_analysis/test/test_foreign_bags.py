"""Bags from other writers: the bag tools read them with the same numbers as an
independent reader, or refuse them with a one-line reason.

Fixtures are written at test time from one offline closed-loop run (free_sim model +
free_control PID, ``synth.simulate_closed_loop``) on the /free0 contract topics, each by a
different writer -- none of them this project's writer or rosbags':

* ``mcap`` + ``mcap-ros2-support`` ``Writer``: chunked zstd, chunked lz4 (messages
  serialised by mcap-ros2-support's own CDR encoder from the ``ros2msg`` schema);
* ``mcap`` ``Writer`` directly: unchunked with summary, unchunked without summary, chunked
  zstd without summary and without message indexes;
* a bag laid out the way Jazzy's ``ros2 bag record`` writes one (rosbag2_storage_mcap /
  rosbag2_storage / rosbag2_cpp, branch jazzy): bag directory ``rosbag2_<date>`` with
  ``metadata.yaml`` version 9 (QoS as a YAML list, ``custom_data``, ``ros_distro``), MCAP
  profile ``ros2``, schemas ``ros2msg`` = the .msg full text with ``MSG:`` dependency
  blocks as LocalMessageDefinitionSource builds it, channel metadata
  ``offered_qos_profiles`` (a YAML string) + ``topic_type_hash``, metadata record
  ``rosbag2``/``serialized_metadata``; chunks uncompressed without CRC (the Jazzy plugin's
  default: ``options.compression = None; noChunkCRC = true``) and with the ``zstd_small``
  preset;
* a sqlite3 bag with the rosbag2 schema version 4 tables, created with the DDL of
  rosbag2_storage_sqlite3's ``SqliteStorage::initialize`` (schema, metadata, topics,
  message_definitions, messages + timestamp index), written with Python's sqlite3.

The reference numbers come from ``mcap``'s reader with mcap-ros2-support's decoder (MCAP
files) or rosbags' ``AnyReader`` (rosbag2 directories), never from our reader.
"""
from __future__ import annotations

import csv
import json
import math
import sqlite3
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from free_analysis.bag import synth as sb
from free_analysis.bag import tools as bagtools
from free_analysis.bag.data import BagData, TopicData

from free_analysis import report as report_mod
from free_analysis import validate as validate_mod

NS = '/free0'
TYPES = {f'{NS}/pressure_cmd': 'sensor_msgs/msg/FluidPressure', f'{NS}/pressure': 'sensor_msgs/msg/FluidPressure',
         f'{NS}/imu/data': 'sensor_msgs/msg/Imu', f'{NS}/rotation': 'sensor_msgs/msg/JointState',
         f'{NS}/reference': 'sensor_msgs/msg/JointState'}
RATE = 250.0
T0_NS = 1_754_000_000_000_000_000        # wall-clock stamps, like a realtime recording
LATENCY_NS = 180_000                     # recorder receive time = stamp + 0.18 ms


# ---------------------------------------------------------------------------- message sources
def _share_dir(pkg: str) -> Path:
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory(pkg))
    except Exception:  # noqa: BLE001 - no AMENT_PREFIX_PATH: the wheels' share/ in this prefix
        return Path(sys.prefix) / 'share' / pkg


_PRIMITIVES = {'bool', 'byte', 'char', 'float32', 'float64', 'int8', 'uint8', 'int16', 'uint16', 'int32',
               'uint32', 'int64', 'uint64', 'string'}


def _msg_deps(text: str, pkg: str) -> list:
    import re
    deps = set()
    for m in re.finditer(r'(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+', text):
        t = m.group(1)
        if t in _PRIMITIVES:
            continue
        deps.add(t if '/' in t else f'{pkg}/{t}')
    return sorted(deps)


def ros2msg_full_text(root: str) -> str:
    """The ``ros2msg`` schema text rosbag2_cpp's LocalMessageDefinitionSource::get_full_text
    builds from the installed .msg files (same regex, same ``=`` * 80 + ``MSG: `` blocks)."""
    seen: set = set()

    def load(name: str) -> tuple:
        pkg, *_, typ = name.split('/')
        return (_share_dir(pkg) / 'msg' / f'{typ}.msg').read_text(), pkg

    def rec(name: str) -> str:
        text, pkg = load(name)
        out = text
        for dep in _msg_deps(text, pkg):
            if dep not in seen:
                seen.add(dep)
                out += '\n' + '=' * 80 + '\n' + f'MSG: {dep}\n' + rec(dep)
        return out
    return rec(root)


@pytest.fixture(scope='module')
def run():
    return sb.simulate_closed_loop(setpoints_deg=(30.0, 60.0), hold=1.5, rate=RATE)


@pytest.fixture(scope='module')
def meta():
    return sb.run_metadata(setpoints_deg=(30.0, 60.0), hold=1.5, experiment='foreign')


def _stamp(ns: int) -> dict:
    return {'sec': ns // 1_000_000_000, 'nanosec': ns % 1_000_000_000}


def contract_messages(run) -> list:
    """(stamp_ns, topic, message dict) of the run on the five contract topics, time-ordered."""
    out = []
    for k in range(run['t'].size):
        ns = T0_NS + int(round(run['t'][k] * 1e9))
        st = _stamp(ns)
        phi, rate = float(run['phi'][k]), float(run['phi_dot'][k])
        out.append((ns, f'{NS}/pressure_cmd', {'header': {'stamp': st, 'frame_id': ''},
                                               'fluid_pressure': float(run['p_cmd'][k]), 'variance': 0.0}))
        out.append((ns, f'{NS}/pressure', {'header': {'stamp': st, 'frame_id': 'regulator'},
                                           'fluid_pressure': float(run['p'][k]), 'variance': 0.0}))
        cov = [1e-6, 0, 0, 0, 1e-6, 0, 0, 0, 1e-6]
        out.append((ns, f'{NS}/imu/data', {
            'header': {'stamp': st, 'frame_id': 'free_cap_imu'},
            'orientation': {'x': 0.0, 'y': 0.0, 'z': math.sin(phi / 2), 'w': math.cos(phi / 2)},
            'orientation_covariance': cov, 'angular_velocity': {'x': 0.0, 'y': 0.0, 'z': rate},
            'angular_velocity_covariance': cov, 'linear_acceleration': {'x': 0.0, 'y': 0.0, 'z': 9.81},
            'linear_acceleration_covariance': [1e-3, 0, 0, 0, 1e-3, 0, 0, 0, 1e-3]}))
        for topic, a, r in (('rotation', phi, rate), ('reference', float(run['ref'][k]), float(run['ref_rate'][k]))):
            out.append((ns, f'{NS}/{topic}', {'header': {'stamp': st, 'frame_id': ''}, 'name': ['rotation'],
                                              'position': [a], 'velocity': [r], 'effort': []}))
    return out


# ---------------------------------------------------------------------------- writers
def write_mcap_ros2(path: Path, msgs, compression: str) -> Path:
    """mcap-ros2-support's Writer (chunked; its own CDR encoder)."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer
    comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4}[compression]
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=64 * 1024, compression=comp)
        schemas = {t: w.register_msgdef(ty, ros2msg_full_text(ty)) for t, ty in TYPES.items()}
        for seq, (ns, topic, m) in enumerate(msgs):
            w.write_message(topic, schemas[topic], m, log_time=ns + LATENCY_NS, publish_time=ns, sequence=seq)
        w.finish()
    return path


def _encoders():
    from mcap_ros2._dynamic import serialize_dynamic
    return {ty: serialize_dynamic(ty, ros2msg_full_text(ty))[ty] for ty in set(TYPES.values())}


def write_mcap_plain(path: Path, msgs, chunked: bool, summary: bool, compression: str = 'zstd',
                     profile: str = 'ros2', library: str | None = None, channel_meta=None,
                     metadata_records=(), enable_crcs: bool = True) -> Path:
    """The ``mcap`` package's Writer directly (schemas ``ros2msg``, encoding ``cdr``)."""
    from mcap.writer import CompressionType, IndexType, Writer
    enc = _encoders()
    comp = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4, '': CompressionType.NONE}[compression]
    kw = {} if summary else dict(index_types=IndexType.NONE, repeat_channels=False, repeat_schemas=False,
                                 use_statistics=False, use_summary_offsets=False)
    with open(path, 'wb') as f:
        w = Writer(f, chunk_size=64 * 1024, compression=comp, use_chunking=chunked, enable_crcs=enable_crcs, **kw)
        w.start(profile=profile, **({'library': library} if library else {}))
        sids, cids = {}, {}
        for topic, ty in TYPES.items():
            if ty not in sids:
                sids[ty] = w.register_schema(ty, 'ros2msg', ros2msg_full_text(ty).encode())
            cids[topic] = w.register_channel(topic, 'cdr', sids[ty], (channel_meta or {}).get(topic, {}))
        for seq, (ns, topic, m) in enumerate(msgs):
            w.add_message(cids[topic], ns + LATENCY_NS, enc[TYPES[topic]](m), ns, sequence=seq)
        for name, data in metadata_records:
            w.add_metadata(name, data)
        w.finish()
    return path


# -- ros2 bag record (Jazzy) layout
_INF = {'sec': 9223372036, 'nsec': 854775807}


def _qos(reliability: str, depth: int) -> list:
    """offered_qos_profiles as rosbag2_storage (Jazzy) encodes a rclcpp::QoS for version 9."""
    return [{'history': 'keep_last', 'depth': depth, 'reliability': reliability, 'durability': 'volatile',
             'deadline': dict(_INF), 'lifespan': dict(_INF), 'liveliness': 'automatic',
             'liveliness_lease_duration': dict(_INF), 'avoid_ros_namespace_conventions': False}]


QOS = {f'{NS}/pressure_cmd': _qos('reliable', 10), f'{NS}/pressure': _qos('best_effort', 5),
       f'{NS}/imu/data': _qos('best_effort', 5), f'{NS}/rotation': _qos('reliable', 10),
       f'{NS}/reference': _qos('reliable', 10)}


def _type_hash(ty: str) -> str:
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY).hash_rihs01(ty)


def bag_metadata(storage: str, file_name: str, msgs, custom_data: dict) -> dict:
    """rosbag2_bagfile_information as rosbag2_storage's YAML convert<BagMetadata> writes it (v9)."""
    times = [ns + LATENCY_NS for ns, _, _ in msgs]
    start, dur = min(times), max(times) - min(times)
    counts: dict = {}
    for _, topic, _ in msgs:
        counts[topic] = counts.get(topic, 0) + 1
    return {
        'version': 9, 'storage_identifier': storage,
        'duration': {'nanoseconds': dur}, 'starting_time': {'nanoseconds_since_epoch': start},
        'message_count': len(msgs),
        'topics_with_message_count': [
            {'topic_metadata': {'name': t, 'type': ty, 'serialization_format': 'cdr',
                                'offered_qos_profiles': QOS[t], 'type_description_hash': _type_hash(ty)},
             'message_count': counts[t]} for t, ty in TYPES.items()],
        'compression_format': '', 'compression_mode': '',
        'relative_file_paths': [file_name],
        'files': [{'path': file_name, 'starting_time': {'nanoseconds_since_epoch': start},
                   'duration': {'nanoseconds': dur}, 'message_count': len(msgs)}],
        'custom_data': custom_data, 'ros_distro': 'jazzy'}


def write_ros2_record_mcap(parent: Path, msgs, custom_data: dict, preset: str = '') -> Path:
    name = 'rosbag2_2025_08_01-10_13_20'
    d = parent / name
    d.mkdir(parents=True)
    fname = f'{name}_0.mcap'
    info = bag_metadata('mcap', fname, msgs, custom_data)
    chan_meta = {t: {'offered_qos_profiles': yaml.safe_dump(QOS[t], sort_keys=False),
                     'topic_type_hash': _type_hash(ty)} for t, ty in TYPES.items()}
    # the storage plugin writes the "rosbag2" metadata record at close (update_metadata); it
    # serialises BagMetadata without the top-level key
    rec = [('rosbag2', {'serialized_metadata': yaml.safe_dump(info, sort_keys=False)})]
    compression = 'zstd' if preset == 'zstd_small' else ''
    write_mcap_plain(d / fname, msgs, chunked=True, summary=True, compression=compression, profile='ros2',
                     library='libmcap 1.4.0', channel_meta=chan_meta, metadata_records=rec,
                     enable_crcs=preset == 'zstd_small')
    (d / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    return d


_SQLITE_DDL = [  # rosbag2_storage_sqlite3 SqliteStorage::initialize (jazzy), schema version 4
    'CREATE TABLE schema(schema_version INTEGER PRIMARY KEY,ros_distro TEXT NOT NULL);',
    'CREATE TABLE metadata(id INTEGER PRIMARY KEY,metadata_version INTEGER NOT NULL,metadata TEXT NOT NULL);',
    'CREATE TABLE topics(id INTEGER PRIMARY KEY,name TEXT NOT NULL,type TEXT NOT NULL,'
    'serialization_format TEXT NOT NULL,offered_qos_profiles TEXT NOT NULL,type_description_hash TEXT NOT NULL);',
    'CREATE TABLE message_definitions(id INTEGER PRIMARY KEY,topic_type TEXT NOT NULL,encoding TEXT NOT NULL,'
    'encoded_message_definition TEXT NOT NULL,type_description_hash TEXT NOT NULL);',
    'CREATE TABLE messages(id INTEGER PRIMARY KEY,topic_id INTEGER NOT NULL,timestamp INTEGER NOT NULL, '
    'data BLOB NOT NULL);',
    'CREATE INDEX timestamp_idx ON messages (timestamp ASC);',
]


def write_ros2_record_sqlite(parent: Path, msgs, custom_data: dict) -> Path:
    name = 'rosbag2_2025_08_01-10_14_02'
    d = parent / name
    d.mkdir(parents=True)
    fname = f'{name}_0.db3'
    enc = _encoders()
    db = sqlite3.connect(d / fname)
    db.execute('PRAGMA journal_mode=MEMORY')   # rosbag2's default write pragmas
    db.execute('PRAGMA synchronous=OFF')
    for stmt in _SQLITE_DDL:
        db.execute(stmt)
    db.execute('INSERT INTO schema (schema_version, ros_distro) VALUES (?, ?)', (4, 'jazzy'))
    ids, defs = {}, set()
    for t, ty in TYPES.items():
        cur = db.execute('INSERT INTO topics(name, type, serialization_format, offered_qos_profiles, '
                         'type_description_hash) VALUES (?, ?, ?, ?, ?)',
                         (t, ty, 'cdr', yaml.safe_dump(QOS[t], sort_keys=False), _type_hash(ty)))
        ids[t] = cur.lastrowid
        if ty not in defs:
            defs.add(ty)
            db.execute('INSERT INTO message_definitions (topic_type, encoding, encoded_message_definition, '
                       'type_description_hash) VALUES (?, ?, ?, ?)', (ty, 'ros2msg', ros2msg_full_text(ty),
                                                                      _type_hash(ty)))
    db.executemany('INSERT INTO messages (timestamp, topic_id, data) VALUES (?, ?, ?);',
                   [(ns + LATENCY_NS, ids[t], enc[TYPES[t]](m)) for ns, t, m in msgs])
    info = bag_metadata('sqlite3', fname, msgs, custom_data)
    db.execute('INSERT INTO metadata (metadata_version, metadata) VALUES (?, ?)',
               (9, yaml.safe_dump(info, sort_keys=False)))
    db.commit()
    db.close()
    (d / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}, sort_keys=False))
    return d


KINDS = ['mcap_ros2_zstd', 'mcap_ros2_lz4', 'mcap_unchunked', 'mcap_unchunked_nosummary',
         'mcap_zstd_nosummary_noindex', 'ros2_record_mcap', 'ros2_record_mcap_zstd_small', 'ros2_record_sqlite3']


@pytest.fixture(scope='module')
def foreign(tmp_path_factory, run, meta):
    msgs = contract_messages(run)
    root = tmp_path_factory.mktemp('foreign')
    custom = {'free_bench': json.dumps(meta)}
    bags = {
        'mcap_ros2_zstd': write_mcap_ros2(root / 'ros2_zstd.mcap', msgs, 'zstd'),
        'mcap_ros2_lz4': write_mcap_ros2(root / 'ros2_lz4.mcap', msgs, 'lz4'),
        'mcap_unchunked': write_mcap_plain(root / 'unchunked.mcap', msgs, chunked=False, summary=True),
        'mcap_unchunked_nosummary': write_mcap_plain(root / 'unchunked_nosum.mcap', msgs, chunked=False,
                                                     summary=False),
        'mcap_zstd_nosummary_noindex': write_mcap_plain(root / 'zstd_nosum.mcap', msgs, chunked=True,
                                                        summary=False),
        'ros2_record_mcap': write_ros2_record_mcap(root / 'rec_default', msgs, custom),
        'ros2_record_mcap_zstd_small': write_ros2_record_mcap(root / 'rec_zstd', msgs, custom, 'zstd_small'),
        'ros2_record_sqlite3': write_ros2_record_sqlite(root / 'rec_sqlite', msgs, custom),
    }
    return bags


# ---------------------------------------------------------------------------- independent read
def _mcap_file(path: Path) -> Path:
    return path if path.is_file() else next(path.glob('*.mcap'))


def independent_read(path: Path) -> dict:
    """topic -> dict(log (ns), stamp (ns), cols) decoded by mcap-ros2-support (MCAP) or rosbags (sqlite3)."""
    raw: dict = {}
    if path.is_file() or any(path.glob('*.mcap')):
        from mcap.reader import NonSeekingReader
        from mcap_ros2.decoder import DecoderFactory
        with open(_mcap_file(path), 'rb') as f:
            r = NonSeekingReader(f, decoder_factories=[DecoderFactory()])
            for _schema, channel, message, m in r.iter_decoded_messages():
                raw.setdefault(channel.topic, []).append((message.log_time, m))
        get = getattr
    else:
        from rosbags.highlevel import AnyReader
        with AnyReader([path]) as r:
            for conn, t, data in r.messages():
                raw.setdefault(conn.topic, []).append((t, r.deserialize(data, conn.msgtype)))
        get = getattr
    out = {}
    for topic, items in raw.items():
        items.sort(key=lambda x: x[0])
        ms = [m for _, m in items]
        d = {'log': np.array([t for t, _ in items], np.int64),
             'stamp': np.array([get(m.header.stamp, 'sec') * 1_000_000_000 + get(m.header.stamp, 'nanosec')
                                for m in ms], np.int64)}
        ty = TYPES[topic]
        if ty.endswith('FluidPressure'):
            d['cols'] = {'fluid_pressure': np.array([m.fluid_pressure for m in ms]),
                         'variance': np.array([m.variance for m in ms])}
        elif ty.endswith('JointState'):
            assert all(list(m.name) == ['rotation'] for m in ms)
            d['cols'] = {'rotation': np.array([m.position[0] for m in ms]),
                         'rotation.velocity': np.array([m.velocity[0] for m in ms])}
        else:
            d['cols'] = {f'orientation.{a}': np.array([getattr(m.orientation, a) for m in ms]) for a in 'xyzw'}
            d['cols']['angular_velocity.z'] = np.array([m.angular_velocity.z for m in ms])
        out[topic] = d
    return out


def as_bagdata(ind: dict, meta: dict) -> BagData:
    """The independent read as the BagData the analysis functions take (header-stamp time base)."""
    bag = BagData()
    bag.meta = dict(meta)
    bag.custom_data = {'free_bench': json.dumps(meta)}
    for topic, d in ind.items():
        bag[topic] = TopicData(topic, TYPES[topic], d['stamp'] * 1e-9, d['log'], d['stamp'], dict(d['cols']),
                               time_source='header')
    bag.connections = {t: TYPES[t] for t in ind}
    bag.counts = {t: len(d['log']) for t, d in ind.items()}
    return bag


def _has_custom(kind: str) -> bool:
    return kind.startswith('ros2_record')


# ---------------------------------------------------------------------------- tests
@pytest.mark.parametrize('kind', KINDS)
def test_info_matches_independent_reader(foreign, run, kind, capsys):
    path = foreign[kind]
    ind = independent_read(path)
    assert set(ind) == set(TYPES) and all(len(d['log']) == run['t'].size for d in ind.values())
    info = bagtools.bag_info(path)
    assert info['complete'], info['warnings']
    assert info['message_count'] == sum(len(d['log']) for d in ind.values())
    lo = min(int(d['log'][0]) for d in ind.values())
    hi = max(int(d['log'][-1]) for d in ind.values())
    assert (info['start_ns'], info['end_ns']) == (lo, hi)
    assert info['duration_s'] == pytest.approx((hi - lo) * 1e-9, abs=1e-9)
    by = {t['name']: t for t in info['topics']}
    for topic, d in ind.items():
        assert by[topic]['type'] == TYPES[topic]
        assert by[topic]['count'] == d['log'].size
        assert by[topic]['first_s'] == pytest.approx(d['log'][0] * 1e-9, abs=1e-9)
        assert by[topic]['last_s'] == pytest.approx(d['log'][-1] * 1e-9, abs=1e-9)
    if _has_custom(kind):   # the layout is a real rosbag2 bag for rosbags too
        from rosbags.highlevel import AnyReader
        with AnyReader([path]) as r:
            assert sum(1 for _ in r.messages()) == info['message_count']
            assert {c.topic: c.msgtype for c in r.connections} == TYPES
        assert info['run_metadata']['experiment'] == 'foreign'
        assert info['storage'] == ('sqlite3' if kind.endswith('sqlite3') else 'mcap')
    assert bagtools.info_main([str(path)]) == 0
    out = capsys.readouterr().out
    assert f'Messages:       {info["message_count"]}' in out


@pytest.mark.parametrize('kind', KINDS)
def test_export_csv_matches_independent_reader(foreign, kind, tmp_path):
    path = foreign[kind]
    ind = independent_read(path)
    out = tmp_path / 'x.csv'
    topics = ['pressure_cmd', 'pressure', 'rotation', 'reference', 'imu/data']
    assert bagtools.export_main([str(path), '-o', str(out), '--absolute', '-t',
                                 *[f'{NS}/{t}' for t in topics]]) == 0
    rows = list(csv.reader(open(out)))
    head = rows[0]
    data = np.array(rows[1:], dtype=float)
    want = ['t', f'{NS}/pressure_cmd:fluid_pressure', f'{NS}/pressure:fluid_pressure', f'{NS}/rotation:rotation',
            f'{NS}/rotation:rotation.velocity', f'{NS}/reference:rotation', f'{NS}/imu/data:orientation.w',
            f'{NS}/imu/data:angular_velocity.z']
    assert all(c in head for c in want), head
    base = ind[f'{NS}/pressure_cmd']
    assert data.shape[0] == base['log'].size
    np.testing.assert_allclose(data[:, 0], base['stamp'] * 1e-9, rtol=0, atol=1e-6)   # header stamps, %.10g
    for col in want[1:]:
        topic, name = col.split(':')
        np.testing.assert_allclose(data[:, head.index(col)], ind[topic]['cols'][name], rtol=1e-9, atol=1e-12,
                                   err_msg=f'{kind} {col}')
    # first/last values as numbers
    assert data[0, head.index(want[3])] == pytest.approx(ind[f'{NS}/rotation']['cols']['rotation'][0], abs=1e-12)
    assert data[-1, head.index(want[1])] == pytest.approx(ind[f'{NS}/pressure_cmd']['cols']['fluid_pressure'][-1],
                                                          rel=1e-9)


_VOLATILE = {'bag', 'storage', 'files', 'warnings', 'partial'}


def _strip(d: dict) -> dict:
    return {k: v for k, v in d.items() if k not in _VOLATILE and k != 'topics'}


@pytest.mark.parametrize('kind', KINDS)
def test_report_and_validate_match_independent_reader(foreign, meta, kind, tmp_path, monkeypatch):
    path = foreign[kind]
    ind = as_bagdata(independent_read(path), meta if _has_custom(kind) else {})
    ours = report_mod.report_run(path, out_dir=tmp_path / 'ours', plot=False)
    assert not ours['partial'] and ours['steps'], ours.get('note')
    assert ours['rotation_source'] == f'{NS}/rotation'
    pv = validate_mod.validate_bag(path, params='thesis_sec6_2_40deg', out_dir=tmp_path / 'ours', plot=False)
    with monkeypatch.context() as mp:
        mp.setattr(report_mod, 'read_bag', lambda p, *a, **k: ind)
        mp.setattr(validate_mod, 'read_bag', lambda p, *a, **k: ind)
        ref = report_mod.report_run(path, out_dir=tmp_path / 'ref', plot=False)
        vref = validate_mod.validate_bag(path, params='thesis_sec6_2_40deg', out_dir=tmp_path / 'ref', plot=False)
    a, b = json.loads(json.dumps(_strip(ours))), json.loads(json.dumps(_strip(ref)))
    assert _close(a, b)
    assert {t: (v['count'], v['type']) for t, v in ours['topics'].items()} == \
        {t: (v['count'], v['type']) for t, v in ref['topics'].items()}
    if _has_custom(kind):
        assert ours['experiment'] == 'foreign' and ours['p_max_pa'] == pytest.approx(meta['p_max'])
    assert pv['rotation']['rmsd'] == pytest.approx(vref['rotation']['rmsd'], rel=1e-9)
    assert pv['rotation']['samples'] == vref['rotation']['samples'] > 0
    assert 0 < pv['rotation']['rmsd'] < 0.5       # the model drives the same FREE: a meaningful fit


def _close(a, b, path='') -> bool:
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f'{path}: keys {set(a) ^ set(b)}'
        return all(_close(a[k], b[k], f'{path}.{k}') for k in a)
    if isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), path
        return all(_close(x, y, f'{path}[{i}]') for i, (x, y) in enumerate(zip(a, b)))
    if isinstance(a, float) and isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-9, abs=1e-12, nan_ok=True), path
        return True
    assert a == b, path
    return True


def test_cli_report_validate_on_ros2_record_bag(foreign, tmp_path):
    """The CLI entry points on the ``ros2 bag record`` layout (parameter set from custom_data)."""
    import subprocess
    free = Path(__file__).resolve().parents[3] / 'free'
    path = foreign['ros2_record_mcap']
    for tool in (['report', '--no-plot', '--json'], ['validate', '--no-plot', '--json']):
        p = subprocess.run([str(free), tool[0], str(path), '--out', str(tmp_path / tool[0]), *tool[1:]],
                           capture_output=True, text=True, timeout=120)
        assert p.returncode == 0, p.stderr
        assert 'Traceback' not in p.stderr
        doc = json.loads(p.stdout)
        if tool[0] == 'validate':
            assert doc['params_source'].startswith("parameter set 'thesis_sec6_2_40deg'")
            assert doc['rotation']['rmsd'] is not None
        else:
            assert doc['experiment'] == 'foreign' and doc['steps']


@pytest.fixture(scope='module')
def ros1_mcap(tmp_path_factory):
    """A ROS 1 MCAP (profile ros1, ros1msg schema, ros1 message encoding) from the mcap Writer."""
    import struct

    from mcap.writer import Writer
    path = tmp_path_factory.mktemp('ros1') / 'ros1.mcap'
    with open(path, 'wb') as f:
        w = Writer(f)
        w.start(profile='ros1')
        sid = w.register_schema('std_msgs/Float64', 'ros1msg', b'float64 data\n')
        cid = w.register_channel(f'{NS}/pressure', 'ros1', sid)
        for k in range(50):
            w.add_message(cid, T0_NS + k * 4_000_000, struct.pack('<d', 100.0 * k), T0_NS + k * 4_000_000)
        w.finish()
    return path


@pytest.mark.parametrize('tool', ['info', 'export', 'report', 'validate'])
def test_ros1_mcap_refused_with_one_line_reason(ros1_mcap, tool, tmp_path, capsys):
    main = {'info': bagtools.info_main, 'export': bagtools.export_main, 'report': report_mod.main,
            'validate': validate_mod.main}[tool]
    extra = {'report': ['--no-plot', '--out', str(tmp_path)],
             'validate': ['--no-plot', '--params', 'thesis_sec6_2_40deg', '--out', str(tmp_path)]}.get(tool, [])
    assert main([str(ros1_mcap), *extra]) == 1
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and 'Traceback' not in err, err
    assert "unsupported message encoding 'ros1'" in err and 'ros1.mcap' in err, err
