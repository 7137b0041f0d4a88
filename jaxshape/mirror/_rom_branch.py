"""The ROM's stable and unstable static branches and its linearisation about them (the
machinery of `rom_static_equilibrium`, `modal_analysis`, `natural_frequencies` and of
`GalerkinMirror.equilibrium`).

The ROM's statics are exactly the two-DOF statics (6.8) of its statically condensed form
(`GalerkinMirror.condensed_problem`): a point is located on the condensed branch, in its
coordinate r = beta theta_m / (1 - u_m), then expanded to the full (p, q) and confirmed
by Newton on the full ROM (module docstring of `jaxshape/mirror/_rom.py`).
"""

import math

import equinox as eqx
import jax
import numpy as np
import jax.numpy as jnp
from jaxtyping import Array, Float

from ..numerics import RESULTS, newton_solve
from ._model import AbstractMirrorModel
from ._static_problem import _branch_point, _fold, _Static


def _repr(obj, name, fields, hz=False) -> str:
    """``name(field=value unit, ..., result=...)`` with values, or the Module repr when
    traced; arrays show their shape and first entry."""
    try:
        parts = []
        for f, unit in fields:
            a = np.asarray(getattr(obj, f))
            parts.append(f"{f}={float(a):.7g} {unit}" if a.ndim == 0 else
                         f"{f}=array{a.shape}[{float(a.ravel()[0]):.7g}, ...] {unit}")
        if hz:
            f = np.asarray(obj.frequency_hz)
            parts.append("frequency_hz=[" + ", ".join(f"{x:.6g}" for x in f.ravel()[:2])
                         + ", ...]")
        code = np.asarray(obj.result._value)
        parts.append("result=" + ("successful" if np.all(code == 0) else
                                  f"codes {sorted(set(code.ravel().tolist()))}"))
        return f"{name}({', '.join(parts)})"
    except Exception:  # traced
        return eqx.Module.__repr__(obj)


class _OmegaInSI(eqx.Module):
    """``frequency_rad_s`` and ``frequency_hz`` of a result whose ``omega`` is
    nondimensional (units 1/T) and whose ``time_scale`` is T [s] (the frequency results
    `FrequencySweep`, `FrequencyGrid`, `NaturalFrequencies`)."""

    omega: eqx.AbstractVar[Array]
    time_scale: eqx.AbstractVar[Array]

    @property
    def frequency_rad_s(self) -> Array:
        """omega / T [rad/s]."""
        return self.omega / self.time_scale

    @property
    def frequency_hz(self) -> Array:
        """omega / (2 pi T) [Hz]."""
        return self.omega / (2.0 * math.pi * self.time_scale)


class RomEquilibrium(eqx.Module):
    """Static equilibrium of the ROM at ``voltage``.

    - `x`: (p, q) coefficients; `theta`, `u`: mirror angle/deflection (nondim., (6.15));
    - `voltage`, `pull_in_voltage` [V]; `result` (`RESULTS.beyond_pull_in` above V_p);
    - `angle` [rad] = theta_cr theta and `deflection` [m] = d u: the mirror state in SI.
    """

    voltage: Float[Array, "..."]
    x: Float[Array, "... N"]
    theta: Float[Array, "..."]
    u: Float[Array, "..."]
    pull_in_voltage: Float[Array, "..."]
    result: RESULTS
    angle: Float[Array, "..."]
    deflection: Float[Array, "..."]

    def __repr__(self) -> str:
        return _repr(self, "RomEquilibrium", (("voltage", "V"), ("angle", "rad"),
                                              ("deflection", "m"),
                                              ("pull_in_voltage", "V")))


class _Prepared(eqx.Module):
    model: AbstractMirrorModel  # a GalerkinMirror
    problem: _Static
    nu_p: Array
    r_p: Array
    s_t: Array
    r_table: Array   # stable-branch r grid on [0, r_p], clustered at the fold
    nu_table: Array  # nu(r) on it (increasing)
    s_table: Array   # sqrt(nu_p - nu) on it (decreasing): r is smooth in s at the fold


_BRANCH_ITERS = 16  # Newton steps of the scalar branch equation (converged well before)


def _bp(r, problem):
    return _branch_point(r, problem, _BRANCH_ITERS)


