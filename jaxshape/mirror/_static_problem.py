"""The nondimensional two-DOF static problem (6.8) shared by the exact statics
(`jaxshape/mirror/_statics.py`), the statically condensed Galerkin ROM (`jaxshape/mirror/_rom.py`)
and the frequency sweeps (`jaxshape.mirror.frequencies`).

With nu = (V / V_ref)^2 (for the ROM: nu = gamma_6 S_t, see rom.py), (6.8) divided by
the stiffnesses is

    R_1 = nu dc/dtheta - theta = 0,        R_2 = nu dc/du / kappa + g_n - u = 0.

Branch coordinate. Along the equilibrium curve r = beta theta / (1 - u) runs from 0
(V = 0) to 1 (outer electrode edge touching the mirror). For the small-angle c (5.11)
every derivative scales with s = 1 - u at fixed r: with x_a = alpha r / beta,

    dc/dtheta = K_t(r)/s^2,  K_t = beta^2 h'(r) - alpha^2 h'(x_a),
    dc/du     = K_u(r)/s^2,  K_u = (beta - alpha) / ((1 - x_a)(1 - r)),

so R_2 with nu = theta/c_theta and theta = r s / beta is LINEAR in u:
u = (Q + g_n)/(1 + Q), Q = r K_u / (beta kappa K_t), and nu = r s^3 / (beta K_t).
The whole branch (Fig. 6.1) is explicit in r; the fold (pull-in) is the maximum of nu(r).
For the exact (tan) form the s-scaling does not hold and u(r) is found by Newton.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
import optimistix as optx
from jaxtyping import Array, Float

from ..numerics import RESULTS
from ..numerics._x64 import concrete_values
from .electrostatics import _dh, _hessian_small_angle, capacitance_gradient


class _Static(eqx.Module):
    """The nondimensional static problem: what (6.8) depends on."""

    alpha: Array
    beta: Array
    kappa: Array
    gravity_load: Array
    theta_cr: Array | None

    @staticmethod
    def check_electrostatics(electrostatics):
        if electrostatics not in ("small-angle", "exact"):
            raise ValueError(
                f"electrostatics={electrostatics!r}: valid values are 'small-angle' "
                "(the dissertation's (5.11), used in (6.8)) and 'exact' ((5.9), tan/sec)"
            )

    @classmethod
    def of(cls, params, electrostatics):
        cls.check_electrostatics(electrostatics)
        tc = jnp.asarray(params.theta_cr) if electrostatics == "exact" else None
        return cls(jnp.asarray(params.alpha), jnp.asarray(params.beta),
                   jnp.asarray(params.kappa), jnp.asarray(params.gravity_load), tc)

    def grad_c(self, theta, u):
        return capacitance_gradient(theta, u, self.alpha, self.beta, self.theta_cr)

    def hess_c(self, theta, u):
        """(c_tt, c_tu, c_uu): closed form (small angle) or autodiff (tan form)."""
        if self.theta_cr is None:
            return _hessian_small_angle(theta, u, self.alpha, self.beta)
        gc = lambda t, uu: jnp.stack(self.grad_c(t, uu))
        h_t = jax.jvp(lambda t: gc(t, u), (theta,), (jnp.ones_like(theta),))[1]
        h_u = jax.jvp(lambda uu: gc(theta, uu), (u,), (jnp.ones_like(u),))[1]
        return h_t[0], h_u[0], h_u[1]

    def small_angle(self) -> "_Static":
        return _Static(self.alpha, self.beta, self.kappa, self.gravity_load, None)


def _residual(x, nu, problem: _Static):
    theta, u = x[0], x[1]
    c_th, c_u = problem.grad_c(theta, u)
    return jnp.stack([nu * c_th - theta, nu * c_u / problem.kappa + problem.gravity_load - u])


def _branch_small_angle(r, problem: _Static):
    """Explicit small-angle branch point (module docstring)."""
    a, b = problem.alpha, problem.beta
    x_a = a * r / b
    k_t = b**2 * _dh(r) - a**2 * _dh(x_a)
    k_u = (b - a) / ((1.0 - x_a) * (1.0 - r))
    q = r * k_u / (b * problem.kappa * k_t)
    u = (q + problem.gravity_load) / (1.0 + q)
    s = 1.0 - u
    theta = r * s / b
    return theta, u, theta * s * s / k_t


def _branch_point(r, problem: _Static, iters: int = 40, u0=None):
    """Equilibrium (theta, u, nu) at branch coordinate r = beta theta/(1-u) in (0, 1).

    Small-angle electrostatics: explicit (module docstring; ``iters``, ``u0`` unused).
    Exact (tan) electrostatics: u solves u = theta c_u / (kappa c_theta) + g_n with
    theta = r (1 - u)/beta by a fixed number of Newton steps (so that it vectorises),
    warm-started from ``u0`` or from the small-angle point.
    """
    if problem.theta_cr is None:
        return _branch_small_angle(r, problem)

    def g(u):
        theta = r * (1.0 - u) / problem.beta
        c_th, c_u = problem.grad_c(theta, u)
        return theta * c_u / (problem.kappa * c_th) + problem.gravity_load - u

    def step(_, u):
        val, der = jax.jvp(g, (u,), (jnp.ones_like(u),))
        return jnp.clip(u - val / der, -0.5, 0.999)

    if u0 is None:
        u0 = _branch_small_angle(r, problem.small_angle())[1]
    u = jax.lax.fori_loop(0, iters, step, u0)
    theta = r * (1.0 - u) / problem.beta
    c_th, _ = problem.grad_c(theta, u)
    return theta, u, theta / c_th


# ------------------------------------------------------------------------------ fold
_SCAN = 40          # log-spaced r in [1e-6, 0.995] for the initial bracket of max nu(r)
_R_MIN, _R_MAX = 1e-6, 0.995
_NEWTON_1D = 4      # Newton steps on d log nu / d log r = 0 (quadratic, from a parabola)
_FOLD_STEPS = 8     # at most, on the extended system (0-1 needed from that guess)
# Residual tolerance of the extended system (R_1 ~ theta, R_2 ~ u, det ~ 1 in size):
# the fold point is then accurate to ~1e-12 (|J^-1| is O(1)-O(10) on the maps).
_FOLD_ATOL = 1e-12
_STEP_RTOL = 1e-12  # or a Newton step below this (relative): converged to rounding


def _log_nu(rho, problem):
    return jnp.log(_branch_small_angle(jnp.exp(rho), problem)[2])


def _fold_guess(problem: _Static):
    """(theta, u, nu) at the maximum of the small-angle nu(r): a log-r grid, a parabola
    through the best three points, then Newton in log r kept inside that bracket. The
    point lies exactly on the (small-angle) branch, so only the fold condition is off."""
    problem = problem.small_angle()
    rhos = jnp.linspace(np.log(_R_MIN), np.log(_R_MAX), _SCAN)
    step = rhos[1] - rhos[0]
    f = jax.vmap(lambda rho: _log_nu(rho, problem))(rhos)
    f = jnp.where(jnp.isfinite(f), f, -jnp.inf)
    k = jnp.clip(jnp.argmax(f), 1, _SCAN - 2)
    f0, f1, f2 = f[k - 1], f[k], f[k + 1]
    curv = f0 - 2.0 * f1 + f2
    shift = jnp.where(curv < 0, 0.5 * (f0 - f2) / jnp.where(curv < 0, curv, -1.0), 0.0)
    lo, hi = rhos[k] - step, rhos[k] + step
    rho = rhos[k] + step * jnp.clip(shift, -1.0, 1.0)
    d1 = jax.grad(_log_nu)

    def newton(_, rho):  # a loop, not unrolled: the traced graph (compile time) stays small
        g1, g2 = jax.jvp(lambda t: d1(t, problem), (rho,), (jnp.ones_like(rho),))
        return jnp.clip(rho - jnp.where(g2 < 0, g1 / jnp.where(g2 < 0, g2, -1.0), 0.0), lo, hi)

    rho = jax.lax.fori_loop(0, _NEWTON_1D, newton, rho)
    return _branch_small_angle(jnp.exp(rho), problem)


def _fold_residual(z, problem: _Static):
    """The fold system (6.8)-(6.9) in z = (theta, u, nu): R_1, R_2 and det dR/dx. For two unknowns the determinant form is the cheapest extended
    system; at a quadratic fold its Jacobian is non-singular."""
    th, u, nu = z[0], z[1], z[2]
    c_t, c_u = problem.grad_c(th, u)
    c_tt, c_tu, c_uu = problem.hess_c(th, u)
    k = problem.kappa
    # det dR/dx itself (rows as in R): O(1) whatever kappa, so that an absolute residual
    # tolerance means the same for stiff (kappa ~ 1e3) and soft (~0.1) bending.
    det = (nu * c_tt - 1.0) * (nu * c_uu / k - 1.0) - (nu * c_tu) ** 2 / k
    return jnp.stack([nu * c_t - th, nu * c_u / k + problem.gravity_load - u, det])


def _solve3(a, b):
    """a^-1 b for a 3x3 matrix by the adjugate (elementwise: vectorises in XLA, where a
    batched LAPACK call per 3x3 matrix would dominate)."""
    c00 = a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1]
    c01 = a[1, 2] * a[2, 0] - a[1, 0] * a[2, 2]
    c02 = a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0]
    c10 = a[0, 2] * a[2, 1] - a[0, 1] * a[2, 2]
    c11 = a[0, 0] * a[2, 2] - a[0, 2] * a[2, 0]
    c12 = a[0, 1] * a[2, 0] - a[0, 0] * a[2, 1]
    c20 = a[0, 1] * a[1, 2] - a[0, 2] * a[1, 1]
    c21 = a[0, 2] * a[1, 0] - a[0, 0] * a[1, 2]
    c22 = a[0, 0] * a[1, 1] - a[0, 1] * a[1, 0]
    det = a[0, 0] * c00 + a[0, 1] * c01 + a[0, 2] * c02
    adj = jnp.stack([jnp.stack([c00, c10, c20]), jnp.stack([c01, c11, c21]),
                     jnp.stack([c02, c12, c22])])
    return adj @ b / det


def _fold_newton(inputs):
    """Newton on `_fold_residual` until its residual is below tolerance (the primal of
    the implicit solve). The test comes first, so a guess that already solves the
    extended system costs one residual evaluation and no Jacobian; a hand-written loop
    because optx.Newton's generic linear-operator machinery costs several times these
    3x3 solves and always takes two steps."""
    problem, z0 = inputs
    res = lambda z: _fold_residual(z, problem)
    jac = jax.jacfwd(res)

    def small(F):
        return jnp.all(jnp.abs(F) <= _FOLD_ATOL)

    def body(carry):
        z, F, _, k = carry
        dz = -_solve3(jac(z), F)
        z = z + dz
        # A Newton correction at rounding level also ends it (the residual may have a
        # rounding floor above the tolerance).
        tiny = jnp.all(jnp.abs(dz) <= _FOLD_ATOL + _STEP_RTOL * jnp.abs(z))
        F = res(z)
        return z, F, small(F) | tiny, k + 1

    def cond(carry):
        _, _, done, k = carry
        return ~done & (k < _FOLD_STEPS)

    F0 = res(z0)
    z, _, done, _ = jax.lax.while_loop(cond, body, (z0, F0, small(F0), jnp.asarray(0)))
    return z, done & jnp.all(jnp.isfinite(z))


def _fold_rewrite(z, _, inputs):
    return _fold_residual(z, inputs[0])


class _Fold(eqx.Module):
    x: Float[Array, " 2"]
    parameter: Float[Array, ""]
    result: RESULTS


def _fold(problem: _Static) -> _Fold:
    """Pull-in (6.9): the extended system `_fold_residual` solved by Newton from the
    maximum of the explicit small-angle nu(r) (also the guess for the tan form, whose
    fold differs by ~0.1 %). Gradients: implicit function theorem on the extended
    system (optimistix's implicit_jvp), never through the iterations."""
    z0 = jax.lax.stop_gradient(jnp.stack(_fold_guess(problem)))
    z, ok = optx.internal.implicit_jvp(_fold_newton, _fold_rewrite, (problem, z0),
                                       frozenset(), lx.LU())
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.nonlinear_max_steps_reached)
    return _Fold(x=z[:2], parameter=z[2], result=result)


