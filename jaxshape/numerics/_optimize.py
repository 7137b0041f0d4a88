"""One gradient-descent driver over optax for every design loop of jaxshape.

`optimize` runs an optax `GradientTransformation` on a scalar objective: optional
projection onto a feasible set after each step (box bounds through `box_projection`),
best-so-far tracking, a per-step history of the objective and its auxiliary outputs,
stopping on a small relative change of the objective, progress (the package's convention:
a tqdm bar, or ``progress(done, total, message)``) and a per-step ``callback(step,
value)``. It returns one `OptimizeResult` Module.

Two loops, the same iteration:

- ``loop="scan"`` (default): the whole run is one `jax.lax.scan` (a fixed number of steps,
  stopping by freezing the iterate), so it composes with `jit` and `vmap` (e.g. one
  vmapped run per constraint margin);
- ``loop="python"``: one compiled step per iteration called from Python, so the run can
  show progress, stop early for real, and use an objective that is not traceable end to
  end (e.g. a mean over samples evaluated one compiled call each).

The step is the standard optax one::

    value, grad = value_and_grad(fn)(x, args)
    updates, state = optimizer.update(grad, state, x)
    x = projection(optax.apply_updates(x, updates))

and the best iterate is the one with the lowest finite objective (evaluated before its
update), so the returned parameters are never worse than any visited point.
"""

import math
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, PyTree

from .._progress import Progress, check_progress
from ._x64 import concrete_values, require_x64

__all__ = ["OptimizeResult", "optimize", "box_projection"]


class OptimizeResult(eqx.Module):
    """The outcome of `optimize`.

    - ``params``: the best parameters found (lowest finite objective over the visited
      iterates; with ``keep_best=False``, the last iterate);
    - ``value``: the objective at ``params``; ``aux``: its auxiliary output (``has_aux``);
    - ``history``: ``{"value": (steps,), "aux": pytree of (steps, ...)}``, one entry per
      evaluated step (entries after an early stop repeat the frozen iterate in the scan
      loop, and are absent in the Python loop);
    - ``iterations``: steps evaluated; ``best_iteration``: the step of ``params``;
    - ``converged``: True if the relative change of the objective fell below ``rtol``
      (or ``rtol`` was None and the run completed ``max_steps`` finite steps);
    - ``message``: why the run stopped (a string; per lane a code in ``stop_code``:
      0 converged, 1 ran all steps, 2 non-finite objective).
    """

    params: PyTree
    value: Array
    aux: Any
    history: dict
    iterations: Array
    best_iteration: Array
    converged: Array
    stop_code: Array

    @property
    def message(self) -> str:
        codes = np.atleast_1d(np.asarray(self.stop_code))
        text = {0: "converged (relative change of the objective below rtol)",
                1: "completed max_steps",
                2: "stopped: the objective or its gradient is not finite"}
        return "; ".join(sorted({text[int(c)] for c in codes}))

    def __repr__(self) -> str:
        try:
            v = np.asarray(self.value)
            it = np.asarray(self.iterations)
            vs = f"{float(v):.6g}" if v.ndim == 0 else f"array{tuple(v.shape)}"
            its = f"{int(it)}" if it.ndim == 0 else f"array{tuple(it.shape)}"
            return f"OptimizeResult(value={vs}, iterations={its}, message={self.message!r})"
        except Exception:  # traced: fall back to the Module repr
            return eqx.Module.__repr__(self)


