"""Pa ↔ V scaling and the command limiter (clamps in Pa and V, NaN/Inf/negative)."""
import math

import pytest

from free_common.units import PSI
from free_drivers.regulator.scaling import DEFAULT_P_MAX, DEFAULT_V_MAX, CommandLimiter, PressureScaling


def test_thesis_defaults():
    s = PressureScaling()
    assert s.full_scale_pa == pytest.approx(145 * PSI) and s.volts_full_scale == 10.0
    assert s.pa_to_volts(145 * PSI) == pytest.approx(10.0)
    assert s.pa_to_volts(10 * PSI) == pytest.approx(0.6897, abs=1e-4)
    assert s.volts_to_pa(s.pa_to_volts(12345.0)) == pytest.approx(12345.0)
    assert DEFAULT_P_MAX == pytest.approx(68947.57, abs=0.01)


def test_pa_clamp_and_counters():
    lim = CommandLimiter(PressureScaling())
    r = lim.limit(20 * PSI)
    assert r.accepted and r.pa == pytest.approx(DEFAULT_P_MAX) and r.reasons == ('p_max',)
    assert r.volts == pytest.approx(PressureScaling().pa_to_volts(DEFAULT_P_MAX))
    assert lim.counters.pa_clamps == 1 and lim.counters.volt_clamps == 0
    ok = lim.limit(5 * PSI)
    assert ok.reasons == () and ok.pa == pytest.approx(5 * PSI)


def test_volt_clamp_catches_an_off_by_scale_configuration():
    # full scale mis-set 10x too small: 10 psi would be 6.9 V = 100 psi on the real regulator
    wrong = PressureScaling(full_scale_pa=14.5 * PSI)
    lim = CommandLimiter(wrong, p_max=10 * PSI, v_max=DEFAULT_V_MAX)
    r = lim.limit(10 * PSI)
    assert r.volts == pytest.approx(0.70) and 'v_max' in r.reasons
    assert r.pa == pytest.approx(wrong.volts_to_pa(0.70))
    assert lim.counters.volt_clamps == 1
    assert lim.effective_p_max == pytest.approx(wrong.volts_to_pa(0.70))


@pytest.mark.parametrize('bad', [math.nan, math.inf, -math.inf, 'abc', None])
def test_non_finite_commands_rejected_and_counted(bad):
    lim = CommandLimiter(PressureScaling())
    r = lim.limit(bad)
    assert not r.accepted and lim.counters.nan_rejects == 1


def test_negative_clamped_to_zero():
    lim = CommandLimiter(PressureScaling())
    r = lim.limit(-500.0)
    assert r.accepted and r.pa == 0.0 and r.volts == 0.0 and lim.counters.negative_clamps == 1


@pytest.mark.parametrize('kw', [dict(p_max=-1.0), dict(p_max=math.nan), dict(p_max=200 * PSI),
                                dict(v_max=10.5), dict(v_max=-0.1), dict(v_max=math.inf)])
def test_limiter_refuses_bad_limits(kw):
    with pytest.raises(ValueError):
        CommandLimiter(PressureScaling(), **kw)


@pytest.mark.parametrize('kw', [dict(full_scale_pa=0.0), dict(volts_full_scale=-1.0),
                                dict(full_scale_pa=math.nan)])
def test_scaling_refuses_bad_values(kw):
    with pytest.raises(ValueError):
        PressureScaling(**kw)
