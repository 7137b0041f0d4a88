"""Global search for double-step switching times (issue 17): the fallback of the DS solve
when the hoist-amplitude continuation of `_ds_solve._homotopy_solve` does not reach a
realisable root.

Why a search: with strong hoisting or lowering during a stage the realisable root moves far
from the fixed-length closed form (the first step then takes almost all of v/a, e.g.
t_a1 = 5.7 s of 6 s when the cable is lowered 15 -> 38 m during the acceleration stage), and
Newton from the continuation either diverges or lands on a root with t_a1 < 0 (22 of 200
random plans of tests/test_crane_shapers.py). Those roots exist; they are found here.

Reduction. A stage (start s, step level a, top speed v, D = v / a) is two acceleration steps
of d_1 = t_a1 and d_2 = D - d_1 (that is (3.36)) separated by a coast c = t_c1 - t_a1 >= 0.
In the phase plane of `double_step_residual` (b = 1) the first step ends at
A = 1 - e_1 e^{-i a_1}, the coast turns it by its phase theta_c = b_1 + b_2 and damps it by
e^{-M_c}, and the second step must start at C = 1 - e_2 e^{i a_2} to end at the origin:

    F(d_1, c) = A e^{-M_c} e^{-i theta_c} - C = 0,

two real equations in (d_1, c) on the box 0 < d_1 < D, c >= 0 (the (3.45)-(3.47) system
with t_o eliminated: r_1 = r_2 = r_3 = 0 iff F = 0 and A e^{-i b_1} is real, which fixes
t_o by b_1 = arg A mod pi). The search:

1. tabulates the phase int omega_o dt and the damping ln D(l) / 2 of (3.22) on a fine time
   grid over the stage and up to two of the slowest periods of coast, and evaluates |F| on
   a `_N_D1` x `_N_C` grid of (d_1, c) by interpolation (cheap: no quadrature per point);
2. refines the `_N_CAND` smallest local minima of |F| by Newton on the tabulated F (its
   roots are within ~1e-4 rad of phase of the exact ones);
3. takes, of the refined roots inside the box, the one whose stage covers the shortest
   distance (so that the transfer fits whenever some root pair does), and recovers t_o
   from b_1.

Stage 2 starts at T, which depends on its own distance: it is searched at the T that the
stage-1 root and a symmetric stage 2 give, then refined twice with T updated from the
distance equation. The nine-equation Newton of the caller finishes the solve (implicit
gradients there; everything here is under `stop_gradient`).
"""

import jax
import jax.numpy as jnp

from ._ds_linear import _denominator, _hanging, _stage_distance, linear_frequency

_N_TABLE = 2048  # time-grid points of the phase / damping tables
_N_D1 = 40  # grid of the first step's length d_1 in (0, D)
_N_C = 96  # grid of the coast c in [0, c_max]
_N_CAND = 6  # local minima refined by Newton
_N_NEWTON = 30  # Newton iterations on the reduced F
_COAST_PERIODS = 2.0  # c_max in periods of the slowest pendulum of the plan


def _kin(hoist, t):
    return jax.vmap(lambda x: hoist.kinematics(x))(t)


def _tables(params, hoist, s, span, sg, kw):
    """(t, Phi, M) on [s, s + span]: Phi = int omega_o (trapezoid), M the amplitude exponent
    sg ln D(l) / 2 (+ kw ln omega_o / 2, the WKB factor)."""
    t = s + span * jnp.linspace(0.0, 1.0, _N_TABLE)
    L, Ld, Ldd = _kin(hoist, t)
    w = linear_frequency(params, L, Ld, Ldd)
    Phi = jnp.concatenate([jnp.zeros(1), jnp.cumsum(0.5 * (w[1:] + w[:-1]) * jnp.diff(t))])
    l = _hanging(params, L, 0.0 * L, 0.0 * L)[0]
    M = sg * 0.5 * jnp.log(_denominator(params, l)) + kw * 0.5 * jnp.log(w)
    return t, Phi, M


def _F_from_parts(a1, th, a2, M1, Mc, M2):
    A = 1 - jnp.exp(-M1) * jnp.exp(-1j * a1)
    C = 1 - jnp.exp(M2) * jnp.exp(1j * a2)
    return A * jnp.exp(-Mc) * jnp.exp(-1j * th) - C, A


def _F_table(y, tab, s, D):
    """F(d_1, c) as (2,) from the tables (piecewise-linear interpolation), and A."""
    t, Phi, M = tab
    d1, c = y[0], y[1]
    x = s + jnp.stack([0.0 * d1, d1, d1 + c, c + D])
    P, Mx = jnp.interp(x, t, Phi), jnp.interp(x, t, M)
    F, A = _F_from_parts(P[1] - P[0], P[2] - P[1], P[3] - P[2], Mx[1] - Mx[0],
                         Mx[2] - Mx[1], Mx[3] - Mx[2])
    return jnp.stack([F.real, F.imag]), A


def _slowest_period(params, hoist, s):
    bp = hoist.breakpoints
    ts = jnp.concatenate([jnp.reshape(s, (1,)), bp])
    L = _kin(hoist, ts)[0]
    return 2 * jnp.pi / linear_frequency(params, jnp.max(L))


