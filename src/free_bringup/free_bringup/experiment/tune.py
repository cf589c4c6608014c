"""``./free tune``: free_control's gain tuning (thesis Sec. 3.2) plus ``--check-lockstep``.

``free_control.tuning`` (root loci, step analysis, gain search, ``--check`` = an in-process
closed loop of FreeModel + PidController) stays free of free_bringup, which depends on it.
This front end adds the check of the gains (the searched ones with ``--search``) against
the *real lockstep graph*: simulator (with its regulator and IMU stand-ins), controller and
recorder as separate processes over DDS, run by the experiment machinery
(:func:`free_bringup.experiment.runner.run_experiment`) and reported from the bag
(:func:`free_analysis.report.report_run`) — the same path as ``./free experiment``.  Both
results are printed side by side.

What the lockstep check adds over the in-process one: the regulator lag/slew
(``enfield_tr``), IMU noise and drift (``bno055`` by default), the controller's own
rotation estimate, zeroing and trajectory handling, and sample-exact lockstep timing.
The control period is the same ``--dt`` (the lockstep sample rate is 1/dt).
"""
from __future__ import annotations

import argparse
import datetime as _dt
import math
import sys
from pathlib import Path
from types import SimpleNamespace

from free_common.units import PSI
from free_control import tuning


def build_parser() -> argparse.ArgumentParser:
    ap = tuning.build_parser()
    g = ap.add_argument_group('lockstep check (the real node graph)')
    g.add_argument('--check-lockstep', action='store_true',
                   help='also run the checked gains through the lockstep graph (simulator + controller + '
                        'recorder processes) and print both checks side by side; implies --check; '
                        'exit 1 if either fails')
    g.add_argument('--lockstep-imu-profile', choices=['ideal', 'bno055', 'razor', 'vmu931'],
                   help='IMU stand-in of the simulator (default: sim.yaml, bno055)')
    g.add_argument('--lockstep-regulator', choices=['ideal', 'enfield_tr'],
                   help='regulator stand-in of the simulator (default: --regulator); also the '
                        'in-process and range checks\' one unless --regulator is given')
    g.add_argument('--lockstep-set', action='append', default=[], metavar='NODE.PARAM=VALUE',
                   help='graph overrides for the lockstep run, as ./free experiment --set')
    g.add_argument('--lockstep-out', metavar='DIR',
                   help='run directory of the lockstep run (default: OUT/lockstep with --out, '
                        'else runs/tune-<params>-<time>)')
    return ap


def lockstep_experiment(params_set: str, gains, setpoints, hold: float, dt: float,
                        trajectory_time: float | None = None):
    """The check as an :class:`~free_bringup.experiment.schedules.Experiment`: each set-point held
    ``hold`` s (steps, or cubic moves of ``trajectory_time``), the gains, rate 1/dt."""
    from free_bringup.experiment.schedules import Experiment, cubic_moves, step_sequence
    sps = [float(x) for x in setpoints]
    if trajectory_time:
        cmds, kind = cubic_moves(sps, hold, float(trajectory_time)), 'trajectory'
    else:
        cmds, kind = step_sequence(sps, hold), 'steps'
    ctl = {'kp': float(gains.kp), 'ki': float(gains.ki), 'kd': float(gains.kd),
           'p_max': float(gains.output_max), 'anti_windup': gains.anti_windup.value}
    return Experiment(name='tune_check', description='gain check through the lockstep graph (./free tune)',
                      kind=kind, params_set=params_set, commands=cmds, duration=hold * len(sps),
                      controller=ctl, setpoints=sps, rate=1.0 / float(dt))


