"""Gradient redesign of the micromirror's beams and electrodes (beyond Section 9.3).

Section 9.3 avoids the two-to-one internal resonance omega_2 ~ 2 omega_1 by hand:
shorten the beams (l = 65 -> 45 um) and enlarge the electrodes (alpha, beta = 0.06, 0.84
-> 0.2, 1.0) to win back the pull-in voltage. Here the same trade is an optimization:

    minimise   V_p(l, alpha, beta [, w, h])
    subject to min_{0 <= V < V_p} omega_2(V) / (2 omega_1(V)) >= 1 + margin
               and bounds on the design variables,

solved with `jaxshape.numerics.optimize` (optax Adam, cosine-decayed step) on bounded variables (logistic maps
onto the box) and a quadratic penalty on the constraint. ``margin = 0.4`` is the text's "omega_2 at least
40 % larger than 2 omega_1".

The model decides which frequencies are used: with a `LumpedMirror` (the default) those
of the lumped model (7.8) linearised about the exact static equilibrium (6.8); with a
`GalerkinMirror` those of the ROM along its own stable branch, and its pull-in from
`rom_pull_in`'s fold system. The lumped case is described below. The stable branch [0, V_p) is sampled in its branch coordinate
r = beta theta / (1 - u) in (0, r_p) (the statics docstring): for each r one scalar
Newton solve for u (implicit gradients), so no solve in V is needed and the grid ends
exactly at pull-in. V_p is `exact_pull_in` (fold system, implicit gradients). The
gradients of V_p and of the frequencies are therefore those of implicit
differentiation of the pull-in and equilibrium solves (the 2 x 2 symmetric
eigenproblem is differentiated by `jnp.linalg.eigh`'s rule; its two eigenvalues are
well separated on a feasible design).

The Pareto front margin vs V_p is ONE vmapped optimization over the margins.
"""

import math
from collections.abc import Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .._progress import Progress, check_progress
from ..numerics import newton_solve, optimize, require_x64
from . import electrostatics as es
from ._model import AbstractMirrorModel
from ._lumped import LumpedMirror
from ._rom import GalerkinMirror
from ._static_problem import _arrays, _check_int, _check_real
from ._params import MirrorParams
from ._statics import exact_pull_in

DESIGN_VARIABLES = {
    "l": ("beam_length", (30e-6, 90e-6), 1e6, "um"),
    "alpha": ("alpha", (0.0, 0.45), 1.0, "1"),
    "beta": ("beta", (0.55, 1.0), 1.0, "1"),
    "w": ("beam_width", (1.0e-6, 3.0e-6), 1e6, "um"),
    "h": ("beam_thickness", (1.0e-6, 3.0e-6), 1e6, "um"),
}
"""The design variables of `optimize_design`: {name: (MirrorParams field, default bounds
(lo, hi) in SI, display scale, display unit)} for l (beam length [m]), alpha, beta
(electrode edges [1]), w, h (beam width and thickness [m])."""
VARIABLES = DESIGN_VARIABLES

_N_GRID = 32  # points on the stable branch [0, V_p)


def _template_model():
    # LumpedMirror.__init__ validates Q with a Python bool (fails under jit on a tracer);
    # build once with concrete values and swap the params leaf in.
    with jax.ensure_compile_time_eval():
        return LumpedMirror(MirrorParams.table_6_1())


def _model(params):
    return eqx.tree_at(lambda m: m.params, _template_model(), params)


def _branch_point(params, r):
    """Equilibrium (theta, u) and voltage [V] at branch coordinate r (stable if r < r_p)."""
    a, b, kap, gn = params.alpha, params.beta, params.kappa, params.gravity_load

    def g(u, r):
        th = r * (1.0 - u) / b
        c_th, c_u = es.capacitance_gradient(th, u, a, b)
        return th * c_u / (kap * c_th) + gn - u

    u, _ = newton_solve(g, jax.lax.stop_gradient(jnp.asarray(gn, float) + 0.0 * r), r)
    th = r * (1.0 - u) / b
    c_th, _ = es.capacitance_gradient(th, u, a, b)
    nu = th / c_th
    return jnp.stack([th, u]), params.voltage_scale * jnp.sqrt(nu)


