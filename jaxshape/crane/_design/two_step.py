"""Two-step (DS-shaped) commands optimised through a crane model (issue 7, "beyond").

- `sway_metrics(command, params, ...)`: simulate the crane (default the four-bar DAE
  (2.1)-(2.3)) for a shaped command and measure the sway after the acceleration stage and
  the residual after the trolley stops (payload CG offset from the trolley, [m]).
- `TwoStepDesign`: the DS profile's free switching intervals and (optionally) its four step
  levels (fractions of a_max); top speed v_max, distance S and the final rest enforced
  exactly by construction; from a `DoubleStep` command.
- `optimize_shaper(...)`: minimises  J = mean_s r_s^2 / r_ref^2 + w t_end / t_ref,
  r_s the RMS residual offset over a window after the stop for each parameter sample s
  (one sample: the nominal plant; several: a robust shaper over cable-length and kbar
  samples, vmapped), through `simulate` (diffrax, piecewise, so derivatives with respect
  to a switching time are exact): Levenberg-Marquardt (optimistix; J is a sum of squares,
  forward-mode Jacobian) for the intervals, or Adam (optax, reverse mode, cosine-decayed
  rate) with the step levels projected onto [LEVEL_MIN, 1] a_max. With samples this is
  an *expected* (sample-mean) residual, not a worst case: on the 40 m transfer hoisting
  30 -> 22 m it leaves 81 / 199 / 59 mm at -10 % / nominal / +10 % (issue 20), because
  the mean of squares trades the nominal for the edges and the two-step shape has one
  residual zero per stage (no freedom to flatten the residual over a band); the
  worst-case design is `optimize_robust`.
"""

import math

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ..._progress import Progress, check_progress
from ...numerics import OptimizeResult, optimize, require_x64, sweep
from .._models import AbstractCraneModel, FourBar
from .._params import CraneParams
from .._profiles import PiecewiseConstantAcceleration
from .._shapers import (
    DoubleStep,
    HoistPlan,
    ShapedCommand,
    TrolleyLimits,
    linear_frequency,
)
from .._simulate import simulate
from .checks import check_int, check_model, check_pos


class TwoStepDesign(eqx.Module):
    """Design variables of a two-step (DS-shaped) transfer.

    `u` = (t_a1, t_c1 - t_a1, d_a1, d_c1 - d_a1) [s] (accel. stage first step and coast, the
    same for the deceleration stage). `levels` = (f_1, f_2, g_1, g_2) [1]: the four step
    accelerations as fractions of max_acceleration a (accel. stage a f_1, a f_2; decel.
    stage -a g_1, -a g_2); None means all at a (the DS shaper's levels). The second step of
    each stage lasts (v_max - a f_1 t_a1) / (a f_2) (so the top speed is v_max), and the
    coast time at v_max follows from the distance: the profile always covers S and ends at
    rest, whatever u is. The fractions are kept in [`LEVEL_MIN`, 1] by `optimize_shaper`
    (projection), so the command never exceeds the drive limit.
    """

    u: jax.Array
    levels: jax.Array | None = None

    @classmethod
    def from_command(cls, cmd: ShapedCommand, levels=None) -> "TwoStepDesign":
        z = cmd.switching_times
        lv = None if levels is None else jnp.broadcast_to(jnp.asarray(levels, float), (4,))
        return cls(jnp.stack([z[0], z[2] - z[0], z[5], z[7] - z[5]]), lv)

    def with_levels(self, levels=1.0) -> "TwoStepDesign":
        """The same design with explicit level fractions (default: all at a_max)."""
        return TwoStepDesign(self.u, jnp.broadcast_to(jnp.asarray(levels, float), (4,)))

    def profile(self, distance, limits: TrolleyLimits, start=0.0):
        a, v = limits.max_acceleration, limits.max_velocity
        S, t0 = jnp.asarray(distance, float), jnp.asarray(start, float)
        ta1, c1, da1, c2 = (jnp.abs(x) for x in self.u)  # |.|: any real u is a valid profile
        f1, f2, g1, g2 = (jnp.ones(4) if self.levels is None else self.levels) * a
        s1 = (v - f1 * ta1) / f2
        s2 = (v - g1 * da1) / g2
        acc_len = ta1 + c1 + s1
        x_acc = 0.5 * f1 * ta1**2 + f1 * ta1 * (c1 + s1) + 0.5 * f2 * s1**2
        dec_len = da1 + c2 + s2
        x_dec = v * dec_len - (0.5 * g1 * da1**2 + g1 * da1 * (c2 + s2) + 0.5 * g2 * s2**2)
        coast = (S - x_acc - x_dec) / v
        T = t0 + acc_len + coast
        times = jnp.stack([t0, t0 + ta1, t0 + ta1 + c1, t0 + acc_len,
                           T, T + da1, T + da1 + c2, T + dec_len])
        levels = jnp.stack([f1, 0 * a, f2, 0 * a, -g1, 0 * a, -g2, 0 * a])
        return PiecewiseConstantAcceleration(times, levels, start_time=t0)