def _condensed_fold(problem: _Static, levels: int = 6):
    """Fold of the condensed branch (r_p, theta_p, u_p, nu_p), gradients stopped.

    It is the exact statics' extended fold system of the condensed problem
    (`_static_problem._fold`: maximum of the explicit nu(r), Newton on R = 0,
    det dR/dx = 0); because the condensation is exact it is also the ROM's fold to
    rounding, so it serves as the initial guess of `rom_pull_in` and as the bound V_p of
    the valid voltage range. ``levels`` is unused (kept for callers).
    """
    del levels
    fold = _fold(problem)
    th, u, nu = fold.x[0], fold.x[1], fold.parameter
    r_p = problem.beta * th / (1.0 - u)
    return jax.lax.stop_gradient((r_p, th, u, nu))


_LOCATE_NEWTON = 3  # Newton steps in r on nu(r) = target after the grid bracket


def _locate(problem: _Static, target, lo, hi, stable=True, levels: int = 2):
    """Branch coordinate r in [lo, hi] with nu(r) = target, on the monotone segment:
    nested 17-point grids, then Newton in r (nu(r) is explicit for the small-angle c),
    kept inside the bracket; converged to rounding, so the full-ROM Newton that follows
    only has to confirm it."""
    nu_of = jax.vmap(lambda r: _bp(r, problem)[2])
    for _ in range(levels):
        rs = jnp.linspace(lo, hi, 17)
        below = nu_of(rs) < target if stable else nu_of(rs) > target
        i = jnp.clip(jnp.sum(below) - 1, 0, 15)
        lo, hi = rs[i], rs[i + 1]

    def newton(_, r):
        nu, dnu = jax.jvp(lambda rr: _bp(rr, problem)[2], (r,), (jnp.ones_like(r),))
        return jnp.clip(r - (nu - target) / jnp.where(dnu != 0, dnu, 1.0), lo, hi)

    return jax.lax.fori_loop(0, _LOCATE_NEWTON, newton, 0.5 * (lo + hi))


_TABLE = 48  # points of the stable-branch table shared by all voltages of a sweep


def _prepare(model) -> _Prepared:
    problem = model.condensed_problem()
    s_t, _ = model.compliances
    r_p, _, _, nu_p = _condensed_fold(problem)
    # r = r_p (1 - (1 - j/M)^2): uniform in sqrt(r_p - r), i.e. roughly in nu near the
    # fold, where nu(r) ~ nu_p - a (r - r_p)^2
    j = jnp.linspace(0.0, 1.0, _TABLE)
    r_tab = r_p * (1.0 - (1.0 - j) ** 2)
    nu_tab = jax.lax.stop_gradient(
        jax.vmap(lambda r: _bp(r, problem)[2])(r_tab).at[0].set(0.0))
    s_tab = jnp.sqrt(jnp.maximum(nu_p - nu_tab, 0.0))
    return _Prepared(model, problem, nu_p, r_p, s_t, r_tab, nu_tab, s_tab)


_LOCATE_STABLE_NEWTON = 2  # after the table start: error ~1e-5 -> 1e-9 -> rounding


def _locate_stable(prep: _Prepared, target):
    """`_locate` on the stable branch from the shared table: the bracket from one
    comparison with the tabulated nu, then a start interpolated linearly in
    s = sqrt(nu_p - nu), in which r(nu) is smooth (nu_p - nu ~ (r_p - r)^2 at the fold:
    interpolating in nu itself starts ~3 % off in r, and near V_p Newton on the
    nearly double root then converges only linearly), then bracketed Newton steps. Over
    0 <= V < 0.999 V_p the start is within ~3e-5 and two steps reach rounding (4e-15);
    within 1e-3 of V_p, 1e-10 (r is determined only to ~sqrt(eps) there). The per-voltage
    nested grids of `_locate` were most of a sweep's equilibrium cost."""
    nu_t, r_t, s_t = prep.nu_table, prep.r_table, prep.s_table
    i = jnp.clip(jnp.sum(nu_t < target) - 1, 0, _TABLE - 2)
    lo, hi = r_t[i], r_t[i + 1]
    f_lo, f_hi = s_t[i], s_t[i + 1]
    s = jnp.sqrt(jnp.maximum(prep.nu_p - target, 0.0))
    w = jnp.clip((s - f_lo) / jnp.where(f_hi != f_lo, f_hi - f_lo, 1.0), 0.0, 1.0)
    problem = prep.problem

    def newton(_, r):
        nu, dnu = jax.jvp(lambda rr: _bp(rr, problem)[2], (r,), (jnp.ones_like(r),))
        return jnp.clip(r - (nu - target) / jnp.where(dnu != 0, dnu, 1.0), lo, hi)

    return jax.lax.fori_loop(0, _LOCATE_STABLE_NEWTON, newton, lo + w * (hi - lo),
                             unroll=True)


