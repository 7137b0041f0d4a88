"""Crane models of Chapter 2 (issue 6): four-bar DAE, constrained double pendulum, simple
pendulum, simulate, nonlinear frequency.

Compile time dominates: every simulation below shares one of a few compiled solves (same
profile structure, same number of output times, explicit y0), so the profiles are always
`PiecewiseConstantAcceleration` with 4 trolley and 4 hoist switches (zero levels for a
trolley at rest / a fixed cable).
"""

import importlib
import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape.crane import (
    CraneParams, Constant, DoublePendulum, FourBar, PiecewiseConstantAcceleration,
    SimplePendulum, SmoothProfile, frequency_coefficients, simulate,
)
from jaxshape.crane import (
    from_rest_amplitude, k_constants, measured_frequency, nonlinear_frequency,
    printed_coefficients, simple_pendulum_frequency,
)
from jaxshape.crane import (
    four_bar_constraint, four_bar_constraint_terms, pendulum_cg, spreader_angle,
)

from helpers import assert_rel

P = CraneParams.full_scale()
T_END = 100.0
N_OUT = 101
TS = np.linspace(0.0, T_END, N_OUT)


def trolley_ss(t1=5.9, a=0.5):
    """Bang-coast-bang transfer (3 m/s top speed at 0.5 m/s^2, ~50 m)."""
    return PiecewiseConstantAcceleration(jnp.stack([0.0, t1, t1 + 10.7, 2 * t1 + 10.7]),
                                         jnp.array([a, 0.0, -a, 0.0]))


def hoist_30_to_20(scale=1.0):
    """Hoist 30 m -> 20 m at 0.5 m/s^2, 1 m/s (scale=0: fixed 30 m cable)."""
    return PiecewiseConstantAcceleration(jnp.array([2.0, 4.0, 12.0, 14.0]),
                                         scale * jnp.array([-0.5, 0.0, 0.5, 0.0]),
                                         initial_position=30.0)


def run(model, trolley, hoist, y0, t_end=T_END, **kw):
    ts = np.linspace(0.0, t_end, N_OUT)
    return simulate(model, P, trolley, hoist, (0.0, t_end), y0=y0, saveat=ts, **kw)


@pytest.fixture(scope="module")
def maneuver():
    """A 100 s transfer with hoisting on all three models (one compile each)."""
    tr, ho = trolley_ss(), hoist_30_to_20()
    out = {}
    for name, model in (("fb", FourBar()), ("dp", DoublePendulum()), ("sp", SimplePendulum())):
        y0 = model.initial_state(P, 30.0)
        out[name] = run(model, tr, ho, y0)
    return out


# ------------------------------------------------------------------ parameters, profiles
def test_params_presets_and_validation():
    s = CraneParams.scale_model()
    assert (s.trolley_spacing, s.spreader_spacing, s.cg_offset) == (0.28, 0.14, 0.25)
    assert float(P.k1) == pytest.approx(1.0)
    with pytest.raises(ValueError, match="trolley_spacing"):
        CraneParams(trolley_spacing=0.0)
    with pytest.raises(ValueError, match="spreader_spacing"):
        CraneParams(spreader_spacing=-1.0)
    with pytest.raises(ValueError, match="radius_of_gyration"):
        CraneParams(radius_of_gyration=0.0)
    # cable too short: (2.9) imaginary at theta = 0 below |d - w| / 2
    with pytest.raises(ValueError, match="too short"):
        frequency_coefficients(P, 0.5)
    with pytest.raises(ValueError, match="too short"):
        FourBar().initial_state(P, 0.7)
    # cable length <-> CG depth round trip
    assert_rel(P.cable_length_for_cg_depth(P.cg_depth(17.5)), 17.5, 1e-14, "depth")


