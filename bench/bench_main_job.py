#!/usr/bin/env python3
"""The README's main job as a user types it: ``./free experiment fig6.16`` from Enter to the
printed step table (goal on the 2-core machine: <= 4 s composed, <= 8 s distributed).

Each run is the command itself (``python -m free_bringup.cli experiment fig6.16 --out DIR``
in a fresh process, as ``./free`` runs it once set up; ``--distributed`` for the peer).  From
its output: the whole wall time; "run finished: 9 s of experiment in W s wall" gives the
experiment itself, so start-up + stop + report = total - W.  Reports the median and range of
``--repeat`` runs per mode, runs alternated (composed, distributed, composed, ...) so load
changes hit both, with the machine and its load.

    python bench/bench_main_job.py [--repeat 3] [--experiment fig6.16]
"""
import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from _common import allocate_domain, figure  # noqa: E402
from machine import machine_line  # noqa: E402

GOALS = {'composed': 4.0, 'distributed': 8.0}   # s, Enter to the printed table


def one(experiment: str, mode: str, out: Path, env: dict) -> tuple[float, float]:
    cmd = [sys.executable, '-m', 'free_bringup.cli', 'experiment', experiment, '--out', str(out)]
    if mode == 'distributed':
        cmd.append('--distributed')
    t0 = time.monotonic()
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=300)
    total = time.monotonic() - t0
    if r.returncode != 0:
        last = (r.stderr.strip().splitlines() or ['(no output)'])[-1]
        raise SystemExit(f'bench_main_job: {" ".join(cmd[2:])} failed (exit {r.returncode}): {last}')
    m = re.search(r'run finished: .* in ([0-9.]+) s wall', r.stdout)
    return total, float(m.group(1)) if m else float('nan')


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--repeat', type=int, default=3)
    ap.add_argument('--experiment', default='fig6.16')
    a = ap.parse_args(argv)
    dom, lock = allocate_domain()
    env = dict(os.environ, ROS_DOMAIN_ID=str(dom))
    print(machine_line(), '(before)')
    res = {m: [] for m in GOALS}
    try:
        with tempfile.TemporaryDirectory(prefix='bench-main-job-') as tmp:
            for k in range(a.repeat):
                for mode in GOALS:
                    total, run = one(a.experiment, mode, Path(tmp) / f'{mode}-{k}', env)
                    res[mode].append((total, run))
                    print(f'{mode:11} run {k + 1}: {total:5.2f} s Enter→table, experiment {run:4.2f} s, '
                          f'rest {total - run:5.2f} s, load {os.getloadavg()[0]:.1f}', flush=True)
    finally:
        try:
            os.unlink(lock)
        except OSError:
            pass
    print(machine_line(), '(after)')
    key = a.experiment.replace('.', '_')
    for mode, rows in res.items():
        totals = [t for t, _ in rows]
        rest = [t - r for t, r in rows]
        med = statistics.median(totals)
        print(f'{mode}: median {med:.2f} s (range {min(totals):.2f}-{max(totals):.2f}), start-up+stop+report '
              f'median {statistics.median(rest):.2f} s; goal <= {GOALS[mode]:g} s')
        figure(f'main_job.{key}.{mode}', f'`./free experiment {a.experiment}`'
               + (' --distributed' if mode == 'distributed' else '') + ', Enter to the printed table',
               med, 's', target=('<=', GOALS[mode]))
        figure(f'main_job.{key}.{mode}.rest', f'{mode}: start-up + stop + report (total - experiment)',
               statistics.median(rest), 's')
    return 0


if __name__ == '__main__':
    sys.exit(main())