# ----------------------------------------------------------------------- results
class PullIn(eqx.Module):
    """Pull-in (static saddle-node) point.

    - `voltage` [V]: pull-in voltage V_p.
    - `theta`, `u` [1]: nondimensional pull-in angle theta_p and deflection u_p (Table 6.2).
    - `angle` [rad], `deflection` [m]: the same, dimensional (theta_p theta_cr, u_p d).
    - `result`: a `jaxshape.numerics.RESULTS` code.
    """

    voltage: Float[Array, "..."]
    theta: Float[Array, "..."]
    u: Float[Array, "..."]
    angle: Float[Array, "..."]
    deflection: Float[Array, "..."]
    result: RESULTS


def _arrays(params):
    """``params`` with every leaf a float device array (float64 under x64).

    `MirrorParams` converts its fields at construction, so this is normally the identity
    (a check of the leaves' types, ~1 us). Leaves that are not device arrays (a Python
    float put in with `eqx.tree_at`, or NumPy fields of parameters built while JAX ran in
    float32) are moved in one `device_put`: a NumPy leaf would be transferred again at
    every call of a jitted solver (~3 us per leaf), and a Python float would be static
    under `equinox.filter_jit` (one compilation per value). Nothing is cached: the
    result depends only on the leaves, never on the object's identity."""
    from ._params import _FIELDS, MirrorParams

    want = jnp.dtype(float)
    if type(params) is MirrorParams:  # fast path (~1 us; a pytree flatten costs ~5 us)
        for k in _FIELDS:
            x = getattr(params, k)
            if not (isinstance(x, jax.Array) and x.dtype == want):
                break
        else:
            return params
    leaves, treedef = jax.tree_util.tree_flatten(params)
    if all(isinstance(x, jax.Array) and x.dtype == want for x in leaves):
        return params
    out = []
    for x in leaves:
        if isinstance(x, jax.Array):
            out.append(x if x.dtype == want else jnp.asarray(x, float))
        elif isinstance(x, (bool, int, float, np.ndarray, np.generic)):
            out.append(np.asarray(x, dtype=float))
        else:
            out.append(jnp.asarray(x, dtype=float))
    host = [i for i, x in enumerate(out) if isinstance(x, np.ndarray)]
    if host:
        for i, x in zip(host, jax.device_put([out[i] for i in host])):
            out[i] = x
    return jax.tree_util.tree_unflatten(treedef, out)


