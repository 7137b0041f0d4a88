"""A differentiable solver for (neutral) delay-differential equations with one constant delay.

    y'(t) = f(t, y(t), y(t - tau), y'(t - tau), args),   t >= t0,
    y(t)  = phi(t),                                      t <= t0.

The delayed DERIVATIVE y'(t - tau) makes the equation NEUTRAL: delayed-position feedback on a
crane, f_trolley = f_o + k sin(phi(t - tau)) (dissertation (3.10)), puts the delayed sway
ACCELERATION into the trolley acceleration, so the crane closed loop is of this type.

This is the one hand-written integrator of jaxshape: diffrax (0.7) has no delay-equation
support (its DDE pull request was never merged), and neither optimistix nor lineax covers it.
Everything else (the dense history of an open-loop diffrax solve, the vector fields) plugs in.

Scheme (method of steps on a delay-locked grid)
------------------------------------------------
The step is locked to the delay, h = tau / N (N = ``steps_per_delay``, static). Then

* every delayed stage time of the classical RK4 step [t_n, t_n + h] (t_n - tau, t_n - tau + h/2,
  t_n - tau + h) falls on the stored grid of the previous delay interval, so no search and no
  cross-step interpolation is needed;
* the breakpoints t0 + k tau, where the derivative jump at switch-on (phi'(t0-) != y'(t0+))
  propagates forever in a neutral equation (it is never smoothed), are grid points, and the
  one-sided derivatives y'(t_n+) (the RK4 stage k1) and y'(t_{n+1}-) (f re-evaluated at the end
  of the step with the left-limit history) are stored separately. A stage never straddles a
  jump, so the order is not lost at the breakpoints;
* the delayed value at a half step is the cubic Hermite interpolant of the stored step, which
  is O(h^4); the delayed DERIVATIVE at a half step is NOT the Hermite derivative (only O(h^3),
  which would cost one order in the neutral term) but a stored evaluation of f at the Hermite
  midpoint, O(h^4) by induction over the delay intervals.

Five evaluations of f per step (k2, k3, k4, k5 = f at the step end from the left, k6 = f at
the Hermite midpoint; k1 is the previous step's k5 inside an interval, FSAL) plus one k1 per
delay interval (right-limit history); global error O(h^4) (tests/test_delay.py measures the order on
y' = -y(t - 1), closed form by the method of steps, and on a neutral problem with jumps).
The step depends smoothly on tau (h = tau / N, N fixed), so d/dtau is well defined.

Implementation: an outer `lax.scan` over delay intervals whose carry is the previous interval's
grid (N steps of values, one-sided derivatives and midpoint derivatives), and an inner
`lax.scan` over the N steps that reads that grid as its ``xs`` (the stages written out: under
vmap the per-operation overhead of a stage loop or a tableau matmul dominates the tiny state). No dynamic indexing, reverse-mode
memory O(number of steps); `jit`, `vmap` (over args, history, delay) and `grad` work unchanged.
"""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._x64 import concrete_values, require_x64
from ._roots import RESULTS

__all__ = ["DDESolution", "solve_delay", "hermite", "MAX_DELAY_STEPS"]


# Default step budget of `solve_delay` (about 10 s of a cheap vector field on the 2-core
# machine, ~200 MB of stored grid for an 8-state system).
MAX_DELAY_STEPS = 2**20


def _is_int(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_))


def hermite(y0, y1, f0, f1, h, s):
    """Cubic Hermite interpolant on one step of length h at fraction s in [0, 1]."""
    s2, s3 = s * s, s * s * s
    return ((2 * s3 - 3 * s2 + 1) * y0 + (s3 - 2 * s2 + s) * h * f0
            + (-2 * s3 + 3 * s2) * y1 + (s3 - s2) * h * f1)


