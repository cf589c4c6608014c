"""report: metrics.json + plot.png from bags alone; damaged bags give partial reports or clear errors."""
import json
import math
import shutil

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag.data import BagError

from free_analysis import report

DEG = math.pi / 180
PNG = b'\x89PNG\r\n\x1a\n'


def test_step_run_report(step_run, tmp_path):
    run_dir, run, meta = step_run
    d = tmp_path / 'run'
    shutil.copytree(run_dir, d)
    m = report.report_run(d)
    assert (d / 'metrics.json').is_file() and (d / 'plot.png').read_bytes()[:8] == PNG
    js = json.loads((d / 'metrics.json').read_text())
    assert js['experiment'] == 'fig6_16' and js['kind'] == 'steps' and js['partial'] is False
    steps = js['steps']
    assert [s['kind'] for s in steps] == ['step'] * 3
    assert [s['target_rad'] for s in steps] == pytest.approx([50 * DEG, 20 * DEG, 80 * DEG])
    assert [s['t_start_s'] for s in steps] == pytest.approx([0.0, 3.0, 6.0], abs=0.003)
    for s in steps:   # the simulated PID reaches every set-point within 1°, settled and steady
        assert s['reached'] and abs(s['steady_state_error_rad']) < 1 * DEG
        assert s['ok'] is True and s['problems'] == [] and not s['oscillation']['oscillating']
        assert 0 < s['rise_time_s'] < 2.0 and s['settling_time_1deg_s'] < 3.0
        assert s['peak_pressure_cmd_pa'] <= meta['p_max'] + 1e-6
    # the metrics agree with a direct computation on the simulated arrays
    t, phi = run['t'], run['phi']
    sel = (t >= 3.0) & (t <= 6.0)
    n_tail = int(math.ceil(0.2 * sel.sum()))
    assert steps[1]['steady_state_error_rad'] == pytest.approx(20 * DEG - phi[sel][-n_tail:].mean(), abs=1e-9)
    assert steps[2]['peak_pressure_cmd_pa'] == pytest.approx(run['p_cmd'][t >= 6.0].max())
    assert js['pressure']['cmd_within_p_max'] is True
    assert js['pressure']['cmd_max_pa'] == pytest.approx(run['p_cmd'].max())
    assert js['topics']['/free0/pressure']['rate_hz'] == pytest.approx(500.0, rel=1e-6)
    table = report.format_table(m)
    assert 'fig6_16 (steps)' in table and table.count(' step ') == 3 and 'within' in table


def test_trajectory_run_with_wall_clock_stamps(traj_run, tmp_path):
    run_dir, run, meta = traj_run
    m = report.report_run(run_dir, out_dir=tmp_path / 'out')
    assert (tmp_path / 'out' / 'metrics.json').exists()
    assert m['time_zero_s'] == pytest.approx(1.7e9 + 0.25, abs=1e-3)
    assert [s['kind'] for s in m['steps']] == ['move'] * 3
    assert [s['t_start_s'] for s in m['steps']] == pytest.approx([0.0, 3.0, 6.0], abs=0.003)
    assert [s['move_time_s'] for s in m['steps']] == pytest.approx([1.5] * 3, abs=0.005)
    err = run['phi'] - run['ref']
    assert m['tracking']['rms_error_rad'] == pytest.approx(np.sqrt(np.mean(err ** 2)), rel=1e-6)
    assert m['tracking']['max_abs_error_rad'] == pytest.approx(np.max(np.abs(err)), rel=1e-6)
    assert m['tracking']['max_abs_error_rad'] < 5 * DEG
    assert all(s['tracking']['rms_error_rad'] < 2 * DEG for s in m['steps'])
    assert m['summary'] == [] and all(s['ok'] for s in m['steps'])


def test_report_on_a_bag_dir_writes_into_it(tmp_path):
    t = np.arange(0, 2, 0.002)
    ref = np.where(t < 0.5, 0.0, 0.4)
    y = np.where(t < 0.5, 0.0, 0.4 * (1 - np.exp(-(t - 0.5) / 0.1)))
    sb.write_series_bag(tmp_path / 'mybag', rotation=(t, y), reference=(t, ref), pressure_cmd=(t, 1e4 * y))
    m = report.report_run(tmp_path / 'mybag')
    assert (tmp_path / 'mybag' / 'metrics.json').exists()
    (s,) = m['steps']
    assert s['rise_time_s'] == pytest.approx(0.1 * math.log(9), abs=0.004)
    assert s['overshoot_pct'] == 0.0
    assert m['pressure'].get('p_max_pa') is None   # no run metadata: nothing claimed


def test_truncated_bag_gives_partial_report(step_run, tmp_path):
    run_dir, _, _ = step_run
    d = tmp_path / 'run'
    (d / 'bag').mkdir(parents=True)
    f = next((run_dir / 'bag').glob('*.mcap'))
    data = f.read_bytes()
    (d / 'bag' / f.name).write_bytes(data[:int(len(data) * 0.55)])   # killed mid-run, no metadata.yaml
    m = report.report_run(d)
    assert m['partial'] is True and any('metadata.yaml missing' in w for w in m['warnings'])
    assert m['experiment'] is None or m['experiment'] == 'fig6_16'
    assert 2 <= len(m['steps']) <= 3       # the first steps are there
    assert m['steps'][0]['reached']
    assert '[PARTIAL' in report.format_table(m)
    assert json.loads((d / 'metrics.json').read_text())['partial'] is True


