"""Linear delay systems: rightmost roots against independent methods (Lambert W, mpmath
findroot, an argument-principle count), charts, the best design, bad input."""

from itertools import pairwise

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import central_difference
from scipy.special import lambertw

from jaxshape import numerics


class _MSD(numerics.AbstractDelayModel):
    """m x'' + c x' + k x = -g x(t - tau) - g_v x'(t - 2 tau): p = (g [N/m], tau [s])."""

    m: float = 1.0
    c: float = 0.2
    k: float = 4.0
    gv: float = 0.0

    def system(self, p):
        g, tau = p[0], p[1]
        A = jnp.array([[0.0, 1.0], [-self.k / self.m, -self.c / self.m]])
        B = jnp.stack([jnp.array([[0.0, 0.0], [-1.0, 0.0]]) * g / self.m,
                       jnp.array([[0.0, 0.0], [0.0, -1.0]]) * self.gv / self.m])
        return numerics.LinearDelaySystem(A, B, jnp.stack([tau, 2 * tau]))


def _det_np(system, s):
    A, B, tau = (np.asarray(x) for x in (system.A, system.B, system.delays))
    s = np.asarray(s, complex)[..., None, None]
    M = s * np.eye(A.shape[0]) - A - np.einsum("...k,kij->...ij",
                                               np.exp(-s[..., 0] * tau), B)
    return np.linalg.det(M)


def _count_roots(system, sigma, n=40_000):
    """Zeros of det Delta in Re s >= sigma (argument principle on a box that holds all of
    them: |s| <= |A| + sum |B_k| exp(-sigma tau_k) there), numpy only."""
    A, B, tau = (np.asarray(x) for x in (system.A, system.B, system.delays))
    R = 1.0 + np.linalg.norm(A, 2) + sum(np.linalg.norm(b, 2) * np.exp(-sigma * t)
                                         for b, t in zip(B, tau))
    u = np.linspace(0.0, 1.0, n, endpoint=False)
    corners = [sigma - 1j * R, R - 1j * R, R + 1j * R, sigma + 1j * R, sigma - 1j * R]
    path = np.concatenate([a + (b - a) * u for a, b in pairwise(corners)]
                          + [np.array([corners[0]])])
    phase = np.unwrap(np.angle(_det_np(system, path)))
    return round((phase[-1] - phase[0]) / (2 * np.pi))


@pytest.mark.parametrize("a,b,tau", [(-0.5, -1.2, 1.3), (0.3, -1.0, 0.7), (-1.0, 2.0, 0.5),
                                     (0.0, -0.2, 3.0)])
def test_scalar_rightmost_root_is_lambert_w(a, b, tau):
    """y' = a y + b y(t - tau): the rightmost root is a + W_0(b tau e^{-a tau}) / tau."""
    r = complex(numerics.delay_rightmost_root(numerics.LinearDelaySystem([[a]], [[b]], tau)))
    ref = a + complex(lambertw(b * tau * np.exp(-a * tau), 0)) / tau
    ref = complex(ref.real, abs(ref.imag))
    assert abs(r - ref) < 1e-10 * max(1.0, abs(ref)), (r, ref)


@pytest.mark.parametrize("p,gv", [((0.6, 2.3), 0.0), ((1.5, 0.8), 0.3), ((3.0, 1.7), 0.1)])
def test_two_state_two_delays_vs_mpmath_and_argument_principle(p, gv):
    mpmath = pytest.importorskip("mpmath")
    system = _MSD(gv=gv).system(jnp.asarray(p))
    s = complex(numerics.delay_rightmost_root(system))
    # a root: mpmath findroot on det Delta (30 digits) from a perturbed start
    mpmath.mp.dps = 30
    A, B, tau = (np.asarray(x).tolist() for x in (system.A, system.B, system.delays))

    def det(z):
        M = mpmath.matrix(2, 2)
        for i in range(2):
            for j in range(2):
                M[i, j] = (z if i == j else 0) - A[i][j] - sum(
                    Bk[i][j] * mpmath.exp(-z * t) for Bk, t in zip(B, tau))
        return mpmath.det(M)

    ref = complex(mpmath.findroot(det, mpmath.mpc(s.real + 1e-3, s.imag - 1e-3)))
    assert abs(s - ref) < 1e-11 * max(1.0, abs(ref)), (s, ref)
    # the rightmost: no root right of Re s + 1e-3, the pair (2 roots) within 1e-3 of it
    assert _count_roots(system, s.real + 1e-3) == 0
    assert _count_roots(system, s.real - 1e-3) == (2 if abs(s.imag) > 1e-6 else 1)


def test_chart_matches_pointwise_and_argument_principle():
    model = _MSD()
    g, tau = jnp.array([0.5, 2.0, 5.0]), jnp.array([0.3, 1.2, 2.5, 3.6])
    calls = []
    chart = numerics.delay_stability_chart(model, g, tau, nodes=24,
                                           progress=lambda *a: calls.append(a))
    assert chart.real_part.shape == (3, 4) and calls and calls[-1][:2] == (12, 12)
    root = eqx.filter_jit(lambda p: numerics.delay_rightmost_root(model.system(p), nodes=24))
    for i in range(3):
        for j in range(4):
            s = root(jnp.array([g[i], tau[j]]))
            assert abs(complex(s) - complex(chart.real_part[i, j], chart.imag_part[i, j])) \
                < 1e-12
            # stable <=> no root in Re s >= 0 (independent count)
            n_right = _count_roots(model.system(jnp.array([g[i], tau[j]])), 0.0)
            assert bool(chart.stable[i, j]) == (n_right == 0), (i, j, n_right)
    assert 0 < int(chart.stable.sum()) < 12          # both stable and unstable points
    numerics.delay_stability_chart(model, g[:1], tau[:2], nodes=24, progress=True)
    with pytest.raises(TypeError, match="delay_stability_chart: progress"):
        numerics.delay_stability_chart(model, g, tau, progress="yes")


