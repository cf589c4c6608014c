"""Pressure ↔ voltage scaling and the command limiter of the regulator driver.

Enfield TR-025-g10-s (thesis Sec. 5.1): command 0–10 V ↔ 0–145 psi, feedback 0–10 V ↔
0–145 psi.  The vendor datasheet was not found, so both ends are parameters
(``full_scale_pa``, ``volts_full_scale``) with the thesis values as defaults.

Safety (DESIGN.md "Safety invariants"): a command is

1. rejected if NaN/±Inf (counted ``nan_rejects``; it does not refresh the watchdog),
2. clamped to ≥ 0 Pa (``negative_clamps``),
3. clamped to ≤ ``p_max`` Pa (``pa_clamps``; default 10 psi),
4. converted to volts and clamped to ≤ ``v_max`` V (``volt_clamps``).

``v_max`` is an independent number (default 0.70 V ≈ 10.1 psi at the thesis scale), so an
off-by-scale error in ``full_scale_pa`` cannot over-pressurise a latex FREE: the bench
only uses ~10 % of the regulator's range.  No rclpy.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

from free_common.units import PSI

DEFAULT_FULL_SCALE_PA = 145.0 * PSI
DEFAULT_VOLTS_FULL_SCALE = 10.0
DEFAULT_P_MAX = 10.0 * PSI
DEFAULT_V_MAX = 0.70
AO_MAX_VOLTS = 10.0          # the regulator's command input range (and the AO task range)


@dataclass(frozen=True)
class PressureScaling:
    full_scale_pa: float = DEFAULT_FULL_SCALE_PA
    volts_full_scale: float = DEFAULT_VOLTS_FULL_SCALE

    def __post_init__(self):
        for name in ('full_scale_pa', 'volts_full_scale'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f'{name} must be a positive finite number, got {v!r}')

    def pa_to_volts(self, pa: float) -> float:
        return pa * self.volts_full_scale / self.full_scale_pa

    def volts_to_pa(self, volts: float) -> float:
        return volts * self.full_scale_pa / self.volts_full_scale


@dataclass
class LimitCounters:
    nan_rejects: int = 0
    negative_clamps: int = 0
    pa_clamps: int = 0
    volt_clamps: int = 0

    def as_dict(self) -> dict:
        return dict(self.__dict__)


@dataclass(frozen=True)
class Limited:
    """Result of :meth:`CommandLimiter.limit`: ``accepted`` False → the command was rejected."""
    accepted: bool
    pa: float = 0.0
    volts: float = 0.0
    reasons: tuple = field(default=())


class CommandLimiter:
    def __init__(self, scaling: PressureScaling, p_max: float = DEFAULT_P_MAX,
                 v_max: float = DEFAULT_V_MAX):
        if not (math.isfinite(p_max) and 0.0 <= p_max <= scaling.full_scale_pa):
            raise ValueError(f'p_max {p_max!r} Pa must be within [0, full_scale_pa={scaling.full_scale_pa:g}]')
        if not (math.isfinite(v_max) and 0.0 <= v_max <= min(AO_MAX_VOLTS, scaling.volts_full_scale)):
            raise ValueError(f'v_max {v_max!r} V must be within [0, {min(AO_MAX_VOLTS, scaling.volts_full_scale):g}]')
        self.scaling = scaling
        self.p_max = float(p_max)
        self.v_max = float(v_max)
        self.counters = LimitCounters()

    @property
    def effective_p_max(self) -> float:
        """The pressure the tighter of the two clamps allows, Pa."""
        return min(self.p_max, self.scaling.volts_to_pa(self.v_max))

    def limit(self, pa) -> Limited:
        try:
            p = float(pa)
        except (TypeError, ValueError):
            self.counters.nan_rejects += 1
            return Limited(False, reasons=('nan',))
        if not math.isfinite(p):
            self.counters.nan_rejects += 1
            return Limited(False, reasons=('nan',))
        reasons = []
        if p < 0.0:
            self.counters.negative_clamps += 1
            reasons.append('negative')
            p = 0.0
        if p > self.p_max:
            self.counters.pa_clamps += 1
            reasons.append('p_max')
            p = self.p_max
        v = self.scaling.pa_to_volts(p)
        if v > self.v_max:
            self.counters.volt_clamps += 1
            reasons.append('v_max')
            v = self.v_max
            p = self.scaling.volts_to_pa(v)
        return Limited(True, p, max(0.0, v), tuple(reasons))
