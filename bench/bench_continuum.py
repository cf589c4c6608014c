#!/usr/bin/env python3
"""Design-study throughput of the continuum FREE model (free_continuum.study): designs/s
serially, and on a dask.distributed LocalCluster of 1 and 2 worker processes (one thread
each), with the speed-up from 1 to 2 workers.  The grid is the thesis's ch. 4 FREE (ID 9.52 mm,
L 130 mm, Ogden α = 1.2, μ = 0.65 MPa) over winding angle x wall; every design solved at
5 levels up to 10 psi.  The cluster's start-up is timed apart from the study.

    ./free bench continuum
    .venv/bin/python bench/bench_continuum.py [--designs 400]
"""
from __future__ import annotations

import argparse
import os
import sys
import time

try:
    from free_continuum.study import grid, run
except ImportError:  # a source checkout without the colcon install sourced
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for pkg in ('free_continuum', 'free_sim', 'free_common', 'free_drivers'):
        sys.path.insert(0, os.path.join(root, 'src', pkg))
    from free_continuum.study import grid, run


def _specs(n):
    walls = [0.6, 0.8, 1.0, 1.2, 1.6]
    per = max(1, -(-n // len(walls)))
    angles = [10.0 + 70.0 * i / max(1, per - 1) for i in range(per)]
    return grid(angles, walls, [130.0], ['ogden:mu=0.65e6,alpha=1.2'], levels=5)[:n]


def _cluster_rate(specs, workers, chunk):
    from dask.distributed import Client, LocalCluster
    t0 = time.perf_counter()
    cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                           silence_logs=40)
    client = Client(cluster)
    client.submit(sum, [1]).result()
    start = time.perf_counter() - t0
    try:
        from free_continuum.study import evaluate_many
        client.gather(client.map(evaluate_many, [specs[:2]] * workers, pure=False))   # warm the workers
        t0 = time.perf_counter()
        parts = [specs[i:i + chunk] for i in range(0, len(specs), chunk)]
        rows = [r for part in client.gather(client.map(evaluate_many, parts, pure=False)) for r in part]
        dt = time.perf_counter() - t0
    finally:
        client.close()
        cluster.close()
    return len(rows) / dt, start, rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--designs', type=int, default=400)
    ap.add_argument('--chunk', type=int, default=20)
    ap.add_argument('--no-dask', action='store_true')
    a = ap.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _common import figure
    specs = _specs(a.designs)
    run(specs[:3])   # imports, caches
    t0 = time.perf_counter()
    serial = run(specs, workers=0)
    rate0 = len(serial) / (time.perf_counter() - t0)
    print(f'serial: {len(serial)} designs, {rate0:.1f} designs/s '
          f'(a 10 000-design study: {10000 / rate0:.0f} s on one core)')
    figure('continuum.serial', 'continuum design study, serial (one core)', rate0, 'designs/s', digits=1)
    if a.no_dask:
        return 0
    rates = {}
    for w in (1, 2):
        rate, start, rows = _cluster_rate(specs, w, a.chunk)
        same = rows == serial
        rates[w] = rate
        print(f'dask LocalCluster({w}): {rate:.1f} designs/s (cluster start-up {start:.1f} s), rows identical to '
              f'serial: {same}')
        figure(f'continuum.dask{w}', f'continuum design study, Dask LocalCluster of {w} worker process(es)', rate,
               'designs/s', digits=1)
    sp = rates[2] / rates[1]
    print(f'speed-up 1 -> 2 workers: {sp:.2f}x (on a 2-core machine shared with other work it is bounded by '
          f'the load: {os.getloadavg()[0]:.1f} now)')
    figure('continuum.dask_speedup', 'Dask speed-up, 1 -> 2 workers', sp, 'x', digits=2, target=('>=', 1.8))
    figure('continuum.10k_s', 'a 10 000-design study on 2 Dask workers', 10000 / rates[2], 's', digits=0,
           target=('<=', 120))
    return 0


if __name__ == '__main__':
    sys.exit(main())
