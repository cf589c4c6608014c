#!/usr/bin/env python3
"""Lockstep real-time factor of the Fig. 6.16 run over DDS (issue targets: >= 5x at 500 Hz).

Runs the experiment through the real graph (separate processes) with and without the
recorder and prints wall time, real-time factor and ms per step.

    ./free bench lockstep        (or: python bench/bench_lockstep.py after ./free set-up)
"""
import json
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import machine_line  # noqa: E402


def run(rates=(500.0,), record_options=(True, False)) -> dict:
    from free_bringup.experiment.config import build_config, load_experiments
    from free_bringup.experiment.runner import run_experiment
    from free_bringup.experiment.schedules import from_config

    class A:
        clock, graph, config, imu_profile, regulator, set = 'lockstep', 'sim', None, None, None, []
    table = load_experiments()
    exp = from_config('fig6_16', table['fig6_16'])
    out = {}
    for rate in rates:
        for rec in record_options:
            A.rate = rate
            cfg = build_config(exp, A)
            cfg['record'] = rec
            with tempfile.TemporaryDirectory() as d:
                run_dir = run_experiment(exp, cfg, Path(d) / 'run')
                t = json.loads((run_dir / 'timing.json').read_text())
            steps = exp.duration * rate
            key = f'{rate:g}Hz_{"rec" if rec else "norec"}'
            out[key] = {'wall_s': t['wall_s'], 'rtf': t['real_time_factor'],
                        'ms_per_step': 1e3 * t['wall_s'] / steps}
            print(f'{key:16} wall {t["wall_s"]:6.2f} s  RTF {t["real_time_factor"]:5.2f}x  '
                  f'{out[key]["ms_per_step"]:.3f} ms/step', flush=True)
    return out


if __name__ == '__main__':
    print(machine_line())
    run()
