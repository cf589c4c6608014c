"""Unit tests of the lumped FREE model (thesis ch. 2-3): free_sim.model."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from free_sim.model import (
    PSI,
    FreeModel,
    FreeParams,
    ModelDomainError,
    accelerations,
    available_parameter_sets,
    critical_pressure,
    default_params_path,
    fiber_angle,
    linear_constants,
    linear_state_space,
    linear_static,
    load_parameter_set,
    mechanical_energy,
    pressure_for_rotation,
    radius,
    simulate,
    static_equilibrium,
)

MAGIC = math.acos(1.0 / math.sqrt(3.0))          # 54.7356°: 1 - 2cot²Γ = 0
DEG = math.pi / 180.0


@pytest.fixture
def p62():
    return load_parameter_set('thesis_sec6_2_40deg')


@pytest.fixture
def p32():
    return load_parameter_set('thesis_sec3_2')


def _matlab_freefunction(p, y, P):
    """App. A freefunction.m transcribed literally (unsigned acos, r < 0 for Γ < 0)."""
    G, L, R = p.winding_angle, p.length, p.radius
    gamma = math.acos((L + y[0]) * math.cos(G) / L)
    r = L * math.tan(gamma) / (L * math.tan(G) / R + y[1])
    F_e = -p.k_e * y[0] - p.c_e * y[2]
    M_e = -p.k_t * y[1] - p.c_t * y[3]
    cot = 1.0 / math.tan(gamma)
    return ((P * math.pi * r ** 2 * (1 - 2 * cot ** 2) + p.force_load + F_e) / p.end_cap_mass,
            (-2 * P * math.pi * r ** 3 * cot + p.external_moment + M_e) / p.inertia)


# ---------------------------------------------------------------------- geometry, Eqs. (2.1), (2.2)
@pytest.mark.parametrize('gamma_deg', [-70.0, -40.0, -10.0, 10.0, 40.0, 54.7356, 70.0, 85.0])
def test_undeformed_geometry(p62, gamma_deg):
    p = p62.replace(winding_angle_deg=gamma_deg)
    assert fiber_angle(p, 0.0) == pytest.approx(p.winding_angle, rel=1e-14)
    assert radius(p, 0.0, 0.0) == pytest.approx(p.radius, rel=1e-13)


def test_signed_fiber_angle_and_positive_radius(p62):
    """γ carries the sign of Γ, r > 0 and cotγ < 0 for Γ < 0 (DESIGN.md convention)."""
    s, phi = -2e-4, 0.3
    g = fiber_angle(p62, s)
    r = radius(p62, s, phi)
    assert g < 0 and r > 0 and 1.0 / math.tan(g) < 0
    # the MATLAB form gives the same |γ| and r of opposite sign
    G, L, R = p62.winding_angle, p62.length, p62.radius
    g_m = math.acos((L + s) * math.cos(G) / L)
    r_m = L * math.tan(g_m) / (L * math.tan(G) / R + phi)
    assert g == pytest.approx(-g_m, rel=1e-14)
    assert r == pytest.approx(-r_m, rel=1e-14)
    # contraction (s < 0) widens the fibre angle; untwisting (φ towards -L tanΓ/R) grows r
    assert abs(g) > abs(p62.winding_angle)
    assert radius(p62, 0.0, 0.5) > radius(p62, 0.0, 0.0) > radius(p62, 0.0, -0.5)


def test_geometry_vectorised_matches_scalar(p62):
    s = np.linspace(-1e-3, 1e-3, 7)
    phi = np.linspace(-1.0, 2.0, 7)
    r = radius(p62, s, phi)
    assert r.shape == (7,)
    for i in range(7):
        assert r[i] == pytest.approx(radius(p62, float(s[i]), float(phi[i])), rel=1e-14)


def test_geometric_domain_errors(p62):
    s_max = p62.length * (1 / math.cos(p62.winding_angle) - 1)
    with pytest.raises(ModelDomainError, match='fibre-length'):
        fiber_angle(p62, s_max * 1.001)
    with pytest.raises(ModelDomainError):
        fiber_angle(p62, -p62.length)
    unwind = -p62.length * math.tan(p62.winding_angle) / p62.radius   # +14.4 rad for Γ < 0
    with pytest.raises(ModelDomainError, match='unwinding'):
        radius(p62, 0.0, unwind + 0.1)
    assert radius(p62, 0.0, unwind - 0.1) > 0


# ---------------------------------------------------------------------- Eqs. (2.17), (2.18)
def test_accelerations_match_matlab_freefunction(p62, p32):
    rng = np.random.default_rng(1)
    for p in (p62, p32, p62.replace(winding_angle_deg=70.0, external_moment=0.01)):
        for _ in range(50):
            y = (rng.uniform(-2e-3, 2e-3), rng.uniform(-2, 2), rng.uniform(-0.1, 0.1),
                 rng.uniform(-20, 20))
            P = rng.uniform(0, 10 * PSI)
            ours = accelerations(p, *y, P)
            ref = _matlab_freefunction(p, y, P)
            assert ours == pytest.approx(ref, rel=1e-10, abs=1e-9)


def test_fast_trig_free_form_matches_literal_equations(p62):
    """FreeModel's algebraic form (no acos/tan) equals Eqs. (2.17)/(2.18) as written."""
    rng = np.random.default_rng(2)
    for p in (p62, p62.replace(winding_angle_deg=25.0), p62.replace(winding_angle_deg=-75.0)):
        m = FreeModel(p)
        for _ in range(50):
            y = (rng.uniform(-2e-3, 2e-3), rng.uniform(-3, 3), rng.uniform(-0.1, 0.1),
                 rng.uniform(-20, 20))
            P = rng.uniform(-PSI, 10 * PSI)
            m.reset(y)
            m.step(P, 0.0)   # dt = 0 sets the held pressure without moving
            assert m.last_accelerations == pytest.approx(accelerations(p, *y, P),
                                                         rel=1e-10, abs=1e-8)
            assert m.current_radius == pytest.approx(radius(p, y[0], y[1]), rel=1e-14)
            assert m.current_fiber_angle == pytest.approx(fiber_angle(p, y[0]), rel=1e-14)


