"""Taylor coefficients of a function by automatic differentiation.

For ``f: R^n -> R^m`` about ``x0``,

    f(x0 + h) = sum_k  T_k[:, i1..ik] h_i1 ... h_ik  + O(|h|^(K+1)),   T_k = D^k f(x0) / k!

with ``T_k`` the k-th derivative tensor (symmetric in its last k axes) divided by k!.
The tensors come from nested `jax.jacfwd` (forward mode over forward mode is the cheapest
nesting for the small n of a lumped model; `jax.experimental.jet` gives only directional
series, and the mixed coefficients of (8.2) need the full tensor).

`monomial_coefficients` rewrites the tensors as coefficients of the monomials
h_1^e_1 ... h_n^e_n, which is the form of the dissertation's alpha_ij in (8.2):

    coefficient(e) = D^|e| f(x0)[sorted index list of e] / (e_1! ... e_n!).
"""

import itertools
import math
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np


_MAX_ORDER = 8  # nested forward-mode passes: 2^order tangent combinations to compile


def _check_order(order):
    if isinstance(order, bool) or not isinstance(order, (int, np.integer)) \
            or not 0 <= order <= _MAX_ORDER:
        raise ValueError(f"order = {order!r} is invalid: must be an integer in "
                         f"[0, {_MAX_ORDER}]")


def _check_x0(x0):
    if jnp.ndim(x0) != 1 or jnp.shape(x0)[0] < 1:
        raise ValueError(f"x0: expected a 1-D point, got shape {jnp.shape(x0)}")


def taylor_tensors(fn: Callable, x0, order: int, *args) -> list:
    """``[T_0, T_1, ..., T_order]`` with ``T_k = D^k fn(x0) / k!`` (derivatives in x only).

    ``fn(x, *args)`` maps a 1-D array to an array; ``T_k`` has shape ``out + (n,) * k``.
    Works under jit/vmap/grad (it is plain nested forward-mode autodiff).
    """
    _check_order(order)
    x0 = jnp.asarray(x0)
    tensors = []
    g = lambda x: fn(x, *args)  # noqa: E731
    for k in range(order + 1):
        tensors.append(g(x0) / math.factorial(k))
        g = jax.jacfwd(g)
    return tensors


def taylor_eval(tensors: list, h):
    """Evaluate the truncated series ``sum_k T_k h^k`` at the offset ``h``."""
    h = jnp.asarray(h)
    out = tensors[0]
    for k, t in enumerate(tensors[1:], start=1):
        term = t
        for _ in range(k):
            term = term @ h
        out = out + term
    return out


def monomial_coefficients(fn: Callable, x0, order: int, *args) -> dict:
    """Coefficients of the monomials ``prod_i h_i^e_i`` (``|e| <= order``) of fn's series.

    Returns ``{e: coefficient}`` with ``e`` a tuple of n exponents; each coefficient has
    fn's output shape. ``taylor_eval`` of the tensors and the sum over monomials agree.
    """
    _check_x0(x0)
    tensors = taylor_tensors(fn, x0, order, *args)
    n = jnp.asarray(x0).shape[0]
    out = {}
    for k, t in enumerate(tensors):
        for idx in itertools.combinations_with_replacement(range(n), k):
            e = tuple(idx.count(i) for i in range(n))
            # k!/prod(e!) orderings of idx contribute equally to T_k h^k.
            mult = math.factorial(k) / math.prod(math.factorial(a) for a in e)
            out[e] = t[(Ellipsis,) + idx] * mult
    return out


def _monomials_of_degree(n: int, k: int) -> list:
    return [tuple(idx.count(i) for i in range(n))
            for idx in itertools.combinations_with_replacement(range(n), k)]


def monomial_coefficients_jet(fn: Callable, x0, order: int, *args) -> dict:
    """Same as `monomial_coefficients`, by Taylor-mode autodiff (`jax.experimental.jet`).

    One jet of order ``order`` along each of a fixed set of directions d gives every
    directional derivative D^k f(x0)[d, ..., d] = ``sum_{|e| = k} k! c_e d^e``; the c_e follow by least squares over the
    directions (polarization). Far cheaper to compile than ``order`` nested `jax.jacfwd`
    (one pass instead of 2^order tangent combinations), but jet has no rule for loops
    (``scan``/``while``): ``fn`` must be loop-free.
    """
    from jax.experimental import jet

    _check_order(order)
    if order < 1:
        raise ValueError(f"order = {order!r} is invalid: the jet version needs order >= 1")
    _check_x0(x0)
    x0 = jnp.asarray(x0)
    n = x0.shape[0]
    g = lambda x: fn(x, *args)  # noqa: E731
    n_dir = 2 * max(len(_monomials_of_degree(n, k)) for k in range(order + 1)) + 1
    rng = np.random.default_rng(0)
    dirs = rng.standard_normal((n_dir, n))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    zeros = [jnp.zeros(n)] * (order - 1)

    def one(d):
        _, ser = jet.jet(g, (x0,), ((d, *zeros),))
        return jnp.stack(ser)

    if order == 0:
        f0 = g(x0)
        return {tuple([0] * n): f0}
    f0 = g(x0)
    series = jax.vmap(one)(jnp.asarray(dirs))  # (n_dir, order, *out)
    out = {tuple([0] * n): f0}
    for k in range(1, order + 1):
        mons = _monomials_of_degree(n, k)
        # D^k f[d^k] = k! sum_e c_e d^e
        A = np.array([[math.factorial(k) * np.prod(d**np.array(e)) for e in mons]
                      for d in dirs])
        pinv = jnp.asarray(np.linalg.pinv(A))
        y = series[:, k - 1]
        c = jnp.tensordot(pinv, y, axes=1)
        for i, e in enumerate(mons):
            out[e] = c[i]
    return out
