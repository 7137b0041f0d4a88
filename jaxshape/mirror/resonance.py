"""Nonlinear resonance of the lumped mirror (7.8): multiple scales, internal resonance,
continuation and periodic orbits (dissertation Chapters 8 and 9, Sections 9.1-9.2).

Time is nondimensional, t = tau / T with T = `MirrorParams.time_scale` (Section 5.3), so
frequencies omega_n, the excitation frequency Omega and every detuning sigma are in units
of 1/T (for Table 6.1, omega_1 ~ 0.0058 at 11 V). Damping: both modes share the same
zero-voltage quality factor Q unless a pair is given (`LumpedMirror`'s convention).

Expansion (8.1)-(8.2). With V = V_dc + V_ac cos(Omega t) and x = x_s + y about the
stable static equilibrium x_s, the right-hand side of (7.8) is V^2 f(x) + gravity, and

    f(x_s + y) = sum_{|e| <= 3} alpha_e y^e       (autodiff: `numerics.taylor`),

so the dissertation's Gamma_i alpha_ij are the coefficients ``alpha[i, j]`` returned by
`taylor_coefficients` (Gamma_i of (8.3) absorbed: it only rescales the rows). Keeping
V^2 = V_dc^2 + 2 V_dc V_ac cos(Omega t) (V_ac^2 dropped, as in (8.7c)/(9.2c)):

    M y'' + C y' + K y = N2(y, y) + N3(y, y, y) + V_dc (f0 + J y)(F + conj F),

K = diag(k11, k22) - V_dc^2 J, J = df/dx, f0 = f(x_s), N2 = V_dc^2 T2, N3 = V_dc^2 T3,
F = V_ac e^{i Omega t}.

Multiple scales, derived numerically instead of transcribing (8.10)-(8.21) and
(9.4)-(9.12) (which are garbled in the source text, e.g. (8.18)'s c_13 carries a
Delta_1^2 that dimensional analysis rules out, and (8.7c)'s second row a "D_0 D_2 theta_0"
that should read u_0). The generic second-order method of multiple scales is run on the
matrices above:

- O(eps): y0 = sum over the *active* modes n of phi_n A_n e^{i omega_n T0} + cc, with
  (K - omega_n^2 M) phi_n = 0, phi_n = [1, k_n] as in (8.8); the left vectors are
  w_n = W phi_n with the metric W = diag(theta_cr^2, d^2) (in which W K is symmetric).
- O(eps^2): every product of two first-order terms (and the forcing F) is a harmonic
  h; its particular solution is X = (K - h^2 M)^{-1} r, or, when h is resonant with an
  active mode j (the 2:1 terms), the bordered solution orthogonal to phi_j whose
  secular part w_j . r enters the first-order modulation equation (the (9.4) terms).
- O(eps^3): the secular parts w_j . [2 N2(y0, y1) + N3(y0, y0, y0) + V_dc J y0 (F + cc)]
  of every resonant cubic monomial give the cubic coefficients (the Lambda_14, Lambda_15
  of (8.19); S_14, S_16, S_17, S_26, S_27 of (9.12)).

Reconstituted (9.11) and written in the frame rotating with the excitation, the
modulation equations are, for each active mode j with harmonic number k_j (Z_j = A_j
exp(-i (k_j Omega - omega_j) t)):

    2 i omega_j m_j (Z_j' + i (k_j Omega - omega_j) Z_j) = -i omega_j c_j Z_j + sum_e C_je Z^e

with m_j = w_j . M phi_j, c_j = w_j . C phi_j. Cases: ``"primary"`` (Chapter 8: mode 1
alone, k = 1, Omega = omega_1 + sigma), ``"internal-first"`` ((9.13): modes 1, 2, k = (1,
2), Omega = omega_1 + sigma_1, the 2:1 detuning sigma_2 = omega_2 - 2 omega_1 enters
through the actual frequencies) and ``"internal-second"`` ((9.15): k = (1/2, 1),
Omega = omega_2 + sigma_1). The amplitudes a_j = 2 |Z_j| are those of (8.22) (the theta
component of mode j). The equations are integrated in Cartesian form (Re Z, Im Z): it is
equivalent to the polar (9.13)/(9.15) but regular at a_1 = 0, where the single-mode
solutions of (9.15) and their pitchforks live.

Not kept (stated): the O(1/Q^2) and O(V_ac/Q) reconstitution terms S_n2, bar S_n3 of
(9.12) (damping squared; relative size 1/Q^2 < 4e-4 at Q = 50) and the D_1 derivatives of
the resonant second-order terms (they are proportional to the slow rates, i.e. vanish on
the equilibria that the figures show, to the order kept).

Stability of an equilibrium of the modulation equations: eigenvalues of their Jacobian
(equivalent to (8.32) for the single mode). Continuation: `numerics.continuation`.

Beyond the dissertation, `frequency_response(..., method="shooting")` continues periodic
orbits of (7.8) itself (`numerics.periodic`), with Floquet multipliers for stability.
"""

import dataclasses
import itertools
import math
from fractions import Fraction
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..numerics import require_x64
from ..numerics.continuation import Branch, continuation, switch_branch
from ..numerics.periodic import ShootingResidual, flow
from ..numerics.taylor import monomial_coefficients, monomial_coefficients_jet
from . import electrostatics as es
from .lumped import LumpedMirror
from ..numerics._x64 import concrete_values
from ._static_problem import _arrays, _check_bool, _check_int, _check_real
from .params import MirrorParams
from .statics import static_equilibrium

Case = Literal["primary", "internal-first", "internal-second"]
_CASES = {
    "primary": ((0,), (Fraction(1),), 0),
    "internal-first": ((0, 1), (Fraction(1), Fraction(2)), 0),
    "internal-second": ((0, 1), (Fraction(1, 2), Fraction(1)), 1),
}

# Order of the dissertation's alpha_i1 .. alpha_i10 in (8.2): exponents of (theta, u).
ALPHA_MONOMIALS = ((0, 0), (1, 0), (0, 1), (1, 1), (2, 0), (0, 2), (1, 2), (2, 1), (3, 0),
                   (0, 3))


def _check_q(quality_factor):
    q = np.asarray(quality_factor, dtype=float)
    if not np.all(np.isfinite(q)) or np.any(q <= 0):
        raise ValueError(f"quality_factor = {quality_factor!r} is invalid: Q must be finite "
                         "and > 0 (the resonance analysis needs damping)")


def _check_voltages(params, v_dc, v_ac=0.0):
    vdc, vac = float(v_dc), float(v_ac)
    if not np.isfinite(vdc) or vdc <= 0:
        raise ValueError(f"v_dc = {v_dc!r} V is invalid: must be > 0 (the AC forcing of "
                         "(8.4) is proportional to V_dc)")
    if not np.isfinite(vac) or vac < 0:
        raise ValueError(f"v_ac = {v_ac!r} V is invalid: must be >= 0")
    # static_equilibrium raises (naming V and V_p) for v_dc beyond pull-in.
    eq = static_equilibrium(_arrays(params), vdc)
    vp = float(eq.pull_in_voltage)
    if vdc + vac >= vp:
        raise ValueError(f"v_dc + v_ac = {vdc + vac:.6g} V is at or beyond the pull-in voltage "
                         f"V_p = {vp:.6g} V: the forcing would pull the mirror in (valid range "
                         f"0 < v_dc + v_ac < V_p)")
    return jnp.stack([eq.theta, eq.u])