def _fmt(x, digits=6):
    try:
        a = np.asarray(x)
    except Exception:
        return "traced"
    return f"{float(a):.{digits}g}" if a.ndim == 0 else f"array{tuple(a.shape)}"


class FrequencyCurve(eqx.Module):
    """The first two natural frequencies along the stable branch [0, V_p) and the
    internal-resonance ratio (`frequency_curve`).

    - `voltage` [V] and `theta` (nondimensional tilt) of each point; `omega` (n, 2)
      nondimensional (1/T); `hertz` (n, 2) [Hz] (also `frequency_hz`); `ratio`
      omega_2 / (2 omega_1) [1]; `pull_in_voltage` [V]; `pull_in_theta` [1].
    """

    voltage: jax.Array
    theta: jax.Array
    omega: jax.Array
    hertz: jax.Array
    ratio: jax.Array
    pull_in_voltage: jax.Array
    pull_in_theta: jax.Array

    @property
    def frequency_hz(self) -> jax.Array:
        """(f_1, f_2) [Hz] at each point (the same as `hertz`)."""
        return self.hertz

    def __repr__(self) -> str:
        try:
            r = np.asarray(self.ratio)
            return (f"FrequencyCurve({r.shape[-1]} points, V_p={_fmt(self.pull_in_voltage, 7)}"
                    f" V, min omega_2/(2 omega_1)={np.nanmin(r):.6g})")
        except Exception:
            return eqx.Module.__repr__(self)


def _lumped_curve(params, n: int = _N_GRID) -> FrequencyCurve:
    pi = exact_pull_in(params, throw=False)
    r_p = params.beta * pi.theta / (1.0 - pi.u)
    # Cluster points toward both ends (V = 0 and pull-in) where the ratio varies most.
    s = 0.5 * (1.0 - jnp.cos(jnp.linspace(0.0, math.pi, n)))
    rs = r_p * (1e-6 + (0.999 - 1e-6) * s)
    xs, vs = jax.vmap(lambda r: _branch_point(params, r))(rs)
    model = _model(params)
    om = jax.vmap(model.frequencies_at)(xs, vs)
    hz = om / (2.0 * math.pi * params.time_scale)
    return FrequencyCurve(vs, xs[:, 0], om, hz, om[:, 1] / (2.0 * om[:, 0]), pi.voltage,
                          pi.theta)


def _branch_curve(model, params, n: int = _N_GRID) -> FrequencyCurve:
    """The curve of any other model (the ROM, or the lumped model with the exact
    electrostatics): the model's stable branch in closed form (`_frequencies._Branch`:
    the ROM's exact condensation), its two lowest frequencies at each point, and V_p
    from the model's fold system (implicit gradients); the branch grid is fixed in
    r / r_p."""
    from ._frequencies import _Branch
    from ._static_problem import _branch_point as bp

    m = model.with_params(params)
    br = _Branch.build(m)
    if isinstance(model, GalerkinMirror):
        from ._rom_solves import _rom_pull_in_raw

        pi, _ = _rom_pull_in_raw(params, m.torsion, m.n_bending, m.exact)
    else:
        pi = exact_pull_in(params, electrostatics=model.electrostatics, throw=False)
    s = 0.5 * (1.0 - jnp.cos(jnp.linspace(0.0, math.pi, n)))
    rs = jax.lax.stop_gradient(br.r_p) * (1e-6 + (0.999 - 1e-6) * s)
    vs, om = jax.vmap(br.at)(rs)
    om = om[:, :2]
    th = jax.vmap(lambda r: bp(r, br.problem, 16)[0])(rs)
    hz = om / (2.0 * math.pi * params.time_scale)
    return FrequencyCurve(vs, th, om, hz, om[:, 1] / (2.0 * om[:, 0]), pi.voltage,
                          pi.theta)


