"""Electrostatics of the tilted parallel-plate mirror (dissertation (5.5)-(5.13)).

Everything derives from one smooth function, the nondimensional capacitance

    c(theta, u) = (1/theta) ln[(1 - u - alpha t) / (1 - u - beta t)],

with t = theta in the small-angle form (5.10)-(5.11) and t = tan(theta_cr theta)/theta_cr
in the exact form (5.7)-(5.9); theta = theta_hat/theta_cr, u = u_hat/d (5.12). Then

    C = eps_0 b c / theta_cr,                    U_e = -C V^2 / 2          (5.7)-(5.8)
    M_e = eps_0 b V^2 / (2 theta_cr^2) dc/dtheta, F_e = eps_0 b V^2/(2 d theta_cr) dc/du,

which are (5.9)/(5.11); force and moment are taken by automatic differentiation of c.

The removable singularity at theta = 0 ((5.13) gives only the limit) is removed
algebraically: with s = 1 - u and h(x) = -ln(1 - x)/x,

    c = (t/theta) (1/s) [beta h(beta t/s) - alpha h(alpha t/s)],

and h is evaluated as int_0^1 ds/(1 - x s) by Gauss-Legendre quadrature for |x| < 0.1
and by log1p elsewhere (the "double where" keeps the unused branch finite, so gradients are too).
Value, first and second derivatives are therefore smooth through theta = 0, and
higher derivatives (the Taylor coefficients of Chapter 8) lose at most ~1e-11.

Valid domain. theta and u are in the gap's units (u = 1 is the electrode), and every
function here is defined only while the mirror is above the whole electrode,
1 - u - alpha t > 0 and 1 - u - beta t > 0 (t as above; at theta = 0 simply u < 1).
Outside it (contact or beyond, e.g. u = 1.5) the formulas still return a number, which
has no physical meaning: they are not checked, because they are the inner loop of the
vector fields and static solves, whose own checks (pull-in, the touch event of
`simulate_command`, the branch parametrisation r < 1) keep them inside the domain. Check
``1 - u - beta * theta > 0`` (``theta >= 0``) yourself when calling them directly.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np

_SERIES_RADIUS = 0.1


# Gauss-Legendre nodes and weights on [0, 1] for h(x) = int_0^1 ds / (1 - x s).
_GL_NODES, _GL_WEIGHTS = (0.5 * (v + 1.0) if i == 0 else 0.5 * v
                          for i, v in enumerate(np.polynomial.legendre.leggauss(10)))


def _h(x):
    """h(x) = -log(1 - x)/x, analytic on x < 1, h(0) = 1.

    Near 0 the quotient cancels, so there h is evaluated as the integral
    int_0^1 ds/(1 - x s) by 10-point Gauss-Legendre quadrature: exact for the Taylor terms
    of degree < 20 in x, i.e. to rounding for |x| < 0.1 through the 4th derivative (tested
    against the series sum x^k/(k+1)). Unlike a series loop it is a single broadcast
    expression, so nested forward-mode AD and `jax.experimental.jet` go through it cheaply.
    """
    small = jnp.abs(x) < _SERIES_RADIUS
    xs = jnp.where(small, x, 0.0)
    quad = jnp.sum(_GL_WEIGHTS / (1.0 - xs[..., None] * _GL_NODES), axis=-1)
    xl = jnp.where(small, _SERIES_RADIUS, x)
    exact = -jnp.log1p(-xl) / xl
    return jnp.where(small, quad, exact)


def _tanc(z):
    """tan(z)/z, smooth at z = 0."""
    small = jnp.abs(z) < 1e-3
    zs = jnp.where(small, z, 0.0)
    z2 = zs * zs
    series = 1.0 + z2 / 3.0 + 2.0 * z2 * z2 / 15.0 + 17.0 * z2**3 / 315.0
    zl = jnp.where(small, 1.0, z)
    return jnp.where(small, series, jnp.tan(zl) / zl)


def capacitance_function(theta, u, alpha, beta, theta_cr=None):
    """Nondimensional capacitance c(theta, u) (see module docstring).

    ``theta_cr=None`` selects the small-angle form (5.10)-(5.11) used by the
    dissertation's statics (6.8); a value selects the exact tan form (5.7)-(5.9).
    Defined for 1 - u - beta t > 0 (the mirror edge above the electrode's outer edge).
    """
    theta = jnp.asarray(theta)
    s = 1.0 - u
    if theta_cr is None:
        t, ratio = theta, 1.0
    else:
        ratio = _tanc(theta_cr * theta)
        t = theta * ratio
    return ratio / s * (beta * _h(beta * t / s) - alpha * _h(alpha * t / s))


# h'(x) = sum_j a_j x^j with a_j = (j + 1)/(j + 2); h''(x) = sum_j (j + 1) a_{j+1} x^j.
# 21 terms are exact to rounding for |x| < 0.1 (remainder ~ 21^3 x^18 < 1e-14 even
# after two more derivatives).
_DH1 = tuple((j + 1.0) / (j + 2.0) for j in range(21))
_DH2 = tuple((j + 1.0) * (j + 2.0) / (j + 3.0) for j in range(21))


def _horner(coeffs, x):
    out = jnp.zeros_like(x) + coeffs[-1]
    for a in coeffs[-2::-1]:
        out = out * x + a
    return out


def _dh(x):
    """h'(x) = [x/(1 - x) + log(1 - x)]/x^2, by its Taylor polynomial where the bracket
    cancels (|x| < 0.1). Loop-free ("double where" as in `_h`); Horner rather than the
    quadrature of `_h` because it is about twice as fast in the vectorised statics."""
    small = jnp.abs(x) < _SERIES_RADIUS
    xs = jnp.where(small, x, 0.0)
    xl = jnp.where(small, _SERIES_RADIUS, x)
    exact = (xl / (1.0 - xl) + jnp.log1p(-xl)) / (xl * xl)
    return jnp.where(small, _horner(_DH1, xs), exact)


def _dh12(x):
    """(h'(x), h''(x)); h'' = [1/(1 - x)^2 - 2 h'(x)]/x away from 0, series near 0."""
    small = jnp.abs(x) < _SERIES_RADIUS
    xs = jnp.where(small, x, 0.0)
    xl = jnp.where(small, _SERIES_RADIUS, x)
    d1 = (xl / (1.0 - xl) + jnp.log1p(-xl)) / (xl * xl)
    d2 = (1.0 / (1.0 - xl) ** 2 - 2.0 * d1) / xl
    return (jnp.where(small, _horner(_DH1, xs), d1), jnp.where(small, _horner(_DH2, xs), d2))


def _hessian_small_angle(theta, u, alpha, beta):
    """Closed-form second derivatives (c_tt, c_tu, c_uu) of the small-angle c, with
    s = 1 - u, x_a = alpha theta/s, x_b = beta theta/s, A = s - alpha theta, B = s - beta theta:

        c_tt = [beta^3 h''(x_b) - alpha^3 h''(x_a)] / s^3,
        c_tu = [beta^2 (x_b h''(x_b) + 2 h'(x_b)) - alpha^2 (x_a h''(x_a) + 2 h'(x_a))] / s^3,
        c_uu = (beta - alpha)(A + B) / (A B)^2.

    Used by the fold systems, whose Newton Jacobians then need only one more (autodiff)
    derivative instead of three nested ones (tested against autodiff of c).
    """
    s = 1.0 - u
    xa, xb = alpha * theta / s, beta * theta / s
    a1, a2 = _dh12(xa)
    b1, b2 = _dh12(xb)
    s3 = s**3
    c_tt = (beta**3 * b2 - alpha**3 * a2) / s3
    c_tu = (beta**2 * (xb * b2 + 2.0 * b1) - alpha**2 * (xa * a2 + 2.0 * a1)) / s3
    A, B = s - alpha * theta, s - beta * theta
    c_uu = (beta - alpha) * (A + B) / (A * B) ** 2
    return c_tt, c_tu, c_uu


def _gradient_small_angle(theta, u, alpha, beta):
    """Closed-form (dc/dtheta, dc/du) of the small-angle c (5.11), s = 1 - u:

        dc/dtheta = [beta^2 h'(beta theta/s) - alpha^2 h'(alpha theta/s)] / s^2,
        dc/du     = (beta - alpha) / ((s - alpha theta)(s - beta theta)),

    both regular at theta = 0 (no 0/0). Hand-written because autodiff of c through the
    quadrature of `_h` costs several times more, and the statics differentiate these
    once or twice more (fold systems); values equal the autodiff ones to rounding.
    """
    s = 1.0 - u
    c_th = (beta**2 * _dh(beta * theta / s) - alpha**2 * _dh(alpha * theta / s)) / s**2
    c_u = (beta - alpha) / ((s - alpha * theta) * (s - beta * theta))
    return c_th, c_u


def capacitance_gradient(theta, u, alpha, beta, theta_cr=None):
    """(dc/dtheta, dc/du): closed form for the small-angle c, forward-mode autodiff of
    `capacitance_function` for the exact (tan) form."""
    if theta_cr is None:
        theta, u = jnp.asarray(theta, float), jnp.asarray(u, float)
        return _gradient_small_angle(theta, u, alpha, beta)
    f = lambda th, uu: capacitance_function(th, uu, alpha, beta, theta_cr)
    dth = jax.jvp(lambda th: f(th, u), (theta,), (jnp.ones_like(theta),))[1]
    du = jax.jvp(lambda uu: f(theta, uu), (u,), (jnp.ones_like(u),))[1]
    return dth, du


# The public dimensional functions are jitted (exact static): called eagerly they would
# otherwise recompile the series loop of `_h` at every call; nested in other jitted code
# the jit is inlined.
def _tc(params, exact):
    if not isinstance(exact, (bool, np.bool_)):  # (static: checked once per trace)
        raise TypeError(f"exact = {exact!r}: must be True or False")
    return params.theta_cr if exact else None


@functools.partial(jax.jit, static_argnames=("exact",))
def capacitance(params, theta, u, *, exact: bool = False):
    """Capacitance between the mirror and one electrode [F] ((5.7); theta, u nondim.).

    Valid only above the electrode, 1 - u - beta t > 0 (module docstring, "Valid
    domain"); outside it the value is meaningless and not checked."""
    c = capacitance_function(theta, u, params.alpha, params.beta, _tc(params, exact))
    return params.permittivity * params.electrode_length * c / params.theta_cr


@functools.partial(jax.jit, static_argnames=("exact",))
def energy(params, theta, u, voltage, *, exact: bool = False):
    """Electrostatic potential energy U_e = -C V^2 / 2 [J] (5.8)."""
    return -0.5 * capacitance(params, theta, u, exact=exact) * jnp.asarray(voltage) ** 2


@functools.partial(jax.jit, static_argnames=("exact",))
def moment(params, theta, u, voltage, *, exact: bool = False):
    """Electrostatic moment about the torsion axis M_e [N m] ((5.9b) / (5.11b))."""
    dth, _ = capacitance_gradient(theta, u, params.alpha, params.beta, _tc(params, exact))
    return (params.permittivity * params.electrode_length * jnp.asarray(voltage) ** 2
            / (2.0 * params.theta_cr**2) * dth)


@functools.partial(jax.jit, static_argnames=("exact",))
def force(params, theta, u, voltage, *, exact: bool = False):
    """Electrostatic force toward the electrode F_e [N] ((5.9a) / (5.11a))."""
    _, du = capacitance_gradient(theta, u, params.alpha, params.beta, _tc(params, exact))
    return (params.permittivity * params.electrode_length * jnp.asarray(voltage) ** 2
            / (2.0 * params.gap * params.theta_cr) * du)
