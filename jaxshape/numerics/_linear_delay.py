"""Linear plants with delayed feedback: characteristic roots, stability charts, best design.

    x'(t) = A x(t) + sum_k B_k x(t - tau_k),     Delta(s) = s I - A - sum_k B_k e^{-s tau_k},

the closed loop of a linear plant x' = A0 x + b u under a delayed state feedback
u = -sum_k K_k x(t - tau_k) (B_k = -b K_k). Its characteristic roots are the zeros of
det Delta(s); the loop is asymptotically stable iff every root has Re s < 0, and the
rightmost real part is minus the decay rate of the slowest mode.

The rightmost root is computed in two stages:

1. the eigenvalues of a Chebyshev collocation of the infinitesimal generator of the
   solution semigroup (the "IGD" of Breda, Maset and Vermiglio, also DDE-BIFTOOL's): on
   nodes theta_i = tau_max (cos(i pi / N) - 1) / 2 of [-tau_max, 0] the generator is
   d/dtheta, with the boundary row phi'(0) = A phi(0) + sum_k B_k phi(-tau_k) (phi(-tau_k)
   by Lagrange interpolation); its rightmost eigenvalues converge spectrally in N;
2. Newton on det Delta(s) = 0 in the complex plane from that eigenvalue, to rounding.

The returned root is differentiable: one Newton step s* - F(s*, p) / F'(s*) at the
stopped-gradient root carries the implicit derivative ds/dp = -F_p / F_s, so
`maximize_decay_rate` runs `jaxshape.numerics.optimize` (optax) on it. Charts are
`jaxshape.numerics.sweep` over a parameter grid (vmap, chunks, meshes). The time response
of the same system is `LinearDelaySystem.simulate` (`solve_multi_delay`, the hand-written
method-of-steps solver: diffrax has no delay solver).
"""

import abc
from functools import lru_cache
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from .._progress import Progress, check_progress
from ._multi_delay import solve_multi_delay
from ._optimize import OptimizeResult, box_projection, optimize
from ._x64 import concrete_values, require_x64
from ._sweep import sweep


def _as_array(name, x):
    try:
        return jnp.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"LinearDelaySystem: {name} must be an array of numbers, got "
                        f"{x!r}") from exc


# Largest collocation matrix of `delay_rightmost_root`: n (nodes + 1) rows (a dense
# eigenvalue problem of that size: 4096 is ~1 GB and a minute of LAPACK).
MAX_COLLOCATION_SIZE = 4096


def _check(name, x, bad_fn, what):
    """ValueError when concrete, `eqx.error_if` when traced (per lane under vmap)."""
    c = concrete_values(x)
    if c is not None:
        if np.any(bad_fn(np, c)):
            raise ValueError(f"LinearDelaySystem: {name} must be {what}, got {c.tolist()}")
        return x
    return eqx.error_if(x, jnp.any(bad_fn(jnp, x)), f"LinearDelaySystem: {name} must be "
                        f"{what}")


