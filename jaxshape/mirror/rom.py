"""Galerkin reduced-order model of the micromirror (dissertation (5.26)-(5.30), (6.11)-(6.15),
(7.1)-(7.7)).

The model is built from the nondimensional Lagrangian (5.17) with the expansions (5.18),
theta = sum p_i psi_i, u = sum q_i phi_i (bases: `jaxshape.mirror.modes`):

    L = xdot^T M_L xdot - Pi(x; gamma_6),       x = (p_1..p_n, q_1..q_m),
    M_L = blockdiag(I + gamma_3 psi psi^T, gamma_1 G + gamma_4 phi phi^T),
    Pi  = sum Lambda_ii p_i^2 + gamma_2 sum Upsilon_ii q_i^2 - gamma_5 u_m
          - gamma_6 c(theta_m, u_m),
    theta_m = sum p_i psi_i(1/2),   u_m = sum q_i phi_i(1/2),

with psi, phi the mid-span values, G the plain Gram matrix of the bending modes (seed
erratum on (5.24): the bending mass block is gamma_1 G + gamma_4 phi phi^T, not
gamma_1 I + ...) and c the smooth capacitance function of
`jaxshape.mirror.electrostatics`, so gamma_6 c/theta_m of (5.26) has no removable
singularity. The equations of motion, (5.29)-(5.30) times 2, are

    M xddot + C xdot + grad Pi(x; gamma_6) = 0,      M = 2 M_L,

and grad Pi, its Hessian and the fold system are all taken by automatic differentiation,
so the printed typos of (5.27) (psi_j(1/2) for psi_i(1/2) in the numerator; the log's
prefactor is 1/sum p_j psi_j(1/2), not 1/(2 sum ...)) and of (6.11) (subscript m for n)
cannot enter. grad Pi = 0 is (6.11)-(6.12) (verified against the corrected printed forms
in tests/test_mirror_rom.py); its Jacobian is the Hessian of Pi, symmetric, which replaces
K - F of (7.2) (F of (7.2) is not symmetric as printed; also (7.5): p_ms reads q_ms).

Static condensation. Given (theta_m, u_m), grad Pi = 0 is linear in (p, q):
p = gamma_6 c_theta psi / (2 Lambda), q = (gamma_5 + gamma_6 c_u) phi / (2 gamma_2 Upsilon).
So the ROM statics are exactly the two-DOF statics (6.8) with the effective compliances
S_t = sum psi_i^2 / (2 Lambda_ii) (exact: 1/8) and S_b = sum phi_i^2 / (2 gamma_2 Upsilon_ii)
(exact: 1/(384 gamma_2)), i.e. kappa_eff = S_t/S_b, nu = gamma_6 S_t, g_n = gamma_5 S_b.
The torsion tail sum_{odd i > 2n-1} 1/(i pi)^2 ~ 1/(4 pi^2 n) is why the pull-in converges
only like 1/n (the sine basis cannot represent the kink of theta at xi = 1/2). We use the
condensed problem only for initial guesses; every reported point solves the full (n + m)
system (Newton on grad Pi, or `fold_point` on the extended fold system).
"""

import functools
import math
from collections.abc import Callable
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from ..numerics import RESULTS, fold_point, newton_solve, require_x64
from ..numerics.secular import rank2_eigvalsh
from ..numerics._x64 import concrete_values
from . import electrostatics as es
from ._model import AbstractMirrorModel
from .modes import BendingBasis, TorsionBasis, bending_basis, torsion_basis
from .params import MirrorParams
# The two-DOF static problem is shared with the exact statics: the condensed ROM is the
# same equations with effective stiffnesses.
from ._static_problem import (
    PullIn, _branch_point, _check_bool, _check_scalar_params, _check_throw,
    _check_voltages, _finish, _fold, _guard, _mask, _Static,
)

Electrostatics = Literal["small-angle", "exact"]


from ._static_problem import _arrays  # noqa: E402


def _check_electrostatics(electrostatics):
    _Static.check_electrostatics(electrostatics)


