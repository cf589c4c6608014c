"""Unit tests of free_control.pid (no ROS)."""
import math

import pytest

from free_control.pid import AntiWindup, DerivativeMode, PidController, PidGains, PidState

INF = math.inf


def wide(**kw):
    kw.setdefault('output_min', -INF)
    kw.setdefault('output_max', INF)
    return PidGains(**kw)


# ------------------------------------------------------------------ terms by hand
def test_proportional_term():
    pid = PidController(wide(kp=2.0))
    assert pid.update(1.0, 0.25, 0.1) == pytest.approx(1.5)
    s = pid.state
    assert s.error == pytest.approx(0.75)
    assert s.p_term == pytest.approx(1.5)
    assert s.i_term == 0.0 and s.d_term == 0.0
    assert not s.saturated


def test_integral_term_accumulates_ki_e_dt():
    pid = PidController(wide(kp=2.0, ki=10.0, anti_windup='none'))
    assert pid.update(1.0, 0.25, 0.1) == pytest.approx(1.5 + 0.75)
    assert pid.update(1.0, 0.25, 0.1) == pytest.approx(1.5 + 1.5)
    assert pid.update(0.0, 0.5, 0.2) == pytest.approx(-1.0 + 1.5 - 1.0)
    assert pid.state.i_term == pytest.approx(0.5)


def test_derivative_on_measurement_uses_given_rates():
    pid = PidController(wide(kd=3.0))
    # K_d (phi_dot_d - phi_dot) as in the MATLAB scripts
    assert pid.update(0.0, 0.0, 0.01, setpoint_rate=0.5, measurement_rate=0.2) == pytest.approx(0.9)
    # Eq. 3.1: -K_d phi_dot
    assert pid.update(0.0, 0.0, 0.01, measurement_rate=0.2) == pytest.approx(-0.6)
    assert pid.state.error_rate == pytest.approx(-0.2)


def test_derivative_on_measurement_finite_difference():
    pid = PidController(wide(kd=3.0))
    assert pid.update(0.0, 0.0, 0.1) == 0.0            # no history: rate 0
    assert pid.update(0.0, 0.1, 0.1) == pytest.approx(-3.0 * 1.0)


def test_derivative_filter_first_order():
    pid = PidController(wide(kd=1.0, derivative_filter_time_constant=0.1))
    pid.update(0.0, 0.0, 0.1)
    pid.update(0.0, 0.1, 0.1)                          # raw rate 1, alpha = 0.1/(0.1+0.1)
    assert pid.state.error_rate == pytest.approx(-0.5)
    pid.update(0.0, 0.2, 0.1)                          # raw rate 1 again
    assert pid.state.error_rate == pytest.approx(-0.75)


def test_feedforward_scaled():
    pid = PidController(wide(kp=1.0, feedforward_gain=2.0))
    assert pid.update(1.0, 1.0, 0.1, feedforward=3.0) == pytest.approx(6.0)
    assert pid.state.feedforward == pytest.approx(6.0)


def test_output_clamp_and_saturation_flag():
    pid = PidController(PidGains(kp=10.0, output_min=0.0, output_max=1.0, anti_windup='none'))
    assert pid.update(1.0, 0.0, 0.1) == 1.0
    s = pid.state
    assert s.saturated and s.output_unclamped == pytest.approx(10.0)
    assert pid.update(-1.0, 0.0, 0.1) == 0.0
    assert pid.state.saturated and pid.state.output_unclamped == pytest.approx(-10.0)
    assert pid.update(0.05, 0.0, 0.1) == pytest.approx(0.5)
    assert not pid.state.saturated


def test_default_limits_are_zero_to_ten_psi():
    g = PidGains(kp=1e9)
    assert g.output_min == 0.0 and g.output_max == pytest.approx(10 * 6894.757, rel=1e-6)
    assert PidController(g).update(1.0, 0.0, 0.01) == pytest.approx(68947.57)


# ------------------------------------------------------------------ anti-windup
def _saturating_run(mode, **kw):
    """First-order plant y' = -y + P, P in [0, 1]; set-point 0.95 needs P = 0.95, so the
    start saturates the output for a long time.  Returns (overshoot, peak |i_term|)."""
    pid = PidController(PidGains(kp=1.0, ki=4.0, output_min=0.0, output_max=1.0,
                                 anti_windup=mode, **kw))
    y, dt, r = 0.0, 0.01, 0.95
    peak_y, peak_i = 0.0, 0.0
    for _ in range(3000):
        p = pid.update(r, y, dt)
        y += dt * (-y + p)
        peak_y = max(peak_y, y)
        peak_i = max(peak_i, abs(pid.state.i_term))
    assert y == pytest.approx(r, abs=2e-3)               # every mode still converges
    return peak_y - r, peak_i


