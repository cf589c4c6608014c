"""The 'sweep' experiment kind without a graph: config, overrides, refusal above the critical
pressure, and the sweep report on synthetic bags (no ROS graph)."""
import math
from types import SimpleNamespace

import numpy as np
import pytest
from free_analysis.bag import synth as sb

from free_analysis import report, sweep
from free_bringup.experiment.config import (
    ExperimentError,
    build_config,
    experiment_overrides,
    load_experiments,
    resolve,
)
from free_bringup.experiment.schedules import from_config
from free_bringup.graph import registry

PSI = sb.PSI


def _args(**kw):
    return SimpleNamespace(graph=kw.get('graph', 'sim'), clock=kw.get('clock', 'lockstep'), config=None,
                           rate=None, imu_profile=None, regulator=None, set=kw.get('set', []))


def test_shipped_sweep_stays_below_the_critical_pressure():
    from free_sim.model import critical_pressure, load_parameter_set
    name, entry = resolve('static-sweep', load_experiments())
    exp = from_config(name, entry)
    assert exp.open_loop and exp.controller == {} and exp.commands == []
    p_top = exp.sweep['p_max_pa']
    assert p_top <= 6.0 * PSI < critical_pressure(load_parameter_set(exp.params_set))
    assert exp.pressure_schedule[0] == (0.0, 0.0) and exp.pressure_schedule[-1][1] == 0.0
    assert max(p for _, p in exp.pressure_schedule) == pytest.approx(p_top)
    assert exp.duration == pytest.approx(len(exp.pressure_schedule) * exp.sweep['hold'])
    meta = exp.metadata()
    assert meta['kind'] == 'sweep' and meta['sweep']['n_steps'] == exp.sweep['n_steps']
    assert meta['pressure_schedule'] == [list(x) for x in exp.pressure_schedule]


def test_sweep_overrides_and_open_loop_graph():
    name, entry = resolve('sweep', load_experiments())
    entry, rest = experiment_overrides(name, entry, ['sweep.p_max_psi=4', 'sweep.repeats=1', 'sweep.hold=0.5',
                                                     'simulator.imu_profile=ideal'])
    assert rest == ['simulator.imu_profile=ideal']
    exp = from_config(name, entry)
    assert [p / PSI for _, p in exp.pressure_schedule] == pytest.approx([0, .8, 1.6, 2.4, 3.2, 4, 3.2, 2.4, 1.6, .8, 0])
    assert exp.duration == pytest.approx(11 * 0.5)
    cfg = build_config(exp, _args(set=rest))
    assert 'controller' not in cfg and cfg['pressure_schedule']['rate'] == 100.0
    assert cfg['simulator']['duration'] == pytest.approx(exp.duration)
    specs = registry.OPEN_LOOP_GRAPHS['sim'](cfg)
    assert [s.executable for s in specs] == ['simulator', 'pressure_schedule', 'recorder']
    assert specs[1].parameters['trigger'] == 'sample' and specs[1].parameters['use_sim_time'] is True
    assert '/free0/pressure_schedule' in specs[2].parameters['topics']
    rt = build_config(exp, _args(clock='realtime'))
    assert rt['simulator']['duration'] == 0.0    # runs until the graph stops
    assert registry.OPEN_LOOP_GRAPHS['sim'](rt)[1].parameters['trigger'] == 'timer'
    with pytest.raises(ExperimentError, match='not a sweep'):
        experiment_overrides('fig6_16', {'kind': 'steps'}, ['sweep.hold=1'])
    with pytest.raises(ExperimentError, match='KEY one of'):
        experiment_overrides(name, entry, ['sweep.pmax=1'])
    with pytest.raises(ExperimentError, match='no open-loop variant'):
        build_config(exp, _args(graph='rig', clock='realtime'))


def test_sweep_above_the_critical_pressure_is_refused():
    name, entry = resolve('sweep', load_experiments())
    entry, _ = experiment_overrides(name, entry, ['sweep.p_max_psi=7.5'])
    with pytest.raises(ExperimentError, match=r'no static equilibrium above 6\.9\d psi'):
        build_config(from_config(name, entry), _args())


def _sweep_bag(path, meta=None):
    sch = sweep.sweep_schedule(4 * PSI, 4, 1.0, repeats=2)
    t = np.arange(0, sweep.sweep_duration(sch, 1.0), 0.01)
    cmd = np.array([sweep.pressure_at(sch, x) for x in t])
    phi = 2e-5 * cmd
    return sb.write_series_bag(path, metadata=meta, pressure_cmd=(t, cmd), pressure=(t, cmd),
                               imu=(t, phi), extension=(t, -1e-8 * cmd))


def test_report_of_a_sweep_run_gives_statistics_and_the_sweep_plot(tmp_path):
    _sweep_bag(tmp_path / 'run' / 'bag', meta={'experiment': 'sweep', 'kind': 'sweep', 'channel': 0,
                                               'sweep': {'settle_fraction': 0.4}})
    m = report.report_run(tmp_path / 'run')
    st = m['sweep']
    assert st['settle_fraction'] == 0.4 and m.get('note') is None and m['steps'] == []
    up = {round(r['pressure_cmd_pa'] / PSI): r for r in st['up']}
    down = {round(r['pressure_cmd_pa'] / PSI): r for r in st['down']}
    assert sorted(up) == [0, 1, 2, 3, 4] and sorted(down) == [0, 1, 2, 3]
    assert up[3]['rotation_mean'] == pytest.approx(2e-5 * 3 * PSI, rel=1e-6)
    assert (tmp_path / 'run' / 'plot.png').stat().st_size > 10_000
    assert (tmp_path / 'run' / 'timeseries.png').stat().st_size > 10_000
    text = report.format_table(m)
    assert 'static sweep' in text and 'down' in text and 'hysteresis rotation' in text
    row = next(ln for ln in text.splitlines() if ln.startswith('up') and ' 3.00 ' in ln)
    assert f'{math.degrees(2e-5 * 3 * PSI):.2f} ± 0.00' in row


def test_report_without_sweep_metadata_still_reports_and_can_be_forced(tmp_path):
    _sweep_bag(tmp_path / 'b')
    m = report.report_run(tmp_path / 'b', tmp_path / 'o1')
    assert 'sweep' not in m and 'reference' in m['note']          # a plain report, no crash
    m2 = report.report_run(tmp_path / 'b', tmp_path / 'o2', sweep=True)
    assert len(m2['sweep']['up']) == 5
    sb.write_series_bag(tmp_path / 'nocmd', imu=(np.arange(0, 1, 0.01), np.zeros(100)))
    m3 = report.report_run(tmp_path / 'nocmd', tmp_path / 'o3', plot=False, sweep=True)
    assert m3['sweep'] is None and any('sweep statistics failed' in w for w in m3['warnings'])
