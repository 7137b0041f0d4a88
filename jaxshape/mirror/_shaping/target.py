"""The static target of a switching manoeuvre: the voltage that holds a tilt theta_d on
a mirror model (V_2 of the shaper, the last level of an optimized command)."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...numerics import RESULTS, newton_solve, require_x64
from ...numerics._x64 import concrete_values
from .._model import AbstractMirrorModel
from .._static_problem import _arrays, _fold, _guard, _mask, _Static
from ..electrostatics import capacitance_gradient
from .._lumped import LumpedMirror
from .._rom import GalerkinMirror
from .._statics import exact_pull_in
from .results import Target


def _is_concrete_tree(tree) -> bool:
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))


def check_theta(params, theta_d, electrostatics="small-angle", what="theta_d"):
    th = concrete_values(theta_d)
    if th is None:
        return
    pi = exact_pull_in(params, electrostatics=electrostatics)
    tp = float(pi.theta)
    if not np.all(np.isfinite(th)) or np.any(th < 0) or np.any(th >= tp):
        raise ValueError(
            f"{what} = {th} is outside the feasible range 0 <= {what} < theta_p = {tp:.6g} "
            f"(the static pull-in angle, {float(pi.angle):.6g} rad, at V_p = "
            f"{float(pi.voltage):.6g} V): no stable equilibrium holds it")


def _lumped_core(params, theta_d, exact: bool):
    # Given theta, (6.8) R_2 = 0 is one scalar equation for u (nu = theta / c_theta from
    # R_1): Newton, implicit gradients. Start at the gravity sag.
    alpha, beta, kappa, gn = params.alpha, params.beta, params.kappa, params.gravity_load
    tc = params.theta_cr if exact else None

    def r(u, th):
        c_th, c_u = capacitance_gradient(th, u, alpha, beta, tc)
        return th * c_u / (kappa * c_th) + gn - u

    u, res = newton_solve(r, jnp.asarray(gn, float) + 0.0 * theta_d, theta_d)
    c_th, _ = capacitance_gradient(theta_d, u, alpha, beta, tc)
    nu = theta_d / c_th
    e_scale = 0.5 * params.torsional_stiffness * params.theta_cr**2 * theta_d**2
    return Target(params.voltage_scale * jnp.sqrt(nu), theta_d, u, jnp.stack([theta_d, u]),
                  e_scale, params.theta_cr), res


# Concrete inputs (checked on the host by `check_theta`): the plain Newton, no traced
# pull-in and no error_if, so its executable has no host callback and JAX's persistent
# cache stores it (issue 18: the traced check compiled the pull-in fold a second time,
# 8 s of `shape_voltage`'s first call).
_lumped_plain = eqx.filter_jit(_lumped_core)


@eqx.filter_jit
def _lumped_checked(params, theta_d, exact: bool):
    # The traced form of `check_theta` (under jax.jit the eager check cannot run):
    # parameters, 0 <= theta_d < theta_p, and the Newton solve, raised through
    # equinox.error_if.
    params, bad = _guard(params, True)
    theta_p = jax.lax.stop_gradient(
        _fold(_Static.of(params, "exact" if exact else "small-angle")).x[0])
    ok = (theta_d >= 0) & (theta_d < theta_p)
    theta_d = eqx.error_if(theta_d, ~ok, "target_voltage: theta_d is outside the feasible "
                           "range 0 <= theta_d < theta_p (the static pull-in angle): no "
                           "stable equilibrium holds it")
    out, res = _lumped_core(params, jnp.where(ok, theta_d, 0.0), exact)
    out = res.error_if(out, res != RESULTS.successful)
    return _mask(out, bad | ~ok)


@eqx.filter_jit
def _rom_core(model, theta_d, x_guess, v_guess):
    def r(y, a):
        mdl, th = a
        x, v = y[:-1], y[-1]
        res = mdl.residual(x, mdl.gamma_6(v))
        return jnp.concatenate([res, (mdl.mirror_state(x)[0] - th)[None]])

    y, res = newton_solve(r, jnp.concatenate([x_guess, v_guess[None]]), (model, theta_d))
    x = y[:-1]
    th, u = model.mirror_state(x)
    p, _ = model.split(x)
    return Target(y[-1], th, u, x, jnp.sum(model.torsion.Lambda * p**2),
                  model.params.theta_cr), res


def target_voltage(model: AbstractMirrorModel, theta_d) -> Target:
    """Static voltage [V] that holds the nondimensional tilt theta_d (theta_hat /
    theta_cr) on the mirror ``model``, with the deflection and coordinates there
    (`Target`).

    - `LumpedMirror`: V_2 and u_d of the static solution (6.8) (Newton in u with
      nu = theta / c_theta; differentiable, traceable: under `jax.jit` a theta_d out of
      range raises through `equinox.error_if`).
    - `GalerkinMirror`: grad Pi(x; gamma_6(V)) = 0 and theta_m(x) = theta_d solved together
      by Newton, from the ROM equilibrium at the lumped model's voltage.

    Valid range 0 <= theta_d < theta_p (the exact static pull-in angle of the model's
    electrostatics; the ROM's is close): outside it a `ValueError` names the value and
    the range. Other models: a `TypeError` (the target needs the model's static
    residual)."""
    require_x64("mirror.target_voltage")
    if isinstance(model, LumpedMirror):
        check_theta(model.params, theta_d, model.electrostatics)
        params, th = _arrays(model.params), jnp.asarray(theta_d, float)
        if concrete_values(th) is None or not _is_concrete_tree(params):
            return _lumped_checked(params, th, model.exact)
        out, res = _lumped_plain(params, th, model.exact)
        if res != RESULTS.successful:  # the message error_if gives under jit
            raise RuntimeError(f"target_voltage: {RESULTS[res]} (theta_d = {theta_d})")
        return out
    if isinstance(model, GalerkinMirror):
        if concrete_values(theta_d) is None:
            raise TypeError("target_voltage: on a GalerkinMirror theta_d must be concrete "
                            "(not traced)")
        params = _arrays(model.params)
        check_theta(params, theta_d, model.electrostatics)
        v_l = target_voltage(LumpedMirror(params, electrostatics=model.electrostatics),
                             theta_d).voltage
        x_g = model.equilibrium(v_l)
        out, res = _rom_core(model, jnp.asarray(theta_d, float), x_g, v_l)
        if res != RESULTS.successful or not bool(jnp.isfinite(out.voltage)):
            raise RuntimeError(f"target_voltage: Newton failed on the ROM for theta_d = "
                               f"{theta_d}")
        return out
    raise TypeError(f"target_voltage: model must be a LumpedMirror or a GalerkinMirror, got "
                    f"{type(model).__name__}")
