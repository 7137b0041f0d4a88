"""The energy-balance two-impulse shaper of the micromirror (dissertation Section 10.2):
the static target (`target_voltage`), the first-order nonlinear solution, `shape_voltage`.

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

Time is nondimensional, t = tau / T (Section 5.3) unless a name ends in ``_s`` (seconds).
"""

from __future__ import annotations

import math
from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..._progress import Progress, check_progress
from ...numerics import require_x64
from ...numerics._x64 import concrete_values
from .._static_problem import _arrays, _check_bool, _check_int, _check_real
from ..electrostatics import capacitance
from .._lumped import LumpedMirror
from .results import ShapedCommand, Target
from .simulate import (
    SimulationOptions,
    pad,
    residual_energy,
    response_metrics,
    simulate_core,
    to_response,
)
from .target import check_theta, target_voltage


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

    # Every amplitude vector in one vmapped evaluation (one copy of the program, not
    # one per vmap): e_i for the self terms, e_i + e_m for the pairs.
    eye = np.eye(n)
    amps = np.concatenate([eye, (eye[:, None, :] + eye[None, :, :]).reshape(n * n, n)])
    coefs = jax.vmap(coef)(jnp.asarray(amps))
    idx = np.arange(n)
    self_coef = coefs[idx, idx]
    pair = coefs[n:].reshape(n, n, n)[idx[:, None], idx[None, :], idx[:, None]]
    return jnp.where(idx[:, None] == idx[None, :], self_coef[:, None],
                     pair - self_coef[:, None])


# Directions d of the directional derivatives D^k g(0)[d, ..., d] from which the
# symmetric second and third derivative tensors of a function of two variables follow
# (polarisation): e0, e1, e0 + e1, e0 - e1.
_DIRECTIONS = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, -1.0]])


def _modal_taylor(forcing, x_s, left, phi, taylor_mode: bool = True):
    """Quadratic and cubic Taylor tensors of g(q) = left @ (forcing(x_s + phi q) - f0):
    Qt = D^2 g(0) / 2, (n, n, n), and Ct = D^3 g(0) / 6, (n, n, n, n), for n = 2.

    Taylor-mode AD (`jax.experimental.jet`, order 3) along the four directions of
    `_DIRECTIONS`, then polarisation: with D_k(d) = D^k g(0)[d, ..., d],
    T_001 = ((D_3(e0 + e1) - D_3(e0 - e1)) / 2 - T_111) / 3 and
    T_011 = ((D_3(e0 + e1) + D_3(e0 - e1)) / 2 - T_000) / 3 (likewise H_01). Equal to
    nested `jax.jacfwd` to rounding (~1e-15 relative, tested) and about 10x cheaper to
    compile (issue 18: the triple jacfwd of the electrostatic forcing, whose series
    branches are Horner polynomials, was 11 s of XLA compilation, two thirds of
    `shape_voltage`'s first call). ``taylor_mode=False``: nested jacfwd (jet has no
    rule for the tan of the exact electrostatics)."""
    from jax.experimental import jet

    if not taylor_mode:  # jet has no rule for tan (the exact electrostatics (5.7))
        f0 = forcing(x_s)
        g = lambda q: left @ (forcing(x_s + phi @ q) - f0)
        z = jnp.zeros(2, x_s.dtype)
        return 0.5 * jax.hessian(g)(z), jax.jacfwd(jax.jacfwd(jax.jacfwd(g)))(z) / 6.0

    def along(d):
        dx = phi @ d
        z = jnp.zeros((), x_s.dtype)
        _, (_, d2, d3) = jet.jet(lambda t: forcing(x_s + t * dx), (z,),
                                 ((jnp.ones_like(z), z, z),))
        return left @ d2, left @ d3

    d2, d3 = jax.vmap(along)(jnp.asarray(_DIRECTIONS, x_s.dtype))
    h01 = 0.5 * (d2[2] - d2[0] - d2[1])
    t001 = (0.5 * (d3[2] - d3[3]) - d3[1]) / 3.0
    t011 = (0.5 * (d3[2] + d3[3]) - d3[0]) / 3.0
    hv = jnp.stack([d2[0], h01, d2[1]])  # H_jk by j + k
    tv = jnp.stack([d3[0], t001, t011, d3[1]])  # T_jkl by j + k + l
    j2 = np.add.outer(np.arange(2), np.arange(2))
    j3 = np.add.outer(j2, np.arange(2))
    Qt = 0.5 * jnp.moveaxis(hv[j2], -1, 0)
    Ct = jnp.moveaxis(tv[j3], -1, 0) / 6.0
    return Qt, Ct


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
    Qt, Ct = _modal_taylor(lambda x: model.forcing(x, voltage), x_s, phi.T * w[None, :],
                           phi, taylor_mode=not model.exact)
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
    dC = capacitance(p, th_d, u_p) - capacitance(p, x0[0], x0[1])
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
    eq = model.equilibrium(v1, guess)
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
    w1 = model.frequencies_at(model.equilibrium(v1, guess), v1)[0]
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

