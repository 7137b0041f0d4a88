"""Voltage shaping for fast switching of the micromirror (dissertation Chapter 10), and
N-step commands optimized by gradient through the simulation (beyond the dissertation).

**Energy-balance two-impulse shaper (Section 10.2).** To drive the mirror from rest at
x_0 = (theta_0, u_0) to the tilt theta_d with no residual vibration, apply V_1 on
[0, t_p) and V_2 afterwards:

- V_2 and u_d from the static solution (6.8) for theta_d (`target_voltage`);
- t_p, the peak time of the response to the step V_1, from d theta/dt (t_p) = 0 (10.5)
  with the first-order nonlinear (multiple-scales) solution (10.1)-(10.4);
- V_1 from the energy balance (10.9) at constant voltage V_1 between t = 0 and t_p:

      1/2 k11 theta_cr^2 (theta_d^2 - theta_0^2) + 1/2 k22 d^2 (u^2 - u_0^2)
      + 1/2 m22 d^2 (udot^2 - udot_0^2) - 1/2 m11 theta_cr^2 thetadot_0^2
      - M g d (u - u_0) + 1/2 V_1^2 (C(0) - C(t_p)) + EL = 0,

  with u, udot the deflection and its rate at t_p from (10.1) and the damping loss
  (10.8), **without** the printed factor 1/2 (seed erratum: the printed 1/2 contradicts
  the text's results): EL = int_0^t_p mu1 theta_cr^2 thetadot^2 + mu2 d^2 udot^2 dt.
  The gravity work -M g d (u - u_0) is not in (10.9); the lumped model (7.8) carries
  M g, so the balance of ITS energy needs it (it is ~1e-5 of the other terms).
  (10.9) is linear in V_1^2, so step 2 of the iteration is closed form; steps 3-6
  iterate (V_1 -> solution -> t_p -> u, udot, EL) to convergence.

**The first-order nonlinear solution.** (8.8)-(8.23) are printed with several garbled
coefficients; here the same multiple-scales analysis is done generically: about the
static equilibrium x_s(V_1), in mass-normalised modal coordinates q (x - x_s = Phi q,
Phi^T M Phi = I in the energy metric diag(theta_cr^2, d^2)),

    q_i'' + 2 zeta_i omega_i q_i' + omega_i^2 q_i = Q_ijk q_j q_k + C_ijkl q_j q_k q_l,

Q and C are the Taylor coefficients of the electrostatic forcing (autodiff). First order
(10.1): q_i = a_i e^{-zeta_i omega_i t} cos(omega_i t + beta_i(t)), and the phase follows
the modulation equations (10.2)-(10.3) with the non-resonant cubic coefficient

    beta_i' = -(1/(8 omega_i)) sum_m kappa_im a_m^2(t),

kappa_im being the coefficient of A_i |A_m|^2 e^{i omega_i T0} in the O(eps^3) secular
terms (cubic terms plus the quadratic terms through the O(eps^2) solution). It is
computed exactly by a discrete Fourier transform over the torus of the modal phases
(the secular terms are trigonometric polynomials of degree 3), which is what the
printed Lambda_14, Lambda_15, Lambda_24, Lambda_25 of (8.20)-(8.21) encode. Valid away
from the 2:1 internal resonance (the Chapter 10 design, l = 45 um, avoids it).
Modal damping is the diagonal of Phi^T C Phi (Rayleigh-like).

**Simulation.** `simulate_command` integrates the lumped model (7.8) with diffrax,
one segment per voltage level. Each segment is solved in a rescaled time
s in [0, 1] (t = t_k + s (t_{k+1} - t_k)), so the switching times enter the vector field
smoothly and `jax.grad` with respect to them is exact (a single solve with a step
function V(t) would give zero derivative with respect to the jump times).

**Optimized commands** (`optimize_command`): levels and switching times of an N-step
command (N = 2, 3, 4) minimise the residual vibration energy at the last switch (plus a
weight on the command duration), peak voltage bounded, by optax through a diffrax
simulation of the Galerkin ROM (default `ROM_MODES` = 3 odd torsion + 1 bending mode,
Kvaerno5: the higher torsion modes are ~2600 x faster than the first and only
quasi-statically excited, so the L-stable solver takes ~100 accuracy-bound steps where
Tsit5 takes ~11,000 stability-bound ones; final states agree to ~1e-7) or of the lumped
model; ``robust=True`` averages over perturbed parameter sets. Robustness of any
command over +-5 % thickness and gap is evaluated by vmap (`robustness`).

Time is nondimensional, t = tau / T (Section 5.3) unless a name ends in ``_s`` (seconds).
"""

from __future__ import annotations

import math
from typing import Literal, NamedTuple

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ..numerics import RESULTS, newton_solve, require_x64
from ..numerics._x64 import concrete_values
from . import electrostatics as es
from .lumped import LumpedMirror
from ._static_problem import (
    _arrays, _check_bool, _check_int, _check_real, _fold, _guard, _mask, _Static,
)
from .params import MirrorParams
from .statics import exact_pull_in

Method = Literal["energy-balance", "no-bending", "linear", "simulated"]


def _q_pair(quality_factor):
    if quality_factor is None:
        return jnp.array([jnp.inf, jnp.inf])
    q = jnp.broadcast_to(jnp.asarray(quality_factor, dtype=float), (2,))
    qc = concrete_values(q)
    if qc is not None and (np.any(np.isnan(qc)) or np.any(qc <= 0)):
        raise ValueError(f"quality_factor = {qc} is invalid: each Q must be > 0 "
                         "(None or inf for undamped)")
    return q


# --------------------------------------------------------------------------- statics
class Target(NamedTuple):
    """Static target: voltage V_2 [V] holding theta_d, with deflection u_d [1]."""

    voltage: Array
    theta: Array
    u: Array


def _target_core(params: MirrorParams, theta_d):
    # Given theta, (6.8) R_2 = 0 is one scalar equation for u (nu = theta / c_theta from
    # R_1): Newton, implicit gradients. Start at the gravity sag.
    alpha, beta, kappa, gn = params.alpha, params.beta, params.kappa, params.gravity_load

    def r(u, th):
        c_th, c_u = es.capacitance_gradient(th, u, alpha, beta)
        return th * c_u / (kappa * c_th) + gn - u

    u, res = newton_solve(r, jnp.asarray(gn, float) + 0.0 * theta_d, theta_d)
    c_th, _ = es.capacitance_gradient(theta_d, u, alpha, beta)
    nu = theta_d / c_th
    return Target(params.voltage_scale * jnp.sqrt(nu), theta_d, u), res


@eqx.filter_jit
def _target_checked(params: MirrorParams, theta_d):
    # The traced form of `_check_theta` (under jax.jit the eager check cannot run):
    # parameters, 0 <= theta_d < theta_p, and the Newton solve, raised through
    # equinox.error_if.
    params, bad = _guard(params, True)
    theta_p = jax.lax.stop_gradient(_fold(_Static.of(params, "small-angle")).x[0])
    ok = (theta_d >= 0) & (theta_d < theta_p)
    theta_d = eqx.error_if(theta_d, ~ok, "target_voltage: theta_d is outside the feasible "
                           "range 0 <= theta_d < theta_p (the static pull-in angle): no "
                           "stable equilibrium holds it")
    out, res = _target_core(params, jnp.where(ok, theta_d, 0.0))
    out = res.error_if(out, res != RESULTS.successful)
    return _mask(out, bad | ~ok)


def target_voltage(params: MirrorParams, theta_d) -> Target:
    """Static voltage V_2 [V] and deflection u_d that hold the nondimensional tilt
    theta_d (6.8). Valid range 0 <= theta_d < theta_p (the pull-in angle); outside it
    a `ValueError` names the value and the range (under `jax.jit`, an error raised
    through `equinox.error_if`)."""
    require_x64("mirror.target_voltage")
    _check_theta(params, theta_d)
    return _target_checked(_arrays(params), jnp.asarray(theta_d, float))


def _check_theta(params, theta_d, what="theta_d"):
    th = concrete_values(theta_d)
    if th is None:
        return
    pi = exact_pull_in(params)
    tp = float(pi.theta)
    if not np.all(np.isfinite(th)) or np.any(th < 0) or np.any(th >= tp):
        raise ValueError(
            f"{what} = {th} is outside the feasible range 0 <= {what} < theta_p = {tp:.6g} "
            f"(the static pull-in angle, {float(pi.angle):.6g} rad, at V_p = "
            f"{float(pi.voltage):.6g} V): no stable equilibrium holds it")