class GalerkinMirror(AbstractMirrorModel):
    """The Galerkin reduced-order model of ``params`` with n torsion and m bending modes.

    Build it with `galerkin_model`. Fields: `params`; `torsion`, `bending` (the bases);
    `mass` (M = 2 M_L, see module docstring); `mass_cholesky` (lower Cholesky factor of
    M); `damping` (C, zero unless a quality factor was given); `quality_factor` (one per
    mode, ascending zero-voltage frequency; inf: undamped); `electrostatics`
    (``"small-angle"`` or ``"exact"``); `symmetric_only` (the basis choice).

    Coordinates x = (p_1..p_n, q_1..q_m); time is nondimensional, t = tau/T with
    T = `params.time_scale`.
    """

    params: MirrorParams
    torsion: TorsionBasis
    bending: BendingBasis
    mass: Float[Array, "N N"]
    mass_cholesky: Float[Array, "N N"]
    damping: Float[Array, "N N"]
    quality_factor: Float[Array, " N"]
    electrostatics: str = eqx.field(static=True, default="small-angle")
    symmetric_only: bool = eqx.field(static=True, default=True)

    @property
    def exact(self) -> bool:
        return self.electrostatics == "exact"

    @property
    def n_torsion(self) -> int:
        return self.torsion.index.shape[0]

    @property
    def n_bending(self) -> int:
        return self.bending.k.shape[0]

    @property
    def size(self) -> int:
        return self.n_torsion + self.n_bending

    # ----------------------------------------------------------------- statics
    def split(self, x):
        return x[: self.n_torsion], x[self.n_torsion:]

    def mirror_state(self, x):
        """(theta_m, u_m) = (sum p_i psi_i(1/2), sum q_i phi_i(1/2)) (6.15)."""
        p, q = self.split(x)
        return jnp.dot(self.torsion.mid, p), jnp.dot(self.bending.mid, q)

    def gamma_6(self, voltage):
        """gamma_6 (5.17) at the voltage [V]."""
        return self.params.gamma_6 * jnp.asarray(voltage) ** 2

    def potential(self, x, gamma_6):
        """Pi(x; gamma_6): the potential part of (5.26) (minus the Lagrangian's)."""
        pr = self.params
        p, q = self.split(x)
        th, u = self.mirror_state(x)
        tc = pr.theta_cr if self.exact else None
        c = es.capacitance_function(th, u, pr.alpha, pr.beta, tc)
        return (jnp.sum(self.torsion.Lambda * p**2)
                + pr.gamma_2 * jnp.sum(self.bending.Upsilon * q**2)
                - pr.gamma_5 * u - gamma_6 * c)

    def residual(self, x, gamma_6):
        """grad Pi = 2 x [(6.11)-(6.12) residual] = 2 P of (6.13) (scaled per row).

        Pi is quadratic in (p, q) except through the two mirror coordinates, which are
        linear in x, so grad Pi = (2 Lambda p - gamma_6 c_theta psi,
        2 gamma_2 Upsilon q - (gamma_5 + gamma_6 c_u) phi) exactly, with (c_theta, c_u)
        from `electrostatics.capacitance_gradient` (closed form for the small-angle c,
        autodiff of c for the tan form). Equal to ``jax.grad(potential)`` to rounding
        (tested); written out because the Newton, fold and eigen solves differentiate it
        once or twice more, and autodiff through the quadrature of c costs several times
        as much to run and to compile.
        """
        pr = self.params
        p, q = self.split(x)
        th, u = self.mirror_state(x)
        tc = pr.theta_cr if self.exact else None
        c_th, c_u = es.capacitance_gradient(th, u, pr.alpha, pr.beta, tc)
        return jnp.concatenate([
            2.0 * self.torsion.Lambda * p - gamma_6 * c_th * self.torsion.mid,
            2.0 * pr.gamma_2 * self.bending.Upsilon * q
            - (pr.gamma_5 + gamma_6 * c_u) * self.bending.mid])

    def stiffness(self, x, gamma_6):
        """Hessian of Pi at x, the autodiff Jacobian of `residual`: the linearised
        stiffness K - F of (7.2), symmetric."""
        K = jax.jacfwd(self.residual)(x, gamma_6)
        return 0.5 * (K + K.T)

    # ---------------------------------------------------------------- dynamics
    def acceleration(self, x, v, gamma_6):
        force = -self.residual(x, gamma_6) - self.damping @ v
        return jsl.cho_solve((self.mass_cholesky, True), force)

    def vector_field(self, t, y, args: Callable[[Array], Array]):
        """diffrax vector field of (5.29)-(5.30): y = (x, xdot), ``args`` = V(t) [V].

        t is nondimensional (t = tau/T); ``args`` is a function of it returning volts.
        """
        x, v = y[: self.size], y[self.size:]
        a = self.acceleration(x, v, self.gamma_6(args(t)))
        return jnp.concatenate([v, a])

    # ------------------------------------------------ AbstractMirrorModel methods
    def with_params(self, params: MirrorParams) -> "GalerkinMirror":
        """The same basis, electrostatics and quality factors for other ``params`` (the
        torsion basis depends only on its indices; mass, bending basis and damping are
        rebuilt)."""
        q = self.quality_factor
        undamped = concrete_values(q)
        q = None if undamped is not None and np.all(np.isinf(undamped)) else q
        return _model_jit(_arrays(params), self.torsion, self.n_bending,
                          self.symmetric_only, self.exact, q)

    def rest_state(self):
        """Coefficients of the equilibrium at V = 0 (theta = 0, gravity sag)."""
        return self.expand(jnp.zeros(()), self.condensed_problem().gravity_load, jnp.zeros(()))

    def equilibrium(self, voltage, guess=None):
        """ROM equilibrium grad Pi = 0 at ``voltage`` [V]: with ``guess``, Newton from it
        (implicit gradients with respect to the voltage and the parameters), else the
        stable-branch solve of `rom_static_equilibrium` (NaN beyond pull-in)."""
        if guess is None:
            return _equilibrium(_prepare(self), voltage).x
        x, _ = newton_solve(lambda x, a: a[0].residual(x, a[1]),
                            jax.lax.stop_gradient(guess), (self, self.gamma_6(voltage)))
        return x

    def energy(self, y, voltage):
        """Energy at constant ``voltage`` [V]: 1/2 xdot^T M xdot + Pi(x) (M = 2 M_L,
        conserved when undamped; nondimensional units of (5.26))."""
        n = self.size
        x, v = y[:n], y[n:]
        return 0.5 * v @ (self.mass @ v) + self.potential(x, self.gamma_6(voltage))

    def natural_frequencies(self, voltage):
        """Nondimensional natural frequencies (1/T, ascending) at the stable equilibrium
        for ``voltage`` [V] (dense eigenproblem; NaN beyond pull-in)."""
        return _modes(_prepare(self), voltage, self.inverse_cholesky()).frequencies

    # ---------------------------------------------------------------- eigen
    def inverse_cholesky(self):
        """L^-1 for M = L L^T (voltage-independent: compute once per sweep)."""
        return jsl.solve_triangular(self.mass_cholesky, jnp.eye(self.size), lower=True)

    def modes_at(self, x, gamma_6, inverse_cholesky=None):
        """Generalised symmetric eigenproblem (K - omega^2 M) A = 0 (7.4) at x.

        Solved as eigh(L^-1 K L^-T) with M = L L^T (Cholesky whitening); pass
        ``inverse_cholesky`` (`GalerkinMirror.inverse_cholesky`) when sweeping, so that
        whitening is two small matmuls per point instead of triangular solves. Returns
        (omega ascending, A with columns M-orthonormal). omega^2 < 0 (unstable point)
        gives omega = NaN.
        """
        K = self.stiffness(x, gamma_6)
        Li = self.inverse_cholesky() if inverse_cholesky is None else inverse_cholesky
        W = Li @ K @ Li.T
        lam, Y = jnp.linalg.eigh(0.5 * (W + W.T))
        return jnp.sqrt(lam), Li.T @ Y

    def modal_structure(self):
        """(d, c): the linearised stiffness in whitened modal coordinates is
        diag(d) - c S c^T with S = gamma_6 Hess c(theta_m, u_m) (2x2).

        The Hessian of Pi is K_0 - gamma_6 B^T Hess c B, K_0 = diag(2 Lambda,
        2 gamma_2 Upsilon) and B the 2 x N map x -> (theta_m, u_m): so with M = L L^T and
        L^-1 K_0 L^-T = Q diag(d) Q^T (voltage-independent),
        L^-1 K L^-T = Q (diag(d) - c S c^T) Q^T, c = Q^T L^-1 B^T. M and K_0 are
        block-diagonal (torsion, bending), so Q is too: it is computed per block, and c
        is block-structured exactly (the first n modes see theta_m only, the last m
        see u_m only; `rank2_eigvalsh(..., blocks=n)`). The eigenvalues at every voltage
        are those of a diagonal matrix minus a rank-two update
        (`jaxshape.numerics.secular`).
        """
        n = self.n_torsion
        pr = self.params
        blocks = []
        for sl, k0, mid in ((slice(None, n), 2.0 * self.torsion.Lambda, self.torsion.mid),
                            (slice(n, None), 2.0 * pr.gamma_2 * self.bending.Upsilon,
                             self.bending.mid)):
            chol = self.mass_cholesky[sl, sl]
            li = jsl.solve_triangular(chol, jnp.eye(chol.shape[0]), lower=True)
            a0 = (li * k0[None, :]) @ li.T
            d, Q = jnp.linalg.eigh(0.5 * (a0 + a0.T))
            blocks.append((d, Q.T @ (li @ mid)))
        (d_t, c_t), (d_b, c_b) = blocks
        c = jnp.zeros((self.size, 2)).at[:n, 0].set(c_t).at[n:, 1].set(c_b)
        return jnp.concatenate([d_t, d_b]), c

    def _capacitance(self) -> _Static:
        # the electrostatic part of the static problem (its hess_c), this model's form
        return _Static.of(self.params, self.electrostatics)

    def electrostatic_hessian(self, x, gamma_6):
        """S = gamma_6 Hess c(theta_m, u_m) (2x2) at coefficients x."""
        th, u = self.mirror_state(x)
        c_tt, c_tu, c_uu = self._capacitance().hess_c(th, u)
        return gamma_6 * jnp.stack([jnp.stack([c_tt, c_tu]), jnp.stack([c_tu, c_uu])])

    # ---------------------------------------------------------- condensation
    @property
    def compliances(self):
        """(S_t, S_b) of the static condensation (module docstring)."""
        s_t = 0.5 * jnp.sum(self.torsion.mid**2 / self.torsion.Lambda)
        s_b = 0.5 * jnp.sum(self.bending.mid**2 / self.bending.Upsilon) / self.params.gamma_2
        return s_t, s_b

    def condensed_problem(self) -> _Static:
        s_t, s_b = self.compliances
        pr = self.params
        tc = jnp.asarray(pr.theta_cr) if self.exact else None
        return _Static(jnp.asarray(pr.alpha), jnp.asarray(pr.beta), s_t / s_b,
                       pr.gamma_5 * s_b, tc)

    def expand(self, theta_m, u_m, gamma_6):
        """Full (p, q) of the equilibrium whose mirror state is (theta_m, u_m)."""
        pr = self.params
        tc = pr.theta_cr if self.exact else None
        c_th, c_u = es.capacitance_gradient(theta_m, u_m, pr.alpha, pr.beta, tc)
        p = gamma_6 * c_th * self.torsion.mid / (2.0 * self.torsion.Lambda)
        q = ((pr.gamma_5 + gamma_6 * c_u) * self.bending.mid
             / (2.0 * pr.gamma_2 * self.bending.Upsilon))
        return jnp.concatenate([p, q])

    def equilibrium_curve(self, r):
        """Equilibria of the full ROM along its whole equilibrium curve (both branches),
        parametrised by r = beta theta_m / (1 - u_m) in (0, 1) (an array).

        Returns ``(gamma_6, x, stable)``: the nondimensional voltage parameter
        gamma_6 = gamma_6(V) of each point (V = sqrt(gamma_6 / params.gamma_6) volts), the
        full modal state x = (p, q) (`mirror_state` gives theta_m, u_m), and whether the
        point lies on the stable branch (r below the fold's). Each point is the condensed
        two-DOF equilibrium at r expanded to the full model: exact algebra, so ``x`` solves
        `residual` to rounding at every r, also past the fold."""
        problem = self.condensed_problem()
        s_t = self.compliances[0]
        r_p = _condensed_fold(problem)[0]
        th, u, nu = jax.vmap(lambda rr: _branch_point(rr, problem))(r)
        g6 = nu / s_t
        x = jax.vmap(self.expand)(th, u, g6)
        return g6, x, r < r_p

    def condensed_null_vector(self, theta_m, u_m, gamma_6):
        """Null vector of the ROM Jacobian at a fold, from the condensed problem.

        J = K_0 - gamma_6 B^T H B (H = Hess c at (theta_m, u_m)); phi = K_0^-1 B^T w has
        B phi = D w, D = diag(S_t, S_b), so J phi = B^T (I - gamma_6 H D) w: phi is a null
        vector exactly when w is one of the 2x2 I - gamma_6 H D, the condensed fold
        condition. Returned unnormalised (exact only at the fold; elsewhere a guess)."""
        s_t, s_b = self.compliances
        h_tt, h_tu, h_uu = self._capacitance().hess_c(theta_m, u_m)
        a, b = 1.0 - gamma_6 * h_tt * s_t, -gamma_6 * h_tu * s_b
        c, d = -gamma_6 * h_tu * s_t, 1.0 - gamma_6 * h_uu * s_b
        # perpendicular to the larger row (the other is then a multiple of it)
        first = a * a + b * b >= c * c + d * d
        w_t, w_u = jnp.where(first, -b, d), jnp.where(first, a, -c)
        pr = self.params
        return jnp.concatenate([w_t * self.torsion.mid / (2.0 * self.torsion.Lambda),
                                w_u * self.bending.mid
                                / (2.0 * pr.gamma_2 * self.bending.Upsilon)])

    # ------------------------------------------------------------- shapes
    def shapes(self, x, xi):
        """(theta(xi), u(xi)) = (sum x_p psi(xi), sum x_q phi(xi)) for coefficient
        vector(s) x (shape (N,) or (N, k)) at points xi."""
        p, q = self.split(x)
        return self.torsion(xi) @ p, self.bending(xi) @ q