# ---------------------------------------------------------------------- magic angle, statics
def test_zero_static_elongation_at_magic_angle(p62):
    p = p62.replace(winding_angle=MAGIC, external_force=0.0)
    c1, _ = linear_constants(p)
    assert abs(c1) < 1e-12 * math.pi * p.radius ** 2
    for P in (1 * PSI, 5 * PSI):
        s_lin, phi_lin = linear_static(p, P)
        s_nl, phi_nl = static_equilibrium(p, P)
        assert abs(s_lin) < 1e-15 and abs(s_nl) < 1e-12
        assert phi_nl < 0 < abs(phi_nl)          # it still rotates (Γ > 0 -> negative)
    # dynamically too: s stays 0 while φ moves (γ depends on s only)
    m = FreeModel(p)
    for _ in range(100):
        m.step(5 * PSI, 0.002)
    assert abs(m.state[0]) < 1e-11 and m.state[1] < -0.1
    # ... while a 40° FREE contracts (1 - 2cot²40° < 0) and a 70° FREE extends
    assert static_equilibrium(p.replace(winding_angle_deg=40.0), 5 * PSI)[0] < -1e-5
    assert static_equilibrium(p.replace(winding_angle_deg=70.0), 5 * PSI)[0] > 1e-5


def test_small_pressure_statics_converge_to_linear_closed_form(p62, p32):
    for p in (p62.replace(external_force=0.0), p32.replace(external_force=0.0)):
        errs = []
        for P in (100.0, 1000.0, 10000.0):
            s_l, phi_l = linear_static(p, P)
            s_n, phi_n = static_equilibrium(p, P)
            errs.append((abs(s_n - s_l) / abs(s_l), abs(phi_n - phi_l) / abs(phi_l)))
        errs = np.array(errs)
        assert np.all(errs[0] < 1e-3)
        # first-order agreement: the relative error scales like P (x10 per decade)
        ratios = errs[1:] / errs[:-1]
        assert np.all((ratios > 7.0) & (ratios < 13.0)), ratios


