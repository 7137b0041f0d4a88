"""Galerkin bases of the micromirror's suspension beams (dissertation (5.18)-(5.25)).

The two beams and the mirror form one span xi = z/(2l) in [0, 1] with the mirror (a rigid
plate: a concentrated mass M and rotary inertia I_mzz) at xi = 1/2.

**Torsion** (5.19)-(5.20): psi_i(xi) = sqrt(2) sin(i pi xi), Lambda_ii = int psi_i'^2 =
(i pi)^2, psi_i(1/2) = sqrt(2) sin(i pi / 2). The even i vanish at xi = 1/2: they carry no
mirror inertia and no electrostatic moment, so they decouple exactly from the mirror (they
are V-independent beam modes with omega = i pi); ``symmetric_only=True`` keeps the odd i.

**Bending** (5.21)-(5.22): the clamped-clamped beam with the plate mass at mid-span,
phi'''' = k^4 phi on each half, shear jump phi'''(1/2+) - phi'''(1/2-) = m_r k^4 phi(1/2)
with m_r = M / (2 rho w h l) and k^4 = rho w h omega^2 (2l)^4 / (E I_by) (seed erratum on
(5.19)/(5.21): with xi = z/(2l) the eigenvalue parameters carry (2l)^2 and (2l)^4).

The printed 8x8 determinant (5.23) is correct but cancels catastrophically (terms of size
e^k whose sum is O(e^{k/2})). By the mirror symmetry of the span it factors into two
half-beam problems on [0, 1/2] with c = k/2:

    symmetric     (phi'(1/2) = 0, phi'''(1/2-) = -m_r k^4 phi(1/2) / 2):
        F_s(c) = sin c + cos c tanh c - m_r c (sech c - cos c) = 0
    antisymmetric (phi(1/2) = 0, phi''(1/2) = 0; the mass does not move):
        F_a(c) = sin c - cos c tanh c = 0           (tan c = tanh c)

which are (2 cosh^2 c)^{-1} times the half-beam 2x2 determinants; for m_r = 0 their
product is (1 - cos k cosh k) / (2 cosh^2 c), the plain clamped-clamped beam. Both forms
are O(1) for every k, so roots are bracketed on a grid and bisected. The
symmetric modes are the ones the symmetric statics and the mirror's (u_m) dynamics see;
the antisymmetric ones have phi(1/2) = 0 and decouple exactly (``symmetric_only``).

Mode shapes are evaluated in a bounded form on the half beam,

    phi(xi) = a cos k xi + b sin k xi + e^{-k xi} + d e^{-k (1/2 - xi)},

(a, b, d) solved in closed form from the clamped end and the half-beam condition that is
not the eigen-condition, then continued to xi > 1/2 by phi(1 - xi) = +/- phi(xi). This is
exact to rounding for any k (no cosh k cancellation).

Normalisation (seed erratum on (5.24)): with the centre mass the modes are orthogonal in
the mass-weighted product <f, g> = int_0^1 f g + m_r f(1/2) g(1/2), so we normalise
<phi_i, phi_j> = delta_ij. Then the plain Gram matrix G_ij = int phi_i phi_j is NOT the
identity (G = I - m_r phi(1/2) phi(1/2)^T), Upsilon_ii = int phi_i''^2 = k_i^4, and the
bending mass block of (5.30)/(7.2) is gamma_1 G + gamma_4 phi(1/2) phi(1/2)^T =
gamma_1 I (gamma_4 = m_r gamma_1). G and Upsilon are computed by Gauss-Legendre
quadrature (not from these identities), which the tests check against.
"""

import functools
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import require_x64
from ..numerics._x64 import concrete_values

_MAX_MODES = 30
_MAX_TORSION = 1024  # sines are exact; the limit only bounds the ROM's size


@functools.lru_cache(maxsize=None)
def _half_beam_rule(n_modes: int):
    """Gauss-Legendre rule on the half beam [0, 1/2] for products of two of the first
    ``n_modes`` modes (k up to ~6.2 n_modes for the symmetric ones): 16 + 4 n_modes
    nodes, at most 160. Against 320 nodes (m_r in {0, 1, 20}, symmetric modes, Gram,
    Upsilon and mid-span values): rounding (2e-13) from 16 nodes for n_modes = 3, 24 for
    6, 32 for 10, 64 for 20 and 96 for 30 (this rule: 28, 40, 56, 96, 136). Fewer nodes
    for a small basis because these mode evaluations (cos, sin, two exp per node and
    mode) were most of the cost of building a ROM, which every jitted ROM solve does;
    tests/test_mirror_modes.py checks the rule against 320 nodes."""
    x, w = np.polynomial.legendre.leggauss(min(160, 16 + 4 * n_modes))
    return 0.25 * (x + 1.0), 0.25 * w

