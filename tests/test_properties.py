"""Property-based tests over random valid parameter sets (issue 9).

Both systems. Static solves converge or return a clear result code; values and gradients
(pull-in voltage, natural frequencies, the final sway of a shaped crane transfer) are finite
and agree with finite differences; results do not depend on batch composition.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from jaxshape.crane import (
    CraneParams,
    DoublePendulum,
    HoistPlan,
    SingleStep,
    TrolleyLimits,
    simulate,
)
from jaxshape.mirror import LumpedMirror, MirrorParams, exact_pull_in, pull_in_map
from jaxshape.numerics import RESULTS

SETTINGS = settings(max_examples=15, deadline=None, derandomize=True,
                    suppress_health_check=[HealthCheck.too_slow])


@st.composite
def mirrors(draw):
    """Micromirrors spanning the dissertation's two designs and beyond (SI units)."""
    alpha = draw(st.floats(0.0, 0.7))
    beta = draw(st.floats(alpha + 0.1, 1.0)) if alpha < 0.9 else 1.0
    return MirrorParams(
        mirror_width=draw(st.floats(50e-6, 800e-6)),
        mirror_length=draw(st.floats(50e-6, 1500e-6)),
        beam_length=draw(st.floats(20e-6, 500e-6)),
        beam_width=draw(st.floats(1e-6, 40e-6)),
        beam_thickness=draw(st.floats(1e-6, 20e-6)),
        electrode_length=draw(st.floats(50e-6, 1500e-6)),
        alpha=alpha, beta=beta,
        gap=draw(st.floats(1e-6, 10e-6)),
        youngs_modulus=draw(st.floats(100e9, 200e9)),
        shear_modulus=draw(st.floats(50e9, 80e9)),
    )


_grad_vp = jax.jit(jax.grad(lambda p: exact_pull_in(p, throw=False).voltage))


@SETTINGS
@given(mirrors())
def test_pull_in_converges_with_finite_values_and_gradients(p):
    pi = exact_pull_in(p, throw=False)
    assert pi.result == RESULTS.successful, RESULTS[pi.result]
    th, u, v = float(pi.theta), float(pi.u), float(pi.voltage)
    assert np.isfinite([th, u, v]).all() and v > 0 and th > 0
    assert float(p.beta) * th < 1.0 - u  # the electrode edge has not touched
    g = _grad_vp(p)
    for name in ("alpha", "beta", "beam_length", "gap"):
        gi = float(getattr(g, name))
        x0 = float(getattr(p, name))
        h = 1e-6 * max(abs(x0), 1e-2 if name in ("alpha", "beta") else 1e-7)
        f = lambda x: float(exact_pull_in(eqx.tree_at(lambda q: getattr(q, name), p, x)).voltage)
        if x0 - h < 0 or (name == "beta" and x0 + h > 1):  # one-sided at a bound
            s = 1.0 if x0 - h < 0 else -1.0
            fd = (-3 * f(x0) + 4 * f(x0 + s * h) - f(x0 + 2 * s * h)) / (2 * s * h)
            tol = 1e-4
        else:
            fd = (f(x0 + h) - f(x0 - h)) / (2 * h)
            tol = 1e-5
        assert np.isfinite(gi)
        assert abs(gi - fd) <= tol * abs(fd) + 1e-9 * v / max(abs(x0), 1e-12), (name, gi, fd)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mirrors(), st.lists(st.floats(0.0, 0.6), min_size=3, max_size=3))
def test_map_does_not_depend_on_batch_composition(p, alphas):
    """vmap over N electrodes equals N single solves, whatever else is in the batch
    (N = 3 random electrodes: one compiled map shape for every example)."""
    betas = np.array([0.75, 1.0])
    th, u, v, res = pull_in_map(p, np.asarray(alphas), betas)
    for i, a in enumerate(alphas):
        for j, b in enumerate(betas):
            single = exact_pull_in(eqx.tree_at(lambda q: (q.alpha, q.beta), p, (a, b)),
                                   throw=False)
            assert int(res[i, j]) == int(single.result._value)
            np.testing.assert_allclose([th[i, j], u[i, j], v[i, j]],
                                       [single.theta, single.u, single.voltage],
                                       rtol=1e-9)


