"""Continuum model of a FREE against sources outside the code: closed forms, the thesis (ch. 4, 6),
and Connolly et al. 2015 as the thesis quotes it (Sec. 4.2; their fibre angle is 90° - Γ)."""
import math

import numpy as np
import pytest
from free_continuum.tube import PSI, Design, InputError, Material, solve
from scipy.optimize import brentq, minimize_scalar

LATEX = Material(0.65e6, 1.2)               # thesis Sec. 4.5: Ogden α = 1.2, μ = 0.65 MPa


def ch4(angle_deg, **kw):
    """The thesis's ch. 4 FREE (Sec. 4.6, Figs. 4.8/4.9): ID 9.52 mm, wall 0.8 mm, L 130 mm."""
    return Design.from_mm_deg(angle_deg, 4.76, 0.8, 130.0, kw.pop('material', LATEX), **kw)


PS = np.array([0.0, 2.5, 5.0, 7.5, 10.0]) * PSI


def test_small_pressure_matches_lame_closed_end_tube():
    """Linear elasticity, incompressible thick tube with closed ends (Lamé): outer hoop strain
    p·A²/(2μ(B² - A²)), no axial strain.  Fibres made negligible (EA = 1 µN)."""
    mu, A, B, p = 0.65e6, 4.76e-3, 5.56e-3, 50.0
    for mat in (Material(mu, 1.2), Material.neo_hookean(mu)):
        r = solve(Design(0.7, A, B - A, 0.13, mat, fibre_ea=1e-6), [0.0, p])
        assert r.b_over_B[1] - 1 == pytest.approx(p * A * A / (2 * mu * (B * B - A * A)), rel=2e-3)
        assert abs(r.lambda_z[1] - 1) < 1e-3 * (r.b_over_B[1] - 1)


def test_unpressurised_stiffness_without_fibres_is_the_elastic_tube():
    """E = 3μ (incompressible): k_e = 3μ·π(B² - A²)/L, k_t = μ·π(B⁴ - A⁴)/(2L)."""
    mu, A, B, L = 0.4e6, 4.76e-3, 6.0e-3, 0.11
    d = Design(0.7, A, B - A, L, Material(mu, 0.8), fibre_ea=1e-9)
    F, M = 0.02, 2e-5
    s = (solve(d, [0.0], end_force=F).lambda_z[0] - 1) * L
    phi = solve(d, [0.0], end_moment=M).rotation[0]
    assert F / s == pytest.approx(3 * mu * math.pi * (B * B - A * A) / L, rel=2e-3)
    assert M / phi == pytest.approx(mu * math.pi * (B ** 4 - A ** 4) / (2 * L), rel=2e-3)


@pytest.mark.parametrize('angle', [30.0, 70.0])
def test_membrane_without_elastomer_stiffness_settles_at_the_magic_angle(angle):
    """Inextensible fibres on a membrane of negligible stiffness, cap held against rotation:
    the cavity volume is maximal at cos²γ = 1/3, tan²γ = 2 (γ = 54.74°, thesis Sec. 4.2/4.8,
    Roylance).  The length follows from the fibre: λ_z = cosγ / cosΓ."""
    d = Design.from_mm_deg(angle, 5.0, 0.01, 100.0, Material(1e3, 2.0))
    r = solve(d, [0.0, 1e4, 5e4], hold_twist=0.0)
    gamma = math.acos(r.lambda_z[-1] * math.cos(d.winding_angle))
    assert math.tan(gamma) ** 2 == pytest.approx(2.0, rel=2e-3)
    assert r.lambda_z[-1] == pytest.approx(math.sqrt(1 / 3) / math.cos(d.winding_angle), rel=2e-3)


def _reversal(p):
    return brentq(lambda a: solve(ch4(a), PS[PS <= p]).lambda_z[-1] - 1.0, 40.0, 56.0, xtol=0.05)


def test_elongation_reverses_between_45_and_50_degrees_at_10_psi():
    """Thesis Sec. 4.7 / Fig. 4.17 (Abaqus, same FREE): the transition between contraction and
    elongation is 'at approximately 45° to 50°' (contraction below).  Sec. 6.1 measured it
    'between the 40° and 50° winding angles'.  The model gives ≈ 46.7° at 10 psi; at vanishing
    pressure it tends to the membrane's 54.7° (≈ 54° at 1 psi): the elastomer's part grows with strain."""
    a10 = _reversal(10 * PSI)
    assert 45.0 <= a10 <= 50.0
    assert (solve(ch4(40.0), PS).lambda_z[-1] < 1.0) and (solve(ch4(60.0), PS).lambda_z[-1] > 1.0)