def run_lockstep_check(params_set: str, gains, setpoints, hold: float, dt: float, out: Path,
                       trajectory_time: float | None = None, params_file: str | None = None,
                       imu_profile: str | None = None, regulator: str | None = None,
                       overrides=()) -> tuple[dict, dict]:
    """Run the check through the lockstep graph; returns (report metrics, graph config)."""
    from free_analysis.report import report_run

    from free_bringup.experiment.config import build_config
    from free_bringup.experiment.runner import run_experiment
    exp = lockstep_experiment(params_set, gains, setpoints, hold, dt, trajectory_time)
    sets = list(overrides)
    if params_file:
        sets = [f'simulator.params_file={params_file}', f'controller.params_file={params_file}'] + sets
    args = SimpleNamespace(graph='sim', clock='lockstep', config=None, rate=None, imu_profile=imu_profile,
                           regulator=regulator, set=sets)
    cfg = build_config(exp, args)
    run_experiment(exp, cfg, Path(out))
    return report_run(out), cfg


def _match(steps: list, t0: float, tol: float):
    best = None
    for s in steps:
        d = abs(float(s.get('t_start_s', math.inf)) - t0)
        if d <= tol and (best is None or d < best[0]):
            best = (d, s)
    return best[1] if best else None


def _col(x, fmt='{:8.3f}', width=8):
    return ' ' * (width - 1) + '-' if x is None or (isinstance(x, float) and not math.isfinite(x)) else fmt.format(x)


def lockstep_row(s: dict | None) -> dict:
    """A report step in the in-process check's terms (deg, s, psi); None fields when absent."""
    if s is None:
        return {'err_deg': None, 'overshoot_deg': None, 'settle_s': None, 'p_max_psi': None, 'ok': False}
    initial = s.get('initial_rad')
    over = None
    if s.get('overshoot_pct') is not None and initial is not None:
        over = s['overshoot_pct'] / 100.0 * abs(s['target_rad'] - initial)
    sse = s.get('steady_state_error_rad')
    return {'err_deg': None if sse is None else -math.degrees(sse),          # φ − φ_d, as in-process
            'overshoot_deg': None if over is None else math.degrees(over),
            'settle_s': s.get('settling_time_1deg_s'),
            'p_max_psi': None if s.get('peak_pressure_cmd_pa') is None else s['peak_pressure_cmd_pa'] / PSI,
            'ok': bool(s.get('ok', s.get('reached')))}


def tail_error(nonlinear, t0: float, t1: float, target: float) -> float | None:
    """φ − φ_d of the in-process run, mean over the last 20 % of [t0, t1) — the report's
    steady-state window (free_analysis.metrics.SSE_FRACTION), so both columns compare."""
    import numpy as np
    from free_analysis.metrics import SSE_FRACTION
    idx = np.nonzero((nonlinear.t >= t0 - 1e-12) & (nonlinear.t < t1 - 1e-12))[0]
    if idx.size == 0:
        return None
    tail = idx[-max(1, int(math.ceil(SSE_FRACTION * idx.size))):]
    return float(np.mean(nonlinear.phi[tail])) - target


def side_by_side(nonlinear, metrics: dict, band_deg: float, hold: float) -> tuple[list[str], bool]:
    """Text rows comparing the in-process check with the lockstep report; and the lockstep verdict
    (every step reached, settled within ±1°, overshoot within the band)."""
    steps = metrics.get('steps') or []
    lines = [f'{"":16}|{"in-process (FreeModel + PidController)":^39}|{"lockstep graph (report from the bag)":^39}|',
             f'{"t0[s]":>7} {"target":>8}|' + (f'{"err[deg]":>9} {"OS[deg]":>8} {"settle":>8} {"Pmax[psi]":>9} |') * 2]
    ok = bool(steps) and metrics.get('partial') is not True
    t_end = float(nonlinear.t[-1]) + 1e-9 if len(nonlinear.t) else 0.0
    for j, m in enumerate(nonlinear.steps):
        r = lockstep_row(_match(steps, m.t_start, tol=max(0.05, 0.25 * hold)))
        passed = (r['ok'] and r['settle_s'] is not None and r['overshoot_deg'] is not None
                  and r['overshoot_deg'] <= band_deg)
        ok = ok and passed
        t1 = nonlinear.steps[j + 1].t_start if j + 1 < len(nonlinear.steps) else t_end
        err = tail_error(nonlinear, m.t_start, t1, m.target)
        lines.append(
            f'{m.t_start:7.2f} {math.degrees(m.target):8.2f}|'
            f'{_col(None if err is None else math.degrees(err), "{:9.3f}", 9)} {_col(math.degrees(m.overshoot))} '
            f'{_col(m.settling_time)} {_col(m.max_pressure / PSI, "{:9.3f}", 9)} |'
            f'{_col(r["err_deg"], "{:9.3f}", 9)} {_col(r["overshoot_deg"])} {_col(r["settle_s"])} '
            f'{_col(r["p_max_psi"], "{:9.3f}", 9)} |')
    return lines, ok


