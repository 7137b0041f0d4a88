"""Delayed-position feedback on the crane: characteristic roots, stability pockets, closed loop.

Controller (3.10): f = f_o + khat sin(phi(t - tau_d)), K = khat / k_3. Linearised with the
simplified model and a linear damping mu, (3.11):

    phi'' + omega_o^2 phi + 2 mu phi' + K (phi''(t - tau) + 2 mu phi'(t - tau)) = 0.

With s = omega_o z, nu = mu / omega_o, gamma = tau / T (T = 2 pi / omega_o) its characteristic
function is

    D(z) = z^2 + 2 nu z + 1 + K (z^2 + 2 nu z) exp(-2 pi gamma z),                      (C)

and (3.13)/(3.14) are Im/Re of exp(s tau) D = 0 with s = sigma + i omega (checked in
tests/test_crane_feedback.py). The delayed ACCELERATION makes (3.11) neutral: for |K| >= 1 a
chain of roots with Re z -> ln|K| / (2 pi gamma) >= 0 exists, so every pocket lies in |K| < 1.

Rightmost root. (C) has infinitely many roots. They are the perturbed pendulum pair (z ~ i at
K = 0) and the neutral chain, asymptotically z_m = [ln|K| + i(2 pi m - arg(-1/K))] / (2 pi gamma)
and approached from the right (the 1/z^2 correction), so the rightmost root is the pendulum
root or a low-order chain root. `rightmost_root` runs complex Newton from the pendulum guesses
and the first `n_chain` chain asymptotes at once and keeps the converged root of largest real
part. tests/test_crane_feedback.py checks it with the argument principle (no zero of D to its
right) and against the decay rate of DDE simulations. Its derivative is the implicit one,
dz/dp = -D_p / D_z at the root (custom JVP; never the unrolled iterations).

Stability boundaries (3.19)-(3.20) and the sign of K (seed erratum): on sigma = 0, z = i lambda,
(C) gives |K| = sqrt((1-lambda^2)^2 + 4 nu^2 lambda^2) / (lambda sqrt(lambda^2 + 4 nu^2)), which is
(3.19)'s magnitude, and exp(2 pi i lambda gamma) = -K (-lambda^2 + 2 i nu lambda) /
(1 - lambda^2 + 2 i nu lambda). The printed leading minus sign of (3.19) keeps only K < 0; both
signs are boundaries, the phase of each fixed by atan2 (the printed arctan + j pi of (3.20)
is the union of both families). `stability_boundaries` returns both.
"""

import functools
import math
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ._controller import AbstractController
from ..numerics import require_x64, sweep
from ..numerics._x64 import concrete_values, is_tracer

__all__ = [
    "characteristic", "rightmost_root", "stability_chart", "StabilityChart",
    "stability_boundaries", "max_damping", "trace_pocket_boundary", "DelayedFeedback",
    "check_gain", "simulate_feedback", "FeedbackSolution", "DampingOptimum",
    "linear_coefficients", "simulate_controlled", "tune_feedback", "FeedbackTuning",
    "pocket_optima",
]

TWO_PI = 2.0 * math.pi


def characteristic(z, K, gamma, nu):
    """D(z) of (C) (module docstring): the characteristic function of (3.11), z = s / omega_o."""
    q = z * z + 2.0 * nu * z
    return q + 1.0 + K * q * jnp.exp(-TWO_PI * gamma * z)


def _dD_dz(z, K, gamma, nu):
    q = z * z + 2.0 * nu * z
    dq = 2.0 * z + 2.0 * nu
    e = jnp.exp(-TWO_PI * gamma * z)
    return dq + K * e * (dq - TWO_PI * gamma * q)


def _guesses(K, gamma, nu, n_chain):
    pend = jnp.array([1.0j, 0.7j, 1.3j, 0.4j, 2.0j, 0.3 + 0.0j, -0.3 + 0.0j]) - nu
    # first-order shift of the pendulum root: dz = -i K exp(-2 pi i gamma) / 2
    pend = pend.at[0].add(-0.5j * K * jnp.exp(-TWO_PI * 1.0j * gamma))
    absk = jnp.maximum(jnp.abs(K), 1e-300)
    theta = jnp.where(K > 0, math.pi, 0.0)  # arg(-1/K)
    m = jnp.arange(1, n_chain + 1)
    g = jnp.maximum(gamma, 1e-12)
    chain = (jnp.log(absk) + 1.0j * (TWO_PI * m - theta)) / (TWO_PI * g)
    # a root at Im z = 0 for K > 0 (m = 0 branch, theta = pi): Im = -1/(2 gamma) < 0 mirrors it
    chain0 = jnp.log(absk) / (TWO_PI * g) + 0.0j
    return jnp.concatenate([pend, chain, chain0[None]])


def _newton_all(z, K, gamma, nu, iters):
    def body(_, z):
        # D and D' of (C) sharing one complex exponential (the chart's cost is this loop)
        q = z * z + 2.0 * nu * z
        dq = 2.0 * z + 2.0 * nu
        ke = K * jnp.exp(-TWO_PI * gamma * z)
        d = q + 1.0 + ke * q
        dd = dq + ke * (dq - TWO_PI * gamma * q)
        step = d / dd
        # damp huge steps (Newton far from a root of an exponential polynomial)
        mag = jnp.abs(step)
        step = jnp.where(mag > 2.0, step * 2.0 / mag, step)
        return z - step
    return jax.lax.fori_loop(0, iters, body, z)


def _root_value(K, gamma, nu, n_chain, iters):
    z0 = _guesses(K, gamma, nu, n_chain)
    z = _newton_all(z0, K, gamma, nu, iters)
    d = characteristic(z, K, gamma, nu)
    scale = 1.0 + jnp.abs(z) ** 2
    ok = jnp.isfinite(z) & (jnp.abs(d) < 1e-9 * scale)
    re = jnp.where(ok, z.real, -jnp.inf)
    i = jnp.argmax(re)
    zr = z[i]
    zr = jnp.where(zr.imag < 0, jnp.conj(zr), zr)
    return jnp.where(jnp.any(ok), zr, jnp.nan + 1j * jnp.nan)


@functools.partial(jax.custom_jvp, nondiff_argnums=(0, 1))
def _rightmost_c(n_chain, iters, K, gamma, nu):
    return _root_value(K, gamma, nu, n_chain, iters)


@_rightmost_c.defjvp
def _rightmost_jvp(n_chain, iters, primals, tangents):
    K, gamma, nu = primals
    z = _rightmost_c(n_chain, iters, K, gamma, nu)
    # implicit function theorem on D(z(p), p) = 0: dz = -(D_p . dp) / D_z
    _, dD = jax.jvp(lambda k, g, n: characteristic(z, k, g, n), primals, tangents)
    return z, -dD / _dD_dz(z, K, gamma, nu)


def _rightmost(K, gamma, nu, n_chain=12, iters=60):
    return _rightmost_c(n_chain, iters, K, gamma, nu)


# One module-level jit (n_chain, iters static): an eager call is one dispatch, not the
# op-by-op dispatch of the Newton loop (issue 18: 161 ms -> ~0.1 ms per eager call).
_rightmost_jit = jax.jit(_rightmost_c, static_argnums=(0, 1))

# Limits of the static options (beyond them a call would only compile and run longer).
MAX_CHAIN_GUESSES = 1000
MAX_NEWTON_ITERATIONS = 10_000


def _static_int(name, v, lo, hi, where):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{where}: {name} = {v!r} must be an integer in [{lo}, {hi}]")
    return int(v)


