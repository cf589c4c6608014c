"""Predicted lumped parameters: the k_e, k_t with which the lumped statics (thesis Eqs. 2.17/2.18)
best follow the continuum model over a pressure range, written as a free_params.yaml set.

    ./free predict --angle 40 --inner-radius 4.76 --wall 0.8 --length 130 \\
        --material ogden:mu=0.65e6,alpha=1.2 --p-max-psi 10 --params-out /tmp/free40.yaml
    ./free experiment ... --set simulator.params_file=/tmp/free40.yaml --set simulator.params_set=predicted

The fit, like the thesis's Sec. 6.1 identification (Fig. 6.8: Eqs. 2.17/2.18 solved for k_e, k_t
from measured s, φ at each pressure), starts from the equation error -- the continuum's
(s, φ) put into Eqs. 2.17/2.18, k_e = Σ F_drive·s / Σ s² -- and then minimises the output error,
the lumped model's own static equilibrium against the continuum's, normalised as thesis
Eq. (6.3) (by the largest |s| and |φ| of the continuum path).  Damping, end-cap mass and the
load are not predicted by statics: they default to the thesis's measured 40° FREE (Sec. 6.1,
Eqs. 6.1/6.2; App. A m_l = 0.028 kg, F_l = m_l·g).
"""
from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
from typing import List, Optional

import numpy as np

from free_continuum.tube import PSI, Design, InputError, Material, Statics, solve

C_E_DEFAULT = 0.34        # thesis Eq. (6.1), N·s/m
C_T_DEFAULT = 3.97e-5     # thesis Eq. (6.2), N·m·s/rad
M_L_DEFAULT = 0.028       # thesis App. A, kg
G = 9.81


@dataclasses.dataclass
class Prediction:
    design: Design
    k_e: float
    k_t: float
    continuum: Statics
    lumped_s: np.ndarray          # m, NaN where the lumped model has no equilibrium
    lumped_phi: np.ndarray        # rad
    rmsd_s: float                 # thesis Eq. (6.3), lumped vs continuum, fraction of max |s|
    rmsd_phi: float
    params: object                # free_sim.params.FreeParams
    notes: List[str]


def lumped_params(design: Design, k_e: float, k_t: float, *, end_cap_mass=M_L_DEFAULT, external_force=None,
                  external_moment=0.0, c_e=C_E_DEFAULT, c_t=C_T_DEFAULT):
    """The lumped model's FreeParams of ``design``: Γ, L and R = outer radius (the fibres' radius)."""
    from free_sim.params import FreeParams
    return FreeParams(winding_angle=design.winding_angle, length=design.length, radius=design.outer_radius,
                      k_e=k_e, k_t=k_t, c_e=c_e, c_t=c_t, end_cap_mass=end_cap_mass,
                      external_force=external_force, external_moment=external_moment, gravity=G)


def lumped_path(params, pressures):
    """Stable static equilibria (s, φ) of Eqs. 2.17/2.18 along ascending ``pressures``, by
    continuation from the unpressurised state (NaN from the first level without one)."""
    from scipy.optimize import root

    from free_sim.equations import ModelDomainError, pressure_loads

    def f(x, p):
        f_p, m_p = pressure_loads(params, x[0], x[1], p)
        return np.array([(params.force_load - params.k_e * x[0] + f_p) / params.k_e,
                         (params.external_moment - params.k_t * x[1] + m_p) / params.k_t])

    s = np.full(len(pressures), np.nan)
    phi = np.full(len(pressures), np.nan)
    x = np.array([params.force_load / params.k_e, params.external_moment / params.k_t])
    for i, p in enumerate(pressures):
        try:
            sol = root(f, x, args=(float(p),), method='hybr', options={'xtol': 1e-12})
            if not sol.success:
                break
            xs = sol.x
            J = np.empty((2, 2))     # stability: the linearisation's eigenvalues in the left half plane
            for j in range(2):
                h = np.zeros(2)
                h[j] = 1e-7 * max(1e-3, abs(xs[j]))
                J[:, j] = (f(xs + h, float(p)) - f(xs - h, float(p))) / (2 * h[j])
        except (ModelDomainError, ValueError, ZeroDivisionError, OverflowError):
            break
        if not np.all(np.linalg.eigvals(J).real < 0):
            break
        x = xs
        s[i], phi[i] = x
    return s, phi


