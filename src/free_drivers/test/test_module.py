"""Four-FREE module: the 15 motions of thesis Sec. 4.8, ramps, orientation (no ROS)."""
import math

import pytest

from free_common.imu_types import quat_from_euler_zyx
from free_common.units import PSI
from free_drivers.module.motions import ModuleCommander, case_of, module_orientation, motions


def test_fifteen_distinct_motions_by_case():
    m = motions()
    assert len(m) == 15 and len(set(m.values())) == 15
    by_case = {}
    for name, frees in m.items():
        by_case.setdefault(case_of(name), []).append(frees)
    assert {c: len(v) for c, v in by_case.items()} == {1: 1, 2: 2, 3: 4, 4: 4, 5: 4}
    assert by_case[1] == [{1, 2, 3, 4}]
    assert set(map(frozenset, by_case[2])) == {frozenset({1, 3}), frozenset({2, 4})}
    assert all(len(s) == 1 for s in by_case[3]) and all(len(s) == 3 for s in by_case[5])
    assert set(map(frozenset, by_case[4])) == {frozenset(p) for p in ((1, 2), (2, 3), (3, 4), (1, 4))}
    assert 'case4_14' in m and 'case2_13' in m and 'case5_124' in m


def test_order_changes_which_pairs_are_diagonal():
    m = motions(order=(1, 3, 2, 4))
    assert m['case2_12'] == {1, 2} and 'case2_13' not in m
    with pytest.raises(ValueError):
        motions(order=(1, 2, 3, 3))


def test_set_motion_targets_and_errors():
    c = ModuleCommander(free_channels=[3, 2, 1, 0])
    t = c.set_motion('case2_13', 5 * PSI, rest_pressure=1 * PSI)
    assert t == {1: 5 * PSI, 2: 1 * PSI, 3: 5 * PSI, 4: 1 * PSI}
    assert c.step(0.1) == {3: 5 * PSI, 2: 1 * PSI, 1: 5 * PSI, 0: 1 * PSI}    # FREE k -> channel
    with pytest.raises(ValueError, match='unknown motion'):
        c.set_motion('case9_1', 1.0)
    with pytest.raises(ValueError):
        c.set_motion('case3_1', math.nan)
    assert c.rejected == 2
    c.set_motion('case1_1234', 50 * PSI)
    assert c.targets[1] == pytest.approx(10 * PSI) and c.clamped == 4


def test_ramp_and_immediate_vent():
    c = ModuleCommander(ramp_rate=1 * PSI)
    c.set_motion('case3_2', 2 * PSI)
    assert c.step(0.5)[1] == pytest.approx(0.5 * PSI)
    assert c.step(1.0)[1] == pytest.approx(1.5 * PSI) and not c.settled
    assert c.step(5.0)[1] == pytest.approx(2.0 * PSI) and c.settled
    c.set_pressures([0, 0, 0, 1 * PSI])
    assert c.step(0.5) == {0: 0.0, 1: pytest.approx(1.5 * PSI), 2: 0.0, 3: pytest.approx(0.5 * PSI)}
    c.vent()
    assert set(c.step(0.0).values()) == {0.0}
    with pytest.raises(ValueError):
        c.set_pressures([1, 2, 3])


def test_orientation_from_quaternion_not_firmware_euler():
    q = quat_from_euler_zyx(0.3, -0.2, 0.1)
    assert module_orientation(q) == pytest.approx((0.1, -0.2, 0.3))
    assert module_orientation(q, q) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)
