"""Four-FREE module: the thesis's pressurization cases (Sec. 4.8) and ramped commands.

Cases (thesis Fig. 4.26): 1 all four FREEs, 2 a diagonal pair, 3 one FREE, 4 an
adjacent pair, 5 three FREEs — "cases 1 through 5 actually yield 15 unique motions"
(1 + 2 + 4 + 4 + 4).  Each motion is named by its case and the pressurised FREEs, e.g.
``case1_1234``, ``case2_13``, ``case3_2``, ``case4_34``, ``case4_14``, ``case5_124``; ``vent``
releases all four.

FREE numbering: the figure is not in the text; FREEs 1–4 are assumed to sit in this
cyclic order around the square (``order``), so 1–3 and 2–4 are the diagonals —
unconfirmed, configurable.  FREE k drives bench channel ``free_channels[k-1]``.

:class:`ModuleCommander` holds per-FREE targets and moves the commanded pressures toward
them at ``ramp_rate`` Pa/s (0 = step), clamped to [0, p_max] (the regulator driver clamps
again; this is defence in depth).  No rclpy.
"""
from __future__ import annotations

import math
from collections import OrderedDict
from typing import Dict, Iterable, Optional

from free_common.imu_types import Quat, euler_zyx_from_quat, quat_multiply
from free_common.units import PSI

VENT = 'vent'


def _name(case: int, frees: Iterable[int]) -> str:
    return f'case{case}_' + ''.join(str(f) for f in sorted(frees))


def motions(order=(1, 2, 3, 4)) -> 'OrderedDict[str, frozenset]':
    """The 15 distinct motions: name → set of pressurised FREE numbers (1–4)."""
    order = tuple(int(f) for f in order)
    if sorted(order) != [1, 2, 3, 4]:
        raise ValueError(f'order must be a permutation of 1, 2, 3, 4, got {order}')
    out: OrderedDict = OrderedDict()
    allf = frozenset(order)
    out[_name(1, allf)] = allf
    for pair in ((order[0], order[2]), (order[1], order[3])):
        out[_name(2, pair)] = frozenset(pair)
    for f in sorted(order):
        out[_name(3, (f,))] = frozenset((f,))
    for i in range(4):
        pair = (order[i], order[(i + 1) % 4])
        out[_name(4, pair)] = frozenset(pair)
    for f in sorted(order):
        rest = allf - {f}
        out[_name(5, rest)] = frozenset(rest)
    assert len(out) == 15
    return out


def case_of(name: str) -> int:
    if not name.startswith('case') or '_' not in name:
        raise ValueError(f'not a motion name: {name!r}')
    return int(name[4:name.index('_')])


class UnknownMotion(ValueError):
    """A motion name that is neither one of the module's motions nor ``vent``."""


class ModuleCommander:
    def __init__(self, free_channels=(0, 1, 2, 3), order=(1, 2, 3, 4), p_max: float = 10.0 * PSI,
                 ramp_rate: float = 0.0):
        free_channels = [int(c) for c in free_channels]
        if len(free_channels) != 4 or len(set(free_channels)) != 4:
            raise ValueError(f'free_channels must list 4 distinct channels, got {free_channels}')
        if not (math.isfinite(p_max) and p_max >= 0):
            raise ValueError(f'p_max must be finite and ≥ 0, got {p_max}')
        if not ramp_rate >= 0:
            raise ValueError('ramp_rate must be ≥ 0 Pa/s (0: step)')
        self.free_channels = free_channels
        self.motions = motions(order)
        self.p_max = float(p_max)
        self.ramp_rate = float(ramp_rate)
        self.targets: Dict[int, float] = {f: 0.0 for f in range(1, 5)}
        self.current: Dict[int, float] = {f: 0.0 for f in range(1, 5)}
        self.motion: str = VENT
        self.rejected = 0
        self.clamped = 0

    def _clamp(self, p: float) -> float:
        q = min(max(p, 0.0), self.p_max)
        if q != p:
            self.clamped += 1
        return q

    def set_motion(self, name: str, pressure: float, rest_pressure: float = 0.0) -> Dict[int, float]:
        """Pressurise the motion's FREEs to ``pressure`` and the others to ``rest_pressure``."""
        key = name.strip().lower()
        if key == VENT:
            return self.vent()
        if key not in self.motions:
            self.rejected += 1
            raise UnknownMotion(f'unknown motion {name!r}; known: {", ".join(self.motions)}, vent')
        for v in (pressure, rest_pressure):
            if not math.isfinite(v):
                self.rejected += 1
                raise ValueError(f'pressure must be finite, got {v!r}')
        on = self.motions[key]
        for f in range(1, 5):
            self.targets[f] = self._clamp(pressure if f in on else rest_pressure)
        self.motion = key
        return dict(self.targets)

    def set_pressures(self, pressures) -> Dict[int, float]:
        """Individual targets for FREE 1–4 (Pa)."""
        vals = [float(p) for p in pressures]
        if len(vals) != 4 or not all(math.isfinite(v) for v in vals):
            self.rejected += 1
            raise ValueError(f'need 4 finite pressures (Pa) for FREE 1-4, got {pressures!r}')
        for f, v in zip(range(1, 5), vals):
            self.targets[f] = self._clamp(v)
        self.motion = 'individual'
        return dict(self.targets)

    def vent(self, immediate: bool = True) -> Dict[int, float]:
        for f in range(1, 5):
            self.targets[f] = 0.0
            if immediate:
                self.current[f] = 0.0
        self.motion = VENT
        return dict(self.targets)

    def step(self, dt: float) -> Dict[int, float]:
        """Advance the ramps by ``dt`` s; returns {channel: commanded Pa}."""
        for f in range(1, 5):
            tgt, cur = self.targets[f], self.current[f]
            if self.ramp_rate <= 0 or not math.isfinite(self.ramp_rate):
                cur = tgt
            else:
                d = self.ramp_rate * max(0.0, dt)
                cur = min(tgt, cur + d) if tgt > cur else max(tgt, cur - d)
            self.current[f] = cur
        return {self.free_channels[f - 1]: self.current[f] for f in range(1, 5)}

    @property
    def settled(self) -> bool:
        return all(abs(self.targets[f] - self.current[f]) < 1e-9 for f in range(1, 5))


def quat_conjugate(q: Quat) -> Quat:
    return (q[0], -q[1], -q[2], -q[3])


def module_orientation(q: Quat, q_ref: Optional[Quat] = None):
    """(roll, pitch, yaw) rad of the end cap, Z-Y-X, optionally relative to ``q_ref``."""
    if q_ref is not None:
        q = quat_multiply(quat_conjugate(q_ref), q)
    return euler_zyx_from_quat(q)
