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
            self.last_cmd_t = now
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