# ----------------------------------------------------- first-order nonlinear solution
class ModalExpansion(eqx.Module):
    """Multiple-scales data about the equilibrium x_s at voltage V (see module doc).

    `x_s` (theta_s, u_s); `omega` linear frequencies [1/T]; `phi` mode shapes (columns,
    mass-normalised in the energy metric); `zeta` modal damping ratios; `kappa`
    (n, n) non-resonant cubic coefficients (beta_i' = -sum_m kappa_im a_m^2 / (8 omega_i)).
    """

    x_s: Array
    omega: Array
    phi: Array
    zeta: Array
    kappa: Array


def _torus_kappa(omega, Qt, Ct, n_grid: int = 8):
    """kappa_im from the O(eps^3) secular terms, by a DFT over the modal phases."""
    n = omega.shape[0]
    ph = 2.0 * math.pi * jnp.arange(n_grid) / n_grid
    grids = jnp.stack(jnp.meshgrid(*([ph] * n), indexing="ij"), axis=-1).reshape(-1, n)

    def coef(A):  # A: real amplitudes; returns coefficient of e^{i phi_i} in NL_i
        def nl(phis):
            e = jnp.exp(1j * phis)
            q0 = 2.0 * jnp.real(A * e)
            # O(eps^2) particular solution (non-resonant): sum and difference tones.
            wj, wk = omega[:, None], omega[None, :]
            Ajk = A[:, None] * A[None, :]
            esum = e[:, None] * e[None, :]
            edif = e[:, None] * jnp.conj(e)[None, :]
            den_s = omega[:, None, None] ** 2 - (wj + wk)[None] ** 2
            den_d = omega[:, None, None] ** 2 - (wj - wk)[None] ** 2
            # q0_j q0_k = 2 Re(A_j A_k e_j e_k) + 2 Re(A_j conj(A_k) e_j conj(e_k)).
            q1 = 2.0 * jnp.real(jnp.sum(Qt * (Ajk * esum)[None] / den_s, axis=(1, 2))
                                + jnp.sum(Qt * (Ajk * edif)[None] / den_d, axis=(1, 2)))
            quad = 2.0 * jnp.einsum("ijk,j,k->i", Qt, q0, q1)
            cub = jnp.einsum("ijkl,j,k,l->i", Ct, q0, q0, q0)
            return (quad + cub) * jnp.exp(-1j * phis)

        vals = jax.vmap(nl)(grids)
        return jnp.real(jnp.mean(vals, axis=0))

    eye = jnp.eye(n)
    self_coef = jax.vmap(lambda i: coef(eye[i])[i])(jnp.arange(n))

    def pair(i, m):
        c = coef(eye[i] + eye[m])[i]
        return jnp.where(i == m, self_coef[i], c - self_coef[i])

    idx = jnp.arange(n)
    return jax.vmap(lambda i: jax.vmap(lambda m: pair(i, m))(idx))(idx)


def modal_expansion(model: LumpedMirror, voltage, x_s) -> ModalExpansion:
    """Linear modes and the non-resonant cubic coefficients about x_s at ``voltage``."""
    w = model.metric
    mass = w * model.mass
    keff = w[:, None] * model.effective_stiffness(x_s, voltage)
    keff = 0.5 * (keff + keff.T)
    ms = 1.0 / jnp.sqrt(mass)
    lam, vec = jnp.linalg.eigh(ms[:, None] * keff * ms[None, :])
    phi = ms[:, None] * vec  # Phi^T M Phi = I
    # Fix the sign: positive theta (resp. u) component on the diagonal mode.
    phi = phi * jnp.sign(jnp.diag(phi))[None, :]
    omega = jnp.sqrt(jnp.maximum(lam, 0.0))
    cmodal = phi.T @ jnp.diag(w * model.damping) @ phi
    zeta = jnp.diag(cmodal) / (2.0 * omega)
    f0 = model.forcing(x_s, voltage)

    def g(q):  # modal nonlinear forcing, less its linear part
        return phi.T @ (w * (model.forcing(x_s + phi @ q, voltage) - f0))

    z = jnp.zeros(2)
    Qt = 0.5 * jax.hessian(g)(z)
    Ct = jax.jacfwd(jax.jacfwd(jax.jacfwd(g)))(z) / 6.0
    kappa = _torus_kappa(omega, Qt, Ct)
    return ModalExpansion(x_s=x_s, omega=omega, phi=phi, zeta=zeta, kappa=kappa)


def _approx_solution(me: ModalExpansion, x0, v0, nonlinear=1.0):
    """theta(t), u(t) (10.1) with (10.3) from the state (x0, v0) at t = 0; returns f(t)."""
    pinv = jnp.linalg.inv(me.phi)
    q0 = pinv @ (x0 - me.x_s)
    qd0 = pinv @ v0
    om, ze = me.omega, me.zeta
    acos = q0
    asin = -(qd0 + ze * om * q0) / om
    a0 = jnp.sqrt(acos**2 + asin**2)
    b0 = jnp.arctan2(asin, acos)
    kap = me.kappa * nonlinear

    def x_of_t(t):
        decay = jnp.exp(-ze * om * t)
        rate = 2.0 * ze * om
        integ = jnp.where(rate > 0, -jnp.expm1(-rate * t) / jnp.where(rate > 0, rate, 1.0), t)
        beta = b0 - (kap @ (a0**2 * integ)) / (8.0 * om)
        q = a0 * decay * jnp.cos(om * t + beta)
        return me.x_s + me.phi @ q

    return x_of_t


def _peak_time(x_of_t, omega1, direction, n_scan: int = 400):
    """First zero of d theta/dt after the quarter period (10.5): the nonzero minimal
    peak time. Scan for the sign change, then bisection."""
    dth = lambda t: direction * jax.jvp(lambda s: x_of_t(s)[0], (t,), (jnp.ones_like(t),))[1]
    return _first_sign_change(dth, 0.5 * math.pi / omega1, 2.5 * math.pi / omega1, n_scan)


def _first_sign_change(dth, t_lo, span, n_scan: int = 400):
    """First t in [t_lo, t_lo + span] where dth turns <= 0: scan, then 60 bisections.
    Returns (t, found); vmappable and loop-free in Python."""
    ts = t_lo + jnp.linspace(0.0, 1.0, n_scan) * span
    d = jax.vmap(dth)(ts)
    neg = d <= 0
    k = jnp.argmax(neg)
    found = jnp.any(neg) & (k > 0)
    lo, hi = ts[jnp.maximum(k - 1, 0)], ts[k]

    def bis(_, lh):
        a, b = lh
        m = 0.5 * (a + b)
        pos = dth(m) > 0
        return jnp.where(pos, m, a), jnp.where(pos, b, m)

    lo, hi = jax.lax.fori_loop(0, 60, bis, (lo, hi))
    return 0.5 * (lo + hi), found


def _step_voltage(model: LumpedMirror, target: Target, x0, v0, state, bend_w):
    """(V_1, V_1^2) of the energy balance of Section 10.2 for the state (u, udot, EL) at
    the peak: mechanical + bending (weighted by ``bend_w``) + dissipated = V_1^2 dC / 2."""
    p = model.params
    u_p, ud_p, el = state
    tc2, d2 = p.theta_cr**2, p.gap**2
    k11, k22 = model.stiffness
    m11, m22 = model.mass
    th_d = target.theta
    mech = 0.5 * k11 * tc2 * (th_d**2 - x0[0] ** 2) - 0.5 * m11 * tc2 * v0[0] ** 2
    bend = (0.5 * k22 * d2 * (u_p**2 - x0[1] ** 2) + 0.5 * m22 * d2 * (ud_p**2 - v0[1] ** 2)
            - p.mirror_mass * p.gravity * p.gap * (u_p - x0[1]))
    dC = es.capacitance(p, th_d, u_p) - es.capacitance(p, x0[0], x0[1])
    v1_sq = (mech + bend_w * bend + el) / (0.5 * dC)
    return jnp.sqrt(jnp.maximum(v1_sq, 0.0)), v1_sq


def _eb_step(model: LumpedMirror, target: Target, x0, v0, state, weights):
    """One pass of the iteration of Section 10.2: (u, udot, EL) -> V_1 -> t_p, u, udot, EL."""
    p = model.params
    tc2, d2 = p.theta_cr**2, p.gap**2
    th_d = target.theta
    bend_w, nl_w, el_w = weights  # traced flags: one compilation serves every method
    v1, v1_sq = _step_voltage(model, target, x0, v0, state, bend_w)
    # The equilibrium at V_1 lies between the start and the target (midway for a
    # linear system): Newton from the midpoint stays on the stable branch.
    guess = 0.5 * (x0 + jnp.stack([th_d, target.u]))
    eq = _equilibrium_at(p, v1, guess)
    me = modal_expansion(model, v1, eq)
    xt = _approx_solution(me, x0, v0, nonlinear=nl_w)
    direction = jnp.sign(th_d - x0[0])
    tp, found = _peak_time(xt, me.omega[0], direction)
    xp = xt(tp)
    vp = jax.jvp(xt, (tp,), (jnp.ones_like(tp),))[1]
    # EL (10.8, corrected: no factor 1/2), Gauss-Legendre on [0, t_p].
    gx, gw = np.polynomial.legendre.leggauss(64)
    tq = 0.5 * tp * (jnp.asarray(gx) + 1.0)
    vel = jax.vmap(lambda t: jax.jvp(xt, (t,), (jnp.ones_like(t),))[1])(tq)
    mu = model.damping
    power = mu[0] * tc2 * vel[:, 0] ** 2 + mu[1] * d2 * vel[:, 1] ** 2
    el_new = el_w * 0.5 * tp * jnp.sum(jnp.asarray(gw) * power)
    return (xp[1], vp[1], el_new), v1, v1_sq, tp, found


