#!/usr/bin/env python3
"""Open FEA of a FREE (felupe) beside the continuum model (free_continuum.tube).

The thesis's ch. 4 FREE (ID 9.52 mm, wall 0.8 mm, L 130 mm, Γ = 40°) as a felupe model:
hexahedral tube (one element through the wall, 16 around, 50 along: 800 hex8, nearly
incompressible neo-Hookean μ = 0.65 MPa, bulk 5000 μ) and the fibres as 16 helical truss
chains through the outer nodes (800 two-node trusses, total EA = 6 x 644 N, thesis Sec. 4.4:
the same total as the continuum's 6 fibres).  felupe's Ogden needs tensortrax or jax (not in
this environment), hence neo-Hookean here and in the continuum model it is compared with.
Loads: follower pressure on the inner wall; the closed end's cap force p·π·a² spread over
the end-face nodes, a from the previous increment (staggered); end Z = 0 clamped, end Z = L
free to rotate and expand (no rigid cap).  Rotation of the outer end ring, λ_z from its axial
displacement, b/B at mid-length.  Pressure in 0.25 psi increments to --p-max-psi (the Newton
solve of this coarse mesh stops converging near 3.75 psi).

    ./free bench fea
    .venv/bin/python bench/bench_fea.py [--p-max-psi 3]
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import time
import warnings

import numpy as np

try:
    from free_continuum.tube import PSI, Design, Material, solve
except ImportError:  # a source checkout without the colcon install sourced
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for pkg in ('free_continuum', 'free_sim', 'free_common', 'free_drivers'):
        sys.path.insert(0, os.path.join(root, 'src', pkg))
    from free_continuum.tube import PSI, Design, Material, solve

A, B, L, GAMMA, MU = 4.76, 5.56, 130.0, 40.0, 0.65      # mm, deg, MPa (N/mm²)
EA_TOTAL = 6 * 644.0                                    # N
N_THETA = 16


def fea(p_max_psi, step_psi=0.25):
    import felupe as fem
    g = math.radians(GAMMA)
    dth = 2 * math.pi / N_THETA
    nz = int(round(L / (B * dth / math.tan(g))))        # one θ-step per z-step along the helix
    dz = L / nz
    rect = fem.Rectangle(a=(0, A), b=(L, B), n=(nz + 1, 2))
    m = fem.Mesh(*fem.mesh.revolve(rect.points, rect.cells, rect.cell_type, n=N_THETA + 1, phi=360, axis=0)).sweep()
    x, y, z = m.points.T
    rad, th = np.hypot(y, z), np.arctan2(z, y)
    outer, inner = np.isclose(rad, B, atol=1e-6), np.isclose(rad, A, atol=1e-6)
    iz, jt = np.rint(x / dz).astype(int), np.rint(th / dth).astype(int) % N_THETA
    node = {(iz[k], jt[k]): k for k in np.flatnonzero(outer)}
    trusses = np.array([[node[(i, j)], node[(i + 1, (j + 1) % N_THETA)]] for i in range(nz) for j in range(N_THETA)])
    field = fem.FieldContainer([fem.Field(fem.RegionHexahedron(m), dim=3)])
    solid = fem.SolidBodyNearlyIncompressible(fem.NeoHooke(mu=MU), field, bulk=5000 * MU)
    ft = fem.FieldContainer([fem.Field(fem.RegionTruss(fem.Mesh(m.points, trusses, 'line')), dim=3)])
    ft.link(field)
    truss = fem.TrussBody(fem.LinearElastic1D(E=EA_TOTAL / N_THETA), ft, area=1.0)
    fb = fem.FieldContainer([fem.Field(fem.RegionHexahedronBoundary(m, mask=inner), dim=3)])
    fb.link(field)
    press = fem.SolidBodyPressure(fb, pressure=0.0)
    end = np.isclose(x, L)
    load = fem.PointLoad(field, points=np.flatnonzero(end), values=np.zeros(3))
    bounds = {'fixed': fem.Boundary(field[0], mask=np.isclose(x, 0.0))}
    end_in, end_out = np.flatnonzero(end & inner), np.flatnonzero(end & outer)
    mid = np.flatnonzero(outer & np.isclose(x, x[np.argmin(abs(x - L / 2))]))
    rows = []
    n = int(round(p_max_psi / step_psi))
    for k in range(1, n + 1):
        p_psi = k * step_psi
        u = field[0].values
        a = np.mean(np.hypot(*(m.points[end_in, 1:] + u[end_in, 1:]).T))
        p = p_psi * PSI * 1e-6
        press.update(p)
        load.update(np.array([p * math.pi * a * a / np.count_nonzero(end), 0.0, 0.0]))
        try:
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                fem.Job(steps=[fem.Step(items=[solid, truss, press, load], boundaries=bounds)]).evaluate(
                    verbose=0, tol=1e-5, maxiter=40)
        except Exception as exc:   # felupe's NewtonConvergenceError and NaN solutions
            print(f'FEA: no converged solution at {p_psi:g} psi ({str(exc)[:60]}); stopping')
            break
        if abs(p_psi - round(p_psi)) < 1e-9:
            u = field[0].values
            pe = m.points[end_out] + u[end_out]
            rot = np.mean(np.angle(np.exp(1j * (np.arctan2(pe[:, 2], pe[:, 1]) - th[end_out]))))
            pm = m.points[mid] + u[mid]
            rows.append((p_psi, 1 + np.mean(u[end, 0]) / L, math.degrees(rot),
                         np.mean(np.hypot(pm[:, 1], pm[:, 2])) / B))
    return rows, (len(m.cells), len(trusses))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    ap.add_argument('--p-max-psi', type=float, default=3.0)
    a = ap.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from _common import figure
    t0 = time.perf_counter()
    rows, (nh, nt) = fea(a.p_max_psi)
    dt = time.perf_counter() - t0
    d = Design.from_mm_deg(GAMMA, A, B - A, L, Material.neo_hookean(MU * 1e6), fibre_ea=644.0, n_fibres=6)
    st = solve(d, np.array([0.0] + [r[0] for r in rows]) * PSI)
    print(f'felupe: {nh} hex8 + {nt} trusses, {dt:.1f} s wall to {rows[-1][0] if rows else 0:g} psi')
    print(f'{"psi":>4} | {"FEA λ_z":>8} {"φ deg":>7} {"b/B":>7} | {"continuum λ_z":>13} {"φ deg":>7} {"b/B":>7} | '
          f'{"Δφ %":>6}')
    worst = 0.0
    for i, (p, lam, rot, bb) in enumerate(rows, start=1):
        dphi = 100 * (rot - math.degrees(st.rotation[i])) / abs(math.degrees(st.rotation[i]))
        worst = max(worst, abs(dphi))
        print(f'{p:4g} | {lam:8.5f} {rot:7.2f} {bb:7.4f} | {st.lambda_z[i]:13.5f} {math.degrees(st.rotation[i]):7.2f} '
              f'{st.b_over_B[i]:7.4f} | {dphi:6.2f}')
    figure('fea.rotation_vs_continuum', 'felupe FEA vs continuum model, 40° FREE: largest rotation difference',
           worst if rows else None, '%', digits=2, target=('<=', 5.0))
    figure('fea.wall_s', 'felupe FEA run time (800 hex8 + 800 trusses)', dt, 's', digits=1)
    return 0


if __name__ == '__main__':
    sys.exit(main())
