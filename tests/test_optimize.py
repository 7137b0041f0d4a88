"""numerics.optimize: the one optax driver (scan and Python loops, projection, best-so-far,
stopping, progress, bad options)."""

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxshape.numerics import OptimizeResult, box_projection, optimize


def _rosen(x, args):
    a, b = args
    return (a - x[0]) ** 2 + b * (x[1] - x[0] ** 2) ** 2


def _hand_loop(fn, x0, args, opt, steps):
    # The loop every design module used to write by hand.
    state = opt.init(x0)
    x, best, vals = x0, (np.inf, x0), []
    for _ in range(steps):
        v, g = jax.value_and_grad(fn)(x, args)
        vals.append(float(v))
        if float(v) < best[0]:
            best = (float(v), x)
        upd, state = opt.update(g, state, x)
        x = optax.apply_updates(x, upd)
    return best, np.asarray(vals)


@pytest.mark.parametrize("loop", ["scan", "python"])
def test_matches_hand_written_loop(loop):
    opt = optax.adam(optax.cosine_decay_schedule(0.05, 60, alpha=0.05), b2=0.9)
    x0 = jnp.array([-1.0, 1.5])
    args = (1.0, 5.0)
    res = optimize(_rosen, x0, args, optimizer=opt, max_steps=60, loop=loop)
    (bv, bx), vals = _hand_loop(_rosen, x0, args, opt, 60)
    np.testing.assert_allclose(np.asarray(res.history["value"]), vals, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(res.params), np.asarray(bx), rtol=1e-12)
    assert float(res.value) == pytest.approx(bv, rel=1e-12)
    assert int(res.iterations) == 60 and bool(res.converged)
    assert float(res.value) == pytest.approx(float(np.min(vals)), rel=1e-14)


def test_reaches_minimum_of_a_quadratic_and_repr():
    fn = lambda x, c: jnp.sum((x - c) ** 2)  # noqa: E731
    c = jnp.array([0.3, -2.0, 4.0])
    res = optimize(fn, jnp.zeros(3), c, optimizer=optax.adam(0.1), max_steps=400)
    np.testing.assert_allclose(np.asarray(res.params), np.asarray(c), atol=1e-3)
    assert isinstance(res, OptimizeResult)
    assert "OptimizeResult(value=" in repr(res) and "completed max_steps" in repr(res)


def test_box_projection_and_aux_history():
    fn = lambda x, _: (jnp.sum((x - 3.0) ** 2), {"x0": x[0]})  # noqa: E731
    proj = box_projection(jnp.array([-1.0, -1.0]), jnp.array([1.0, 2.0]))
    for loop in ("scan", "python"):
        res = optimize(fn, jnp.array([0.0, 0.0]), None, optimizer=optax.sgd(0.1),
                       max_steps=50, projection=proj, has_aux=True, loop=loop)
        np.testing.assert_allclose(np.asarray(res.params), [1.0, 2.0], atol=1e-12)
        assert np.all(np.asarray(res.history["aux"]["x0"]) <= 1.0 + 1e-15)
        assert float(res.aux["x0"]) == pytest.approx(1.0)


def test_best_so_far_when_the_iteration_oscillates():
    fn = lambda x, _: jnp.sum(x**2)  # noqa: E731
    # sgd with lr 1.05 on x^2 diverges slowly (|x| grows by 1.1 per step): best is x0
    res = optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(1.05), max_steps=20)
    assert int(res.best_iteration) == 0 and float(res.params[0]) == 1.0
    last = optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(1.05), max_steps=20,
                    keep_best=False)
    assert abs(float(last.params[0])) > 1.0


@pytest.mark.parametrize("loop", ["scan", "python"])
def test_non_finite_objective_is_never_converged(loop):
    fn = lambda x, _: jnp.where(x[0] > 0.5, jnp.nan, (x[0] - 2.0) ** 2)  # noqa: E731
    res = optimize(fn, jnp.array([0.0]), None, optimizer=optax.sgd(0.1), max_steps=30,
                   loop=loop)
    assert not bool(res.converged) and int(res.stop_code) == 2
    assert "not finite" in res.message
    assert np.isfinite(float(res.value)) and float(res.params[0]) <= 0.5


@pytest.mark.parametrize("loop", ["scan", "python"])
def test_rtol_stops_early(loop):
    fn = lambda x, _: jnp.sum((x - 1.0) ** 2)  # noqa: E731
    res = optimize(fn, jnp.array([0.0]), None, optimizer=optax.sgd(0.4), max_steps=200,
                   rtol=1e-6, loop=loop)
    assert bool(res.converged) and int(res.stop_code) == 0
    assert int(res.iterations) < 60


def test_scan_loop_vmaps_over_problems():
    fn = lambda x, c: jnp.sum((x - c) ** 2)  # noqa: E731
    cs = jnp.array([[1.0], [2.0], [3.0]])
    run = jax.jit(jax.vmap(lambda c: optimize(fn, jnp.zeros(1), c, optimizer=optax.adam(0.2),
                                              max_steps=300)))
    res = run(cs)
    np.testing.assert_allclose(np.asarray(res.params), np.asarray(cs), atol=1e-3)
    one = optimize(fn, jnp.zeros(1), cs[1], optimizer=optax.adam(0.2), max_steps=300)
    np.testing.assert_allclose(np.asarray(res.params[1]), np.asarray(one.params), rtol=1e-12)


def test_progress_callback_and_bar(capsys):
    fn = lambda x, _: jnp.sum(x**2)  # noqa: E731
    seen = []
    optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(0.1), max_steps=10,
             loop="python", callback=lambda k, v: seen.append((k, v)))
    assert [k for k, _ in seen] == list(range(10))
    np.testing.assert_allclose([v for _, v in seen], [0.8 ** (2 * k) for k in range(10)],
                               rtol=1e-12)
    calls = []  # the package's progress convention: (done, total, message)
    optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(0.1), max_steps=10,
             loop="python", progress=lambda d, t, m: calls.append((d, t, m)),
             progress_every=3)
    assert [(d, t) for d, t, _ in calls] == [(1, 10), (4, 10), (7, 10), (10, 10)]
    assert calls[0][2].startswith("value 1")
    res = optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(0.1), max_steps=5,
                   loop="python", progress=True)
    assert int(res.iterations) == 5
    eager = optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(0.1), max_steps=5,
                     loop="python", jit=False)
    np.testing.assert_allclose(np.asarray(eager.params), np.asarray(res.params), rtol=1e-15)
    with pytest.raises(TypeError, match="progress"):
        optimize(fn, jnp.array([1.0]), None, optimizer=optax.sgd(0.1), max_steps=5,
                 loop="python", progress=3)


def test_bad_options_name_the_argument():
    fn = lambda x, _: jnp.sum(x**2)  # noqa: E731
    x0 = jnp.array([1.0])
    with pytest.raises(ValueError, match="max_steps"):
        optimize(fn, x0, optimizer=optax.sgd(0.1), max_steps=0)
    with pytest.raises(ValueError, match="rtol"):
        optimize(fn, x0, optimizer=optax.sgd(0.1), max_steps=5, rtol=float("nan"))
    with pytest.raises(TypeError, match="GradientTransformation"):
        optimize(fn, x0, optimizer="adam", max_steps=5)
    with pytest.raises(ValueError, match="loop"):
        optimize(fn, x0, optimizer=optax.sgd(0.1), max_steps=5, loop="while")
    with pytest.raises(ValueError, match="progress"):
        optimize(fn, x0, optimizer=optax.sgd(0.1), max_steps=5, progress=True)