LEVEL_MIN = 0.25
"""Lowest step level [fraction of a_max] that `optimize_shaper` with free levels may use
(the levels are projected onto [LEVEL_MIN, 1] after every Adam step)."""


# ------------------------------------------------------------------ metrics
def _sim(params, trolley, hoist_profile, t_end, n, rtol, model):
    ts = jnp.linspace(0.0, t_end, n)
    return simulate(model, params, trolley, hoist_profile, (0.0, t_end), saveat=ts,
                    rtol=rtol, atol=rtol, check_limits=False, throw=False)


def residual_rms(params, trolley, hoist_profile, stop, window, *, n=64, rtol=1e-8,
                 adjoint=None, model: AbstractCraneModel = FourBar()):  # noqa: B008
    """RMS of the payload's horizontal offset from the trolley [m] over
    [stop, stop + window] (n samples): a smooth residual-sway measure (sqrt 2 times it is
    the amplitude of a sinusoidal residual). ``adjoint``: passed to `simulate` (default:
    simulate's own, whose reverse mode is assembled from forward sensitivities for the few
    switching times and levels of a design). ``model``: the crane model simulated (any
    `AbstractCraneModel`, default the four-bar `FourBar`)."""
    ts = stop + jnp.linspace(0.0, window, n)
    sol = simulate(model, params, trolley, hoist_profile, (0.0, stop + window),
                   saveat=ts, rtol=rtol, atol=rtol, check_limits=False, throw=False,
                   adjoint=adjoint)
    x = sol.payload_offset[:, 0]
    return jnp.sqrt(jnp.mean(x**2))


def sway_metrics(params: CraneParams, trolley, hoist_profile, accel_end, decel_start, stop,
                 *, window=20.0, n=1200, rtol=1e-9, model: AbstractCraneModel = FourBar()):  # noqa: B008
    """Simulate the four-bar model for a command and measure (concrete values, [m]):
    max |offset| between `accel_end` and `decel_start` (sway after the acceleration
    stage), max |offset| after `stop` over `window` s (residual), the transient maximum,
    and the solution (for plots). ``model``: any `AbstractCraneModel` (default `FourBar`)."""
    check_model("sway_metrics", model)
    sol = _sim(params, trolley, hoist_profile, stop + window, n, rtol, model)
    ts = np.asarray(sol.ts)
    x = np.asarray(sol.payload_offset[:, 0])
    mid = (ts > accel_end) & (ts < decel_start)
    return dict(after_acceleration=float(np.max(np.abs(x[mid]))) if mid.any() else float("nan"),
                residual=float(np.max(np.abs(x[ts >= stop]))),
                transient=float(np.max(np.abs(x))),
                total_time=float(stop), solution=sol)


def robust_samples(params: CraneParams, cable_offsets, kbars):
    """Stacked (params, cable-length offset) samples: the outer product of `cable_offsets`
    [m] (error of the cable length the shaper assumed) and radii of gyration `kbars` [m]."""
    dl, kb = np.meshgrid(np.asarray(cable_offsets, float), np.asarray(kbars, float))
    dl, kb = dl.ravel(), kb.ravel()
    ps = jax.tree_util.tree_map(lambda x: jnp.full(dl.shape, x, dtype=float), params)
    ps = eqx.tree_at(lambda p: p.radius_of_gyration, ps, jnp.asarray(kb))
    return ps, jnp.asarray(dl)


