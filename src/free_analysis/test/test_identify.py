"""identify + sweep: parameters come back from synthetic experiments simulated with known values.

Stated tolerances (noise-free simulator data unless noted):
  k_e, k_t from a static sweep            0.5 %   (2 % with 0.1° / 2 µm sensor noise)
  c_e, c_t from a free vibration          2 %     (log decrement alone: 5 %)
  regulator τ and ramp rate               2 %
  static loading regression (noisy CSV)   3 %
"""
import math

import numpy as np
import pytest
from free_analysis.bag import synth as sb
from free_analysis.bag.reader import read_bag

from free_analysis import identify, sweep

PSI = sb.PSI


@pytest.fixture(scope='module')
def fp():
    from free_sim.model import load_parameter_set
    return load_parameter_set('thesis_sec6_2_40deg')


def simulate(fp, pfun, t_end, rate, regulator='enfield_tr', noise=(0.0, 0.0), seed=0):
    """Open-loop simulator run, sampled like the simulator node (sensors at t_k, then one step)."""
    from free_sim.model import FreeModel, static_equilibrium
    from free_sim.regulator import RegulatorModel
    s0, phi0 = static_equilibrium(fp, 0.0)
    model = FreeModel(fp, state=[s0, phi0, 0, 0])
    reg = RegulatorModel.from_profile(regulator)
    n = int(round(t_end * rate))
    dt = 1.0 / rate
    o = {k: np.empty(n) for k in ('t', 'p_cmd', 'p', 's', 'phi', 's_dot', 'phi_dot')}
    for k in range(n):
        t = k * dt
        u = pfun(t)
        s, phi, sd, pd = model.state
        for key, v in zip(o, (t, u, reg.pressure, s, phi, sd, pd)):
            o[key][k] = v
        model.step(reg.step(u, dt), dt)
    rng = np.random.default_rng(seed)
    o['phi_meas'] = o['phi'] + noise[0] * rng.standard_normal(n)
    o['s_meas'] = o['s'] + noise[1] * rng.standard_normal(n)
    return o


def write(path, o, meta=None):
    return sb.write_series_bag(path, metadata=meta or {'params_set': 'thesis_sec6_2_40deg', 'channel': 0},
                               pressure_cmd=(o['t'], o['p_cmd']), pressure=(o['t'], o['p']),
                               sim_state=(o['t'], o['s_meas'], o['phi_meas'], o['s_dot'], o['phi_dot']))


# ---------------------------------------------------------------------------- sweep experiment
def test_sweep_schedule():
    sch = sweep.sweep_schedule(10 * PSI, 5, 2.0, repeats=2)
    levels = [p / PSI for _, p in sch]
    assert levels == pytest.approx([0, 2, 4, 6, 8, 10, 8, 6, 4, 2, 0, 2, 4, 6, 8, 10, 8, 6, 4, 2, 0])
    assert [t for t, _ in sch] == pytest.approx([2.0 * i for i in range(21)])
    assert sweep.sweep_duration(sch, 2.0) == 42.0
    assert sweep.pressure_at(sch, 3.9) == pytest.approx(2 * PSI) and sweep.pressure_at(sch, -1) == 0.0
    assert sch[-1][1] == 0.0
    for bad in ((0, 5, 1, 1), (1e4, 0, 1, 1), (1e4, 5, 0, 1), (1e4, 5, 1, 0)):
        with pytest.raises(ValueError):
            sweep.sweep_schedule(*bad)