def _finite_number(name, v, where, *, lo=None, strict=False, hi=None):
    """Eager check of a concrete scalar option (name and range in the message); returns
    it as a Python float when it is one (traced values pass through unchecked)."""
    if isinstance(v, bool):
        raise TypeError(f"{where}: {name} must be a number, got the bool {v!r}")
    c = concrete_values(v)
    if c is None:
        return v
    ok = np.all(np.isfinite(c))
    if lo is not None:
        ok = ok and bool(np.all(c > lo) if strict else np.all(c >= lo))
    if hi is not None:
        ok = ok and bool(np.all(c <= hi))
    if not ok:
        rng = "" if lo is None else (f" > {lo}" if strict else f" >= {lo}")
        rng += "" if hi is None else f" and <= {hi}"
        raise ValueError(f"{where}: {name} = {c.tolist() if np.ndim(c) else float(c)} must "
                         f"be finite{rng}")
    return float(v) if isinstance(v, (int, np.integer)) else v


def _root_checks(K, gamma, nu):
    """Traced predicates of `rightmost_root`'s arguments (bad = True)."""
    out = []
    if is_tracer(K):
        out.append(~jnp.isfinite(K))
    if is_tracer(gamma):
        out.append(~(jnp.isfinite(gamma) & (gamma >= 0)))
    if is_tracer(nu):
        out.append(~jnp.isfinite(nu))
    return out


_ROOT_MESSAGE = ("crane.rightmost_root: invalid argument: K and nu must be finite, "
                 "gamma = tau / T finite and >= 0")


def rightmost_root(K, gamma, nu, *, n_chain: int = 12, iters: int = 60, throw: bool = True):
    """Rightmost characteristic root of (3.11) as complex z = s / omega_o = sigma + i lambda.

    K = khat / k_3 (nondimensional gain), gamma = tau_d / T, nu = mu / omega_o. Returns the
    root with Im z >= 0 (roots come in conjugate pairs). Re z < 0 is asymptotic stability; the
    decay rate in 1/s is -Re(z) omega_o. Scalar in, scalar out: `jax.vmap` for grids;
    `jax.grad` of Re/Im gives the implicit derivative. NaN if no guess converged.
    ``n_chain`` (static, 1-1000): neutral-chain guesses; ``iters`` (static, 1-10000):
    Newton iterations. K, nu finite, gamma >= 0 finite: otherwise a ValueError (eager), an
    `equinox.error_if` error (traced, ``throw=True``) or NaN (traced, ``throw=False``).
    """
    require_x64("crane.rightmost_root")
    where = "crane.rightmost_root"
    n_chain = _static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    iters = _static_int("iters", iters, 1, MAX_NEWTON_ITERATIONS, where)
    K = _finite_number("K", K, where)
    gamma = _finite_number("gamma", gamma, where, lo=0.0)
    nu = _finite_number("nu", nu, where)
    if type(K) is float and type(gamma) is float and type(nu) is float:
        # eager scalars: one dispatch of the module-level jit (strongly typed like the
        # traced path below, so both share one compilation)
        return _rightmost_jit(n_chain, iters, np.float64(K), np.float64(gamma),
                              np.float64(nu))
    K, gamma, nu = (jnp.asarray(x, dtype=float) for x in (K, gamma, nu))
    z = _rightmost(K, gamma, nu, n_chain, iters)
    bads = _root_checks(K, gamma, nu)
    if bads:
        bad = jax.lax.stop_gradient(jnp.any(jnp.stack(bads)))
        if throw:
            z = eqx.error_if(z, bad, _ROOT_MESSAGE)
        else:
            z = jnp.where(bad, jnp.nan + 1j * jnp.nan, z)
    return z


class StabilityChart(eqx.Module):
    """sigma (= Re z, units of omega_o) and lambda (= Im z) of the rightmost root on a grid.

    Arrays are indexed [i_gamma, i_K]; ``stable`` is sigma < 0.
    """

    nu: Float[Array, ""]
    K: Float[Array, " nK"]
    gamma: Float[Array, " ng"]
    sigma: Float[Array, "ng nK"]
    lam: Float[Array, "ng nK"]

    @property
    def stable(self):
        return self.sigma < 0


@eqx.filter_jit
def _chart_core(nu, K_grid, gamma_grid, chunk, n_chain, mesh=None):
    G, KK = jnp.meshgrid(gamma_grid, K_grid, indexing="ij")
    batch = (KK.ravel(), G.ravel())
    # 30 Newton iterations instead of 60, half the cost: sigma identical to 60 iterations
    # within 7.5e-16 on the 500 x 500 benchmark chart (first pocket) and within 4.3e-10 on
    # Fig. 3.6's 301 x 301 chart (abs(K) < 1, gamma < 2; no stability verdict changes)
    z = sweep(lambda kg: _rightmost(kg[0], kg[1], nu, n_chain, 30), batch, chunk=chunk,
              mesh=mesh)
    return z.real.reshape(G.shape), z.imag.reshape(G.shape)


def stability_chart(nu, K_grid, gamma_grid, *, chunk: int | None = None,
                    n_chain: int = 12, mesh=None, throw: bool = True) -> StabilityChart:
    """Rightmost root of (3.11) over a (gamma, K) grid (vmapped through `numerics.sweep`).

    ``K_grid`` (nK,) finite, ``gamma_grid`` (ng,) finite and >= 0, ``nu`` finite; at most
    `MAX_CHART_CELLS` cells. Traced invalid grid values raise through `equinox.error_if`
    (``throw=True``) or give NaN cells (``throw=False``).

    ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.
    """
    require_x64("crane.stability_chart")
    where = "crane.stability_chart"
    n_chain = _static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    if chunk is not None:
        chunk = _static_int("chunk", chunk, 1, 2**31 - 1, where)
    _finite_number("nu", nu, where)
    nu = jnp.asarray(nu, dtype=float)
    K_grid = jnp.asarray(K_grid, dtype=float)
    gamma_grid = jnp.asarray(gamma_grid, dtype=float)
    for name, grid in (("K_grid", K_grid), ("gamma_grid", gamma_grid)):
        if grid.ndim != 1 or grid.shape[0] < 1:
            raise ValueError(f"{where}: {name} must be a non-empty 1-D array, got shape "
                             f"{grid.shape}")
    size = K_grid.shape[0] * gamma_grid.shape[0]
    if size > MAX_CHART_CELLS:
        raise ValueError(f"{where}: the grid has {K_grid.shape[0]} x {gamma_grid.shape[0]} = "
                         f"{size} cells, over the budget of {MAX_CHART_CELLS}; split it")
    k = concrete_values(K_grid)
    if k is not None and not np.all(np.isfinite(k)):
        raise ValueError(f"{where}: K_grid must be finite")
    g = concrete_values(gamma_grid)
    if g is not None and not (np.all(np.isfinite(g)) and np.all(g >= 0)):
        raise ValueError(f"{where}: gamma_grid must be finite and >= 0 (delay / period), "
                         f"min is {np.nanmin(g) if np.any(np.isfinite(g)) else g[0]}")
    sigma, lam = _chart_core(nu, K_grid, gamma_grid, chunk, n_chain, mesh)
    bads = []
    if is_tracer(nu):
        bads.append(jnp.broadcast_to(~jnp.isfinite(nu), sigma.shape))
    if is_tracer(K_grid):
        bads.append(jnp.broadcast_to(~jnp.isfinite(K_grid)[None, :], sigma.shape))
    if is_tracer(gamma_grid):
        bads.append(jnp.broadcast_to(~(jnp.isfinite(gamma_grid) & (gamma_grid >= 0))[:, None],
                                     sigma.shape))
    if bads:
        bad = jax.lax.stop_gradient(jnp.any(jnp.stack(bads), axis=0))
        if throw:
            sigma = eqx.error_if(sigma, bad, "crane.stability_chart: invalid grid: nu and "
                                 "K_grid must be finite, gamma_grid finite and >= 0")
        else:
            sigma, lam = jnp.where(bad, jnp.nan, sigma), jnp.where(bad, jnp.nan, lam)
    return StabilityChart(nu=nu, K=K_grid, gamma=gamma_grid, sigma=sigma, lam=lam)


# Largest (gamma, K) grid `stability_chart` accepts (~ 2 min on the 2-core machine).
MAX_CHART_CELLS = 50_000_000


