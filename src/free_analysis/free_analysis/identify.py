"""``./free identify``: FREE and regulator parameters from experiments (thesis Sec. 6.1). No rclpy.

Methods
-------
static stiffness (Fig. 6.7)
    Linear regression of elastomer force vs extension and moment vs rotation from an
    (unpressurised) loading experiment -- a CSV file (see :func:`load_loading_csv`).
pressure-dependent stiffness (Fig. 6.8)
    A static pressure sweep (``free_analysis.sweep``): at every held level P the measured
    static s, φ and pressure put into the static Eqs. (2.17)/(2.18),

        k_e = π r² P (1 − 2cot²γ) / (s − s₀),     k_t = −2π r³ P cotγ / (φ − φ₀),

    with γ, r from Eqs. (2.1)/(2.2) at the measured deformation and s₀, φ₀ the rest values
    at P = 0 (which removes the gravity load F_l and any sensor zero).  As in the thesis
    the representative value is the mean over the levels; the per-level values, their
    coefficient of variation and a least-squares value are reported as fit quality.
damping (Fig. 6.9 method, Bailis 2019)
    Free vibration (after a release at P = 0): logarithmic decrement δ of successive
    peaks → ζ = δ/√(4π² + δ²), ω_d from the peak period, ω_n = ω_d/√(1 − ζ²), and with the
    P = 0 form of Eqs. (2.17)/(2.18), m s̈ + c_e ṡ + k_e s = F_l, c = 2ζω_n·m (m_l for the
    axial, I_l for the torsional motion).  A damped-sinusoid least-squares fit started from
    the decrement refines it (needed when the oscillation has few samples per period); its
    R² is the fit quality.
regulator
    First-order lag + slew-rate limit (free_sim.regulator.RegulatorModel) fitted to
    ``pressure`` given ``pressure_cmd`` (zero-order hold) by least squares.

What the data cannot tell is said, not guessed: a sweep hold that did not settle (cut
short, or drifting over its averaging window: :func:`free_analysis.sweep._unsettled`)
is left out with a line saying which hold, how long and how far it moved; a damping
constant whose fit is poor (R² < ``R2_MIN`` = 0.9: a damped sinusoid explains less than
90 % of the motion, so neither decay nor frequency are resolved) or whose mode lies above
the Nyquist frequency of the sampled signal (the mode frequency from the base set's
stiffness and mass: the samples alias it) is *undetermined*: ``null`` in the YAML with the
reason and the data that would determine it (an ``undetermined:`` section, and the
comment), and printed as such.

Output: a parameter YAML in the schema of free_sim/config/free_params.yaml (one set,
loadable by ``free_sim.model.load_parameter_set(name, path)``) with the fit quality as a
comment next to each identified value, the regulator's lag as ``regulator_time_constant``
(and ``regulator_ramp_rate``) in the set — read by the simulator from the same set —, a
``provenance`` mapping (sources, date, base set, per value method, fit quality and 95 %
interval; docs/experiments.md), and identify.json with all details.  Only the regulator
identified (no base set): a ``regulator:`` section with RegulatorModel keywords.
"""
from __future__ import annotations

import argparse
import csv
import datetime as _dt
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from free_analysis.bag.data import BagError
from free_analysis.bag.paths import find_bag
from free_analysis.bag.reader import read_bag
from free_analysis.metrics import experiment_time_zero, zoh
from free_analysis.signals import extension_signal, pressure_signal, rotation_signal

G = 9.81


class IdentifyError(ValueError):
    pass


