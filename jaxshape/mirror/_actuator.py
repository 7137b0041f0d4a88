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

(Simulation and command design live in `_actuator_motion`.) Results are
`equinox.Module`s in SI units with a `RESULTS` code; with ``throw=True``
(default) a failure raises (eagerly a RuntimeError; under jit through `eqx.error_if`).
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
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
