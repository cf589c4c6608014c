"""identify says what the data do not determine: unsettled sweep holds are rejected with a
line saying so; an aliased or poorly fitted damping constant is null with a reason in the
YAML, not a number.  Bags are generated here (analytic signals: first-order settling to
chosen static values, damped sinusoids), independent of the simulator."""
import math

import numpy as np
import pytest
import yaml
from free_analysis.bag import synth as sb
from free_analysis.bag.reader import read_bag
from free_analysis.validate import ParamsError, resolve_params

from free_analysis import identify, sweep

PSI = sb.PSI
DEG = math.pi / 180
META = {'params_set': 'thesis_sec6_2_40deg', 'channel': 0}


@pytest.fixture(scope='module')
def fp():
    from free_sim.model import load_parameter_set
    return load_parameter_set('thesis_sec6_2_40deg')


def sweep_bag(path, levels_psi, hold=1.5, rate=500.0, last_hold=None, noise=(0.0, 0.0), creep_hold=None, seed=0):
    """Open-loop sweep: each level held ``hold`` s (the last ``last_hold`` s: a run stopped
    early); rotation and extension settle (τ = 50 ms) to φ = -7.5°/psi·P, s = 0.5 mm/psi·P.
    ``creep_hold``: index of a hold whose values creep on (+2°/s, +0.1 mm/s) instead of settling."""
    durations = [hold] * len(levels_psi)
    if last_hold is not None:
        durations[-1] = last_hold
    t_all, p_all, phi_all, s_all = [], [], [], []
    t0, phi, s = 0.0, 0.0, 0.0
    for i, (lv, d) in enumerate(zip(levels_psi, durations)):
        tt = np.arange(0.0, d, 1.0 / rate)
        phi_f, s_f = -7.5 * DEG * lv, 0.5e-3 * lv
        ph = phi_f + (phi - phi_f) * np.exp(-tt / 0.05)
        ss = s_f + (s - s_f) * np.exp(-tt / 0.05)
        if i == creep_hold:
            ph, ss = ph + 2.0 * DEG * tt, ss + 1e-4 * tt
        t_all.append(t0 + tt)
        p_all.append(np.full(tt.size, lv * PSI))
        phi_all.append(ph)
        s_all.append(ss)
        t0 += d
        phi, s = float(ph[-1]), float(ss[-1])
    t, p = np.concatenate(t_all), np.concatenate(p_all)
    rng = np.random.default_rng(seed)
    phi = np.concatenate(phi_all) + noise[0] * rng.standard_normal(t.size)
    s = np.concatenate(s_all) + noise[1] * rng.standard_normal(t.size)
    return sb.write_series_bag(path, metadata=META, pressure_cmd=(t, p), pressure=(t, p),
                               sim_state=(t, s, phi))


LEVELS = [0, 1, 2, 3, 4, 3, 2, 1, 0]