def _curve(model, params, n: int = _N_GRID) -> FrequencyCurve:
    if isinstance(model, LumpedMirror) and model.electrostatics == "small-angle":
        return _lumped_curve(params, n)
    return _branch_curve(model, params, n)


def _check_design_model(model, where):
    if isinstance(model, (LumpedMirror, GalerkinMirror)):
        return
    raise TypeError(f"{where}: model must be a LumpedMirror or GalerkinMirror (a mirror "
                    f"model), got {type(model).__name__}")


def frequency_curve(model: AbstractMirrorModel, n: int = _N_GRID) -> FrequencyCurve:
    """The first two natural frequencies of ``model`` along its stable branch [0, V_p)
    (Figs 9.11, 9.13), in 1/T and Hz, and the internal-resonance ratio
    omega_2 / (2 omega_1), at ``n`` points clustered toward both ends.

    ``model``: a `LumpedMirror` (the lumped frequencies (7.8) on the exact statics) or a
    `GalerkinMirror` (the ROM's two lowest frequencies on its own branch)."""
    require_x64("mirror.frequency_curve")
    _check_design_model(model, "frequency_curve")
    _check_int("n", n, 2, 100_000)
    return _curve_jit(model, _arrays(model.params), n)


@eqx.filter_jit
def _curve_jit(model, params, n):
    return _curve(model, params, n)


def min_frequency_ratio(model: AbstractMirrorModel, n: int = _N_GRID):
    """min over [0, V_p) of omega_2 / (2 omega_1) of ``model`` (differentiable)."""
    return jnp.min(frequency_curve(model, n).ratio)


# --------------------------------------------------------------------- optimization
class MirrorDesign(eqx.Module):
    """Outcome of a redesign for one margin (`optimize_design`).

    - `params`: the designed `MirrorParams`; `model`: the model of the run for them
      (``model.with_params(params)``); `variables` {name: value (SI: m for l, w, h)};
    - `pull_in_voltage` [V]; `pull_in_theta` [1] (`pull_in_angle_rad` [rad]);
      `min_ratio` min omega_2/(2 omega_1) over [0, V_p); `margin`; `feasible`
      (min_ratio >= 1 + margin - 1e-3);
    - `history`: per-step arrays (loss, V_p [V], min_ratio and each variable [SI]);
      `iterations`; `message` (why the run stopped).
    """

    params: MirrorParams
    model: AbstractMirrorModel
    variables: dict
    pull_in_voltage: float
    pull_in_theta: float
    min_ratio: float
    margin: float
    feasible: bool
    history: dict
    iterations: int
    message: str

    @property
    def pull_in_angle_rad(self) -> float:
        """Pull-in tilt [rad] of the design (theta_cr theta_p)."""
        return float(self.params.theta_cr) * self.pull_in_theta

    def __repr__(self) -> str:
        var = ", ".join(f"{k}={v * VARIABLES[k][2]:.5g} {VARIABLES[k][3]}"
                        for k, v in self.variables.items())
        return (f"MirrorDesign(margin={self.margin:.4g}, V_p={self.pull_in_voltage:.6g} V, "
                f"min omega_2/(2 omega_1)={self.min_ratio:.5g}, feasible={self.feasible}, "
                f"{var}, {type(self.model).__name__}, {self.iterations} steps)")


def _check_vary(vary):
    bad = [v for v in vary if v not in VARIABLES]
    if bad or not vary:
        raise ValueError(f"vary = {list(vary)}: valid design variables are "
                         f"{', '.join(VARIABLES)} (at least one)")


