"""Periodic orbits of periodically forced ODEs: shooting, monodromy, Floquet multipliers.

For ``y' = f(t, y, args)`` with f periodic in t of period P, a P-periodic orbit is a
fixed point of the period map, found by single shooting:

    S(y0) = phi_P(y0) - y0 = 0,

solved by Newton (optimistix via `jaxshape.numerics.newton_solve`). The flow phi is a
diffrax solve with a fixed number of Tsit5 steps per period (deterministic cost, vmaps,
and forward-mode differentiable with `diffrax.ForwardMode`), so the monodromy matrix
Phi = d phi_P / d y0 is an exact autodiff Jacobian of the discrete flow, not a finite
difference. Its eigenvalues are the Floquet multipliers: the orbit is asymptotically
stable when all lie inside the unit circle; a multiplier leaving through +1 is a (cyclic)
fold or branch point, through -1 a period doubling, a complex pair a Neimark-Sacker
(torus) bifurcation: the quasi-periodic responses of Fig. 9.5.

`ShootingResidual` packages S(y0; p) for `jaxshape.numerics.continuation` with the
forcing frequency as the continuation parameter (``kind="periodic"``).
"""

from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._x64 import require_x64
from ._roots import RESULTS, newton_solve


_MAX_FLOW_STEPS = 1_000_000  # fixed steps of one flow (memory of the forward-mode pass)


def _check_steps(num_steps, name="num_steps", hi=_MAX_FLOW_STEPS):
    if isinstance(num_steps, bool) or not isinstance(num_steps, (int, np.integer)) \
            or not 1 <= num_steps <= hi:
        raise ValueError(f"{name} = {num_steps!r} is invalid: must be an integer in "
                         f"[1, {hi}]")


def flow(vector_field: Callable, y0, t0, t1, args=None, *, num_steps: int = 128,
         saveat: diffrax.SaveAt | None = None, solver: diffrax.AbstractSolver | None = None):
    """phi_{t0 -> t1}(y0): ``num_steps`` equal steps of ``solver`` (default diffrax Tsit5;
    forward-mode differentiable). Returns y(t1), or the diffrax ``ys`` when ``saveat`` is
    given."""
    _check_steps(num_steps)
    t0 = jnp.asarray(t0, dtype=float)
    t1 = jnp.asarray(t1, dtype=float)
    dt = (t1 - t0) / num_steps
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(vector_field), diffrax.Tsit5() if solver is None else solver,
        t0, t1, dt, y0, args,
        stepsize_controller=diffrax.ConstantStepSize(),
        saveat=saveat if saveat is not None else diffrax.SaveAt(t1=True),
        adjoint=diffrax.ForwardMode(), max_steps=num_steps + 1,
    )
    return sol.ys if saveat is not None else sol.ys[-1]


def monodromy(vector_field: Callable, y0, period, args=None, *, num_steps: int = 128):
    """Phi = d phi_P(y0) / d y0 by forward-mode autodiff through the flow."""
    return jax.jacfwd(lambda y: flow(vector_field, y, 0.0, period, args,
                                     num_steps=num_steps))(y0)


def floquet_multipliers(vector_field: Callable, y0, period, args=None, *,
                        num_steps: int = 128):
    """Eigenvalues of the monodromy matrix (complex, unsorted)."""
    return jnp.linalg.eigvals(monodromy(vector_field, y0, period, args,
                                        num_steps=num_steps))


class PeriodicOrbit(eqx.Module):
    """A periodic orbit: initial state ``y0`` at t = 0, ``period``, Floquet
    ``multipliers``, ``stable`` (all |mu| < 1) and a `RESULTS` code."""

    y0: Float[Array, " n"]
    period: Float[Array, ""]
    multipliers: Array
    stable: Array
    result: RESULTS


def _shoot_res(y, a):
    vf, period, args, num_steps = a
    return flow(vf, y, 0.0, period, args, num_steps=num_steps) - y


