"""Galerkin reduced-order model of the micromirror (dissertation (5.26)-(5.30), (6.11)-(6.15),
(7.1)-(7.7)).

The model is built from the nondimensional Lagrangian (5.17) with the expansions (5.18),
theta = sum p_i psi_i, u = sum q_i phi_i (bases: `torsion_basis`, `bending_basis`):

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
from collections.abc import Callable
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from ..numerics import newton_solve, require_x64
from ..numerics._x64 import concrete_values
from . import electrostatics as es
from ._model import AbstractMirrorModel, check_shape
from ._modes import BendingBasis, TorsionBasis, bending_basis, torsion_basis
from ._params import MirrorParams
# The two-DOF static problem is shared with the exact statics: the condensed ROM is the
# same equations with effective stiffnesses (its branches: `_rom_branch`; the public
# solves that take a GalerkinMirror: `_rom_solves`).
from ._rom_branch import _condensed_fold, _equilibrium, _modes, _prepare
from ._static_problem import _arrays, _branch_point, _check_bool, _guard, _Static, _traced

Electrostatics = Literal["small-angle", "exact"]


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
        """(theta_m, u_m) = (sum p_i psi_i(1/2), sum q_i phi_i(1/2)) (6.15); x of shape
        (N,) (or (N, k): k coefficient vectors as columns), N = `size`."""
        if np.shape(x)[:1] != (self.size,) or np.ndim(x) > 2:  # static: free under jit
            raise ValueError(f"x: expected the ROM coefficients (p, q), of shape "
                             f"({self.size},) for this model, got shape {np.shape(x)}")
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
                          self.symmetric_only, self.exact, q, _traced(q))

    def rest_state(self):
        """Coefficients of the equilibrium at V = 0 (theta = 0, gravity sag)."""
        return self.expand(jnp.zeros(()), self.condensed_problem().gravity_load, jnp.zeros(()))

    def equilibrium(self, voltage, guess=None):
        """ROM equilibrium grad Pi = 0 at ``voltage`` [V]: with ``guess``, Newton from it
        (implicit gradients with respect to the voltage and the parameters), else the
        stable-branch solve of `rom_static_equilibrium` (NaN beyond pull-in)."""
        if guess is None:
            return _equilibrium(_prepare(self), voltage).x
        check_shape("guess", guess, (self.size,), "ROM coefficients (p, q) near the branch")
        x, _ = newton_solve(lambda x, a: a[0].residual(x, a[1]),
                            jax.lax.stop_gradient(guess), (self, self.gamma_6(voltage)))
        return x

    def energy(self, y, voltage):
        """Energy at constant ``voltage`` [V]: 1/2 xdot^T M xdot + Pi(x) (M = 2 M_L,
        conserved when undamped; nondimensional units of (5.26))."""
        n = self.size
        check_shape("y", y, (2 * n,), "the state (x, xdot)")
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
        (`jaxshape.numerics.rank2_eigvalsh`).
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
    from ._modes import torsion_indices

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

    Under `jax.jit` / `jax.vmap` the parameters are checked by the solves that take the
    model (`rom_pull_in`, `rom_static_equilibrium`, `modal_analysis`,
    `natural_frequencies`, the frequency sweeps), each with its ``throw``.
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
                      n_bending, symmetric_only, electrostatics == "exact", quality_factor,
                      _traced(quality_factor))


@eqx.filter_jit
def _model_jit(params, tor, n_bending, symmetric_only, exact, quality_factor, check=True):
    # Traced parameters are not checked here: the model keeps them as given and its
    # matrices are built from safe stand-ins where an invariant fails, and every solve
    # that takes the model checks `model.params` with its own ``throw`` (raise, or NaN
    # and RESULTS.invalid_input for that lane only under jax.vmap). Concrete parameters
    # were checked when the MirrorParams was built.
    safe, _ = _guard(params, False)
    if quality_factor is not None and check:  # (concrete ones were checked eagerly)
        quality_factor = eqx.error_if(
            quality_factor, ~jnp.all(quality_factor > 0),
            "galerkin_model: quality_factor is invalid: each Q must be > 0 (inf: undamped)")
    model = _model(safe, tor, n_bending, symmetric_only, exact, quality_factor)
    return eqx.tree_at(lambda m: m.params, model, params)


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
