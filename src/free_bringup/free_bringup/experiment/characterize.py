"""``./free characterize``: from first pressure to identified parameters, as a protocol of
stages run in order, each stage's result saved, stopping safely on the first failure.

Implemented (SIL, ``--graph sim``): ``preflight`` (the parameter file, the pressure limit
against the regulator's full scale and the simulated FREE's critical pressure), ``sweep``
(static sweep up and down with repeats, open loop, Figs. 6.1-6.5), ``dynamic`` (an open-loop
pressure program of steps: the regulator's lag and the FREE's step responses),
``identify`` (k_e, k_t from the sweep, the regulator's time constant from the steps, with
95 % intervals; what the data does not determine is flagged) and ``write`` (the whole set
to ``--params-out``, never replacing an existing file unless ``--force``), ``design`` (PI
gains on the identified plant, sampled-loop stable at the control rate) and ``verify``
(one step through the graph, measured vs predicted).  Not yet: the regulator's lag and
the sensor's delay in the design, the report, the rig and ``--attach``.

The protocol itself (:class:`Protocol`) is plain Python: a stage is a function
``(context) -> dict``; its result goes to ``OUT/stages/NN-name.json`` (with ``ok``, the
time taken and the error if any); a stage that raises stops the run there (the graph of
that stage is stopped by the runner it used, which vents), later stages are not run, and
``--only NAME`` re-runs one stage from the saved results of the earlier ones.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Callable

from free_common.units import PSI


class StageFailed(RuntimeError):
    pass


class Protocol:
    """Stages in order; results saved; stop on failure; one stage alone with ``only``."""

    def __init__(self, stages: list[tuple[str, Callable[[dict], dict]]], out: Path, say=print):
        self.stages, self.out, self.say = stages, Path(out), say
        self.dir = self.out / 'stages'

    def path(self, i: int, name: str) -> Path:
        return self.dir / f'{i:02d}-{name}.json'

    def load(self, i: int, name: str) -> dict | None:
        p = self.path(i, name)
        if not p.exists():
            return None
        rec = json.loads(p.read_text())
        return rec if rec.get('ok') else None

    def run(self, ctx: dict, only: str | None = None) -> int:
        names = [n for n, _ in self.stages]
        if only is not None and only not in names:
            raise StageFailed(f'--only {only}: no such stage; stages: {", ".join(names)}')
        self.dir.mkdir(parents=True, exist_ok=True)
        ctx.setdefault('results', {})
        for i, (name, fn) in enumerate(self.stages):
            if only is not None and name != only:
                if names.index(name) < names.index(only):   # the earlier stages' saved results
                    rec = self.load(i, name)
                    if rec is None:
                        raise StageFailed(f'--only {only}: stage {name} has no saved successful result '
                                          f'in {self.dir}; run it first')
                    ctx['results'][name] = rec['result']
                continue
            self.say(f'[{i + 1}/{len(self.stages)}] {name} ...')
            t0 = time.monotonic()
            try:
                result = fn(ctx)
                rec = {'stage': name, 'ok': True, 'seconds': time.monotonic() - t0, 'result': result}
            except Exception as exc:  # noqa: BLE001 - any fault stops the protocol, said in one line
                rec = {'stage': name, 'ok': False, 'seconds': time.monotonic() - t0,
                       'error': f'{type(exc).__name__}: {exc}' if not isinstance(exc, StageFailed) else str(exc)}
            self.path(i, name).write_text(json.dumps(rec, indent=1, default=str) + '\n')
            if not rec['ok']:
                self.say(f'[{i + 1}/{len(self.stages)}] {name} FAILED: {rec["error"]}; stopped '
                         f'(results so far in {self.dir})')
                return 1
            ctx['results'][name] = rec['result']
            self.say(f'[{i + 1}/{len(self.stages)}] {name} done in {rec["seconds"]:.1f} s')
        return 0


# ---------------------------------------------------------------------------- SIL stages
def _preflight(ctx: dict) -> dict:
    from free_sim.model import critical_pressure, load_parameter_set
    a = ctx['args']
    p_max = a.p_max_psi * PSI
    if not 0.0 < a.p_max_psi <= 145.0:
        raise StageFailed(f'--p-max-psi {a.p_max_psi:g}: must be in (0, 145] psi (the regulator full scale)')
    fp = load_parameter_set(ctx['set'], ctx['path'])
    p_crit = critical_pressure(fp, p_max=p_max)        # = p_max when stable all the way up
    # below the critical pressure (no static equilibrium above it, Eq. 2.2) and the sim
    # graph's command clamp (pressure_schedule.p_max, 10 psi)
    top = min(p_max if p_crit >= p_max else 0.85 * p_crit, 10.0 * PSI)
    return {'params_file': ctx['path'], 'params_set': ctx['set'], 'p_max_pa': p_max,
            'critical_pressure_pa': p_crit if p_crit < p_max else None, 'sweep_top_pa': top,
            'note': 'SIL: the regulator, venting and IMU are the simulator\'s (checked by the graph start)'}


def _run(ctx: dict, name: str, entry: dict) -> str:
    from types import SimpleNamespace

    from free_bringup.experiment.config import build_config
    from free_bringup.experiment.runner import run_experiment
    from free_bringup.experiment.schedules import from_config
    exp = from_config(name, entry)
    args = SimpleNamespace(graph='sim', clock='lockstep', config=None, rate=None, imu_profile=None,
                           regulator=None, set=list(ctx['args'].set), params_checked=(ctx['path'], ctx['set']),
                           distributed=False)
    cfg = build_config(exp, args)
    out = ctx['out'] / name
    if (out / 'bag').exists():
        raise StageFailed(f'{out / "bag"} exists (an earlier run): choose another --out')
    out.mkdir(parents=True, exist_ok=True)
    run_experiment(exp, cfg, out)
    return str(out)


def _sweep(ctx: dict) -> dict:
    top = ctx['results']['preflight']['sweep_top_pa'] / PSI
    entry = {'kind': 'sweep', 'params_set': ctx['set'], 'p_max_psi': round(top, 3), 'n_steps': 5, 'hold': 1.5,
             'repeats': 2, 'settle_fraction': 0.5, 'rate': 100.0}
    return {'run': _run(ctx, 'sweep', entry), 'p_top_psi': top}


def _dynamic(ctx: dict) -> dict:
    top = ctx['results']['preflight']['sweep_top_pa'] / PSI
    levels = [0.0, 0.5, 0.2, 0.8, 0.4, 1.0, 0.0]
    points = [[0.5 * i, round(f * top, 4)] for i, f in enumerate(levels)]
    entry = {'kind': 'pressure_program', 'params_set': ctx['set'], 'points': points, 'hold': 0.5,
             'rate': 500.0, 'p_max_psi': ctx['args'].p_max_psi}
    return {'run': _run(ctx, 'dynamic', entry), 'points_psi': points}


def _identify(ctx: dict) -> dict:
    from free_analysis import identify
    from free_sim.model import load_parameter_set
    base = load_parameter_set(ctx['set'], ctx['path'])
    res = identify.identify(base, f'{ctx["path"]}:{ctx["set"]}', sweep=ctx['results']['sweep']['run'],
                            regulator=ctx['results']['dynamic']['run'], name=ctx['args'].name)
    (ctx['out'] / 'identified.yaml').write_text(res['yaml'])
    out = {k: {'value': r.get('value'), 'ci95': identify.ci95(r), 'undetermined': r.get('undetermined')}
           for k, r in res['identified'].items()}
    out['regulator_time_constant'] = res.get('regulator', {}).get('time_constant')
    out['not_identified_here'] = {
        'c_e, c_t': 'kept from the parameter file: a free-vibration experiment (release at P = 0, '
                    'sampled well above the mode) determines them (./free identify --vibration)',
        'end-cap inertia': 'not identifiable from rotation alone without a known torque; m_l·R² is used',
        'regulator_dead_time': 'the regulator fit has no dead-time term'}
    out['notes'] = res.get('notes', [])
    return out


def _write(ctx: dict) -> dict:
    import shutil
    a = ctx['args']
    dst = Path(a.params_out)
    if dst.exists() and not a.force:
        raise StageFailed(f'{dst} exists; not replaced (--force replaces it)')
    from free_sim.params_file import check_file
    src = ctx['out'] / 'identified.yaml'
    check_file(str(src), a.name)
    shutil.copyfile(src, dst)
    return {'params_out': str(dst)}


def _design(ctx: dict) -> dict:
    """Gains on the identified plant: the fastest PI without overshoot whose pressure stays
    under the limit for a 25° step (free_control.tuning.search_gains, the linearised loop of
    Eqs. 3.16-3.21), stable as a sampled loop at the control rate, at the rest angle and at
    the step's target (the loop gain grows with pressure).  Not in the loop yet: the
    regulator's lag and the IMU's delay."""
    from free_control.tuning.search import search_gains
    from free_sim.model import load_parameter_set
    a = ctx['args']
    fp = load_parameter_set(a.name, str(ctx['out'] / 'identified.yaml'))
    step = math.radians(VERIFY_STEP_DEG)
    res = search_gains(fp, p_max=ctx['results']['preflight']['sweep_top_pa'], step=step,
                       control_period=1.0 / CONTROL_RATE, overshoot_tol=1.0)
    if res.best is None:
        raise StageFailed(f'no PI gains found for a {VERIFY_STEP_DEG:g}° step under the pressure limit at '
                          f'{CONTROL_RATE:g} Hz')
    b = res.best
    return {'kp': b.kp, 'ki': b.ki, 'kd': b.kd, 'rate_hz': CONTROL_RATE, 'step_deg': VERIFY_STEP_DEG,
            'predicted': {'rise_time_s': b.rise_time, 'overshoot_pct': b.overshoot,
                          'settling_time_s': b.settling_time, 'peak_pressure_pa': b.peak_pressure},
            'evaluated': res.evaluated,
            'not_in_design': 'regulator lag and IMU delay (the sampled-loop check has the control period only)'}


def _verify(ctx: dict) -> dict:
    """The designed gains through the graph: one step of the design's size, measured vs predicted."""
    import json as _json

    from free_analysis.report import report_run
    d = ctx['results']['design']
    entry = {'kind': 'steps', 'params_set': ctx['set'], 'setpoints_deg': [d['step_deg']], 'hold': 3.0,
             'rate': d['rate_hz'], 'p_max_psi': ctx['args'].p_max_psi,
             'controller': {'kp': d['kp'], 'ki': d['ki'], 'kd': d['kd']}}
    run = _run(ctx, 'verify', entry)
    m = report_run(Path(run))
    st = m['steps'][0]
    meas = {'rise_time_s': st.get('rise_time_s'), 'overshoot_pct': st.get('overshoot_pct'),
            'settling_time_s': st.get('settling_time_s')}
    pred = d['predicted']
    out = {'run': run, 'measured': meas, 'predicted': pred, 'step_ok': bool(st.get('ok')),
           'problems': st.get('problems', [])}
    if meas['rise_time_s'] and pred['rise_time_s']:
        out['rise_time_ratio'] = meas['rise_time_s'] / pred['rise_time_s']
    (Path(run) / 'verification.json').write_text(_json.dumps(out, indent=1, default=str))
    return out


