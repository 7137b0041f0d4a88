"""Crane models of Chapter 2 as pure vector fields: `FourBar`, `DoublePendulum`, `SimplePendulum`.

**Frame and sign conventions.** Every model's state is relative to the trolley: x is
measured from the trolley midpoint O (between the cable attachment points A and D) in the
direction of positive trolley travel, and the depth y downward from the trolley (seed
erratum on (2.1): the constraint equations need y measured downward, Q^A = [0, +mg, 0]).
The **sway angle phi** [rad] is the angle from the vertical of the line from O to the
spreader-bar midpoint P, positive when P is ahead of the trolley (+x). A trolley
accelerating in +x therefore drives phi negative (the c_4 xi term of (2.15)). The spreader
angle theta follows (2.1)-(2.10): theta > 0 rotates the bar so that its CG moves to -x of P.

**One interface** (`AbstractCraneModel`), for simulation and for controllers that supply the
trolley acceleration themselves (closed loop, delayed feedback):

- ``model.rhs(y, trolley_acc, L, Ldot, Lddot, params) -> dy/dt``: the state derivative for
  an explicit trolley acceleration fddot [m/s^2] and cable-length kinematics L, Ldot, Lddot
  (L is the cable length of (2.1) [m]). The trolley position and velocity do not enter
  (Galilean invariance), so a controller only needs its acceleration command.
- ``model.vector_field(t, y, (params, trolley, hoist))``: diffrax-style f(t, y, args) for
  trolley and hoist profiles (`jaxshape.crane.profiles`).
- ``model.sway(y, L, params)``, ``model.sway_rate(y, L, Ldot, params)``: phi and phidot.
- ``model.payload_position(y, L, params) -> (x, depth)``: the payload CG relative to O [m].
- ``model.constraint_residual(y, L, params)``: the two cable-length errors |AB| - L, |DC| - L
  [m] of the four-bar configuration the state describes (exactly zero up to rounding for
  the pendulum models, whose coordinates satisfy the closure relations by construction).
- ``model.energy(y, L, params)``: kinetic + potential energy in the trolley frame [J]
  (conserved for a fixed trolley and cable without damping).
- ``model.initial_state(params, L, Ldot=0, sway=0, sway_rate=0)``: a consistent state.

States: `FourBar` y = (x, y, theta, xdot, ydot, thetadot) (2.1)-(2.3); `DoublePendulum`
y = (phi, phidot) (2.8)-(2.13); `SimplePendulum` y = (theta, thetadot) (2.14).
"""

import abc
from typing import ClassVar, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import lineax as lx
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, newton_solve, require_x64
from ._params import CraneParams, poison_invalid, traced_checks


# ---------------------------------------------------------------- shared geometry
def four_bar_constraint(q: Array, L: ArrayLike, params: CraneParams) -> Array:
    """Phi(q, t) of (2.1), y measured downward (seed erratum) [m^2], shape (2,).

    q = (x, y, theta) of the payload CG relative to the trolley midpoint O. Row 0 is the
    cable A-B (A = O - d/2, B = P - (w/2)(cos theta, sin theta)), row 1 the cable D-C.
    """
    d, w, R = params.trolley_spacing, params.spreader_spacing, params.cg_offset
    x, y, th = q[0], q[1], q[2]
    s, c = jnp.sin(th), jnp.cos(th)
    px, py = x + R * s, y - R * c  # spreader-bar midpoint P
    return jnp.stack([
        (px - 0.5 * w * c + 0.5 * d) ** 2 + (py - 0.5 * w * s) ** 2 - L**2,
        (px + 0.5 * w * c - 0.5 * d) ** 2 + (py + 0.5 * w * s) ** 2 - L**2,
    ])


