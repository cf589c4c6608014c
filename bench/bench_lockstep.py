#!/usr/bin/env python3
"""Lockstep real-time factor of the thesis experiments (targets, with the recorder:
Fig. 6.16 at 500 Hz >= 5x, Figs. 6.17/6.18 at their 2 kHz >= 2x real time).

Runs each experiment through the real graph, composed (simulator + controller + recorder in
one process, the lockstep default) and distributed (three processes over DDS), back to
back, and prints wall time, real-time factor, ms per step and the composed/distributed
ratio, with the load average of each run.  The peer of each composed figure is the
distributed run of the same experiment, measured right after it; the floor of a step is
the model alone (bench_model.py).

    ./free bench lockstep            (or: python bench/bench_lockstep.py after ./free set-up)
    python bench/bench_lockstep.py --quick          (Fig. 6.16, 2 s, with the recorder)
    python bench/bench_lockstep.py --experiments fig6_16 --no-norec
"""
import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import figure  # noqa: E402
from machine import machine_line  # noqa: E402

TARGETS = {'fig6_16': 5.0, 'fig6_17': 2.0, 'fig6_18': 2.0}   # x real time, with the recorder


def _fig(name: str) -> str:
    """'fig6_16' -> 'Fig. 6.16' (the thesis's figure the experiment reproduces)."""
    return 'Fig. ' + name[3:].replace('_', '.') if name.startswith('fig') else name


def run(experiments=('fig6_16', 'fig6_17', 'fig6_18'), modes=('composed', 'distributed'),
        record_options=(True,), duration=None) -> dict:
    from free_bringup.experiment.config import ExperimentError, build_config, load_experiments
    from free_bringup.experiment.runner import run_experiment
    from free_bringup.experiment.schedules import from_config
    from free_bringup.graph.config import LaunchError

    class A:
        clock, graph, config, imu_profile, regulator, set, rate = 'lockstep', 'sim', None, None, None, [], None
    table = load_experiments()
    out = {}
    for name in experiments:
        exp = from_config(name, table[name])
        if duration:
            exp.duration = min(exp.duration, duration)
        for rec in record_options:
            rtf = {}
            for mode in modes:
                A.distributed = mode == 'distributed'
                cfg = build_config(exp, A)
                cfg['record'] = rec
                rate = float(cfg['simulator']['step_rate'])
                load = os.getloadavg()[0]
                key = f'{name}_{rate:g}Hz_{mode}_{"rec" if rec else "norec"}'
                how = 'composed (one process)' if mode == 'composed' else 'distributed (a process per node, DDS)'
                fig_key = f'lockstep.{name}.{mode}.{"rec" if rec else "norec"}'
                fig_label = (f'lockstep {_fig(name)} ({rate:g} Hz, {exp.duration:g} s simulated), {how}, '
                             f'{"with" if rec else "without"} the recorder')
                try:
                    with tempfile.TemporaryDirectory() as d:
                        run_dir = run_experiment(exp, cfg, Path(d) / 'run')
                        t = json.loads((run_dir / 'timing.json').read_text())
                except (ExperimentError, LaunchError, OSError, ValueError) as exc:
                    # one line, not a traceback: the run is reported as not measured
                    print(f'{key:36} experiment failed: {str(exc).splitlines()[0]} [load {load:.2f}]', flush=True)
                    figure(fig_key, fig_label, None, '× real time', digits=2)
                    continue
                steps = exp.duration * rate
                rtf[mode] = t['real_time_factor']
                out[key] = {'wall_s': t['wall_s'], 'rtf': t['real_time_factor'],
                            'ms_per_step': 1e3 * t['wall_s'] / steps, 'load': load}
                print(f'{key:36} {exp.duration:5.1f} s sim  wall {t["wall_s"]:6.2f} s  '
                      f'RTF {t["real_time_factor"]:6.2f}x  {out[key]["ms_per_step"]:.3f} ms/step  [load {load:.2f}]',
                      flush=True)
                figure(fig_key, fig_label, t['real_time_factor'], '× real time', digits=2,
                       target=('>=', TARGETS[name]) if rec and mode == 'composed' and name in TARGETS else None)
            line = f'  {name} {"with" if rec else "without"} the recorder:'
            if 'composed' in rtf and 'distributed' in rtf:
                line += f' composed / distributed = {rtf["composed"] / rtf["distributed"]:.2f}'
            if rec and 'composed' in rtf:
                target = TARGETS.get(name)
                if target:
                    line += f'; composed {rtf["composed"]:.2f}x vs target >= {target:g}x: ' + (
                        'ok' if rtf['composed'] >= target else 'MISS')
            print(line, flush=True)
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--experiments', nargs='+', default=['fig6_16', 'fig6_17', 'fig6_18'])
    ap.add_argument('--modes', nargs='+', default=['composed', 'distributed'], choices=['composed', 'distributed'])
    ap.add_argument('--norec', action='store_true', help='also run without the recorder')
    ap.add_argument('--duration', type=float, help='cut each experiment to this many seconds of sim time')
    ap.add_argument('--quick', action='store_true', help='smoke run: Fig. 6.16, 2 s, with the recorder')
    a = ap.parse_args(argv)
    if a.quick:
        a.experiments, a.duration = ['fig6_16'], 2.0
    # a private domain: a /clock from someone else's run on the same domain would end ours
    os.environ.setdefault('ROS_DOMAIN_ID', str(100 + os.getpid() % 100))
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    print(machine_line())
    run(a.experiments, a.modes, (True, False) if a.norec else (True,), a.duration)


if __name__ == '__main__':
    main()