class LinearDelaySystem(eqx.Module):
    """x'(t) = A x(t) + sum_k B[k] x(t - delays[k]): a linear delay system (t in s).

    - ``A`` (n, n): the undelayed part (plant and undelayed feedback); entry (i, j) in
      [unit of x_i / (unit of x_j x s)], e.g. 1/s or (m/s^2)/m;
    - ``B`` (k, n, n) (or one (n, n) matrix for k = 1): the delayed terms, same units;
    - ``delays`` (k,) [s] (or a scalar for k = 1): the constant delays tau_k > 0.

    Shapes are checked when built; non-finite entries and delays <= 0 raise a ValueError
    naming the argument (under jit/vmap: `equinox.error_if`, per lane).
    """

    A: Array
    B: Array
    delays: Array

    def __init__(self, A, B, delays):
        A, B, delays = (_as_array(name, x) for name, x in
                        (("A", A), ("B", B), ("delays", delays)))
        if A.ndim != 2 or A.shape[0] != A.shape[1] or A.shape[0] < 1:
            raise ValueError(f"LinearDelaySystem: A must be a square (n, n) matrix [1/s], "
                             f"got shape {A.shape}")
        n = A.shape[0]
        if B.ndim == 2:
            B = B[None]
        if delays.ndim == 0:
            delays = delays[None]
        if delays.ndim != 1 or delays.shape[0] < 1:
            raise ValueError(f"LinearDelaySystem: delays must be a 1-D array of k >= 1 "
                             f"delays [s], got shape {delays.shape}")
        k = delays.shape[0]
        if B.shape != (k, n, n):
            raise ValueError(f"LinearDelaySystem: B must have shape (k, n, n) = ({k}, {n}, "
                             f"{n}) (one n x n matrix per delay), got shape {B.shape}")
        self.A = _check("A", A, lambda m, x: ~m.isfinite(x), "finite")
        self.B = _check("B", B, lambda m, x: ~m.isfinite(x), "finite")
        self.delays = _check("delays", delays, lambda m, x: ~(m.isfinite(x) & (x > 0)),
                             "finite and > 0 (seconds)")

    @property
    def size(self) -> int:
        """n, the state dimension."""
        return self.A.shape[0]

    def characteristic_matrix(self, s):
        """Delta(s) = s I - A - sum_k B_k exp(-s tau_k), (n, n) complex, s in 1/s."""
        s = jnp.asarray(s, dtype=complex)
        e = jnp.exp(-s * self.delays)
        return s * jnp.eye(self.size) - self.A - jnp.einsum("k,kij->ij", e, self.B)

    def characteristic_function(self, s):
        """det Delta(s): its zeros are the characteristic roots [1/s]."""
        return jnp.linalg.det(self.characteristic_matrix(s))

    def vector_field(self, t, y, y_delayed, dy_delayed=None, args=None):
        """dx/dt for `solve_multi_delay`: ``y_delayed`` (k, n), row k is x(t - tau_k)."""
        return self.A @ y + jnp.einsum("kij,kj->i", self.B, y_delayed)

    def simulate(self, t1: float, history, *, t0: float = 0.0, steps_per_delay: int = 32,
                 **kwargs):
        """The time response on t0 <= t <= t1 [s] from the history phi(t), t <= t0 (a callable
        or a constant state), by `solve_multi_delay` (O(h^4) method of steps)."""
        return solve_multi_delay(self.vector_field, t0, t1, history, self.delays,
                                 steps_per_delay=steps_per_delay, **kwargs)


class AbstractDelayModel(eqx.Module):
    """A user plant with delayed feedback, parameterised by a design vector ``p``.

    Subclass it, keep the plant's physical constants as fields (SI units) and implement
    ``system(p) -> LinearDelaySystem``, the closed loop at the design parameters ``p`` (a
    1-D array, e.g. (gain, delay) in (N/m, s)). `delay_stability_chart` and
    `maximize_decay_rate` take the model; `delay_rightmost_root` takes ``model.system(p)``.
    """

    @abc.abstractmethod
    def system(self, p) -> LinearDelaySystem:
        """The closed loop `LinearDelaySystem` at the design parameters ``p`` (1-D)."""
        raise NotImplementedError


def _system_of(model, p, where):
    fn = getattr(model, "system", None)
    if not callable(fn):
        raise TypeError(f"{where}: model must be a numerics.AbstractDelayModel (a Module with "
                        f"system(p) -> LinearDelaySystem); {type(model).__name__} has no "
                        "system method")
    sys = fn(p)
    if not isinstance(sys, LinearDelaySystem):
        raise TypeError(f"{where}: model.system(p) must return a LinearDelaySystem, got "
                        f"{type(sys).__name__}")
    return sys


@lru_cache(maxsize=16)
def _cheb(N: int):
    """Chebyshev points x_i = cos(i pi / N) and their differentiation matrix (Trefethen)."""
    x = np.cos(np.pi * np.arange(N + 1) / N)
    c = np.r_[2.0, np.ones(N - 1), 2.0] * (-1.0) ** np.arange(N + 1)
    X = x[:, None] - x[None, :]
    D = np.outer(c, 1.0 / c) / (X + np.eye(N + 1))
    D -= np.diag(D.sum(axis=1))
    denom = np.prod(np.where(np.eye(N + 1, dtype=bool), 1.0, X), axis=1)
    return x, D, denom


