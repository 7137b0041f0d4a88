"""Mirror nonlinear resonance: Taylor coefficients, multiple scales, responses (issue 4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import mirror
from jaxshape.mirror import LumpedMirror, MirrorParams
from jaxshape.mirror._resonance.time_domain import _grad_c_small_angle, _vf_forced

P = MirrorParams.table_6_1()
V_DC = 15.0
M50 = LumpedMirror(P, quality_factor=50.0)


@pytest.fixture(scope="module")
def coeffs():
    return mirror.taylor_coefficients(LumpedMirror(P), V_DC)


@pytest.fixture(scope="module")
def eqs():
    return mirror.modulation_equations(M50, V_DC)


def test_alpha_matches_closed_form_log_capacitance(coeffs):
    """alpha_ij from `electrostatics.capacitance_function` (Gauss-Legendre h near 0)
    against the Taylor-mode expansion of the closed form (5.11) away from theta = 0,
    c = [log(1 - u - alpha theta) - log(1 - u - beta theta)] / theta."""
    from jaxshape.numerics._taylor import monomial_coefficients_jet

    alpha, gamma, x_s = coeffs
    a, b = P.alpha, P.beta

    def c_log(y):
        s = 1.0 - y[1]
        return (jnp.log(s - a * y[0]) - jnp.log(s - b * y[0])) / y[0]

    cc = monomial_coefficients_jet(c_log, x_s, 4)
    ref = np.array([[(e[0] + 1) * cc[(e[0] + 1, e[1])] for e in mirror.ALPHA_MONOMIALS],
                    [(e[1] + 1) * cc[(e[0], e[1] + 1)] for e in mirror.ALPHA_MONOMIALS]])
    assert float(x_s[0]) > 0.1  # closed form well conditioned here
    assert np.allclose(np.asarray(alpha), ref, rtol=1e-10, atol=0)


def test_taylor_series_matches_exact_forcing(coeffs):
    """Gamma_i V^2 sum_j alpha_ij y^j against the exact (7.8) forcing: error ~ |y|^4."""
    alpha, gamma, x_s = coeffs
    lm = LumpedMirror(P, 50.0)
    d = jnp.array([0.8, 0.6]) * jnp.array([1.0, 0.3])

    def series(y):
        mon = jnp.stack([y[0] ** a * y[1] ** b for a, b in mirror.ALPHA_MONOMIALS])
        return gamma * V_DC**2 * (alpha @ mon)

    grav = lm.forcing(x_s, 0.0)
    errs = []
    for h in (0.02, 0.01):
        y = h * d
        exact = lm.forcing(x_s + y, V_DC) - grav
        errs.append(float(jnp.max(jnp.abs((series(y) - exact) / exact))))
    assert errs[1] < 1e-5
    assert 13.0 < errs[0] / errs[1] < 19.0
    # alpha_11, alpha_21 balance the springs at the static equilibrium, (6.8)
    stat = gamma * V_DC**2 * alpha[:, 0] + grav - lm.stiffness * x_s
    assert np.allclose(stat / (lm.stiffness * x_s), 0.0, atol=1e-9)


def test_linear_frequencies_89(coeffs, eqs):
    """omega_n: the printed characteristic equation (8.9) with the autodiff alpha_ij,
    the modulation equations and LumpedMirror.frequencies_at must agree."""
    alpha, gamma, x_s = coeffs
    lm = LumpedMirror(P, 50.0)
    (m11, m22), (k11, k22) = lm.mass, lm.stiffness
    g1, g2 = gamma
    a12, a13, a22, a23 = alpha[0, 1], alpha[0, 2], alpha[1, 1], alpha[1, 2]
    v2 = V_DC**2
    B = (v2 * (g1 * a12 * m22 + g2 * a23 * m11) - k11 * m22 - k22 * m11) / (m11 * m22)
    C = (v2**2 * g1 * g2 * (a23 * a12 - a13 * a22) - v2 * (k11 * g2 * a23 + k22 * g1 * a12)
         + k11 * k22) / (m11 * m22)
    w2 = np.sort(np.roots([1.0, float(B), float(C)]).real)
    ref = np.asarray(lm.frequencies_at(x_s, V_DC))
    assert np.allclose(np.sqrt(w2), ref, rtol=1e-10)
    assert np.allclose(np.asarray(eqs.omega), ref, rtol=1e-10)
    # (8.8)-(8.9): k_n = alpha_22 Gamma_2 V^2 / (k22 - V^2 alpha_23 Gamma_2 - m22 omega_n^2)
    kn = a22 * g2 * v2 / (k22 - v2 * a23 * g2 - m22 * ref**2)
    assert np.allclose(np.asarray(eqs.phi[1]), kn, rtol=1e-9)


def test_lagrangian_structure_of_internal_resonance():
    """(9.10): the coefficient of conj(A1) A2 in the first equation is twice that of A1^2
    in the second once both are divided by their mode's 'mass' 2 omega_n Lambda_n1
    normalisation in energy units (S_15 = 2 S_25)."""
    e = mirror.modulation_equations(LumpedMirror(P, 250.0), 13.2, case="internal-first")
    c1 = float(e.coefficient(0, (0, 1, 1, 0, 0, 0)))
    c2 = float(e.coefficient(1, (2, 0, 0, 0, 0, 0)))
    assert abs(c1 - 2.0 * c2) < 1e-9 * abs(c1)


def test_primary_continuation_matches_826_and_832(eqs):
    fr = mirror.frequency_response(M50, V_DC, 0.2, sigma_range=(-1.5e-3, 5e-4))
    b = fr.branches[0]
    mu, nu, f = (float(v) for v in mirror.primary_closed_form(eqs, 0.2))
    a, s = b.amplitudes[:, 0], b.parameter
    res = (mu * a) ** 2 + (s * a - nu * a**3) ** 2 - f**2
    assert np.max(np.abs(res)) < 1e-9 * f**2
    # (8.32) written in these coefficients: stable iff mu^2 + (s - nu a^2)(s - 3 nu a^2) > 0
    stable_832 = mu**2 + (s - nu * a**2) * (s - 3 * nu * a**2) > 0
    far = np.abs(mu**2 + (s - nu * a**2) * (s - 3 * nu * a**2)) > 1e-3 * mu**2
    assert np.array_equal(stable_832[far], b.stable[far])
    assert len(fr.folds()) == 2 and nu < 0  # softening (Fig 8.1)


def test_force_response_folds_closed_form(eqs):
    """Jump voltages of Fig 8.4 by continuation vs the closed-form folds of (8.26) in
    V_ac: with s = a^2, V_ac^2 f'^2 = mu^2 s + s (sigma - nu s)^2, folds at
    3 nu^2 s^2 - 4 sigma nu s + sigma^2 + mu^2 = 0."""
    sigma = -0.00025
    fr = mirror.force_response(M50, V_DC, sigma, v_ac_range=(0.01, 0.6))
    mu, nu, f1 = (float(v) for v in mirror.primary_closed_form(eqs, 1.0))
    roots = np.roots([3 * nu**2, -4 * sigma * nu, sigma**2 + mu**2]).real
    expect = sorted(np.sqrt(mu**2 * r + r * (sigma - nu * r) ** 2) / f1 for r in roots)
    got = sorted(q.p for q in fr.folds())
    assert np.allclose(got, expect, rtol=1e-8)


def test_bad_input():
    with pytest.raises(ValueError, match="quality_factor"):
        LumpedMirror(P, 0.0)
    with pytest.raises(ValueError, match="quality_factor"):  # undamped: no response
        mirror.modulation_equations(LumpedMirror(P), V_DC)
    with pytest.raises(ValueError, match="quality_factor"):
        mirror.frequency_response(LumpedMirror(P, (50.0, np.inf)), V_DC, 0.2)
    with pytest.raises(ValueError, match="pull-in"):
        mirror.frequency_response(M50, 17.5, 0.3)
    with pytest.raises(ValueError, match="pull-in"):
        mirror.modulation_equations(M50, 18.0)
    with pytest.raises(ValueError, match="case"):
        mirror.modulation_equations(M50, V_DC, case="nope")
    with pytest.raises(ValueError, match="method"):
        mirror.frequency_response(M50, V_DC, 0.2, method="grid")
    with pytest.raises(ValueError, match="small-angle"):
        mirror.modulation_equations(LumpedMirror(P, 50.0, electrostatics="exact"), V_DC)


def test_every_capability_takes_the_lumped_model():
    """The resonance functions take a `LumpedMirror`; any other mirror model (the
    Galerkin ROM) or bare parameters are a TypeError saying what is needed."""
    rom = mirror.galerkin_model(P, 2, 1, quality_factor=50.0)
    calls = {
        "taylor_coefficients": lambda m: mirror.taylor_coefficients(m, V_DC),
        "gammas": lambda m: mirror.gammas(m),
        "modulation_equations": lambda m: mirror.modulation_equations(m, V_DC),
        "effective_nonlinearity": lambda m: mirror.effective_nonlinearity(m, V_DC),
        "frequency_response": lambda m: mirror.frequency_response(m, V_DC, 0.2),
        "force_response": lambda m: mirror.force_response(m, V_DC, 0.0),
        "simulate": lambda m: mirror.simulate(m, V_DC, 0.1, 0.006, t_end=10.0),
        "steady_state_amplitudes": lambda m: mirror.steady_state_amplitudes(
            m, V_DC, 0.1, [0.006]),
        "quasi_static_sweep": lambda m: mirror.quasi_static_sweep(m, V_DC, 0.006, [0.1]),
    }
    for call in calls.values():
        with pytest.raises(TypeError, match="LumpedMirror.*GalerkinMirror"):
            call(rom)
        with pytest.raises(TypeError, match="MirrorParams"):
            call(P)


def test_quality_factor_is_the_models():
    """One Q broadcast to both modes is the pair (Q, Q); the damping enters c_eff, the
    effective nonlinearity does not depend on it (an undamped model is accepted)."""
    a = mirror.modulation_equations(M50, V_DC)
    b = mirror.modulation_equations(LumpedMirror(P, (50.0, 50.0)), V_DC)
    c = mirror.modulation_equations(LumpedMirror(P, (25.0, 50.0)), V_DC)
    assert np.array_equal(np.asarray(a.c_eff), np.asarray(b.c_eff))
    assert np.allclose(np.asarray(c.c_eff), 2.0 * np.asarray(a.c_eff), rtol=1e-14)
    nu = float(mirror.effective_nonlinearity(LumpedMirror(P), V_DC))
    assert nu == float(a.effective_nonlinearity())


def test_simulate_uses_the_models_electrostatics():
    """With V_ac = 0 the mirror stays at its static equilibrium, for the small-angle and
    the exact (tan/sec) electrostatics: the simulation uses the model's forcing (the
    small-angle equilibrium is not one of the exact model: it drifts)."""
    exact = LumpedMirror(P, 50.0, electrostatics="exact")
    x_e = mirror.static_equilibrium(P, V_DC, electrostatics="exact")
    x_s = mirror.static_equilibrium(P, V_DC)
    assert abs(float(x_e.theta) - float(x_s.theta)) > 1e-4
    for model, eq in ((exact, x_e), (M50, x_s)):
        _, ys = mirror.simulate(model, V_DC, 0.0, 0.006, t_end=200.0, ts=[0.0, 200.0])
        assert np.allclose(ys[-1, :2], [float(eq.theta), float(eq.u)], rtol=0, atol=1e-10)
    # the same ts shape as above: the compiled exact-model simulation is reused
    _, drift = mirror.simulate(exact, V_DC, 0.0, 0.006, t_end=200.0, ts=[0.0, 200.0],
                               y0=jnp.array([float(x_s.theta), float(x_s.u), 0.0, 0.0]))
    assert abs(drift[-1, 0] - float(x_s.theta)) > 1e-5


@pytest.mark.slow
def test_shooting_matches_long_time_integration():
    """A periodic orbit by shooting equals the end of a long simulation (Q = 5: fast
    transient), and its Floquet multipliers are inside the unit circle."""
    from jaxshape.numerics import periodic_orbit

    q = 5.0
    e = mirror.modulation_equations(LumpedMirror(P, q), V_DC)
    w = float(e.omega[0]) - 2e-4
    period = 2 * np.pi / w
    lm = LumpedMirror(P, q)
    args = (lm, jnp.asarray(V_DC), jnp.asarray(0.2), jnp.asarray(w))
    y0 = jnp.concatenate([e.x_s, jnp.zeros(2)])
    orbit = periodic_orbit(_vf_forced, y0, period, args, num_steps=64)
    ts, ys = mirror.simulate(lm, V_DC, 0.2, w, t_end=60 * period, ts=[60 * period])
    assert np.allclose(ys[-1], orbit.y0, rtol=1e-6, atol=1e-9 * float(np.abs(orbit.y0).max()))
    assert np.all(np.abs(np.asarray(orbit.multipliers)) < 1.0)


def test_closed_form_capacitance_gradient_matches_autodiff():
    """The hand-written grad c of the vmapped integration vs autodiff of
    electrostatics.capacitance_function, through theta = 0 and both series/closed-form
    sides of |x| = 0.05."""
    from jaxshape.mirror import electrostatics as es

    th = jnp.array([-0.3, -1e-3, 0.0, 1e-9, 0.0588, 0.0589, 0.2, 0.42, 0.6])
    u = jnp.linspace(0.0, 0.1, th.size)
    mine = np.array([np.asarray(_grad_c_small_angle(a, b, P.alpha, P.beta))
                     for a, b in zip(th, u)])
    ref = np.array([np.asarray(jnp.stack(jax.grad(
        lambda x: es.capacitance_function(x[0], x[1], P.alpha, P.beta))(jnp.stack([a, b]))))
        for a, b in zip(th, u)])
    assert np.allclose(mine, ref, rtol=1e-12, atol=0)


def test_modulation_state_from_response_inverts_reconstitution(eqs):
    """Z recovered from a reconstituted response equals the state it was built from (the
    second-order terms at Omega have no phi_1 component: bordered solve)."""
    x = jnp.array([0.03, -0.01])
    sigma = -2e-4
    period = 2 * np.pi / (float(eqs.omega[0]) + sigma)
    ts = np.arange(400) * 4 * period / 400
    ys = np.asarray(eqs.response(x, sigma, 0.2, ts)).T
    got = np.asarray(mirror.modulation_state_from_response(eqs, ts, ys, sigma))
    assert np.allclose(got, np.asarray(x), rtol=0, atol=1e-9)
    xe, ok, stable = mirror.modulation_equilibrium(eqs, got, sigma, 0.2)
    assert ok and np.max(np.abs(np.asarray(eqs.rate(xe, sigma, 0.2)))) < 1e-12


def test_results_print_values_and_give_si_units(eqs):
    """repr shows numbers (not f64[]); the SI accessors follow from the model's time
    scale T and theta_cr, checked against LumpedMirror.natural_frequencies."""
    fr = mirror.frequency_response(M50, V_DC, 0.2, sigma_range=(-1.5e-3, 5e-4))
    T = float(P.time_scale)
    w = np.asarray(M50.natural_frequencies(V_DC))
    assert np.allclose(fr.omega_hz, w / (2 * np.pi * T), rtol=1e-10)
    assert np.allclose(fr.omega_rad_s, w / T, rtol=1e-10)
    assert np.allclose(np.asarray(eqs.omega_hz), w / (2 * np.pi * T), rtol=1e-10)
    b = fr.branches[0]
    assert np.allclose(b.frequency_hz, (w[0] + b.parameter) / (2 * np.pi * T), rtol=1e-12)
    assert np.allclose(b.detuning_rad_s, b.parameter / T, rtol=1e-12)
    assert np.allclose(b.amplitudes_rad, float(P.theta_cr) * b.amplitudes, rtol=1e-14)
    folds = fr.fold_frequencies_hz()
    assert len(folds) == 2 and np.all(np.diff(folds) > 0)
    assert np.allclose(folds, sorted((w[0] + q.p) / (2 * np.pi * T) for q in fr.folds()))
    with pytest.raises(ValueError, match="sigma"):
        _ = b.v_ac
    for text in (repr(fr), repr(b), repr(eqs)):
        assert "f64[" not in text and "Array(" not in text
    assert f"{w[0] / (2 * np.pi * T):.4g}" in repr(fr)
    assert "fold at" in repr(b) and f"{float(eqs.v_dc):.6g} V" in repr(eqs)
    tr = mirror.simulate(M50, V_DC, 0.1, float(w[0]), t_end=500.0, ts=[0.0, 250.0, 500.0])
    ts, ys = tr  # still unpacks as (ts, ys)
    assert np.allclose(tr.time_s, T * ts) and np.allclose(tr.theta_rad, P.theta_cr * ys[:, 0])
    assert np.allclose(tr.u_m, P.gap * ys[:, 1])
    assert "3 samples" in repr(tr) and " s" in repr(tr)


def _check_si_results(res, a0, p0, om, q0, vacs):
    """Issue 19: the amplitudes of steady_state_amplitudes and quasi_static_sweep in SI
    (rad, Hz) from the parameters' theta_cr and T; the theta_cr values unchanged."""
    tcr, T = float(P.theta_cr), float(P.time_scale)
    assert isinstance(res, mirror.SteadyAmplitudes)
    a, pp = res  # unpacks as the (first harmonic, half peak-to-peak) pair
    assert np.array_equal(a, a0) and np.array_equal(pp, p0)
    assert np.allclose(res.first_harmonic_rad, tcr * a0, rtol=1e-15, atol=0)
    assert np.allclose(res.half_peak_to_peak_rad, tcr * p0, rtol=1e-15, atol=0)
    assert np.allclose(res.frequency_hz, om / (2 * np.pi * T), rtol=1e-15, atol=0)
    assert "Hz" in repr(res) and "rad" in repr(res) and "f64" not in repr(res)
    assert isinstance(q0, mirror.QuasiStaticSweep)
    assert np.array_equal(q0.v_ac, vacs) and len(q0) == len(vacs)
    assert np.allclose(q0.amplitude_rad, tcr * np.asarray(q0), rtol=1e-15, atol=0)
    assert np.isclose(q0.frequency_hz, float(om[1]) / (2 * np.pi * T), rtol=1e-15)
    assert q0[-1] == np.asarray(q0.amplitude)[-1]
    assert "V_ac" in repr(q0) and "rad" in repr(q0)


