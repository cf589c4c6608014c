"""Stability of the sampled loop with the sensor and regulator stand-ins, over the operating
range (not one linearisation point).

Why: the rotation gain of a FREE grows with pressure (the fibres unwind, Eq. 2.2: r and the
moment 2 pi r^3 P cot(gamma) grow while the effective stiffness falls towards the critical
pressure) - for thesis_sec6_2_40deg about 4x between 0 and 6 psi.  Gains designed at phi = 0
(Eq. 3.21) can therefore be unstable at the top of an experiment's range, and the
regulator's lag and the sensor's sampling add phase the continuous analysis has none of.

The loop as the lockstep graph (and, with the rig's numbers, the bench) runs it, one model
per operating pressure P0 (python-control, discrete time, period ``dt`` = control period):

* plant: free_sim's nonlinear FREE (Eqs. 2.17/2.18) linearised about its static equilibrium
  at P0 (:func:`free_sim.linear.linear_state_space`, states [s, phi, s', phi']), in the
  actuated coordinate ``u = sigma phi`` (:mod:`free_control.rotation`);
* regulator: the first-order lag ``tau p' = u - p`` of :mod:`free_sim.regulator` (its slew
  limit is a large-signal effect and is left out), plus an optional dead time;
* actuator hold: the command is held over each period (ZOH), as the DAQ and the simulator do;
* sensor: sampled every ``sensor_period`` and ``sensor_latency`` late.  A sample-and-hold
  at Ts >= dt delays the signal by (Ts - dt)/2 on average; with the latency and the
  regulator's dead time this is one pure delay of ``d = round(total / dt)`` control periods
  (an exact discrete delay z^-d; exact when the sensor runs at the control rate);
* controller: the PID as :class:`free_control.pid.PidController` runs it, backward-rectangle
  integral ``C(z) = Kp + Ki dt z/(z - 1)`` on the error and ``Kd`` on the measured rate.

Requirement at every operating point: closed-loop poles inside the unit circle, gain margin
>= ``min_gain_margin`` and phase margin >= ``min_phase_margin`` (python-control's
``stability_margins`` of the open loop broken at the plant input).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import List, Optional, Sequence, Tuple

import numpy as np

from free_control.rotation import plant_sign
from free_control.tuning.plant import _ct, _gains, resolve_params

DEFAULT_MIN_GAIN_MARGIN = 2.0      # 6 dB
DEFAULT_MIN_PHASE_MARGIN = 45.0    # deg
DEFAULT_POINTS = 5


@dataclass(frozen=True)
class StandIns:
    """What the loop sees besides the FREE (SI).  Defaults: the lockstep graph's default
    stand-ins - the sensor sampled at the control rate without latency (one IMU sample per
    step), the Enfield TR regulator's 30 ms lag (free_sim.regulator profile 'enfield_tr')."""

    control_period: float
    regulator_tau: float = 0.03
    regulator_dead_time: float = 0.0
    sensor_period: Optional[float] = None     # None: the control period
    sensor_latency: float = 0.0

    def __post_init__(self):
        for name in ('control_period', 'regulator_tau', 'regulator_dead_time', 'sensor_latency'):
            v = float(getattr(self, name))
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f'{name} must be finite and >= 0 s, got {v!r}')
            object.__setattr__(self, name, v)
        if not self.control_period > 0.0:
            raise ValueError('control_period must be > 0 s')
        if self.sensor_period is not None:
            v = float(self.sensor_period)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f'sensor_period must be > 0 s, got {v!r}')
            object.__setattr__(self, 'sensor_period', v)

    @property
    def delay_time(self) -> float:
        """Pure delay of the loop, s: sample-and-hold (Ts - dt)/2 + latency + dead time."""
        ts = self.control_period if self.sensor_period is None else self.sensor_period
        return max(ts - self.control_period, 0.0) / 2.0 + self.sensor_latency + self.regulator_dead_time

    @property
    def delay_samples(self) -> int:
        return int(round(self.delay_time / self.control_period))

    def describe(self) -> str:
        ts = self.control_period if self.sensor_period is None else self.sensor_period
        return (f'control {1.0 / self.control_period:g} Hz, sensor {1.0 / ts:g} Hz + {1e3 * self.sensor_latency:g} ms, '
                f'regulator lag {1e3 * self.regulator_tau:g} ms + {1e3 * self.regulator_dead_time:g} ms '
                f'(loop delay {self.delay_samples} samples)')