@functools.lru_cache(maxsize=64)
def _torsion(n_torsion, symmetric_only: bool = True) -> TorsionBasis:
    # The torsion basis depends only on the (hashable) index choice: build its arrays
    # once instead of three host-to-device copies per solver call.
    # concrete arrays even when first called under jax.jit (a cached tracer would leak)
    with jax.ensure_compile_time_eval():
        return torsion_basis(n_torsion, symmetric_only=symmetric_only)


def _check_modes(n_torsion, n_bending):
    from .modes import torsion_indices

    torsion_indices(n_torsion)  # raises for counts <= 0 and even-only index sets
    v = n_bending
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
        raise ValueError(f"n_bending = {v!r} is invalid: must be a positive integer (>= 1)")
    if isinstance(n_torsion, list):
        raise ValueError("n_torsion: pass explicit indices as a tuple (hashable), "
                         f"got the list {n_torsion!r}")


def _model(params, tor: TorsionBasis, n_bending, symmetric_only, exact: bool,
           quality_factor):
    # The torsion basis enters as (traced) arrays, built outside jit by `torsion_basis`:
    # index sets of equal length share one compilation (e.g. n odd modes padded with
    # decoupled even ones, as the convergence studies do).
    ben = bending_basis(params.mass_ratio, n_bending, symmetric_only=symmetric_only)
    n, m = tor.index.shape[0], n_bending
    psi, phi = tor.mid, ben.mid
    top = jnp.eye(n) + params.gamma_3 * jnp.outer(psi, psi)
    bot = params.gamma_1 * ben.gram + params.gamma_4 * jnp.outer(phi, phi)
    mass = 2.0 * jsl.block_diag(top, bot)
    mass = 0.5 * (mass + mass.T)
    chol = jnp.linalg.cholesky(mass)
    q = (jnp.full((n + m,), jnp.inf) if quality_factor is None
         else jnp.broadcast_to(jnp.asarray(quality_factor, float), (n + m,)))
    model = GalerkinMirror(params, tor, ben, mass, chol, jnp.zeros((n + m, n + m)), q,
                           "exact" if exact else "small-angle", symmetric_only)
    if quality_factor is None:
        return model
    # Modal damping: C = M Phi diag(2 zeta_i omega_i) Phi^T M with the zero-voltage,
    # M-orthonormal modes Phi, so that mode i of the unloaded mirror has ratio
    # zeta_i = 1 / (2 Q_i).
    zeta = 0.5 / q
    omega, Phi = model.modes_at(jnp.zeros(n + m), 0.0)
    MP = mass @ Phi
    C = MP @ jnp.diag(2.0 * zeta * omega) @ MP.T
    return eqx.tree_at(lambda mm: mm.damping, model, 0.5 * (C + C.T))