# ---------------------------------------------------------------------------- regression
def linear_fit(x, y) -> dict:
    """y = k·x + b by least squares: slope, intercept, R², standard error of the slope."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    ok = np.isfinite(x) & np.isfinite(y)
    x, y = x[ok], y[ok]
    n = x.size
    if n < 2 or np.ptp(x) == 0:
        raise IdentifyError(f'need at least two distinct points for a regression, got {n}')
    A = np.column_stack([x, np.ones(n)])
    (k, b), *_ = np.linalg.lstsq(A, y, rcond=None)
    res = y - (k * x + b)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res ** 2)) / ss_tot if ss_tot > 0 else 1.0
    se = math.sqrt(float(np.sum(res ** 2)) / (n - 2) / float(np.sum((x - x.mean()) ** 2))) if n > 2 else float('nan')
    return {'slope': float(k), 'intercept': float(b), 'r2': r2, 'slope_stderr': se, 'n': int(n)}


_ALIASES = {
    'extension': {'extension_m': 1.0, 'extension': 1.0, 's_m': 1.0, 'extension_mm': 1e-3, 'elongation_mm': 1e-3},
    'force': {'force_n': 1.0, 'force': 1.0, 'load_n': 1.0, 'mass_kg': G, 'mass_g': G * 1e-3},
    'rotation': {'rotation_rad': 1.0, 'rotation': 1.0, 'phi_rad': 1.0, 'rotation_deg': math.pi / 180},
    'moment': {'moment_nm': 1.0, 'torque_nm': 1.0, 'moment': 1.0, 'torque_nmm': 1e-3},
}


def load_loading_csv(path) -> dict:
    """Loading experiment (Fig. 6.6/6.7) as arrays: {'extension', 'force', 'rotation', 'moment'}.

    Header names (case-insensitive, units in the name): extension_m | extension_mm,
    force_N | mass_kg | mass_g (weights: F = m·g), rotation_rad | rotation_deg,
    moment_Nm | torque_Nm | torque_Nmm.  Axial and torsional rows may be in one file
    (leave the other columns empty) or in two files."""
    p = Path(path)
    try:
        with open(p, newline='') as fh:
            rows = list(csv.reader(row for row in fh if row.strip() and not row.lstrip().startswith('#')))
    except OSError as exc:
        raise IdentifyError(f'cannot read {p}: {exc.strerror}') from None
    if len(rows) < 2:
        raise IdentifyError(f'{p}: need a header and data rows')
    header = [h.strip().lower() for h in rows[0]]
    out = {}
    for quantity, names in _ALIASES.items():
        for name, scale in names.items():
            if name in header:
                j = header.index(name)
                vals = []
                for r in rows[1:]:
                    try:
                        vals.append(float(r[j]) * scale if j < len(r) and r[j].strip() else float('nan'))
                    except ValueError:
                        raise IdentifyError(f'{p}: bad number {r[j]!r} in column {rows[0][j]}') from None
                out[quantity] = np.array(vals)
                break
    if not (('extension' in out and 'force' in out) or ('rotation' in out and 'moment' in out)):
        raise IdentifyError(f'{p}: need columns extension+force and/or rotation+moment; got {", ".join(rows[0])}')
    return out


def static_stiffness(data: dict) -> dict:
    """k_e from force vs extension, k_t from moment vs rotation (linear regression, Fig. 6.7)."""
    res = {}
    if 'extension' in data and 'force' in data:
        f = linear_fit(data['extension'], data['force'])
        res['k_e'] = {'value': f['slope'], **f, 'method': 'static loading: linear regression F vs s (Fig. 6.7)'}
    if 'rotation' in data and 'moment' in data:
        f = linear_fit(data['rotation'], data['moment'])
        res['k_t'] = {'value': f['slope'], **f, 'method': 'static loading: linear regression M vs φ (Fig. 6.7)'}
    return res


# ---------------------------------------------------------------------------- static sweep
def stiffness_from_levels(params, pressures, s, phi) -> dict:
    """k_e, k_t from static levels via Eqs. (2.17)/(2.18) (see module docstring).

    ``pressures``, ``s``, ``phi``: measured static values per level, one of them at P ≈ 0
    (the rest state).  s and φ may be absolute or relative to the rest state."""
    from free_sim.model import pressure_loads
    P = np.asarray(pressures, float)
    s = np.asarray(s, float)
    phi = np.asarray(phi, float)
    if P.size < 2:
        raise IdentifyError('need the rest level and at least one pressurised level')
    i0 = int(np.argmin(np.abs(P)))
    if abs(P[i0]) > 0.02 * np.max(np.abs(P)):
        raise IdentifyError('the sweep has no level at 0 Pa (needed as the rest state)')
    s0, phi0 = s[i0], phi[i0]
    s_rest = params.force_load / params.k_e if params.k_e > 0 else 0.0      # geometry only
    phi_rest = params.external_moment / params.k_t if params.k_t > 0 else 0.0
    rows = []
    for k in range(P.size):
        if k == i0 or P[k] <= 0.05 * np.max(P):
            continue
        ds, dphi = s[k] - s0, phi[k] - phi0
        fp, mp = pressure_loads(params, float(ds + s_rest), float(dphi + phi_rest), float(P[k]))
        rows.append({'pressure_pa': float(P[k]), 'ds_m': float(ds), 'dphi_rad': float(dphi), 'force_n': fp,
                     'moment_nm': mp, 'k_e': fp / ds if ds != 0 else float('nan'),
                     'k_t': mp / dphi if dphi != 0 else float('nan')})
    if not rows:
        raise IdentifyError('no pressurised level in the sweep')
    res = {}
    for key, num, den in (('k_e', 'force_n', 'ds_m'), ('k_t', 'moment_nm', 'dphi_rad')):
        vals = np.array([r[key] for r in rows])
        ok = np.isfinite(vals)
        if not ok.any():
            continue
        v = vals[ok]
        x = np.array([r[den] for r in rows])[ok]
        y = np.array([r[num] for r in rows])[ok]
        lsq = float(np.sum(x * y) / np.sum(x * x))
        mean = float(np.mean(v))
        res[key] = {'value': mean, 'std': float(np.std(v, ddof=1)) if v.size > 1 else 0.0,
                    'cv_pct': 100.0 * float(np.std(v, ddof=1)) / abs(mean) if v.size > 1 and mean else 0.0,
                    'least_squares': lsq, 'n_levels': int(v.size), 'per_level': [float(x) for x in v],
                    'method': 'static pressure sweep, Eqs. (2.17)/(2.18), mean over levels (Fig. 6.8)'}
    res['levels'] = rows
    return res


def stiffness_from_sweep(bag, params, settle_fraction: float = 0.5) -> dict:
    from free_analysis.sweep import sweep_statistics
    st = sweep_statistics(bag, settle_fraction=settle_fraction)
    rows = [r for r in st['combined'] if r['rotation_mean'] is not None or r['extension_mean'] is not None]
    if not rows:
        raise IdentifyError('sweep bag without rotation/elongation data')
    P = [r['pressure_mean'] if r['pressure_mean'] is not None else r['pressure_cmd_pa'] for r in rows]
    s = [r['extension_mean'] if r['extension_mean'] is not None else float('nan') for r in rows]
    phi = [r['rotation_mean'] if r['rotation_mean'] is not None else float('nan') for r in rows]
    res = stiffness_from_levels(params, P, s, phi)
    res['sweep'] = st
    return res


# ---------------------------------------------------------------------------- damping
def _parabolic_peak(t, y, i):
    if i <= 0 or i >= y.size - 1:
        return float(t[i]), float(y[i])
    y0, y1, y2 = y[i - 1], y[i], y[i + 1]
    den = y0 - 2 * y1 + y2
    if den == 0:
        return float(t[i]), float(y1)
    d = 0.5 * (y0 - y2) / den
    h = t[i + 1] - t[i]
    return float(t[i] + d * h), float(y1 - 0.25 * (y0 - y2) * d)


def log_decrement(t, x, min_rel_amplitude: float = 0.02, x_final: float | None = None) -> dict:
    """Logarithmic decrement of a free vibration: δ, ζ, ω_d, ω_n (thesis Fig. 6.9 method)."""
    from scipy.signal import find_peaks
    t = np.asarray(t, float)
    x = np.asarray(x, float)
    if t.size < 10:
        raise IdentifyError('free-vibration window too short')
    if x_final is None:
        tail = x[int(0.8 * x.size):]
        x_final = float(np.mean(tail))
    y = x - x_final
    amp0 = float(np.max(np.abs(y)))
    if amp0 == 0:
        raise IdentifyError('no vibration in the window')
    if abs(float(np.min(y))) > float(np.max(y)):
        y = -y
    idx, _ = find_peaks(y, height=min_rel_amplitude * amp0)
    peaks = [_parabolic_peak(t, y, int(i)) for i in idx]
    peaks = [pk for pk in peaks if pk[1] > 0]
    if len(peaks) < 3:
        raise IdentifyError(f'found {len(peaks)} peaks above {100 * min_rel_amplitude:g} % of the first amplitude; '
                            'need at least 3 for a decrement')
    tp = np.array([p[0] for p in peaks])
    ap = np.array([p[1] for p in peaks])
    fit = linear_fit(np.arange(ap.size), np.log(ap))
    delta = -fit['slope']
    period = float(np.median(np.diff(tp)))
    zeta = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
    wd = 2 * math.pi / period
    wn = wd / math.sqrt(1 - zeta ** 2) if zeta < 1 else float('nan')
    return {'delta': delta, 'zeta': zeta, 'omega_d': wd, 'omega_n': wn, 'n_peaks': int(ap.size),
            'ln_amplitude_r2': fit['r2'], 'x_final': x_final, 'peak_times': tp.tolist(),
            'peak_amplitudes': ap.tolist()}


def damped_fit(t, x, guess: dict) -> dict:
    """Least-squares fit x = x∞ + A e^{-σ t} cos(ω_d t + θ), started from a decrement estimate."""
    from scipy.optimize import least_squares
    t = np.asarray(t, float) - float(t[0])
    x = np.asarray(x, float)
    sigma0 = guess['zeta'] * guess['omega_n']
    wd0 = guess['omega_d']
    xf = guess['x_final']
    y = x - xf
    # amplitude/phase for the guess by linear least squares on cos/sin
    env = np.exp(-sigma0 * t)
    A = np.column_stack([env * np.cos(wd0 * t), env * np.sin(wd0 * t)])
    (a, b), *_ = np.linalg.lstsq(A, y, rcond=None)

    def model(p):
        xinf, a_, b_, sig, wd = p
        e = np.exp(-sig * t)
        return xinf + e * (a_ * np.cos(wd * t) + b_ * np.sin(wd * t))

    p0 = [xf, a, b, max(sigma0, 1e-6), wd0]
    scale = float(np.std(x)) or 1.0
    sol = least_squares(lambda p: (model(p) - x) / scale, p0, method='lm', max_nfev=2000)
    xinf, a_, b_, sig, wd = sol.x
    res = x - model(sol.x)
    ss = float(np.sum((x - np.mean(x)) ** 2))
    r2 = 1.0 - float(np.sum(res ** 2)) / ss if ss > 0 else float('nan')
    wn = math.sqrt(sig ** 2 + wd ** 2)
    return {'zeta': sig / wn, 'omega_n': wn, 'omega_d': abs(wd), 'sigma': sig, 'x_final': xinf, 'r2': r2,
            'success': bool(sol.success)}


def damping_from_vibration(t, x, mass: float, axis: str) -> dict:
    """Damping constant (and the implied stiffness) of one axis from a free vibration."""
    ld = log_decrement(t, x)
    out = {'log_decrement': ld}
    c_ld = 2 * ld['zeta'] * ld['omega_n'] * mass
    value, method = c_ld, 'logarithmic decrement (Fig. 6.9)'
    try:
        fit = damped_fit(t, x, ld)
        out['fit'] = fit
        if fit['success'] and fit['r2'] > 0.95 and fit['zeta'] > 0:
            value = 2 * fit['zeta'] * fit['omega_n'] * mass
            method = 'logarithmic decrement refined by a damped-sinusoid least-squares fit'
    except Exception as exc:  # noqa: BLE001 - the decrement alone is still a result
        out['fit_error'] = str(exc)
    wn = out.get('fit', {}).get('omega_n', ld['omega_n']) if method.endswith('fit') else ld['omega_n']
    out.update({'value': value, 'c_log_decrement': c_ld, 'method': method, 'mass': mass,
                'stiffness_implied': mass * wn ** 2, 'axis': axis})
    return out


def vibration_window(bag, window=None) -> tuple:
    """(t0, t1) on the bag's time base: given (experiment time), or after the last vent."""
    z = experiment_time_zero(bag)
    if window is not None:
        return window[0] + z, window[1] + z
    pres = pressure_signal(bag, 'pressure') or pressure_signal(bag, 'pressure_cmd')
    rot = rotation_signal(bag)
    ext = extension_signal(bag)
    sig = rot or ext
    if sig is None:
        raise IdentifyError('no rotation or elongation signal in the vibration bag')
    t_end = float(sig[0][-1])
    if pres is None or np.max(pres[1]) <= 0:
        return float(sig[0][0]), t_end
    thr = 0.01 * float(np.max(pres[1]))
    high = np.nonzero(pres[1] > thr)[0]
    t0 = float(pres[0][high[-1] + 1]) if high.size and high[-1] + 1 < pres[0].size else float(sig[0][0])
    return t0, t_end


