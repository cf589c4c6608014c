"""bagtools: info, export, recover (truncation at random points, SIGKILLed writers, WAL)."""
import csv
import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag import tools as bagtools
from free_analysis.bag.reader import read_bag
from rosbags.rosbag2 import Reader


def _bag(path, n=5000, storage='mcap', meta=None):
    t = np.arange(n) / 500.0
    sb.write_series_bag(path, storage=storage, metadata=meta or {'experiment': 'e', 'channel': 0, 'p_max': 1.0},
                        pressure_cmd=(t, 1e3 * t), pressure=(t, 2e3 * t), rotation=(t, 0.1 * t, np.ones(n)),
                        imu=(t, 0.1 * t, np.ones(n)))
    return t


def _rosbags_count(path):
    with Reader(path) as r:
        return sum(1 for _ in r.messages())


def test_info_text_and_json(tmp_path, capsys):
    _bag(tmp_path / 'b', n=1000)
    info = bagtools.bag_info(tmp_path / 'b')
    assert info['message_count'] == 4000 and info['complete'] and info['storage'] == 'mcap'
    assert info['duration_s'] == pytest.approx(999 / 500.0)
    rot = next(t for t in info['topics'] if t['name'] == '/free0/rotation')
    assert rot['count'] == 1000 and rot['type'] == 'sensor_msgs/msg/JointState'
    assert rot['rate_hz'] == pytest.approx(500.0)
    assert info['run_metadata']['experiment'] == 'e'
    assert bagtools.info_main([str(tmp_path / 'b')]) == 0
    out = capsys.readouterr().out
    assert '/free0/imu/data' in out and '500.0 Hz' in out and 'experiment: "e"' in out
    assert bagtools.info_main([str(tmp_path / 'b'), '--json']) == 0
    assert json.loads(capsys.readouterr().out)['message_count'] == 4000
    assert bagtools.info_main([str(tmp_path / 'nope')]) == 1
    assert 'info:' in capsys.readouterr().err


def test_export_csv_one_time_base(tmp_path, capsys):
    t = np.arange(0, 1, 0.002)
    t_slow = np.arange(0, 1, 0.1)
    sb.write_series_bag(tmp_path / 'b', rotation=(t, np.sin(t)), pressure=(t_slow, 10 * t_slow))
    out = tmp_path / 'x.csv'
    assert bagtools.export_main([str(tmp_path / 'b'), '-o', str(out), '-t', 'rotation', 'pressure']) == 0
    rows = list(csv.reader(open(out)))
    head = rows[0]
    assert head[0] == 't' and '/free0/rotation:rotation' in head and '/free0/pressure:fluid_pressure' in head
    data = np.array(rows[1:], dtype=float)
    assert data.shape[0] == t.size                         # base = the busiest topic (rotation)
    assert np.allclose(data[:, head.index('/free0/rotation:rotation')], np.sin(t), atol=1e-9)
    p = data[:, head.index('/free0/pressure:fluid_pressure')]
    assert np.allclose(p, 10 * np.floor(t / 0.1 + 1e-9) * 0.1, atol=1e-9)   # zero-order hold
    # a fixed-rate base with linear interpolation
    assert bagtools.export_main([str(tmp_path / 'b'), '-o', str(out), '--rate', '20', '--method', 'linear']) == 0
    data = np.array(list(csv.reader(open(out)))[1:], dtype=float)
    assert data.shape[0] == 20 and np.allclose(np.diff(data[:, 0]), 0.05)
    assert bagtools.export_main([str(tmp_path / 'b'), '-t', 'nope']) == 1
    assert 'not in the bag' in capsys.readouterr().err


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
def test_recover_after_truncation_at_random_points(tmp_path, storage):
    _bag(tmp_path / 'full', storage=storage)
    full = read_bag(tmp_path / 'full')
    f = next(p for p in (tmp_path / 'full').iterdir() if p.suffix in ('.mcap', '.db3'))
    data = f.read_bytes()
    rng = np.random.default_rng(5 if storage == 'mcap' else 6)
    for i, cut in enumerate(rng.integers(4096, len(data) - 1, 4)):
        d = tmp_path / f'cut{i}'
        d.mkdir()
        (d / f.name).write_bytes(data[:cut])
        with pytest.raises(Exception):  # noqa: B017 - rosbags alone cannot read it (any of its errors)
            _rosbags_count(d)
        before = sum(len(v) for v in read_bag(d).values())
        res = bagtools.recover_bag(d)
        assert res['ok'], res
        assert res['messages_recovered'] == before == _rosbags_count(d)
        assert (d / (f.name + '.orig')).exists()
        bag = read_bag(d)
        assert not bag.truncated and bag.warnings == []
        for topic, td in bag.items():            # exactly the prefix of the full recording
            ref = full[topic]
            assert np.array_equal(td.log_time, ref.log_time[:len(td)])
            for c in td.columns:
                assert np.array_equal(td[c], ref[c][:len(td)])
        assert bag.meta == {'experiment': 'e', 'channel': 0, 'p_max': 1.0} or bag.meta == {}


