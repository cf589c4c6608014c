"""Operator commands over a link: the deadline and the link-loss guard (free_control.link)."""
import pytest

from free_control.link import CommandDeadline, LinkGuard

S = 1_000_000_000


def test_deadline_refuses_late_and_future_commands_and_counts_them():
    d = CommandDeadline(max_age=0.5, clock_tolerance=0.05)
    now = 100 * S
    assert d.check(now - int(0.54 * S), now) == ''            # within deadline + tolerance
    assert 'late' in d.check(now - int(0.56 * S), now)
    assert d.check(now + int(0.04 * S), now) == ''            # sender's clock slightly ahead
    assert 'future' in d.check(now + int(0.06 * S), now)
    assert (d.late, d.future) == (1, 1)
    assert d.check(None, now) == ''                           # no source timestamp: nothing to check
    assert CommandDeadline(0.0).check(1, now) == ''           # off


def test_guard_trips_once_after_the_timeout_and_only_once_heard():
    g = LinkGuard(timeout=1.0, policy='safe')
    assert g.check(50.0) is None                               # never heard: nothing to lose
    g.heartbeat(10.0)
    assert g.check(10.9) is None and g.check(11.0) is None
    assert g.check(11.01) == 'lost' and g.check(12.0) is None and g.losses == 1
    g.heartbeat(12.5)
    assert g.check(12.5) == 'restored' and not g.lost
    assert g.check(13.6) == 'lost' and g.losses == 2


def test_guard_refuses_unknown_policy():
    with pytest.raises(ValueError, match='hold, safe, vent'):
        LinkGuard(1.0, 'panic')