def test_profiles_exact_kinematics():
    tr = trolley_ss()
    t = jnp.linspace(0.0, 30.0, 301)
    x, v, a = tr.position(t), tr.velocity(t), tr.acceleration(t)
    # closed form: piecewise quadratic
    t1, t2, t3 = 5.9, 16.6, 22.5
    tn = np.asarray(t)
    vt = np.piecewise(tn, [tn < t1, (tn >= t1) & (tn < t2), (tn >= t2) & (tn < t3), tn >= t3],
                      [lambda s: 0.5 * s, 0.5 * t1, lambda s: 0.5 * t1 - 0.5 * (s - t2), 0.0])
    np.testing.assert_allclose(v, vt, atol=1e-12)
    assert float(tr.position(40.0)) == pytest.approx(0.5 * t1**2 + 0.5 * t1 * (t2 - t1), rel=1e-12)
    assert float(jnp.max(a)) == 0.5 and float(jnp.min(a)) == -0.5
    # velocity is the derivative of position, also across switches (finite differences)
    h = 1e-6
    np.testing.assert_allclose((tr.position(t + h) - tr.position(t - h)) / (2 * h), v, atol=1e-6)
    sm = SmoothProfile(lambda s: 2.0 * jnp.sin(0.3 * s))
    pos, vel, acc = sm.evaluate(1.7)
    assert float(vel) == pytest.approx(0.6 * math.cos(0.51), rel=1e-14)
    assert float(acc) == pytest.approx(-0.18 * math.sin(0.51), rel=1e-14)
    with pytest.raises(ValueError, match="non-decreasing"):
        PiecewiseConstantAcceleration([0.0, 2.0, 1.0], [1.0, 0.0, -1.0])


def test_bad_profiles_rejected():
    with pytest.raises(ValueError, match="max_trolley_velocity"):
        simulate(DoublePendulum(), P, trolley_ss(t1=6.5), 30.0, (0.0, 30.0))
    with pytest.raises(ValueError, match="max_trolley_acceleration"):
        simulate(DoublePendulum(), P, trolley_ss(a=0.6, t1=4.0), 30.0, (0.0, 30.0))
    too_low = PiecewiseConstantAcceleration([0.0, 2.0, 31.0, 33.0], [-0.5, 0.0, 0.5, 0.0],
                                            initial_position=30.0)
    with pytest.raises(ValueError, match="too short"):
        simulate(DoublePendulum(), P, 0.0, too_low, (0.0, 40.0))
    with pytest.raises(ValueError, match="t_span"):
        simulate(DoublePendulum(), P, 0.0, 30.0, (5.0, 1.0))


# ------------------------------------------------------------------ the models
def test_closure_relations_and_consistent_initial_state():
    """Newton (optimistix) initial state of the four-bar vs the closure relations (2.8)-(2.10)."""
    for phi in (0.0, 0.2, -0.35):
        y = FourBar().initial_state(P, 17.5, Ldot=-0.7, sway=phi, sway_rate=0.1)
        dp = DoublePendulum().four_bar_state(jnp.array([phi, 0.1]), 17.5, -0.7, P)
        np.testing.assert_allclose(y, dp, rtol=0, atol=1e-12)
        assert float(FourBar().sway(y, 17.5, P)) == pytest.approx(phi, abs=1e-14)
        assert float(FourBar().sway_rate(y, 17.5, -0.7, P)) == pytest.approx(0.1, abs=1e-13)
        assert np.max(np.abs(FourBar().constraint_residual(y, 17.5, P))) < 1e-12
    # the printed (2.8): d = 2w gives theta ~ phi for small sway
    assert float(spreader_angle(1e-4, P)) == pytest.approx(1e-4, rel=1e-6)
    assert np.allclose(pendulum_cg(0.0, 17.5, P), [0.0, float(P.cg_depth(17.5))], atol=1e-14)


def test_four_bar_drift_below_1e9_with_hoisting(maneuver):
    res = np.asarray(maneuver["fb"].constraint_residual)
    assert np.max(np.abs(res)) < 1e-9
    # also between those 101 output times (the drift peaks during the hoisting, ~12 s)
    dense = simulate(FourBar(), P, trolley_ss(), hoist_30_to_20(), (0.0, T_END),
                     y0=FourBar().initial_state(P, 30.0), saveat=np.linspace(0.0, T_END, 2001))
    assert np.max(np.abs(np.asarray(dense.constraint_residual))) < 1e-9
    assert float(maneuver["fb"].cable_length[-1]) == pytest.approx(20.0, abs=1e-12)
    assert np.max(np.abs(maneuver["dp"].constraint_residual)) < 1e-12


