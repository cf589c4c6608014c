"""free_control.step_metrics against python-control's control.step_info on several responses."""
import math

import control
import numpy as np
import pytest

from free_control import step_metrics as sm

T = np.linspace(0.0, 6.0, 6001)


def _responses():
    """(name, t, y, final) — step responses of several systems, from python-control itself."""
    out = []
    for name, sys_ in (('first_order', control.tf([1.0], [0.4, 1.0])),
                       ('underdamped', control.tf([25.0], [1.0, 2.0, 25.0])),          # ζ = 0.2
                       ('well_damped', control.tf([4.0], [1.0, 2.8, 4.0])),            # ζ = 0.7
                       ('third_order_gain', control.tf([6.0], [1.0, 6.0, 11.0, 6.0]) * 2.5),
                       ('non_minimum_phase', control.tf([-1.0, 2.0], [1.0, 3.0, 2.0])),
                       ('negative_gain', control.tf([-3.0], [1.0, 1.2, 9.0]))):
        resp = control.step_response(sys_, T)
        y = np.asarray(resp.outputs, dtype=float).reshape(-1)
        out.append((name, T, y, float(control.dcgain(sys_))))
    return out


@pytest.mark.parametrize('name,t,y,final', _responses(), ids=lambda v: v if isinstance(v, str) else '')
def test_step_info_matches_python_control(name, t, y, final):
    ref = control.step_info(y, t, yfinal=final, SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    got = sm.step_info(t, y, final)
    assert got['RiseTime'] == pytest.approx(ref['RiseTime'], abs=1e-12)
    assert got['SettlingTime'] == pytest.approx(ref['SettlingTime'], abs=1e-12)
    assert got['Overshoot'] == pytest.approx(ref['Overshoot'], rel=1e-9, abs=1e-12)
    assert got['Undershoot'] == pytest.approx(ref['Undershoot'], rel=1e-9, abs=1e-12)
    assert got['PeakTime'] == pytest.approx(ref['PeakTime'], abs=1e-12)
    assert abs(got['Peak']) == pytest.approx(ref['Peak'], rel=1e-12)
    assert got['SteadyStateValue'] == pytest.approx(ref['SteadyStateValue'])


def test_other_band_and_limits_match_python_control():
    _, t, y, final = _responses()[1]
    ref = control.step_info(y, t, yfinal=final, SettlingTimeThreshold=0.05, RiseTimeLimits=(0.05, 0.95))
    got = sm.step_info(t, y, final, settling_threshold=0.05, rise_limits=(0.05, 0.95))
    assert got['RiseTime'] == pytest.approx(ref['RiseTime'], abs=1e-12)
    assert got['SettlingTime'] == pytest.approx(ref['SettlingTime'], abs=1e-12)


def test_interpolated_rise_time_is_exact_for_a_ramp():
    t = np.linspace(0.0, 1.0, 11)          # coarse: sample-based rise is off by up to a sample
    y = np.clip(t / 0.55, 0.0, 1.0)        # 10 % at 0.055 s, 90 % at 0.495 s
    assert sm.rise_time(t, y, interpolate=True) == pytest.approx(0.44, abs=1e-12)
    assert sm.rise_time(t, y) == pytest.approx(0.5 - 0.1)


def test_never_reaching_and_never_settling():
    t = np.linspace(0.0, 1.0, 101)
    y = 0.5 * (1.0 - np.exp(-t))
    info = sm.step_info(t, y, 1.0)
    assert math.isnan(info['RiseTime']) and info['SettlingTime'] == math.inf
    assert sm.settling_time(t, np.abs(y - 1.0), 0.02) is None
    assert sm.settling_time(t, np.zeros_like(t), 0.02) == 0.0   # inside the band from the start


def test_band_edge_counts_as_outside_and_bad_input_is_refused():
    t = np.arange(5.0)
    assert sm.settling_index([0.5, 0.02, 0.01, 0.0, 0.0], 0.02) == 2
    with pytest.raises(ValueError, match='non-zero'):
        sm.step_info(t, t, 0.0)
    with pytest.raises(ValueError, match='same length'):
        sm.step_info(t, t[:3], 1.0)