_ROOT_NEWTON = 6  # Newton steps after the halvings (quadratic: 3-4 reach rounding)
_GRID_PER_PI = 24  # bracketing grid: roots are ~pi apart in c, never closer than ~pi/2


# ---------------------------------------------------------------------------- checks
def _check_count(name: str, n) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n <= 0:
        raise ValueError(f"{name} = {n!r} is invalid: must be a positive integer number of "
                         "modes (>= 1)")
    if n > _MAX_MODES:
        raise ValueError(f"{name} = {n} is invalid: at most {_MAX_MODES} modes are supported "
                         "by the quadrature of the bases")
    return int(n)


def _check_mass_ratio(m_r):
    v = concrete_values(m_r)
    if v is not None and (not np.all(np.isfinite(v)) or np.any(v < 0)):
        raise ValueError(f"mass_ratio = {v!r} is invalid: must be finite and >= 0")


# -------------------------------------------------------------------------- torsion
class TorsionBasis(eqx.Module):
    """psi_i = sqrt(2) sin(i pi xi) for the indices ``index`` (5.20).

    - `index`: the i of each basis function (odd only when ``symmetric_only``).
    - `Lambda`: Lambda_ii = (i pi)^2 (5.25).
    - `mid`: psi_i(1/2).
    """

    index: Float[Array, " n"]
    Lambda: Float[Array, " n"]
    mid: Float[Array, " n"]

    def __call__(self, xi):
        """psi_i(xi), shape xi.shape + (n,)."""
        xi = jnp.asarray(xi)[..., None]
        return math.sqrt(2.0) * jnp.sin(self.index * math.pi * xi)

    def derivative(self, xi):
        xi = jnp.asarray(xi)[..., None]
        return math.sqrt(2.0) * self.index * math.pi * jnp.cos(self.index * math.pi * xi)


def torsion_indices(n_torsion, *, symmetric_only: bool = True) -> tuple[int, ...]:
    """The indices i of the torsion basis functions sqrt(2) sin(i pi xi).

    ``n_torsion`` is a count (``symmetric_only=True``: the first n odd i, 1, 3, ...,
    2n - 1 -- "n = 9" of the dissertation is nine odd modes (seed); ``False``: i = 1..n)
    or an explicit sequence of distinct positive indices. An even-only sequence is
    rejected: every even psi_i vanishes at xi = 1/2, so theta_m would be identically zero.
    """
    if isinstance(n_torsion, (tuple, list)):
        idx = tuple(n_torsion)
        if (not idx or any(isinstance(i, bool) or not isinstance(i, (int, np.integer))
                           or i <= 0 for i in idx) or len(set(idx)) != len(idx)):
            raise ValueError(f"n_torsion = {n_torsion!r} is invalid: a count >= 1 or a "
                             "sequence of distinct positive integer indices")
        if all(i % 2 == 0 for i in idx):
            raise ValueError(
                f"n_torsion = {n_torsion!r} is an even-only torsion basis: psi_i(1/2) = 0 "
                "for every even i, so the mirror rotation theta_m = sum p_i psi_i(1/2) is "
                "identically zero; include odd indices (1, 3, 5, ...)")
        if len(idx) > _MAX_TORSION:
            raise ValueError(f"n_torsion: {len(idx)} indices given, more than the budget of "
                             f"{_MAX_TORSION} torsion modes")
        return tuple(int(i) for i in idx)
    if isinstance(n_torsion, bool) or not isinstance(n_torsion, (int, np.integer)) \
            or n_torsion <= 0:
        raise ValueError(f"n_torsion = {n_torsion!r} is invalid: must be a positive integer "
                         "number of modes (>= 1) or a sequence of indices")
    n = int(n_torsion)
    if n > _MAX_TORSION:
        # the ROM is dense (N x N matrices, eigen- and Newton solves): 10^4 modes took
        # ~150 s to build; the budget is the one of explicit index sets
        raise ValueError(f"n_torsion = {n} is more than the budget of {_MAX_TORSION} torsion "
                         "modes (the dense ROM's size grows as n^2; the dissertation uses 9)")
    return tuple(range(1, 2 * n, 2)) if symmetric_only else tuple(range(1, n + 1))