def stand_ins_for(control_period: float, imu_profile: str = 'lockstep', regulator_profile: str = 'enfield_tr',
                  sensor_latency: Optional[float] = None) -> StandIns:
    """StandIns from the simulator's profiles.  ``imu_profile='lockstep'`` (or any profile in
    lockstep): one sample per control period; a profile name (bno055, razor, vmu931, ideal):
    its output rate (free_sim.imu_model.ImuNoise.rate_hz) as on the rig."""
    from free_sim.regulator import PROFILES
    if regulator_profile not in PROFILES:
        raise ValueError(f'unknown regulator profile {regulator_profile!r}; available: {", ".join(PROFILES)}')
    reg = PROFILES[regulator_profile]
    tau = 0.0 if reg.get('ideal') else float(reg['time_constant'])
    ts = None
    if imu_profile != 'lockstep':
        from free_sim.imu_model import ImuNoise
        try:
            ts = 1.0 / ImuNoise.profile(imu_profile).rate_hz
        except KeyError as exc:
            raise ValueError(exc.args[0]) from None
    return StandIns(control_period, regulator_tau=tau, sensor_period=ts,
                    sensor_latency=0.0 if sensor_latency is None else sensor_latency)


@dataclass
class PointResult:
    """The loop at one operating point."""

    phi: float                 # rad from rest (FREE coordinates)
    pressure: float            # Pa, static equilibrium pressure there
    spectral_radius: float     # largest |z| of the closed loop
    gain_margin: float         # factor (inf: none)
    phase_margin: float        # deg (inf: no crossover)
    crossover_hz: float        # gain crossover (nan: none)
    overshoot: float = math.nan   # % of a small step at this point (linear)
    passed: bool = False

    @property
    def stable(self) -> bool:
        return self.spectral_radius < 1.0

    def row(self) -> str:
        gm = 'inf' if not math.isfinite(self.gain_margin) else f'{self.gain_margin:.3g}'
        pm = 'inf' if not math.isfinite(self.phase_margin) else f'{self.phase_margin:.3g}'
        return (f'{math.degrees(self.phi):8.1f} {self.pressure / 6894.757:8.3f} {self.spectral_radius:9.5f} '
                f'{gm:>7} {pm:>8} {self.crossover_hz:8.3g} {self.overshoot:7.2f}  '
                f'{"ok" if self.passed else "FAIL"}')


POINT_HEADER = (f'{"phi[deg]":>8} {"P[psi]":>8} {"max|z|":>9} {"GM":>7} {"PM[deg]":>8} {"fc[Hz]":>8} '
                f'{"OS[%]":>7}')


@dataclass
class RangeResult:
    points: List[PointResult]
    stand_ins: StandIns
    min_gain_margin: float
    min_phase_margin: float
    gains: Tuple[float, float, float] = field(default=(0.0, 0.0, 0.0))

    @property
    def passed(self) -> bool:
        return bool(self.points) and all(p.passed for p in self.points)

    @property
    def worst(self) -> PointResult:
        return min(self.points, key=lambda p: (p.passed, min(p.gain_margin / self.min_gain_margin,
                                                             p.phase_margin / self.min_phase_margin)))


def _rest_rotation(p) -> float:
    from free_sim.linear import static_equilibrium
    return static_equilibrium(p, 0.0)[1]