def _check_margins(margins, base: MirrorParams, vary, bounds):
    m = np.asarray(margins, float)
    if not np.all(np.isfinite(m)) or np.any(m <= -1):
        raise ValueError(f"margin = {m} is invalid: omega_2/(2 omega_1) >= 1 + margin needs "
                         "margin > -1 (0.4: omega_2 at least 40 % above 2 omega_1)")
    # At V = 0 the ratio is mechanical, sqrt(k22 m11 / (k11 m22)) / 2, and it bounds the
    # minimum over [0, V_p) from above; its largest value over the box bounds the
    # feasible margins.
    best = -np.inf
    grids = [np.linspace(*bounds[v], 5) if v in vary else
             [float(getattr(base, VARIABLES[v][0]))] for v in ("l", "w", "h")]
    for l_ in grids[0]:
        for w_ in grids[1]:
            for h_ in grids[2]:
                p = eqx.tree_at(lambda q: (q.beam_length, q.beam_width, q.beam_thickness),
                                base, (l_, w_, h_))
                k = p.bending_stiffness * p.mirror_inertia / (
                    p.torsional_stiffness * p.mirror_mass)
                best = max(best, 0.5 * math.sqrt(float(k)))
    if np.any(m > best - 1):
        raise ValueError(
            f"margin = {m} is infeasible: with the design variables {list(vary)} in their "
            f"bounds the zero-voltage ratio omega_2/(2 omega_1) is at most {best:.4g}, so "
            f"the feasible range is margin < {best - 1:.4g}")


def _unpack(z, base, vary, bounds):
    p = base
    vals = {}
    for i, name in enumerate(vary):
        lo, hi = bounds[name]
        v = lo + (hi - lo) * jax.nn.sigmoid(z[i])
        vals[name] = v
        field = VARIABLES[name][0]
        p = eqx.tree_at(lambda q, f=field: getattr(q, f), p, v)
    return p, vals


def _pack(p, vary, bounds):
    z = []
    for name in vary:
        lo, hi = bounds[name]
        v = float(getattr(p, VARIABLES[name][0]))
        f = min(max((v - lo) / (hi - lo), 1e-3), 1 - 1e-3)
        z.append(math.log(f / (1 - f)))
    return jnp.asarray(z)


def _optimizer(lr, steps):
    # Adam's second-moment memory (b2) is shortened to ~10 steps: the first steps, far
    # from feasible, have penalty gradients ~1e3 x larger than the V_p gradient, and
    # with a long memory (b2 = 0.999, even 0.99: measured) they freeze the steps once
    # feasible, leaving the optimum short of the constraint. Cosine decay to 2 % of lr
    # settles the iterate on the constraint.
    sched = optax.cosine_decay_schedule(lr, steps, alpha=0.02)
    return optax.adam(sched, b2=0.9)


def _loss(model, z, margin, base, vary, bounds, penalty, v_ref, n):
    p, _ = _unpack(z, base, vary, bounds)
    c = _curve(model, p, n)
    viol = jax.nn.relu(1.0 + margin - jnp.min(c.ratio))
    val = c.pull_in_voltage / v_ref + penalty * viol**2
    return val, (c.pull_in_voltage, jnp.min(c.ratio), z)


def _run_scan(model, z0, margins, base, vary, bounds, steps, lr, penalty, v_ref, n):
    """One vmapped `numerics.optimize` scan over the margins (one compiled call). The
    returned iterate is the last (keep_best=False): the penalty makes early iterates
    infeasible but of lower V_p, so best-by-objective is not the design wanted."""
    opt = _optimizer(lr, steps)

    def one(m):
        r = optimize(lambda z, mm: _loss(model, z, mm, base, vary, bounds, penalty, v_ref,
                                         n), z0, m, optimizer=opt, max_steps=steps,
                     has_aux=True, keep_best=False)
        return r.params, r.aux, r.history, r.iterations, r.stop_code

    return eqx.filter_jit(jax.vmap(one))(margins)