# --------------------------------------------------------------------------- frequencies
_omega = jax.jit(lambda p, v: LumpedMirror(p).natural_frequencies(v))
_domega_dv = jax.jit(jax.jacfwd(lambda p, v: LumpedMirror(p).natural_frequencies(v), 1))


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mirrors(), st.floats(0.05, 0.95))
def test_lumped_frequencies_finite_softening_and_gradient(p, frac):
    """At a random fraction of V_p: frequencies finite and positive, the torsional one
    below its zero-voltage value (electrostatic softening), d omega/dV vs central FD."""
    vp = float(exact_pull_in(p).voltage)
    v = frac * vp
    w = np.asarray(_omega(p, v))
    w0 = np.asarray(_omega(p, 0.0))
    assert np.isfinite(w).all() and (w > 0).all() and w[0] <= w[1]
    assert w.min() < w0.max()  # some mode has softened
    g = np.asarray(_domega_dv(p, v))
    h = 1e-6 * vp
    fd = (np.asarray(_omega(p, v + h)) - np.asarray(_omega(p, v - h))) / (2 * h)
    assert np.isfinite(g).all()
    np.testing.assert_allclose(g, fd, rtol=1e-5, atol=1e-7 * np.abs(w).max() / vp)


# --------------------------------------------------------------------------------- crane
@st.composite
def cranes(draw):
    """Four-bar cranes of any proportions: d, w, R, kbar, cable length, transfer distance."""
    d = draw(st.floats(1.0, 4.0))
    p = CraneParams.full_scale(
        trolley_spacing=d, spreader_spacing=draw(st.floats(0.3, 1.0)) * d,
        cg_offset=draw(st.floats(0.0, 3.0)), radius_of_gyration=draw(st.floats(0.3, 2.0)))
    return p, draw(st.floats(12.0, 40.0)), draw(st.floats(20.0, 60.0))


def _residual_amplitude(p, L, sol):
    """Residual sway amplitude sqrt(phi^2 + (phi'/Omega)^2) at the end [rad], with the
    simple-pendulum frequency Omega = sqrt(g/L) as the (only) scale of the rate."""
    return jnp.sqrt(sol.sway[-1] ** 2 + sol.sway_rate[-1] ** 2 * L / p.gravity)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(cranes())
def test_shaped_transfer_final_sway_finite_and_small(case):
    """An NDP-shaped transfer (Section 3.1) leaves a finite residual far below the
    transient sway, on the double pendulum, for any geometry within the drive limits."""
    p, L, S = case
    cmd = SingleStep("NDP").command(p, S, HoistPlan.constant(p, L), TrolleyLimits.of(p))
    sol = simulate(DoublePendulum(), p, cmd.trolley, L, (0.0, cmd.end_time + 2.0),
                   saveat=400, rtol=1e-9, atol=1e-9)
    sway = np.asarray(sol.sway)
    assert np.isfinite(sway).all() and np.isfinite(np.asarray(sol.sway_rate)).all()
    res = float(_residual_amplitude(p, L, sol))
    assert res < 0.1 * np.abs(sway).max(), (res, np.abs(sway).max())


def _final_energy(x, p, trolley):
    """Residual sway^2 as a function of x = (plant cable length [m], CG offset [m])."""
    L, R = x[0], x[1]
    p = eqx.tree_at(lambda q: q.cg_offset, p, R)
    sol = simulate(DoublePendulum(), p, trolley, L, (0.0, trolley.switch_times[-1] + 2.0),
                   rtol=1e-11, atol=1e-11, solver=diffrax.Tsit5(),
                   adjoint=diffrax.ForwardMode(), check_limits=False)
    return _residual_amplitude(p, L, sol) ** 2