def _f_per_v2(mirror: LumpedMirror):
    """f(x) with forcing(x, V) = V^2 f(x) + gravity (the electrostatic part per V^2)."""
    return lambda x: mirror.forcing(x, 1.0) - mirror.forcing(x, 0.0)


def _c_small_angle(y, alpha, beta):
    """The small-angle capacitance function (5.11) at y = (theta, u):
    `electrostatics.capacitance_function` (loop-free: Gauss-Legendre quadrature of h near
    0), so `jax.experimental.jet` and nested forward-mode AD go through it."""
    return es.capacitance_function(y[0], y[1], alpha, beta)


def gammas(params: MirrorParams):
    """(Gamma_1, Gamma_2) of (8.3): eps_0 b / (2 theta_cr^3), eps_0 b / (2 d^2 theta_cr),
    so that the rows of (7.8) read Gamma_i V^2 dc/dtheta, Gamma_i V^2 dc/du."""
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


_MAX_INTEGRATION_STEPS = 10_000_000  # fixed steps of one long-time integration


def _check_integration(omega=None, t_end=None, steps_per_period=None, n_periods=None,
                       n_sample=None, chunk=None):
    """The integration options of `simulate`, `steady_state_amplitudes` and
    `quasi_static_sweep` (ValueError naming the option and its range), including the
    step budget: the fixed-step solves are refused up front beyond 10^7 steps."""
    if steps_per_period is not None:
        _check_int("steps_per_period", steps_per_period, 4, 100_000)
    if n_periods is not None:
        _check_int("n_periods", n_periods, 1, 1_000_000)
    if n_sample is not None:
        _check_int("n_sample", n_sample, 2, 100_000)
    _check_int("chunk", chunk, 1, None, none_ok=True)
    if omega is not None:
        _check_real("omega", omega, 0.0, np.inf, lo_open=True, hi_open=True)
    if t_end is not None:
        _check_real("t_end", t_end, 0.0, np.inf, lo_open=True, hi_open=True)
    if omega is not None and t_end is not None and steps_per_period is not None:
        n = float(t_end) * float(omega) / (2 * np.pi) * steps_per_period
        if n > _MAX_INTEGRATION_STEPS:
            raise ValueError(f"t_end = {t_end!r} at omega = {omega!r} with "
                             f"steps_per_period = {steps_per_period} is {n:.3g} steps, more "
                             f"than the budget of {_MAX_INTEGRATION_STEPS:.0e}")
    if n_periods is not None and steps_per_period is not None \
            and n_periods * steps_per_period > _MAX_INTEGRATION_STEPS:
        raise ValueError(f"n_periods * steps_per_period = {n_periods * steps_per_period} "
                         f"steps is more than the budget of {_MAX_INTEGRATION_STEPS:.0e}")


def _check_continuation(ds, steps, a_max, num_steps, branch_switch):
    _check_real("ds", ds, 0.0, 10.0, lo_open=True)
    _check_int("steps", steps, 1, 100_000)
    _check_real("a_max", a_max, 0.0, np.inf, lo_open=True, hi_open=True)
    _check_int("num_steps", num_steps, 8, 100_000)
    _check_bool("branch_switch", branch_switch)