def padded_torsion_indices(n_odd: int, length: int) -> tuple[int, ...]:
    """The first ``n_odd`` odd indices followed by even ones up to ``length`` functions.

    The even functions vanish at xi = 1/2 and decouple exactly (zero static coefficient,
    V-independent frequencies 2 pi j, far above omega_1, omega_2), so the model is the
    n_odd-mode ROM; index sets of one length share one XLA compilation.
    """
    if n_odd < 1 or length < n_odd:
        raise ValueError(f"n_odd = {n_odd!r}, length = {length!r}: need 1 <= n_odd <= length")
    return tuple(range(1, 2 * n_odd, 2)) + tuple(range(2, 2 * (length - n_odd) + 1, 2))


def torsion_basis(n_torsion, *, symmetric_only: bool = True) -> TorsionBasis:
    """The torsion basis functions of `torsion_indices` (5.20), Lambda_ii, psi_i(1/2)."""
    i = np.asarray(torsion_indices(n_torsion, symmetric_only=symmetric_only), float)
    # sin(i pi / 2) exactly (+-1 or 0): avoids 1e-16 residues that would couple even modes.
    mid = math.sqrt(2.0) * np.round(np.sin(i * math.pi / 2.0))
    return TorsionBasis(index=jnp.asarray(i), Lambda=jnp.asarray((i * math.pi) ** 2),
                        mid=jnp.asarray(mid))


# -------------------------------------------------------------------------- bending
def symmetric_characteristic(c, mass_ratio):
    """F_s(c) of the symmetric half-beam problem (module docstring), c = k/2."""
    return (jnp.sin(c) + jnp.cos(c) * jnp.tanh(c)
            - mass_ratio * c * (1.0 / jnp.cosh(c) - jnp.cos(c)))


def antisymmetric_characteristic(c):
    """F_a(c) = sin c - cos c tanh c (half beam clamped-pinned), c = k/2."""
    return jnp.sin(c) - jnp.cos(c) * jnp.tanh(c)


def printed_characteristic(k, mass_ratio):
    """The characteristic equation (5.23) exactly as printed (loses precision for k > ~25).

    Kept for the test that compares it with the factored half-beam forms."""
    s, c, sh, ch = jnp.sin(k), jnp.cos(k), jnp.sinh(k), jnp.cosh(k)
    s2, c2, sh2, ch2 = jnp.sin(k / 2), jnp.cos(k / 2), jnp.sinh(k / 2), jnp.cosh(k / 2)
    bracket = (s * ch * ch2**2 - c * sh * c2**2
               + c * ch * (s2 * ch2 - c2 * sh2)
               + c * sh * (c2 * ch2 - s2 * sh2)
               - s * ch * (c2 * ch2 + s2 * sh2)
               + s * sh * (s2 * ch2 + c2 * sh2)
               - s * sh * (c2 * s2 + ch2 * sh2)
               + c2 * sh2 - s2 * ch2)
    return 2.0 * (1.0 - c * ch) + mass_ratio * k * bracket


def _scaled_symmetric(c, mass_ratio):
    # O(1) for every c and m_r, so that Bisection's |f| < atol test is meaningful.
    return symmetric_characteristic(c, mass_ratio) / (1.0 + mass_ratio * c)


