"""Exact double-step switching times for the linear variable-length pendulum (issue 20).

The dissertation's DS design ((3.24)-(3.47)) replaces the response of the linear model
(3.21)-(3.22) by a phase-plane picture: amplitude factors exp(-int mu dt), phase angles
int omega_o dt, and an equilibrium B that is "assumed to be stationary". Here the switching
times are instead those that zero the state of the linear model ITSELF at the end of each
stage:

    phi'' + 2 mu(t) phi' + omega_o^2(t) phi + beta(t) f''(t) = 0,
    beta = (l - alpha R) / [l^2 - 2 alpha R l + alpha^2 (kbar^2 + R^2)]

(3.21) with the seed's corrected forcing term, l = k_3(L(t)) as in the rest of `shapers`.
The model is linear, so the state over each piece of the stage [s, s + t_a1] (f'' = a),
[t_a1, t_o], [t_o, t_c1] (f'' = 0), [t_c1, t_a2] (f'' = a) is an affine map
y(t_b) = Phi(t_b, t_a) y(t_a) + p(t_b, t_a) (fundamental matrix and particular response).
All pieces of both stages are integrated at once (one vmapped `diffrax.diffeqsolve` of the
6-state system (Phi, p)), each piece also split at the hoist plan's switching times (where
L'' and hence omega_o jump) and integrated in the normalised time sigma in [0, 1] with a
fixed high-order step (Dopri8, 16 steps per sub-piece): the integrand is then analytic on
every sub-piece, the error ~1e-13 of the state for the transfers of Section 3.3, and the
map is a smooth function of every switching time and parameter (no adaptive step
pattern), so Newton and the implicit function theorem see its exact derivatives.

Equations per stage starting at rest at s (the deceleration stage at T, f'' = -a):

    phi'(s + t_o) = 0                 (t_o: the zero-velocity crossing of Fig. 3.11)
    phi(s + t_a2) = 0, phi'(s + t_a2) = 0    (zero residual at the end of the stage)
    a (t_a1 + t_a2 - t_c1) = v        (3.36)

plus the distance S, nine equations in (t_a1, t_o, t_c1, t_a2 | T | ...), one optimistix
Newton solve (implicit gradients). t_o may fall after t_c1 with strong hoisting (the free
response from A, continued, crosses phi' = 0 after the second step has started); the piece
[t_o, t_c1] is then integrated backwards, which the normalised time handles.
"""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp

from ._ds_solve import _alpha, _denominator, _hanging

_N_STEPS = 16  # fixed Dopri8 steps per sub-piece


def linear_coefficients(params, hoist, t, ref=None):
    """(omega_o^2 [1/s^2], mu [1/s], beta [1/m]) of the linear model at time t (scalar), with
    ``ref`` selecting the piece of the hoist plan (see `PiecewiseConstantAcceleration`)."""
    L, Ld, Ldd = hoist.kinematics(t, ref)
    l, ld, ldd = _hanging(params, L, Ld, Ldd)
    den = _denominator(params, l)
    a, R = _alpha(params), params.cg_offset
    w2 = (params.gravity * (l + a**2 * R)
          - a * params.trolley_spacing * R * ldd / params.spreader_spacing) / den
    return w2, ld * (l - a * R) / den, (l - a * R) / den


def _field(sigma, y, args):
    params, hoist, c, e, ref, u, k2 = args
    h = e - c
    w2, mu, beta = linear_coefficients(params, hoist, c + sigma * h, ref)
    w2 = k2 * w2
    Y = y.reshape(3, 2)  # rows: Phi e_1, Phi e_2, p  (each a state (phi, phidot))

    def f(x, forcing):
        return jnp.stack([x[1], -2 * mu * x[1] - w2 * x[0] - forcing])

    out = jnp.stack([f(Y[0], 0.0), f(Y[1], 0.0), f(Y[2], beta * u)])
    return h * out.reshape(-1)