def test_recover_complete_bag_is_a_no_op_and_regenerates_metadata(tmp_path):
    _bag(tmp_path / 'b', n=500)
    res = bagtools.recover_bag(tmp_path / 'b')
    assert res['actions'] == ['nothing to do: the bag is complete']
    (tmp_path / 'b' / 'metadata.yaml').unlink()
    res = bagtools.recover_bag(tmp_path / 'b', backup=False)
    assert res['ok'] and res['messages_recovered'] == 2000
    assert 'wrote metadata.yaml' in res['actions'] and not any('rewrote' in a for a in res['actions'])
    with Reader(tmp_path / 'b') as r:
        assert r.message_count == 2000
        assert set(r.topics) == {'/free0/pressure_cmd', '/free0/pressure', '/free0/rotation', '/free0/imu/data'}
    # the run metadata survives in the MCAP's own metadata record (written at close)
    assert read_bag(tmp_path / 'b').meta == {'experiment': 'e', 'channel': 0, 'p_max': 1.0}


def test_recover_restores_run_metadata_from_run_yaml(tmp_path):
    import yaml
    _bag(tmp_path / 'run' / 'bag', n=500)
    f = tmp_path / 'run' / 'bag' / 'bag.mcap'
    f.write_bytes(f.read_bytes()[:40000])
    (tmp_path / 'run' / 'bag' / 'metadata.yaml').unlink()
    (tmp_path / 'run' / 'run.yaml').write_text(yaml.safe_dump({'experiment': 'fig6_16',
                                                               'metadata': {'experiment': 'fig6_16', 'channel': 0}}))
    assert bagtools.recover_main([str(tmp_path / 'run')]) == 0
    import yaml as _y
    info = _y.safe_load((tmp_path / 'run' / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert json.loads(info['custom_data']['free_bench'])['experiment'] == 'fig6_16'
    assert _rosbags_count(tmp_path / 'run' / 'bag') == 250
    assert read_bag(tmp_path / 'run').meta['experiment'] == 'fig6_16'


_WRITER = textwrap.dedent('''
    import sys, time
    from free_analysis.bag import synth as sb
    storage, wal = sys.argv[1], sys.argv[2] == 'wal'
    with sb.BagBuilder(sys.argv[3], storage=storage, metadata={'experiment': 'killed', 'channel': 0}) as b:
        if wal:
            b.writer.storage.conn.execute('PRAGMA journal_mode=WAL')
        k = 0
        while True:
            for _ in range(250):
                t = k * 2_000_000
                b.add('/free0/pressure', sb.FLUID_PRESSURE, t, sb.encode_fluid_pressure(t, float(k)))
                b.add('/free0/rotation', sb.JOINT_STATE, t, sb.encode_joint_state(t, ['rotation'], [k * 1e-3]))
                k += 1
            b.flush()                       # what the recorder does every flush_period
            print(k, flush=True)
            if k >= 4000:                   # keep writing (unflushed) until killed
                for _ in range(100000):
                    t = k * 2_000_000
                    b.add('/free0/pressure', sb.FLUID_PRESSURE, t, sb.encode_fluid_pressure(t, float(k)))
                    k += 1
                time.sleep(60)
''')


@pytest.mark.parametrize('storage,wal', [('mcap', False), ('sqlite3', False), ('sqlite3', True)])
def test_recover_bag_of_sigkilled_writer(tmp_path, storage, wal):
    script = tmp_path / 'w.py'
    script.write_text(_WRITER)
    bag = tmp_path / 'run' / 'bag'
    proc = subprocess.Popen([sys.executable, str(script), storage, 'wal' if wal else 'no', str(bag)],
                            stdout=subprocess.PIPE, text=True, env=dict(os.environ))
    flushed = 0
    try:
        for line in proc.stdout:
            flushed = int(line)
            if flushed >= 4000:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait(timeout=30)
    assert flushed >= 4000
    assert not (bag / 'metadata.yaml').exists()
    res = bagtools.recover_bag(bag)
    assert res['ok'], res
    b = read_bag(bag)
    n_rot = len(b['/free0/rotation'])
    n_p = len(b['/free0/pressure'])
    assert n_rot >= flushed and n_p >= flushed           # everything flushed came back
    assert np.array_equal(b['/free0/pressure']['fluid_pressure'], np.arange(n_p, dtype=float))
    assert np.allclose(b['/free0/rotation']['rotation'], np.arange(n_rot) * 1e-3)
    assert b.meta.get('experiment') in (None, 'killed')
    assert _rosbags_count(bag) == n_rot + n_p


def test_recover_main_reports_errors(tmp_path, capsys):
    assert bagtools.recover_main([str(tmp_path / 'missing')]) == 1
    assert 'recover:' in capsys.readouterr().err