# Forward mode over the two inputs only (not over every leaf of CraneParams): cheap to compile.
_energy_grad = jax.jit(jax.jacfwd(_final_energy))
_energy = jax.jit(_final_energy)


@settings(max_examples=4, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(cranes(), st.floats(-0.08, 0.08))
def test_final_sway_gradients_match_finite_differences(case, err):
    """d(residual sway^2)/d(cable length, CG offset) with a cable-length error `err`
    (relative) between design and plant: forward-mode AD vs central differences."""
    p, L, S = case
    cmd = SingleStep("NDP").command(p, S, HoistPlan.constant(p, L), TrolleyLimits.of(p))
    # CG offset kept >= 2 FD steps above 0: a negative offset is invalid input (the traced
    # check of crane.simulate raises), so the central difference must stay inside
    x0 = np.array([L * (1.0 + err), max(float(p.cg_offset), 1e-3)])
    g = np.asarray(_energy_grad(jnp.asarray(x0), p, cmd.trolley))
    assert np.isfinite(g).all()
    for i, name in enumerate(("cable_length", "cg_offset")):
        h = np.zeros(2)
        h[i] = 1e-5 * max(abs(x0[i]), 1.0)
        fd = (float(_energy(jnp.asarray(x0 + h), p, cmd.trolley))
              - float(_energy(jnp.asarray(x0 - h), p, cmd.trolley))) / (2 * h[i])
        assert abs(g[i] - fd) <= 1e-4 * abs(fd) + 1e-12, (name, g[i], fd)


_final_sway = jax.jit(lambda p, L, trolley: simulate(
    DoublePendulum(), p, trolley, L, (0.0, trolley.switch_times[-1] + 2.0), rtol=1e-9, atol=1e-9,
    solver=diffrax.Tsit5(),
    check_limits=False).sway[-1])
_final_sway_batch = jax.jit(jax.vmap(_final_sway.__wrapped__, in_axes=(None, 0, None)))


@settings(max_examples=4, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(cranes(), st.lists(st.floats(12.0, 40.0), min_size=3, max_size=3))
def test_crane_batch_does_not_depend_on_composition(case, lengths):
    """vmap of the final sway over 3 cable lengths equals 3 single simulations (diffrax
    steps all lanes together under vmap; each lane keeps its own accepted steps)."""
    p, L, S = case
    cmd = SingleStep("NDP").command(p, S, HoistPlan.constant(p, L), TrolleyLimits.of(p))
    batch = np.asarray(_final_sway_batch(p, jnp.asarray(lengths), cmd.trolley))
    single = np.array([float(_final_sway(p, x, cmd.trolley)) for x in lengths])
    np.testing.assert_allclose(batch, single, rtol=1e-9, atol=1e-12)


# ------------------------------------------------- invalid inputs (issue 17): mirror
from jaxshape.mirror import static_equilibrium  # noqa: E402
from jaxshape.mirror._params import _LENGTHS, _POSITIVE  # noqa: E402
from jaxshape.numerics import newton_solve  # noqa: E402

_SCALAR_FIELDS = _LENGTHS + _POSITIVE + ("alpha", "beta", "gravity")


@st.composite
def invalid_fields(draw):
    """(field, value) violating exactly one invariant of MirrorParams (Table 6.1 else)."""
    name = draw(st.sampled_from(_SCALAR_FIELDS))
    if name == "gravity":
        value = draw(st.sampled_from([np.nan, np.inf, -np.inf]))
    elif name == "alpha":
        value = draw(st.one_of(st.floats(-10.0, -1e-9), st.floats(0.84, 5.0),
                               st.sampled_from([np.nan, np.inf])))
    elif name == "beta":
        value = draw(st.one_of(st.floats(-1.0, 0.06), st.floats(1.0 + 1e-9, 5.0),
                               st.sampled_from([np.nan, -np.inf])))
    else:
        value = draw(st.one_of(st.floats(-1e3, 0.0), st.sampled_from([np.nan, np.inf])))
    return name, value


_pull_in_nothrow = jax.jit(lambda p: exact_pull_in(p, throw=False))
_pull_in_nothrow_vmap = jax.jit(jax.vmap(lambda p: exact_pull_in(p, throw=False)))
_pull_in_throw = jax.jit(lambda p: exact_pull_in(p).voltage)
_P0 = MirrorParams()


def _with(p, name, value):
    return eqx.tree_at(lambda q: getattr(q, name), p, jnp.asarray(value, float))


@settings(max_examples=10, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(invalid_fields())
def test_invalid_parameters_eager_jit_vmap(case):
    """Eager: ValueError naming the field. Jitted, throw=False: NaN and invalid_input;
    throw=True: an error naming the field. Vmapped: that lane only, the others bitwise
    equal to their unbatched result."""
    name, value = case
    field = "(alpha|beta)" if name in ("alpha", "beta") else name  # alpha < beta names alpha
    with pytest.raises(ValueError, match=rf"MirrorParams\.{field} = "):
        MirrorParams(**{name: value})
    bad = _with(_P0, name, value)
    out = _pull_in_nothrow(bad)
    assert int(out.result._value) == RESULTS.invalid_input._value
    assert np.isnan([float(out.voltage), float(out.theta), float(out.u)]).all()
    with pytest.raises(Exception, match=rf"MirrorParams\.{field} is invalid"):
        jax.block_until_ready(_pull_in_throw(bad))
    good = _with(_P0, "alpha", 0.2)
    batch = jax.tree_util.tree_map(lambda a, b: jnp.stack([a, b, a]), good, bad)
    vb = _pull_in_nothrow_vmap(batch)
    assert [int(r) for r in vb.result._value] == [0, RESULTS.invalid_input._value, 0]
    single = _pull_in_nothrow(good)
    assert float(vb.voltage[0]) == float(vb.voltage[2]) == float(single.voltage)
    assert np.isnan(float(vb.voltage[1]))


_eq_jit = {b: jax.jit(lambda p, v, b=b: static_equilibrium(p, v, branch=b, throw=False))
           for b in ("stable", "unstable")}


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mirrors(), st.floats(0.01, 0.99), st.sampled_from(["stable", "unstable"]))
def test_equilibria_on_both_branches_solve_6_8(p, frac, branch):
    """Random valid mirror and voltage below pull-in: successful, finite, on the
    requested side of the fold, and the (6.8) residual (evaluated independently of the
    solver, from the capacitance gradient) vanishes."""
    from jaxshape.mirror.electrostatics import capacitance_gradient

    pi = exact_pull_in(p)
    v = frac * float(pi.voltage)
    eq = _eq_jit[branch](p, v)
    assert int(eq.result._value) == 0, RESULTS[eq.result]
    th, u = float(eq.theta), float(eq.u)
    r = float(p.beta) * th / (1 - u)
    r_p = float(p.beta) * float(pi.theta) / (1 - float(pi.u))
    assert (r < r_p) if branch == "stable" else (r_p < r < 1.0)
    nu = (v / float(p.voltage_scale)) ** 2
    c_t, c_u = capacitance_gradient(th, u, float(p.alpha), float(p.beta))
    res = [nu * float(c_t) - th, nu * float(c_u) / float(p.kappa) + float(p.gravity_load) - u]
    assert np.abs(res).max() < 1e-8 * max(1.0, abs(th)), res


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.sampled_from(["rtol", "atol", "max_steps"]),
       st.sampled_from([-1.0, np.nan, np.inf, 0, -3, 10**7, 2.5]))
def test_newton_solve_rejects_invalid_options(name, value):
    if name != "max_steps" and value in (0, 10**7, 2.5):
        value = -1.0
    with pytest.raises(ValueError, match=name):
        newton_solve(lambda x, a: x * x - a, jnp.ones(1), 2.0, **{name: value})


_newton_jit = jax.jit(lambda a: newton_solve(lambda x, b: x * x - b, jnp.ones(1), a))


@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.floats(1e-3, 1e3))
def test_newton_solve_random_valid_roots(a):
    """sqrt(a) from 1 under jit: successful and equal to the closed form."""
    x, res = _newton_jit(a)
    assert int(res._value) == 0
    np.testing.assert_allclose(float(x[0]), np.sqrt(a), rtol=1e-12)