def _check_int(name: str, value, lo: int, hi: int | None = None, *, none_ok=False):
    """A Python/NumPy integer in [lo, hi] (``hi=None``: no upper bound), else a
    ``ValueError`` (``TypeError`` for a non-integer) naming the argument and range."""
    if value is None and none_ok:
        return
    rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, np.integer)):
        raise TypeError(f"{name} = {value!r}: must be an integer {rng}"
                        + (" or None" if none_ok else ""))
    if value < lo or (hi is not None and value > hi):
        raise ValueError(f"{name} = {value!r} is invalid: must be an integer {rng}"
                         + (" or None" if none_ok else ""))


def _check_real(name: str, value, lo=-np.inf, hi=np.inf, *, lo_open=False, hi_open=False,
                unit: str = ""):
    """A finite concrete real scalar in the interval (bounds open or closed), else a
    ``ValueError`` naming the argument and range. Traced values pass (callers check
    those with `equinox.error_if`)."""
    v = concrete_values(value)
    if v is None:
        return
    lb = ("(" if lo_open else "[") + f"{lo:g}"
    ub = f"{hi:g}" + (")" if hi_open else "]")
    ok = v.ndim == 0 and np.isreal(v) and np.issubdtype(v.dtype, np.number)
    if ok:
        x = float(v)
        ok = (np.isfinite(x) and (x > lo if lo_open else x >= lo)
              and (x < hi if hi_open else x <= hi))
    if not ok:
        raise ValueError(f"{name} = {value!r}{unit} is invalid: must be a finite real "
                         f"number in {lb}, {ub}")