def test_cut_short_last_hold_is_rejected_and_not_averaged_in(fp, tmp_path, capsys):
    sweep_bag(tmp_path / 'short' / 'bag', LEVELS, last_hold=0.2)
    sweep_bag(tmp_path / 'whole' / 'bag', LEVELS[:-1])           # the same run without that hold
    short = identify.identify(fp, 'b', sweep=tmp_path / 'short')
    whole = identify.identify(fp, 'b', sweep=tmp_path / 'whole')
    rej = short['details']['sweep']['sweep']['rejected_holds']
    assert [r['index'] for r in rej] == [9]
    assert rej[0]['duration_s'] == pytest.approx(0.2, abs=0.01)
    # the hold relaxes from the 1 psi value (-7.5°) towards 0: its spread is reported
    assert 'rotation spread' in rej[0]['reason'] or 'rotation drifts' in rej[0]['reason']
    assert whole['details']['sweep']['sweep']['rejected_holds'] == []
    for k in ('k_e', 'k_t'):
        assert short['identified'][k]['value'] == pytest.approx(whole['identified'][k]['value'], rel=1e-9)
    assert any(n.startswith('sweep: hold 9 (0.00 psi, down, 0.20 s) rejected, not settled') for n in short['notes'])
    out = tmp_path / 'p.yaml'
    assert identify.main(['--sweep', str(tmp_path / 'short'), '-o', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'hold 9 (0.00 psi, down, 0.20 s) rejected, not settled: 0.20 s long (the median hold is 1.50 s)' in printed


def test_a_hold_that_keeps_creeping_is_rejected(fp, tmp_path):
    sweep_bag(tmp_path / 'bag', LEVELS, creep_hold=4)
    st = sweep.sweep_statistics(read_bag(tmp_path / 'bag'))
    rej = st['rejected_holds']
    assert [r['index'] for r in rej] == [5]
    assert 'rotation drifts' in rej[0]['reason'] and 'extension drifts' in rej[0]['reason']
    # the drift: 2°/s times the distance between the centres of the first and last quarter
    # of the averaging window (the second half of the 1.5 s hold)
    drift = float(rej[0]['reason'].split('rotation drifts ')[1].split(' deg')[0])
    assert drift == pytest.approx(2.0 * (0.75 - 0.75 / 4), rel=0.05)


@pytest.mark.parametrize('seed', range(3))
def test_noisy_settled_holds_are_all_kept(fp, tmp_path, seed):
    """BNO055-level rotation noise (0.1°) and 2 µm on the extension: nothing is rejected."""
    sweep_bag(tmp_path / 'bag', LEVELS, noise=(0.1 * DEG, 2e-6), seed=seed)
    st = sweep.sweep_statistics(read_bag(tmp_path / 'bag'))
    assert st['rejected_holds'] == []


def vibration_bag(path, fp, ext_rate, rot_rate=2000.0, ext_noise=0.0, seed=0):
    """Release at t = 0.6 s: each axis rings at the base set's mode, ζ from its c (analytic)."""
    def ring(rate, k, c, m, amp, final):
        t = np.arange(0.0, 1.6, 1.0 / rate)
        wn = math.sqrt(k / m)
        z = c / (2 * math.sqrt(k * m))
        wd = wn * math.sqrt(1 - z * z)
        tau = np.clip(t - 0.6, 0.0, None)
        free = np.exp(-z * wn * tau) * (np.cos(wd * tau) + z / math.sqrt(1 - z * z) * np.sin(wd * tau))
        x = np.where(t < 0.6, final + amp, final + amp * free)
        return t, x
    te, s = ring(ext_rate, fp.k_e, fp.c_e, fp.end_cap_mass, 2e-4, 1e-3)
    s = s + ext_noise * np.random.default_rng(seed).standard_normal(te.size)
    tr, phi = ring(rot_rate, fp.k_t, fp.c_t, fp.inertia, -5 * DEG, 0.0)
    tp = np.arange(0.0, 1.6, 1e-3)
    return sb.write_series_bag(path, metadata=META, pressure_cmd=(tp, np.where(tp < 0.6, 4 * PSI, 0.0)),
                               rotation=(tr, phi), extension=(te, s))


def test_aliased_axial_mode_is_undetermined_not_a_number(fp, tmp_path, capsys):
    vibration_bag(tmp_path / 'run' / 'bag', fp, ext_rate=100.0)
    res = identify.identify(fp, 'b', vibration=tmp_path / 'run')
    ce, ct = res['identified']['c_e'], res['identified']['c_t']
    assert ce['value'] is None
    assert 'Nyquist' in ce['undetermined']['reason'] and '50 Hz' in ce['undetermined']['reason']
    assert ce['undetermined']['needs'] == 'sample extension at >= 500 Hz'
    assert ct['value'] == pytest.approx(fp.c_t, rel=0.02)           # the well-sampled axis is determined
    out = tmp_path / 'p.yaml'
    assert identify.main(['--vibration', str(tmp_path / 'run'), '-o', str(out)]) == 0
    printed = capsys.readouterr().out
    assert 'c_e  = undetermined' in printed and 'sample extension at >= 500 Hz' in printed
    doc = yaml.safe_load(out.read_text())
    st = doc['parameter_sets']['identified']
    assert st['c_e'] is None and st['c_t'] == pytest.approx(fp.c_t, rel=0.02)
    assert doc['undetermined']['c_e']['needs'] == 'sample extension at >= 500 Hz'
    assert 'c_e: null' in out.read_text() and 'UNDETERMINED' in out.read_text()
    with pytest.raises(ParamsError, match='c_e is undetermined'):     # not silently usable
        resolve_params(str(out))


def test_poor_fit_is_undetermined(fp, tmp_path):
    """Well sampled (5 kHz) but buried in noise: R² far below the threshold."""
    vibration_bag(tmp_path / 'bag', fp, ext_rate=5000.0, ext_noise=3e-4, seed=3)
    res = identify.identify(fp, 'b', vibration=tmp_path / 'bag')
    ce = res['identified']['c_e']
    assert ce['value'] is None and ce['fit_r2'] < identify.R2_MIN
    assert ce['undetermined']['reason'].startswith('fit R²')


def test_well_sampled_vibration_is_determined(fp, tmp_path):
    vibration_bag(tmp_path / 'bag', fp, ext_rate=5000.0)
    res = identify.identify(fp, 'b', vibration=tmp_path / 'bag')
    ce = res['identified']['c_e']
    assert 'undetermined' not in ce and ce['value'] == pytest.approx(fp.c_e, rel=0.05)
