"""The delay-equation solver: order, neutral terms with jumps, gradients, bad input."""

from math import factorial

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from numpy.polynomial import Polynomial as P

from jaxshape.numerics import solve_delay
from helpers import central_difference


def _retarded(t, y, yd, dyd, args):
    return -yd


def _exact_retarded(t):
    # y' = -y(t - 1), y = 1 for t <= 0; on [n - 1, n]: sum_k (-1)^k (t - k + 1)^k / k!
    n = int(np.floor(t)) + 1
    return sum((-1) ** k * (t - k + 1) ** k / factorial(k) for k in range(n + 1))


def _neutral(t, y, yd, dyd, args):
    a, b = args
    return a * yd + b * dyd


def _exact_neutral(a, b, n_int):
    """y' = a y(t-1) + b y'(t-1), y = 1 on t <= 0, by the method of steps in polynomials.

    The history has y' = 0 but y'(0+) = a: the jump propagates to every integer t
    (a neutral equation never smooths it), which the solver must keep exact.
    """
    polys = []
    prev = P([1.0])
    shift = P([-1.0, 1.0])  # t - 1
    for k in range(n_int):
        rhs = a * prev(shift) + b * prev.deriv()(shift)
        integ = rhs.integ()
        start = float(k)
        val0 = prev(start)
        poly = integ + (val0 - integ(start))
        polys.append(poly)
        prev = poly
    def y(t):
        k = min(int(np.floor(t)), n_int - 1)
        return polys[k](t)
    def dy(t):
        k = min(int(np.floor(t)), n_int - 1)
        return polys[k].deriv()(t)
    return y, dy


def test_order_retarded():
    errs = []
    for n in (6, 12):
        sol = solve_delay(_retarded, 0.0, 5.0, jnp.array([1.0]), 1.0, steps_per_delay=n)
        ref = np.array([_exact_retarded(float(t)) for t in sol.ts])
        errs.append(np.max(np.abs(np.asarray(sol.ys[:, 0]) - ref)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), (errs, orders)
    assert errs[-1] < 1e-7


def test_order_neutral_with_jumps():
    a, b = -1.0, 0.5
    y_ex, dy_ex = _exact_neutral(a, b, 7)
    errs, derrs = [], []
    for n in (4, 8, 16):
        sol = solve_delay(_neutral, 0.0, 7.0, jnp.array([1.0]), 1.0, (a, b), steps_per_delay=n)
        ts = np.asarray(sol.ts)
        ref = np.array([y_ex(t) for t in ts])
        errs.append(np.max(np.abs(np.asarray(sol.ys[:, 0]) - ref)))
        # right derivatives at the grid, including the jumps at t = 0, 1, 2, 3
        dref = np.array([dy_ex(t + 1e-12) for t in ts[:-1]])
        derrs.append(np.max(np.abs(np.asarray(sol.dys_right[:-1, 0]) - dref)))
    orders = np.log2(np.array(errs[:-1]) / np.array(errs[1:]))
    assert np.all(orders > 3.7), (errs, orders)
    assert derrs[-1] < 1e-6, derrs
    # the jump at t = 1 is b * (y'(0+) - y'(0-)) = b * a: kept, not smeared
    sol = solve_delay(_neutral, 0.0, 4.0, jnp.array([1.0]), 1.0, (a, b), steps_per_delay=16)
    i1 = 16
    jump = float(sol.dys_right[i1, 0] - sol.dys_left[i1, 0])
    assert abs(jump - b * a) < 1e-6
    # the two stage implementations (written out / one traced f in a stage scan, FSAL in
    # both) and scan unrolling are the same scheme
    for kw in (dict(stage_loop=True), dict(unroll=4)):
        alt = solve_delay(_neutral, 0.0, 4.0, jnp.array([1.0]), 1.0, (a, b),
                          steps_per_delay=16, **kw)
        assert np.max(np.abs(np.asarray(alt.ys) - np.asarray(sol.ys))) < 1e-13
        assert np.max(np.abs(np.asarray(alt.dys_left) - np.asarray(sol.dys_left))) < 1e-13


def test_dense_evaluate():
    sol = solve_delay(_retarded, 0.0, 3.0, jnp.array([1.0]), 1.0, steps_per_delay=32)
    for t in (0.37, 1.5, 2.91):
        assert abs(float(sol.evaluate(t)[0]) - _exact_retarded(t)) < 1e-7


def _cos_history(t):
    return jnp.array([jnp.cos(t)])


def test_gradient_matches_finite_differences():
    @jax.jit
    def final(p):
        a, b, tau = p[0], p[1], p[2]
        sol = solve_delay(_neutral, 0.0, None, _cos_history, tau,
                          (a, b), steps_per_delay=16, n_intervals=3)
        return sol.evaluate(2.5)[0]

    p = jnp.array([-0.8, 0.4, 0.9])
    g = jax.grad(final)(p)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1.0)
        fd = central_difference(lambda x: final(p + x * e), 0.0, 1e-5)
        assert abs(float(g[i]) - float(fd)) < 1e-6 * max(1.0, abs(float(fd))), (i, g, fd)


