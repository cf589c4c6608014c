"""The tuner's stability check over the operating range with the default stand-ins
(free_control.tuning.robust): the loop gain grows with pressure, so gains must be checked at
the extremes of the range an experiment visits, with the regulator's lag and the sampling.

Expected verdicts come from a discrete-time closed loop built here by hand (numpy / scipy's
expm; the FREE linearised by free_sim at the tuner's operating pressure, which is checked to
hold the rotation), not from the tuner's own functions."""
import functools
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.linalg import expm

from free_control.tuning.robust import StandIns, check_range, stand_ins_for

PARAMS = 'thesis_sec6_2_40deg'
TAU = 0.03            # free_sim.regulator 'enfield_tr' lag (the simulator's default stand-in)
EXPERIMENTS = Path(__file__).resolve().parents[2] / 'free_bringup' / 'config' / 'experiments.yaml'


@functools.lru_cache(maxsize=1)
def _params():
    from free_sim.params import load_parameter_set
    return load_parameter_set(PARAMS)


def _hand_built_radius(P0, kp, ki, dt, tau=TAU):
    """Largest |z| of: FREE (linearised at P0) + lag tau p' = c - p, command c held over dt,
    PI c_k = kp e_k + i_k with i_k = i_{k-1} + ki dt e_k, e_k = -phi_k (phi sampled at t_k)."""
    from free_sim.linear import linear_state_space
    A, B, _c, _d = linear_state_space(_params(), P0)
    # continuous state [s, phi, s', phi', p]; input c
    Ac = np.zeros((5, 5))
    Ac[:4, :4] = A
    Ac[:4, 4] = B[:, 0]
    Ac[4, 4] = -1.0 / tau
    Bc = np.zeros(5)
    Bc[4] = 1.0 / tau
    M = np.zeros((6, 6))
    M[:5, :5], M[:5, 5] = Ac, Bc
    E = expm(M * dt)
    Phi, Gam = E[:5, :5], E[:5, 5]
    # closed loop on [x, i_prev]; Gamma < 0 turns positive, so phi is the actuated coordinate
    F = np.zeros((6, 6))
    gain_row = np.zeros(6)
    gain_row[1] = -(kp + ki * dt)
    gain_row[5] = 1.0
    F[:5, :5] = Phi
    F[:5, :] += np.outer(Gam, gain_row)
    F[5, 1] = -ki * dt
    F[5, 5] = 1.0
    return float(np.max(np.abs(np.linalg.eigvals(F))))


def _phi_at(P0):
    from free_sim.linear import static_equilibrium
    return math.degrees(static_equilibrium(_params(), P0)[1])


def test_thesis_trajectory_gains_fail_at_the_top_of_the_range_and_the_shipped_ones_pass():
    top = math.radians(70.0)                     # Fig. 6.17 visits 0..70 deg
    # the thesis's Fig. 6.17 gains at their 2 kHz with the default stand-ins (one IMU sample per step)
    thesis = check_range(_params(), (17237.0, 603290.0, 0.0), stand_ins_for(0.0005), (0.0, top), n=2)
    lo, hi = thesis.points
    assert _phi_at(hi.pressure) == pytest.approx(70.0, abs=1e-3)
    assert _hand_built_radius(lo.pressure, 17237.0, 603290.0, 0.0005) < 1.0          # stable at rest ...
    assert _hand_built_radius(hi.pressure, 17237.0, 603290.0, 0.0005) > 1.0          # ... not at 70 deg
    assert not thesis.passed and not hi.stable
    assert hi.spectral_radius == pytest.approx(_hand_built_radius(hi.pressure, 17237.0, 603290.0, 0.0005),
                                               abs=1e-6)

    entry = yaml.safe_load(EXPERIMENTS.read_text())['fig6_17']
    g = entry['controller']
    dt = 1.0 / float(entry.get('rate', 500.0))     # the graph's default control rate: 500 Hz
    shipped = check_range(_params(), (g['kp'], g['ki'], g.get('kd', 0.0)), stand_ins_for(dt), (0.0, top), n=2)
    for pt in shipped.points:
        assert _hand_built_radius(pt.pressure, g['kp'], g['ki'], dt) < 1.0
    assert shipped.passed, [p.row() for p in shipped.points]
    # the loop gain grows with pressure: the margin shrinks towards the top of the range
    assert shipped.points[1].gain_margin < shipped.points[0].gain_margin


def test_a_one_point_design_is_not_enough():
    """Fig. 6.16's thesis gains with the ideal regulator at 500 Hz: stable at 0 deg (where
    Eq. 3.21 linearises), unstable at 80 deg - the range check looks at both ends."""
    r = check_range(PARAMS, (10342.0, 94803.0, 0.0), StandIns(0.002, regulator_tau=0.0), (0.0, math.radians(80.0)),
                    n=2)
    assert r.points[0].stable and not r.points[1].stable and not r.passed


def test_sensor_sampling_becomes_a_loop_delay():
    si = stand_ins_for(0.002, 'bno055', 'enfield_tr', sensor_latency=0.004)   # 100 Hz IMU, 4 ms late
    assert si.delay_time == pytest.approx((0.010 - 0.002) / 2 + 0.004)
    assert si.delay_samples == 4
    assert stand_ins_for(0.002).delay_samples == 0
    with pytest.raises(ValueError):
        StandIns(0.0)


def test_tune_prints_the_range_check(capsys):
    from free_control.tuning.cli import main
    rc = main(['--params', PARAMS, '--kp', '17237', '--ki', '603290', '--dt', '0.0005', '--range-deg', '0', '70',
               '--range-points', '2'])
    out = capsys.readouterr().out
    assert rc == 0                                   # analysis only: no --check
    assert 'range check: UNSTABLE at 70 deg' in out and 'regulator lag 30 ms' in out