def robust_residuals(design: "TwoStepDesign", distance, hoist: HoistPlan,
                     limits: TrolleyLimits, samples, *, start=0.0, window=14.0, n=48,
                     rtol=1e-8, mesh=None, model: AbstractCraneModel = FourBar()):  # noqa: B008
    """RMS residual sway [m] of ``design`` for every sample of ``samples`` (stacked params,
    cable offsets, from `robust_samples`) over ``window`` [s] after the stop, and the stop
    time [s]: the vmapped robust-shaper sweep that `optimize_shaper` minimises. ``mesh``
    shards it over devices and hosts (`numerics.sweep`); ``model``: any
    `AbstractCraneModel` (default `FourBar`)."""
    require_x64("crane.robust_residuals")
    ps, dls = samples
    data = (ps, dls, hoist, jnp.asarray(distance, float), limits, jnp.asarray(start, float),
            jnp.asarray(window, float))
    return _residuals(design, data, n, rtol, mesh, model)


def _shift_hoist(hoist: HoistPlan, dl):
    prof = hoist.profile
    return eqx.tree_at(lambda p: p.initial_position, prof, prof.initial_position + dl)


# ------------------------------------------------------------------ optimisation
class ShaperOptimizer(eqx.Module):
    """Options of `optimize_shaper` (checked at construction: a ValueError names the field).

    - ``method``: ``"levenberg-marquardt"`` (default when ``levels`` is False) or
      ``"adam"`` (default when ``levels`` is True);
    - ``steps``: Levenberg-Marquardt iterations (at most) or Adam steps (exactly);
    - ``learning_rate`` [s]: Adam's initial rate, cosine-decayed to 5 % of it;
    - ``levels``: also optimise the four step levels (Adam only), projected onto
      [`LEVEL_MIN`, 1] x a_max after every step;
    - ``time_weight`` [1]: w of the cost's transfer-time term;
    - ``window`` [s]: the residual window after the stop (None: two linear sway periods
      at the initial cable length); ``n``: window samples; ``rtol``: the simulations'
      tolerance (rtol = atol).
    """

    method: str | None = eqx.field(static=True)
    steps: int = eqx.field(static=True)
    learning_rate: float = eqx.field(static=True)
    levels: bool = eqx.field(static=True)
    time_weight: float = eqx.field(static=True)
    window: float | None = eqx.field(static=True)
    n: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)

    def __init__(self, method=None, *, steps=30, learning_rate=0.02, levels=False,
                 time_weight=0.02, window=None, n=48, rtol=1e-8):
        fn = "ShaperOptimizer"
        if not isinstance(levels, (bool, np.bool_)):
            raise ValueError(f"{fn}: levels = {levels!r} must be True or False")
        if method not in (None, "adam", "levenberg-marquardt"):
            raise ValueError(f"{fn}: method = {method!r}: 'adam' or 'levenberg-marquardt'")
        if levels and method not in (None, "adam"):
            raise ValueError(f"{fn}: levels=True needs method='adam' (the level bounds are "
                             "enforced by projection after each Adam step)")
        # every option checked up front (issue 17): a NaN rate or weight used to run one
        # step and return the initial design as if converged
        self.method = method
        self.levels = bool(levels)
        self.steps = check_int(fn, "steps", steps, 1)
        self.n = check_int(fn, "n", n, 2)
        self.learning_rate = check_pos(fn, "learning_rate", learning_rate)
        self.time_weight = check_pos(fn, "time_weight", time_weight)
        self.rtol = check_pos(fn, "rtol", rtol, upper=1e-2)
        self.window = None if window is None else check_pos(fn, "window", window)

    @property
    def resolved_method(self) -> str:
        """The method used: ``method``, or its default for ``levels``."""
        if self.method is not None:
            return self.method
        return "adam" if self.levels else "levenberg-marquardt"