def taylor_coefficients(params: MirrorParams, v_dc, *, method: str = "jet"):
    """alpha_ij of (8.2) by autodiff about the static equilibrium at ``v_dc`` [V].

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
    params = _arrays(params)
    eq = static_equilibrium(params, v_dc)
    x_s = jnp.stack([eq.theta, eq.u])
    g = gammas(params)
    if method == "jet":
        d = _alpha_core(params, x_s)
        alpha = jnp.stack([d[e] for e in ALPHA_MONOMIALS], axis=1)
    elif method == "nested":
        mirror = LumpedMirror(params, jnp.inf)
        coef = monomial_coefficients(lambda x: _f_per_v2(mirror)(x), x_s, 3)
        alpha = jnp.stack([coef[e] for e in ALPHA_MONOMIALS], axis=1) / g[:, None]
    else:
        raise ValueError(f"method = {method!r}: valid values are 'jet' and 'nested'")
    return alpha, g, x_s


@eqx.filter_jit
def _alpha_core(params, x_s):
    return _alpha_dict(params, x_s)


# ------------------------------------------------------------------ modal data
class _Linear(eqx.Module):
    x_s: jax.Array
    K: jax.Array
    M: jax.Array
    C: jax.Array
    J: jax.Array
    f0: jax.Array
    T2: jax.Array
    T3: jax.Array
    omega: jax.Array
    phi: jax.Array  # columns phi_n = [1, k_n]
    left: jax.Array  # columns w_n = W phi_n


def _tensor(coef: dict, k: int):
    """Symmetric tensor T (2, 2, ..., 2) with sum T y..y = sum_{|e|=k} coef_e y^e."""
    t = jnp.zeros((2,) + (2,) * k)
    for idx in itertools.product(range(2), repeat=k):
        e = (idx.count(0), idx.count(1))
        mult = math.factorial(k) / (math.factorial(e[0]) * math.factorial(e[1]))
        t = t.at[(slice(None),) + idx].set(coef[e] / mult)
    return t


def _linear(mirror: LumpedMirror, v_dc, x_s) -> _Linear:
    g = gammas(mirror.params)
    ad = _alpha_dict(mirror.params, x_s)
    coef = {e: g * a for e, a in ad.items()}  # rows of (7.8) per V^2
    J = _tensor(coef, 1)
    v2 = v_dc**2
    K = jnp.diag(mirror.stiffness) - v2 * J
    M = jnp.diag(mirror.mass)
    C = jnp.diag(mirror.damping)
    W = mirror.metric
    # Symmetric generalized eigenproblem in the metric W (as LumpedMirror.frequencies_at).
    minv_sqrt = 1.0 / jnp.sqrt(W * mirror.mass)
    sym = minv_sqrt[:, None] * (W[:, None] * K) * minv_sqrt[None, :]
    lam, vec = jnp.linalg.eigh(0.5 * (sym + sym.T))
    phi = minv_sqrt[:, None] * vec
    phi = phi / phi[0:1, :]  # (8.8): theta component 1
    omega = jnp.sqrt(lam)
    left = W[:, None] * phi
    return _Linear(x_s=x_s, K=K, M=M, C=C, J=J, f0=coef[(0, 0)], T2=v2 * _tensor(coef, 2),
                   T3=v2 * _tensor(coef, 3), omega=omega, phi=phi, left=left)


def _n2(T2, a, b):
    return jnp.einsum("ijk,j,k->i", T2, a, b)


def _n3(T3, a, b, c):
    return jnp.einsum("ijkl,j,k,l->i", T3, a, b, c)


class ModulationEquations(eqx.Module):
    """Reconstituted second-order modulation equations (module docstring).

    State: x = (Re Z_1, Im Z_1[, Re Z_2, Im Z_2]) for the active modes; parameters
    sigma [1/T] (Omega = omega_r + sigma, r the directly excited mode) and V_ac [V].
    ``coeffs[j][e]`` multiplies Z^e (exponents over Z_1, conj Z_1, [Z_2, conj Z_2],
    F, conj F with F = conj F = V_ac) in the equation of active mode j.
    """

    case: str = eqx.field(static=True)
    active: tuple = eqx.field(static=True)
    harmonic: tuple = eqx.field(static=True)
    resonant: int = eqx.field(static=True)
    exponents: tuple = eqx.field(static=True)
    coeffs: tuple
    omega: jax.Array
    phi: jax.Array
    m_eff: jax.Array
    c_eff: jax.Array
    v_dc: jax.Array
    x_s: jax.Array
    second_order: tuple  # ((exponent, X) ...) particular solutions of O(eps^2)
    second_exponents: tuple = eqx.field(static=True)

    @property
    def n_state(self) -> int:
        return 2 * len(self.active)

    def complex_state(self, x):
        return x[0::2] + 1j * x[1::2]

    def amplitudes(self, x):
        """(a_1[, a_2]) = 2 |Z_j|: theta-component amplitudes of the modes (8.22)."""
        return 2.0 * jnp.abs(self.complex_state(x))

    def _monomials(self, z, v_ac, exps):
        vals = []
        for k in range(len(self.active)):
            vals += [z[k], jnp.conj(z[k])]
        vals += [v_ac + 0j, v_ac + 0j]
        out = []
        for e in exps:
            # integer powers: a complex float power would give 0**0 = nan at Z = 0
            term = jnp.asarray(1.0 + 0j)
            for v, p in zip(vals, e):
                if p:
                    term = term * v**p
            out.append(term)
        return jnp.stack(out)

    def rate(self, x, sigma, v_ac):
        """dx/dt of the modulation equations (real form)."""
        z = self.complex_state(x)
        omega_exc = self.omega[self.resonant] + sigma
        out = []
        for j, n in enumerate(self.active):
            w, m = self.omega[n], self.m_eff[j]
            s = jnp.sum(self.coeffs[j] * self._monomials(z, v_ac, self.exponents[j]))
            detune = float(self.harmonic[j]) * omega_exc - w
            dz = (-1j * w * self.c_eff[j] * z[j] + s) / (2j * w * m) - 1j * detune * z[j]
            out += [jnp.real(dz), jnp.imag(dz)]
        return jnp.stack(out)

    def vector_field(self, t, x, args):
        """diffrax form; ``args`` = (sigma, v_ac)."""
        return self.rate(x, *args)

    def coefficient(self, mode_index: int, exponent: tuple):
        """C_je for the active mode ``mode_index`` and the monomial ``exponent``."""
        k = self.exponents[mode_index].index(tuple(exponent))
        return self.coeffs[mode_index][k]

    def effective_nonlinearity(self):
        """nu_e = -C_{1, Z1^2 conj Z1} / (8 omega_1 m_1) [1/T]: the backbone of mode 1 is
        Omega = omega_1 + nu_e a_1^2 (negative: softening; Fig 8.2)."""
        e = [0] * (2 * len(self.active) + 2)
        e[0], e[1] = 2, 1
        return -self.coefficient(0, tuple(e)) / (8.0 * self.omega[0] * self.m_eff[0])

    def response(self, x, sigma, v_ac, t):
        """(theta(t), u(t)) to second order from a modulation state x (constant Z)."""
        z = self.complex_state(x)
        omega_exc = self.omega[self.resonant] + sigma
        t = jnp.asarray(t)
        y = jnp.zeros((2,) + t.shape, dtype=complex)
        for j, n in enumerate(self.active):
            y = y + self.phi[:, n, None] * (z[j] * jnp.exp(1j * float(self.harmonic[j])
                                                           * omega_exc * t))[None, :]
        for e, X in zip(self.second_exponents, self.second_order):
            h = self._harm(e)
            mon = self._monomials(z, v_ac, (e,))[0]
            y = y + X[:, None] * (mon * jnp.exp(1j * float(h) * omega_exc * t))[None, :] * 0.5
        # the O(eps^2) sum runs over e and its conjugate, hence the 1/2 with the real part
        first = 2.0 * jnp.real(y)
        return self.x_s[:, None] + first

    def _harm(self, e):
        h = Fraction(0)
        for k, kk in enumerate(self.harmonic):
            h += kk * (e[2 * k] - e[2 * k + 1])
        return h + e[-2] - e[-1]


def _harm_of(harmonic, e):
    h = Fraction(0)
    for k, kk in enumerate(harmonic):
        h += kk * (e[2 * k] - e[2 * k + 1])
    return h + e[-2] - e[-1]


def _build(mirror: LumpedMirror, v_dc, x_s, case: str) -> ModulationEquations:
    active, harmonic, resonant = _CASES[case]
    lin = _linear(mirror, v_dc, x_s)
    na = len(active)
    nv = 2 * na + 2
    zvars = []  # (index in exponent, vector, t0 frequency, harmonic)
    for k, n in enumerate(active):
        zvars.append((2 * k, lin.phi[:, n], lin.omega[n], harmonic[k]))
        zvars.append((2 * k + 1, lin.phi[:, n], -lin.omega[n], -harmonic[k]))

    def unit(i):
        e = [0] * nv
        e[i] = 1
        return tuple(e)

    def add(e1, e2):
        return tuple(a + b for a, b in zip(e1, e2))

    def t0freq(e):
        f = 0.0
        for (i, _, w, _) in zvars:
            f = f + e[i] * w
        # F rides on the directly excited mode's frequency (Omega = omega_r + small).
        return f + (e[-2] - e[-1]) * lin.omega[resonant]

    def resonant_mode(h):
        for k in range(na):
            if h == harmonic[k]:
                return k, 1
            if h == -harmonic[k]:
                return k, -1
        return None, 0

    M = lin.M
    m_eff = jnp.stack([lin.left[:, n] @ M @ lin.phi[:, n] for n in active])
    c_eff = jnp.stack([lin.left[:, n] @ lin.C @ lin.phi[:, n] for n in active])
    coeffs = [dict() for _ in range(na)]

    def accumulate(k, e, val):
        coeffs[k][e] = coeffs[k].get(e, 0.0) + val

    # O(eps^2): quadratic products of y0 and the forcing.
    quad = {}
    for (i, vi, _, _), (j, vj, _, _) in itertools.product(zvars, zvars):
        e = add(unit(i), unit(j))
        quad[e] = quad.get(e, 0.0) + _n2(lin.T2, vi, vj)
    quad[unit(nv - 2)] = v_dc * lin.f0
    quad[unit(nv - 1)] = v_dc * lin.f0
    y1 = {}
    for e, r in quad.items():
        h = _harm_of(harmonic, e)
        k, sgn = resonant_mode(h)
        if k is None:
            w = t0freq(e)
            y1[e] = jnp.linalg.solve(lin.K - w**2 * M, r)
        else:
            n = active[k]
            if sgn > 0:
                accumulate(k, e, lin.left[:, n] @ r)
            # Bordered solve: the secular part is removed, X has no phi_n component.
            A = jnp.zeros((3, 3))
            A = A.at[:2, :2].set(lin.K - lin.omega[n] ** 2 * M)
            A = A.at[:2, 2].set(M @ lin.phi[:, n])
            A = A.at[2, :2].set(lin.left[:, n] @ M)
            y1[e] = jnp.linalg.solve(A, jnp.concatenate([r, jnp.zeros(1)]))[:2]

    # O(eps^3) secular terms.
    def third(e, vec):
        h = _harm_of(harmonic, e)
        k, sgn = resonant_mode(h)
        if k is not None and sgn > 0:
            accumulate(k, e, lin.left[:, active[k]] @ vec)

    for (i, vi, _, _) in zvars:
        for e, X in y1.items():
            third(add(unit(i), e), 2.0 * _n2(lin.T2, vi, X))
    for a, b, c in itertools.product(zvars, zvars, zvars):
        e = add(add(unit(a[0]), unit(b[0])), unit(c[0]))
        third(e, _n3(lin.T3, a[1], b[1], c[1]))
    for fi in (nv - 2, nv - 1):
        for (i, vi, _, _) in zvars:
            third(add(unit(fi), unit(i)), v_dc * (lin.J @ vi))

    exps = tuple(tuple(sorted(c.keys())) for c in coeffs)
    carr = tuple(jnp.stack([coeffs[k][e] for e in exps[k]]) for k in range(na))
    sec_e = tuple(sorted(y1.keys()))
    return ModulationEquations(
        case=case, active=active, harmonic=harmonic, resonant=resonant, exponents=exps,
        coeffs=carr, omega=lin.omega, phi=lin.phi, m_eff=m_eff, c_eff=c_eff,
        v_dc=jnp.asarray(v_dc), x_s=x_s, second_order=tuple(y1[e] for e in sec_e),
        second_exponents=sec_e)


@eqx.filter_jit
def _build_core(params, quality_factor, v_dc, x_s, case):
    mirror = LumpedMirror(params, quality_factor)
    return _build(mirror, v_dc, x_s, case)


def modulation_equations(params: MirrorParams, v_dc, quality_factor=50.0, *,
                         case: Case = "primary", v_ac=0.0) -> ModulationEquations:
    """Second-order multiple-scales modulation equations of (7.8) at ``v_dc`` [V].

    ``case``: ``"primary"`` (Chapter 8, (8.24)), ``"internal-first"`` ((9.13)) or
    ``"internal-second"`` ((9.15)); see the module docstring. Differentiable in the
    parameters and V_dc (everything is autodiff and linear algebra).
    """
    require_x64("mirror.modulation_equations")
    if case not in _CASES:
        raise ValueError(f"case = {case!r}: valid values are {tuple(_CASES)}")
    _check_q(quality_factor)
    x_s = _check_voltages(params, v_dc, v_ac)
    return _build_core(_arrays(params), jnp.asarray(quality_factor, dtype=float),
                       jnp.asarray(v_dc, dtype=float), x_s, case)


def effective_nonlinearity(params: MirrorParams, v_dc, *, case: Case = "primary"):
    """nu_e [1/T] of mode 1 (Fig 8.2; with ``case="internal-first"`` the two-mode value
    whose single-mode counterpart is singular at omega_2 = 2 omega_1, Fig 9.2)."""
    return modulation_equations(params, v_dc, 50.0, case=case).effective_nonlinearity()


def modulation_state_from_response(eqs: ModulationEquations, ts, ys, sigma):
    """Modulation state x = (Re Z_1, Im Z_1[, Re Z_2, Im Z_2]) of a sampled steady
    response of (7.8) at detuning ``sigma`` [1/T].

    ``ts`` [T]: equally spaced times covering whole response periods (forcing started at
    t = 0 with phase cos(Omega t), as in `simulate`); ``ys`` (len(ts), >= 2): (theta, u,
    ...). To first order y - x_s = 2 Re sum_j phi_j Z_j exp(i k_j Omega t), so with Y_j
    the Fourier coefficient of y - x_s at k_j Omega, Z_j is the phi_j component of Y_j in
    the basis (phi_1, phi_2). Used to seed a Newton solve of the modulation equations on
    the solution a simulation actually reached, instead of whichever one a fixed guess
    happens to converge to (several coexist near the 2:1 resonance)."""
    ts = jnp.asarray(ts, dtype=float)
    x = jnp.asarray(ys)[:, :2] - eqs.x_s[None, :]
    omega_exc = eqs.omega[eqs.resonant] + sigma
    out = []
    for j, n in enumerate(eqs.active):
        Y = jnp.mean(x * jnp.exp(-1j * float(eqs.harmonic[j]) * omega_exc * ts)[:, None],
                     axis=0)
        z = jnp.linalg.solve(eqs.phi.astype(complex), Y)[n]
        out += [jnp.real(z), jnp.imag(z)]
    return jnp.stack(out)


def modulation_equilibrium(eqs: ModulationEquations, x0, sigma, v_ac):
    """Equilibrium of the modulation equations by Newton from ``x0``; returns (x,
    converged, stable) with stability from the eigenvalues of the Jacobian."""
    from ..numerics import RESULTS, newton_solve

    sig, vac = jnp.asarray(float(sigma)), jnp.asarray(float(v_ac))
    x, res = newton_solve(lambda x, a: eqs.rate(x, sig, vac), jnp.asarray(x0, dtype=float))
    ok = bool(res == RESULTS.successful) and bool(jnp.all(jnp.isfinite(x)))
    lam = np.linalg.eigvals(np.asarray(jax.jacfwd(lambda y: eqs.rate(y, sig, vac))(x)))
    return x, ok, bool(ok and np.all(lam.real < 0))


# ------------------------------------------------------------------ closed form (8.26)
def primary_closed_form(eqs: ModulationEquations, v_ac):
    """Coefficients of the single-mode frequency response (8.26):

        (mu_e a)^2 + (sigma a - nu_e a^3)^2 = f_e^2,

    returns (mu_e, nu_e, f_e): mu_e = c_1/(2 m_1), f_e = |C_F| V_ac/(omega_1 m_1)."""
    if eqs.case != "primary":
        raise ValueError("primary_closed_form needs case='primary'")
    mu = eqs.c_eff[0] / (2.0 * eqs.m_eff[0])
    cf = eqs.coefficient(0, (0, 0, 1, 0))
    return mu, eqs.effective_nonlinearity(), jnp.abs(cf) * v_ac / (eqs.omega[0] * eqs.m_eff[0])


# ------------------------------------------------------------------ continuation
def _mod_res_sigma(x, p, args):
    eqs, v_ac = args
    return eqs.rate(x, p, v_ac)


def _mod_res_vac(x, p, args):
    eqs, sigma = args
    return eqs.rate(x, sigma, p)


@dataclasses.dataclass(frozen=True)
class ResponseBranch:
    """One continued branch of a frequency or force response.

    parameter: sigma [1/T] (frequency response) or V_ac [V] (force response);
    amplitudes: (N, modes) a_n; stable: (N,) bool; points: located bifurcations
    (`numerics.continuation.SpecialPoint`, kind fold / hopf / branch-point /
    period-doubling / neimark-sacker); branch: the raw `numerics.continuation.Branch`.
    """

    parameter: np.ndarray
    amplitudes: np.ndarray
    stable: np.ndarray
    points: tuple
    branch: Branch
    label: str = ""


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """Result of `frequency_response` / `force_response`: ``branches`` (list of
    `ResponseBranch`), the ``method`` and the ``case``; ``omega`` = the linear
    frequencies (1/T) at V_dc; ``modulation`` the multiple-scales equations."""

    method: str
    case: str
    branches: list
    omega: np.ndarray
    modulation: ModulationEquations

    def folds(self):
        return [q for b in self.branches for q in b.points if q.kind == "fold"]


def _mms_branches(eqs, res_fn, p0, p1, args, x_scale, p_scale, ds, steps, a_max,
                  branch_switch=True):
    def stop(x, p):
        return bool(np.max(2.0 * np.abs(x[0::2] + 1j * x[1::2])) > a_max)

    n = eqs.n_state
    scale = np.concatenate([np.full(n, x_scale), [p_scale]])
    direction = 1 if p1 > p0 else -1
    br = continuation(res_fn, jnp.zeros(n), p0, args, ds=ds, steps=steps,
                      p_min=min(p0, p1), p_max=max(p0, p1), direction=direction,
                      scale=scale, stop=stop, ds_max=8 * ds)
    out = [br]
    if br.message != "left the parameter interval" or \
            abs(br.p[-1] - p1) > abs(br.p[-1] - p0):
        # The curve did not come back to the far end (e.g. stopped at a_max on the
        # softening branch): continue also from the far end, until it meets the first.
        first = np.concatenate([br.x, br.p[:, None]], axis=1) / scale

        def stop2(x, p):
            zz = np.concatenate([x, [p]]) / scale
            return stop(x, p) or bool(np.min(np.linalg.norm(first - zz, axis=1)) < 0.5 * ds)

        br2 = continuation(res_fn, jnp.zeros(n), p1, args, ds=ds, steps=steps,
                           p_min=min(p0, p1), p_max=max(p0, p1), direction=-direction,
                           scale=scale, stop=stop2, ds_max=8 * ds, throw=False)
        if len(br2.p) > 2:
            out.append(br2)
    n_plain = len(out)
    if branch_switch:
        # One direction per branch point: with the Z_1 -> -Z_1 symmetry of (9.15) the
        # other leads to the mirror image of the same physical solution.
        for q in br.of_kind("branch-point"):
            zq = np.concatenate([q.x, [q.p]]) / scale
            if any(np.min(np.linalg.norm(np.concatenate([b.x, b.p[:, None]], 1) / scale - zq,
                                         axis=1)) < 16 * ds for b in out[n_plain:]):
                continue  # a branch already found runs through this branch point
            try:
                nb = switch_branch(res_fn, q, args, ds=ds, direction=1, scale=scale,
                                   steps=steps, p_min=min(p0, p1), p_max=max(p0, p1),
                                   stop=stop, ds_max=8 * ds, throw=False)
            except RuntimeError:
                continue
            if len(nb.p) > 2:
                out.append(nb)
    res = []
    for k, b in enumerate(out):
        amps = np.array([np.asarray(eqs.amplitudes(jnp.asarray(x))) for x in b.x])
        res.append(ResponseBranch(parameter=b.p, amplitudes=amps, stable=b.stable,
                                  points=b.points, branch=b,
                                  label="main" if k == 0 else ("from far end" if k < n_plain
                                                               else f"switched-{k}")))
    return res


@eqx.filter_jit
def _newton_grid(eqs, sig, x0, v_ac):
    from ..numerics import RESULTS, newton_solve

    def one(s, x):
        y, r = newton_solve(lambda x, a: eqs.rate(x, s, v_ac), x, None, rtol=1e-10,
                            atol=1e-10, max_steps=60)
        return y, (r == RESULTS.successful) & jnp.all(jnp.isfinite(y))

    return jax.vmap(one)(sig, x0)


def _state_on_branches(branches, p, x, tol):
    """Whether the state x at parameter p lies (within tol) on one of the branches:
    linear interpolation of the branch state between the two points bracketing p."""
    for b in branches:
        bp, bx = np.asarray(b.branch.p), np.asarray(b.branch.x)
        for k in range(len(bp) - 1):
            lo, hi = min(bp[k], bp[k + 1]), max(bp[k], bp[k + 1])
            if lo <= p <= hi:
                w = 0.0 if hi == lo else (p - bp[k]) / (bp[k + 1] - bp[k])
                if np.linalg.norm(bx[k] + w * (bx[k + 1] - bx[k]) - x) < tol:
                    return True
    return False


def find_isolated_branches(fr: FrequencyResponse, v_ac, sigmas, *,
                           a1_seeds=(0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32),
                           a2_seeds=(0.0005, 0.002, 0.008, 0.03), n_phase: int = 4,
                           ds: float = 0.05, steps: int = 800, a_max: float = 0.6):
    """Solution branches of a multiple-scales frequency response that continuation from
    the ends cannot reach (isolas). A vmapped Newton solve of the modulation equations
    at every ``sigmas`` [1/T] from a polar grid of seeds (amplitudes ``a1_seeds``,
    ``a2_seeds`` x ``n_phase`` phases each) collects all equilibria it finds; those
    not on a branch of ``fr`` are continued in both directions (a closed curve stops
    where it returns). Returns (list of `ResponseBranch` labelled "isola-k", number of
    converged Newton solves, number of off-branch solutions)."""
    require_x64("mirror.find_isolated_branches")
    eqs = fr.modulation
    n = eqs.n_state
    phases = np.arange(n_phase) * 2 * np.pi / n_phase + 0.3
    seeds = []
    for a1 in a1_seeds:
        for p1 in phases:
            z1 = [0.5 * a1 * np.cos(p1), 0.5 * a1 * np.sin(p1)]
            if n == 2:
                seeds.append(z1)
                continue
            for a2 in a2_seeds:
                for p2 in phases:
                    seeds.append(z1 + [0.5 * a2 * np.cos(p2), 0.5 * a2 * np.sin(p2)])
    seeds = np.array(seeds)
    sigmas = np.asarray(sigmas, dtype=float)
    S = np.repeat(sigmas, len(seeds))
    X = np.tile(seeds, (len(sigmas), 1))
    vac = jnp.asarray(float(v_ac))
    y, ok = _newton_grid(eqs, jnp.asarray(S), jnp.asarray(X), vac)
    y, ok = np.asarray(y), np.asarray(ok)
    x_scale = 0.05
    off = []
    known = list(fr.branches)
    for s_ in sigmas:
        sel = ok & (S == s_)
        for x_ in np.unique(np.round(y[sel], 8), axis=0):  # distinct solutions at s_
            if np.max(2.0 * np.hypot(x_[0::2], x_[1::2])) > a_max:
                continue
            if _state_on_branches(known, s_, x_, 0.01 * x_scale):
                continue
            off.append((s_, x_))
    n_off = len(off)
    omega = np.asarray(eqs.omega)
    w_r = float(omega[eqs.resonant])
    p_scale = w_r / (2.0 * 250.0)
    scale = np.concatenate([np.full(n, x_scale), [p_scale]])
    p_lo, p_hi = float(sigmas.min()), float(sigmas.max())
    found = []
    for s_, x_ in off:
        if _state_on_branches(known + found, s_, x_, 1e-3 * x_scale):
            continue  # on an isola already continued
        def cont(direction, n_steps):
            return continuation(_mod_res_sigma, jnp.asarray(x_), s_, (eqs, vac), ds=ds,
                                steps=n_steps, p_min=p_lo - 0.5 * (p_hi - p_lo),
                                p_max=p_hi + 0.5 * (p_hi - p_lo), direction=direction,
                                scale=scale, ds_max=8 * ds, throw=False, detect=False)

        # A candidate off a coarse known branch only by interpolation error continues
        # along that branch: a genuine isola never does. A short run decides.
        probe = cont(1, 12)
        if len(probe.p) < 2 or np.mean([_state_on_branches(known, pp, xx, 0.05 * x_scale)
                                        for pp, xx in zip(probe.p, probe.x)]) > 0.2:
            continue
        parts = []
        for direction in (1, -1):
            br = continuation(_mod_res_sigma, jnp.asarray(x_), s_, (eqs, vac), ds=ds,
                              steps=steps, p_min=p_lo - 0.5 * (p_hi - p_lo),
                              p_max=p_hi + 0.5 * (p_hi - p_lo), direction=direction,
                              scale=scale, ds_max=8 * ds, throw=False)
            parts.append(br)
            if br.message.startswith("closed curve"):
                break
        for br in parts:
            if len(br.p) < 2:
                continue
            amps = np.array([np.asarray(eqs.amplitudes(jnp.asarray(x))) for x in br.x])
            found.append(ResponseBranch(parameter=br.p, amplitudes=amps, stable=br.stable,
                                        points=br.points, branch=br,
                                        label=f"isola-{len(found)}"))
    return found, int(ok.sum()), n_off


# ------------------------------------------------------------------ shooting
def _vf_forced(t, y, args):
    mirror, v_dc, v_ac, omega = args
    v = v_dc + v_ac * jnp.cos(omega * t)
    return jnp.concatenate([y[2:], mirror.acceleration(y[:2], y[2:], v)])


def _vf_sigma(t, y, pa):
    sigma, (mirror, v_dc, v_ac, w_r, _n) = pa
    return _vf_forced(t, y, (mirror, v_dc, v_ac, w_r + sigma))


def _period_sigma(sigma, args):
    _, _, _, w_r, n_per = args
    return n_per * 2.0 * jnp.pi / (w_r + sigma)


def _vf_vac(t, y, pa):
    v_ac, (mirror, v_dc, omega, _n) = pa
    return _vf_forced(t, y, (mirror, v_dc, v_ac, omega))


def _period_vac(v_ac, args):
    _, _, omega, n_per = args
    return n_per * 2.0 * jnp.pi / omega


@eqx.filter_jit
def _orbit_harmonics(vf, y0, period, args, num_steps, n_per, phi_left, m_eff, harmonics):
    """Modal harmonic amplitudes of a periodic orbit: a_j = 2 |w_j M Y_{k_j}| / m_j with
    Y_k the Fourier coefficient at k Omega of (theta, u) over the orbit."""
    ts = jnp.linspace(0.0, period, num_steps + 1)[:-1]
    ys = flow(vf, y0, 0.0, period, args, num_steps=num_steps,
              saveat=diffrax.SaveAt(ts=ts))
    x = ys[:, :2]
    omega = 2.0 * jnp.pi * n_per / period
    out = []
    for j, k in enumerate(harmonics):
        Y = jnp.mean(x * jnp.exp(-1j * k * omega * ts)[:, None], axis=0)
        out.append(2.0 * jnp.abs(phi_left[:, j] @ Y) / m_eff[j])
    return jnp.stack(out)


def _mms_guess_state(eqs, x_mod, sigma, v_ac, n_per, period):
    """Initial state (theta, u, theta', u') at t = 0 of the orbit predicted by the
    multiple-scales solution (first order)."""
    t = jnp.array([0.0])
    h = 1e-3 * period
    th = eqs.response(jnp.asarray(x_mod), sigma, v_ac, jnp.array([0.0, h]))
    pos = th[:, 0]
    vel = (th[:, 1] - th[:, 0]) / h
    del t
    return jnp.concatenate([pos, vel])


def frequency_response(params: MirrorParams, v_dc, v_ac, quality_factor=50.0, *,
                       sigma_range=(-1.5e-3, 5e-4), method: Literal["multiple-scales",
                                                                    "shooting"]
                       = "multiple-scales", case: Case = "primary", ds: float = 0.05,
                       steps: int = 800, a_max: float = 0.6, num_steps: int = 128,
                       branch_switch: bool = True) -> FrequencyResponse:
    """Frequency-response curves of the mirror under V = V_dc + V_ac cos(Omega t).

    ``sigma_range`` [1/T]: detuning interval, Omega = omega_r + sigma (omega_r = omega_1
    for ``case`` "primary"/"internal-first", omega_2 for "internal-second"). The branch is
    continued by pseudo-arclength from the low-amplitude end ``sigma_range[0]``; folds,
    Hopf and branch points are located, and with ``branch_switch`` the branches through
    branch points (the two-mode solutions of (9.15)) are continued too.

    ``method="multiple-scales"``: equilibria of the modulation equations (8.24) /
    (9.13) / (9.15), stability from their Jacobian. ``method="shooting"``: periodic
    orbits of (7.8) itself (period 2 pi/Omega; 4 pi/Omega for "internal-second", whose
    mode 1 responds at Omega/2), continued in sigma, stability from Floquet multipliers;
    amplitudes are the modal harmonic amplitudes (theta-normalised like (8.22)).

    Raises ValueError for Q <= 0, v_dc <= 0 or v_dc + v_ac >= V_p, RuntimeError when the
    continuation fails (no silently truncated curve).
    """
    require_x64("mirror.frequency_response")
    if method not in ("multiple-scales", "shooting"):
        raise ValueError(f"method = {method!r}: valid values are 'multiple-scales' and "
                         "'shooting'")
    _check_q(quality_factor)
    _check_continuation(ds, steps, a_max, num_steps, branch_switch)
    s0, s1 = map(float, sigma_range)
    if not (np.isfinite(s0) and np.isfinite(s1) and s0 < s1):
        raise ValueError(f"sigma_range = {sigma_range!r}: must be finite and increasing")
    eqs = modulation_equations(params, v_dc, quality_factor, case=case, v_ac=v_ac)
    omega = np.asarray(eqs.omega)
    w_r = float(omega[eqs.resonant])
    p_scale = w_r / (2.0 * float(np.max(np.atleast_1d(quality_factor))))
    vac = jnp.asarray(float(v_ac))
    if method == "multiple-scales":
        brs = _mms_branches(eqs, _mod_res_sigma, s0, s1, (eqs, vac), 0.05, p_scale, ds,
                            steps, a_max, branch_switch)
        return FrequencyResponse("multiple-scales", case, brs, omega, eqs)
    return _shooting_response(params, v_dc, quality_factor, eqs, "sigma", s0, s1, vac,
                              None, p_scale, ds, steps, a_max, num_steps)


def force_response(params: MirrorParams, v_dc, sigma, quality_factor=50.0, *,
                   v_ac_range=(1e-3, 0.6), method: Literal["multiple-scales",
                                                          "shooting"] = "multiple-scales",
                   case: Case = "primary", ds: float = 0.05, steps: int = 800,
                   a_max: float = 0.6, num_steps: int = 128,
                   branch_switch: bool = True) -> FrequencyResponse:
    """Force-response curves (amplitude vs V_ac [V]) at fixed detuning ``sigma`` [1/T]
    (Fig 8.4, Fig 9.10); folds are the jump voltages. See `frequency_response`."""
    require_x64("mirror.force_response")
    if method not in ("multiple-scales", "shooting"):
        raise ValueError(f"method = {method!r}: valid values are 'multiple-scales' and "
                         "'shooting'")
    _check_q(quality_factor)
    _check_continuation(ds, steps, a_max, num_steps, branch_switch)
    _check_real("sigma", sigma)
    v0, v1 = map(float, v_ac_range)
    if not (0 <= v0 < v1 < np.inf):
        raise ValueError(f"v_ac_range = {v_ac_range!r}: must satisfy 0 <= start < end")
    eqs = modulation_equations(params, v_dc, quality_factor, case=case, v_ac=v1)
    omega = np.asarray(eqs.omega)
    sig = jnp.asarray(float(sigma))
    if method == "multiple-scales":
        brs = _mms_branches(eqs, _mod_res_vac, v0, v1, (eqs, sig), 0.05, 0.05, ds, steps,
                            a_max, branch_switch)
        return FrequencyResponse("multiple-scales", case, brs, omega, eqs)
    return _shooting_response(params, v_dc, quality_factor, eqs, "v_ac", v0, v1, None,
                              sig, 0.05, ds, steps, a_max, num_steps)


def _shooting_response(params, v_dc, quality_factor, eqs, which, p0, p1, vac, sigma,
                       p_scale, ds, steps, a_max, num_steps, both_ends=True):
    from ..numerics import newton_solve

    mirror = LumpedMirror(_arrays(params), quality_factor)
    w_r = eqs.omega[eqs.resonant]
    n_per = 2 if eqs.case == "internal-second" else 1
    vdc = jnp.asarray(float(v_dc))
    w1 = eqs.omega[0]
    # Velocities ~ omega a: scale them like the positions.
    y_scale = jnp.array([1.0, 1.0, 1.0, 1.0]) * jnp.stack([1.0, 1.0, w1, w1])
    harmonics = tuple(float(k) for k in eqs.harmonic)
    if which == "sigma":
        sr = ShootingResidual(_vf_sigma, _period_sigma, num_steps * n_per, y_scale)
        args = (mirror, vdc, vac, w_r, n_per)
    else:
        sr = ShootingResidual(_vf_vac, _period_vac, num_steps * n_per, y_scale)
        args = (mirror, vdc, w_r + sigma, n_per)
    left = jnp.stack([eqs.phi[:, n] * mirror.metric for n in eqs.active], axis=1)
    M = jnp.diag(mirror.mass)
    m_eff = jnp.stack([left[:, j] @ M @ eqs.phi[:, n] for j, n in enumerate(eqs.active)])
    theta_s = float(eqs.x_s[0])

    def amps(y, p):
        period = sr.period(p, args)
        return _orbit_harmonics(sr.vector_field, y, period, (p, args), sr.num_steps,
                                n_per, M @ left, m_eff, harmonics)

    scale = np.concatenate([np.full(4, 0.05), [p_scale]])
    starts = [(p0, 1 if p1 > p0 else -1)]
    if both_ends and which == "sigma":
        starts.append((p1, -1 if p1 > p0 else 1))
    out, previous = [], []
    for start, direction in starts:
        sig0, vac0 = (start, vac) if which == "sigma" else (sigma, jnp.asarray(start))
        # Initial guess: the multiple-scales orbit at this (low-amplitude) end.
        x_mod, _ = newton_solve(lambda x, a: eqs.rate(x, sig0, vac0), jnp.zeros(eqs.n_state))
        period0 = float(_period_sigma(sig0, (None, None, None, w_r, n_per)))
        y0 = _mms_guess_state(eqs, x_mod, sig0, vac0, n_per, period0)
        prev = [np.asarray(b) for b in previous]

        def stop(yhat, p, prev=prev):
            y = np.asarray(yhat) * np.asarray(y_scale)
            if abs(y[0] - theta_s) > 1.5 * a_max:
                return True
            # a run from the other end stops where it meets the first branch
            zz = np.concatenate([np.asarray(yhat), [p]]) / scale
            return any(np.min(np.linalg.norm(q - zz, axis=1)) < 0.5 * ds for q in prev)

        br = continuation(sr, y0 / y_scale, start, args, ds=ds, steps=steps,
                          p_min=min(p0, p1), p_max=max(p0, p1), direction=direction,
                          scale=scale, kind="periodic", stop=stop, ds_max=8 * ds, tol=1e-9)
        previous.append(np.concatenate([br.x, br.p[:, None]], axis=1) / scale)
        a = np.array([np.asarray(amps(jnp.asarray(x) * y_scale, jnp.asarray(p)))
                      for x, p in zip(br.x, br.p)])
        out.append(ResponseBranch(parameter=br.p, amplitudes=a, stable=br.stable,
                                  points=br.points, branch=br,
                                  label=f"shooting from {start:.4g}"))
    return FrequencyResponse("shooting", eqs.case, out, np.asarray(eqs.omega), eqs)


# ------------------------------------------------------------------ long-time integration
@eqx.filter_jit
def _simulate_core(mirror, v_dc, v_ac, omega, y0, t_end, num_steps, ts):
    return flow(_vf_forced, y0, 0.0, t_end, (mirror, v_dc, v_ac, omega),
                num_steps=num_steps, saveat=diffrax.SaveAt(ts=ts))


def simulate(params: MirrorParams, v_dc, v_ac, omega, quality_factor=50.0, *, t_end,
             y0=None, steps_per_period: int = 64, ts=None):
    """Long-time integration of (7.8) under V = V_dc + V_ac cos(omega t) (t in units of
    T), from the static equilibrium at rest unless ``y0`` is given; diffrax Tsit5 with
    ``steps_per_period`` equal steps per forcing period. Returns (ts, ys), ys (len(ts), 4)
    = (theta, u, theta', u')."""
    require_x64("mirror.simulate")
    _check_q(quality_factor)
    _check_integration(omega=omega, t_end=t_end, steps_per_period=steps_per_period)
    x_s = _check_voltages(params, v_dc, v_ac)
    params = _arrays(params)
    mirror = LumpedMirror(params, quality_factor)
    if y0 is None:
        y0 = jnp.concatenate([x_s, jnp.zeros(2)])
    omega = float(omega)
    n = int(np.ceil(float(t_end) * omega / (2 * np.pi) * steps_per_period))
    ts = jnp.linspace(0.0, t_end, 2001) if ts is None else jnp.asarray(ts)
    ys = _simulate_core(mirror, jnp.asarray(float(v_dc)), jnp.asarray(float(v_ac)),
                        jnp.asarray(omega), jnp.asarray(y0, dtype=float),
                        jnp.asarray(float(t_end)), n, ts)
    return np.asarray(ts), np.asarray(ys)


_H_SERIES_RADIUS = 0.05
_H_TERMS = 12  # 0.05**12 < 3e-16: the truncated series is exact to rounding


def _h_and_slope(x):
    """h(x) = -log(1 - x)/x and h'(x) = [x/(1 - x) + log(1 - x)]/x^2, both written out.

    Hand-written (no library provides it) because it is the inner loop of the vmapped
    long-time integration: one log and a few divisions instead of autodiff through the
    10-node quadrature of `electrostatics._h` (3.5x fewer operations per right-hand side,
    measured). Near 0 the quotients cancel (relative error ~ eps/x^2), so for
    |x| < 0.05 the Taylor series h = sum x^k/(k+1), h' = sum k x^(k-1)/(k+1) is summed by
    Horner's rule (unrolled: no loop primitive). Tested against autodiff of
    `electrostatics.capacitance_function`."""
    small = jnp.abs(x) < _H_SERIES_RADIUS
    xs = jnp.where(small, x, 0.0)
    h_ser, d_ser = 0.0, 0.0
    for k in range(_H_TERMS, 0, -1):
        h_ser = h_ser * xs + 1.0 / (k + 1)
        d_ser = d_ser * xs + k / (k + 1.0)
    h_ser = h_ser * xs + 1.0
    xl = jnp.where(small, 0.5, x)
    lg = jnp.log1p(-xl)
    h = -lg / xl
    d = (xl / (1.0 - xl) + lg) / (xl * xl)
    return jnp.where(small, h_ser, h), jnp.where(small, d_ser, d)


def _grad_c_small_angle(theta, u, alpha, beta):
    """(dc/dtheta, dc/du) of the small-angle capacitance (5.11),
    c = (1/s) G(z), s = 1 - u, z = theta/s, G(z) = beta h(beta z) - alpha h(alpha z):
    dc/dtheta = G'(z)/s^2, dc/du = [G(z) + z G'(z)]/s^2, G' = beta^2 h'(beta z) -
    alpha^2 h'(alpha z)."""
    s = 1.0 - u
    z = theta / s
    hb, db = _h_and_slope(beta * z)
    ha, da = _h_and_slope(alpha * z)
    g = beta * hb - alpha * ha
    gp = beta**2 * db - alpha**2 * da
    return jnp.stack([gp, g + z * gp]) / s**2