@pytest.mark.parametrize('mode,kw', [
    (AntiWindup.CONDITIONAL, {}),
    (AntiWindup.BACK_CALCULATION, {}),
    (AntiWindup.BACK_CALCULATION, {'tracking_time_constant': 0.05}),
    (AntiWindup.INTEGRAL_CLAMP, {}),
    (AntiWindup.INTEGRAL_CLAMP, {'i_min': 0.0, 'i_max': 0.96}),
])
def test_anti_windup_limits_windup(mode, kw):
    os_none, i_none = _saturating_run(AntiWindup.NONE)
    os_mode, i_mode = _saturating_run(mode, **kw)
    assert os_none > 0.02                                # the scenario really winds up
    assert i_mode < 0.8 * i_none
    assert os_mode < 0.5 * os_none


def test_conditional_integration_freezes_when_saturated_and_pushing():
    pid = PidController(PidGains(kp=10.0, ki=1.0, output_min=0.0, output_max=1.0,
                                 anti_windup='conditional'))
    for _ in range(10):
        pid.update(1.0, 0.0, 0.1)                        # P alone saturates high
    assert pid.state.i_term == 0.0
    pid.update(0.05, 0.0, 0.1)                           # inside the limits: integrates
    assert pid.state.i_term == pytest.approx(0.005)
    pid.update(-0.05, 0.0, 0.1)                          # saturated low, pushing lower: frozen
    assert pid.state.i_term == pytest.approx(0.005)
    assert pid.output == 0.0
    pid = PidController(PidGains(kp=10.0, ki=1.0, output_min=-100.0, output_max=1.0,
                                 anti_windup='conditional'))
    pid.update(1.0, 0.0, 0.1)
    pid.update(-1.0, 0.0, 0.1)                           # pulls out of high saturation
    assert pid.state.i_term == pytest.approx(-0.1)


def test_conditional_integration_stops_exactly_at_the_limit():
    pid = PidController(PidGains(kp=0.0, ki=1.0, output_min=0.0, output_max=1.0,
                                 anti_windup='conditional'))
    for _ in range(30):
        pid.update(1.0, 0.0, 0.1)
    assert pid.state.i_term == pytest.approx(1.0)
    assert pid.output == pytest.approx(1.0)


def test_integral_clamp_limits_term():
    pid = PidController(PidGains(ki=1.0, output_min=-10, output_max=10, anti_windup='integral_clamp',
                                 i_min=-0.5, i_max=0.3))
    for _ in range(20):
        pid.update(1.0, 0.0, 0.1)
    assert pid.state.i_term == pytest.approx(0.3)
    for _ in range(40):
        pid.update(-1.0, 0.0, 0.1)
    assert pid.state.i_term == pytest.approx(-0.5)


def test_back_calculation_default_tracking_time_constant():
    g = PidGains(kp=32000.0, ki=1.2e6)
    assert g.effective_tracking_time_constant(1e-3) == pytest.approx(32000 / 1.2e6)
    g = PidGains(kp=4.0, ki=2.0, kd=0.5)
    assert g.effective_tracking_time_constant(1e-3) == pytest.approx(math.sqrt(2.0 * 0.125))
    assert PidGains(ki=1.0).effective_tracking_time_constant(0.01) == 0.01


# ------------------------------------------------------------------ derivative kick
def test_no_derivative_kick_on_measurement_but_kick_on_error():
    dt = 0.01
    outs = {}
    for mode in ('measurement', 'error'):
        pid = PidController(wide(kd=2.0, derivative_mode=mode))
        pid.update(0.0, 0.0, dt)
        pid.update(0.0, 0.0, dt)
        pid.update(1.0, 0.0, dt)                         # set-point step, measurement still
        outs[mode] = pid.state.d_term
    assert outs['measurement'] == 0.0
    assert outs['error'] == pytest.approx(2.0 * 1.0 / dt)


def test_filter_reduces_the_kick_and_smooths_noise():
    dt = 0.01
    raw = PidController(wide(kd=1.0, derivative_mode='error'))
    filt = PidController(wide(kd=1.0, derivative_mode='error', derivative_filter_time_constant=0.05))
    for pid in (raw, filt):
        pid.update(0.0, 0.0, dt)
        pid.update(1.0, 0.0, dt)
    assert filt.state.d_term == pytest.approx(raw.state.d_term * dt / (0.05 + dt))
    # alternating measurement noise: the filtered derivative varies much less
    import random
    rng = random.Random(3)
    noise = [rng.uniform(-1e-3, 1e-3) for _ in range(400)]
    spread = {}
    for tf in (0.0, 0.05):
        pid = PidController(wide(kd=1.0, derivative_filter_time_constant=tf))
        ds = []
        for n in noise:
            pid.update(0.0, n, dt)
            ds.append(pid.state.d_term)
        ds = ds[100:]
        mean = sum(ds) / len(ds)
        spread[tf] = math.sqrt(sum((d - mean) ** 2 for d in ds) / len(ds))
    assert spread[0.05] < 0.3 * spread[0.0]