def _run_python(model, z0, margins, base, vary, bounds, steps, lr, penalty, v_ref, n,
                progress):
    """The same iteration, one compiled step per Adam step (so that ``progress`` can
    report each step): the margins are stacked in one iterate and their losses summed.
    Adam and the schedule act elementwise, so each margin's run is the one of
    `_run_scan` (to rounding)."""
    opt = _optimizer(lr, steps)
    zs = jnp.broadcast_to(z0, (margins.shape[0],) + z0.shape)

    def total(zz, mm):
        vals, aux = jax.vmap(lambda z, m: _loss(model, z, m, base, vary, bounds, penalty,
                                                v_ref, n))(zz, mm)
        return jnp.sum(vals), (vals, aux)

    with Progress(progress, total=steps, desc="optimize_design") as bar:
        r = optimize(total, zs, margins, optimizer=opt, max_steps=steps, has_aux=True,
                     keep_best=False, loop="python",
                     callback=(lambda k, v: bar.update(1, loss=f"{v:.5g}"))
                     if bar.active else None)
    vals, aux = r.aux
    hv, ha = r.history["aux"]
    # per-margin: (params, aux, history, iterations, code) as the scan's
    hist = {"value": jnp.swapaxes(hv, 0, 1),
            "aux": jax.tree_util.tree_map(lambda a: jnp.swapaxes(a, 0, 1), ha)}
    it = jnp.broadcast_to(r.iterations, margins.shape)
    code = jnp.broadcast_to(r.stop_code, margins.shape)
    return r.params, aux, hist, it, code