def _refine(y, fn):
    """Damped Newton on the tabulated F = fn(y) (steps clipped to 0.5 s per coordinate):
    its root is within the tables' error (~1e-4 rad of phase) of the true one, which the
    caller's Newton on the exact equations removes."""
    def body(_, y):
        F = fn(y)
        J = jax.jacfwd(fn)(y)
        dy = jnp.linalg.solve(J, F)
        dy = jnp.where(jnp.all(jnp.isfinite(dy)), jnp.clip(dy, -0.5, 0.5), 0.0)
        return y - dy

    y = jax.lax.fori_loop(0, _N_NEWTON, body, y)
    return y, jnp.max(jnp.abs(fn(y)))


def _best(ys, res, D, dist):
    """The realisable converged candidate of shortest stage distance ``dist(y)`` (so that
    the transfer fits whenever some root pair does), else the smallest residual."""
    ok = (res < 1e-8) & (ys[:, 0] > 0) & (ys[:, 0] < D) & (ys[:, 1] >= 0)
    score = jnp.where(ok, jax.vmap(dist)(ys), jnp.inf)
    k = jnp.where(jnp.any(ok), jnp.argmin(score), jnp.argmin(jnp.where(jnp.isfinite(res),
                                                                         res, jnp.inf)))
    return ys[k], jnp.any(ok)


def _stage_search(fn, D, cmax):
    """Candidate roots y = (d_1, c) of one stage's F = fn(y): grid scan of |F|, then Newton
    on the `_N_CAND` best local minima. Returns (candidates (K, 2), residuals (K,))."""
    d1 = D * (jnp.arange(_N_D1) + 0.5) / _N_D1
    c = cmax * jnp.arange(_N_C) / (_N_C - 1)
    grid = jnp.stack(jnp.meshgrid(d1, c, indexing="ij"), axis=-1).reshape(-1, 2)
    m = jnp.linalg.norm(jax.vmap(fn)(grid), axis=-1)
    m = jnp.where(jnp.isfinite(m), m, jnp.inf).reshape(_N_D1, _N_C)
    pad = jnp.pad(m, 1, constant_values=jnp.inf)
    nb = jnp.stack([pad[1 + i:1 + i + _N_D1, 1 + j:1 + j + _N_C]
                    for i in (-1, 0, 1) for j in (-1, 0, 1) if (i, j) != (0, 0)])
    local = jnp.where(jnp.all(m <= nb, axis=0), m, jnp.inf).ravel()
    _, idx = jax.lax.top_k(-local, _N_CAND)
    return jax.vmap(lambda y: _refine(y, fn))(grid[idx])


def _stage_times(y, tab, s, D):
    """(t_a1, t_o, t_c1, t_a2) of the reduced root y = (d_1, c): t_o from b_1 = arg A mod pi
    (A e^{-i b_1} real), by inverting the tabulated (increasing) phase."""
    t, Phi, _ = tab
    _, A = _F_table(y, tab, s, D)
    b1 = jnp.mod(jnp.angle(A), jnp.pi)
    to = jnp.interp(jnp.interp(s + y[0], t, Phi) + b1, Phi, t) - s
    return jnp.stack([y[0], to, y[0] + y[1], y[1] + D])


def search_guess(params, S, hoist, t0, a, v, printed_signs=0.0, wkb=None):
    """A start (9,) for the nine DS equations from the global search (see the module
    docstring). ``printed_signs``: the sign flag of `double_step_residual`; ``wkb``: None or
    the WKB flag. The search uses the linear omega_o of (3.22) for every variant (the
    nonlinear and four-bar factors are O(1e-3) on omega: the caller's Newton absorbs them).

    One table covers both stages; stage 2's start T is eliminated by the distance equation
    (T = T(y_1, y_2), so its F is a function of its own (d_1, c) only); the two stage
    searches are two passes of ONE `lax.scan` body (compiled once)."""
    sp = jax.lax.stop_gradient
    params, S, hoist, t0, a, v = sp((params, S, hoist, t0, a, v))
    sg = 1.0 - 2.0 * jnp.asarray(printed_signs, dtype=float)
    D = v / a
    cmax = _COAST_PERIODS * _slowest_period(params, hoist, t0)

    def reduced_z(y):
        return jnp.stack([y[0], y[0], y[0] + y[1], y[1] + D])

    def T_of(y1, y2):
        z1, z2 = reduced_z(y1), reduced_z(y2)
        return t0 + z1[3] + (S - _stage_distance(z1, a, 0.0, 1.0)
                             - _stage_distance(z2, a, v, -1.0)) / v

    # latest stage-2 start: stage 1 at its longest (c = cmax), stage 2 at its shortest
    # distance v^2 / (2 a) (c = 0)
    T_hi = t0 + D + cmax + jnp.maximum(S - 0.5 * v * D, 0.0) / v
    tab = _tables(params, hoist, t0, T_hi + D + cmax - t0, sg, 0.0 if wkb is None else wkb)

    def body(y1, k):
        def fn(y):
            return _F_table(y, tab, jnp.where(k == 0, t0, T_of(y1, y)), D)[0]
        def dist(y):
            return jnp.where(k == 0, _stage_distance(reduced_z(y), a, 0.0, 1.0),
                             _stage_distance(reduced_z(y), a, v, -1.0))

        ys, res = _stage_search(fn, D, cmax)
        y, _ = _best(ys, res, D, dist)
        return jnp.where(k == 0, y, y1), y

    _, ys = jax.lax.scan(body, jnp.stack([0.5 * D, 0.0 * D]), jnp.arange(2))
    T = T_of(ys[0], ys[1])
    zs = jax.vmap(lambda y, s: _stage_times(y, tab, s, D))(ys, jnp.stack([t0, T]))
    return jnp.concatenate([zs[0], T[None], zs[1]])
