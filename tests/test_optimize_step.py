"""numerics.optimize(jit="step"): one compiled program per iteration (value, gradient,
update, projection), bitwise the hand-written loop whose step is one `jax.jit`; the scan
loop bitwise a plain `lax.scan` of the same update (issue 15: the robust crane loops run
on the driver with their former values)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxshape.numerics import box_projection, optimize


def _rosen(x, args):
    a, b = args
    return (a - x[0]) ** 2 + b * (x[1] - x[0] ** 2) ** 2, x[0] * x[1]


_OPT = optax.adam(optax.cosine_decay_schedule(0.05, 40, alpha=0.05), b2=0.9)
_PROJ = box_projection(jnp.array([-2.0, -2.0]), jnp.array([2.0, 1.2]))


@eqx.filter_jit
def _hand_step(x, state, args):
    # a hand-written loop's step: value, gradient and the projected update in one jit
    (v, aux), g = jax.value_and_grad(_rosen, has_aux=True)(x, args)
    upd, state = _OPT.update(g, state, x)
    return v, aux, _PROJ(optax.apply_updates(x, upd)), state


def test_step_program_is_bitwise_the_hand_written_jitted_step():
    x0, args = jnp.array([-1.0, 1.5]), (1.0, 5.0)
    res = optimize(_rosen, x0, args, optimizer=_OPT, max_steps=40, has_aux=True,
                   projection=_PROJ, loop="python", jit="step", keep_best=False)
    x, state, vals, auxes = _PROJ(x0), _OPT.init(_PROJ(x0)), [], []
    for _ in range(40):
        v, aux, x_new, state = _hand_step(x, state, args)
        vals.append(float(v))
        auxes.append(float(aux))
        x = x_new
    np.testing.assert_array_equal(np.asarray(res.history["value"]), np.asarray(vals))
    np.testing.assert_array_equal(np.asarray(res.history["aux"]), np.asarray(auxes))
    # and the same optimization as the two-program loop to rounding
    ref = optimize(_rosen, x0, args, optimizer=_OPT, max_steps=40, has_aux=True,
                   projection=_PROJ, loop="python", keep_best=False)
    np.testing.assert_allclose(np.asarray(res.history["value"]),
                               np.asarray(ref.history["value"]), rtol=1e-9, atol=1e-14)


def test_scan_is_bitwise_a_plain_scan_of_the_update():
    x0, args = jnp.array([-1.0, 1.5]), (1.0, 5.0)
    res = optimize(_rosen, x0, args, optimizer=_OPT, max_steps=40, has_aux=True,
                   keep_best=False)

    @jax.jit
    def plain(x0):
        def body(carry, _):
            x, st = carry
            (v, aux), g = jax.value_and_grad(_rosen, has_aux=True)(x, args)
            upd, st = _OPT.update(g, st, x)
            return (optax.apply_updates(x, upd), st), v
        return jax.lax.scan(body, (x0, _OPT.init(x0)), jnp.arange(40))[1]

    np.testing.assert_array_equal(np.asarray(res.history["value"]), np.asarray(plain(x0)))


def test_step_stops_at_a_non_finite_objective_and_rejects_bad_jit():
    def f(x, args):
        return jnp.where(x[0] > 0.3, jnp.nan, jnp.sum((x - 1.0) ** 2))

    res = optimize(f, jnp.array([0.0, 0.0]), None, optimizer=optax.sgd(0.1),
                   max_steps=20, loop="python", jit="step")
    assert int(res.stop_code) == 2 and not bool(res.converged)
    assert np.all(np.asarray(res.params) <= 0.3)
    with pytest.raises(TypeError, match="jit"):
        optimize(f, jnp.zeros(2), None, optimizer=optax.sgd(0.1), max_steps=2,
                 loop="python", jit="fused")