class ShaperResult(eqx.Module):
    """What `optimize_shaper` returns.

    - ``design`` (`TwoStepDesign`) and its trolley ``profile``; ``initial``: the start;
    - ``residual_rms`` / ``initial_residual_rms``: RMS payload offset [m] per sample over
      the window after the stop, of ``design`` / ``initial``;
    - ``total_time`` [s]: when the trolley stops (t_end of the cost);
    - ``history``: per step a dict (step, loss, residual_rms_mean, residual_rms_max,
      total_time); ``method``; ``num_steps``: iterations taken;
    - ``optimization``: the driver's `jaxshape.numerics.OptimizeResult` (Adam), or None.
    """

    design: TwoStepDesign
    profile: PiecewiseConstantAcceleration
    initial: TwoStepDesign
    initial_residual_rms: np.ndarray
    residual_rms: np.ndarray
    total_time: float
    history: list
    method: str = eqx.field(static=True)
    num_steps: int = eqx.field(static=True)
    optimization: OptimizeResult | None = None

    def __repr__(self):
        mm = lambda r: np.array2string(1e3 * np.asarray(r), precision=3)  # noqa: E731
        return (f"ShaperResult(method={self.method!r}, num_steps={self.num_steps}, "
                f"total_time={self.total_time:.4f} s, residual_rms={mm(self.residual_rms)}"
                f" mm (initial {mm(self.initial_residual_rms)} mm))")