def _vf_forced_fast(t, y, args):
    """(7.8) written directly on the capacitance gradient, Gamma_i V^2 grad c + gravity
    (the same function as `LumpedMirror.forcing`, tested), with the gradient in closed
    form (`_grad_c_small_angle`) and without the dimensional moment/force round trip:
    fewer operations per right-hand-side evaluation, which is what vmapped long-time
    integration spends its time on."""
    mirror, v_dc, v_ac, omega = args
    p = mirror.params
    v = v_dc + v_ac * jnp.cos(omega * t)
    g = gammas(p)
    dc = _grad_c_small_angle(y[0], y[1], p.alpha, p.beta)
    f = g * v**2 * dc + jnp.stack([0.0, p.mirror_mass * p.gravity / p.gap])
    acc = (f - mirror.damping * y[2:] - mirror.stiffness * y[:2]) / mirror.mass
    return jnp.concatenate([y[2:], acc])


_SOLVERS = {"tsit5": diffrax.Tsit5, "dopri8": diffrax.Dopri8}


def _steady_amplitude_one(mirror, v_dc, v_ac, omega, y0, n_periods, steps_per_period,
                          n_sample, solver="tsit5"):
    period = 2.0 * jnp.pi / omega
    t_end = n_periods * period
    ts = t_end - period + period * jnp.arange(n_sample) / n_sample
    ys = flow(_vf_forced_fast, y0, 0.0, t_end, (mirror, v_dc, v_ac, omega),
              num_steps=n_periods * steps_per_period, saveat=diffrax.SaveAt(ts=ts),
              solver=_SOLVERS[solver]())
    th = ys[:, 0]
    Y = jnp.mean(th * jnp.exp(-1j * omega * ts))
    return 2.0 * jnp.abs(Y), 0.5 * (jnp.max(th) - jnp.min(th))