def test_static_equilibrium_is_a_rest_point(p62):
    s, phi = static_equilibrium(p62, 3 * PSI)
    assert accelerations(p62, s, phi, 0.0, 0.0, 3 * PSI) == pytest.approx((0.0, 0.0), abs=1e-6)
    m = FreeModel(p62, state=[s, phi, 0.0, 0.0])
    m.step(3 * PSI, 0.1)
    assert m.state == pytest.approx([s, phi, 0, 0], abs=1e-10)


def test_no_equilibrium_above_critical_pressure(p62):
    """Eq. (2.2): r grows as the fibres unwind; above P_c the rotation runs away."""
    pc = critical_pressure(p62, p_max=10 * PSI, rtol=1e-3)
    assert 6.5 * PSI < pc < 7.5 * PSI
    static_equilibrium(p62, 0.98 * pc)
    with pytest.raises(RuntimeError, match='critical'):
        static_equilibrium(p62, 1.05 * pc)
    assert critical_pressure(p62.replace(k_t=10.0), p_max=10 * PSI) == 10 * PSI


def test_static_requires_stiffness(p62):
    with pytest.raises(ValueError, match='k_t'):
        linear_static(p62.replace(k_t=0.0), PSI)
    with pytest.raises(ValueError, match='k_e'):
        static_equilibrium(p62.replace(k_e=0.0), PSI)


# ---------------------------------------------------------------------- linear model, Sec. 3.2
def test_linear_constants_values(p62):
    c1, c2 = linear_constants(p62)
    cot = 1 / math.tan(-40 * DEG)
    assert c1 == pytest.approx(math.pi * 0.007 ** 2 * (1 - 2 * cot ** 2), rel=1e-14)
    assert c2 == pytest.approx(2 * math.pi * 0.007 ** 3 * cot, rel=1e-14)
    assert c1 < 0 and c2 < 0          # 40° contracts; Γ < 0 -> -C2 P > 0 rotates positively


def test_linear_static_and_feed_forward_are_inverse(p62, p32):
    for p in (p62, p32, p62.replace(external_moment=0.002)):
        for P in (0.0, 2 * PSI, 7 * PSI):
            _, phi = linear_static(p, P)
            assert pressure_for_rotation(p, phi) == pytest.approx(P, abs=1e-6)
        assert linear_static(p, 0.0)[0] == pytest.approx(p.force_load / p.k_e, rel=1e-14)
    # wrong-handed request -> negative pressure (raw value, the controller clamps)
    assert pressure_for_rotation(p62, 0.5) > 0 > pressure_for_rotation(p62, -0.5)
    assert pressure_for_rotation(p32, -0.5) > 0 > pressure_for_rotation(p32, 0.5)
    arr = pressure_for_rotation(p62, np.array([0.1, 0.2]))
    assert arr.shape == (2,) and arr[1] == pytest.approx(2 * arr[0])


def test_linear_state_space_thesis_form(p62):
    A, B, C, D = linear_state_space(p62)
    assert A.shape == (4, 4) and B.shape == (4, 1) and C.shape == (2, 4) and D.shape == (2, 1)
    _m, inertia = p62.end_cap_mass, p62.inertia
    wn_t = math.sqrt(p62.k_t / inertia)
    zeta_t = p62.c_t / (2 * math.sqrt(p62.k_t * inertia))
    lam = np.linalg.eigvals(A)
    assert np.all(lam.real < 0)
    assert np.any(np.isclose(np.abs(lam), wn_t, rtol=1e-9))
    assert np.any(np.isclose(-lam.real / np.abs(lam), zeta_t, rtol=1e-9))
    # DC gain -C A^-1 B equals the linear static slope (C1/k_e, -C2/k_t)
    dc = (-C @ np.linalg.solve(A, B)).ravel()
    c1, c2 = linear_constants(p62)
    assert dc == pytest.approx([c1 / p62.k_e, -c2 / p62.k_t], rel=1e-12)