class DDESolution(eqx.Module):
    """Solution of `solve_delay` on its delay-locked grid.

    - ``ts`` (M+1,): grid times t0 + k h, h = delay / steps_per_delay;
    - ``ys`` (M+1, n): the solution at ``ts``;
    - ``dys_right`` (M+1, n): y'(t_k+) (the last row: y'(t_M-));
    - ``dys_left`` (M+1, n): y'(t_k-) (the first row: the history's derivative at t0);
    - ``delay`` (`solve_multi_delay`: the (k,) delays), ``step``; ``result``:
      `RESULTS.successful` or `RESULTS.nonfinite`.

    ``evaluate(t)`` interpolates (cubic Hermite, same order as the scheme) inside [t0, t_M]
    (``derivative=True``: y'(t)); a concrete t outside (or NaN) is a ValueError, a traced
    one gives NaN there (no extrapolation).
    """

    ts: Float[Array, " M"]
    ys: Float[Array, "M n"]
    dys_right: Float[Array, "M n"]
    dys_left: Float[Array, "M n"]
    delay: Float[Array, ""]
    step: Float[Array, ""]
    result: RESULTS

    def evaluate(self, t, derivative: bool = False):
        t = jnp.asarray(t, dtype=float)
        # inside the grid, up to rounding of the end time
        slack = 1e-9 * self.step
        ct, c0, c1 = (concrete_values(x) for x in (t, self.ts[0], self.ts[-1]))
        if ct is not None and c0 is not None and c1 is not None:
            if not np.all((ct >= c0 - slack) & (ct <= c1 + slack)):
                raise ValueError(f"DDESolution.evaluate: t = {ct} is outside the solved "
                                 f"interval [{float(c0)}, {float(c1)}] s")
            return self._interpolate(t, derivative)
        inside = (t >= self.ts[0] - slack) & (t <= self.ts[-1] + slack)
        out = self._interpolate(t, derivative)
        mask = jnp.where(inside, 1.0, jnp.nan)
        return out * (mask[..., None] if self.ys.ndim > 1 else mask)

    def _interpolate(self, t, derivative):
        m = self.ts.shape[0] - 1
        k = jnp.clip(jnp.floor((t - self.ts[0]) / self.step).astype(int), 0, m - 1)
        s = (t - self.ts[k]) / self.step
        y0, y1 = self.ys[k], self.ys[k + 1]
        f0, f1 = self.dys_right[k], self.dys_left[k + 1]
        s_ = s[..., None] if self.ys.ndim > 1 else s
        if not derivative:
            return hermite(y0, y1, f0, f1, self.step, s_)
        h = self.step
        return ((6 * s_**2 - 6 * s_) * (y0 - y1) / h + (3 * s_**2 - 4 * s_ + 1) * f0
                + (3 * s_**2 - 2 * s_) * f1)


class _Constant(eqx.Module):
    """A constant history as a pytree (so a new value does not recompile)."""

    value: Array

    def __call__(self, t):
        return self.value + 0.0 * t


def _history_arrays(history, history_derivative, t0, h, n_per):
    """Sample the history on the grid of [t0 - tau, t0] (values, one-sided and mid derivatives)."""
    tj = t0 - n_per * h + h * jnp.arange(n_per + 1)
    tm = tj[:-1] + 0.5 * h
    if history_derivative is None:
        def dphi(t):
            return jax.jvp(history, (t,), (jnp.ones_like(t),))[1]
    else:
        dphi = history_derivative
    Y = jax.vmap(history)(tj)
    D = jax.vmap(dphi)(tj)
    FM = jax.vmap(dphi)(tm)
    return Y, D[:-1], D[1:], FM


# Extended RK4 tableau (rows k1..k6 of `_solve_core`): rows 1-3 the classical stages, row 4
# k5 = f at the new value y_{n+1} (its coefficients ARE the RK4 weights), row 5 k6 = f at the
# cubic Hermite midpoint (y_n + y_{n+1})/2 + h (k1 - k5)/8 written in the stages.
_A = np.array([
    [0, 0, 0, 0, 0, 0],
    [0.5, 0, 0, 0, 0, 0],
    [0, 0.5, 0, 0, 0, 0],
    [0, 0, 1, 0, 0, 0],
    [1 / 6, 1 / 3, 1 / 3, 1 / 6, 0, 0],
    [5 / 24, 1 / 6, 1 / 6, 1 / 12, -1 / 8, 0],
])
_C = np.array([0.0, 0.5, 0.5, 1.0, 1.0, 0.5])
# which stored delayed point each row uses: [Hermite midpoint, step end (left limit)]
_SEL = np.array([[0, 0], [1, 0], [1, 0], [0, 1], [0, 1], [1, 0]], dtype=float)


