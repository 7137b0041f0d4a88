"""Pseudo-arclength continuation of ``R(x, p) = 0`` with bifurcation detection.

Keller's pseudo-arclength method. From a point z_k = (x_k, p_k) on the curve with unit
tangent t_k (the null vector of the n x (n+1) Jacobian [R_x R_p], oriented so that
t_k . t_{k-1} > 0), the predictor is z_k + ds t_k and the corrector solves

    R(z) = 0,        t_k . (z - z_k - ds t_k) = 0

by Newton (optimistix, through `jaxshape.numerics.newton_solve`). The bordered Jacobian
stays regular at folds, which is why folds are passed smoothly instead of sampled.
The step adapts (halved on failure, grown after easy steps); a step below ``ds_min`` is a
failure: ``RESULTS.continuation_failed`` or, with ``throw=True``, a RuntimeError naming
the parameter where it stopped -- never a silently truncated or NaN curve.

Variables are continued in scaled form z = scale * zhat so that the arclength is not
dominated by the largest-magnitude unknown (``scale`` has n + 1 entries, p last).

Special points between consecutive points are found by sign changes of test functions
and located by regula falsi in the secant parameter with re-correction onto the curve:

- fold: the p-component of the tangent changes sign. Refined, for equilibria, as one
  extended system by `jaxshape.numerics.fold_point` (quadratic convergence, implicit
  gradients);
- equilibria (``kind="equilibrium"``, eigenvalues lambda of R_x): branch point
  det R_x = prod lambda changes sign without a fold; Hopf: the bialternate product
  prod_{i<j} (lambda_i + lambda_j) changes sign while a complex pair with nonzero
  imaginary part crosses the imaginary axis (a neutral saddle is rejected);
- periodic orbits (``kind="periodic"``, Floquet multipliers mu supplied by
  ``spectrum``): cyclic fold as above, period doubling prod (mu_i + 1), Neimark-Sacker
  prod_{i<j} (mu_i mu_j - 1) with a complex pair on the unit circle, branch point
  prod (mu_i - 1) without a fold.

The driver is a Python loop around jitted predictor/corrector/tangent kernels (compiled
once per residual function and shape): it is not itself differentiable, but every located
fold is (implicit function theorem on the extended system).
"""

import dataclasses
from collections.abc import Callable
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._x64 import require_x64
from ._roots import RESULTS, fold_point, newton_solve


class PseudoArclength(eqx.Module):
    """Step control and corrector of the pseudo-arclength continuation (one object, as
    diffrax groups its step-size controller's options in `PIDController`).

    - ``ds``: initial step in scaled arclength (> 0);
    - ``ds_min``: the smallest step before the run fails (0 < ds_min <= ds);
    - ``ds_max``: the largest step (>= ds; default 10 ds);
    - ``tol``: relative and absolute tolerance of the Newton corrector (0 < tol <= 1);
    - ``max_newton``: Newton iterations per correction (1..1000).
    """

    ds: float = 0.02
    ds_min: float = 1e-7
    ds_max: float | None = None
    tol: float = 1e-10
    max_newton: int = 16

    def __check_init__(self):
        ds = _real("PseudoArclength: ds", self.ds, lo=0.0)
        dmin = _real("PseudoArclength: ds_min", self.ds_min, lo=0.0)
        if dmin > ds:
            raise ValueError(f"PseudoArclength: ds_min = {self.ds_min!r} is invalid: must be "
                             f"<= ds = {self.ds!r}")
        if self.ds_max is not None and \
                _real("PseudoArclength: ds_max", self.ds_max, lo=0.0) < ds:
            raise ValueError(f"PseudoArclength: ds_max = {self.ds_max!r} is invalid: must be "
                             f">= ds = {self.ds!r}")
        _real("PseudoArclength: tol", self.tol, lo=0.0, hi=1.0)
        _int("PseudoArclength: max_newton", self.max_newton, 1, 1000)

    @property
    def largest_step(self) -> float:
        return 10.0 * float(self.ds) if self.ds_max is None else float(self.ds_max)