def optimize_design(model: AbstractMirrorModel | None = None, margins=(0.4,), *,
                    vary: Sequence[str] = ("l", "alpha", "beta"), bounds=None,
                    steps: int = 250, learning_rate: float = 0.05, penalty: float = 1e3,
                    n_grid: int = 16, progress=False) -> list[MirrorDesign]:
    """Redesign a mirror: minimise the pull-in voltage V_p [V] subject to
    min omega_2/(2 omega_1) >= 1 + margin over [0, V_p), for each of ``margins``.

    - ``model``: the starting design as a model, ``LumpedMirror(params)`` (default: the
      Table 6.1 mirror) or a `GalerkinMirror`; its type decides which frequencies and
      pull-in are used (see `frequency_curve`).
    - ``vary``: the design variables (names of `VARIABLES`: l, alpha, beta, w, h);
      ``bounds`` overrides their default boxes ({name: (lo, hi)} in SI).
    - ``steps`` Adam steps (optax, cosine-decayed ``learning_rate``; 250 reach the 0.4
      margin from Table 6.1, 200 did not: the penalty phase first overshoots into the
      feasible set for ~150 steps), ``penalty`` on the squared constraint violation,
      ``n_grid`` branch points for the minimum (the result is checked on a finer grid by
      `evaluate_design`).
    - ``progress``: the progress convention (`jaxshape._progress`): True a bar, or a
      callable ``progress(done, total, message)``, once per step (the run is then one
      compiled step per iteration instead of one compiled scan; same designs to rounding).

    All margins run as one vmapped `jaxshape.numerics.optimize`. Returns one
    `MirrorDesign` per margin. Infeasible margins raise a `ValueError` with the range.
    """
    require_x64("mirror.optimize_design")
    check_progress(progress, "optimize_design")
    if model is None:
        model = LumpedMirror(MirrorParams.table_6_1())
    if isinstance(model, MirrorParams):
        raise TypeError("optimize_design: pass a model, e.g. LumpedMirror(params) (the "
                        "MirrorParams alone is gone: the model decides the frequencies)")
    _check_design_model(model, "optimize_design")
    if isinstance(vary, str):
        raise TypeError(f"vary = {vary!r}: pass a sequence of names, e.g. ('l', 'alpha')")
    vary = tuple(vary)
    _check_vary(vary)
    _check_int("steps", steps, 1, 100_000)
    _check_int("n_grid", n_grid, 2, 10_000)
    _check_real("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)
    _check_real("penalty", penalty, 0.0, np.inf, hi_open=True)
    base = _arrays(model.params)
    bnds = {k: VARIABLES[k][1] for k in VARIABLES}
    if bounds:
        for k, v in bounds.items():
            _check_vary([k])
            if len(v) != 2 or not (np.isfinite(v[0]) and np.isfinite(v[1]) and v[0] < v[1]):
                raise ValueError(f"bounds[{k!r}] = {v}: need finite lo < hi")
            bnds[k] = tuple(float(x) for x in v)
    if "alpha" in vary and "beta" in vary and bnds["alpha"][1] >= bnds["beta"][0]:
        raise ValueError(f"bounds alpha {bnds['alpha']} and beta {bnds['beta']} overlap: "
                         "every design in the box must have alpha < beta")
    margins = np.atleast_1d(np.asarray(margins, float))
    _check_margins(margins, base, vary, bnds)
    z0 = _pack(base, vary, bnds)
    v_ref = float(_pull_in(model, base).voltage)
    args = (model, z0, jnp.asarray(margins), base, vary, bnds, steps, learning_rate,
            penalty, v_ref, n_grid)
    if Progress(progress).active:
        z, (vp, mr, _), hist, its, codes = _run_python(*args, progress)
    else:
        z, (vp, mr, _), hist, its, codes = _run_scan(*args)
    hl, (hvp, hmr, hz) = hist["value"], hist["aux"]
    text = {0: "converged", 1: "completed the steps",
            2: "stopped: the objective or its gradient is not finite"}
    out = []
    for i, m in enumerate(margins):
        p, vals = _unpack(z[i], base, vary, bnds)
        th = float(_pull_in_theta(model, p))
        h = {"loss": np.asarray(hl[i]), "V_p": np.asarray(hvp[i]),
             "min_ratio": np.asarray(hmr[i])}
        for j, name in enumerate(vary):
            lo, hi = bnds[name]
            h[name] = np.asarray(lo + (hi - lo) * jax.nn.sigmoid(hz[i][:, j]))
        out.append(MirrorDesign(
            params=p, model=model.with_params(p),
            variables={k: float(v) for k, v in vals.items()},
            pull_in_voltage=float(vp[i]), pull_in_theta=th, min_ratio=float(mr[i]),
            margin=float(m), feasible=bool(mr[i] >= 1 + m - 1e-3), history=h,
            iterations=int(its[i]), message=text[int(codes[i])]))
    return out


def _pull_in(model, p):
    """`PullIn` of ``model`` for parameters ``p``: the exact statics (6.8) (those of the
    lumped model) or the ROM's fold system."""
    if isinstance(model, GalerkinMirror):
        from ._rom_solves import _rom_pull_in_core
        from ._static_problem import _check_ops, _finish, _raise_invalid

        params = _arrays(p)
        # concrete parameters: the callback-free (persistently cacheable) core, raised here
        check = _check_ops(True, params, model.torsion)
        out, _ = _rom_pull_in_core(params, model.torsion, model.n_bending, model.exact,
                                   check)
        if not check:
            _raise_invalid(params, out.result, "mirror.optimize_design")
        return _finish(out, out.result, "mirror.optimize_design", True)
    return exact_pull_in(p, electrostatics=model.electrostatics)


def _pull_in_theta(model, p):
    return _pull_in(model, p).theta


# ------------------------------------------------------------------ saved designs
_FORMAT = "jaxshape.mirror.design/1"


def _model_json(model) -> dict:
    q = [None if not math.isfinite(x) else x
         for x in np.ravel(np.asarray(model.quality_factor, float)).tolist()]
    if isinstance(model, GalerkinMirror):
        return dict(kind="GalerkinMirror", torsion_indices=[
            int(i) for i in np.asarray(model.torsion.index)], n_bending=model.n_bending,
            symmetric_only=model.symmetric_only, electrostatics=model.electrostatics,
            quality_factor=None if all(x is None for x in q) else q)
    return dict(kind="LumpedMirror", electrostatics=model.electrostatics, quality_factor=q)


def _model_from_json(d: dict, params: MirrorParams):
    kind = d.get("kind")
    if kind == "LumpedMirror":
        q = [math.inf if x is None else float(x) for x in d.get("quality_factor") or [None]]
        return LumpedMirror(params, q if len(q) == 2 else q[0],
                            electrostatics=d.get("electrostatics", "small-angle"))
    if kind == "GalerkinMirror":
        from ._rom import galerkin_model

        q = d.get("quality_factor")
        q = None if q is None else [math.inf if x is None else float(x) for x in q]
        idx = tuple(int(i) for i in d["torsion_indices"])
        sym = bool(d.get("symmetric_only", True))
        n_t = idx if sym and idx != tuple(range(1, 2 * len(idx), 2)) else len(idx)
        return galerkin_model(params, n_t, int(d["n_bending"]), symmetric_only=sym,
                              electrostatics=d.get("electrostatics", "small-angle"),
                              quality_factor=q)
    raise ValueError(f"model kind {kind!r}: expected 'LumpedMirror' or 'GalerkinMirror'")


def _params_dict(params: MirrorParams) -> dict:
    """Every `MirrorParams` field as a float (SI), e.g. for a parameters file."""
    import dataclasses

    return {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)}


