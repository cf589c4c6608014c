"""Continuum statics of one FREE: a thick-walled incompressible hyperelastic tube with one
family of helical fibres, closed ends, under gauge pressure, end force and end moment.

Pure numpy/scipy (no rclpy); SI units.  See docs/continuum.md for the derivation and sources.

Kinematics (Rivlin's extension-inflation-torsion of an incompressible tube, the family the
analytic models of Connolly, Walsh & Bertoldi 2017 (PNAS) and Sedal et al. 2018 use).  Reference
(R, Θ, Z), A ≤ R ≤ B = A + wall, 0 ≤ Z ≤ L; deformed

    r² = b² - (B² - R²)/λ,   θ = Θ + φ·Z/L,   z = λ·Z,

with λ = λ_z the axial stretch, φ the rotation of the end cap Z = L (rad, right-handed about
+Z, Z from the fixed end towards the cap -- the lumped model's φ and s = (λ - 1)·L) and
β = b/B the outer radial expansion.  Incompressibility is exact (r dr = R dR / λ).

Fibres: one family wound on the outer surface R = B, n_fibres fibres, reference direction
M = cosΓ e_Z + sinΓ e_Θ.  Γ is the thesis's winding angle (measured from the tube axis,
signed: Γ > 0 is a right-handed helix).  Connolly et al. measure their fibre angle from the
circumferential direction: α_Connolly = 90° - |Γ|.  Fibre stretch (membrane / rebar layer):

    λ_f² = (β sinΓ + β B cosΓ φ/L)² + (λ cosΓ)².

Fibres are inextensible (λ_f = 1, eliminated exactly) or linear, tension T = EA·(λ_f - 1),
carrying compression too like the thesis's truss elements (Sec. 4.1; Sec. 4.4: EA = 238-644 N
for the cotton thread).

Elastomer: first-order Ogden in the Abaqus normalisation (the thesis's ch. 4 FEA ran in
Abaqus), W = 2μ/α² (λ1^α + λ2^α + λ3^α - 3), μ the initial shear modulus; α = 2 is the
neo-Hookean W = μ/2 (I1 - 3).  (Thesis Eq. (4.2) prints 2μ/α; with that factor μ would not
be the shear modulus -- see docs/continuum.md.)

Equilibrium: the deformation family is kinematically exact, so the field equations reduce to
three global ones, the stationarity of the potential energy

    Π(λ, β, φ) = ∫ W dV + n_f·EA/2·(λ_f - 1)₊²·L/cosΓ - p·(π a² λ L - π A² L) - F·(λ - 1)L - M·φ

(the pressure works on the closed cavity, end caps included; a² = b² - (B² - A²)/λ).
The radial equilibrium through the wall is integrated by Gauss-Legendre quadrature inside
∫ W dV.  Solutions are followed by continuation in p with Newton steps on ∂Π = 0; an
equilibrium is accepted only where the Hessian of Π is positive definite (stable under
pressure control).  Where none is found the result says so (``ok`` False, ``message``),
never by raising.
"""
from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

PSI = 6894.757293168361   # Pa per psi


class InputError(ValueError):
    """A geometry, material or load outside the model's range (one-line message)."""


@dataclasses.dataclass(frozen=True)
class Material:
    """First-order Ogden (Abaqus normalisation): μ initial shear modulus (Pa), α ≠ 0."""
    mu: float
    alpha: float = 2.0
    name: str = 'ogden'

    def __post_init__(self):
        if not (math.isfinite(self.mu) and self.mu > 0.0):
            raise InputError(f'material: mu must be a positive number of Pa, got {self.mu!r}')
        if not (math.isfinite(self.alpha) and self.alpha != 0.0):
            raise InputError(f'material: alpha must be a non-zero number, got {self.alpha!r}')

    @classmethod
    def neo_hookean(cls, mu: float) -> 'Material':
        return cls(mu=mu, alpha=2.0, name='neo-hookean')

    @classmethod
    def parse(cls, text: str) -> 'Material':
        """``ogden:mu=0.65e6,alpha=1.2`` or ``neo-hookean:mu=0.4e6`` (Pa)."""
        kind, _, rest = str(text).partition(':')
        kind = kind.strip().lower().replace('_', '-')
        if kind not in ('ogden', 'neo-hookean', 'neohookean'):
            raise InputError(f'material {text!r}: kind must be ogden or neo-hookean '
                             '(e.g. ogden:mu=0.65e6,alpha=1.2)')
        values = {}
        for item in filter(None, (s.strip() for s in rest.split(','))):
            key, eq, val = item.partition('=')
            key = key.strip()
            if not eq or key not in ('mu', 'alpha'):
                raise InputError(f'material {text!r}: expected mu=PA[,alpha=A], got {item!r}')
            try:
                values[key] = float(val)
            except ValueError:
                raise InputError(f'material {text!r}: {key} must be a number, got {val!r}') from None
        if 'mu' not in values:
            raise InputError(f'material {text!r}: mu=PA is required')
        if kind == 'ogden':
            return cls(mu=values['mu'], alpha=values.get('alpha', 2.0))
        if 'alpha' in values and values['alpha'] != 2.0:
            raise InputError(f'material {text!r}: neo-hookean has alpha = 2')
        return cls.neo_hookean(values['mu'])

    def label(self) -> str:
        if self.name == 'neo-hookean':
            return f'neo-hookean:mu={self.mu:g}'
        return f'ogden:mu={self.mu:g},alpha={self.alpha:g}'