def test_linear_state_space_at_operating_point(p62):
    A0, B0, _, _ = linear_state_space(p62)
    A_small, B_small, _, _ = linear_state_space(p62.replace(external_force=0.0), 1e-3)
    assert A_small == pytest.approx(A0, rel=1e-5, abs=1.0)    # |A| ~ 1e5
    assert B_small == pytest.approx(B0, rel=1e-6)
    # at 4 psi: d(equilibrium)/dP from finite differences equals -A21^-1 B
    P0, dP = 4 * PSI, 10.0
    A, B, _, _ = linear_state_space(p62, P0)
    sens = -np.linalg.solve(A[2:, :2], B[2:, 0])
    hi = np.array(static_equilibrium(p62, P0 + dP))
    lo = np.array(static_equilibrium(p62, P0 - dP))
    assert sens == pytest.approx((hi - lo) / (2 * dP), rel=1e-4)
    assert A[3, 1] > A0[3, 1]          # pressure softens the torsional spring (unwinding)


# ---------------------------------------------------------------------- FreeModel vs solve_ivp
def test_step_matches_solve_ivp_over_pressure_step(p62):
    dt, n, P = 0.002, 100, 4 * PSI
    ref = simulate(p62, P, n * dt, t_eval=dt * np.arange(1, n + 1), rtol=1e-11, atol=1e-14)
    m = FreeModel(p62)
    ys = np.array([m.step(P, dt) for _ in range(n)]).T
    scale = np.abs(ref.y).max(axis=1)
    err = np.abs(ys - ref.y).max(axis=1) / scale
    assert err[1] < 1e-7 and err[3] < 1e-6      # rotation, rate
    assert err[0] < 5e-5 and err[2] < 1e-4      # elongation (fast, small axial mode)
    assert m.time == pytest.approx(n * dt)


def test_rk4_is_fourth_order(p62):
    dt, n, P = 0.002, 50, 4 * PSI
    ref = simulate(p62, P, n * dt, t_eval=[n * dt], rtol=1e-12, atol=1e-15).y[:, -1]
    errs = []
    for h in (2e-4, 1e-4):
        m = FreeModel(p62, max_substep=h)
        for _ in range(n):
            m.step(P, dt)
        errs.append(abs(m.state[1] - ref[1]))
    assert 11.0 < errs[0] / errs[1] < 22.0     # 2^4 = 16


def test_step_zoh_staircase_and_uneven_dt(p62):
    """ZOH over uneven steps (dt not a multiple of max_substep) vs piecewise solve_ivp."""
    steps = [(0.00125, 2 * PSI), (0.0037, 5 * PSI), (0.0101, 0.0), (0.05, 3 * PSI)]
    m = FreeModel(p62)
    y = np.zeros(4)
    for dt, P in steps:
        y = simulate(p62, P, dt, y0=y, rtol=1e-12, atol=1e-15).y[:, -1]
        m.step(P, dt)
        assert m.state[1] == pytest.approx(y[1], rel=1e-7, abs=1e-9)
        assert m.state[3] == pytest.approx(y[3], rel=1e-5, abs=1e-5)
    assert m.time == pytest.approx(sum(d for d, _ in steps))


