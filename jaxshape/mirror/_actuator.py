"""Electrostatic actuators defined by the user: one abstract base, generic pipelines.

A user describes an actuator by subclassing `AbstractElectrostaticActuator` (the
equinox abstract/final pattern, like diffrax's ``AbstractSolver``) with, in SI units,

- ``mass_matrix()``        (n, n) generalised mass [kg, or kg m^2 for rotations];
- ``elastic_energy(x)``    () strain energy of the suspension at displacement x [J];
- ``capacitance(x)``       () capacitance of the electrode pair at x [F]; the
                           electrostatic co-energy at voltage V is 1/2 C(x) V^2;
- ``damping_matrix()``     (n, n) [N s / m]; default: zero, or modal damping at rest
                           with quality factor ``self.quality_factor`` when the model
                           has that attribute;
- ``rest_state()``         (n,) the unloaded position; default zeros(n).

and then calls the generic functions, which take the model object (never a string):

- `actuator_equilibrium(model, V)`: static equilibrium on the stable branch,
  grad U(x) = 1/2 V^2 grad C(x) (Newton, optimistix, implicit gradients);
- `actuator_pull_in(model)`: static pull-in, the fold of that residual with s = V^2
  as the parameter (`jaxshape.numerics.fold_point`; implicit gradients);
- `actuator_frequencies(model, voltages)`: natural frequencies [rad/s] at the stable
  equilibrium, omega^2 the generalised eigenvalues of (K_t, M), K_t = U'' - 1/2 V^2 C'';
- `simulate_actuator(model, command, ts)`: M x'' + C_d x' + grad U = 1/2 V(t)^2 grad C
  under a piecewise-constant `VoltageCommand` (diffrax, one segment per level);
- `dynamic_pull_in(model)`: the smallest step voltage (from rest) that pulls in, by the
  undamped energy criterion: the potential Pi_V(x) = U(x) - U(x0) - 1/2 V^2 (C(x) -
  C(x0)) vanishes at the unstable equilibrium (the energy barrier is zero). Exact for
  one degree of freedom; for several it is the barrier of the saddle on the branch
  through the fold (a safe bound when that saddle is the lowest pass);
- `two_step_command(model, V_hold)`: energy-balance shaping: the first level V_1 makes
  Pi_{V_1} vanish at the target x_T = equilibrium(V_hold), so the undamped step
  response peaks (stops) at x_T; the switch to V_hold is at that peak (first zero of the
  velocity along x_T - x0, found through the simulation);
- `optimize_actuator_command(model, V_hold, init)`: levels and switch times minimising
  the residual vibration energy at the last switch, by optax through the simulation
  (with the model's damping);
- `actuator_residual_energy(model, command)`: that residual energy [J].

Results are `equinox.Module`s in SI units with a `RESULTS` code; with ``throw=True``
(default) a failure raises (eagerly a RuntimeError; under jit through `eqx.error_if`).
"""

import abc

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ..numerics import RESULTS, fold_point, newton_solve, require_x64