@dataclasses.dataclass(frozen=True)
class SpecialPoint:
    """A located bifurcation point.

    kind: "fold", "hopf", "branch-point", "period-doubling" or "neimark-sacker".
    index: the branch point index after which it lies (between index and index + 1).
    x, p: the located point; spectrum: eigenvalues (or multipliers) there;
    tangent: the curve's unit tangent there (scaled variables); located: whether the
    locating iteration converged (else x, p are the better of the bracketing points).
    """

    kind: str
    index: int
    x: np.ndarray
    p: float
    spectrum: np.ndarray
    tangent: np.ndarray
    located: bool


@dataclasses.dataclass(frozen=True)
class Branch:
    """A continued solution curve.

    x: (N, n) solutions; p: (N,) parameter; spectrum: (N, n) eigenvalues of R_x (kind
    "equilibrium") or Floquet multipliers (kind "periodic"); stable: (N,) bool;
    points: located special points; result: `RESULTS` code of the run; message: why it
    stopped.
    """

    x: np.ndarray
    p: np.ndarray
    spectrum: np.ndarray
    stable: np.ndarray
    points: tuple
    result: Any
    message: str

    def of_kind(self, kind: str) -> list:
        return [q for q in self.points if q.kind == kind]


# ----------------------------------------------------------------- jitted kernels
def _res_hat(residual, zhat, args, scale):
    z = zhat * scale
    return residual(z[:-1], z[-1], args)


@eqx.filter_jit
def _tangent(residual, zhat, t_old, args, scale):
    jac = jax.jacfwd(lambda zz: _res_hat(residual, zz, args, scale))(zhat)
    bordered = jnp.concatenate([jac, t_old[None, :]], axis=0)
    rhs = jnp.zeros(zhat.shape[0]).at[-1].set(1.0)
    t = jnp.linalg.solve(bordered, rhs)
    return t / jnp.linalg.norm(t)


# One compiled program (called eagerly, fold_point's SVD start and checks dispatch and
# compile op by op: ~30 small compilations in a fresh process).
_fold_point = eqx.filter_jit(fold_point)


@eqx.filter_jit
def _jacobian(residual, zhat, args, scale):
    # compiled (eagerly, autodiff of the residual dispatches and compiles op by op)
    return jax.jacfwd(lambda zz: _res_hat(residual, zz, args, scale))(zhat)


@eqx.filter_jit
def _null_tangent(residual, zhat, args, scale):
    jac = jax.jacfwd(lambda zz: _res_hat(residual, zz, args, scale))(zhat)
    _, _, vt = jnp.linalg.svd(jac, full_matrices=True)
    return vt[-1]


def _corr_fn(zhat, a):
    residual, t, z_pred, args, scale = a
    r = _res_hat(residual, zhat, args, scale)
    return jnp.concatenate([r, jnp.dot(t, zhat - z_pred)[None]])


@eqx.filter_jit
def _correct(residual, z_pred, t, args, scale, rtol, atol, max_steps):
    z, res = newton_solve(_corr_fn, z_pred, (residual, t, z_pred, args, scale),
                          rtol=rtol, atol=atol, max_steps=max_steps)
    r = _res_hat(residual, z, args, scale)
    ok = (res == RESULTS.successful) & jnp.all(jnp.isfinite(z))
    return z, ok, jnp.linalg.norm(r)


@eqx.filter_jit
def _eigs(residual, zhat, args, scale):
    z = zhat * scale
    jac = jax.jacfwd(lambda x: residual(x, z[-1], args))(z[:-1])
    return jnp.linalg.eigvals(jac)


# ----------------------------------------------------------------- test functions
def _bialternate(lam):
    n = len(lam)
    out = 1.0 + 0j
    for i in range(n):
        for j in range(i + 1, n):
            out *= lam[i] + lam[j]
    return float(np.real(out))


def _ns(mu):
    n = len(mu)
    out = 1.0 + 0j
    for i in range(n):
        for j in range(i + 1, n):
            out *= mu[i] * mu[j] - 1.0
    return float(np.real(out))


def _tests(kind, spec):
    if kind == "equilibrium":
        return {"branch-point": float(np.real(np.prod(spec))), "hopf": _bialternate(spec)}
    return {"branch-point": float(np.real(np.prod(spec - 1.0))),
            "period-doubling": float(np.real(np.prod(spec + 1.0))),
            "neimark-sacker": _ns(spec)}