def _igd_eigenvalues(system: LinearDelaySystem, nodes: int):
    """Eigenvalues [1/s] of the Chebyshev collocation (N = nodes) of the generator."""
    x, D, denom = _cheb(nodes)
    n, tmax = system.size, jnp.max(system.delays)
    xk = 1.0 - 2.0 * system.delays / tmax                 # -tau_k on [-1, 1]
    diff = xk[:, None] - x[None, :]                        # (k, N+1)
    eye = np.eye(nodes + 1, dtype=bool)
    lag = jnp.prod(jnp.where(eye[None], 1.0, diff[:, None, :]), axis=2) / denom  # (k, N+1)
    top = jnp.einsum("kj,kab->ajb", lag, system.B).reshape(n, n * (nodes + 1))
    top = top.at[:, :n].add(system.A)
    rest = jnp.kron(jnp.asarray(D[1:]) * (2.0 / tmax), jnp.eye(n))
    return jnp.linalg.eigvals(jnp.concatenate([top, rest]))


def _newton(system, s, steps):
    F = system.characteristic_function

    def body(_, s):
        f, df = jax.jvp(F, (s,), (jnp.ones_like(s),))
        ok = jnp.isfinite(f) & jnp.isfinite(df) & (jnp.abs(df) > 0)
        return s - jnp.where(ok, f / jnp.where(ok, df, 1.0), 0.0)

    return jax.lax.fori_loop(0, steps, body, s)


def _roots(system: LinearDelaySystem, nodes: int, count: int, newton_steps: int):
    """The ``count`` rightmost roots (Im >= 0 of each pair), refined, implicit gradients."""
    lam = jax.lax.stop_gradient(_igd_eigenvalues(jax.lax.stop_gradient(system), nodes))
    # one of each conjugate pair (LAPACK returns real eigenvalues with Im exactly 0)
    key = jnp.where(jnp.imag(lam) >= 0, jnp.real(lam), -jnp.inf)
    lam = lam[jnp.argsort(-key)[:count]]
    sys0 = jax.lax.stop_gradient(system)
    s = jax.vmap(lambda s: _newton(sys0, s, newton_steps))(lam)
    s = jnp.where(jnp.imag(s) < 0, jnp.conj(s), s)
    # a Newton run that wandered far from its eigenvalue is not trusted: NaN for that root
    # (the implicit step runs at a safe point for those, so no NaN reaches a gradient)
    far = ~(jnp.abs(s - lam) <= 0.05 * (1.0 + jnp.abs(lam)))
    s = jax.lax.stop_gradient(jnp.where(far, lam, s))

    def implicit(s0):
        f, df = jax.jvp(sys0.characteristic_function, (s0,), (jnp.ones_like(s0),))
        df = jnp.where(jnp.abs(df) > 0, df, 1.0)
        return s0 - system.characteristic_function(s0) / df + f / df

    return jnp.where(far, jnp.nan + 0j, jax.vmap(implicit)(s)), lam


def delay_rightmost_root(system: LinearDelaySystem, *, nodes: int = 32, count: int = 4,
                         newton_steps: int = 8):
    """The rightmost characteristic root s [1/s] (complex, Im s >= 0) of a
    `LinearDelaySystem`: Re s < 0 iff the loop is stable, -Re s is its decay rate [1/s],
    Im s the angular frequency [rad/s] of the slowest mode.

    The ``count`` rightmost eigenvalues of a Chebyshev collocation of the generator on
    ``nodes`` + 1 nodes (spectral accuracy; see the module docstring) are polished by
    ``newton_steps`` Newton steps on det Delta(s); the rightmost polished root is returned.
    A Newton run that leaves its eigenvalue (by more than 5 % of 1 + |s|) is not trusted:
    the result is NaN if no run is trusted or an untrusted eigenvalue lies right of the
    answer (raise ``nodes``). Differentiable (implicit function theorem), vmappable,
    jit-able.
    """
    require_x64("numerics.delay_rightmost_root")
    if not isinstance(system, LinearDelaySystem):
        raise TypeError(f"delay_rightmost_root: system must be a LinearDelaySystem, got "
                        f"{type(system).__name__}")
    for name, v, lo in (("nodes", nodes, 4), ("count", count, 1), ("newton_steps",
                                                                    newton_steps, 0)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"delay_rightmost_root: {name} must be an integer >= {lo}, got "
                             f"{v!r}")
    size = system.size * (int(nodes) + 1)
    if size > MAX_COLLOCATION_SIZE:
        raise ValueError(f"delay_rightmost_root: nodes = {nodes} needs a {size} x {size} "
                         f"collocation eigenproblem (n (nodes + 1), n = {system.size}), over "
                         f"the budget {MAX_COLLOCATION_SIZE} (32 nodes resolve the rightmost "
                         "roots to ~1e-12 for the documented systems)")
    r, lam = _roots(system, int(nodes), int(count), int(newton_steps))
    bad = jnp.isnan(jnp.real(r))
    re = jnp.where(bad, -jnp.inf, jnp.real(r))
    i = jnp.argmax(re)
    # never a wrong root marked valid: NaN if no Newton run was trusted, or if an untrusted
    # eigenvalue lies right of the answer (it may be the true rightmost, poorly resolved)
    unsure = jnp.all(bad) | jnp.any(bad & (jnp.real(lam) > re[i]))
    return jnp.where(unsure, jnp.nan + 0j, r[i])