def pressure_for(params, phi: float) -> float:
    """Static pressure (Pa) holding rotation ``phi`` (rad from rest, FREE coordinates) on the
    nonlinear model's stable branch: Eqs. (2.17)/(2.18) at rest solved for (s, P) with phi
    given (scipy.optimize.root from the linear Eq. 3.17 estimate), then checked against
    free_sim.linear.static_equilibrium at that pressure."""
    from scipy.optimize import root

    from free_sim.equations import accelerations
    from free_sim.linear import linear_static, pressure_for_rotation, static_equilibrium
    p = resolve_params(params)
    sigma = plant_sign(winding_angle=p.winding_angle)
    if sigma * float(phi) <= 0.0:
        return 0.0
    s0, rest = static_equilibrium(p, 0.0)
    phi_abs = rest + float(phi)
    P_lin = max(float(pressure_for_rotation(p, phi_abs)), 0.0)
    s_lin = float(linear_static(p, P_lin)[0])
    scale = max(P_lin, 1.0)

    def residual(x):
        try:
            sa, pa = accelerations(p, x[0], phi_abs, 0.0, 0.0, x[1] * scale)
        except ValueError:
            return np.array((1e3, 1e3))
        return np.array((sa * p.end_cap_mass / p.k_e, pa * p.inertia / p.k_t))

    sol = root(residual, np.array((s_lin, 1.0)), method='hybr', options={'xtol': 1e-13})
    P = float(sol.x[1] * scale)
    ok = bool(np.all(np.abs(residual(sol.x)) <= 1e-10 * (1.0 + abs(phi_abs)))) and P >= 0.0
    if ok:
        try:
            phi_eq = static_equilibrium(p, P, x0=(float(sol.x[0]), phi_abs))[1]
            ok = abs(phi_eq - phi_abs) < 1e-6 * max(1.0, abs(phi_abs))
        except RuntimeError:
            ok = False
    if not ok:
        raise ValueError(f'{math.degrees(phi):.4g} deg is beyond the static range of the FREE '
                         '(no stable equilibrium holds it below the critical pressure)')
    return P


def operating_points(params, phi_range: Sequence[float], n: int = DEFAULT_POINTS) -> List[Tuple[float, float]]:
    """``n`` points (phi rad, P0 Pa) evenly spread over ``phi_range`` (the rotations an
    experiment visits, FREE coordinates): both extremes are always included."""
    lo, hi = (float(x) for x in phi_range)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError('phi range must be finite')
    if hi < lo:
        lo, hi = hi, lo
    n = max(1, int(n)) if hi > lo else 1
    phis = np.linspace(lo, hi, n) if n > 1 else np.array([lo])
    return [(float(f), pressure_for(params, f)) for f in phis]


def discrete_plant(params, pressure: float, stand_ins: StandIns):
    """(Ad, Bd, Cy, Cr): the ZOH discretisation at the control period of the FREE linearised
    at ``pressure`` plus the regulator lag (states [s, phi, s', phi'(, p_reg)]), and the
    rows giving the actuated rotation ``u = sigma phi`` and its rate."""
    from scipy.linalg import expm

    from free_sim.linear import linear_state_space
    p = resolve_params(params)
    sigma = plant_sign(winding_angle=p.winding_angle)
    A, B, _C, _D = linear_state_space(p, float(pressure))
    tau = stand_ins.regulator_tau
    if tau > 0.0:
        Aa = np.zeros((5, 5))
        Aa[:4, :4], Aa[:4, 4:5] = A, B
        Aa[4, 4] = -1.0 / tau
        Ba = np.zeros((5, 1))
        Ba[4, 0] = 1.0 / tau
    else:
        Aa, Ba = A, B
    n = Aa.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n:] = Aa, Ba
    E = expm(M * stand_ins.control_period)
    Cy = np.zeros((1, n))
    Cy[0, 1] = sigma
    Cr = np.zeros((1, n))
    Cr[0, 3] = sigma
    return E[:n, :n], E[:n, n:], Cy, Cr