def _check_voltages(voltage, name: str = "voltage"):
    """Concrete voltages [V]: real, finite and >= 0 (``ValueError`` naming them);
    returns them as a NumPy array, or None when traced (checked in the solve)."""
    v = concrete_values(voltage)
    if v is None:
        return None
    if not (np.issubdtype(v.dtype, np.floating) or np.issubdtype(v.dtype, np.integer)) \
            or v.dtype == bool:
        raise TypeError(f"{name} = {voltage!r}: expected real voltage(s) in V, got dtype "
                        f"{v.dtype}")
    if not np.all(np.isfinite(v)) or np.any(v < 0):
        raise ValueError(f"{name} = {v!r} V is invalid: must be finite and >= 0 V")
    return v


def _check_scalar_params(params, what: str) -> None:
    """The solvers take one mirror: every field a scalar (batch with `jax.vmap`, under
    which each lane's fields are scalars)."""
    from ._params import _FIELDS, MirrorParams

    if not isinstance(params, MirrorParams):
        raise TypeError(f"{what}: params must be a MirrorParams, got {type(params).__name__}")
    for k in _FIELDS:
        x = getattr(params, k)
        if (x.ndim if isinstance(x, (jax.Array, np.ndarray)) else np.ndim(x)) != 0:
            raise ValueError(
                f"{what}: MirrorParams.{k} has shape {jnp.shape(getattr(params, k))}; the "
                "solvers take scalar fields (one mirror). For a batch, jax.vmap the call "
                "over a MirrorParams with batched fields")


