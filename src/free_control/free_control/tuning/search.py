"""Gain search: the fastest (Kp, Ki[, Kd]) without overshoot within the pressure limits
(see the package docstring for the procedure)."""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Dict, List, Optional, Sequence

import numpy as np

from free_control.pid import DEFAULT_OUTPUT_MAX
from free_control.rotation import plant_sign
from free_control.tuning.discrete import sampled_closed_loop_poles
from free_control.tuning.linear_step import StepAnalysis, analyze_step
from free_control.tuning.plant import RotationPlant, _plant, resolve_params


@dataclass
class SearchResult:
    best: Optional[StepAnalysis]
    feasible: List[StepAnalysis]          # sorted, fastest first
    evaluated: int
    criteria: Dict[str, float] = field(default_factory=dict)
    range_check: Optional[object] = None  # robust.RangeResult of best (with ``range_requirement``)
    range_screened: int = 0               # candidates the range requirement was tried on


def _feasible(a: StepAnalysis, p_max: float, overshoot_tol: float, p_min: float,
              min_damping_ratio: float = 0.0) -> bool:
    if not (a.stable and math.isfinite(a.settling_time) and a.overshoot <= overshoot_tol
            and a.peak_pressure <= p_max and a.min_pressure >= p_min - 1e-9 * p_max):
        return False
    if min_damping_ratio > 0.0:
        zeta = -a.poles.real / np.abs(a.poles)
        if float(np.min(zeta)) < min_damping_ratio:
            return False
    return True


def target_gain_ratio(params, step: float) -> float:
    """Plant gain at the step target relative to phi = 0: ``(r(0, phi)/R)^3`` with r from
    Eq. (2.2) at ``phi = sign * |step|`` (the fibres unwind, r and the moment grow)."""
    from free_sim.model import radius
    p = resolve_params(params)
    sigma = plant_sign(winding_angle=p.winding_angle)
    return float(radius(p, 0.0, sigma * abs(step)) / p.radius) ** 3


def search_gains(params, p_max: float = DEFAULT_OUTPUT_MAX, step: float = math.radians(25.0),
                 kp_values: Optional[Sequence[float]] = None,
                 ki_values: Optional[Sequence[float]] = None,
                 kd_values: Sequence[float] = (0.0,), overshoot_tol: float = 0.1,
                 refine: bool = True, p_min: float = 0.0,
                 control_period: Optional[float] = None,
                 min_damping_ratio: float = 0.0, range_requirement=None,
                 max_range_checks: int = 4000) -> SearchResult:
    """Fastest (Kp, Ki[, Kd]) without overshoot whose pressure stays in [p_min, p_max]
    for a step of ``step`` rad from rest (see module doc for the procedure).

    ``control_period``: also require the sampled loop (:func:`sampled_closed_loop_poles`)
    to be stable at that period, both with the plant gain at phi = 0 and at the step target
    (:func:`target_gain_ratio`; needs FreeParams, not a bare RotationPlant).
    ``min_damping_ratio``: reject closed-loop poles less damped than this (default off).
    ``range_requirement`` (:class:`free_control.tuning.robust.RangeRequirement`): the best is
    the fastest linear-feasible candidate that also passes it - the sampled loop with the
    sensor and regulator stand-ins, stable with the margins at every operating point of the
    experiment's range (tried fastest first, a numpy pre-screen before python-control's
    margins; at most ``max_range_checks`` candidates); the refinement grid is then centred
    on that candidate.
    """
    pl = _plant(params)
    p_max = float(p_max)
    if not p_max > 0.0:
        raise ValueError('p_max must be > 0')
    kp_values = np.geomspace(1e2, 1e6, 41) if kp_values is None else np.asarray(kp_values, float)
    ki_values = np.geomspace(1e3, 1e8, 51) if ki_values is None else np.asarray(ki_values, float)
    kd_values = [float(k) for k in kd_values]
    for name, arr in (('kp', kp_values), ('ki', ki_values), ('kd', np.asarray(kd_values))):
        if arr.size == 0 or not np.all(np.isfinite(arr)) or np.any(arr < 0):
            raise ValueError(f'{name} values must be finite, >= 0 and non-empty')
    plants = [pl]
    if control_period is not None:
        control_period = float(control_period)
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError('control_period must be > 0')
        if not isinstance(params, RotationPlant):
            ratio = target_gain_ratio(params, step)
            plants.append(RotationPlant(pl.inertia, pl.damping, pl.stiffness, pl.gain * ratio, pl.sign))
    results: List[StepAnalysis] = []
    feas: List[StepAnalysis] = []

    def ok(a):
        if not _feasible(a, p_max, overshoot_tol, p_min, min_damping_ratio):
            return False
        if control_period is None:
            return True
        return all(float(np.max(np.abs(sampled_closed_loop_poles(q, a.kp, a.ki, a.kd, control_period)))) < 1.0
                   for q in plants)

    def run(kps, kis, kds):
        for kd in kds:
            for kp in kps:
                for ki in kis:
                    a = analyze_step(pl, kp, ki, kd, step)
                    results.append(a)
                    if ok(a):
                        feas.append(a)

    key = (lambda a: (a.settling_time, a.rise_time))
    tried = {}

    def robust_best():
        """Fastest candidate (of ``feas``) passing the range requirement, and its RangeResult."""
        from free_control.tuning.robust import fast_screen
        req = range_requirement
        plants = getattr(req, '_plants', None)
        if plants is None:
            from free_control.tuning.robust import discrete_plant
            plants = req._plants = [discrete_plant(params, P0, req.stand_ins) for _f, P0 in req.points]
        for a in sorted(feas, key=key):
            g = (a.kp, a.ki, a.kd)
            if g not in tried:
                if len(tried) >= max_range_checks:
                    break
                r = None
                if fast_screen(params, req.points, g, req.stand_ins, req.overshoot_tol, plants=plants):
                    r = req.check(params, g)
                tried[g] = r if r is not None and r.passed else None
            if tried[g] is not None:
                return a, tried[g]
        return None, None

    run(kp_values, ki_values, kd_values)
    rr = None
    if range_requirement is None:
        if refine and feas:
            b = min(feas, key=key)
            run(_local(kp_values, b.kp), _local(ki_values, b.ki), [b.kd])
        feas.sort(key=key)
        best = feas[0] if feas else None
    else:
        best, rr = robust_best()
        if refine and best is not None:
            run(_local(kp_values, best.kp), _local(ki_values, best.ki), [best.kd])
            best, rr = robust_best()
        feas.sort(key=key)
    return SearchResult(best, feas, len(results),
                        {'p_max': p_max, 'step': step, 'overshoot_tol': overshoot_tol, 'p_min': p_min,
                         'control_period': control_period, 'min_damping_ratio': min_damping_ratio},
                        rr, len(tried))


def _local(grid: np.ndarray, centre: float, n: int = 11) -> np.ndarray:
    if centre <= 0.0:
        return np.array([0.0])
    g = np.sort(grid[grid > 0])
    ratio = float(np.exp(np.mean(np.diff(np.log(g))))) if g.size > 1 else 2.0
    return np.geomspace(centre / ratio, centre * ratio, n)
