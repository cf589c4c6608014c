"""Tests of free_control.tuning against hand-built polynomials, the thesis's claims and the
nonlinear free_sim model (no ROS)."""
import math

import numpy as np
import pytest

from free_control import tuning as tu
from free_control.pid import PSI, PidGains
from free_sim.model import load_parameter_set

SEC32 = 'thesis_sec3_2'
SEC62 = 'thesis_sec6_2_40deg'


@pytest.fixture(scope='module')
def p32():
    return load_parameter_set(SEC32)


@pytest.fixture(scope='module')
def p62():
    return load_parameter_set(SEC62)


def hand_poly(p, kp, ki, kd):
    """Eq. (3.21) x s, built from the raw parameters with b = |C2| = 2 pi R^3 |cot Gamma|."""
    inertia = p.end_cap_mass * p.radius ** 2
    b = 2 * math.pi * p.radius ** 3 * abs(1 / math.tan(p.winding_angle))
    return [inertia, p.c_t + b * kd, p.k_t + b * kp, b * ki]


def srt(z):
    z = np.asarray(z, dtype=complex)
    return z[np.lexsort((np.round(z.imag, 6), np.round(z.real, 6)))]


def test_plant_and_handedness(p32, p62):
    assert p32.winding_angle > 0 and p62.winding_angle < 0
    a, b = tu.rotation_plant(p32), tu.rotation_plant(p62)
    c2 = 2 * math.pi * 0.007 ** 3 / math.tan(math.radians(40))
    assert a.sign == -1 and a.gain == pytest.approx(-c2) and a.actuated_gain == pytest.approx(c2)
    assert b.sign == 1 and b.gain == pytest.approx(c2) and b.actuated_gain == pytest.approx(c2)
    assert b.static_pressure(math.radians(50)) == pytest.approx(0.0862 * math.radians(50) / c2)


@pytest.mark.parametrize('name', [SEC32, SEC62])
@pytest.mark.parametrize('gains', [(32000, 1.2e6, 0), (10342, 94803, 0), (17237, 603290, 1723.7),
                                   (0, 5e4, 0), (5e4, 0, 10.0)])
def test_closed_loop_poles_match_numpy_roots(name, gains):
    p = load_parameter_set(name)
    expected = srt(np.roots(hand_poly(p, *gains)))
    got = srt(tu.closed_loop_poles(p, *gains))
    assert got == pytest.approx(expected, rel=1e-6, abs=1e-6)
    assert tu.characteristic_polynomial(p, *gains) == pytest.approx(hand_poly(p, *gains), rel=1e-12)


@pytest.mark.parametrize('which', ['kp', 'ki', 'kd'])
def test_root_locus_forms_eq_3_22_to_3_24(p32, which):
    kp, ki, kd = 32000.0, 1.2e6, 150.0
    loop = tu.rotation_loop_for_gain(p32, which, kp, ki, kd)
    k = {'kp': kp, 'ki': ki, 'kd': kd}[which]
    num, den = np.asarray(loop.num[0][0]), np.asarray(loop.den[0][0])
    # 1 + K num/den = 0  <=>  den + K num = characteristic polynomial
    assert np.polyadd(den, k * num) == pytest.approx(hand_poly(p32, kp, ki, kd), rel=1e-12)
    rl = tu.root_locus(p32, which, [0.0, k, 3 * k], kp, ki, kd)
    assert rl.loci.shape == (3, 3)
    assert srt(rl.loci[1]) == pytest.approx(srt(np.roots(hand_poly(p32, kp, ki, kd))), rel=1e-6)
    g3 = dict(kp=kp, ki=ki, kd=kd)
    g3[which] = 3 * k
    assert srt(rl.loci[2]) == pytest.approx(srt(np.roots(hand_poly(p32, **g3))), rel=1e-6)
    assert srt(rl.loci[0]) == pytest.approx(srt(loop.poles()), rel=1e-6)
    with pytest.raises(ValueError):
        tu.rotation_loop_for_gain(p32, 'kx')