def test_double_pendulum_agrees_with_four_bar(maneuver):
    """(2.8)-(2.9) are exact closure relations: the autodiff Lagrangian model IS the four-bar."""
    fb, dp = maneuver["fb"], maneuver["dp"]
    assert np.max(np.abs(fb.sway)) > 0.02  # a real maneuver
    np.testing.assert_allclose(dp.sway, fb.sway, rtol=0, atol=1e-8)
    np.testing.assert_allclose(dp.payload_position, fb.payload_position, rtol=0, atol=1e-7)
    # the simple pendulum is a different model (Chapter 3's point): it does differ
    assert np.max(np.abs(maneuver["sp"].sway - fb.sway)) > 1e-2


def test_sign_convention(maneuver):
    """Accelerating in +x swings the payload behind the trolley: phi < 0 first."""
    for name in ("fb", "dp", "sp"):
        s = maneuver[name]
        assert float(s.sway[3]) < -0.01, name
        assert float(s.payload_offset[3, 0]) < 0.0, name


@pytest.mark.parametrize("name", ["fb", "dp", "sp"])
def test_energy_conserved_fixed_trolley_and_cable(name):
    model = {"fb": FourBar(), "dp": DoublePendulum(), "sp": SimplePendulum()}[name]
    y0 = model.initial_state(P, 30.0, sway=0.2)
    sol = run(model, trolley_ss(a=0.0), hoist_30_to_20(0.0), y0, rtol=1e-12, atol=1e-12)
    e = np.asarray(jax.vmap(lambda y: model.energy(y, 30.0, P))(sol.ys))
    scale = np.max(np.abs(e - np.min(e))) + abs(float(P.payload_mass * P.gravity * 30.0))
    drift = np.max(np.abs(e - e[0])) / abs(e[0])
    assert drift < 1e-8, drift
    assert np.max(np.abs(sol.sway)) > 0.19  # it does oscillate
    del scale


def test_convergence_order_with_switches():
    """Fixed-step Tsit5 on the piecewise integration keeps order 5 although the trolley
    acceleration jumps at switching times that are not on any grid."""
    model = DoublePendulum()
    tr, ho = trolley_ss(), hoist_30_to_20()
    y0 = model.initial_state(P, 30.0)
    ref = run(model, tr, ho, y0, t_end=30.0, rtol=1e-13, atol=1e-13).sway
    errs = []
    for n in (24, 48, 96):
        s = run(model, tr, ho, y0, t_end=30.0, solver=diffrax.Tsit5(), steps_per_segment=n)
        errs.append(np.max(np.abs(np.asarray(s.sway) - np.asarray(ref))))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all((orders > 4.3) & (orders < 5.8)), (errs, orders)


def test_gradient_wrt_switching_time_matches_finite_differences():
    model = DoublePendulum()
    ho = hoist_30_to_20()
    y0 = model.initial_state(P, 30.0)

    def final(t1, adjoint=None):
        return run(model, trolley_ss(t1), ho, y0, adjoint=adjoint, rtol=1e-12,
                   atol=1e-12).sway[-1]

    g = jax.jacfwd(lambda t: final(t, diffrax.ForwardMode()))(5.9)
    h = 1e-4
    fd = (final(5.9 + h) - final(5.9 - h)) / (2 * h)
    fd2 = (final(5.9 + h / 2) - final(5.9 - h / 2)) / h
    assert abs(float(fd) - float(fd2)) < 1e-7  # FD itself is converged to ~1e-7
    assert float(g) == pytest.approx(float(fd), rel=2e-6, abs=1e-8)
    assert abs(float(g)) > 1e-4


def _sp_final(t1, adjoint=None):
    # same solve structure as the `maneuver` fixture: the forward solves share its compile
    model = SimplePendulum()
    return run(model, trolley_ss(t1), hoist_30_to_20(), model.initial_state(P, 30.0),
               adjoint=adjoint).sway[-1]


def test_default_gradient_path_forward_sensitivities():
    """jax.grad through simulate's default adjoint with few perturbed inputs (the 4
    switching times): VJP from forward sensitivities, vs central FD."""
    g = jax.grad(_sp_final)(5.9)
    h = 1e-4
    fd = (_sp_final(5.9 + h) - _sp_final(5.9 - h)) / (2 * h)
    assert abs(float(g)) > 1e-3
    assert float(g) == pytest.approx(float(fd), rel=1e-6)


