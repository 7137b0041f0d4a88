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


@settings(max_examples=8, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(mirrors(), st.lists(st.floats(0.0, 0.6), min_size=1, max_size=4))
def test_map_does_not_depend_on_batch_composition(p, alphas):
    """vmap over N electrodes equals N single solves, whatever else is in the batch."""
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
    x0 = np.array([L * (1.0 + err), float(p.cg_offset)])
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