@eqx.filter_jit
def _orbit_core(vector_field, y0, period, args, num_steps, tol, max_steps):
    y, res = newton_solve(_shoot_res, y0, (vector_field, period, args, num_steps),
                          rtol=tol, atol=tol, max_steps=max_steps)
    mu = floquet_multipliers(vector_field, y, period, args, num_steps=num_steps)
    ok = jnp.all(jnp.isfinite(y))
    res = RESULTS.where((res == RESULTS.successful) & ~ok, RESULTS.nonlinear_divergence,
                        res)
    return PeriodicOrbit(y0=y, period=period, multipliers=mu,
                         stable=jnp.all(jnp.abs(mu) < 1.0), result=res)


def periodic_orbit(vector_field: Callable, y0, period, args=None, *,
                   num_steps: int = 128, tol: float = 1e-10, max_steps: int = 32,
                   throw: bool = True) -> PeriodicOrbit:
    """Periodic orbit of the ``period``-periodic ``vector_field(t, y, args)`` by shooting
    from the guess ``y0``. With ``throw=True`` a failed Newton raises."""
    require_x64("numerics.periodic_orbit")
    _check_steps(num_steps)
    _check_steps(max_steps, "max_steps", 10_000)
    if not callable(vector_field):
        raise TypeError(f"vector_field = {vector_field!r}: must be callable (t, y, args)")
    if isinstance(throw, bool) is False:
        raise TypeError(f"throw = {throw!r}: must be True or False")
    t = tol if isinstance(tol, jax.core.Tracer) else float(tol)
    if not isinstance(t, jax.core.Tracer) and not (0 < t < 1):
        raise ValueError(f"tol = {tol!r} is invalid: must be in (0, 1)")
    period_c = jnp.asarray(period, dtype=float)
    if period_c.ndim != 0:
        raise ValueError(f"period: expected a scalar, got shape {period_c.shape}")
    if not isinstance(period_c, jax.core.Tracer) and not bool(
            (period_c > 0) & jnp.isfinite(period_c)):
        raise ValueError(f"period = {float(period_c)!r} is invalid: must be finite and > 0")
    if jnp.ndim(y0) != 1:
        raise ValueError(f"y0: expected a 1-D state vector, got shape {jnp.shape(y0)}")
    out = _orbit_core(vector_field, jnp.asarray(y0, dtype=float), period_c, args,
                      num_steps, tol, max_steps)
    if throw and not out.result.is_traced() and bool(out.result != RESULTS.successful):
        raise RuntimeError(f"numerics.periodic_orbit did not converge: {RESULTS[out.result]}"
                           " (pass throw=False to get the result code)")
    return out


class ShootingResidual(eqx.Module):
    """S(y0; p) = phi_{P(p)}(y0) - y0 for continuation in the parameter p.

    ``vector_field(t, y, (p, args))`` and ``period(p, args)`` (the forcing period, or a
    multiple of it for subharmonic orbits) are static; ``num_steps`` steps of Tsit5 per orbit.
    ``y_scale`` scales the unknowns (y = y_scale * yhat) so that positions and velocities
    of very different magnitude weigh alike in Newton and in the arclength.
    """

    vector_field: Callable = eqx.field(static=True)
    period: Callable = eqx.field(static=True)
    num_steps: int = eqx.field(static=True)
    y_scale: Any = None

    def _ys(self):
        return 1.0 if self.y_scale is None else self.y_scale

    def __call__(self, yhat, p, args):
        ys = self._ys()
        y = yhat * ys
        out = flow(self.vector_field, y, 0.0, self.period(p, args), (p, args),
                   num_steps=self.num_steps)
        return (out - y) / ys

    def multipliers(self, yhat, p, args):
        """Floquet multipliers at (yhat, p) (a ``spectrum`` for `continuation`)."""
        return _multipliers(self, yhat, p, args)


@eqx.filter_jit
def _multipliers(sr: ShootingResidual, yhat, p, args):
    ys = sr._ys()
    jac = jax.jacfwd(lambda y: flow(sr.vector_field, y, 0.0, sr.period(p, args), (p, args),
                                    num_steps=sr.num_steps))(yhat * ys)
    return jnp.linalg.eigvals(jac)