def _rest(p: MirrorParams):
    """Equilibrium at V = 0: theta = 0, u = g_n (the gravity sag), exactly."""
    return jnp.stack([jnp.zeros_like(p.gravity_load), p.gravity_load])


def _equilibrium_at(p: MirrorParams, voltage, guess=None):
    """Stable equilibrium (6.8) at ``voltage`` [V] (below pull-in): with ``guess``,
    Newton from it (cheap; the caller knows a point on the stable branch nearby),
    else `static_equilibrium` (bracketed on the branch)."""
    if guess is None:
        from .statics import static_equilibrium

        eq = static_equilibrium(p, voltage, throw=False)
        return jnp.stack([eq.theta, eq.u])
    nu = (voltage / p.voltage_scale) ** 2

    def r(x, nu):
        c_th, c_u = es.capacitance_gradient(x[0], x[1], p.alpha, p.beta)
        return jnp.stack([nu * c_th - x[0], nu * c_u / p.kappa + p.gravity_load - x[1]])

    x, _ = newton_solve(r, jax.lax.stop_gradient(guess), nu)
    return x


def _eb_step_sim(model: LumpedMirror, target: Target, x0, v0, state, weights):
    """The same pass with the first-order solution replaced by the lumped model itself
    (diagnosis, method ``"simulated"``): t_p is the first turning point of theta in a
    diffrax simulation of the step V_1, and u, udot, EL are read from it (EL integrated
    alongside the state). It isolates the error of the first-order solution (10.1)."""
    p = model.params
    _, _, el_w = weights
    tc2, d2 = p.theta_cr**2, p.gap**2
    th_d = target.theta
    # V_1 from the balance exactly as `_eb_step` (same formula, same state; the bending
    # terms always included).
    v1, v1_sq = _step_voltage(model, target, x0, v0, state, 1.0)
    mu = model.damping

    def field(t, y, args):
        dy = model.vector_field(t, y[:4], lambda _: v1)
        power = mu[0] * tc2 * y[2] ** 2 + mu[1] * d2 * y[3] ** 2
        return jnp.concatenate([dy, power[None]])

    guess = 0.5 * (x0 + jnp.stack([th_d, target.u]))
    w1 = model.frequencies_at(_equilibrium_at(p, v1, guess), v1)[0]
    t_hi = 3.0 * math.pi / w1
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(field), diffrax.Tsit5(), 0.0, t_hi, 0.1, jnp.concatenate(
            [x0, v0, jnp.zeros(1)]), saveat=diffrax.SaveAt(dense=True),
        stepsize_controller=diffrax.PIDController(rtol=1e-10, atol=1e-13), max_steps=16384)
    direction = jnp.sign(th_d - x0[0])
    dth = lambda t: direction * sol.evaluate(t)[2]
    tp, found = _first_sign_change(dth, 0.5 * math.pi / w1, 2.4 * math.pi / w1, 400)
    yp = sol.evaluate(tp)
    return (yp[1], yp[3], el_w * yp[4]), v1, v1_sq, tp, found


_eb_step_jit = eqx.filter_jit(_eb_step)
_eb_step_sim_jit = eqx.filter_jit(_eb_step_sim)


# ------------------------------------------------------------------------ simulation
class Response(NamedTuple):
    """Simulated response: ``t`` [1/T units, nondimensional], ``theta``, ``u`` [1],
    ``voltage`` [V] at each saved time, ``collapsed`` (pull-in reached)."""

    t: Array
    theta: Array
    u: Array
    theta_dot: Array
    u_dot: Array
    voltage: Array
    collapsed: Array


def _segments_solve(model, levels, durations, y0, n_save: int, rtol: float, atol: float,
                    touch_event: bool = True, *, solver=None, dt0: float = 0.02,
                    max_steps: int = 16384, mirror_state=None):
    """Piecewise-constant voltage command, one diffrax solve per level in rescaled time
    s in [0, 1] (so the switching times enter smoothly), scanned over the levels. Shared by
    the lumped model and the ROM (``mirror_state(y) -> (theta, u)``, default y[0], y[1];
    ``solver`` default Tsit5). A run is dead after a touchdown event or a failed solve."""
    p = model.params
    s_grid = jnp.linspace(0.0, 1.0, n_save)
    solver = diffrax.Tsit5() if solver is None else solver
    mirror_state = (lambda y: (y[0], y[1])) if mirror_state is None else mirror_state

    def field(s, y, args):
        v, dur = args
        return dur * model.vector_field(s, y, lambda _: v)

    def touch(t, y, args, **kw):  # edge of the mirror at 97 % of the electrode's reach
        th, u = mirror_state(y)
        return p.beta * th / (1.0 - u) > 0.97

    term = diffrax.ODETerm(field)

    def seg(carry, vd):
        y, dead = carry
        v, dur = vd
        dur = jnp.where(dead, 0.0, dur)
        sol = diffrax.diffeqsolve(
            term, solver, 0.0, 1.0, dt0, y, args=(v, dur),
            saveat=diffrax.SaveAt(ts=s_grid, t1=True),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            # Without the event (optimization: cheaper to compile) a pull-in shows up as
            # a failed or non-finite solve, which marks the run dead just the same.
            event=diffrax.Event(touch) if touch_event else None, max_steps=max_steps,
            throw=False)
        ys = sol.ys
        y_end = ys[-1]
        ok = jnp.all(jnp.isfinite(y_end)) & (sol.result == diffrax.RESULTS.successful)
        dead_new = dead | ~ok
        y_next = jnp.where(dead_new, y, y_end)
        # Keep the trajectory up to the touchdown event (diffrax fills later saves with
        # inf); segments after a collapse are NaN.
        ys_out = jnp.where(jnp.isfinite(ys[:-1]) & ~dead, ys[:-1], jnp.nan)
        return (y_next, dead_new), (ys_out, y_end)

    (y_last, dead), (ys, ends) = jax.lax.scan(seg, (y0, jnp.asarray(False)),
                                              (levels, durations))
    return ys, ends, dead, s_grid


@eqx.filter_jit
def _simulate_core(model, levels, t_switch, t_end, y0, n_save, rtol, atol):
    starts = jnp.concatenate([jnp.zeros(1), t_switch])
    stops = jnp.concatenate([t_switch, t_end[None]])
    durations = jnp.maximum(stops - starts, 0.0)
    ys, ends, dead, s = _segments_solve(model, levels, durations, y0, n_save, rtol, atol)
    t = starts[:, None] + s[None, :] * durations[:, None]
    v = jnp.broadcast_to(levels[:, None], t.shape)
    return t.ravel(), ys.reshape(-1, 4), v.ravel(), dead, ends


def simulate_command(params: MirrorParams, levels, switch_times, *, t_end, quality_factor=None,
                     x0=None, v0=None, n_save: int = 200, rtol: float = 1e-9,
                     atol: float = 1e-11) -> Response:
    """Lumped-model (7.8) response to the piecewise-constant command V = levels[k] on
    [switch_times[k-1], switch_times[k]) (``switch_times`` excludes t = 0; nondim.),
    from the state (x0, v0) (default: rest at the V = 0 equilibrium) until ``t_end``."""
    require_x64("mirror.simulate_command")
    levels = jnp.asarray(levels, float)
    ts = jnp.asarray(switch_times, float).reshape(-1)
    _check_levels(levels)
    _check_int("n_save", n_save, 2, 1_000_000)
    _check_real("rtol", rtol, 0.0, 1.0, lo_open=True, hi_open=True)
    _check_real("atol", atol, 0.0, 1.0, lo_open=True, hi_open=True)
    _check_real("t_end", t_end, 0.0, np.inf, lo_open=True, hi_open=True)
    if levels.ndim != 1 or not 1 <= levels.shape[0] <= 10_000:
        raise ValueError(f"levels: expected a 1-D array of 1 to 10000 voltage levels, got "
                         f"shape {levels.shape}")
    tc = concrete_values(ts)
    if tc is not None and not (np.all(np.isfinite(tc)) and np.all(tc > 0)
                               and np.all(np.diff(tc) >= 0)):
        raise ValueError(f"switch_times = {tc} are invalid: finite, > 0 and nondecreasing "
                         "(nondimensional time, t = 0 excluded)")
    if levels.shape[0] != ts.shape[0] + 1:
        raise ValueError(f"levels has {levels.shape[0]} entries: it must have one more than "
                         f"switch_times ({ts.shape[0]})")
    model = LumpedMirror(_arrays(params), _q_pair(quality_factor))
    if x0 is None:
        x0 = _rest(model.params)
    if v0 is None:
        v0 = jnp.zeros(2)
    y0 = jnp.concatenate([jnp.asarray(x0, float), jnp.asarray(v0, float)])
    lv, sw = _pad(np.asarray(levels), np.asarray(ts))  # one compilation for 1-4 levels
    t, ys, v, dead, _ = _simulate_core(model, jnp.asarray(lv), jnp.asarray(sw),
                                       jnp.asarray(t_end, float), y0, n_save, rtol, atol)
    return Response(t, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], v, dead)


