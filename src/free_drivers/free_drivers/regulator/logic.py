"""Per-channel logic of the regulator driver: limiter, command watchdog, feedback smoother.

The node is a thin adapter: it feeds commands (:meth:`RegulatorBank.command`), calls
:meth:`RegulatorBank.output` once per cycle to get the volts to write, and turns
feedback volts into Pa with :meth:`RegulatorBank.feedback`.  Times are monotonic
seconds supplied by the caller (the watchdog must not follow sim time).  No rclpy.

Watchdog (DESIGN.md safety invariants): a channel that has not received an *accepted*
command for ``command_timeout`` seconds outputs 0 V (vent) and counts one trip per
silence; the next accepted command resumes it.  Before the first command a channel
outputs 0 V (not a trip).
"""
from __future__ import annotations

import math
from typing import Optional

from free_drivers.regulator.scaling import CommandLimiter, Limited, PressureScaling
from free_drivers.regulator.smoothing import MovingAverage


class RegulatorChannel:
    def __init__(self, index: int, limiter: CommandLimiter, command_timeout: float,
                 feedback_scaling: Optional[PressureScaling] = None, smoother_half_width: int = 0):
        if not command_timeout > 0:
            raise ValueError('command_timeout must be > 0 s (the watchdog cannot be disabled)')
        self.index = index
        self.limiter = limiter
        self.timeout = float(command_timeout)
        self.fb_scaling = feedback_scaling or limiter.scaling
        self.smoother = MovingAverage(smoother_half_width)
        self.watchdog_trips = 0
        self.commands = 0
        self.reset()

    def reset(self) -> None:
        """Forget the command (deactivate / cleanup): output 0 V until a new command."""
        self.cmd_pa = 0.0
        self.cmd_volts = 0.0
        self.last_cmd_t: Optional[float] = None
        self.tripped = False
        self.smoother.reset()
        self.feedback_pa = math.nan
        self.raw_feedback_pa = math.nan

    def command(self, pa, now: float) -> Limited:
        lim = self.limiter.limit(pa)
        if lim.accepted:
            self.commands += 1
            self.cmd_pa, self.cmd_volts = lim.pa, lim.volts
            # ``now``: when the command was published; an older one never moves the watchdog back
            self.last_cmd_t = now if self.last_cmd_t is None else max(self.last_cmd_t, now)
        return lim

    def output(self, now: float):
        """Volts to write now and an event string ('trip', 'resume') or None."""
        if self.last_cmd_t is None:
            return 0.0, None
        if now - self.last_cmd_t > self.timeout:
            if not self.tripped:
                self.tripped = True
                self.watchdog_trips += 1
                return 0.0, 'trip'
            return 0.0, None
        if self.tripped:
            self.tripped = False
            return self.cmd_volts, 'resume'
        return self.cmd_volts, None

    def feedback(self, volts: float) -> float:
        if not math.isfinite(volts):
            self.raw_feedback_pa = math.nan
            return math.nan
        self.raw_feedback_pa = self.fb_scaling.volts_to_pa(volts)
        self.feedback_pa = self.smoother.update(self.raw_feedback_pa)
        return self.feedback_pa


class RegulatorBank:
    """The channels of one driver, indexed by their bench channel number (0–3)."""

    def __init__(self, channels, scaling: PressureScaling, p_max: float, v_max: float,
                 command_timeout: float, feedback_scaling: Optional[PressureScaling] = None,
                 smoother_half_width: int = 0):
        channels = [int(c) for c in channels]
        if not channels or len(set(channels)) != len(channels):
            raise ValueError(f'channels must be a non-empty list of distinct numbers, got {channels}')
        self.channels = channels
        self.by_number = {}
        for _slot, ch in enumerate(channels):
            self.by_number[ch] = RegulatorChannel(
                ch, CommandLimiter(scaling, p_max, v_max), command_timeout, feedback_scaling,
                smoother_half_width)
        self.scaling = scaling

    def __getitem__(self, ch: int) -> RegulatorChannel:
        return self.by_number[ch]

    def command(self, ch: int, pa, now: float) -> Limited:
        return self.by_number[ch].command(pa, now)

    def output(self, now: float):
        """[volts per channel in ``channels`` order], [(channel, event), ...]."""
        volts, events = [], []
        for ch in self.channels:
            v, ev = self.by_number[ch].output(now)
            volts.append(v)
            if ev:
                events.append((ch, ev))
        return volts, events

    def feedback(self, volts_list) -> list:
        return [self.by_number[ch].feedback(v) for ch, v in zip(self.channels, volts_list)]

    def reset(self) -> None:
        for c in self.by_number.values():
            c.reset()