def _roots(fn, n: int, args):
    """The first n positive roots of a scalar fn(c, args), bracketed on a grid, bisected.

    The grid is geometric near 0 (the first symmetric root is ~(12/m_r)^(1/4), small for a
    heavy plate) and uniform (pi/_GRID_PER_PI) beyond; roots of both characteristic
    functions are at least ~pi/2 apart, so every bracket holds exactly one root.
    """
    c_max = (n + 2.0) * math.pi
    grid = jnp.asarray(np.concatenate([
        np.geomspace(1e-4, 0.5, 48, endpoint=False),
        np.linspace(0.5, c_max, int(_GRID_PER_PI * (n + 2)))]))
    vals = jax.vmap(lambda c: fn(c, args))(grid)
    change = jnp.sign(vals[:-1]) * jnp.sign(vals[1:]) < 0
    (idx,) = jnp.nonzero(change, size=n, fill_value=0)
    lo = jax.lax.stop_gradient(grid[idx])
    hi = jax.lax.stop_gradient(grid[idx + 1])
    # Hand-written bisection + Newton (below rounding from a pi/24 bracket) instead of
    # optimistix.Bisection: the latter's while loop with termination tests costs seconds of XLA compile per basis on CPU, and this basis is rebuilt inside
    # every jitted ROM solve. The final Newton step from the converged root leaves the
    # value unchanged to rounding and carries the implicit-function derivative
    # dc/dargs = -F_args / F_c (the same rule optimistix's ImplicitAdjoint applies).
    def one(lo_, hi_):
        a_const = jax.lax.stop_gradient(args)
        f_lo = fn(lo_, a_const)

        def halve(_, lh):
            a, b = lh
            mid = 0.5 * (a + b)
            same = jnp.sign(fn(mid, a_const)) == jnp.sign(f_lo)
            return jnp.where(same, mid, a), jnp.where(same, b, mid)

        # 12 halvings (bracket / 4096, ~1e-4 wide), then Newton kept inside the bracket:
        # quadratic from there, converged to rounding in 3-4 steps. Unrolled, so that XLA
        # fuses the whole chain (on the CPU each loop iteration is a separate launch,
        # and 64 of them were most of the cost of building a ROM).
        a, b = jax.lax.fori_loop(0, 12, halve, (lo_, hi_), unroll=True)

        def newton(_, c):
            f, fc = jax.jvp(lambda cc: fn(cc, a_const), (c,), (jnp.ones_like(c),))
            return jnp.clip(c - f / jnp.where(fc == 0, 1.0, fc), a, b)

        c0 = jax.lax.fori_loop(0, _ROOT_NEWTON, newton, 0.5 * (a + b), unroll=True)
        c0 = jax.lax.stop_gradient(c0)
        f, fc = jax.jvp(lambda c: fn(c, args), (c0,), (jnp.ones_like(c0),))
        return c0 - f / fc

    return jax.vmap(one)(lo, hi)


class BendingBasis(eqx.Module):
    """Bending basis of the clamped-clamped beam with the plate mass at mid-span.

    - `k`: eigenvalues k_i (k^4 = rho w h omega^2 (2l)^4 / (E I_by)), ascending.
    - `symmetric`: True for modes even about xi = 1/2 (the ones with phi(1/2) != 0).
    - `coef`: (a, b, 1, d) of the bounded half-beam form, times `scale` (normalisation).
    - `mass_ratio`: m_r.
    - `mid`: phi_i(1/2); `gram`: G_ij = int_0^1 phi_i phi_j; `Upsilon`: int phi_i''^2
      (diagonal); `upsilon_matrix`: the full int phi_i'' phi_j'' (diagonal to rounding).
    """

    k: Float[Array, " m"]
    symmetric: Array
    coef: Float[Array, "m 4"]
    mass_ratio: Float[Array, ""]
    mid: Float[Array, " m"]
    gram: Float[Array, "m m"]
    upsilon_matrix: Float[Array, "m m"]

    @property
    def Upsilon(self):
        return jnp.diagonal(self.upsilon_matrix)

    def derivative(self, xi, order: int = 0):
        """d^order phi_i / d xi^order at xi in [0, 1], shape xi.shape + (m,)."""
        xi = jnp.asarray(xi)[..., None]
        right = xi > 0.5
        x = jnp.where(right, 1.0 - xi, xi)  # reflect onto the left half
        k = self.k
        a, b, c, d = (self.coef[:, j] for j in range(4))
        kx = k * x
        e1 = jnp.exp(-kx)
        e2 = jnp.exp(-k * (0.5 - x))
        # d^n/dx^n of cos, sin, e^{-kx}, e^{-k(1/2-x)}
        cs = [jnp.cos(kx), -jnp.sin(kx), -jnp.cos(kx), jnp.sin(kx)]
        sn = [jnp.sin(kx), jnp.cos(kx), -jnp.sin(kx), -jnp.cos(kx)]
        val = k**order * (a * cs[order % 4] + b * sn[order % 4]
                          + c * (-1.0) ** order * e1 + d * e2)
        # phi(1 - x) = +-phi(x): the n-th derivative picks up (-1)^n on reflection.
        parity = jnp.where(self.symmetric, 1.0, -1.0) * (-1.0) ** order
        return jnp.where(right, parity * val, val)

    def __call__(self, xi):
        return self.derivative(xi, 0)


