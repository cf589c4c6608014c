"""Oscillation and non-settling make a step NOT ok: signals from an independent generator
(scipy.signal.lsim of second-order systems, sines of known amplitude/frequency, seeded
noise at the BNO055 stand-in's level), judged by free_analysis.metrics."""
import math
import re

import numpy as np
import pytest
from scipy import signal

from free_analysis import metrics as M

DEG = math.pi / 180
RATE = 100.0                 # BNO055 output rate, Hz
NOISE = 0.1 * DEG            # BNO055 heading noise (std per sample)
DRIFT = 0.1 * DEG            # BNO055 heading drift, rad/s


def _t(hold=3.0, rate=RATE):
    return np.arange(0.0, hold, 1.0 / rate)


def _second_order(t, wn, zeta, x0=(0.0, 0.0), u=None):
    """y(t) of wn²/(s² + 2ζwn s + wn²) from scipy.signal.lsim (any ζ, also negative)."""
    sys_ = signal.StateSpace([[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]], [[0.0], [wn * wn]], [[1.0, 0.0]], [[0.0]])
    _, y, _ = signal.lsim(sys_, np.zeros_like(t) if u is None else u, t, X0=list(x0))
    return np.asarray(y, dtype=float)


def _judge(t, y, target, y0):
    m = M.step_metrics(t, y, 0.0, float(t[-1]), target, y0=y0)
    M.judge_step(m)
    return m


def test_growing_oscillation_is_not_ok_with_its_amplitude_frequency_and_growth():
    """An unstable hold: negative damping, the deviation starts at 0.1° and grows."""
    t = _t(3.0, 500.0)
    wn, zeta = 2 * math.pi * 4.0, -0.04
    target = 70 * DEG
    dev = _second_order(t, wn, zeta, x0=(0.1 * DEG, 0.0), u=np.zeros_like(t))
    m = _judge(t, target + dev, target, target)
    o = m['oscillation']
    assert o['oscillating'] and o['growing']
    assert o['frequency_hz'] == pytest.approx(4.0 * math.sqrt(1 - zeta ** 2), rel=0.02)
    sigma = -zeta * wn                                   # envelope A0 e^{σ t}
    T = o['window_s'][1] - o['window_s'][0]
    assert o['growth_factor'] == pytest.approx(math.exp(sigma * T), rel=0.2)
    # the p-p reported is the oscillation the hold ends with: between the envelope's value
    # two periods before the end and at the end
    env_end = 2 * 0.1 * DEG * math.exp(sigma * t[-1])
    assert env_end * math.exp(-sigma * 0.5) * 0.9 <= o['peak_to_peak_rad'] <= env_end * 1.05
    assert m['ok'] is False
    assert any(p.startswith('oscillating,') and p.endswith('growing') for p in m['problems'])


@pytest.mark.parametrize('seed', range(5))
def test_limit_cycle_on_a_settled_step_is_measured_and_not_ok(seed):
    """A settled 20° -> 80° step plus a 1.9° p-p, 4.1 Hz sine and BNO055 noise: still inside
    the ±1° band (|sse| small), but a limit cycle."""
    rng = np.random.default_rng(seed)
    t = _t(3.0)
    y0, target = 20 * DEG, 80 * DEG
    step = _second_order(t, 12.0, 0.8, u=np.ones_like(t))
    y = y0 + (target - y0) * step + 0.95 * DEG * np.sin(2 * math.pi * 4.1 * t + 0.3) + rng.normal(0, NOISE, t.size)
    m = _judge(t, y, target, y0)
    o = m['oscillation']
    assert o['oscillating'] and not o['growing']
    assert o['peak_to_peak_rad'] / DEG == pytest.approx(1.9, abs=0.15)
    assert o['frequency_hz'] == pytest.approx(4.1, abs=0.1)
    assert m['reached'] is True                  # the old verdict would have said "ok"
    assert m['ok'] is False
    assert any(re.fullmatch(r'oscillating, (1\.8|1\.9|2) deg p-p at 4\.1 Hz, sustained', p) for p in m['problems'])