def test_simulate_accepts_closed_loop_callable(p62):
    calls = []

    def pid(t, y):
        calls.append(t)
        return max(0.0, 20000.0 * (0.5 - y[1]))

    sol = simulate(p62, pid, 0.5)
    # P-only loop: steady state below the 0.5 rad set-point (gain Kp·|C2|/k_t ≈ 0.6)
    assert calls and 0.15 < sol.y[1, -1] < 0.3
    sol_t = simulate(p62, lambda t: 2 * PSI, 0.01)   # f(t) form
    assert sol_t.y[1, -1] > 0


# ---------------------------------------------------------------------- energy, damping
def _free_decay_energy(p, y0, n=2000, dt=0.001):
    m = FreeModel(p, state=y0)
    e = [mechanical_energy(p, m.state)]
    for _ in range(n):
        e.append(mechanical_energy(p, m.step(0.0, dt)))
    return np.array(e)


def test_energy_conserved_without_damping(p62):
    p = p62.replace(c_e=0.0, c_t=0.0)
    e = _free_decay_energy(p, [3e-5, 0.4, 0.0, 5.0])
    assert np.ptp(e) / e[0] < 1e-6


def test_energy_non_increasing_with_damping(p62, p32):
    for p in (p62, p32):
        e = _free_decay_energy(p, [3e-5, 0.4, 0.0, 5.0])
        assert np.all(np.diff(e) <= 1e-12 * abs(e[0]))
        assert e[-1] < 0.5 * e[0]               # and it really dissipates


def test_log_decrement_of_torsional_free_vibration(p62):
    """ζ from the logarithmic decrement equals c_t / (2√(k_t I_l)) (thesis Sec. 6.1)."""
    p = p62.replace(external_force=0.0)
    zeta = p.c_t / (2 * math.sqrt(p.k_t * p.inertia))
    assert 0.01 < zeta < 0.2
    dt = 2e-5
    m = FreeModel(p, state=[0.0, 0.05, 0.0, 0.0], max_substep=dt)
    phi = np.array([m.step(0.0, dt)[1] for _ in range(int(0.3 / dt))])
    i = np.where((phi[1:-1] > phi[:-2]) & (phi[1:-1] >= phi[2:]))[0] + 1
    # parabolic refinement of each peak
    y0, y1, y2 = phi[i - 1], phi[i], phi[i + 1]
    peaks = y1 - 0.25 * (y0 - y2) ** 2 / (y0 - 2 * y1 + y2)
    k = len(peaks) - 1
    assert k >= 5
    delta = math.log(peaks[0] / peaks[-1]) / k
    zeta_est = delta / math.sqrt(4 * math.pi ** 2 + delta ** 2)
    assert zeta_est == pytest.approx(zeta, rel=2e-3)


# ---------------------------------------------------------------------- handedness
def test_rotation_sign_follows_winding_handedness(p62, p32):
    assert p62.winding_angle < 0 < p32.winding_angle
    for p, sign in ((p62, 1.0), (p32, -1.0)):
        assert sign * static_equilibrium(p, 3 * PSI)[1] > 0.1
        assert sign * linear_static(p, 3 * PSI)[1] > 0.1
        m = FreeModel(p)
        for _ in range(250):
            m.step(3 * PSI, 0.002)
        assert sign * m.state[1] > 0.1
        assert p.handedness == sign


def test_pi_loop_tracks_fig_6_16_steps(p62):
    """Fig. 6.16 gains (App. A PID.m) at 1 kHz with ZOH reach 50° and 20°."""
    kp, ki, dt = 0.6 * 17236.9, 5.5 * 17236.9, 0.001
    m, integ = FreeModel(p62), 0.0
    for k in range(6000):
        sp = (50 if k < 3000 else 20) * DEG
        e = sp - m.state[1]
        integ += e * dt
        m.step(min(max(kp * e + ki * integ, 0.0), 10 * PSI), dt)
        if k == 2999:
            assert m.state[1] == pytest.approx(50 * DEG, abs=0.3 * DEG)
    assert m.state[1] == pytest.approx(20 * DEG, abs=0.3 * DEG)