@dataclasses.dataclass(frozen=True)
class Design:
    """Geometry (m), winding angle (rad, signed, thesis convention), material and fibres.

    fibre_ea None: inextensible fibres; else EA (N) of each of n_fibres linear fibres.
    """
    winding_angle: float
    inner_radius: float
    wall: float
    length: float
    material: Material
    fibre_ea: Optional[float] = None
    n_fibres: int = 6

    def __post_init__(self):
        g = self.winding_angle
        if not (math.isfinite(g) and 0.0 < abs(g) < math.pi / 2):
            raise InputError(f'winding angle must be in (-90°, 90°) and not 0, got '
                             f'{math.degrees(g) if math.isfinite(g) else g!r}°')
        for name in ('inner_radius', 'wall', 'length'):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise InputError(f'{name} must be a positive length, got {v!r} m')
        if self.fibre_ea is not None and not (math.isfinite(self.fibre_ea) and self.fibre_ea > 0.0):
            raise InputError(f'fibre EA must be a positive number of N (or inextensible), got {self.fibre_ea!r}')
        if int(self.n_fibres) != self.n_fibres or self.n_fibres < 1:
            raise InputError(f'n_fibres must be a positive integer, got {self.n_fibres!r}')

    @classmethod
    def from_mm_deg(cls, angle_deg, inner_radius_mm, wall_mm, length_mm, material, **kw) -> 'Design':
        for name, v in (('angle', angle_deg), ('inner radius', inner_radius_mm), ('wall', wall_mm),
                        ('length', length_mm)):
            if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
                raise InputError(f'{name} must be a finite number, got {v!r}')
        return cls(math.radians(angle_deg), inner_radius_mm * 1e-3, wall_mm * 1e-3, length_mm * 1e-3,
                   material, **kw)

    @property
    def outer_radius(self) -> float:
        return self.inner_radius + self.wall


@dataclasses.dataclass
class Statics:
    """Equilibrium path over pressure.  Arrays of len(pressure); entries where ``ok`` is False
    are NaN (no stable equilibrium reached there)."""
    pressure: np.ndarray          # Pa
    lambda_z: np.ndarray          # axial stretch (L + s)/L, thesis Eq. (4.1)
    rotation: np.ndarray          # end-cap rotation φ, rad (right-handed about +Z; sign like the lumped φ)
    b_over_B: np.ndarray          # outer radial expansion
    a_over_A: np.ndarray          # inner radial expansion
    fibre_stretch: np.ndarray
    ok: np.ndarray                # bool
    message: str                  # '' if every level has an equilibrium, else why not
    design: Design = None

    @property
    def elongation(self) -> np.ndarray:
        """s = (λ_z - 1)·L, m."""
        return (self.lambda_z - 1.0) * self.design.length

    @property
    def twist_per_length(self) -> np.ndarray:
        """τ = φ / L, rad/m of reference length (thesis Figs. 4.17-4.19, Connolly's τ)."""
        return self.rotation / self.design.length

    @property
    def limit_pressure(self) -> Optional[float]:
        """Lowest pressure level without equilibrium (Pa), None if all have one."""
        bad = np.flatnonzero(~self.ok)
        return float(self.pressure[bad[0]]) if bad.size else None


# ---------------------------------------------------------------------------- energy
_NQ = 8
_XQ, _WQ = np.polynomial.legendre.leggauss(_NQ)