def optimize_shaper(params: CraneParams, distance, hoist: HoistPlan, limits: TrolleyLimits, *,
                    start=0.0, init: TwoStepDesign | None = None, samples=None,
                    optimizer: ShaperOptimizer = ShaperOptimizer(),  # noqa: B008
                    model: AbstractCraneModel = FourBar(),  # noqa: B008
                    mesh=None, progress=None) -> ShaperResult:
    """Optimise a two-step command by gradient through the crane simulation.

    ``distance`` [m] from ``start`` [s]; ``init``: the start design (default the DS
    shaper's, `DoubleStep`). ``samples`` = (stacked params, cable offsets) from
    `robust_samples` (vmapped expected residual), or None for the nominal plant. Cost
    (the same for both methods):

        J = mean_s (r_s / r_ref)^2 + time_weight * t_end / t_ref,

    r_s the RMS payload offset over the window after the stop for sample s, r_ref = the
    initial design's nominal residual (or 10 mm if smaller), t_ref = its transfer time.

    ``optimizer`` (`ShaperOptimizer`) chooses the method and its options:
    - ``"levenberg-marquardt"`` (default when ``levels`` is False): J is a sum of squares
      (the sampled offsets x_s(t_k) / (r_ref sqrt(N)) and sqrt(w t_end / t_ref)), minimised
      over the switching intervals with `optimistix.LevenbergMarquardt`; its Jacobian is
      forward-mode (`jax.linearize`) through diffrax (`diffrax.ForwardMode`), 4 tangents.
      At most ``steps`` iterations; never returns a design worse than the start.
    - ``"adam"`` (default when ``levels`` is True): ``steps`` optax Adam steps on J
      (reverse mode through diffrax) with a cosine-decayed learning rate (from
      ``learning_rate`` to 5 % of it; without the decay Adam oscillated and stopped far from
      the optimum), run by `jaxshape.numerics.optimize`. With ``levels=True`` the four step
      levels are free too, projected after every step onto [`LEVEL_MIN`, 1] x a_max (the
      trolley acceleration limit). The best design seen is returned.

    ``model``: the crane model simulated (any `AbstractCraneModel`, e.g. a user's own
    subclass; default the four-bar `FourBar`). ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the robust-sample sweep over devices and
    hosts; the numbers do not depend on it. ``progress``: the package convention (True: a
    bar; a callable ``progress(done, total, message)``; False/None: silent).

    Returns a `ShaperResult`.
    """
    require_x64("crane.optimize_shaper")
    fn = "optimize_shaper"
    check_model(fn, model)
    check_progress(progress, fn)
    if not isinstance(optimizer, ShaperOptimizer):
        raise TypeError(f"{fn}: optimizer must be a ShaperOptimizer, got "
                        f"{type(optimizer).__name__}")
    opt = optimizer
    method, steps, n, rtol = opt.resolved_method, opt.steps, opt.n, opt.rtol
    check_pos(fn, "distance", distance)
    check_pos(fn, "start", start, zero_ok=True)
    if samples is not None:
        _check_robust_samples(fn, params, hoist, samples)
    if init is None:
        init = TwoStepDesign.from_command(DoubleStep().command(params, distance, hoist, limits,
                                                               start=start))
    if method == "adam" and init.levels is None:
        init = init.with_levels(1.0)  # same pytree with or without free levels: one compile
    p_arr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, float), params)
    L0 = hoist.profile.initial_position
    window = opt.window
    if window is None:
        window = float(2 * 2 * np.pi / float(linear_frequency(params, float(L0))))
    if samples is None:
        samples = jax.tree_util.tree_map(lambda x: x[None], p_arr), jnp.zeros((1,))
    ps, dls = samples

    data = (ps, dls, hoist, jnp.asarray(distance, float), limits, jnp.asarray(start, float),
            jnp.asarray(window, float))
    r0, t_ref = _residuals(init, data, n, rtol, mesh, model)
    r_ref = jnp.maximum(jnp.sqrt(jnp.mean(r0**2)), 0.01)
    weights = (r_ref, t_ref, jnp.asarray(opt.time_weight, float))

    def record(k, val, r, stop):
        return dict(step=k, loss=float(val), residual_rms_mean=float(jnp.mean(r)),
                    residual_rms_max=float(jnp.max(r)), total_time=float(stop))

    def result(design, r, stop, history, nsteps, optimization=None):
        return ShaperResult(design, design.profile(distance, limits, start), init,
                            np.asarray(r0), np.asarray(r), float(stop), history, method,
                            int(nsteps), optimization)

    if method == "levenberg-marquardt":
        with Progress(progress, total=1, desc=fn) as bar:
            val0 = float(jnp.mean(r0**2) / r_ref**2 + weights[2])
            u, res, nsteps = _lm_solve(init, data, weights, n, rtol, steps, mesh, model)
            design = eqx.tree_at(lambda d: d.u, init, u)
            r, stop = _residuals(design, data, n, rtol, mesh, model)
            val = float(jnp.mean(r**2) / r_ref**2 + weights[2] * stop / t_ref)
            history = [record(0, val0, r0, t_ref), record(int(nsteps), val, r, stop)]
            bar.update(1, f"Levenberg-Marquardt: {int(nsteps)} steps ({_result_name(res)}), "
                       f"loss {val0:.4g} -> {val:.4g}, rms residual "
                       f"{1e3 * float(jnp.mean(r0)):.2f} -> {1e3 * float(jnp.mean(r)):.2f} mm, "
                       f"t_end {float(stop):.3f} s")
        if val > val0:  # never return something worse than the start
            design, r, stop = init, r0, t_ref
        return result(design, r, stop, history, nsteps)

    # cosine decay from lr0 to 0.05 lr0 over the run; the rates are tabulated (Python
    # floats, as the hand-written loop had them) and read by the step count
    lr0 = float(opt.learning_rate)
    rates = jnp.asarray([lr0 * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * k / steps)))
                         for k in range(steps)])
    adam = optax.chain(optax.scale_by_adam(), optax.scale_by_schedule(lambda c: rates[c]),
                       optax.scale(-1.0))
    if opt.levels:
        # projected step on the levels: the drive limit |a| <= a_max holds for every iterate
        def project(d):
            return TwoStepDesign(d.u, jnp.clip(d.levels, LEVEL_MIN, 1.0))
    else:
        fixed = init.levels

        def project(d):
            return TwoStepDesign(d.u, fixed)

    with Progress(progress, total=steps, desc=fn) as bar:
        def report(k, v):
            bar.update(1, loss=f"{v:.4g}")

        out = optimize(None, init, (data, weights, n, rtol, mesh, model), optimizer=adam,
                       max_steps=steps, projection=project, has_aux=True,
                       value_and_grad=_shaper_value_and_grad, loop="python",
                       callback=report if bar.active else None)
    vals, (rs, stops) = np.asarray(out.history["value"]), out.history["aux"]
    history = [record(k, vals[k], rs[k], stops[k]) for k in range(len(vals))]
    r, stop = out.aux
    return result(out.params, r, stop, history, int(out.iterations), out)


