"""Open-loop pressure programs (free_control.pressure_program): staircase semantics, queueing,
validation and clamping.  Plain Python, no ROS."""
import math

import pytest

from free_control.pressure_program import PSI, PressureScheduler, make_program

S = 1_000_000_000


def test_staircase_holds_each_level_from_its_time_on():
    sch = PressureScheduler(p_max=10 * PSI)
    sch.add(5 * S, [(0.0, 1 * PSI), (2.0, 2 * PSI), (4.0, 0.0)])
    assert sch.value(0) == 0.0                       # before the program: vented
    assert sch.value(5 * S - 1) == 0.0
    assert sch.value(5 * S) == 1 * PSI               # the level applies at exactly its time
    assert sch.value(7 * S - 1) == 1 * PSI           # held, not interpolated
    assert sch.value(7 * S) == 2 * PSI
    assert sch.value(9 * S) == 0.0
    assert sch.value(100 * S) == 0.0                 # the last level is held
    assert sch.finished(9 * S) and not sch.finished(9 * S - 1)


def test_newer_program_replaces_older_from_its_first_point():
    sch = PressureScheduler(p_max=10 * PSI)
    sch.add(0, [(0.0, 3 * PSI)])
    sch.add(10 * S, [(1.0, 5 * PSI)])               # starts at 10 s, first level at 11 s
    assert sch.value(10 * S + S // 2) == 3 * PSI     # before its first point: the previous one holds
    assert sch.value(11 * S) == 5 * PSI
    assert len(sch.programs) == 1                    # the superseded program is dropped


def test_out_of_range_levels_are_clamped_and_counted():
    prog = make_program(0, [(0.0, -1.0), (1.0, 20 * PSI), (2.0, 1000.0)], p_max=10 * PSI)
    assert prog.pressures == (0.0, 10 * PSI, 1000.0) and prog.clamped == 2


@pytest.mark.parametrize('points,match', [
    ([], 'at least one point'),
    ([(0.0, 1.0), (0.0, 2.0)], 'must increase'),
    ([(1.0, 1.0), (0.5, 2.0)], 'must increase'),
    ([(-1.0, 1.0)], '>= 0'),
    ([(math.nan, 1.0)], 'finite'),
    ([(0.0, math.inf)], 'finite'),
])
def test_bad_programs_are_rejected_and_leave_the_queue_unchanged(points, match):
    sch = PressureScheduler(p_max=10 * PSI)
    sch.add(0, [(0.0, 2 * PSI)])
    with pytest.raises(ValueError, match=match):
        sch.add(S, points)
    assert len(sch.programs) == 1 and sch.value(5 * S) == 2 * PSI