VERIFY_STEP_DEG = 25.0
CONTROL_RATE = 500.0

STAGES = [('preflight', _preflight), ('sweep', _sweep), ('dynamic', _dynamic), ('identify', _identify),
          ('write', _write), ('design', _design), ('verify', _verify)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog='free characterize', description=__doc__.split('\n\n')[0])
    ap.add_argument('--graph', choices=['sim'], default='sim', help='sim only so far (the rig and --attach: not yet)')
    ap.add_argument('--params', required=True, metavar='PATH.yaml[:SET]', help='the FREE (in SIL: the simulated one)')
    ap.add_argument('--p-max-psi', type=float, required=True, help='pressure limit, psi gauge')
    ap.add_argument('--params-out', required=True, help='where to write the identified set')
    ap.add_argument('--name', default='identified', help='name of the set written')
    ap.add_argument('--out', help='run directory (default runs/characterize-<time>)')
    ap.add_argument('--only', help='re-run one stage from the saved results of the earlier ones')
    ap.add_argument('--force', action='store_true', help='replace an existing --params-out')
    ap.add_argument('--set', action='append', default=[], metavar='NODE.PARAM=VALUE')
    a = ap.parse_args(argv)
    from free_common.yaml_marks import FileError
    from free_sim.params_file import resolve_params_spec
    try:
        path, name = resolve_params_spec(a.params)
    except FileError as exc:
        print(f'characterize: {exc}', file=sys.stderr)
        return 2
    if Path(a.params_out).exists() and not a.force and a.only in (None, 'write'):
        print(f'characterize: {a.params_out} exists; not replaced (--force replaces it)', file=sys.stderr)
        return 2
    import datetime as _dt

    from free_bringup.graph.launcher import FrontEndSignals, Interrupted
    from free_bringup.graph.preflight import runs_base
    out = Path(a.out).resolve() if a.out else runs_base() / f'characterize-{_dt.datetime.now():%Y%m%d-%H%M%S}'
    ctx = {'args': a, 'path': path, 'set': name, 'out': out}
    with FrontEndSignals(raising=True):
        try:
            rc = Protocol(STAGES, out, say=lambda s: print(s, flush=True)).run(ctx, a.only)
        except StageFailed as exc:
            print(f'characterize: {exc}', file=sys.stderr)
            return 2
        except Interrupted as exc:
            print(f'characterize interrupted ({exc}): graph stopped, results so far in {out / "stages"}',
                  file=sys.stderr)
            return 128 + exc.signum
    if rc == 0:
        print(f'wrote {a.params_out} (set {a.name!r}); stages in {out / "stages"}')
    return rc


if __name__ == '__main__':
    sys.exit(main())
