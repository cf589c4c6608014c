"""metrics: step metrics on analytic responses, segmentation, tracking, Eq. (6.3)."""
import math

import numpy as np
import pytest

from free_analysis import metrics as M

DEG = math.pi / 180


def second_order(t, wn, zeta):
    wd = wn * math.sqrt(1 - zeta ** 2)
    return 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta ** 2) * np.sin(wd * t))


def test_first_order_step_analytic():
    tau, dt = 0.2, 1e-4
    t = np.arange(0, 3.0, dt)
    y0, target = 0.1, 0.1 + 0.5
    y = y0 + (target - y0) * (1 - np.exp(-t / tau))
    m = M.step_metrics(t, y, 0.0, 3.0, target, y0=y0)
    assert m['rise_time_s'] == pytest.approx(tau * math.log(9), abs=2 * dt)       # 10-90 %: τ ln 9
    assert m['overshoot_pct'] == 0.0
    assert m['settling_time_s'] == pytest.approx(tau * math.log(50), abs=2 * dt)  # 2 % band: τ ln 50
    band = 1 * DEG / 0.5
    assert m['settling_time_1deg_s'] == pytest.approx(tau * math.log(1 / band), abs=2 * dt)
    assert abs(m['steady_state_error_rad']) < 1e-6 and m['reached']


@pytest.mark.parametrize('zeta', [0.2, 0.5, 0.8])
def test_second_order_step_matches_analytic_and_step_info(zeta):
    import control
    wn, dt = 12.0, 1e-4
    t = np.arange(0, 4.0, dt)
    y = second_order(t, wn, zeta)
    # a downward step of 0.6 rad from 0.9 rad: y = 0.9 - 0.6·unit response
    yy = 0.9 - 0.6 * y
    m = M.step_metrics(t, yy, 0.0, 4.0, 0.3, y0=0.9)
    os_ = 100 * math.exp(-zeta * math.pi / math.sqrt(1 - zeta ** 2))
    assert m['overshoot_pct'] == pytest.approx(os_, rel=1e-3)
    info = control.step_info(y, t, final_output=1.0, SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    ref = control.step_info(control.tf([wn * wn], [1, 2 * zeta * wn, wn * wn]), T=t)
    assert m['rise_time_s'] == pytest.approx(info['RiseTime'], abs=1e-12)
    assert m['settling_time_s'] == pytest.approx(info['SettlingTime'], abs=1e-12)
    assert m['overshoot_pct'] == pytest.approx(info['Overshoot'], rel=1e-9)
    assert m['rise_time_s'] == pytest.approx(ref['RiseTime'], abs=3 * dt)


def test_step_that_never_arrives():
    t = np.linspace(0, 2, 1001)
    y = 0.5 * (1 - np.exp(-t / 10.0))       # far too slow
    m = M.step_metrics(t, y, 0.0, 2.0, 0.5, y0=0.0)
    assert m['rise_time_s'] is None and m['settling_time_s'] is None and m['settling_time_1deg_s'] is None
    assert m['steady_state_error_rad'] > 0.3 and not m['reached']


def test_peak_pressure_in_segment():
    t = np.linspace(0, 1, 101)
    p = np.where(t < 0.5, 1000.0 * t, 5.0)
    m = M.step_metrics(t, np.ones_like(t), 0.2, 0.6, 1.0, y0=0.0, t_p=t, p_cmd=p, t_pm=t, p_meas=p / 2)
    assert m['peak_pressure_cmd_pa'] == pytest.approx(490.0)
    assert m['peak_pressure_pa'] == pytest.approx(245.0)


def test_segment_reference_steps_and_moves():
    dt = 0.002
    t = np.arange(0, 9, dt)
    steps = np.select([t < 3, t < 6], [50 * DEG, 20 * DEG], 80 * DEG)
    ref = np.concatenate([[0.0], steps[1:]])
    segs = M.segment_reference(t, ref)
    assert [s.kind for s in segs] == ['step', 'step', 'step']
    assert [round(s.t_start, 6) for s in segs] == [dt, 3.0, 6.0]
    assert segs[0].t_end == pytest.approx(3.0) and segs[-1].t_end == pytest.approx(t[-1])
    assert segs[1].value_from == pytest.approx(50 * DEG) and segs[1].value_to == pytest.approx(20 * DEG)
    # cubic moves (Eq. 3.29 corrected) of 1.5 s every 3 s
    from free_analysis.bag.synth import cubic_reference
    sp = [40 * DEG, 10 * DEG, 70 * DEG]
    r = np.array([cubic_reference(sp[int(x // 3) - 1] if x >= 3 else 0.0, sp[int(x // 3)], 1.5, x % 3)[0] for x in t])
    segs = M.segment_reference(t, r)
    assert [s.kind for s in segs] == ['move'] * 3
    assert [s.t_start for s in segs] == pytest.approx([0.0, 3.0, 6.0], abs=dt)
    assert [s.t_reached - s.t_start for s in segs] == pytest.approx([1.5] * 3, abs=2 * dt)
    assert segs[2].value_to == pytest.approx(70 * DEG)


def test_initial_segment_when_reference_starts_away():
    t = np.arange(0, 1, 0.01)
    s = M.initial_segment(t, np.full_like(t, 0.5), t, np.zeros_like(t))
    assert s is not None and s.value_from == 0.0 and s.value_to == 0.5
    assert M.initial_segment(t, np.zeros_like(t), t, np.zeros_like(t)) is None


def test_tracking_metrics_and_zoh():
    t = np.arange(0, 1, 0.001)
    ref = np.sin(t)
    y = ref + 0.01
    y[500] += 0.2
    tr = M.tracking_metrics(t, y, t, ref)
    assert tr['max_abs_error_rad'] == pytest.approx(0.21)
    assert tr['rms_error_rad'] == pytest.approx(math.sqrt((0.01 ** 2 * 999 + 0.21 ** 2) / 1000))
    assert np.array_equal(M.zoh([0, 1, 2], [10, 20, 30], [-1, 0, 0.5, 1, 1.99, 5]), [10, 10, 10, 20, 20, 30])


def test_rmsd_normalised_eq_6_3():
    exp = np.array([0.0, 10.0, 20.0, -40.0])
    sim = np.array([1.0, 9.0, 22.0, -38.0])
    expected = math.sqrt(np.mean(((exp - sim) / 40.0) ** 2))
    assert M.rmsd_normalised(exp, sim) == pytest.approx(expected)
    assert M.rmsd_normalised(exp, exp) == 0.0
    assert M.rmsd_normalised(exp, sim, x_max=10.0) == pytest.approx(expected * 4)
    assert M.rmsd_normalised([1, np.nan, 3], [1, 5, 2]) == pytest.approx(math.sqrt((0 + 1 / 9) / 2))
    assert math.isnan(M.rmsd_normalised([0, 0], [1, 1]))
    with pytest.raises(ValueError):
        M.rmsd_normalised([1, 2], [1])
