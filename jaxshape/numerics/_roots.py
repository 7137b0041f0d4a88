"""Newton and fold (singular-Jacobian) solves with result codes and implicit gradients.

Both are thin layers over `optimistix.root_find` with `optimistix.Newton`: the
differentiation rule is optimistix's `ImplicitAdjoint`, so `jax.grad` of anything computed
from the solution uses the implicit function theorem at the converged point, never the
unrolled Newton iterations.
"""

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ._x64 import concrete_values, require_x64


class RESULTS(optx.RESULTS):  # pyright: ignore[reportGeneralTypeIssues]
    """Result codes of jaxshape's solvers (extends optimistix's)."""

    successful = ""
    beyond_pull_in = (
        "The requested voltage exceeds the pull-in voltage: no static equilibrium exists."
    )
    not_a_fold = (
        "The extended (fold) system converged to a point that is not a fold: the null "
        "vector vanished or the equilibrium residual is not zero."
    )
    invalid_input = "An input is outside its valid range."
    continuation_failed = (
        "Continuation stopped: the corrector did not converge even with the smallest "
        "allowed arclength step."
    )
    branch_not_found = (
        "No equilibrium on the requested branch was found at this voltage (the unstable "
        "branch ends at the electrode edge as V -> 0: none exists at V = 0)."
    )


def newton_solve(
    fn: Callable[[Array, Any], Array],
    y0: Array,
    args: Any = None,
    *,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    max_steps: int = 64,
    throw: bool = False,
    residual_first: bool = False,
) -> tuple[Array, RESULTS]:
    """Solve ``fn(y, args) = 0`` by Newton's method (optimistix), implicit gradients.

    Returns ``(y, result)``; ``result`` is a `RESULTS` code. With ``throw=True`` a failed
    solve raises (also under jit, through `equinox.error_if`).

    ``residual_first=True`` (for cheap, small dense systems started from an excellent
    guess, e.g. a root known in closed form up to rounding): plain Newton steps
    y <- y - J(y)^-1 fn(y) (dense `jax.jacfwd` Jacobian) while max|fn(y)| > atol, at most
    ``max_steps``, or until a step is below rounding (1e-12 relative); the test comes
    BEFORE each step, so a y0 that already solves the system costs one evaluation of fn
    and no Jacobian (optimistix's Newton always takes two steps). ``rtol`` is unused then. Gradients are implicit as well
    (`optimistix.internal.implicit_jvp`). Failure: ``RESULTS.nonlinear_max_steps_reached``.
    """
    require_x64("numerics.newton_solve")
    _check_tolerances(rtol, atol, max_steps)
    _check_bool("throw", throw)
    _check_bool("residual_first", residual_first)
    y0 = _check_problem("newton_solve", fn, y0, args)
    if residual_first:
        closed = eqx.filter_closure_convert(fn, y0, args)
        y, ok = optx.internal.implicit_jvp(
            _residual_first_primal, _residual_first_rewrite,
            (closed, jax.lax.stop_gradient(y0), args, float(atol), int(max_steps)),
            frozenset(), lx.LU())
        result = RESULTS.where(ok, RESULTS.successful, RESULTS.nonlinear_max_steps_reached)
        if throw:
            y = result.error_if(y, result != RESULTS.successful)
        return y, result
    solver = optx.Newton(rtol=rtol, atol=atol, linear_solver=lx.LU())
    try:
        sol = optx.root_find(fn, solver, y0, args, max_steps=max_steps, throw=throw)
    except (ValueError, TypeError) as exc:  # e.g. lineax: "LU ... square matrices"
        err = _shape_error("newton_solve", fn, y0, args, exc)
        if err is exc:
            raise
        raise err from exc
    return sol.value, RESULTS.promote(sol.result)


