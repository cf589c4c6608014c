"""Operator commands over a network link: their deadline, and the link-loss policy (no rclpy).

On a split bench (docs/deployment.md) the closed loop runs on the rig host; the operator
host sends set-points, trajectories and a heartbeat.  Two rules guard that link:

* :class:`CommandDeadline` — a command carries its publication time (the DDS source
  timestamp, the sender's wall clock); one that is older than ``max_age`` when the
  controller takes it (the receive time on the rig's wall clock) is *late*: refused and
  counted.  The two clocks differ by up to ``clock_tolerance`` (chrony/NTP on a LAN keeps
  them well under a millisecond); a command more than that *in the future* says the clocks
  are not synchronised and is refused too, so an operator host whose clock runs ahead
  cannot keep stale commands looking fresh.
* :class:`LinkGuard` — the operator's heartbeat (``/operator/heartbeat``, published by the
  console) silent for ``timeout`` s once it has been heard → the policy, once per loss:
  ``hold`` (keep the last set-point; log), ``safe`` (go to ``safe_rotation``; log) or
  ``vent`` (0 Pa, FAULT until ``~/enable``, like VENT ALL).  It is checked every control
  period, so it acts within ``timeout`` + one period of the last heartbeat.  A rig
  that never heard an operator does not trip (nothing to lose).
"""
from __future__ import annotations

POLICIES = ('hold', 'safe', 'vent')


class CommandDeadline:
    """Late-command check; ``max_age`` 0 turns it off."""

    def __init__(self, max_age: float, clock_tolerance: float = 0.05):
        if max_age < 0 or clock_tolerance < 0:
            raise ValueError('command_max_age and clock_tolerance must be >= 0 s')
        self.max_age = float(max_age)
        self.tolerance = float(clock_tolerance)
        self.late = 0
        self.future = 0

    def check(self, source_ns: int | None, receive_ns: int) -> str:
        """'' if the command may be taken, else why it is refused (and counted)."""
        if self.max_age <= 0.0 or not source_ns:
            return ''   # off, or a transport without source timestamps (in-process)
        age = (receive_ns - int(source_ns)) * 1e-9
        if age > self.max_age + self.tolerance:
            self.late += 1
            return (f'late: published {age:.3f} s ago, deadline {self.max_age:g} s '
                    f'(+{self.tolerance:g} s clock tolerance)')
        if age < -self.tolerance:
            self.future += 1
            return (f'stamped {-age:.3f} s in the future: the hosts\' clocks differ by more than '
                    f'{self.tolerance:g} s (synchronise them: chrony/NTP)')
        return ''


class LinkGuard:
    """Operator heartbeat watch; ``timeout`` 0 turns it off."""

    def __init__(self, timeout: float, policy: str = 'vent'):
        if policy not in POLICIES:
            raise ValueError(f'link_loss_policy must be one of {", ".join(POLICIES)}, got {policy!r}')
        if timeout < 0:
            raise ValueError('operator_timeout must be >= 0 s')
        self.timeout = float(timeout)
        self.policy = policy
        self.last: float | None = None   # monotonic time of the last heartbeat
        self.lost = False
        self.losses = 0
        self.heartbeats = 0
        self.lost_at: float | None = None

    def heartbeat(self, now: float) -> None:
        self.last = now
        self.heartbeats += 1

    def check(self, now: float) -> str | None:
        """'lost' once when the heartbeat stopped for ``timeout``, 'restored' once when it is
        back, else None."""
        if self.timeout <= 0.0 or self.last is None:
            return None
        silent = now - self.last
        if not self.lost and silent > self.timeout:
            self.lost, self.lost_at = True, now
            self.losses += 1
            return 'lost'
        if self.lost and silent <= self.timeout:
            self.lost = False
            return 'restored'
        return None