# ======================================================== issue 17: more of the public API
# Random valid inputs give finite results and a successful code; random invalid inputs
# (eager, jitted, vmapped) give an error naming the argument or a failure code (NaN) for
# that lane only. Each test shares one compiled function across its examples.
from jaxshape import numerics  # noqa: E402
from jaxshape.crane import CATALOGUE, PiecewiseConstantAcceleration, residual_vibration  # noqa: E402

_SHAPERS = sorted(CATALOGUE)


def _vibration_np(amps, times, w, z):
    """Residual vibration of an impulse sequence on omega, zeta: the closed form
    exp(-z w t_N) |sum A_i exp(z w t_i) exp(i w_d t_i)| (numpy, independent of the library)."""
    a, t = np.asarray(amps), np.asarray(times)
    wd, e = w * np.sqrt(1 - z * z), np.exp(z * w * t)
    return np.exp(-z * w * t[-1]) * np.hypot(np.sum(a * e * np.cos(wd * t)),
                                             np.sum(a * e * np.sin(wd * t)))


@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.sampled_from(_SHAPERS), st.floats(0.1, 10.0), st.floats(0.0, 0.3),
       st.floats(0.3, 3.0))
def test_impulse_shapers_random_valid(name, w, z, ratio):
    """Amplitudes sum to 1, times start at 0 and increase, and `residual_vibration` off
    the design frequency equals the closed form on the impulses."""
    shaper = CATALOGUE[name]
    amps, times = (np.asarray(x) for x in shaper.impulses(w, z))
    assert np.isfinite(amps).all() and np.isfinite(times).all()
    assert abs(amps.sum() - 1.0) < 1e-12 and times[0] == 0.0 and np.all(np.diff(times) > 0)
    got = float(residual_vibration(shaper, w, ratio * w, z))
    assert abs(got - _vibration_np(amps, times, ratio * w, z)) < 1e-12