def _stable(kind, spec, tol):
    if kind == "equilibrium":
        return bool(np.all(np.real(spec) < tol))
    return bool(np.all(np.abs(spec) < 1.0 + tol))


def _genuine(kind, name, spec, tol=1e-6):
    """Reject sign changes that are not the named bifurcation (neutral saddles)."""
    if kind == "equilibrium" and name == "hopf":
        k = np.argmin(np.abs(np.real(spec)))
        return abs(np.imag(spec[k])) > tol * max(1.0, np.max(np.abs(spec)))
    if name == "neimark-sacker":
        near = np.abs(np.abs(spec) - 1.0) < 1e-2
        return bool(np.any(near & (np.abs(np.imag(spec)) > 1e-6)))
    return True


_MAX_STEPS = 100_000  # continuation steps (each a jitted Newton solve)


def _real(name, v, *, lo=None, hi=None, lo_open=True, allow_inf=False):
    try:
        x = float(v)
    except (TypeError, ValueError):
        raise TypeError(f"{name} = {v!r}: must be a real number") from None
    bad = np.isnan(x) or (not allow_inf and not np.isfinite(x))
    if lo is not None:
        bad = bad or (x <= lo if lo_open else x < lo)
    if hi is not None:
        bad = bad or x > hi
    if bad:
        rng = ("finite" if not allow_inf else "not NaN") + \
            (f", > {lo:g}" if lo is not None and lo_open else
             f", >= {lo:g}" if lo is not None else "") + \
            (f", <= {hi:g}" if hi is not None else "")
        raise ValueError(f"{name} = {v!r} is invalid: must be {rng}")
    return x


def _int(name, v, lo, hi):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{name} = {v!r} is invalid: must be an integer in [{lo}, {hi}]")
    return int(v)


def _check_options(*, stepping, steps, p_min, p_max, kind, residual, spectrum, stop):
    """Every option of `continuation` (eager: they are Python scalars)."""
    if not isinstance(stepping, PseudoArclength):
        raise TypeError(f"stepping = {stepping!r}: must be a numerics.PseudoArclength")
    _int("steps", steps, 1, _MAX_STEPS)
    lo = _real("p_min", p_min, allow_inf=True)
    hi = _real("p_max", p_max, allow_inf=True)
    if not lo < hi:
        raise ValueError(f"p_min = {p_min!r}, p_max = {p_max!r}: need p_min < p_max")
    if kind not in ("equilibrium", "periodic"):
        raise ValueError(f"kind = {kind!r}: valid values are 'equilibrium' and 'periodic'")
    for name, fn in (("residual", residual), ("spectrum", spectrum), ("stop", stop)):
        if fn is not None and not callable(fn):
            raise TypeError(f"{name} = {fn!r}: must be callable")


def _at_fixed_p(x, a):
    # module level, not a closure: the same residual hits the same compiled Newton solve
    residual, p, args = a
    return residual(x, p, args)