def test_sweep_statistics_means_std_and_hysteresis(tmp_path):
    """Synthetic hysteretic FREE: φ = a·P ± h (down branch higher), two repetitions."""
    sch = sweep.sweep_schedule(5 * PSI, 5, 1.0, repeats=2)
    rate = 200.0
    t = np.arange(0, sweep.sweep_duration(sch, 1.0), 1 / rate)
    cmd = np.array([sweep.pressure_at(sch, x) for x in t])
    k = np.minimum((t // 1.0).astype(int), len(sch) - 1)
    down = np.array([i > 0 and sch[i][1] < sch[i - 1][1] for i in k])
    rep = (k >= 11).astype(float)           # second cycle offset: repeatability error bars
    rng = np.random.default_rng(1)
    phi = 2e-5 * cmd + 0.02 * down + 0.004 * rep + 1e-4 * rng.standard_normal(t.size)
    s = -1e-8 * cmd
    sb.write_series_bag(tmp_path / 'b', pressure_cmd=(t, cmd), pressure=(t, cmd), imu=(t, phi),
                        extension=(t, s))
    st = sweep.sweep_statistics(read_bag(tmp_path / 'b'))
    up = {round(r['pressure_cmd_pa'] / PSI): r for r in st['up']}
    dn = {round(r['pressure_cmd_pa'] / PSI): r for r in st['down']}
    assert sorted(up) == [0, 1, 2, 3, 4, 5] and sorted(dn) == [0, 1, 2, 3, 4]
    assert up[3]['n_holds'] == 2 and up[0]['n_holds'] == 1 and dn[0]['n_holds'] == 2
    # imu rotation is relative to the first sample (φ(0) = 0 here up to noise)
    assert up[3]['rotation_mean'] == pytest.approx(2e-5 * 3 * PSI + 0.002, abs=2e-4)
    assert up[3]['rotation_std'] == pytest.approx(0.004 / math.sqrt(2), abs=3e-4)
    assert dn[2]['rotation_mean'] - up[2]['rotation_mean'] == pytest.approx(0.02, abs=3e-4)
    # largest at 0 Pa: the up branch has only the first (rep 0) hold there, the down branch both
    assert st['hysteresis']['rotation']['max_abs_down_minus_up'] == pytest.approx(0.022, abs=5e-4)
    assert st['hysteresis']['rotation']['at_pressure_pa'] == 0.0
    assert up[4]['extension_mean'] == pytest.approx(-1e-8 * 4 * PSI, rel=1e-6)
    sweep.plot_sweep(st, tmp_path / 's.png', 'test')
    assert (tmp_path / 's.png').read_bytes()[:4] == b'\x89PNG'


@pytest.mark.parametrize('noise,tol', [((0.0, 0.0), 0.005), ((0.1 * math.pi / 180, 2e-6), 0.02)])
def test_stiffness_from_simulated_sweep(fp, tmp_path, noise, tol):
    sch = sweep.sweep_schedule(5 * PSI, 5, 1.5, repeats=1)    # the 40° model has no equilibrium above ~6.5 psi
    o = simulate(fp, lambda t: sweep.pressure_at(sch, t), sweep.sweep_duration(sch, 1.5), 500.0, noise=noise)
    write(tmp_path / 'bag', o)
    res = identify.identify(fp, 'thesis_sec6_2_40deg', sweep=tmp_path / 'bag')
    ke, kt = res['identified']['k_e'], res['identified']['k_t']
    assert ke['value'] == pytest.approx(fp.k_e, rel=tol)
    assert kt['value'] == pytest.approx(fp.k_t, rel=tol)
    assert ke['n_levels'] == 5 and 'CV' in ke['quality']
    # the thesis method uses the pressurised values, even if a loading experiment is also given
    res2 = identify.identify(fp, 'b', sweep=tmp_path / 'bag',
                             loading={'extension': np.array([0, 1e-3]), 'force': np.array([0, 0.6])})
    assert res2['identified']['k_e']['value'] == pytest.approx(ke['value'])


def test_damping_from_simulated_free_vibration(fp, tmp_path):
    o = simulate(fp, lambda t: 4 * PSI if t < 0.6 else 0.0, 1.6, 2000.0, regulator='ideal')
    write(tmp_path / 'bag', o)
    res = identify.identify(fp, 'x', vibration=tmp_path / 'bag')
    ce, ct = res['identified']['c_e'], res['identified']['c_t']
    assert res['details']['vibration']['window_s'][0] == pytest.approx(0.6, abs=0.002)
    assert ce['value'] == pytest.approx(fp.c_e, rel=0.02)
    assert ct['value'] == pytest.approx(fp.c_t, rel=0.02)
    assert ce['c_log_decrement'] == pytest.approx(fp.c_e, rel=0.05)
    assert ct['c_log_decrement'] == pytest.approx(fp.c_t, rel=0.05)
    # the implied P = 0 stiffness is the elastomer's (Eqs. 2.17/2.18 with P = 0)
    assert ct['stiffness_implied'] == pytest.approx(fp.k_t, rel=0.02)
    assert ce['stiffness_implied'] == pytest.approx(fp.k_e, rel=0.02)


def test_log_decrement_analytic():
    wn, zeta = 2 * math.pi * 5, 0.05
    t = np.arange(0, 4, 1e-3)
    x = 0.3 + np.exp(-zeta * wn * t) * np.cos(wn * math.sqrt(1 - zeta ** 2) * t)
    ld = identify.log_decrement(t, x, x_final=0.3)
    assert ld['zeta'] == pytest.approx(zeta, rel=0.01) and ld['omega_n'] == pytest.approx(wn, rel=0.01)
    assert ld['delta'] == pytest.approx(2 * math.pi * zeta / math.sqrt(1 - zeta ** 2), rel=0.01)
    with pytest.raises(identify.IdentifyError):
        identify.log_decrement(t, np.zeros_like(t))


def test_regulator_fit(tmp_path):
    from free_sim.regulator import RegulatorModel
    true = dict(time_constant=0.045, ramp_rate=60 * PSI)
    reg = RegulatorModel(**true)
    t = np.arange(0, 4, 0.002)
    cmd = np.array([[0, 3, 8, 2, 6, 0, 5, 1][min(int(x / 0.5), 7)] * PSI for x in t])
    p = np.empty_like(t)
    for k in range(t.size):
        p[k] = reg.pressure
        reg.step(cmd[k], 0.002)
    sb.write_series_bag(tmp_path / 'bag', pressure_cmd=(t, cmd), pressure=(t, p))
    res = identify.identify(None, 'x', regulator=tmp_path / 'bag')
    assert res['regulator']['time_constant'] == pytest.approx(true['time_constant'], rel=0.02)
    assert res['regulator']['ramp_rate'] == pytest.approx(true['ramp_rate'], rel=0.02)
    assert res['details']['regulator']['ramp_rate']['identifiable']
    assert 'regulator:' in res['yaml'] and 'time_constant:' in res['yaml']


@pytest.mark.parametrize('word', ['BAD', 'enfield_tr'])
def test_regulator_argument_that_is_a_name_says_so(tmp_path, monkeypatch, capsys, word):
    """``--regulator BAD`` used to answer "no base parameter set: give --params"."""
    monkeypatch.chdir(tmp_path)
    assert identify.main(['--regulator', word]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    assert f'--regulator {word}' in err[0] and 'parameter set' not in err[0] and '--params' not in err[0], err[0]
    assert ('unknown regulator' in err[0]) == (word == 'BAD') and 'bag' in err[0], err[0]
    for known in ('ideal', 'enfield_tr'):      # the profiles ./free experiment --regulator takes
        assert known in err[0], err[0]


def test_regulator_bag_alone_needs_no_parameter_set(tmp_path, capsys):
    """A regulator step response without run metadata: the regulator fit needs no FREE parameters."""
    from free_sim.regulator import RegulatorModel
    reg = RegulatorModel(time_constant=0.03, ramp_rate=80 * PSI)
    t = np.arange(0, 3, 0.002)
    cmd = np.array([[0, 4, 1, 6, 2, 0][min(int(x / 0.5), 5)] * PSI for x in t])
    p = np.empty_like(t)
    for k in range(t.size):
        p[k] = reg.pressure
        reg.step(cmd[k], 0.002)
    sb.write_series_bag(tmp_path / 'bag', pressure_cmd=(t, cmd), pressure=(t, p))
    out = tmp_path / 'reg.yaml'
    assert identify.main(['--regulator', str(tmp_path / 'bag'), '-o', str(out)]) == 0, capsys.readouterr().err
    assert 'time_constant' in out.read_text()


def test_regulator_fit_flags_unidentifiable_ramp(tmp_path):
    from free_sim.regulator import RegulatorModel
    reg = RegulatorModel(time_constant=0.03, ramp_rate=1e9)     # never rate limited
    t = np.arange(0, 2, 0.002)
    cmd = np.where((t // 0.5) % 2 == 1, 1000.0, 0.0)
    p = np.empty_like(t)
    for k in range(t.size):
        p[k] = reg.pressure
        reg.step(cmd[k], 0.002)
    r = identify.identify_regulator(t, cmd, t, p)
    assert r['time_constant']['value'] == pytest.approx(0.03, rel=0.02)
    assert not r['ramp_rate']['identifiable']


def test_static_loading_csv(tmp_path):
    rng = np.random.default_rng(4)
    mass_g = np.arange(0, 200, 20.0)
    ext_mm = mass_g * 1e-3 * 9.81 / 600.0 * 1e3 + rng.normal(0, 0.01, mass_g.size)
    torque = np.linspace(0, 0.01, 8)
    rot_deg = np.degrees(torque / 0.018) + rng.normal(0, 0.2, torque.size)
    lines = ['mass_g,extension_mm,torque_Nm,rotation_deg']
    for i in range(max(mass_g.size, torque.size)):
        a = f'{mass_g[i]},{ext_mm[i]}' if i < mass_g.size else ','
        b = f'{torque[i]},{rot_deg[i]}' if i < torque.size else ','
        lines.append(f'{a},{b}')
    f = tmp_path / 'loading.csv'
    f.write_text('# Fig. 6.7 style loading data\n' + '\n'.join(lines) + '\n')
    from free_sim.model import load_parameter_set
    res = identify.identify(load_parameter_set('thesis_sec6_1_unpressurized_40deg'), 'unpress', loading=f)
    assert res['identified']['k_e']['value'] == pytest.approx(600.0, rel=0.03)
    assert res['identified']['k_t']['value'] == pytest.approx(0.018, rel=0.03)
    assert res['identified']['k_e']['r2'] > 0.99
    bad = tmp_path / 'bad.csv'
    bad.write_text('a,b\n1,2\n')
    with pytest.raises(identify.IdentifyError, match='need columns'):
        identify.load_loading_csv(bad)


def test_identify_cli_writes_loadable_yaml(fp, tmp_path, capsys):
    from free_sim.model import load_parameter_set
    sch = sweep.sweep_schedule(4 * PSI, 4, 1.0)
    o = simulate(fp, lambda t: sweep.pressure_at(sch, t), sweep.sweep_duration(sch, 1.0), 500.0)
    write(tmp_path / 'run' / 'bag', o)
    out = tmp_path / 'p.yaml'
    assert identify.main(['--sweep', str(tmp_path / 'run'), '--regulator', str(tmp_path / 'run'),
                          '-o', str(out), '--name', 'mine']) == 0
    text = out.read_text()
    assert '# sweep: mean of 4 levels' in text and 'from base set thesis_sec6_2_40deg' in text
    p = load_parameter_set('mine', str(out))
    assert p.k_e == pytest.approx(fp.k_e, rel=0.005) and p.k_t == pytest.approx(fp.k_t, rel=0.005)
    assert p.winding_angle == pytest.approx(fp.winding_angle) and p.c_e == fp.c_e
    assert (tmp_path / 'p.json').exists()
    assert 'k_t' in capsys.readouterr().out
    assert identify.main(['--params', 'thesis_sec6_2_40deg']) == 1
    assert 'nothing identified' in capsys.readouterr().err


def test_identified_file_is_a_params_file_the_bench_runs(fp, tmp_path, capsys):
    """identify output -> ``--params`` load: the schema check passes, provenance names the bags
    with 95 % intervals, the simulator reads the regulator's lag from the same set, and an
    experiment's simulator and controller both get the identified set."""
    from types import SimpleNamespace

    from free_bringup.experiment.config import build_config, load_experiments, resolve
    from free_bringup.experiment.schedules import from_config
    from free_sim.params import load_parameter_set
    from free_sim.params_file import regulator_settings, resolve_params_spec
    sch = sweep.sweep_schedule(4 * PSI, 4, 1.0)
    o = simulate(fp, lambda t: sweep.pressure_at(sch, t), sweep.sweep_duration(sch, 1.0), 500.0)
    write(tmp_path / 'run' / 'bag', o)
    out = tmp_path / 'identified.yaml'
    assert identify.main(['--sweep', str(tmp_path / 'run'), '--regulator', str(tmp_path / 'run'),
                          '-o', str(out), '--name', 'ident']) == 0, capsys.readouterr().err
    path, name = resolve_params_spec(str(out))
    assert (path, name) == (str(out), 'ident')
    import yaml
    st = yaml.safe_load(out.read_text())['parameter_sets']['ident']
    prov = st['provenance']
    assert str(tmp_path / 'run') in ' '.join(map(str, prov['sources'].values()))
    assert prov['date'][:4].isdigit() and prov['base_set'] == 'thesis_sec6_2_40deg'
    for key in ('k_e', 'k_t', 'regulator_time_constant'):
        lo, hi = prov['fits'][key]['ci95']
        assert lo <= st[key] <= hi and hi > lo
    assert 'c_e' in prov['not_identified']
    p = load_parameter_set('ident', str(out))
    assert p.k_t == pytest.approx(fp.k_t, rel=0.005)
    # enfield_tr, the profile simulate() used: τ = 30 ms (free_sim.regulator docstring)
    assert regulator_settings('ident', str(out))['time_constant'] == pytest.approx(0.03, rel=0.02)
    n, entry = resolve('fig6.16', load_experiments())
    args = SimpleNamespace(graph='sim', clock='lockstep', config=None, rate=None, imu_profile=None, regulator=None,
                           set=[], params_checked=(path, name))
    exp = from_config(n, entry)
    cfg = build_config(exp, args)
    for node in ('simulator', 'controller'):
        assert (cfg[node]['params_file'], cfg[node]['params_set']) == (path, 'ident')
    assert exp.metadata()['params_set'] == 'ident'
