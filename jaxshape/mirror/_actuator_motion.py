"""Motion of a user's electrostatic actuator: simulation of piecewise-constant voltage
commands and command design (energy-balance two-step, optimized by gradient).

See `jaxshape.mirror._actuator` for the interface and the overview; the public names
are re-exported by `jaxshape.mirror`.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ..numerics import RESULTS
from ._actuator import (
    AbstractElectrostaticActuator,
    _cap,
    _check_model,
    _damping,
    _energy,
    _equilibrium,
    _grad_c,
    _grad_u,
    _guard_finite,
    _mass,
    _n,
    _raise,
    _rest,
    _scales,
    _value_and_jacfwd,
    actuator_equilibrium,
)


# ------------------------------------------------------------------- simulation
class VoltageCommand(eqx.Module):
    """Piecewise-constant voltage: ``levels[i]`` [V] on [switch_times[i-1],
    switch_times[i]) with switch_times [s] increasing from 0; the last level is held."""

    levels: Float[Array, " m"]
    switch_times: Float[Array, " m-1"]

    def __init__(self, levels, switch_times=()):
        self.levels = jnp.atleast_1d(jnp.asarray(levels, float))
        self.switch_times = jnp.atleast_1d(jnp.asarray(switch_times, float)) \
            if np.size(switch_times) else jnp.zeros(0)

    def __check_init__(self):
        if self.levels.ndim != 1 or self.switch_times.shape != (self.levels.shape[0] - 1,):
            raise ValueError(f"VoltageCommand: {self.levels.shape[0]} levels need "
                             f"{self.levels.shape[0] - 1} switch_times, got shape "
                             f"{self.switch_times.shape}")
        for name in ("levels", "switch_times"):
            v = getattr(self, name)
            if isinstance(v, jax.core.Tracer):
                continue
            v = np.asarray(v)
            if not np.all(np.isfinite(v)):
                raise ValueError(f"VoltageCommand.{name} = {v}: must be finite")
            if name == "switch_times" and (np.any(v < 0) or np.any(np.diff(v) < 0)):
                raise ValueError(f"VoltageCommand.switch_times = {v}: must be >= 0 and "
                                 "non-decreasing [s]")

    def voltage(self, t):
        """V(t) [V]."""
        return self.levels[jnp.searchsorted(self.switch_times, t, side="right")]


class ActuatorSolution(eqx.Module):
    """Simulated response: times ``ts`` [s], displacement ``x`` (N, n) [m], velocity
    ``v`` (N, n) [m/s], applied ``voltage`` (N,) [V], and a `RESULTS` code."""

    ts: Float[Array, " N"]
    x: Float[Array, "N n"]
    v: Float[Array, "N n"]
    voltage: Float[Array, " N"]
    result: RESULTS


def _vector_field(t, yhat, args):
    """d(yhat)/d(sigma) in a segment's rescaled time sigma in [0, 1] (t = ta + sigma
    (tb - ta)), so that the switch times enter smoothly and jax.grad w.r.t. them is exact;
    yhat = y / scale."""
    model, volt, dur, scale, minv, cd = args
    n = yhat.shape[0] // 2
    y = yhat * scale
    x, v = y[:n], y[n:]
    acc = minv @ (-_grad_u(model, x) - cd @ v + 0.5 * volt ** 2 * _grad_c(model, x))
    return dur * jnp.concatenate([v, acc]) / scale


def _segment(model, y0, volt, ta, tb, scale, minv, cd, sigmas, rtol, adjoint=None):
    dur = tb - ta
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_vector_field), diffrax.Tsit5(), 0.0, 1.0, 0.02, y0 / scale,
        (model, volt, dur, scale, minv, cd),
        saveat=diffrax.SaveAt(t1=True, ts=sigmas) if sigmas is not None
        else diffrax.SaveAt(t1=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=rtol),
        adjoint=diffrax.RecursiveCheckpointAdjoint() if adjoint is None else adjoint,
        max_steps=100_000, throw=False)
    ok = sol.result == diffrax.RESULTS.successful
    if sigmas is None:
        return sol.ys[-1] * scale, None, ok
    return sol.ys[-1] * scale, sol.ys[:-1] * scale, ok


def _state_scale(model):
    length, _, k0 = _scales(model)
    m = _mass(model)
    om = jnp.sqrt(jnp.max(jnp.linalg.eigvals(jnp.linalg.solve(m, k0)).real))
    n = m.shape[0]
    return jnp.concatenate([jnp.full(n, length), jnp.full(n, length * om)]), om


def _simulate(model, command, ts, y0, damped, rtol):
    m = _mass(model)
    n = m.shape[0]
    minv = jnp.linalg.inv(m)
    cd = _damping(model) if damped else jnp.zeros((n, n))
    scale, _ = _state_scale(model)
    scale = jax.lax.stop_gradient(scale)
    bounds = jnp.concatenate([jnp.zeros(1), command.switch_times, ts[-1:]])
    bounds = jnp.minimum(bounds, ts[-1])
    y = y0
    xs = jnp.zeros((ts.shape[0], 2 * n))
    ok = jnp.asarray(True)
    nseg = command.levels.shape[0]
    for i in range(nseg):
        ta, tb = bounds[i], bounds[i + 1]
        dur = tb - ta
        sig = jnp.clip((ts - ta) / jnp.where(dur > 0, dur, 1.0), 0.0, 1.0)
        y_end, ys, oki = _segment(model, y, command.levels[i], ta, tb, scale, minv, cd,
                                  sig, rtol)
        inside = (ts >= ta) & ((ts < tb) if i < nseg - 1 else (ts <= tb))
        xs = jnp.where(inside[:, None], ys, xs)
        y, ok = y_end, ok & oki
    res = RESULTS.where(ok & jnp.all(jnp.isfinite(xs)), RESULTS.successful,
                        RESULTS.nonlinear_divergence)
    return ActuatorSolution(ts=ts, x=xs[:, :n], v=xs[:, n:], voltage=jax.vmap(
        command.voltage)(ts), result=res)


@eqx.filter_jit
def _simulate_jit(model, command, ts, y0, damped, rtol):
    return _simulate(model, command, _guard_finite(model, ts), y0, damped, rtol)


def simulate_actuator(model: AbstractElectrostaticActuator, command: VoltageCommand, ts,
                      *, y0=None, damped: bool = True, rtol: float = 1e-10,
                      throw: bool = True) -> ActuatorSolution:
    """Response [m, m/s] to a piecewise-constant voltage ``command`` at times ``ts`` [s]
    (increasing, from t = 0), from rest (or the state ``y0`` = (x, v)).

    M x'' + C_d x' + grad U(x) = 1/2 V(t)^2 grad C(x), diffrax Tsit5 with a PID step
    controller (``rtol`` on the state scaled by the electrode length and the rest
    frequency), one solve per level in rescaled time, so gradients with respect to the
    levels and switch times are exact. ``damped=False`` drops C_d. A solve that fails
    (e.g. contact after dynamic pull-in: the capacitance diverges) gives
    ``RESULTS.nonlinear_divergence`` (raises with ``throw=True``).
    """
    model = _check_model(model, "simulate_actuator")
    if not isinstance(command, VoltageCommand):
        raise TypeError(f"command must be a jaxshape.mirror.VoltageCommand, got "
                        f"{type(command).__name__}")
    ts = jnp.atleast_1d(jnp.asarray(ts, float))
    tv = None if isinstance(ts, jax.core.Tracer) else np.asarray(ts)
    if tv is not None and (tv.ndim != 1 or np.any(tv < 0) or np.any(np.diff(tv) < 0)
                           or not np.all(np.isfinite(tv))):
        raise ValueError("ts: expected finite, non-negative, non-decreasing times [s]")
    n = _n(model)
    if y0 is None:
        y0 = jnp.concatenate([_rest(model), jnp.zeros(n)])
    y0 = jnp.asarray(y0, float)
    if y0.shape != (2 * n,):
        raise ValueError(f"y0: expected shape ({2 * n},) = (x, v), got {y0.shape}")
    out = _simulate_jit(model, command, ts, y0, damped, rtol)
    _raise(out.result, "simulate_actuator", throw)
    return out


# ------------------------------------------------------------------- commands
class ActuatorCommand(eqx.Module):
    """A designed voltage ``command``, its ``target`` displacement [m] (the equilibrium
    at the held level), ``residual_energy`` [J] of the vibration about the target at the
    last switch (kinetic + potential, undamped model for `two_step_command`, the model's
    damping for `optimize_actuator_command`), ``history`` of the objective (optimizer
    only) and a `RESULTS` code."""

    command: VoltageCommand
    target: Float[Array, " n"]
    residual_energy: Float[Array, ""]
    history: Array | None
    result: RESULTS


def _residual_energy(model, command, target, damped, rtol):
    """Energy of the vibration about the target equilibrium at the last switch [J]."""
    m = _mass(model)
    n = m.shape[0]
    minv = jnp.linalg.inv(m)
    cd = _damping(model) if damped else jnp.zeros((n, n))
    scale = jax.lax.stop_gradient(_state_scale(model)[0])
    y = jnp.concatenate([_rest(model), jnp.zeros(n)])
    ok = jnp.asarray(True)
    bounds = jnp.concatenate([jnp.zeros(1), command.switch_times])
    # only the levels before the last switch move the state that the energy measures
    for i in range(command.levels.shape[0] - 1):
        y, _, oki = _segment(model, y, command.levels[i], bounds[i], bounds[i + 1], scale,
                             minv, cd, None, rtol)
        ok = ok & oki
    x, v = y[:n], y[n:]
    res = RESULTS.where(ok & jnp.all(jnp.isfinite(y)), RESULTS.successful,
                        RESULTS.nonlinear_divergence)
    s = command.levels[-1] ** 2
    pot = (_energy(model, x) - 0.5 * s * _cap(model, x)
           - _energy(model, target) + 0.5 * s * _cap(model, target))
    return 0.5 * v @ m @ v + pot, res


@eqx.filter_jit
def _energy_jit(model, command, damped, rtol):
    eq = _equilibrium(model, command.levels[-1])
    e, res = _residual_energy(model, command, eq.x, damped, rtol)
    return e, eq.x, RESULTS.where(eq.result == RESULTS.successful, res, eq.result)


def actuator_residual_energy(model: AbstractElectrostaticActuator,
                             command: VoltageCommand, *, damped: bool = True,
                             rtol: float = 1e-10):
    """Residual vibration energy [J] about the equilibrium at the command's last level,
    at its last switch: 1/2 v^T M v + Pi(x) - Pi(x_T) with Pi = U - 1/2 V^2 C. Zero
    means the actuator is at rest at the target when the held level starts."""
    model = _check_model(model, "actuator_residual_energy")
    e, _, res = _energy_jit(model, command, damped, rtol)
    _raise(res, "actuator_residual_energy", True)
    return e


@eqx.filter_jit
def _two_step_jit(model, hold, rtol, damped):
    eq = _equilibrium(model, hold)
    m = model
    x0 = _rest(m)
    xt = eq.x
    du = _energy(m, xt) - _energy(m, x0)
    dc = _cap(m, xt) - _cap(m, x0)
    s1 = 2.0 * du / dc                    # Pi_{V1}(x_T) = 0: the undamped peak is x_T
    v1 = jnp.sqrt(jnp.abs(s1))
    mm = _mass(m)
    d = mm @ (xt - x0)
    _, om = _state_scale(m)
    n = x0.shape[0]
    y0 = jnp.concatenate([x0, jnp.zeros(n)])
    scale, _ = _state_scale(m)
    scale = jax.lax.stop_gradient(scale)
    minv = jnp.linalg.inv(mm)
    zero = jnp.zeros((n, n))
    # The first peak: first zero of d . v after t = 0, bracketed on a grid over two
    # rest periods of the undamped response, then Newton on the end of a solve.
    T = 4.0 * jnp.pi / om
    grid = jnp.linspace(0.0, T, 257)
    _, ys, _ = _segment(m, y0, v1, 0.0, T, scale, minv, zero, grid / T, rtol)
    g = ys[:, n:] @ d
    sign_change = (g[1:] <= 0) & (g[:-1] > 0)
    j = jnp.argmax(sign_change)

    ta, tb = grid[j], grid[j + 1]
    t1 = ta - g[j] * (tb - ta) / (g[j + 1] - g[j])
    # Newton on (V_1^2, t_1) so that the step response stops at x_T: d . v(t_1) = 0 and
    # d . (x(t_1) - x_T) = 0 through the simulation, from the undamped energy balance and
    # the bracketed peak. Undamped this only polishes t_1 (V_1 is exact for 1 DOF); with
    # damping it is the energy balance with the damping loss, Pi_{V_1}(x_T) + E_loss = 0.
    cd = _damping(m) if damped else zero
    length = scale[0]
    dn = d / jnp.linalg.norm(d)
    s0, w0 = jax.lax.stop_gradient(s1), jax.lax.stop_gradient(om)

    def conditions(z):
        ye, _, _ = _segment(m, y0, jnp.sqrt(z[0] * s0), 0.0, z[1] / w0, scale, minv,
                            cd, None, rtol, diffrax.ForwardMode())
        return jnp.stack([dn @ ye[n:] / (length * w0), dn @ (ye[:n] - xt) / length])

    def newton2(_, z):
        f, jac = _value_and_jacfwd(conditions, z)
        return z - jnp.linalg.solve(jac, f)

    z = jax.lax.fori_loop(0, 6, newton2, jnp.stack([jnp.asarray(1.0), t1 * w0]))
    s1, t1 = z[0] * s0, z[1] / w0
    v1 = jnp.sqrt(jnp.abs(s1))
    cmd = VoltageCommand(jnp.stack([v1, jnp.asarray(hold, float)]), t1[None])
    e, res = _residual_energy(m, cmd, xt, damped, rtol)
    ok = (eq.result == RESULTS.successful) & jnp.any(sign_change) & (s1 > 0) & \
        (res == RESULTS.successful) & jnp.isfinite(t1)
    return ActuatorCommand(command=cmd, target=xt, residual_energy=e, history=None,
                           result=RESULTS.where(ok, RESULTS.successful,
                                                RESULTS.nonlinear_divergence))


def two_step_command(model: AbstractElectrostaticActuator, hold_voltage, *,
                     damped: bool = True, rtol: float = 1e-10,
                     throw: bool = True) -> ActuatorCommand:
    """Two-step voltage command [V, s] that moves the actuator from rest to the stable
    equilibrium x_T at ``hold_voltage`` with no overshoot (energy balance).

    V_1^2 = 2 (U(x_T) - U(x0)) / (C(x_T) - C(x0)) makes the undamped energy
    Pi_{V_1}(x_T) = 0, so the step response to V_1 comes to rest at x_T (exactly for one
    degree of freedom); the switch time t_1 is that first peak, the first zero of
    (x_T - x0)^T M v(t), found through the undamped simulation (a grid bracket, then
    Newton on t). Holding ``hold_voltage`` from t_1 keeps it there.
    With ``damped=True`` (default) that undamped design is then corrected for the
    model's damping: Newton on (V_1^2, t_1) so that the DAMPED step response stops at
    x_T (velocity and displacement along x_T - x0), i.e. the energy balance with the
    damping loss E_loss (the dissertation's (10.9) with EL). ``residual_energy`` is
    evaluated with the same model (rounding-level for one degree of freedom).
    A ``hold_voltage`` beyond static pull-in has no stable target: ValueError.
    """
    model = _check_model(model, "two_step_command")
    v = None if isinstance(hold_voltage, jax.core.Tracer) else np.asarray(hold_voltage)
    if v is not None and (v.shape != () or not np.isfinite(v) or v <= 0):
        raise ValueError(f"hold_voltage = {hold_voltage!r}: must be a finite scalar > 0 [V]")
    if v is not None:
        eq = actuator_equilibrium(model, hold_voltage, throw=False)
        if bool(eq.result != RESULTS.successful):
            raise ValueError(f"hold_voltage = {float(v):.6g} V has no stable equilibrium "
                             "(beyond static pull-in): a target must be statically stable")
    out = _two_step_jit(model, jnp.asarray(hold_voltage, float), rtol, damped)
    _raise(out.result, "two_step_command", throw)
    return out


def optimize_actuator_command(model: AbstractElectrostaticActuator, hold_voltage,
                              init: VoltageCommand, *, steps: int = 40,
                              optimizer: optax.GradientTransformation | None = None,
                              damped: bool = True, rtol: float = 1e-10,
                              throw: bool = True) -> ActuatorCommand:
    """Levels and switch times of an m-level command (the last level is
    ``hold_voltage``, fixed; ``init`` gives the others and the switch times) minimising
    the residual vibration energy [J] at the last switch, by optax through the
    simulation (`simulate_actuator`'s solver, with the model's damping unless
    ``damped=False``); gradients by reverse mode through diffrax.

    ``optimizer``: default ``optax.lbfgs()`` (zoom line search; the objective is a
    smooth sum of squares); any optax transformation works (e.g. ``optax.adam(1e-2)``,
    which needs many more ``steps``). The variables are dimensionless (levels /
    hold_voltage, durations x the rest angular frequency) and the objective is
    normalised by the energy 1/2 dx^T K0 dx of the move; the best iterate is returned
    with the history of the objective [J].
    """
    model = _check_model(model, "optimize_actuator_command")
    if not isinstance(init, VoltageCommand) or init.levels.shape[0] < 2:
        raise ValueError("init: expected a VoltageCommand with at least two levels")
    if not (isinstance(steps, int) and steps >= 1):
        raise ValueError(f"steps = {steps!r}: must be an integer >= 1")
    v = None if isinstance(hold_voltage, jax.core.Tracer) else np.asarray(hold_voltage)
    if v is not None and (v.shape != () or not np.isfinite(v) or v <= 0):
        raise ValueError(f"hold_voltage = {hold_voltage!r}: must be a finite scalar > 0 [V]")
    out = _optimize_jit(model, jnp.asarray(hold_voltage, float), init, steps, optimizer,
                        damped, rtol)
    _raise(out.result, "optimize_actuator_command", throw)
    return out


@eqx.filter_jit
def _optimize_jit(model, hold, init, steps, optimizer, damped, rtol):
    eq = _equilibrium(model, hold)
    xt = jax.lax.stop_gradient(eq.x)
    _, _, k0 = _scales(model)
    x0 = _rest(model)
    e_ref = 0.5 * (xt - x0) @ k0 @ (xt - x0)
    _, om = _state_scale(model)
    om = jax.lax.stop_gradient(om)

    def unpack(p):
        lv, tau = p
        return VoltageCommand(jnp.concatenate([lv * hold, hold[None]]),
                              jnp.cumsum(jnp.abs(tau)) / om)

    def loss(p):
        e, _ = _residual_energy(model, unpack(p), xt, damped, rtol)
        return e / e_ref

    p0 = (init.levels[:-1] / hold, jnp.diff(init.switch_times, prepend=0.0) * om)
    if optimizer is None:
        opt = optax.lbfgs()
        value_and_grad = optax.value_and_grad_from_state(loss)
    else:
        opt = optax.with_extra_args_support(optimizer)

        def value_and_grad(p, state):
            return jax.value_and_grad(loss)(p)

    def step(c, _):
        p, st, best, fbest = c
        f, g = value_and_grad(p, state=st)
        upd, st = opt.update(g, st, p, value=f, grad=g, value_fn=loss)
        better = f < fbest
        best = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), p, best)
        return (optax.apply_updates(p, upd), st, best, jnp.where(better, f, fbest)), f

    c0 = (p0, opt.init(p0), p0, jnp.asarray(jnp.inf))
    (p, _, best, fbest), hist = jax.lax.scan(step, c0, None, length=steps)
    f_last = loss(p)
    best = jax.tree_util.tree_map(lambda a, b: jnp.where(f_last < fbest, a, b), p, best)
    cmd = unpack(best)
    e, res = _residual_energy(model, cmd, xt, damped, rtol)
    ok = (eq.result == RESULTS.successful) & (res == RESULTS.successful) & jnp.isfinite(e)
    return ActuatorCommand(command=cmd, target=xt, residual_energy=e,
                           history=hist * e_ref,
                           result=RESULTS.where(ok, RESULTS.successful,
                                                RESULTS.nonlinear_divergence))