def continuation(
    residual: Callable[[Any, Any, Any], Any],
    x0,
    p0,
    args: Any = None,
    *,
    stepping: PseudoArclength = PseudoArclength(),  # noqa: B008 (immutable)
    steps: int = 400,
    p_min: float = -np.inf,
    p_max: float = np.inf,
    direction: int = 1,
    scale=None,
    kind: Literal["equilibrium", "periodic"] = "equilibrium",
    spectrum: Callable | None = None,
    detect: bool = True,
    refine_folds: bool = True,
    stop: Callable | None = None,
    tangent=None,
    throw: bool = True,
) -> Branch:
    """Continue the solution of ``residual(x, p, args) = 0`` in the scalar ``p``.

    - ``x0``: initial guess at ``p0`` (corrected by Newton at fixed p first).
    - ``stepping``: a `PseudoArclength` (initial, smallest and largest step in scaled
      arclength, corrector tolerance and iterations); ``steps``: the most points.
    - ``direction``: +1 or -1, the initial sign of dp/ds.
    - ``scale``: (n + 1,) typical magnitudes of (x, p); default ones.
    - ``p_min``, ``p_max``: the run stops when p leaves this interval.
    - ``kind``/``spectrum``: ``spectrum(x, p, args)`` returns the eigenvalues deciding
      stability; default for equilibria: eigenvalues of R_x; for ``kind="periodic"``
      Floquet multipliers, by default eig(I + R_x) (R a shooting residual phi_P(x) - x,
      in any diagonal scaling: a similarity transform of the monodromy matrix).
    - ``stop(x, p) -> bool``: an extra stopping rule (e.g. amplitude beyond pull-in).
    - ``tangent``: optional initial direction (scaled variables) instead of ``direction``.

    Returns a `Branch`. On a failed corrector below ``stepping.ds_min`` (or a failed first
    correction) ``result`` is ``RESULTS.continuation_failed``; ``throw=True`` raises.
    """
    require_x64("numerics.continuation")
    if direction not in (1, -1) or isinstance(direction, bool):
        raise ValueError(f"direction = {direction!r}: valid values are +1 and -1")
    _check_options(stepping=stepping, steps=steps, p_min=p_min, p_max=p_max, kind=kind,
                   residual=residual, spectrum=spectrum, stop=stop)
    ds, ds_min, tol = float(stepping.ds), float(stepping.ds_min), float(stepping.tol)
    ds_max, max_newton = stepping.largest_step, int(stepping.max_newton)
    x0 = jnp.asarray(x0, dtype=float)
    if x0.ndim != 1 or x0.shape[0] < 1:
        raise ValueError(f"x0: expected a 1-D state vector, got shape {x0.shape}")
    if jnp.ndim(p0) != 0 or not np.isfinite(float(p0)):
        raise ValueError(f"p0 = {p0!r} is invalid: must be a finite scalar")
    n = x0.shape[0]
    # The driver's own arithmetic (predictor, norms, tests) runs in NumPy on the host:
    # each eager jnp op would be one more compilation in a fresh process (issue 18);
    # elementwise, the values are the same.
    scale_np = np.ones(n + 1) if scale is None else np.asarray(scale, dtype=float)
    if scale_np.shape != (n + 1,) or not bool(np.all(scale_np > 0)):
        raise ValueError(f"scale must be n + 1 = {n + 1} positive numbers, got {scale}")
    scale = jnp.asarray(scale_np)
    rtol = atol = tol
    def spec_of(zhat):
        if spectrum is None:
            lam = np.asarray(_eigs(residual, zhat, args, scale))
            # kind="periodic" without a spectrum: R is a shooting residual phi_P(x) - x,
            # so the monodromy matrix is I + R_x and the multipliers are lambda + 1.
            return lam + 1.0 if kind == "periodic" else lam
        z = np.asarray(zhat) * scale_np
        return np.asarray(spectrum(jnp.asarray(z[:-1]), jnp.asarray(z[-1]), args))

    # First point: Newton in x at fixed p.
    p0 = jnp.asarray(p0, dtype=float)
    x_init, res0 = newton_solve(_at_fixed_p, x0, (residual, p0, args),
                                rtol=rtol, atol=atol, max_steps=4 * max_newton)
    x_init = np.asarray(x_init)
    if not (bool(res0 == RESULTS.successful) and bool(np.all(np.isfinite(x_init)))):
        msg = f"the initial point at p = {float(p0):.6g} did not converge"
        if throw:
            raise RuntimeError(f"numerics.continuation: {msg} (pass throw=False for a code)")
        return Branch(np.zeros((0, n)), np.zeros(0), np.zeros((0, n), complex),
                      np.zeros(0, bool), (), RESULTS.continuation_failed, msg)
    zhat = np.concatenate([x_init, [float(p0)]]) / scale_np
    t = np.asarray(_null_tangent(residual, zhat, args, scale))
    if tangent is not None:
        if float(np.dot(t, np.asarray(tangent))) < 0:
            t = -t
    elif float(t[-1]) * direction < 0:
        t = -t

    zs, ts, specs = [zhat], [t], [spec_of(zhat)]
    result, message = RESULTS.successful, "reached the step limit"
    h = ds
    for _ in range(steps):
        accepted = False
        while h >= ds_min:
            z_pred = zhat + h * t
            z_new, ok, rn = _correct(residual, z_pred, t, args, scale, rtol, atol,
                                     max_newton)
            z_new = np.asarray(z_new)
            ok = bool(ok) and float(np.linalg.norm(z_new - z_pred)) < 0.5 * h + 1e-12
            if ok:
                t_new = np.asarray(_tangent(residual, z_new, t, args, scale))
                # A tangent turning by more than ~45 deg means the step jumped branches.
                if float(np.dot(t_new, t)) > 0.7:
                    accepted = True
                    break
            h *= 0.5
        if not accepted:
            result = RESULTS.continuation_failed
            p_here = float((zhat * scale_np)[-1])
            message = (f"the corrector failed at p = {p_here:.6g} with the step reduced "
                       f"below ds_min = {ds_min:g}")
            break
        zhat, t = z_new, t_new
        zs.append(zhat)
        ts.append(t)
        specs.append(spec_of(zhat))
        h = min(1.3 * h, ds_max)
        z = zhat * scale_np
        if not (p_min <= z[-1] <= p_max):
            message = "left the parameter interval"
            break
        if stop is not None and stop(z[:-1], z[-1]):
            message = "stop condition"
            break
        # A closed curve (an isola, or a loop between two branch points) comes back.
        if len(zs) > 8 and float(np.linalg.norm(zhat - zs[0])) < 0.75 * h:
            message = "closed curve: returned to the first point"
            break

    zs_a = np.array(zs) * scale_np
    spec_a = np.array(specs)
    stab = np.array([_stable(kind, s, 1e-9 if kind == "equilibrium" else 1e-7)
                     for s in spec_a])
    points = []
    if detect and len(zs) > 1:
        points = _detect(residual, args, scale, kind, zs, ts, specs, spec_of, refine_folds,
                         rtol, atol, max_newton)
    if result != RESULTS.successful and throw:
        raise RuntimeError(f"numerics.continuation: {message} "
                           "(pass throw=False to get the partial branch and a result code)")
    return Branch(x=zs_a[:, :-1], p=zs_a[:, -1], spectrum=spec_a, stable=stab,
                  points=tuple(points), result=result, message=message)