class DelayStabilityChart(eqx.Module):
    """`delay_stability_chart`'s result: the rightmost root over a 2-parameter grid.

    ``p1`` (n1,), ``p2`` (n2,): the grid axes (the model's design units);
    ``real_part``, ``imag_part`` (n1, n2): Re and Im of the rightmost root [1/s];
    ``stable``: Re < 0; ``decay_rate``: -Re [1/s].
    """

    p1: Array
    p2: Array
    real_part: Array
    imag_part: Array

    @property
    def stable(self):
        """(n1, n2) bool: every root in Re s < 0 (NaN where the root is unresolved: False)."""
        return self.real_part < 0

    @property
    def decay_rate(self):
        """(n1, n2) [1/s]: -Re of the rightmost root (negative where unstable)."""
        return -self.real_part


@lru_cache(maxsize=16)
def _chart_point(nodes: int, count: int):
    def point(p, model):
        s = delay_rightmost_root(model.system(p), nodes=nodes, count=count)
        return jnp.stack([jnp.real(s), jnp.imag(s)])

    return point


@eqx.filter_jit
def _chart_jit(point, grid, model, chunk):
    return sweep(point, grid, model, chunk=chunk)


def delay_stability_chart(model: AbstractDelayModel, p1, p2, *, nodes: int = 32,
                          count: int = 4, chunk: int | None = None,
                          progress: Any = False) -> DelayStabilityChart:
    """Rightmost root [1/s] of ``model.system((a, b))`` for every a in ``p1``, b in ``p2``
    (the model's design units, e.g. gain [N/m] x delay [s]): `jaxshape.numerics.sweep`
    (vmap, ``chunk`` points at a time). ``progress``: False/None, True (a tqdm bar) or
    ``progress(done, total, message)``; with progress and no ``chunk``, ten chunks.
    Raises ValueError for empty or non-1-D grids, a ``chunk`` that is not an integer >= 1,
    bad ``nodes`` / ``count``, and (through `LinearDelaySystem`) grid points whose system
    has a non-finite entry or a delay <= 0.
    """
    require_x64("numerics.delay_stability_chart")
    check_progress(progress, "delay_stability_chart")
    p1 = jnp.asarray(p1, dtype=float)
    p2 = jnp.asarray(p2, dtype=float)
    if p1.ndim != 1 or p2.ndim != 1 or p1.size < 1 or p2.size < 1:
        raise ValueError(f"delay_stability_chart: p1 and p2 must be non-empty 1-D arrays, got "
                         f"shapes {p1.shape}, {p2.shape}")
    if chunk is not None and (isinstance(chunk, bool) or not isinstance(chunk, (int, np.integer))
                              or chunk < 1):
        raise ValueError(f"delay_stability_chart: chunk = {chunk!r}: must be None or an "
                         "integer >= 1")
    for name, v, lo in (("nodes", nodes, 4), ("count", count, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"delay_stability_chart: {name} must be an integer >= {lo}, "
                             f"got {v!r}")
    grid = jnp.stack(jnp.meshgrid(p1, p2, indexing="ij"), axis=-1).reshape(-1, 2)
    _system_of(model, grid[0], "delay_stability_chart")      # clear errors up front
    total = grid.shape[0]
    with Progress(progress, total=total, desc="delay_stability_chart") as bar:
        if bar.active and chunk is None:
            chunk = max(1, -(-total // 10))
        point = _chart_point(int(nodes), int(count))
        if bar.active:  # eager chunks: one compiled chunk function, progress after each
            out = sweep(point, grid, model, chunk=chunk,
                        progress=lambda done, _total, _m: bar.update(done - bar.done))
        else:
            out = _chart_jit(point, grid, model, chunk)
    out = jnp.asarray(out).reshape(p1.size, p2.size, 2)
    return DelayStabilityChart(p1=p1, p2=p2, real_part=out[..., 0], imag_part=out[..., 1])


def maximize_decay_rate(model: AbstractDelayModel, p0, lower, upper, *, nodes: int = 32,
                        count: int = 4, steps: int = 300, learning_rate: float = 0.05,
                        optimizer: optax.GradientTransformation | None = None,
                        progress: Any = False) -> OptimizeResult:
    """The design ``p`` in the box [lower, upper] (model units, e.g. (gain, delay)) that
    maximises the decay rate -Re s_max(p) [1/s] of ``model.system(p)``, from ``p0``.

    `jaxshape.numerics.optimize` (optax Adam, its step decaying exponentially from
    ``learning_rate`` to 1 % of it over ``steps``, unless ``optimizer`` is given; box
    projection; best iterate kept) on Re of `delay_rightmost_root`, implicit gradient. The returned `OptimizeResult` has
    ``params`` (the best p) and ``value`` = Re s_max there (the decay rate is -value).
    The rightmost real part is not smooth where two root pairs tie (often the optimum), so
    start from the best point of a `delay_stability_chart`. ``progress``: False/None,
    True (a tqdm bar) or ``progress(done, total, message)``.
    Raises ValueError for ``steps`` < 1, a ``learning_rate`` that is not finite and > 0,
    non-finite or crossed bounds, and a ``p0`` outside the box.
    """
    require_x64("numerics.maximize_decay_rate")
    check_progress(progress, "maximize_decay_rate")
    if isinstance(steps, bool) or not isinstance(steps, (int, np.integer)) or steps < 1:
        raise ValueError(f"maximize_decay_rate: steps = {steps!r}: must be an integer >= 1")
    if optimizer is None:
        lr = concrete_values(learning_rate)
        if lr is None or not (np.ndim(lr) == 0 and np.isfinite(lr) and lr > 0):
            raise ValueError(f"maximize_decay_rate: learning_rate = {learning_rate!r}: must "
                             "be a finite number > 0")
    elif not isinstance(optimizer, optax.GradientTransformation):
        raise TypeError(f"maximize_decay_rate: optimizer must be an "
                        f"optax.GradientTransformation or None, got {type(optimizer).__name__}")
    p0 = jnp.asarray(p0, dtype=float)
    lo = jnp.broadcast_to(jnp.asarray(lower, dtype=float), p0.shape)
    hi = jnp.broadcast_to(jnp.asarray(upper, dtype=float), p0.shape)
    c = [concrete_values(v) for v in (p0, lo, hi)]
    if all(v is not None for v in c) and (
            not all(np.all(np.isfinite(v)) for v in c) or np.any(c[1] > c[2])):
        raise ValueError(f"maximize_decay_rate: p0, lower, upper must be finite with "
                         f"lower <= upper, got {c[0].tolist()}, {c[1].tolist()}, "
                         f"{c[2].tolist()}")
    if all(v is not None for v in c) and np.any((c[0] < c[1]) | (c[0] > c[2])):
        raise ValueError(f"maximize_decay_rate: p0 = {c[0].tolist()} is outside the box "
                         f"[lower, upper] = [{c[1].tolist()}, {c[2].tolist()}]")
    _system_of(model, p0, "maximize_decay_rate")

    def objective(p, model):
        return jnp.real(delay_rightmost_root(model.system(p), nodes=nodes, count=count))

    # the step decays to 1 % of learning_rate: Adam settles on the kink of the optimum
    schedule = optax.exponential_decay(learning_rate, steps, 0.01)
    opt = optax.adam(schedule) if optimizer is None else optimizer
    with Progress(progress, total=steps, desc="maximize_decay_rate") as bar:
        cb = (lambda k, v: bar.update(1, value=f"{v:.6g}")) if bar.active else None
        return optimize(objective, p0, model, optimizer=opt, max_steps=steps,
                        projection=box_projection(lo, hi), loop="python" if bar.active
                        else "scan", callback=cb)