R2_MIN = 0.9               # fit quality below which a damping constant is undetermined
SAMPLES_PER_PERIOD = 4     # what "resolves" a mode: >= 4 samples per period (2x Nyquist)


def _needed_rate(f_mode: float) -> float:
    """A sampling rate that resolves a mode of f_mode Hz: SAMPLES_PER_PERIOD x f, rounded up to 100 Hz."""
    return 100.0 * math.ceil(SAMPLES_PER_PERIOD * f_mode / 100.0)


def judge_damping(r: dict, t, axis: str, k_model: float, mass: float) -> None:
    """Mark a damping result undetermined (in place: ``undetermined`` {reason, needs}) when
    its mode is above the Nyquist frequency of the samples or its fit R² < R2_MIN."""
    t = np.asarray(t, float)
    rate = 1.0 / float(np.median(np.diff(t))) if t.size > 2 else 0.0
    nyq = 0.5 * rate
    f_model = math.sqrt(k_model / mass) / (2 * math.pi) if k_model > 0 and mass > 0 else float('nan')
    r['sample_rate_hz'], r['nyquist_hz'], r['mode_hz_from_base'] = rate, nyq, f_model
    fit = r.get('fit') or {}
    r2 = fit.get('r2') if fit else r.get('log_decrement', {}).get('ln_amplitude_r2')
    r['fit_r2'] = r2
    topic = 'rotation' if axis == 'rotation' else 'extension'
    if math.isfinite(f_model) and f_model > nyq:
        r['undetermined'] = {
            'reason': f'the {axis} mode (~{f_model:.0f} Hz from the base stiffness and mass) is above the Nyquist '
                      f'frequency {nyq:.0f} Hz of {topic} sampled at {rate:.0f} Hz: the samples alias it',
            'needs': f'sample {topic} at >= {_needed_rate(f_model):.0f} Hz'}
    elif r2 is None or not math.isfinite(float(r2)) or float(r2) < R2_MIN:
        needs = f'a free vibration of {topic} with several clean periods above the noise'
        if math.isfinite(f_model) and rate < SAMPLES_PER_PERIOD * f_model:
            needs += f', sampled at >= {_needed_rate(f_model):.0f} Hz'
        r['undetermined'] = {'reason': f'fit R² {float(r2) if r2 is not None else float("nan"):.2f} < {R2_MIN:g}: '
                                       f'the free vibration is not resolved', 'needs': needs}
    if 'undetermined' in r:
        r['estimate'] = r['value']
        r['value'] = None