def stability_boundaries(nu, lam, j_max: int = 3):
    """sigma = 0 curves (3.19)-(3.20), both signs of K (seed erratum on (3.19)).

    For each frequency ratio lambda = omega/omega_o > 0 returns a dict
    ``{+1: (K, gammas), -1: (K, gammas)}``: K (n,) = +-|K(lambda)| of (3.19) and gammas
    (j_max+1, n) the delays tau/T of branch j = 0..j_max, from the phase condition solved with
    atan2 (the printed arctan of (3.20) loses which quadrant, i.e. which sign of K).
    """
    lam = jnp.asarray(lam, dtype=float)
    mag = jnp.sqrt(4 * nu**2 + lam**2 * (lam**2 + 4 * nu**2 - 1) ** 2) / (
        lam * (lam**2 + 4 * nu**2))
    out = {}
    num = -lam**2 + 2j * nu * lam
    den = 1 - lam**2 + 2j * nu * lam
    j = jnp.arange(j_max + 1)[:, None]
    for s in (1, -1):
        phase = jnp.angle(-s * num / den) % TWO_PI
        out[s] = (s * mag, (phase[None, :] + TWO_PI * j) / (TWO_PI * lam[None, :]))
    return out


# ====================================================================== the closed loop
def linear_coefficients(params, cable_length):
    """(omega_o [rad/s], c4 / k3 [rad s^2 / m]) of (2.15) at a fixed cable length.

    From the `DoublePendulum` model itself (phi'' = -omega_o^2 phi - (c4 / k3) fddot + ...,
    linearised by `jax.jacfwd` at rest), so the closed loop and its analysis share one model.
    """
    from .params import check_cable_length, traced_checks

    check_cable_length(params, cable_length)
    w, b = _linear_coefficients(_as_array_tree(params), jnp.asarray(cable_length, dtype=float))
    checks = traced_checks(params, cable_length)
    if checks:
        bads = jnp.stack([jnp.asarray(x) for x, _ in checks])
        w = eqx.branched_error_if(w, jax.lax.stop_gradient(jnp.any(bads)), jnp.argmax(bads),
                                  ["crane.linear_coefficients: " + m for _, m in checks])
    return w, b


@eqx.filter_jit
def _linear_coefficients(params, L):
    from .models import DoublePendulum

    y = jnp.zeros(2)
    dp = DoublePendulum()
    w2 = -jax.jacfwd(lambda p: dp.rhs(jnp.stack([p, 0.0]), 0.0, L, 0.0, 0.0, params)[1])(0.0)
    b = -jax.grad(lambda a: dp.rhs(y, a, L, 0.0, 0.0, params)[1])(0.0)
    return jnp.sqrt(w2), b


def _smoothstep(x):
    """C^2 ramp 0 -> 1 on [0, 1] (quintic: zero first and second derivatives at both ends)."""
    x = jnp.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


class DelayedFeedback(AbstractController):
    """Delayed-position feedback (3.10): f = f_o + khat r(t) sin(phi(t - delay)).

    - ``gain`` K [1]: K = khat / k_3 of (3.11), k_3 = sqrt(L^2 - (d - w)^2 / 4) at the current
      cable length (so K is the nondimensional gain of the stability chart when L changes).
      **Gain convention:** ``gain`` is K = khat / k_3, NOT the loop gain of the stability
      chart. (2.15) gives the feedback term c_4 (khat / k_3) phi''(t - tau), so the loop gain
      of the crane model is c_4 K (erratum, beyond the seed's list; c_4 = 1 only for the
      simple pendulum): to put the loop at a chart point K_chart pass
      ``gain = K_chart / c_4``. `effective_gain` returns c_4 K; `FeedbackSolution` reports
      both (``gain`` and ``loop_gain``).
    - ``delay`` tau_d [s], finite and > 0 (it is the whole loop delay: measurement, sampling
      and drive lags are folded into it, see `sensor_delay`).
    - ``switch_on`` [s], finite: the controller acts from this time (end of a shaped
      maneuver).
    - ``ramp`` [s], finite and >= 0, or None (default): r(t) rises from 0 to 1 over
      [switch_on, switch_on + ramp] (C^2, quintic); the trolley position, velocity and
      acceleration stay continuous at switch-on, the trolley position is exactly
      f_o + khat r sin(phi(t - tau)) afterwards, so the trolley reaches and holds the
      operator's target as the sway decays. None: four loop delays (ramp = 4 ``delay``,
      about one sway period at the first pocket's delays tau ~ 0.25 T; the ramp's own
      acceleration demand falls as 1 / ramp^2).
      ramp = 0 switches the feedback ACCELERATION on abruptly (position and velocity
      continuous): with the exact drive (servo_bandwidth = 0) the feedback then leaves a
      constant velocity offset, the trolley keeps moving after the sway has decayed and
      never reaches its target (the former default; pass it explicitly to reproduce that).
    - ``servo_bandwidth`` omega_s [rad/s] >= 0: 0 (default) applies the command exactly
      (the trolley position IS f_o + khat r sin(phi(t - tau)): a neutral delay equation). > 0:
      the trolley drive tracks the command through a critically damped servo,
      p'' = omega_s^2 (command - p) - 2 omega_s p' (a retarded equation); its lag ~ 2/omega_s
      is part of the loop delay (see `with_loop_delay`).
    - ``quantization`` [rad] >= 0: encoder resolution; the measured angle is
      Delta round(phi / Delta). Needs a servo (a staircase position command cannot be
      applied exactly).
    - ``sensor_delay`` [s] >= 0: measurement delay, included in ``delay`` (the controller's
      programmed delay is delay - sensor_delay).

    - ``steps_per_delay`` (static int in [2, 100000]): RK4 steps per delay interval of the
      delay solver (h = delay / steps_per_delay) when the controller is passed to
      ``crane.simulate(..., controller=...)``.

    Drive limits: the feedback adds to the operator's motion; `simulate_feedback` reports
    (warns, or raises with ``limits="raise"``) when the closed-loop trolley velocity or
    acceleration exceeds ``CraneParams.max_trolley_velocity`` /
    ``max_trolley_acceleration``, with the peak demand (it does not saturate the drive).

    Use with ``jaxshape.crane.simulate(model, params, trolley, hoist, t_span,
    controller=DelayedFeedback(...))`` or `simulate_feedback` (same solve: the neutral delay
    equation by `jaxshape.numerics.solve_delay`).
    """

    gain: float | Array
    delay: float | Array
    switch_on: float | Array = 0.0
    ramp: float | Array | None = None
    quantization: float | Array = 0.0
    sensor_delay: float | Array = 0.0
    servo_bandwidth: float | Array = 0.0
    steps_per_delay: int = eqx.field(static=True, default=24)

    def __check_init__(self):
        if (isinstance(self.steps_per_delay, bool)
                or not isinstance(self.steps_per_delay, (int, np.integer))
                or not 2 <= self.steps_per_delay <= 100_000):
            raise ValueError(f"DelayedFeedback.steps_per_delay = {self.steps_per_delay!r} must "
                             "be an integer in [2, 100000]")
        d = concrete_values(jnp.asarray(self.delay))
        if d is not None and not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError(f"DelayedFeedback.delay = {d} s is invalid: it must be finite "
                             "and > 0")
        for name in ("gain", "switch_on"):
            v = concrete_values(jnp.asarray(getattr(self, name)))
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"DelayedFeedback.{name} = {v} must be finite")
        for name in ("ramp", "quantization", "sensor_delay", "servo_bandwidth"):
            x = getattr(self, name)
            if x is None:
                continue
            v = concrete_values(jnp.asarray(x))
            if v is not None and not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(f"DelayedFeedback.{name} = {v} must be finite and >= 0")
        q = concrete_values(jnp.asarray(self.quantization))
        w = concrete_values(jnp.asarray(self.servo_bandwidth))
        if q is not None and w is not None and np.any((q > 0) & ~(w > 0)):
            raise ValueError(f"DelayedFeedback.quantization = {q} rad needs servo_bandwidth > 0 "
                             "(a quantized, staircase position command cannot be applied "
                             "exactly by the trolley)")
        sd = concrete_values(jnp.asarray(self.sensor_delay))
        if d is not None and sd is not None and np.any(sd >= d):
            raise ValueError(f"DelayedFeedback.sensor_delay = {sd} s must be smaller than "
                             f"the loop delay {d} s (it is folded into it)")

    @classmethod
    def from_period(cls, gain, gamma, params, cable_length, **kw):
        """Delay tau = gamma T with T = 2 pi / omega_o at ``cable_length`` (the (3.17) scaling)."""
        w, _ = linear_coefficients(params, cable_length)
        return cls(gain=gain, delay=gamma * TWO_PI / w, **kw)

    def effective_gain(self, params, cable_length):
        """c_4 K: the gain of (3.11) that the crane model actually sees (see ``gain``)."""
        w, b = linear_coefficients(params, cable_length)
        return b * params.vertical_cable_projection(cable_length) * self.gain

    def measured(self, phi):
        q = self.quantization
        safe = jnp.where(q > 0, q, 1.0)
        return jnp.where(q > 0, jnp.round(phi / safe) * safe, phi)

    @classmethod
    def with_loop_delay(cls, gain, loop_delay, *, sensor_delay=0.0, servo_bandwidth=0.0,
                        **kw):
        """Fold measurement delay and servo lag into a designed loop delay tau_d [s].

        The pure delay of the equation is tau_d - 2 / omega_s (the low-frequency lag of the
        critically damped servo); the controller is programmed with that minus sensor_delay.
        """
        lag = 2.0 / servo_bandwidth if servo_bandwidth > 0 else 0.0
        delay = loop_delay - lag
        if not delay > sensor_delay:
            raise ValueError(f"loop delay {loop_delay} s is shorter than the sensor delay "
                             f"{sensor_delay} s plus the servo lag {lag:.4g} s")
        return cls(gain=gain, delay=delay, sensor_delay=sensor_delay,
                   servo_bandwidth=servo_bandwidth, **kw)

    @property
    def ramp_time(self):
        """The ramp duration [s] in use: ``ramp``, or 4 ``delay`` when ``ramp`` is None."""
        return 4.0 * self.delay if self.ramp is None else self.ramp

    def closed_loop(self, model, params, trolley, hoist, t_span, *, y0=None, saveat=None,
                    rtol: float = 1e-10, atol: float = 1e-10, check_limits: bool = True,
                    throw: bool = True):
        """The closed loop of ``crane.simulate(..., controller=self)``: the neutral delay
        equation integrated by `simulate_feedback` on the delay grid (see
        `simulate_controlled`). Returns a ``FeedbackSolution``."""
        return simulate_controlled(self, model, params, trolley, hoist, t_span, y0=y0,
                                   saveat=saveat, rtol=rtol, atol=atol,
                                   check_limits=check_limits, throw=throw)

    def envelope(self, t, L_of_t):
        """g(t) = khat(t) r(t) = K k_3(L(t)) r(t) [m] (a scalar function of t)."""
        def g(s):
            ramp = jnp.asarray(self.ramp_time, dtype=float)
            x = (s - self.switch_on) / jnp.where(ramp > 0, ramp, 1.0)
            r = jnp.where(ramp > 0, _smoothstep(x), 1.0)
            return self.gain * L_of_t(s) * r
        return g(t)


