"""`jaxshape.numerics.rank2_eigvalsh`: eigenvalues of diag(d) - c S c^T against LAPACK
(numpy.linalg.eigvalsh on the dense matrices), over the structures it must handle."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape.numerics import rank2_eigvalsh

N, B = 12, 64
_solve = jax.jit(rank2_eigvalsh, static_argnames=("blocks", "psd", "max_steps"))


def _dense(d, c, S):
    return np.linalg.eigvalsh(np.diag(d)[None] - np.einsum("ia,zab,jb->zij", c, S, c))


def _case(kind, rng):
    d = rng.uniform(0.0, 100.0, N)
    c = rng.normal(size=(N, 2))
    R = rng.normal(size=(B, 2, 2))
    S = R @ np.swapaxes(R, 1, 2) * rng.uniform(0.0, 30.0, (B, 1, 1))  # PSD
    blocks = None
    if kind == "indefinite":
        S = rng.normal(size=(B, 2, 2)) * 10
        S = S + np.swapaxes(S, 1, 2)
    elif kind == "rank-one":
        r = rng.normal(size=(B, 2, 1))
        S = r @ np.swapaxes(r, 1, 2) * 20
    elif kind == "zero":
        S = np.zeros((B, 2, 2))
    elif kind == "deflated":  # modes with zero weight: d_i is an eigenvalue exactly
        c[3] = 0.0
        c[7] = 0.0
    elif kind == "blocks":  # the Galerkin mirror's structure (torsion | bending)
        c[:8, 1] = 0.0
        c[8:, 0] = 0.0
        blocks = 8
    elif kind == "clustered":
        d[5] = d[4] + 1e-9
    elif kind == "wide":  # eigenvalues over 8 decades, like the ROM's
        d = np.sort(10.0 ** rng.uniform(-5, 3.5, N))
        c = c * 1e-2
    return d, c, S, blocks


_SEEDS = ("psd", "indefinite", "rank-one", "zero", "deflated", "blocks", "clustered", "wide")


@pytest.mark.parametrize("kind", _SEEDS)
def test_against_lapack(kind):
    rng = np.random.default_rng(list(_SEEDS).index(kind))
    d, c, S, blocks = _case(kind, rng)
    lam, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), blocks=blocks)
    lam, ok = np.asarray(lam), np.asarray(ok)
    ref = _dense(d, c, S)
    assert ok.mean() > 0.95  # the rest is flagged for the caller's dense fallback
    scale = np.abs(ref).max(-1, keepdims=True)
    err = np.abs(lam - ref) / scale
    assert err[ok].max() < 1e-13, err[ok].max()


@pytest.mark.parametrize("kind", [k for k in _SEEDS if k not in ("zero", "clustered")])
def test_early_stopping_is_sound(kind):
    # With at most 1-3 steps a matrix is reported converged only if every lane was
    # certified by the inertia count after a one-sided Laguerre step, or stopped on its
    # own: those must be exact (the others are flagged, never wrong). The updates are
    # weakened (S / 100) so that a useful share of matrices gets there in so few steps.
    rng = np.random.default_rng(100 + list(_SEEDS).index(kind))
    d, c, S, blocks = _case(kind, rng)
    S = S / 100.0
    ref = _dense(d, c, S)
    seen = 0
    for steps in (1, 2, 3):
        lam, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), blocks=blocks,
                         max_steps=steps)
        lam, ok = np.asarray(lam), np.asarray(ok)
        if ok.any():
            err = np.abs(lam - ref) / np.abs(ref).max(-1, keepdims=True)
            assert err[ok].max() < 1e-13, (steps, err[ok].max())
        seen += ok.sum()
    assert seen > 0


def test_small_eigenvalues_relative_accuracy():
    # d spans 8 decades: every eigenvalue, also the smallest, to ~1e-12 RELATIVE
    # (LAPACK's dense solver is only accurate relative to the largest one, so the
    # reference is the exact eigenvalue of a case with a known answer: a rank-two
    # update that only touches the two largest modes leaves the others unchanged)
    d = np.array([1e-5, 3e-4, 2e-2, 1.0, 40.0, 900.0])
    c = np.zeros((6, 2))
    c[4, 0], c[5, 1] = 1.0, 2.0
    S = np.array([[[3.0, 1.0], [1.0, 2.0]]])
    lam, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), blocks=None)
    lam = np.asarray(lam)[0]
    assert bool(np.asarray(ok)[0])
    np.testing.assert_allclose(lam[:4], d[:4], rtol=1e-13)
    A = np.array([[40.0 - 3.0, -2.0], [-2.0, 900.0 - 8.0]])
    np.testing.assert_allclose(lam[4:], np.linalg.eigvalsh(A), rtol=1e-13)


def test_nonconvergence_is_flagged():
    rng = np.random.default_rng(3)
    d, c, S, _ = _case("psd", rng)
    _, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), max_steps=1)
    assert not np.asarray(ok).all()


def test_declared_psd_is_checked():
    # psd=True skips the general-S slicing; an indefinite S is then caught by the final
    # trace / Frobenius check (flagged), never returned as converged with wrong values
    rng = np.random.default_rng(11)
    d, c, S, _ = _case("psd", rng)
    lam, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), psd=True)
    assert np.asarray(ok).all()
    ref = _dense(d, c, S)
    assert (np.abs(np.asarray(lam) - ref) / np.abs(ref).max(-1, keepdims=True)).max() < 1e-13
    d, c, S, _ = _case("indefinite", rng)
    lam, ok = _solve(jnp.asarray(d), jnp.asarray(c), jnp.asarray(S), psd=True)
    lam, ok = np.asarray(lam), np.asarray(ok)
    indefinite = np.linalg.det(S) < 0
    assert not ok[indefinite].all()
    ref = _dense(d, c, S)
    err = np.abs(lam - ref).max(-1) / np.abs(ref).max(-1)
    assert err[ok].max() < 1e-13


def test_bad_shapes_name_the_argument():
    d, c, S = jnp.ones(4), jnp.ones((4, 2)), jnp.ones((3, 2, 2))
    with pytest.raises(ValueError, match="c: expected"):
        rank2_eigvalsh(d, jnp.ones((3, 2)), S)
    with pytest.raises(ValueError, match="S: expected"):
        rank2_eigvalsh(d, c, jnp.ones((3, 3)))
    with pytest.raises(ValueError, match="d: expected"):
        rank2_eigvalsh(jnp.ones((2, 2)), c, S)
    with pytest.raises(ValueError, match="blocks"):
        rank2_eigvalsh(d, c, S, blocks=4)


def test_gradients_match_finite_differences():
    # the JVP rule (v^T dA v) against central differences of the primal solver, for d,
    # c and S at once (reverse mode: jax.grad of a weighted sum of the eigenvalues)
    rng = np.random.default_rng(5)
    d, c, S, _ = _case("blocks", rng)
    d, c, S = jnp.asarray(d), jnp.asarray(c), jnp.asarray(S[:4])
    wts = jnp.asarray(rng.normal(size=(4, N)))

    def loss(d, c, S):
        return jnp.sum(wts * rank2_eigvalsh(d, c, S, blocks=8)[0])

    g = jax.grad(loss, argnums=(0, 1, 2))(d, c, S)
    dirs = [jnp.asarray(rng.normal(size=x.shape)) for x in (d, c, S)]
    dirs[2] = dirs[2] + jnp.swapaxes(dirs[2], -1, -2)  # symmetric perturbation of S
    dirs[1] = dirs[1].at[:8, 1].set(0.0).at[8:, 0].set(0.0)  # the structural zeros stay
    h = 1e-6
    fd = (loss(*(x + h * t for x, t in zip((d, c, S), dirs)))
          - loss(*(x - h * t for x, t in zip((d, c, S), dirs)))) / (2 * h)
    ad = sum(jnp.sum(gi * t) for gi, t in zip(g, dirs))
    np.testing.assert_allclose(float(ad), float(fd), rtol=1e-6)