def open_loop(params, pressure: float, gains, stand_ins: StandIns):
    """python-control discrete open loop ``L(z)`` broken at the plant input (negative
    feedback): ``z^-d (C(z) G_u(z) + Kd G_u'(z))``."""
    ct = _ct()
    kp, ki, kd = _gains(*gains)
    dt = stand_ins.control_period
    Ad, Bd, Cy, Cr = discrete_plant(params, pressure, stand_ins)
    G = ct.ss(Ad, Bd, np.vstack([Cy, Cr]), np.zeros((2, 1)), dt)
    # the PID on [u, u'] (the sign of the feedback is the loop's -1): integral state
    # x+ = x + u, output Ki dt x + (Kp + Ki dt) u + Kd u'  ==  C(z) u + Kd u'
    K = ct.ss([[1.0]], [[1.0, 0.0]], [[ki * dt]], [[kp + ki * dt, kd]], dt)
    L = K * G
    d = stand_ins.delay_samples
    if d > 0:
        L = L * ct.ss(ct.tf([1.0], [1.0] + [0.0] * d, dt))
    return L


def _margins(L) -> Tuple[float, float, float]:
    import warnings
    ct = _ct()
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')     # the 'poly' -> 'frd' fallback note
        gm, pm, _sm, _wpc, wgc, _wms = ct.stability_margins(L)
    gm = math.inf if gm is None or not np.isfinite(gm) else float(gm)
    pm = math.inf if pm is None or not np.isfinite(pm) else float(pm)
    fc = float(wgc) / (2 * math.pi) if wgc is not None and np.isfinite(wgc) else math.nan
    return gm, pm, fc


def point_result(params, phi: float, pressure: float, gains, stand_ins: StandIns,
                 min_gain_margin: float = DEFAULT_MIN_GAIN_MARGIN,
                 min_phase_margin: float = DEFAULT_MIN_PHASE_MARGIN,
                 overshoot_tol: Optional[float] = None) -> PointResult:
    ct = _ct()
    L = open_loop(params, pressure, gains, stand_ins)
    cl = ct.feedback(L, 1)
    rho = float(np.max(np.abs(cl.poles())))
    gm, pm, fc = _margins(L)
    over = small_step_overshoot(params, pressure, gains, stand_ins) if rho < 1.0 else math.nan
    ok = (rho < 1.0 and gm >= min_gain_margin and pm >= min_phase_margin
          and (overshoot_tol is None or over <= overshoot_tol))
    return PointResult(float(phi), float(pressure), rho, gm, pm, fc, over, ok)


def closed_loop_matrices(plant, gains, stand_ins: StandIns):
    """(Acl, Bcl, Ctrue): the closed loop ``z+ = Acl z + Bcl r`` (numpy) with the state
    [plant, integral i_{k-1}, the last d measured (u, u')] and ``Ctrue z`` the true actuated
    rotation; ``plant`` = :func:`discrete_plant`'s tuple."""
    kp, ki, kd = _gains(*gains)
    dt = stand_ins.control_period
    Ad, Bd, Cy, Cr = plant
    n, d = Ad.shape[0], stand_ins.delay_samples
    N = n + 1 + 2 * d
    A = np.zeros((N, N))
    Bv = np.zeros(N)
    # the measurement the controller sees: now (d = 0) or the oldest of the delay line
    my = np.zeros(N)
    mr = np.zeros(N)
    if d == 0:
        my[:n], mr[:n] = Cy[0], Cr[0]
    else:
        my[n + d], mr[n + 2 * d] = 1.0, 1.0     # oldest y, oldest y'
    # P = (Kp + Ki dt)(r - y_m) + i_prev - Kd y'_m
    prow = -(kp + ki * dt) * my - kd * mr
    prow[n] += 1.0
    A[:n, :n] = Ad
    A[:n, :] += np.outer(Bd[:, 0], prow)
    Bv[:n] = Bd[:, 0] * (kp + ki * dt)
    A[n, :] = -ki * dt * my
    A[n, n] += 1.0
    Bv[n] = ki * dt
    if d > 0:   # shift registers: newest = the plant output now
        for base, C in ((n + 1, Cy[0]), (n + 1 + d, Cr[0])):
            A[base, :n] = C
            for j in range(1, d):
                A[base + j, base + j - 1] = 1.0
    Ct = np.zeros(N)
    Ct[:n] = Cy[0]
    return A, Bv, Ct


