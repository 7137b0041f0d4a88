"""The pendulum models of Chapter 2: `DoublePendulum` (2.8)-(2.13), phi as the one
coordinate of the four-bar closure, and `SimplePendulum` (2.14), a point mass on a rigid
cable. Both implement `AbstractCraneModel` (whose module docstring gives the interface
and the frame and sign conventions); `FourBar` is the DAE they approximate."""

from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp

from ._params import poison_invalid, traced_checks
from ._models import (AbstractCraneModel, FourBar, SPD2x2, _check_state_args,
                      _check_sway_range, _traced_state_checks, _traced_sway_check,
                      cable_length_errors, four_bar_constraint, four_bar_constraint_terms,
                      link_length, pendulum_cg, spreader_angle)


class DoublePendulum(AbstractCraneModel):
    """The constrained double pendulum (2.8)-(2.13), Euler-Lagrange by autodiff.

    The CG position is (2.10) with theta(phi) of (2.8) and l(theta, L) of (2.9) substituted;
    the Lagrangian uses the FULL kinetic energy T = m/2 |d r/dt|^2 + m kbar^2/2 thetadot^2
    with d r/dt = (dr/dphi) phidot + (dr/dL) Ldot + (fdot, 0). (Seed erratum on (2.11): the
    printed "m f^2/2" is m fdot^2/2, and (2.11) omits the Ldot terms; because (2.8)-(2.9)
    are exact closure relations, this Lagrangian is the four-bar's in one coordinate.)
    The Euler-Lagrange equation (2.13),
        d/dt dL/dphidot - dL/dphi + dD/dphidot = 0,
    is built with `jax.grad`/`jax.jvp` (the time derivative through fdot, L, Ldot) and is
    linear in phiddot; `rhs` solves it. D is the Rayleigh function of `CraneParams.damping`.
    """

    state_size: ClassVar[int] = 2

    @staticmethod
    def lagrangian(phi, phidot, drive, params):
        """L(phi, phidot; fdot, L, Ldot) = T - V [J]; drive = (fdot, L, Ldot)."""
        fdot, L, Ldot = drive
        m = params.payload_mass
        r, rdot = jax.jvp(lambda p, l_: pendulum_cg(p, l_, params), (phi, L), (phidot, Ldot))
        thdot = jax.jvp(lambda p: spreader_angle(p, params), (phi,), (phidot,))[1]
        T = 0.5 * m * ((rdot[0] + fdot) ** 2 + rdot[1] ** 2) \
            + 0.5 * m * params.radius_of_gyration**2 * thdot**2
        V = -m * params.gravity * r[1]
        return T - V

    @staticmethod
    def dissipation(phi, phidot, L, Ldot, params):
        """Rayleigh D = c/2 m (|v_rel|^2 + kbar^2 thetadot^2) [W]."""
        m = params.payload_mass
        _, rdot = jax.jvp(lambda p, l_: pendulum_cg(p, l_, params), (phi, L), (phidot, Ldot))
        thdot = jax.jvp(lambda p: spreader_angle(p, params), (phi,), (phidot,))[1]
        return 0.5 * params.damping * m * (rdot[0]**2 + rdot[1]**2
                                           + params.radius_of_gyration**2 * thdot**2)

    @classmethod
    def _momentum_rates(cls, phi, phidot, trolley_acc, L, Ldot, Lddot, params,
                        trolley_velocity=0.0):
        """(d/dt dL/dphidot at phiddot = 0, d^2L/dphidot^2, dL/dphi - dD/dphidot)."""
        drive = (jnp.asarray(trolley_velocity, dtype=float) + 0.0 * phi, L, Ldot)
        z = 0.0 * phi
        one = z + 1.0
        lag = cls.lagrangian
        # Every derivative is with respect to a scalar, so forward mode (jvp) throughout:
        # it traces and compiles much smaller graphs than reverse mode when nested (the
        # frequency expansion nests three more derivatives on top of this).

        def p(a, b, c):  # dL/dphidot
            return jax.jvp(lambda v: lag(a, v, c, params), (b,), (jnp.ones_like(b),))[1]

        dpdt0 = jax.jvp(p, (phi, phidot, drive),
                        (phidot, z, (trolley_acc + z, Ldot + z, Lddot + z)))[1]
        mass = jax.jvp(lambda v: p(phi, v, drive), (phidot,), (one,))[1]
        dLdphi = jax.jvp(lambda a: lag(a, phidot, drive, params), (phi,), (one,))[1]
        dDdphidot = jax.jvp(lambda v: cls.dissipation(phi, v, L, Ldot, params), (phidot,),
                            (one,))[1]
        force = dLdphi - dDdphidot
        rates = (dpdt0, mass)
        return rates[0], rates[1], force

    @classmethod
    def euler_lagrange_residual(cls, phi, phidot, phiddot, trolley_acc, L, Ldot, Lddot,
                                params, trolley_velocity=0.0):
        """E = d/dt dL/dphidot - dL/dphi + dD/dphidot [N m]: zero on a motion.

        The trolley velocity cancels exactly (Galilean invariance); it is an argument so
        that this can be checked.
        """
        dpdt0, mass, force = cls._momentum_rates(phi, phidot, trolley_acc, L, Ldot, Lddot,
                                                 params, trolley_velocity)
        return dpdt0 + mass * phiddot - force

    def rhs(self, y, trolley_acc, L, Ldot, Lddot, params):
        phi, phidot = y[0], y[1]
        dpdt0, mass, force = self._momentum_rates(phi, phidot, trolley_acc, L, Ldot, Lddot,
                                                  params)
        return jnp.stack([phidot, (force - dpdt0) / mass])

    def sway(self, y, L, params):
        return y[0]

    def sway_rate(self, y, L, Ldot, params):
        return y[1]

    def four_bar_state(self, y, L, Ldot, params):
        """The equivalent `FourBar` state (q, qdot) from (2.8)-(2.10)."""
        def q_of(phi, L_):
            r = pendulum_cg(phi, L_, params)
            return jnp.stack([r[0], r[1], spreader_angle(phi, params)])
        q, qd = jax.jvp(q_of, (y[0], L), (y[1], Ldot))
        return jnp.concatenate([q, qd])

    def payload_position(self, y, L, params):
        return pendulum_cg(y[0], L, params)

    def constraint_residual(self, y, L, params):
        q = self.four_bar_state(y, L, 0.0 * L, params)[:3]
        return cable_length_errors(q, L, params)

    def energy(self, y, L, params):
        drive = (0.0 * y[0], L, 0.0 * L)
        T_minus_V = self.lagrangian(y[0], y[1], drive, params)
        V = -params.payload_mass * params.gravity * pendulum_cg(y[0], L, params)[1]
        return T_minus_V + 2.0 * V

    def initial_state(self, params, L, Ldot=0.0, sway=0.0, sway_rate=0.0, *, throw=True):
        """(phi, phidot) = (sway, sway_rate); |sway| < `CraneParams.max_sway`. Traced
        invalid inputs: an `equinox.error_if` error, or (``throw=False``) NaN."""
        params.check_cable_length(L, "DoublePendulum.initial_state: L (the cable length)")
        _check_state_args("DoublePendulum.initial_state", Ldot=Ldot, sway=sway,
                          sway_rate=sway_rate)
        _check_sway_range("DoublePendulum.initial_state", params, sway)
        y = jnp.stack([jnp.asarray(sway, dtype=float), jnp.asarray(sway_rate, dtype=float)])
        checks = traced_checks(params, L, "DoublePendulum.initial_state: L (the cable length)"
                               ) + _traced_state_checks("DoublePendulum.initial_state",
                                                        sway=sway, sway_rate=sway_rate)
        checks += _traced_sway_check("DoublePendulum.initial_state", params, sway)
        if checks:  # traced (jit/vmap/grad): the same invariants as an equinox error
            bads = jnp.stack([jnp.asarray(b) for b, _ in checks])
            if not throw:  # NaN (and NaN derivatives) instead: no host callback compiled
                return poison_invalid(y, ~jnp.any(bads), (params, L, sway, sway_rate))
            y = eqx.branched_error_if(y, jnp.any(bads), jnp.argmax(bads), [m for _, m in checks])
        return y


