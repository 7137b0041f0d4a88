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


import itertools
from fractions import Fraction

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...numerics import require_x64
from .._lumped import LumpedMirror
from .checks import _CASES, Case, _check_q, _check_voltages, _lumped, _prepared
from .taylor import _alpha_dict, _gammas, _tensor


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



def _linear(mirror: LumpedMirror, v_dc, x_s) -> _Linear:
    g = _gammas(mirror.params)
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
    model: LumpedMirror  # the lumped model they were derived from (units: time_scale)

    # ------------------------------------------------------------ SI and printing
    @property
    def time_scale(self):
        """T [s]: the model time unit (omega, sigma are in 1/T, times in T)."""
        return self.model.time_scale

    @property
    def omega_rad_s(self):
        """Linear natural frequencies omega_n / T [rad/s] at V_dc."""
        return self.omega / self.model.time_scale

    @property
    def omega_hz(self):
        """Linear natural frequencies omega_n / (2 pi T) [Hz] at V_dc."""
        return self.omega / (2.0 * jnp.pi * self.model.time_scale)

    def excitation_frequency_hz(self, sigma):
        """Excitation frequency Omega = omega_r + sigma in Hz, for a detuning ``sigma``
        [1/T] (omega_r the directly excited mode of the case)."""
        return (self.omega[self.resonant] + sigma) / (2.0 * jnp.pi * self.model.time_scale)

    def amplitudes_rad(self, x):
        """Tilt amplitudes theta_cr a_j [rad] of the modes at modulation state x."""
        return self.model.params.theta_cr * self.amplitudes(x)

    @property
    def static_tilt_rad(self):
        """Static tilt theta_cr theta_s [rad] about which the expansion is made."""
        return self.model.params.theta_cr * self.x_s[0]

    @property
    def static_deflection_m(self):
        """Static deflection d u_s [m] about which the expansion is made."""
        return self.model.params.gap * self.x_s[1]

    def __repr__(self):
        try:
            w = np.asarray(self.omega)
            hz = np.asarray(self.omega_hz)
            nu = float(self.effective_nonlinearity())
            modes = ", ".join(f"mode {n + 1}: {w[n]:.5g}/T = {hz[n]:.5g} Hz"
                              for n in self.active)
            return (f"ModulationEquations(case={self.case!r}, V_dc={float(self.v_dc):.6g} V, "
                    f"{modes}, nu_e={nu:.4g} /T, theta_s={float(self.x_s[0]):.4g} "
                    f"({float(self.static_tilt_rad):.4g} rad), u_s={float(self.x_s[1]):.4g}, "
                    f"m_eff={np.asarray(self.m_eff).tolist()}, "
                    f"c_eff={np.asarray(self.c_eff).tolist()})")
        except TypeError:  # traced (a tracer has no value to show)
            return f"ModulationEquations(case={self.case!r}, traced)"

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
    coeffs = [{} for _ in range(na)]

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
        second_exponents=sec_e, model=mirror)


@eqx.filter_jit
def _build_core(mirror, v_dc, x_s, case):
    return _build(mirror, v_dc, x_s, case)


def _modulation(model, v_dc, case, v_ac, where, damped):
    if case not in _CASES:
        raise ValueError(f"case = {case!r}: valid values are {tuple(_CASES)}")
    model = _prepared(_lumped(model, where, small_angle=True))
    if damped:
        _check_q(model, where)
    x_s = _check_voltages(model, v_dc, v_ac)
    return _build_core(model, jnp.asarray(v_dc, dtype=float), x_s, case)


def modulation_equations(model: LumpedMirror, v_dc, *, case: Case = "primary",
                         v_ac=0.0) -> ModulationEquations:
    """Second-order multiple-scales modulation equations of the lumped mirror (7.8) at
    ``v_dc`` [V] (``model``: a `LumpedMirror` with small-angle electrostatics and finite
    quality factors, e.g. ``LumpedMirror(params, quality_factor=50.0)``).

    ``case``: ``"primary"`` (Chapter 8, (8.24)), ``"internal-first"`` ((9.13)) or
    ``"internal-second"`` ((9.15)); see `ResonanceCase`. ``v_ac`` [V] only enters the
    check that V_dc + V_ac stays below pull-in. Differentiable in the parameters and V_dc
    (everything is autodiff and linear algebra). A `GalerkinMirror` is a `TypeError`:
    the expansion is derived for the 2-DOF model.
    """
    require_x64("mirror.modulation_equations")
    return _modulation(model, v_dc, case, v_ac, "mirror.modulation_equations", True)


def effective_nonlinearity(model: LumpedMirror, v_dc, *, case: Case = "primary"):
    """nu_e [1/T] of mode 1 of the lumped ``model`` at ``v_dc`` [V] (Fig 8.2; with
    ``case="internal-first"`` the two-mode value whose single-mode counterpart is
    singular at omega_2 = 2 omega_1, Fig 9.2). Independent of the damping: an undamped
    model (the default ``quality_factor=inf``) is accepted."""
    require_x64("mirror.effective_nonlinearity")
    eqs = _modulation(model, v_dc, case, 0.0, "mirror.effective_nonlinearity", False)
    return eqs.effective_nonlinearity()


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


def _rate_at(x, args):
    """The modulation rate at fixed (sigma, V_ac): its zeros are the equilibria. Module
    level, with everything else in ``args``, so that every Newton solve of the same case
    reuses one compiled solver (a closure would be a new function, compiled per call)."""
    eqs, sigma, v_ac = args
    return eqs.rate(x, sigma, v_ac)


@eqx.filter_jit
def _equilibrium_core(eqs, x0, sigma, v_ac):
    from ...numerics import RESULTS, newton_solve

    args = (eqs, sigma, v_ac)
    x, res = newton_solve(_rate_at, x0, args)
    ok = (res == RESULTS.successful) & jnp.all(jnp.isfinite(x))
    return x, ok, jax.jacfwd(_rate_at)(x, args)


def modulation_equilibrium(eqs: ModulationEquations, x0, sigma, v_ac):
    """Equilibrium of the modulation equations ``eqs`` at detuning ``sigma`` [1/T] and
    V_ac = ``v_ac`` [V] by Newton from the state ``x0`` (as `ModulationEquations`); returns
    (x, converged, stable) with stability from the eigenvalues of the Jacobian. One
    compiled solve per case, reused by every call."""
    sig, vac = jnp.asarray(float(sigma)), jnp.asarray(float(v_ac))
    x, ok, jac = _equilibrium_core(eqs, jnp.asarray(x0, dtype=float), sig, vac)
    ok = bool(ok)
    lam = np.linalg.eigvals(np.asarray(jac))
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