@pytest.mark.parametrize('seed', range(20))
def test_well_damped_step_with_bno055_noise_and_drift_stays_ok(seed):
    rng = np.random.default_rng(100 + seed)
    t = _t(3.0)
    y0, target = 50 * DEG, 20 * DEG
    step = _second_order(t, 10.0, 0.7, u=np.ones_like(t))
    y = y0 + (target - y0) * step + DRIFT * t + rng.normal(0, NOISE, t.size)
    m = _judge(t, y, target, y0)
    assert m['oscillation'] is not None and not m['oscillation']['oscillating']
    assert m['ok'] is True and m['problems'] == []


@pytest.mark.parametrize('seed', range(20))
def test_noise_alone_does_not_trigger(seed):
    rng = np.random.default_rng(200 + seed)
    t = _t(3.0)
    y = 10 * DEG + rng.normal(0, NOISE, t.size)
    o = M.oscillation_metrics(t, y, 10 * DEG, 0.0)
    assert not o['oscillating'] and not o['growing']


def test_decaying_ringing_is_not_an_oscillation():
    """A lightly damped (ζ = 0.05) but stable response that is still ringing in the second
    half of the hold, inside the band: decaying, so no oscillation verdict."""
    t = _t(3.0, 500.0)
    target = 30 * DEG
    dev = _second_order(t, 2 * math.pi * 3.0, 0.05, x0=(1.5 * DEG, 0.0), u=np.zeros_like(t))
    o = M.oscillation_metrics(t, target + dev, target, 0.0)
    assert o['decaying'] and not o['oscillating']
    assert o['frequency_hz'] == pytest.approx(3.0 * math.sqrt(1 - 0.05 ** 2), rel=0.02)


def test_a_step_that_leaves_the_band_at_the_end_is_not_settled():
    """Mean error inside ±1° (the old "reached"), but a slow excursion leaves the band near
    the end of the hold: not settled, not ok."""
    t = _t(3.0)
    target = 40 * DEG
    y = target - 40 * DEG * np.exp(-t / 0.1)
    y = y + np.where(t > 2.8, 1.5 * DEG, 0.0)
    m = _judge(t, y, target, 0.0)
    assert m['reached'] is True
    assert m['settling_time_1deg_s'] is None
    assert m['ok'] is False and any(p.startswith('not settled') for p in m['problems'])


def test_true_rotation_judged_in_a_sil_bag(tmp_path):
    """The measured rotation holds still, the simulator's truth oscillates: not ok, and the
    summary says it is the true rotation."""
    from free_analysis.bag import synth as sb
    from free_analysis.bag.reader import read_bag
    dt = 0.002
    t = np.arange(0.0, 6.0, dt)
    ref = np.where(t < 3.0, 30 * DEG, 60 * DEG)
    ref[0] = 0.0
    calm = ref.copy()                       # the measured rotation follows the reference exactly
    true = calm + np.where(t >= 3.0, 1.2 * DEG * np.sin(2 * math.pi * 6.0 * t), 0.0)
    sb.write_series_bag(tmp_path / 'bag', metadata=sb.run_metadata(setpoints_deg=(30.0, 60.0)),
                        rotation=(t, calm), reference=(t, ref), sim_state=(t, np.zeros_like(t), true),
                        pressure_cmd=(t, np.full_like(t, 1000.0)))
    m = M.run_metrics(read_bag(tmp_path / 'bag'))
    last = m['steps'][-1]
    assert last['oscillation']['oscillating'] is False
    assert last['truth']['oscillation']['oscillating'] is True
    assert last['truth']['oscillation']['peak_to_peak_rad'] / DEG == pytest.approx(2.4, abs=0.1)
    assert last['ok'] is False
    assert m['summary'] == [f'step {last["index"]}: true rotation (sim/state): oscillating, 2.4 deg p-p at 6 Hz, '
                            'sustained, not settled: outside ±1 deg in the last 20 % of the step']
    assert m['all_steps_ok'] is False and all(s['ok'] for s in m['steps'][:-1])