def _rmsd(a, b, scale):
    """Thesis Eq. (6.3) over the levels where both have a value."""
    m = np.isfinite(a) & np.isfinite(b)
    if scale <= 0.0 or not m.any():
        return float('nan')
    return float(np.sqrt(np.mean(((a[m] - b[m]) / scale) ** 2)))


def predict(design: Design, p_max: float, *, levels: int = 10, end_cap_mass: float = M_L_DEFAULT,
            external_force: Optional[float] = None, c_e: float = C_E_DEFAULT, c_t: float = C_T_DEFAULT,
            continuum: Optional[Statics] = None) -> Prediction:
    """k_e, k_t of ``design`` over (0, p_max] Pa.  InputError if the continuum model has fewer than
    two levels with an equilibrium (nothing to fit)."""
    from scipy.optimize import least_squares

    from free_sim.equations import pressure_loads
    if not (math.isfinite(p_max) and p_max > 0):
        raise InputError(f'maximum pressure must be a positive number, got {p_max!r}')
    if int(levels) != levels or levels < 2:
        raise InputError(f'levels must be an integer ≥ 2, got {levels!r}')
    if not (math.isfinite(end_cap_mass) and end_cap_mass > 0):
        raise InputError(f'end-cap mass must be positive, got {end_cap_mass!r} kg')
    force = end_cap_mass * G if external_force is None else float(external_force)
    pressures = np.linspace(0.0, p_max, int(levels) + 1)
    st = continuum or solve(design, pressures, end_force=force)
    notes = []
    if st.message:
        notes.append(f'continuum: {st.message}')
    good = st.ok & (st.pressure > 0)
    if np.count_nonzero(good) < 2:
        raise InputError(f'no k_e, k_t to fit: the continuum model has fewer than two pressure levels with an '
                         f'equilibrium up to {p_max / PSI:.4g} psi ({st.message})')
    P, s_c, phi_c = st.pressure[good], st.elongation[good], st.rotation[good]
    s0 = st.elongation[0] if st.ok[0] else 0.0      # the load's sag at p = 0
    # equation error (thesis Sec. 6.1, Fig. 6.8): the continuum's (s, φ) in Eqs. 2.17/2.18
    ref = lumped_params(design, 1.0, 1.0, end_cap_mass=end_cap_mass, external_force=force, c_e=c_e, c_t=c_t)
    fd, md = [], []
    for p, s, phi in zip(P, s_c, phi_c):
        f_p, m_p = pressure_loads(ref, float(s), float(phi), float(p))
        fd.append(f_p + force)
        md.append(m_p)
    fd, md = np.array(fd), np.array(md)
    k_e0 = float(fd @ s_c / (s_c @ s_c)) if s_c @ s_c > 0 else float('nan')
    k_t0 = float(md @ phi_c / (phi_c @ phi_c)) if phi_c @ phi_c > 0 else float('nan')
    if not (math.isfinite(k_e0) and k_e0 > 0):
        notes.append(f'equation-error k_e = {k_e0:.4g} N/m is not positive: the lumped axial drive '
                     'π r² P (1 - 2cot²γ) points against the continuum elongation (near the reversal angle '
                     'the two models disagree in sign); k_e started from the unpressurised stiffness')
        k_e0 = abs(force / s0) if s0 else 1e4
    if not (math.isfinite(k_t0) and k_t0 > 0):
        notes.append(f'equation-error k_t = {k_t0:.4g} N·m/rad is not positive')
        k_t0 = 0.05
    s_scale = float(np.max(np.abs(s_c))) or 1e-9
    phi_scale = float(np.max(np.abs(phi_c))) or 1e-9

    def resid(theta):
        prm = lumped_params(design, math.exp(theta[0]), math.exp(theta[1]), end_cap_mass=end_cap_mass,
                            external_force=force, c_e=c_e, c_t=c_t)
        s_l, phi_l = lumped_path(prm, P)
        r = np.concatenate([(s_l - s_c) / s_scale, (phi_l - phi_c) / phi_scale])
        return np.where(np.isfinite(r), r, 10.0)

    sol = least_squares(resid, [math.log(k_e0), math.log(k_t0)], x_scale=1.0, diff_step=1e-4, xtol=1e-10)
    k_e, k_t = (float(math.exp(v)) for v in sol.x)
    prm = lumped_params(design, k_e, k_t, end_cap_mass=end_cap_mass, external_force=force, c_e=c_e, c_t=c_t)
    s_l, phi_l = lumped_path(prm, P)
    if not np.all(np.isfinite(phi_l)):
        lost = P[~np.isfinite(phi_l)]
        notes.append(f'the lumped model has no equilibrium from {lost[0] / PSI:.4g} psi on (Eq. 2.2 unwinding, '
                     f'{lost.size} of {P.size} levels; RMSD over the others)')
    return Prediction(design, k_e, k_t, st, s_l, phi_l, _rmsd(s_l, s_c, s_scale), _rmsd(phi_l, phi_c, phi_scale),
                      prm, notes)