@settings(max_examples=12, deadline=None, derandomize=True)
@given(st.sampled_from(_SHAPERS),
       st.one_of(st.tuples(st.sampled_from(["omega"]),
                           st.sampled_from([0.0, -1.0, np.nan, np.inf, -np.inf])),
                 st.tuples(st.sampled_from(["zeta"]),
                           st.sampled_from([-0.1, 1.0, 1.5, np.nan, np.inf]))))
def test_impulse_shapers_random_invalid(name, bad):
    field, value = bad
    kw = {"omega": 1.0, "zeta": 0.0} | {field: value}
    with pytest.raises(ValueError, match=field):
        CATALOGUE[name].impulses(kw["omega"], kw["zeta"])


_CRANE_FIELDS = ("trolley_spacing", "spreader_spacing", "cg_offset", "radius_of_gyration",
                 "payload_mass", "gravity", "damping")


@settings(max_examples=12, deadline=None, derandomize=True)
@given(st.sampled_from(_CRANE_FIELDS), st.sampled_from([np.nan, np.inf, -1.0, -1e3]))
def test_crane_params_random_invalid_field_named(name, value):
    if name == "cg_offset" and value == -1.0:
        value = np.nan  # a negative CG offset below the trolley line may be valid geometry
    with pytest.raises(ValueError, match=name):
        CraneParams.full_scale(**{name: value})