def _locate(residual, args, scale, za, zb, ga_fn, ga, gb, rtol, atol, max_newton,
            iters=30, ftol=1e-10):
    """Regula falsi (Illinois) for a zero of a test function along the secant za -> zb,
    each trial re-corrected onto the curve in the hyperplane normal to the secant."""
    d = zb - za
    dn = d / np.linalg.norm(d)
    sa, sb = 0.0, 1.0
    best = None
    side = 0
    for _ in range(iters):
        s = sb - gb * (sb - sa) / (gb - ga) if gb != ga else 0.5 * (sa + sb)
        s = min(max(s, sa + 1e-3 * (sb - sa)), sb - 1e-3 * (sb - sa))
        z_pred = jnp.asarray(za + s * d)
        z, ok, _ = _correct(residual, z_pred, jnp.asarray(dn), args, scale, rtol, atol,
                            max_newton)
        if not bool(ok):
            return best, False
        g = ga_fn(z)
        best = np.asarray(z)
        if abs(g) <= ftol * max(abs(ga), abs(gb), 1e-300) or (sb - sa) < 1e-12:
            return best, True
        if np.sign(g) == np.sign(ga):
            sa, ga = s, g
            if side == -1:
                gb *= 0.5
            side = -1
        else:
            sb, gb = s, g
            if side == 1:
                ga *= 0.5
            side = 1
    return best, True