class _Energy:
    """Π of a design as a function of a batch of reduced variables x (k, n)."""

    def __init__(self, d: Design, pressure, force, moment, hold_twist: Optional[float]):
        self.d = d
        A, B, L = d.inner_radius, d.outer_radius, d.length
        self.A, self.B, self.L = A, B, L
        self.R = 0.5 * (B - A) * _XQ + 0.5 * (B + A)
        self.wR = 0.5 * (B - A) * _WQ * self.R * 2.0 * math.pi * L     # dV weights
        self.Vw = math.pi * (B * B - A * A) * L
        self.scale = 1.0 / (d.material.mu * self.Vw)
        self.p, self.F, self.M = float(pressure), float(force), float(moment)
        self.hold = hold_twist
        self.c, self.s = math.cos(d.winding_angle), math.sin(d.winding_angle)
        self.sgn = 1.0 if d.winding_angle > 0 else -1.0
        self.inext = d.fibre_ea is None
        self.n = (1 if self.hold is not None else 2) if self.inext else (2 if self.hold is not None else 3)

    # reduced variables -> (λ, β, φ), NaN outside the kinematic domain
    def full(self, x):
        x = np.atleast_2d(x)
        lam = x[:, 0]
        B, L, c, s = self.B, self.L, self.c, self.s
        if self.inext:
            with np.errstate(invalid='ignore'):
                S = self.sgn * np.sqrt(1.0 - (lam * c) ** 2)
            if self.hold is not None:
                phi = np.full_like(lam, self.hold)
                beta = S / (s + B * c * phi / L)
            else:
                beta = x[:, 1]
                phi = L / (B * c) * (S / beta - s)
        else:
            beta = x[:, 1]
            phi = np.full_like(lam, self.hold) if self.hold is not None else x[:, 2]
        return lam, beta, phi

    def kinematics(self, lam, beta, phi):
        A, B = self.A, self.B
        b2 = (beta * B) ** 2
        a2 = b2 - (B * B - A * A) / lam
        r2 = b2[:, None] - (B * B - self.R[None, :] ** 2) / lam[:, None]
        return a2, r2

    def __call__(self, x):
        lam, beta, phi = self.full(x)
        d, mat = self.d, self.d.material
        with np.errstate(invalid='ignore', divide='ignore', over='ignore'):
            a2, r2 = self.kinematics(lam, beta, phi)
            bad = ~(np.isfinite(lam) & np.isfinite(beta) & np.isfinite(phi) & (lam > 0) & (beta > 0)
                    & (a2 > 0))
            u2 = r2 / self.R[None, :] ** 2
            g2 = r2 * (phi[:, None] / self.L) ** 2
            l2 = lam[:, None] ** 2
            T = u2 + g2 + l2
            D = u2 * l2
            disc = np.sqrt(np.maximum(T * T - 4.0 * D, 0.0))
            e2 = 0.5 * (T + disc)
            e3 = D / e2
            er = 1.0 / D                                   # λ_r² = 1/(u²λ²)
            h = 0.5 * mat.alpha
            W = 2.0 * mat.mu / mat.alpha ** 2 * (er ** h + e2 ** h + e3 ** h - 3.0)
            U = W @ self.wR
            lf = np.sqrt((beta * (self.s + self.B * self.c * phi / self.L)) ** 2 + (lam * self.c) ** 2)
            if not self.inext:      # linear truss, tension and compression (thesis Sec. 4.1)
                U = U + d.n_fibres * d.fibre_ea * 0.5 * (lf - 1.0) ** 2 * self.L / abs(self.c)
            V = math.pi * a2 * lam * self.L - math.pi * self.A ** 2 * self.L
            P = U - self.p * V - self.F * (lam - 1.0) * self.L - self.M * phi
            P = np.where(bad | ~np.isfinite(P), np.nan, P * self.scale)
        return P

    def grad_hess(self, x, h=2e-5):
        """Central-difference gradient and Hessian of Π at x, one batched evaluation."""
        n = x.size
        E = np.eye(n) * h
        pts = [x]
        pts += [x + E[i] for i in range(n)] + [x - E[i] for i in range(n)]
        pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]
        for i, j in pairs:
            pts += [x + E[i] + E[j], x + E[i] - E[j], x - E[i] + E[j], x - E[i] - E[j]]
        f = self(np.array(pts))
        f0, fp, fm = f[0], f[1:1 + n], f[1 + n:1 + 2 * n]
        g = (fp - fm) / (2 * h)
        H = np.diag((fp - 2 * f0 + fm) / (h * h))
        k = 1 + 2 * n
        for i, j in pairs:
            v = (f[k] - f[k + 1] - f[k + 2] + f[k + 3]) / (4 * h * h)
            H[i, j] = H[j, i] = v
            k += 4
        return f0, g, H