class FeedbackSolution(eqx.Module):
    """Output of `simulate_feedback` on its grid.

    ``ts`` [s]; ``ys`` model states; ``sway`` [rad]; ``trolley_position`` [m] (operator +
    feedback), ``trolley_velocity`` [m/s], ``trolley_acceleration`` [m/s^2];
    ``feedback_position`` [m] (the feedback part); ``cable_length`` [m]; ``result``.
    ``gain``: K = khat / k_3 as passed in `DelayedFeedback.gain`; ``loop_gain``: c_4 K, the
    gain of (3.11) the model sees at the switch-on cable length (the stability chart's K;
    see the gain convention of `DelayedFeedback`). ``peak_trolley_velocity`` [m/s] and
    ``peak_trolley_acceleration`` [m/s^2]: the largest closed-loop |velocity| and
    |acceleration| on the grid (compare with the drive limits of `CraneParams`).
    """

    ts: Array
    ys: Array
    sway: Array
    trolley_position: Array
    trolley_velocity: Array
    trolley_acceleration: Array
    feedback_position: Array
    cable_length: Array
    result: Any
    gain: Array | None = None
    loop_gain: Array | None = None
    peak_trolley_velocity: Array | None = None
    peak_trolley_acceleration: Array | None = None


def _closed_loop_field(t, Y, Yd, dYd, args):
    """Neutral delay equation of model + feedback. Y = (model state, p, pdot), p the feedback
    displacement of the trolley. pddot = d^2/dt^2 [g(t) sin(phi_m(t - tau))] needs the
    DELAYED sway acceleration, i.e. dYd (the neutral term)."""
    model, params, trolley, hoist, fb = args
    n = model.state_size
    y, yd, dyd = Y[:n], Yd[:n], dYd[:n]
    tau = fb.delay
    td = t - tau

    def k3_of(s):
        return params.vertical_cable_projection(hoist.evaluate(s)[0])

    def gfun(s):
        return fb.envelope(s, k3_of)

    # g, g', g'' by nested forward mode (the ramp and a changing k3 both move g)
    def dg(s):
        return jax.jvp(gfun, (s,), (jnp.ones_like(s),))

    (g0, g1), (_, g2) = jax.jvp(dg, (t,), (jnp.ones_like(t),))

    # measured sway phi_m(t - tau) and its first two time derivatives along the delayed motion
    Lz, Lzd, Lzdd = hoist.evaluate(td)
    phi_d = model.sway(yd, Lz, params)
    phid_d = model.sway_rate(yd, Lz, Lzd, params)
    # phi'' (t - tau) = d/dt sway_rate(y, L, Ldot) along (ydot, Ldot, Lddot): the neutral term
    phidd_d = jax.jvp(lambda yy, l_, ld: model.sway_rate(yy, l_, ld, params),
                      (yd, Lz, Lzd), (dyd, Lzd, Lzdd))[1]
    s0 = jnp.sin(phi_d)
    s1 = jnp.cos(phi_d) * phid_d
    s2 = jnp.cos(phi_d) * phidd_d - jnp.sin(phi_d) * phid_d**2
    pdd_exact = g2 * s0 + 2.0 * g1 * s1 + g0 * s2
    ws = fb.servo_bandwidth
    command = g0 * jnp.sin(fb.measured(phi_d))
    pdd_servo = ws**2 * (command - Y[n]) - 2.0 * ws * Y[n + 1]
    pdd = jnp.where(ws > 0, pdd_servo, pdd_exact)
    _, _, acc_o = trolley.evaluate(t)
    L, Lv, La = hoist.evaluate(t)
    dy = model.rhs(y, acc_o + pdd, L, Lv, La, params)
    return jnp.concatenate([dy, jnp.stack([Y[n + 1], pdd])])


def _as_array_tree(tree):
    # Python floats are static under filter_jit: a new gain would recompile the solve
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=float)
        if isinstance(x, (float, int)) and not isinstance(x, bool) else x, tree)


class _HermiteHistory(eqx.Module):
    """Cubic Hermite interpolant through (t_k, y_k, ydot_k) on a uniform grid: the history of
    the delay equation from an open-loop `simulate` (derivatives from the model's rhs)."""

    t0: Array
    dt: Array
    ys: Array
    dys: Array

    def __call__(self, t):
        from ..numerics.delay import hermite

        m = self.ys.shape[0] - 1
        k = jnp.clip(jnp.floor((t - self.t0) / self.dt).astype(int), 0, m - 1)
        s = (t - self.t0 - k * self.dt) / self.dt
        return hermite(self.ys[k], self.ys[k + 1], self.dys[k], self.dys[k + 1], self.dt, s)