def _default_out(args) -> Path:
    if args.lockstep_out:
        return Path(args.lockstep_out)
    if args.out:
        return Path(args.out) / 'lockstep'
    from free_bringup.graph.preflight import runs_base
    return runs_base() / f'tune-{args.params}-{_dt.datetime.now():%Y%m%d-%H%M%S}'


def _lockstep_check(params, gains, setpoints, nonlinear, args) -> int:
    from free_analysis.bag.data import BagError

    from free_bringup.experiment.config import ExperimentError
    from free_bringup.graph.launcher import LaunchError
    out = _default_out(args).resolve()
    if (out / 'bag').exists():
        print(f'free tune: error: {out / "bag"} already exists; choose another --lockstep-out', file=sys.stderr)
        return 2
    print(f'\nlockstep check: the same gains and set-points through the node graph at {1.0 / args.dt:g} Hz '
          f'-> {out}', flush=True)
    try:
        metrics, cfg = run_lockstep_check(
            args.params, gains, setpoints, args.hold, args.dt, out, trajectory_time=args.trajectory_time,
            params_file=args.params_file, imu_profile=args.lockstep_imu_profile,
            regulator=args.lockstep_regulator or args.regulator, overrides=args.lockstep_set)
    except (ExperimentError, LaunchError, BagError, OSError, ValueError) as exc:
        print(f'free tune: lockstep check failed: {exc}', file=sys.stderr)
        return 2
    sim = cfg.get('simulator', {})
    print(f'  plant: simulator {sim.get("params_set")}, IMU {sim.get("imu_profile", "bno055")}, regulator '
          f'{sim.get("regulator_profile", "enfield_tr")}; in-process: exact φ, regulator {args.regulator}')
    lines, ok = side_by_side(nonlinear, metrics, args.band_deg, args.hold)
    print('\n'.join('  ' + ln for ln in lines))
    band = ('within ±1°' if args.band_deg == 1.0 else
             f'in-process within ±{args.band_deg:g}°, lockstep within ±1° (the report\'s band)')
    print(f'  (err: φ − φ_d, mean over the last 20 % of the hold; OS: past the target; settle: {band})')
    nl_ok = nonlinear.passed()
    print(f'check: in-process {"PASS" if nl_ok else "FAIL"}, lockstep {"PASS" if ok else "FAIL"}')
    print(f'  lockstep run: {out} (metrics.json, plot.png, bag/)')
    return 0 if ok else 1


def main(argv=None) -> int:
    ap = build_parser()
    try:
        args = ap.parse_args(list(sys.argv[1:] if argv is None else argv))
    except SystemExit as exc:
        return int(exc.code or 0)
    if args.params.endswith(('.yaml', '.yml')) or '.yaml:' in args.params or '.yml:' in args.params:
        # --params PATH.yaml[:SET]: a FREE parameter file, checked before anything runs
        from free_common.yaml_marks import FileError
        from free_sim.params_file import resolve_params_spec
        if args.params_file:
            print('tune: give --params PATH.yaml[:SET] or --params NAME --params-file PATH, not both',
                  file=sys.stderr)
            return 2
        try:
            args.params_file, args.params = resolve_params_spec(args.params)
        except FileError as exc:
            print(f'tune: {exc}', file=sys.stderr)
            return 2
    if args.regulator is None and args.lockstep_regulator:
        args.regulator = args.lockstep_regulator     # the in-process check and the range check too
    return tuning.run(args, _lockstep_check if args.check_lockstep else None)


if __name__ == '__main__':
    sys.exit(main())
