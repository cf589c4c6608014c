"""``./free tune``: the command line of the tuning tools (see :func:`main`)."""
from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

from free_control.pid import DEFAULT_OUTPUT_MAX, PSI, AntiWindup, PidGains
from free_control.tuning.discrete import max_stable_period
from free_control.tuning.linear_step import TABLE_HEADER, analyze_step
from free_control.tuning.plant import (
    GAIN_NAMES,
    THESIS_GAINS,
    _gains,
    characteristic_polynomial,
    closed_loop_poles,
    rotation_plant,
)
from free_control.tuning.plots import plot_linear_steps, plot_nonlinear, plot_root_locus
from free_control.tuning.robust import (
    POINT_HEADER,
    RangeRequirement,
    check_range,
    operating_points,
    stand_ins_for,
)
from free_control.tuning.root_locus import root_locus
from free_control.tuning.search import search_gains
from free_control.tuning.verify import NL_HEADER, verify_nonlinear


def _build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog='free tune',
        description='Root loci, linear step analysis, gain search and nonlinear check of the '
                    'FREE rotation PID (thesis Sec. 3.2).')
    ap.add_argument('--params', required=True,
                    help='FREE parameter set name (free_sim config/free_params.yaml)')
    ap.add_argument('--params-file', default=None,
                    help='YAML file with parameter_sets (default: free_sim\'s)')
    ap.add_argument('--kp', type=float, help='Pa/rad (default: the thesis gains for the set)')
    ap.add_argument('--ki', type=float, help='Pa/(rad s)')
    ap.add_argument('--kd', type=float, help='Pa s/rad')
    ap.add_argument('--root-locus', choices=('kp', 'ki', 'kd', 'all'), help='root locus for one gain')
    ap.add_argument('--gain-range', type=float, nargs=2, metavar=('MIN', 'MAX'),
                    help='root-locus gain range (log-spaced, plus 0)')
    ap.add_argument('--search', action='store_true', help='search the fastest gains without overshoot')
    ap.add_argument('--step-deg', type=float, default=25.0, help='step size for analysis/search (deg)')
    ap.add_argument('--p-max-psi', type=float, default=DEFAULT_OUTPUT_MAX / PSI,
                    help='pressure limit (psi), default 10')
    ap.add_argument('--overshoot-tol', type=float, default=0.1, help='max overshoot for "no overshoot" (%%)')
    ap.add_argument('--kp-range', type=float, nargs=3, metavar=('MIN', 'MAX', 'N'), default=(1e2, 1e6, 41))
    ap.add_argument('--ki-range', type=float, nargs=3, metavar=('MIN', 'MAX', 'N'), default=(1e3, 1e8, 51))
    ap.add_argument('--kd-values', type=float, nargs='+', default=[0.0])
    ap.add_argument('--control-period', type=float, default=None,
                    help='search: require the sampled loop to be stable at this period (s); '
                         'default: --dt; 0 disables')
    ap.add_argument('--min-damping', type=float, default=0.0,
                    help='search: minimum damping ratio of every closed-loop pole (default off)')
    ap.add_argument('--check', action='store_true',
                    help='verify the gains (searched ones with --search) in the nonlinear model; '
                         'exit 1 if a step overshoots by more than the band or does not settle')
    ap.add_argument('--setpoints-deg', type=float, nargs='+', default=None,
                    help='set-points for --check (deg, FREE coordinates; default: one step of '
                         '--step-deg in the direction pressure rotates the FREE)')
    ap.add_argument('--hold', type=float, default=3.0, help='seconds per set-point in --check')
    ap.add_argument('--band-deg', type=float, default=1.0, help='settling band for --check (deg)')
    ap.add_argument('--dt', type=float, default=1e-3, help='control period for --check (s)')
    ap.add_argument('--trajectory-time', type=float, default=None,
                    help='--check with cubic trajectories (Eq. 3.29) of this duration')
    ap.add_argument('--anti-windup', default=AntiWindup.CONDITIONAL.value,
                    choices=[a.value for a in AntiWindup])
    ap.add_argument('--out', default=None, help='directory for PNG plots')
    g = ap.add_argument_group('stability over the operating range with the stand-ins (free_control.tuning.robust)')
    g.add_argument('--sensor', default='lockstep', choices=['lockstep', 'ideal', 'bno055', 'razor', 'vmu931'],
                   help='sensor sampling: lockstep (one IMU sample per control period, the simulator in '
                        'lockstep; default) or an IMU profile\'s output rate (free_sim.imu_model, as on the rig)')
    g.add_argument('--sensor-latency', type=float, default=0.0, help='sensor latency, s (default 0)')
    g.add_argument('--regulator', default=None, choices=['enfield_tr', 'ideal'],
                   help='regulator stand-in (free_sim.regulator): its lag enters the range check, the '
                        'search and the in-process --check (default enfield_tr, as the simulator)')
    g.add_argument('--regulator-dead-time', type=float, default=0.0, help='regulator dead time, s (default 0)')
    g.add_argument('--range-deg', type=float, nargs=2, metavar=('LO', 'HI'), default=None,
                   help='rotations the loop must be stable over (deg, FREE coordinates; default: rest to '
                        'the set-points of --check, or to the --step-deg step)')
    g.add_argument('--range-points', type=int, default=5,
                   help='operating points over the range, both extremes included (default 5)')
    g.add_argument('--min-gain-margin', type=float, default=2.0, help='required gain margin, factor (default 2 = 6 dB)')
    g.add_argument('--min-phase-margin', type=float, default=45.0, help='required phase margin, deg (default 45)')
    return ap