def test_vmap_over_args():
    bs = jnp.linspace(-0.5, 0.5, 5)
    run = jax.vmap(lambda b: solve_delay(_neutral, 0.0, 2.0, jnp.array([1.0]), 1.0,
                                         (-1.0, b), steps_per_delay=8, throw=False).ys[-1, 0])
    out = run(bs)
    for b, v in zip(np.asarray(bs), np.asarray(out)):
        y_ex, _ = _exact_neutral(-1.0, float(b), 2)
        assert abs(v - y_ex(2.0)) < 1e-4


def test_bad_input():
    with pytest.raises(ValueError, match="delay must be finite and > 0"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 0.0)
    with pytest.raises(ValueError, match="delay must be finite and > 0"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), -0.5)
    for bad in (np.nan, np.inf):
        with pytest.raises(ValueError, match="delay must be finite and > 0"):
            solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), bad)
    with pytest.raises(ValueError, match="t1 must be finite and > t0"):
        solve_delay(_retarded, 0.0, np.inf, jnp.array([1.0]), 1.0)
    with pytest.raises(ValueError, match="t0 must be finite"):
        solve_delay(_retarded, np.nan, 1.0, jnp.array([1.0]), 1.0)
    with pytest.raises(ValueError, match="max_steps must be a positive integer"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 1.0, max_steps=0)
    with pytest.raises(ValueError, match="match_tol"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 1.0, match_tol=np.nan)
    with pytest.raises(ValueError, match="unroll"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 1.0, unroll=0)
    with pytest.raises(TypeError, match="vector_field must be callable"):
        solve_delay(None, 0.0, 1.0, jnp.array([1.0]), 1.0)
    with pytest.raises(ValueError, match="does not match the initial state"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 1.0, y0=jnp.array([2.0]))
    with pytest.raises(ValueError, match="steps_per_delay"):
        solve_delay(_retarded, 0.0, 1.0, jnp.array([1.0]), 1.0, steps_per_delay=1)


@pytest.mark.slow
def test_agrees_with_jitcdde_on_crane_feedback():
    """The neutral crane loop of benchmarks/delay_feedback.py: jaxshape vs jitcdde."""
    pytest.importorskip("jitcdde")
    pytest.importorskip("sympy")
    import importlib.util
    import pathlib

    path = pathlib.Path(__file__).parents[1] / "benchmarks" / "delay_feedback.py"
    spec = importlib.util.spec_from_file_location("bench_delay_feedback", path)
    bench = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bench)
    c = bench._problem()
    sol = bench._ours(c, 0.4, 32, 30.0)
    ts = np.asarray(sol.ts[::32])
    dde, _ = bench._jitcdde_setup(c)
    yj = bench._jitcdde_run(dde, c, 0.4, ts[1:], 1e-9)[:, 0]
    assert np.max(np.abs(yj - np.asarray(sol.ys[::32, 0])[1:])) < 1e-6