def _detect(residual, args, scale, kind, zs, ts, specs, spec_of, refine_folds, rtol,
            atol, max_newton):
    points = []
    sc = np.asarray(scale)
    fold_intervals = set()
    for k in range(len(zs) - 1):
        if np.sign(ts[k][-1]) != np.sign(ts[k + 1][-1]) and ts[k][-1] != 0:
            fold_intervals.add(k)

            def g_fold(z):
                tt = _tangent(residual, z, jnp.asarray(ts[k]), args, scale)
                return float(tt[-1])

            z, ok = _locate(residual, args, scale, zs[k], zs[k + 1], g_fold,
                            float(ts[k][-1]), float(ts[k + 1][-1]), rtol, atol, max_newton)
            if z is None:
                z, ok = zs[k], False
            zz = z * sc
            x, p = zz[:-1], zz[-1]
            if refine_folds and kind == "equilibrium" and ok:
                fp = _fold_point(residual, jnp.asarray(x), jnp.asarray(p), args)
                if bool(fp.result == RESULTS.successful) and \
                        abs(float(fp.parameter) - p) <= 1e-3 * max(abs(p), 1e-300) + 1e-9:
                    x, p = np.asarray(fp.x), float(fp.parameter)
            zh = jnp.asarray(np.concatenate([x, [p]]) / sc)
            points.append(SpecialPoint("fold", k, np.asarray(x), float(p), spec_of(zh),
                                       np.asarray(_null_tangent(residual, zh, args, scale)),
                                       ok))
    tests = [_tests(kind, s) for s in specs]
    for name in tests[0]:
        for k in range(len(zs) - 1):
            ga, gb = tests[k][name], tests[k + 1][name]
            if not (np.sign(ga) != np.sign(gb) and ga != 0 and gb != 0):
                continue
            if name == "branch-point" and k in fold_intervals:
                continue

            def g(z, name=name):
                return _tests(kind, spec_of(z))[name]

            z, ok = _locate(residual, args, scale, zs[k], zs[k + 1], g, ga, gb, rtol, atol,
                            max_newton)
            if z is None:
                z, ok = zs[k], False
            sp = spec_of(jnp.asarray(z))
            if not _genuine(kind, name, sp):
                continue
            zz = z * sc
            points.append(SpecialPoint(name, k, zz[:-1], float(zz[-1]), sp,
                                       np.asarray(ts[k]), ok))
    points.sort(key=lambda q: q.index)
    return points


def switch_branch(
    residual, point: SpecialPoint, args=None, *,
    stepping: PseudoArclength = PseudoArclength(),  # noqa: B008 (immutable)
    direction: int = 1, scale=None, **kwargs,
) -> Branch:
    """Continue the other branch through a branch point (pitchfork / transcritical).

    At a simple branch point the Jacobian [R_x R_p] has a two-dimensional null space;
    the new branch leaves along the null vector orthogonal to the old tangent. The start
    is predicted one step ``stepping.ds`` along it and corrected in the hyperplane normal
    to it; ``kwargs`` are `continuation`'s other options.
    """
    require_x64("numerics.switch_branch")
    if not isinstance(point, SpecialPoint):
        raise TypeError(f"point: expected a SpecialPoint (from Branch.points), got "
                        f"{type(point).__name__}")
    if direction not in (1, -1) or isinstance(direction, bool):
        raise ValueError(f"direction = {direction!r}: valid values are +1 and -1")
    if not isinstance(stepping, PseudoArclength):
        raise TypeError(f"stepping = {stepping!r}: must be a numerics.PseudoArclength")
    ds = float(stepping.ds)
    if point.kind != "branch-point":
        raise ValueError(f"point.kind = {point.kind!r}: switch_branch needs a branch point")
    n = point.x.shape[0]
    scale_np = np.ones(n + 1) if scale is None else np.asarray(scale, dtype=float)
    scale = jnp.asarray(scale_np)
    zhat = np.concatenate([point.x, [point.p]]) / scale_np
    _, _, vt = np.linalg.svd(np.asarray(_jacobian(residual, zhat, args, scale)))
    null = vt[-2:]
    t_old = np.asarray(point.tangent)
    # The direction in span(null) orthogonal to the old tangent.
    c = null @ t_old
    v = null[0] * c[1] - null[1] * c[0]
    v = v / np.linalg.norm(v)
    v = v * direction
    z_pred = zhat + ds * v
    z, ok, _ = _correct(residual, z_pred, v, args, scale, 1e-10, 1e-10, 32)
    if not bool(ok):
        raise RuntimeError(f"numerics.switch_branch: no branch found at p = {point.p:.6g}")
    zz = np.asarray(z) * scale_np
    # Continue from the corrected point, initially along v's parameter direction.
    return continuation(residual, zz[:-1], zz[-1], args, stepping=stepping, tangent=v,
                        scale=scale, **kwargs)