def four_bar_constraint_terms(q: Array, qdot: Array, L: ArrayLike, params: CraneParams):
    """Phi, Phi_q, Phi_q qdot and (Phi_q qdot)_q qdot of (2.1)-(2.3), in closed form.

    Row k of (2.1) is Phi_k = |r_k|^2 - L^2 with r_k the cable vector from the trolley
    attachment to the spreader attachment (row 0 A->B, row 1 D->C, sigma_k = -1, +1):

        r_k = (x + R s + sigma_k (w c / 2 - d / 2),  y - R c + sigma_k w s / 2),
        s, c = sin theta, cos theta.

    With t_k = dr_k/dtheta, u_k = d^2 r_k/dtheta^2 and v_k = dr_k/dt = (xdot, ydot)
    + t_k thetadot: Phi_q row = 2 (r_kx, r_ky, r_k . t_k), Phi_q qdot = 2 r_k . v_k,
    (Phi_q qdot)_q qdot = 2 (|v_k|^2 + (r_k . u_k) thetadot^2).

    Written out rather than by nested `jax.jvp`/`jax.jacfwd` of `four_bar_constraint` for
    speed: this is the inner loop of every four-bar solve, and under `vmap` XLA fuses the
    autodiff graph into kernels that each re-evaluate sin/cos (measured 45 vs 19 us per
    vector-field evaluation of 256 lanes). The tests check every term against autodiff of
    `four_bar_constraint`. Returns ``(Phi, Jq, Jqd, quad)`` with shapes (2,) [m^2], (2, 3),
    (2,), (2,).
    """
    Phi, J, Jqd, quad = _constraint_rows(q, qdot, L, params)
    return jnp.stack(Phi), jnp.asarray(J), jnp.stack(Jqd), jnp.stack(quad)


@jax.custom_jvp
def _sincos(theta):
    # sin and cos as ONE sin of (theta, theta + pi/2) (cos to within an ulp of pi/2 in the
    # argument): XLA evaluates it once per lane, whereas separate jnp.sin/jnp.cos are
    # re-evaluated inside several fused kernels (measured 19 -> 12 us per four-bar
    # vector-field evaluation of 256 vmapped lanes, where the trig dominated). The JVP
    # reuses the pair, so derivatives (forward sensitivities) add no transcendentals.
    sc = jnp.sin(jnp.stack([theta, theta + 0.5 * jnp.pi]))
    return sc[0], sc[1]


@_sincos.defjvp
def _sincos_jvp(primals, tangents):
    (theta,), (dtheta,) = primals, tangents
    s, c = _sincos(theta)
    return (s, c), (c * dtheta, -s * dtheta)


def _constraint_rows(q, qdot, L, params):
    # `four_bar_constraint_terms` as tuples of scalars, row by row (no stacked
    # intermediates: each would be one more materialised array under vmap)
    d, w, R = params.trolley_spacing, params.spreader_spacing, params.cg_offset
    x, y, th = q[0], q[1], q[2]
    xd, yd, thd = qdot[0], qdot[1], qdot[2]
    s, c = _sincos(th)
    Phi, J, Jqd, quad = [], [], [], []
    for sg in (-1.0, 1.0):
        rx, ry = x + R * s + sg * (0.5 * w * c - 0.5 * d), y - R * c + sg * 0.5 * w * s
        tx, ty = R * c - sg * 0.5 * w * s, R * s + sg * 0.5 * w * c
        ux, uy = -R * s - sg * 0.5 * w * c, R * c - sg * 0.5 * w * s
        vx, vy = xd + tx * thd, yd + ty * thd
        Phi.append(rx * rx + ry * ry - L**2)
        J.append((2.0 * rx, 2.0 * ry, 2.0 * (rx * tx + ry * ty)))
        Jqd.append(2.0 * (rx * vx + ry * vy))
        quad.append(2.0 * (vx * vx + vy * vy + (rx * ux + ry * uy) * thd * thd))
    return tuple(Phi), tuple(J), tuple(Jqd), tuple(quad)


def cable_length_errors(q: Array, L: ArrayLike, params: CraneParams) -> Array:
    """|AB| - L and |DC| - L [m]: the constraint residual in length units."""
    return jnp.sqrt(four_bar_constraint(q, L, params) + L**2) - L