def simulate_feedback(model, params, trolley, hoist, feedback: DelayedFeedback, t_span, *,
                      y0=None, steps_per_delay: int = 24, rtol: float = 1e-10,
                      atol: float = 1e-10, check_limits: bool = True,
                      limits: str = "warn", max_steps: int | None = None,
                      throw: bool = True) -> FeedbackSolution:
    """Simulate a crane model with the operator profile ``trolley`` plus delayed feedback.

    Before ``feedback.switch_on`` the loop is open: `jaxshape.crane.simulate` (diffrax) runs the
    model for the trolley and hoist profiles and its samples on the delay grid of the last
    delay interval become the history. From switch-on the neutral delay equation
    (`_closed_loop_field`) is integrated by `jaxshape.numerics.solve_delay` (h = delay /
    ``steps_per_delay``). If switch_on <= t0 the history is rest (``y0`` or the model's rest
    state, constant). Returns the two parts concatenated on the open-loop output grid and the
    delay grid. `jax.vmap` over feedback gains works (the delay fixes the grid: keep it fixed
    in a batch).

    ``feedback.gain`` is K = khat / k_3 (the loop gain is c_4 K: see `DelayedFeedback`);
    the result carries both. ``limits``: what to do when the closed-loop trolley motion
    exceeds ``params.max_trolley_velocity`` / ``max_trolley_acceleration`` (concrete
    results only): "warn" (default, a RuntimeWarning with the peak demand and the limit),
    "raise" (ValueError) or "ignore"; the drive is never saturated. ``max_steps``: budget of
    delay-solver steps plus open-loop output times (default
    `jaxshape.numerics.delay.MAX_DELAY_STEPS`); a longer grid is refused up front with its
    size in the message.
    """
    from ..numerics.delay import MAX_DELAY_STEPS, solve_delay
    from .profiles import as_profile
    from .simulate import simulate

    require_x64("crane.simulate_feedback")
    where = "crane.simulate_feedback"
    if not isinstance(feedback, DelayedFeedback):
        raise TypeError(f"{where}: feedback must be a DelayedFeedback, got "
                        f"{type(feedback).__name__}")
    steps_per_delay = _static_int("steps_per_delay", steps_per_delay, 2, 100_000, where)
    max_steps = MAX_DELAY_STEPS if max_steps is None else _static_int(
        "max_steps", max_steps, 1, 2**40, where)
    if limits not in ("warn", "raise", "ignore"):
        raise ValueError(f"{where}: limits = {limits!r} must be 'warn', 'raise' or 'ignore'")
    _finite_number("rtol", rtol, where, lo=0.0, strict=True)
    _finite_number("atol", atol, where, lo=0.0, strict=True)
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    if len(t_span) != 2:
        raise ValueError(f"{where}: t_span must be (t0, t1), got {t_span!r}")
    t0, t1 = (float(t) for t in t_span)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ValueError(f"{where}: t_span = ({t0}, {t1}) must be finite with t1 > t0")
    tau = concrete_values(jnp.asarray(feedback.delay))
    ton = concrete_values(jnp.asarray(feedback.switch_on))
    if tau is None or ton is None:
        raise ValueError("simulate_feedback: feedback.delay and feedback.switch_on must be "
                         "concrete (they fix the time grid); vmap over the gain instead")
    tau, ton = float(tau), float(ton)
    _check_grid_budget(tau, ton, t0, t1, steps_per_delay, max_steps, where)
    gain = concrete_values(jnp.asarray(feedback.gain))
    L_on = hoist.evaluate(jnp.asarray(max(ton, t0)))[0]
    w_on, b_on = linear_coefficients(params, L_on)
    loop_gain = b_on * params.vertical_cable_projection(L_on) * feedback.gain
    lg = concrete_values(loop_gain)
    if gain is not None and gain.ndim == 0 and float(gain) != 0.0 and lg is not None:
        # warn (with the growth rate) when the linearised loop (3.11) at the switch-on cable
        # length lies outside every pocket: loop gain c4 K, gamma = tau / T, nu = c / (2 omega_o)
        check_gain(float(lg), tau * float(w_on) / TWO_PI,
                   float(params.damping) / (2 * float(w_on)))
    n = model.state_size
    h = tau / steps_per_delay
    if ton > t0 + 1e-12:
        if ton - tau < t0 - 1e-12:
            raise ValueError(f"simulate_feedback: switch_on = {ton} s must be at least one "
                             f"delay ({tau} s) after t0 = {t0} s (the history needs it)")
        n_ol = max(int(np.ceil((ton - tau - t0) / (0.5 * h))), 1)
        ts_a = np.linspace(t0, ton - tau, n_ol + 1)
        ts_b = ton - tau + 0.5 * h * np.arange(1, 2 * steps_per_delay + 1)
        ts_ol = np.concatenate([ts_a, ts_b])
        ol = simulate(model, params, trolley, hoist, (t0, ton), y0=y0, saveat=ts_ol,
                      rtol=rtol, atol=atol, check_limits=check_limits, throw=throw)
        yb = ol.ys[n_ol:]

        def deriv(t, ref, y):
            _, _, a = trolley.evaluate(t, ref)
            L, Lv, La = hoist.evaluate(t, ref)
            return model.rhs(y, a, L, Lv, La, params)

        # The derivative at the switch-on node is its LEFT limit (the history ends there; the
        # solver takes it as phi'(t0-)): a maneuver that stops exactly at switch-on has a
        # jump there, and its right limit made the history's last cubic wrong by O(1) in
        # slope, an O(h) velocity error that the neutral loop never corrects (the trolley
        # drifted by ~1 mm/s at 24 steps per delay, first order in h).
        th = np.asarray(ts_ol[n_ol:])
        refs = th.copy()
        refs[-1] = th[-1] - 0.25 * h
        dyb = jax.vmap(deriv)(jnp.asarray(th), jnp.asarray(refs), yb)
        z = jnp.zeros((yb.shape[0], 2))
        hist = _HermiteHistory(t0=jnp.asarray(ton - tau), dt=jnp.asarray(0.5 * h),
                               ys=jnp.concatenate([yb, z], axis=1),
                               dys=jnp.concatenate([dyb, z], axis=1))
        ol_part = (np.asarray(ts_ol[:-1]), ol.ys[:-1])
    else:
        if y0 is None:
            L0, Ld0, _ = hoist.evaluate(t0)
            y0 = model.initial_state(params, L0, Ld0)
        hist = jnp.concatenate([jnp.asarray(y0, dtype=float), jnp.zeros(2)])
        ol_part = None
    args = _as_array_tree((model, params, trolley, hoist, feedback))
    # stage_loop: the crane vector fields are expensive to compile (the four-bar's
    # saddle-point solve), trace them once
    sol = solve_delay(_closed_loop_field, ton if ton > t0 else t0, t1, hist, tau, args,
                      steps_per_delay=steps_per_delay, stage_loop=True, max_steps=max_steps,
                      throw=throw)
    ts, ys = sol.ts, sol.ys[:, :n]
    p, pd = sol.ys[:, n], sol.ys[:, n + 1]
    pdd = sol.dys_right[:, n + 1]
    if ol_part is not None:
        ts = jnp.concatenate([jnp.asarray(ol_part[0]), ts])
        ys = jnp.concatenate([ol_part[1], ys])
        k = ol_part[0].shape[0]
        p = jnp.concatenate([jnp.zeros(k), p])
        pd = jnp.concatenate([jnp.zeros(k), pd])
        pdd = jnp.concatenate([jnp.zeros(k), pdd])

    def outs(t, y):
        f, v, a = trolley.evaluate(t)
        L, Lv, _ = hoist.evaluate(t)
        return model.sway(y, L, params), f, v, a, L

    sway, f, v, a, L = jax.vmap(outs)(ts, ys)
    vel, acc = v + pd, a + pdd
    out = FeedbackSolution(ts=ts, ys=ys, sway=sway, trolley_position=f + p,
                           trolley_velocity=vel, trolley_acceleration=acc,
                           feedback_position=p, cable_length=L, result=sol.result,
                           gain=jnp.asarray(feedback.gain, dtype=float), loop_gain=loop_gain,
                           peak_trolley_velocity=jnp.max(jnp.abs(vel)),
                           peak_trolley_acceleration=jnp.max(jnp.abs(acc)))
    if limits != "ignore":
        _check_drive_limits(out, params, limits)
    return out