def _check_problem(name, fn, y0, args):
    """fn callable; an array y0 (a pytree of arrays passes unchanged) of numbers. A
    non-finite y0 is
    not an error here: the solve reports it as a failure code (callers with
    ``throw=False`` rely on that). Returns y0 (an integer array as float)."""
    if not callable(fn):
        raise TypeError(f"{name}: fn must be callable, got {type(fn).__name__}")
    if isinstance(y0, (str, bytes)) or y0 is None:
        raise TypeError(f"{name}: y0 must be an array of numbers, got {y0!r}")
    if not isinstance(y0, (jax.Array, np.ndarray, np.number, int, float)) \
            or isinstance(y0, bool):
        return y0
    y0 = jnp.asarray(y0)
    if not jnp.issubdtype(y0.dtype, jnp.inexact):
        if not jnp.issubdtype(y0.dtype, jnp.integer):
            raise TypeError(f"{name}: y0 must be an array of numbers, got dtype {y0.dtype}")
        y0 = y0.astype(float)
    return y0


def _shape_error(name, fn, y0, args, exc):
    """The clear error for a residual of the wrong shape, found after the fact (no
    abstract evaluation on every call: it would cost each eager call a trace)."""
    try:
        out = jax.eval_shape(fn, y0, args)
    except Exception:
        return exc
    if getattr(out, "shape", None) != getattr(y0, "shape", None):
        return ValueError(f"{name}: fn(y0, args) returns shape "
                          f"{getattr(out, 'shape', None)}, but y0 has shape "
                          f"{getattr(y0, 'shape', None)} (a root find needs as many equations "
                          "as unknowns)")
    return exc


def _check_bool(name, value):
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} = {value!r}: must be True or False")


def _check_tolerances(rtol, atol, max_steps):
    """Concrete solver options: rtol, atol finite and >= 0 (not both 0), max_steps an
    integer in [1, 100000]; ``ValueError`` naming the option otherwise."""
    for name, tol in (("rtol", rtol), ("atol", atol)):
        v = concrete_values(tol)
        if v is not None and not (v.ndim == 0 and np.isfinite(v) and v >= 0):
            raise ValueError(f"{name} = {tol!r} is invalid: must be a finite number >= 0")
    r, a = concrete_values(rtol), concrete_values(atol)
    if r is not None and a is not None and r == 0 and a == 0:
        raise ValueError("rtol = atol = 0: at least one tolerance must be > 0")
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
            or not 1 <= max_steps <= 100_000:
        raise ValueError(f"max_steps = {max_steps!r} is invalid: must be an integer in "
                         "[1, 100000]")


def _residual_first_primal(inputs):
    fn, y0, args, atol, max_steps = inputs
    jac = jax.jacfwd(fn)

    def small(f):
        return jnp.max(jnp.abs(f)) <= atol

    def body(carry):
        y, f, _, k = carry
        dy = -jnp.linalg.solve(jac(y, args), f)
        y = y + dy
        # a step at rounding level also ends it (residuals can have a rounding floor)
        tiny = jnp.all(jnp.abs(dy) <= 1e-14 + 1e-12 * jnp.abs(y))
        f = fn(y, args)
        return y, f, small(f) | tiny, k + 1

    def cond(carry):
        _, _, done, k = carry
        return ~done & (k < max_steps)

    f0 = fn(y0, args)
    y, _, done, _ = jax.lax.while_loop(cond, body, (y0, f0, small(f0), jnp.asarray(0)))
    return y, done & jnp.all(jnp.isfinite(y))


def _residual_first_rewrite(y, _, inputs):
    fn, _, args, _, _ = inputs
    return fn(y, args)


def _fold_extended(z, a):
    # module level (residual, ell and args travel as arguments): a closure here was a
    # new function per call, so every fold_point call compiled its Newton solve again
    residual, ell, args = a
    n = ell.shape[0]
    x, phi, p = z[:n], z[n : 2 * n], z[2 * n]
    r = residual(x, p, args)
    jphi = jax.jvp(lambda xx: residual(xx, p, args), (x,), (phi,))[1]
    return jnp.concatenate([r, jphi, (jnp.dot(ell, phi) - 1.0)[None]])


class FoldSolution(eqx.Module):
    """A fold (saddle-node) point of ``residual(x, p, args) = 0`` in the parameter p."""

    x: Float[Array, " n"]
    parameter: Float[Array, ""]
    null_vector: Float[Array, " n"]
    result: RESULTS


