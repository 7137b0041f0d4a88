"""Taylor coefficients, pseudo-arclength continuation and shooting/Floquet (issue 4)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.optimize import brentq

from jaxshape.numerics import RESULTS
from jaxshape.numerics import PseudoArclength, continuation, switch_branch
from jaxshape.numerics._periodic import floquet_multipliers, periodic_orbit
from jaxshape.numerics._taylor import (
    monomial_coefficients,
    monomial_coefficients_jet,
    taylor_eval,
    taylor_tensors,
)


# ------------------------------------------------------------------ Taylor
def _g(x):
    return jnp.stack([jnp.exp(x[0]) * jnp.sin(x[1]), jnp.log1p(x[0] + 2 * x[1] ** 2)])


def test_taylor_monomials_closed_form():
    c = monomial_coefficients(_g, jnp.zeros(2), 3)
    cj = monomial_coefficients_jet(_g, jnp.zeros(2), 3)
    # exp(x) sin(y) = y + x y + x^2 y / 2 - y^3 / 6 + ...
    expect0 = {(0, 1): 1.0, (1, 1): 1.0, (2, 1): 0.5, (0, 3): -1.0 / 6, (1, 0): 0.0,
               (2, 0): 0.0, (3, 0): 0.0, (1, 2): 0.0, (0, 2): 0.0}
    # log1p(x + 2y^2) = x + 2y^2 - x^2/2 - 2 x y^2 + x^3/3 + ...
    expect1 = {(1, 0): 1.0, (0, 2): 2.0, (2, 0): -0.5, (1, 2): -2.0, (3, 0): 1.0 / 3,
               (0, 1): 0.0, (1, 1): 0.0, (2, 1): 0.0, (0, 3): 0.0}
    for e, v in expect0.items():
        assert abs(float(c[e][0]) - v) < 1e-13 and abs(float(cj[e][0]) - v) < 1e-12, e
    for e, v in expect1.items():
        assert abs(float(c[e][1]) - v) < 1e-13 and abs(float(cj[e][1]) - v) < 1e-12, e


def test_taylor_remainder_is_fourth_order():
    x0 = jnp.array([0.3, -0.2])
    t = taylor_tensors(_g, x0, 3)
    d = jnp.array([0.6, 0.8])
    errs = [float(jnp.max(jnp.abs(taylor_eval(t, h * d) - _g(x0 + h * d))))
            for h in (0.02, 0.01)]
    assert 14.0 < errs[0] / errs[1] < 18.0  # error ~ h^4


# ------------------------------------------------------------------ continuation
ZETA, KAPPA, FORCE = 0.05, 0.375, 0.1


def _duffing(x, s, args):
    """Averaged Duffing (softening/hardening via KAPPA), Z = a/2 e^{i beta}."""
    z = x[0] + 1j * x[1]
    dz = -ZETA * z - 1j * (-s * z + KAPPA * 4 * jnp.abs(z) ** 2 * z) - 0.5j * FORCE
    return jnp.stack([dz.real, dz.imag])


def _duffing_folds():
    """Closed form: (zeta a)^2 + (s a - k a^3)^2 = f^2, s = k a^2 +- sqrt(f^2/a^2 - zeta^2);
    folds where ds/da = 0 on either sign."""
    out = []
    for sgn in (1, -1):
        def ds_da(a):
            q = np.sqrt(FORCE**2 / a**2 - ZETA**2)
            return 2 * KAPPA * a - sgn * FORCE**2 / (a**3 * q)

        grid = np.linspace(0.05, FORCE / ZETA * (1 - 1e-9), 4000)
        v = ds_da(grid)
        for i in np.nonzero(np.sign(v[:-1]) != np.sign(v[1:]))[0]:
            a = brentq(ds_da, grid[i], grid[i + 1], xtol=1e-15)
            out.append((KAPPA * a**2 + sgn * np.sqrt(FORCE**2 / a**2 - ZETA**2), a))
    return sorted(out)


@pytest.fixture(scope="module")
def duffing_branch():
    return continuation(_duffing, jnp.zeros(2), -1.0, stepping=PseudoArclength(0.05), steps=600, p_max=2.0)


def test_duffing_folds_located(duffing_branch):
    b = duffing_branch
    folds = sorted((q.p, 2 * np.hypot(*q.x)) for q in b.of_kind("fold"))
    expect = _duffing_folds()
    assert len(folds) == 2 and len(expect) == 2
    for (p, a), (pe, ae) in zip(folds, expect):
        assert abs(p - pe) < 1e-9 and abs(a - ae) < 1e-7
    a = 2 * np.hypot(b.x[:, 0], b.x[:, 1])
    res = (ZETA * a) ** 2 + (b.p * a - KAPPA * a**3) ** 2 - FORCE**2
    assert np.max(np.abs(res)) < 1e-12
    # the middle branch (along the arc between the two folds) is the unstable one
    k1, k2 = sorted(q.index for q in b.of_kind("fold"))
    idx = np.arange(len(b.p))
    assert k2 - k1 > 3 and not b.stable[(idx > k1) & (idx <= k2)].any()
    assert b.stable[(idx <= k1) | (idx > k2)].all()


def test_hopf_and_branch_point():
    def hopf(x, mu, a):
        r2 = x[0] ** 2 + x[1] ** 2
        return jnp.stack([mu * x[0] - x[1] - x[0] * r2, x[0] + mu * x[1] - x[1] * r2])

    b = continuation(hopf, jnp.zeros(2), -1.0, stepping=PseudoArclength(0.1), p_max=1.0)
    h = b.of_kind("hopf")
    assert len(h) == 1 and abs(h[0].p) < 1e-8 and not b.of_kind("branch-point")
    assert b.stable[b.p < -1e-6].all() and not b.stable[b.p > 1e-6].any()

    def pitchfork(x, mu, a):
        return jnp.stack([mu * x[0] - x[0] ** 3])

    b = continuation(pitchfork, jnp.zeros(1), -1.0, stepping=PseudoArclength(0.1), p_max=1.0)
    bp = b.of_kind("branch-point")
    assert len(bp) == 1 and abs(bp[0].p) < 1e-8 and not b.of_kind("hopf")
    nb = switch_branch(pitchfork, bp[0], stepping=PseudoArclength(0.05), p_max=1.0)
    assert np.allclose(np.abs(nb.x[:, 0]), np.sqrt(nb.p), atol=1e-9)
    assert nb.stable.all()


def test_continuation_failure_is_reported():
    # the solution x = sqrt(0.5 - p) ends at p = 0.5 (NaN beyond): not a fold of R
    def ending(x, p, a):
        return jnp.stack([x[0] - jnp.sqrt(0.5 - p)])

    with pytest.raises(RuntimeError, match="corrector failed"):
        continuation(ending, jnp.ones(1), 0.0, stepping=PseudoArclength(0.1), p_max=1.0)
    b = continuation(ending, jnp.ones(1), 0.0, stepping=PseudoArclength(0.1), p_max=1.0, throw=False)
    assert b.result == RESULTS.continuation_failed
    assert np.all(np.isfinite(b.x)) and b.p.max() < 0.5


def test_fold_point_with_a_given_null_vector():
    # x^2 + y^2 - 1 = 0 meets y = p: folds at p = +-1, (x, y) = (0, +-1). The extended
    # system is the same whether ell comes from the SVD or from a given null vector:
    # R_x = [[2x, 2y], [0, 1]] is singular at x = 0 with null vector (1, 0), and a rough
    # guess of it is enough (ell only fixes the scale of phi)
    from jaxshape.numerics import fold_point

    def residual(z, p, _):
        return jnp.stack([z[0] ** 2 + z[1] ** 2 - 1.0, z[1] - p])

    z0, p0 = jnp.array([0.1, 0.95]), jnp.asarray(0.97)
    a = fold_point(residual, z0, p0)
    b = fold_point(residual, z0, p0, null_vector0=jnp.array([3.0, 0.1]))
    for f in (a, b):
        assert f.result == RESULTS.successful
        np.testing.assert_allclose(np.asarray(f.x), [0.0, 1.0], atol=1e-12)
        np.testing.assert_allclose(float(f.parameter), 1.0, atol=1e-12)
    with pytest.raises(ValueError, match="null_vector0"):
        fold_point(residual, z0, p0, null_vector0=jnp.ones(3))
    with pytest.raises(ValueError, match="finite and nonzero"):
        fold_point(residual, z0, p0, null_vector0=jnp.zeros(2))


def test_bad_arguments():
    with pytest.raises(ValueError, match="direction"):
        continuation(_duffing, jnp.zeros(2), -1.0, direction=0)
    with pytest.raises(ValueError, match="ds"):
        continuation(_duffing, jnp.zeros(2), -1.0, stepping=PseudoArclength(-1.0))
    with pytest.raises(ValueError, match="ds_min"):
        PseudoArclength(0.01, ds_min=0.1)
    with pytest.raises(ValueError, match="ds_max"):
        PseudoArclength(0.1, ds_max=0.01)
    with pytest.raises(ValueError, match="max_newton"):
        PseudoArclength(max_newton=0)
    with pytest.raises(TypeError, match="PseudoArclength"):
        continuation(_duffing, jnp.zeros(2), -1.0, stepping=0.02)


# ------------------------------------------------------------------ periodic orbits
W, Z, F, OM = 1.0, 0.05, 1.0, 1.3


def _oscillator(t, y, args):
    return jnp.stack([y[1], -2 * Z * W * y[1] - W**2 * y[0] + F * jnp.cos(OM * t)])


def test_floquet_and_shooting_linear_oscillator():
    period = 2 * np.pi / OM
    orbit = periodic_orbit(_oscillator, jnp.zeros(2), period, num_steps=200)
    X = F / (W**2 - OM**2 + 2j * Z * W * OM)  # steady state X e^{i Om t}
    assert np.allclose(orbit.y0, [X.real, (1j * OM * X).real], rtol=1e-8, atol=1e-10)
    lam = -Z * W + 1j * W * np.sqrt(1 - Z**2)
    expect = np.sort_complex(np.exp(np.array([lam, np.conj(lam)]) * period))
    mu = np.sort_complex(np.asarray(floquet_multipliers(_oscillator, orbit.y0, period,
                                                        num_steps=200)))
    assert np.allclose(mu, expect, rtol=1e-8, atol=1e-10)
    assert bool(orbit.stable)
    with pytest.raises(ValueError, match="period"):
        periodic_orbit(_oscillator, jnp.zeros(2), -1.0)