def _check_levels(levels):
    lv = concrete_values(levels)
    if lv is not None and (not np.all(np.isfinite(lv)) or np.any(lv < 0)):
        raise ValueError(f"voltage levels = {lv} V are invalid: each level must be finite "
                         "and >= 0 V")


class Metrics(NamedTuple):
    """Response metrics of a switching manoeuvre from theta_0 to theta_d.

    - `overshoot`: M_p = max excursion beyond theta_d over |theta_d - theta_0| [%]
      (inf when the mirror pulls in).
    - `settling_time`: first time after which |theta - theta_d| <= band |theta_d - theta_0|
      [nondim., units of T]; `settling_time_s` the same in seconds; `band` the band [1].
    - `residual_amplitude`: max |theta - theta_d| after the last switch [1, nondim.].
    - `residual_energy`: vibration energy left at the last switch [J] (see
      `residual_energy`), `collapsed`: the mirror pulled in.
    """

    overshoot: float
    settling_time: float
    settling_time_s: float
    band: float
    residual_amplitude: float
    residual_energy: float
    collapsed: bool


def response_metrics(resp: Response, theta_0, theta_d, t_last, time_scale, *,
                     band: float = 0.02, residual_energy: float = float("nan")) -> Metrics:
    """Overshoot, settling time to ``band`` and residual amplitude of a `Response`."""
    t = np.asarray(resp.t)
    th = np.asarray(resp.theta)
    if bool(resp.collapsed) or not np.all(np.isfinite(th)):
        return Metrics(float("inf"), float("inf"), float("inf"), band, float("inf"),
                       float("inf"), True)
    span = abs(theta_d - theta_0)
    sgn = np.sign(theta_d - theta_0)
    over = max(0.0, float(np.max(sgn * (th - theta_d)))) / span * 100.0
    err = np.abs(th - theta_d)
    outside = np.nonzero(err > band * span)[0]
    if outside.size == 0:
        ts = 0.0
    elif outside[-1] == t.size - 1:
        ts = float("inf")
    else:
        ts = float(t[outside[-1] + 1])
    after = t >= t_last - 1e-12
    resid = float(np.max(err[after])) if after.any() else float("nan")
    return Metrics(over, ts, ts * float(time_scale), band, resid, float(residual_energy),
                   False)


def _hamiltonian(model: LumpedMirror, y, voltage):
    """Total energy [J] of the lumped model at constant voltage (conserved undamped)."""
    p = model.params
    w = model.metric
    x, v = y[:2], y[2:]
    mech = 0.5 * jnp.sum(w * (model.mass * v**2 + model.stiffness * x**2))
    return (mech + es.energy(p, x[0], x[1], voltage)
            - p.mirror_mass * p.gravity * p.gap * x[1])


def residual_energy(model: LumpedMirror, y, voltage, x_eq):
    """Residual vibration energy [J] about the equilibrium x_eq at the final level:
    H(y) - H(x_eq, 0) (nonlinear; >= 0 near a stable equilibrium)."""
    yeq = jnp.concatenate([x_eq, jnp.zeros(2)])
    return _hamiltonian(model, y, voltage) - _hamiltonian(model, yeq, voltage)


# -------------------------------------------------------------------------- shaper
class ShapedCommand(NamedTuple):
    """A shaped voltage command (Fig. 10.1) and its simulated performance.

    - `voltages` [V]: the levels, V_1 then V_2 (N levels for optimized commands).
    - `times`: switching times, nondimensional (units of T): times[0] = 0 (V_1 applied),
      times[k] the switch to level k+1; `times_s` the same in seconds.
    - `v1_history` [V]: V_1 per iteration (Fig. 10.3c); `tp_history` t_p per iteration;
      `el_history` [J] damping loss per iteration.
    - `theta_d`, `u_d`: target tilt and its static deflection; `theta_0`, `u_0` start.
    - `method`, `quality_factor`; `converged` (bool), `iterations`.
    - `metrics`: `Metrics` of the lumped-model simulation of the shaped command;
      `unshaped`: the same for the single step to V_2.
    """

    voltages: np.ndarray
    times: np.ndarray
    times_s: np.ndarray
    v1_history: np.ndarray
    tp_history: np.ndarray
    el_history: np.ndarray
    theta_d: float
    u_d: float
    theta_0: float
    u_0: float
    method: str
    quality_factor: object
    converged: bool
    iterations: int
    metrics: Metrics | None
    unshaped: Metrics | None


def shape_voltage(params: MirrorParams, theta_d, *, quality_factor=None,
                  method: Method = "energy-balance", x0=None, v0=None,
                  max_iter: int = 40, tol: float = 1e-10, simulate: bool = True,
                  band: float = 0.02, periods: float = 8.0,
                  damping_loss_factor: float = 1.0) -> ShapedCommand:
    """Two-impulse shaper of Section 10.2 driving the mirror to theta_d (nondim.).

    - `quality_factor`: None (undamped, Section 10.2.1), Q (both modes, Section 10.2.2)
      or a pair (Q_torsion, Q_bending), e.g. (5, inf) for damping on torsion only.
    - `method`: ``"energy-balance"`` (10.7)/(10.9) with the bending energy;
      ``"no-bending"`` drops the bending terms from the balance (Fig. 10.4's erroneous
      design); ``"linear"`` uses the linear solution (no phase modulation) for t_p;
      ``"simulated"`` (diagnosis) takes t_p, u(t_p), udot(t_p) and EL from a simulation
      of the lumped model instead of the first-order solution (10.1).
    - `x0`, `v0`: initial state (theta, u) and rates; default rest at V = 0. For
      successive switching pass the previous target (theta_d, u_d).
    - `simulate`: simulate the shaped and unshaped commands on the lumped model for
      `periods` linear periods after t_p and report `Metrics` (band: settling band as a
      fraction of the step).

    - `damping_loss_factor`: multiplies EL (10.8). 1 (default) is the seed's corrected
      (10.8) without the printed 1/2; 0.5 is (10.8) as printed (diagnosis of Fig. 10.5).

    The iteration starts with u = u_0, udot = 0, EL = 0 (step 1) and stops when V_1
    changes by less than ``tol`` relative, or after ``max_iter`` passes.
    """
    require_x64("mirror.shape_voltage")
    if method not in ("energy-balance", "no-bending", "linear", "simulated"):
        raise ValueError(f"method={method!r}: valid values are 'energy-balance', "
                         "'no-bending', 'linear', 'simulated' (optimized commands: "
                         "optimize_command)")
    _check_int("max_iter", max_iter, 1, 10_000)
    _check_real("tol", tol, 0.0, 1.0, lo_open=True, hi_open=True)
    _check_real("band", band, 0.0, 1.0, lo_open=True, hi_open=True)
    _check_real("periods", periods, 0.0, 1000.0, lo_open=True)
    _check_real("damping_loss_factor", damping_loss_factor, 0.0, 10.0)
    _check_bool("simulate", simulate)
    params = _arrays(params)
    _check_theta(params, theta_d)
    q = _q_pair(quality_factor)
    model = LumpedMirror(params, q)
    target = target_voltage(params, theta_d)
    if x0 is None:
        x0 = _rest(params)
    x0 = jnp.asarray(x0, float)
    v0 = jnp.zeros(2) if v0 is None else jnp.asarray(v0, float)
    for name, x in (("x0", x0), ("v0", v0)):
        xc = concrete_values(x)
        if x.shape != (2,) or (xc is not None and not np.all(np.isfinite(xc))):
            raise ValueError(f"{name} = {x!r} is invalid: a finite (theta, u) pair "
                             "(nondimensional), shape (2,)")
    if abs(float(x0[0]) - float(theta_d)) < 1e-9:
        raise ValueError(f"theta_d = {theta_d} equals the initial tilt theta_0 = "
                         f"{float(x0[0])}: nothing to switch")
    state = (x0[1], v0[1], jnp.asarray(0.0))
    weights = (jnp.asarray(0.0 if method == "no-bending" else 1.0),
               jnp.asarray(0.0 if method == "linear" else 1.0),
               jnp.asarray(float(damping_loss_factor)))
    hist_v, hist_t, hist_el = [], [], []
    converged = False
    for it in range(max_iter):
        step = _eb_step_sim_jit if method == "simulated" else _eb_step_jit
        state, v1, v1_sq, tp, found = step(model, target, x0, v0, state, weights)
        if float(v1_sq) <= 0:
            raise ValueError(
                f"theta_d = {theta_d}: the energy balance (10.9) gives V_1^2 = "
                f"{float(v1_sq):.4g} V^2 <= 0 (the damping loss exceeds the available "
                "energy change); no two-impulse shaper from this initial state")
        if not bool(found):
            raise RuntimeError(f"theta_d = {theta_d}: no peak time found for V_1 = "
                               f"{float(v1):.6g} V (the first-order solution has no "
                               "turning point within 1.5 periods)")
        hist_v.append(float(v1))
        hist_t.append(float(tp))
        hist_el.append(float(state[2]))
        if it > 0 and abs(hist_v[-1] - hist_v[-2]) <= tol * abs(hist_v[-1]):
            converged = True
            break
    T = float(params.time_scale)
    voltages = np.array([hist_v[-1], float(target.voltage)])
    times = np.array([0.0, hist_t[-1]])
    metrics = unshaped = None
    if simulate:
        w1 = float(LumpedMirror(params).frequencies_at(
            jnp.stack([target.theta, target.u]), target.voltage)[0])
        t_end = times[1] + periods * 2 * math.pi / w1
        metrics, unshaped = _evaluate(model, voltages, times[1:], t_end, x0, v0,
                                      target, T, band)
    return ShapedCommand(voltages, times, times * T, np.array(hist_v), np.array(hist_t),
                         np.array(hist_el), float(theta_d), float(target.u), float(x0[0]),
                         float(x0[1]), method, quality_factor, converged, len(hist_v),
                         metrics, unshaped)


