"""Gradient design of crane shapers through the full four-bar model (issue 7, "beyond").

- `sway_metrics(command, params, ...)`: simulate the four-bar DAE (2.1)-(2.3) for a shaped
  command and measure the sway after the acceleration stage and the residual after the
  trolley stops (payload CG offset from the trolley, [m]).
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
  residual zero per stage (no freedom to flatten the residual over a band).
- Robust designs that meet a criterion (issue 20): `uncertainty_samples` (cable-length
  error, kbar, payload mass), `residual_after_stop` (the criterion's metric: max |sway|
  over [t_stop + settle, t_stop + settle + W]), `MultiPulseDesign` (full-drive pulses,
  K per stage), `smooth_max`, `robust_objective` and `optimize_robust`: the fastest
  command whose worst case over the samples meets the criterion (Adam on the move time
  with the log-sum-exp worst case as a penalised constraint, through vmapped four-bar
  simulations, started from `robust_initial_design`, a linear-model design).
- `CraneDesign`, `save_design`, `load_design`: a designed transfer as JSON.
- The command line ``jaxshape design crane`` lives in `jaxshape.cli.design_crane`.
"""

import dataclasses
import json
import math
from pathlib import Path

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from ..numerics import require_x64, sweep
from .models import AbstractCraneModel, FourBar
from .params import CraneParams
from .profiles import PiecewiseConstantAcceleration
from .shapers import (DoubleStep, HoistPlan, ShapedCommand, TrolleyLimits, linear_frequency,
                      rigid_body_command)
from .simulate import simulate

__all__ = ["TwoStepDesign", "sway_metrics", "residual_rms", "optimize_shaper",
           "robust_samples", "MultiPulseDesign", "UncertaintySamples",
           "uncertainty_samples", "residual_after_stop", "default_window", "optimize_robust",
           "robust_objective", "robust_initial_design", "smooth_max", "CraneDesign",
           "save_design", "load_design"]


# ------------------------------------------------------------------ parametrisation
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


LEVEL_MIN = 0.25  # lowest step level [fraction of a_max] the level optimisation may use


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
    _check_model("sway_metrics", model)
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
    require_x64("crane.design.robust_residuals")
    ps, dls = samples
    data = (ps, dls, hoist, jnp.asarray(distance, float), limits, jnp.asarray(start, float),
            jnp.asarray(window, float))
    return _residuals(design, data, n, rtol, mesh, model)


def _shift_hoist(hoist: HoistPlan, dl):
    prof = hoist.profile
    return eqx.tree_at(lambda p: p.initial_position, prof, prof.initial_position + dl)


