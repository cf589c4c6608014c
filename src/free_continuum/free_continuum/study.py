"""Design studies: the continuum model over a grid of designs, one CSV row per design.

    ./free study --angles 10:80:5 --walls 0.8,1.2,1.6 --lengths 130 \\
        --materials ogden:mu=0.65e6,alpha=1.2 --p-psi 10 --out /tmp/study.csv
    ./free study ... --workers 0        plain serial loop (no Dask)
    ./free study ... --workers 2        a dask.distributed LocalCluster of 2 worker processes
    ./free study ... --scheduler tcp://host:8786   an existing Dask cluster

Every design is solved at the same pressure levels (0 .. --p-psi in --levels steps); a design
whose equilibrium ends below --p-psi is recorded as such (``equilibrium`` false,
``limit_psi``) and the study goes on.  Rows are in grid order whatever the engine, and the
numbers do not depend on it (each design is an independent deterministic computation).
"""
from __future__ import annotations

import argparse
import csv
import itertools
import math
import sys
import time
from typing import Dict, Iterable, List, Sequence

import numpy as np

from free_continuum.predict import OneLineParser
from free_continuum.tube import PSI, Design, InputError, Material, solve

COLUMNS = ['winding_angle_deg', 'connolly_angle_deg', 'inner_radius_mm', 'wall_mm', 'length_mm', 'material',
           'fibre_ea_n', 'p_psi', 'equilibrium', 'limit_psi', 'lambda_z', 'elongation_mm', 'rotation_deg',
           'b_over_B', 'rotation_deg_per_psi', 'elongation_mm_per_psi', 'message']


def evaluate(spec: dict) -> dict:
    """One design -> one row (never raises for a design without equilibrium)."""
    d = Design.from_mm_deg(spec['angle'], spec['inner_radius'], spec['wall'], spec['length'],
                           Material.parse(spec['material']), fibre_ea=spec.get('fibre_ea'))
    p_top = spec['p_psi'] * PSI
    pressures = np.linspace(0.0, p_top, int(spec.get('levels', 5)) + 1)
    st = solve(d, pressures)
    top = st.ok[-1]
    row = {'winding_angle_deg': spec['angle'], 'connolly_angle_deg': 90.0 - abs(spec['angle']),
           'inner_radius_mm': spec['inner_radius'], 'wall_mm': spec['wall'], 'length_mm': spec['length'],
           'material': d.material.label(), 'fibre_ea_n': '' if spec.get('fibre_ea') is None else spec['fibre_ea'],
           'p_psi': spec['p_psi'], 'equilibrium': bool(top),
           'limit_psi': '' if st.limit_pressure is None else st.limit_pressure / PSI, 'message': st.message}
    if top:
        s, phi = st.elongation[-1], st.rotation[-1]
        s, phi = float(s), float(phi)
        row.update(lambda_z=float(st.lambda_z[-1]), elongation_mm=s * 1e3, rotation_deg=math.degrees(phi),
                   b_over_B=float(st.b_over_B[-1]), rotation_deg_per_psi=math.degrees(phi) / spec['p_psi'],
                   elongation_mm_per_psi=s * 1e3 / spec['p_psi'])
    else:
        row.update({k: '' for k in ('lambda_z', 'elongation_mm', 'rotation_deg', 'b_over_B',
                                    'rotation_deg_per_psi', 'elongation_mm_per_psi')})
    return row


def evaluate_many(specs: Sequence[dict]) -> List[dict]:
    return [evaluate(s) for s in specs]


def grid(angles, walls, lengths, materials, inner_radius=4.76, p_psi=10.0, levels=5, fibre_ea=None) -> List[dict]:
    """Cartesian product, angle fastest.  Checks every design before anything runs."""
    specs = []
    for mat, length, wall, angle in itertools.product(materials, lengths, walls, angles):
        Design.from_mm_deg(angle, inner_radius, wall, length, Material.parse(mat), fibre_ea=fibre_ea)
        specs.append({'angle': float(angle), 'wall': float(wall), 'length': float(length), 'material': mat,
                      'inner_radius': float(inner_radius), 'p_psi': float(p_psi), 'levels': int(levels),
                      'fibre_ea': fibre_ea})
    return specs


def _chunks(seq, n):
    return [seq[i:i + n] for i in range(0, len(seq), n)]


def run(specs: Sequence[dict], workers: int = 0, scheduler: str = None, chunk: int = 16,
        progress=None, processes: bool = True, timing: dict = None) -> List[dict]:
    """Rows for ``specs`` in order: serial (workers 0, no scheduler), a LocalCluster of ``workers``
    (processes with one thread each; processes=False: threads in this process, quick to start but
    held by the GIL), or the Dask scheduler at ``scheduler``.  ``timing`` (a dict) receives
    ``startup_s``, the time to import Dask and start the cluster / connect."""
    if not specs:
        return []
    if workers == 0 and not scheduler:
        rows = []
        for i, s in enumerate(specs):
            rows.append(evaluate(s))
            if progress:
                progress(i + 1, len(specs))
        return rows
    t_start = time.perf_counter()
    from dask.distributed import Client, LocalCluster, as_completed
    cluster = None
    if scheduler:
        client = Client(scheduler)
    else:
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=processes,
                               dashboard_address=None, silence_logs=40)
        client = Client(cluster)
    if timing is not None:
        timing['startup_s'] = time.perf_counter() - t_start
    try:
        parts = _chunks(list(specs), max(1, chunk))
        futures = client.map(evaluate_many, parts, pure=False)
        index = {f.key: i for i, f in enumerate(futures)}
        out: Dict[int, List[dict]] = {}
        done = 0
        for fut in as_completed(futures):
            out[index[fut.key]] = fut.result()
            done += len(out[index[fut.key]])
            if progress:
                progress(done, len(specs))
        return [row for i in range(len(parts)) for row in out[i]]
    finally:
        client.close()
        if cluster is not None:
            cluster.close()