def _evaluate(model, voltages, switch, t_end, x0, v0, target, T, band, n_save=400):
    """Metrics of a command and of the unshaped step to the final level."""
    y0 = jnp.concatenate([x0, v0])
    xd = jnp.stack([target.theta, target.u])
    out = []
    for lv, sw in ((voltages, switch), (voltages[-1:], np.zeros(0))):
        # Padded with zero-length leading segments: the shaped and the unshaped command
        # share one compilation (ends[-2] is then y0 for the unshaped step).
        lvp, swp = _pad(lv, sw)
        t, ys, v, dead, ends = _simulate_core(model, jnp.asarray(lvp), jnp.asarray(swp),
                                              jnp.asarray(t_end, float), y0, n_save,
                                              1e-9, 1e-11)
        y_last = ends[-2]
        er = float(residual_energy(model, y_last, lv[-1], xd)) if not bool(dead) else math.inf
        resp = Response(t, ys[:, 0], ys[:, 1], ys[:, 2], ys[:, 3], v, dead)
        out.append(response_metrics(resp, float(x0[0]), float(target.theta),
                                    float(sw[-1]) if len(sw) else 0.0, T, band=band,
                                    residual_energy=er))
    return out[0], out[1]


def shaped_response(params, cmd: ShapedCommand, *, t_end, quality_factor=None,
                    n_save: int = 300) -> Response:
    """Lumped-model response to a `ShapedCommand` (from its initial state)."""
    return simulate_command(params, cmd.voltages, cmd.times[1:], t_end=t_end,
                            quality_factor=quality_factor,
                            x0=jnp.array([cmd.theta_0, cmd.u_0]), n_save=n_save)


# ------------------------------------------------------------- optimized commands
#: ROM used by the optimization through the simulation: odd torsion modes i = 1, 3, 5 and
#: the first symmetric bending mode. Its fastest mode (torsion i = 5, omega ~ 13.6 / T at
#: 0 V for the Chapter 10 mirror) is ~2600 x omega_1, so an explicit solver needs ~4 steps
#: per T; the text's 9 + 3 (omega_max ~ 50 / T) would need ~4 x more steps per gradient.
ROM_MODES = (3, 1)

#: Most levels an optimized command has (N = 2, 3, 4); commands are padded to this many
#: levels with zero-length segments so that every N shares one compiled objective.
_MAX_LEVELS = 4

Model = Literal["lumped", "rom"]


class OptimizedCommand(NamedTuple):
    """An N-step command optimized through the simulation.

    `voltages` [V] (N levels, the last holds theta_d statically on the model used),
    `times` (N, nondim.; times[0] = 0), `times_s` [s], `history` (objective per step),
    `residual_energy` at the last switch (nominal parameters; [J] for the lumped model,
    ROM energy units (nondimensional, (5.26)) for the ROM), `v_max` [V] the peak bound,
    `robust`, `model` ("lumped" | "rom"), `rom_modes` (odd torsion, bending) or None,
    `residual_relative`: residual energy over the torsional strain energy of the target
    equilibrium (1/2 k11 theta_cr^2 theta_d^2 lumped; sum Lambda_i p_i^2 ROM),
    `gradient_check`: with ``check_gradient=True``, (kind, slot, AD, FD, rel. error) per
    optimization variable at the start.
    """

    voltages: np.ndarray
    times: np.ndarray
    times_s: np.ndarray
    history: np.ndarray
    residual_energy: float
    v_max: float
    robust: bool
    model: str = "lumped"
    rom_modes: tuple | None = None
    residual_relative: float = float("nan")
    gradient_check: list | None = None


def _perturbed(params: MirrorParams, rel: float, n: int = 3):
    """Parameter sets with beam thickness and gap scaled by 1 + {-rel, 0, rel} (n x n
    grid, stacked for vmap)."""
    f = jnp.linspace(-rel, rel, n) if n > 1 else jnp.zeros(1)
    fh, fd = [a.ravel() for a in jnp.meshgrid(f, f, indexing="ij")]
    base = _arrays(params)
    m = fh.shape[0]
    # Every leaf batched (vmap maps all of them).
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (m,) + jnp.shape(x)), base)
    return eqx.tree_at(lambda p: (p.beam_thickness, p.gap), batch,
                       (base.beam_thickness * (1 + fh), base.gap * (1 + fd)))


def _model(params, q):
    # LumpedMirror.__init__ validates Q with a Python bool, which fails on a tracer
    # inside jit; build it from a concrete template and swap the leaves in instead.
    with jax.ensure_compile_time_eval():
        template = LumpedMirror(MirrorParams.table_6_1(), 1.0)
    return eqx.tree_at(lambda m: (m.params, m.quality_factor), template, (params, q))


def _durations(t_sw):
    starts = jnp.concatenate([jnp.zeros(1), t_sw[:-1]])
    return jnp.maximum(t_sw - starts, 0.0)


def _command_residual(params, q, levels, switch_s, x_guess):
    """Residual energy [J] at the last switch for a command whose switch times are in
    SECONDS (so perturbed parameters, with another time scale T, see the same physical
    command); relative to the equilibrium of ``params`` at the final level."""
    model = _model(params, q)
    x0 = _rest(params)
    y0 = jnp.concatenate([x0, jnp.zeros(2)])
    dur = _durations(switch_s / params.time_scale)
    _, ends, dead, _ = _segments_solve(model, levels[:-1], dur, y0, 2, 1e-9, 1e-11,
                                       touch_event=False)
    xe = _equilibrium_at(params, levels[-1], x_guess)
    e = residual_energy(model, ends[-1], levels[-1], xe)
    return jnp.where(dead, 1e3 * jnp.abs(e) + 1.0, e)


# ---- the same through the Galerkin ROM (jaxshape.mirror.rom)
def _rom_model(params, modes, zeta):
    from .rom import galerkin_model

    return galerkin_model(params, modes[0], modes[1], quality_factor=zeta)


def _rom_zeta(quality_factor):
    if quality_factor is None:
        return None
    q = float(np.asarray(quality_factor))  # one Q for every ROM mode
    if not q > 0:
        raise ValueError(f"quality_factor = {q} is invalid: must be > 0 (None: undamped)")
    return q  # (the ROM's quality factor: galerkin_model takes Q)


def _rom_hamiltonian(model, y, voltage):
    """Energy of the ROM at constant voltage: 1/2 xdot^T M xdot + Pi(x) (M = 2 M_L of
    `jaxshape.mirror.rom`, conserved when undamped; nondimensional units of (5.26))."""
    n = model.size
    x, v = y[:n], y[n:]
    return 0.5 * v @ (model.mass @ v) + model.potential(x, model.gamma_6(voltage))


