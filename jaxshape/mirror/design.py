"""Gradient redesign of the micromirror's beams and electrodes (beyond Section 9.3).

Section 9.3 avoids the two-to-one internal resonance omega_2 ~ 2 omega_1 by hand:
shorten the beams (l = 65 -> 45 um) and enlarge the electrodes (alpha, beta = 0.06, 0.84
-> 0.2, 1.0) to win back the pull-in voltage. Here the same trade is an optimization:

    minimise   V_p(l, alpha, beta [, w, h])
    subject to min_{0 <= V < V_p} omega_2(V) / (2 omega_1(V)) >= 1 + margin
               and bounds on the design variables,

solved with optax (Adam, cosine-decayed step) on bounded variables (logistic maps
onto the box) and a quadratic penalty on the constraint. ``margin = 0.4`` is the text's "omega_2 at least
40 % larger than 2 omega_1".

The frequencies come from the lumped model (7.8) linearised about the exact static
equilibrium (6.8). The stable branch [0, V_p) is sampled in its branch coordinate
r = beta theta / (1 - u) in (0, r_p) (the statics docstring): for each r one scalar
Newton solve for u (implicit gradients), so no solve in V is needed and the grid ends
exactly at pull-in. V_p is `exact_pull_in` (fold system, implicit gradients). The
gradients of V_p and of the frequencies are therefore those of implicit
differentiation of the pull-in and equilibrium solves (the 2 x 2 symmetric
eigenproblem is differentiated by `jnp.linalg.eigh`'s rule; its two eigenvalues are
well separated on a feasible design).

The Pareto front margin vs V_p is ONE vmapped optimization over the margins.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import NamedTuple, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..numerics import newton_solve, require_x64, sweep
from . import electrostatics as es
from .lumped import LumpedMirror
from ._static_problem import _arrays, _check_int, _check_real
from .params import MirrorParams
from .statics import exact_pull_in

#: Design variables: MirrorParams field, symbol, default bounds (SI), unit scale for print.
VARIABLES = {
    "l": ("beam_length", (30e-6, 90e-6), 1e6, "um"),
    "alpha": ("alpha", (0.0, 0.45), 1.0, "1"),
    "beta": ("beta", (0.55, 1.0), 1.0, "1"),
    "w": ("beam_width", (1.0e-6, 3.0e-6), 1e6, "um"),
    "h": ("beam_thickness", (1.0e-6, 3.0e-6), 1e6, "um"),
}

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


class FrequencyCurve(NamedTuple):
    """omega_1, omega_2 [1/T] and Hz along the stable branch; ratio = omega_2/(2 omega_1)."""

    voltage: jax.Array
    theta: jax.Array
    omega: jax.Array
    hertz: jax.Array
    ratio: jax.Array
    pull_in_voltage: jax.Array
    pull_in_theta: jax.Array


def _curve(params, n: int = _N_GRID) -> FrequencyCurve:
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


def frequency_curve(params: MirrorParams, n: int = _N_GRID) -> FrequencyCurve:
    """First two natural frequencies of the lumped model along [0, V_p) (Figs 9.11, 9.13)
    and the internal-resonance ratio omega_2 / (2 omega_1)."""
    require_x64("mirror.design.frequency_curve")
    _check_int("n", n, 2, 100_000)
    return eqx.filter_jit(_curve)(_arrays(params), n)


def min_frequency_ratio(params: MirrorParams, n: int = _N_GRID):
    """min over [0, V_p) of omega_2 / (2 omega_1) (differentiable)."""
    return jnp.min(frequency_curve(params, n).ratio)


# --------------------------------------------------------------------- optimization
class DesignResult(NamedTuple):
    """Outcome of a redesign (one margin).

    `variables` {name: value (SI)}; `pull_in_voltage` [V]; `pull_in_theta` [1];
    `min_ratio` min omega_2/(2 omega_1) over [0, V_p); `margin`; `feasible`
    (min_ratio >= 1 + margin - 1e-3); `history` dict of per-step arrays (loss, V_p,
    min_ratio and each variable).
    """

    variables: dict
    pull_in_voltage: float
    pull_in_theta: float
    min_ratio: float
    margin: float
    feasible: bool
    history: dict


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


def _optimize_core(z0, margin, base, vary, bounds, steps, lr, penalty, v_ref, n):
    # Adam's second-moment memory (b2) is shortened to ~10 steps: the first steps, far
    # from feasible, have penalty gradients ~1e3 x larger than the V_p gradient, and
    # with a long memory (b2 = 0.999, even 0.99: measured) they freeze the steps once
    # feasible, leaving the optimum short of the constraint. Cosine decay to 2 % of lr
    # settles the iterate on the constraint.
    sched = optax.cosine_decay_schedule(lr, steps, alpha=0.02)
    opt = optax.adam(sched, b2=0.9)

    def loss(z):
        p, _ = _unpack(z, base, vary, bounds)
        c = _curve(p, n)
        viol = jax.nn.relu(1.0 + margin - jnp.min(c.ratio))
        return c.pull_in_voltage / v_ref + penalty * viol**2, (c.pull_in_voltage,
                                                               jnp.min(c.ratio))

    def step(carry, _):
        z, s = carry
        (val, (vp, mr)), g = jax.value_and_grad(loss, has_aux=True)(z)
        upd, s = opt.update(g, s, z)
        return (optax.apply_updates(z, upd), s), (val, vp, mr, z)

    (z, _), hist = jax.lax.scan(step, (z0, opt.init(z0)), None, length=steps)
    _, (vp, mr) = loss(z)
    return z, vp, mr, hist


def optimize_design(params: MirrorParams | None = None, margins=(0.4,), *,
                    vary: Sequence[str] = ("l", "alpha", "beta"), bounds=None,
                    steps: int = 200, learning_rate: float = 0.05, penalty: float = 1e3,
                    n_grid: int = _N_GRID) -> list[DesignResult]:
    """Minimise V_p subject to min omega_2/(2 omega_1) >= 1 + margin over [0, V_p), for
    each margin (one vmapped optax run over the margins). Start: ``params`` (default
    Table 6.1, the original design). ``bounds`` overrides `VARIABLES`' default boxes
    ({name: (lo, hi)} in SI). Infeasible margins raise a `ValueError` with the range."""
    require_x64("mirror.design.optimize_design")
    if isinstance(vary, str):
        raise TypeError(f"vary = {vary!r}: pass a sequence of names, e.g. ('l', 'alpha')")
    vary = tuple(vary)
    _check_vary(vary)
    _check_int("steps", steps, 1, 100_000)
    _check_int("n_grid", n_grid, 2, 10_000)
    _check_real("learning_rate", learning_rate, 0.0, 10.0, lo_open=True)
    _check_real("penalty", penalty, 0.0, np.inf, hi_open=True)
    base = _arrays(MirrorParams.table_6_1() if params is None else params)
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
    v_ref = float(exact_pull_in(base).voltage)
    core = eqx.filter_jit(lambda m: jax.vmap(
        lambda mm: _optimize_core(z0, mm, base, vary, bnds, steps, learning_rate, penalty,
                                  v_ref, n_grid))(m))
    z, vp, mr, hist = core(jnp.asarray(margins))
    out = []
    for i, m in enumerate(margins):
        p, vals = _unpack(z[i], base, vary, bnds)
        th = float(exact_pull_in(p).theta)
        hz = hist[3][i]
        h = {"loss": np.asarray(hist[0][i]), "V_p": np.asarray(hist[1][i]),
             "min_ratio": np.asarray(hist[2][i])}
        for j, name in enumerate(vary):
            lo, hi = bnds[name]
            h[name] = np.asarray(lo + (hi - lo) * jax.nn.sigmoid(hz[:, j]))
        out.append(DesignResult({k: float(v) for k, v in vals.items()}, float(vp[i]), th,
                                float(mr[i]), float(m), bool(mr[i] >= 1 + m - 1e-3), h))
    return out


def design_params(base: MirrorParams, result: DesignResult) -> MirrorParams:
    """`MirrorParams` of a `DesignResult`."""
    p = base
    for name, v in result.variables.items():
        p = eqx.tree_at(lambda q, f=VARIABLES[name][0]: getattr(q, f), p, v)
    return p


# ---------------------------------------------------------------------------- CLI
def cli_main(argv: list[str] | None = None) -> int:
    """``jaxshape design mirror --margin 0.4 [--vary l,alpha,beta] [--out DIR]``."""
    ap = argparse.ArgumentParser(prog="jaxshape design mirror",
                                 description="Gradient redesign of the micromirror: minimise "
                                 "V_p with omega_2/(2 omega_1) >= 1 + margin over [0, V_p).")
    ap.add_argument("--margin", type=float, default=0.4)
    ap.add_argument("--vary", default="l,alpha,beta",
                    help=f"comma-separated subset of {','.join(VARIABLES)}")
    # 250 steps from the original design reach the 0.4 margin (the penalty phase first
    # overshoots into the feasible set for ~150 steps); 200 did not (measured).
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--grid", type=int, default=16,
                    help="points on the stable branch [0, V_p) for min omega_2/(2 omega_1)")
    ap.add_argument("--lr", type=float, default=0.05)
    ap.add_argument("--pareto", default="",
                    help="comma-separated margins for the Pareto front (one vmapped run)")
    ap.add_argument("--out", default="mirror_design")
    a = ap.parse_args(argv)
    vary = [v.strip() for v in a.vary.split(",") if v.strip()]
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    margins = [a.margin] + ([float(x) for x in a.pareto.split(",")] if a.pareto else [])
    base = MirrorParams.table_6_1()
    if a.steps < 1 or a.grid < 4:
        print(f"error: --steps = {a.steps} must be >= 1 and --grid = {a.grid} >= 4",
              file=sys.stderr)
        return 2
    print(f"jaxshape design mirror: vary {vary}, margins {margins}, {a.steps} Adam steps, "
          f"{a.grid}-point branch grid (compiling...)", flush=True)
    import time

    t0 = time.perf_counter()
    try:
        res = optimize_design(base, margins, vary=vary, steps=a.steps,
                              learning_rate=a.lr, n_grid=a.grid)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"optimized in {time.perf_counter() - t0:.1f} s (compile included)", flush=True)
    for r in res:
        print(f"  margin {r.margin:.3f}: V_p = {r.pull_in_voltage:.4f} V, min ratio "
              f"{r.min_ratio:.4f}, feasible {r.feasible}, " +
              ", ".join(f"{k} = {v * VARIABLES[k][2]:.4g} {VARIABLES[k][3]}"
                        for k, v in r.variables.items()), flush=True)
    from ..report import figure_style

    plt = figure_style()
    r0 = res[0]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].plot(r0.history["V_p"], label="V_p")
    ax[0].set_xlabel("Adam step")
    ax[0].set_ylabel("pull-in voltage V_p [V]")
    ax2 = ax[0].twinx()
    ax2.plot(r0.history["min_ratio"], "C1", label="min omega_2/(2 omega_1)")
    ax2.axhline(1 + r0.margin, color="C1", ls=":", label="1 + margin")
    ax2.set_ylabel("min omega_2/(2 omega_1) [1]")
    ax[0].legend(loc="upper left")
    ax2.legend(loc="upper right")
    for k in r0.variables:
        lo, hi = VARIABLES[k][1]
        ax[1].plot((r0.history[k] - lo) / (hi - lo), label=f"{k} (fraction of its box)")
    ax[1].set_xlabel("Adam step")
    ax[1].set_ylabel("design variable, (x - lo)/(hi - lo) [1]")
    ax[1].legend()
    fig.savefig(out / "design_history.png", dpi=120, bbox_inches="tight")
    if len(res) > 1:
        fig, ax = plt.subplots(figsize=(5, 3.8))
        ms = [r.margin for r in res]
        vs = [r.pull_in_voltage for r in res]
        order = np.argsort(ms)
        ax.plot(np.array(ms)[order], np.array(vs)[order], "o-", label="gradient optimum")
        ax.set_xlabel("required margin: min omega_2/(2 omega_1) - 1 [1]")
        ax.set_ylabel("pull-in voltage V_p [V]")
        ax.legend()
        fig.savefig(out / "pareto.png", dpi=120, bbox_inches="tight")
    summary = [dict(margin=r.margin, pull_in_voltage_V=r.pull_in_voltage,
                    pull_in_theta=r.pull_in_theta, min_ratio=r.min_ratio,
                    feasible=r.feasible, variables_SI=r.variables,
                    final_loss=float(r.history["loss"][-1])) for r in res]
    (out / "summary.json").write_text(json.dumps(dict(vary=vary, steps=a.steps, grid=a.grid,
                                                      results=summary), indent=2))
    print(f"wrote {out / 'summary.json'} and PNGs", flush=True)
    return 0