def _piece(params, hoist, c, e, u, k2):
    """(Phi (2, 2), p (2,)) of one smooth sub-piece [c, e] (c > e allowed) at forcing u:
    diffrax's Dopri8 step, `_N_STEPS` fixed steps in sigma by `lax.scan` (a scan rather
    than `diffeqsolve`'s loop: forward- and reverse-mode differentiable, so the implicit
    gradients of the root solve transpose, and it compiles in a fraction of the time of
    `DirectAdjoint`)."""
    term = diffrax.ODETerm(_field)
    solver = diffrax.Dopri8(scan_kind="bounded")
    args = (params, hoist, c, e, 0.5 * (c + e), u, k2)
    y0 = jnp.array([1.0, 0.0, 0.0, 1.0, 0.0, 0.0]) + 0.0 * (c + e + u)
    dt = 1.0 / _N_STEPS
    state = solver.init(term, 0.0, dt, y0, args)

    def step(carry, k):
        y, st = carry
        s0 = k * dt
        y, _, _, st, _ = solver.step(term, s0, s0 + dt, y, args, st, made_jump=False)
        return (y, st), None

    (y, _), _ = jax.lax.scan(step, (y0, state), jnp.arange(_N_STEPS, dtype=float))
    Y = y.reshape(3, 2)
    return Y[:2].T, Y[2]


def transition(params, hoist, t_a, t_b, u, k2):
    """The affine state maps y(t_b) = Phi y(t_a) + p of the linear model for arrays of
    pieces (t_a, t_b, u) (shape (n,), t_b < t_a allowed), omega_o^2 scaled by k2 (n,):
    (Phi (n, 2, 2), p (n, 2))."""
    bp = jnp.sort(hoist.breakpoints)
    lo, hi = jnp.minimum(t_a, t_b), jnp.maximum(t_a, t_b)
    inner = jnp.clip(bp[None, :], lo[:, None], hi[:, None])  # sorted ascending
    fwd = (t_b >= t_a)[:, None]
    inner = jnp.where(fwd, inner, inner[:, ::-1])
    edges = jnp.concatenate([t_a[:, None], inner, t_b[:, None]], axis=1)
    c, e = edges[:, :-1], edges[:, 1:]
    uu = jnp.broadcast_to(u[:, None], c.shape)
    kk = jnp.broadcast_to(k2[:, None], c.shape)
    Phi_k, p_k = jax.vmap(lambda c_, e_, u_, k_: _piece(params, hoist, c_, e_, u_, k_))(
        c.ravel(), e.ravel(), uu.ravel(), kk.ravel())
    Phi_k = Phi_k.reshape(c.shape + (2, 2))
    p_k = p_k.reshape(c.shape + (2,))
    Phi, p = Phi_k[:, 0], p_k[:, 0]
    for k in range(1, c.shape[1]):  # compose the sub-pieces in time order
        Phi = jnp.einsum("nij,njk->nik", Phi_k[:, k], Phi)
        p = jnp.einsum("nij,nj->ni", Phi_k[:, k], p) + p_k[:, k]
    return Phi, p


def stage_states(params, hoists, starts, zs, accs, k2):
    """States of the linear model along DS stages that start at rest: for each stage m
    (hoist plan hoists[m] (a stacked `HoistPlan`), start s, times z = (t_a1, t_o, t_c1,
    t_a2), step level a, omega_o^2 factor k2) the states at s + t_o and at s + t_a2.
    Shapes: starts (m,), zs (m, 4), accs (m,), k2 (m,) -> (y_o (m, 2), y_end (m, 2))."""
    ta1, to, tc1, ta2 = zs[:, 0], zs[:, 1], zs[:, 2], zs[:, 3]
    s = starts
    t_a = jnp.stack([s, s + ta1, s + to, s + tc1], axis=1)
    t_b = jnp.stack([s + ta1, s + to, s + tc1, s + ta2], axis=1)
    u = jnp.stack([accs, 0 * accs, 0 * accs, accs], axis=1)
    kk = jnp.broadcast_to(k2[:, None], u.shape)
    Phi, p = jax.vmap(transition, in_axes=(None, 0, 0, 0, 0, 0))(params, hoists, t_a, t_b,
                                                                   u, kk)
    y1 = p[:, 0]
    y_o = jnp.einsum("mij,mj->mi", Phi[:, 1], y1)
    y3 = jnp.einsum("mij,mj->mi", Phi[:, 2], y_o)
    y_end = jnp.einsum("mij,mj->mi", Phi[:, 3], y3) + p[:, 3]
    return y_o, y_end


