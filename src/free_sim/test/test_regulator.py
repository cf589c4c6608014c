"""Unit tests of the Enfield TR regulator stand-in: free_sim.regulator."""
import math

import numpy as np
import pytest

from free_sim.regulator import PROFILES, PSI, RegulatorModel


def _run(reg, command, t_end, dt):
    out = []
    for _ in range(int(round(t_end / dt))):
        out.append(reg.step(command, dt))
    return np.array(out)


def test_ideal_profile_follows_command_instantly():
    reg = RegulatorModel.from_profile('ideal')
    assert reg.step(5 * PSI, 1e-3) == 5 * PSI
    assert reg.step(1234.5, 0.0) == 1234.5
    assert reg.step(-3 * PSI, 1e-3) == 0.0          # no vacuum
    assert reg.step(1e9, 1e-3) == reg.p_max_supply  # cannot exceed supply / full scale
    assert reg.pressure == reg.p_max_supply


def test_first_order_lag_reaches_63_percent_at_tau():
    tau, u = 0.03, 5 * PSI
    reg = RegulatorModel(time_constant=tau, ramp_rate=math.inf)
    p = _run(reg, u, tau, 1e-3)
    assert p[-1] == pytest.approx(u * (1 - math.exp(-1)), rel=1e-9)   # 63.2 %
    assert np.all(np.diff(p) > 0)
    p5 = _run(reg, u, 4 * tau, 1e-3)
    assert p5[-1] == pytest.approx(u * (1 - math.exp(-5)), rel=1e-9)


def test_discretisation_is_exact_independent_of_step_size():
    """Exact solution of dp/dt = clamp((u-p)/τ, ±rate): one big step == many small ones."""
    for kw in (dict(ramp_rate=math.inf), dict(ramp_rate=50 * PSI), dict(time_constant=0.0,
                                                                         ramp_rate=80 * PSI)):
        a = RegulatorModel(**{'time_constant': 0.02, **kw})
        b = RegulatorModel(**{'time_constant': 0.02, **kw})
        c = RegulatorModel(**{'time_constant': 0.02, **kw})
        pa = a.step(8 * PSI, 0.15)
        pb = _run(b, 8 * PSI, 0.15, 1e-3)[-1]
        for dt in (0.013, 0.0007, 0.04, 0.0963):
            pc = c.step(8 * PSI, dt)
        assert pb == pytest.approx(pa, rel=1e-12)
        assert pc == pytest.approx(pa, rel=1e-12)
    # a forward-Euler lag would not be: dt = τ would jump straight to the command
    reg = RegulatorModel(time_constant=0.02, ramp_rate=math.inf)
    assert reg.step(PSI, 0.02) == pytest.approx(PSI * (1 - math.exp(-1)), rel=1e-12)


def test_ramp_limit_then_lag():
    rate, tau, u = 100 * PSI, 0.03, 10 * PSI
    reg = RegulatorModel(time_constant=tau, ramp_rate=rate)
    dt = 1e-3
    p = _run(reg, u, 0.5, dt)
    t = dt * np.arange(1, len(p) + 1)
    t_lin = (u - rate * tau) / rate                 # 0.07 s: ramp until |e| = rate·τ
    ramp = t <= t_lin + 1e-12
    assert p[ramp] == pytest.approx(rate * t[ramp], rel=1e-12)
    slope = np.diff(np.concatenate(([0.0], p))) / dt
    assert slope.max() <= rate * (1 + 1e-12)
    after = t > t_lin
    expected = u - rate * tau * np.exp(-(t[after] - t_lin) / tau)
    assert p[after] == pytest.approx(expected, rel=1e-12)
    # and venting ramps down at the same limit, never below 0
    down = _run(reg, 0.0, 0.2, dt)
    assert down[0] == pytest.approx(p[-1] - rate * dt, rel=1e-9)
    assert down.min() >= 0.0


def test_negative_command_vents_to_zero_not_vacuum():
    reg = RegulatorModel.from_profile('enfield_tr')
    reg.reset(3 * PSI)
    assert reg.target(-5 * PSI) == 0.0
    p = _run(reg, -5 * PSI, 1.0, 1e-3)
    assert p.min() >= 0.0 and p[-1] < 1e-6


def test_quantum_rounds_command():
    reg = RegulatorModel(quantum=100.0, ideal=True)
    assert reg.step(1049.0, 0.001) == 1000.0
    assert reg.step(1051.0, 0.001) == 1100.0
    assert reg.command == 1100.0


def test_enfield_tr_defaults_are_documented_estimates():
    reg = RegulatorModel.from_profile('enfield_tr')
    assert 0.02 <= reg.time_constant <= 0.04
    assert 50 * PSI <= reg.ramp_rate <= 200 * PSI
    assert not reg.ideal and reg.p_max_supply == pytest.approx(1e6)
    default = RegulatorModel()
    assert (default.time_constant, default.ramp_rate) == (reg.time_constant, reg.ramp_rate)
    assert RegulatorModel.from_profile('enfield_tr', time_constant=0.05).time_constant == 0.05
    assert set(RegulatorModel.profiles()) == set(PROFILES) >= {'ideal', 'enfield_tr'}


def test_reset_and_errors():
    reg = RegulatorModel()
    reg.step(5 * PSI, 0.1)
    reg.reset()
    assert reg.pressure == 0.0
    reg.reset(2 * PSI)
    assert reg.pressure == 2 * PSI
    with pytest.raises(KeyError, match='enfield_tr'):
        RegulatorModel.from_profile('festo')
    for bad in (float('nan'), float('inf')):
        with pytest.raises(ValueError):
            reg.step(bad, 0.001)
    with pytest.raises(ValueError):
        reg.step(PSI, -0.001)
    assert reg.pressure == 2 * PSI
    for kw in (dict(time_constant=-0.01), dict(ramp_rate=0.0), dict(ramp_rate=float('nan')),
               dict(quantum=-1.0), dict(p_max_supply=0.0)):
        with pytest.raises(ValueError):
            RegulatorModel(**kw)
