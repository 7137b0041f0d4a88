"""Galerkin reduced-order model of the micromirror (jaxshape/mirror/_rom.py, frequencies)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from jaxshape.mirror import (
    LumpedMirror, MirrorParams, frequency_grid, frequency_sweep, galerkin_model,
    internal_resonance_voltage, natural_frequencies, rom_pull_in, rom_static_equilibrium,
)
from jaxshape.mirror import modal_analysis
from jaxshape.numerics import RESULTS

P = MirrorParams.table_6_1()


# ------------------------------------------------------------ printed equations (numpy)
def _printed_F(th, u, a, b):
    """F_p, F_q of (5.29)-(5.30) as printed, with the seed's (5.27) corrections."""
    s_b, s_a = 1 - u - b * th, 1 - u - a * th
    Fp = (b / s_b - a / s_a + np.log(s_b / s_a) / th) / th
    Fq = (1 / s_b - 1 / s_a) / th
    return Fp, Fq


def _printed_residual(model, x, g6):
    """(6.11)-(6.12) (subscript m of (6.11) read n): Lambda p - g6/2 F_p psi, ..."""
    pr = model.params
    n = model.n_torsion
    p, q = x[:n], x[n:]
    psi, phi = np.asarray(model.torsion.mid), np.asarray(model.bending.mid)
    th, u = psi @ p, phi @ q
    Fp, Fq = _printed_F(th, u, float(pr.alpha), float(pr.beta))
    r_p = np.asarray(model.torsion.Lambda) * p - 0.5 * g6 * Fp * psi
    r_q = (np.asarray(model.bending.Upsilon) * q
           - (g6 * Fq + float(pr.gamma_5)) / (2 * float(pr.gamma_2)) * phi)
    return np.concatenate([r_p, r_q])


def _condensed_u(th, g6, s_t, s_b, pr):
    a, b, g5 = float(pr.alpha), float(pr.beta), float(pr.gamma_5)
    f = lambda u: (g5 + g6 * _printed_F(th, u, a, b)[1]) * s_b - u
    # the small root (the larger one sits next to the electrode singularity)
    return brentq(f, -0.5, 0.5 * (1 - b * th), xtol=1e-15)


def _condensed_branch(th, s_t, s_b, pr):
    """(u, gamma_6) of the condensed 2-DOF equilibrium with mirror angle theta (scipy)."""
    a, b, g5 = float(pr.alpha), float(pr.beta), float(pr.gamma_5)

    def f(u):
        Fp, Fq = _printed_F(th, u, a, b)
        return (g5 + th / (s_t * Fp) * Fq) * s_b - u

    u = brentq(f, -0.5, (1 - b * th) * (1 - 1e-12), xtol=1e-15)
    return u, th / (s_t * _printed_F(th, u, a, b)[0])


def _condensed_pull_in(s_t, s_b, pr):
    """Independent pull-in of the statics theta = g6 s_t F_p, u = (g5 + g6 F_q) s_b
    (printed F_p, F_q), as the maximum of the load along the branch (scipy)."""
    from scipy.optimize import minimize_scalar

    neg = lambda th: -_condensed_branch(th, s_t, s_b, pr)[1]
    r = minimize_scalar(neg, bounds=(0.2, 0.6), method="bounded",
                        options=dict(xatol=1e-11))
    th = r.x
    u, g6 = _condensed_branch(th, s_t, s_b, pr)
    return np.sqrt(g6 / float(pr.gamma_6)), th, u


EXACT_S = (0.125, 1 / (384 * float(P.gamma_2)))  # the exact beams' compliances (6.7)


@pytest.fixture(scope="module")
def model9():
    return galerkin_model(P, 9, 3)


@pytest.fixture(scope="module")
def pull9():
    return rom_pull_in(galerkin_model(P, 9, 3))


@pytest.fixture(scope="module")
def exact():
    """Exact pull-in (6.8)-(6.9) independently (scipy): the condensed form with the exact
    compliances; checked against `exact_pull_in`'s documented 17.684 V."""
    v, th, u = _condensed_pull_in(*EXACT_S, P)
    assert abs(v - 17.684) < 1e-3
    return v, th, u