def test_partial_report_takes_run_metadata_from_run_yaml(step_run, tmp_path):
    import yaml
    run_dir, _, meta = step_run
    d = tmp_path / 'run'
    (d / 'bag').mkdir(parents=True)
    f = next((run_dir / 'bag').glob('*.mcap'))
    (d / 'bag' / f.name).write_bytes(f.read_bytes()[:len(f.read_bytes()) // 2])
    (d / 'run.yaml').write_text(yaml.safe_dump({'experiment': 'fig6_16', 'metadata': meta}))
    m = report.report_run(d)
    assert m['experiment'] == 'fig6_16' and m['pressure']['p_max_pa'] == pytest.approx(meta['p_max'])


def test_unreadable_bag_is_a_clear_error(tmp_path, capsys):
    (tmp_path / 'run' / 'bag').mkdir(parents=True)
    (tmp_path / 'run' / 'bag' / 'bag.mcap').write_bytes(b'\x89MCAP0\r\n' + b'\x01' + b'\x00' * 3)
    with pytest.raises(BagError):
        report.report_run(tmp_path / 'run')
    assert report.main([str(tmp_path / 'run')]) == 1
    err = capsys.readouterr().err
    assert err.startswith('report: ') and 'Traceback' not in err
    assert report.main([str(tmp_path / 'nothing-here')]) == 1


def test_main_prints_table_and_json(step_run, tmp_path, capsys):
    run_dir, _, _ = step_run
    assert report.main([str(run_dir), '--out', str(tmp_path), '--no-plot']) == 0
    out = capsys.readouterr().out
    assert 'fig6_16' in out and 'metrics:' in out
    assert not (tmp_path / 'plot.png').exists()
    assert report.main([str(run_dir), '--out', str(tmp_path), '--json', '--no-plot']) == 0
    js = json.loads(capsys.readouterr().out)
    assert len(js['steps']) == 3


def _cut_copy(src_bag, dst_bag, cut_ns: int):
    """The bag a killed simulator leaves: the recorder closed it properly, but its data end
    at ``cut_ns`` -- every message before it copied by rosbags (reader and writer), with the
    run metadata (custom_data) of the original."""
    import yaml
    from rosbags.rosbag2 import Reader, StoragePlugin, Writer
    custom = yaml.safe_load((src_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']['custom_data']
    with Reader(src_bag) as r, Writer(dst_bag, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        for k, v in (custom or {}).items():
            w.set_custom_data(k, v)
        conns = {c.id: w.add_connection(c.topic, c.msgtype, msgdef=c.msgdef.data, rihs01=c.digest)
                 for c in r.connections}
        n = 0
        for c, t, raw in r.messages():
            if t < cut_ns:
                w.write(conns[c.id], t, raw)
                n += 1
    return n


def test_run_cut_short_marks_the_truncated_step(step_run, tmp_path, capsys):
    """Schedule (run metadata): steps start at 0, 3, 6 s, the run lasts 9 s.  Cut at 6.4 s,
    the third step (20°→80°) is cut 2.6 s before its scheduled end: truncated, no settling
    time or steady-state error; the first two are whole; the report says partial."""
    run_dir, run, meta = step_run
    starts = [c['start'] for c in meta['commands']]
    assert starts == [0.0, 3.0, 6.0] and meta['duration'] == 9.0
    cut = 6.4
    d = tmp_path / 'run'
    n = _cut_copy(run_dir / 'bag', d / 'bag', int(cut * 1e9))
    assert n > 0
    m = report.report_run(d, plot=False)
    steps = m['steps']
    assert [s['t_start_s'] for s in steps] == pytest.approx(starts, abs=0.003)
    assert [s['truncated'] for s in steps] == [False, False, True]
    assert [s['scheduled_end_s'] for s in steps] == pytest.approx([3.0, 6.0, 9.0])
    last = steps[2]
    assert last['data_end_s'] == pytest.approx(cut, abs=0.01)
    assert last['settling_time_s'] is None and last['settling_time_1deg_s'] is None
    assert last['steady_state_error_rad'] is None and last['reached'] is None
    for s in steps[:2]:
        assert s['settling_time_1deg_s'] is not None and s['reached']
    assert m['partial'] is True and m['truncated_steps'] == [3] and m['scheduled_duration_s'] == 9.0
    js = json.loads((d / 'metrics.json').read_text())
    assert [s['truncated'] for s in js['steps']] == [False, False, True] and js['partial'] is True
    table = report.format_table(m)
    head, row3 = table.splitlines()[0], next(ln for ln in table.splitlines() if ln.lstrip().startswith('3 '))
    assert 'PARTIAL' in head and 'cut short' in head and '9.00 s' in head, table
    assert 'truncated' in row3 and 'cut' in row3, table
    # the whole run: nothing truncated, nothing partial
    whole = report.report_run(run_dir, out_dir=tmp_path / 'whole', plot=False)
    assert [s['truncated'] for s in whole['steps']] == [False] * 3 and whole['partial'] is False
    assert 'PARTIAL' not in report.format_table(whole)