def test_step_budget_refused_up_front():
    """A tiny delay over a long window is refused before anything is allocated, with the
    size and the budget in the message (20 s at delay 1e-6 s: 2e7 x 32 steps; 1e-12 s
    would exhaust memory)."""
    import time

    for tau in (1e-6, 1e-12):
        t = time.perf_counter()
        with pytest.raises(ValueError, match=r"over the budget max_steps = 1048576"):
            solve_delay(_retarded, 0.0, 20.0, jnp.array([1.0]), tau)
        assert time.perf_counter() - t < 1.0
    with pytest.raises(ValueError, match=r"100 x 32 = 3200 steps, over the budget"):
        solve_delay(_retarded, 0.0, None, jnp.array([1.0]), 1.0, n_intervals=100,
                    max_steps=1000)
    # at the budget it runs
    sol = solve_delay(_retarded, 0.0, 2.0, jnp.array([1.0]), 1.0, steps_per_delay=8,
                      max_steps=16)
    assert sol.ys.shape == (17, 1)


# --- several constant delays (numerics.solve_multi_delay) ---------------------------------

def _exact_multi(a, b, d, g, n_pieces):
    """y'(t) = sum_j a_j y(t - d_j g) + b_j y'(t - d_j g), y = 1 for t <= 0, exactly: a
    polynomial on each [k g, (k + 1) g] (d_j integers), by the method of steps."""
    pieces = []

    def piece(k):
        return P([1.0]) if k < 0 else pieces[k]

    for k in range(n_pieces):
        rhs = P([0.0])
        for aj, bj, dj in zip(a, b, d):
            prev = piece(k - dj)
            shift = P([-dj * g, 1.0])  # t - d_j g
            rhs = rhs + aj * prev(shift) + bj * prev.deriv()(shift)
        integ = rhs.integ()
        start = k * g
        pieces.append(integ + (piece(k - 1)(start) - integ(start)))

    def y(t):
        return pieces[min(int(np.floor(t / g + 1e-12)), n_pieces - 1)](t)

    return y


def _multi_field(t, y, yd, dyd, args):
    a, b = args
    return a @ yd + b @ dyd


def _multi_errors(a, b, delays, g, span, ns):
    from jaxshape.numerics import solve_multi_delay

    d = [round(tau / g) for tau in delays]
    y_ex = _exact_multi(a, b, d, g, round(span / g))
    errs = []
    for n in ns:
        sol = solve_multi_delay(_multi_field, 0.0, span, jnp.array([1.0]), delays,
                                (jnp.asarray(a), jnp.asarray(b)),
                                steps_per_delay=n)
        ts = np.asarray(sol.ts)
        ref = np.array([y_ex(t) for t in ts])
        errs.append(np.max(np.abs(np.asarray(sol.ys[:, 0]) - ref)))
    return np.array(errs), np.log2(errs[:-1] / np.array(errs[1:]))


def test_multi_delay_exact_and_order_retarded():
    """y' = -a y(t - 1) - b y(t - 2), y = 1 before 0: exact piecewise polynomials on
    [0, 6]; errors at h = 1/4, 1/8, 1/16; the estimated order is RK4's 4 (within 0.3)."""
    errs, orders = _multi_errors([-1.0, -0.5], [0.0, 0.0], [1.0, 2.0], 1.0, 6.0, (4, 8, 16))
    assert np.all(np.abs(orders - 4.0) < 0.3), (errs, orders)
    assert errs[-1] < 1e-6, errs


def test_multi_delay_exact_and_order_neutral():
    """y' = -y(t - 1) + 0.3 y'(t - 1.5) (neutral; the derivative jump at 0 propagates to
    every multiple of 0.5 for ever), exact on [0, 5]; order within 0.3 of 4."""
    errs, orders = _multi_errors([-1.0, 0.0], [0.0, 0.3], [1.0, 1.5], 0.5, 5.0, (4, 8, 16))
    assert np.all(np.abs(orders - 4.0) < 0.3), (errs, orders)
    assert errs[-1] < 1e-6, errs