def test_literal_thesis_eq_3_21_needs_negative_winding(p32, p62):
    g = (32000, 1.2e6, 0)
    # Gamma = +40 deg put literally into Eq. 3.21: constant coefficient -C2 Ki < 0 -> unstable
    lit = tu.characteristic_polynomial(p32, *g, literal_thesis=True)
    assert lit[-1] < 0 and np.max(np.roots(lit).real) > 0
    assert np.max(tu.closed_loop_poles(p32, *g).real) < 0
    # Gamma < 0 (as in every MATLAB script): literal == actuated form
    assert tu.characteristic_polynomial(p62, *g, literal_thesis=True) == pytest.approx(
        tu.characteristic_polynomial(p62, *g))


def test_thesis_sec3_2_gains_no_overshoot_in_linear_model(p32):
    """Thesis Sec. 3.2: Kp = 32000, Ki = 1.2e6 'reaches the set-point ... without overshoot'."""
    a = tu.analyze_step(p32, 32000, 1.2e6, 0, math.radians(25))
    assert a.stable and a.overshoot < 1e-3
    assert np.all(np.abs(a.poles.imag) < 1e-9)                    # all real
    assert a.peak_pressure < 10 * PSI
    info = tu.step_info(p32, 32000, 1.2e6, 0, math.radians(25))
    assert info['Overshoot'] < 1e-3
    # Fig. 3.6: 6570 and 7810 'should produce an underdamped response' - true
    for kp in (6570, 7810):
        b = tu.analyze_step(p32, kp, 1.2e6, 0, math.radians(25))
        assert np.max(np.abs(b.poles.imag)) > 5 and b.overshoot > 0.5
    # the Kp locus leaves the complex plane (break-in) between those gains and 32000
    rl = tu.root_locus(p32, 'kp', [0.0, 1.0], 0, 1.2e6, 0)
    kb = [k for s, k in rl.break_points if -100 < s < 0]
    assert len(kb) == 1 and 7810 < kb[0] < 32000


def test_thesis_sec3_2_gains_no_overshoot_in_nonlinear_model(p32):
    res = tu.verify_nonlinear(p32, PidGains(kp=32000, ki=1.2e6), [math.radians(-25)], hold_time=1.0)
    m = res.steps[0]
    assert m.overshoot < math.radians(0.1)
    assert m.settling_time is not None and m.settling_time < 0.5
    assert abs(m.final_error) < math.radians(0.05)
    assert res.phi[-1] < 0                                        # Gamma > 0: negative rotation


def test_fast_step_metrics_agree_with_ct_step_info(p62):
    for g in [(10342, 94803, 0), (17237, 603290, 1723.7)]:
        a = tu.analyze_step(p62, *g, math.radians(30))
        info = tu.step_info(p62, *g, math.radians(30))
        assert a.settling_time == pytest.approx(info['SettlingTime'], rel=0.05)
        assert a.rise_time == pytest.approx(info['RiseTime'], rel=0.05)
        assert a.overshoot == pytest.approx(info['Overshoot'], abs=0.1)
        assert a.peak_pressure == pytest.approx(info['PeakPressure'], rel=0.02)
        assert a.final_pressure == pytest.approx(info['FinalPressure'], rel=1e-9)


def test_search_gains_finds_fast_feasible_gains(p32):
    step, p_max = math.radians(25), 10 * PSI
    kps = np.geomspace(1e4, 3e5, 12)
    kis = np.geomspace(3e5, 1e7, 12)
    res = tu.search_gains(p32, p_max, step, np.append(kps, 32000), np.append(kis, 1.2e6),
                          refine=False)
    best = res.best
    assert best is not None and res.evaluated == 13 * 13
    assert best.overshoot <= 0.1 and best.peak_pressure <= p_max and best.min_pressure >= 0
    thesis = tu.analyze_step(p32, 32000, 1.2e6, 0, step)
    assert best.settling_time <= thesis.settling_time
    assert all(a.settling_time >= best.settling_time for a in res.feasible)
    # a tighter pressure limit is respected and makes the loop slower
    tight = tu.search_gains(p32, 5 * PSI, step, kps, kis, refine=False)
    assert tight.best.peak_pressure <= 5 * PSI
    assert tight.best.settling_time >= best.settling_time
    with pytest.raises(ValueError):
        tu.search_gains(p32, -1.0, step)
    with pytest.raises(ValueError):
        tu.search_gains(p32, p_max, step, kp_values=[-1.0])