def _rom_equilibrium(model, voltage, guess):
    """ROM equilibrium grad Pi = 0 at ``voltage`` by Newton from a nearby ``guess``
    (implicit gradients with respect to the voltage and the parameters)."""
    x, _ = newton_solve(lambda x, a: a[0].residual(x, a[1]), jax.lax.stop_gradient(guess),
                        (model, model.gamma_6(voltage)))
    return x


def _rom_segments(model, levels, durations, y0, rtol=1e-8, atol=1e-10,
                  max_steps: int = 8192, solver=None):
    """Final state after the piecewise-constant segments (rescaled time per segment, as
    `_segments_solve`); no touchdown event (a collapse shows as a failed solve)."""

    def field(s, y, args):
        v, dur = args
        return dur * model.vector_field(s, y, lambda _: v)

    term = diffrax.ODETerm(field)

    def seg(carry, vd):
        y, dead = carry
        v, dur = vd
        dur = jnp.where(dead, 0.0, dur)
        sol = diffrax.diffeqsolve(
            term, diffrax.Tsit5() if solver is None else solver, 0.0, 1.0, 1e-3, y,
            args=(v, dur), saveat=diffrax.SaveAt(t1=True),
            stepsize_controller=diffrax.PIDController(rtol=rtol, atol=atol),
            max_steps=max_steps, throw=False,
            # Store every step for the reverse pass (8192 x 2 n floats is small): the
            # default binomial checkpointing recomputes the ~3000 stiff steps of a
            # segment several times, ~5 x the cost of one gradient here (measured).
            adjoint=diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps))
        y_end = sol.ys[-1]
        ok = jnp.all(jnp.isfinite(y_end)) & (sol.result == diffrax.RESULTS.successful)
        dead_new = dead | ~ok
        return (jnp.where(dead_new, y, y_end), dead_new), sol.stats["num_steps"]

    (y, dead), nsteps = jax.lax.scan(seg, (y0, jnp.asarray(False)), (levels, durations))
    return y, dead, nsteps


#: ROM integration for the optimization: L-stable ESDIRK (the fast torsion modes are
#: quasi-static, so an explicit solver is stability-bound at ~11,000 steps per t_p,
#: Kvaerno5 accuracy-bound at ~100; end states agree to ~1e-7, see the experiment rows).
_ROM_OPT = dict(rtol=1e-7, atol=1e-9, max_steps=1024)


def _rom_command_residual(params, zeta, modes, levels, switch_s, x_guess, opts=None):
    """ROM residual energy (nondimensional) at the last switch, from rest at V = 0,
    relative to the ROM equilibrium of ``params`` at the final level."""
    model = _rom_model(params, modes, zeta)
    # Rest at V = 0 is linear: p = 0, q = gamma_5 phi / (2 gamma_2 Upsilon) (exact).
    x0 = model.expand(jnp.zeros(()), jnp.zeros(()), jnp.zeros(()))
    y0 = jnp.concatenate([x0, jnp.zeros_like(x0)])
    dur = _durations(switch_s / params.time_scale)
    o = dict(_ROM_OPT, solver=diffrax.Kvaerno5()) if opts is None else opts
    y_end, dead, _ = _rom_segments(model, levels[:-1], dur, y0, **o)
    xe = _rom_equilibrium(model, levels[-1], x_guess)
    e = _rom_hamiltonian(model, y_end, levels[-1]) - _rom_hamiltonian(
        model, jnp.concatenate([xe, jnp.zeros_like(xe)]), levels[-1])
    return jnp.where(dead, 1e3 * jnp.abs(e) + 1.0, e)


class RomTarget(NamedTuple):
    """ROM static target: `voltage` [V] holding the tilt `theta` [1] on the ROM, its
    deflection `u`, coefficients `x` (p, q), and `energy_scale` = sum Lambda_i p_i^2
    (torsional strain energy, ROM units) used to normalise residual energies."""

    voltage: Array
    theta: Array
    u: Array
    x: Array
    energy_scale: Array


@eqx.filter_jit
def _rom_target_core(model, theta_d, x_guess, v_guess):
    def r(y, a):
        mdl, th = a
        x, v = y[:-1], y[-1]
        res = mdl.residual(x, mdl.gamma_6(v))
        return jnp.concatenate([res, (mdl.mirror_state(x)[0] - th)[None]])

    y, res = newton_solve(r, jnp.concatenate([x_guess, v_guess[None]]), (model, theta_d))
    x = y[:-1]
    th, u = model.mirror_state(x)
    p, _ = model.split(x)
    return RomTarget(y[-1], th, u, x, jnp.sum(model.torsion.Lambda * p**2)), res


def rom_target_voltage(params: MirrorParams, theta_d, n_torsion: int = ROM_MODES[0],
                       n_bending: int = ROM_MODES[1]) -> RomTarget:
    """Voltage [V] that holds the mirror tilt theta_d statically on the Galerkin ROM
    (odd torsion, bending modes): grad Pi(x; gamma_6(V)) = 0 and theta_m(x) = theta_d
    solved together by Newton (from the ROM equilibrium at the lumped-model voltage).
    Valid range: 0 < theta_d < theta_p (the exact pull-in angle; the ROM's is close)."""
    from .rom import rom_static_equilibrium

    require_x64("mirror.rom_target_voltage")
    _check_theta(params, theta_d)
    params = _arrays(params)
    v_l = target_voltage(params, theta_d).voltage
    x_g = rom_static_equilibrium(params, v_l, n_torsion, n_bending).x
    model = _rom_model(params, (n_torsion, n_bending), None)
    out, res = _rom_target_core(model, jnp.asarray(theta_d, float), x_g, v_l)
    if res != RESULTS.successful or not bool(jnp.isfinite(out.voltage)):
        raise RuntimeError(f"rom_target_voltage: Newton failed for theta_d = {theta_d}")
    return out


def _check_model(model, rom_modes):
    if model not in ("lumped", "rom"):
        raise ValueError(f"model={model!r}: valid values are 'lumped' and 'rom'")
    if model == "rom":
        nm = tuple(rom_modes) if isinstance(rom_modes, (tuple, list)) else ()
        ok = len(nm) == 2 and all(isinstance(v, (int, np.integer)) and not isinstance(v, bool)
                                  and v >= 1 for v in nm)
        if not ok:
            raise ValueError(f"rom_modes = {rom_modes!r} is invalid: (n_torsion, n_bending) "
                             "with n_torsion >= 1 odd torsion modes and n_bending >= 1 "
                             "bending modes")


def _pad(levels, switch):
    """Pad a command to `_MAX_LEVELS` levels with zero-length leading segments."""
    lv = np.asarray(levels, float).reshape(-1)
    sw = np.asarray(switch, float).reshape(-1)
    k = _MAX_LEVELS - lv.size
    if k < 0:
        return lv, sw
    return (np.concatenate([np.full(k, lv[0]), lv]),
            np.concatenate([np.zeros(k), sw]))


def _residual_fn(kind, params, q, zeta, modes):
    if kind == "rom":
        return lambda p, lv, sw, xg: _rom_command_residual(p, zeta, modes, lv, sw, xg)
    return lambda p, lv, sw, xg: _command_residual(p, q, lv, sw, xg)


class _Problem(eqx.Module):
    """Everything the optimization's compiled step needs, as traced arrays (so one
    compilation serves every N, theta_d, bound and weight); only the model kind, the
    ROM size and robust/nominal are static."""

    params: MirrorParams
    batch: MirrorParams | None
    q: Array
    zeta: Array | None
    v2: Array
    vmax: Array
    tp_s: Array
    e_scale: Array
    x_guess: Array
    mask: Array
    duration_weight: Array
    kind: str = eqx.field(static=True)
    modes: tuple = eqx.field(static=True)


def _unpack(z, pr: _Problem):
    # Logistic onto (0, v_max) for the levels, softplus (units of t_p) for durations;
    # masked-off slots have zero length (padding for N < 4).
    lev = pr.vmax * jax.nn.sigmoid(z[0])
    dur = pr.tp_s * jax.nn.softplus(z[1]) * pr.mask
    return jnp.concatenate([lev, pr.v2[None]]), jnp.cumsum(dur)


def _loss(z, pr: _Problem):
    levels, sw = _unpack(z, pr)
    f = _residual_fn(pr.kind, pr.params, pr.q, pr.zeta, pr.modes)
    if pr.batch is not None:
        e = jnp.mean(jax.vmap(lambda p: f(p, levels, sw, pr.x_guess))(pr.batch))
    else:
        e = f(pr.params, levels, sw, pr.x_guess)
    return e / pr.e_scale + pr.duration_weight * sw[-1] / pr.tp_s


_OPTIMIZERS: dict = {}