def test_multi_delay_one_delay_is_solve_delay():
    from jaxshape.numerics import solve_multi_delay

    a, b = -1.0, 0.5
    one = solve_delay(_neutral, 0.0, 4.0, jnp.array([1.0]), 1.0, (a, b), steps_per_delay=16)
    multi = solve_multi_delay(lambda t, y, yd, dyd, args: a * yd[0] + b * dyd[0], 0.0, 4.0,
                              jnp.array([1.0]), [1.0], steps_per_delay=16)
    for f in ("ys", "dys_left", "dys_right", "ts"):
        assert np.max(np.abs(np.asarray(getattr(one, f)) - np.asarray(getattr(multi, f)))) \
            < 1e-13, f


def test_multi_delay_traced_delays_grad_and_vmap():
    """Delays scaled together (traced, delay_steps static): grad vs central differences;
    vmap over the scale; a traced delay off the grid is an error under jit."""
    import equinox as eqx

    from jaxshape.numerics import solve_multi_delay

    def final(c):
        sol = solve_multi_delay(_multi_field, 0.0, None, _cos_history, c * jnp.array([1.0, 2.0]),
                                (jnp.array([-0.8, -0.3]), jnp.array([0.0, 0.2])),
                                steps_per_delay=8, delay_steps=(8, 16), n_blocks=4)
        return sol.evaluate(3.3)[0]

    final_jit = jax.jit(final)
    g = jax.grad(final)(0.9)
    fd = central_difference(final_jit, 0.9, 1e-5)
    assert abs(float(g) - float(fd)) < 1e-6 * max(1.0, abs(float(fd))), (g, fd)
    out = jax.vmap(final)(jnp.array([0.8, 0.9]))
    assert abs(float(out[1]) - float(final_jit(0.9))) < 1e-13

    @eqx.filter_jit
    def off(tau2):
        return solve_multi_delay(_multi_field, 0.0, None, jnp.array([1.0]),
                                 jnp.stack([1.0, tau2]), (jnp.array([-1.0, 0.0]),
                                                          jnp.zeros(2)),
                                 delay_steps=(8, 16), n_blocks=2).ys[-1]

    with pytest.raises(eqx.EquinoxRuntimeError, match="common step"):
        off(2.05).block_until_ready()


def test_multi_delay_bad_input():
    from jaxshape.numerics import solve_multi_delay

    f = _multi_field
    args = (jnp.array([-1.0, -0.5]), jnp.zeros(2))
    y = jnp.array([1.0])
    for bad in ([1.0, 0.0], [1.0, -2.0], [np.nan, 1.0]):
        with pytest.raises(ValueError, match="delays must be finite and > 0"):
            solve_multi_delay(f, 0.0, 2.0, y, bad, args)
    with pytest.raises(ValueError, match=r"not integer multiples.*steps_per_delay=33"):
        solve_multi_delay(f, 0.0, 2.0, y, [0.3, 0.7], args)
    with pytest.raises(ValueError, match="1-D sequence"):
        solve_multi_delay(f, 0.0, 2.0, y, [[1.0]], args)
    with pytest.raises(ValueError, match="delay_steps must be 2 positive integers"):
        solve_multi_delay(f, 0.0, 2.0, y, [1.0, 2.0], args, delay_steps=(8,))
    with pytest.raises(ValueError, match="not delay_steps"):
        solve_multi_delay(f, 0.0, 2.0, y, [1.0, 2.0], args, delay_steps=(8, 15))
    with pytest.raises(ValueError, match="over the budget"):
        solve_multi_delay(f, 0.0, 20.0, y, [1e-6, 2e-6], args)
    with pytest.raises(TypeError, match="vector_field must be callable"):
        solve_multi_delay(None, 0.0, 2.0, y, [1.0, 2.0], args)
    with pytest.raises(RuntimeError, match="non-finite"):
        solve_multi_delay(lambda t, y, yd, dyd, a: 1e300 * y * y, 0.0, 3.0, y, [1.0], None,
                          steps_per_delay=2)
