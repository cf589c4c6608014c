"""System tests: the static pressure sweep (thesis Sec. 6.1) through the real open-loop graph —
simulator + free_control's pressure_schedule node + recorder as separate processes over DDS.

Tolerance of the lockstep comparison with ``free_sim.model.static_equilibrium``: the model
and the static solver implement the same Eqs. (2.17)/(2.18), the regulator stand-in has no
steady-state error, so what is left is the transient still decaying inside the statistics
window.  The window starts ``settle_fraction * hold`` after each level change; the
torsional mode decays with τ_t = 2·I_l/c_t (≈ 69 ms), the axial one with τ_e = 2·m_l/c_e
(≈ 165 ms), so after t_w the residual is at most Δ·exp(−t_w/τ) of the largest level-to-level
change Δ (and its mean over the window is smaller still).  That bound is the tolerance —
0.016° and 8.7 µm here; a level applied one hold late, a 1 % pressure error or another
parameter set miss it by an order of magnitude.
"""
import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.dirname(__file__))
from bagread import metadata, read_raw, read_series  # noqa: E402

from free_analysis import sweep  # noqa: E402

pytestmark = pytest.mark.system
PSI = 6894.757293168
NS = '/free0'


def _by_level(rows):
    return {round(r['pressure_cmd_pa'] / PSI, 6): r for r in rows}


def test_lockstep_sweep_matches_static_equilibrium(ros_domain, tmp_path):
    from free_sim.model import load_parameter_set, static_equilibrium
    out = tmp_path / 'sweep'
    hold, settle = 1.0, 0.5
    proc = subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'experiment', 'static-sweep', '--out', str(out),
                           '--set', f'sweep.hold={hold}', '--set', 'sweep.repeats=2',
                           '--set', f'sweep.settle_fraction={settle}'],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert 'static sweep' in proc.stdout and 'hysteresis rotation' in proc.stdout and 'rise s' not in proc.stdout

    # the bag: open loop (no controller topics), the program and its settings in the metadata
    bag = out / 'bag'
    info = metadata(bag)
    meta = json.loads(info['custom_data']['free_bench'])
    assert meta['kind'] == 'sweep' and meta['gains'] is None
    assert meta['sweep'] == {'p_max_pa': pytest.approx(5 * PSI), 'n_steps': 5, 'hold': hold, 'repeats': 2,
                             'settle_fraction': settle}
    schedule = [tuple(x) for x in meta['pressure_schedule']]
    assert len(schedule) == 21 and schedule[10] == (10.0, 0.0)
    raw = read_raw(bag)
    assert f'{NS}/rotation' not in raw and f'{NS}/reference' not in raw
    assert len(raw[f'{NS}/pressure_schedule']) == 1
    # lockstep: one command per sample, stamped like the sample, level = the staircase at that stamp
    rate = meta['rate']
    tc, p_cmd = read_series(bag, f'{NS}/pressure_cmd', lambda m: m.fluid_pressure)
    ti, _ = read_series(bag, f'{NS}/imu/data', lambda m: 0.0)
    assert len(tc) == int(round(meta['duration'] * rate)) and np.array_equal(tc, ti)
    want = np.array([sweep.pressure_at(schedule, t) for t in np.round(tc * rate) / rate])
    np.testing.assert_array_equal(p_cmd, want)

    # the statistics against the nonlinear static equilibrium, both branches
    m = json.loads((out / 'metrics.json').read_text())
    st = m['sweep']
    assert st['rotation_source'] == f'{NS}/sim/state' and (out / 'plot.png').stat().st_size > 10_000
    up, down = _by_level(st['up']), _by_level(st['down'])
    assert sorted(up) == [0, 1, 2, 3, 4, 5] and sorted(down) == [0, 1, 2, 3, 4]
    assert up[0]['n_holds'] == 1 and down[0]['n_holds'] == 2 and all(up[k]['n_holds'] == 2 for k in (1, 2, 5))
    fp = load_parameter_set(meta['params_set'])
    eq = {k: static_equilibrium(fp, k * PSI) for k in up}
    t_w = settle * hold
    d_phi = max(abs(eq[k + 1][1] - eq[k][1]) for k in range(5))
    d_s = max(abs(eq[k + 1][0] - eq[k][0]) for k in range(5))
    tol_phi = d_phi * math.exp(-t_w / (2 * fp.inertia / fp.c_t))
    tol_s = d_s * math.exp(-t_w / (2 * fp.end_cap_mass / fp.c_e))
    assert tol_phi < math.radians(0.02) and tol_s < 10e-6      # the bound is tight enough to mean something
    for branch in (up, down):
        for k, r in branch.items():
            assert r['rotation_mean'] == pytest.approx(eq[k][1], abs=tol_phi), (k, r)
            assert r['extension_mean'] == pytest.approx(eq[k][0], abs=tol_s), (k, r)
            assert r['pressure_mean'] == pytest.approx(k * PSI, abs=1.0)
            assert r['rotation_std'] < tol_phi
    # the model has no hysteresis: down − up is within the same bound
    assert st['hysteresis']['rotation']['max_abs_down_minus_up'] < 2 * tol_phi
    assert math.degrees(up[5]['rotation_mean']) == pytest.approx(83.37, abs=0.05)   # Sec. 6.2 FREE at 5 psi


def test_realtime_sweep_smoke(ros_domain, tmp_path):
    """Wall clock: the pressure_schedule node commands at its rate, the simulator applies the
    commands as they come; levels and both branches are there, values near the equilibria."""
    from free_sim.model import load_parameter_set, static_equilibrium
    out = tmp_path / 'rt'
    proc = subprocess.run([sys.executable, '-m', 'free_bringup.cli', 'experiment', 'sweep', '--clock', 'realtime',
                           '--out', str(out), '--set', 'sweep.p_max_psi=3', '--set', 'sweep.n_steps=3',
                           '--set', 'sweep.hold=1.0', '--set', 'sweep.repeats=1'],
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    st = json.loads((out / 'metrics.json').read_text())['sweep']
    up, down = _by_level(st['up']), _by_level(st['down'])
    assert sorted(up) == [0, 1, 2, 3] and sorted(down) == [0, 1, 2]
    fp = load_parameter_set('thesis_sec6_2_40deg')
    for branch in (up, down):
        for k, r in branch.items():
            # wall-clock holds on a shared machine: looser than lockstep, still far below a level step (~13°)
            assert math.degrees(r['rotation_mean']) == pytest.approx(
                math.degrees(static_equilibrium(fp, k * PSI)[1]), abs=0.5), (k, r)