def damping_from_bag(bag, params, window=None) -> dict:
    t0, t1 = vibration_window(bag, window)
    res = {'window_s': [t0, t1]}
    for name, getter, mass, k in (('c_t', rotation_signal, params.inertia, params.k_t),
                                  ('c_e', extension_signal, params.end_cap_mass, params.k_e)):
        sig = getter(bag)
        if sig is None:
            continue
        m = (sig[0] >= t0) & (sig[0] <= t1)
        axis = 'rotation' if name == 'c_t' else 'extension'
        try:
            res[name] = damping_from_vibration(sig[0][m], sig[1][m], mass, axis)
            res[name]['source'] = sig[2]
            judge_damping(res[name], sig[0][m], axis, k, mass)
        except IdentifyError as exc:
            res[f'{name}_error'] = str(exc)
    return res


# ---------------------------------------------------------------------------- regulator
def simulate_regulator(t, u, p0: float, time_constant: float, ramp_rate: float) -> np.ndarray:
    from free_sim.regulator import RegulatorModel
    reg = RegulatorModel(time_constant=time_constant, ramp_rate=ramp_rate)
    reg.reset(max(0.0, p0))
    out = np.empty(t.size)
    dts = np.diff(t).tolist()
    ul = np.asarray(u, float).tolist()
    step = reg.step
    out[0] = reg.pressure
    for k, dt in enumerate(dts):
        out[k + 1] = step(ul[k], dt)
    return out


