"""compare (Eq. 6.3 between two runs) and validate (open-loop model vs a bag's measured pressure)."""
import json

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.metrics import rmsd_normalised

from free_analysis import compare, validate

PSI = sb.PSI


def test_compare_identical_runs_is_zero(step_run, tmp_path):
    run_dir, _, _ = step_run
    res = compare.compare_runs(run_dir, run_dir, out_dir=tmp_path)
    assert res['rotation']['rmsd'] == 0.0 and res['elongation']['rmsd'] == 0.0
    assert (tmp_path / 'compare-vs-step_run0.json').exists() or list(tmp_path.glob('compare-vs-*.json'))
    assert list(tmp_path.glob('compare-vs-*.png'))


def test_compare_two_gain_sets_matches_direct_eq_6_3(step_run, tmp_path):
    run_dir, run_a, meta = step_run
    run_b = sb.simulate_closed_loop(kp=17237.0, ki=603290.0, kd=1723.7)          # Fig. 6.18 gains
    sb.write_run_bag(tmp_path / 'b' / 'bag', run_b, metadata=sb.run_metadata(kp=17237.0, ki=603290.0, kd=1723.7),
                     commands=sb.commands_of(meta))
    res = compare.compare_runs(run_dir, tmp_path / 'b', out_dir=tmp_path / 'out')
    # same sample times in both runs -> the common grid is exactly those samples
    exp = rmsd_normalised(run_a['phi'], run_b['phi'])
    assert res['rotation']['rmsd'] == pytest.approx(exp, rel=1e-6)
    assert res['rotation']['rmsd'] > 0.01
    assert res['elongation']['rmsd'] == pytest.approx(rmsd_normalised(run_a['s'], run_b['s']), rel=1e-6)
    txt = compare.format_compare(res)
    assert 'rotation' in txt and 'RMSD' in txt


def test_compare_aligns_runs_on_experiment_time(step_run, tmp_path):
    """A rig-like bag (wall-clock stamps) against the lockstep one: aligned at the first command."""
    run_dir, run, meta = step_run
    sb.write_run_bag(tmp_path / 'rt' / 'bag', run, metadata=meta, commands=sb.commands_of(meta), t_offset=1.7e9 + 3.3)
    res = compare.compare_runs(run_dir, tmp_path / 'rt', out_dir=tmp_path / 'o', plot=False)
    assert res['rotation']['rmsd'] < 1e-5


def test_compare_main_errors(tmp_path, capsys):
    assert compare.main([str(tmp_path / 'x'), str(tmp_path / 'y')]) == 1
    assert 'compare:' in capsys.readouterr().err


def _empty_mcap(path):
    """A bag with one channel and 0 messages, written by the mcap package's own Writer."""
    from mcap.writer import Writer
    path.mkdir(parents=True)
    with open(path / 'empty.mcap', 'wb') as f:
        w = Writer(f)
        w.start(profile='ros2')
        w.register_channel('/free0/rotation', 'cdr',
                           w.register_schema('sensor_msgs/msg/JointState', 'ros2msg', b'float64[] position\n'))
        w.finish()
    return path


def test_compare_with_an_empty_bag_fails_in_one_line(step_run, tmp_path, capsys):
    run_dir, _, _ = step_run
    empty = _empty_mcap(tmp_path / 'empty')
    for args in ([str(run_dir), str(empty)], [str(empty), str(run_dir)]):
        assert compare.main(args + ['--out', str(tmp_path / 'o'), '--no-plot']) == 1
        cap = capsys.readouterr()
        lines = cap.err.strip().splitlines()
        assert len(lines) == 1 and '0 messages' in lines[0] and 'empty' in lines[0], cap.err
        assert 'RMSD' not in cap.out


def test_compare_of_different_experiments_warns(step_run, tmp_path, capsys):
    run_dir, run, meta = step_run
    other = dict(meta, experiment='fig6_18')
    sb.write_run_bag(tmp_path / 'b' / 'bag', run, metadata=other, commands=sb.commands_of(meta))
    assert compare.main([str(run_dir), str(tmp_path / 'b'), '--out', str(tmp_path / 'o'), '--no-plot']) == 0
    warn = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith('warning:')]
    assert len(warn) == 1 and 'fig6_16' in warn[0] and 'fig6_18' in warn[0] and 'different experiments' in warn[0]
    # the same experiment: no such warning
    assert compare.main([str(run_dir), str(run_dir), '--out', str(tmp_path / 'o2'), '--no-plot']) == 0
    assert 'different experiments' not in capsys.readouterr().out


def _open_loop_bag(path, params, t_end=4.0, rate=500.0, storage='mcap', meta=None):
    """Pressure steps through the regulator; the model is held at each recorded pressure sample."""
    from free_sim.model import FreeModel, static_equilibrium
    from free_sim.regulator import RegulatorModel
    reg = RegulatorModel.from_profile('enfield_tr')
    s0, phi0 = static_equilibrium(params, 0.0)
    model = FreeModel(params, state=[s0, phi0, 0, 0])
    n = int(t_end * rate)
    dt = 1 / rate
    t = np.arange(n) * dt
    cmd = np.select([t < 0.5, t < 1.5, t < 2.5], [0.0, 3 * PSI, 1 * PSI], 4 * PSI)
    p = np.empty(n)
    st = np.empty((n, 4))
    for k in range(n):
        p[k] = reg.pressure
        st[k] = model.state
        model.step(p[k], dt)
        reg.step(cmd[k], dt)
    sb.write_series_bag(path, storage=storage, metadata=meta or {'params_set': 'thesis_sec6_2_40deg', 'channel': 0},
                        pressure_cmd=(t, cmd), pressure=(t, p), imu=(t, st[:, 1] - phi0, st[:, 3]),
                        sim_state=(t, st[:, 0], st[:, 1], st[:, 2], st[:, 3]), extension=(t, st[:, 0], st[:, 2]))
    return t, p, st