# ------------------------------------------------------------------ the model itself
def test_autodiff_residual_matches_printed_equations(model9):
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.normal(0, 0.02, 9), rng.normal(0, 0.02, 3)])
    x[:9] *= 1 / np.arange(1, 18, 2)
    g6 = 3.7
    auto = np.asarray(eqx.filter_jit(lambda m, y: m.residual(y, g6))(model9, jnp.asarray(x)))
    # grad Pi = 2 x (printed residual); the bending rows carry the extra factor gamma_2
    scale = np.concatenate([np.full(9, 2.0), np.full(3, 2.0 * float(P.gamma_2))])
    np.testing.assert_allclose(auto, scale * _printed_residual(model9, x, g6), rtol=1e-9,
                               atol=1e-13)


def test_residual_and_stiffness_are_derivatives_of_the_potential(model9):
    """The written-out grad Pi and its Jacobian equal autodiff of Pi (5.26)."""
    rng = np.random.default_rng(1)
    x = jnp.asarray(np.concatenate([[0.3], rng.normal(0, 0.01, 8), rng.normal(0, 0.02, 3)]))
    g6 = 3.7
    f = eqx.filter_jit(lambda m, y: (m.residual(y, g6), jax.grad(m.potential)(y, g6),
                                     m.stiffness(y, g6), jax.hessian(m.potential)(y, g6)))
    r, r0, K, K0 = (np.asarray(a) for a in f(model9, x))
    np.testing.assert_allclose(r, r0, rtol=1e-12, atol=1e-13 * np.max(np.abs(r0)))
    np.testing.assert_allclose(K, K0, rtol=1e-12, atol=1e-13 * np.max(np.abs(K0)))


def test_mass_matrix_blocks(model9):
    M = np.asarray(model9.mass) / 2
    psi, phi = np.asarray(model9.torsion.mid), np.asarray(model9.bending.mid)
    np.testing.assert_allclose(M[:9, :9], np.eye(9) + float(P.gamma_3) * np.outer(psi, psi))
    # seed erratum (5.24): gamma_1 Gram + gamma_4 phi phi^T, = gamma_1 I when normalised
    # in the mass-weighted product (gamma_4 = m_r gamma_1)
    np.testing.assert_allclose(M[9:, 9:], float(P.gamma_1) * np.eye(3), rtol=1e-10,
                               atol=1e-8)
    assert np.all(M[:9, 9:] == 0)


# ---------------------------------------------------------------------- statics
def test_rom_pull_in_matches_independent_condensed_solve(model9, pull9, exact):
    s_t, s_b = (float(v) for v in model9.compliances)
    # compliances from the bases, against the exact beam values they converge to
    np.testing.assert_allclose(s_t, sum(1 / (i * np.pi) ** 2 for i in range(1, 18, 2)),
                               rtol=1e-14)
    assert 0.97 * 0.125 < s_t < 0.125
    np.testing.assert_allclose(s_b, 1 / (384 * float(P.gamma_2)), rtol=1e-5)
    v, th, u = _condensed_pull_in(s_t, s_b, P)
    np.testing.assert_allclose(float(pull9.voltage), v, rtol=1e-8)
    np.testing.assert_allclose(float(pull9.theta), th, rtol=1e-7)
    np.testing.assert_allclose(float(pull9.u), u, rtol=1e-7)
    # ROM is stiffer than the exact beams (sine basis misses the mid-span kink)
    assert exact[0] < float(pull9.voltage) < 1.01 * exact[0]