@eqx.filter_jit
def _solve_core(f, t0, delay, history, history_derivative, args, y0, n_per, n_int,
                unroll=1, stage_loop=False):
    h = delay / n_per
    Y, FP, FL, FMID = _history_arrays(history, history_derivative, t0, h, n_per)
    phi_dot_t0 = FL[-1]

    def mid(yd0, yd1, fd0, fd1):
        # cubic Hermite value of the stored step at its midpoint
        return 0.5 * (yd0 + yd1) + 0.125 * h * (fd0 - fd1)

    # The stages of one step, written out (no inner scan, no tableau matmul: under vmap the
    # state is tiny and per-operation overhead dominates). FSAL: k5 = f at the step end from
    # the LEFT equals the next step's k1 inside a delay interval (the stored delayed
    # derivatives there are one value, by induction), so a step evaluates f five times;
    # only the first step of each interval needs its own k1, with the RIGHT-limit history
    # (the derivative jump that a neutral equation carries to every t0 + k tau).
    def stages_unrolled(t, y, k1, ydm, yd1, fdm, fd1):
        k2 = f(t + 0.5 * h, y + (0.5 * h) * k1, ydm, fdm, args)
        k3 = f(t + 0.5 * h, y + (0.5 * h) * k2, ydm, fdm, args)
        k4 = f(t + h, y + h * k3, yd1, fd1, args)
        y1 = y + (h / 6.0) * (k1 + 2.0 * (k2 + k3) + k4)
        k5 = f(t + h, y1, yd1, fd1, args)
        # f at the Hermite midpoint (y + y1)/2 + h (k1 - k5)/8 (the stored mid derivative)
        k6 = f(t + 0.5 * h, 0.5 * (y + y1) + (0.125 * h) * (k1 - k5), ydm, fdm, args)
        return y1, k5, k6

    def stages_loop(t, y, k1, ydm, yd1, fdm, fd1):
        # the same five stages as one traced call of f in a scan over tableau rows: for an
        # expensive vector field (the four-bar's saddle-point solve) this compiles f once
        yds, fds = jnp.stack([ydm, yd1]), jnp.stack([fdm, fd1])

        def stage(ks, row):
            i, a, c, sel = row
            k = f(t + c * h, y + h * (a @ ks), sel @ yds, sel @ fds, args)
            return ks.at[i].set(k), None

        ks0 = jnp.zeros((6,) + y.shape, y.dtype).at[0].set(k1)
        ks, _ = jax.lax.scan(stage, ks0, (jnp.arange(1, 6), jnp.asarray(_A[1:]),
                                          jnp.asarray(_C[1:]), jnp.asarray(_SEL[1:])))
        y1 = y + h * (jnp.asarray(_A[4]) @ ks)
        return y1, ks[4], ks[5]

    stages = stages_loop if stage_loop else stages_unrolled

    def step(carry, xs):
        y, k1, n = carry
        yd0, yd1, fd0, fd1, fdm = xs
        t = t0 + n * h
        ydm = mid(yd0, yd1, fd0, fd1)
        y1, k5, k6 = stages(t, y, k1, ydm, yd1, fdm, fd1)
        return (y1, k5, n + 1), (y1, k1, k5, k6)

    def interval(carry, _):
        y_start, n, Y, FP, FL, FMID = carry
        k1 = f(t0 + n * h, y_start, Y[0], FP[0], args)
        _check_field_shape("solve_delay", k1, y_start)  # at trace time: free per call
        (y_end, _, n_end), (ys, fps, fls, fms) = jax.lax.scan(
            step, (y_start, k1, n), (Y[:-1], Y[1:], FP, FL, FMID), unroll=unroll)
        Ynew = jnp.concatenate([y_start[None], ys])
        return (y_end, n_end, Ynew, fps, fls, fms), (ys, fps, fls)

    init = (y0, jnp.asarray(0), Y, FP, FL, FMID)
    _, (ys, fps, fls) = jax.lax.scan(interval, init, None, length=n_int)
    nd = y0.shape[0]
    ys = jnp.concatenate([y0[None], ys.reshape(-1, nd)])
    fps = fps.reshape(-1, nd)
    fls = fls.reshape(-1, nd)
    dys_right = jnp.concatenate([fps, fls[-1:]])
    dys_left = jnp.concatenate([phi_dot_t0[None], fls])
    ts = t0 + h * jnp.arange(ys.shape[0])
    ok = jnp.all(jnp.isfinite(ys))
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.nonfinite)
    return DDESolution(ts=ts, ys=ys, dys_right=dys_right, dys_left=dys_left,
                       delay=jnp.asarray(delay), step=h, result=result)