def galerkin_model(
    params: MirrorParams, n_torsion: int = 9, n_bending: int = 3, *,
    symmetric_only: bool = True, electrostatics: Electrostatics = "small-angle",
    quality_factor=None,
) -> GalerkinMirror:
    """Build the reduced-order model (5.29)-(5.30).

    - ``n_torsion``: number of torsion basis functions; with ``symmetric_only=True`` the
      odd ones i = 1, 3, ..., 2n - 1 (the dissertation's n = 9 is nine odd modes).
    - ``n_bending``: number of bending modes (symmetric ones when ``symmetric_only``).
    - ``symmetric_only=False`` adds the even torsion / antisymmetric bending functions.
      They have psi(1/2) = phi(1/2) = 0, so by symmetry they decouple exactly from the
      mirror (no inertia coupling, no electrostatic load): they only add V-independent
      beam frequencies (i pi for even torsion). Statics never need them.
    - ``electrostatics``: ``"small-angle"`` (5.11) or ``"exact"`` (5.9).
    - ``quality_factor``: None (undamped) or the zero-voltage quality factor(s) Q of the
      modes (a scalar for every mode, or one per mode, ascending frequency): modal
      damping with ratio 1 / (2 Q_i); ``inf`` is undamped.
    """
    require_x64("mirror.galerkin_model")
    _check_modes(n_torsion, n_bending)
    _check_electrostatics(electrostatics)
    _check_bool("symmetric_only", symmetric_only)
    if quality_factor is not None:
        z = concrete_values(quality_factor)
        if z is not None and (np.any(np.isnan(z)) or np.any(z <= 0)):
            raise ValueError(f"galerkin_model: quality_factor = {z!r} is invalid: each Q "
                             "must be > 0 (inf: undamped)")
        quality_factor = jnp.asarray(quality_factor, float)
    return _model_jit(_arrays(params), _torsion(n_torsion, symmetric_only),
                      n_bending, symmetric_only, electrostatics == "exact", quality_factor)


@eqx.filter_jit
def _model_jit(params, tor, n_bending, symmetric_only, exact, quality_factor):
    # traced parameters are checked here (raise through equinox.error_if): a model
    # has no result code to carry a failure
    params, _ = _guard(params, True)
    if quality_factor is not None:
        quality_factor = eqx.error_if(
            quality_factor, ~jnp.all(quality_factor > 0),
            "galerkin_model: quality_factor is invalid: each Q must be > 0 (inf: undamped)")
    return _model(params, tor, n_bending, symmetric_only, exact, quality_factor)


# ------------------------------------------------------------------------- pull-in
@functools.partial(jax.jit, static_argnums=(2, 3, 4))  # jax.jit: ~35 us less dispatch than
def _rom_pull_in_core(params, torsion, n_bending, exact, throw):  # filter_jit (all arrays)
    params, bad = _guard(params, throw)
    out, x = _rom_pull_in_raw(params, torsion, n_bending, exact)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result), _mask(x, bad)