def _newton(E: _Energy, x, tol=1e-15, max_iter=40):
    """Stable stationary point of E near x, or (None, reason)."""
    for _ in range(max_iter):
        f0, g, H = E.grad_hess(x)
        if not (np.isfinite(f0) and np.all(np.isfinite(g)) and np.all(np.isfinite(H))):
            return None, 'outside the kinematic domain'
        try:
            np.linalg.cholesky(H)
        except np.linalg.LinAlgError:
            return None, 'no stable equilibrium (energy Hessian not positive definite)'
        dx = -np.linalg.solve(H, g)
        if -(g @ dx) < tol or np.max(np.abs(dx)) < 1e-10:   # Newton decrement / step: at FD noise
            return x + dx, ''
        t = 1.0
        for _ in range(30):
            fn = E(x + t * dx)[0]
            if np.isfinite(fn) and fn <= f0 + 1e-4 * t * (g @ dx) + 1e-13 * (1.0 + abs(f0)):
                break
            t *= 0.5
        else:
            return None, 'line search failed'
        x = x + t * dx
    return None, 'Newton did not converge'


def _start(E: _Energy):
    if E.n == 1:
        return np.array([1.0])
    if E.n == 2:
        return np.array([1.0, 1.0])
    return np.array([1.0, 1.0, 0.0])


def solve(design: Design, pressures, end_force: float = 0.0, end_moment: float = 0.0,
          hold_twist: Optional[float] = None, substeps: int = 6) -> Statics:
    """Equilibrium path of ``design`` at the ascending gauge ``pressures`` (Pa).

    end_force F (N, along +Z, pulling the cap away from the fixed end) and end_moment M
    (N·m, right-handed about +Z) are dead loads.  hold_twist: prescribe the end rotation
    (rad; e.g. 0.0 for a cap held against rotation) instead of the moment.
    Continuation from the unloaded tube; at each level up to ``substeps`` halvings of the
    pressure step are tried before the level is declared without equilibrium (and all higher
    levels with it).
    """
    p = np.asarray(pressures, dtype=float).ravel()
    if p.size == 0 or not np.all(np.isfinite(p)) or np.any(p < 0) or np.any(np.diff(p) < 0):
        raise InputError('pressures must be finite, ≥ 0 and ascending')
    for name, v in (('end force', end_force), ('end moment', end_moment)):
        if not math.isfinite(v):
            raise InputError(f'{name} must be finite, got {v!r}')
    out = {k: np.full(p.size, np.nan) for k in ('lam', 'beta', 'phi', 'alpha', 'lf')}
    ok = np.zeros(p.size, bool)
    message = ''
    # unloaded start, then loads ramped with the pressure (end loads first, at p = 0)
    E0 = _Energy(design, 0.0, end_force, end_moment, hold_twist)
    x, why = _ramp(design, _start(E0), 0.0, 0.0, end_force, end_moment, hold_twist, substeps, loads=True)
    p_prev = 0.0
    for i, pi in enumerate(p):
        if x is None:
            message = message or f'no equilibrium with the end loads alone: {why}'
            break
        xn, why = _ramp(design, x, p_prev, pi, end_force, end_moment, hold_twist, substeps)
        if xn is None:
            message = (f'no equilibrium at p = {pi:.6g} Pa ({pi / PSI:.4g} psi) and above: {why} '
                       f'(last equilibrium {p_prev:.6g} Pa)')
            break
        x, p_prev = xn, pi
        E = _Energy(design, pi, end_force, end_moment, hold_twist)
        lam, beta, phi = (v[0] for v in E.full(x))
        a2, _ = E.kinematics(np.array([lam]), np.array([beta]), np.array([phi]))
        out['lam'][i], out['beta'][i], out['phi'][i] = lam, beta, phi
        out['alpha'][i] = math.sqrt(a2[0]) / design.inner_radius
        out['lf'][i] = math.hypot(beta * (E.s + E.B * E.c * phi / E.L), lam * E.c)
        ok[i] = True
    return Statics(p, out['lam'], out['phi'], out['beta'], out['alpha'], out['lf'], ok, message, design)


def _ramp(design, x, p0, p1, F, M, hold, substeps, loads=False):
    """Follow the equilibrium from p0 to p1 (or, loads=True, the end loads from 0 to F, M)."""
    frac, step, why = 0.0, 1.0, ''
    halvings = 0
    while frac < 1.0:
        t = min(1.0, frac + step)
        if loads:
            E = _Energy(design, 0.0, F * t, M * t, hold)
        else:
            E = _Energy(design, p0 + (p1 - p0) * t, F, M, hold)
        xn, why = _newton(E, x)
        if xn is None:
            halvings += 1
            if halvings > substeps:
                return None, why
            step *= 0.5
            continue
        x, frac = xn, t
    return x, why