def _check_grid_budget(tau, ton, t0, t1, steps_per_delay, max_steps, where):
    """Refuse, before anything is allocated, a closed-loop grid (delay-solver steps +
    open-loop output times) beyond ``max_steps``, with its size in the message."""
    n_steps = int(np.ceil((t1 - max(ton, t0)) / tau - 1e-12)) * steps_per_delay
    n_ol = (int(np.ceil((ton - tau - t0) / (0.5 * tau / steps_per_delay))) + 2 * steps_per_delay
            if ton > t0 + 1e-12 else 0)
    if n_steps + n_ol > max_steps:
        raise ValueError(
            f"{where}: the delay grid needs {n_steps} solver steps + {n_ol} open-loop output "
            f"times = {n_steps + n_ol} (delay {tau:.6g} s, steps_per_delay {steps_per_delay}, "
            f"window {t1 - t0:.6g} s), over the budget max_steps = {max_steps}; use a longer "
            "delay, fewer steps per delay, a shorter window or a larger max_steps")


def _check_drive_limits(out, params, limits):
    """Warn or raise when the (concrete) closed loop exceeds the trolley drive limits."""
    for what, peak, name, unit in (
            ("velocity", out.peak_trolley_velocity, "max_trolley_velocity", "m/s"),
            ("acceleration", out.peak_trolley_acceleration, "max_trolley_acceleration",
             "m/s^2")):
        pk, lim = concrete_values(peak), concrete_values(jnp.asarray(getattr(params, name)))
        if pk is None or lim is None or np.ndim(pk) or np.ndim(lim):
            continue
        if np.isfinite(lim) and pk > float(lim) * (1 + 1e-9):
            msg = (f"crane.simulate_feedback: the closed-loop trolley {what} peaks at "
                   f"{float(pk):.6g} {unit}, beyond CraneParams.{name} = {float(lim):.6g} "
                   f"{unit} (the drive is not saturated: lower the gain, ramp it in, or "
                   "raise the limit)")
            if limits == "raise":
                raise ValueError(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=3)


def simulate_controlled(controller, model, params, trolley, hoist, t_span, *, y0=None,
                        saveat=None, rtol: float = 1e-10, atol: float = 1e-10,
                        check_limits: bool = True, throw: bool = True) -> FeedbackSolution:
    """The ``controller=`` branch of `jaxshape.crane.simulate` (issue 8 contract).

    ``crane.simulate(model, params, trolley, hoist, t_span, controller=DelayedFeedback(...))``
    routes here: ``trolley`` / ``hoist`` are the OPERATOR's profiles, the controller's delayed
    term is added to the trolley motion, and the closed loop is integrated by
    `simulate_feedback` with ``steps_per_delay = controller.steps_per_delay`` (identical
    numbers). Returns a `FeedbackSolution` on the solver's grid (open-loop output grid up to
    switch-on, then the delay grid), so ``saveat`` must be None. ``check_limits`` checks the
    operator profiles against the drive limits (the feedback adds to them).
    """
    from .profiles import as_profile
    from .simulate import check_profiles

    if not isinstance(controller, DelayedFeedback):
        raise TypeError("crane.simulate: controller must be a jaxshape.crane.DelayedFeedback, "
                        f"got {type(controller).__name__}")
    if saveat is not None:
        raise ValueError("crane.simulate with a controller returns the delay solver's grid "
                         "(FeedbackSolution.ts): saveat must be None")
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    t0, t1 = (float(t) for t in t_span)
    if not t1 > t0:
        raise ValueError(f"simulate: t_span = ({t0}, {t1}) must satisfy t_span[1] > t_span[0]")
    tau = concrete_values(jnp.asarray(controller.delay))
    ton = concrete_values(jnp.asarray(controller.switch_on))
    if tau is not None and ton is not None and np.ndim(tau) == 0 and np.ndim(ton) == 0:
        from ..numerics.delay import MAX_DELAY_STEPS
        _check_grid_budget(float(tau), float(ton), t0, t1, controller.steps_per_delay,
                           MAX_DELAY_STEPS, "crane.simulate")
    if check_limits:
        check_profiles(params, trolley, hoist, t0, t1)
    return simulate_feedback(model, params, trolley, hoist, controller, (t0, t1), y0=y0,
                             steps_per_delay=controller.steps_per_delay, rtol=rtol, atol=atol,
                             check_limits=False, throw=throw)


def check_gain(K, gamma, nu, *, warn: bool = True):
    """Rightmost root at (K, gamma); warn (naming the values) if the loop is unstable.

    Returns the growth rate sigma = Re z [units of omega_o]. |K| >= 1 is outside every
    pocket for any delay (the neutral chain, module docstring).
    """
    where = "crane.check_gain"
    for name, v in (("K", K), ("gamma", gamma), ("nu", nu)):
        if concrete_values(v) is None:
            raise ValueError(f"{where}: {name} must be concrete (it warns from Python); "
                             "use rightmost_root under jit/vmap")
    z = complex(rightmost_root(K, gamma, nu))
    sigma = z.real
    if warn and not sigma < 0:
        why = " (|K| >= 1: the neutral root chain is unstable for every delay)" \
            if abs(float(K)) >= 1 else ""
        warnings.warn(f"delayed feedback K = {float(K):.4g}, gamma = tau/T = {float(gamma):.4g} "
                      f"lies outside every stability pocket (nu = {float(nu):.4g}): the "
                      f"rightmost root grows at sigma = {sigma:.4g} omega_o{why}",
                      RuntimeWarning, stacklevel=2)
    return sigma


# ====================================================================== design in the pockets
class DampingOptimum(eqx.Module):
    """Best (K, gamma) found by `max_damping`: sigma = Re z there [omega_o], lam = Im z, and
    the path (K, gamma, sigma) of the ascent."""

    K: Array
    gamma: Array
    sigma: Array
    lam: Array
    path: Array


@eqx.filter_jit
def _ascent(nu, x0, lr, steps, n_chain):
    import optax

    def loss(x):
        return _rightmost(x[0], x[1], nu, n_chain, 60).real

    sched = optax.exponential_decay(lr, transition_steps=steps, decay_rate=0.02)
    opt = optax.adam(sched)

    def body(carry, _):
        x, st, best = carry
        val, g = jax.value_and_grad(loss)(x)
        upd, st = opt.update(g, st, x)
        x = x + upd
        # stay in the neutral-stable strip |K| < 1 and at positive delays
        x = jnp.stack([jnp.clip(x[0], -0.999, 0.999), jnp.maximum(x[1], 1e-3)])
        best = jnp.where(val < best[2], jnp.stack([x[0] - upd[0], x[1] - upd[1], val]), best)
        return (x, st, best), jnp.stack([x[0], x[1], val])

    init = (x0, opt.init(x0), jnp.array([x0[0], x0[1], jnp.inf]))
    (x, _, best), path = jax.lax.scan(body, init, None, length=steps)
    return best, path