def spreader_angle(phi: ArrayLike, params: CraneParams) -> Array:
    """theta(phi) of (2.8): theta = -phi + arcsin((d/w) sin phi) [rad]."""
    return -phi + jnp.arcsin(params.trolley_spacing / params.spreader_spacing * jnp.sin(phi))


def link_length(theta: ArrayLike, L: ArrayLike, params: CraneParams) -> Array:
    """l(theta, L) of (2.9): the distance O-P [m]."""
    d, w = params.trolley_spacing, params.spreader_spacing
    return jnp.sqrt(L**2 - 0.25 * (d**2 + w**2 - 2.0 * d * w * jnp.cos(theta)))


def pendulum_cg(phi: ArrayLike, L: ArrayLike, params: CraneParams) -> Array:
    """CG (x, depth) relative to O from (2.10), with theta, l from (2.8)-(2.9) [m]."""
    th = spreader_angle(phi, params)
    l = link_length(th, L, params)
    R = params.cg_offset
    return jnp.stack([l * jnp.sin(phi) - R * jnp.sin(th), l * jnp.cos(phi) + R * jnp.cos(th)])


def _sway_of_q(q: Array, params: CraneParams) -> Array:
    R = params.cg_offset
    px, py = q[0] + R * jnp.sin(q[2]), q[1] - R * jnp.cos(q[2])
    return jnp.arctan2(px, py)


# ---------------------------------------------------------------- the interface
class AbstractCraneModel(eqx.Module):
    """One interface for the three crane models (see the module docstring)."""

    state_size: ClassVar[int]

    @abc.abstractmethod
    def rhs(self, y: Array, trolley_acc: ArrayLike, L: ArrayLike, Ldot: ArrayLike,
            Lddot: ArrayLike, params: CraneParams) -> Array:
        """dy/dt for trolley acceleration fddot and cable kinematics L, Ldot, Lddot."""

    @abc.abstractmethod
    def sway(self, y: Array, L: ArrayLike, params: CraneParams) -> Array:
        """Sway angle phi [rad] (sign convention in the module docstring)."""

    @abc.abstractmethod
    def sway_rate(self, y: Array, L: ArrayLike, Ldot: ArrayLike, params: CraneParams) -> Array:
        """phidot [rad/s]."""

    @abc.abstractmethod
    def payload_position(self, y: Array, L: ArrayLike, params: CraneParams) -> Array:
        """Payload CG (x, depth) relative to the trolley midpoint O [m]."""

    @abc.abstractmethod
    def constraint_residual(self, y: Array, L: ArrayLike, params: CraneParams) -> Array:
        """Cable length errors |AB| - L, |DC| - L [m] of the described configuration."""

    @abc.abstractmethod
    def energy(self, y: Array, L: ArrayLike, params: CraneParams) -> Array:
        """Kinetic + potential energy in the trolley frame, fixed cable [J]."""

    @abc.abstractmethod
    def initial_state(self, params: CraneParams, L: ArrayLike, Ldot: ArrayLike = 0.0,
                      sway: ArrayLike = 0.0, sway_rate: ArrayLike = 0.0) -> Array:
        """A consistent state with the given sway angle and rate."""

    def vector_field(self, t, y, args):
        """diffrax vector field f(t, y, (params, trolley, hoist)) for profiles."""
        params, trolley, hoist = args
        _, _, acc = trolley.evaluate(t)
        L, Ld, Ldd = hoist.evaluate(t)
        return self.rhs(y, acc, L, Ld, Ldd, params)


def _check_state_args(what, **kw):
    """Eager: Ldot [m/s], sway [rad], sway_rate [rad/s] must be finite real numbers."""
    for name, x in kw.items():
        if isinstance(x, jax.core.Tracer):
            continue
        v = np.asarray(x)
        if isinstance(x, (str, bytes, bool)) or x is None or v.dtype.kind not in "iuf":
            raise TypeError(f"{what}: {name} = {x!r}: expected a real number")
        if not np.all(np.isfinite(v)):
            raise ValueError(f"{what}: {name} = {v!r} is invalid: must be finite")