def test_derivative_on_error_ignores_caller_rates():
    pid = PidController(wide(kd=1.0, derivative_mode=DerivativeMode.ERROR))
    pid.update(0.0, 0.0, 0.1, measurement_rate=5.0, setpoint_rate=3.0)
    assert pid.state.d_term == 0.0


# ------------------------------------------------------------------ gain changes / reset
def test_bumpless_ki_change_keeps_integral_term():
    pid = PidController(wide(kp=1.0, ki=10.0))
    for _ in range(5):
        pid.update(1.0, 0.5, 0.1)
    before = pid.state
    pid.set_gains(wide(kp=1.0, ki=20.0))
    assert pid.integral_term == pytest.approx(before.i_term)
    out = pid.update(1.0, 0.5, 0.1)
    # only the new increment ki_new*e*dt is added; storing int(e) would double the term
    assert out == pytest.approx(before.output + 20.0 * 0.5 * 0.1)
    # (storing int(e) = 0.25 and multiplying by the new ki would jump by 10 * 0.25 = 2.5)
    assert out - before.output < 1.5


def test_bumpless_proportional_change():
    pid = PidController(wide(kp=1.0, ki=10.0))
    for _ in range(5):
        pid.update(1.0, 0.5, 0.1)
    before = pid.state
    pid.set_gains(wide(kp=3.0, ki=10.0), bumpless_proportional=True)
    out = pid.update(1.0, 0.5, 0.1)
    assert out == pytest.approx(before.output + 10.0 * 0.5 * 0.1)


def test_set_gains_rejects_invalid_and_keeps_old():
    pid = PidController(wide(kp=1.0))
    with pytest.raises(ValueError):
        pid.set_gains(wide(kp=-1.0))
    assert pid.gains.kp == 1.0


def test_reset_keep_integral():
    pid = PidController(wide(ki=1.0))
    for _ in range(3):
        pid.update(1.0, 0.0, 0.1)
    pid.reset(keep_integral=True)
    assert pid.integral_term == pytest.approx(0.3)
    pid.reset()
    assert pid.integral_term == 0.0
    assert pid.state.output == 0.0


def test_bumpless_start_from_known_output():
    pid = PidController(PidGains(kp=1000.0, ki=5000.0))
    pid.initialize_output(20000.0, setpoint=1.0, measurement=0.9)
    out = pid.update(1.0, 0.9, 1e-3)
    assert out == pytest.approx(20000.0 + 5000.0 * 0.1 * 1e-3)
    pid.set_integral_term(123.0)
    assert pid.integral_term == 123.0


# ------------------------------------------------------------------ validation
@pytest.mark.parametrize('kw', [
    {'kp': -1.0}, {'ki': -1e-9}, {'kd': -2.0}, {'kp': math.nan},
    {'output_min': 2.0, 'output_max': 1.0}, {'output_max': math.nan},
    {'derivative_filter_time_constant': -0.1}, {'tracking_time_constant': 0.0},
    {'i_min': 1.0, 'i_max': 0.0}, {'feedforward_gain': math.inf},
])
def test_gains_validate(kw):
    with pytest.raises(ValueError):
        PidGains(**kw).validate()
    with pytest.raises(ValueError):
        PidController(PidGains(**kw))


def test_bad_enum_string():
    with pytest.raises(ValueError):
        PidGains(anti_windup='sometimes')
    assert PidGains(anti_windup='back_calculation').anti_windup is AntiWindup.BACK_CALCULATION


@pytest.mark.parametrize('args', [
    (1.0, 0.0, 0.0), (1.0, 0.0, -0.1), (1.0, 0.0, math.nan), (math.nan, 0.0, 0.1),
    (1.0, math.inf, 0.1), (1.0, 0.0, 0.1, math.nan), (1.0, 0.0, 0.1, 0.0, math.inf),
    (1.0, 0.0, 0.1, 0.0, None, math.nan), ('x', 0.0, 0.1),
])
def test_update_rejects_bad_input_without_changing_state(args):
    pid = PidController(wide(kp=1.0, ki=1.0, kd=1.0))
    pid.update(0.5, 0.0, 0.1)
    before = (pid.state, pid.integral_term, pid.updates)
    with pytest.raises(ValueError):
        pid.update(*args)
    assert (pid.state, pid.integral_term, pid.updates) == before


def test_state_fields_for_publishing():
    pid = PidController(wide(kp=1.0))
    pid.update(1.0, 0.0, 0.1)
    vals = pid.state.as_list()
    assert len(vals) == len(PidState.FIELDS)
    assert PidState.FIELDS[:9] == ('error', 'error_rate', 'p_term', 'i_term', 'd_term', 'feedforward',
                                   'output_unclamped', 'output', 'saturated')