def box_projection(lower: PyTree, upper: PyTree) -> Callable[[PyTree], PyTree]:
    """A projection onto the box ``lower <= x <= upper`` (leafwise clip), for
    ``optimize(projection=...)``. ``lower``/``upper`` have the structure of the parameters
    (or are scalars).

    Raises ValueError for a NaN bound or a lower bound above the upper one (concrete
    bounds), and, when the projection is applied, for bounds that are neither of the
    parameters' structure nor one array broadcasting to every leaf."""
    for name, b in (("lower", lower), ("upper", upper)):
        for leaf in jax.tree_util.tree_leaves(b):
            v = concrete_values(leaf)
            if v is not None and np.any(np.isnan(np.asarray(v, dtype=float))):
                raise ValueError(f"box_projection: {name} = {b!r} has a NaN bound")
    if jax.tree_util.tree_structure(lower) == jax.tree_util.tree_structure(upper):
        for lo_, hi_ in zip(jax.tree_util.tree_leaves(lower), jax.tree_util.tree_leaves(upper)):
            a, b = concrete_values(lo_), concrete_values(hi_)
            if a is not None and b is not None and np.any(np.asarray(a, float) >
                                                          np.asarray(b, float)):
                raise ValueError(f"box_projection: lower = {lower!r} exceeds upper = "
                                 f"{upper!r} (lower <= upper is required)")

    def bound(name, b, x):
        if jax.tree_util.tree_structure(b) == jax.tree_util.tree_structure(x):
            return jax.tree_util.tree_map(lambda a, c: jnp.broadcast_to(c, jnp.shape(a)), x, b)
        try:  # one array (or scalar) broadcast to every leaf
            return jax.tree_util.tree_map(lambda a: jnp.broadcast_to(jnp.asarray(b),
                                                                     jnp.shape(a)), x)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"box_projection: {name} (structure "
                             f"{jax.tree_util.tree_structure(b)}) is neither of the "
                             f"parameters' structure {jax.tree_util.tree_structure(x)} nor "
                             "one array that broadcasts to every leaf") from exc

    def project(x):
        return jax.tree_util.tree_map(jnp.clip, x, bound("lower", lower, x),
                                      bound("upper", upper, x))

    return project


def _check_options(max_steps, rtol, optimizer, loop):
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
            or max_steps < 1:
        raise ValueError(f"optimize: max_steps = {max_steps!r} is invalid: must be an "
                         "integer >= 1")
    if rtol is not None:
        r = concrete_values(rtol)
        if r is None or not (np.ndim(r) == 0 and math.isfinite(float(r)) and float(r) >= 0):
            raise ValueError(f"optimize: rtol = {rtol!r} is invalid: must be None or a "
                             "finite number >= 0")
    if not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"optimize: optimizer must be an optax.GradientTransformation, got "
                        f"{type(optimizer).__name__}")
    if loop not in ("scan", "python"):
        raise ValueError(f"optimize: loop = {loop!r}: must be 'scan' or 'python'")


def _check_callables(fn, projection, value_and_grad, has_aux, keep_best):
    if value_and_grad is None and not callable(fn):
        raise TypeError(f"optimize: fn must be callable, got {type(fn).__name__}")
    for name, f in (("projection", projection), ("value_and_grad", value_and_grad)):
        if f is not None and not callable(f):
            raise TypeError(f"optimize: {name} must be callable or None, got "
                            f"{type(f).__name__}")
    for name, flag in (("has_aux", has_aux), ("keep_best", keep_best)):
        if not isinstance(flag, (bool, np.bool_)):
            raise TypeError(f"optimize: {name} = {flag!r}: must be True or False")


def _finite_tree(tree) -> Array:
    leaves = [jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)
              if jnp.issubdtype(jnp.result_type(x), jnp.inexact)]
    return jnp.all(jnp.stack(leaves)) if leaves else jnp.asarray(True)