def identify_regulator(t_cmd, p_cmd, t_p, p, max_samples: int = 200_000) -> dict:
    """Fit RegulatorModel(time_constant, ramp_rate) to the measured pressure (least squares)."""
    from scipy.optimize import least_squares
    t_p = np.asarray(t_p, float)[:max_samples]
    p = np.asarray(p, float)[:max_samples]
    if t_p.size < 10:
        raise IdentifyError('too few pressure samples for the regulator fit')
    u = zoh(t_cmd, p_cmd, t_p)
    span = float(np.ptp(p)) or 1.0
    dt = float(np.median(np.diff(t_p)))
    slope = np.abs(np.diff(p)) / np.maximum(np.diff(t_p), 1e-9)
    rate0 = max(float(np.percentile(slope, 99.5)), span / 10.0)
    # τ guess: 63 % time of the largest command step
    du = np.abs(np.diff(u))
    k = int(np.argmax(du))
    tau0 = 0.03
    if du[k] > 0:
        target = p[k] + 0.632 * (u[k + 1] - p[k])
        after = np.nonzero((p[k + 1:] - target) * np.sign(u[k + 1] - p[k]) >= 0)[0]
        if after.size:
            tau0 = max(float(t_p[k + 1 + after[0]] - t_p[k]), dt)

    def resid(x):
        return (simulate_regulator(t_p, u, p[0], math.exp(x[0]), math.exp(x[1])) - p) / span

    x0 = [math.log(tau0), math.log(rate0)]
    lo = [math.log(1e-5), math.log(span / 1e3)]
    hi = [math.log(10.0), math.log(span * 1e5)]
    x0 = [min(max(a, l + 1e-6), h - 1e-6) for a, l, h in zip(x0, lo, hi)]
    sol = least_squares(resid, x0, bounds=(lo, hi), x_scale=[0.3, 0.3], diff_step=1e-3)
    tau, rate = math.exp(sol.x[0]), math.exp(sol.x[1])
    pred = simulate_regulator(t_p, u, p[0], tau, rate)
    err = pred - p
    ss = float(np.sum((p - p.mean()) ** 2))
    r2 = 1.0 - float(np.sum(err ** 2)) / ss if ss > 0 else float('nan')
    rate_limited = bool(np.max(np.abs(u - p)) > rate * tau * 1.05)
    ci = _log_param_ci95(sol, t_p.size)
    return {'time_constant': {'value': tau, 'ci95': ci[0],
                              'method': 'least-squares fit of a first-order lag + rate limit'},
            'ramp_rate': {'value': rate, 'identifiable': rate_limited, 'ci95': ci[1] if rate_limited else None,
                          'method': 'same fit' + ('' if rate_limited else
                                                  ' -- NOT identifiable: no command step large enough to '
                                                  'saturate the rate (|u - p| < rate·τ)')},
            'r2': r2, 'rmse_pa': float(np.sqrt(np.mean(err ** 2))), 'max_abs_error_pa': float(np.max(np.abs(err))),
            'samples': int(t_p.size), 'initial_guess': {'time_constant': tau0, 'ramp_rate': rate0}}


def _log_param_ci95(sol, n: int) -> list:
    """95 % intervals of least-squares parameters fitted as logarithms: x ± 1.96·σ with
    cov = s²(JᵀJ)⁻¹ (Gauss-Newton), s² the residual variance; exp of the bounds.
    (Samples of a lag are correlated, so this is a lower bound on the true spread.)"""
    try:
        J = np.asarray(sol.jac, float)
        dof = max(n - J.shape[1], 1)
        s2 = 2.0 * float(sol.cost) / dof
        cov = np.linalg.pinv(J.T @ J) * s2
        sd = np.sqrt(np.clip(np.diag(cov), 0.0, None))
        return [[math.exp(x - 1.96 * d), math.exp(x + 1.96 * d)] for x, d in zip(sol.x, sd)]
    except (ValueError, np.linalg.LinAlgError, OverflowError):
        return [None] * len(sol.x)


def ci95(r: dict):
    """95 % interval of one identified value, or None when the method gives none:
    the mean over sweep levels (Student t, n−1), a regression slope (t, n−2), or an
    interval the fit already carries."""
    from scipy.stats import t as student
    if r.get('value') is None:
        return None
    if r.get('ci95') is not None:
        return [float(x) for x in r['ci95']]
    if 'per_level' in r and r.get('n_levels', 0) > 1:
        half = float(student.ppf(0.975, r['n_levels'] - 1)) * r['std'] / math.sqrt(r['n_levels'])
        return [r['value'] - half, r['value'] + half]
    if r.get('slope_stderr') is not None and r.get('n', 0) > 2:
        half = float(student.ppf(0.975, r['n'] - 2)) * r['slope_stderr']
        return [r['value'] - half, r['value'] + half]
    return None