def test_condensed_null_vector_is_the_rom_null_vector(model9, pull9):
    # rom_pull_in takes the fold system's normalisation from the condensed problem
    # (no SVD): at the fold it must be the null vector of the full ROM Jacobian
    g6 = float(model9.gamma_6(pull9.voltage))
    x = model9.expand(pull9.theta, pull9.u, g6)
    phi = np.asarray(model9.condensed_null_vector(pull9.theta, pull9.u, g6))
    J = np.asarray(model9.stiffness(x, g6))
    assert np.linalg.norm(J @ phi) < 1e-12 * np.linalg.norm(J) * np.linalg.norm(phi)
    v = np.linalg.svd(J)[2][-1]  # independent: smallest right singular vector
    assert abs(abs(v @ phi) / np.linalg.norm(phi) - 1.0) < 1e-10


def test_pull_in_converges_to_exact_like_one_over_n(model9, pull9, exact):
    """Observed rate of |V_p(n) - V_p| with n odd torsion modes (m = 3)."""
    s_b = float(model9.compliances[1])
    ns = np.array([9, 17, 33, 65, 129])
    errs = []
    for n in ns:
        s_t = sum(1 / (i * np.pi) ** 2 for i in range(1, 2 * n, 2))
        errs.append(_condensed_pull_in(s_t, s_b, P)[0] / exact[0] - 1)
    errs = np.array(errs)
    assert abs(errs[0] - (float(pull9.voltage) / exact[0] - 1)) < 1e-8
    rate = -np.polyfit(np.log(ns), np.log(errs), 1)[0]
    assert 0.9 < rate < 1.1


# ------------------------------------------------------------------ frequencies
@pytest.fixture(scope="module")
def modes_at_0_5_10():
    return modal_analysis(galerkin_model(P, 9, 3), jnp.array([0.0, 5.0, 10.0]))


def test_frequencies_at_zero_voltage_closed_forms(modes_at_0_5_10, model9):
    om = np.asarray(modes_at_0_5_10.frequencies[0])
    g1, g2, g3 = float(P.gamma_1), float(P.gamma_2), float(P.gamma_3)
    k = np.asarray(model9.bending.k)
    bend = np.sqrt(g2 * k**4 / g1)  # uncoupled bending: exact for mass-weighted modes
    # uncoupled torsion of the truncated model: 1 = g3 w^2 sum psi^2/(Lambda - w^2)
    lam = (np.arange(1, 18, 2) * np.pi) ** 2
    sec = lambda w: 1 - g3 * w**2 * np.sum(2.0 / (lam - w**2))
    tor1 = brentq(sec, 1e-4, 0.1, xtol=1e-16)
    for w in list(bend) + [tor1]:
        assert np.min(np.abs(om - w) / w) < 1e-9
    # continuum torsion with a centre inertia: tan(w/2) = 2/(g3 w); the ROM is above it
    cont = brentq(lambda w: np.tan(w / 2) - 2 / (g3 * w), 1e-4, 0.1, xtol=1e-16)
    s_t = float(model9.compliances[0])
    assert om[0] > cont
    np.testing.assert_allclose((om[0] / cont) ** 2, 1 / (8 * s_t), rtol=1e-3)
    # mode ordering at V = 0: torsion, bending, bending, bending, torsion (n=9, m=3)
    assert abs(om[0] - tor1) < 1e-12 and abs(om[1] - bend[0]) < 1e-12
    assert om[4] > 6.0  # second torsion mode ~ 2 pi, above the three bending modes


def test_frequencies_drop_with_voltage(modes_at_0_5_10):
    om = np.asarray(modes_at_0_5_10.frequencies)
    assert np.all(np.diff(om[:, 0]) < 0) and np.all(np.diff(om[:, 1]) < 0)
    # omega_3.. "do not change appreciably" (Section 7.1.1)
    np.testing.assert_allclose(om[:, 2:], np.broadcast_to(om[0, 2:], om[:, 2:].shape), rtol=1e-4)


