"""The lumped two-degree-of-freedom mirror (dissertation Section 7.2, equation (7.8)).

    m11 theta'' + mu1 theta' + k11 theta = M_e / theta_cr
    m22 u''     + mu2 u'     + k22 u     = (F_e + M g) / d

theta = theta_hat/theta_cr and u = u_hat/d are nondimensional, and so is time, t = tau/T
with T the time scale of Section 5.3 (seed errata: time in (7.8) and Chapters 8-10 is
nondimensional): m11 = I_mzz / T^2, m22 = M / T^2, k11 = 2 G J_b / l, k22 = 24 E I_by/l^3.
The two rows carry different units (N m and N/m); frequencies are unaffected.

Damping: mu_i = 2 zeta_i sqrt(k_ii m_ii) with the MECHANICAL stiffness, so a quality
factor Q_i = 1/(2 zeta_i) is the zero-voltage Q of mode i. The dissertation does not say
whether both modes share Q; `LumpedMirror` takes one Q per mode and defaults to the same
Q for both (our stated choice).

Statics of the lumped model coincide with the exact statics (6.8): same stiffnesses.
"""

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import require_x64
from ..numerics._x64 import concrete_values
from ..numerics import RESULTS, newton_solve
from . import electrostatics as es
from ._model import AbstractMirrorModel, Electrostatics, check_electrostatics
from ._model import check_shape as _check_shape
from ._params import MirrorParams


