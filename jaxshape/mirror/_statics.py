"""Exact static equilibria and pull-in of the micromirror (dissertation Sections 6.1-6.2).

"Exact" is the dissertation's term for the Euler-Bernoulli solution (6.2)-(6.5) with the
beams reduced to their end stiffnesses, as opposed to the Galerkin reduced-order model.
With nu = (V / V_ref)^2 (see `MirrorParams.voltage_scale`), (6.8) divided by the
stiffnesses is

    R_1 = nu dc/dtheta - theta = 0,        R_2 = nu dc/du / kappa + g_n - u = 0,

(with the seed's erratum: (6.8) mixes dimensional and nondimensional quantities; the
dimensional form is F_e + M g - k_22 d u_m and M_e - k_11 theta_cr theta_m), so the
nondimensional pull-in (theta_p, u_p) depends only on kappa, alpha, beta (and the tiny
gravity load g_n), and V_p = V_ref sqrt(nu_p).

Branches. Along the equilibrium curve, r = beta theta / (1 - u) runs from 0 (V = 0) to 1
(the outer electrode edge touching the mirror); for fixed r, u solves a scalar equation
and nu = theta / c_theta, so the whole curve of Fig. 6.1 is parameterized without any
solve in V. The stable branch is r < r_p, the unstable one r > r_p.

For the small-angle c the branch point at r is explicit (see `_static_problem`).

Pull-in (6.9) is the fold of R(x, nu) = 0, solved as ONE extended system in
(theta, u, nu): R = 0 and det dR/dx = 0, by Newton. The maximum of the explicit nu(r)
(a log-r grid refined by Newton in r) only provides its initial guess, which is so close
that one or two Newton steps converge. Gradients are implicit (optimistix's
implicit_jvp on the extended system).
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import RESULTS, newton_solve, require_x64
from ..numerics._x64 import concrete_values
from ._params import MirrorParams
# The static problem, its explicit branch and the fold system are shared with the ROM
# and the frequency sweeps (rom.py, frequencies.py).
from ._static_problem import (  # noqa: F401  (re-exported for those modules)
    PullIn, _arrays, _branch_point, _check_int, _check_real, _check_scalar_params,
    _check_ops, _check_throw, _check_voltages, _finish, _fold, _guard, _is_concrete, _mask,
    _raise_invalid, _replace, _residual, _Static,
)

Electrostatics = Literal["small-angle", "exact"]


def _pull_in_raw(params: MirrorParams, electrostatics: str) -> PullIn:
    problem = _Static.of(params, electrostatics)
    fold = _fold(problem)
    theta, u = fold.x[0], fold.x[1]
    nu = fold.parameter
    ok = (nu > 0) & (theta > 0) & (problem.beta * theta < 1.0 - u)
    result = RESULTS.where((fold.result == RESULTS.successful) & ~ok, RESULTS.not_a_fold,
                           fold.result)
    voltage = params.voltage_scale * jnp.sqrt(jnp.abs(nu))
    return PullIn(voltage=voltage, theta=theta, u=u, angle=theta * params.theta_cr,
                  deflection=u * params.gap, result=result)


@eqx.filter_jit
def _pull_in_core(params: MirrorParams, electrostatics: str, throw) -> PullIn:
    # traced parameter check first (the eager one ran at construction): an invalid lane
    # is solved with harmless parameters and masked (NaN, RESULTS.invalid_input)
    safe, bad = _guard(params, throw)
    out = _pull_in_raw(safe, electrostatics)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


def exact_pull_in(
    params: MirrorParams, *, electrostatics: Electrostatics = "small-angle",
    throw: bool = True,
) -> PullIn:
    """Exact pull-in of the mirror: (6.8) and (6.9) solved simultaneously.

    Differentiable: ``jax.grad(lambda p: exact_pull_in(p).voltage)(params)`` uses the
    implicit function theorem on the fold system. Vectorises under `jax.vmap`.
    With ``throw=True`` a failed solve raises; with ``throw=False`` check ``.result``.
    Parameters traced under `jax.jit`/`jax.vmap` are checked too: invalid ones raise
    (``throw=True``, through `equinox.error_if`, naming the field) or give NaN with
    ``RESULTS.invalid_input`` (``throw=False``; per lane under `jax.vmap`).
    """
    require_x64("mirror.exact_pull_in")
    _Static.check_electrostatics(electrostatics)
    _check_throw(throw)
    _check_scalar_params(params, "exact_pull_in")
    params = _arrays(params)
    # concrete inputs: the callback-free core (cacheable), raised here from its code
    check = _check_ops(throw, params)
    out = _pull_in_core(params, electrostatics, check)
    if throw and not check:
        _raise_invalid(params, out.result, "mirror.exact_pull_in")
    return _finish(out, out.result, "mirror.exact_pull_in", throw)


class Equilibrium(eqx.Module):
    """A static equilibrium of the mirror at a given voltage.

    - `voltage` [V]; `theta`, `u` [1] nondimensional angle and deflection;
    - `angle` [rad], `deflection` [m]; `stable` (bool): on the stable branch;
    - `pull_in_voltage` [V]: V_p of these parameters (the bound of the valid range);
    - `result`: `RESULTS.successful` or `RESULTS.beyond_pull_in` (no equilibrium exists;
      then theta, u are NaN).
    """

    voltage: Float[Array, "..."]
    theta: Float[Array, "..."]
    u: Float[Array, "..."]
    angle: Float[Array, "..."]
    deflection: Float[Array, "..."]
    stable: Array
    pull_in_voltage: Float[Array, "..."]
    result: RESULTS


# Bisection halvings on the branch segment: 2^-64 resolves r to rounding on [0, 1].
_BISECT = 64
# An equilibrium counts as on the requested branch if its r = beta theta/(1 - u) is on
# that side of r_p up to this (both branches meet at the fold).
_BRANCH_SLACK = 1e-6


@eqx.filter_jit
def _equilibrium_core(params, voltage, stable_branch, electrostatics: str,
                      throw) -> Equilibrium:
    params, bad = _guard(params, throw)
    v_ok = (voltage >= 0) & (voltage < jnp.inf)
    if throw:
        voltage = eqx.error_if(voltage, ~v_ok, "static_equilibrium: voltage is invalid: "
                               "must be finite and >= 0 V")
    bad = bad | ~v_ok
    v_in = voltage
    voltage = _replace(~v_ok, 0.0, voltage)  # (NaN derivative there)
    problem = _Static.of(params, electrostatics)
    fold = _fold(problem)
    nu_p = jax.lax.stop_gradient(fold.parameter)
    x_p = jax.lax.stop_gradient(fold.x)
    r_p = problem.beta * x_p[0] / (1.0 - x_p[1])
    nu = (voltage / params.voltage_scale) ** 2
    beyond = nu > nu_p

    # Bisection on the monotone branch segment (nu increases on (0, r_p), decreases on
    # (r_p, 1)) gives an initial guess; Newton on (6.8) then polishes it, so that the
    # returned point is differentiable in V and the parameters (implicit adjoint).
    # The branch is a traced flag, so one compilation serves both branches. The
    # unstable segment runs up to r = 1 (the outer electrode edge touching the mirror):
    # there nu -> 0 like (1 - r), so at low voltage the unstable equilibrium lies within
    # ~V^2 of the edge (at 0.3 V for Table 6.1, 1 - r ~ 1e-4) and a bracket ending
    # below 1 (0.999) missed it.
    lo = jnp.where(stable_branch, 0.0, r_p)
    hi = jnp.where(stable_branch, r_p, 1.0)
    sign = jnp.where(stable_branch, 1.0, -1.0)
    target = jax.lax.stop_gradient(jnp.minimum(nu, nu_p))

    def bisect(_, lh):
        lo_, hi_ = lh
        mid = 0.5 * (lo_ + hi_)
        _, _, nu_mid = _branch_point(mid, problem)
        below = sign * (nu_mid - target) < 0
        return jnp.where(below, mid, lo_), jnp.where(below, hi_, mid)

    lo, hi = jax.lax.fori_loop(0, _BISECT, bisect, (lo, hi))
    # the unstable end of the bracket that stays inside the domain (r < 1)
    r0 = jnp.where(stable_branch, 0.5 * (lo + hi), lo)
    th0, u0, _ = _branch_point(r0, problem)
    x0 = jax.lax.stop_gradient(jnp.stack([th0, u0]))
    x, res = newton_solve(lambda x, a: _residual(x, a[0], a[1]), x0, (nu, problem))
    # Newton may land on the other branch (next to the electrode edge the unstable
    # point is ill-conditioned) or outside the gap: that is not the requested point.
    r_sol = problem.beta * x[0] / (1.0 - x[1])
    on_branch = jnp.where(stable_branch, r_sol <= r_p + _BRANCH_SLACK,
                          (r_sol >= r_p - _BRANCH_SLACK) & (r_sol < 1.0))
    # (at V = 0 the unstable branch has no point: it ends at the edge, r = 1)
    found = on_branch & (stable_branch | (target > 0))
    res = RESULTS.where((res == RESULTS.successful) & ~found, RESULTS.branch_not_found, res)
    result = RESULTS.where(beyond, RESULTS.beyond_pull_in, res)
    x = jnp.where(beyond | (result != RESULTS.successful), jnp.nan, x)
    theta, u = x[0], x[1]
    out = Equilibrium(voltage=v_in, theta=theta, u=u, angle=theta * params.theta_cr,
                      deflection=u * params.gap,
                      stable=jnp.asarray(stable_branch) & ~beyond & ~bad,
                      pull_in_voltage=params.voltage_scale * jnp.sqrt(nu_p), result=result)
    out, result = _mask(out, bad, result)
    return eqx.tree_at(lambda o: o.result, out, result)


def static_equilibrium(
    params: MirrorParams, voltage, *, branch: Literal["stable", "unstable"] = "stable",
    electrostatics: Electrostatics = "small-angle", throw: bool = True,
) -> Equilibrium:
    """Exact static equilibrium (6.8) at ``voltage`` [V] on the stable or unstable branch.

    Below pull-in there are exactly two equilibria (Fig. 6.1); above it none. Called with
    concrete values and ``throw=True``, a voltage beyond pull-in raises ``ValueError``
    naming V and V_p. Under `jax.jit` the result code ``RESULTS.beyond_pull_in`` is
    returned (``throw=False``), or raised through `equinox.error_if` (``throw=True``).

    The unstable branch ends at the electrode edge as V -> 0 (r -> 1): at V = 0 there is
    no unstable equilibrium, and below ~1e-7 V_p it lies closer to the edge than float64
    resolves; both give NaN with ``RESULTS.branch_not_found`` (raised with
    ``throw=True``). A traced invalid voltage (negative, NaN, inf) or invalid parameters
    give NaN with ``RESULTS.invalid_input`` (``throw=False``) or raise (``throw=True``).
    """
    require_x64("mirror.static_equilibrium")
    _Static.check_electrostatics(electrostatics)
    _check_throw(throw)
    if branch not in ("stable", "unstable"):
        raise ValueError(f"branch={branch!r}: valid values are 'stable' and 'unstable'")
    v_conc = _check_voltages(voltage)
    _check_scalar_params(params, "static_equilibrium")
    if np.ndim(voltage) != 0:
        raise ValueError(f"voltage: expected a scalar [V], got shape {np.shape(voltage)} "
                         "(jax.vmap over voltages for several)")
    params = _arrays(params)
    voltage = jnp.asarray(voltage, dtype=float)
    check = _check_ops(throw, params, voltage)
    out = _equilibrium_core(params, voltage, jnp.asarray(branch == "stable"),
                            electrostatics, check)
    if throw and not check:
        _raise_invalid(params, out.result, "mirror.static_equilibrium",
                       "voltage is invalid: must be finite and >= 0 V")
    if throw and _is_concrete(out.result):
        beyond = np.asarray(out.result._value) == RESULTS.beyond_pull_in._value
        if beyond.any():
            vp = np.asarray(out.pull_in_voltage)
            raise ValueError(
                f"voltage V = {v_conc} V exceeds the pull-in voltage V_p = "
                f"{np.ravel(vp)[0]:.7g} V: no static equilibrium exists beyond pull-in "
                "(valid range 0 <= V < V_p)"
            )
    return _finish(out, out.result, "mirror.static_equilibrium", throw)


class Branches(eqx.Module):
    """Equilibrium curve of Fig. 6.1 sampled along r = beta theta/(1 - u) in (0, 1)."""

    voltage: Float[Array, " n"]
    theta: Float[Array, " n"]
    u: Float[Array, " n"]
    stable: Array
    result: RESULTS = eqx.field(default_factory=lambda: RESULTS.successful)


def equilibrium_branches(
    params: MirrorParams, num: int = 400, *, electrostatics: Electrostatics = "small-angle",
    r_max: float = 0.995, throw: bool = True,
) -> Branches:
    """Both equilibrium branches versus voltage, exact (no root solve in V).

    ``num`` points (2 <= num <= 10^6) along r in [1e-4, ``r_max``], 1e-4 < r_max < 1.
    Stability is decided by the Hessian of the total potential energy: an equilibrium is
    stable when the symmetric part of dR/dx (in energy-consistent scaling) is negative
    definite, which on this curve is the segment below the fold. Invalid traced
    parameters raise (``throw=True``, `equinox.error_if` naming the field) or, with
    ``throw=False``, give NaN curves, ``stable`` False and ``result`` =
    ``RESULTS.invalid_input`` (per lane under `jax.vmap`: the other lanes keep their exact
    values).
    """
    require_x64("mirror.equilibrium_branches")
    _check_throw(throw)
    _Static.check_electrostatics(electrostatics)
    _check_int("num", num, 2, _MAX_BRANCH_POINTS)
    _check_real("r_max", r_max, 1e-4, 1.0, lo_open=True, hi_open=True)
    params = _arrays(params)
    check = _check_ops(throw, params)
    out = _branches_core(params, int(num), electrostatics, float(r_max), check)
    if throw and not check:
        _raise_invalid(params, out.result, "mirror.equilibrium_branches")
    return out


_MAX_BRANCH_POINTS = 1_000_000


@eqx.filter_jit
def _branches_core(params, num, electrostatics, r_max, throw):
    params, bad = _guard(params, throw)
    problem = _Static.of(params, electrostatics)
    rs = jnp.linspace(1e-4, r_max, num)
    th, uu, nu = jax.vmap(lambda r: _branch_point(r, problem))(rs)

    def is_stable(t, u_, n):
        jac = jax.jacfwd(_residual)(jnp.stack([t, u_]), n, problem)
        # Row 2 of R is scaled by 1/kappa relative to the energy gradient: undo it so
        # that the matrix is the (negative) Hessian of the total potential.
        hess = -jnp.diag(jnp.array([1.0, problem.kappa])) @ jac
        return jnp.all(jnp.linalg.eigvalsh(0.5 * (hess + hess.T)) > 0)

    stable = jax.vmap(is_stable)(th, uu, nu)
    out = Branches(voltage=params.voltage_scale * jnp.sqrt(nu), theta=th, u=uu,
                   stable=stable & ~bad, result=RESULTS.successful)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda b: b.result, out, result)


# Grid points of one pull-in map: without ``chunk`` all points are one vectorised solve
# (a few kB of intermediates per point); beyond this, pass ``chunk``.
_MAX_MAP_UNCHUNKED = 1_000_000
_MAX_MAP = 100_000_000


def pull_in_map(
    params: MirrorParams, alphas, betas, *, kappa=None,
    electrostatics: Electrostatics = "small-angle", chunk: int | None = None,
    mesh=None, progress=None,
):
    """Exact pull-in over an (alpha, beta) grid: one vmapped call (Figs. 6.2-6.3).

    ``kappa`` (optional, finite and > 0) is set by varying the beam length l
    (kappa ~ 1/l^2, (6.10)), keeping the cross-section, the mirror and the gap:
    l = l_0 sqrt(kappa_0 / kappa). The nondimensional theta_p, u_p depend only on
    (kappa, alpha, beta); V_p also on the dimension varied, so this choice is part of
    the map.

    ``chunk`` (a positive integer) bounds memory (elements per step); without it at most
    10^6 grid points, with it 10^8. ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the grid over devices and hosts;
    ``progress=True`` prints chunk progress. The numbers do not depend on these.

    ``alphas``, ``betas``: real scalars or non-empty 1-D arrays (else ``TypeError`` /
    ``ValueError`` naming them). Returns ``(theta_p, u_p, V_p, result)`` arrays of shape
    (len(alphas), len(betas));
    points with alpha >= beta (or outside [0, 1], or NaN) are not electrodes and are NaN
    with ``RESULTS.invalid_input``; a point whose solve failed is NaN beside its result
    code. Invalid traced parameters or ``kappa`` (under `jax.jit`) make every point NaN
    with ``RESULTS.invalid_input``.
    """
    require_x64("mirror.pull_in_map")
    _Static.check_electrostatics(electrostatics)
    _check_int("chunk", chunk, 1, None, none_ok=True)
    conv = {}
    for name, x in (("alphas", alphas), ("betas", betas)):
        try:
            if isinstance(x, (str, bytes)):  # (jnp.asarray would read 'a' as a dtype alias)
                raise TypeError
            conv[name] = jnp.asarray(x)
        except (TypeError, ValueError):
            raise TypeError(f"{name} = {x!r}: expected a real scalar or 1-D array of "
                            "electrode edges (fractions of the half-width, in [0, 1])") from None
    a_in, b_in = conv["alphas"], conv["betas"]
    for name, x in (("alphas", a_in), ("betas", b_in)):
        if x.ndim > 1 or not (jnp.issubdtype(x.dtype, jnp.floating)
                              or jnp.issubdtype(x.dtype, jnp.integer)):
            raise ValueError(f"{name}: expected a real scalar or 1-D array, got shape "
                             f"{x.shape} and dtype {x.dtype}")
        if x.size == 0:
            raise ValueError(f"{name}: the grid is empty (shape {x.shape}): pass at least "
                             "one value")
    size = a_in.size * b_in.size
    if size > (_MAX_MAP if chunk or mesh is not None else _MAX_MAP_UNCHUNKED):
        raise ValueError(
            f"pull_in_map: the grid has {size} points, more than the budget of "
            f"{_MAX_MAP_UNCHUNKED} without chunk (pass chunk=N) and {_MAX_MAP} with it")
    params = _arrays(params)
    if kappa is not None:
        kc = concrete_values(kappa)
        if kc is not None and (kc.ndim != 0 or not np.isfinite(kc) or not kc > 0):
            raise ValueError(f"kappa = {kappa!r} is invalid: must be a finite scalar > 0")
        kappa = jnp.asarray(kappa, float)
    A, B = jnp.meshgrid(a_in.astype(float), b_in.astype(float), indexing="ij")
    if mesh is None and progress is None:
        return _map_core(params, A, B, electrostatics, chunk, kappa)
    # Sharded over a device mesh (and/or chunked with progress): an eager sweep.
    from ..numerics import sweep

    params, bad = _map_params(params, kappa)
    valid = (A >= 0) & (A < B) & (B <= 1) & ~bad
    out = sweep(_MAP_POINT[electrostatics], (A.ravel(), B.ravel(), valid.ravel()), params,
                chunk=chunk, mesh=mesh, progress=progress)
    return _map_finish(A, B, valid, *out)


def _map_params(params, kappa):
    """Traced check of the map's parameters (all but alpha, beta: those are the grid)
    and kappa; an invalid set is replaced by harmless values, its points masked."""
    params, bad = _guard(params, False, skip=("alpha", "beta"))
    if kappa is not None:
        k_ok = (kappa > 0) & (kappa < jnp.inf)
        bad = bad | ~k_ok
        kappa = _replace(~k_ok, params.kappa, kappa)
        params = eqx.tree_at(lambda p: p.beam_length, params,
                             params.beam_length * jnp.sqrt(params.kappa / kappa))
    return params, bad


def _make_map_point(electrostatics: str):
    def point(ab, params):
        a, b, ok = ab
        # Invalid electrodes are replaced by a harmless one and masked afterwards, so
        # that they cannot slow down or poison the vectorised Newton iterations.
        p = eqx.tree_at(lambda q: (q.alpha, q.beta), params,
                        (_replace(~ok, 0.1, a), _replace(~ok, 0.9, b)))
        pi = _pull_in_raw(p, electrostatics)
        return pi.theta, pi.u, pi.voltage, pi.result._value

    return point


# Module-level per-point functions: `sweep` caches its compiled (sharded) sweep on them.
_MAP_POINT = {e: _make_map_point(e) for e in ("small-angle", "exact")}


def _map_finish(A, B, valid, th, u, v, res):
    shape = A.shape
    res = jnp.where(valid, res.reshape(shape), RESULTS.invalid_input._value)
    ok = res == RESULTS.successful._value  # failed points are NaN beside their code
    th, u, v = (jnp.where(ok, jnp.asarray(x).reshape(shape), jnp.nan) for x in (th, u, v))
    return th, u, v, res


@eqx.filter_jit
def _map_core(params, A, B, electrostatics: str, chunk, kappa=None):
    from ..numerics import sweep

    params, bad = _map_params(params, kappa)
    valid = (A >= 0) & (A < B) & (B <= 1) & ~bad
    out = sweep(_MAP_POINT[electrostatics], (A.ravel(), B.ravel(), valid.ravel()), params,
                chunk=chunk)
    return _map_finish(A, B, valid, *out)