# ---------------------------------------------------------------------- FreeModel API, errors
def test_step_rejects_bad_input_and_stays_unchanged(p62):
    m = FreeModel(p62)
    m.step(2 * PSI, 0.01)
    before = m.state.copy()
    for bad in (float('nan'), float('inf'), 'abc'):
        with pytest.raises(ValueError):
            m.step(bad, 0.001)
    for bad_dt in (-0.001, float('nan'), float('inf')):
        with pytest.raises(ValueError):
            m.step(2 * PSI, bad_dt)
    assert np.array_equal(m.state, before)
    assert m.step(2 * PSI, 0.0) == pytest.approx(before)


def test_domain_error_is_atomic(p62):
    # pull hard on a soft, massless-ish FREE: s runs into the fibre length within a step
    p = p62.replace(k_e=0.0, c_e=0.0, external_force=1000.0)
    m = FreeModel(p)
    with pytest.raises(ModelDomainError):
        for _ in range(1000):
            before, t = m.state.copy(), m.time
            m.step(0.0, 0.01)
    assert np.array_equal(m.state, before) and m.time == t


def test_model_construction_errors(p62):
    with pytest.raises(ValueError):
        FreeModel(p62, max_substep=0.0)
    with pytest.raises(ValueError):
        FreeModel(p62, state=[0.0, 0.0, 0.0])
    with pytest.raises(ValueError):
        FreeModel(p62, state=[0.0, float('nan'), 0.0, 0.0])
    with pytest.raises(TypeError):
        FreeModel({'k_e': 1})
    m = FreeModel(p62, state=[1e-4, 0.2, 0.0, 0.0])
    assert m.state == pytest.approx([1e-4, 0.2, 0, 0])
    m.reset()
    assert np.array_equal(m.state, np.zeros(4)) and m.time == 0.0


def test_live_parameter_change_keeps_state(p62):
    m = FreeModel(p62)
    m.step(3 * PSI, 0.1)
    st = m.state.copy()
    m.params = p62.replace(k_t=0.2)
    assert np.array_equal(m.state, st)
    for _ in range(500):
        m.step(3 * PSI, 0.002)
    assert m.state[1] == pytest.approx(static_equilibrium(m.params, 3 * PSI)[1], rel=1e-3)


# ---------------------------------------------------------------------- parameters
@pytest.mark.parametrize('change, match', [
    (dict(length=0.0), 'length'), (dict(length=-0.1), 'length'), (dict(radius=0.0), 'radius'),
    (dict(end_cap_mass=0.0), 'end_cap_mass'), (dict(end_cap_inertia=0.0), 'end_cap_inertia'),
    (dict(end_cap_inertia=-1e-6), 'end_cap_inertia'), (dict(k_e=-1.0), 'k_e'),
    (dict(k_t=-1e-9), 'k_t'), (dict(c_e=-0.1), 'c_e'), (dict(c_t=-1e-9), 'c_t'),
    (dict(winding_angle=0.0), 'winding_angle'), (dict(winding_angle=math.pi / 2), 'winding_angle'),
    (dict(winding_angle=-math.pi / 2), 'winding_angle'), (dict(winding_angle=2.0), 'winding_angle'),
    (dict(k_t=float('nan')), 'k_t'), (dict(radius=float('inf')), 'radius'),
    (dict(external_force=float('nan')), 'external_force'), (dict(k_e='stiff'), 'k_e'),
    (dict(length=True), 'length'),
])
def test_parameter_validation(p62, change, match):
    with pytest.raises(ValueError, match=match):
        p62.replace(**change)