def test_validate_recovers_the_generating_model(tmp_path):
    from free_sim.model import load_parameter_set
    fp = load_parameter_set('thesis_sec6_2_40deg')
    _open_loop_bag(tmp_path / 'bag', fp)
    res = validate.validate_bag(tmp_path / 'bag', out_dir=tmp_path / 'out')
    assert res['params_source'].startswith("parameter set 'thesis_sec6_2_40deg'")
    assert res['rotation']['rmsd'] < 1e-6 and res['elongation']['rmsd'] < 1e-5
    assert res['rotation']['measured_max_abs'] > 0.5            # it really moved (≈ 50°)
    assert (tmp_path / 'out' / 'validate.png').exists()
    assert json.loads((tmp_path / 'out' / 'validate.json').read_text())['rotation']['rmsd'] < 1e-6


def test_validate_detects_wrong_parameters(tmp_path):
    from free_sim.model import load_parameter_set
    fp = load_parameter_set('thesis_sec6_2_40deg')
    _open_loop_bag(tmp_path / 'bag', fp)
    wrong = fp.replace(k_t=fp.k_t * 1.3)
    res = validate.validate_bag(tmp_path / 'bag', params=wrong, plot=False, out_dir=tmp_path)
    assert res['rotation']['rmsd'] > 0.05
    # the same via a YAML file (the identify output schema) given on the command line
    import yaml
    f = tmp_path / 'p.yaml'
    d = wrong.to_dict()
    f.write_text(yaml.safe_dump({'parameter_sets': {'mine': d}}))
    res2 = validate.validate_bag(tmp_path / 'bag', params=str(f), plot=False, out_dir=tmp_path)
    assert res2['rotation']['rmsd'] == pytest.approx(res['rotation']['rmsd'])
    assert validate.main([str(tmp_path / 'bag'), '--params', 'no_such_set', '--no-plot']) == 1


def test_validate_without_metadata_needs_params(tmp_path, capsys):
    from free_sim.model import load_parameter_set
    _open_loop_bag(tmp_path / 'bag', load_parameter_set('thesis_sec6_2_40deg'), t_end=1.0, meta={'channel': 0})
    assert validate.main([str(tmp_path / 'bag'), '--no-plot']) == 1
    assert 'params' in capsys.readouterr().err
    assert validate.main([str(tmp_path / 'bag'), '--no-plot', '--params', 'thesis_sec6_2_40deg',
                          '--out', str(tmp_path)]) == 0
    assert 'RMSD' in capsys.readouterr().out


def _damped(x0, v0, wn, zeta, t):
    """Closed-form free vibration of m x'' + c x' + k x = 0 (underdamped), x(0) = x0, x'(0) = v0."""
    sig = zeta * wn
    wd = wn * np.sqrt(1.0 - zeta ** 2)
    return np.exp(-sig * t) * (x0 * np.cos(wd * t) + (v0 + sig * x0) / wd * np.sin(wd * t))


def test_validate_starts_a_free_vibration_bag_from_its_initial_state(tmp_path, capsys):
    """A bag that starts displaced and moving (free vibration at 0 Pa, where Eqs. 2.17/2.18 are
    linear): from rest the model stays still and scores poorly; started from the bag's first
    samples it follows the oscillation.  Truth: the damped-oscillator closed form."""
    from free_sim.model import load_parameter_set
    fp = load_parameter_set('thesis_sec6_2_40deg')
    t = np.arange(0.0, 0.3, 1.0 / 5000.0)
    I, m = fp.inertia, fp.end_cap_mass
    s_eq = fp.force_load / fp.k_e                       # hanging load, 0 Pa
    phi = _damped(np.radians(5.0), np.radians(200.0), np.sqrt(fp.k_t / I), fp.c_t / (2 * np.sqrt(fp.k_t * I)), t)
    s = s_eq + _damped(0.5e-3, 0.0, np.sqrt(fp.k_e / m), fp.c_e / (2 * np.sqrt(fp.k_e * m)), t)
    sb.write_series_bag(tmp_path / 'bag', pressure=(t, np.zeros_like(t)), sim_state=(t, s, phi),
                        metadata={'channel': 0})
    kw = dict(params='thesis_sec6_2_40deg', plot=False, out_dir=tmp_path)
    rest = validate.validate_bag(tmp_path / 'bag', initial_state='rest', **kw)
    bag = validate.validate_bag(tmp_path / 'bag', initial_state='bag', **kw)
    auto = validate.validate_bag(tmp_path / 'bag', **kw)
    for name in ('rotation', 'elongation'):
        assert rest[name]['rmsd'] > 0.3, name                 # poor: the model sits at rest
        assert bag[name]['rmsd'] < 0.1, name                  # > 90 % (Eq. 6.3)
        assert auto[name]['rmsd'] == pytest.approx(bag[name]['rmsd'])
    assert auto['initial_state']['used'] == 'bag' and auto['initial_state']['not_at_rest']
    assert rest['initial_state']['used'] == 'rest'
    assert validate.main([str(tmp_path / 'bag'), '--no-plot', '--params', 'thesis_sec6_2_40deg', '--out',
                          str(tmp_path), '--initial-state', 'rest']) == 0
    assert 'initial state: at rest' in capsys.readouterr().out