def _is_bool(v):
    return isinstance(v, (bool, np.bool_))


def _as_float_array(value, what: str, name: str):
    """``value`` as a float array, or a TypeError naming the argument (a string, None...)."""
    try:
        return jnp.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: {what} must be a number or an array of numbers, got "
                        f"{value!r}") from exc


def _check_options(name: str, vector_field, steps_per_delay, max_steps, throw) -> None:
    """The options `solve_delay` and `solve_multi_delay` share (concrete Python values)."""
    require_x64(f"numerics.{name}")
    if not callable(vector_field):
        raise TypeError(f"{name}: vector_field must be callable, got "
                        f"{type(vector_field).__name__}")
    if not _is_int(steps_per_delay) or steps_per_delay < 2:
        raise ValueError(f"{name}: steps_per_delay must be an integer >= 2, got "
                         f"{steps_per_delay!r}")
    if not _is_int(max_steps) or max_steps < 1:
        raise ValueError(f"{name}: max_steps must be a positive integer, got {max_steps!r}")
    if not _is_bool(throw):
        raise TypeError(f"{name}: throw must be True or False, got {throw!r}")


def _check_t0(name: str, t0):
    t0 = _as_float_array(t0, "t0", name)
    c0 = concrete_values(t0)
    if c0 is not None and not (c0.ndim == 0 and np.isfinite(c0)):
        raise ValueError(f"{name}: t0 must be finite (a scalar time [s]), got {c0}")
    return t0, c0


def _span(name: str, t0_concrete, t1, shortest_delay: float) -> float:
    """(t1 - t0) / shortest delay for a concrete horizon, checked."""
    try:
        t1f = float(t1)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name}: t1 must be a number (the end time [s]) or None, got "
                        f"{t1!r}") from exc
    span = t1f - float(t0_concrete)
    if not (np.isfinite(span) and span > 0):
        raise ValueError(f"{name}: t1 must be finite and > t0, got t0={float(t0_concrete)}, "
                         f"t1={t1}")
    return span / shortest_delay


def _history(name: str, history, history_derivative, t0, throw: bool):
    """The history as a callable (a constant array becomes a pytree `_Constant`, so a new
    value does not recompile), its derivative (None: by `jax.jvp`), and phi(t0), checked:
    a 1-D state, and with ``throw`` finite when concrete (with ``throw=False`` a
    non-finite history is the solve's ``RESULTS.nonfinite``)."""
    if history_derivative is not None and not callable(history_derivative):
        raise TypeError(f"{name}: history_derivative must be a callable of the time (or "
                        f"None: by jax.jvp of the history), got "
                        f"{type(history_derivative).__name__}")
    if callable(history):
        hist = history
    else:
        hist = _Constant(_as_float_array(history, "history (a constant state)", name))
        if history_derivative is None:
            history_derivative = _Constant(jnp.zeros_like(hist.value))
    phi0 = jnp.asarray(hist(t0), dtype=float)
    if phi0.ndim != 1:
        raise ValueError(f"{name}: the state must be a 1-D array, the history returns "
                         f"shape {phi0.shape}")
    c = concrete_values(phi0)
    if throw and c is not None and not np.all(np.isfinite(c)):
        raise ValueError(f"{name}: history(t0) = {c.tolist()} is not finite")
    return hist, history_derivative, phi0


def _poison(sol: DDESolution, bad, t0=None) -> DDESolution:
    """A solution whose traced inputs were invalid (``bad``): every array NaN (also its
    gradients: a multiplicative mask, not a `where` that would give 0) and the code
    `RESULTS.invalid_input`. Where ``bad`` is False the arrays are unchanged bit for bit."""
    mask = jnp.where(bad, jnp.nan, 1.0)
    result = RESULTS.where(bad, RESULTS.invalid_input, sol.result)
    return DDESolution(ts=sol.ts * mask, ys=sol.ys * mask, dys_right=sol.dys_right * mask,
                       dys_left=sol.dys_left * mask, delay=sol.delay * mask,
                       step=sol.step * mask, result=result)