def regulator_from_bag(bag) -> dict:
    cmd = pressure_signal(bag, 'pressure_cmd')
    meas = pressure_signal(bag, 'pressure')
    if cmd is None or meas is None:
        raise IdentifyError('the regulator fit needs both pressure_cmd and pressure topics')
    return identify_regulator(cmd[0], cmd[1], meas[0], meas[1])


# ---------------------------------------------------------------------------- output
def _g(x) -> str:
    return repr(float(x))


def params_yaml(name: str, base, base_name: str, identified: dict, regulator: dict | None, sources: dict) -> str:
    """A free_params.yaml-schema document with one set (free_sim.params_file checks it):
    the identified values, the regulator's lag as ``regulator_time_constant`` (and
    ``regulator_ramp_rate`` when the data saturated the rate) which the simulator reads
    from the same set, and ``provenance`` (source bags, base set, date, per value: method,
    fit quality, residual and 95 % interval).  Fit quality is also the comment next to
    each value.  A value the data does not determine is ``null`` with the reason and the
    data that would determine it (``undetermined:``): the file is refused until it is given."""
    now = _dt.datetime.now(_dt.timezone.utc)
    if base is None:   # only the regulator was identified
        lines = [f'# Regulator identified by `./free identify` on {now:%Y-%m-%d %H:%M} UTC.']
        lines += [f'#   {k}: {v}' for k, v in sources.items()]
        return '\n'.join(lines) + '\n' + _regulator_yaml(regulator)
    d = base.to_dict()
    comments = {k: f'from base set {base_name}' for k in d}
    undetermined = {}
    fits = {}
    for key in ('k_e', 'k_t', 'c_e', 'c_t'):
        r = identified.get(key)
        if r is None:
            continue
        d[key] = r['value']
        comments[key] = r['quality']
        fits[key] = {'value': r['value'], 'ci95': ci95(r), 'method': r.get('method', ''), 'quality': r['quality']}
        for q in ('r2', 'std', 'cv_pct', 'n_levels', 'slope_stderr'):
            if r.get(q) is not None:
                fits[key][q] = r[q]
        if r.get('undetermined'):
            undetermined[key] = r['undetermined']
            comments[key] = f'UNDETERMINED: {r["undetermined"]["reason"]}; needs: {r["undetermined"]["needs"]}'
    if regulator:
        d['regulator_time_constant'] = regulator['time_constant']['value']
        rq = (f'regulator fit: R² {regulator["r2"]:.5f}, RMSE {regulator["rmse_pa"]:.3g} Pa over '
              f'{regulator["samples"]} samples')
        comments['regulator_time_constant'] = rq
        fits['regulator_time_constant'] = {'value': regulator['time_constant']['value'],
                                           'ci95': regulator['time_constant'].get('ci95'),
                                           'r2': regulator['r2'], 'rmse_pa': regulator['rmse_pa'],
                                           'method': regulator['time_constant']['method']}
        if regulator['ramp_rate'].get('identifiable', True):
            d['regulator_ramp_rate'] = regulator['ramp_rate']['value']
            comments['regulator_ramp_rate'] = rq
            fits['regulator_ramp_rate'] = {'value': regulator['ramp_rate']['value'],
                                           'ci95': regulator['ramp_rate'].get('ci95'),
                                           'method': regulator['ramp_rate']['method']}
    prov = {'tool': 'free identify', 'date': now.isoformat(timespec='seconds'), 'base_set': base_name,
            'sources': dict(sources), 'fits': fits,
            'not_identified': [k for k in ('k_e', 'k_t', 'c_e', 'c_t', 'regulator_time_constant')
                               if k not in fits],
            'regulator_dead_time': 'not identified (the regulator fit has no dead time term)'}
    lines = [f'# FREE parameters identified by `./free identify` on {now:%Y-%m-%d %H:%M} UTC.',
             f'# Base set (values not identified): {base_name}.  Sources:']
    lines += [f'#   {k}: {v}' for k, v in sources.items()]
    lines += ['# Use: ./free experiment NAME --params THIS_FILE (docs/experiments.md); the fit quality',
              '# of each identified value is the comment next to it, provenance has the 95 % intervals',
              '# (identify.json has all details).', '',
              'parameter_sets:', f'  {name}:',
              f'    description: "identified {now.date().isoformat()} from {", ".join(sources)}"']
    for key, v in d.items():
        val = 'null' if v is None else _g(math.degrees(v)) if key == 'winding_angle' else _g(v)
        k = 'winding_angle_deg' if key == 'winding_angle' else key
        entry = f'    {k}: {val}'
        lines.append(f'{entry:<45} # {comments[key]}')
    import yaml
    lines.append('    provenance:')
    lines += ['      ' + ln for ln in yaml.safe_dump(_plain(prov), sort_keys=False, allow_unicode=True,
                                                      width=1000).splitlines()]
    if undetermined:     # machine-readable: what is unknown, why, and what data would determine it
        lines += ['', '# Parameters this data does not determine (null above): why, and what would.', 'undetermined:']
        for key, u in undetermined.items():
            lines += [f'  {key}:', f'    reason: {json.dumps(u["reason"], ensure_ascii=False)}',
                      f'    needs: {json.dumps(u["needs"], ensure_ascii=False)}']
    return '\n'.join(lines) + '\n'