def _rom_pull_in_raw(params, torsion, n_bending, exact):
    model = _model(params, torsion, n_bending, True, exact, None)
    problem = model.condensed_problem()
    s_t, _ = model.compliances
    _, th0, u0, nu0 = _condensed_fold(problem)  # condensed fold: the initial guess
    g0 = jax.lax.stop_gradient(nu0 / s_t)
    x0 = jax.lax.stop_gradient(model.expand(th0, u0, g0))
    phi0 = jax.lax.stop_gradient(model.condensed_null_vector(th0, u0, g0))
    # The condensed fold is the ROM's fold to rounding (|grad Pi| ~ 1e-15, |K ell| ~ 1e-12
    # against ||K|| ~ 1e4): the residual-first Newton confirms it without a step unless
    # it is off. atol 1e-10 on rows of size up to ||K|| (the J phi rows) is 1e-14 relative.
    fold = fold_point(lambda x, g, mdl: mdl.residual(x, g), x0, g0, model,
                      atol=1e-10, residual_first=True, null_vector0=phi0)
    theta, u = model.mirror_state(fold.x)
    g6 = fold.parameter
    ok = (g6 > 0) & (theta > 0) & (params.beta * theta < 1.0 - u)
    result = RESULTS.where((fold.result == RESULTS.successful) & ~ok, RESULTS.not_a_fold,
                           fold.result)
    voltage = jnp.sqrt(jnp.abs(g6) / params.gamma_6)
    return PullIn(voltage=voltage, theta=theta, u=u, angle=theta * params.theta_cr,
                  deflection=u * params.gap, result=result), fold.x


def rom_pull_in(
    params: MirrorParams, n_torsion: int = 9, n_bending: int = 3, *,
    electrostatics: Electrostatics = "small-angle", throw: bool = True,
) -> PullIn:
    """Pull-in of the reduced-order model: (6.11)-(6.12) and (6.14) as ONE extended system.

    ``jaxshape.numerics.fold_point`` on grad Pi(x; gamma_6) = 0 in the n + m coordinates
    (odd torsion modes, symmetric bending modes), with gamma_6 as the fold parameter;
    theta_p, u_p from (6.15), V_p = sqrt(gamma_6 / (gamma_6 / V^2)). Differentiable
    (implicit function theorem through the fold system and the bending eigenvalues).
    """
    require_x64("mirror.rom_pull_in")
    _check_scalar_params(params, "rom_pull_in")
    _check_modes(n_torsion, n_bending)
    _check_electrostatics(electrostatics)
    _check_throw(throw)
    out, _ = _rom_pull_in_core(_arrays(params), _torsion(n_torsion), n_bending,
                               electrostatics == "exact", bool(throw))
    return _finish(out, out.result, "mirror.rom_pull_in", throw)


# -------------------------------------------------------------------- equilibria
class RomEquilibrium(eqx.Module):
    """Static equilibrium of the ROM at ``voltage``.

    - `x`: (p, q) coefficients; `theta`, `u`: mirror angle/deflection (nondim., (6.15));
    - `voltage`, `pull_in_voltage` [V]; `result` (`RESULTS.beyond_pull_in` above V_p).
    """

    voltage: Float[Array, "..."]
    x: Float[Array, "... N"]
    theta: Float[Array, "..."]
    u: Float[Array, "..."]
    pull_in_voltage: Float[Array, "..."]
    result: RESULTS


class _Prepared(eqx.Module):
    model: GalerkinMirror
    problem: _Static
    nu_p: Array
    r_p: Array
    s_t: Array
    r_table: Array   # stable-branch r grid on [0, r_p], clustered at the fold
    nu_table: Array  # nu(r) on it (increasing)
    s_table: Array   # sqrt(nu_p - nu) on it (decreasing): r is smooth in s at the fold


_BRANCH_ITERS = 16  # Newton steps of the scalar branch equation (converged well before)


def _bp(r, problem):
    return _branch_point(r, problem, _BRANCH_ITERS)


def _condensed_fold(problem: _Static, levels: int = 6):
    """Fold of the condensed branch (r_p, theta_p, u_p, nu_p), gradients stopped.

    It is the exact statics' extended fold system of the condensed problem
    (`_static_problem._fold`: maximum of the explicit nu(r), Newton on R = 0,
    det dR/dx = 0); because the condensation is exact it is also the ROM's fold to
    rounding, so it serves as the initial guess of `rom_pull_in` and as the bound V_p of
    the valid voltage range. ``levels`` is unused (kept for callers).
    """
    del levels
    fold = _fold(problem)
    th, u, nu = fold.x[0], fold.x[1], fold.parameter
    r_p = problem.beta * th / (1.0 - u)
    return jax.lax.stop_gradient((r_p, th, u, nu))


_LOCATE_NEWTON = 3  # Newton steps in r on nu(r) = target after the grid bracket


def _locate(problem: _Static, target, lo, hi, stable=True, levels: int = 2):
    """Branch coordinate r in [lo, hi] with nu(r) = target, on the monotone segment:
    nested 17-point grids, then Newton in r (nu(r) is explicit for the small-angle c),
    kept inside the bracket; converged to rounding, so the full-ROM Newton that follows
    only has to confirm it."""
    nu_of = jax.vmap(lambda r: _bp(r, problem)[2])
    for _ in range(levels):
        rs = jnp.linspace(lo, hi, 17)
        below = nu_of(rs) < target if stable else nu_of(rs) > target
        i = jnp.clip(jnp.sum(below) - 1, 0, 15)
        lo, hi = rs[i], rs[i + 1]

    def newton(_, r):
        nu, dnu = jax.jvp(lambda rr: _bp(rr, problem)[2], (r,), (jnp.ones_like(r),))
        return jnp.clip(r - (nu - target) / jnp.where(dnu != 0, dnu, 1.0), lo, hi)

    return jax.lax.fori_loop(0, _LOCATE_NEWTON, newton, 0.5 * (lo + hi))


_TABLE = 48  # points of the stable-branch table shared by all voltages of a sweep


