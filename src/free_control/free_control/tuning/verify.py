"""Nonlinear closed-loop check: free_sim's FreeModel driven by the controller's own
:class:`free_control.loop.ControlLoop`."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import List, Optional, Sequence, Tuple

import numpy as np

from free_control import step_metrics
from free_control.loop import ControlLoop
from free_control.pid import PSI, PidGains
from free_control.rotation import plant_sign
from free_control.tuning.plant import resolve_params


@dataclass
class StepMetrics:
    t_start: float
    start: float              # phi at the step start (rad)
    target: float             # rad
    final_error: float        # rad, at the end of the step window
    overshoot: float          # rad past the target in the direction of the step (>= 0)
    settling_time: Optional[float]  # s after t_start to stay within the band; None: never
    max_pressure: float       # Pa
    saturated_fraction: float
    oscillation: Optional[dict] = None   # step_metrics.oscillation of the hold (None: too short)

    @property
    def oscillating(self) -> bool:
        return bool(self.oscillation and self.oscillation['oscillating'])

    def row(self) -> str:
        st = f'{self.settling_time:8.3f}' if self.settling_time is not None else '   never'
        osc = ''
        if self.oscillating:
            o = self.oscillation
            osc = (f'  oscillating, {math.degrees(o["peak_to_peak"]):.2g} deg p-p at {o["frequency_hz"]:.3g} Hz, '
                   f'{"growing" if o["growing"] else "sustained"}')
        return (f'{self.t_start:7.2f} {math.degrees(self.target):8.2f} {math.degrees(self.final_error):9.3f} '
                f'{math.degrees(self.overshoot):9.3f} {st} {self.max_pressure / PSI:8.3f} '
                f'{100 * self.saturated_fraction:6.1f}{osc}')


NL_HEADER = (f'{"t0[s]":>7} {"target":>8} {"err[deg]":>9} {"OS[deg]":>9} {"settle":>8} '
             f'{"Pmax[psi]":>8} {"sat[%]":>6}')


@dataclass
class NonlinearResult:
    t: np.ndarray
    phi: np.ndarray
    phi_ref: np.ndarray
    s: np.ndarray
    pressure: np.ndarray
    steps: List[StepMetrics]
    band: float
    gains: PidGains
    diverged: Optional[str] = None    # why the run stopped early (model domain left), or None

    def passed(self, overshoot_limit: Optional[float] = None) -> bool:
        lim = self.band if overshoot_limit is None else overshoot_limit
        return self.diverged is None and all(
            m.settling_time is not None and m.overshoot <= lim and not m.oscillating for m in self.steps)


def _model_dt(p) -> float:
    """A quarter of the fastest time constant of the plant (RK4 substep)."""
    rates = [p.c_t / p.inertia, math.sqrt(p.k_t / p.inertia),
             p.c_e / p.end_cap_mass, math.sqrt(p.k_e / p.end_cap_mass)]
    return 0.25 / max(max(rates), 1e-9)


def verify_nonlinear(params, gains: PidGains, setpoints: Sequence, dt: float = 1e-3,
                     hold_time: float = 3.0, trajectory_time: Optional[float] = None,
                     band: float = math.radians(1.0), model_dt: Optional[float] = None,
                     winding_handedness: Optional[str] = None, regulator=None) -> NonlinearResult:
    """Closed loop of free_sim's nonlinear FreeModel (Eqs. 2.1, 2.2, 2.17, 2.18) and
    the controller's own loop (:class:`free_control.loop.ControlLoop`: same first cycle,
    goals and σ as the controller node) at a fixed control period ``dt`` (pressure held between
    updates, FreeModel's RK4 substep ``model_dt``: default min(1e-4 s, a quarter of the
    fastest plant time constant)).

    ``setpoints``: angles phi_d (rad, FREE coordinates), each held ``hold_time`` s (like
    the thesis's 0 -> 50 -> 20 -> 80 deg experiment), or ``(t_start, phi_d)`` pairs.  With
    ``trajectory_time`` each change is a cubic (Eq. 3.29) of that duration instead of a
    step.  The PID runs in the actuated coordinate (handedness from Gamma, or the explicit
    ``winding_handedness`` which must agree) and uses phi_dot as measurement rate.
    If the rotation runs away out of the model's domain (fibres unwound - the lumped model
    has no equilibrium above ``free_sim.model.critical_pressure``) the run stops there and
    ``diverged`` says why.

    ``regulator``: None (the commanded pressure acts at once) or a regulator stand-in
    (:class:`free_sim.regulator.RegulatorModel` or its profile name, e.g. 'enfield_tr')
    between the controller and the FREE, stepped as the lockstep simulator does (the
    regulator over the period with the held command, then the model at its output).
    ``pressure`` in the result is then still the commanded pressure.
    """
    from free_sim.model import FreeModel
    p = resolve_params(params)
    sigma = plant_sign(winding_handedness, p.winding_angle)
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0):
        raise ValueError('dt must be > 0')
    dt_ns = max(1, int(round(dt * 1e9)))       # the loop runs on integer-ns stamps, like the graph
    dt = dt_ns * 1e-9
    sched = _schedule(setpoints, hold_time)
    t_end = sched[-1][0] + float(hold_time)
    h = min(_model_dt(p), 1e-4) if model_dt is None else float(model_dt)
    if not (math.isfinite(h) and h > 0):
        raise ValueError('model_dt must be > 0')
    model = FreeModel(p, max_substep=h)
    if isinstance(regulator, str):
        from free_sim.regulator import RegulatorModel
        regulator = RegulatorModel.from_profile(regulator)
    loop = ControlLoop(gains, sigma, lockstep=True)
    for t0, target in sched:   # each change is a goal stamped with its start, as the experiment runner sends
        loop.add_trajectory(int(round(t0 * 1e9)), [(float(trajectory_time or 0.0), target)], clock_ns=0)
    n = int(round(t_end / dt))
    T = np.arange(n + 1) * dt
    PHI = np.empty(n + 1)
    REF = np.empty(n + 1)
    S = np.empty(n + 1)
    PR = np.empty(n + 1)
    sat = np.zeros(n + 1, dtype=bool)
    diverged = None
    for k in range(n + 1):
        st = model.state
        phi, phi_dot = float(st[1]), float(st[3])
        loop.rotation_sample(k * dt_ns, phi, phi_dot)
        out = loop.control(k * dt_ns)
        u = out.pressure
        PHI[k], REF[k], S[k], PR[k], sat[k] = phi, out.phi_d, float(st[0]), u, bool(out.state[8])
        if k < n:
            try:
                model.step(u if regulator is None else regulator.step(u, dt), dt)
            except ValueError as exc:          # ModelDomainError: rotation ran away
                diverged = f't = {T[k] + dt:.4g} s: {exc}'
                n = k
                break
    T, PHI, REF, S, PR, sat = T[:n + 1], PHI[:n + 1], REF[:n + 1], S[:n + 1], PR[:n + 1], sat[:n + 1]
    steps = []
    for j, (t0, target) in enumerate(sched):
        t1 = sched[j + 1][0] if j + 1 < len(sched) else t_end
        sel = (T >= t0 - 1e-12) & (T < t1 - 1e-12) if j + 1 < len(sched) else (T >= t0 - 1e-12)
        idx = np.nonzero(sel)[0]
        if idx.size == 0:
            steps.append(StepMetrics(float(t0), math.nan, float(target), math.nan, math.inf, None,
                                     math.nan, math.nan))
            continue
        start = PHI[idx[0]]
        delta = float(target - start)
        if delta != 0.0:   # rad past the target in the step's direction
            over = step_metrics.overshoot((PHI[idx] - start) / delta) / 100.0 * abs(delta)
        else:
            over = max(0.0, float(np.max(PHI[idx] - target)))
        k_settled = step_metrics.settling_index(np.abs(PHI[idx] - target), band)
        if diverged is not None and (j + 1 == len(sched) or sched[j + 1][0] > T[-1]):
            settle = None                      # the run stopped inside this step
        elif k_settled is None:
            settle = None
        else:
            settle = max(0.0, float(T[idx[k_settled]] - t0))
        osc = step_metrics.oscillation(T[idx], PHI[idx] - target, band)
        steps.append(StepMetrics(float(t0), float(start), float(target), float(PHI[idx[-1]] - target),
                                 over, settle, float(np.max(PR[idx])), float(np.mean(sat[idx])), osc))
    return NonlinearResult(T, PHI, REF, S, PR, steps, float(band), gains, diverged)


def _schedule(setpoints, hold_time: float) -> List[Tuple[float, float]]:
    pts = list(setpoints)
    if not pts:
        raise ValueError('need at least one set-point')
    hold_time = float(hold_time)
    if not (math.isfinite(hold_time) and hold_time > 0):
        raise ValueError('hold_time must be > 0')
    out = []
    for k, sp in enumerate(pts):
        if isinstance(sp, (tuple, list)):
            t0, phi = float(sp[0]), float(sp[1])
        else:
            t0, phi = k * hold_time, float(sp)
        if not (math.isfinite(t0) and math.isfinite(phi)):
            raise ValueError(f'set-point {k} is not finite')
        if out and t0 <= out[-1][0]:
            raise ValueError('set-point times must increase')
        out.append((t0, phi))
    return out