def test_parameter_defaults_and_dict_round_trip(p62):
    assert p62.inertia == pytest.approx(0.028 * 0.007 ** 2)
    assert p62.force_load == pytest.approx(0.028 * 9.81)
    q = p62.replace(end_cap_inertia=2e-6, external_force=-0.5)
    assert q.inertia == 2e-6 and q.force_load == -0.5
    assert FreeParams.from_dict(p62.to_dict()) == p62
    d = dict(winding_angle_deg=-40.0, length=0.12, radius=0.007, k_e=16478, k_t=0.0862,
             c_e=0.34, c_t=3.97e-5, description='ignored')
    assert FreeParams.from_dict(d) == p62
    with pytest.raises(ValueError, match='not both'):
        FreeParams.from_dict({**d, 'winding_angle': -0.7})
    with pytest.raises(ValueError, match='unknown FREE parameter'):
        FreeParams.from_dict({**d, 'k_ee': 1.0})
    with pytest.raises(ValueError, match='missing'):
        FreeParams.from_dict({'length': 0.1})
    assert p62.replace(winding_angle_deg=-50.0).winding_angle_deg == pytest.approx(-50.0)


def test_yaml_parameter_sets_load(p62):
    names = available_parameter_sets()
    for required in ('thesis_sec3_2', 'thesis_sec3_2_L11cm', 'thesis_sec6_2_40deg'):
        assert required in names
    for n in names:
        assert isinstance(load_parameter_set(n), FreeParams)
    s32 = load_parameter_set('thesis_sec3_2')
    assert (s32.winding_angle_deg, s32.length, s32.k_e, s32.k_t, s32.c_e, s32.c_t) == \
        pytest.approx((40.0, 0.12, 10110.1, 0.18557, 5.0, 0.005))
    assert load_parameter_set('thesis_sec3_2_L11cm') == s32.replace(length=0.11)
    assert (p62.winding_angle_deg, p62.length, p62.radius, p62.k_e, p62.k_t, p62.c_e, p62.c_t,
            p62.end_cap_mass) == pytest.approx((-40.0, 0.12, 0.007, 16478, 0.0862, 0.34, 3.97e-5,
                                                0.028))
    assert p62.end_cap_inertia is None and p62.external_force is None
    with pytest.raises(KeyError, match='thesis_sec6_2_40deg'):
        load_parameter_set('no_such_set')


def test_yaml_custom_path_and_errors(tmp_path):
    good = tmp_path / 'p.yaml'
    good.write_text('parameter_sets:\n  mine:\n    winding_angle_deg: 60\n    length: 0.1\n'
                    '    radius: 0.005\n    k_e: 1000\n    k_t: 0.1\n    c_e: 1\n    c_t: 0.001\n')
    assert available_parameter_sets(str(good)) == ['mine']
    assert load_parameter_set('mine', str(good)).winding_angle_deg == pytest.approx(60.0)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('parameter_sets:\n  oops:\n    winding_angle_deg: 0\n    length: 0.1\n'
                   '    radius: 0.005\n    k_e: 1000\n    k_t: 0.1\n    c_e: 1\n    c_t: 0.001\n')
    with pytest.raises(ValueError, match="oops.*winding_angle"):
        load_parameter_set('oops', str(bad))
    (tmp_path / 'flat.yaml').write_text('just: text\n')
    with pytest.raises(ValueError, match='parameter_sets'):
        available_parameter_sets(str(tmp_path / 'flat.yaml'))


def test_params_file_installed_in_share_dir():
    """setup.py installs config/*.yaml; the ament index lookup finds it when built."""
    from ament_index_python import packages as ament  # a dependency (requirements.txt), never skipped
    try:
        share = ament.get_package_share_directory('free_sim')
    except ament.PackageNotFoundError:
        pytest.skip('free_sim not installed in an ament prefix (source-tree run)')
    installed = os.path.join(share, 'config', 'free_params.yaml')
    assert os.path.isfile(installed)
    assert default_params_path() == installed


def test_physics_modules_do_not_import_rclpy():
    code = ('import sys, free_sim.model, free_sim.regulator, free_sim.imu_model; '
            'sys.exit(1 if "rclpy" in sys.modules else 0)')
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path))
    assert subprocess.run([sys.executable, '-c', code], env=env).returncode == 0