def test_rom_statics_at_10V_against_exact(modes_at_0_5_10, model9):
    x = np.asarray(modes_at_0_5_10.x[2])
    g6 = float(P.gamma_6) * 100
    # the residual of the printed (corrected) (6.11)-(6.12) vanishes at the solution
    assert np.max(np.abs(_printed_residual(model9, x, g6))) < 1e-10
    th = float(np.asarray(model9.torsion.mid) @ x[:9])
    u = float(np.asarray(model9.bending.mid) @ x[9:])
    # exact statics (6.8) at 10 V (scipy): theta = g6/8 F_p, u = (g5 + g6 F_q)/(384 g2)
    a, b = float(P.alpha), float(P.beta)
    th_ex = brentq(lambda t: g6 * EXACT_S[0] * _printed_F(
        t, _condensed_u(t, g6, *EXACT_S, P), a, b)[0] - t, 0.005, 0.25, xtol=1e-15)
    u_ex = _condensed_u(th_ex, g6, *EXACT_S, P)
    # torsion: ~S_t/(1/8) - 1 = -2.2 % (the sine basis misses the kink); bending converged
    rel_th = th / th_ex - 1
    assert -0.035 < rel_th < -0.015
    assert abs(u / u_ex - 1) < 3e-3


def test_vmap_equals_loop_and_independent_path(modes_at_0_5_10):
    rom = galerkin_model(P, 9, 3)
    loop = np.stack([np.asarray(natural_frequencies(rom, v).omega) for v in (0.0, 5.0, 10.0)])
    # Equal to the Newton tolerance: under vmap the equilibrium solve may take one more
    # iteration than alone (the loop runs until every lane has converged).
    np.testing.assert_allclose(np.asarray(modes_at_0_5_10.frequencies), loop, rtol=1e-8)


@pytest.mark.slow  # two 12-mode solvers compiled: ~2 min under load
def test_structured_eigenvalues_match_dense_eigh():
    # natural_frequencies solves diag(d) - c S c^T (numerics.rank2_eigvalsh), modal_analysis
    # the dense whitened eigh of the autodiff Hessian: independent paths
    model = galerkin_model(P, 9, 3)
    vp = float(rom_pull_in(model).voltage)
    volts = np.concatenate([np.linspace(0.0, 0.9 * vp, 12), [0.99 * vp, 0.9999 * vp]])
    fast = np.asarray(natural_frequencies(model, volts).omega)
    dense = np.asarray(modal_analysis(model, volts).frequencies)
    rel = np.abs(fast / dense - 1)
    assert rel[:12].max() < 1e-8
    # next to the fold omega_1 -> 0: the dense solver's error is relative to the largest
    # eigenvalue (~1e-16 x 3e3 / omega_1^2 ~ 1e-10 .. 1e-8 here)
    assert rel[12:, 1:].max() < 1e-8 and rel[12:, 0].max() < 1e-6
    # the sweep's cost: from its starting point one Laguerre step and the certificate
    # (one inertia count) settle every eigenvalue at every voltage (rank2_eigvalsh)
    from jaxshape.numerics import rank2_eigvalsh

    d, c = model.modal_structure()
    eq = rom_static_equilibrium(model, volts)
    S = jax.vmap(model.electrostatic_hessian)(eq.x, model.gamma_6(volts))
    lam, ok = rank2_eigvalsh(d, c, S, blocks=9, psd=True, max_steps=1)
    assert np.all(np.asarray(ok))
    np.testing.assert_allclose(np.sqrt(np.asarray(lam)), fast, rtol=1e-12)


def test_natural_frequencies_gradient():
    # grad through the structured eigenvalues (their JVP rule, reverse mode) against
    # central differences, d(omega_1 + omega_2)/d alpha
    import equinox as eqx

    def om(a):
        rom = galerkin_model(eqx.tree_at(lambda m: m.alpha, P, a), 3, 1)
        # two voltages: the concrete calls share test_rom_results_give_si's compiled solve
        return jnp.sum(natural_frequencies(rom, jnp.asarray([0.0, 10.0])).omega[1, :2])

    a0 = jnp.asarray(float(P.alpha))
    h = 1e-6
    fd = (om(a0 + h) - om(a0 - h)) / (2 * h)
    np.testing.assert_allclose(float(jax.grad(om)(a0)), float(fd), rtol=1e-5)


