"""Parameter files (free_params.yaml schema) and the regulator's dead time (no ROS)."""
import math

import pytest

from free_sim.params import available_parameter_sets, default_params_path, load_parameter_set
from free_sim.params_file import check_file, regulator_settings, resolve_params_spec
from free_sim.regulator import RegulatorModel


def test_every_shipped_set_passes_the_check():
    path = default_params_path()
    for name in available_parameter_sets():
        got_name, values = check_file(path, name)
        assert got_name == name
        fp = load_parameter_set(name)
        assert values['winding_angle'] == pytest.approx(fp.winding_angle)


def test_set_pick_and_regulator_keys(tmp_path):
    f = tmp_path / 'two.yaml'
    base = ('    winding_angle_deg: 30.0\n    length: 0.11\n    radius: 0.007\n    k_e: 1.0e+4\n'
            '    k_t: 0.1\n    c_e: 1.0\n    c_t: 1.0e-4\n')
    f.write_text('parameter_sets:\n  a:\n' + base + '    regulator_time_constant: 0.05\n'
                 '    regulator_dead_time: 0.012\n    rotation_with_pressure: negative\n  b:\n' + base)
    assert resolve_params_spec(f'{f}:a') == (str(f), 'a')
    with pytest.raises(ValueError, match=r'2 sets: pick one'):
        resolve_params_spec(str(f))
    assert regulator_settings('a', str(f)) == {'time_constant': 0.05, 'dead_time': 0.012}
    assert regulator_settings('b', str(f)) == {}
    assert load_parameter_set('a', str(f)).winding_angle == pytest.approx(math.radians(30.0))
    f.write_text(f.read_text().replace('1.0e+4', '1.0e4', 1))   # YAML 1.1: text, not a number
    with pytest.raises(ValueError, match=r'two.yaml:6: parameter_sets.a.k_e: .*exponent with its sign'):
        resolve_params_spec(f'{f}:a')


def test_dead_time_delays_the_lag_exactly():
    """Closed form: a step u at t = 0 through dead time d and lag τ (no rate limit):
    p(t) = 0 for t < d, u·(1 − exp(−(t − d)/τ)) after."""
    tau, d, u, dt = 0.03, 0.0125, 5.0e4, 0.002
    reg = RegulatorModel(time_constant=tau, ramp_rate=math.inf, dead_time=d)
    for k in range(1, 60):
        p = reg.step(u, dt)
        t = k * dt
        want = 0.0 if t <= d else u * (1 - math.exp(-(t - d) / tau))
        assert p == pytest.approx(want, rel=1e-9, abs=1e-6), t
    # the same run cut into other step lengths: the delay line is exact, not per sample
    reg2 = RegulatorModel(time_constant=tau, ramp_rate=math.inf, dead_time=d)
    for _ in range(59 * 4):
        p2 = reg2.step(u, dt / 4)
    assert p2 == pytest.approx(p, rel=1e-9)
    with pytest.raises(ValueError, match='dead_time'):
        RegulatorModel(dead_time=-0.1)
