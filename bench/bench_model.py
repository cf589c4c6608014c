#!/usr/bin/env python3
"""Benchmark of free_sim.model.FreeModel.step on the thesis Fig. 6.16 scenario.

Closed loop in pure Python at 500 Hz (2 ms ZOH step), 9 s: PI controller with the
Fig. 6.16 gains (App. A PID.m: Kp = 0.6·17236.9, Ki = 5.5·17236.9 Pa/rad(/s), output
clamped to [0, 10 psi]) -> RegulatorModel('enfield_tr') -> FreeModel (thesis_sec6_2_40deg),
set-points 50°, 20°, 80° for 3 s each.  Only FreeModel.step is timed for the real-time
factor; regulator and IMU costs are reported separately.  The same ZOH pressure sequence
is then replayed with one solve_ivp call per step (the slow alternative) and with a tight
DOP853 reference to compare accuracy.

    ./free bench model
    .venv/bin/python bench/bench_model.py [--dt 0.002] [--t-end 9] [--json]
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import statistics
import sys
import time

try:
    from free_sim.model import PSI, FreeModel, load_parameter_set
except ImportError:  # running from a source checkout without the colcon install sourced
    sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))),
                                    'src', 'free_sim'))
    from free_sim.model import PSI, FreeModel, load_parameter_set
from free_sim.imu_model import ImuModel
from free_sim.model import accelerations
from free_sim.regulator import RegulatorModel

KP = 0.6 * 17236.9      # Pa/rad, Fig. 6.16 / App. A PID.m
KI = 5.5 * 17236.9      # Pa/(rad·s)
P_MAX = 10 * PSI
SETPOINTS_DEG = (50.0, 20.0, 80.0)   # App. A PID.m phi_f1..3, inc = 9 s


def machine_info() -> dict:
    model = 'unknown'
    try:
        with open('/proc/cpuinfo', encoding='utf-8') as fh:
            for line in fh:
                if line.startswith('model name'):
                    model = line.split(':', 1)[1].strip()
                    break
    except OSError:
        pass
    return {'nproc': os.cpu_count(), 'cpu_model': model,
            'python': platform.python_version(), 'implementation': platform.python_implementation(),
            'loadavg': os.getloadavg() if hasattr(os, 'getloadavg') else None}


def _percentile(sorted_vals, q):
    if not sorted_vals:
        return float('nan')
    k = min(len(sorted_vals) - 1, max(0, int(math.ceil(q / 100.0 * len(sorted_vals))) - 1))
    return sorted_vals[k]


def _closed_loop(params, dt, t_end, max_substep, regulator):
    model = FreeModel(params, max_substep=max_substep)
    reg = RegulatorModel.from_profile(regulator)
    n = int(round(t_end / dt))
    seg = n / len(SETPOINTS_DEG)
    integ = 0.0
    step_ns, pressures, phis = [], [], []
    ns = time.perf_counter_ns
    gc.collect()
    for k in range(n):
        sp = math.radians(SETPOINTS_DEG[min(int(k / seg), len(SETPOINTS_DEG) - 1)])
        e = sp - model.state[1]
        integ += e * dt
        u = min(max(KP * e + KI * integ, 0.0), P_MAX)
        p = reg.step(u, dt)
        t0 = ns()
        y = model.step(p, dt)
        step_ns.append(ns() - t0)
        pressures.append(p)
        phis.append(y[1])
    return step_ns, pressures, phis, model


def _replay_ivp(params, pressures, dt, method, rtol, atol):
    """One solve_ivp call per ZOH step (what a naive simulator node would do)."""
    import numpy as np
    from scipy.integrate import solve_ivp

    p = params

    def rhs(t, y, P):
        a, b = accelerations(p, y[0], y[1], y[2], y[3], P)
        return (y[2], y[3], a, b)

    y = np.zeros(4)
    phis, times = [], []
    ns = time.perf_counter_ns
    for P in pressures:
        t0 = ns()
        sol = solve_ivp(rhs, (0.0, dt), y, method=method, rtol=rtol, atol=atol, args=(P,))
        y = sol.y[:, -1]
        times.append(ns() - t0)
        phis.append(y[1])
    return times, phis


def _cost_us(fn, n=2000):
    t0 = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t0) / n * 1e6


def run(dt: float = 0.002, t_end: float = 9.0, max_substep: float = 1e-4,
        regulator: str = 'enfield_tr', params_set: str = 'thesis_sec6_2_40deg',
        compare_ivp: bool = True, repeat: int = 3) -> dict:
    """Run the benchmark; return a dict of figures (also printed by ``main``).

    The closed loop is run ``repeat`` times (the machine is shared): the real-time factor
    is reported for the best run (timeit practice) and for every run; the µs distribution
    pools all runs.
    """
    params = load_parameter_set(params_set)
    runs = [_closed_loop(params, dt, t_end, max_substep, regulator) for _ in range(max(1, repeat))]
    totals = [sum(r[0]) * 1e-9 for r in runs]
    best = min(range(len(runs)), key=totals.__getitem__)
    step_ns, pressures, phis, model = runs[best]
    us = sorted(x / 1000.0 for r in runs for x in r[0])
    total_s = totals[best]
    n = len(step_ns)
    seg = n // len(SETPOINTS_DEG)
    res = {
        'machine': machine_info(),
        'scenario': f'Fig. 6.16 PI closed loop, {params_set}, regulator {regulator}',
        'dt_s': dt, 't_end_s': t_end, 'steps': n, 'max_substep_s': max_substep,
        'substeps_per_step': math.ceil(dt / max_substep - 1e-9),
        'real_time_factor': (n * dt) / total_s,
        'real_time_factor_all_runs': [(n * dt) / t for t in totals],
        'real_time_factor_from_median': dt * 1e6 / statistics.median(us),
        'step_us_mean': total_s / n * 1e6,
        'step_us_median': statistics.median(us),
        'step_us_p99': _percentile(us, 99.0),
        'step_us_max': us[-1],
        'phi_end_of_segment_deg': [math.degrees(phis[(i + 1) * seg - 1])
                                   for i in range(len(SETPOINTS_DEG))],
        'setpoints_deg': list(SETPOINTS_DEG),
        'pressure_max_psi': max(pressures) / PSI,
    }
    reg = RegulatorModel.from_profile('enfield_tr')
    imu = ImuModel('bno055', seed=0)
    res['regulator_step_us'] = _cost_us(lambda: reg.step(3 * PSI, dt))
    res['imu_measure_us'] = _cost_us(lambda: imu.measure(0.5, 1.0, 0.1, 2.0, dt))
    res['last_accelerations_us'] = _cost_us(lambda: model.last_accelerations)
    if compare_ivp:
        ivp_ns, ivp_phi = _replay_ivp(params, pressures, dt, 'RK45', 1e-6, 1e-9)
        ivp_us = sorted(x / 1000.0 for x in ivp_ns)
        _, ref_phi = _replay_ivp(params, pressures, dt, 'DOP853', 1e-11, 1e-14)
        res.update({
            'solve_ivp_method': 'RK45 rtol=1e-6 atol=1e-9, one call per step',
            'solve_ivp_step_us_median': statistics.median(ivp_us),
            'solve_ivp_step_us_p99': _percentile(ivp_us, 99.0),
            'solve_ivp_real_time_factor': (n * dt) / (sum(ivp_ns) * 1e-9),
            'max_abs_phi_error_rk4_rad': max(abs(a - b) for a, b in zip(phis, ref_phi)),
            'max_abs_phi_error_solve_ivp_rad': max(abs(a - b) for a, b in zip(ivp_phi, ref_phi)),
        })
    return res


def _print(res: dict) -> None:
    m = res['machine']
    print(f"machine: {m['nproc']} CPU(s), {m['cpu_model']}, {m['implementation']} {m['python']}, "
          f"loadavg {m['loadavg']}")
    print(f"scenario: {res['scenario']}")
    print(f"  {res['steps']} steps of {res['dt_s'] * 1e3:g} ms ({res['substeps_per_step']} RK4 "
          f"substeps of <= {res['max_substep_s'] * 1e6:g} us each)")
    print(f"FreeModel.step: real-time factor {res['real_time_factor']:.1f}x (best of "
          f"{len(res['real_time_factor_all_runs'])} runs: "
          + ', '.join(f'{x:.1f}x' for x in res['real_time_factor_all_runs'])
          + f"; {res['real_time_factor_from_median']:.1f}x from the median step)")
    print(f"  per step: median {res['step_us_median']:.1f} us, p99 {res['step_us_p99']:.1f} us, "
          f"max {res['step_us_max']:.1f} us, mean (best run) {res['step_us_mean']:.1f} us")
    print('  tracking: ' + ', '.join(f'{sp:g}° -> {phi:.3f}°' for sp, phi in
                                     zip(res['setpoints_deg'], res['phi_end_of_segment_deg']))
          + f"  (max pressure {res['pressure_max_psi']:.2f} psi)")
    print(f"  other per-call costs: RegulatorModel.step {res['regulator_step_us']:.2f} us, "
          f"ImuModel.measure {res['imu_measure_us']:.2f} us, "
          f"last_accelerations {res['last_accelerations_us']:.2f} us")
    if 'solve_ivp_step_us_median' in res:
        print(f"solve_ivp per step ({res['solve_ivp_method']}): median "
              f"{res['solve_ivp_step_us_median']:.1f} us, "
              f"p99 {res['solve_ivp_step_us_p99']:.1f} us, "
              f"real-time factor {res['solve_ivp_real_time_factor']:.1f}x")
        print(f"  max |phi - DOP853 reference|: RK4 {res['max_abs_phi_error_rk4_rad']:.2e} rad, "
              f"solve_ivp RK45 {res['max_abs_phi_error_solve_ivp_rad']:.2e} rad")
    verdict = 'OK' if res['real_time_factor'] >= 50 else 'BELOW TARGET'
    print(f"target >= 50x real time: {verdict}")


def _figures(res: dict, repeat: int) -> None:
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _common import figure
    figure('model.rtf', f'pure-Python FREE model, Fig. 6.16 PI closed loop at 500 Hz (best of {repeat})',
           res['real_time_factor'], '× real time', digits=1, target=('>=', 50))
    figure('model.step_us_median', 'FreeModel.step, median per 2 ms step', res['step_us_median'], 'µs', digits=1)
    if 'solve_ivp_real_time_factor' in res:
        figure('model.solve_ivp_rtf', 'scipy solve_ivp RK45, one call per step', res['solve_ivp_real_time_factor'],
               '× real time', digits=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--dt', type=float, default=0.002, help='ZOH step, s (default 0.002 = 500 Hz)')
    ap.add_argument('--t-end', type=float, default=9.0, help='simulated time, s (default 9)')
    ap.add_argument('--max-substep', type=float, default=1e-4, help='RK4 substep bound, s')
    ap.add_argument('--regulator', default='enfield_tr', choices=RegulatorModel.profiles())
    ap.add_argument('--repeat', type=int, default=3, help='closed-loop repetitions (default 3)')
    ap.add_argument('--no-ivp', action='store_true', help='skip the solve_ivp comparison')
    ap.add_argument('--json', action='store_true', help='print the result dict as JSON')
    a = ap.parse_args(argv)
    res = run(dt=a.dt, t_end=a.t_end, max_substep=a.max_substep, regulator=a.regulator,
              compare_ivp=not a.no_ivp, repeat=a.repeat)
    if a.json:
        print(json.dumps(res, indent=2))
    else:
        _print(res)
        _figures(res, a.repeat)
    return 0


if __name__ == '__main__':
    sys.exit(main())