class LumpedMirror(AbstractMirrorModel):
    """Lumped-mass model (7.8) of ``params``: the mirror's torsion and bending as two
    degrees of freedom, x = (theta, u) (nondimensional), model time t = tau / T.

    - `params`: the `MirrorParams`.
    - `quality_factor`: (Q_1, Q_2), zero-voltage quality factors of torsion and bending
      (a scalar is used for both); ``inf`` means undamped.
    - `electrostatics`: ``"small-angle"`` (the expansion (5.11), default) or ``"exact"``
      (the tan/sec forms (5.9)).
    """

    params: MirrorParams
    quality_factor: Float[Array, "2"]
    electrostatics: str = eqx.field(static=True, default="small-angle")

    def __init__(self, params: MirrorParams, quality_factor=jnp.inf,
                 electrostatics: Electrostatics = "small-angle"):
        qa = jnp.asarray(quality_factor, dtype=float)
        if qa.ndim > 1 or qa.size not in (1, 2):
            raise ValueError(f"quality_factor: expected a scalar or a (Q_1, Q_2) pair, got "
                             f"shape {qa.shape}")
        q = jnp.broadcast_to(qa, (2,))
        qc = concrete_values(q)
        if qc is not None and not bool((qc > 0).all()):  # NaN fails too
            raise ValueError(
                f"quality_factor = {qc} is invalid: each Q must be > 0 (use inf for none)"
            )
        check_electrostatics(electrostatics, "LumpedMirror")
        if not isinstance(params, MirrorParams):
            raise TypeError(f"LumpedMirror: params must be a MirrorParams, got "
                            f"{type(params).__name__}")
        self.params = params
        self.quality_factor = q
        self.electrostatics = electrostatics

    @property
    def exact(self) -> bool:
        return self.electrostatics == "exact"

    @property
    def size(self) -> int:
        return 2

    def with_params(self, params: MirrorParams) -> "LumpedMirror":
        return LumpedMirror(params, self.quality_factor, self.electrostatics)

    def mirror_state(self, x):
        """(theta, u) of the coordinates x = (theta, u), shape (2,)."""
        _check_shape("x", x, (2,), "the coordinates (theta, u)")
        return x[0], x[1]

    def rest_state(self):
        """Equilibrium at V = 0: theta = 0, u = g_n (the gravity sag), exactly."""
        p = self.params
        return jnp.stack([jnp.zeros_like(p.gravity_load), p.gravity_load])

    def equilibrium(self, voltage, guess=None):
        """Stable equilibrium (6.8) at ``voltage`` [V] (below pull-in): with ``guess``,
        Newton from it (cheap; the caller knows a point on the stable branch nearby),
        else `static_equilibrium` (bracketed on the branch).

        Beyond pull-in there is no equilibrium: a concrete ``voltage`` raises
        ``ValueError`` naming V and V_p; a traced one gives NaN (call
        `static_equilibrium(params, V, throw=False)` for its result code,
        ``RESULTS.beyond_pull_in``). ``guess`` must have shape (2,)."""
        p = self.params
        if guess is None:
            from ._statics import static_equilibrium
            from ._static_problem import _is_concrete

            eq = static_equilibrium(p, voltage, electrostatics=self.electrostatics,
                                    throw=False)
            if _is_concrete(eq.result) and np.any(
                    np.asarray(eq.result._value) == RESULTS.beyond_pull_in._value):
                raise ValueError(
                    f"LumpedMirror.equilibrium: voltage V = {np.asarray(voltage)} V exceeds "
                    f"the pull-in voltage V_p = {np.ravel(np.asarray(eq.pull_in_voltage))[0]:.7g}"
                    " V: no static equilibrium exists beyond pull-in (valid range "
                    "0 <= V < V_p)")
            return jnp.stack([eq.theta, eq.u])
        _check_shape("guess", guess, (2,), "a point (theta, u) on the stable branch")
        nu = (voltage / p.voltage_scale) ** 2
        tc = p.theta_cr if self.exact else None

        def r(x, nu):
            c_th, c_u = es.capacitance_gradient(x[0], x[1], p.alpha, p.beta, tc)
            return jnp.stack([nu * c_th - x[0], nu * c_u / p.kappa + p.gravity_load - x[1]])

        x, _ = newton_solve(r, jax.lax.stop_gradient(guess), nu)
        return x

    def energy(self, y, voltage):
        """Total energy [J] of the lumped model at constant ``voltage`` [V] (conserved
        when undamped): kinetic + elastic + electrostatic - gravity."""
        _check_shape("y", y, (4,), "the state (theta, u, theta', u')")
        p = self.params
        w = self.metric
        x, v = y[:2], y[2:]
        mech = 0.5 * jnp.sum(w * (self.mass * v**2 + self.stiffness * x**2))
        return (mech + es.energy(p, x[0], x[1], voltage, exact=self.exact)
                - p.mirror_mass * p.gravity * p.gap * x[1])

    # -------------------------------------------------------------- matrices
    @property
    def mass(self) -> Float[Array, "2"]:
        """(m11, m22) = (I_mzz, M) / T^2 (nondimensional time)."""
        T2 = self.params.time_scale**2
        return jnp.stack([self.params.mirror_inertia / T2, self.params.mirror_mass / T2])

    @property
    def stiffness(self) -> Float[Array, "2"]:
        """(k11, k22) = (2 G J_b / l, 24 E I_by / l^3)."""
        return jnp.stack([self.params.torsional_stiffness, self.params.bending_stiffness])

    @property
    def damping(self) -> Float[Array, "2"]:
        """(mu1, mu2) = 2 zeta_i sqrt(k_ii m_ii), zeta_i = 1/(2 Q_i)."""
        zeta = 0.5 / self.quality_factor
        return 2.0 * zeta * jnp.sqrt(self.stiffness * self.mass)

    def forcing(self, x: Float[Array, "2"], voltage) -> Float[Array, "2"]:
        """Right-hand side of (7.8): (M_e / theta_cr, (F_e + M g) / d) at x = (theta, u)."""
        p, ex = self.params, self.exact
        m = es.moment(p, x[0], x[1], voltage, exact=ex) / p.theta_cr
        f = (es.force(p, x[0], x[1], voltage, exact=ex) + p.mirror_mass * p.gravity) / p.gap
        return jnp.stack([m, f])

    def acceleration(self, x, v, voltage):
        """(theta'', u'') from (7.8)."""
        return (self.forcing(x, voltage) - self.damping * v - self.stiffness * x) / self.mass

    def vector_field(self, t, y, args: Callable[[Array], Array]):
        """diffrax vector field: y = (theta, u, theta', u'); ``args`` is V(t) [V], t nondim."""
        x, v = y[:2], y[2:]
        a = self.acceleration(x, v, args(t))
        return jnp.concatenate([v, a])

    # ------------------------------------------------------------ linearisation
    def effective_stiffness(self, x, voltage) -> Float[Array, "2 2"]:
        """K - dF/dx at x (autodiff Jacobian of the electrostatic forcing)."""
        return jnp.diag(self.stiffness) - jax.jacfwd(self.forcing)(x, voltage)

    def natural_frequencies(self, voltage) -> Float[Array, "2"]:
        """First two nondimensional natural frequencies (units 1/T) at the stable
        equilibrium for ``voltage`` [V] (divide by 2 pi T for Hz). Sorted ascending."""
        from ._statics import static_equilibrium

        require_x64("mirror.LumpedMirror.natural_frequencies")
        eq = static_equilibrium(self.params, voltage, electrostatics=self.electrostatics)
        return self.frequencies_at(jnp.stack([eq.theta, eq.u]), voltage)

    @property
    def metric(self) -> Float[Array, "2"]:
        """diag(theta_cr^2, d^2): multiplies the rows of (7.8) into energy units, where
        the stiffness (Hessian of the potential) and the mass matrix are symmetric."""
        return jnp.stack([self.params.theta_cr**2, self.params.gap**2])

    def frequencies_at(self, x, voltage) -> Float[Array, "2"]:
        """Natural frequencies of the linearisation about the equilibrium x (ascending).

        The rows of (7.8) have different units, so K - dF/dx is not symmetric; in the
        metric diag(theta_cr^2, d^2) it is (seed errata), and the generalized symmetric
        eigenproblem is solved as M^{-1/2} K M^{-1/2}.
        """
        require_x64("mirror.LumpedMirror.frequencies_at")
        w = self.metric
        k = w[:, None] * self.effective_stiffness(x, voltage)
        minv_sqrt = 1.0 / jnp.sqrt(w * self.mass)
        sym = minv_sqrt[:, None] * k * minv_sqrt[None, :]
        lam = jnp.linalg.eigvalsh(0.5 * (sym + sym.T))
        return jnp.sqrt(jnp.maximum(lam, 0.0))