def _check_robust_samples(fn, params, hoist, samples):
    """samples = (stacked CraneParams, cable offsets [m]) as `robust_samples` builds them."""
    try:
        ps, dls = samples
    except (TypeError, ValueError):
        raise ValueError(f"{fn}: samples must be (stacked params, cable offsets) from "
                         "robust_samples, or None") from None
    if not isinstance(ps, CraneParams):
        raise ValueError(f"{fn}: samples[0] must be stacked CraneParams (robust_samples), "
                         f"got {type(ps).__name__}")
    d = np.asarray(dls, float)
    if d.ndim != 1 or d.size == 0 or not np.all(np.isfinite(d)):
        raise ValueError(f"{fn}: samples[1] (cable offsets) = {dls!r} must be a non-empty "
                         "1-D array of finite lengths [m]")
    for leaf in jax.tree_util.tree_leaves(ps):
        if np.shape(leaf)[:1] != d.shape:
            raise ValueError(f"{fn}: samples: {d.size} cable offsets but stacked params of "
                             f"leading size {np.shape(leaf)[:1]}; build both with "
                             "robust_samples")
    L0 = float(hoist.profile.initial_position)
    lo = float(params.min_cable_length)
    if np.any(L0 + d <= lo):
        raise ValueError(f"{fn}: samples: cable offsets {d.tolist()} m make the cable length "
                         f"{L0:g} + offset too short (valid: > {lo:g} m)")


def _result_name(result):
    msg = optx.RESULTS[result]
    return "converged" if not msg else msg.split(".")[0].lower()


# Module-level (not closures) so that repeated optimisations share one compilation.
def _offsets(design, data, n, rtol, adjoint, mesh, model):
    """Payload offsets x_s(t_k) [m] at n times over the window after the stop, per sample."""
    ps, dls, hoist, distance, limits, start, window = data
    prof = design.profile(distance, limits, start)
    stop = prof.switch_times[-1]
    ts = stop + jnp.linspace(0.0, 1.0, n) * window

    def one(p, dl):
        sol = simulate(model, p, prof, _shift_hoist(hoist, dl), (0.0, stop + window),
                       saveat=ts, rtol=rtol, atol=rtol, check_limits=False, throw=False,
                       adjoint=adjoint)
        return sol.payload_offset[:, 0]

    # the robust-sample sweep: vmap, or sharded over `mesh` (GSPMD, `numerics.sweep`)
    return sweep(lambda s: one(*s), (ps, dls), mesh=mesh), stop


def _residuals_impl(design, data, n, rtol, mesh, model):
    x, stop = _offsets(design, data, n, rtol, None, mesh, model)
    return jnp.sqrt(jnp.mean(x**2, axis=1)), stop


_residuals = eqx.filter_jit(_residuals_impl)


@eqx.filter_jit
def _lm_solve(init, data, weights, n, rtol, steps, mesh, model):
    r_ref, t_ref, w = weights

    def fn(u, args):
        x, stop = _offsets(eqx.tree_at(lambda d: d.u, init, u), data, n, rtol,
                           diffrax.ForwardMode(), mesh, model)
        return jnp.concatenate([x.ravel() / (r_ref * jnp.sqrt(x.size)),
                                jnp.sqrt(w * stop / t_ref)[None]])

    # u in seconds: stop when the step is below 1e-5 s / the cost stalls at 1e-6 relative
    solver = optx.LevenbergMarquardt(rtol=1e-6, atol=1e-5)
    sol = optx.least_squares(fn, solver, init.u, max_steps=steps, throw=False)
    return sol.value, sol.result, sol.stats["num_steps"]


def _loss(design, data, weights, n, rtol, mesh, model):
    r_ref, t_ref, w = weights
    r, stop = _residuals_impl(design, data, n, rtol, mesh, model)
    return jnp.mean(r**2) / r_ref**2 + w * stop / t_ref, (r, stop)


def _shaper_value_and_grad(design, args):
    """((J, (r, t_end)), dJ/d design): the Adam objective and its gradient (reverse mode
    through diffrax), for `numerics.optimize`; module-level so that repeated optimisations
    share one compilation."""
    data, weights, n, rtol, mesh, model = args
    return jax.value_and_grad(_loss, has_aux=True)(design, data, weights, n, rtol, mesh,
                                                   model)