# ------------------------------------------------------------------ optimisation
def optimize_shaper(params: CraneParams, distance, hoist: HoistPlan, limits: TrolleyLimits, *,
                    start=0.0, init: TwoStepDesign | None = None, samples=None,
                    time_weight=0.02, steps=30, learning_rate=0.02, window=None, n=48,
                    rtol=1e-8, progress=None, method=None, levels=False, mesh=None,
                    model: AbstractCraneModel = FourBar()):  # noqa: B008
    """Optimise a two-step command by gradient through the four-bar simulation.

    ``samples`` = (stacked params, cable offsets) from `robust_samples` (vmapped expected
    residual), or None for the nominal plant. Cost (the same for both methods):

        J = mean_s (r_s / r_ref)^2 + time_weight * t_end / t_ref,

    r_s the RMS payload offset over the window after the stop for sample s, r_ref = the
    initial design's nominal residual (or 10 mm if smaller), t_ref = its transfer time.

    ``method``:
    - ``"levenberg-marquardt"`` (default when ``levels`` is False): J is a sum of squares
      (the sampled offsets x_s(t_k) / (r_ref sqrt(N)) and sqrt(w t_end / t_ref)), minimised
      over the switching intervals with `optimistix.LevenbergMarquardt`; its Jacobian is
      forward-mode (`jax.linearize`) through diffrax (`diffrax.ForwardMode`), 4 tangents.
      At most ``steps`` iterations.
    - ``"adam"`` (default when ``levels`` is True): ``steps`` optax Adam steps on J
      (reverse mode through diffrax) with a cosine-decayed learning rate (from
      ``learning_rate`` to 5 % of it; without the decay Adam oscillated and stopped far from
      the optimum). With ``levels=True`` the four step levels are free too, projected after
      every step onto [`LEVEL_MIN`, 1] x a_max (the trolley acceleration limit). The best
      design seen is returned.

    ``mesh`` (a `jax.sharding.Mesh`, e.g. `jaxshape.numerics.batch_mesh()`) shards the
    robust-sample sweep over devices and hosts; the numbers do not depend on it.
    ``model``: the crane model simulated (any `AbstractCraneModel`, e.g. a user's own
    subclass; default the four-bar `FourBar`).

    Returns dict: design (TwoStepDesign), profile, initial, initial_residual_rms,
    residual_rms (per sample, [m]), total_time [s], history, method, num_steps.
    """
    require_x64("crane.design.optimize_shaper")
    fn = "optimize_shaper"
    _check_model(fn, model)
    if not isinstance(levels, (bool, np.bool_)):
        raise ValueError(f"{fn}: levels = {levels!r} must be True or False")
    method = ("adam" if levels else "levenberg-marquardt") if method is None else method
    if method not in ("adam", "levenberg-marquardt"):
        raise ValueError(f"optimize_shaper: method = {method!r}: 'adam' or "
                         "'levenberg-marquardt'")
    if levels and method != "adam":
        raise ValueError("optimize_shaper: levels=True needs method='adam' (the level bounds "
                         "are enforced by projection after each Adam step)")
    # every option checked up front (issue 17): a NaN rate or weight used to run one step
    # and return the initial design as if converged
    steps = _check_int(fn, "steps", steps, 1)
    n = _check_int(fn, "n", n, 2)
    learning_rate = _check_pos(fn, "learning_rate", learning_rate)
    time_weight = _check_pos(fn, "time_weight", time_weight)
    rtol = _check_pos(fn, "rtol", rtol, upper=1e-2)
    _check_pos(fn, "distance", distance)
    _check_pos(fn, "start", start, zero_ok=True)
    if window is not None:
        window = _check_pos(fn, "window", window)
    if samples is not None:
        _check_robust_samples(fn, params, hoist, samples)
    if init is None:
        init = TwoStepDesign.from_command(DoubleStep().command(params, distance, hoist, limits,
                                                               start=start))
    if method == "adam" and init.levels is None:
        init = init.with_levels(1.0)  # same pytree with or without free levels: one compile
    p_arr = jax.tree_util.tree_map(lambda x: jnp.asarray(x, float), params)
    L0 = hoist.profile.initial_position
    if window is None:
        window = float(2 * 2 * np.pi / float(linear_frequency(params, float(L0))))
    if samples is None:
        samples = jax.tree_util.tree_map(lambda x: x[None], p_arr), jnp.zeros((1,))
    ps, dls = samples

    data = (ps, dls, hoist, jnp.asarray(distance, float), limits, jnp.asarray(start, float),
            jnp.asarray(window, float))
    r0, t_ref = _residuals(init, data, n, rtol, mesh, model)
    r_ref = jnp.maximum(jnp.sqrt(jnp.mean(r0**2)), 0.01)
    weights = (r_ref, t_ref, jnp.asarray(time_weight, float))

    def record(k, val, r, stop):
        return dict(step=k, loss=float(val), residual_rms_mean=float(jnp.mean(r)),
                    residual_rms_max=float(jnp.max(r)), total_time=float(stop))

    if method == "levenberg-marquardt":
        val0 = float(jnp.mean(r0**2) / r_ref**2 + weights[2])
        u, result, nsteps = _lm_solve(init, data, weights, n, rtol, steps, mesh, model)
        design = eqx.tree_at(lambda d: d.u, init, u)
        r, stop = _residuals(design, data, n, rtol, mesh, model)
        val = float(jnp.mean(r**2) / r_ref**2 + weights[2] * stop / t_ref)
        history = [record(0, val0, r0, t_ref), record(int(nsteps), val, r, stop)]
        if progress is not None:
            progress(f"Levenberg-Marquardt: {int(nsteps)} steps ({_result_name(result)}), loss "
                     f"{val0:.4g} -> {val:.4g}, rms residual {1e3 * float(jnp.mean(r0)):.2f} "
                     f"-> {1e3 * float(jnp.mean(r)):.2f} mm, t_end {float(stop):.3f} s")
        if val > val0:  # never return something worse than the start
            design, r, stop = init, r0, t_ref
        return dict(design=design, profile=design.profile(distance, limits, start),
                    initial=init, initial_residual_rms=np.asarray(r0),
                    residual_rms=np.asarray(r), total_time=float(stop), history=history,
                    method=method, num_steps=int(nsteps))

    free = jnp.asarray(1.0 if levels else 0.0)
    lr0 = float(learning_rate)
    state = optax.scale_by_adam().init(init)
    design = init
    best = (np.inf, init, None, None)
    history = []
    for k in range(steps):
        # cosine decay from lr0 to 0.05 lr0 over the run
        lr = jnp.asarray(lr0 * (0.05 + 0.95 * 0.5 * (1 + math.cos(math.pi * k / steps))))
        new, state, val, r, stop = _step(design, state, lr, free, data, weights, n, rtol,
                                         mesh, model)
        val = float(val)
        history.append(record(k, val, r, stop))
        if val < best[0]:
            best = (val, design, r, stop)
        if progress is not None and (k % 10 == 0 or k == steps - 1):
            progress(f"step {k}: loss {val:.4g}, rms residual {1e3 * float(jnp.mean(r)):.2f} "
                     f"mm, t_end {float(stop):.3f} s")
        design = new
    _, bdesign, br, bstop = best
    return dict(design=bdesign, profile=bdesign.profile(distance, limits, start),
                initial=init, initial_residual_rms=np.asarray(r0),
                residual_rms=np.asarray(br), total_time=float(bstop), history=history,
                method=method, num_steps=steps)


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


@eqx.filter_jit
def _step(design, state, lr, free, data, weights, n, rtol, mesh, model):
    (val, (r, stop)), g = jax.value_and_grad(_loss, has_aux=True)(design, data, weights, n,
                                                                  rtol, mesh, model)
    upd, state = optax.scale_by_adam().update(g, state, design)
    new_u = design.u - lr * upd.u
    # projected step on the levels: the drive limit |a| <= a_max holds for every iterate
    new_lv = jnp.clip(design.levels - free * lr * upd.levels, LEVEL_MIN, 1.0)
    return TwoStepDesign(new_u, new_lv), state, val, r, stop