def _equilibrium(prep: _Prepared, voltage, stable: bool = True) -> RomEquilibrium:
    """One ROM equilibrium: bisection along the condensed branch, Newton on the full ROM."""
    model, problem = prep.model, prep.problem
    g6 = model.gamma_6(voltage)
    nu = g6 * prep.s_t
    beyond = nu >= prep.nu_p
    target = jax.lax.stop_gradient(jnp.minimum(nu, prep.nu_p))
    r0 = _locate_stable(prep, target) if stable else _locate_unstable(problem, target,
                                                                       prep.r_p)
    th0, u0, nu0 = _bp(r0, problem)
    x0 = jax.lax.stop_gradient(model.expand(th0, u0, nu0 / prep.s_t))
    # x0 is the exact ROM equilibrium up to rounding (exact condensation, r solved to
    # rounding): the residual-first Newton then only confirms it (no Jacobian).
    x, res = newton_solve(lambda x, a: a[0].residual(x, a[1]), x0, (model, g6),
                          residual_first=True)
    if not stable:
        # the unstable branch ends at the electrode edge (r = 1) as V -> 0: none at V = 0,
        # and a Newton step that left the branch is not the requested point
        th_s, u_s = model.mirror_state(x)
        r_s = problem.beta * th_s / (1.0 - u_s)
        found = (r_s >= prep.r_p - 1e-6) & (r_s < 1.0) & (target > 0)
        res = RESULTS.where((res == RESULTS.successful) & ~found, RESULTS.branch_not_found,
                            res)
    result = RESULTS.where(beyond, RESULTS.beyond_pull_in, res)
    x = jnp.where(beyond | (result != RESULTS.successful), jnp.nan, x)
    th, u = model.mirror_state(x)
    vp = jnp.sqrt(prep.nu_p / prep.s_t / model.params.gamma_6)
    pr = model.params
    return RomEquilibrium(voltage=jnp.asarray(voltage), x=x, theta=th, u=u,
                          pull_in_voltage=vp, result=result, angle=pr.theta_cr * th,
                          deflection=pr.gap * u)


def _locate_unstable(problem: _Static, target, r_p):
    """r in [r_p, 1) with nu(r) = target on the unstable (decreasing) segment: 64
    halvings (2^-64: r to rounding). The segment runs to r = 1, where nu -> 0 like
    (1 - r), so at low voltage the point lies within ~V^2 of the edge; the lower end
    of the final bracket is returned (inside the domain)."""
    def bisect(_, lh):
        lo_, hi_ = lh
        mid = 0.5 * (lo_ + hi_)
        above = _bp(mid, problem)[2] > target
        return jnp.where(above, mid, lo_), jnp.where(above, hi_, mid)

    lo, _ = jax.lax.fori_loop(0, 64, bisect, (r_p, jnp.ones_like(r_p)))
    return lo


class RomModes(eqx.Module):
    """Linearisation of the ROM about its stable equilibrium.

    - `voltage` [V]; `frequencies`: omega_i, nondimensional (units 1/T; Hz =
      omega / (2 pi T), T = `params.time_scale`), ascending;
    - `vectors`: eigenvectors A_i as columns (M-orthonormal), (7.4);
    - `x`: the static coefficients (p_s, q_s); `pull_in_voltage` [V]; `result`;
      `time_scale` T [s]; `frequency_hz` [Hz] and `frequency_rad_s` [rad/s]: omega in SI.
    """

    voltage: Float[Array, "..."]
    frequencies: Float[Array, "... N"]
    vectors: Float[Array, "... N N"]
    x: Float[Array, "... N"]
    pull_in_voltage: Float[Array, "..."]
    result: RESULTS
    time_scale: Float[Array, "..."]

    @property
    def frequency_rad_s(self) -> Array:
        """omega / T [rad/s]."""
        return self.frequencies / self.time_scale[..., None]

    @property
    def frequency_hz(self) -> Array:
        """omega / (2 pi T) [Hz]."""
        return self.frequency_rad_s / (2.0 * math.pi)

    def __repr__(self) -> str:
        return _repr(self, "RomModes", (("voltage", "V"), ("pull_in_voltage", "V")),
                     hz=True)


def _modes(prep: _Prepared, voltage, inverse_cholesky) -> RomModes:
    eq = _equilibrium(prep, voltage, True)
    om, A = prep.model.modes_at(eq.x, prep.model.gamma_6(voltage), inverse_cholesky)
    return RomModes(voltage=eq.voltage, frequencies=om, vectors=A, x=eq.x,
                    pull_in_voltage=eq.pull_in_voltage, result=eq.result,
                    time_scale=prep.model.params.time_scale)