def write_csv(path: str, rows: Iterable[dict]) -> None:
    with open(path, 'w', newline='', encoding='utf-8') as fh:
        w = csv.DictWriter(fh, fieldnames=COLUMNS)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def _floats(text: str, what: str) -> List[float]:
    """'10,20,30' or 'start:stop:step' (stop included)."""
    try:
        if ':' in text:
            a, b, c = (float(x) for x in text.split(':'))
            if c <= 0:
                raise ValueError
            n = int(math.floor((b - a) / c + 1e-9)) + 1
            return [a + i * c for i in range(max(n, 0))]
        return [float(x) for x in text.split(',') if x.strip()]
    except ValueError:
        raise InputError(f'{what} {text!r}: expected numbers a,b,c or start:stop:step') from None


class _ProgressBar:
    def __init__(self):
        self.t0 = time.monotonic()

    def __call__(self, done, total):
        _bar(done, total, done / max(1e-9, time.monotonic() - self.t0))


def _bar(done, total, rate):
    width = 30
    k = int(width * done / total)
    sys.stderr.write(f'\r[{"#" * k}{"." * (width - k)}] {done}/{total} designs, {rate:.0f}/s')
    if done == total:
        sys.stderr.write('\n')
    sys.stderr.flush()


def main(argv=None) -> int:
    ap = OneLineParser(prog='./free study', description=__doc__.split('\n\n')[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--angles', default='10:80:10', help='winding angles Γ, deg (a,b,c or start:stop:step)')
    ap.add_argument('--walls', default='0.8', help='wall thicknesses, mm')
    ap.add_argument('--lengths', default='130', help='lengths, mm')
    ap.add_argument('--materials', default='ogden:mu=0.65e6,alpha=1.2',
                    help='materials separated by ";" (e.g. "ogden:mu=0.65e6,alpha=1.2;neo-hookean:mu=0.4e6")')
    ap.add_argument('--inner-radius', type=float, default=4.76, metavar='MM')
    ap.add_argument('--fibre-ea', type=float, default=None, metavar='N', help='default: inextensible')
    ap.add_argument('--p-psi', type=float, default=10.0, help='pressure of the reported row (default 10 psi)')
    ap.add_argument('--levels', type=int, default=5, help='continuation levels up to --p-psi (default 5)')
    ap.add_argument('--workers', type=int, default=2, help='Dask LocalCluster workers; 0: serial (default 2)')
    ap.add_argument('--scheduler', default=None, metavar='ADDRESS', help='an existing Dask scheduler')
    ap.add_argument('--out', required=True, metavar='PATH.csv')
    ap.add_argument('--quiet', action='store_true', help='no progress bar')
    a = ap.parse_args(argv)
    try:
        if a.workers < 0:
            raise InputError(f'--workers must be ≥ 0, got {a.workers}')
        if not (math.isfinite(a.p_psi) and a.p_psi > 0):
            raise InputError(f'--p-psi must be a positive number, got {a.p_psi!r}')
        if a.levels < 1:
            raise InputError(f'--levels must be ≥ 1, got {a.levels}')
        mats = [m.strip() for m in a.materials.split(';') if m.strip()]
        specs = grid(_floats(a.angles, '--angles'), _floats(a.walls, '--walls'), _floats(a.lengths, '--lengths'),
                     mats, inner_radius=a.inner_radius, p_psi=a.p_psi, levels=a.levels, fibre_ea=a.fibre_ea)
        if not specs:
            raise InputError('the grid is empty')
        with open(a.out, 'a', encoding='utf-8'):
            pass
    except InputError as exc:
        print(f'./free study: {exc}', file=sys.stderr)
        return 2
    except OSError as exc:
        print(f'./free study: {a.out}: cannot write ({exc.strerror})', file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    timing = {}
    rows = run(specs, workers=a.workers, scheduler=a.scheduler, progress=None if a.quiet else _ProgressBar(),
               timing=timing)
    dt = time.perf_counter() - t0 - timing.get('startup_s', 0.0)
    write_csv(a.out, rows)
    lost = sum(not r['equilibrium'] for r in rows)
    engine = 'serial' if a.workers == 0 and not a.scheduler else (a.scheduler or f'LocalCluster({a.workers})')
    if 'startup_s' in timing:
        engine += f', after {timing["startup_s"]:.1f} s of Dask start-up'
    print(f'{len(rows)} designs in {dt:.2f} s ({len(rows) / dt:.1f}/s, {engine}); {lost} without equilibrium '
          f'at {a.p_psi:g} psi; wrote {a.out}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
