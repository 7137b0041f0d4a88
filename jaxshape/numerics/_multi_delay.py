"""Delay-differential equations with several constant delays (retarded or neutral).

    y'(t) = f(t, y(t), [y(t - tau_j)]_j, [y'(t - tau_j)]_j, args),   t >= t0,
    y(t)  = phi(t),                                                  t <= t0.

Written by hand, like `solve_delay` (one delay): diffrax (0.7) has no delay-equation solver.
The scheme is `solve_delay`'s method of steps (classical RK4 on a delay-locked grid, the
delayed values at a half step by the cubic Hermite interpolant, the delayed derivatives at
a half step by stored evaluations of f at that interpolant, one-sided derivatives at the
grid points), generalised to k commensurate delays: the step h = min(tau) / N divides every
delay, tau_j = m_j h (m_j integers), so every delayed stage time falls on the stored grid and
every breakpoint t0 + sum_j n_j tau_j (where y' jumps for ever in a neutral equation, and
y'', y''', ... jump in a retarded one) is a grid point. No stage straddles a jump: global
error O(h^4), as with one delay (tests/test_delay.py measures the order on
y' = -a y(t - 1) - b y(t - 2) and on a neutral problem, both against exact piecewise
polynomials).

Every step evaluates f six times (k1 with the right-limit delayed derivatives: with several
delays the derivative jumps fall inside delay intervals, so `solve_delay`'s first-same-as-last
reuse does not apply). Loop structure: an outer `lax.scan` over blocks of L = min(m_j) steps
whose carry is a window of the last M = max(m_j) steps (values, one-sided and midpoint
derivatives); a step of the block reads delay j's data at the window offset M - m_j, so the
inner `lax.scan` over the block reads static slices (no dynamic indexing; reverse-mode
memory O(steps x M / L)). `jit`, `vmap` and `grad` (over args, history, and the delays
scaled together with ``delay_steps``) work unchanged.
"""

from collections.abc import Callable, Sequence
from fractions import Fraction
from math import lcm
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._x64 import concrete_values
from ._delay import (MAX_DELAY_STEPS, _as_float_array, _check_field_shape, _check_options,
                     _check_t0, _finish, _history, _history_arrays, _span,
                     _is_int, DDESolution)
from ._roots import RESULTS


