"""Invariants that hold when traced (issue 17): parameter and voltage checks of the mirror
solvers under jax.jit / jax.vmap, the throw=False failure codes, lane isolation under vmap,
and the immutable parameters of issue 15."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape.mirror import (
    LumpedMirror,
    MirrorParams,
    exact_pull_in,
    galerkin_model,
    natural_frequencies,
    pull_in_map,
    rom_pull_in,
    rom_static_equilibrium,
    shape_voltage,
    static_equilibrium,
    target_voltage,
)
from jaxshape.numerics import RESULTS

P = MirrorParams()
BAD = RESULTS.invalid_input._value
OK = RESULTS.successful._value

# compiled once per module and reused
_pull_in_alpha = jax.jit(lambda a: exact_pull_in(MirrorParams(alpha=a), throw=False))
_pull_in_alpha_vmap = jax.jit(jax.vmap(lambda a: exact_pull_in(MirrorParams(alpha=a),
                                                                throw=False)))


def test_traced_negative_alpha_is_nan_with_failure_code():
    out = _pull_in_alpha(-0.5)  # was ~17.9 V with code 0
    assert int(out.result._value) == BAD
    assert np.isnan(float(out.voltage)) and np.isnan(float(out.theta))


def test_traced_negative_gap_raises_naming_the_field():
    f = jax.jit(lambda g: exact_pull_in(MirrorParams(gap=g)).voltage)  # was NaN
    with pytest.raises(Exception, match=r"MirrorParams\.gap is invalid"):
        jax.block_until_ready(f(-1e-6))


def test_vmap_bad_lane_is_marked_and_others_keep_their_exact_values():
    alphas = jnp.array([0.1, -0.5, 0.3, jnp.nan])
    out = _pull_in_alpha_vmap(alphas)
    res = np.asarray(out.result._value)
    assert list(res) == [OK, BAD, OK, BAD]
    v = np.asarray(out.voltage)
    assert np.isnan(v[[1, 3]]).all()
    for i in (0, 2):
        single = _pull_in_alpha(alphas[i])
        # bitwise, against the unbatched call
        assert v[i] == float(single.voltage), (v[i], float(single.voltage))
        assert float(out.theta[i]) == float(single.theta)
    # and against a batch without the bad lanes
    clean = _pull_in_alpha_vmap(jnp.array([0.1, 0.2, 0.3, 0.2]))
    assert v[0] == float(clean.voltage[0]) and v[2] == float(clean.voltage[2])


def test_rom_pull_in_traced_parameters():
    f = jax.jit(lambda a: rom_pull_in(galerkin_model(MirrorParams(alpha=a)), throw=False))
    out = f(-0.5)
    assert int(out.result._value) == BAD and np.isnan(float(out.voltage))
    good = f(0.06)
    assert int(good.result._value) == OK
    assert abs(float(good.voltage) - float(rom_pull_in(galerkin_model(P)).voltage)) <= 1e-12 * 18
    with pytest.raises(Exception, match=r"MirrorParams\.beta is invalid"):
        jax.block_until_ready(jax.jit(
            lambda b: rom_pull_in(galerkin_model(MirrorParams(beta=b))).voltage)(
            1.5))


def _residual(eq):
    """(6.8) residual at an Equilibrium, independently of the solver: nu from V."""
    from jaxshape.mirror.electrostatics import capacitance_gradient

    nu = (float(eq.voltage) / float(P.voltage_scale)) ** 2
    c_t, c_u = capacitance_gradient(eq.theta, eq.u, P.alpha, P.beta)
    return np.array([nu * c_t - eq.theta, nu * c_u / P.kappa + P.gravity_load - eq.u])


@pytest.mark.parametrize("v", [0.05, 0.3, 0.59, 3.0])
def test_unstable_branch_at_low_voltage(v):
    """Below ~0.6 V the unstable equilibrium lies within 1e-3 of the electrode edge; it
    was the stable one, or NaN marked successful."""
    eq = static_equilibrium(P, v, branch="unstable", throw=False)
    st = static_equilibrium(P, v, throw=False)
    assert int(eq.result._value) == OK
    r = float(P.beta) * float(eq.theta) / (1.0 - float(eq.u))
    r_st = float(P.beta) * float(st.theta) / (1.0 - float(st.u))
    pi = exact_pull_in(P)
    r_p = float(P.beta) * float(pi.theta) / (1.0 - float(pi.u))
    assert r_st < r_p < r < 1.0
    assert np.abs(_residual(eq)).max() < 1e-9


def test_unstable_branch_at_zero_voltage_is_a_failure():
    eq = static_equilibrium(P, 0.0, branch="unstable", throw=False)
    assert int(eq.result._value) == RESULTS.branch_not_found._value
    assert np.isnan(float(eq.theta))
    with pytest.raises(RuntimeError, match="requested branch"):
        static_equilibrium(P, 0.0, branch="unstable")


def test_rom_unstable_branch_at_low_voltage():
    eq = rom_static_equilibrium(galerkin_model(P), jnp.array([0.3, 0.0]), branch="unstable",
                                throw=False)
    res = np.asarray(eq.result._value)
    assert res[0] == OK and res[1] == RESULTS.branch_not_found._value
    st = rom_static_equilibrium(galerkin_model(P), 0.3)
    assert float(eq.theta[0]) > 10 * float(st.theta)
    assert float(P.beta) * float(eq.theta[0]) < 1.0 - float(eq.u[0])


def test_static_equilibrium_traced_voltage():
    f = jax.jit(lambda v: static_equilibrium(P, v, throw=False))
    out = f(jnp.nan)
    assert int(out.result._value) == BAD and np.isnan(float(out.theta))
    with pytest.raises(Exception, match="voltage is invalid"):
        jax.block_until_ready(jax.jit(lambda v: static_equilibrium(P, v).theta)(-1.0))


def test_target_voltage_under_jit_beyond_pull_in_angle_raises():
    f = jax.jit(lambda th: target_voltage(LumpedMirror(P), th).voltage)
    with pytest.raises(Exception, match="theta_d is outside the feasible range"):
        jax.block_until_ready(f(0.99))  # was 5.83 V
    np.testing.assert_allclose(float(f(0.2)), float(target_voltage(LumpedMirror(P), 0.2).voltage),
                               rtol=1e-13)


def test_pull_in_map_options():
    with pytest.raises(ValueError, match="kappa = inf is invalid"):
        pull_in_map(P, [0.1], [0.9], kappa=np.inf)  # was inf V marked successful
    with pytest.raises(ValueError, match="kappa"):
        pull_in_map(P, [0.1], [0.9], kappa=-1.0)
    with pytest.raises(ValueError, match="electrostatics='bogus': valid values"):
        pull_in_map(P, [0.1], [0.9], electrostatics="bogus")  # was KeyError
    with pytest.raises(ValueError, match="chunk = 0 is invalid"):
        pull_in_map(P, [0.1], [0.9], chunk=0)
    with pytest.raises(ValueError, match="budget"):
        pull_in_map(P, np.zeros(2000), np.zeros(1000))
    th, u, v, res = jax.jit(lambda k: pull_in_map(P, [0.1], [0.9], kappa=k))(jnp.inf)
    assert int(res[0, 0]) == BAD and np.isnan(float(v[0, 0]))


def test_shape_voltage_options():
    with pytest.raises(ValueError, match="max_iter = 0 is invalid"):
        shape_voltage(LumpedMirror(P), 0.2, max_iter=0)  # was IndexError
    with pytest.raises(ValueError, match="tol"):
        shape_voltage(LumpedMirror(P), 0.2, tol=np.nan)


def test_natural_frequencies_traced_voltage_raises():
    f = jax.jit(lambda v: natural_frequencies(galerkin_model(P), v).omega)
    with pytest.raises(Exception, match="voltage is invalid"):
        jax.block_until_ready(f(jnp.array([-1.0])))


def test_x64_off_raises():
    from jaxshape.mirror import LumpedMirror
    from jaxshape.numerics import newton_solve

    lm = LumpedMirror(P)
    jax.config.update("jax_enable_x64", False)
    try:
        with pytest.raises(RuntimeError, match="requires float64"):
            newton_solve(lambda x, a: x - 1.0, jnp.zeros(1))
        with pytest.raises(RuntimeError, match="requires float64"):
            lm.frequencies_at(jnp.zeros(2), 1.0)
    finally:
        jax.config.update("jax_enable_x64", True)


# ------------------------------------------------------------------ parameters (issue 15)
def test_params_are_device_arrays_and_immutable():
    a = np.array(0.06)
    p = MirrorParams(alpha=a)
    assert all(isinstance(x, jax.Array) and x.dtype == jnp.float64
               for x in jax.tree_util.tree_leaves(p))
    v0 = float(exact_pull_in(p).voltage)
    a[...] = 0.5  # changed in place after the first call: must not change p
    assert float(p.alpha) == 0.06
    assert float(exact_pull_in(p).voltage) == v0
    q = MirrorParams(alpha=a)
    assert float(exact_pull_in(q).voltage) != v0  # a fresh object sees the new value
    with pytest.raises(Exception):
        p.alpha = 0.1


def test_params_eager_validation_messages():
    with pytest.raises(ValueError, match=r"MirrorParams.gap = -1.0 is invalid: must be a "
                                         r"finite length > 0 m"):
        MirrorParams(gap=-1.0)
    with pytest.raises(ValueError, match=r"MirrorParams.beta = nan is invalid"):
        MirrorParams(beta=np.nan)
    with pytest.raises(TypeError, match=r"MirrorParams.gap = 'x': expected a real number"):
        MirrorParams(gap="x")
    with pytest.raises(TypeError, match="MirrorParams.alpha"):
        MirrorParams(alpha=True)


def test_params_pytree_under_grad_and_tree_at():
    g = jax.grad(lambda p: exact_pull_in(p).voltage)(P)
    assert isinstance(g, MirrorParams) and np.isfinite(float(g.gap))
    # tree_at bypasses the constructor: the solvers' traced check still catches it
    bad = eqx.tree_at(lambda p: p.gap, P, -1.0)
    out = exact_pull_in(bad, throw=False)
    assert int(out.result._value) == BAD and np.isnan(float(out.voltage))


def test_batched_fields_and_array_voltage_give_clear_errors():
    with pytest.raises(ValueError, match=r"MirrorParams.alpha has shape \(2,\).*jax.vmap"):
        exact_pull_in(MirrorParams(alpha=np.array([0.1, 0.2])))
    with pytest.raises(ValueError, match="voltage: expected a scalar"):
        static_equilibrium(P, [1.0, 2.0])  # was an internal scan carry-type error
    with pytest.raises(TypeError, match="MirrorParams.gap = None"):
        MirrorParams(gap=None)


def test_branches_vmap_bad_lane_is_marked_and_others_keep_their_exact_values():
    """equilibrium_branches(throw=False) under vmap: an invalid lane (alpha < 0, NaN) is NaN
    with RESULTS.invalid_input and no stable point; the others are bitwise the unbatched
    call (it had no throw and no result: an invalid traced lane could only raise)."""
    from jaxshape.mirror import equilibrium_branches

    def one(a):
        return equilibrium_branches(MirrorParams(alpha=a), 50, throw=False)

    alphas = jnp.array([0.1, -0.5, 0.3, jnp.nan])
    out = jax.jit(jax.vmap(one))(alphas)
    assert list(np.asarray(out.result._value)) == [OK, BAD, OK, BAD]
    for i in (1, 3):
        assert np.isnan(np.asarray(out.voltage[i])).all()
        assert np.isnan(np.asarray(out.theta[i])).all() and not np.any(out.stable[i])
    clean = jax.jit(jax.vmap(one))(jnp.array([0.1, 0.2, 0.3, 0.2]))
    for i in (0, 2):
        single = equilibrium_branches(MirrorParams(alpha=float(alphas[i])), 50)
        assert single.result == RESULTS.successful
        for f in ("voltage", "theta", "u", "stable"):
            # bitwise against a batch without the bad lanes; to rounding (the batched
            # program fuses differently) against the unbatched call
            np.testing.assert_array_equal(np.asarray(getattr(out, f)[i]),
                                          np.asarray(getattr(clean, f)[i]))
            np.testing.assert_allclose(np.asarray(getattr(out, f)[i], float),
                                       np.asarray(getattr(single, f), float), rtol=1e-14)
    with pytest.raises(Exception, match=r"MirrorParams\.alpha is invalid"):
        jax.block_until_ready(jax.jit(lambda a: equilibrium_branches(
            MirrorParams(alpha=a), 50).voltage)(-0.5))
    with pytest.raises(TypeError, match="throw"):
        equilibrium_branches(P, 50, throw="no")


def test_static_equilibrium_vmap_bad_lane():
    """static_equilibrium(throw=False) under vmap over the voltage: a lane beyond pull-in
    or negative is NaN with its failure code; the others equal the unbatched call."""
    vs = jnp.array([5.0, 40.0, -1.0, 10.0])
    out = jax.jit(jax.vmap(lambda v: static_equilibrium(P, v, throw=False)))(vs)
    res = np.asarray(out.result._value)
    assert res[0] == OK and res[3] == OK
    assert res[1] == RESULTS.beyond_pull_in._value and res[2] == BAD
    th = np.asarray(out.theta)
    assert np.isnan(th[1]) and np.isnan(th[2])
    for i in (0, 3):
        assert abs(th[i] - float(static_equilibrium(P, float(vs[i])).theta)) <= 1e-14 * abs(th[i])


# ---------------------------------------------------------------- issue 18: callbacks
# With concrete inputs the solvers compile their cores without the check ops (each
# equinox.error_if is a host callback, and JAX never writes an executable with a host
# callback to the persistent compilation cache) and raise on the host from the result
# code instead. The spy lowers the core the public call would run (no compilation) and
# stops there.
class _Stop(Exception):
    pass


def _lowered_text(monkeypatch, module, name, call):
    orig = getattr(module, name)
    seen = []

    def spy(*args, **kwargs):
        seen.append(orig.lower(*args, **kwargs).as_text())
        raise _Stop

    monkeypatch.setattr(module, name, spy)
    with pytest.raises(_Stop):
        call()
    return seen[0]


def _cases():
    from jaxshape import mirror
    from jaxshape.mirror import _frequencies, _rom, _rom_solves, _statics

    m = lambda: galerkin_model(P, 1, 1)  # noqa: E731
    lm = LumpedMirror(P)
    return {
        "exact_pull_in": (_statics, "_pull_in_core", lambda: exact_pull_in(P)),
        "static_equilibrium": (_statics, "_equilibrium_core",
                               lambda: static_equilibrium(P, 5.0)),
        "equilibrium_branches": (_statics, "_branches_core",
                                 lambda: mirror.equilibrium_branches(P, 8)),
        "pull_in_map": (_statics, "_map_core", lambda: pull_in_map(P, [0.1], [0.8])),
        "galerkin_model": (_rom, "_model_jit",
                           lambda: galerkin_model(P, 1, 1, quality_factor=50.0)),
        "rom_pull_in": (_rom_solves, "_rom_pull_in_core", lambda: rom_pull_in(m())),
        "rom_static_equilibrium": (_rom_solves, "_equilibria_core",
                                   lambda: rom_static_equilibrium(m(), 5.0)),
        "modal_analysis": (_rom_solves, "_modes_from_params",
                           lambda: mirror.modal_analysis(m(), 5.0)),
        "natural_frequencies": (_rom_solves, "_frequencies_from_params",
                                lambda: natural_frequencies(m(), 5.0)),
        "frequency_sweep": (_frequencies, "_frequencies_jit",
                            lambda: mirror.frequency_sweep(lm, [1.0, 5.0])),
        "frequency_grid": (_frequencies, "_grid_jit",
                           lambda: mirror.frequency_grid(lm, [0.1], [0.8], [0.5])),
        "internal_resonance_voltage": (_frequencies, "_resonance_core",
                                       lambda: mirror.internal_resonance_voltage(lm)),
    }


@pytest.mark.parametrize("name", sorted(_cases()))
def test_concrete_call_compiles_without_host_callbacks(monkeypatch, name):
    module, core, call = _cases()[name]
    assert "callback" not in _lowered_text(monkeypatch, module, core, call)


def test_traced_call_keeps_its_check(monkeypatch):
    """The contrast (so that the test above can fail): under jit with throw=True the core
    keeps its error_if (test_traced_negative_gap_raises_naming_the_field: it raises)."""
    from jaxshape.mirror import _statics

    text = _lowered_text(monkeypatch, _statics, "_pull_in_core",
                         lambda: jax.jit(lambda a: exact_pull_in(MirrorParams(alpha=a))
                                         .voltage)(0.1))
    assert "callback" in text


def test_concrete_invalid_input_raises_on_the_host_with_the_traced_message():
    """Fields set around the constructor (tree_at) are caught from the result code of the
    callback-free core, with the message the traced check gives."""
    bad = eqx.tree_at(lambda p: p.gap, P, -1.0)
    with pytest.raises(ValueError, match=r"exact_pull_in: MirrorParams\.gap is invalid: "
                                         r"must be a finite length > 0 m"):
        exact_pull_in(bad)
    with pytest.raises(ValueError, match=r"MirrorParams\.alpha is invalid"):
        static_equilibrium(eqx.tree_at(lambda p: p.alpha, P, 0.95), 5.0)


@pytest.mark.slow  # the resonance solve compiled (~40 s under load)
def test_concrete_invalid_model_params_raise_in_internal_resonance_voltage():
    from jaxshape.mirror import internal_resonance_voltage

    bad = eqx.tree_at(lambda p: p.gap, P, -1.0)
    with pytest.raises(ValueError, match=r"internal_resonance_voltage: MirrorParams\.gap"):
        internal_resonance_voltage(LumpedMirror(bad))


# ------------------------------------------------------------ issue 17: reliability
def test_grad_of_static_equilibrium_throw_false_matches_finite_differences():
    f = lambda v: static_equilibrium(P, v, throw=False).theta  # noqa: E731
    g = float(jax.grad(f)(10.0))
    h = 1e-4
    fd = (float(f(10.0 + h)) - float(f(10.0 - h))) / (2 * h)
    assert np.isfinite(g) and abs(g - fd) <= 1e-6 * abs(fd)


def test_grad_at_an_invalid_traced_input_is_nan_not_zero():
    """throw=False: the invalid lane is solved on stand-in values and masked; its
    derivative is NaN (a plain where would give a silently wrong 0)."""
    f = lambda a: exact_pull_in(eqx.tree_at(lambda p: p.alpha, P, a),  # noqa: E731
                                throw=False).voltage
    g = jax.jit(jax.grad(f))
    assert np.isnan(float(g(-0.5)))
    # the valid lanes keep theirs (central differences)
    h = 1e-6
    fd = (float(f(0.06 + h)) - float(f(0.06 - h))) / (2 * h)
    assert float(g(0.06)) == pytest.approx(fd, rel=1e-6)


@pytest.mark.slow  # two more gradient programs compiled (~1 min under load)
def test_grad_at_an_invalid_traced_voltage_and_lane_is_nan():
    g = jax.grad(lambda v: static_equilibrium(P, v, throw=False).theta)
    assert np.isnan(float(g(-1.0))) and np.isfinite(float(g(5.0)))
    # per lane under vmap: the valid lane's derivative is unchanged
    f = lambda a: exact_pull_in(eqx.tree_at(lambda p: p.alpha, P, a),  # noqa: E731
                                throw=False).voltage
    gv = jax.vmap(jax.grad(f))(jnp.array([0.06, -0.5]))
    assert np.isnan(float(gv[1])) and float(gv[0]) == pytest.approx(float(jax.grad(f)(0.06)),
                                                                     rel=1e-13)


def test_pull_in_map_nonfinite_kappa_and_non_electrodes_are_nan_with_a_code():
    """Never an infinite voltage marked successful (issue 17)."""
    fmap = jax.jit(lambda k, a: pull_in_map(P, a, jnp.array([0.8]), kappa=k))
    al = jnp.array([0.1, 0.9, jnp.nan])
    for k in (jnp.inf, jnp.nan, -1.0):
        th, u, v, res = fmap(k, al)
        assert np.all(np.asarray(res) == BAD) and np.isnan(np.asarray(v)).all()
    th, u, v, res = fmap(jnp.asarray(float(P.kappa)), al)
    res, v = np.asarray(res), np.asarray(v)
    assert res[0, 0] == OK and np.isfinite(v[0, 0])
    assert list(res[1:, 0]) == [BAD, BAD] and np.isnan(v[1:, 0]).all()  # alpha > beta, NaN
    for k in (np.inf, np.nan):
        with pytest.raises(ValueError, match="kappa = .* is invalid"):
            pull_in_map(P, [0.1], [0.8], kappa=k)


def test_batched_params_are_for_vmap():
    """Decision (issue 17): MirrorParams accepts array fields, because that is how a batch
    of mirrors is passed to jax.vmap (one pytree with batched leaves); every solver
    refuses them unbatched with an error naming the field and pointing to jax.vmap."""
    batch = MirrorParams(gap=[2.5e-6, 3e-6])
    with pytest.raises(ValueError, match=r"exact_pull_in: MirrorParams\.gap has shape \(2,\)"):
        exact_pull_in(batch)
    full = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2,)), batch)
    v = jax.vmap(lambda q: exact_pull_in(q).voltage)(full)
    for i, g in enumerate((2.5e-6, 3e-6)):
        assert float(v[i]) == pytest.approx(float(exact_pull_in(MirrorParams(gap=g)).voltage),
                                            rel=1e-13)