# ================================================================== robust designs (issue 20)
class MultiPulseDesign(eqx.Module):
    """A transfer command made of full-drive acceleration pulses (issue 20's robust design).

    The acceleration stage is ``K = len(acc_widths)`` pulses at +a_max with coasts
    between them, the deceleration stage K pulses at -a_max; each stage changes the speed
    by v_max, so the pulse widths of a stage sum to v_max / a_max [s]:

        width_i = (v_max / a_max) |acc_widths_i| / sum_j |acc_widths_j|   (any real values),
        gap_i = |acc_gaps_i| [s] (coast between pulse i and i + 1),

    and the same for the deceleration stage. The deceleration stage starts at
    T_d = t0 + S / v_max + c_a - c_d (c_a, c_d: the width-weighted mean pulse times of the
    stages, from their starts), which makes the trolley travel exactly S and stop at rest
    for every value of the design variables. Where the stages overlap their accelerations
    add (+a and -a give 0), so |f''| <= a_max and |f'| <= v_max always hold.

    K = 2 with zero gaps is the rigid-body command's shape split in two; K = 3 with widths
    in the ratio 1:2:1 and centres half a period apart is the ZVD shaper in pulse form
    (`from_impulses`), which is where the robust optimisation starts. The move time is
    ``profile(...).switch_times[-1]``.
    """

    acc_widths: jax.Array
    acc_gaps: jax.Array
    dec_widths: jax.Array
    dec_gaps: jax.Array

    def __init__(self, acc_widths, acc_gaps, dec_widths, dec_gaps):
        self.acc_widths = jnp.asarray(acc_widths, float)
        self.acc_gaps = jnp.asarray(acc_gaps, float)
        self.dec_widths = jnp.asarray(dec_widths, float)
        self.dec_gaps = jnp.asarray(dec_gaps, float)

    def __check_init__(self):
        for w, g, what in ((self.acc_widths, self.acc_gaps, "acc"),
                           (self.dec_widths, self.dec_gaps, "dec")):
            if w.ndim != 1 or w.shape[0] < 1 or g.shape != (w.shape[0] - 1,):
                raise ValueError(f"MultiPulseDesign: {what}_widths has shape {w.shape} and "
                                 f"{what}_gaps {g.shape}: need K >= 1 widths and K - 1 gaps")

    @classmethod
    def from_impulses(cls, amplitudes, acc_times, dec_times, limits: TrolleyLimits):
        """Pulses whose areas are the impulse ``amplitudes`` (summing to 1) centred at the
        impulse times [s] (one set per stage, from 0): an impulse shaper in pulse form.
        Gaps that would be negative (pulses wider than the impulse spacing) are 0."""
        A = jnp.asarray(amplitudes, float)
        tv = limits.max_velocity / limits.max_acceleration
        w = tv * A / jnp.sum(A)

        def gaps(t):
            t = jnp.asarray(t, float)
            return jnp.maximum(jnp.diff(t) - 0.5 * (w[1:] + w[:-1]), 0.0)

        return cls(A, gaps(acc_times), A, gaps(dec_times))

    @property
    def pulses(self) -> int:
        """K, the number of pulses per stage."""
        return int(self.acc_widths.shape[0])

    def profile(self, distance, limits: TrolleyLimits, start=0.0):
        """The trolley acceleration profile [m/s^2] (`PiecewiseConstantAcceleration`)."""
        a, v = limits.max_acceleration, limits.max_velocity
        S, t0 = jnp.asarray(distance, float), jnp.asarray(start, float)
        tv = v / a

        def stage(wr, gr):
            wr = jnp.abs(wr)
            w = tv * wr / jnp.sum(wr)
            s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(w[:-1] + jnp.abs(gr))])
            return s, s + w, jnp.sum(w * (s + 0.5 * w)) / tv

        sa, ea, ca = stage(self.acc_widths, self.acc_gaps)
        sd, ed, cd = stage(self.dec_widths, self.dec_gaps)
        td = t0 + S / v + ca - cd
        k = sa.shape[0]
        times = jnp.concatenate([t0 + sa, t0 + ea, td + sd, td + ed])
        one = jnp.ones(k)
        jumps = jnp.concatenate([a * one, -a * one, -a * one, a * one])
        order = jnp.argsort(times)
        # t0 first (the first accel pulse starts there unless a deceleration pulse precedes
        # it, which would need S < 0)
        return PiecewiseConstantAcceleration(times[order], jnp.cumsum(jumps[order]),
                                             start_time=jnp.minimum(t0, jnp.min(times)))


def smooth_max(values, temperature):
    """Smooth maximum of |values| [their unit]: tau log sum_i (e^{v_i/tau} + e^{-v_i/tau}).

    An upper bound of max_i |v_i| that exceeds it by at most tau log(2N) (N values) and is
    infinitely differentiable (the log-sum-exp of the values and their negatives): the
    worst-case objective of `optimize_robust`, over all samples and window times at once.
    """
    v = jnp.ravel(jnp.asarray(values, float))
    tau = jnp.asarray(temperature, float)
    return tau * jax.nn.logsumexp(jnp.concatenate([v, -v]) / tau)


class UncertaintySamples(eqx.Module):
    """Plant samples for a robust design: stacked `CraneParams` (leading axis N) and per
    sample the true cable length L_s(t) = (1 + cable_errors_s) L(t) + cable_offsets_s [m]
    for the planned L(t). Build it with `uncertainty_samples`."""

    params: CraneParams
    cable_errors: jax.Array
    cable_offsets: jax.Array

    @property
    def size(self) -> int:
        """N, the number of samples."""
        return int(self.cable_errors.shape[0])


def uncertainty_samples(params: CraneParams, cable_errors=(0.0,), *, cable_offsets=(0.0,),
                        kbars=None, payload_masses=None) -> UncertaintySamples:
    """The outer product of relative cable-length errors [1] (e.g. -0.1 ... 0.1 for
    +-10 %), absolute cable-length offsets [m], radii of gyration ``kbars`` [m] and payload
    masses [kg] (None: the nominal value; the sway does not depend on the mass unless the
    crane has damping, but it is accepted so a stated uncertainty can be sampled as is)."""
    def arr(x, what, lo=-np.inf, strict=False):
        a = np.atleast_1d(np.asarray(x, float))
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or \
                np.any(a <= lo if strict else a < lo):
            raise ValueError(f"uncertainty_samples: {what} = {x!r}: need a non-empty list of "
                             f"finite values {'>' if strict else '>='} {lo:g}")
        return a

    e = arr(cable_errors, "cable_errors", -1.0, strict=True)
    o = arr(cable_offsets, "cable_offsets")
    kb = arr(params.radius_of_gyration if kbars is None else kbars, "kbars", 0.0, True)
    m = arr(params.payload_mass if payload_masses is None else payload_masses,
            "payload_masses", 0.0, True)
    E, O, K, M = (g.ravel() for g in np.meshgrid(e, o, kb, m, indexing="ij"))
    ps = jax.tree_util.tree_map(lambda x: jnp.full(E.shape, x, dtype=float), params)
    ps = eqx.tree_at(lambda p: (p.radius_of_gyration, p.payload_mass), ps,
                     (jnp.asarray(K), jnp.asarray(M)))
    return UncertaintySamples(ps, jnp.asarray(E), jnp.asarray(O))