def small_step_overshoot(params, pressure: float, gains, stand_ins: StandIns, t_end: float = 2.0,
                         plant=None, stop_above: Optional[float] = None) -> float:
    """Overshoot (%) of the true actuated rotation for a small reference step at the
    operating point (linear; derivative on measurement)."""
    pl = discrete_plant(params, pressure, stand_ins) if plant is None else plant
    A, Bv, Ct = closed_loop_matrices(pl, gains, stand_ins)
    n = int(round(t_end / stand_ins.control_period))
    # y_k = Ct A^k-sum: step response by repeated squaring would hide the peak; iterate
    z = np.zeros(A.shape[0])
    peak = 0.0
    stop = math.inf if stop_above is None else 1.0 + stop_above / 100.0
    for _ in range(n):
        z = A @ z + Bv
        y = float(Ct @ z)
        if y > peak:
            peak = y
            if peak > stop:        # already past the tolerance: no need to go on
                break
        if not math.isfinite(y) or abs(y) > 1e6:
            return math.inf
    return max(0.0, 100.0 * (peak - 1.0))


def fast_screen(params, points, gains, stand_ins: StandIns, overshoot_tol: Optional[float] = None,
                plants=None) -> bool:
    """Cheap numpy pre-check (closed-loop spectral radius and, with ``overshoot_tol``, the
    small-step overshoot) at ``points``; the margins need :func:`check_range`."""
    pls = [discrete_plant(params, P0, stand_ins) for _f, P0 in points] if plants is None else plants
    for pl in pls:
        A, _b, _c = closed_loop_matrices(pl, gains, stand_ins)
        if float(np.max(np.abs(np.linalg.eigvals(A)))) >= 1.0:
            return False
    if overshoot_tol is not None:
        for (_f, P0), pl in zip(points, pls):
            if small_step_overshoot(params, P0, gains, stand_ins, plant=pl, stop_above=overshoot_tol) > overshoot_tol:
                return False
    return True


@dataclass
class RangeRequirement:
    """What :func:`free_control.tuning.search.search_gains` requires over the operating
    range: the loop with ``stand_ins`` at ``points`` ((phi, P0) pairs, :func:`operating_points`)
    stable with the margins, and a small step at each point overshooting at most
    ``overshoot_tol`` % (None: not checked)."""

    stand_ins: StandIns
    points: List[Tuple[float, float]]
    min_gain_margin: float = DEFAULT_MIN_GAIN_MARGIN
    min_phase_margin: float = DEFAULT_MIN_PHASE_MARGIN
    overshoot_tol: Optional[float] = None

    def check(self, params, gains) -> RangeResult:
        return check_range(params, gains, self.stand_ins, None, min_gain_margin=self.min_gain_margin,
                           min_phase_margin=self.min_phase_margin, overshoot_tol=self.overshoot_tol,
                           points=self.points)


def check_range(params, gains, stand_ins: StandIns, phi_range: Sequence[float], n: int = DEFAULT_POINTS,
                min_gain_margin: float = DEFAULT_MIN_GAIN_MARGIN,
                min_phase_margin: float = DEFAULT_MIN_PHASE_MARGIN,
                overshoot_tol: Optional[float] = None, points=None) -> RangeResult:
    """The loop at ``n`` operating points over ``phi_range`` (rad, FREE coordinates; both
    extremes included): every one must be stable with the required margins (and, with
    ``overshoot_tol`` %, a small step there must not overshoot more)."""
    p = resolve_params(params)
    pts = operating_points(p, phi_range, n) if points is None else points
    out = [point_result(p, f, P0, gains, stand_ins, min_gain_margin, min_phase_margin, overshoot_tol)
           for f, P0 in pts]
    return RangeResult(out, stand_ins, float(min_gain_margin), float(min_phase_margin), tuple(_gains(*gains)))


def experiment_range(setpoints: Sequence[float]) -> Tuple[float, float]:
    """Rotations (rad) an experiment starting from rest visits: rest and every set-point."""
    vals = [0.0] + [float(s) for s in setpoints]
    return min(vals), max(vals)