Method = Literal["energy-balance", "no-bending", "linear", "simulated"]


def shape_voltage(model: LumpedMirror, theta_d, *, method: Method = "energy-balance",
                  x0=None, v0=None, max_iter: int = 40, tol: float = 1e-10,
                  simulate: bool = True, band: float = 0.02, periods: float = 8.0,
                  damping_loss_factor: float = 1.0, progress=None) -> ShapedCommand:
    """Two-impulse shaper of Section 10.2 driving the lumped mirror ``model`` to the
    nondimensional tilt theta_d (theta_hat / theta_cr): V_1 [V] until the peak time t_p,
    then the holding voltage V_2 [V] (`ShapedCommand`, times in T, s and us).

    - ``model``: a `LumpedMirror` (the balance (10.9) and the first-order solution
      (10.1) are those of the two-degree-of-freedom model; its `quality_factor` is the
      damping: inf undamped, Section 10.2.1; Q on both modes, Section 10.2.2; or a pair
      (Q_torsion, Q_bending), e.g. (5, inf) for damping on torsion only). Another model
      is a `TypeError`; the exact electrostatics a `ValueError` (the balance uses the
      small-angle forms (5.11)).
    - ``method``: ``"energy-balance"`` (10.7)/(10.9) with the bending energy;
      ``"no-bending"`` drops the bending terms from the balance (Fig. 10.4's erroneous
      design); ``"linear"`` uses the linear solution (no phase modulation) for t_p;
      ``"simulated"`` (diagnosis) takes t_p, u(t_p), udot(t_p) and EL from a simulation
      of the lumped model instead of the first-order solution (10.1).
    - ``x0``, ``v0``: initial state (theta, u) and rates; default rest at V = 0. For
      successive switching pass the previous target (theta_d, u_d).
    - ``simulate``: simulate the shaped and unshaped commands on the lumped model for
      ``periods`` linear periods after t_p and report `Metrics` (``band``: settling
      band as a fraction of the step).
    - ``damping_loss_factor``: multiplies EL (10.8). 1 (default) is the seed's corrected
      (10.8) without the printed 1/2; 0.5 is (10.8) as printed (diagnosis of Fig. 10.5).
    - ``progress``: False/None, True (a tqdm bar) or ``progress(done, total, message)``,
      one update per iteration (the first one compiles: tens of seconds on a CPU).

    The iteration starts with u = u_0, udot = 0, EL = 0 (step 1) and stops when V_1
    changes by less than ``tol`` relative, or after ``max_iter`` passes.
    """
    require_x64("mirror.shape_voltage")
    if not isinstance(model, LumpedMirror):
        raise TypeError(f"shape_voltage: model must be a LumpedMirror (the energy balance "
                        f"(10.9) and the first-order solution (10.1) are the lumped "
                        f"model's modal expansion), got {type(model).__name__}; on the ROM "
                        "use optimize_command")
    if model.exact:
        raise ValueError("shape_voltage: model.electrostatics = 'exact' is not supported: "
                         "the energy balance uses the small-angle forms (5.11)")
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
    check_progress(progress, "shape_voltage")
    params = _arrays(model.params)
    check_theta(params, theta_d)
    qc = concrete_values(model.quality_factor)
    if qc is not None and (np.any(np.isnan(qc)) or np.any(qc <= 0)):
        raise ValueError(f"quality_factor = {qc} is invalid: each Q must be > 0 "
                         "(inf for undamped)")
    model = LumpedMirror(params, model.quality_factor)
    target = target_voltage(model, theta_d)
    if x0 is None:
        x0 = _rest_state(model)
    x0 = jnp.asarray(x0, float)
    v0 = jnp.zeros(2) if v0 is None else jnp.asarray(v0, float)
    for name, x in (("x0", x0), ("v0", v0)):
        xc = concrete_values(x)
        if x.shape != (2,) or (xc is not None and not np.all(np.isfinite(xc))):
            raise ValueError(f"{name} = {x!r} is invalid: a finite (theta, u) pair "
                             "(nondimensional), shape (2,)")
    # On the host from here: each eager op on a device array is one more compilation
    # in a fresh process (issue 18).
    x0n, v0n = np.asarray(x0), np.asarray(v0)
    if abs(float(x0n[0]) - float(theta_d)) < 1e-9:
        raise ValueError(f"theta_d = {theta_d} equals the initial tilt theta_0 = "
                         f"{float(x0n[0])}: nothing to switch")
    # Every carry entry strongly typed float64: a weakly typed 0.0 for EL made the second
    # pass a second compilation of the whole step (issue 18).
    state = (jnp.asarray(x0n[1], dtype=float), jnp.asarray(v0n[1], dtype=float),
             jnp.asarray(0.0, dtype=float))
    weights = (jnp.asarray(0.0 if method == "no-bending" else 1.0, dtype=float),
               jnp.asarray(0.0 if method == "linear" else 1.0, dtype=float),
               jnp.asarray(float(damping_loss_factor), dtype=float))
    hist_v, hist_t, hist_el = [], [], []
    converged = False
    step = _eb_step_sim_jit if method == "simulated" else _eb_step_jit
    with Progress(progress, total=max_iter, desc="shape_voltage") as bar:
        for it in range(max_iter):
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
            bar.update(1, V1=f"{hist_v[-1]:.10g} V")
            if it > 0 and abs(hist_v[-1] - hist_v[-2]) <= tol * abs(hist_v[-1]):
                converged = True
                break
    T, w1 = (float(x) for x in _time_scale_and_w1(params, target))
    voltages = np.array([hist_v[-1], float(target.voltage)])
    times = np.array([0.0, hist_t[-1]])
    metrics = unshaped = None
    if simulate:
        t_end = times[1] + periods * 2 * math.pi / w1
        metrics, unshaped = _evaluate(model, voltages, times[1:], t_end, x0, v0,
                                      target, band)
    return ShapedCommand(voltages, times, times * T, np.array(hist_v), np.array(hist_t),
                         np.array(hist_el), float(theta_d), float(target.u), float(x0n[0]),
                         float(x0n[1]), method, np.asarray(model.quality_factor), converged,
                         len(hist_v), metrics, unshaped, float(params.theta_cr))