@settings(max_examples=6, deadline=None, derandomize=True)
@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=5),
       st.lists(st.floats(0.1, 5.0), min_size=5, max_size=5), st.floats(0.0, 3.0))
def test_piecewise_profile_position_is_the_closed_form(levels, gaps, t_query):
    """x(t) of a piecewise-constant acceleration profile vs summing the exact segments."""
    n = len(levels)
    times = np.concatenate([[0.0], np.cumsum(gaps[: n - 1])])
    prof = PiecewiseConstantAcceleration(times, levels)
    t = float(times[-1] + t_query)
    x = v = 0.0
    edges = np.append(times, t)
    for a, t0, t1 in zip(levels, edges[:-1], edges[1:]):
        dt = t1 - t0
        x, v = x + v * dt + 0.5 * a * dt * dt, v + a * dt
    np.testing.assert_allclose(float(prof.position(t)), x, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(float(prof.velocity(t)), v, rtol=1e-12, atol=1e-12)


@settings(max_examples=6, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mirrors(), st.floats(1.01, 5.0))
def test_static_equilibrium_beyond_pull_in_is_a_coded_nan(p, over):
    """A voltage above V_p (random factor), jitted with throw=False: NaN theta and u and a
    failure code, never a value marked successful (the vmapped lanes: test_mirror_traced)."""
    vp = float(exact_pull_in(p).voltage)
    out = _eq_jit["stable"](p, over * vp)
    assert int(out.result._value) != 0
    assert np.isnan(float(out.theta)) and np.isnan(float(out.u))


# ---------------------------------------------------------------- numerics
def _retarded(t, y, yd, dyd, a):  # y' = -a y(t - tau), history 1
    return -a * yd


_dde = jax.jit(lambda a, tau: numerics.solve_delay(_retarded, 0.0, None, jnp.ones(1), tau, a,
                                                   n_intervals=2, steps_per_delay=4,
                                                   throw=False))
_dde_batch = jax.jit(jax.vmap(_dde.__wrapped__, in_axes=(None, 0)))


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.floats(0.1, 2.0), st.floats(0.2, 2.0))
def test_solve_delay_random_valid_is_the_method_of_steps(a, tau):
    """y(2 tau) = 1 - 2 a tau + a^2 tau^2 / 2 (the exact quadratic of the method of steps;
    RK4 with exact Hermite history is exact on it up to rounding)."""
    sol = _dde(a, tau)
    assert int(sol.result._value) == 0
    exact = 1 - 2 * a * tau + 0.5 * (a * tau) ** 2
    assert abs(float(sol.ys[-1, 0]) - exact) < 1e-12 * max(1.0, abs(exact))


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.lists(st.one_of(st.floats(0.2, 2.0),
                          st.sampled_from([0.0, -1.0, np.nan, np.inf, -np.inf])),
                min_size=4, max_size=4), st.floats(0.1, 2.0))
def test_solve_delay_random_invalid_delays_vmapped(delays, a):
    """Exactly the lanes with an invalid delay are NaN with invalid_input; the others
    equal the batch in which the bad delays are replaced by valid ones."""
    d = np.asarray(delays)
    bad = ~(np.isfinite(d) & (d > 0))
    out = _dde_batch(a, jnp.asarray(d))
    codes = np.asarray(out.result._value)
    assert np.array_equal(codes != 0, bad)
    assert np.all(codes[bad] == RESULTS.invalid_input._value)
    assert np.isnan(np.asarray(out.ys)[bad]).all()
    ref = _dde_batch(a, jnp.asarray(np.where(bad, 1.0, d)))
    assert np.array_equal(np.asarray(out.ys)[~bad], np.asarray(ref.ys)[~bad])
    if bad.any():  # eager: the error names the delay
        with pytest.raises(ValueError, match="delay must be finite and > 0"):
            numerics.solve_delay(_retarded, 0.0, 1.0, jnp.ones(1), float(d[bad][0]), a)


