"""bagio: fast extraction equals the typestore decoding; damaged bags; synthbag encoders."""
import math
import os
import shutil

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag.data import BagError
from free_analysis.bag.mcap_scan import McapScan
from free_analysis.bag.reader import BagReader, read_bag
from free_analysis.bag.sqlite_scan import SqliteScan
from free_analysis.signals import rotation_signal
from rosbags.typesys import Stores, get_typestore

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types


def _stamp(ns):
    sec, nsec = divmod(int(ns), 1_000_000_000)
    return T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nsec)


def _hdr(ns, frame=''):
    return T['std_msgs/msg/Header'](stamp=_stamp(ns), frame_id=frame)


def _varied_messages(rng, n=400):
    """Messages of many shapes, serialised by the typestore (independent of our encoders)."""
    frames = ['', 'r', 'regulator', 'abcdefgh']
    joint_sets = [(['rotation'], 1, 1, 0), (['extension', 'rotation'], 2, 2, 2), (['rotatiom'], 1, 1, 0),
                  ([], 1, 0, 0), (['rotation'], 1, 1, 0)]
    out = []
    t = 1_000_000
    for k in range(n):
        t += int(rng.integers(1, 3_000_000))
        stamp = 0 if k % 37 == 0 else t - int(rng.integers(0, 1000))
        which = k % 8
        if which == 0:
            m = T['sensor_msgs/msg/FluidPressure'](header=_hdr(stamp, frames[k % 4]),
                                                   fluid_pressure=float(rng.normal(3e4, 1e4)), variance=float(k))
            out.append((t, '/a/pressure', 'sensor_msgs/msg/FluidPressure', m))
        elif which == 1:
            names, npos, nvel, neff = joint_sets[(k // 8) % len(joint_sets)]
            m = T['sensor_msgs/msg/JointState'](header=_hdr(stamp), name=list(names),
                                                position=rng.normal(size=npos), velocity=rng.normal(size=nvel),
                                                effort=rng.normal(size=neff))
            out.append((t, '/a/js', 'sensor_msgs/msg/JointState', m))
        elif which == 2:
            v = rng.normal(size=10)
            if k % 5 == 0:
                v[3] = np.nan
            m = T['sensor_msgs/msg/Imu'](
                header=_hdr(stamp, 'imu_link'),
                orientation=T['geometry_msgs/msg/Quaternion'](x=v[0], y=v[1], z=v[2], w=v[3]),
                orientation_covariance=rng.normal(size=9),
                angular_velocity=T['geometry_msgs/msg/Vector3'](x=v[4], y=v[5], z=v[6]),
                angular_velocity_covariance=rng.normal(size=9),
                linear_acceleration=T['geometry_msgs/msg/Vector3'](x=v[7], y=v[8], z=v[9]),
                linear_acceleration_covariance=rng.normal(size=9))
            out.append((t, '/a/imu', 'sensor_msgs/msg/Imu', m))
        elif which == 3:
            out.append((t, '/a/f', 'std_msgs/msg/Float64', T['std_msgs/msg/Float64'](data=float(rng.normal()))))
        elif which == 4:
            out.append((t, '/a/b', 'std_msgs/msg/Bool', T['std_msgs/msg/Bool'](data=bool(k % 3))))
        elif which == 5:
            pt = T['trajectory_msgs/msg/JointTrajectoryPoint'](
                positions=rng.normal(size=1), velocities=np.zeros(1), accelerations=np.zeros(0), effort=np.zeros(0),
                time_from_start=T['builtin_interfaces/msg/Duration'](sec=1, nanosec=500))
            m = T['trajectory_msgs/msg/JointTrajectory'](header=_hdr(stamp), joint_names=['rotation'],
                                                        points=[pt] * (1 + k % 3))
            out.append((t, '/a/traj', 'trajectory_msgs/msg/JointTrajectory', m))
        elif which == 6:
            out.append((t, '/clock', 'rosgraph_msgs/msg/Clock', T['rosgraph_msgs/msg/Clock'](clock=_stamp(t))))
        else:
            m = T['std_msgs/msg/Int32'](data=int(rng.integers(-2**31, 2**31 - 1)))
            out.append((t, '/a/i', 'std_msgs/msg/Int32', m))
    return [(t, topic, typ, bytes(TS.serialize_cdr(m, typ))) for t, topic, typ, m in out]


def _flat(obj, prefix=''):
    for name in obj.__dataclass_fields__:
        if name == '__msgtype__':
            continue
        v = getattr(obj, name)
        path = prefix + name
        if hasattr(v, '__dataclass_fields__'):
            yield from _flat(v, path + '.')
        elif isinstance(v, (bool, int, float, np.ndarray)):
            yield path, v


def _assert_same(bag, msgs):
    """Every numeric field of every message equals the typestore's decoding."""
    by = {}
    for t, topic, typ, data in msgs:
        by.setdefault(topic, []).append((t, typ, TS.deserialize_cdr(data, typ)))
    assert set(by) == set(bag)
    for topic, lst in by.items():
        td = bag[topic]
        assert len(td) == len(lst), topic
        assert np.array_equal(td.log_time, [x[0] for x in lst])
        for i, (_, typ, m) in enumerate(lst):
            if typ == 'sensor_msgs/msg/JointState':
                names = list(m.name)
                for k in range(len(m.position)):
                    jn = names[k] if k < len(names) else f'position[{k}]'
                    assert td[jn][i] == m.position[k]
                for part in ('velocity', 'effort'):
                    arr = getattr(m, part)
                    for k in range(len(arr)):
                        jn = names[k] if k < len(names) else f'{part}[{k}]'
                        assert td[f'{jn}.{part}'][i] == arr[k]
                continue
            for path, v in _flat(m):
                if path in ('header.stamp.sec', 'header.stamp.nanosec'):
                    assert td.stamp[i] == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                    continue
                got = td[path][i]
                if isinstance(v, np.ndarray):
                    assert np.array_equal(got, v, equal_nan=True), (topic, path, i)
                elif isinstance(v, float) and math.isnan(v):
                    assert math.isnan(got)
                else:
                    assert got == v, (topic, path, i, got, v)


@pytest.mark.parametrize('storage,compress', [('mcap', False), ('mcap', True), ('sqlite3', False),
                                              ('sqlite3', True)])
def test_bagio_equals_typestore_on_every_field(tmp_path, storage, compress):
    rng = np.random.default_rng(7)
    msgs = _varied_messages(rng)
    sb.write_messages(tmp_path / 'bag', msgs, storage=storage, metadata={'experiment': 'x', 'channel': 3},
                      compress=compress)
    bag = read_bag(tmp_path / 'bag')
    assert bag.warnings == []
    assert not bag.truncated
    assert bag.meta == {'experiment': 'x', 'channel': 3}
    _assert_same(bag, msgs)
    # several layouts were needed (different frame_id / joint names at one message size)
    assert bag['/a/js'].strings['name'] in (['rotation'], ['extension', 'rotation'], ['rotatiom'], [])
    assert 'rotatiom' in bag['/a/js'].columns and 'extension' in bag['/a/js'].columns
    # types with sequences of structs fall back to per-message decoding
    assert bag['/a/traj'].messages is not None and len(bag['/a/traj'].messages) == len(bag['/a/traj'])


def test_time_base_header_or_log_time(tmp_path):
    msgs = [(1_000, '/x/p', sb.FLUID_PRESSURE, sb.encode_fluid_pressure(5_000_000_000, 1.0)),
            (2_000, '/x/p', sb.FLUID_PRESSURE, sb.encode_fluid_pressure(5_002_000_000, 2.0)),
            (3_000, '/x/z', sb.FLUID_PRESSURE, sb.encode_fluid_pressure(0, 3.0)),
            (4_000, '/x/f', sb.FLOAT64, sb.encode_float64(4.0))]
    sb.write_messages(tmp_path / 'bag', msgs)
    bag = read_bag(tmp_path / 'bag')
    assert bag['/x/p'].time_source == 'header'
    assert np.allclose(bag['/x/p'].t, [5.0, 5.002])
    assert bag['/x/z'].time_source == 'log' and bag['/x/z'].t[0] == pytest.approx(3e-6)
    assert bag['/x/f'].time_source == 'log' and bag['/x/f']['data'][0] == 4.0


def test_encoders_match_typestore():
    fp = T['sensor_msgs/msg/FluidPressure'](header=_hdr(1_234_567_890_123, 'regulator'), fluid_pressure=1.5,
                                            variance=0.25)
    assert sb.encode_fluid_pressure(1_234_567_890_123, 1.5, 0.25, 'regulator') == \
        bytes(TS.serialize_cdr(fp, sb.FLUID_PRESSURE))
    js = T['sensor_msgs/msg/JointState'](header=_hdr(42, 'f'), name=['extension', 'rotation'],
                                         position=np.array([1.0, 2.0]), velocity=np.array([]), effort=np.array([3.0]))
    assert sb.encode_joint_state(42, ['extension', 'rotation'], [1, 2], [], [3], 'f') == \
        bytes(TS.serialize_cdr(js, sb.JOINT_STATE))
    phi = 0.7
    m = TS.deserialize_cdr(sb.imu_about_z(99, phi, 0.3), sb.IMU)
    assert m.orientation.w == pytest.approx(math.cos(phi / 2)) and m.orientation.z == pytest.approx(math.sin(phi / 2))
    assert m.angular_velocity.z == 0.3 and m.header.frame_id == 'free_cap_imu'
    im = T['sensor_msgs/msg/Imu'](header=_hdr(5, 'i'),
                                  orientation=T['geometry_msgs/msg/Quaternion'](x=1, y=2, z=3, w=4),
                                  orientation_covariance=np.arange(9.0),
                                  angular_velocity=T['geometry_msgs/msg/Vector3'](x=5, y=6, z=7),
                                  angular_velocity_covariance=np.arange(9.0) + 1,
                                  linear_acceleration=T['geometry_msgs/msg/Vector3'](x=8, y=9, z=10),
                                  linear_acceleration_covariance=np.arange(9.0) + 2)
    assert sb.encode_imu(5, (4, 1, 2, 3), (5, 6, 7), (8, 9, 10), np.arange(9.0), np.arange(9.0) + 1,
                         np.arange(9.0) + 2, 'i') == bytes(TS.serialize_cdr(im, sb.IMU))


def _bench_bag(path, n=3000, storage='mcap'):
    t = np.arange(n) / 500.0
    sb.write_series_bag(path, storage=storage, metadata={'experiment': 'e', 'channel': 0},
                        pressure_cmd=(t, 1e3 * t), pressure=(t, 2e3 * t), rotation=(t, 0.1 * t, np.ones(n)),
                        imu=(t, 0.1 * t, np.ones(n)))
    return t


def test_run_dir_bag_dir_file_and_relative_topics(tmp_path):
    _bench_bag(tmp_path / 'run' / 'bag')
    for p in (tmp_path / 'run', tmp_path / 'run' / 'bag', tmp_path / 'run' / 'bag' / 'bag.mcap'):
        bag = read_bag(p, topics=['pressure', '/free0/rotation'])
        assert set(bag) == {'/free0/pressure', '/free0/rotation'}
        assert bag.topic('pressure') is bag['/free0/pressure']
        assert len(bag['/free0/rotation']) == 3000
    # reading a storage file directly: no metadata.yaml semantics, still the data
    rot = rotation_signal(read_bag(tmp_path / 'run'))
    assert rot[2] == '/free0/rotation'
    imu = rotation_signal(read_bag(tmp_path / 'run', topics=['imu/data']))
    assert imu[2] == '/free0/imu/data'
    assert np.allclose(imu[1], 0.1 * np.arange(3000) / 500.0, atol=1e-12)


def test_errors_are_clear(tmp_path):
    with pytest.raises(BagError, match='no such file'):
        read_bag(tmp_path / 'nope')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(BagError, match='no bag here'):
        read_bag(tmp_path / 'empty')
    (tmp_path / 'e2').mkdir()
    (tmp_path / 'e2' / 'x.mcap').write_bytes(b'')
    with pytest.raises(BagError, match='empty'):
        read_bag(tmp_path / 'e2')
    (tmp_path / 'e3').mkdir()
    (tmp_path / 'e3' / 'x.mcap').write_bytes(b'hello world, not an mcap file' * 10)
    with pytest.raises(BagError, match='not an MCAP'):
        read_bag(tmp_path / 'e3')
    (tmp_path / 'e4').mkdir()
    (tmp_path / 'e4' / 'x.db3').write_bytes(os.urandom(5000))
    with pytest.raises(BagError):
        read_bag(tmp_path / 'e4')
    (tmp_path / 'e5').mkdir()
    (tmp_path / 'e5' / 'metadata.yaml').write_text('{{{ not yaml')
    with pytest.raises(BagError, match='no bag here'):
        read_bag(tmp_path / 'e5')


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_truncated_bag_gives_prefix_and_warning(tmp_path, storage):
    _bench_bag(tmp_path / 'full', n=6000, storage=storage)
    full = read_bag(tmp_path / 'full')
    f = next((tmp_path / 'full').glob('*.mcap' if storage == 'mcap' else '*.db3'))
    data = f.read_bytes()
    rng = np.random.default_rng(11)
    for cut in rng.integers(len(data) // 10, len(data) - 1, 3):
        d = tmp_path / f'cut{cut}'
        d.mkdir()
        (d / f.name).write_bytes(data[:cut])
        bag = read_bag(d)
        assert bag.truncated and bag.warnings
        assert any('metadata.yaml missing' in w for w in bag.warnings)
        n = sum(len(v) for v in bag.values())
        assert 0 < n < sum(len(v) for v in full.values())
        for topic, td in bag.items():
            ref = full[topic]
            assert np.array_equal(td.log_time, ref.log_time[:len(td)])
            for c, arr in td.columns.items():
                assert np.array_equal(arr, ref[c][:len(td)], equal_nan=True)


def test_corrupt_record_in_mcap_is_a_warning(tmp_path):
    _bench_bag(tmp_path / 'b', n=20000)
    f = tmp_path / 'b' / 'b.mcap'
    data = bytearray(f.read_bytes())
    # break the footer (-> linear scan) and put garbage where the 3rd chunk starts
    data[-8:] = b'XXXXXXXX'
    shutil.copy(f, tmp_path / 'probe.mcap')
    scan = McapScan(tmp_path / 'probe.mcap')
    third = scan.chunks[2].offset
    scan.close()
    data[third:third + 9] = b'\xee' + b'\xff' * 8
    f.write_bytes(bytes(data))
    bag = read_bag(tmp_path / 'b')
    assert bag.truncated
    assert any('corrupt record' in w for w in bag.warnings)
    assert 0 < len(bag['/free0/pressure']) < 20000


def test_iter_raw_is_time_ordered_and_byte_identical(tmp_path):
    rng = np.random.default_rng(3)
    msgs = _varied_messages(rng, 200)
    sb.write_messages(tmp_path / 'bag', msgs)
    with BagReader(tmp_path / 'bag') as r:
        got = list(r.iter_raw())
    assert [(t, topic, data) for t, topic, _, data in got] == [(t, topic, data) for t, topic, _, data in msgs]


def test_bench_script_runs_small(tmp_path):
    import importlib.util
    from pathlib import Path
    root = Path(__file__).resolve().parents[3]
    spec = importlib.util.spec_from_file_location('bench_bag_read', root / 'bench' / 'bench_bag_read.py')
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    res = mod.run(minutes=0.02, workdir=str(tmp_path))
    assert res['equal'] and res['messages'] == 5 * 600
    for k in ('floor', 'iterate', 'plain', 'bagio'):
        assert res[k]['seconds'] > 0
    assert 'ratio_plain_over_bagio' in res and res['machine']['nproc'] >= 1
    assert '| free_analysis.bag.reader.read_bag |' in mod.format_result(res)


def test_sqlite_row_path_equals_concat_path(tmp_path, monkeypatch):
    rng = np.random.default_rng(9)
    msgs = _varied_messages(rng, 300)
    sb.write_messages(tmp_path / 'bag', msgs, storage='sqlite3')
    fast = read_bag(tmp_path / 'bag')
    monkeypatch.setattr(SqliteScan, '_concat_batches', lambda self, wanted: None)
    monkeypatch.setattr(SqliteScan, 'SQL_BATCH_ROWS', 7)
    slow = read_bag(tmp_path / 'bag')
    _assert_same(slow, msgs)
    _assert_same(fast, msgs)


def test_sqlite_concat_in_small_batches(tmp_path, monkeypatch):
    rng = np.random.default_rng(10)
    msgs = _varied_messages(rng, 300)
    sb.write_messages(tmp_path / 'bag', msgs, storage='sqlite3')
    monkeypatch.setattr(SqliteScan, 'SQL_BATCH_ROWS', 17)
    _assert_same(read_bag(tmp_path / 'bag'), msgs)


def test_unchunked_mcap_with_toplevel_messages(tmp_path):
    """MCAP files may hold messages as top-level records (no chunks); read them too."""
    import struct
    from io import BytesIO

    from rosbags.rosbag2.storage_mcap import write_record, write_string, write_uint16, write_uint32, write_uint64
    msgdef, _ = TS.generate_msgdef(sb.FLUID_PRESSURE, ros_version=2)
    f = BytesIO()
    f.write(b'\x89MCAP0\r\n')
    r = BytesIO(); write_string(r, 'ros2'); write_string(r, 'test'); write_record(f, 0x01, r)
    r = BytesIO(); write_uint16(r, 1); write_string(r, sb.FLUID_PRESSURE); write_string(r, 'ros2msg')
    write_string(r, msgdef); write_record(f, 0x03, r)
    r = BytesIO(); write_uint16(r, 7); write_uint16(r, 1); write_string(r, '/free0/pressure'); write_string(r, 'cdr')
    write_uint32(r, 0); write_record(f, 0x04, r)
    for k in range(50):
        r = BytesIO(); write_uint16(r, 7); write_uint32(r, k); write_uint64(r, 1000 + k); write_uint64(r, 1000 + k)
        r.write(sb.encode_fluid_pressure(5_000_000 * k, float(k))); write_record(f, 0x05, r)
    r = BytesIO(); write_uint32(r, 0); write_record(f, 0x0F, r)
    r = BytesIO(); r.write(struct.pack('<QQI', 0, 0, 0)); write_record(f, 0x02, r)
    f.write(b'\x89MCAP0\r\n')
    (tmp_path / 'b').mkdir()
    (tmp_path / 'b' / 'b.mcap').write_bytes(f.getvalue())
    bag = read_bag(tmp_path / 'b' / 'b.mcap')
    td = bag['/free0/pressure']
    assert np.array_equal(td['fluid_pressure'], np.arange(50.0))
    assert np.array_equal(td.log_time, 1000 + np.arange(50))
    assert np.allclose(td.t, 0.005 * np.arange(50))