def _finish(name: str, sol: DDESolution, bad, throw: bool, what: str) -> DDESolution:
    """Invalid traced inputs and the non-finite check: ``throw=True`` raises (eagerly a
    RuntimeError, traced `equinox.error_if`); ``throw=False`` leaves the result code."""
    if bad is not None and not throw:
        return _poison(sol, bad)
    if throw:
        r = concrete_values(sol.result._value)
        if r is not None:
            if np.any(r != RESULTS.successful._value):
                raise RuntimeError(f"numerics.{name}: the solution became non-finite "
                                   "(unstable system or too large a step; pass "
                                   "throw=False to get the result code instead)")
        else:
            failed = sol.result != RESULTS.successful
            if bad is not None:  # one error per cause: the input's, else the solve's
                sol = eqx.error_if(sol, bad, f"numerics.{name}: {what}")
                failed = failed & ~bad
            sol = sol.result.error_if(sol, failed)
    return sol


def solve_delay(
    vector_field: Callable[[Any, Array, Array, Array, Any], Array],
    t0: float,
    t1: float | None,
    history: Callable[[Array], Array] | Array,
    delay: float | Array,
    args: Any = None,
    *,
    y0: Array | None = None,
    history_derivative: Callable[[Array], Array] | None = None,
    steps_per_delay: int = 32,
    n_intervals: int | None = None,
    unroll: int = 1,
    stage_loop: bool = False,
    match_tol: float = 1e-9,
    max_steps: int = MAX_DELAY_STEPS,
    throw: bool = True,
) -> DDESolution:
    """Integrate a (neutral) delay equation with one constant delay from t0 on.

    ``vector_field(t, y, y_delayed, dy_delayed, args) -> dy`` with ``y`` a 1-D array;
    ``y_delayed = y(t - delay)`` and ``dy_delayed = y'(t - delay)`` (the neutral term; ignore it
    for a retarded equation). ``history`` is phi(t) for t <= t0 (a callable of a scalar time, or
    a constant array); its derivative is taken by `jax.jvp` unless ``history_derivative`` is
    given (the derivative may differ from y'(t0+): the jump is handled exactly, see the module
    docstring). ``y0`` defaults to phi(t0); a given ``y0`` must equal phi(t0) (the solution is
    continuous at switch-on).

    The horizon is ``n_intervals`` delay intervals (static); by default ceil((t1 - t0) / delay),
    which needs a concrete delay (pass ``n_intervals`` to vmap or differentiate over the delay).
    ``steps_per_delay`` (static) sets h = delay / steps_per_delay; the error is O(h^4).
    ``unroll`` (static): `lax.scan` unrolling of the steps inside a delay interval (fewer loop
    iterations, longer compile; measured on the 256-gain benchmark batch: 1 -> 4 is ~12 %).
    ``stage_loop`` (static): trace the vector field once inside a scan over the stages
    instead of writing the stages out; compiles faster for an expensive vector field, runs
    slower for a cheap one under vmap (the written-out stages are the default).

    ``max_steps``: budget of steps (n_intervals x steps_per_delay, default
    `MAX_DELAY_STEPS` = 1,048,576; the solution stores every step): a larger grid is refused
    up front with its size in the message (a 20 s window at delay 1e-6 s would take minutes
    and 1e-12 s exhaust memory).

    Raises ValueError for a delay that is not finite and > 0, bad step counts, a grid over
    ``max_steps``, a non-finite history or one that does not match y0, or a vector field
    that does not return the state's shape (TypeError for a non-number, a non-callable or
    a non-bool flag). A traced delay or t0 (pass ``n_intervals``) is checked in the
    program: an invalid one raises through `equinox.error_if` with ``throw=True``; with
    ``throw=False`` that solve (that vmap lane) is all NaN, gradients included, with
    ``RESULTS.invalid_input``. A non-finite solution is ``RESULTS.nonfinite``.
    """
    _check_options("solve_delay", vector_field, steps_per_delay, max_steps, throw)
    if not _is_bool(stage_loop):
        raise TypeError(f"solve_delay: stage_loop must be True or False, got {stage_loop!r}")
    c = concrete_values(match_tol)
    if c is None or not (np.ndim(c) == 0 and np.isfinite(c) and c >= 0):
        raise ValueError(f"solve_delay: match_tol must be a finite number >= 0, got "
                         f"{match_tol!r}")
    delay = _as_float_array(delay, "delay", "solve_delay")
    if delay.ndim != 0:
        raise ValueError(f"solve_delay: delay must be a scalar (one constant delay [s]; "
                         f"several: solve_multi_delay), got shape {delay.shape}")
    t0, c0 = _check_t0("solve_delay", t0)
    d = concrete_values(delay)
    if d is not None and not np.all(np.isfinite(d) & (d > 0)):
        raise ValueError(f"solve_delay: delay must be finite and > 0 (a constant delay tau "
                         f"in seconds), got {d}")
    if n_intervals is None:
        if t1 is None or d is None or c0 is None:
            raise ValueError("solve_delay: n_intervals is required when t1 is None or the "
                             "delay / t0 is traced (the number of steps must be static)")
        ratio = _span("solve_delay", c0, t1, float(d))
        if ratio * steps_per_delay > max_steps:
            raise ValueError(
                f"solve_delay: the grid needs ceil((t1 - t0) / delay) x steps_per_delay = "
                f"{int(np.ceil(ratio))} x {steps_per_delay} steps (t1 - t0 = "
                f"{ratio * float(d):.6g} s, delay = {float(d):.6g} s), over the budget "
                f"max_steps = {max_steps} (pass a larger max_steps, a longer delay or fewer "
                "steps_per_delay)")
        n_intervals = int(np.ceil(ratio - 1e-12))
    if not _is_int(n_intervals) or n_intervals < 1:
        raise ValueError(f"solve_delay: n_intervals must be a positive integer, got "
                         f"{n_intervals!r}")
    if n_intervals * steps_per_delay > max_steps:
        raise ValueError(
            f"solve_delay: the grid needs n_intervals x steps_per_delay = {n_intervals} x "
            f"{steps_per_delay} = {n_intervals * steps_per_delay} steps, over the budget "
            f"max_steps = {max_steps} (pass a larger max_steps, a longer delay or fewer "
            "steps_per_delay)")
    if not _is_int(unroll) or not 1 <= unroll <= 10_000:
        raise ValueError(f"solve_delay: unroll must be an integer in [1, 10000], got "
                         f"{unroll!r}")

    hist, history_derivative, phi0 = _history("solve_delay", history, history_derivative, t0,
                                             throw)
    if y0 is None:
        y0 = phi0
    else:
        y0 = _as_float_array(y0, "y0", "solve_delay")
        a, b = concrete_values(y0), concrete_values(phi0)
        if y0.shape != phi0.shape:
            raise ValueError(f"solve_delay: y0 has shape {y0.shape} but history(t0) has "
                             f"shape {phi0.shape}")
        if a is not None and b is not None:
            gap = np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b)))
            if gap > match_tol:
                raise ValueError(
                    "solve_delay: the history does not match the initial state: history(t0) "
                    f"= {b.tolist()}, y0 = {a.tolist()} (the solution must be continuous "
                    "at switch-on; pass y0=None to start from history(t0))")
    # Traced delay / t0 (vmap, grad over them): checked in the program. A bad lane is NaN
    # with `RESULTS.invalid_input` (throw=False) or an error naming the argument.
    bad = None
    if d is None or c0 is None:
        bad = ~(jnp.isfinite(delay) & (delay > 0)) | ~jnp.isfinite(t0)
    sol = _solve_core(vector_field, t0, delay, hist, history_derivative, args, y0,
                      int(steps_per_delay), int(n_intervals), int(unroll), bool(stage_loop))
    return _finish("solve_delay", sol, bad, throw,
                   "delay must be finite and > 0 [s] and t0 finite")


def _check_field_shape(name, dy, y) -> None:
    """vector_field must return dy/dt of the state's shape (checked while tracing the
    solve, so a compiled call pays nothing)."""
    shape = getattr(dy, "shape", None)
    if shape != y.shape:
        raise ValueError(f"{name}: vector_field returns shape {shape}, but the state has "
                         f"shape {y.shape} (it must return dy/dt of the state's shape)")
