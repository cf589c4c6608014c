"""free_sim.linear.reachable_rotation against the dynamic model (FreeModel, RK4): the range
the controller clamps set-points to is what the FREE can really hold."""

import pytest

from free_sim.model import PSI, FreeModel, ModelDomainError, load_parameter_set, reachable_rotation

P62 = load_parameter_set('thesis_sec6_2_40deg')


def _settle(p, pressure, seconds=3.0):
    m = FreeModel(p)
    for _ in range(int(seconds / 0.002)):
        m.step(pressure, 0.002)
    return m.state[1]


def test_below_the_fold_the_range_ends_where_the_free_settles_at_p_max():
    lo, hi = reachable_rotation(P62, 3.0 * PSI)
    assert lo == 0.0 and hi == pytest.approx(_settle(P62, 3.0 * PSI), rel=1e-4)


def test_a_right_handed_free_has_a_negative_range():
    p = load_parameter_set('thesis_sec3_2')   # Γ = +40°: turns negative with pressure
    lo, hi = reachable_rotation(p, 3.0 * PSI)
    assert hi == 0.0 and lo == pytest.approx(_settle(p, 3.0 * PSI), rel=1e-4) and lo < 0.0


def test_with_p_max_above_the_fold_the_range_stops_short_of_the_runaway():
    """A slow pressure ramp on the dynamic model: the rotation runs away out of the model's
    domain at some angle; the reachable end lies below it, and the FREE holds it."""
    lo, hi = reachable_rotation(P62, 10.0 * PSI)
    m = FreeModel(P62)
    phi_runaway, pressure = None, 0.0
    for k in range(1, 40000):
        pressure = k * 0.002 * 2_000.0           # 2 kPa/s: quasi-static (< 1 rad/s below the fold)
        phi_before = m.state[1]
        try:
            m.step(pressure, 0.002)
        except ModelDomainError:
            phi_runaway = phi_before
            break
        if m.state[3] > 5.0:                     # running away: no equilibrium any more
            phi_runaway = phi_before
            break
    assert phi_runaway is not None and pressure < 10.0 * PSI   # the fold lies below 10 psi
    assert lo == 0.0 and 0.5 * phi_runaway < hi < phi_runaway
    # at the range's end the FREE settles and stays in its domain
    m2 = FreeModel(P62)
    p_hold = None
    for k in range(1, 40000):   # the pressure that holds hi: ramp until the rotation reaches it
        m2.step(k * 0.002 * 2_000.0, 0.002)
        if m2.state[1] >= hi:
            p_hold = k * 0.002 * 2_000.0
            break
    assert p_hold is not None
    for _ in range(2500):        # held there for 5 s: it settles at hi, in its domain
        m2.step(p_hold, 0.002)
    assert m2.state[1] == pytest.approx(hi, rel=0.02)


def test_bad_p_max_is_refused():
    with pytest.raises(ValueError):
        reachable_rotation(P62, float('nan'))
    with pytest.raises(ValueError):
        reachable_rotation(P62, -1.0)