def _adam(lr, steps):
    # One optax object per (learning rate, steps): filter_jit hashes it (static), so a
    # new optax.adam per call would recompile the step. Cosine decay to 5 % settles the
    # iterate (a constant rate oscillates about the minimum: measured at N = 4).
    key = (lr, steps)
    if key not in _OPTIMIZERS:
        _OPTIMIZERS[key] = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.05))
    return _OPTIMIZERS[key]


_value_grad = eqx.filter_jit(jax.value_and_grad(lambda z, pr: _loss(z, pr)))


@eqx.filter_jit
def _adam_update(z, g, state, opt):
    upd, state = opt.update(g, state, z)
    return optax.apply_updates(z, upd), state


def _opt_step(z, state, pr: _Problem, opt, samples=None):
    # Robust: the mean over the perturbed sets is taken here, one compiled nominal
    # value-and-gradient per set. A vmap over the sets inside the gradient compiles a
    # second, much larger program (measured 264 s vs ~90 s under load) for no speed-up
    # on CPU (the adaptive solves of the sets take different step counts).
    if samples is None:
        val, g = _value_grad(z, pr)
    else:
        vals, grads = zip(*(_value_grad(z, s) for s in samples))
        val = sum(vals) / len(vals)
        g = jax.tree_util.tree_map(lambda *a: sum(a) / len(a), *grads)
    z, state = _adam_update(z, g, state, opt)
    return z, state, val, g


def _fd_check(z, g, pr, nlev, h: float = 1e-3):
    # Central differences of the compiled objective in each active variable: level and
    # duration of every non-padded slot (a forward-only compilation, shared by all N).
    out = []
    for part in (0, 1):
        for i in range(nlev):
            def shift(d):
                zz = [z[0], z[1]]
                zz[part] = zz[part].at[i].add(d)
                return tuple(zz)

            fd = (float(_objective_jit(shift(h), pr)) - float(_objective_jit(shift(-h), pr)))
            fd /= 2 * h
            ad = float(g[part][i])
            out.append((("level", "duration")[part], i, ad, fd, abs(ad / fd - 1)))
    return out


@eqx.filter_jit
def _objective_jit(z, pr: _Problem):
    return _loss(z, pr)


def command_residual_energy(params: MirrorParams, voltages, times_s, *, quality_factor=None,
                            model: Model = "lumped", rom_modes=ROM_MODES):
    """Residual vibration energy of the command (levels ``voltages`` switched at
    ``times_s`` [s], times_s[0] = 0) at its last switch, from rest at V = 0, about the
    equilibrium at the last level: [J] on the lumped model (7.8); on the Galerkin ROM
    (``model="rom"``, ``rom_modes`` = (odd torsion, bending)) in the ROM's
    nondimensional energy units (5.26). Differentiable in voltages, times and params."""
    require_x64("mirror.command_residual_energy")
    _check_model(model, rom_modes)
    params = _arrays(params)
    lv = jnp.asarray(voltages, float)
    _check_levels(lv)
    sw = jnp.asarray(times_s, float)[1:]
    k = _MAX_LEVELS - lv.shape[0]
    if k > 0:  # zero-length leading segments: one compilation for N = 1 ... 4 levels
        lv = jnp.concatenate([jnp.broadcast_to(lv[0], (k,)), lv])
        sw = jnp.concatenate([jnp.zeros(k), sw])
    if model == "rom":
        from .rom import rom_static_equilibrium

        guess = rom_static_equilibrium(jax.lax.stop_gradient(params),
                                       jax.lax.stop_gradient(lv[-1]), *rom_modes).x
        return _rom_residual_jit(params, _rom_zeta(quality_factor), tuple(rom_modes), lv, sw,
                                 guess)
    guess = _equilibrium_at(params, lv[-1])
    return eqx.filter_jit(_command_residual)(params, _q_pair(quality_factor), lv, sw, guess)


_rom_residual_jit = eqx.filter_jit(_rom_command_residual)


