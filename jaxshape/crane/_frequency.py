"""Nonlinear sway frequency of the crane, Section 2.4: (2.15)-(2.29).

`frequency_coefficients(params, L)` expands the autodiff equation of motion of
`DoublePendulum` (the Euler-Lagrange residual E(phi, phidot, phiddot, fddot) of the exact
constrained double pendulum, fixed cable length L) in a Taylor series about phi = 0 and
reads off the coefficients of (2.15),

    phiddot + omega_o^2 phi + c1 phi^2 phiddot + c1 phi phidot^2 - c2 xi phi^2 - c3 phi^3
        + c4 xi = 0,        xi = fddot / k3,

as ratios of partial derivatives of E at the origin (divided by the generalised mass
M0 = dE/dphiddot): omega_o^2 = E_phi / M0, c1 = E_phi,phi,phiddot / (2 M0),
c3 = -E_phi,phi,phi / (6 M0), c4 = E_xi / M0, c2 = -E_phi,phi,xi / (2 M0). Nothing is typed
in: the derivatives are nested `jax.jacfwd` of the autodiff Euler-Lagrange residual.
`c1_velocity` (= E_phi,phidot,phidot / (2 M0)) and `unmodelled` (the largest coefficient of
a quadratic/cubic monomial that (2.15) does not have) check that the structure of (2.15)
is right.

`printed_coefficients(params, L, corrected=...)` evaluates the printed closed forms (only
right for k1 = 1 and with errors even there: see the seed's errata); they are kept as a
check. (2.28) is implemented with the seed's correction (the term -3 c3 c4^2 / (2 omega_o^2)
reads -3 c3 c4^2 / omega_o^2, consistent with (3.5) and with the linearisation about the
shifted equilibrium), (2.29) as printed.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, require_x64
from ..numerics._x64 import concrete_values, is_tracer
from ._pendulums import DoublePendulum
from ._params import (CraneParams, apply_guard, check_cable_length, check_flag,
                      check_unbatched, float_leaves, traced_checks)


class FrequencyCoefficients(eqx.Module):
    """omega_o [rad/s] and c1..c4 of (2.15) for one cable length.

    Units (xi = fddot / k3 is in 1/s^2): c1 [1], c2 [1], c3 [1/s^2], c4 [1];
    `k3` = sqrt(L^2 - (d - w)^2 / 4) [m]. `c1_velocity` and `unmodelled` (autodiff only):
    the phi phidot^2 coefficient (equal to c1 if (2.15) has the right structure) and the
    largest coefficient of a monomial (2.15) omits (zero up to rounding). `result`: a
    `jaxshape.numerics.RESULTS` code, ``invalid_input`` (with NaN values) for a traced
    invalid input under ``throw=False``.
    """

    omega_o: Array
    c1: Array
    c2: Array
    c3: Array
    c4: Array
    k3: Array
    c1_velocity: Array | None = None
    unmodelled: Array | None = None
    result: RESULTS = eqx.field(default_factory=lambda: RESULTS.successful)


def _residual(params: CraneParams, L):
    k3 = params.vertical_cable_projection(L)

    def E(z):
        phi, phidot, phiddot, xi = z[0], z[1], z[2], z[3]
        return DoublePendulum.euler_lagrange_residual(
            phi, phidot, phiddot, xi * k3, L, 0.0 * L, 0.0 * L, undamped)

    # (2.15) is the conservative equation: the expansion ignores CraneParams.damping.
    undamped = eqx.tree_at(lambda p: p.damping, params, jnp.zeros_like(params.damping))

    return E, k3


def _taylor_derivatives(f, x, n):
    """[f(x), f'(x), ..., f^(n)(x)] of a scalar function from ONE nested forward-mode graph
    (each jvp level carries the lower derivatives as its primal outputs)."""
    def level(k):
        if k == 0:
            return lambda y: f(y)[None]
        inner = level(k - 1)

        def g(y):
            out, tan = jax.jvp(inner, (y,), (jnp.ones_like(y),))
            return jnp.concatenate([out, tan[-1:]])
        return g
    return level(n)(x)


def _coefficients_core(params, L):
    E, k3 = _residual(params, L)
    z = 0.0 * L

    # E is exactly M(phi) phiddot + M'(phi) phidot^2 / 2 + V'(phi) + fddot X'(phi) for a
    # fixed cable (no gyroscopic term), so each partial derivative needed at the origin is
    # a derivative in phi alone of an exact difference of E along the other variables
    # (E is linear in phiddot and xi, quadratic in phidot): univariate nested jvp of depth
    # <= 3 instead of a full third-derivative tensor, which is far cheaper to compile.
    def Ez(phi, phidot=z, phiddot=z, xi=z):
        return E(jnp.stack([phi, phidot, phiddot, xi]))

    static = _taylor_derivatives(lambda q: Ez(q), z, 3)  # V'(phi) and 3 derivatives
    mass = _taylor_derivatives(lambda q: Ez(q, phiddot=z + 1.0) - Ez(q), z, 2)
    forcing = _taylor_derivatives(lambda q: Ez(q, xi=z + 1.0) - Ez(q), z, 2)
    velocity = _taylor_derivatives(
        lambda q: 0.5 * (Ez(q, phidot=z + 1.0) + Ez(q, phidot=z - 1.0)) - Ez(q), z, 1)
    odd_velocity = _taylor_derivatives(
        lambda q: 0.5 * (Ez(q, phidot=z + 1.0) - Ez(q, phidot=z - 1.0)), z, 1)
    M0 = mass[0]
    omega2 = static[1] / M0
    c1 = 0.5 * mass[2] / M0
    c1v = velocity[1] / M0
    c3 = -static[3] / 6.0 / M0
    c4 = forcing[0] / M0
    c2 = -0.5 * forcing[2] / M0
    # Monomials that (2.15) assumes absent (they vanish by the symmetry phi -> -phi):
    # 1, phi^2, phi phiddot, phidot^2, phidot, phi phidot, phi xi; as Taylor coefficients
    # divided by M0.
    unmodelled = jnp.max(jnp.abs(jnp.stack([
        static[0], static[2] / 2.0, mass[1], velocity[0], odd_velocity[0], odd_velocity[1],
        forcing[1]]))) / jnp.abs(M0)
    return FrequencyCoefficients(omega_o=jnp.sqrt(omega2), c1=c1, c2=c2, c3=c3, c4=c4, k3=k3,
                                 c1_velocity=c1v, unmodelled=unmodelled)


# One module-level jax.jit (CraneParams is a pytree of floats): an eager call is one
# dispatch, no per-call tree conversion (issue 18).
_coefficients_jit = jax.jit(_coefficients_core)


def frequency_coefficients(params: CraneParams, cable_length: ArrayLike, *,
                           throw: bool = True) -> FrequencyCoefficients:
    """omega_o, c1..c4 of (2.15) by Taylor expansion of the autodiff equation of motion.

    ``cable_length`` is L of (2.1) [m] (the cable, not the CG depth), L > |d - w| / 2.
    Differentiable in every field of ``params`` and in L; vmap over L works (a concrete
    array L or array-valued params outside vmap are refused: map with `jax.vmap`). Invalid input
    raises a ValueError naming it (eager) or an `equinox.error_if` error (traced, under
    jit/vmap/grad); with ``throw=False`` a traced invalid input gives NaN coefficients and
    ``result = RESULTS.invalid_input`` for that lane only.
    """
    require_x64("crane.frequency_coefficients")
    if not isinstance(params, CraneParams):
        raise TypeError(f"frequency_coefficients: params must be a CraneParams, got "
                        f"{type(params).__name__}")
    check_flag("throw", throw, "frequency_coefficients")
    check_unbatched(params, "frequency_coefficients")
    if type(cable_length) is not float and not is_tracer(cable_length) \
            and np.ndim(cable_length) != 0:
        raise ValueError(f"frequency_coefficients: cable_length has shape "
                         f"{np.shape(cable_length)}: expected a scalar length (m); for "
                         "several lengths map over them with jax.vmap(lambda L: "
                         "frequency_coefficients(params, L))(lengths)")
    check_cable_length(params, cable_length)
    checks = traced_checks(params, cable_length)
    out = _coefficients_jit(float_leaves(params), float_leaves(cable_length))
    return apply_guard(out, checks, throw, RESULTS, "crane.frequency_coefficients: ",
                       (params, cable_length))


def k_constants(params: CraneParams, cable_length: ArrayLike) -> dict[str, Array]:
    """k1..k5 and Gamma_0 as printed below (2.15)."""
    d, w, R, kb = (params.trolley_spacing, params.spreader_spacing, params.cg_offset,
                   params.radius_of_gyration)
    L = jnp.asarray(cable_length, dtype=float)
    k1 = (d - w) / w
    k2 = d * (d**2 - w**2) / (6.0 * w**3)
    k3 = jnp.sqrt(L**2 - 0.25 * (d - w) ** 2)
    k4 = d * w / 8.0
    k5 = d * w * (d**2 - 4.0 * L**2 + d * w + w**2) / (24.0 * ((d - w) ** 2 - 4.0 * L**2) ** 2)
    gamma0 = kb**2 * k1**2 + (k3 - k1 * R) ** 2
    return dict(k1=k1, k2=k2, k3=k3, k4=k4, k5=k5, gamma0=gamma0, R=R, kbar=kb)


def printed_coefficients(params: CraneParams, cable_length: ArrayLike, *,
                         corrected: bool = False) -> FrequencyCoefficients:
    """The closed forms printed with (2.15), for comparison only.

    ``corrected=True`` applies the two corrections the seed names: in c2 the term 6 k4
    reads 6 k1^2 k4 / k3, and c3's numerator gains -48 k1 k2 k4. (Also in omega_o the
    printed 2 k4 is 2 k1^2 k4: the linearisation gives l = k3 - k1^2 k4 phi^2 / k3; this is
    applied with ``corrected=True`` too. It is invisible for k1 = 1.) c1 is left as printed.
    """
    k = k_constants(params, cable_length)
    k1, k2, k3, k4, k5, G0, R, kb = (k[n] for n in ("k1", "k2", "k3", "k4", "k5", "gamma0",
                                                    "R", "kbar"))
    g = params.gravity
    k4w = k1**2 * k4 if corrected else k4
    omega_o = jnp.sqrt(g * (k3**2 + 2.0 * k4w + k1**2 * k3 * R) / (k3 * G0))
    c1 = (4.0 * k4**2 / k3**2 + 2.0 * k1 * (3.0 + 2.0 * k1) * k5 * R / k3
          + (k1 * (1.0 + k1) ** 2 - 6.0 * k2) * k3 * R - 2.0 * (k4 - 3.0 * k1 * k2 * R**2)
          + 6.0 * kb**2 * k1 * k2) / G0
    six_k4 = 6.0 * k1**2 * k4 / k3 if corrected else 6.0 * k4
    c2 = k3 * (k3 + six_k4 + R * (6.0 * k2 - k1**3)) / (2.0 * G0)
    extra = -48.0 * k1 * k2 * k4 if corrected else 0.0
    c3 = g * (12.0 * k4 - 24.0 * k3**2 * k5 + k3**2 + k1**4 * k3 * R - 24.0 * k1 * k2 * k3 * R
              + extra) / (6.0 * k3 * G0)
    c4 = k3 * (k3 - k1 * R) / G0
    return FrequencyCoefficients(omega_o=omega_o, c1=c1, c2=c2, c3=c3, c4=c4, k3=k3)


def static_offset(coeffs: FrequencyCoefficients, xi: ArrayLike) -> Array:
    """-c4 xi / omega_o^2: the equilibrium sway of the linearised (2.15) [rad]."""
    return -coeffs.c4 * xi / coeffs.omega_o**2


def nonlinear_frequency(coeffs: FrequencyCoefficients, amplitude: ArrayLike,
                        xi: ArrayLike) -> Array:
    """omega of (2.28), corrected (seed erratum: -3 c3 c4^2 / omega_o^2) [rad/s].

    omega = omega_o [1 - a^2 (3 c3 / (8 omega_o^2) + c1 / 4)
                     + xi^2 / (2 omega_o^4) (-3 c3 c4^2 / omega_o^2 + 2 c2 c4 - c1 c4^2)].
    """
    w0, c1, c2, c3, c4 = coeffs.omega_o, coeffs.c1, coeffs.c2, coeffs.c3, coeffs.c4
    return w0 * (1.0 - amplitude**2 * (3.0 * c3 / (8.0 * w0**2) + c1 / 4.0)
                 + xi**2 / (2.0 * w0**4) * (-3.0 * c3 * c4**2 / w0**2 + 2.0 * c2 * c4
                                            - c1 * c4**2))


def from_rest_amplitude(coeffs: FrequencyCoefficients, xi: ArrayLike) -> Array:
    """a of (2.27) for phi(0) = phidot(0) = 0: a = c4 xi / omega_o^2 (beta_0 = 0) [rad]."""
    return coeffs.c4 * xi / coeffs.omega_o**2


def sway_approximation(coeffs: FrequencyCoefficients, xi: ArrayLike, t: ArrayLike, *,
                       nonlinear: bool = True) -> Array:
    """(2.27) from rest: phi(t) = a cos(omega t) - c4 xi / omega_o^2 [rad].

    ``nonlinear=False`` uses omega = omega_o (the linear approximation of Fig. 2.4).
    """
    a = from_rest_amplitude(coeffs, xi)
    omega = nonlinear_frequency(coeffs, a, xi) if nonlinear else coeffs.omega_o
    return a * jnp.cos(omega * jnp.asarray(t)) + static_offset(coeffs, xi)


def simple_pendulum_frequency(length: ArrayLike, amplitude: ArrayLike, eta: ArrayLike,
                              gravity: ArrayLike = 9.81) -> Array:
    """Omega of (2.29): Omega_o (1 - a^2/16 + eta^2 / (4 Omega_o^4)), Omega_o = sqrt(g/L)."""
    w0 = jnp.sqrt(gravity / jnp.asarray(length))
    return w0 * (1.0 - amplitude**2 / 16.0 + eta**2 / (4.0 * w0**4))


# ------------------------------------------------------------ measured frequency
@eqx.filter_jit
def _measured_core(model, params, L, xi, T_lin, rtol, atol):
    k3 = params.vertical_cable_projection(L)
    acc = xi * k3
    y0 = model.initial_state(params, L)

    def field(t, y, args):
        return model.rhs(y, acc, L, 0.0 * L, 0.0 * L, params)

    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Dopri8(), 0.0, 0.8 * T_lin, None, y0,
        saveat=diffrax.SaveAt(dense=True),
        stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
        max_steps=4096, throw=False)

    def rate(t, args):
        return model.sway_rate(sol.evaluate(t), L, 0.0 * L, params)

    # Started at a turning point (rest) under a constant force, the 1-DOF conservative
    # oscillation reaches its other turning point after exactly half a period: the sway
    # rate is negative on (0, T/2), positive after, so bisection on the dense solution.
    root = optx.root_find(rate, optx.Bisection(rtol=1e-14, atol=1e-14), 0.5 * T_lin,
                          options=dict(lower=0.3 * T_lin, upper=0.7 * T_lin),
                          max_steps=256, throw=False)
    half = root.value
    phi_min = model.sway(sol.evaluate(half), L, params)
    return 2.0 * jnp.pi / (2.0 * half), phi_min, root.result


def measured_frequency(params: CraneParams, cable_length: ArrayLike, xi: ArrayLike, *,
                       model=None, rtol: float = 1e-12, atol: float = 1e-12):
    """Sway frequency [rad/s] of the full nonlinear model started from rest under the
    constant trolley acceleration fddot = xi k3 (the setting of Fig. 2.4), from the
    simulated half period (the time of the next turning point, found by bisection on the
    dense diffrax solution). Returns (omega, extreme sway [rad]). ``model`` defaults to
    `DoublePendulum` (the four-bar in one coordinate; `FourBar` gives the same number).
    vmap over xi or L works.
    """
    require_x64("crane.measured_frequency")
    check_cable_length(params, cable_length)
    for name, v in (("rtol", rtol), ("atol", atol)):
        c = concrete_values(v)
        if c is not None and not (np.ndim(c) == 0 and np.isfinite(c) and c > 0):
            raise ValueError(f"measured_frequency: {name} = {v!r} must be a finite number > 0")
    cx = concrete_values(xi)
    if cx is not None and not np.all(np.isfinite(cx)):
        raise ValueError(f"measured_frequency: xi = {cx} must be finite")
    model = DoublePendulum() if model is None else model
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), params)
    L = jnp.asarray(cable_length, dtype=float)
    # The linear period only brackets the root; computed outside so that the (large)
    # coefficient graph is compiled once, not again inside this solve.
    T_lin = 2.0 * jnp.pi / _coefficients_jit(p, L).omega_o
    omega, phi_min, _ = _measured_core(model, p, L, jnp.asarray(xi, dtype=float), T_lin,
                                       jnp.asarray(rtol), jnp.asarray(atol))
    checks = traced_checks(params, cable_length)
    if is_tracer(xi):
        checks.append((jnp.any(~jnp.isfinite(jnp.asarray(xi))), "xi must be finite"))
    if checks:
        bads = jnp.stack([jnp.asarray(b) for b, _ in checks])
        omega = eqx.branched_error_if(omega, jax.lax.stop_gradient(jnp.any(bads)),
                                      jnp.argmax(bads),
                                      ["crane.measured_frequency: " + m for _, m in checks])
    return omega, phi_min