def save_mirror_design(path, design: MirrorDesign):
    """Write ``design`` (a `MirrorDesign` from `optimize_design`) as JSON to ``path``:
    every `MirrorParams` field of the designed mirror [SI], the model (kind, basis,
    electrostatics, quality factors), the margin, the design variables and what the run
    found. `load_mirror_design` (and ``jaxshape design mirror --load FILE``) read it back.
    Returns the path."""
    import json
    from pathlib import Path

    if not isinstance(design, MirrorDesign):
        raise TypeError(f"save_mirror_design: design must be a MirrorDesign, got "
                        f"{type(design).__name__}")
    doc = dict(format=_FORMAT, params=_params_dict(design.params),
               model=_model_json(design.model), margin=design.margin,
               variables=design.variables,
               found=dict(pull_in_voltage_V=design.pull_in_voltage,
                          pull_in_theta=design.pull_in_theta, min_ratio=design.min_ratio,
                          feasible=design.feasible, iterations=design.iterations,
                          message=design.message))
    path = Path(path)
    path.write_text(json.dumps(doc, indent=2))
    return path


def evaluate_design(model: AbstractMirrorModel, margin: float = 0.4, *,
                    n_grid: int = 64) -> MirrorDesign:
    """Evaluate a mirror ``model`` as a design: its pull-in voltage [V], the minimum of
    omega_2 / (2 omega_1) over [0, V_p) on ``n_grid`` branch points, and whether it meets
    ``margin``. Returns a `MirrorDesign` with no history (``iterations`` 0)."""
    require_x64("mirror.evaluate_design")
    _check_design_model(model, "evaluate_design")
    _check_int("n_grid", n_grid, 2, 100_000)
    _check_real("margin", margin, -1.0, np.inf, lo_open=True, hi_open=True)
    p = _arrays(model.params)
    pi = _pull_in(model, p)
    mr = float(min_frequency_ratio(model, n_grid))
    return MirrorDesign(params=p, model=model, variables={
        k: float(getattr(p, f)) for k, (f, *_) in VARIABLES.items()},
        pull_in_voltage=float(pi.voltage), pull_in_theta=float(pi.theta), min_ratio=mr,
        margin=float(margin), feasible=bool(mr >= 1 + margin - 1e-3), history={},
        iterations=0, message="evaluated")


def load_mirror_design(path, *, n_grid: int = 64) -> MirrorDesign:
    """Read a design saved by `save_mirror_design` (or ``jaxshape design mirror``) and
    re-evaluate it (`evaluate_design` of the saved model and margin on ``n_grid`` branch
    points): a `MirrorDesign` whose ``variables`` are the saved design variables. Raises
    ``ValueError`` naming the file and the field when it is not such a file."""
    import json
    from pathlib import Path

    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise ValueError(f"load_mirror_design: cannot read {str(path)!r}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ValueError(f"load_mirror_design: {str(path)!r} is not a saved mirror design "
                         f"(format {doc.get('format') if isinstance(doc, dict) else None!r},"
                         f" expected {_FORMAT!r})")
    try:
        params = MirrorParams(**{k: float(v) for k, v in doc["params"].items()})
        model = _model_from_json(doc["model"], params)
        out = evaluate_design(model, float(doc["margin"]), n_grid=n_grid)
        saved = {k: float(v) for k, v in (doc.get("variables") or {}).items()}
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"load_mirror_design: {str(path)!r}: missing or invalid field: "
                         f"{exc}") from None
    return eqx.tree_at(lambda d: (d.variables, d.message), out,
                       (saved or out.variables, f"loaded from {path}"))