def _prepare(model: GalerkinMirror) -> _Prepared:
    problem = model.condensed_problem()
    s_t, _ = model.compliances
    r_p, _, _, nu_p = _condensed_fold(problem)
    # r = r_p (1 - (1 - j/M)^2): uniform in sqrt(r_p - r), i.e. roughly in nu near the
    # fold, where nu(r) ~ nu_p - a (r - r_p)^2
    j = jnp.linspace(0.0, 1.0, _TABLE)
    r_tab = r_p * (1.0 - (1.0 - j) ** 2)
    nu_tab = jax.lax.stop_gradient(
        jax.vmap(lambda r: _bp(r, problem)[2])(r_tab).at[0].set(0.0))
    s_tab = jnp.sqrt(jnp.maximum(nu_p - nu_tab, 0.0))
    return _Prepared(model, problem, nu_p, r_p, s_t, r_tab, nu_tab, s_tab)


_LOCATE_STABLE_NEWTON = 2  # after the table start: error ~1e-5 -> 1e-9 -> rounding


def _locate_stable(prep: _Prepared, target):
    """`_locate` on the stable branch from the shared table: the bracket from one
    comparison with the tabulated nu, then a start interpolated linearly in
    s = sqrt(nu_p - nu), in which r(nu) is smooth (nu_p - nu ~ (r_p - r)^2 at the fold:
    interpolating in nu itself starts ~3 % off in r, and near V_p Newton on the
    nearly double root then converges only linearly), then bracketed Newton steps. Over
    0 <= V < 0.999 V_p the start is within ~3e-5 and two steps reach rounding (4e-15);
    within 1e-3 of V_p, 1e-10 (r is determined only to ~sqrt(eps) there). The per-voltage
    nested grids of `_locate` were most of a sweep's equilibrium cost."""
    nu_t, r_t, s_t = prep.nu_table, prep.r_table, prep.s_table
    i = jnp.clip(jnp.sum(nu_t < target) - 1, 0, _TABLE - 2)
    lo, hi = r_t[i], r_t[i + 1]
    f_lo, f_hi = s_t[i], s_t[i + 1]
    s = jnp.sqrt(jnp.maximum(prep.nu_p - target, 0.0))
    w = jnp.clip((s - f_lo) / jnp.where(f_hi != f_lo, f_hi - f_lo, 1.0), 0.0, 1.0)
    problem = prep.problem

    def newton(_, r):
        nu, dnu = jax.jvp(lambda rr: _bp(rr, problem)[2], (r,), (jnp.ones_like(r),))
        return jnp.clip(r - (nu - target) / jnp.where(dnu != 0, dnu, 1.0), lo, hi)

    return jax.lax.fori_loop(0, _LOCATE_STABLE_NEWTON, newton, lo + w * (hi - lo),
                             unroll=True)


def _equilibrium(prep: _Prepared, voltage, stable: bool = True) -> RomEquilibrium:
    """One ROM equilibrium: bisection along the condensed branch, Newton on the full ROM."""
    model, problem = prep.model, prep.problem
    g6 = model.gamma_6(voltage)
    nu = g6 * prep.s_t
    beyond = nu >= prep.nu_p
    target = jax.lax.stop_gradient(jnp.minimum(nu, prep.nu_p))
    r0 = _locate_stable(prep, target) if stable else _locate_unstable(problem, target,
                                                                       prep.r_p)
    th0, u0, nu0 = _bp(r0, problem)
    x0 = jax.lax.stop_gradient(model.expand(th0, u0, nu0 / prep.s_t))
    # x0 is the exact ROM equilibrium up to rounding (exact condensation, r solved to
    # rounding): the residual-first Newton then only confirms it (no Jacobian).
    x, res = newton_solve(lambda x, a: a[0].residual(x, a[1]), x0, (model, g6),
                          residual_first=True)
    if not stable:
        # the unstable branch ends at the electrode edge (r = 1) as V -> 0: none at V = 0,
        # and a Newton step that left the branch is not the requested point
        th_s, u_s = model.mirror_state(x)
        r_s = problem.beta * th_s / (1.0 - u_s)
        found = (r_s >= prep.r_p - 1e-6) & (r_s < 1.0) & (target > 0)
        res = RESULTS.where((res == RESULTS.successful) & ~found, RESULTS.branch_not_found,
                            res)
    result = RESULTS.where(beyond, RESULTS.beyond_pull_in, res)
    x = jnp.where(beyond | (result != RESULTS.successful), jnp.nan, x)
    th, u = model.mirror_state(x)
    vp = jnp.sqrt(prep.nu_p / prep.s_t / model.params.gamma_6)
    return RomEquilibrium(voltage=jnp.asarray(voltage), x=x, theta=th, u=u,
                          pull_in_voltage=vp, result=result)


def _locate_unstable(problem: _Static, target, r_p):
    """r in [r_p, 1) with nu(r) = target on the unstable (decreasing) segment: 64
    halvings (2^-64: r to rounding). The segment runs to r = 1, where nu -> 0 like
    (1 - r), so at low voltage the point lies within ~V^2 of the edge; the lower end
    of the final bracket is returned (inside the domain)."""
    def bisect(_, lh):
        lo_, hi_ = lh
        mid = 0.5 * (lo_ + hi_)
        above = _bp(mid, problem)[2] > target
        return jnp.where(above, mid, lo_), jnp.where(above, hi_, mid)

    lo, _ = jax.lax.fori_loop(0, 64, bisect, (r_p, jnp.ones_like(r_p)))
    return lo


def _voltage_guard(voltages, throw, what: str):
    """Traced voltage check: finite and >= 0 V; bad entries become 0 V (harmless) and are
    returned as a mask (raised through `equinox.error_if` when ``throw``)."""
    ok = (voltages >= 0) & (voltages < jnp.inf)
    if throw:
        voltages = eqx.error_if(voltages, ~ok,
                                f"{what}: voltage is invalid: must be finite and >= 0 V")
    return jnp.where(ok, voltages, 0.0), ~ok


