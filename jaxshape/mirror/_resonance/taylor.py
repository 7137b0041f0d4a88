"""Taylor coefficients alpha_ij of the electrostatic forcing of (7.8) about the static
equilibrium, (8.1)-(8.3), by Taylor-mode autodiff."""

import itertools
import math

import equinox as eqx
import jax.numpy as jnp

from ...numerics import require_x64
from ...numerics._taylor import monomial_coefficients, monomial_coefficients_jet
from .._static_problem import _arrays
from ..electrostatics import capacitance_function
from .._lumped import LumpedMirror
from .._params import MirrorParams
from .._statics import static_equilibrium
from .checks import _lumped

ALPHA_MONOMIALS = ((0, 0), (1, 0), (0, 1), (1, 1), (2, 0), (0, 2), (1, 2), (2, 1), (3, 0),
                   (0, 3))
"""Exponents (of theta, u) of the dissertation's alpha_i1 .. alpha_i10 in (8.2), in the
column order of `taylor_coefficients`: 1, theta, u, theta u, theta^2, u^2, theta u^2,
theta^2 u, theta^3, u^3."""


def _f_per_v2(mirror: LumpedMirror):
    """f(x) with forcing(x, V) = V^2 f(x) + gravity (the electrostatic part per V^2)."""
    return lambda x: mirror.forcing(x, 1.0) - mirror.forcing(x, 0.0)


def _c_small_angle(y, alpha, beta):
    """The small-angle capacitance function (5.11) at y = (theta, u):
    `electrostatics.capacitance_function` (loop-free: Gauss-Legendre quadrature of h near
    0), so `jax.experimental.jet` and nested forward-mode AD go through it."""
    return capacitance_function(y[0], y[1], alpha, beta)


def gammas(model: LumpedMirror):
    """(Gamma_1, Gamma_2) of (8.3) for the lumped ``model`` [N m / V^2, N / V^2 per unit
    of the nondimensional rows]: eps_0 b / (2 theta_cr^3), eps_0 b / (2 d^2 theta_cr), so
    that the rows of (7.8) read Gamma_i V^2 dc/dtheta, Gamma_i V^2 dc/du."""
    model = _lumped(model, "mirror.gammas")
    return _gammas(_arrays(model.params))


def _gammas(params: MirrorParams):
    """`gammas` of the parameters."""
    eb = params.permittivity * params.electrode_length
    return jnp.stack([eb / (2.0 * params.theta_cr**3),
                      eb / (2.0 * params.gap**2 * params.theta_cr)])


def _alpha_dict(params, x_s):
    """alpha_ij as {exponent: (alpha_1e, alpha_2e)}: Taylor coefficients of (dc/dtheta,
    dc/du) about x_s, from the order-4 Taylor-mode (jet) expansion of c."""
    cc = monomial_coefficients_jet(lambda y: _c_small_angle(y, params.alpha, params.beta),
                                   x_s, 4)
    out = {}
    for e in ALPHA_MONOMIALS:
        a1 = (e[0] + 1) * cc[(e[0] + 1, e[1])]
        a2 = (e[1] + 1) * cc[(e[0], e[1] + 1)]
        out[e] = jnp.stack([a1, a2])
    return out


def taylor_coefficients(model: LumpedMirror, v_dc, *, method: str = "jet"):
    """alpha_ij of (8.2) by autodiff about the static equilibrium at ``v_dc`` [V] of the
    lumped ``model`` (a `LumpedMirror` with small-angle electrostatics; its quality factor
    does not enter).

    Returns ``(alpha, gamma, x_s)``: ``alpha`` (2, 10), row i the Taylor coefficients of
    dc/dtheta (i = 1) and dc/du (i = 2) about x_s in the order of `ALPHA_MONOMIALS`
    (1, theta, u, theta u, theta^2, u^2, theta u^2, theta^2 u, theta^3, u^3), so that
    the right-hand side of (7.8) is Gamma_i V^2 sum_j alpha_ij y^(j) + gravity as in
    (8.2); ``gamma`` = (Gamma_1, Gamma_2) of (8.3); ``x_s`` = (theta_s, u_s).

    ``method="jet"``: Taylor-mode autodiff of the capacitance function (fast to
    compile); ``"nested"``: three nested `jax.jacfwd` of `LumpedMirror.forcing` itself
    (an independent check; slow to compile).
    """
    require_x64("mirror.taylor_coefficients")
    model = _lumped(model, "mirror.taylor_coefficients", small_angle=True)
    params = _arrays(model.params)
    eq = static_equilibrium(params, v_dc)
    x_s = jnp.stack([eq.theta, eq.u])
    g = _gammas(params)
    if method == "jet":
        d = _alpha_core(params, x_s)
        alpha = jnp.stack([d[e] for e in ALPHA_MONOMIALS], axis=1)
    elif method == "nested":
        mirror = LumpedMirror(params, jnp.inf)  # the forcing does not depend on Q
        coef = monomial_coefficients(lambda x: _f_per_v2(mirror)(x), x_s, 3)
        alpha = jnp.stack([coef[e] for e in ALPHA_MONOMIALS], axis=1) / g[:, None]
    else:
        raise ValueError(f"method = {method!r}: valid values are 'jet' and 'nested'")
    return alpha, g, x_s


@eqx.filter_jit
def _alpha_core(params, x_s):
    return _alpha_dict(params, x_s)


def _tensor(coef: dict, k: int):
    """Symmetric tensor T (2, 2, ..., 2) with sum T y..y = sum_{|e|=k} coef_e y^e."""
    t = jnp.zeros((2,) + (2,) * k)
    for idx in itertools.product(range(2), repeat=k):
        e = (idx.count(0), idx.count(1))
        mult = math.factorial(k) / (math.factorial(e[0]) * math.factorial(e[1]))
        t = t.at[(slice(None),) + idx].set(coef[e] / mult)
    return t