@pytest.mark.slow
def test_structured_eigenvalues_full_basis_and_exact_electrostatics():
    # the full basis (decoupled even / antisymmetric modes: deflated, exact) and the
    # exact electrostatics take the same structured path
    vp = float(rom_pull_in(galerkin_model(P, 9, 3)).voltage)
    volts = np.linspace(0.0, 0.9 * vp, 12)
    full_m = galerkin_model(P, 8, 4, symmetric_only=False)
    full = np.asarray(natural_frequencies(full_m, volts[:12]).omega)
    full_d = np.asarray(modal_analysis(full_m, volts[:12]).frequencies)
    np.testing.assert_allclose(full, full_d, rtol=1e-8)
    ex_m = galerkin_model(P, 9, 3, electrostatics="exact")
    ex = np.asarray(natural_frequencies(ex_m, volts[:12]).omega)
    ex_d = np.asarray(modal_analysis(ex_m, volts[:12]).frequencies)
    np.testing.assert_allclose(ex, ex_d, rtol=1e-8)


@pytest.mark.slow
def test_frequency_sweep_and_rom_equilibrium_paths_agree(modes_at_0_5_10):
    om = frequency_sweep(galerkin_model(P), [0.0, 5.0, 10.0]).omega
    np.testing.assert_allclose(np.asarray(om), np.asarray(modes_at_0_5_10.frequencies),
                               rtol=1e-9)
    eq = rom_static_equilibrium(galerkin_model(P), 10.0)
    np.testing.assert_allclose(np.asarray(eq.x), np.asarray(modes_at_0_5_10.x[2]), rtol=1e-9)


def test_voltage_outside_range_is_rejected():
    rom = galerkin_model(P, 9, 3)
    with pytest.raises(ValueError, match=r"voltage V = 18.*V_p = 17\.8"):
        natural_frequencies(rom, 18.0)
    with pytest.raises(ValueError, match="voltage"):
        natural_frequencies(rom, -1.0)
    with pytest.raises(ValueError, match="n_torsion"):
        galerkin_model(P, 0, 3)
    with pytest.raises(ValueError, match="n_bending"):
        galerkin_model(P, 9, -1)
    with pytest.raises(ValueError, match="even-only"):
        galerkin_model(P, (2, 4), 3)
    # the model strings and the parameters alone are gone: a clear TypeError
    with pytest.raises(TypeError, match="pass galerkin_model"):
        rom_pull_in(P)
    with pytest.raises(TypeError, match="exact_pull_in"):
        rom_static_equilibrium(LumpedMirror(P), 1.0)