def _grid(delays_c, steps_per_delay):
    """Integer multiples m_j = tau_j / h for h = min(tau) / steps_per_delay (concrete)."""
    h = float(np.min(delays_c)) / steps_per_delay
    ratio = np.asarray(delays_c, float) / h
    m = np.rint(ratio).astype(int)
    bad = np.abs(ratio - m) > 1e-9 * np.maximum(m, 1)
    if np.any(bad):
        q = lcm(*(Fraction(float(r)).limit_denominator(1000).denominator
                  for r in np.asarray(delays_c) / np.min(delays_c)))
        n_ok = q * -(-steps_per_delay // q)
        raise ValueError(
            f"solve_multi_delay: the delays {np.asarray(delays_c).tolist()} s are not integer "
            f"multiples of the step h = min(delays) / steps_per_delay = {h:.6g} s "
            f"(delays / h = {ratio.tolist()}); the grid must be delay-locked: pass "
            f"steps_per_delay={n_ok} (a multiple of {q}) if the delays are commensurate, "
            "or round the delays")
    return tuple(int(v) for v in m)


@eqx.filter_jit
def _multi_core(f, t0, h, delays, history, history_derivative, args, y0, m, n_blocks):
    M, L = max(m), min(m)
    # window of the M steps before t0: starts, ends, d/dt at start (right), end (left), mid
    Y, FP, FL, FMID = _history_arrays(history, history_derivative, t0, h, M)
    window = (Y[:-1], Y[1:], FP, FL, FMID)
    offs = [M - mj for mj in m]

    def delayed(arr):  # (M, n) window -> (L, k, n): delay j's data for each step of a block
        return jnp.stack([arr[o:o + L] for o in offs], axis=1)

    def step(carry, xs):
        y, n = carry
        ys0, ys1, fps, fls, fms = xs  # (k, n) each
        t = t0 + n * h
        ymid = 0.5 * (ys0 + ys1) + 0.125 * h * (fps - fls)
        k1 = f(t, y, ys0, fps, args)
        _check_field_shape("solve_multi_delay", k1, y)  # at trace time: free per call
        k2 = f(t + 0.5 * h, y + (0.5 * h) * k1, ymid, fms, args)
        k3 = f(t + 0.5 * h, y + (0.5 * h) * k2, ymid, fms, args)
        k4 = f(t + h, y + h * k3, ys1, fls, args)
        y1 = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        k5 = f(t + h, y1, ys1, fls, args)
        k6 = f(t + 0.5 * h, 0.5 * (y + y1) + (0.125 * h) * (k1 - k5), ymid, fms, args)
        return (y1, n + 1), (y, y1, k1, k5, k6)

    def block(carry, _):
        y, n, win = carry
        (y_end, n_end), out = jax.lax.scan(step, (y, n), tuple(delayed(a) for a in win))
        win = tuple(jnp.concatenate([a, b])[L:] for a, b in zip(win, out))
        return (y_end, n_end, win), (out[1], out[2], out[3])

    _, (ys, fps, fls) = jax.lax.scan(block, (y0, jnp.asarray(0), window), None,
                                     length=n_blocks)
    nd = y0.shape[0]
    ys = jnp.concatenate([y0[None], ys.reshape(-1, nd)])
    fps, fls = fps.reshape(-1, nd), fls.reshape(-1, nd)
    ok = jnp.all(jnp.isfinite(ys))
    return DDESolution(ts=t0 + h * jnp.arange(ys.shape[0]), ys=ys,
                       dys_right=jnp.concatenate([fps, fls[-1:]]),
                       dys_left=jnp.concatenate([FL[-1][None], fls]),
                       delay=delays, step=h,
                       result=RESULTS.where(ok, RESULTS.successful, RESULTS.nonfinite))


def solve_multi_delay(
    vector_field: Callable[[Any, Array, Array, Array, Any], Array],
    t0: float,
    t1: float | None,
    history: Callable[[Array], Array] | Array,
    delays: Sequence[float] | Array,
    args: Any = None,
    *,
    history_derivative: Callable[[Array], Array] | None = None,
    steps_per_delay: int = 32,
    delay_steps: Sequence[int] | None = None,
    n_blocks: int | None = None,
    max_steps: int = MAX_DELAY_STEPS,
    throw: bool = True,
) -> DDESolution:
    """Integrate a (neutral) delay equation with k constant delays [s] from t0 [s] on.

    ``vector_field(t, y, y_delayed, dy_delayed, args) -> dy``: ``y`` is the state (1-D,
    n), ``y_delayed`` and ``dy_delayed`` are (k, n) arrays whose row j is y(t - tau_j) and
    y'(t - tau_j) (the neutral terms; ignore them for a retarded equation). ``history``
    is phi(t) for t <= t0 (a callable of a scalar time, or a constant array; its derivative
    by `jax.jvp` unless ``history_derivative`` is given; y'(t0+) may differ from phi'(t0-):
    the jump is kept exactly). The solution starts at y(t0) = phi(t0).

    Method of steps by hand (diffrax has no delay solver): classical RK4 on a grid locked to
    every delay, global error O(h^4) also with neutral terms; see the module docstring.
    The step is h = min(delays) / ``steps_per_delay`` and must divide every delay (else a
    ValueError suggests a ``steps_per_delay`` that works for commensurate delays).
    Traced delays (vmap, grad over the delays) need ``delay_steps`` = the static integers
    m_j = tau_j / h (then h = tau_0 / m_0, and the delays may only change together, in
    proportion) and ``n_blocks``. The horizon is ``n_blocks`` x min(delays); by default
    ceil((t1 - t0) / min(delays)). Returns a `DDESolution` (``delay`` is the delays array).
    With one delay it is the same scheme as `solve_delay` (agreement to rounding).

    Raises ValueError for delays that are not finite and > 0 or not multiples of h, bad
    step counts, a grid over ``max_steps``, a non-finite history; traced delays are checked
    in the program: an error through `equinox.error_if` with ``throw=True``, else that
    solve (vmap lane) is NaN, gradients included, with ``RESULTS.invalid_input``. A
    non-finite solution raises RuntimeError, or is ``RESULTS.nonfinite`` with
    ``throw=False``.
    """
    name = "solve_multi_delay"
    _check_options(name, vector_field, steps_per_delay, max_steps, throw)
    delays = _as_float_array(delays, "delays", name)
    if delays.ndim != 1 or delays.shape[0] < 1:
        raise ValueError(f"solve_multi_delay: delays must be a 1-D sequence of k >= 1 delays "
                         f"[s], got shape {delays.shape}")
    t0, c0 = _check_t0(name, t0)
    d = concrete_values(delays)
    if d is not None and not np.all(np.isfinite(d) & (d > 0)):
        raise ValueError(f"solve_multi_delay: delays must be finite and > 0 (constant delays "
                         f"in seconds), got {d.tolist()}")
    if delay_steps is None:
        if d is None:
            raise ValueError("solve_multi_delay: traced delays need delay_steps (the static "
                             "integers tau_j / h) and n_blocks")
        m = _grid(d, steps_per_delay)
    else:
        m = tuple(delay_steps)
        if len(m) != delays.shape[0] or not all(_is_int(v) and v >= 1 for v in m):
            raise ValueError(f"solve_multi_delay: delay_steps must be {delays.shape[0]} "
                             f"positive integers (one per delay), got {delay_steps!r}")
        m = tuple(int(v) for v in m)
    h = delays[0] / m[0]
    # the grid is locked to every delay: tau_j = m_j h (checked also when traced)
    mis = jnp.abs(delays - h * jnp.asarray(m, float)) > 1e-9 * jnp.abs(delays)
    bad = ~jnp.all(jnp.isfinite(delays) & (delays > 0)) | jnp.any(mis) | ~jnp.isfinite(t0)
    if d is not None and c0 is not None:
        if bool(bad):
            raise ValueError(f"solve_multi_delay: delays {d.tolist()} are not "
                             f"delay_steps {list(m)} times one step h = delays[0] / "
                             f"delay_steps[0]")
        bad = None
    L = min(m)
    if n_blocks is None:
        if t1 is None or d is None or c0 is None:
            raise ValueError("solve_multi_delay: n_blocks is required when t1 is None or the "
                             "delays / t0 are traced (the number of steps must be static)")
        ratio = _span(name, c0, t1, float(np.min(d)))
        if ratio * L > max_steps:
            raise ValueError(f"solve_multi_delay: the grid needs {int(np.ceil(ratio))} x {L} "
                             f"steps, over the budget max_steps = {max_steps}")
        n_blocks = int(np.ceil(ratio - 1e-12))
    if not _is_int(n_blocks) or n_blocks < 1:
        raise ValueError(f"solve_multi_delay: n_blocks must be a positive integer, got "
                         f"{n_blocks!r}")
    if n_blocks * L > max_steps:
        raise ValueError(f"solve_multi_delay: the grid needs n_blocks x min(delay_steps) = "
                         f"{n_blocks} x {L} = {n_blocks * L} steps, over the budget "
                         f"max_steps = {max_steps}")
    hist, history_derivative, y0 = _history(name, history, history_derivative, t0, throw)
    sol = _multi_core(vector_field, t0, h, delays, hist, history_derivative, args, y0, m,
                      int(n_blocks))
    return _finish(name, sol, bad, throw, "delays must be finite, > 0 and equal "
                   "delay_steps x one common step, and t0 finite")