# --------------------------------------------------------------------- the interface
class AbstractElectrostaticActuator(eqx.Module):
    """Base of a user-defined electrostatic actuator (subclass it; SI units).

    Implement `mass_matrix`, `elastic_energy` and `capacitance`; optionally override
    `damping_matrix` and `rest_state`. A subclass that leaves an abstract method out
    cannot be constructed (TypeError naming the method). Every floating-point field
    must be finite (checked at construction).
    """

    @abc.abstractmethod
    def mass_matrix(self) -> Float[Array, "n n"]:
        """Generalised mass matrix [kg], symmetric positive definite, shape (n, n)."""

    @abc.abstractmethod
    def elastic_energy(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """Elastic (suspension) energy at displacement x [J], a scalar."""

    @abc.abstractmethod
    def capacitance(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """Capacitance at displacement x [F], a scalar (co-energy 1/2 C V^2)."""

    def damping_matrix(self) -> Float[Array, "n n"]:
        """Damping matrix [N s/m]. Default: modal damping at rest with quality factor
        ``self.quality_factor`` (every mode, c_i = omega_i / Q) if the model has that
        attribute, else zero."""
        n = self.n_dof
        q = getattr(self, "quality_factor", None)
        if q is None:
            return jnp.zeros((n, n))
        m = _mass(self)
        k = jax.hessian(lambda x: _energy(self, x))(_rest(self))
        lm = jnp.linalg.cholesky(m)
        li = jnp.linalg.inv(lm)
        lam, w = jnp.linalg.eigh(li @ k @ li.T)
        om = jnp.sqrt(jnp.maximum(lam, 0.0))
        # C = M Phi diag(omega/Q) Phi^T M with Phi = L^-T W (mass-normalised modes)
        phi = li.T @ w
        return m @ phi @ jnp.diag(om / jnp.asarray(q, float)) @ phi.T @ m

    def rest_state(self) -> Float[Array, " n"]:
        """Unloaded position (zero voltage) [m]. Default zeros(n)."""
        return jnp.zeros(self.n_dof)

    @property
    def n_dof(self) -> int:
        """Number of degrees of freedom, from the mass matrix."""
        return int(jnp.shape(self.mass_matrix())[0])

    def __check_init__(self):
        for path, leaf in jax.tree_util.tree_leaves_with_path(self):
            if isinstance(leaf, jax.core.Tracer):
                continue
            if isinstance(leaf, (float, int, np.ndarray, np.number, jax.Array)) and \
                    not isinstance(leaf, bool):
                v = np.asarray(leaf)
                if np.issubdtype(v.dtype, np.number) and not np.all(np.isfinite(v)):
                    name = jax.tree_util.keystr(path).lstrip(".")
                    raise ValueError(f"{type(self).__name__}.{name} = {v.tolist()!r}: every "
                                     "parameter of an actuator must be finite")


# ----------------------------------------------------- checked calls into the model
def _check_shape(method, out, shape):
    if jnp.shape(out) != tuple(shape):
        raise ValueError(f"{method} returned shape {jnp.shape(out)}; expected "
                         f"{tuple(shape)} (n = {shape[0] if shape else '?'} degrees of "
                         "freedom, from mass_matrix())" if shape else
                         f"{method} returned shape {jnp.shape(out)}; expected a scalar ()")
    return jnp.asarray(out, float)


def _mass(model):
    m = jnp.asarray(model.mass_matrix(), float)
    if m.ndim != 2 or m.shape[0] != m.shape[1] or m.shape[0] == 0:
        raise ValueError(f"{type(model).__name__}.mass_matrix() returned shape "
                         f"{m.shape}; expected a square (n, n) matrix")
    return m


def _n(model):
    return _mass(model).shape[0]


def _rest(model):
    n = _n(model)
    return _check_shape(f"{type(model).__name__}.rest_state()", model.rest_state(), (n,))


def _energy(model, x):
    return _check_shape(f"{type(model).__name__}.elastic_energy(x)",
                        model.elastic_energy(x), ())


def _cap(model, x):
    return _check_shape(f"{type(model).__name__}.capacitance(x)", model.capacitance(x), ())


def _damping(model):
    n = _n(model)
    return _check_shape(f"{type(model).__name__}.damping_matrix()", model.damping_matrix(),
                        (n, n))


def _check_model(model, where):
    """Type, precision and output-shape checks; Python-float fields become arrays (one
    compilation for all parameter values)."""
    if not isinstance(model, AbstractElectrostaticActuator):
        raise TypeError(f"{where}: model must be an instance of a subclass of "
                        f"jaxshape.mirror.AbstractElectrostaticActuator, got "
                        f"{type(model).__name__}")
    require_x64(f"mirror.{where}")
    model = jax.tree_util.tree_map(
        lambda v: jnp.asarray(v, float) if isinstance(v, float) else v, model)
    x0 = _rest(model)
    _energy(model, x0)
    _cap(model, x0)
    _damping(model)
    return model


def _guard_finite(model, value):
    """Under tracing, parameters are checked where they are used (eqx.error_if)."""
    leaves = [jnp.asarray(v) for v in jax.tree_util.tree_leaves(model)
              if isinstance(v, (jax.Array, np.ndarray, float))
              and jnp.issubdtype(jnp.result_type(v), jnp.inexact)]
    if not leaves:
        return value
    bad = ~jnp.all(jnp.stack([jnp.all(jnp.isfinite(v)) for v in leaves]))
    return eqx.error_if(value, bad, "an actuator parameter is not finite")


def _grad_u(model, x):
    return jax.grad(lambda y: _energy(model, y))(x)


def _grad_c(model, x):
    return jax.grad(lambda y: _cap(model, y))(x)


def _residual(x, s, model):
    """grad U(x) - 1/2 s grad C(x) [N]: zero at a static equilibrium, s = V^2."""
    return _grad_u(model, x) - 0.5 * s * _grad_c(model, x)


def _scaled_residual(xh, a):
    model, s, length, force = a
    return _residual(xh * length, s, model) / force


def _tangent_stiffness(model, x, s):
    return jax.jacfwd(_residual)(x, s, model)


def _scales(model):
    """Length L = |C'| / ||C''|| and force L ||U''|| at rest (for tolerances, steps)."""
    x0 = _rest(model)
    gc = _grad_c(model, x0)
    hc = jax.hessian(lambda y: _cap(model, y))(x0)
    k0 = jax.hessian(lambda y: _energy(model, y))(x0)
    length = jnp.linalg.norm(gc) / jnp.maximum(jnp.linalg.norm(hc, 2), 1e-300)
    return jax.lax.stop_gradient(length), jax.lax.stop_gradient(
        length * jnp.linalg.norm(k0, 2)), jax.lax.stop_gradient(k0)


def _newton_fixed(fn, x, iters):
    def body(_, y):
        dy = jnp.linalg.solve(jax.jacfwd(fn)(y), fn(y))
        return y - dy
    return jax.lax.fori_loop(0, iters, body, x)


def _value_and_jacfwd(fn, z):
    """fn(z) and its Jacobian from one forward-mode pass (jvp on the basis, vmapped)."""
    def col(e):
        return jax.jvp(fn, (z,), (e,))
    f, jac = jax.vmap(col, out_axes=(None, 1))(jnp.eye(z.shape[0], dtype=z.dtype))
    return f, jac


def _raise(result, what, throw):
    if throw and not result.is_traced() and bool(result != RESULTS.successful):
        raise RuntimeError(f"mirror.{what}: {RESULTS[result]} (pass throw=False to get "
                           "the result code)")


# ------------------------------------------------------------------ equilibrium
class ActuatorEquilibrium(eqx.Module):
    """Static equilibrium at ``voltage`` [V]: displacement ``x`` [m], tangent
    ``stiffness`` K_t = U'' - 1/2 V^2 C'' [N/m], ``stable`` (K_t positive definite)."""

    voltage: Float[Array, ""]
    x: Float[Array, " n"]
    stiffness: Float[Array, "n n"]
    stable: Array
    result: RESULTS


_HOMOTOPY = 8


def _equilibrium(model, voltage):
    x0 = _rest(model)
    s = jnp.asarray(voltage, float) ** 2
    length, force, _ = _scales(model)
    s_c = jax.lax.stop_gradient(s)
    m_c = jax.lax.stop_gradient(model)

    # Guess: natural continuation in s from rest (the stable branch), then one
    # optimistix solve at the requested voltage for the implicit gradient.
    def step(c, k):
        x, ok = c
        sk = s_c * k / _HOMOTOPY
        xn = _newton_fixed(lambda y: _residual(y, sk, m_c), x, 8)
        lam = jnp.linalg.eigvalsh(_tangent_stiffness(m_c, xn, sk))
        # each substep must stay on the stable branch: converged, stable, no jump
        # (the nonphysical roots, e.g. beyond the electrode, are a gap away)
        ok = ok & jnp.all(jnp.isfinite(xn)) & (lam[0] > 0) & \
            (jnp.max(jnp.abs(_residual(xn, sk, m_c))) <= 1e-8 * force) & \
            (jnp.linalg.norm(xn - x) <= 0.5 * length)
        return (xn, ok), None

    (xg, ok_path), _ = jax.lax.scan(step, (x0, jnp.asarray(True)),
                                    jnp.arange(1, _HOMOTOPY + 1, dtype=float))
    xg = jnp.where(ok_path, xg, x0)
    xh, res = newton_solve(_scaled_residual, xg / length, (model, s, length, force),
                           rtol=1e-13, atol=1e-13, max_steps=32)
    x = xh * length
    kt = _tangent_stiffness(model, x, s)
    stable = jnp.all(jnp.linalg.eigvalsh(0.5 * (kt + kt.T)) > 0) & jnp.all(jnp.isfinite(x))
    near = jnp.linalg.norm(x - xg) <= 1e-3 * length  # still the stable branch's point
    ok = (res == RESULTS.successful) & stable & near & ok_path
    res = RESULTS.where(ok, RESULTS.successful, RESULTS.beyond_pull_in)
    return ActuatorEquilibrium(voltage=jnp.asarray(voltage, float), x=x, stiffness=kt,
                               stable=stable, result=res)


@eqx.filter_jit
def _equilibrium_jit(model, voltage):
    return _equilibrium(model, _guard_finite(model, voltage))


def actuator_equilibrium(model: AbstractElectrostaticActuator, voltage, *,
                         throw: bool = True) -> ActuatorEquilibrium:
    """Static equilibrium on the stable branch at ``voltage`` [V].

    Solves grad U(x) = 1/2 V^2 grad C(x) by Newton (optimistix; implicit gradients),
    started by natural continuation in V^2 from rest. Beyond the pull-in voltage (no
    stable equilibrium) the result is ``RESULTS.beyond_pull_in`` (raises with
    ``throw=True``). Differentiable in the model's fields and in ``voltage``.
    """
    model = _check_model(model, "actuator_equilibrium")
    v = np.asarray(voltage) if not isinstance(voltage, jax.core.Tracer) else None
    if v is not None and (v.shape != () or not np.isfinite(v) or v < 0):
        raise ValueError(f"voltage = {voltage!r}: must be a finite scalar >= 0 [V]")
    out = _equilibrium_jit(model, jnp.asarray(voltage, float))
    _raise(out.result, "actuator_equilibrium", throw)
    return out


# ---------------------------------------------------------------------- pull-in
class ActuatorPullIn(eqx.Module):
    """Static pull-in: ``voltage`` [V], displacement ``x`` [m] at the fold,
    ``null_vector`` of the tangent stiffness there (the pull-in mode)."""

    voltage: Float[Array, ""]
    x: Float[Array, " n"]
    null_vector: Float[Array, " n"]
    result: RESULTS


def _fold_guess(model):
    """(x, s) just below the fold on the stable branch: natural continuation in s with
    step halving (a step that fails or loses stability is retried at half length)."""
    m = jax.lax.stop_gradient(model)
    x0 = _rest(m)
    length, force, k0 = _scales(m)
    dxds0 = jnp.linalg.solve(k0, 0.5 * _grad_c(m, x0))
    h0 = 0.125 * length / jnp.maximum(jnp.linalg.norm(dxds0), 1e-300)

    def attempt(x, s, h):
        kt = _tangent_stiffness(m, x, s)
        dxds = jnp.linalg.solve(kt, 0.5 * _grad_c(m, x))
        st = s + h
        xn = _newton_fixed(lambda y: _residual(y, st, m), x + h * dxds, 8)
        r = jnp.max(jnp.abs(_residual(xn, st, m)))
        lam = jnp.linalg.eigvalsh(_tangent_stiffness(m, xn, st))
        ok = (jnp.all(jnp.isfinite(xn)) & (r <= 1e-9 * force) & (lam[0] > 0)
              & (jnp.linalg.norm(xn - x) <= 0.25 * length))
        return xn, st, ok

    def body(c):
        x, s, h, it = c
        xn, st, ok = attempt(x, s, h)
        return (jnp.where(ok, xn, x), jnp.where(ok, st, s),
                jnp.where(ok, 1.5 * h, 0.5 * h), it + 1)

    def cond(c):
        _, s, h, it = c
        return (h > 1e-7 * jnp.maximum(s, 1e-300)) & (it < 400)

    x, s, _, _ = jax.lax.while_loop(cond, body, (x0, jnp.asarray(0.0), h0, 0))
    return x, s


def _fold_residual(xh, sh, a):
    model, length, s0, force = a
    return _residual(xh * length, sh * s0, model) / force


@eqx.filter_jit
def _pull_in_jit(model):
    model = _guard_finite(model, model)
    xg, sg = _fold_guess(model)
    _, force, _ = _scales(model)
    # The null vector at the fold: the softest mode of K_t at the guess.
    kt = _tangent_stiffness(jax.lax.stop_gradient(model), xg, sg)
    _, w = jnp.linalg.eigh(0.5 * (kt + kt.T))
    length = jax.lax.stop_gradient(_scales(model)[0])
    sg = jax.lax.stop_gradient(sg)
    # (x, s, R) scaled by (L, s_guess, force): every unknown and equation of order one
    fp = fold_point(_fold_residual, xg / length, jnp.asarray(1.0), (model, length, sg, force),
                    atol=1e-13, rtol=1e-13, null_vector0=w[:, 0])
    s_p = fp.parameter * sg
    res = RESULTS.where(jnp.isfinite(s_p) & (s_p > 0), fp.result, RESULTS.not_a_fold)
    return ActuatorPullIn(voltage=jnp.sqrt(jnp.abs(s_p)), x=fp.x * length,
                          null_vector=fp.null_vector / jnp.linalg.norm(fp.null_vector),
                          result=res)


def actuator_pull_in(model: AbstractElectrostaticActuator, *,
                     throw: bool = True) -> ActuatorPullIn:
    """Static pull-in voltage [V] and displacement [m] of ``model``.

    The fold (saddle-node) of grad U(x) - 1/2 s grad C(x) = 0 in s = V^2, located as
    one extended system by `jaxshape.numerics.fold_point` from a guess obtained by
    continuation along the stable branch. Gradients with respect to the model's fields
    are implicit (the implicit function theorem on the extended system).
    """
    model = _check_model(model, "actuator_pull_in")
    out = _pull_in_jit(model)
    _raise(out.result, "actuator_pull_in", throw)
    return out


# ------------------------------------------------------------------ frequencies
class ActuatorFrequencies(eqx.Module):
    """Natural frequencies ``omega`` [rad/s] (ascending, shape (N, n)) at the stable
    equilibria ``x`` [m] for ``voltage`` [V] (N,); NaN where no stable equilibrium."""

    voltage: Float[Array, " N"]
    omega: Float[Array, "N n"]
    x: Float[Array, "N n"]
    result: RESULTS


@eqx.filter_jit
def _frequencies_jit(model, voltages):
    voltages = _guard_finite(model, voltages)
    m = _mass(model)
    li = jnp.linalg.inv(jnp.linalg.cholesky(m))

    def one(v):
        eq = _equilibrium(model, v)
        a = li @ eq.stiffness @ li.T
        lam = jnp.linalg.eigvalsh(0.5 * (a + a.T))
        ok = eq.result == RESULTS.successful
        return jnp.where(ok, jnp.sqrt(jnp.abs(lam)), jnp.nan), eq.x, eq.result

    om, x, res = jax.vmap(one)(voltages)
    return ActuatorFrequencies(voltage=voltages, omega=om, x=x, result=res)


def actuator_frequencies(model: AbstractElectrostaticActuator, voltages, *,
                         throw: bool = True) -> ActuatorFrequencies:
    """Natural frequencies [rad/s] about the stable equilibrium at each voltage [V].

    omega^2 are the generalised eigenvalues of K_t(x_s, V) = U'' - 1/2 V^2 C'' and M
    (Cholesky reduction, symmetric eigensolver; differentiable for distinct
    frequencies). A voltage beyond pull-in gives NaN and ``RESULTS.beyond_pull_in`` in
    that lane (raises with ``throw=True``).
    """
    model = _check_model(model, "actuator_frequencies")
    v = jnp.atleast_1d(jnp.asarray(voltages, float))
    if v.ndim != 1:
        raise ValueError(f"voltages: expected a 1-d array of voltages [V], got shape {v.shape}")
    out = _frequencies_jit(model, v)
    if throw and not out.result.is_traced():
        bad = ~np.asarray(out.result == RESULTS.successful)
        if np.any(bad):
            raise RuntimeError("mirror.actuator_frequencies: no stable equilibrium at "
                               f"V = {np.asarray(v)[bad]} (beyond pull-in; pass throw=False "
                               "for NaN in those lanes)")
    return out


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


# ------------------------------------------------------------ dynamic pull-in
class DynamicPullIn(eqx.Module):
    """Step (dynamic) pull-in from rest, undamped energy criterion: ``voltage`` [V],
    the saddle ``x`` [m] whose energy barrier vanishes, ``static_voltage`` [V] and the
    ``ratio`` voltage / static_voltage."""

    voltage: Float[Array, ""]
    x: Float[Array, " n"]
    static_voltage: Float[Array, ""]
    ratio: Float[Array, ""]
    result: RESULTS


def _potential(model, x, s):
    """Pi_s(x) = U(x) - U(x0) - 1/2 s (C(x) - C(x0)) [J] (zero at rest)."""
    x0 = _rest(model)
    return (_energy(model, x) - _energy(model, x0)
            - 0.5 * s * (_cap(model, x) - _cap(model, x0)))


def _barrier_system(zh, a):
    """(R / F, Pi / (F L)) in (x / L, s / s_p): zero where the barrier vanishes."""
    model, length, force, sp = a
    x, s = zh[:-1] * length, zh[-1] * sp
    return jnp.concatenate([_residual(x, s, model) / force,
                            (_potential(model, x, s) / (force * length))[None]])


@eqx.filter_jit
def _dynamic_jit(model):
    model = _guard_finite(model, model)
    pin = _pull_in_jit(model)
    m = jax.lax.stop_gradient(model)
    x0 = _rest(m)
    xp = jax.lax.stop_gradient(pin.x)
    sp = jax.lax.stop_gradient(pin.voltage ** 2)
    phi = jax.lax.stop_gradient(pin.null_vector)
    phi = phi * jnp.sign(jnp.dot(phi, xp - x0))
    xi_p = jnp.dot(phi, xp - x0)
    h = 0.05 * xi_p

    # Displacement control past the fold along the unstable branch: unknowns (x, s),
    # equations R(x, s) = 0 and phi . (x - x_p) = xi, regular through the fold.
    def ctrl(z, xi):
        def f(zz):
            return jnp.concatenate([_residual(zz[:-1], zz[-1], m),
                                    (jnp.dot(phi, zz[:-1] - xp) - xi)[None]])
        z = _newton_fixed(f, z, 8)
        return z, (z, _potential(m, z[:-1], z[-1]))

    z0 = jnp.concatenate([xp, sp[None]])
    _, (zs, bs) = jax.lax.scan(ctrl, z0, h * jnp.arange(1, 41, dtype=float))
    bs = jnp.where(jnp.isfinite(bs), bs, -jnp.inf)
    k = jnp.argmax(bs >= 0)           # first sign change of the barrier
    found = bs[k] >= 0
    km = jnp.maximum(k - 1, 0)
    ba, bb = bs[km], bs[k]
    w = jnp.where(k > 0, -ba / jnp.where(bb != ba, bb - ba, 1.0), 0.0)
    zg = zs[km] + jnp.clip(w, 0.0, 1.0) * (zs[k] - zs[km])
    length, force, _ = _scales(m)
    zsc = jnp.concatenate([jnp.full(x0.shape[0], length), sp[None]])
    zh, res = newton_solve(_barrier_system, zg / zsc, (model, length, force, sp),
                           rtol=1e-13, atol=1e-13, max_steps=32)
    z = zh * zsc
    vd = jnp.sqrt(jnp.abs(z[-1]))
    ok = (res == RESULTS.successful) & found & (pin.result == RESULTS.successful) & \
        (z[-1] > 0) & (z[-1] < sp)
    res = RESULTS.where(ok, RESULTS.successful, RESULTS.nonlinear_divergence)
    return DynamicPullIn(voltage=vd, x=z[:-1], static_voltage=pin.voltage,
                         ratio=vd / pin.voltage, result=res)


def dynamic_pull_in(model: AbstractElectrostaticActuator, *,
                    throw: bool = True) -> DynamicPullIn:
    """Smallest step voltage [V] from rest that pulls the actuator in (undamped).

    Energy criterion: with no damping the energy Pi_V(x) = U(x) - U(x0) - 1/2 V^2
    (C(x) - C(x0)) of the step response stays zero, so the motion escapes exactly when
    the barrier Pi_V at the unstable equilibrium x_u(V) reaches zero. Solved as one
    system (grad Pi_V(x) = 0, Pi_V(x) = 0) in (x, V^2) by Newton (implicit gradients),
    from a guess found by displacement control along the unstable branch from the
    static fold. Exact for one degree of freedom (parallel plate: sqrt(27/32) V_pull-in);
    for several degrees of freedom it is the barrier of the saddle on that branch.
    Damping raises the true dynamic pull-in voltage (check with `simulate_actuator`).
    """
    model = _check_model(model, "dynamic_pull_in")
    out = _dynamic_jit(model)
    _raise(out.result, "dynamic_pull_in", throw)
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


__all__ = [
    "AbstractElectrostaticActuator", "ActuatorEquilibrium", "ActuatorPullIn",
    "ActuatorFrequencies", "VoltageCommand", "ActuatorSolution", "DynamicPullIn",
    "ActuatorCommand", "actuator_equilibrium", "actuator_pull_in", "actuator_frequencies",
    "simulate_actuator", "dynamic_pull_in", "two_step_command", "optimize_actuator_command",
    "actuator_residual_energy",
]