# ------------------------------------------------------------------------ parameter file
def parameter_set(pred: Prediction, p_max: float) -> dict:
    d, prm = pred.design, pred.params
    desc = (f'Predicted by free_continuum from geometry and material: Γ = {math.degrees(d.winding_angle):g}°, '
            f'inner radius {d.inner_radius * 1e3:g} mm, wall {d.wall * 1e3:g} mm, L = {d.length * 1e3:g} mm, '
            f'{d.material.label()}, fibres '
            f'{"inextensible" if d.fibre_ea is None else f"EA = {d.fibre_ea:g} N"}; k_e, k_t fitted to the '
            f'continuum statics over 0-{p_max / PSI:g} psi (RMSD Eq. 6.3: s {pred.rmsd_s:.3f}, '
            f'φ {pred.rmsd_phi:.3f}); damping and end cap not predicted (thesis Sec. 6.1 / App. A values).')
    return {
        'description': desc,
        'winding_angle_deg': float(math.degrees(d.winding_angle)),
        'length': float(d.length),
        'radius': float(d.outer_radius),
        'k_e': float(f'{pred.k_e:.6g}'),
        'k_t': float(f'{pred.k_t:.6g}'),
        'c_e': float(prm.c_e),
        'c_t': float(prm.c_t),
        'end_cap_mass': float(prm.end_cap_mass),
        'end_cap_inertia': None,
        'external_force': float(prm.external_force) if prm.external_force is not None else None,
        'external_moment': float(prm.external_moment),
        'gravity': float(prm.gravity),
    }


def write_parameter_file(path: str, name: str, entry: dict) -> None:
    """Add (or replace) set ``name`` in the parameter file ``path`` (created if absent).
    InputError if ``path`` exists and is not a parameter file."""
    import yaml
    doc = {'parameter_sets': {}}
    if os.path.exists(path):
        try:
            with open(path, encoding='utf-8') as fh:
                old = yaml.safe_load(fh)
        except (OSError, yaml.YAMLError) as exc:
            raise InputError(f'{path}: exists and is not a readable YAML parameter file '
                             f'({exc.__class__.__name__})') from None
        if old is not None:
            if not (isinstance(old, dict) and isinstance(old.get('parameter_sets'), dict)):
                raise InputError(f'{path}: exists and is not a parameter file (no top-level parameter_sets mapping); '
                                 'not overwritten')
            doc = old
    doc['parameter_sets'][name] = entry
    text = ('# FREE lumped-model parameter sets (free_sim.params.load_parameter_set); '
            'written by ./free predict\n' + yaml.safe_dump(doc, sort_keys=False, allow_unicode=True, width=100))
    try:
        with open(path, 'w', encoding='utf-8') as fh:
            fh.write(text)
    except OSError as exc:
        raise InputError(f'{path}: cannot write ({exc.strerror})') from None


# ------------------------------------------------------------------------------- CLI
class OneLineParser(argparse.ArgumentParser):
    """argparse whose errors are one line on stderr, exit 2."""

    def error(self, message):
        self.exit(2, f'{self.prog}: {message}\n')