def optimize_command(params: MirrorParams, theta_d, *, n_steps: int = 2, quality_factor=None,
                     start: ShapedCommand | None = None, v_max=None, robust: bool = False,
                     perturbation: float = 0.05, duration_weight: float = 1e-4,
                     steps: int = 150, learning_rate: float = 0.02, progress=None,
                     model: Model = "rom", rom_modes=ROM_MODES,
                     check_gradient: bool = False,
                     init: OptimizedCommand | None = None) -> OptimizedCommand:
    """Optimize the levels and switching times of an N-step command (N = 2, 3, 4) by
    gradient (optax Adam) through a diffrax simulation of the Galerkin ROM
    (``model="rom"``, default: ``rom_modes`` = (odd torsion modes, bending modes),
    default `ROM_MODES`) or of the lumped model (``model="lumped"``).

    Objective: residual vibration energy at the last switch (nonlinear, about the
    target equilibrium of the model), over the torsional strain energy of the target
    (1/2 k11 theta_cr^2 theta_d^2 lumped, sum Lambda_i p_i^2 ROM), plus
    ``duration_weight`` x (command duration / t_p of the start shaper). The last level
    holds theta_d statically on the model used (V_2 of (6.8) lumped; `rom_target_voltage`
    ROM); the others are bounded to [0, v_max] (default: the start shaper's peak level,
    so no more peak voltage than the energy-balance shaper). Durations are positive
    (softplus). With ``robust=True`` the residual is averaged over the 3 x 3 grid of beam
    thickness and gap scaled by 1 +- ``perturbation`` (vmap). Start: the energy-balance
    shaper (lumped model), with its first interval split into N - 1 equal steps at V_1.
    ``init``: start from this N-step command instead (e.g. the nominal optimum as the
    start of the robust variant). ``check_gradient=True`` compares the first step's gradient (through the simulation)
    with central finite differences of the objective in the optimization variables
    (step 1e-3) and returns the per-variable relative errors in `gradient_check`.
    """
    require_x64("mirror.optimize_command")
    if n_steps not in (2, 3, 4) or isinstance(n_steps, bool):
        raise ValueError(f"n_steps = {n_steps}: valid values are 2, 3, 4")
    _check_int("steps", steps, 1, 100_000)
    _check_real("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)
    _check_real("perturbation", perturbation, 0.0, 0.5)
    _check_real("duration_weight", duration_weight, 0.0, np.inf, hi_open=True)
    _check_bool("robust", robust)
    _check_bool("check_gradient", check_gradient)
    _check_model(model, rom_modes)
    rom_modes = tuple(int(m) for m in rom_modes)
    params = _arrays(params)
    q = _q_pair(quality_factor)
    zeta = _rom_zeta(quality_factor) if model == "rom" else None
    if start is None:
        start = shape_voltage(params, theta_d, quality_factor=quality_factor, simulate=False)
    if model == "rom":
        tg = rom_target_voltage(params, theta_d, *rom_modes)
        v2, xg, e_scale = tg.voltage, tg.x, tg.energy_scale
    else:
        target = target_voltage(params, theta_d)
        v2, xg = target.voltage, jnp.stack([target.theta, target.u])
        e_scale = 0.5 * params.torsional_stiffness * params.theta_cr**2 * theta_d**2
    vmax = float(np.max(start.voltages)) if v_max is None else float(v_max)
    if vmax <= 0 or not math.isfinite(vmax):
        raise ValueError(f"v_max = {vmax} V is invalid: must be finite and > 0 V")
    if float(v2) > vmax:
        vmax = float(v2)  # the holding level itself is never above the bound's meaning
    T = params.time_scale
    tp_s = float(start.times_s[1])
    nlev = n_steps - 1
    slots = _MAX_LEVELS - 1
    lev0 = np.full(slots, min(float(start.voltages[0]), vmax * 0.999))
    dur0 = np.full(slots, tp_s / nlev)
    if init is not None:
        if len(init.voltages) != n_steps:
            raise ValueError(f"init has {len(init.voltages)} levels: n_steps = {n_steps} "
                             "needs the same number")
        lev0[:nlev] = np.clip(np.asarray(init.voltages[:-1], float), 1e-3 * vmax,
                              0.999 * vmax)
        dur0[:nlev] = np.maximum(np.diff(np.asarray(init.times_s, float)), 1e-3 * tp_s)
    mask = (np.arange(slots) < nlev).astype(float)
    z = (jnp.asarray(np.log(lev0 / (vmax - lev0))), jnp.asarray(np.log(np.expm1(dur0 / tp_s))))
    pr = _Problem(params, None, q,
                  None if zeta is None else jnp.asarray(zeta), jnp.asarray(v2, float),
                  jnp.asarray(vmax), jnp.asarray(tp_s), jnp.asarray(e_scale, float),
                  jnp.asarray(xg, float), jnp.asarray(mask), jnp.asarray(duration_weight),
                  model, rom_modes if model == "rom" else ())
    samples = None
    if robust:
        batch = _perturbed(params, perturbation)
        m = batch.beam_thickness.shape[0]
        samples = [eqx.tree_at(lambda r: r.params, pr,
                               jax.tree_util.tree_map(lambda x, i=i: x[i], batch))
                   for i in range(m)]
    opt = _adam(float(learning_rate), int(steps))
    state = opt.init(z)
    hist = []
    best = (np.inf, z)
    gcheck = None
    # progress: True shows a tqdm bar, a callable gets a status line every 25 steps
    # (progress=True used to be called as a function and crashed after the first step)
    if not (progress is None or isinstance(progress, bool) or callable(progress)):
        raise TypeError(f"optimize_command: progress must be a bool or a callable, got "
                        f"{type(progress).__name__}")
    bar = None
    if progress is True:
        from tqdm.auto import tqdm

        bar = tqdm(total=steps, desc=f"optimize_command {model} N={n_steps}", leave=False)
    try:
        for k in range(steps):
            z_new, state, val, g = _opt_step(z, state, pr, opt, samples)
            if check_gradient and k == 0 and not robust:
                gcheck = _fd_check(z, g, pr, nlev)
            val = float(val)
            hist.append(val)
            if val < best[0]:
                best = (val, z)
            z = z_new
            if bar is not None:
                bar.update(1)
                bar.set_postfix(J=f"{val:.3e}")
            elif callable(progress) and (k % 25 == 0 or k == steps - 1):
                progress(f"optimize_command {model} N={n_steps} robust={robust}: step {k} "
                         f"J={val:.3e}")
    finally:
        if bar is not None:
            bar.close()
    levels, sw = _unpack(best[1], pr)
    levels, sw = np.asarray(levels), np.asarray(sw)
    # Drop the zero-length padding slots.
    keep = np.concatenate([mask > 0, [True]])
    levels, sw = levels[keep], sw[mask > 0]
    lvp, swp = (jnp.asarray(a) for a in _pad(levels, sw))
    if model == "rom":
        e_nom = float(_rom_residual_jit(params, pr.zeta, rom_modes, lvp, swp, pr.x_guess))
    else:
        e_nom = float(eqx.filter_jit(_command_residual)(params, q, lvp, swp, pr.x_guess))
    times_s = np.concatenate([[0.0], sw])
    return OptimizedCommand(levels, times_s / float(T), times_s, np.array(hist), e_nom, vmax,
                            robust, model, rom_modes if model == "rom" else None,
                            e_nom / float(e_scale), gcheck)


def robustness(params: MirrorParams, voltages, times_s, *, quality_factor=None,
               perturbation: float = 0.05, n: int = 3, model: Model = "lumped",
               rom_modes=ROM_MODES):
    """Residual energy of a command (switch times in seconds) over the n x n grid of
    beam thickness and gap scaled by 1 +- perturbation (vmap): [J] lumped, ROM energy
    units for ``model="rom"``. Returns (factors_h, factors_d, energies) with energies of
    shape (n*n,). Commands are padded to 4 levels (one compilation for N = 2, 3, 4)."""
    require_x64("mirror.robustness")
    _check_model(model, rom_modes)
    batch = _perturbed(params, perturbation, n)
    q = _q_pair(quality_factor)
    lv0 = jnp.asarray(voltages, float)
    _check_levels(lv0)
    lv, sw = _pad(np.asarray(voltages, float), np.asarray(times_s, float)[1:])
    lv, sw = jnp.asarray(lv), jnp.asarray(sw)
    if model == "rom":
        from .rom import rom_static_equilibrium

        xg = rom_static_equilibrium(_arrays(params), lv[-1], *rom_modes).x
        zeta = _rom_zeta(quality_factor)
        e = _rom_batch_jit(batch, zeta, tuple(rom_modes), lv, sw, xg)
    else:
        xg = _equilibrium_at(_arrays(params), lv[-1])
        e = _lumped_batch_jit(batch, q, lv, sw, xg)
    base = _arrays(params)
    return (np.asarray(batch.beam_thickness / base.beam_thickness - 1),
            np.asarray(batch.gap / base.gap - 1), np.asarray(e))


_rom_batch_jit = eqx.filter_jit(lambda b, z, m, lv, sw, xg: jax.vmap(
    lambda p: _rom_command_residual(p, z, m, lv, sw, xg))(b))
_lumped_batch_jit = eqx.filter_jit(lambda b, q, lv, sw, xg: jax.vmap(
    lambda p: _command_residual(p, q, lv, sw, xg))(b))


# ------------------------------------------------------------------- ROM side by side
@eqx.filter_jit
def _rom_simulate_core(model, levels, t_switch, t_end, y0, n_save, max_steps, solver):
    starts = jnp.concatenate([jnp.zeros(1), t_switch])
    stops = jnp.concatenate([t_switch, t_end[None]])
    durations = jnp.maximum(stops - starts, 0.0)
    n = model.size
    # The higher torsion modes are 10^3-10^4 x faster than the first and only
    # quasi-statically excited: Kvaerno5 (L-stable) takes accuracy-bound steps where
    # Tsit5 is stability-bound (~17 steps per T for 9 odd torsion modes).
    ys, _, dead, s_grid = _segments_solve(
        model, levels, durations, y0, n_save, 1e-7, 1e-9, solver=solver, dt0=1e-3,
        max_steps=max_steps, mirror_state=lambda y: model.mirror_state(y[:n]))
    ys = ys.reshape(-1, 2 * n)
    th, u = jax.vmap(lambda y: model.mirror_state(y[:n]))(ys)
    t = (starts[:, None] + s_grid[None, :] * durations[:, None]).ravel()
    v = jnp.broadcast_to(levels[:, None], (levels.shape[0], n_save)).ravel()
    return t, th, u, v, dead


def simulate_command_rom(params: MirrorParams, levels, switch_times, *, t_end,
                         quality_factor=None, start_voltage: float = 0.0,
                         n_torsion: int = 9, n_bending: int = 3,
                         n_save: int = 200, max_steps: int = 2_000_000,
                         solver: Literal["kvaerno5", "tsit5"] = "kvaerno5") -> Response:
    """Response of the Galerkin ROM (`jaxshape.mirror.rom`, n_torsion odd torsion and
    n_bending bending modes) to the same piecewise-constant command as
    `simulate_command`, from rest at the ROM equilibrium of ``start_voltage`` [V].
    Damping: modal ratio zeta = 1/(2 Q) on every zero-voltage mode (``None``: undamped).
    Returns the mirror tilt and deflection (6.15); rates are not returned (NaN).
    ``collapsed`` is set on touchdown AND when the solver runs out of ``max_steps`` (the
    higher torsion modes are 10^3-10^4 times faster than the first): the saved
    trajectory is valid up to the last finite point either way. ``solver``:
    ``"kvaerno5"`` (default, L-stable ESDIRK: steps set by the accuracy of the slow
    modes) or ``"tsit5"`` (explicit, stability-bound steps; the previous default)."""
    from .rom import galerkin_model, rom_static_equilibrium

    require_x64("mirror.simulate_command_rom")
    levels = jnp.asarray(levels, float)
    _check_levels(levels)
    ts = jnp.asarray(switch_times, float).reshape(-1)
    if levels.shape[0] != ts.shape[0] + 1:
        raise ValueError(f"levels has {levels.shape[0]} entries: it must have one more than "
                         f"switch_times ({ts.shape[0]})")
    model = galerkin_model(params, n_torsion, n_bending,
                           quality_factor=None if quality_factor is None
                           else float(quality_factor))
    x0 = rom_static_equilibrium(params, start_voltage, n_torsion, n_bending).x
    y0 = jnp.concatenate([x0, jnp.zeros_like(x0)])
    if solver not in ("kvaerno5", "tsit5"):
        raise ValueError(f"solver={solver!r}: valid values are 'kvaerno5', 'tsit5'")
    slv = diffrax.Kvaerno5() if solver == "kvaerno5" else diffrax.Tsit5()
    lv, sw = _pad(np.asarray(levels), np.asarray(ts))  # one compilation for 1-4 levels
    t, th, u, v, dead = _rom_simulate_core(model, jnp.asarray(lv), jnp.asarray(sw),
                                           jnp.asarray(t_end, float), y0, n_save,
                                           max_steps, slv)
    nan = jnp.full_like(th, jnp.nan)
    return Response(t, th, u, nan, nan, v, dead)


def rom_target(params: MirrorParams, voltage, n_torsion: int = 9, n_bending: int = 3):
    """(theta, u) of the ROM's static equilibrium at ``voltage`` (where a command designed
    on the lumped model actually settles on the ROM)."""
    from .rom import rom_static_equilibrium

    eq = rom_static_equilibrium(params, voltage, n_torsion, n_bending)
    return float(eq.theta), float(eq.u)