def _half_coefficients(k, symmetric):
    """(a, b, 1, d) with phi(0) = phi'(0) = 0 and the non-eigen condition at xi = 1/2."""
    h = 0.5 * k
    s, co, E = jnp.sin(h), jnp.cos(h), jnp.exp(-h)
    # symmetric: phi'(1/2) = 0; antisymmetric: phi''(1/2) = 0 (closed forms, see docstring)
    d_sym = (E - s - co) / (1.0 + E * (s - co))
    d_anti = (s - co - E) / (1.0 + E * (s + co))
    d = jnp.where(symmetric, d_sym, d_anti)
    a = -1.0 - d * E
    b = 1.0 - d * E
    return jnp.stack([a, b, jnp.ones_like(a), d], axis=-1)


def bending_eigenvalues(mass_ratio, n_bending: int, *, symmetric_only: bool = True):
    """The first ``n_bending`` eigenvalues k_i (and a symmetric flag for each).

    ``symmetric_only=True``: only the modes even about mid-span (the ones the mirror
    deflection u_m sees). Differentiable in ``mass_ratio`` (implicit, through optimistix).
    """
    n = _check_count("n_bending", n_bending)
    _check_mass_ratio(mass_ratio)
    m_r = jnp.asarray(mass_ratio, dtype=float)
    c_sym = _roots(_scaled_symmetric, n, m_r)
    if symmetric_only:
        return 2.0 * c_sym, jnp.ones(n, bool)
    c_anti = _roots(lambda c, _: antisymmetric_characteristic(c), n, m_r)
    c_all = jnp.concatenate([c_sym, c_anti])
    flag = jnp.concatenate([jnp.ones(n, bool), jnp.zeros(n, bool)])
    order = jnp.argsort(jax.lax.stop_gradient(c_all))[:n]
    return 2.0 * c_all[order], flag[order]


def bending_basis(mass_ratio, n_bending: int, *, symmetric_only: bool = True
                  ) -> BendingBasis:
    """Bending basis, normalised in the mass-weighted inner product (seed erratum (5.24))."""
    require_x64("mirror.bending_basis")
    k, sym = bending_eigenvalues(mass_ratio, n_bending, symmetric_only=symmetric_only)
    m_r = jnp.asarray(mass_ratio, dtype=float)
    raw = BendingBasis(k=k, symmetric=sym, coef=_half_coefficients(k, sym), mass_ratio=m_r,
                       mid=jnp.zeros_like(k), gram=jnp.eye(k.shape[0]),
                       upsilon_matrix=jnp.eye(k.shape[0]))
    xi, w = (jnp.asarray(a) for a in _half_beam_rule(k.shape[0]))
    phi = raw.derivative(xi)                      # (Q, m), left half
    mid = raw.derivative(jnp.asarray(0.5))
    # Antisymmetric modes vanish at 1/2 exactly; zero the rounding residue so that they
    # decouple exactly (as the continuous problem says).
    mid = jnp.where(sym, mid, 0.0)
    half_int = phi.T @ (w[:, None] * phi)
    same = (sym[:, None] == sym[None, :]).astype(float)
    gram_raw = 2.0 * half_int * same             # opposite parities: exactly orthogonal
    norm2 = jnp.diagonal(gram_raw) + m_r * mid**2
    scale = 1.0 / jnp.sqrt(norm2)
    # sign: phi(1/2) > 0 for symmetric modes, phi(1/4) > 0 for antisymmetric ones
    d1 = raw.derivative(jnp.asarray(0.25), 0)
    sgn = jnp.where(sym, jnp.sign(mid), jnp.sign(d1))
    scale = scale * jnp.where(sgn == 0, 1.0, sgn)
    coef = raw.coef * scale[:, None]
    mid = mid * scale
    gram = gram_raw * scale[:, None] * scale[None, :]
    phi2 = raw.derivative(xi, 2) * scale
    ups = 2.0 * phi2.T @ (w[:, None] * phi2) * same
    return BendingBasis(k=k, symmetric=sym, coef=coef, mass_ratio=m_r, mid=mid, gram=gram,
                        upsilon_matrix=ups)


def mass_weighted_gram(basis: BendingBasis):
    """<phi_i, phi_j> = int phi_i phi_j + m_r phi_i(1/2) phi_j(1/2) (identity, seed)."""
    return basis.gram + basis.mass_ratio * jnp.outer(basis.mid, basis.mid)


__all__ = [
    "TorsionBasis", "torsion_basis", "torsion_indices",
    "padded_torsion_indices", "BendingBasis", "bending_basis", "bending_eigenvalues",
    "symmetric_characteristic", "antisymmetric_characteristic", "printed_characteristic",
    "mass_weighted_gram",
]