def fold_point(
    residual: Callable[[Array, Array, Any], Array],
    x0: Float[Array, " n"],
    p0: Float[Array, ""],
    args: Any = None,
    *,
    rtol: float = 1e-12,
    atol: float = 1e-12,
    max_steps: int = 64,
    residual_first: bool = False,
    null_vector0: Float[Array, " n"] | None = None,
) -> FoldSolution:
    """Locate a fold of ``residual(x, p, args) = 0`` as ONE extended system.

    The standard minimally-augmented-by-null-vector system (Moore-Spence / Seydel),

        R(x, p)          = 0      (n equations: equilibrium)
        R_x(x, p) phi    = 0      (n equations: singular Jacobian)
        ell . phi - 1    = 0      (1 normalisation)

    in the 2n + 1 unknowns (x, phi, p). Unlike ``det R_x = 0`` it stays well conditioned
    for many degrees of freedom (the Galerkin models), and at a quadratic fold its
    Jacobian is non-singular, so Newton converges quadratically and the implicit function
    theorem gives d(x, p)/d(args). ``ell`` is the smallest right singular vector of
    R_x at the initial guess (held constant: it only fixes the scale of phi), or
    ``null_vector0`` normalised, when the caller knows the null vector (e.g. in closed
    form from a reduced problem: then no SVD is computed).

    The initial guess must be close (a coarse scan along the branch is the usual source).
    ``residual_first=True``: see `newton_solve` (for a guess that is already a fold up to
    rounding, e.g. from an exact reduction of the problem: then no Newton step is taken).
    """
    require_x64("numerics.fold_point")
    _check_tolerances(rtol, atol, max_steps)
    x0 = jnp.asarray(x0)
    if x0.ndim != 1 or x0.shape[0] < 1:
        raise ValueError(f"x0: expected a 1-D state vector, got shape {x0.shape}")
    if jnp.ndim(p0) != 0:
        raise ValueError(f"p0: expected a scalar parameter, got shape {jnp.shape(p0)}")
    _check_bool("residual_first", residual_first)
    if not callable(residual):
        raise TypeError(f"fold_point: residual must be callable, got "
                        f"{type(residual).__name__}")
    for nm, val in (("x0", x0), ("p0", p0)):
        v = concrete_values(val)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError(f"fold_point: {nm} = {v.tolist()} is not finite")
    n = x0.shape[0]
    if null_vector0 is None:
        jac0 = jax.jacfwd(residual)(x0, p0, args)
        _, _, vt = jnp.linalg.svd(jax.lax.stop_gradient(jac0))
        ell = vt[-1]
    else:
        if jnp.shape(null_vector0) != (n,):
            raise ValueError(f"null_vector0: expected shape ({n},) like x0, got "
                             f"{jnp.shape(null_vector0)}")
        v = concrete_values(null_vector0)
        if v is not None and not (np.all(np.isfinite(v)) and np.any(v != 0)):
            raise ValueError(f"null_vector0 = {v!r}: must be finite and nonzero (it "
                             "fixes the normalisation ell . phi = 1)")
        phi = jax.lax.stop_gradient(jnp.asarray(null_vector0, x0.dtype))
        ell = phi / jnp.linalg.norm(phi)
    phi0 = ell

    z0 = jnp.concatenate([x0, phi0, jnp.asarray(p0)[None]])
    z, result = newton_solve(
        _fold_extended, z0, (residual, ell, args), rtol=rtol, atol=atol,
        max_steps=max_steps, throw=False,
        residual_first=residual_first,
    )
    x, phi, p = z[:n], z[n : 2 * n], z[2 * n]
    ok = jnp.all(jnp.isfinite(z)) & (jnp.linalg.norm(phi) > 1e-8)
    result = RESULTS.where(
        (result == RESULTS.successful) & ~ok, RESULTS.not_a_fold, result
    )
    return FoldSolution(x=x, parameter=p, null_vector=phi, result=result)
