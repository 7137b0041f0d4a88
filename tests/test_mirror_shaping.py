"""Tests of the mirror voltage shaping (jaxshape.mirror: Chapter 10 shaper, simulation,
optimized commands) on the lumped model and the Galerkin ROM."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import assert_rel

from jaxshape import mirror as sh
from jaxshape.mirror import (
    CommandOptimizer,
    LumpedMirror,
    MirrorParams,
    galerkin_model,
    static_equilibrium,
)
from jaxshape.mirror._shaping.energy_balance import _eb_step_jit, _modal_taylor, _torus_kappa


@pytest.fixture(scope="module")
def params():
    return MirrorParams.table_6_1(beam_length=45e-6, alpha=0.3, beta=1.0)


@pytest.fixture(scope="module")
def lumped(params):
    return LumpedMirror(params)


def test_torus_kappa_matches_duffing_quadratic_cubic_closed_form():
    # q'' + w^2 q + a2 q^2 + a3 q^3 = 0: w_nl = w + (9 a3 w^2 - 10 a2^2) a^2 / (24 w^3)
    # (Nayfeh & Mook); here beta' = -kappa a^2 / (8 w), so kappa = -3 a3 + 10 a2^2/(3 w^2).
    w, a2, a3 = 1.7, 0.8, -0.45
    k = jax.jit(_torus_kappa)(jnp.array([w]), -a2 * jnp.ones((1, 1, 1)),
                                 -a3 * jnp.ones((1, 1, 1, 1)))
    assert_rel(float(k[0, 0]), -3 * a3 + 10 * a2**2 / (3 * w**2), 1e-12, "kappa")


def test_torus_kappa_cross_coupling_two_modes():
    # Uncoupled linear modes with a cubic cross term c q_0 q_1^2 in mode 0 only (the
    # symmetric tensor C_0011 = C_0101 = C_0110 = c/3).
    c = 0.6
    C = np.zeros((2, 2, 2, 2))
    for idx in [(0, 0, 1, 1), (0, 1, 0, 1), (0, 1, 1, 0)]:
        C[idx] = c / 3
    k = jax.jit(_torus_kappa)(jnp.array([1.0, 2.9]), jnp.zeros((2, 2, 2)), jnp.asarray(C))
    # c q0 q1^2 with q = 2 A cos: coefficient of e^{i phi0} is c * A0 * 2 |A1|^2
    assert_rel(float(k[0, 1]), 2 * c, 1e-12, "kappa_01")
    assert abs(float(k[0, 0])) < 1e-14 and abs(float(k[1, 1])) < 1e-14


def test_modal_taylor_polarisation_matches_closed_form_derivatives():
    # g(q) = L (F(x_s + Phi q) - F(x_s)) for F(x) = (x0^2 x1 + sin x1, exp(x0) x1^3): the
    # Taylor-mode (jet) tensors equal the closed-form second and third derivatives.
    xs = jnp.array([0.3, -0.7])
    L = jnp.array([[1.0, 0.4], [-0.2, 2.0]])
    phi = jnp.array([[0.9, -0.3], [0.5, 1.1]])
    F = lambda x: jnp.stack([x[0] ** 2 * x[1] + jnp.sin(x[1]), jnp.exp(x[0]) * x[1] ** 3])
    Q, C = jax.jit(lambda x: _modal_taylor(F, x, L, phi))(xs)
    a, b = float(xs[0]), float(xs[1])
    H = np.zeros((2, 2, 2))  # d^2 F_i / dx_j dx_k
    H[0] = [[2 * b, 2 * a], [2 * a, -np.sin(b)]]
    H[1] = [[np.exp(a) * b**3, 3 * np.exp(a) * b**2], [3 * np.exp(a) * b**2, 6 * np.exp(a) * b]]
    T = np.zeros((2, 2, 2, 2))
    T[0, 0, 0, 1] = T[0, 0, 1, 0] = T[0, 1, 0, 0] = 2.0
    T[0, 1, 1, 1] = -np.cos(b)
    e = np.exp(a)
    for idx, v in {(0, 0, 0): e * b**3, (0, 0, 1): 3 * e * b**2, (0, 1, 1): 6 * e * b,
                   (1, 1, 1): 6 * e}.items():
        for perm in {(idx[0], idx[1], idx[2]), (idx[0], idx[2], idx[1]),
                     (idx[1], idx[0], idx[2]), (idx[1], idx[2], idx[0]),
                     (idx[2], idx[0], idx[1]), (idx[2], idx[1], idx[0])}:
            T[(1,) + perm] = v
    L_, P = np.asarray(L), np.asarray(phi)
    Q_ref = 0.5 * np.einsum("ai,ijk,jb,kc->abc", L_, H, P, P)
    C_ref = np.einsum("ai,ijkl,jb,kc,ld->abcd", L_, T, P, P, P) / 6.0
    assert np.allclose(Q, Q_ref, rtol=0, atol=1e-14 * np.abs(Q_ref).max())
    assert np.allclose(C, C_ref, rtol=0, atol=1e-14 * np.abs(C_ref).max())


@pytest.mark.slow
def test_target_voltage_inverts_statics(params, lumped):
    tgt = sh.target_voltage(lumped, 0.3)
    eq = static_equilibrium(params, tgt.voltage)
    assert_rel(float(eq.theta), 0.3, 1e-9, "theta")
    assert_rel(float(eq.u), float(tgt.u), 1e-8, "u")


def test_bad_inputs(params, lumped):
    with pytest.raises(ValueError, match="theta_p"):
        sh.shape_voltage(lumped, 0.45)
    with pytest.raises(ValueError, match="theta_d"):
        sh.target_voltage(lumped, -0.1)
    with pytest.raises(ValueError, match="levels"):
        sh.simulate_command(lumped, [-1.0, 2.0], [1.0], t_end=2.0)
    with pytest.raises(ValueError, match="method"):
        sh.shape_voltage(lumped, 0.1, method="zv")
    with pytest.raises(ValueError, match="n_steps"):
        CommandOptimizer(n_steps=7)
    with pytest.raises(ValueError, match="quality_factor"):
        LumpedMirror(params, -1.0)
    # a model is required, and the shaper needs the lumped model's modal expansion
    with pytest.raises(TypeError, match="model"):
        sh.simulate_command(params, [1.0], [], t_end=2.0)
    with pytest.raises(TypeError, match="LumpedMirror"):
        sh.shape_voltage(galerkin_model(params, 3, 1), 0.1)
    with pytest.raises(ValueError, match="exact"):
        sh.shape_voltage(LumpedMirror(params, electrostatics="exact"), 0.1)
    with pytest.raises(TypeError, match="CommandOptimizer"):
        sh.optimize_command(lumped, 0.1, {"steps": 3})
    with pytest.raises(TypeError, match="progress"):
        sh.shape_voltage(lumped, 0.1, progress="yes")
    with pytest.raises(TypeError, match="progress"):
        sh.robustness(lumped, [11.0, 14.6], [0.0, 1e-5], progress=3)


def test_residual_energy_gradient_wrt_switch_time_and_level(params):
    # The switching time enters through the rescaled segment length: jax.grad must match
    # central finite differences of the full simulation.
    T = float(params.time_scale)
    v1, v2, tp = 11.03, 14.6465, 655.7 * T

    def f(x):
        return sh.command_residual_energy(LumpedMirror(params), jnp.stack([x[0], v2]),
                                          jnp.stack([0.0, x[1]]))

    x = jnp.array([v1, tp])
    g = jax.grad(f)(x)
    e = float(f(x))
    assert e > 0
    for i, h in enumerate([1e-4, 1e-3 * T]):
        d = jnp.zeros(2).at[i].set(h)
        fd = (float(f(x + d)) - float(f(x - d))) / (2 * h)
        assert_rel(float(g[i]), fd, 2e-4, f"d E / d x[{i}]")


@pytest.mark.slow
def test_energy_balance_shaper_undamped_and_peak_time(params, lumped):
    calls = []
    c = sh.shape_voltage(lumped, 0.15, progress=lambda *a: calls.append(a))
    # the progress convention: one (done, total, message) call per iteration
    assert [a[0] for a in calls] == list(range(1, c.iterations + 1))
    assert calls[0][1] == 40 and "V1" in calls[-1][2]
    assert "ShapedCommand(voltages=[11.03" in repr(c)
    # issue 18: the iteration's step compiles once (a weakly typed 0.0 for EL in the loop
    # carry made the second pass a second compilation of the whole step)
    assert _eb_step_jit._cached._cache_size() == 1
    np.testing.assert_allclose(c.times_us, c.times_s * 1e6, rtol=1e-15)
    assert c.converged and c.iterations < 30
    # V_1 below V_2 (overshoot is what carries the mirror to theta_d), t_p ~ half a period
    assert c.voltages[0] < c.voltages[1]
    assert c.metrics.overshoot < 1.0 and c.unshaped.overshoot > 80.0
    # Independent check of the first-order solution: simulate the step V_1 and find its
    # first peak; it must agree with t_p and reach theta_d.
    r = sh.simulate_command(lumped, [c.voltages[0]], [], t_end=1.3 * c.times[1], n_save=4000)
    k = int(np.argmax(np.asarray(r.theta)))
    assert_rel(float(r.t[k]), c.times[1], 3e-3, "t_p vs simulation")
    assert_rel(float(r.theta[k]), 0.15, 5e-3, "peak tilt vs theta_d")


@pytest.mark.slow
def test_optimized_command_beats_energy_balance(params, lumped):
    c = sh.shape_voltage(lumped, 0.15, simulate=False)
    o = sh.optimize_command(lumped, 0.15, CommandOptimizer(steps=40), start=c)
    e0 = float(sh.command_residual_energy(lumped, c.voltages, c.times_s))
    assert o.residual_energy < e0
    assert np.all(o.voltages[:-1] <= o.v_max + 1e-9)
    assert math.isfinite(o.residual_energy)
    # progress: a bar (True) or a (done, total, message) callable; both give the same
    # command
    calls = []
    a = sh.optimize_command(lumped, 0.15, CommandOptimizer(steps=3), start=c, progress=True)
    b = sh.optimize_command(lumped, 0.15, CommandOptimizer(steps=3), start=c,
                            progress=lambda *x: calls.append(x))
    assert np.allclose(a.voltages, b.voltages, rtol=0, atol=0)
    assert [x[:2] for x in calls] == [(1, 3), (2, 3), (3, 3)] and "J" in calls[0][2]
    with pytest.raises(TypeError, match="progress"):
        sh.optimize_command(lumped, 0.15, CommandOptimizer(steps=3), start=c,
                            progress="yes")
    # robustness: progress, and the nominal set equals command_residual_energy
    calls = []
    r = sh.robustness(lumped, o.voltages, o.times_s, progress=lambda *x: calls.append(x))
    assert calls and calls[-1][:2] == (1, 1)
    assert_rel(float(r.energies[4]), o.residual_energy, 1e-6, "nominal lane")
    sh.robustness(lumped, o.voltages, o.times_s, progress=True)
    # robust: the objective at the start is the mean over the 3 x 3 perturbed sets of
    # the nominal objective, here from the vmapped robustness (an independent program)
    w = 1e-4
    rb = sh.optimize_command(lumped, 0.15, CommandOptimizer(steps=2, robust=True,
                                                            duration_weight=w), start=c)
    tg = sh.target_voltage(lumped, 0.15)
    v1 = min(float(c.voltages[0]), 0.999 * float(np.max(c.voltages)))  # the start level
    e_sets = sh.robustness(lumped, [v1, float(tg.voltage)], c.times_s).energies
    ref = float(np.mean(e_sets)) / float(tg.energy_scale) + w
    assert_rel(float(rb.history[0]), ref, 1e-8, "robust objective at the start")


def test_model_bad_inputs(params):
    with pytest.raises(TypeError, match="model"):
        sh.optimize_command("fem", 0.1)
    with pytest.raises(TypeError, match="model"):
        sh.command_residual_energy(params, [11.0, 14.6], [0.0, 1e-5])


@pytest.mark.slow  # ~1-2 min of XLA compilation (gradient through Kvaerno5 on the ROM)
def test_rom_residual_gradient_vs_finite_differences(params):
    # Gradient of the ROM residual energy with respect to V_1 and the switching time,
    # through the diffrax (Kvaerno5) simulation of the Galerkin ROM, vs central FD.
    T = float(params.time_scale)
    rom = galerkin_model(params, *sh.ROM_MODES)
    tg = sh.target_voltage(rom, 0.15)
    assert abs(float(tg.theta) - 0.15) < 1e-10

    def f(x):
        return sh.command_residual_energy(rom, jnp.stack([x[0], tg.voltage]),
                                          jnp.stack([0.0, x[1]]))

    x = jnp.array([11.03, 655.7 * T])
    g = jax.grad(f)(x)
    assert float(f(x)) > 0
    for i, h in enumerate([1e-4, 1e-3 * T]):
        d = jnp.zeros(2).at[i].set(h)
        fd = (float(f(x + d)) - float(f(x - d))) / (2 * h)
        assert_rel(float(g[i]), fd, 1e-4, f"d E_rom / d x[{i}]")