def optimize(
    fn: Callable[..., Any],
    x0: PyTree,
    args: Any = None,
    *,
    optimizer: optax.GradientTransformation,
    max_steps: int,
    projection: Callable[[PyTree], PyTree] | None = None,
    has_aux: bool = False,
    value_and_grad: Callable[[PyTree, Any], Any] | None = None,
    rtol: float | None = None,
    keep_best: bool = True,
    loop: str = "scan",
    progress: bool | Callable[[int, int | None, str], Any] | None = False,
    progress_every: int = 1,
    callback: Callable[[int, float], Any] | None = None,
    jit: bool = True,
    description: str = "optimize",
) -> OptimizeResult:
    """Minimise the scalar ``fn(x, args)`` (``-> value`` or ``(value, aux)`` with
    ``has_aux``) from ``x0`` with the optax ``optimizer`` for at most ``max_steps`` steps.

    - ``projection``: applied to the iterate after every update (e.g. `box_projection`,
      or a map onto a feasible set); ``x0`` is projected first.
    - ``value_and_grad``: replaces ``jax.value_and_grad(fn, has_aux=has_aux)`` (a caller
      that averages compiled per-sample gradients, say); same return convention.
    - ``rtol``: stop when |f_k - f_{k-1}| <= rtol |f_k| (None: run all steps).
    - ``keep_best``: return the best visited iterate (default) or the last.
    - ``loop``: ``"scan"`` (jit/vmap-able, fixed step count) or ``"python"`` (real early
      stop, progress).
    - ``progress`` (Python loop only; under ``loop="scan"`` it is rejected): True shows a
      tqdm bar (titled ``description``) with the objective; a callable gets
      ``(done, total, message)`` every ``progress_every`` steps (the package's progress
      convention, `jaxshape._progress`), the message ``"value <objective>"``.
    - ``callback(step, value)``: called after every evaluation with the step index and the
      objective as a float (Python loop only), e.g. for a caller's own logging.
    - ``jit``: with ``loop="python"``, compile the value-and-gradient and the update
      (default, two programs); ``"step"`` compiles value, gradient, update and projection
      as one program per iteration (the arithmetic of a hand-written loop whose step is one
      ``jax.jit``: XLA contracts and fuses across the program, so the rounding differs
      from two programs by ulps); False calls ``value_and_grad`` as given (a caller that
      compiles its own per-sample functions) and applies the update op by op.

    A non-finite objective or gradient stops the run (``stop_code`` 2) and keeps the best
    finite iterate; it is never reported as converged.
    """
    require_x64("numerics.optimize")
    _check_options(max_steps, rtol, optimizer, loop)
    _check_callables(fn, projection, value_and_grad, has_aux, keep_best)
    check_progress(progress, "optimize")
    if progress and loop == "scan":
        raise ValueError("optimize: progress needs loop='python' (a scan loop is one "
                         "compiled call)")
    if callback is not None and (loop == "scan" or not callable(callback)):
        raise ValueError("optimize: callback must be a callable and needs loop='python'")
    if not (isinstance(jit, bool) or (isinstance(jit, str) and jit == "step")):
        raise TypeError(f"optimize: jit = {jit!r}: must be True, False or 'step'")
    if isinstance(progress_every, bool) or not isinstance(progress_every, int) \
            or progress_every < 1:
        raise ValueError(f"optimize: progress_every = {progress_every!r}: must be an "
                         "integer >= 1")
    project = (lambda x: x) if projection is None else projection
    vg = value_and_grad if value_and_grad is not None else \
        jax.value_and_grad(fn, has_aux=has_aux)
    rt = None if rtol is None else float(rtol)

    def split(out):
        (val, aux), g = (out if has_aux else ((out[0], None), out[1]))
        return val, aux, g

    x0 = project(x0)
    if loop == "scan":
        return _scan(vg, split, x0, args, optimizer, max_steps, project, rt, keep_best)
    return _python(vg, bool(has_aux), x0, args, optimizer, max_steps, project, rt,
                   keep_best, progress, progress_every, callback, jit, str(description))


def _update(optimizer, project, x, g, state):
    upd, state = optimizer.update(g, state, x)
    return project(optax.apply_updates(x, upd)), state


# Module level, so that repeated runs with the same optimizer and projection objects reuse
# one compiled update (a per-run wrapper compiled it again on every call).
_update_jit = eqx.filter_jit(_update)


def _split(out, has_aux: bool):
    (val, aux), g = (out if has_aux else ((out[0], None), out[1]))
    return val, aux, g


@eqx.filter_jit
def _fused_step(vg, has_aux, optimizer, project, x, state, args):
    """``jit="step"``: value, gradient and the projected update of one iteration in one
    program (module level, ``has_aux`` a static bool: repeated runs share it)."""
    val, aux, g = _split(vg(x, args), has_aux)
    x_new, state_new = _update(optimizer, project, x, g, state)
    return val, aux, _finite_tree(g), x_new, state_new