def _traced_state_checks(what, **kw):
    return [(jnp.any(~jnp.isfinite(jnp.asarray(x, dtype=float))),
             f"{what}: {name} is invalid: must be finite")
            for name, x in kw.items() if isinstance(x, jax.core.Tracer)]


def _sway_range_message(what):
    return (f"{what}: sway is outside the model's valid range |sway| < arcsin(w / d) "
            "(CraneParams.max_sway; pi/2 if d <= w) [rad]: beyond it the spreader angle "
            "(2.8) is not real")


def _check_sway_range(what, params, sway):
    """Eager: |sway| < `CraneParams.max_sway` (the four-bar hangs only there: (2.8))."""
    v = None if isinstance(sway, jax.core.Tracer) else np.asarray(sway, dtype=float)
    d, w = params.trolley_spacing, params.spreader_spacing
    if v is None or isinstance(d, jax.core.Tracer) or isinstance(w, jax.core.Tracer):
        return
    lim = float(np.arcsin(np.minimum(np.asarray(w, float) / np.asarray(d, float), 1.0)).max())
    if not np.all(np.abs(v) < lim):
        bad = v.ravel()[np.argmax(np.abs(v).ravel())] if v.size else v
        raise ValueError(f"{what}: sway = {float(bad):.6g} rad is outside the model's valid "
                         f"range |sway| < arcsin(w / d) = {lim:.6g} rad (CraneParams.max_sway):"
                         " beyond it the spreader angle (2.8) is not real")


def _traced_sway_check(what, params, sway):
    if not (isinstance(sway, jax.core.Tracer) or isinstance(params.trolley_spacing, jax.core.Tracer)
            or isinstance(params.spreader_spacing, jax.core.Tracer)):
        return []
    return [(jnp.any(~(jnp.abs(jnp.asarray(sway, dtype=float)) < params.max_sway)),
             _sway_range_message(what))]


# ---------------------------------------------------------------- 2x2 lineax solver
class SPD2x2(lx.AbstractLinearSolver):
    """A `lineax` solver for 2x2 symmetric positive definite operators, in closed form:
    x = adj(S) b / det(S).

    Hand-written because lineax's dense solvers (LU, Cholesky, QR, Tridiagonal) all call
    LAPACK, and for the four-bar's 2x2 Schur complement one such call per vector-field
    evaluation costs more than the rest of the evaluation (and under vmap it runs lane by
    lane). Being a lineax solver, `lx.linear_solve` supplies the derivative rules (JVP,
    transpose) and the singular/non-finite result codes. det(S) > 0 for any four-bar
    configuration with non-parallel cable constraints (Phi_q of rank 2).
    """

    def init(self, operator, options):
        del options
        if operator.in_size() != 2 or operator.out_size() != 2:
            raise ValueError("SPD2x2 solves 2x2 systems only, got a "
                             f"{operator.out_size()}x{operator.in_size()} operator")
        return operator.as_matrix()

    def compute(self, state, vector, options):
        del options
        S = state
        det = S[0, 0] * S[1, 1] - S[0, 1] * S[1, 0]
        x = jnp.stack([S[1, 1] * vector[0] - S[0, 1] * vector[1],
                       S[0, 0] * vector[1] - S[1, 0] * vector[0]]) / det
        return x, lx.RESULTS.successful, {}

    def transpose(self, state, options):
        return state.T, options

    def conj(self, state, options):
        return state.conj(), options

    def assume_full_rank(self):
        return True


