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
from .params import MirrorParams
# The static problem, its explicit branch and the fold system are shared with the ROM
# and the frequency sweeps (rom.py, frequencies.py).
from ._static_problem import (  # noqa: F401  (re-exported for those modules)
    PullIn, _arrays, _branch_point, _finish, _fold, _is_concrete, _residual, _Static,
)

Electrostatics = Literal["small-angle", "exact"]


@eqx.filter_jit
def _pull_in_core(params: MirrorParams, electrostatics: str) -> PullIn:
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


def exact_pull_in(
    params: MirrorParams, *, electrostatics: Electrostatics = "small-angle",
    throw: bool = True,
) -> PullIn:
    """Exact pull-in of the mirror: (6.8) and (6.9) solved simultaneously.

    Differentiable: ``jax.grad(lambda p: exact_pull_in(p).voltage)(params)`` uses the
    implicit function theorem on the fold system. Vectorises under `jax.vmap`.
    With ``throw=True`` a failed solve raises; with ``throw=False`` check ``.result``.
    """
    require_x64("mirror.exact_pull_in")
    _Static.check_electrostatics(electrostatics)
    out = _pull_in_core(_arrays(params), electrostatics)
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


@eqx.filter_jit
def _equilibrium_core(params, voltage, stable_branch, electrostatics: str) -> Equilibrium:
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
    # The branch is a traced flag, so one compilation serves both branches.
    lo = jnp.where(stable_branch, 0.0, r_p)
    hi = jnp.where(stable_branch, r_p, 0.999)
    sign = jnp.where(stable_branch, 1.0, -1.0)
    target = jax.lax.stop_gradient(jnp.minimum(nu, nu_p))

    def bisect(_, lh):
        lo_, hi_ = lh
        mid = 0.5 * (lo_ + hi_)
        _, _, nu_mid = _branch_point(mid, problem)
        below = sign * (nu_mid - target) < 0
        return jnp.where(below, mid, lo_), jnp.where(below, hi_, mid)

    lo, hi = jax.lax.fori_loop(0, 60, bisect, (lo, hi))
    th0, u0, _ = _branch_point(0.5 * (lo + hi), problem)
    x0 = jax.lax.stop_gradient(jnp.stack([th0, u0]))
    x, res = newton_solve(lambda x, a: _residual(x, a[0], a[1]), x0, (nu, problem))
    result = RESULTS.where(beyond, RESULTS.beyond_pull_in, res)
    x = jnp.where(beyond, jnp.nan, x)
    theta, u = x[0], x[1]
    return Equilibrium(voltage=voltage, theta=theta, u=u, angle=theta * params.theta_cr,
                       deflection=u * params.gap,
                       stable=jnp.asarray(stable_branch) & ~beyond,
                       pull_in_voltage=params.voltage_scale * jnp.sqrt(nu_p), result=result)


def static_equilibrium(
    params: MirrorParams, voltage, *, branch: Literal["stable", "unstable"] = "stable",
    electrostatics: Electrostatics = "small-angle", throw: bool = True,
) -> Equilibrium:
    """Exact static equilibrium (6.8) at ``voltage`` [V] on the stable or unstable branch.

    Below pull-in there are exactly two equilibria (Fig. 6.1); above it none. Called with
    concrete values and ``throw=True``, a voltage beyond pull-in raises ``ValueError``
    naming V and V_p. Under `jax.jit` the result code ``RESULTS.beyond_pull_in`` is
    returned (``throw=False``), or raised through `equinox.error_if` (``throw=True``).
    """
    require_x64("mirror.static_equilibrium")
    _Static.check_electrostatics(electrostatics)
    if branch not in ("stable", "unstable"):
        raise ValueError(f"branch={branch!r}: valid values are 'stable' and 'unstable'")
    v_conc = concrete_values(voltage)
    if v_conc is not None and (not np.all(np.isfinite(v_conc)) or (v_conc < 0).any()):
        raise ValueError(f"voltage = {v_conc!r} V is invalid: must be finite and >= 0 V")
    out = _equilibrium_core(_arrays(params), jnp.asarray(voltage, dtype=float),
                            jnp.asarray(branch == "stable"), electrostatics)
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