def add_design_args(ap):
    ap.add_argument('--angle', type=float, required=True, metavar='DEG',
                    help='winding angle Γ, deg, signed (thesis convention: from the axis; Γ > 0 rotates negatively)')
    ap.add_argument('--inner-radius', type=float, required=True, metavar='MM')
    ap.add_argument('--wall', type=float, required=True, metavar='MM')
    ap.add_argument('--length', type=float, required=True, metavar='MM')
    ap.add_argument('--material', default='ogden:mu=0.65e6,alpha=1.2',
                    help='ogden:mu=PA,alpha=A or neo-hookean:mu=PA (default: thesis Sec. 4.5 latex)')
    ap.add_argument('--fibre-ea', type=float, default=None, metavar='N',
                    help='EA of each fibre, N (default: inextensible; thesis Sec. 4.4 measured 238-644 N)')
    ap.add_argument('--n-fibres', type=int, default=6, help='number of fibres (only with --fibre-ea)')


def design_from_args(a) -> Design:
    mat = Material.parse(a.material)
    return Design.from_mm_deg(a.angle, a.inner_radius, a.wall, a.length, mat, fibre_ea=a.fibre_ea,
                              n_fibres=a.n_fibres)


def main(argv=None) -> int:
    ap = OneLineParser(prog='./free predict', description=__doc__.split('\n\n')[0],
                       formatter_class=argparse.RawDescriptionHelpFormatter)
    add_design_args(ap)
    ap.add_argument('--p-max-psi', type=float, required=True, metavar='P', help='pressure range 0..P psi')
    ap.add_argument('--levels', type=int, default=10, help='pressure levels in the fit (default 10)')
    ap.add_argument('--params-out', metavar='PATH', help='parameter file to write (the set is added/replaced)')
    ap.add_argument('--name', default='predicted', help='parameter set name (default: predicted)')
    ap.add_argument('--end-cap-mass', type=float, default=M_L_DEFAULT, metavar='KG')
    a = ap.parse_args(argv)
    try:
        design = design_from_args(a)
        if not (math.isfinite(a.p_max_psi) and a.p_max_psi > 0):
            raise InputError(f'--p-max-psi must be a positive number, got {a.p_max_psi!r}')
        if not a.name or not all(ch.isalnum() or ch in '_-' for ch in a.name):
            raise InputError(f'--name {a.name!r}: letters, digits, _ and - only')
        pred = predict(design, a.p_max_psi * PSI, levels=a.levels, end_cap_mass=a.end_cap_mass)
        if a.params_out:
            write_parameter_file(a.params_out, a.name, parameter_set(pred, a.p_max_psi * PSI))
    except InputError as exc:
        print(f'./free predict: {exc}', file=sys.stderr)
        return 2
    print(report(pred))
    if a.params_out:
        print(f'wrote parameter set {a.name!r} to {a.params_out}\n'
              f'  ./free experiment ... --set simulator.params_file={os.path.abspath(a.params_out)} '
              f'--set simulator.params_set={a.name}')
    return 0


def report(pred: Prediction) -> str:
    st = pred.continuum
    good = st.ok & (st.pressure > 0)
    lines = [f'design: Γ = {math.degrees(pred.design.winding_angle):g}° (Connolly α = '
             f'{90 - abs(math.degrees(pred.design.winding_angle)):g}°), A = {pred.design.inner_radius * 1e3:g} mm, '
             f'wall {pred.design.wall * 1e3:g} mm, L = {pred.design.length * 1e3:g} mm, {pred.design.material.label()}',
             f'predicted k_e = {pred.k_e:.5g} N/m, k_t = {pred.k_t:.5g} N·m/rad   '
             f'(RMSD Eq. 6.3 lumped vs continuum: s {pred.rmsd_s:.3f}, φ {pred.rmsd_phi:.3f})',
             f'{"p psi":>7} {"λ_z":>8} {"s mm":>8} {"φ deg":>8} {"b/B":>7} | {"lumped s mm":>11} {"φ deg":>8}']
    for k, i in enumerate(np.flatnonzero(good)):
        lines.append(f'{st.pressure[i] / PSI:7.3f} {st.lambda_z[i]:8.5f} {st.elongation[i] * 1e3:8.3f} '  # noqa: E501
                     f'{math.degrees(st.rotation[i]):8.2f} {st.b_over_B[i]:7.4f} | {pred.lumped_s[k] * 1e3:11.3f} '
                     f'{math.degrees(pred.lumped_phi[k]):8.2f}')
    lines += [f'note: {n}' for n in pred.notes]
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