# ---------------------------------------------------------------- four-bar DAE
class FourBar(AbstractCraneModel):
    """The four-bar mechanism (2.1)-(2.3), integrated at acceleration level.

    With q = (x, y, theta) relative to the trolley (y down), M = m diag(1, 1, kbar^2):

        [ M     Phi_q^T ] [ qddot  ]   [ Q^A - M (fddot, 0, 0) - c M qdot ]
        [ Phi_q    0    ] [ Lambda ] = [ Gamma - 2 alpha Phidot - beta^2 Phi ]

    Q^A = (0, +mg, 0) (y down, seed erratum); -M (fddot, 0, 0) is the inertial force of the
    trolley frame; Gamma = -(Phi_q qdot)_q qdot - 2 Phi_qt qdot - Phi_tt of (2.3), where the
    time dependence is through L(t) only (Phi_t = -2 L Ldot, Phi_qt = 0,
    Phi_tt = -2 (Ldot^2 + L Lddot)). The saddle-point system is solved at every evaluation
    by block elimination with the diagonal M and a `lineax` solve of the 2x2 Schur
    complement (default, ``saddle_point="schur"``; Phi, Phi_q, Phi_q qdot and
    (Phi_q qdot)_q qdot from `four_bar_constraint_terms`, closed forms checked against
    autodiff) or by `lineax.LU` of the whole 5x5 matrix (``"lu"``; the constraint terms by
    nested `jax.jvp`/`jax.jacfwd` of `four_bar_constraint`). The Baumgarte
    terms (alpha, beta [1/s]) make the position- and velocity-level constraints attractive,
    so the drift stays at the integrator's tolerance instead of growing with time.
    """

    state_size: ClassVar[int] = 6
    # Baumgarte rates [1/s]: the drift must stay below 1e-9 m over a 100 s maneuver with
    # hoisting at rtol = atol = 1e-10 (tested at 2001 output times). The constraint error
    # obeys e'' + 2 alpha e' + beta^2 e = (integration error), modes
    # -alpha +- sqrt(alpha^2 - beta^2): the fast one makes the explicit solver take smaller
    # steps (50 m benchmark transfer at 1e-8: 46 steps unstabilised, 112 at (2, 1.5), 149 at
    # (3, 1.5), 214 at (5, 2)). Max drift of the tested maneuver at 101 / 1001 / 10001 output
    # times: (2, 1.5) 8.5e-10 / 1.3e-9 / 1.7e-9 m (the former default: over the limit between
    # the 101 times once tested densely), (2.5, 1.5) 5.9e-10 / 6.4e-10 / 1.0e-9,
    # (3, 1.5) 6.1e-10 / 6.1e-10 / 6.9e-10, (4, 2) -- / 3.0e-10 / 4.9e-10; unstabilised
    # 7.0e-9. (3, 1.5) is the cheapest of these with margin at any output density.
    baumgarte_alpha: float = eqx.field(static=True, default=3.0)
    baumgarte_beta: float = eqx.field(static=True, default=1.5)
    # How the saddle-point system is solved (same equations, same solution to rounding):
    # "schur" (default): M is diagonal, so block elimination leaves the 2x2 SPD Schur
    #   complement S = Phi_q M^-1 Phi_q^T; S lambda = Phi_q M^-1 F - gamma is solved by
    #   `lineax.linear_solve` with `SPD2x2`, a closed-form lineax solver; the constraint
    #   terms in closed form (`four_bar_constraint_terms`).
    # "lu": the full 5x5 saddle-point matrix by `lineax.LU` ("lineax" is an alias, the name
    #   of this option before the Schur form became the default), constraint terms by
    #   autodiff. Its LAPACK call per evaluation costs ~2.5x the whole Schur vector field
    #   (measured 4.2 vs 1.6 us/eval, single lane).
    saddle_point: Literal["schur", "lu", "lineax"] = eqx.field(static=True, default="schur")

    def __check_init__(self):
        if self.saddle_point not in ("schur", "lu", "lineax"):
            raise ValueError(f"FourBar.saddle_point = {self.saddle_point!r}: use 'schur' "
                             "(default) or 'lu' (alias 'lineax')")

    def accelerations(self, y, trolley_acc, L, Ldot, Lddot, params):
        """(qddot, Lambda / m): the solution of the saddle-point system (2.2)."""
        q, qd = y[:3], y[3:]
        kb2 = params.radius_of_gyration**2
        c = params.damping
        if self.saddle_point == "schur":
            # closed-form constraint terms, everything as scalars: under vmap XLA fuses this
            # into a few elementwise kernels (no batched 2x3 matmuls)
            Phi, (J0, J1), Jqd, quad = _constraint_rows(q, qd, L, params)
            g0, g1 = (self._gamma(*terms, L, Ldot, Lddot) for terms in zip(Phi, Jqd, quad))
            minv = (1.0, 1.0, 1.0 / kb2)  # m M^-1
            force = (-trolley_acc - c * qd[0], params.gravity - c * qd[1], -c * kb2 * qd[2])
            s00 = sum(mi * a * a for mi, a in zip(minv, J0))
            s01 = sum(mi * a * b for mi, a, b in zip(minv, J0, J1))
            s11 = sum(mi * b * b for mi, b in zip(minv, J1))
            rhs = jnp.stack([sum(mi * f * a for mi, f, a in zip(minv, force, J0)) - g0,
                             sum(mi * f * b for mi, f, b in zip(minv, force, J1)) - g1])
            S = lx.MatrixLinearOperator(jnp.stack([jnp.stack([s00, s01]), jnp.stack([s01, s11])]),
                                        lx.positive_semidefinite_tag)
            lam = lx.linear_solve(S, rhs, SPD2x2(), throw=False).value
            qdd = jnp.stack([mi * (f - a * lam[0] - b * lam[1])
                             for mi, f, a, b in zip(minv, force, J0, J1)])
            return qdd, lam
        # "lu": the whole 5x5 system, with the constraint terms by autodiff of
        # `four_bar_constraint` (one nested jvp gives Phi, Phi_q qdot and the quadratic
        # term; jacfwd gives Phi_q) -- an independent check of the closed forms above.
        phi = lambda q_: four_bar_constraint(q_, L, params)  # noqa: E731
        (Phi, Jqd), (_, quad) = jax.jvp(lambda q_: jax.jvp(phi, (q_,), (qd,)), (q,), (qd,))
        Jq = jax.jacfwd(phi)(q)
        gamma = self._gamma(Phi, Jqd, quad, L, Ldot, Lddot)
        mdiag = jnp.stack([1.0, 1.0, kb2])  # M / m
        force = jnp.stack([-trolley_acc, params.gravity, 0.0 * trolley_acc]) - c * mdiag * qd
        K = jnp.zeros((5, 5), dtype=qd.dtype)
        K = K.at[:3, :3].set(jnp.diag(mdiag)).at[:3, 3:].set(Jq.T).at[3:, :3].set(Jq)
        sol = lx.linear_solve(lx.MatrixLinearOperator(K), jnp.concatenate([force, gamma]),
                              lx.LU(), throw=False)
        return sol.value[:3], sol.value[3:]

    def _gamma(self, Phi, Jqd, quad, L, Ldot, Lddot):
        # Gamma of (2.3) (Phi_t = -2 L Ldot, Phi_tt = -2 (Ldot^2 + L Lddot)) with the
        # Baumgarte terms
        Phidot = Jqd - 2.0 * L * Ldot
        return (-quad + 2.0 * (Ldot**2 + L * Lddot)
                - 2.0 * self.baumgarte_alpha * Phidot - self.baumgarte_beta**2 * Phi)

    def rhs(self, y, trolley_acc, L, Ldot, Lddot, params):
        qdd, _ = self.accelerations(y, trolley_acc, L, Ldot, Lddot, params)
        return jnp.concatenate([y[3:], qdd])

    def sway(self, y, L, params):
        return _sway_of_q(y[:3], params)

    def sway_rate(self, y, L, Ldot, params):
        return jax.jvp(lambda q: _sway_of_q(q, params), (y[:3],), (y[3:],))[1]

    def payload_position(self, y, L, params):
        return y[:2]

    def constraint_residual(self, y, L, params):
        return cable_length_errors(y[:3], L, params)

    def energy(self, y, L, params):
        m, kb2 = params.payload_mass, params.radius_of_gyration**2
        qd = y[3:]
        return 0.5 * m * (qd[0]**2 + qd[1]**2 + kb2 * qd[2]**2) - m * params.gravity * y[1]

    def initial_state(self, params, L, Ldot=0.0, sway=0.0, sway_rate=0.0, *, throw=True):
        """Consistent (q, qdot): Phi(q) = 0 and sway(q) = phi by Newton (optimistix);
        Phi_q qdot = 2 L Ldot and d(sway)/dq qdot = phidot by one linear solve.

        ``sway`` [rad] must satisfy |sway| < `CraneParams.max_sway` = arcsin(w/d) (beyond
        it (2.8) has no real spreader angle): a ValueError naming sway and the range when
        concrete; traced, an `equinox.error_if` error (``throw=True``) or NaN (``throw=False``,
        that lane only, with NaN derivatives)."""
        require_x64("crane.FourBar.initial_state")
        params.check_cable_length(L)
        _check_state_args("FourBar.initial_state", Ldot=Ldot, sway=sway, sway_rate=sway_rate)
        _check_sway_range("FourBar.initial_state", params, sway)
        L, Ldot, sway, sway_rate = (jnp.asarray(v, dtype=float) for v in (L, Ldot, sway, sway_rate))
        p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, dtype=float), params)
        if throw and not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(
                (p, L, Ldot, sway, sway_rate))):
            # concrete inputs (checked above): a core without equinox errors (no host
            # callback, so the persistent compilation cache can keep it), raising here
            y, ok = _four_bar_ic(p, L, Ldot, sway, sway_rate, "host")
            if not bool(ok):
                raise RuntimeError(
                    f"FourBar.initial_state: no consistent configuration found (Newton on "
                    f"(2.1) failed) for L = {np.asarray(L)} m, sway = {np.asarray(sway)} rad")
            return y
        return _four_bar_ic(p, L, Ldot, sway, sway_rate, throw)