def max_damping(nu, K0, gamma0, *, steps: int = 300, lr: float = 0.02,
                n_chain: int = 12) -> DampingOptimum:
    """Gain-delay pair of maximum damping (most negative sigma) in the pocket of (K0, gamma0).

    Adam (optax) on sigma(K, gamma) = Re of `rightmost_root`, whose gradient is the implicit
    one. The optimum of a rightmost root is typically where two roots tie (the pendulum root
    and a neutral-chain root): sigma is not smooth there, so the step decays geometrically and
    the best iterate is returned. Start inside the pocket you want.
    """
    require_x64("crane.max_damping")
    where = "crane.max_damping"
    steps = _static_int("steps", steps, 1, 100_000, where)
    n_chain = _static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    _finite_number("lr", lr, where, lo=0.0, strict=True)
    _finite_number("nu", nu, where)
    _finite_number("K0", K0, where)
    _finite_number("gamma0", gamma0, where, lo=0.0)
    x0 = jnp.array([K0, gamma0], dtype=float)
    best, path = _ascent(jnp.asarray(nu, float), x0, jnp.asarray(lr, float), int(steps),
                         int(n_chain))
    z = rightmost_root(best[0], best[1], nu, n_chain=n_chain)
    return DampingOptimum(K=best[0], gamma=best[1], sigma=z.real, lam=z.imag, path=path)


def pocket_optima(chart: StabilityChart, *, min_cells: int = 4, steps: int = 300,
                  lr: float | None = None, n_chain: int = 12) -> list[dict]:
    """Maximum damping in EVERY stability pocket of a chart (not only the first).

    The pockets are the connected components (4-neighbour, `scipy.ndimage.label`), with at
    least ``min_cells`` cells, of the cells where the feedback ADDS damping, sigma < -nu (the
    K = 0 value): near K = 0 the chart is stable for every delay (sigma = -nu -
    K sin(2 pi gamma) / 2 + O(K^2)), and that weakly stable strip joins all pockets into one
    stable set, so "stable" alone cannot separate them. In each, `max_damping` starts from
    the grid cell of most negative sigma; the Adam step is scaled to the pocket's extent
    (default lr = 0.02 x min(1, smaller side / 0.5), `max_damping`'s 0.02 for the first pocket)
    so the ascent stays inside it. Returns one
    dict per pocket, sorted by the delay of its start: ``label``, ``cells``, ``K_range``,
    ``gamma_range``, ``grid`` (K, gamma, sigma of the best cell) and ``optimum`` (K, gamma,
    sigma, lam after the ascent); ``inside`` says whether the optimum's nearest grid cell
    belongs to the same pocket.
    """
    from scipy import ndimage

    where = "crane.pocket_optima"
    if not isinstance(chart, StabilityChart):
        raise TypeError(f"{where}: chart must be a StabilityChart, got {type(chart).__name__}")
    min_cells = _static_int("min_cells", min_cells, 1, 2**31 - 1, where)
    steps = _static_int("steps", steps, 1, 100_000, where)
    if lr is not None:
        _finite_number("lr", lr, where, lo=0.0, strict=True)
    sig = np.asarray(chart.sigma)
    K = np.asarray(chart.K)
    g = np.asarray(chart.gamma)
    nu = float(concrete_values(jnp.asarray(chart.nu)))
    lab, n = ndimage.label(np.isfinite(sig) & (sig < -nu - 1e-9))
    out = []
    for i in range(1, n + 1):
        m = lab == i
        if m.sum() < min_cells:
            continue
        ig, ik = np.nonzero(m)
        j = np.argmin(np.where(m, sig, np.inf))
        jg, jk = divmod(int(j), sig.shape[1])
        k_rng = (float(K[ik.min()]), float(K[ik.max()]))
        g_rng = (float(g[ig.min()]), float(g[ig.max()]))
        side = max(min(k_rng[1] - k_rng[0], g_rng[1] - g_rng[0]), 1e-3)
        step = lr if lr is not None else 0.02 * min(1.0, side / 0.5)
        opt = max_damping(chart.nu, float(K[jk]), float(g[jg]), steps=steps, lr=step,
                          n_chain=n_chain)
        ko, go = float(opt.K), float(opt.gamma)
        near = lab[int(np.argmin(np.abs(g - go))), int(np.argmin(np.abs(K - ko)))]
        out.append(dict(label=i, cells=int(m.sum()), K_range=k_rng, gamma_range=g_rng,
                        grid=(float(K[jk]), float(g[jg]), float(sig[jg, jk])),
                        optimum=(ko, go, float(opt.sigma), float(opt.lam)),
                        inside=bool(near == i)))
    out.sort(key=lambda d: (d["grid"][1], d["grid"][0]))
    return out


@eqx.filter_jit
def _sigma_and_grad(nu, x, n_chain):
    return jax.value_and_grad(lambda y: _rightmost(y[0], y[1], nu, n_chain, 60).real)(x)


def trace_pocket_boundary(nu, K0, gamma0, *, ds: float = 0.01, max_points: int = 400,
                          n_chain: int = 12, gamma_max: float | None = None,
                          direction: int = 1):
    """Trace the boundary sigma(K, gamma) = 0 of the pocket containing (K0, gamma0).

    Pseudo-arclength continuation of the one equation sigma = Re z_rightmost = 0 in the plane
    (K, gamma): predictor along the tangent (grad sigma rotated by 90 degrees), corrector
    Newton along grad sigma (minimum-norm step); the gradient is the implicit derivative of the
    rightmost root, so the corners where the rightmost root changes branch are crossed by the
    corrector. Starts from the boundary point found by bisection from (K0, gamma0) (inside,
    sigma < 0) towards larger K. Stops on closing the loop or leaving |K| < 1, gamma > 0 (or
    gamma > gamma_max). ``direction`` = +1 / -1 picks the sense of travel. Returns an (m, 2)
    numpy array of (K, gamma).
    """
    require_x64("crane.trace_pocket_boundary")
    where = "crane.trace_pocket_boundary"
    _finite_number("ds", ds, where, lo=0.0, strict=True)
    max_points = _static_int("max_points", max_points, 1, 1_000_000, where)
    n_chain = _static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    if direction not in (1, -1):
        raise ValueError(f"{where}: direction = {direction!r} must be +1 or -1")
    if gamma_max is not None:
        _finite_number("gamma_max", gamma_max, where, lo=0.0, strict=True)
    for name, v in (("nu", nu), ("K0", K0), ("gamma0", gamma0)):
        _finite_number(name, v, where)
    nu = jnp.asarray(nu, float)

    def sig(x):
        v, g = _sigma_and_grad(nu, jnp.asarray(x, float), int(n_chain))
        return float(v), np.asarray(g)

    s0, _ = sig([K0, gamma0])
    if not s0 < 0:
        raise ValueError(f"trace_pocket_boundary: (K0, gamma0) = ({K0}, {gamma0}) is not inside "
                         f"a pocket (sigma = {s0:.4g} >= 0)")
    lo, hi = float(K0), 0.999
    if sig([hi, gamma0])[0] < 0:
        raise ValueError("trace_pocket_boundary: no boundary between K0 and K = 0.999 at gamma0")
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if sig([mid, gamma0])[0] < 0:
            lo = mid
        else:
            hi = mid
    x = np.array([0.5 * (lo + hi), gamma0])
    pts = [x.copy()]
    _, g = sig(x)
    tang = direction * np.array([-g[1], g[0]]) / np.linalg.norm(g)
    for _ in range(max_points):
        xp = x + ds * tang
        for _ in range(8):
            v, g = sig(xp)
            xp = xp - v * g / max(float(g @ g), 1e-300)
            if abs(v) < 1e-12:
                break
        if not np.all(np.isfinite(xp)):
            break
        _, g = sig(xp)
        new_t = np.array([-g[1], g[0]]) / np.linalg.norm(g)
        if new_t @ tang < 0:
            new_t = -new_t
        step = xp - x
        if np.linalg.norm(step) > 0:
            # follow the secant through corners (the gradient turns abruptly there)
            sec = step / np.linalg.norm(step)
            new_t = new_t if new_t @ sec > 0.5 else sec
        x, tang = xp, new_t
        pts.append(x.copy())
        if abs(x[0]) >= 0.999 or x[1] <= 0 or (gamma_max is not None and x[1] > gamma_max):
            break
        if len(pts) > 10 and np.linalg.norm(x - pts[0]) < 1.5 * ds:
            break
    return np.array(pts)