def _check_bool(name: str, value) -> None:
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} = {value!r}: must be True or False")


def _check_throw(throw) -> None:
    if not isinstance(throw, (bool, np.bool_)):
        raise TypeError(f"throw = {throw!r}: must be True or False")


def _guard(params, throw, skip: tuple = ()):
    """Traced check of the `MirrorParams` invariants, for use inside the jitted solvers.

    Returns ``(safe, bad)``: ``bad`` is True where an invariant fails (per lane under
    `jax.vmap`), and ``safe`` is ``params`` with such lanes replaced by the Table 6.1
    values, so that the solve runs on harmless numbers (no NaN iterations, no
    while-loop running to its limit for the whole batch) and the caller masks those
    lanes with NaN and ``RESULTS.invalid_input`` (their derivatives are NaN too,
    `_replace`). ``throw`` (a Python bool, static under jit): raise through
    `equinox.branched_error_if` with the message naming the field and its range; the
    public solvers pass True only for traced inputs (`_check_ops`), and raise the same
    message on the host for concrete ones (`_raise_invalid`). ``skip``: fields the
    caller checks itself (the map's alpha, beta)."""
    from ._params import _DEFAULTS, VIOLATIONS, MirrorParams

    if not isinstance(params, MirrorParams):
        return params, jnp.asarray(False)
    idx = params.invalid_index(skip)
    bad = idx > 0
    if throw:  # a Python bool (static): no check op at all with throw=False
        params = eqx.branched_error_if(params, bad, jnp.maximum(idx - 1, 0), VIOLATIONS)
    safe = eqx.tree_at(
        lambda p: [getattr(p, k) for k in _DEFAULTS], params,
        [_replace(bad, _DEFAULTS[k], getattr(params, k)) for k in _DEFAULTS])
    return safe, bad


@jax.custom_jvp
def _replace(bad, stand_in, x):
    """``where(bad, stand_in, x)`` whose derivative with respect to ``x`` is NaN where
    ``bad`` (the identity elsewhere). The solvers run invalid lanes on harmless stand-in
    values and mask their outputs with NaN; with a plain `where` the gradient of such a
    lane would be 0 (neither the stand-in nor the NaN constant depends on the input),
    a silently wrong number. Forward values are those of `where`, bit for bit."""
    return jnp.where(bad, stand_in, x)


@_replace.defjvp
def _replace_jvp(primals, tangents):
    bad, stand_in, x = primals
    tx = tangents[2]
    # a factor, not where(bad, tx * nan, tx): its transpose would give 0 * nan = NaN in
    # the valid lanes too
    return _replace(bad, stand_in, x), tx * jnp.where(bad, jnp.nan, 1.0)