def test_sampled_loop_and_control_period(p62):
    g = (10342, 94803, 0)
    z = tu.sampled_closed_loop_poles(p62, *g, 1e-6)
    assert srt(np.log(z) / 1e-6) == pytest.approx(srt(tu.closed_loop_poles(p62, *g)), rel=1e-3)
    assert np.max(np.abs(tu.sampled_closed_loop_poles(p62, *g, 1e-3))) < 1
    assert np.max(np.abs(tu.sampled_closed_loop_poles(p62, *g, 5e-3))) > 1
    assert 2e-3 < tu.max_stable_period(p62, *g) < 4e-3
    res = tu.search_gains(p62, 10 * PSI, math.radians(30), np.geomspace(1e3, 1e5, 6),
                          np.geomspace(1e4, 1e7, 8), refine=False, control_period=4e-3)
    assert res.feasible
    for a in res.feasible:
        assert np.max(np.abs(tu.sampled_closed_loop_poles(p62, a.kp, a.ki, a.kd, 4e-3))) < 1


def test_nonlinear_sec6_2_reaches_50_deg(p62):
    """Sec. 6.2 FREE (Gamma = -40 deg), Kp = 10342, Ki = 94803: 0 -> 50 deg within 1 deg in 3 s."""
    assert p62.winding_angle == pytest.approx(math.radians(-40))
    res = tu.verify_nonlinear(p62, PidGains(kp=10342, ki=94803), [math.radians(50)],
                              dt=1e-3, hold_time=3.0)
    m = res.steps[0]
    assert res.diverged is None
    assert m.settling_time is not None and m.settling_time <= 3.0
    assert abs(res.phi[-1] - math.radians(50)) < math.radians(1)
    assert m.overshoot < math.radians(1)
    assert np.max(res.pressure) <= 10 * PSI + 1e-6 and np.min(res.pressure) >= 0
    assert res.passed()


def test_nonlinear_check_detects_bad_loops(p62):
    # handedness given explicitly must agree with Gamma
    with pytest.raises(ValueError):
        tu.verify_nonlinear(p62, PidGains(kp=1.0), [0.1], winding_handedness='right')
    # the trajectory gains of Fig. 6.17 on steps at a 4 ms control period: not acceptable
    res = tu.verify_nonlinear(p62, PidGains(kp=17237, ki=603290), [math.radians(50)], dt=4e-3,
                              hold_time=1.0)
    assert not res.passed()


def test_cli_root_locus(tmp_path, capsys):
    rc = tu.main(['--params', SEC32, '--root-locus', 'kp', '--out', str(tmp_path), '--range-points', '1'])
    out = capsys.readouterr().out
    assert rc == 0
    assert 'break point' in out and 'Kp[Pa/rad]' in out
    png = tmp_path / 'root_locus_kp.png'
    assert png.is_file() and png.stat().st_size > 10000


def test_cli_search_and_check(capsys):
    rc = tu.main(['--params', SEC62, '--search', '--step-deg', '30', '--check',
                  '--kp-range', '1e3', '1e5', '7', '--ki-range', '1e4', '1e7', '10', '--hold', '1.5',
                  '--range-points', '2'])
    out = capsys.readouterr().out
    assert rc == 0, out
    assert 'best: Kp' in out and 'check: PASS' in out


@pytest.mark.parametrize('argv', [
    ['--params', 'no_such_set'],
    ['--params', SEC32, '--root-locus', 'kq'],
    ['--params', 'thesis_sec2_2'],                      # no thesis gains: needs --kp/--ki
    ['--params', SEC32, '--kp', '-5'],
    ['--params', SEC32, '--step-deg', '0'],
    ['--params', SEC32, '--search', '--kp-range', '10', '1', '5'],
    [],
])
def test_cli_bad_arguments(argv, capsys):
    assert tu.main(argv) == 2
    err = capsys.readouterr().err
    assert 'error' in err
