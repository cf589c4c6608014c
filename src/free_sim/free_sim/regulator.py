"""Stand-in for the Enfield TR-025-g10-s electro-pneumatic regulator (thesis Sec. 5.1, 5.2).

Pure Python (no rclpy); pressures are gauge Pa.

The TR closes its own PID loop on an internal pressure sensor (thesis tuned P 80 %,
I#1 7 %, D 5 %, ramp up/down 10 %, Figs. 5.11-5.15).  Seen from the command input that
loop behaves like a fast first-order lag with a slew-rate limit:

    dp/dt = clamp((u - p) / τ, -ramp_rate, +ramp_rate),   u = clamp(command, 0, p_max_supply)

A regulator cannot make vacuum, so negative commands give 0; it cannot exceed its supply
/ full scale (10 bar ≈ 145 psi, Sec. 5.1).  ``quantum`` (Pa) optionally rounds the command
to the command resolution (e.g. a 14-bit DAQ AO over 10 bar ≈ 61 Pa -- unconfirmed).

``step`` integrates this ODE *exactly* over dt for a command held constant (zero-order
hold): rate-limited ramp while |u - p| > ramp_rate·τ, then the exponential lag
p = u + (p - u)·exp(-t/τ).  The result is independent of how dt is subdivided.

Profile 'enfield_tr' -- ESTIMATES, not measurements (no datasheet found, see
hardware-facts.md): τ = 30 ms (the step responses of Figs. 5.11-5.15 settle within
~0.1 s; ch. 6 notes the regulator's effect only "at the beginning of each step") and
ramp_rate = 100 psi/s (the thesis' "ramp 10 %" setting has no documented unit; 100 psi/s
moves the bench's 0-10 psi range in 0.1 s).  All are constructor arguments: identify them
on the rig (pressure_cmd vs pressure bag) and override.
"""
from __future__ import annotations

import math
from collections import deque
from typing import Dict

from free_common.units import PSI

PROFILES: Dict[str, dict] = {
    'ideal': dict(time_constant=0.0, ramp_rate=math.inf, quantum=0.0, p_max_supply=1e6, ideal=True),
    'enfield_tr': dict(time_constant=0.03, ramp_rate=100.0 * PSI, quantum=0.0, p_max_supply=1e6,
                       ideal=False),
}