def _mask(tree, bad, result: RESULTS | None = None, code=None):
    """NaN in every floating leaf of ``tree`` where ``bad``; with ``result``, also the
    failure ``code`` (default ``RESULTS.invalid_input``) there. Returns the tree, or
    (tree, result)."""
    def nan(x):
        x = jnp.asarray(x)
        if not jnp.issubdtype(x.dtype, jnp.floating):
            return x
        b = jnp.reshape(bad, jnp.shape(bad) + (1,) * (x.ndim - jnp.ndim(bad)))
        return jnp.where(b, jnp.nan, x)

    tree = jax.tree_util.tree_map(nan, tree)
    if result is None:
        return tree
    code = RESULTS.invalid_input if code is None else code
    # elementwise (RESULTS.where takes only a scalar predicate)
    value = jnp.where(bad, code._value, result._value).astype(result._value.dtype)
    return tree, eqx.tree_at(lambda r: r._value, result, value)


def _traced(*trees) -> bool:
    """True if any leaf of ``trees`` is a tracer (a caller's jit/vmap/grad).

    The public solvers compile their cores with the check ops (`equinox.error_if`, a
    host callback) only then: with concrete inputs the core is the ``throw=False``
    variant, which masks bad lanes and returns a result code, and the error is raised
    on the host from that code (`_raise_invalid`, `_finish`). An executable with a host
    callback is never written to JAX's persistent compilation cache, so this is what
    lets a later process load the compiled solver instead of compiling it again."""
    return any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(trees))


def _check_ops(throw, *inputs) -> bool:
    """The static ``throw`` of a jitted core: the check ops only for traced inputs."""
    return bool(throw) and _traced(*inputs)


def _violation(params, skip: tuple = ()) -> str | None:
    """The message of the first `MirrorParams` invariant that concrete ``params`` break
    (the text of the traced check, ``VIOLATIONS``), or None. NumPy on the host."""
    from ._params import _FIELDS, _rules, MirrorParams, VIOLATIONS

    if not isinstance(params, MirrorParams) or _traced(params):
        return None
    ns = type("_P", (), {k: np.asarray(getattr(params, k)) for k in _FIELDS})
    with np.errstate(invalid="ignore"):
        for k, (_, fields, ok, _) in enumerate(_rules(ns, np)):
            if not set(fields) & set(skip) and not np.all(ok):
                return VIOLATIONS[k]
    return None


def _raise_invalid(params, result, what: str, voltage_message: str | None = None,
                   skip: tuple = ()) -> None:
    """Host side of ``throw=True`` for concrete inputs: where ``result`` is
    ``RESULTS.invalid_input``, raise ``ValueError`` with the message the traced check
    gives (naming the `MirrorParams` field and its valid range; else
    ``voltage_message``). Concrete `MirrorParams` are validated at construction, so this
    fires only for fields set around the constructor (`equinox.tree_at`) or for inputs
    the caller did not check eagerly."""
    code = result._value if isinstance(result, RESULTS) else result
    if isinstance(code, jax.core.Tracer):
        # concrete inputs inside a caller's trace (closed over by jax.jit): the caller's
        # `_finish` raises through error_if (the constructor validated the parameters)
        return
    if not np.any(np.asarray(code) == RESULTS.invalid_input._value):
        return
    msg = _violation(params, skip)
    if msg is None:
        msg = voltage_message or "an input is invalid"
    raise ValueError(f"{what}: {msg}")


def _is_concrete(result: RESULTS) -> bool:
    # `EnumerationItem.is_traced()` costs ~20 us per call (a tree traversal); the value
    # is one array
    return not isinstance(result._value, jax.core.Tracer)


def _finish(out, result: RESULTS, what: str, throw: bool):
    """diffrax-style ``throw``: raise a Python error when concrete, else `error_if`."""
    if not throw:
        return out
    if _is_concrete(result):
        bad = np.asarray(result._value) != RESULTS.successful._value
        if bad.any():
            raise RuntimeError(f"{what} did not converge: {RESULTS[result]} "
                               "(pass throw=False to get the result code instead)")
        return out
    return result.error_if(out, result != RESULTS.successful)