@eqx.filter_jit
def _four_bar_ic(params, L, Ldot, sway, sway_rate, throw):
    k3 = params.vertical_cable_projection(L)
    guess = jnp.stack([k3 * jnp.sin(sway), k3 * jnp.cos(sway) + params.cg_offset,
                       jnp.zeros_like(sway)])

    def residual(q, args):
        return jnp.concatenate([four_bar_constraint(q, L, params) / L,
                                (_sway_of_q(q, params) - sway)[None]])

    q, result = newton_solve(residual, guess, None)
    Jq = jax.jacfwd(lambda q_: four_bar_constraint(q_, L, params))(q)
    Js = jax.grad(lambda q_: _sway_of_q(q_, params))(q)
    A = jnp.concatenate([Jq, Js[None]], axis=0)
    b = jnp.stack([2.0 * L * Ldot, 2.0 * L * Ldot, sway_rate])
    qd = lx.linear_solve(lx.MatrixLinearOperator(A), b, lx.LU(), throw=False).value
    y = jnp.concatenate([q, qd])
    if throw == "host":  # concrete inputs, checked on the host: (y, Newton converged)
        return y, result == RESULTS.successful
    # a traced invalid input (cable length at or below |d - w| / 2, NaN, a bad field) is
    # named as such (issue 17: it used to surface as "Newton failed")
    checks = traced_checks(params, L, "FourBar.initial_state: L (the cable length)")
    checks += _traced_state_checks("FourBar.initial_state", Ldot=Ldot, sway=sway,
                                   sway_rate=sway_rate)
    checks += _traced_sway_check("FourBar.initial_state", params, sway)
    bads = [b for b, _ in checks]
    valid = jax.lax.stop_gradient(~jnp.any(jnp.stack(bads))) if bads else jnp.asarray(True)
    if throw:
        if checks:
            y = eqx.branched_error_if(y, ~valid, jnp.argmax(jnp.stack(bads)),
                                      [m for _, m in checks])
        y = result.error_if(y, valid & (result != RESULTS.successful))
    # throw=False: NaN for an invalid input or a failed solve (per lane under vmap), and a
    # NaN derivative there (poison_invalid), not the 0 of a plain where
    return poison_invalid(y, valid & (result == RESULTS.successful),
                          (params, L, Ldot, sway, sway_rate))


# ---------------------------------------------------------------- double pendulum