@eqx.filter_jit
def _steady_sweep(mirror, v_dc, v_ac, omegas, y0, n_periods, steps_per_period, n_sample,
                  chunk=None, mesh=None, solver="tsit5"):
    from ..numerics import sweep

    return sweep(lambda w: _steady_amplitude_one(mirror, v_dc, v_ac, w, y0, n_periods,
                                                 steps_per_period, n_sample, solver),
                 omegas,
                 chunk=chunk, mesh=mesh)


def steady_state_amplitudes(params: MirrorParams, v_dc, v_ac, omegas, quality_factor=50.0,
                            *, n_periods: int = 400, steps_per_period: int = 64,
                            n_sample: int = 64, chunk: int | None = None, mesh=None,
                            solver: Literal["tsit5", "dopri8"] = "tsit5"):
    """Steady amplitude of theta after ``n_periods`` forcing periods, for every excitation
    frequency in ``omegas`` [1/T] at once (vmapped diffrax through `numerics.sweep`),
    each from the static equilibrium at rest, with ``steps_per_period`` equal steps of
    ``solver`` (diffrax Tsit5, 5th order, or Dopri8, 8th order: for the same accuracy
    Dopri8 needs about a third of the steps). Returns (first-harmonic amplitude,
    half peak-to-peak) of theta over the last period, arrays like ``omegas``.
    ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it."""
    require_x64("mirror.steady_state_amplitudes")
    if solver not in _SOLVERS:
        raise ValueError(f"solver = {solver!r}: valid values are {tuple(_SOLVERS)}")
    _check_q(quality_factor)
    _check_integration(n_periods=n_periods, steps_per_period=steps_per_period,
                       n_sample=n_sample, chunk=chunk)
    om_c = concrete_values(omegas)
    if om_c is not None and not np.all((om_c > 0) & (om_c < np.inf)):
        raise ValueError(f"omegas = {omegas!r} is invalid: each must be finite and > 0 "
                         "(1/T)")
    x_s = _check_voltages(params, v_dc, v_ac)
    params = _arrays(params)
    mirror = LumpedMirror(params, quality_factor)
    y0 = jnp.concatenate([x_s, jnp.zeros(2)])
    a1, pp = _steady_sweep(mirror, jnp.asarray(float(v_dc)), jnp.asarray(float(v_ac)),
                           jnp.asarray(omegas, dtype=float), y0, n_periods,
                           steps_per_period, n_sample, chunk, mesh, solver)
    return np.asarray(a1), np.asarray(pp)