@pytest.mark.slow
def test_default_gradient_reverse_fallback(monkeypatch):
    """Above FORWARD_SENSITIVITY_MAX_INPUTS the default is diffrax's checkpointed reverse
    mode: same gradient as the forward-sensitivity path and as an explicit adjoint."""
    sim_mod = importlib.import_module("jaxshape.crane.simulate")
    g_fwd = jax.grad(_sp_final)(5.9)
    g_rev = jax.grad(lambda t: _sp_final(t, diffrax.RecursiveCheckpointAdjoint(16384)))(5.9)
    monkeypatch.setattr(sim_mod, "FORWARD_SENSITIVITY_MAX_INPUTS", 0)
    g_fallback = jax.grad(_sp_final)(5.9)
    assert float(g_fwd) == pytest.approx(float(g_rev), rel=1e-9)
    assert float(g_fallback) == pytest.approx(float(g_rev), rel=1e-12)


@pytest.mark.slow
def test_reverse_mode_gradient_four_bar():
    model = FourBar()
    y0 = model.initial_state(P, 30.0)

    def final(t1):
        return run(model, trolley_ss(t1), hoist_30_to_20(), y0, rtol=1e-12, atol=1e-12).sway[-1]

    g = jax.grad(final)(5.9)
    fd = (final(5.9 + 1e-4) - final(5.9 - 1e-4)) / 2e-4
    assert float(g) == pytest.approx(float(fd), rel=2e-6)


def test_four_bar_constraint_terms_match_autodiff():
    """Closed-form Phi, Phi_q, Phi_q qdot, (Phi_q qdot)_q qdot vs autodiff of (2.1)."""
    rng = np.random.default_rng(0)
    # d = 2w (the preset) and d != 2w
    for params in (P, CraneParams.full_scale(spreader_spacing=2.0, cg_offset=1.8)):
        for L in (float(params.trolley_spacing) * 3.0, 30.0):
            y = FourBar().initial_state(params, L, sway=0.3, sway_rate=0.2)
            for _ in range(3):
                q = y[:3] + 0.05 * rng.standard_normal(3)  # off the manifold as well
                qd = y[3:] + 0.3 * rng.standard_normal(3)
                Phi, Jq, Jqd, quad = four_bar_constraint_terms(q, qd, L, params)
                phi = lambda q_: four_bar_constraint(q_, L, params)  # noqa: E731
                (Phi_ad, Jqd_ad), (_, quad_ad) = jax.jvp(
                    lambda q_: jax.jvp(phi, (q_,), (qd,)), (q,), (qd,))
                scale = L**2
                np.testing.assert_allclose(Phi, Phi_ad, rtol=0, atol=1e-13 * scale)
                np.testing.assert_allclose(Jq, jax.jacfwd(phi)(q), rtol=0, atol=1e-13 * L)
                np.testing.assert_allclose(Jqd, Jqd_ad, rtol=0, atol=1e-13 * L)
                np.testing.assert_allclose(quad, quad_ad, rtol=0, atol=1e-13 * scale)
                assert np.max(np.abs(np.asarray(quad))) > 1e-3  # a real check


def test_four_bar_saddle_point_solvers_agree():
    y = FourBar().initial_state(P, 17.5, Ldot=0.4, sway=0.2, sway_rate=-0.05)
    f = jax.jit(lambda m, y: m.rhs(y, 0.3, 17.5, 0.4, -0.2, P), static_argnums=0)
    # 5x5 LU with autodiff constraint terms vs default Schur with the closed forms
    a, b = f(FourBar(saddle_point="lu"), y), f(FourBar(), y)
    np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-14)
    assert FourBar().saddle_point == "schur" and FourBar(saddle_point="lineax").saddle_point
    with pytest.raises(ValueError, match="saddle_point"):
        FourBar(saddle_point="qr")


def test_galilean_invariance_of_autodiff_equation_of_motion():
    args = (0.13, -0.02, 0.0, 0.4, 20.0, -0.8, 0.3, P)
    e = jax.jit(lambda v: DoublePendulum.euler_lagrange_residual(*args, trolley_velocity=v))
    e0, e1 = e(0.0), e(3.0)
    assert float(e1) == pytest.approx(float(e0), rel=1e-12, abs=1e-9)