def _plain(v):
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.generic):
        v = v.item()
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _regulator_yaml(regulator: dict) -> str:
    lines = ['', '# free_sim.regulator.RegulatorModel keyword arguments (pressure_cmd -> pressure fit)',
             'regulator:']
    for key in ('time_constant', 'ramp_rate'):
        r = regulator[key]
        q = f'R² {regulator["r2"]:.5f}, RMSE {regulator["rmse_pa"]:.3g} Pa over {regulator["samples"]} samples'
        if key == 'ramp_rate' and not r.get('identifiable', True):
            q += ' -- NOT identifiable from this data (no rate-limited step)'
        entry = f'  {key}: {_g(r["value"])}'
        lines.append(f'{entry:<46}# {q}')
    return '\n'.join(lines) + '\n'


def _quality(key: str, r: dict) -> str:
    if 'per_level' in r:
        return (f'sweep: mean of {r["n_levels"]} levels, std {r["std"]:.4g} (CV {r["cv_pct"]:.2f} %), '
                f'least squares {r["least_squares"]:.6g}')
    if 'slope_stderr' in r:
        return f'loading regression: R² {r["r2"]:.5f}, slope stderr {r["slope_stderr"]:.3g}, n={r["n"]}'
    if 'log_decrement' in r:
        ld = r['log_decrement']
        s = (f'log decrement: ζ={ld["zeta"]:.4g} over {ld["n_peaks"]} peaks '
             f'(ln-amplitude R² {ld["ln_amplitude_r2"]:.4f})')
        if 'fit' in r:
            s += f'; damped fit ζ={r["fit"]["zeta"]:.4g}, R² {r["fit"]["r2"]:.5f}'
        return s
    return r.get('method', '')


def identify(base_params, base_name: str = 'base', loading=None, sweep=None, vibration=None, regulator=None,
             window=None, name: str = 'identified') -> dict:
    """Run the chosen identifications; returns {'identified': {...}, 'yaml': text, ...}."""
    result = {'base': base_name, 'sources': {}, 'identified': {}, 'details': {}, 'notes': []}
    ident = result['identified']
    if loading is not None:
        data = load_loading_csv(loading) if not isinstance(loading, dict) else loading
        st = static_stiffness(data)
        result['details']['static_loading'] = st
        result['sources']['static loading'] = str(loading) if not isinstance(loading, dict) else 'data'
        for k, v in st.items():
            ident[k] = dict(v)
    if sweep is not None:
        bag = read_bag(find_bag(sweep)) if not hasattr(sweep, 'topic') else sweep
        sw = stiffness_from_sweep(bag, base_params)
        result['details']['sweep'] = sw
        result['sources']['static sweep'] = str(getattr(bag, 'path', sweep))
        from free_analysis.sweep import rejected_lines
        result['notes'] += [f'sweep: {x}' for x in rejected_lines(sw['sweep'])]
        for k in ('k_e', 'k_t'):
            if k in sw:   # the pressurised value represents the FREE (thesis Sec. 6.1)
                ident[k] = dict(sw[k])
    if vibration is not None:
        bag = read_bag(find_bag(vibration)) if not hasattr(vibration, 'topic') else vibration
        dm = damping_from_bag(bag, base_params, window)
        result['details']['vibration'] = dm
        result['sources']['free vibration'] = str(getattr(bag, 'path', vibration))
        for k in ('c_e', 'c_t'):
            if k in dm:
                ident[k] = dict(dm[k])
    reg = None
    if regulator is not None:
        bag = read_bag(find_bag(regulator)) if not hasattr(regulator, 'topic') else regulator
        reg = regulator_from_bag(bag)
        result['details']['regulator'] = reg
        result['sources']['regulator step response'] = str(getattr(bag, 'path', regulator))
        result['regulator'] = {'time_constant': reg['time_constant']['value'], 'ramp_rate': reg['ramp_rate']['value']}
    for k, r in ident.items():
        r['quality'] = _quality(k, r)
    if not ident and reg is None:
        raise IdentifyError('nothing identified: give --loading, --sweep, --vibration and/or --regulator')
    if ident and base_params is None:
        raise IdentifyError('FREE parameters need a base parameter set (geometry, mass): give --params')
    result['yaml'] = params_yaml(name, base_params, base_name, ident, reg, result['sources'])
    result['name'] = name
    if base_params is not None and not any(r.get('undetermined') for r in ident.values()):
        from free_sim.params_file import check_file  # what --params will accept: say it if not
        try:
            check_file('identified parameters', name, text=result['yaml'])
        except ValueError as exc:
            result['notes'].append(f'the written set will be refused by --params: {exc}')
    return result


