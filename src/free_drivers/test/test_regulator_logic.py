"""Regulator channel logic: watchdog, NaN handling, smoother (no ROS, explicit times)."""
import math

import pytest

from free_common.units import PSI
from free_drivers.regulator.logic import RegulatorBank
from free_drivers.regulator.scaling import PressureScaling
from free_drivers.regulator.smoothing import MovingAverage


def bank(**kw):
    args = dict(channels=[0, 2], scaling=PressureScaling(), p_max=10 * PSI, v_max=0.7,
                command_timeout=0.25)
    args.update(kw)
    return RegulatorBank(**args)


def test_zero_before_first_command_then_command_volts():
    b = bank()
    assert b.output(0.0) == ([0.0, 0.0], [])
    b.command(2, 5 * PSI, 1.0)
    volts, ev = b.output(1.1)
    assert volts[0] == 0.0 and volts[1] == pytest.approx(PressureScaling().pa_to_volts(5 * PSI))
    assert ev == []


def test_watchdog_trips_once_per_silence_and_resumes():
    b = bank()
    b.command(0, 5 * PSI, 0.0)
    assert b.output(0.2)[0][0] > 0
    volts, ev = b.output(0.26)
    assert volts[0] == 0.0 and ev == [(0, 'trip')]
    assert b.output(0.5) == ([0.0, 0.0], [])
    assert b[0].watchdog_trips == 1
    b.command(0, 4 * PSI, 1.0)
    volts, ev = b.output(1.01)
    assert volts[0] > 0 and ev == [(0, 'resume')]
    assert b.output(2.0)[1] == [(0, 'trip')] and b[0].watchdog_trips == 2


def test_nan_commands_do_not_feed_the_watchdog():
    b = bank()
    b.command(0, 5 * PSI, 0.0)
    for k in range(1, 10):
        assert not b.command(0, math.nan, 0.05 * k).accepted
    assert b.output(0.3)[0][0] == 0.0 and b[0].watchdog_trips == 1
    assert b[0].limiter.counters.nan_rejects == 9


def test_reset_forgets_the_command():
    b = bank()
    b.command(0, 5 * PSI, 0.0)
    b.reset()
    assert b.output(0.01) == ([0.0, 0.0], [])


def test_feedback_scaling_and_smoother():
    b = bank(smoother_half_width=2, feedback_scaling=PressureScaling(100000.0, 10.0))
    pa = [b.feedback([1.0, math.nan])[0] for _ in range(5)]
    assert pa[-1] == pytest.approx(10000.0)
    out = [b.feedback([0.0, 0.0])[0] for _ in range(5)]
    assert out[0] == pytest.approx(8000.0) and out[-1] == pytest.approx(0.0)
    assert math.isnan(b.feedback([0.0, math.nan])[1])


def test_moving_average_is_the_labview_window():
    m = MovingAverage(12)
    assert m.window == 25
    vals = [m.update(1.0) for _ in range(25)]
    assert vals[-1] == 1.0
    assert [m.update(0.0) for _ in range(25)][0] == pytest.approx(24 / 25)
    assert MovingAverage(0).update(3.5) == 3.5
    with pytest.raises(ValueError):
        MovingAverage(-1)


@pytest.mark.parametrize('kw', [dict(channels=[]), dict(channels=[1, 1]), dict(command_timeout=0.0)])
def test_bank_validation(kw):
    with pytest.raises(ValueError):
        bank(**kw)


def test_a_backlog_of_old_commands_does_not_keep_the_watchdog_fed():
    """Commands are timed by when they were published: a queue of them drained late (their
    commander dead, the driver's executor behind) trips the watchdog command_timeout after the
    newest was published, and an older one never moves the watchdog back."""
    b = bank()
    b.command(0, 5 * PSI, 1.0)                   # the last command the commander published
    for k in range(50):                          # its backlog, taken 1.0-1.5 s later: older stamps
        b.command(0, 5 * PSI, 0.5 + 0.01 * k)
        assert b[0].last_cmd_t == 1.0
    volts, ev = b.output(1.26)
    assert volts[0] == 0.0 and ev == [(0, 'trip')]
