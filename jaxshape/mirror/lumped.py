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
from . import electrostatics as es
from .params import MirrorParams


class LumpedMirror(eqx.Module):
    """Lumped-mass model (7.8) of ``params``.

    - `params`: the `MirrorParams`.
    - `quality_factor`: (Q_1, Q_2), zero-voltage quality factors of torsion and bending;
      ``None`` entries or ``inf`` mean undamped.
    - `exact_electrostatics`: use the tan/sec forms (5.9) instead of (5.11).
    """

    params: MirrorParams
    quality_factor: Float[Array, "2"]
    exact_electrostatics: bool = eqx.field(static=True, default=False)

    def __init__(self, params: MirrorParams, quality_factor=jnp.inf,
                 exact_electrostatics: bool = False):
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
        if not isinstance(exact_electrostatics, (bool, np.bool_)):
            raise TypeError(f"exact_electrostatics = {exact_electrostatics!r}: must be True "
                            "or False")
        self.params = params
        self.quality_factor = q
        self.exact_electrostatics = exact_electrostatics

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
        p, ex = self.params, self.exact_electrostatics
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
        from .statics import static_equilibrium

        require_x64("mirror.LumpedMirror.natural_frequencies")
        eq = static_equilibrium(self.params, voltage,
                                electrostatics="exact" if self.exact_electrostatics
                                else "small-angle")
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