def exact_residual(z, params, S, h1, h2, t0, a, v, k2):
    """The nine equations of the exact DS (module docstring), stage 1 under hoist plan h1
    and stage 2 under h2 (the same plan but for the continuation of `_homotopy_solve`),
    scaled to O(1): states by the step's static deflection beta a / omega_o^2 (and omega_o
    for rates) at the stage start, velocity and distance relatively."""
    from ._ds_solve import _stage_distance

    z1, T, z2 = z[:4], z[4], z[5:]
    starts = jnp.stack([t0, T])
    hs = jax.tree_util.tree_map(lambda x, y: jnp.stack([x, y]), h1, h2)
    y_o, y_end = stage_states(params, hs, starts, jnp.stack([z1, z2]), jnp.stack([a, -a]),
                              k2)
    rows = []
    for k, (s, zk, h) in enumerate(((t0, z1, h1), (T, z2, h2))):
        w2, _, beta = linear_coefficients(params, h, s)
        sx, sv = beta * a / w2, beta * a / jnp.sqrt(w2)
        rows.append(jnp.stack([y_o[k, 1] / sv, y_end[k, 0] / sx, y_end[k, 1] / sv,
                               (a * (zk[0] + zk[3] - zk[2]) - v) / v]))
    dist = (_stage_distance(z1, a, 0.0, 1.0) + v * (T - t0 - z1[3])
            + _stage_distance(z2, a, v, -1.0))
    return jnp.concatenate([rows[0], ((dist - S) / S)[None], rows[1]])


@eqx.filter_jit
def exact_ds_core(params, S, hoist, t0, a, v, fourbar):
    """The nine exact-DS equations solved by `shapers._homotopy_solve` (continuation in
    the hoist amplitude from the fixed-length closed form, else the global search of
    `_ds_search`; Newton, implicit gradients):
    (z, result). ``fourbar`` (static): scale omega_o^2 of each stage by
    (omega_o(2.15) / omega_o(3.22))^2 at the stage's initial cable length (see
    `frequency_ratio`)."""
    from ._ds_solve import _ds_guess, _homotopy_solve

    guess = _ds_guess(params, S, hoist, t0, a, v)
    if fourbar:
        k2 = jnp.stack([frequency_ratio(params, hoist.kinematics(t)[0]) ** 2
                        for t in (t0, guess(jnp.zeros(2))[4])])
    else:
        k2 = jnp.ones((2,))

    def residual(z, args):
        return exact_residual(z, *args, k2)

    from ._ds_search import search_guess

    # when the continuation misses a realisable root: the approximate design's global
    # search (its roots are within ~0.05 s of the exact ones), then this Newton
    return _homotopy_solve(residual, params, S, hoist, t0, a, v, guess, max_steps=32,
                           fallback=search_guess)


def frequency_ratio(params, L):
    """omega_o of (2.15) (the four-bar's exact small-amplitude frequency at fixed cable
    length L, by the shapers' Chebyshev/autodiff coefficients) over omega_o of (3.22) at the
    same L: 1.0014 at L = 17.5 m (full scale). (3.22) assumes l ~ L and drops the 2 k_4 =
    d w / 4 term of (2.15)'s numerator; over a 6 s DS stage that 0.14 % frequency error
    alone leaves ~5 mm of the four-bar's 12 mm fixed-length residual."""
    from ._ds_solve import _coefficients, linear_frequency

    return _coefficients(params, L)[0] / linear_frequency(params, L)