# ------------------------------------------------------------------ frequency
@pytest.fixture(scope="module")
def coeffs():
    geoms = {"k1=1": P, "k1=0.5": CraneParams.full_scale(spreader_spacing=2.825 / 1.5)}
    return {k: (p, frequency_coefficients(p, 17.5)) for k, p in geoms.items()}


def test_coefficients_structure_and_linearisation(coeffs):
    for name, (p, c) in coeffs.items():
        k = k_constants(p, 17.5)
        # independent hand linearisation: T = m Gamma0 phidot^2 / 2,
        # V = mg (k3 + 2 k1^2 k4 / k3 ... ) -> omega_o^2 = g (k3^2 + 2 k1^2 k4 + k1^2 k3 R) / (k3 Gamma0)
        w2 = p.gravity * (k["k3"]**2 + 2 * k["k1"]**2 * k["k4"] + k["k1"]**2 * k["k3"] * k["R"]) \
            / (k["k3"] * k["gamma0"])
        assert_rel(c.omega_o**2, w2, 1e-12, f"omega_o^2 {name}")
        assert_rel(c.c4, k["k3"] * (k["k3"] - k["k1"] * k["R"]) / k["gamma0"], 1e-12, "c4")
        assert_rel(c.c1_velocity, c.c1, 1e-10, "phi phidot^2 coefficient equals c1")
        assert float(c.unmodelled) < 1e-12


def test_printed_forms_against_autodiff(coeffs):
    p, c = coeffs["k1=1"]
    pr = printed_coefficients(p, 17.5)
    pc = printed_coefficients(p, 17.5, corrected=True)
    for f in ("omega_o", "c4"):
        assert_rel(getattr(pr, f), getattr(c, f), 1e-12, f)
    # the seed's corrections make c2 and c3 exact for k1 = 1 ...
    for f in ("c2", "c3"):
        assert_rel(getattr(pc, f), getattr(c, f), 1e-12, f)
        assert abs(float(getattr(pr, f)) / float(getattr(c, f)) - 1) > 1e-2  # printed is off
    # ... c1 stays off by ~1.6 % (an error beyond the seed's list)
    assert 5e-3 < abs(float(pr.c1) / float(c.c1) - 1) < 5e-2
    p2, c2 = coeffs["k1=0.5"]
    assert abs(float(printed_coefficients(p2, 17.5).omega_o) / float(c2.omega_o) - 1) > 1e-3


def test_nonlinear_frequency_against_simulation(coeffs):
    """(2.28) vs the simulated period: error ~ xi^4 (it checks c1..c4 together), much
    smaller than the linear approximation's ~xi^2."""
    p, c = coeffs["k1=1"]
    xis = jnp.array([0.01, 0.02])
    om = jnp.stack([measured_frequency(p, 17.5, x)[0] for x in xis])
    nl = nonlinear_frequency(c, from_rest_amplitude(c, xis), xis)
    err_nl = np.abs(np.asarray(nl / om - 1))
    err_lin = np.abs(np.asarray(c.omega_o / om - 1))
    assert np.all(err_nl < 1e-2 * err_lin)
    ratio = err_nl[1] / err_nl[0]
    assert 10.0 < ratio < 25.0  # ~2^4


def test_simple_pendulum_frequency():
    """(2.29) against the exact small-amplitude result sqrt(g/L) (1 + eta^2/Omega^4)^(1/4)."""
    L, eta = 20.0, 0.02
    w0 = math.sqrt(9.81 / L)
    exact = w0 * (1 + eta**2 / w0**4) ** 0.25
    assert float(simple_pendulum_frequency(L, 0.0, eta)) == pytest.approx(exact, rel=1e-6)
    # amplitude term: the classical -a^2/16
    assert float(simple_pendulum_frequency(L, 0.1, 0.0)) == pytest.approx(w0 * (1 - 0.01 / 16))


def test_constant_profile_accepted():
    s = simulate(SimplePendulum(), P, Constant(0.0), 20.0, (0.0, 1.0),
                 y0=jnp.array([0.01, 0.0]))
    assert float(s.sway[-1]) == pytest.approx(0.01 * math.cos(math.sqrt(9.81 / 20.0)), rel=1e-4)