def test_rotation_per_pressure_is_largest_near_60_degrees():
    """Connolly et al. 2015 (quoted in thesis Sec. 4.2): twist per length is largest at ≈ 30° of
    *their* angle, i.e. Γ ≈ 60°; thesis Sec. 6.2 reads its Sec. 4.7 FEA the same way ('the 60° FREE
    produces the largest rotation at 10 psi' of 40/50/60/70°).  The model: ≈ 61° at 10 psi.
    Disagreement: Sec. 4.7's text says 'approximately 30°' -- 31° off; that figure is Connolly's
    convention carried over (the thesis's own Sec. 6.2 contradicts it)."""
    best = minimize_scalar(lambda a: solve(ch4(a), PS).rotation[-1], bounds=(45.0, 75.0),
                           method='bounded', options={'xatol': 0.5}).x
    assert 55.0 <= best <= 65.0
    rot = {a: abs(solve(ch4(a), PS).rotation[-1]) for a in (40.0, 50.0, 60.0, 70.0)}
    assert max(rot, key=rot.get) == 60.0


def test_expansion_falls_as_the_fibres_turn_towards_the_hoop():
    """Thesis Sec. 4.7 / Fig. 4.18: 'greater expansion is observed with lower fiber angles'."""
    bb = [solve(ch4(a), PS).b_over_B[-1] for a in range(10, 81, 10)]
    assert all(x > y for x, y in zip(bb, bb[1:])) and bb[-1] > 1.0


def test_rotation_sign_follows_the_lumped_models_convention():
    """DESIGN.md / thesis Fig. 2.14: Γ > 0 rotates negatively with pressure, Γ < 0 positively, mirrored."""
    pos, neg = solve(ch4(40.0), PS), solve(ch4(-40.0), PS)
    assert np.all(pos.rotation[1:] < 0)
    np.testing.assert_allclose(neg.rotation, -pos.rotation, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(neg.lambda_z, pos.lambda_z, rtol=1e-9)


def test_cotton_fibre_stiffness_hardly_matters():
    """Thesis Sec. 4.4/4.7 (Fig. 4.20): with EA in 238-644 N the fibre stiffness 'has little effect'.
    Model: EA = 238 N (6 fibres) changes the 10-psi rotation of the 40° FREE by < 3 % against
    inextensible fibres."""
    ref = solve(ch4(40.0), PS)
    soft = solve(ch4(40.0, fibre_ea=238.0), PS)
    assert soft.rotation[-1] == pytest.approx(ref.rotation[-1], rel=0.03)
    assert soft.b_over_B[-1] == pytest.approx(ref.b_over_B[-1], rel=0.01)
    assert np.all(soft.fibre_stretch[1:] > 1.0)


def test_unpressurised_40_degree_free_against_the_measured_stiffness():
    """Thesis Sec. 6.1 (Fig. 6.7): unpressurised 40° FREEs measured k_e = 600 N/m, k_t = 0.018 N·m/rad
    (L = 11 cm).  With the 0.8 mm tube of the Ogden fit the model gives 531 N/m (-11 %) and
    0.0186 N·m/rad (+3 %).  With the samples' coated walls (Table 6.1: 1.55-2.0 mm, mean 1.85) it
    is 2.2x and 4.0x too stiff: the model makes the brushed-on coating as stiff as the tube (the
    thesis, Sec. 6.2, also blames the coating for its FEA's misfit)."""
    def k(wall):
        d = Design.from_mm_deg(40.0, 4.76, wall, 110.0, LATEX)
        ke = 0.05 / ((solve(d, [0.0], end_force=0.05).lambda_z[0] - 1) * d.length)
        return ke, 1e-4 / solve(d, [0.0], end_moment=1e-4).rotation[0]
    ke, kt = k(0.8)
    assert ke == pytest.approx(600.0, rel=0.25) and kt == pytest.approx(0.018, rel=0.25)
    ke, kt = k(1.85)
    assert 1.8 < ke / 600.0 < 2.7 and 3.3 < kt / 0.018 < 4.8


def test_a_balloon_without_fibres_reports_where_equilibrium_ends():
    """A neo-Hookean tube without fibres has an inflation limit point (ballooning); past it the
    result says so instead of raising."""
    d = Design.from_mm_deg(40.0, 4.76, 0.8, 130.0, Material.neo_hookean(0.65e6), fibre_ea=1e-9)
    r = solve(d, np.linspace(0.0, 20.0, 11) * PSI)
    assert r.limit_pressure is not None and 2 * PSI < r.limit_pressure < 20 * PSI
    assert 'no equilibrium' in r.message and np.isnan(r.lambda_z[~r.ok]).all() and r.ok[0]


@pytest.mark.parametrize('kw, text', [
    (dict(angle_deg=40, inner_radius_mm=4.76, wall_mm=-0.8, length_mm=130), 'wall'),
    (dict(angle_deg=90, inner_radius_mm=4.76, wall_mm=0.8, length_mm=130), 'winding angle'),
    (dict(angle_deg=-95, inner_radius_mm=4.76, wall_mm=0.8, length_mm=130), 'winding angle'),
])
def test_bad_geometry_is_refused_with_the_value(kw, text):
    with pytest.raises(InputError, match=text):
        Design.from_mm_deg(material=LATEX, **kw)


@pytest.mark.parametrize('spec', ['ogden:mu=0,alpha=1.2', 'ogden:mu=-1', 'rubber:mu=1', 'ogden:alpha=1',
                                  'ogden:mu=abc', 'neo-hookean:mu=1e6,alpha=1.5'])
def test_bad_material_is_refused(spec):
    with pytest.raises(InputError):
        Material.parse(spec)