def _sweep_fn(x, c):
    return jnp.sin(c * x[0]) + x[1] ** 2


@settings(max_examples=5, deadline=None, derandomize=True)
@given(st.integers(1, 20), st.integers(1, 25))
def test_sweep_random_chunks_equal_plain(n, chunk):
    b = (jnp.linspace(0.0, 1.0, n), jnp.linspace(-1.0, 2.0, n))
    plain = np.asarray(numerics.sweep(_sweep_fn, b, 1.7))
    chunked = np.asarray(numerics.sweep(_sweep_fn, b, 1.7, chunk=chunk))
    np.testing.assert_allclose(chunked, plain, rtol=0, atol=1e-15)


@settings(max_examples=8, deadline=None, derandomize=True)
@given(st.sampled_from([0, -1, -100, 2.5, True, "4", 1e9 + 0.5]))
def test_sweep_random_invalid_chunk(chunk):
    with pytest.raises(ValueError, match="chunk"):
        numerics.sweep(_sweep_fn, (jnp.zeros(3), jnp.zeros(3)), 1.0, chunk=chunk)


_rank2 = jax.jit(numerics.rank2_eigvalsh)


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.lists(st.floats(-5.0, 5.0), min_size=6, max_size=6, unique=True),
       st.lists(st.floats(-2.0, 2.0), min_size=12, max_size=12),
       st.lists(st.floats(-2.0, 2.0), min_size=3, max_size=3))
def test_rank2_eigvalsh_random_vs_dense(d, c, s):
    """diag(d) - c S c^T for random d, c and symmetric S: numpy's dense eigvalsh."""
    d = np.sort(np.asarray(d))
    c = np.asarray(c).reshape(6, 2)
    S = np.array([[s[0], s[1]], [s[1], s[2]]])
    w, ok = _rank2(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S))
    ref = np.linalg.eigvalsh(np.diag(d) - c @ S @ c.T)
    scale = np.abs(d).max() + np.abs(c).max() ** 2 * np.abs(S).max() * 2
    if bool(ok):  # a lane that is not converged is reported (callers fall back to dense)
        np.testing.assert_allclose(np.asarray(w), ref, rtol=0, atol=1e-10 * scale)


@pytest.mark.slow
@settings(max_examples=30, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.one_of(st.floats(1.0, 60.0),
                          st.sampled_from([0.5, -20.0, np.nan, np.inf])),
                min_size=3, max_size=3))
def test_frequency_coefficients_random_lanes_slow(lengths):
    """Crane frequencies (2.15) over a vmapped batch of random cable lengths: valid lanes
    finite and successful, invalid ones (below |d - w| / 2, NaN, inf) NaN with
    invalid_input (slow: the measured frequency compiles a simulation, ~1 min)."""
    from jaxshape.crane import frequency_coefficients

    L = np.asarray(lengths)
    p = CraneParams.full_scale()
    bad = ~(np.isfinite(L) & (L > float(p.min_cable_length)))
    out = _freq_batch(p, jnp.asarray(L))
    codes = np.asarray(out.result._value)
    assert np.array_equal(codes != 0, bad)
    assert np.isnan(np.asarray(out.omega_o)[bad]).all()
    assert np.isfinite(np.asarray(out.omega_o)[~bad]).all()
    for x in L[bad]:
        with pytest.raises(ValueError, match="cable_length"):
            frequency_coefficients(p, float(x))


def _freq_batch(p, L):
    from jaxshape.crane import frequency_coefficients

    global _FREQ
    if "_FREQ" not in globals():
        _FREQ = jax.jit(jax.vmap(lambda p_, l_: frequency_coefficients(p_, l_, throw=False),
                                 in_axes=(None, 0)))
    return _FREQ(p, L)
