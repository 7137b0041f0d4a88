"""Linear theory of delayed-position feedback: characteristic roots, stability pockets.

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

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..._progress import Progress, check_progress
from ...numerics import require_x64, sweep
from ...numerics._x64 import concrete_values, is_tracer
from .checks import as_array_tree, finite_number, static_int

__all__ = ["characteristic", "rightmost_root", "stability_chart", "StabilityChart",
           "stability_boundaries", "check_gain", "linear_coefficients"]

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


def rightmost_core(K, gamma, nu, n_chain=12, iters=60):
    return _rightmost_c(n_chain, iters, K, gamma, nu)


# One module-level jit (n_chain, iters static): an eager call is one dispatch, not the
# op-by-op dispatch of the Newton loop (issue 18: 161 ms -> ~0.1 ms per eager call).
_rightmost_jit = jax.jit(_rightmost_c, static_argnums=(0, 1))

# Limits of the static options (beyond them a call would only compile and run longer).
MAX_CHAIN_GUESSES = 1000
MAX_NEWTON_ITERATIONS = 10_000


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
    if not isinstance(throw, (bool, np.bool_)):
        raise TypeError(f"{where}: throw = {throw!r} must be True or False")
    n_chain = static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    iters = static_int("iters", iters, 1, MAX_NEWTON_ITERATIONS, where)
    K = finite_number("K", K, where)
    gamma = finite_number("gamma", gamma, where, lo=0.0)
    nu = finite_number("nu", nu, where)
    if type(K) is float and type(gamma) is float and type(nu) is float:
        # eager scalars: one dispatch of the module-level jit (strongly typed like the
        # traced path below, so both share one compilation)
        return _rightmost_jit(n_chain, iters, np.float64(K), np.float64(gamma),
                              np.float64(nu))
    K, gamma, nu = (jnp.asarray(x, dtype=float) for x in (K, gamma, nu))
    z = rightmost_core(K, gamma, nu, n_chain, iters)
    bads = _root_checks(K, gamma, nu)
    if bads:
        bad = jax.lax.stop_gradient(jnp.any(jnp.stack(bads)))
        if throw:
            z = eqx.error_if(z, bad, _ROOT_MESSAGE)
        else:
            # NaN value AND NaN derivative in a bad lane (a plain where has derivative 0
            # there, a flat optimum): the poison term of `poison_invalid`
            us = [u for u in (K, gamma, nu) if isinstance(u, jax.core.Tracer)]
            zero = sum(jnp.sum(u - jax.lax.stop_gradient(u)) for u in us)
            poison = jnp.where(bad, jnp.nan, 0.0) * zero
            z = jnp.where(bad, (jnp.nan + 1j * jnp.nan) + poison, z)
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

    def __repr__(self):
        try:
            sig, K, g = (np.asarray(x) for x in (self.sigma, self.K, self.gamma))
            fin = np.isfinite(sig)
            return (f"StabilityChart(nu={float(self.nu):.6g}, K: {K.size} in [{K.min():.4g}, "
                    f"{K.max():.4g}], gamma: {g.size} in [{g.min():.4g}, {g.max():.4g}], "
                    f"stable fraction {float(np.mean(sig < 0)):.4f}, min sigma "
                    f"{float(np.min(sig[fin])) if fin.any() else float('nan'):.6g} omega_o)")
        except Exception:  # traced
            return eqx.Module.__repr__(self)


@eqx.filter_jit
def _chart_core(nu, K_grid, gamma_grid, chunk, n_chain, mesh=None):
    G, KK = jnp.meshgrid(gamma_grid, K_grid, indexing="ij")
    batch = (KK.ravel(), G.ravel())
    # 30 Newton iterations instead of 60, half the cost: sigma identical to 60 iterations
    # within 7.5e-16 on the 500 x 500 benchmark chart (first pocket) and within 4.3e-10 on
    # Fig. 3.6's 301 x 301 chart (abs(K) < 1, gamma < 2; no stability verdict changes)
    z = sweep(lambda kg: rightmost_core(kg[0], kg[1], nu, n_chain, 30), batch, chunk=chunk,
              mesh=mesh)
    # the inputs come back as device arrays (for the result) at no extra dispatch
    return z.real.reshape(G.shape), z.imag.reshape(G.shape), nu, K_grid, gamma_grid


def _chart_blocks(nu, K_grid, gamma_grid, chunk, n_chain, mesh, bar, rows):
    """The chart in ``bar.total`` blocks of ``rows`` delays each (the last padded with its
    final delay, so one compilation serves every block), one progress update each."""
    ng = gamma_grid.shape[0]
    nb = bar.total
    padded = np.concatenate([gamma_grid, np.full(rows * nb - ng, gamma_grid[-1])])
    sig, lam = [], []
    for b in range(nb):
        blk = padded[b * rows:(b + 1) * rows]
        s_, l_, *_ = _chart_core(nu, K_grid, blk, chunk, n_chain, mesh)
        sig.append(s_)
        lam.append(l_)
        bar.update(1, delays=f"{blk[0]:.4g}..{blk[-1]:.4g}")
    return (jnp.concatenate(sig)[:ng], jnp.concatenate(lam)[:ng], jnp.asarray(nu),
            jnp.asarray(K_grid), jnp.asarray(gamma_grid))


def stability_chart(nu, K_grid, gamma_grid, *, chunk: int | None = None,
                    n_chain: int = 12, mesh=None, throw: bool = True,
                    progress=False) -> StabilityChart:
    """Rightmost root of (3.11) over a (gamma, K) grid (vmapped through `numerics.sweep`).

    ``K_grid`` (nK,) finite, ``gamma_grid`` (ng,) finite and >= 0, ``nu`` finite; at most
    `MAX_CHART_CELLS` cells. Traced invalid grid values raise through `equinox.error_if`
    (``throw=True``) or give NaN cells (``throw=False``).

    ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.

    ``K_grid`` is the LOOP gain of (3.11) (for the crane models c_4 khat / k_3: pass
    ``DelayedFeedback(gain=K / c_4)``, see `DelayedFeedback`), ``gamma_grid`` the delay
    tau_d / T, ``nu`` = mu / omega_o.

    ``progress``: False/None (default, one compiled call), True (a tqdm bar) or a callable
    ``progress(done, total, message)`` (`jaxshape._progress`): the grid is then computed in
    up to 20 blocks of delays (the rows), one update each (same values to rounding).
    """
    require_x64("crane.stability_chart")
    where = "crane.stability_chart"
    n_chain = static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    if chunk is not None:
        chunk = static_int("chunk", chunk, 1, 2**31 - 1, where)
    check_progress(progress, where)
    finite_number("nu", nu, where)
    traced = is_tracer(nu, K_grid, gamma_grid)
    # concrete inputs stay NumPy (checked on the host; no eager device dispatch: issue 18)
    conv = ((lambda x: jnp.asarray(x, dtype=float)) if traced
            else (lambda x: np.asarray(x, dtype=np.float64)))
    nu, K_grid, gamma_grid = conv(nu), conv(K_grid), conv(gamma_grid)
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
    ng = gamma_grid.shape[0]
    rows = -(-ng // min(ng, 20))  # delays per progress block
    with Progress(progress, total=None if traced else -(-ng // rows),
                  desc="stability_chart", where=where) as bar:
        if bar.active and not traced:
            out = _chart_blocks(nu, K_grid, gamma_grid, chunk, n_chain, mesh, bar, rows)
        else:
            out = _chart_core(nu, K_grid, gamma_grid, chunk, n_chain, mesh)
            bar.update(bar.total or 1)
    sigma, lam = out[:2]
    if not traced:
        nu, K_grid, gamma_grid = out[2:]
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


def linear_coefficients(params, cable_length):
    """(omega_o [rad/s], c4 / k3 [rad s^2 / m]) of (2.15) at a fixed cable length.

    From the `DoublePendulum` model itself (phi'' = -omega_o^2 phi - (c4 / k3) fddot + ...,
    linearised by `jax.jacfwd` at rest), so the closed loop and its analysis share one model.
    """
    from .._params import check_cable_length, traced_checks

    check_cable_length(params, cable_length)
    w, b = _linear_coefficients(as_array_tree(params), jnp.asarray(cable_length, dtype=float))
    checks = traced_checks(params, cable_length)
    if checks:
        bads = jnp.stack([jnp.asarray(x) for x, _ in checks])
        w = eqx.branched_error_if(w, jax.lax.stop_gradient(jnp.any(bads)), jnp.argmax(bads),
                                  ["crane.linear_coefficients: " + m for _, m in checks])
    return w, b


@eqx.filter_jit
def _linear_coefficients(params, L):
    from .._pendulums import DoublePendulum

    y = jnp.zeros(2)
    dp = DoublePendulum()
    w2 = -jax.jacfwd(lambda p: dp.rhs(jnp.stack([p, 0.0]), 0.0, L, 0.0, 0.0, params)[1])(0.0)
    b = -jax.grad(lambda a: dp.rhs(y, a, L, 0.0, 0.0, params)[1])(0.0)
    return jnp.sqrt(w2), b