def _check_bag_arg(flag: str, value) -> None:
    """A bag/run argument that names no file: say so; for ``--regulator`` a word that is not a
    path was meant as a regulator name (``./free experiment --regulator NAME`` takes one):
    say whether it is a known regulator model and list the known ones."""
    if value is None or Path(value).exists():
        return
    if flag == '--regulator' and os.sep not in str(value) and not str(value).endswith(('.mcap', '.db3')):
        from free_sim.regulator import PROFILES
        known = ', '.join(PROFILES)
        what = (f'{value!r} is a regulator model (known: {known}), not a bag' if value in PROFILES
                else f'unknown regulator {value!r} (known regulator models: {known})')
        raise IdentifyError(f'--regulator {value}: {what}; --regulator takes the bag or run directory of a '
                            'regulator step response (pressure_cmd and pressure); a regulator model is chosen '
                            'with ./free experiment --regulator NAME')
    raise IdentifyError(f'{flag} {value}: no such bag or run directory')


def _base_params(spec, bags) -> tuple:
    from free_analysis.validate import resolve_params
    if spec:
        fp, src = resolve_params(spec)
        return fp, str(spec)
    for b in bags:
        if b is None:
            continue
        try:
            bag = read_bag(find_bag(b), topics=[])
            name = bag.meta.get('params_set') if isinstance(bag.meta, dict) else None
        except BagError:
            name = None
        if name:
            fp, _ = resolve_params(name)
            return fp, name
    raise IdentifyError('no base parameter set (geometry, mass): give --params NAME_OR_YAML')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free identify', description=__doc__.split('\n')[0])
    ap.add_argument('--loading', help='CSV of a static loading experiment (Fig. 6.7)')
    ap.add_argument('--sweep', help='bag/run of a static pressure sweep (Fig. 6.8)')
    ap.add_argument('--vibration', help='bag/run with a free vibration (Fig. 6.9)')
    ap.add_argument('--window', nargs=2, type=float, metavar=('T0', 'T1'),
                    help='free-vibration window, experiment time s (default: after the last vent)')
    ap.add_argument('--regulator', help='bag/run with pressure_cmd and pressure (a regulator step response; '
                    'not a regulator model name: those are for ./free experiment --regulator)')
    ap.add_argument('--params', help='base parameter set for geometry/mass (name, FILE.yaml, FILE.yaml:SET); '
                                     'default: the bag metadata')
    ap.add_argument('--name', default='identified', help='name of the parameter set written')
    ap.add_argument('-o', '--out', help='output YAML (default: identified_params.yaml next to the first bag)')
    ap.add_argument('--json', action='store_true', help='print the details as JSON')
    a = ap.parse_args(argv)
    try:
        for flag, value in (('--sweep', a.sweep), ('--vibration', a.vibration), ('--regulator', a.regulator)):
            _check_bag_arg(flag, value)
        try:
            base, base_name = _base_params(a.params, [a.sweep, a.vibration, a.regulator])
        except IdentifyError:
            if a.params or a.loading or a.sweep or a.vibration:
                raise
            base, base_name = None, 'none'   # the regulator alone needs no FREE parameters
        res = identify(base, base_name, a.loading, a.sweep, a.vibration, a.regulator,
                       tuple(a.window) if a.window else None, a.name)
    except (IdentifyError, BagError, OSError, ValueError, KeyError) as exc:
        print(f'identify: {exc}', file=sys.stderr)
        return 1
    first = next((x for x in (a.sweep, a.vibration, a.regulator) if x), None)
    if a.out:
        out = Path(a.out)
    elif first:
        from free_analysis.report import output_dir
        out = output_dir(first) / 'identified_params.yaml'
    else:
        out = Path('identified_params.yaml')
    from free_analysis.bag.atomic import atomic_output
    from free_analysis.report import clean_json
    details = {k: v for k, v in res.items() if k != 'yaml'}
    side = out.with_name(out.stem + '.json')
    side_existed = side.exists()
    wrote_side = False
    try:   # whole files or none (a full / unwritable disk leaves no truncated YAML behind)
        out.parent.mkdir(parents=True, exist_ok=True)
        with atomic_output(side, encoding='utf-8') as fh:
            fh.write(json.dumps(clean_json(details), indent=1, allow_nan=False) + '\n')
        wrote_side = True
        with atomic_output(out, encoding='utf-8') as fh:
            fh.write(res['yaml'])
    except OSError as exc:
        if wrote_side and not side_existed:   # no details file without its parameter file
            side.unlink(missing_ok=True)
        print(f'identify: {exc}', file=sys.stderr)
        return 1
    if a.json:
        from free_analysis.report import clean_json
        print(json.dumps(clean_json(details), indent=1))
    else:
        for line in res.get('notes') or []:
            print(line)
        for k, r in res['identified'].items():
            if r.get('undetermined'):
                u = r['undetermined']
                print(f'{k:<4} = undetermined   ({u["reason"]}; needs: {u["needs"]})')
            else:
                print(f'{k:<4} = {r["value"]:.6g}   ({r["quality"]})')
        if 'regulator' in res:
            reg = res['details']['regulator']
            print(f'regulator: time_constant = {reg["time_constant"]["value"]:.4g} s, '
                  f'ramp_rate = {reg["ramp_rate"]["value"]:.4g} Pa/s (R² {reg["r2"]:.4f})')
        print(f'wrote {out} (set {a.name!r}) and {out.with_name(out.stem + ".json")}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