build_parser = _build_parser


def main(argv=None) -> int:
    ap = _build_parser()
    try:
        args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    return run(args)


def run(args, extra_check=None) -> int:
    """Run the CLI on parsed ``args`` (from :func:`build_parser`, possibly extended).

    ``extra_check``: see :func:`_run`.  free_bringup's ``./free tune`` front end passes its
    ``--check-lockstep`` (the real lockstep graph) this way, so this package never imports
    free_bringup, which depends on it."""
    try:
        return _run(args, extra_check)
    except (KeyError, ValueError, FileNotFoundError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        print(f'free tune: error: {msg}', file=sys.stderr)
        return 2


def _run(args, extra_check=None) -> int:
    """The CLI.  ``extra_check(params, gains, setpoints, nonlinear, args) -> rc``, if given,
    runs after the in-process nonlinear check (which it implies) with the same gains and
    set-points, e.g. the same check through the real lockstep graph."""
    from free_sim.params import load_parameter_set
    p = load_parameter_set(args.params, args.params_file)
    pl = rotation_plant(p)
    defaults = THESIS_GAINS.get(args.params)
    given = (args.kp, args.ki, args.kd)
    if defaults is None and (args.kp is None or args.ki is None):
        raise ValueError(f'no thesis gains known for {args.params!r}: give --kp and --ki')
    kp, ki, kd = (g if g is not None else (defaults[i] if defaults else 0.0) for i, g in enumerate(given))
    kp, ki, kd = _gains(kp, ki, kd)
    if not args.p_max_psi > 0:
        raise ValueError('--p-max-psi must be > 0')
    if not 0.0 < abs(args.step_deg) < 360.0:
        raise ValueError('--step-deg must be non-zero and below 360')
    p_max = args.p_max_psi * PSI
    step = math.radians(abs(args.step_deg))
    out = args.out
    if out:
        os.makedirs(out, exist_ok=True)
    sps = ([math.radians(v) for v in args.setpoints_deg] if args.setpoints_deg else [pl.sign * step])
    if args.range_deg:
        phi_range = tuple(math.radians(v) for v in args.range_deg)
    else:
        phi_range = (min([0.0] + sps), max([0.0] + sps))
    if args.range_points < 1:
        raise ValueError('--range-points must be >= 1')
    for name in ('sensor_latency', 'regulator_dead_time'):
        v = getattr(args, name)
        if not (math.isfinite(v) and v >= 0):
            raise ValueError(f'--{name.replace("_", "-")} must be >= 0 s')
    if not (args.dt > 0 and math.isfinite(args.dt)):
        raise ValueError('--dt must be > 0')
    if args.regulator is None:
        args.regulator = 'enfield_tr'
    stand_ins = stand_ins_for(args.dt, args.sensor, args.regulator, args.sensor_latency)
    if args.regulator_dead_time:
        import dataclasses
        stand_ins = dataclasses.replace(stand_ins, regulator_dead_time=args.regulator_dead_time)
    points = operating_points(p, phi_range, args.range_points)
    requirement = RangeRequirement(stand_ins, points, args.min_gain_margin, args.min_phase_margin,
                                   args.overshoot_tol)

    print(f'parameter set {args.params}: Gamma = {math.degrees(p.winding_angle):.1f} deg '
          f'({"left" if pl.sign > 0 else "right"}-handed: pressure rotates phi '
          f'{"positively" if pl.sign > 0 else "negatively"}), L = {p.length:.3g} m, R = {p.radius:.3g} m')
    print(f'  I_l = {pl.inertia:.4g} kg m^2, c_t = {pl.damping:.4g} N m s/rad, k_t = {pl.stiffness:.4g} '
          f'N m/rad, |C2| = {pl.actuated_gain:.4g} m^3 (Eq. 3.19)')
    print(f'  characteristic polynomial (actuated coordinate, Eq. 3.21): '
          f'{np.array2string(characteristic_polynomial(pl, kp, ki, kd), precision=5)}')
    a = analyze_step(pl, kp, ki, kd, step)
    print(f'\nlinear closed loop, step {math.degrees(step):.3g} deg, p_max {args.p_max_psi:.3g} psi:')
    print('  poles: ' + ', '.join(f'{z:.5g}' for z in closed_loop_poles(pl, kp, ki, kd)))
    print(TABLE_HEADER)
    print(a.row())
    print(f'  sampled loop (ZOH, as the controller node runs it): stable for control periods below '
          f'{1e3 * max_stable_period(pl, kp, ki, kd):.3g} ms (at phi = 0)')
    if a.stable and a.peak_pressure > p_max:
        print('  note: the linear pressure peak exceeds p_max -> the clamp is active and the '
              'linear result is optimistic')

    if args.root_locus:
        whichs = GAIN_NAMES if args.root_locus == 'all' else (args.root_locus,)
        for which in whichs:
            nominal = {'kp': kp, 'ki': ki, 'kd': kd}[which]
            gains = None
            if args.gain_range:
                lo, hi = args.gain_range
                if not 0 < lo < hi:
                    raise ValueError('--gain-range needs 0 < MIN < MAX')
                gains = np.concatenate([[0.0], np.geomspace(lo, hi, 2000)])
            rl = root_locus(pl, which, gains, kp, ki, kd)
            print(f'\nroot locus for {which} ({", ".join(f"{k}={v:.4g}" for k, v in rl.fixed.items())}):')
            print(f'  open-loop poles {np.array2string(rl.open_loop_poles, precision=4)}, zeros '
                  f'{np.array2string(rl.open_loop_zeros, precision=4)}')
            for sb, kb in rl.break_points:
                print(f'  break point on the real axis at s = {sb:.5g} 1/s for {which} = {kb:.5g}')
            print(f'{which:>12}   closed-loop poles')
            idx = np.unique(np.linspace(0, len(rl.gains) - 1, 13).astype(int))
            for i in idx:
                print(f'{rl.gains[i]:12.5g}   ' + '  '.join(f'{z:.5g}' for z in rl.loci[i]))
            if nominal > 0:
                poles = closed_loop_poles(pl, kp, ki, kd)
                print(f'{nominal:12.5g}*  ' + '  '.join(f'{z:.5g}' for z in poles))
            if out:
                path = plot_root_locus(rl, os.path.join(out, f'root_locus_{which}.png'),
                                       mark={which: nominal} if nominal > 0 else None)
                print(f'  plot: {path}')

    best = None
    if args.search:
        kpr, kir = args.kp_range, args.ki_range
        for name, (lo, hi, n) in (('--kp-range', kpr), ('--ki-range', kir)):
            if not (0 < lo < hi and n >= 2):
                raise ValueError(f'{name} needs 0 < MIN < MAX and N >= 2')
        period = args.dt if args.control_period is None else args.control_period
        if period < 0:
            raise ValueError('--control-period must be >= 0')
        res = search_gains(p, p_max, step, np.geomspace(kpr[0], kpr[1], int(kpr[2])),
                           np.geomspace(kir[0], kir[1], int(kir[2])), args.kd_values,
                           args.overshoot_tol, control_period=period or None,
                           min_damping_ratio=args.min_damping, range_requirement=requirement)
        print(f'\ngain search: {res.evaluated} candidates, {len(res.feasible)} feasible in the linear '
              f'model (stable, overshoot <= {args.overshoot_tol} %, 0 <= P <= {args.p_max_psi:.3g} psi '
              f'for a {math.degrees(step):.3g} deg step'
              + (f', sampled loop stable at {period:g} s' if period else '')
              + (f', damping >= {args.min_damping:g}' if args.min_damping > 0 else '') + ')')
        print(f'  then the fastest of those stable over {_range_text(phi_range, points)} with '
              f'{stand_ins.describe()}: GM >= {args.min_gain_margin:g}, PM >= {args.min_phase_margin:g} deg, '
              f'small-step overshoot <= {args.overshoot_tol} % at every point ({res.range_screened} tried)')
        if res.best is None:
            print('  no feasible gains in the search range')
            return 1
        print(TABLE_HEADER)
        for r in res.feasible[:10]:
            print(r.row())
        best = res.best
        print('  (the table: the fastest in the linear model; the range requirement picks the best below)')
        print(f'best: Kp = {best.kp:.5g} Pa/rad, Ki = {best.ki:.5g} Pa/(rad s), Kd = {best.kd:.5g} Pa s/rad'
              f'  (max stable control period '
              f'{1e3 * max_stable_period(pl, best.kp, best.ki, best.kd):.3g} ms)')
        if out:
            sets = {'best': (best.kp, best.ki, best.kd), 'given': (kp, ki, kd)}
            print('  plot: ' + plot_linear_steps(pl, sets, step, os.path.join(out, 'linear_steps.png')))

    rc = 0
    gk = (best.kp, best.ki, best.kd) if best is not None else (kp, ki, kd)
    rr = (res.range_check if best is not None and res.range_check is not None
          else check_range(p, gk, stand_ins, None, min_gain_margin=args.min_gain_margin,
                           min_phase_margin=args.min_phase_margin, points=points))
    print(f'\nstability over {_range_text(phi_range, points)} (FREE linearised at each point, '
          f'{stand_ins.describe()}; Kp = {gk[0]:.5g}, Ki = {gk[1]:.5g}, Kd = {gk[2]:.5g}):')
    print('  ' + POINT_HEADER)
    for pt in rr.points:
        print('  ' + pt.row())
    unstable = [pt for pt in rr.points if not pt.stable]
    verdict = 'PASS' if rr.passed else ('UNSTABLE at ' + ', '.join(f'{math.degrees(pt.phi):.3g} deg' for pt in unstable)
                                        if unstable else 'FAIL (margins)')
    print(f'range check: {verdict} (every point stable, GM >= {args.min_gain_margin:g}, '
          f'PM >= {args.min_phase_margin:g} deg' + (f', small-step overshoot <= {args.overshoot_tol:g} %'
                                                   if best is not None else '') + ')')
    if args.check or extra_check is not None:
        gains = PidGains(kp=gk[0], ki=gk[1], kd=gk[2], output_max=p_max,
                         anti_windup=AntiWindup(args.anti_windup))
        res_nl = verify_nonlinear(p, gains, sps, dt=args.dt, hold_time=args.hold,
                                  trajectory_time=args.trajectory_time,
                                  band=math.radians(args.band_deg), regulator=args.regulator)
        print(f'\nnonlinear check (FreeModel + regulator {args.regulator} + PidController, dt = {args.dt:g} s, band '
              f'{args.band_deg:g} deg, Kp = {gk[0]:.5g}, Ki = {gk[1]:.5g}, Kd = {gk[2]:.5g}):')
        print(NL_HEADER)
        for m in res_nl.steps:
            print(m.row())
        if res_nl.diverged:
            print(f'  the rotation ran away and left the model domain at {res_nl.diverged}')
        ok = res_nl.passed()
        print('check: ' + ('PASS' if ok else 'FAIL') + ' (every step settles within the band and '
              'overshoots by less than the band)')
        if out:
            print('  plot: ' + plot_nonlinear(res_nl, os.path.join(out, 'nonlinear_check.png'),
                                              f'{args.params}: Kp={gk[0]:.4g} Ki={gk[1]:.4g} Kd={gk[2]:.4g}'))
        rc = 0 if ok and not unstable else 1     # margins below the requirement: reported, not an error
        if extra_check is not None:
            rc = max(rc, int(extra_check(p, gains, sps, res_nl, args) or 0))
    return rc


def _range_text(phi_range, points) -> str:
    return (f'{math.degrees(phi_range[0]):.4g}..{math.degrees(phi_range[1]):.4g} deg ({len(points)} points, '
            f'{points[0][1] / PSI:.3g}..{points[-1][1] / PSI:.3g} psi)')


if __name__ == '__main__':
    sys.exit(main())