@eqx.filter_jit
def _equilibria_core(params, torsion, n_bending, exact, voltages, stable, throw):
    params, bad = _guard(params, throw)
    v_in = voltages
    voltages, v_bad = _voltage_guard(voltages, throw, "rom_static_equilibrium")
    model = _model(params, torsion, n_bending, True, exact, None)
    prep = _prepare(model)
    out = jax.vmap(lambda v: _equilibrium(prep, v, stable))(voltages)
    out = eqx.tree_at(lambda o: o.voltage, out, v_in)
    out, result = _mask(out, bad | v_bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


def _check_voltage(voltage):
    return _check_voltages(voltage)


def rom_static_equilibrium(
    params: MirrorParams, voltage, n_torsion: int = 9, n_bending: int = 3, *,
    branch: Literal["stable", "unstable"] = "stable",
    electrostatics: Electrostatics = "small-angle", throw: bool = True,
) -> RomEquilibrium:
    """ROM static equilibria (6.11)-(6.12) at ``voltage`` [V] (scalar or 1-D array).

    A voltage >= V_p of the ROM raises ``ValueError`` naming V and V_p (``throw=True``);
    with ``throw=False`` those entries are NaN with ``RESULTS.beyond_pull_in``.
    """
    require_x64("mirror.rom_static_equilibrium")
    _check_scalar_params(params, "rom_static_equilibrium")
    if branch not in ("stable", "unstable"):
        raise ValueError(f"branch={branch!r}: valid values are 'stable' and 'unstable'")
    v = _check_voltage(voltage)
    _check_modes(n_torsion, n_bending)
    _check_electrostatics(electrostatics)
    _check_throw(throw)
    volts = jnp.atleast_1d(jnp.asarray(voltage, float))
    if volts.ndim != 1:
        raise ValueError(f"voltage: expected a scalar or 1-D array, got shape {volts.shape}")
    out = _equilibria_core(_arrays(params), _torsion(n_torsion), n_bending,
                           electrostatics == "exact", volts, branch == "stable",
                           bool(throw))
    if jnp.ndim(voltage) == 0:
        out = jax.tree_util.tree_map(lambda a: a[0], out)
    if throw and not out.result.is_traced():
        bad = np.asarray(out.result._value) == RESULTS.beyond_pull_in._value
        if bad.any():
            raise ValueError(
                f"voltage V = {v} V is outside the valid range 0 <= V < V_p = "
                f"{float(np.ravel(out.pull_in_voltage)[0]):.7g} V (ROM pull-in, "
                f"n_torsion={n_torsion}, n_bending={n_bending})")
    return _finish(out, out.result, "mirror.rom_static_equilibrium", throw)


# -------------------------------------------------------------- frequencies
class RomModes(eqx.Module):
    """Linearisation of the ROM about its stable equilibrium.

    - `voltage` [V]; `frequencies`: omega_i, nondimensional (units 1/T; Hz =
      omega / (2 pi T), T = `params.time_scale`), ascending;
    - `vectors`: eigenvectors A_i as columns (M-orthonormal), (7.4);
    - `x`: the static coefficients (p_s, q_s); `pull_in_voltage` [V]; `result`.
    """

    voltage: Float[Array, "..."]
    frequencies: Float[Array, "... N"]
    vectors: Float[Array, "... N N"]
    x: Float[Array, "... N"]
    pull_in_voltage: Float[Array, "..."]
    result: RESULTS


def _modes(prep: _Prepared, voltage, inverse_cholesky) -> RomModes:
    eq = _equilibrium(prep, voltage, True)
    om, A = prep.model.modes_at(eq.x, prep.model.gamma_6(voltage), inverse_cholesky)
    return RomModes(voltage=eq.voltage, frequencies=om, vectors=A, x=eq.x,
                    pull_in_voltage=eq.pull_in_voltage, result=eq.result)


@eqx.filter_jit
def _modes_core(model, voltages):
    # The even torsion / antisymmetric bending functions (symmetric_only=False) have
    # psi(1/2) = phi(1/2) = 0: condensation gives them zero static coefficients, so the
    # same branch machinery serves both bases.
    prep = _prepare(model)
    li = model.inverse_cholesky()
    return jax.vmap(lambda v: _modes(prep, v, li))(voltages)


@eqx.filter_jit
def _modes_from_params(params, torsion, n_bending, symmetric_only, exact, voltages, throw):
    # One compiled call from the parameters (the model is built inside): each separate
    # dispatch of a jitted function with the model's many leaves costs ~0.5 ms.
    params, bad = _guard(params, throw)
    v_in = voltages
    voltages, v_bad = _voltage_guard(voltages, throw, "modal_analysis")
    model = _model(params, torsion, n_bending, symmetric_only, exact, None)
    out = _modes_core(model, voltages)
    out = eqx.tree_at(lambda o: o.voltage, out, v_in)
    out, result = _mask(out, bad | v_bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


@functools.partial(jax.jit, static_argnums=(2, 3, 4))
def _frequencies_from_params(params, torsion, n_bending, symmetric_only, exact, voltages):
    """omega at each voltage without eigenvectors: equilibria as in `_modes_core`, then
    the eigenvalues of diag(d) - c S(V) c^T for all voltages in one vectorised
    secular/Laguerre iteration (`GalerkinMirror.modal_structure`). Should any voltage fail
    that solver's convergence or invariant check, the whole batch falls back to the dense
    eigh of the autodiff Hessian (one `lax.cond`, not per voltage). Traced parameters
    and voltages are checked (raised through `equinox.error_if`)."""
    params, bad = _guard(params, True)
    voltages, v_bad = _voltage_guard(voltages, True, "natural_frequencies")
    model = _model(params, torsion, n_bending, symmetric_only, exact, None)
    prep = _prepare(model)
    eq = jax.vmap(lambda v: _equilibrium(prep, v, True))(voltages)
    beyond = eq.result == RESULTS.beyond_pull_in
    x = jnp.where(beyond[:, None], 0.0, eq.x)
    g6 = model.gamma_6(voltages)
    S = jax.vmap(model.electrostatic_hessian)(x, g6)
    d, c = model.modal_structure()
    # the small-angle capacitance is convex in (theta, u) (1/(1 - u - x theta) is, for
    # each x on the electrode), so S is positive semidefinite
    lam, ok = rank2_eigvalsh(d, c, S, blocks=model.n_torsion, psd=not exact)

    def dense(_):
        li = model.inverse_cholesky()
        W = jax.vmap(lambda xx, gg: li @ model.stiffness(xx, gg) @ li.T)(x, g6)
        return jnp.linalg.eigvalsh(W)

    lam = jax.lax.cond(jnp.all(ok), lambda _: lam, dense, None)
    om = jnp.where(beyond[:, None], jnp.nan, jnp.sqrt(lam))
    vp = jnp.sqrt(prep.nu_p / prep.s_t / model.params.gamma_6)  # one scalar to the host
    (om, vp), result = _mask((om, vp), bad, eq.result)  # (under EQX_ON_ERROR=nan)
    return om, vp, _mask((), v_bad, result)[1]


def _check_linearisation_range(v, pull_in_voltage, n_torsion, n_bending):
    if v is not None:
        vp = float(np.ravel(np.asarray(pull_in_voltage))[0])
        bad = np.ravel(np.asarray(v))[np.ravel(np.asarray(v)) >= vp]
        if bad.size:
            shown = f"{bad[0]:.7g}" if bad.size == 1 else \
                f"{bad.min():.7g} (and {bad.size - 1} more)"
            raise ValueError(
                f"voltage V = {shown} V is outside the valid range 0 <= V < V_p = {vp:.7g} V "
                f"for the linearisation (ROM pull-in, n_torsion={n_torsion}, "
                f"n_bending={n_bending}): no stable equilibrium to linearise about")


def modal_analysis(
    params: MirrorParams, voltage, n_torsion: int = 9, n_bending: int = 3, *,
    symmetric_only: bool = True, electrostatics: Electrostatics = "small-angle",
    throw: bool = True,
) -> RomModes:
    """Natural frequencies and eigenvectors of the ROM at ``voltage`` (scalar or 1-D).

    Linearises about the stable static equilibrium with the autodiff Hessian of Pi and
    solves (K - omega^2 M) A = 0 (7.4). Valid for 0 <= V < V_p (V_p of the same ROM):
    outside, ``ValueError`` names the voltage and V_p. With ``symmetric_only=False`` the
    even torsion / antisymmetric bending functions are included (``n_torsion`` and
    ``n_bending`` then count all functions); the statics are unchanged by them (they
    decouple), only extra V-independent frequencies appear.
    """
    require_x64("mirror.natural_frequencies")
    _check_scalar_params(params, "modal_analysis")
    v = _check_voltage(voltage)
    _check_modes(n_torsion, n_bending)
    _check_electrostatics(electrostatics)
    _check_throw(throw)
    _check_bool("symmetric_only", symmetric_only)
    volts = jnp.atleast_1d(jnp.asarray(voltage, float))
    if volts.ndim != 1:
        raise ValueError(f"voltage: expected a scalar or 1-D array, got shape {volts.shape}")
    out = _modes_from_params(_arrays(params),
                             _torsion(n_torsion, symmetric_only),
                             n_bending, symmetric_only, electrostatics == "exact", volts,
                             bool(throw))
    if jnp.ndim(voltage) == 0:
        out = jax.tree_util.tree_map(lambda a: a[0], out)
    _check_linearisation_range(v, out.pull_in_voltage, n_torsion, n_bending)
    return _finish(out, out.result, "mirror.natural_frequencies", throw)


def natural_frequencies(
    params: MirrorParams, voltage, n_torsion: int = 9, n_bending: int = 3, *,
    symmetric_only: bool = True, electrostatics: Electrostatics = "small-angle",
) -> Float[Array, "... N"]:
    """Nondimensional natural frequencies omega_i (units 1/T, ascending) of the ROM at
    ``voltage`` [V], 0 <= V < V_p. Convert with ``omega / (2 pi params.time_scale)`` to Hz.
    See `modal_analysis` for the eigenvectors (same frequencies: that one solves the
    dense eigenproblem, this one the structured one of `GalerkinMirror.modal_structure`,
    several times faster on a voltage sweep)."""
    require_x64("mirror.natural_frequencies")
    _check_scalar_params(params, "natural_frequencies")
    v = _check_voltage(voltage)
    _check_modes(n_torsion, n_bending)
    _check_electrostatics(electrostatics)
    _check_bool("symmetric_only", symmetric_only)
    # numpy, not jnp: a concrete voltage array goes straight to the jitted call
    volts = np.atleast_1d(v.astype(float)) if v is not None else \
        jnp.atleast_1d(jnp.asarray(voltage, float))
    if volts.ndim != 1:
        raise ValueError(f"voltage: expected a scalar or 1-D array, got shape {volts.shape}")
    om, vp, result = _frequencies_from_params(
        _arrays(params), _torsion(n_torsion, symmetric_only), n_bending, symmetric_only,
        electrostatics == "exact", volts)
    _check_linearisation_range(v, vp, n_torsion, n_bending)
    om = _finish(om, result, "mirror.natural_frequencies", True)
    return om[0] if np.ndim(voltage) == 0 else om


def eigenfunctions(model: GalerkinMirror, vectors, xi):
    """Eigenfunctions (7.6) of eigenvectors ``vectors`` (columns) at points ``xi``.

    Returns (torsion part, bending part), each (len(xi), k), normalised as in (7.7) with
    the plain L2 norm of the pair over the span, int_0^1 (Psi_theta^2 + Psi_u^2) = 1,
    and signed so that the larger component is positive at xi = 1/4.
    """
    p, q = model.split(vectors)
    norm2 = jnp.sum(p * p, axis=0) + jnp.einsum("ik,ij,jk->k", q, model.bending.gram, q)
    th, u = model.shapes(vectors / jnp.sqrt(norm2), xi)
    th_q, u_q = model.shapes(vectors, jnp.asarray([0.25]))
    ref = jnp.where(jnp.abs(th_q[0]) >= jnp.abs(u_q[0]), th_q[0], u_q[0])
    s = jnp.where(ref < 0, -1.0, 1.0)
    return th * s, u * s


__all__ = [
    "GalerkinMirror", "galerkin_model", "rom_pull_in", "RomEquilibrium",
    "rom_static_equilibrium", "RomModes", "modal_analysis", "natural_frequencies",
    "eigenfunctions",
]