# ---------------------------------------------------------------------- command ownership
# Bench nodes whose pressure_cmd publisher on the graph does not lock the command source out
# (graph rule, see CommandOwner): the player (``./free play``, free_recording), whose own guard
# holds command topics back while a driver is on the graph (``--allow-commands`` is the
# operator's explicit override), and the console, which publishes only 0 Pa (vent all).
GUARDED_PUBLISHERS = ('/free_player', '/console')


def fq_name(name: str, namespace: str) -> str:
    return f'{namespace.rstrip("/")}/{name}'


class CommandOwner:
    """Which ``pressure_cmd`` messages of one channel the driver follows: those of ONE
    publisher node, ``source`` (fully qualified, e.g. ``/free0/controller``; '' = any
    publisher, the behaviour of a driver run on its own).

    Two ways to tell, the node uses the better one it has:

    * per message (:meth:`accept` with ``gid``): the message's publisher GID (rmw message info; rclpy
      versions whose MessageInfo carries ``publisher_gid``) against the endpoint GIDs of the
      source's publishers on the graph;
    * per graph (:meth:`accept` without; rclpy 7.1.6's MessageInfo has only timestamps and sequence
      numbers): a message cannot be attributed, so commands are followed only while every
      publisher of the topic on the graph is the source (or a guarded one,
      :data:`GUARDED_PUBLISHERS`) and the subscription has not matched more writers than the
      graph shows (a writer matched but not yet in the graph cache is unidentified).  While
      a foreign publisher is there, every command is refused: the channel holds the last
      accepted command and its watchdog vents — the safe state when the driver cannot tell
      who commands it.

    A vent (a command of 0 Pa or less) is followed from any publisher: it asks for the safe
    state (the console's vent-all publishes 0 Pa on every channel).

    Refusals are counted per reason (:attr:`refused`); :meth:`update` returns the foreign
    publishers that appeared (to log once) and :attr:`foreign` lists those present now.
    """

    def __init__(self, source: str):
        self.source = str(source or '')
        self.source_gids: frozenset = frozenset()
        self.foreign: list = []          # fully qualified names of foreign publishers now
        self.graph_publishers = 0        # publishers of the topic on the graph
        self.identified = False          # the graph shows every matched writer
        self.refused = {'foreign_publisher': 0, 'unidentified_publisher': 0, 'not_the_source': 0}
        self.accepted = 0

    def update(self, publishers, matched: int) -> list:
        """``publishers``: [(fully qualified node name, endpoint gid bytes)] of the topic on the
        graph; ``matched``: the subscription's matched publisher count.  Returns the foreign
        publishers not seen at the previous update."""
        pubs = [(str(n), bytes(g)) for n, g in publishers]
        before = set(self.foreign)
        if self.source:
            self.source_gids = frozenset(g for n, g in pubs if n == self.source)
            self.foreign = sorted({n for n, _ in pubs if n != self.source and n not in GUARDED_PUBLISHERS})
        else:
            self.source_gids, self.foreign = frozenset(g for _, g in pubs), []
        self.graph_publishers = len(pubs)
        self.identified = int(matched) <= len(pubs)
        return [n for n in self.foreign if n not in before]

    def stale(self, matched: int) -> bool:
        """The subscription matched more writers than the last graph look-up showed: look again."""
        return int(matched) > self.graph_publishers

    def accept(self, pressure, gid: Optional[bytes] = None) -> bool:
        """May this command (Pa; ``gid``: its publisher's GID if known) be followed? Counted."""
        try:
            vent = float(pressure) <= 0.0        # NaN: not a vent (the limiter rejects it)
        except (TypeError, ValueError):
            vent = False
        if not self.source or vent:
            self.accepted += 1
            return True
        if gid is not None:
            return self._from_gid(bytes(gid))
        return self._allowed()

    def _from_gid(self, gid: bytes) -> bool:
        """Per message: is the publisher with this GID the source?"""
        if gid in self.source_gids:
            self.accepted += 1
            return True
        self.refused['not_the_source'] += 1
        return False

    def _allowed(self) -> bool:
        """Per graph: may a command that cannot be attributed be followed now?"""
        if self.foreign:
            self.refused['foreign_publisher'] += 1
            return False
        if not self.identified:
            self.refused['unidentified_publisher'] += 1
            return False
        self.accepted += 1
        return True

    @property
    def refused_total(self) -> int:
        return sum(self.refused.values())