class RegulatorModel:
    """First-order lag + rate limit pressure regulator, exact discretisation.

    time_constant  τ of the lag, s (0 -> pure rate limiter)
    ramp_rate      slew-rate limit, Pa/s (math.inf -> none)
    quantum        command resolution, Pa (0 -> none)
    p_max_supply   highest deliverable pressure, Pa (TR full scale 10 bar)
    ideal          True -> output follows the (clamped, quantised) command instantly
    dead_time      transport delay, s: a command acts ``dead_time`` after it was given
                   (exact for held commands: the delay line keeps each change's time)
    """

    def __init__(self, time_constant: float = 0.03, ramp_rate: float = 100.0 * PSI,
                 quantum: float = 0.0, p_max_supply: float = 1e6, ideal: bool = False,
                 dead_time: float = 0.0):
        self.time_constant = float(time_constant)
        self.dead_time = float(dead_time)
        if not (self.dead_time >= 0.0 and math.isfinite(self.dead_time)):
            raise ValueError(f'dead_time must be >= 0 s, got {dead_time!r}')
        self.ramp_rate = float(ramp_rate)
        self.quantum = float(quantum)
        self.p_max_supply = float(p_max_supply)
        self.ideal = bool(ideal)
        if not (self.time_constant >= 0.0 and math.isfinite(self.time_constant)):
            raise ValueError(f'time_constant must be >= 0 s, got {time_constant!r}')
        if not self.ramp_rate > 0.0:  # inf allowed, NaN rejected
            raise ValueError(f'ramp_rate must be > 0 Pa/s (inf for none), got {ramp_rate!r}')
        if not (self.quantum >= 0.0 and math.isfinite(self.quantum)):
            raise ValueError(f'quantum must be >= 0 Pa, got {quantum!r}')
        if not (self.p_max_supply > 0.0 and math.isfinite(self.p_max_supply)):
            raise ValueError(f'p_max_supply must be > 0 Pa, got {p_max_supply!r}')
        self.reset()

    @classmethod
    def from_profile(cls, name: str, **overrides) -> 'RegulatorModel':
        """'ideal' (instant) or 'enfield_tr' (estimated TR dynamics); keywords override."""
        if name not in PROFILES:
            raise KeyError(f'unknown regulator profile {name!r}; available: {", ".join(PROFILES)}')
        return cls(**{**PROFILES[name], **overrides})

    @staticmethod
    def profiles():
        return list(PROFILES)

    def reset(self, pressure: float = 0.0) -> None:
        """Set the output pressure (default vented, 0 Pa)."""
        p = float(pressure)
        if not math.isfinite(p):
            raise ValueError(f'pressure must be finite, got {pressure!r}')
        self._p = min(max(p, 0.0), self.p_max_supply)
        self._u = self._p
        self._t = 0.0
        self._queue = deque()     # (time it acts, set-point): the dead time's delay line
        self._acting = self._p

    @property
    def pressure(self) -> float:
        """Output (and sensed) pressure, Pa gauge."""
        return self._p

    @property
    def command(self) -> float:
        """Last effective set-point (clamped to [0, p_max_supply] and quantised), Pa."""
        return self._u

    def target(self, command_pa: float) -> float:
        """The set-point the regulator actually tracks for ``command_pa``."""
        u = float(command_pa)
        if not math.isfinite(u):
            raise ValueError(f'pressure command must be finite (Pa), got {command_pa!r}')
        if self.quantum > 0.0:
            u = round(u / self.quantum) * self.quantum
        return min(max(u, 0.0), self.p_max_supply)

    def step(self, command_pa: float, dt: float) -> float:
        """Hold ``command_pa`` for ``dt`` seconds; return the output pressure at the end."""
        dt = float(dt)
        if not (dt >= 0.0 and math.isfinite(dt)):
            raise ValueError(f'dt must be a non-negative finite time (s), got {dt!r}')
        u = self._u = self.target(command_pa)
        if self.dead_time <= 0.0:
            return self._advance(u, dt)
        t_end = self._t + dt
        if not self._queue or self._queue[-1][1] != u:
            self._queue.append((self._t + self.dead_time, u))
        while self._queue and self._queue[0][0] <= t_end:
            t_act, u_next = self._queue.popleft()
            if t_act > self._t:
                self._advance(self._acting, t_act - self._t)
                self._t = t_act
            self._acting = u_next
        self._advance(self._acting, t_end - self._t)
        self._t = t_end
        return self._p

    def _advance(self, u: float, dt: float) -> float:
        """Track set-point ``u`` for ``dt`` s (lag + rate limit, exact)."""
        if self.ideal:
            self._p = u
            return u
        p = self._p
        e = u - p
        tau, rate = self.time_constant, self.ramp_rate
        # rate-limited phase: while |e|/τ > rate the slope is ±rate
        e_lin = rate * tau if tau > 0.0 else 0.0   # |error| below which the lag is within the limit
        if abs(e) > e_lin:
            t_ramp = (abs(e) - e_lin) / rate
            if t_ramp >= dt:
                self._p = p + math.copysign(rate * dt, e)
                return self._p
            dt -= t_ramp
            e = math.copysign(e_lin, e)
        # exponential phase (exact): e(t) = e0·exp(-t/τ)
        if tau > 0.0:
            e *= math.exp(-dt / tau)
        else:
            e = 0.0
        self._p = u - e
        return self._p

    def __repr__(self) -> str:
        return (f'RegulatorModel(time_constant={self.time_constant}, ramp_rate={self.ramp_rate}, '
                f'quantum={self.quantum}, p_max_supply={self.p_max_supply}, ideal={self.ideal}, '
                f'dead_time={self.dead_time})')