def _scan(vg, split, x0, args, optimizer, max_steps, project, rtol, keep_best):
    val0, aux0, _ = split(jax.eval_shape(vg, x0, args))
    aux_zero = jax.tree_util.tree_map(lambda s: jnp.full(s.shape, jnp.nan, s.dtype), aux0)

    def body(carry, k):
        x, state, best, prev, stopped, code, n_it = carry
        val, aux, g = split(vg(x, args))
        finite = jnp.isfinite(val) & _finite_tree(g)
        active = ~stopped
        better = active & finite & (val < best[1])
        best = jax.tree_util.tree_map(lambda new, old: jnp.where(better, new, old),
                                      (x, val, aux, k), best)
        small = (rtol is not None) & (k > 0) & (jnp.abs(val - prev) <= (rtol or 0.0)
                                                * jnp.abs(val))
        new_code = jnp.where(~finite, 2, jnp.where(small, 0, code))
        stop_now = active & (~finite | small)
        x_new, state_new = _update(optimizer, project, x, g, state)
        keep = stopped | stop_now
        # the frozen iterate stops the run; the optimizer state after the stop is never
        # read, so it is not selected (a select there changes XLA's fusion, and with it the
        # rounding of every step, against a plain scan of the same update)
        x_next = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), x, x_new)
        state_next = state_new
        n_it = n_it + active.astype(n_it.dtype)
        code = jnp.where(active, new_code, code)
        hist = (val, aux)
        return (x_next, state_next, best, jnp.where(active, val, prev), keep, code, n_it), hist

    best0 = (x0, jnp.asarray(jnp.inf, val0.dtype), aux_zero, jnp.asarray(0))
    init = (x0, optimizer.init(x0), best0, jnp.asarray(jnp.nan, val0.dtype),
            jnp.asarray(False), jnp.asarray(1), jnp.asarray(0))
    (x, _, best, _, _, code, n_it), (hv, ha) = jax.lax.scan(
        body, init, jnp.arange(max_steps))
    if keep_best:
        px, pv, pa, pk = best
    else:
        pv, pa, _ = split(vg(x, args))
        px, pk = x, n_it - 1
    converged = (code == 0) | ((rtol is None) & (code == 1))
    return OptimizeResult(px, pv, pa, {"value": hv, "aux": ha}, n_it, pk, converged, code)


def _python(vg, has_aux, x0, args, optimizer, max_steps, project, rtol, keep_best, progress,
            progress_every, callback, jit, description):
    def split(out):
        return _split(out, has_aux)

    step_vg = eqx.filter_jit(vg) if jit else vg
    x, state = x0, optimizer.init(x0)
    best = (x0, np.inf, None, 0)
    values, auxes = [], []
    code, prev = 1, None
    with Progress(progress, total=max_steps, desc=description, where="optimize") as bar:
        for k in range(max_steps):
            if jit == "step":
                val, aux, g_finite, x_new, state_new = _fused_step(
                    vg, has_aux, optimizer, project, x, state, args)
            else:
                val, aux, g = split(step_vg(x, args))
                g_finite = _finite_tree(g)
            v = float(val)
            finite = math.isfinite(v) and bool(g_finite)
            values.append(v)
            auxes.append(aux)
            if callback is not None:
                callback(k, v)
            if progress is True:
                bar.update(1, value=f"{v:.4e}")
            elif bar.active and (k % progress_every == 0 or k == max_steps - 1):
                bar.update(k + 1 - bar.done, f"value {v:.6g}")
            if not finite:
                code = 2
                break
            if v < best[1]:
                best = (x, v, aux, k)
            if rtol is not None and prev is not None and abs(v - prev) <= rtol * abs(v):
                code = 0
                break
            prev = v
            if jit == "step":
                x, state = x_new, state_new
            else:
                x, state = (_update_jit if jit else _update)(optimizer, project, x, g, state)
    n_it = len(values)
    if keep_best and best[1] < np.inf:
        px, pv, pa, pk = best
    else:
        pv, pa, _ = split(step_vg(x, args))
        px, pk = x, n_it - 1
    aux_hist = (jax.tree_util.tree_map(lambda *a: jnp.stack(a), *auxes)
                if auxes and auxes[0] is not None else None)
    converged = code == 0 or (rtol is None and code == 1)
    return OptimizeResult(px, jnp.asarray(pv), pa,
                          {"value": jnp.asarray(values), "aux": aux_hist},
                          jnp.asarray(n_it), jnp.asarray(pk), jnp.asarray(converged),
                          jnp.asarray(code))