def _perturbed_hoist(prof, err, off):
    """L_s(t) = (1 + err) L(t) + off for a piecewise-constant-acceleration hoist profile."""
    if not isinstance(prof, PiecewiseConstantAcceleration):
        raise TypeError("robust designs need the hoist as a PiecewiseConstantAcceleration "
                        f"(a HoistPlan's profile), got {type(prof).__name__}")
    s = 1.0 + err
    return eqx.tree_at(lambda p: (p.initial_position, p.initial_velocity, p.levels), prof,
                       (s * prof.initial_position + off, s * prof.initial_velocity,
                        s * prof.levels))


def _pad_profile(prof, multiple):
    """The same motion with zero-jump switches appended, to a multiple of `multiple`
    switches (shapers of different lengths then share one compiled simulation)."""
    k = prof.switch_times.shape[0]
    n = max(multiple, -(-k // multiple) * multiple)
    if n == k:
        return prof
    t = jnp.concatenate([prof.switch_times, jnp.full((n - k,), prof.switch_times[-1])])
    lv = jnp.concatenate([prof.levels, jnp.full((n - k,), prof.levels[-1])])
    return PiecewiseConstantAcceleration(t, lv, prof.initial_position, prof.initial_velocity,
                                         prof.start_time)


def _window_offsets(trolley, hoist_prof, samples, settle, window, n, rtol, model):
    """x_s(t_k) [m]: payload CG offset from the trolley at t_k = t_stop + settle + k W/(n-1)
    for each sample (vmapped four-bar simulations)."""
    stop = trolley.switch_times[-1]
    ts = stop + settle + jnp.linspace(0.0, 1.0, n) * window

    def one(p, e, o):
        # from t = -1 s (at rest: nothing moves before the profiles' first switch): a switch
        # at the initial time t0 = 0 made the JVP through simulate non-finite (lineax
        # refused it) when a triangular hoist move was sampled
        sol = simulate(model, p, trolley, _perturbed_hoist(hoist_prof, e, o),
                       (-1.0, ts[-1]), saveat=ts, rtol=rtol, atol=rtol, check_limits=False,
                       throw=False)
        # a failed solve (NaN) must not read as a small residual
        x = sol.payload_offset[:, 0]
        # (the code's integer value: simulate's result enumeration extends diffrax's)
        ok = sol.result._value == diffrax.RESULTS.successful._value
        return jnp.where(ok, x, jnp.inf)

    return jax.vmap(one)(samples.params, samples.cable_errors, samples.cable_offsets), stop


@eqx.filter_jit
def _window_offsets_jit(trolley, hoist_prof, samples, settle, window, n, rtol, model):
    return _window_offsets(trolley, hoist_prof, samples, settle, window, n, rtol, model)


def default_window(params: CraneParams, hoist: HoistPlan, samples: UncertaintySamples,
                   periods=2.0):
    """W [s]: ``periods`` times the longest linear sway period 2 pi / omega(L) (3.22) over
    the samples' cable lengths at the end of the hoist plan (where the motion after the
    stop is a free oscillation)."""
    prof = hoist.profile
    t_end = float(hoist.end_time())
    L_end = float(prof.position(jnp.asarray([t_end]))[0])
    Ls = (1 + np.asarray(samples.cable_errors)) * L_end + np.asarray(samples.cable_offsets)
    kb = np.asarray(samples.params.radius_of_gyration)
    om = [float(linear_frequency(eqx.tree_at(lambda p: p.radius_of_gyration, params,
                                             float(k)), float(L)))
          for L, k in {(float(L), float(k)) for L, k in zip(Ls, kb)}]
    return float(periods * 2 * np.pi / min(om))


def residual_after_stop(params: CraneParams, trolley, hoist: HoistPlan,
                        samples: UncertaintySamples | None = None, *, settle=5.0,
                        window=None, n=800, rtol=1e-9,
                        model: AbstractCraneModel = FourBar()):  # noqa: B008
    """Residual sway [m] of a trolley command, per uncertainty sample: the criterion metric

        r_s = max |x_s(t)| over t in [t_stop + settle, t_stop + settle + W],

    x_s the payload CG's horizontal offset from the trolley (the trolley is at rest after
    t_stop, so this is the distance from the rest position), computed by the four-bar
    model (`FourBar`, `simulate`) on ``n`` equally spaced times. ``settle`` [s] = 5 for the
    industrial criterion "within +-50 mm of rest within 5 s after the trolley stops"; W
    (``window``) defaults to `default_window` (two periods of the slowest sample: after the
    hoist has stopped the sway is a free oscillation, so its maximum over two periods is
    its maximum for all later times). ``trolley``: a `PiecewiseConstantAcceleration` (e.g.
    ``command.trolley`` or ``design.profile(...)``); the hoist must have stopped by
    t_stop + settle. ``model``: the crane model simulated (any `AbstractCraneModel`,
    default `FourBar`). Returns (r (N,) [m], t_stop [s]).
    """
    require_x64("crane.design.residual_after_stop")
    _check_model("residual_after_stop", model)
    samples = uncertainty_samples(params) if samples is None else samples
    _check_pos("residual_after_stop", "settle", settle, zero_ok=True)
    if not (isinstance(n, int) and n >= 2):
        raise ValueError(f"residual_after_stop: n = {n!r} must be an integer >= 2")
    window = default_window(params, hoist, samples) if window is None else window
    _check_pos("residual_after_stop", "window", window)
    stop = float(trolley.switch_times[-1])
    if float(hoist.end_time()) > stop + settle + 1e-9:
        raise ValueError(f"residual_after_stop: the hoist moves until {float(hoist.end_time()):.3f}"
                         f" s, after t_stop + settle = {stop + settle:.3f} s; the residual is "
                         "defined once both have stopped")
    args = (_pad_profile(trolley, 16), _pad_profile(hoist.profile, 8))
    w = (jnp.asarray(settle, float), jnp.asarray(window, float))
    x, stop = _window_offsets_jit(*args, samples, *w, n, rtol, model)
    r = np.max(np.abs(np.asarray(x)), axis=1)
    for i in np.flatnonzero(~np.isfinite(r)):
        # a lane whose solve failed inside the vmapped batch (seen once, for one of 21
        # lanes that succeeds on its own): solved again alone at a 10x tighter rtol; still
        # failing stays inf (never read as a small residual)
        one = jax.tree_util.tree_map(lambda a, i=i: a[i:i + 1], samples)
        xi, _ = _window_offsets_jit(*args, one, *w, n, rtol / 10, model)
        r[i] = np.max(np.abs(np.asarray(xi)))
    return r, float(stop)


def _check_pos(fn, name, value, *, zero_ok=False, upper=None):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{fn}: {name} = {value!r} must be a number") from None
    ok = np.isfinite(v) and (v >= 0 if zero_ok else v > 0) and (upper is None or v < upper)
    if not ok:
        rng = (">= 0" if zero_ok else "> 0") + ("" if upper is None else f" and < {upper:g}")
        raise ValueError(f"{fn}: {name} = {value!r} is invalid: must be finite and {rng}")
    return v


def _check_model(fn, model):
    if not isinstance(model, AbstractCraneModel):
        raise TypeError(f"{fn}: model must be a jaxshape.crane.AbstractCraneModel (FourBar, "
                        f"DoublePendulum, SimplePendulum or your own), got "
                        f"{type(model).__name__}")


def _check_int(fn, name, value, lo):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{fn}: {name} = {value!r} is invalid: must be an integer >= {lo}")
    return int(value)


def _robust_loss(design, data, n, rtol, temperature, model):
    (hoist_prof, samples, distance, limits, start, settle, window, tol, t_ref, mu) = data
    prof = design.profile(distance, limits, start)
    x, stop = _window_offsets(prof, hoist_prof, samples, settle, window, n, rtol, model)
    worst = smooth_max(x, temperature)
    excess = jax.nn.relu(worst / tol - 1.0)
    return stop / t_ref + mu * excess**2, (worst, stop, jnp.max(jnp.abs(x), axis=1))


_ADAM = optax.scale_by_adam()  # one instance: its functions are static jit arguments


@eqx.filter_jit
def _robust_step(design, state, lr, data, n, rtol, temperature, model):
    (val, aux), g = jax.value_and_grad(_robust_loss, has_aux=True)(design, data, n, rtol,
                                                                   temperature, model)
    upd, new_state = _ADAM.update(g, state, design)
    # a failed solve (inf / NaN cost) must not move the design: keep the iterate
    ok = jnp.isfinite(val) & jnp.all(jnp.stack([jnp.all(jnp.isfinite(u))
                                                for u in jax.tree_util.tree_leaves(upd)]))
    upd = jax.tree_util.tree_map(lambda u: jnp.where(ok, u, 0.0), upd)
    new = jax.tree_util.tree_map(lambda d, u: d - lr * u, design, upd)
    state = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new_state, state)
    return new, state, val, aux, upd


def robust_objective(design, params: CraneParams, distance, hoist: HoistPlan,
                     limits: TrolleyLimits, samples: UncertaintySamples, *, start=0.0,
                     settle=5.0, window=None, tolerance=0.05, penalty=100.0,
                     temperature=1e-3, n=48, rtol=1e-8,
                     model: AbstractCraneModel = FourBar()):  # noqa: B008
    """The cost `optimize_robust` minimises, J = t_stop / t_ref + penalty
    max(0, R / tolerance - 1)^2, with R = `smooth_max` (temperature [m]) of the payload
    offsets x_s(t_k) over all samples s and n window times t_k in
    [t_stop + settle, t_stop + settle + W], and t_ref = the rigid-body move time [s].
    ``model``: any `AbstractCraneModel` (default `FourBar`). Returns (J, R [m],
    t_stop [s]); differentiable in ``design`` (jax.grad)."""
    window = default_window(params, hoist, samples) if window is None else window
    data = _robust_data(params, distance, hoist, limits, samples, start, settle, window,
                        tolerance, penalty)
    J, (R, stop, _) = _robust_loss(design, data, n, rtol, temperature, model)
    return J, R, stop


def _robust_data(params, distance, hoist, limits, samples, start, settle, window, tol, mu):
    bt, _ = rigid_body_command(distance, limits, start)
    f = lambda x: jnp.asarray(x, float)  # noqa: E731
    return (_pad_profile(hoist.profile, 8), samples, f(distance), limits, f(start), f(settle),
            f(window), f(tol), f(bt[-1]), f(mu))


def _stage_amplitudes(wr, gr, tv, a, omegas):
    """Linear-pendulum residual amplitude [m] after one stage of full-drive pulses, at each
    frequency: x'' + omega^2 x = -f'' gives |a / omega^2 sum_i (e^{i omega s_i} -
    e^{i omega e_i})| (pulse i from s_i to e_i); and the stage's time cost [s] (the
    width-weighted mean pulse time, which adds to the move time)."""
    wr = jnp.abs(wr)
    w = tv * wr / jnp.sum(wr)
    s = jnp.concatenate([jnp.zeros(1), jnp.cumsum(w[:-1] + jnp.abs(gr))])
    e = s + w
    ph_s, ph_e = omegas[:, None] * s, omegas[:, None] * e
    re = jnp.sum(jnp.cos(ph_s) - jnp.cos(ph_e), axis=1)
    im = jnp.sum(jnp.sin(ph_s) - jnp.sin(ph_e), axis=1)
    return a / omegas**2 * jnp.sqrt(re**2 + im**2 + 1e-30), jnp.sum(w * (s + 0.5 * w)) / tv


@eqx.filter_jit
def _stage_solve(wr, gr, tv, a, omegas, tol, steps, lr0):
    """Adam on c / tv + 100 max(0, smooth_max(amplitudes) / tol - 1)^2 (the stage
    version of `optimize_robust`'s cost, on the linear model); the fastest iterate whose
    max amplitude is below tol (else the smallest-amplitude one)."""
    adam = optax.scale_by_adam()

    def loss(x):
        amp, c = _stage_amplitudes(x[0], x[1], tv, a, omegas)
        R = smooth_max(amp, 1e-3 * tol)
        return c / tv + 100.0 * jax.nn.relu(R / tol - 1.0)**2, (jnp.max(amp), c)

    def body(carry, k):
        x, st, best = carry
        (val, (amp, c)), g = jax.value_and_grad(loss, has_aux=True)(x)
        upd, st = adam.update(g, st, x)
        lr = lr0 * (0.05 + 0.95 * 0.5 * (1 + jnp.cos(jnp.pi * k / steps)))
        score = jnp.where(amp <= tol, c, 1e6 + amp)
        better = score < best[0]
        best = jax.tree_util.tree_map(lambda b, n: jnp.where(better, n, b), best,
                                      (score, x[0], x[1]))
        x = jax.tree_util.tree_map(lambda p, u: p - lr * u, x, upd)
        return (x, st, best), None

    x0 = (wr, gr)
    init = (x0, adam.init(x0), (jnp.asarray(jnp.inf), wr, gr))
    (_, _, best), _ = jax.lax.scan(body, init, jnp.arange(steps, dtype=float))
    return best[1], best[2]


def robust_initial_design(params: CraneParams, distance, hoist: HoistPlan,
                          limits: TrolleyLimits, *, start=0.0, samples=None, tolerance=0.05,
                          pulses=3, steps=400):
    """A `MultiPulseDesign` found on the linear pendulum, the start of `optimize_robust`.

    Each stage (acceleration, deceleration) is designed on its own: x'' + omega^2 x = -f''
    with omega the linear frequency (3.22) of the sampled cable lengths (and radii of
    gyration) at the stage (the plan's length a period after the trolley starts, and at
    the rigid-body command's stop), 24 frequencies across that band; Adam on the stage's
    time cost with the residual amplitude <= tolerance / 2 at every frequency as a
    penalty. It starts from ZVD in pulse form (widths 1:2:1, centres half a period
    apart); ``pulses`` = K pulses per stage (K = 3: ZVD-like; K = 2 cannot be robust).
    """
    samples = uncertainty_samples(params) if samples is None else samples
    K = _check_int("robust_initial_design", "pulses", pulses, 1)
    bt, _ = rigid_body_command(distance, limits, start)
    bt = np.asarray(bt)
    a = float(limits.max_acceleration)
    tv = float(limits.max_velocity) / a
    prof = hoist.profile
    errs = np.asarray(samples.cable_errors)
    offs = np.asarray(samples.cable_offsets)
    kbs = np.asarray(samples.params.radius_of_gyration)

    def band(t):
        L = float(prof.position(jnp.asarray([t]))[0])
        Ls = (1 + errs) * L + offs
        om = [float(linear_frequency(eqx.tree_at(lambda p: p.radius_of_gyration, params,
                                                 float(k)), float(x)))
              for x, k in zip(Ls, kbs)]
        return jnp.linspace(min(om), max(om), 24), 2 * np.pi / float(
            linear_frequency(params, L))

    om_a, T_a = band(bt[0] + 0.5 * tv + 0.5 * 2 * np.pi / float(linear_frequency(
        params, float(prof.position(jnp.asarray([bt[0]]))[0]))))
    om_d, T_d = band(bt[3])
    # ZVD in pulse form: areas 1:2:1 (binomial for other K), centres T/2 apart
    A = np.array([math.comb(K - 1, i) for i in range(K)], float)
    A /= A.sum()
    w = tv * A

    def solve(om, T):
        g = np.maximum(0.5 * T - 0.5 * (w[1:] + w[:-1]), 0.0)
        wr, gr = _stage_solve(jnp.asarray(A), jnp.asarray(g), tv, a, om,
                              0.5 * tolerance, steps, 0.05 * tv)
        return wr, gr

    wa, ga = solve(om_a, T_a)
    wd, gd = solve(om_d, T_d)
    # the deceleration stage is the time reverse of a designed acceleration stage: the
    # same amplitudes, and its cost D - c is the reversed stage's c
    return MultiPulseDesign(wa, ga, wd[::-1], gd[::-1])


def optimize_robust(params: CraneParams, distance, hoist: HoistPlan, limits: TrolleyLimits,
                    samples: UncertaintySamples, *, start=0.0, tolerance=0.05, settle=5.0,
                    window=None, init=None, steps=80, learning_rate=0.05, penalty=100.0,
                    margin=0.1, temperature=None, n=48, rtol=1e-8, verify_n=600,
                    progress=None, model: AbstractCraneModel = FourBar()):  # noqa: B008
    """The fastest command whose worst-case residual over ``samples`` meets the criterion.

    Criterion: `residual_after_stop` <= ``tolerance`` [m] (default 50 mm) from ``settle``
    [s] (default 5) after the trolley stops, at every sample. Method:

    1. Design variables: a `MultiPulseDesign` (default `robust_initial_design`: ZVD in
       pulse form at the stage frequencies), so distance, rest and the drive limits hold
       for every iterate.
    2. ``steps`` optax Adam steps (cosine-decayed rate from ``learning_rate`` [s]) on
       J = t_stop / t_ref + penalty max(0, R / ((1 - margin) tolerance) - 1)^2, R the
       `smooth_max` (log-sum-exp, an upper bound of the sampled max |x|) of the payload
       offsets over all samples and ``n`` window times (vmapped four-bar simulations,
       reverse mode through diffrax): the move time in the objective and the worst case
       as a penalised constraint, with a ``margin`` for the coarse design grid;
       ``temperature`` [m] of the log-sum-exp defaults to tolerance / 50.
    3. Every iterate with R <= tolerance is a candidate; the candidates are checked
       from the fastest on by `residual_after_stop` (``verify_n`` window times, tighter
       rtol) and the first that meets the criterion at every sample is returned.

    ``model``: the crane model simulated (any `AbstractCraneModel`, e.g. a user's own
    subclass; default the four-bar `FourBar`). The initial design stays the linear one.

    Returns dict: design, profile, stop_time [s] (when the trolley stops), move_time [s]
    (trolley start to stop), worst_residual [m] (verified), residuals (N,) [m] (verified,
    per sample), feasible (bool: some iterate met the criterion; if False the least-bad
    iterate is returned), step (the Adam iterate returned), initial (design),
    initial_move_time, initial_worst_residual, history (per step: loss, smooth max R,
    stop time), window [s].
    """
    require_x64("crane.design.optimize_robust")
    fn = "optimize_robust"
    _check_model(fn, model)
    tolerance = _check_pos(fn, "tolerance", tolerance)
    settle = _check_pos(fn, "settle", settle, zero_ok=True)
    learning_rate = _check_pos(fn, "learning_rate", learning_rate)
    penalty = _check_pos(fn, "penalty", penalty)
    margin = _check_pos(fn, "margin", margin, zero_ok=True, upper=1.0)
    # the log-sum-exp overestimates the max by at most temperature log(2 N n): scaled with
    # the tolerance (1 mm for 50 mm), so the bound stays a few % of it on any crane
    temperature = _check_pos(fn, "temperature", tolerance / 50 if temperature is None
                             else temperature)
    rtol = _check_pos(fn, "rtol", rtol, upper=1e-2)
    steps = _check_int(fn, "steps", steps, 1)
    n = _check_int(fn, "n", n, 2)
    verify_n = _check_int(fn, "verify_n", verify_n, 2)
    _check_pos(fn, "distance", distance)
    start = _check_pos(fn, "start", start, zero_ok=True)
    if not isinstance(samples, UncertaintySamples):
        raise TypeError(f"{fn}: samples must be an UncertaintySamples (uncertainty_samples)")
    window = default_window(params, hoist, samples) if window is None else window
    window = _check_pos(fn, "window", window)
    init = robust_initial_design(params, distance, hoist, limits, start=start,
                                 samples=samples, tolerance=tolerance) if init is None else init
    data = _robust_data(params, distance, hoist, limits, samples, start, settle, window,
                        (1 - margin) * tolerance, penalty)
    state = _ADAM.init(init)
    design, history, cands = init, [], []
    prev = None  # (design, Adam direction, rate) of the last update, to redo it shorter
    tightened = False
    for k in range(steps):
        # cosine decay from learning_rate to 5 % of it (optax's schedule, evaluated here so
        # that the rate is a traced argument: one compilation for any rate and step count)
        lr = jnp.asarray(optax.cosine_decay_schedule(learning_rate, steps, alpha=0.05)(k))
        out = None
        for retry in range(5):
            try:
                out = _robust_step(design, state, lr, data, n, rtol, temperature, model)
                break
            except (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError):
                # a simulation of this iterate failed inside the solver (its derivative met
                # a non-finite value; seen at rtol 1e-8 on the 1:10 scale model, not at
                # 1e-10): first tighten rtol 100x, then redo the previous update with half
                # its rate (Adam's state does not depend on the rate)
                if rtol > 1e-11 and not tightened:
                    rtol, tightened = rtol / 100, True
                    if progress is not None:
                        progress(f"robust step {k}: simulation failed; rtol -> {rtol:g}")
                    continue
                if prev is None or retry == 4:
                    if progress is not None:
                        progress(f"robust step {k}: simulation failed; stopping here")
                    break
                d_prev, u_prev, lr_prev = prev
                prev = (d_prev, u_prev, lr_prev / 2)
                half = lr_prev / 2
                design = jax.tree_util.tree_map(lambda d, u, h=half: d - h * u, d_prev, u_prev)
        if out is None:
            break
        new, state, val, (R, stop, _), upd = out
        prev = (design, upd, lr)
        R, stop = float(R), float(stop)
        history.append(dict(step=k, loss=float(val), smooth_max_m=R, stop_time=stop))
        cands.append((R > tolerance, stop if R <= tolerance else R, k, design))
        if progress is not None and (k % 10 == 0 or k == steps - 1):
            progress(f"robust step {k}: R = {1e3 * R:.1f} mm, t_stop = {stop:.3f} s")
        design = new
    if not cands:  # the very first simulation failed: report the start design
        cands = [(True, np.inf, 0, init)]
    cands.sort(key=lambda c: (c[0], c[1], c[2]))
    r0, t0_ = residual_after_stop(params, init.profile(distance, limits, start), hoist,
                                  samples, settle=settle, window=window, n=verify_n,
                                  model=model)
    chosen = None
    for bad, _, k, d in cands[:8]:
        r, stop = residual_after_stop(params, d.profile(distance, limits, start), hoist,
                                      samples, settle=settle, window=window, n=verify_n,
                                      model=model)
        if chosen is None:
            chosen = (d, r, stop, k)
        if not bad and np.max(r) <= tolerance:
            chosen = (d, r, stop, k)
            break
    d, r, stop, k = chosen
    feasible = bool(np.max(r) <= tolerance)
    if progress is not None:
        progress(f"robust: step {k}, t_stop {stop:.3f} s, worst residual {1e3 * np.max(r):.1f}"
                 f" mm ({'meets' if feasible else 'misses'} {1e3 * tolerance:g} mm); start "
                 f"{t0_:.3f} s / {1e3 * np.max(r0):.1f} mm")
    return dict(design=d, profile=d.profile(distance, limits, start), stop_time=stop,
                move_time=stop - start, worst_residual=float(np.max(r)), residuals=r,
                feasible=feasible, initial=init, initial_move_time=t0_ - start,
                initial_worst_residual=float(np.max(r0)), history=history, window=window,
                step=k)


# ------------------------------------------------------------------ saved designs
_FORMAT = "jaxshape.crane.design/1"


class CraneDesign(eqx.Module):
    """A designed transfer that can be saved, loaded and simulated: the crane, the trolley
    command (acceleration profile [m/s^2]), the hoist plan, the drive limits, the distance
    [m] and the trolley start [s]; ``design`` holds the design variables when there are any
    (`TwoStepDesign` or `MultiPulseDesign`) and ``info`` what the designer recorded (method,
    criterion, residuals). `save_design` / `load_design` write and read it as JSON;
    ``jaxshape design crane --load FILE`` simulates it."""

    params: CraneParams
    trolley: PiecewiseConstantAcceleration
    hoist: HoistPlan
    limits: TrolleyLimits
    distance: float = eqx.field(static=True)
    start: float = eqx.field(static=True)
    design: eqx.Module | None = None
    info: dict = eqx.field(static=True, default_factory=dict)

    @property
    def move_time(self) -> float:
        """Trolley start to stop [s]."""
        return float(self.trolley.switch_times[-1]) - self.start

    def simulate(self, t_after=20.0, n=1200, *, model: AbstractCraneModel = FourBar(), **kw):  # noqa: B008
        """The simulation (`simulate`) of ``model`` (default the four-bar `FourBar`) from
        t = 0 to ``t_after`` [s] after the stop on ``n`` times; keyword arguments go to
        `simulate`."""
        t_end = float(self.trolley.switch_times[-1]) + t_after
        kw = dict(saveat=jnp.linspace(0.0, t_end, n), rtol=1e-9, atol=1e-9) | kw
        return simulate(model, self.params, self.trolley, self.hoist.profile,
                        (0.0, t_end), **kw)

    def residuals(self, samples=None, **kw):
        """`residual_after_stop` of this command: (r (N,) [m], t_stop [s])."""
        return residual_after_stop(self.params, self.trolley, self.hoist, samples, **kw)


def _num(x):
    v = float(x)
    return None if math.isinf(v) else v


def _profile_json(prof):
    return dict(switch_times=np.asarray(prof.switch_times).tolist(),
                levels=np.asarray(prof.levels).tolist(),
                initial_position=float(prof.initial_position),
                initial_velocity=float(prof.initial_velocity),
                start_time=float(prof.start_time))


def save_design(path, design: CraneDesign) -> Path:
    """Write ``design`` (a `CraneDesign`) as JSON to ``path``; `load_design` reads it."""
    params = {f.name: _num(getattr(design.params, f.name))
              for f in dataclasses.fields(design.params)}
    d = design.design
    dv = None
    if d is not None:
        dv = dict(kind=type(d).__name__,
                  fields={k: (None if v is None else np.asarray(v).tolist())
                          for k, v in ((f.name, getattr(d, f.name))
                                       for f in dataclasses.fields(d))})
    doc = dict(format=_FORMAT, params=params, distance=design.distance, start=design.start,
               limits=dict(max_acceleration=float(design.limits.max_acceleration),
                           max_velocity=float(design.limits.max_velocity),
                           inversion_delay=float(design.limits.inversion_delay)),
               trolley=_profile_json(design.trolley),
               hoist=_profile_json(design.hoist.profile), design=dv, info=design.info)
    path = Path(path)
    path.write_text(json.dumps(doc, indent=2, default=float))
    return path


def load_design(path) -> CraneDesign:
    """Read a design saved by `save_design` (or ``jaxshape design crane --save``); returns
    a `CraneDesign` (``.simulate()``, ``.residuals(samples)``, ``.trolley`` for `simulate`).
    Raises ValueError naming the file and the field when it is not such a file."""
    path = Path(path)
    try:
        doc = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise ValueError(f"load_design: cannot read {str(path)!r}: {exc}") from None
    if not isinstance(doc, dict) or doc.get("format") != _FORMAT:
        raise ValueError(f"load_design: {str(path)!r} is not a saved crane design (format "
                         f"{doc.get('format') if isinstance(doc, dict) else None!r}, expected "
                         f"{_FORMAT!r})")
    try:
        params = CraneParams(**{k: (math.inf if v is None else v)
                                for k, v in doc["params"].items()})

        def prof(d):
            return PiecewiseConstantAcceleration(d["switch_times"], d["levels"],
                                                 d["initial_position"], d["initial_velocity"],
                                                 d["start_time"])

        dv = doc.get("design")
        design = None
        if dv is not None:
            cls = {"TwoStepDesign": TwoStepDesign,
                   "MultiPulseDesign": MultiPulseDesign}[dv["kind"]]
            f = {k: (None if v is None else jnp.asarray(v, float))
                 for k, v in dv["fields"].items()}
            design = cls(**f)
        return CraneDesign(params, prof(doc["trolley"]), HoistPlan(prof(doc["hoist"])),
                           TrolleyLimits(**doc["limits"]), float(doc["distance"]),
                           float(doc["start"]), design, dict(doc.get("info") or {}))
    except (KeyError, TypeError) as exc:
        raise ValueError(f"load_design: {str(path)!r}: missing or invalid field {exc}") \
            from None