# ====================================================================== design in the time domain
class FeedbackTuning(eqx.Module):
    """Result of `tune_feedback`: the tuned ``gain`` K [1] and ``delay`` [s], the objective
    there [m], and the path (gain, delay, objective) of the iterations."""

    gain: Array
    delay: Array
    objective: Array
    path: Array


@eqx.filter_jit
def _tuning_value_and_grad(x, model, params, trolley, hoist, fb0, hist, t_on, d0, t_samples,
                           n_per, n_int, pnorm):
    from ..numerics.delay import solve_delay

    n = model.state_size

    def objective(x):
        fb = eqx.tree_at(lambda f: (f.gain, f.delay), fb0, (x[0], x[1] * d0))
        sol = solve_delay(_closed_loop_field, t_on, None, hist, fb.delay,
                          (model, params, trolley, hoist, fb), steps_per_delay=n_per,
                          n_intervals=n_int, stage_loop=True, throw=False)
        ys = sol.evaluate(t_samples)[:, :n]
        L = jax.vmap(lambda t: hoist.evaluate(t)[0])(t_samples)
        x_cg = jax.vmap(lambda y, l_: model.payload_position(y, l_, params)[0])(ys, L)
        # soft maximum of |sway| over the window: the p-norm mean (-> max as p grows)
        return jnp.mean(jnp.abs(x_cg) ** pnorm) ** (1.0 / pnorm)

    # forward mode, two tangents in one vmapped pass (the four-bar's lineax solve is cheaper
    # to differentiate forwards than to reverse through the delay scan)
    vals, ders = jax.vmap(lambda e: jax.jvp(objective, (x,), (e,)))(jnp.eye(2))
    return vals[0], ders


def tune_feedback(model, params, trolley, hoist, feedback: DelayedFeedback, t_measure: float,
                  t_end: float, *, steps: int = 30, lr: float = 0.03,
                  delay_bounds: tuple[float, float] | None = None, steps_per_delay: int = 12,
                  pnorm: float = 8.0, n_samples: int = 240, y0=None) -> FeedbackTuning:
    """Tune (gain, delay) of ``feedback`` for the sway over [t_measure, t_end] by gradient.

    Objective: the p-norm mean (a soft maximum) of the payload's horizontal CG offset
    relative to the trolley [m] on ``n_samples`` times in [t_measure, t_end], from the closed
    loop integrated by `jaxshape.numerics.solve_delay` (the neutral delay equation of
    `simulate_feedback`, from ``feedback.switch_on``; the open-loop history is computed once,
    it depends on neither the gain nor the delay). The gradient with respect to the gain AND
    the delay is taken through the delay solver (forward mode; the step h = delay / N moves
    with the delay); Adam (optax) in (gain, delay / delay_0) with the delay projected onto
    ``delay_bounds`` [s] (default 0.3x-2x the initial delay). Not the asymptotic damping: a
    finite-time objective, where the switch-on transient counts. The open loop runs from
    t = 0 (state ``y0``, default rest). Verify the result with
    `simulate_feedback` and `check_gain` (the objective window does not guarantee stability).
    """
    import optax

    from .profiles import as_profile
    from .simulate import simulate

    require_x64("crane.tune_feedback")
    where = "crane.tune_feedback"
    if not isinstance(feedback, DelayedFeedback):
        raise TypeError(f"{where}: feedback must be a DelayedFeedback, got "
                        f"{type(feedback).__name__}")
    steps = _static_int("steps", steps, 1, 100_000, where)
    steps_per_delay = _static_int("steps_per_delay", steps_per_delay, 2, 100_000, where)
    n_samples = _static_int("n_samples", n_samples, 1, 10_000_000, where)
    _finite_number("lr", lr, where, lo=0.0, strict=True)
    _finite_number("pnorm", pnorm, where, lo=1.0)
    _finite_number("t_measure", t_measure, where)
    _finite_number("t_end", t_end, where)
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    d0 = float(concrete_values(jnp.asarray(feedback.delay)))
    ton = float(concrete_values(jnp.asarray(feedback.switch_on)))
    lo, hi = delay_bounds if delay_bounds is not None else (0.3 * d0, 2.0 * d0)
    if not 0 < lo < hi < math.inf:
        raise ValueError(f"tune_feedback: delay_bounds = {(lo, hi)} must satisfy "
                         "0 < lo < hi < inf")
    if not ton < t_measure < t_end:
        raise ValueError(f"tune_feedback: need switch_on < t_measure < t_end, got {ton}, "
                         f"{t_measure}, {t_end}")
    if not ton - hi > 0:
        raise ValueError(f"tune_feedback: switch_on = {ton} s must exceed the largest delay "
                         f"{hi} s (the history comes from the open-loop solve from t = 0)")
    n = model.state_size
    # open-loop history on [switch_on - hi, switch_on], fine fixed grid (Hermite, exact rhs
    # derivatives): independent of the tuned parameters, so computed once
    dt = min(0.02, (hi - lo) / 50)
    m = int(np.ceil(hi / dt))
    from ..numerics.delay import MAX_DELAY_STEPS
    n_int = int(np.ceil((t_end - ton) / lo)) + 1
    if n_int * steps_per_delay + m > MAX_DELAY_STEPS:
        raise ValueError(f"{where}: the delay grid needs {n_int} x {steps_per_delay} steps + "
                         f"{m} history samples, over the budget of {MAX_DELAY_STEPS} "
                         "(raise the lower delay bound or shorten the window)")
    ts_h = ton - hi + (hi / m) * np.arange(m + 1)
    ts_ol = np.concatenate([[0.0], ts_h]) if ts_h[0] > 0 else ts_h
    ol = simulate(model, params, trolley, hoist, (0.0, ton), y0=y0, saveat=ts_ol, rtol=1e-10,
                  atol=1e-10)
    yb = ol.ys[-(m + 1):]

    def deriv(t, ref, y):
        _, _, a = trolley.evaluate(t, ref)
        L, Lv, La = hoist.evaluate(t, ref)
        return model.rhs(y, a, L, Lv, La, params)

    # left limit at the switch-on node (see `simulate_feedback`)
    refs = np.array(ts_h, dtype=float)
    refs[-1] = ts_h[-1] - 0.25 * (hi / m)
    dyb = jax.vmap(deriv)(jnp.asarray(ts_h), jnp.asarray(refs), yb)
    z = jnp.zeros((yb.shape[0], 2))
    hist = _HermiteHistory(t0=jnp.asarray(ton - hi), dt=jnp.asarray(hi / m),
                           ys=jnp.concatenate([yb, z], axis=1),
                           dys=jnp.concatenate([dyb, z], axis=1))
    t_samples = jnp.linspace(t_measure, t_end, int(n_samples))
    args = _as_array_tree((model, params, trolley, hoist, feedback))
    fb0 = args[4]
    opt = optax.adam(optax.exponential_decay(lr, transition_steps=max(int(steps), 1),
                                             decay_rate=0.1))
    x = jnp.array([float(concrete_values(jnp.asarray(feedback.gain))), 1.0])
    st = opt.init(x)
    path = []
    best = (np.inf, x)
    for _ in range(int(steps)):
        val, g = _tuning_value_and_grad(x, *args[:4], fb0, hist, jnp.asarray(ton),
                                        jnp.asarray(d0), t_samples, int(steps_per_delay),
                                        n_int, float(pnorm))
        v = float(val)
        path.append([float(x[0]), float(x[1]) * d0, v])
        if v < best[0]:
            best = (v, x)
        upd, st = opt.update(g, st, x)
        x = x + upd
        x = jnp.stack([x[0], jnp.clip(x[1], lo / d0, hi / d0)])
        # (the schedule below decays the step: the finite-time objective is a soft max of
        # oscillating samples, rough on the scale of a few per cent of the delay)
    v, xb = best
    return FeedbackTuning(gain=xb[0], delay=xb[1] * d0, objective=jnp.asarray(v),
                          path=jnp.asarray(np.array(path)))