def equilibrium_branches(
    params: MirrorParams, num: int = 400, *, electrostatics: Electrostatics = "small-angle",
    r_max: float = 0.995,
) -> Branches:
    """Both equilibrium branches versus voltage, exact (no root solve in V).

    Stability is decided by the Hessian of the total potential energy: an equilibrium is
    stable when the symmetric part of dR/dx (in energy-consistent scaling) is negative
    definite, which on this curve is the segment below the fold.
    """
    require_x64("mirror.equilibrium_branches")
    return _branches_core(_arrays(params), num, electrostatics, r_max)


@eqx.filter_jit
def _branches_core(params, num, electrostatics, r_max):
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
    return Branches(voltage=params.voltage_scale * jnp.sqrt(nu), theta=th, u=uu,
                    stable=stable)


def pull_in_map(
    params: MirrorParams, alphas, betas, *, kappa=None,
    electrostatics: Electrostatics = "small-angle", chunk: int | None = None,
    mesh=None, progress=None,
):
    """Exact pull-in over an (alpha, beta) grid: one vmapped call (Figs. 6.2-6.3).

    ``kappa`` (optional) is set by varying the beam length l (kappa ~ 1/l^2, (6.10)),
    keeping the cross-section, the mirror and the gap: l = l_0 sqrt(kappa_0 / kappa).
    The nondimensional theta_p, u_p depend only on (kappa, alpha, beta); V_p also on the
    dimension varied, so this choice is part of the map.

    ``chunk`` bounds memory (elements per step); ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the grid over devices and hosts;
    ``progress=True`` prints chunk progress. The numbers do not depend on these.

    Returns ``(theta_p, u_p, V_p, result)`` arrays of shape (len(alphas), len(betas));
    points with alpha >= beta are not electrodes and are NaN with ``RESULTS.invalid_input``;
    a point whose solve failed is NaN beside its result code.
    """
    require_x64("mirror.pull_in_map")
    params = _arrays(params)
    if kappa is not None:
        params = eqx.tree_at(lambda p: p.beam_length, params,
                             params.beam_length * jnp.sqrt(params.kappa / kappa))
    A, B = jnp.meshgrid(jnp.asarray(alphas, float), jnp.asarray(betas, float), indexing="ij")
    if mesh is None and progress is None:
        return _map_core(params, A, B, electrostatics, chunk)
    # Sharded over a device mesh (and/or chunked with progress): an eager sweep.
    from ..numerics import sweep

    valid = (A >= 0) & (A < B) & (B <= 1)
    out = sweep(_MAP_POINT[electrostatics], (A.ravel(), B.ravel(), valid.ravel()), params,
                chunk=chunk, mesh=mesh, progress=progress)
    return _map_finish(A, B, valid, *out)


def _make_map_point(electrostatics: str):
    def point(ab, params):
        a, b, ok = ab
        # Invalid electrodes are replaced by a harmless one and masked afterwards, so
        # that they cannot slow down or poison the vectorised Newton iterations.
        p = eqx.tree_at(lambda q: (q.alpha, q.beta), params,
                        (jnp.where(ok, a, 0.1), jnp.where(ok, b, 0.9)))
        pi = _pull_in_core(p, electrostatics)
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
def _map_core(params, A, B, electrostatics: str, chunk):
    from ..numerics import sweep

    valid = (A >= 0) & (A < B) & (B <= 1)
    out = sweep(_MAP_POINT[electrostatics], (A.ravel(), B.ravel(), valid.ravel()), params,
                chunk=chunk)
    return _map_finish(A, B, valid, *out)