def test_root_gradient_matches_finite_differences():
    model = _MSD(gv=0.2)
    p = jnp.array([1.2, 1.1])

    def re(p):
        return jnp.real(numerics.delay_rightmost_root(model.system(p)))

    g = jax.grad(re)(p)
    for i in range(2):
        e = jnp.zeros(2).at[i].set(1.0)
        fd = central_difference(lambda x, e=e: re(p + x * e), 0.0, 1e-6)
        assert abs(float(g[i]) - float(fd)) < 1e-6, (i, g, fd)


def test_maximize_decay_rate_beats_the_grid():
    """Started at the best point of a coarse chart, the optimum is no worse than it, and a
    fine brute-force grid around the optimum does not beat it by more than 2e-3 1/s."""
    model = _MSD()
    chart = numerics.delay_stability_chart(model, jnp.linspace(0.1, 3.0, 8),
                                           jnp.linspace(0.2, 4.0, 12), nodes=24)
    i, j = np.unravel_index(np.argmin(chart.real_part), chart.real_part.shape)
    p0 = jnp.array([chart.p1[i], chart.p2[j]])
    calls = []
    res = numerics.maximize_decay_rate(model, p0, [0.0, 0.05], [6.0, 4.0], nodes=24,
                                       steps=40, learning_rate=0.02,
                                       progress=lambda *a: calls.append(a))
    assert len(calls) == 40 and calls[-1][:2] == (40, 40)
    assert float(res.value) <= float(chart.real_part[i, j])
    best = np.asarray(res.params)
    fine = numerics.delay_stability_chart(model, best[0] + np.linspace(-0.1, 0.1, 8),
                                          best[1] + np.linspace(-0.1, 0.1, 12), nodes=24)
    assert float(jnp.min(fine.real_part)) > float(res.value) - 2e-3
    numerics.maximize_decay_rate(model, p0, [0.0, 0.05], [6.0, 4.0], nodes=24, steps=2,
                                 progress=True)
    with pytest.raises(TypeError, match="maximize_decay_rate: progress"):
        numerics.maximize_decay_rate(model, p0, 0.0, 6.0, progress=3)
    with pytest.raises(ValueError, match="lower <= upper"):
        numerics.maximize_decay_rate(model, p0, [1.0, 1.0], [0.0, 0.0])


def test_simulation_decays_at_the_rightmost_rate():
    """The time response (solve_multi_delay) decays like exp(Re s t)."""
    system = _MSD(gv=0.3).system(jnp.array([1.0, 0.5]))
    s = complex(numerics.delay_rightmost_root(system))
    sol = system.simulate(30.0, jnp.array([1.0, 0.0]), steps_per_delay=32)
    t, x = np.asarray(sol.ts), np.asarray(sol.ys[:, 0])
    late = t > 15.0
    peaks = [k for k in np.nonzero(late)[0][1:-1] if x[k] > x[k - 1] and x[k] >= x[k + 1]]
    rate = np.polyfit(t[peaks], np.log(x[peaks]), 1)[0]
    assert abs(rate - s.real) < 5e-3 * abs(s.real), (rate, s)


def test_bad_input():
    A = jnp.zeros((2, 2))
    with pytest.raises(ValueError, match=r"A must be a square \(n, n\) matrix"):
        numerics.LinearDelaySystem(jnp.zeros((2, 3)), jnp.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match=r"B must have shape \(k, n, n\) = \(1, 2, 2\)"):
        numerics.LinearDelaySystem(A, jnp.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match=r"B must have shape \(k, n, n\) = \(2, 2, 2\)"):
        numerics.LinearDelaySystem(A, jnp.zeros((2, 2)), [1.0, 2.0])
    with pytest.raises(ValueError, match="delays must be a 1-D array"):
        numerics.LinearDelaySystem(A, jnp.zeros((1, 2, 2)), [[1.0]])
    with pytest.raises(ValueError, match="A must be finite"):
        numerics.LinearDelaySystem(A.at[0, 0].set(np.nan), jnp.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match="B must be finite"):
        numerics.LinearDelaySystem(A, jnp.full((2, 2), np.inf), 1.0)
    for bad in (0.0, -1.0, np.nan):
        with pytest.raises(ValueError, match=r"delays must be finite and > 0"):
            numerics.LinearDelaySystem(A, jnp.zeros((2, 2)), bad)
    model = _MSD()
    root = eqx.filter_jit(lambda p: numerics.delay_rightmost_root(model.system(p)))
    with pytest.raises(eqx.EquinoxRuntimeError, match="B must be finite"):
        root(jnp.array([np.nan, 1.0])).block_until_ready()
    with pytest.raises(eqx.EquinoxRuntimeError, match="delays must be finite and > 0"):
        root(jnp.array([1.0, -0.5])).block_until_ready()
    with pytest.raises(TypeError, match="has no system method"):
        numerics.delay_stability_chart(object(), [1.0], [1.0])

    class Wrong(numerics.AbstractDelayModel):
        def system(self, p):
            return p

    with pytest.raises(TypeError, match="must return a LinearDelaySystem"):
        numerics.maximize_decay_rate(Wrong(), jnp.ones(2), 0.0, 1.0)
    with pytest.raises(TypeError, match="system must be a LinearDelaySystem"):
        numerics.delay_rightmost_root(A)
    with pytest.raises(ValueError, match="nodes must be an integer >= 4"):
        numerics.delay_rightmost_root(model.system(jnp.ones(2)), nodes=2)
