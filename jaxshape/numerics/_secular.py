"""Eigenvalues of a diagonal matrix minus a symmetric rank-two update,

    A = diag(d) - c S c^T,      d (N,) ascending,  c (N, 2),  S symmetric 2x2 (a batch),

by spectrum slicing and Laguerre's iteration on the characteristic polynomial.

Why this is hand-written. The linearised Galerkin mirror in whitened modal coordinates is
exactly of this form: the electrostatic stiffness enters only through the two mirror
coordinates (theta_m, u_m), so across a voltage sweep d and c are fixed and only the 2x2
S = gamma_6 Hess c(theta_m, u_m) changes (`jaxshape/mirror/_rom.py`). LAPACK's
secular-equation solver (dlaed4, divide and conquer) is for rank-one updates and is not
exposed by JAX, and `jnp.linalg.eigh` on a batch of small dense matrices runs one LAPACK
call per matrix on the CPU (~10 us each for N = 12, and more inside a larger jit) — the
whole cost of a frequency sweep. Here every eigenvalue of every matrix is one lane of a
single vectorised loop.

Slicing (Sylvester's law of inertia). For sigma not in d, with P = diag(d) - sigma I,
G(sigma) = c^T P^-1 c (2x2) and S positive semidefinite, S = R R^T, the block matrix
[[P, c R], [R^T c^T, I]] has the Schur complements A - sigma I and I - R^T G R, so

    #{lambda_j(A) < sigma} = #{d_i < sigma} + #{negative eigenvalues of I - G S}

(I - G S is similar to the symmetric I - R^T G R: its 2x2 determinant and trace give the
count). For an indefinite or negative definite S the same argument with S^-1 gives
#{d_i < sigma} + neg(S^-1 - G) - neg(S).

Laguerre. The characteristic polynomial p(sigma) = det(A - sigma I) has only real roots;
log|p| = sum_i log|d_i - sigma| + log|tau|, tau = det(I - G S) = 1 - tr(G S) + det G det S,
so F = (log|p|)' and F'' need only the sums G, G', G'' (3 x 3 weighted sums over the N
modes). From sigma in (lambda_k, lambda_{k+1}) the left Laguerre step
sigma - N / (F' + sqrt((N-1)(N H - F'^2))), H = -F'', lands in [lambda_k, sigma) and
converges to lambda_k monotonically and cubically; from (lambda_{k-1}, lambda_k) the right
step converges from below. The count at the current point decides which step is safe;
when it is neither (the bracket holds several eigenvalues) a bisection step is taken, so
the iteration is globally convergent. Weyl's inequalities bracket every eigenvalue:
lambda_k in [d_k - e_max, d_k - e_min] (e the nonzero eigenvalues of c S c^T), and
lambda_k >= d_{k-2} for positive semidefinite S.

Stopping. A lane stops when a Laguerre step is below 32 eps (relative), when its bracket
is that narrow, or by a certificate after a one-sided step: a left step from
(lambda_k, lambda_{k+1}) lands in [lambda_k, sigma) (the iteration never crosses the root
it converges to), so one inertia count at sigma - tol showing at most k eigenvalues below
proves lambda_k in [sigma - tol, sigma] (right steps symmetrically). The count needs only
the first-order sums, about a third of a step, and replaces the second step that would
only confirm what the first reached: from the starting point the ROM's eigenvalues are all
within 6e-7, and one step brings them to rounding.

Check. The returned eigenvalues are tested against two invariants computed without
them: sum lambda = tr A and sum lambda^2 = ||A||_F^2 (closed forms in d, c, S). A lane that
did not converge, or fails the check, is reported in ``converged``; callers fall back to a
dense solver for the batch (`jaxshape/mirror/_rom.py` does).
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Bool, Float

from ._x64 import concrete_values

_MAX_STEPS = 48


def _sums(sigma, d, w, derivatives: bool = True):
    """sum_i of 1/(d_i - sigma)^p and of w_ab,i/(d_i - sigma)^p, p = 1, 2, 3, and the
    count #{d_i < sigma}, for lanes sigma (B, K). ``w[ab][i] is None`` marks a weight
    that is zero by structure (skipped). ``derivatives=False``: only the p = 1 weighted
    sums and the count (what the inertia count needs; sr, sr2 and p = 2, 3 are None).
    Unrolled over the modes: fused elementwise loops over the lanes (XLA's CPU
    reductions over a short minor axis cost several times more; taking several
    reciprocals from one division fused worse and ran slower).
    """
    z = jnp.zeros_like(sigma)
    sr = sr2 = z
    g = [[z, z, z] for _ in range(3)]  # g[ab][p-1]
    neg = jnp.zeros(sigma.shape, jnp.int32)
    for i in range(d.shape[0]):
        # sigma exactly on a pole: evaluate just below it (consistent with the count,
        # which has d_i < sigma false); a deflated root d_i (zero weights) then converges
        delta = d[i] - sigma
        fi = jnp.finfo(sigma.dtype)
        r = 1.0 / jnp.where(delta == 0, fi.eps * jnp.abs(d[i]) + fi.tiny, delta)
        neg = neg + (d[i] < sigma).astype(jnp.int32)
        if not derivatives:
            for ab in range(3):
                if w[ab][i] is not None:
                    g[ab][0] = g[ab][0] + w[ab][i] * r
            continue
        r2 = r * r
        r3 = r2 * r
        sr = sr + r
        sr2 = sr2 + r2
        for ab in range(3):
            wi = w[ab][i]
            if wi is not None:
                g[ab] = [g[ab][0] + wi * r, g[ab][1] + wi * r2, g[ab][2] + wi * r3]
    if not derivatives:
        return None, None, [[gab[0], None, None] for gab in g], neg
    return sr, sr2, g, neg


def _add(*terms):
    """Sum of the terms that are not None (structurally zero terms are skipped, so that
    a block-diagonal update does no arithmetic on its zero cross terms)."""
    terms = [t for t in terms if t is not None]
    out = terms[0]
    for t in terms[1:]:
        out = out + t
    return out


def _mul(*factors):
    if any(f is None for f in factors):
        return None
    out = factors[0]
    for f in factors[1:]:
        out = out * f
    return out


def _count(sigma, d, w, s, psd):
    """#{eigenvalues < sigma} at every lane (the inertia count of `_slice` alone: p = 1
    sums only, about a third of the work of a Laguerre step)."""
    s11, s12, s22 = s
    _, _, g, neg_d = _sums(sigma, d, w, derivatives=False)
    g11, g22 = g[0][0], g[2][0]
    g12 = g[1][0] if any(wi is not None for wi in w[1]) else None
    det_s, tr_gs, tau = _schur(g11, g12, g22, s)
    return neg_d + _negative_count(tau, tr_gs, det_s, s11, s22, g11, g22, psd)


def _schur(g11, g12, g22, s):
    """(det S, tr(G S), tau = det(I - G S)) of the 2x2 Schur complement; ``g12`` None
    when the update is block-structured (G diagonal)."""
    s11, s12, s22 = s
    det_s = s11 * s22 - s12 * s12
    tr_gs = _add(g11 * s11, _mul(2.0, g12, s12), g22 * s22)
    det_g = _add(g11 * g22, _mul(-1.0, g12, g12))
    return det_s, tr_gs, 1.0 - tr_gs + det_g * det_s


def _negative_count(tau, tr_gs, det_s, s11, s22, g11, g22, psd):
    """Negative eigenvalues of the 2x2 Schur complement (module docstring)."""
    # PSD S: negative eigenvalues of I - G S (real, similar to a symmetric matrix)
    tr_t = 2.0 - tr_gs
    n_psd = jnp.where(tau < 0, 1, jnp.where(tr_t < 0, 2, 0))
    if psd is True:  # declared by the caller: no general-S branch
        return n_psd
    # otherwise: neg(S^-1 - G) - neg(S); det_x = tau / det S has the sign of tau det S
    det_x = tau * det_s
    tr_x = (s11 + s22) * (1.0 / jnp.where(det_s == 0, 1.0, det_s)) - (g11 + g22)
    neg_s = jnp.where(det_s < 0, 1, 2)
    n_gen = jnp.where(det_x < 0, 1, jnp.where(tr_x < 0, 2, 0)) - neg_s
    return jnp.where(psd, n_psd, n_gen)


def _slice(sigma, d, w, s, psd):
    """(count below sigma, F' = (log|p|)', H = -F'') at every lane."""
    s11, s12, s22 = s
    sr, sr2, g, neg_d = _sums(sigma, d, w)
    cross = any(wi is not None for wi in w[1])
    (g11, g11p, g11pp), (g12, g12p, g12pp), (g22, g22p, g22pp) = g
    if not cross:
        g12 = g12p = g12pp = None
    g11pp, g22pp = 2.0 * g11pp, 2.0 * g22pp
    g12pp = _mul(2.0, g12pp)
    det_s, tr_gs, tau = _schur(g11, g12, g22, s)
    tr_gps = _add(g11p * s11, _mul(2.0, g12p, s12), g22p * s22)
    tr_gpps = _add(g11pp * s11, _mul(2.0, g12pp, s12), g22pp * s22)
    det_gp = _add(g11p * g22, g11 * g22p, _mul(-2.0, g12, g12p))
    det_gpp = _add(g11pp * g22, 2.0 * g11p * g22p, g11 * g22pp,
                   _mul(-2.0, g12p, g12p), _mul(-2.0, g12, g12pp))
    tau1 = det_s * det_gp - tr_gps
    tau2 = det_s * det_gpp - tr_gpps
    inv_tau = 1.0 / tau
    q = tau1 * inv_tau
    f1 = q - sr
    h = sr2 + q * q - tau2 * inv_tau
    return neg_d + _negative_count(tau, tr_gs, det_s, s11, s22, g11, g22, psd), f1, h


def rank2_eigvalsh(
    d: Float[Array, " N"], c: Float[Array, "N 2"], S: Float[Array, "*batch 2 2"],
    *, blocks: int | None = None, psd: bool = False, max_steps: int = _MAX_STEPS,
) -> tuple[Float[Array, "*batch N"], Bool[Array, "*batch"]]:
    """Eigenvalues (ascending) of diag(d) - c S c^T for each symmetric 2x2 S of a batch.

    ``blocks=n`` declares a block-diagonal update: modes 0..n-1 couple to the first
    column of c only and the others to the second only (c's other entries are treated
    as zero; G(sigma) is then diagonal and each mode costs a third of the work).
    ``psd=True`` declares every S positive semidefinite (the slicing then skips the
    general-S branch; an S that is not is caught by the final check, ``converged``
    False).
    Returns ``(eigenvalues, converged)``: ``converged`` is False for a matrix whose
    iteration did not converge in ``max_steps`` or whose eigenvalues fail the trace /
    Frobenius-norm check (see module docstring); use a dense solver for those. Runs in
    the caller's dtype (float64 for the library).

    Raises ValueError for wrong shapes, an asymmetric (concrete) S, ``blocks`` not in
    (0, N) or ``max_steps`` not in [1, 10000]; TypeError for a non-bool ``psd``.
    Non-finite inputs give ``converged`` False (NaN eigenvalues).
    """
    d, c, S = jnp.asarray(d), jnp.asarray(c), jnp.asarray(S)
    if d.ndim != 1 or d.shape[0] < 1:
        raise ValueError(f"d: expected a 1-D array of N >= 1 diagonal entries, got shape "
                         f"{d.shape}")
    n = d.shape[0]
    if c.shape != (n, 2):
        raise ValueError(f"c: expected shape (N, 2) = ({n}, 2), got {c.shape}")
    if S.ndim < 2 or S.shape[-2:] != (2, 2):
        raise ValueError(f"S: expected shape (..., 2, 2), got {S.shape}")
    if blocks is not None and (isinstance(blocks, (bool, np.bool_))
                               or not isinstance(blocks, (int, np.integer))
                               or not 0 < blocks < n):
        raise ValueError(f"blocks = {blocks!r}: must be an int with 0 < blocks < N = {n}")
    if not isinstance(psd, (bool, np.bool_)):
        raise TypeError(f"psd = {psd!r}: must be True or False")
    if isinstance(max_steps, (bool, np.bool_)) or not isinstance(max_steps, (int, np.integer)) \
            or not 1 <= max_steps <= 10_000:
        raise ValueError(f"max_steps = {max_steps!r}: must be an integer in [1, 10000]")
    # Non-finite entries are not an error: such a matrix is reported as not converged
    # (callers with a batch beyond pull-in, say, rely on that and fall back).
    v = concrete_values(S)
    if v is not None and np.all(np.isfinite(v)):
        asym = np.abs(v[..., 0, 1] - v[..., 1, 0])
        if np.any(asym > 1e-10 * np.maximum(np.max(np.abs(v), axis=(-2, -1)), 1e-300)):
            raise ValueError("S: must be symmetric (S[..., 0, 1] == S[..., 1, 0] to 1e-10 "
                             f"relative), got {v.tolist() if v.size < 13 else 'a batch'}")
    return _rank2(d, c, S, blocks, psd, max_steps)


def _structured(c, blocks):
    """c with the structurally zero entries of ``blocks`` set to zero."""
    if blocks is None:
        return c
    first = jnp.arange(c.shape[0]) < blocks
    return jnp.stack([jnp.where(first, c[:, 0], 0.0), jnp.where(first, 0.0, c[:, 1])], 1)


@functools.partial(jax.custom_jvp, nondiff_argnums=(3, 4, 5))
def _rank2(d, c, S, blocks, psd, max_steps):
    n = d.shape[0]
    batch = S.shape[:-2]
    S = S.reshape((-1, 2, 2))
    s11, s12, s22 = S[:, 0, 0][:, None], 0.5 * (S[:, 0, 1] + S[:, 1, 0])[:, None], \
        S[:, 1, 1][:, None]
    if blocks is None:
        w = (c[:, 0] * c[:, 0], c[:, 0] * c[:, 1], c[:, 1] * c[:, 1])
        wl = tuple(list(wab) for wab in w)
    else:
        wa, wb = c[:blocks, 0] ** 2, c[blocks:, 1] ** 2
        zero_a, zero_b = jnp.zeros_like(wa), jnp.zeros_like(wb)
        w = (jnp.concatenate([wa, zero_b]), jnp.zeros(n, d.dtype),
             jnp.concatenate([zero_a, wb]))
        wl = ([wa[i] for i in range(blocks)] + [None] * (n - blocks), [None] * n,
              [None] * blocks + [wb[i] for i in range(n - blocks)])
    # brackets and starting points per eigenvalue index need the sorted poles
    order = jnp.argsort(d)
    ds = d[order]
    ws = tuple(wab[order] for wab in w)
    det_s = s11 * s22 - s12 * s12
    psd_lanes = (det_s >= 0) & (s11 + s22 >= 0)
    # Nonzero eigenvalues of c S c^T = those of S C, C = c^T c (real: similar to a
    # symmetric matrix).
    C11, C12, C22 = jnp.sum(w[0]), jnp.sum(w[1]), jnp.sum(w[2])
    d_lanes = d
    tr_sc = s11 * C11 + 2.0 * s12 * C12 + s22 * C22
    det_sc = det_s * (C11 * C22 - C12 * C12)
    disc = jnp.sqrt(jnp.maximum(0.25 * tr_sc * tr_sc - det_sc, 0.0))
    e_max = jnp.maximum(0.5 * tr_sc + disc, 0.0)
    e_min = jnp.minimum(0.5 * tr_sc - disc, 0.0)
    scale = jnp.max(jnp.abs(d)) + e_max - e_min
    pad = 64.0 * jnp.finfo(d.dtype).eps * scale + jnp.finfo(d.dtype).tiny
    lo = ds[None, :] - e_max
    weyl = jnp.concatenate([jnp.full((2,), -jnp.inf, d.dtype), ds[:-2]])[None, :]
    lo = jnp.where(psd_lanes, jnp.maximum(lo, weyl), lo) - pad
    hi = ds[None, :] - e_min + pad
    # Start: the first-order perturbation estimate d_k - E_kk, except for the two modes
    # that carry most of each column's weight, which the update couples strongly: for
    # them the eigenvalues of the 2x2 Ritz matrix on those two modes (typically all but
    # exact: the rest of the coupling is second order). Kept inside the bracket; only
    # the iteration count depends on it.
    e_kk = ws[0][None, :] * s11 + 2.0 * ws[1][None, :] * s12 + ws[2][None, :] * s22
    k = jnp.arange(n)[None, :]
    cc = _structured(c, blocks)
    ia, ib = jnp.argmax(w[0]), jnp.argmax(w[2])
    ca, cb = cc[ia], cc[ib]
    e_aa = ca[0] * ca[0] * s11 + 2.0 * ca[0] * ca[1] * s12 + ca[1] * ca[1] * s22
    e_bb = cb[0] * cb[0] * s11 + 2.0 * cb[0] * cb[1] * s12 + cb[1] * cb[1] * s22
    e_ab = ca[0] * cb[0] * s11 + (ca[0] * cb[1] + ca[1] * cb[0]) * s12 + ca[1] * cb[1] * s22
    r11, r22, r12 = d[ia] - e_aa, d[ib] - e_bb, -e_ab
    mean, half = 0.5 * (r11 + r22), jnp.sqrt(0.25 * (r11 - r22) ** 2 + r12 * r12)
    pa, pb = jnp.sum(d < d[ia]), jnp.sum(d < d[ib])  # sorted positions of the two poles
    ritz = (ia != ib) & (pa != pb)
    p_lo, p_hi = jnp.minimum(pa, pb), jnp.maximum(pa, pb)
    sigma = ds[None, :] - e_kk
    sigma = jnp.where(ritz & (k == p_lo), mean - half, sigma)
    sigma = jnp.where(ritz & (k == p_hi), mean + half, sigma)
    sigma = jnp.clip(sigma, lo, hi)
    tol = 32.0 * jnp.finfo(d.dtype).eps
    s = (s11, s12, s22)

    psd_arg = True if psd else psd_lanes

    # A runtime 1.0 (XLA cannot fold it): x / one is x, and XLA's CPU fusion never
    # duplicates a division into several consumers, so x is computed once. Without it
    # the ~150 operations that combine the pole sums into (count, F', H) were fused
    # anew into each of the step's six outputs, and the whole step into each of the
    # certificate's twelve per-pole kernels (jax.lax.optimization_barrier would say
    # this directly, but the CPU compiler expands it before fusion). With the
    # certificate: 172 -> 100 us for the ROM sweep's 200 x 12 eigenvalues. (2.0 only for
    # a NaN d, whose eigenvalues are NaN anyway and fail the final check.)
    one = jnp.where(jnp.isnan(d[0]), 2.0, 1.0)

    def advance(sigma, lo, hi, done):
        count, f1, h = _slice(sigma, d_lanes, wl, s, psd_arg)
        count = (count.astype(sigma.dtype) / one).astype(count.dtype)
        f1, h = f1 / one, h / one
        above = count >= k + 1
        hi = jnp.where(above, sigma, hi)
        lo = jnp.where(above, lo, sigma)
        root = jnp.sqrt(jnp.maximum((n - 1) * (n * h - f1 * f1), 0.0))
        # Laguerre toward lambda_k only where it is the nearest root on that side in the
        # sense F' > 0 (from above) / F' < 0 (from below): right next to lambda_{k+1}
        # (e.g. started on a deflated root) its steps would be tiny; bisect there instead.
        use_left = (count == k + 1) & (f1 > 0)
        use_right = (count == k) & (f1 < 0)
        # one division: the left step where it applies, else the right one
        step_ = n / jnp.where(use_left, f1 + root, f1 - root)
        nxt = jnp.where(use_left | use_right, sigma - step_, 0.5 * (lo + hi))
        bad = ~jnp.isfinite(nxt) | (nxt < lo) | (nxt > hi)
        nxt = jnp.where(bad, 0.5 * (lo + hi), nxt)
        # relative to the lane's own magnitude (the ROM's eigenvalues span 8 decades)
        small = tol * (jnp.abs(sigma) + 1e-3 * jnp.abs(ds)[None, :])
        conv = (use_left | use_right) & ~bad & (jnp.abs(nxt - sigma) <= small)
        new_done = done | conv | (hi - lo <= small)
        nxt = jnp.where(done, sigma, nxt)
        laguerre = ~done & ~bad
        return nxt, lo, hi, new_done, laguerre & use_left, laguerre & use_right

    def certify(sigma, done, from_above, from_below):
        # (module docstring, "Stopping") from above lambda_k: the step landed in
        # [lambda_k, sigma_old), so #{lambda < sigma - tol} <= k proves convergence
        small = tol * (jnp.abs(sigma) + 1e-3 * jnp.abs(ds)[None, :])
        probe = jnp.where(from_above, sigma - small, sigma + small)
        above = _count(probe, d_lanes, wl, s, psd_arg) >= k + 1
        fresh = (from_above | from_below) & ~done
        # (only `done` is updated, not the brackets: XLA would recompute the count once
        # per output array)
        return done | (fresh & jnp.where(from_above, ~above, above))

    def step(state):
        sigma, lo, hi, done, it = state
        return advance(sigma, lo, hi, done)[:4] + (it + 1,)

    def cond(state):
        return (state[4] < max_steps) & ~jnp.all(state[3])

    done0 = jnp.zeros(sigma.shape, bool)
    it = 0
    if max_steps > 0:
        # the first step outside the loop, so that its result can be certified
        sigma, lo, hi, done0, from_above, from_below = advance(sigma, lo, hi, done0)
        done0 = certify(sigma / one, done0, from_above, from_below)
        it = 1
    sigma, _, _, done, _ = jax.lax.while_loop(cond, step, (sigma, lo, hi, done0, it))
    # lane k converges to lambda_k by construction (count-based): no sort needed (and an
    # XLA CPU sort of a (B, N) array costs more than the whole iteration)
    lam = sigma
    # a-posteriori check against tr A and ||A||_F^2 (no eigenvalues needed)
    Cd11, Cd12, Cd22 = jnp.sum(w[0] * d), jnp.sum(w[1] * d), jnp.sum(w[2] * d)
    tr_a = jnp.sum(d) - tr_sc[:, 0]
    tr_scd = (s11 * Cd11 + 2.0 * s12 * Cd12 + s22 * Cd22)[:, 0]
    # tr(S C S C) for 2x2 symmetric S, C
    m11 = s11 * C11 + s12 * C12
    m12 = s11 * C12 + s12 * C22
    m21 = s12 * C11 + s22 * C12
    m22 = s12 * C12 + s22 * C22
    tr_scsc = (m11 * m11 + 2.0 * m12 * m21 + m22 * m22)[:, 0]
    fro2 = jnp.sum(d * d) - 2.0 * tr_scd + tr_scsc
    sc = scale[:, 0]
    ok1 = jnp.abs(jnp.sum(lam, -1) - tr_a) <= 1e-10 * n * sc
    ok2 = jnp.abs(jnp.sum(lam * lam, -1) - fro2) <= 1e-10 * n * sc * sc
    converged = jnp.all(done, -1) & ok1 & ok2
    return lam.reshape(batch + (n,)), converged.reshape(batch)


@_rank2.defjvp
def _rank2_jvp(blocks, psd, max_steps, primals, tangents):
    # d lambda_k = v_k^T dA v_k (simple eigenvalues; the eigh rule), with the unit
    # eigenvectors v_k of the dense A = diag(d) - c S c^T. Only differentiation pays for
    # this dense eigh; the tangent is linear in (dd, dc, dS), so reverse mode transposes
    # it. (The primal loop itself is not differentiable: a while loop.)
    d, c, S = primals
    dd, dc, dS = tangents
    lam, ok = _rank2(d, c, S, blocks, psd, max_steps)
    cc, dcc = _structured(c, blocks), _structured(dc, blocks)
    S = 0.5 * (S + jnp.swapaxes(S, -1, -2))
    dS = 0.5 * (dS + jnp.swapaxes(dS, -1, -2))
    A = jnp.diag(d) - jnp.einsum("ia,...ab,jb->...ij", cc, S, cc)
    _, V = jnp.linalg.eigh(A)
    Vc = jnp.einsum("ia,...ik->...ak", cc, V)    # c^T v_k
    dVc = jnp.einsum("ia,...ik->...ak", dcc, V)  # dc^T v_k
    dlam = (jnp.einsum("i,...ik->...k", dd, V * V)
            - 2.0 * jnp.einsum("...ak,...ab,...bk->...k", dVc, S, Vc)
            - jnp.einsum("...ak,...ab,...bk->...k", Vc, dS, Vc))
    return (lam, ok), (dlam, np.zeros(ok.shape, jax.dtypes.float0))


__all__ = ["rank2_eigvalsh"]