def test_lumped_internal_resonance_is_a_2_to_1_point():
    c = internal_resonance_voltage(LumpedMirror(P))
    th, u, v = float(c.theta), float(c.u), float(c.voltage)
    # independent lumped frequencies (numpy): (7.8) at (theta, u), FD Jacobian of (5.11)
    a, b = float(P.alpha), float(P.beta)
    T2 = float(P.time_scale) ** 2
    m = np.array([float(P.mirror_inertia), float(P.mirror_mass)]) / T2
    k = np.array([float(P.torsional_stiffness), float(P.bending_stiffness)])
    eb = float(P.permittivity) * float(P.electrode_length) * v**2
    tc, d = float(P.theta_cr), float(P.gap)

    def forcing(x):
        Fp, Fq = _printed_F(x[0], x[1], a, b)
        return np.array([eb / (2 * tc**2) * Fp / tc, eb / (2 * d * tc) * Fq / d])

    f0 = forcing(np.array([th, u])) + np.array([0, float(P.mirror_mass) * 9.81 / d])
    np.testing.assert_allclose(f0, k * np.array([th, u]), rtol=1e-8)  # equilibrium (6.8)
    J = np.empty((2, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = 1e-6
        J[:, j] = (forcing(np.array([th, u]) + e) - forcing(np.array([th, u]) - e)) / 2e-6
    W = np.array([tc**2, d**2])
    Ks = W[:, None] * (np.diag(k) - J)
    s = 1 / np.sqrt(W * m)
    w = np.sqrt(np.linalg.eigvalsh(s[:, None] * (0.5 * (Ks + Ks.T)) * s[None, :]))
    np.testing.assert_allclose(w[1] / w[0], 2.0, rtol=1e-6)
    assert 12.0 < v < 14.0


@pytest.mark.slow
def test_rom_pull_in_gradient_matches_finite_differences():
    f = lambda L: rom_pull_in(galerkin_model(eqx.tree_at(lambda p: p.beam_length, P, L),
                                             9, 3)).voltage
    L0 = jnp.asarray(P.beam_length)
    g = float(jax.grad(f)(L0))
    h = 1e-9
    fd = (float(f(L0 + h)) - float(f(L0 - h))) / (2 * h)
    np.testing.assert_allclose(g, fd, rtol=1e-5)
    # through the bending eigenvalues too (the mass ratio depends on the plate length)
    f2 = lambda Lm: rom_pull_in(galerkin_model(eqx.tree_at(lambda p: p.mirror_length, P,
                                                           Lm), 9, 3)).u
    L1 = jnp.asarray(P.mirror_length)
    g2 = float(jax.grad(f2)(L1))
    fd2 = (float(f2(L1 + 1e-9)) - float(f2(L1 - 1e-9))) / 2e-9
    np.testing.assert_allclose(g2, fd2, rtol=1e-5)


@pytest.mark.slow
def test_full_rom_pull_in_converges_with_n(exact):
    errs = [float(rom_pull_in(galerkin_model(P, n, 3)).voltage) / exact[0] - 1
            for n in (3, 27)]
    assert errs[0] > errs[1] > 0
    rate = np.log(errs[0] / errs[1]) / np.log(9)
    assert 0.85 < rate < 1.15


# ------------------------------------------------ frequency capabilities take a model
def test_frequency_sweep_takes_a_model_and_gives_si():
    volts = [0.0, 10.0]
    lm = LumpedMirror(P)
    sw = frequency_sweep(lm, volts)
    # independent: the model's own per-voltage linearisation (static solve + eigen), as
    # one compiled call (eagerly, its eigen step runs op by op: dozens of compilations)
    ref = np.asarray(jax.jit(jax.vmap(lm.natural_frequencies))(jnp.asarray(volts)))
    np.testing.assert_allclose(np.asarray(sw.omega), ref, rtol=1e-10)
    T = float(P.time_scale)
    np.testing.assert_allclose(np.asarray(sw.frequency_hz), ref / (2 * np.pi * T), rtol=1e-14)
    np.testing.assert_allclose(np.asarray(sw.frequency_rad_s), ref / T, rtol=1e-14)
    assert "Hz" in repr(sw) and "V_p=17.68" in repr(sw)
    ex = frequency_sweep(LumpedMirror(P, electrostatics="exact"), volts)
    assert not np.allclose(np.asarray(ex.omega[1]), np.asarray(sw.omega[1]), rtol=1e-9)
    with pytest.raises(TypeError, match="model strings"):
        frequency_sweep("lumped", volts)
    with pytest.raises(TypeError, match="model must be a mirror model"):
        internal_resonance_voltage(P)


def test_frequency_grid_varies_alpha_beta_through_the_model():
    lm = LumpedMirror(P)
    g = frequency_grid(lm, [0.0, 0.1], [0.9], [0.0, 0.5])
    assert g.omega.shape == (2, 1, 2, 2) and g.voltage.shape == (2, 1, 2)
    p1 = eqx.tree_at(lambda q: (q.alpha, q.beta), P, (jnp.asarray(0.1), jnp.asarray(0.9)))
    sw = frequency_sweep(LumpedMirror(p1), np.asarray(g.voltage[1, 0]))
    np.testing.assert_allclose(np.asarray(g.omega[1, 0]), np.asarray(sw.omega), rtol=1e-10)
    np.testing.assert_allclose(float(g.pull_in_voltage[1, 0]), float(sw.pull_in_voltage),
                               rtol=1e-12)
    assert "FrequencyGrid(2 alphas x 1 betas" in repr(g)


def test_internal_resonance_crossing_si_and_repr():
    c = internal_resonance_voltage(LumpedMirror(P))
    hz = np.asarray(c.frequency_hz)
    np.testing.assert_allclose(hz[1], 2 * hz[0], rtol=1e-9)
    np.testing.assert_allclose(hz[0], float(c.omega_1) / (2 * np.pi * float(P.time_scale)),
                               rtol=1e-14)
    assert "ResonanceCrossing(voltage=13.0" in repr(c)


# ------------------------------------- per-lane masking under vmap (issue 17)
def _alpha_model(a):
    return galerkin_model(eqx.tree_at(lambda q: q.alpha, P, a), 3, 1)


_lanes = jnp.asarray([0.06, -0.5, 0.1])  # the middle lane is invalid (alpha < 0)
_BAD = RESULTS.invalid_input._value


@pytest.mark.parametrize("solve", [
    pytest.param("natural_frequencies", marks=pytest.mark.slow), "modal_analysis",
    pytest.param("rom_static_equilibrium", marks=pytest.mark.slow), "rom_pull_in"])
def test_vmapped_bad_lane_is_nan_with_a_code_and_others_exact(solve):
    call = {
        "natural_frequencies": lambda m: natural_frequencies(m, 5.0, throw=False),
        "modal_analysis": lambda m: modal_analysis(m, 5.0, throw=False),
        "rom_static_equilibrium": lambda m: rom_static_equilibrium(m, 5.0, throw=False),
        "rom_pull_in": lambda m: rom_pull_in(m, throw=False),
    }[solve]
    value = {"natural_frequencies": lambda o: o.omega, "modal_analysis": lambda o: o.frequencies,
             "rom_static_equilibrium": lambda o: o.x, "rom_pull_in": lambda o: o.voltage}[solve]
    out = jax.vmap(lambda a: call(_alpha_model(a)))(_lanes)
    codes = np.asarray(out.result._value)
    assert codes.tolist() == [0, _BAD, 0], codes
    v = np.asarray(value(out))
    assert np.all(np.isnan(v[1])) and np.all(np.isfinite(v[[0, 2]]))
    # the good lanes: the same numbers as each model alone, eagerly
    for i in (0, 2):
        alone = np.asarray(value(call(_alpha_model(_lanes[i]))))
        np.testing.assert_allclose(v[i], alone, rtol=1e-12, atol=0)
    # with throw=True the bad lane raises, naming the field
    with pytest.raises(Exception, match=r"MirrorParams\.alpha is invalid"):
        jax.block_until_ready(jax.vmap(lambda a: value({
            "natural_frequencies": lambda m: natural_frequencies(m, 5.0),
            "modal_analysis": lambda m: modal_analysis(m, 5.0),
            "rom_static_equilibrium": lambda m: rom_static_equilibrium(m, 5.0),
            "rom_pull_in": lambda m: rom_pull_in(m)}[solve](_alpha_model(a))))(_lanes))


def test_rom_results_give_si():
    rom = galerkin_model(P, 3, 1)
    nf = natural_frequencies(rom, jnp.asarray([0.0, 5.0]))
    T = float(P.time_scale)
    np.testing.assert_allclose(np.asarray(nf.frequency_hz),
                               np.asarray(nf.omega) / (2 * np.pi * T), rtol=1e-14)
    assert "NaturalFrequencies(voltage=array(2,)" in repr(nf) and "frequency_hz=[" in repr(nf)
    eq = rom_static_equilibrium(rom, 5.0)
    np.testing.assert_allclose(float(eq.angle), float(eq.theta) * float(P.theta_cr),
                               rtol=1e-14)
    np.testing.assert_allclose(float(eq.deflection), float(eq.u) * float(P.gap), rtol=1e-14)
    assert "RomEquilibrium(voltage=5 V" in repr(eq) and "result=successful" in repr(eq)
    ma = modal_analysis(rom, 5.0)
    np.testing.assert_allclose(np.asarray(ma.frequency_hz), np.asarray(nf.frequency_hz[1]),
                               rtol=1e-8)