# ---------------------------------------------------------------- simple pendulum
class SimplePendulum(AbstractCraneModel):
    """The simple pendulum on a moving trolley (2.14), variable length:

        thetaddot + (2 elldot/ell) thetadot + (fddot/ell) cos theta + (g/ell) sin theta
            + c thetadot = 0.

    ``length="cable"`` (default): the pendulum length ell is the cable length L of the hoist
    profile (the text's simple-pendulum shapers use Omega_o = sqrt(g/L)); ``"cg_depth"``:
    ell = k_3 + R, the CG depth of the hanging four-bar. theta is the sway angle phi.
    """

    state_size: ClassVar[int] = 2
    length: Literal["cable", "cg_depth"] = eqx.field(static=True, default="cable")

    def __check_init__(self):
        if self.length not in ("cable", "cg_depth"):
            raise ValueError(f"SimplePendulum.length = {self.length!r}: use 'cable' or 'cg_depth'")

    def pendulum_length(self, L, Ldot, Lddot, params):
        """(ell, elldot, ellddot) [m, m/s, m/s^2]."""
        if self.length == "cable":
            return L, Ldot, Lddot
        f = lambda L_: params.cg_depth(L_)  # noqa: E731
        df = jax.grad(f)
        ell, elld = jax.jvp(f, (L,), (Ldot,))
        elldd = jax.jvp(df, (L,), (Ldot,))[1] * Ldot + df(L) * Lddot
        return ell, elld, elldd

    def rhs(self, y, trolley_acc, L, Ldot, Lddot, params):
        th, thd = y[0], y[1]
        ell, elld, _ = self.pendulum_length(L, Ldot, Lddot, params)
        thdd = (-2.0 * elld / ell * thd - trolley_acc / ell * jnp.cos(th)
                - params.gravity / ell * jnp.sin(th) - params.damping * thd)
        return jnp.stack([thd, thdd])

    def sway(self, y, L, params):
        return y[0]

    def sway_rate(self, y, L, Ldot, params):
        return y[1]

    def payload_position(self, y, L, params):
        ell = self.pendulum_length(L, 0.0 * L, 0.0 * L, params)[0]
        return jnp.stack([ell * jnp.sin(y[0]), ell * jnp.cos(y[0])])

    def constraint_residual(self, y, L, params):
        return jnp.zeros((2,), dtype=jnp.result_type(y))

    def energy(self, y, L, params):
        ell = self.pendulum_length(L, 0.0 * L, 0.0 * L, params)[0]
        m = params.payload_mass
        return 0.5 * m * ell**2 * y[1]**2 - m * params.gravity * ell * jnp.cos(y[0])

    def initial_state(self, params, L, Ldot=0.0, sway=0.0, sway_rate=0.0, *, throw=True):
        return jnp.stack([jnp.asarray(sway, dtype=float), jnp.asarray(sway_rate, dtype=float)])


__all__ = ["AbstractCraneModel", "FourBar", "SPD2x2", "DoublePendulum", "SimplePendulum",
           "four_bar_constraint", "four_bar_constraint_terms", "cable_length_errors",
           "spreader_angle", "link_length", "pendulum_cg"]