@eqx.filter_jit
def _quasi_static_core(mirror, v_dc, omega, vacs, y0, n_periods, steps_per_period,
                       n_sample):
    period = 2.0 * jnp.pi / omega

    def step(y, vac):
        t_end = n_periods * period
        ts = t_end - period + period * jnp.arange(n_sample) / n_sample
        ys = flow(_vf_forced, y, 0.0, t_end, (mirror, v_dc, vac, omega),
                  num_steps=n_periods * steps_per_period,
                  saveat=diffrax.SaveAt(ts=jnp.concatenate([ts, t_end[None]])))
        th = ys[:-1, 0]
        amp = 2.0 * jnp.abs(jnp.mean(th * jnp.exp(-1j * omega * ts)))
        # t_end is a whole number of periods: the phase of the forcing restarts at 0.
        return ys[-1], amp

    _, amps = jax.lax.scan(step, y0, vacs)
    return amps


def quasi_static_sweep(params: MirrorParams, v_dc, omega, v_acs, quality_factor=50.0, *,
                       n_periods: int = 150, steps_per_period: int = 64,
                       n_sample: int = 64, y0=None):
    """Slow sweep of V_ac through ``v_acs`` [V] at the fixed frequency ``omega`` [1/T],
    as an experiment would: at each V_ac integrate (7.8) ``n_periods`` forcing periods
    starting from the final state of the previous V_ac (`jax.lax.scan` of diffrax solves).
    Returns the first-harmonic theta amplitude at the end of each step; a jump between
    consecutive steps is a saddle-node of the response (Fig 8.4)."""
    require_x64("mirror.quasi_static_sweep")
    _check_q(quality_factor)
    _check_integration(omega=omega, n_periods=n_periods, steps_per_period=steps_per_period,
                       n_sample=n_sample)
    v_acs = np.asarray(v_acs, dtype=float)
    if v_acs.ndim != 1 or v_acs.size < 1 or not np.all((v_acs >= 0) & (v_acs < np.inf)):
        raise ValueError(f"v_acs = {v_acs!r} is invalid: a non-empty 1-D array of finite "
                         "amplitudes >= 0 V")
    x_s = _check_voltages(params, v_dc, float(np.max(v_acs)))
    mirror = LumpedMirror(_arrays(params), quality_factor)
    y0 = jnp.concatenate([x_s, jnp.zeros(2)]) if y0 is None else jnp.asarray(y0)
    return np.asarray(_quasi_static_core(mirror, jnp.asarray(float(v_dc)),
                                         jnp.asarray(float(omega)), jnp.asarray(v_acs), y0,
                                         n_periods, steps_per_period, n_sample))