def test_progress_of_the_long_running_functions():
    """progress: True runs (a bar), a callable gets (done, total, message), anything
    else is a TypeError; the blocked runs give the one-batch numbers."""
    om = np.asarray(M50.natural_frequencies(10.0))[0] * np.array([0.98, 1.0, 1.02])
    kw = {"n_periods": 8, "steps_per_period": 16, "n_sample": 16}
    calls = []
    a0, p0 = mirror.steady_state_amplitudes(M50, 10.0, 0.05, om, **kw)
    a1, p1 = mirror.steady_state_amplitudes(M50, 10.0, 0.05, om, chunk=2, **kw,
                                            progress=lambda *c: calls.append(c))
    assert np.allclose(a1, a0, rtol=1e-12, atol=0) and np.allclose(p1, p0, rtol=1e-12)
    assert [c[:2] for c in calls] == [(2, 3), (3, 3)]
    mirror.steady_state_amplitudes(M50, 10.0, 0.05, om, **kw, progress=True)
    vacs = np.linspace(0.01, 0.05, 5)
    q0 = mirror.quasi_static_sweep(M50, 10.0, float(om[1]), vacs, **kw)
    calls.clear()
    q1 = mirror.quasi_static_sweep(M50, 10.0, float(om[1]), vacs, **kw,
                                   progress=lambda *c: calls.append(c))
    assert np.allclose(q1, q0, rtol=1e-12, atol=0)
    assert calls[-1][:2] == (5, 5) and "V_ac" in calls[-1][2]
    mirror.quasi_static_sweep(M50, 10.0, float(om[1]), vacs, **kw, progress=True)
    _check_si_results(mirror.steady_state_amplitudes(M50, 10.0, 0.05, om, **kw), a0, p0,
                      om, q0, vacs)
    calls.clear()
    mirror.frequency_response(M50, V_DC, 0.2, steps=4, branch_switch=False,
                              progress=lambda *c: calls.append(c))
    assert calls and "sigma" in calls[0][2] and calls[-1][0] == len(calls)
    for call in (lambda: mirror.steady_state_amplitudes(M50, 10.0, 0.05, om, progress=1),
                 lambda: mirror.quasi_static_sweep(M50, 10.0, 0.006, vacs, progress="bar"),
                 lambda: mirror.frequency_response(M50, V_DC, 0.2, progress=2),
                 lambda: mirror.force_response(M50, V_DC, 0.0, progress=[])):
        with pytest.raises(TypeError, match="progress"):
            call()


@pytest.mark.slow
def test_progress_of_the_shooting_response():
    """The shooting response (seconds per continuation step) reports each step."""
    calls = []
    fr = mirror.frequency_response(M50, 10.0, 0.05, method="shooting", num_steps=16,
                                   steps=3, ds=0.2, sigma_range=(-1.5e-3, -1e-3),
                                   progress=lambda *c: calls.append(c))
    assert len(calls) >= 2 and "sigma" in calls[0][2]
    assert "shooting" in repr(fr) and "f64[" not in repr(fr.branches[0])
    mirror.force_response(M50, 10.0, -1.2e-3, method="shooting", num_steps=16, steps=2,
                          ds=0.2, v_ac_range=(0.01, 0.05), progress=True)