_rest_state = eqx.filter_jit(lambda model: model.rest_state())


@eqx.filter_jit
def _time_scale_and_w1(params, target):
    """T [s] and the linear first frequency [1/T] at the target (undamped)."""
    w1 = LumpedMirror(params).frequencies_at(jnp.stack([target.theta, target.u]),
                                             target.voltage)[0]
    return params.time_scale, w1


@eqx.filter_jit
def _evaluate_core(model, levels, switch, t_end, x0, v0, target, n_save, opts):
    # One program per command: the simulation, its residual energy and the response
    # (eagerly, these were ~20 small compilations in a fresh process).
    y0 = jnp.concatenate([x0, v0])
    xd = jnp.stack([target.theta, target.u])
    t, ys, v, dead, ends = simulate_core(model, levels, switch, t_end, y0, n_save, opts)
    er = residual_energy(model, ends[-2], levels[-1], xd)
    return to_response(model, t, ys, v, dead), er


def _evaluate(model, voltages, switch, t_end, x0, v0, target, band, n_save=400):
    """Metrics of a command and of the unshaped step to the final level."""
    opts = SimulationOptions.default(model)
    theta_0 = float(np.asarray(x0)[0])
    out = []
    for lv, sw in ((voltages, switch), (voltages[-1:], np.zeros(0))):
        # Padded with zero-length leading segments: the shaped and the unshaped command
        # share one compilation (ends[-2] is then y0 for the unshaped step).
        lvp, swp = pad(lv, sw)
        resp, er = _evaluate_core(model, jnp.asarray(lvp), jnp.asarray(swp),
                                  jnp.asarray(t_end, float), x0, v0, target, n_save, opts)
        er = math.inf if bool(resp.collapsed) else float(er)
        out.append(response_metrics(resp, theta_0, float(target.theta),
                                    float(sw[-1]) if len(sw) else 0.0, band=band,
                                    residual_energy=er))
    return out[0], out[1]
