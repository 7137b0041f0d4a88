"""`simulate`: integrate a crane model for trolley and hoist profiles with diffrax.

Piecewise integration (why: see `jaxshape.crane.profiles`). The breakpoints of both
profiles, clipped to t_span and sorted, split [t0, t1] into K segments b_0 = t0 <= b_1 <= ...
<= b_K = t1. The solve runs in s in [0, K] with t(s) = b_k + (s - k)(b_k+1 - b_k) on segment
k and dy/ds = (b_k+1 - b_k) f(t(s), y), the integers as diffrax ``jump_ts``. Each profile's
piece is selected by the segment midpoint. Switching times thus enter only smoothly, and
`jax.grad` of any output with respect to a switching time (or a level, a cable length, a
parameter) is the derivative of the exact solution to the integration tolerance.
Requested output times are mapped to s by the same piecewise-linear map.

Solver failures follow diffrax: ``result`` holds a `diffrax.RESULTS` code; with
``throw=True`` (default) a failed solve raises.
"""


import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._controller import AbstractController
from ._solution import RESULTS, CraneSolution
from ..numerics import require_x64
from ..numerics._x64 import concrete_values, is_tracer
from ._models import AbstractCraneModel, FourBar
from ._pendulums import DoublePendulum, SimplePendulum
from ._params import (CraneParams, check_flag, check_unbatched, nan_where_invalid,
                      poison_invalid, traced_checks)
from ._profiles import AbstractProfile
from ._sim_checks import check_step_budget as _check_step_budget
from ._sim_checks import named_profile as _named_profile


def _as_array_tree(tree):
    # Python numbers -> float64 NumPy scalars: dynamic (traced) under filter_jit like a
    # jnp array of the same dtype (one compilation), without an eager device dispatch each
    return jax.tree_util.tree_map(
        lambda x: np.asarray(x, dtype=np.float64)
        if isinstance(x, (float, int)) and not isinstance(x, bool) else x, tree)


def segment_breakpoints(trolley: AbstractProfile, hoist: AbstractProfile, t0, t1) -> Array:
    """b_0 = t0 <= ... <= b_K = t1: the integration segments of `simulate`."""
    inner = jnp.concatenate([jnp.ravel(trolley.breakpoints), jnp.ravel(hoist.breakpoints)])
    inner = jnp.sort(jnp.clip(inner, t0, t1))
    return jnp.concatenate([jnp.reshape(t0, (1,)), inner, jnp.reshape(t1, (1,))])


def _segment_field(s, y, args):
    model, params, trolley, hoist, b, valid = args
    K = b.shape[0] - 1
    k = jnp.clip(jnp.floor(s), 0, K - 1).astype(int)
    lo, hi = b[k], b[k + 1]
    h = hi - lo
    t = lo + (s - k) * h
    ref = 0.5 * (lo + hi)
    _, _, acc = trolley.evaluate(t, ref)
    L, Ld, Ldd = hoist.evaluate(t, ref)
    dy = h * model.rhs(y, acc, L, Ld, Ldd, params)
    if valid is not None:
        # an invalid lane (traced inputs) stands still: no NaN steps, no max_steps spent
        dy = jnp.where(valid, dy, 0.0)
    return dy


@eqx.filter_jit
def _simulate_core(model, params, trolley, hoist, t0, t1, y0, ts, rtol, atol, dt0, valid,
                   solver, max_steps, adjoint, fixed, final_only=False):
    if valid is not None:
        # traced inputs (`simulate` computed ``valid`` per lane): an invalid lane runs on safe
        # stand-ins (default geometry, a unit span, rest) and its outputs become NaN; valid
        # lanes keep exactly their own values (where selects). Only the inputs that were
        # traced are replaced: a where on a concrete input would make it per-lane under vmap
        # (no constant folding, a batched segment grid: 33 % slower batches, measured)
        valid, sanitize_params, sanitize_span = valid.valid, valid.params, valid.span
        if sanitize_params:
            safe = CraneParams()
            params = jax.tree_util.tree_map(lambda x, d: jnp.where(valid, x, d), params, safe)
        if sanitize_span:
            t1 = jnp.where(valid, t1, t0 + 1.0)
            ts = jnp.where(valid, ts, t0)
    b = segment_breakpoints(trolley, hoist, t0, t1)
    K = b.shape[0] - 1
    ic_ok = None
    if y0 is None:
        L0, Ld0, _ = hoist.evaluate(t0, t0)
        if valid is not None:
            L0 = jnp.where(valid, L0, 1.0 + params.min_cable_length)
            Ld0 = jnp.where(valid, Ld0, 0.0)
        if any(type(model).initial_state is m.initial_state for m in _QUIET_IC_MODELS):
            # no equinox error inside the solve: a compiled simulate without host callbacks
            # (the persistent compilation cache stores only those); a failed initial state
            # is the code invalid_input with NaN outputs instead (`simulate` raises on the
            # host for throw=True)
            y0 = model.initial_state(params, L0, Ld0, throw=False)
            ic_ok = jnp.all(jnp.isfinite(y0))
            y0 = jnp.where(ic_ok, y0, jnp.zeros_like(y0))
        else:
            y0 = model.initial_state(params, L0, Ld0)
    elif valid is not None:
        y0 = jnp.where(valid, y0, 0.0)
    s_out = jnp.interp(ts, b, jnp.arange(K + 1, dtype=b.dtype))
    if fixed:
        # Constant steps dt0 that still step exactly onto the segment boundaries (jump_ts):
        # a PID controller that accepts every step, pinned to dtmin = dtmax = dt0.
        # (ConstantStepSize cannot be clipped to jump_ts, and a stage evaluated exactly at
        # an integer s would read the next segment's field.)
        controller = diffrax.PIDController(rtol=1.0, atol=1e30, dtmin=dt0, dtmax=dt0,
                                           force_dtmin=True)
    else:
        controller = diffrax.PIDController(rtol=rtol, atol=atol)
    if K > 1:
        controller = diffrax.ClipStepSizeController(
            controller, jump_ts=jnp.arange(1, K, dtype=b.dtype))
    # Final state only: SaveAt(t1=True). SaveAt(ts=...) runs an inner interpolation loop at
    # every step (measured 2x the whole single solve and 3x a vmapped batch of this model).
    saveat = diffrax.SaveAt(t1=True) if final_only else diffrax.SaveAt(ts=s_out)
    sol = diffrax.diffeqsolve(
        diffrax.ODETerm(_segment_field), solver, 0.0, float(K), dt0, y0,
        args=(model, params, trolley, hoist, b, valid), saveat=saveat,
        stepsize_controller=controller, max_steps=max_steps, adjoint=adjoint, throw=False)
    ys = sol.ys

    def outputs(t, s, y):
        k = jnp.clip(jnp.floor(s), 0, K - 1).astype(int)
        ref = 0.5 * (b[k] + b[k + 1])
        f, _, _ = trolley.evaluate(t, ref)
        L, Ld, _ = hoist.evaluate(t, ref)
        off = model.payload_position(y, L, params)
        return (model.sway(y, L, params), model.sway_rate(y, L, Ld, params), f, L,
                off + jnp.stack([f, 0.0 * f]), off, model.constraint_residual(y, L, params))

    sway, rate, f, L, pos, off, res = jax.vmap(outputs)(ts, s_out, ys)
    result = RESULTS.promote(sol.result)
    out = CraneSolution(ts=ts, ys=ys, sway=sway, sway_rate=rate, trolley_position=f,
                        cable_length=L, payload_position=pos, payload_offset=off,
                        constraint_residual=res, result=result,
                        num_steps=sol.stats["num_steps"])
    ok = valid if ic_ok is None else ic_ok if valid is None else valid & ic_ok
    if ok is not None:
        out = nan_where_invalid(out, ok)
        out = eqx.tree_at(lambda o: o.result, out,
                          RESULTS.where(ok, result, RESULTS.invalid_input))
    return out


# Library models whose initial_state takes throw=False (NaN instead of an equinox error);
# a subclass that overrides initial_state is called as the interface states (no throw).
_QUIET_IC_MODELS = (FourBar, DoublePendulum, SimplePendulum)

# Inputs to `_simulate_core` that can carry a gradient, in order.
_DIFF_ARGS = ("params", "trolley", "hoist", "t0", "t1", "y0", "ts", "rtol", "atol", "dt0",
              "valid")
# Reverse mode through `simulate` (default adjoint): when at most this many scalar inputs
# are perturbed, the VJP is assembled from forward sensitivities (one `diffrax.ForwardMode`
# solve with all tangent directions vmapped, computed with the primal solve); above it,
# diffrax's checkpointed reverse mode. Measured on the 50 m benchmark transfer (gradient of
# the final sway w.r.t. a switching time, 4 perturbed scalars): value_and_grad / forward
# ~3x by forward sensitivities vs ~6-7x by checkpointed reverse mode, whose backward pass
# re-runs each step's 14-stage loop twice (equinox's nested checkpointed while loops).
FORWARD_SENSITIVITY_MAX_INPUTS = 16
"""Reverse-mode gradients of `simulate` are assembled from forward sensitivities
(`diffrax.ForwardMode`, all tangents at once) when at most this many scalar inputs are
perturbed, else from diffrax's checkpointed reverse mode."""


def _core(model, diff, adjoint, **kw):
    return _simulate_core(model, **dict(zip(_DIFF_ARGS, diff)), adjoint=adjoint, **kw)


@eqx.filter_custom_vjp
def _simulate_grad(diff, model, solver, max_steps, fixed, final_only):
    return _core(model, diff, diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps),
                 solver=solver, max_steps=max_steps, fixed=fixed, final_only=final_only)


def _perturbed_leaves(perturbed, diff):
    leaves, treedef = jax.tree_util.tree_flatten(diff)
    flags = treedef.flatten_up_to(perturbed)
    # a perturbed Python-float leaf (a traced scalar in a params field reaches the fwd rule
    # as a typed float) is a 0-d float64 array here (it was skipped: no tangent at all)
    leaves = [jnp.asarray(x, dtype=float)
              if f is True and isinstance(x, float) and not isinstance(x, bool) else x
              for x, f in zip(leaves, flags)]
    idx = [i for i, (x, f) in enumerate(zip(leaves, flags))
           if f is True and eqx.is_inexact_array(x)]
    return leaves, treedef, idx, [int(np.prod(leaves[i].shape)) for i in idx]


def _is_none(x):
    return x is None


@_simulate_grad.def_fwd
def _simulate_grad_fwd(perturbed, diff, model, solver, max_steps, fixed, final_only):
    leaves, treedef, idx, sizes = _perturbed_leaves(perturbed, diff)
    kw = dict(solver=solver, max_steps=max_steps, fixed=fixed, final_only=final_only)
    if sum(sizes) <= FORWARD_SENSITIVITY_MAX_INPUTS:
        def f(v):
            new, off = list(leaves), 0
            for i, size in zip(idx, sizes):
                new[i] = jnp.reshape(v[off:off + size], leaves[i].shape).astype(leaves[i].dtype)
                off += size
            return _core(model, treedef.unflatten(new), diffrax.ForwardMode(), **kw)

        v0 = jnp.concatenate([jnp.ravel(leaves[i]) for i in idx]).astype(float)
        # all tangent directions in one vmapped forward-mode solve; the primal (and the
        # adaptive step sequence) is computed once, unbatched
        out, jac = jax.vmap(lambda e: eqx.filter_jvp(f, (v0,), (e,)), out_axes=(None, 0))(
            jnp.eye(v0.shape[0], dtype=v0.dtype))
        return out, ("forward", jac)
    out, vjp = eqx.filter_vjp(lambda d: _core(
        model, d, diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps), **kw), diff)
    return out, ("reverse", (vjp, eqx.filter(out, eqx.is_inexact_array)))


@_simulate_grad.def_bwd
def _simulate_grad_bwd(residuals, grad_obj, perturbed, diff, model, solver, max_steps, fixed,
                       final_only):
    kind, res = residuals
    if kind == "reverse":
        vjp, out_float = res
        ct = jax.tree_util.tree_map(
            lambda o, g: None if o is None else (jnp.zeros_like(o) if g is None else g),
            out_float, grad_obj, is_leaf=_is_none)
        (grad,) = vjp(ct)
        return grad
    cts = jax.tree_util.tree_leaves(grad_obj, is_leaf=_is_none)
    jacs = jax.tree_util.tree_leaves(res, is_leaf=_is_none)
    assert len(cts) == len(jacs)
    leaves, treedef, idx, sizes = _perturbed_leaves(perturbed, diff)
    g = jnp.zeros((sum(sizes),))
    for ct, J in zip(cts, jacs):
        if ct is not None and J is not None:
            g = g + jnp.tensordot(J, ct, axes=ct.ndim)
    out, off = [None] * len(leaves), 0
    for i, size in zip(idx, sizes):
        out[i] = jnp.reshape(g[off:off + size], leaves[i].shape).astype(leaves[i].dtype)
        off += size
    return treedef.unflatten(out)


@eqx.filter_jit
def _profile_extrema(profiles, ts, refs_lo, refs_hi):
    """[[min x, max x, max |v|, max |a|], ...] of each profile on the sample grid, both
    one-sided at every sample (one compiled call for all profiles: eager `simulate` pays one
    dispatch for its limit checks)."""
    rows = []
    for profile in profiles:
        lo = jax.vmap(profile.evaluate)(ts, refs_lo)
        hi = jax.vmap(profile.evaluate)(ts, refs_hi)
        x, v, a = (jnp.concatenate([u, w]) for u, w in zip(lo, hi))
        rows.append(jnp.stack([jnp.min(x), jnp.max(x), jnp.max(jnp.abs(v)),
                               jnp.max(jnp.abs(a))]))
    return jnp.stack(rows)


def _extrema_all(profiles, t0, t1, n=2001):
    """Extrema of concrete profiles on a 2001-point grid plus every breakpoint (exact for
    the velocity and acceleration of piecewise-constant accelerations); None entries for
    profiles with traced arrays."""
    conc = [all(concrete_values(x) is not None
                for x in jax.tree_util.tree_leaves(eqx.filter(p, eqx.is_array)))
            for p in profiles]
    todo = [p for p, c in zip(profiles, conc) if c]
    if not todo:
        return [None] * len(profiles)
    t0, t1 = float(t0), float(t1)
    bps = np.concatenate([np.asarray(p.breakpoints, float).ravel() for p in todo])
    ts = np.unique(np.concatenate([np.linspace(t0, t1, n), bps[(bps >= t0) & (bps <= t1)]]))
    eps = 1e-9 * max(1.0, t1 - t0)
    # concrete profiles inside someone's jit (a captured constant trolley): evaluate now
    with jax.ensure_compile_time_eval():
        ex = np.asarray(_profile_extrema(tuple(todo), ts, np.clip(ts - eps, t0, t1),
                                         np.clip(ts + eps, t0, t1)))
    rows = iter(ex)
    out = []
    for c in conc:
        if not c:
            out.append(None)
            continue
        r = next(rows)
        out.append(dict(min_position=float(r[0]), max_position=float(r[1]),
                        max_abs_velocity=float(r[2]), max_abs_acceleration=float(r[3])))
    return out


def check_profiles(params: CraneParams, trolley: AbstractProfile, hoist: AbstractProfile,
                   t0, t1) -> None:
    """Raise a clear error if (concrete) profiles exceed the drive limits or make a cable
    too short for the geometry ((2.9) imaginary). Sampled on a 2001-point grid plus every
    breakpoint (exact for velocity and acceleration of piecewise-constant profiles)."""
    limits = {name: concrete_values(getattr(params, name)) for name in (
        "max_trolley_velocity", "max_trolley_acceleration", "max_hoist_velocity",
        "max_hoist_acceleration")}
    rtol = 1e-9
    ex_trolley, ex_hoist = _extrema_all((trolley, hoist), t0, t1)
    for who, ex in (("trolley", ex_trolley), ("hoist", ex_hoist)):
        if ex is None:
            continue
        if who == "hoist":
            params.check_cable_length(ex["min_position"], "hoist profile: cable length")
        for key, lim in (("max_abs_velocity", f"max_{who}_velocity"),
                         ("max_abs_acceleration", f"max_{who}_acceleration")):
            lv = limits[lim]
            if lv is not None and np.ndim(lv) == 0 and ex[key] > float(lv) * (1 + rtol):
                what = "speed" if "velocity" in key else "acceleration"
                raise ValueError(
                    f"{who} profile exceeds the drive limit: |{who} {what}| reaches "
                    f"{ex[key]:.6g} but CraneParams.{lim} = {float(lv):.6g}")


def simulate(
    model: AbstractCraneModel,
    params: CraneParams,
    trolley,
    hoist,
    t_span,
    *,
    y0=None,
    saveat=None,
    rtol: float = 1e-10,
    atol: float = 1e-10,
    solver: diffrax.AbstractSolver | None = None,
    dt0=None,
    max_steps: int = 16384,
    adjoint: diffrax.AbstractAdjoint | None = None,
    steps_per_segment: int | None = None,
    check_limits: bool = True,
    throw: bool = True,
    controller=None,
    solver_options=None,
) -> CraneSolution:
    """Integrate ``model`` from t_span[0] to t_span[1] for the given trolley and hoist.

    - ``trolley``: profile of the trolley position f(t) [m] (a profile, a number = at rest,
      or a callable of t). ``hoist``: profile of the cable length L(t) [m] of (2.1)
      (a number = fixed length). For a CG depth use `CraneParams.cable_length_for_cg_depth`.
    - ``y0``: the model state at t0 (default: at rest, phi = 0, consistent with the hoist;
      build others with ``model.initial_state(params, L, Ldot, sway, sway_rate)``).
    - ``saveat``: output times [s] (array), an int n (n equispaced times), or None (t1 only).
    - ``rtol``, ``atol``: diffrax PID controller tolerances; ``solver`` default
      `diffrax.Dopri8`. ``adjoint=None`` (default) supports `jax.grad`/`jax.vjp`: when at
      most `FORWARD_SENSITIVITY_MAX_INPUTS` (16) scalar inputs are perturbed, the VJP is
      built from forward sensitivities (`diffrax.ForwardMode`, all directions vmapped in
      one solve); otherwise diffrax's `RecursiveCheckpointAdjoint` with one checkpoint per
      step. Both give the derivative of the discrete solution (agree to ~1e-12, tested).
      Any explicit ``adjoint`` is passed to diffrax as is; for `jax.jacfwd`/`jax.jvp` pass
      ``adjoint=diffrax.ForwardMode()`` (the default path is reverse-mode only).
    - ``steps_per_segment``: fixed steps instead of adaptive ones, this many per segment
      between breakpoints (for convergence studies; rtol/atol are then unused).
    - ``check_limits``: refuse concrete profiles beyond the drive limits of ``params`` or
      with a cable too short for the geometry.
    - ``controller``: a `jaxshape.crane.AbstractController` (e.g. `DelayedFeedback`) closes
      the loop (``trolley`` is then the operator's profile) through ``controller.closed_loop``
      (the delayed feedback's neutral delay equation: the same `CraneSolution`, with its
      closed-loop fields set, on the delay grid; ``saveat`` must be None). ``solver_options``: the controller's solver options
      (a `jaxshape.crane.DelaySolverOptions` for `DelayedFeedback`); with a controller,
      ``solver``, ``dt0``, ``adjoint``, ``steps_per_segment`` and ``max_steps`` (the
      diffrax options of the open loop) are refused, not ignored.

    jit/vmap/grad compose through it. Eager inputs are checked in Python (a ValueError
    naming the argument and its range). Traced inputs (params fields, t_span, tolerances,
    output times, y0, the profiles at every segment boundary and midpoint: cable longer than
    |d - w| / 2, finite values) are checked with `equinox.error_if` when ``throw=True``;
    with ``throw=False`` an invalid lane returns NaN outputs and
    ``result = jaxshape.crane.RESULTS.invalid_input``, the other lanes their exact values.
    The drive limits are checked on concrete profiles only. Budgets: ``saveat`` at most
    `MAX_OUTPUT_TIMES` output times, ``steps_per_segment`` at most
    `MAX_FIXED_STEPS_PER_SEGMENT`.
    """
    require_x64("crane.simulate")
    if not isinstance(model, AbstractCraneModel):
        raise TypeError(f"simulate: model must be a FourBar, DoublePendulum or SimplePendulum, "
                        f"got {type(model).__name__}")
    check_flag("throw", throw, "simulate")
    check_flag("check_limits", check_limits, "simulate")
    if isinstance(saveat, (str, bytes)):
        raise TypeError(f"simulate: saveat = {saveat!r} must be None, an int (that many "
                        "equispaced output times) or an array of times [s]")
    if solver is not None and not isinstance(solver, diffrax.AbstractSolver):
        raise TypeError(f"simulate: solver = {solver!r} must be a diffrax solver instance, "
                        "e.g. diffrax.Tsit5() (default diffrax.Dopri8())")
    if controller is not None:
        # the controller integrates its own closed loop (a delay law needs the delay solver)
        if not isinstance(controller, AbstractController):
            raise TypeError("crane.simulate: controller must be a "
                            "jaxshape.crane.AbstractController (e.g. DelayedFeedback), "
                            f"got {type(controller).__name__}")
        unused = [n for n, v in (("solver", solver), ("dt0", dt0), ("adjoint", adjoint),
                                 ("steps_per_segment", steps_per_segment)) if v is not None]
        unused += ["max_steps"] * (max_steps != 16384)
        if unused:
            raise ValueError(f"crane.simulate: {', '.join(unused)} configure the open-loop "
                             "diffrax solve and do not apply with a controller; pass the "
                             "controller's solver options as solver_options= (e.g. "
                             "crane.DelaySolverOptions(steps_per_delay=..., max_steps=...))")
        return controller.closed_loop(model, params, trolley, hoist, t_span, y0=y0,
                                      saveat=saveat, solver_options=solver_options,
                                      rtol=rtol, atol=atol, check_limits=check_limits,
                                      throw=throw)
    if solver_options is not None:
        raise ValueError("crane.simulate: solver_options apply to a controller's closed loop "
                         "(controller=...); the open loop takes solver, dt0, max_steps")
    _check_options(rtol=rtol, atol=atol, max_steps=max_steps,
                   steps_per_segment=steps_per_segment, saveat=saveat, dt0=dt0)
    if not isinstance(params, CraneParams):
        raise TypeError(f"simulate: params must be a CraneParams, got {type(params).__name__}")
    check_unbatched(params, "simulate")
    trolley = _named_profile(0.0 if trolley is None else trolley,
                             "trolley (the trolley position f(t) [m])")
    hoist = _named_profile(hoist, "hoist (the cable length L(t) [m])")
    if len(t_span) != 2:
        raise ValueError(f"simulate: t_span must be (t0, t1), got {t_span!r}")
    # concrete times as NumPy float64 (no eager device dispatch; same compiled solve)
    t0, t1 = (jnp.asarray(t, dtype=float) if is_tracer(t) else np.asarray(t, dtype=np.float64)
              for t in t_span)
    c0, c1 = concrete_values(t0), concrete_values(t1)
    if c0 is not None and c1 is not None and not (np.all(np.isfinite(c0))
                                                  and np.all(np.isfinite(c1))
                                                  and np.all(c1 > c0)):
        raise ValueError(f"simulate: t_span = ({c0}, {c1}) must be finite with "
                         "t_span[1] > t_span[0]")
    if check_limits and c0 is not None and c1 is not None and np.ndim(c0) == 0:
        check_profiles(params, trolley, hoist, c0, c1)
    if steps_per_segment is None and c0 is not None and c1 is not None:
        _check_step_budget(params, trolley, hoist, y0, c0, c1, max_steps)
    if saveat is None:
        ts = jnp.reshape(t1, (1,)) if is_tracer(t1) else np.reshape(t1, (1,))
    elif isinstance(saveat, int) and not isinstance(saveat, bool):
        ts = jnp.linspace(t0, t1, saveat)
    else:
        ts = jnp.asarray(saveat, dtype=float)
        cts = concrete_values(ts)
        if cts is not None and (ts.ndim != 1 or not np.all(np.isfinite(cts))):
            raise ValueError(f"simulate: saveat must be a 1-D array of finite times, got "
                             f"shape {ts.shape}")
        if cts is not None and c0 is not None and c1 is not None and (
                np.any(cts < c0 - 1e-12) or np.any(cts > c1 + 1e-12)
                or np.any(np.diff(cts) < 0)):
            raise ValueError("simulate: saveat times must be non-decreasing and inside t_span")
    if y0 is not None:
        y0 = jnp.asarray(y0, dtype=float)
        if y0.shape != (model.state_size,):
            raise ValueError(f"simulate: y0 has shape {y0.shape}, {type(model).__name__} "
                             f"needs ({model.state_size},)")
        cy = concrete_values(y0)
        if cy is not None and not np.all(np.isfinite(cy)):
            raise ValueError(f"simulate: y0 = {cy.tolist()} must be finite")
    solver = diffrax.Dopri8() if solver is None else solver
    # adjoint None: `_simulate_grad` (reverse mode by forward sensitivities for few
    # perturbed inputs, else diffrax's RecursiveCheckpointAdjoint with one checkpoint per
    # step: the state is tiny, and log(max_steps) checkpoints would recompute the forward
    # solve many times during backpropagation).
    diff = [_as_array_tree(params), _as_array_tree(trolley), _as_array_tree(hoist), t0, t1,
            y0, ts, _float64(rtol), _float64(atol),
            None if steps_per_segment is None
            else jnp.asarray(1.0 / steps_per_segment) if dt0 is None else dt0, None]
    fixed, final_only = steps_per_segment is not None, saveat is None
    traced = any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(diff))
    checks = _traced_input_checks(*diff[:9]) if traced else []
    valid = None
    if checks:
        # traced inputs (jit/vmap/grad): the eager checks above could not look at them
        bads = jnp.stack([jnp.asarray(b) for b, _ in checks])
        valid = jax.lax.stop_gradient(~jnp.any(bads))
        diff[10] = _Validity(valid, params=is_tracer(params), span=is_tracer(t0, t1, ts))
    diff = tuple(diff)
    if adjoint is None and traced:
        # not wrapped in a jit of its own: jit would instantiate every input's tangent and
        # hide which inputs are perturbed (the choice of gradient path)
        sol = _simulate_grad(diff, model, solver, max_steps, fixed, final_only)
    elif adjoint is None:
        # concrete inputs: nothing to differentiate, skip the custom_vjp wrapper's eager
        # overhead (same compiled solve as its primal)
        sol = _core(model, diff, diffrax.RecursiveCheckpointAdjoint(checkpoints=max_steps),
                    solver=solver, max_steps=max_steps, fixed=fixed, final_only=final_only)
    else:
        sol = _core(model, diff, adjoint, solver=solver, max_steps=max_steps, fixed=fixed,
                    final_only=final_only)
    if checks and not throw:
        # jax.grad at an invalid lane: NaN, not the 0 of the stand-ins (poison_invalid)
        sol = poison_invalid(sol, valid, diff[:10])
    if throw:
        res = sol.result
        if concrete_values(res._value) is not None:
            bad = np.asarray(res._value) != RESULTS.successful._value
            if np.any(bad):
                msg = str(RESULTS[res])
                if "maximum number of solver steps" in msg and c0 is not None \
                        and c1 is not None:
                    msg += (f" (t_span = ({float(np.min(c0)):.6g}, {float(np.max(c1)):.6g}) s "
                            f"with max_steps = {max_steps}: pass a larger max_steps, looser "
                            "rtol/atol, or a shorter t_span)")
                raise RuntimeError(f"crane.simulate failed: {msg} "
                                   "(pass throw=False to get the result code instead)")
        else:
            if checks:
                # the invalid input named first, then the solver's own failure
                sol = eqx.branched_error_if(sol, ~valid, jnp.argmax(bads),
                                            ["crane.simulate: " + m for _, m in checks])
            # stop_gradient: the code comes out of a custom_vjp, whose integer outputs
            # still carry (zero) tangents that error_if's unvmap_max cannot differentiate
            bad = jax.lax.stop_gradient(res._value) != RESULTS.successful._value
            sol = eqx.error_if(sol, bad, "crane.simulate failed (pass throw=False to get "
                               "the diffrax result code instead)")
    return sol


class _Validity(eqx.Module):
    """Per-lane validity of traced `simulate` inputs, and (static) which inputs were traced."""

    valid: Array
    params: bool = eqx.field(static=True)
    span: bool = eqx.field(static=True)


def _float64(x):
    return jnp.asarray(x, dtype=float) if is_tracer(x) else np.asarray(x, dtype=np.float64)


def _check_options(*, rtol, atol, max_steps, steps_per_segment, saveat, dt0):
    """Eager checks of `simulate`'s numerical options (names and ranges in the message)."""
    for name, v in (("rtol", rtol), ("atol", atol)):
        c = concrete_values(v)
        if c is not None and not (np.ndim(c) == 0 and np.isfinite(c) and c > 0):
            raise ValueError(f"simulate: {name} = {v!r} must be a finite number > 0")
    if isinstance(max_steps, bool) or not isinstance(max_steps, (int, np.integer)) \
            or max_steps < 1:
        raise ValueError(f"simulate: max_steps = {max_steps!r} must be an integer >= 1")
    if steps_per_segment is not None and (
            isinstance(steps_per_segment, bool)
            or not isinstance(steps_per_segment, (int, np.integer)) or steps_per_segment < 1
            or steps_per_segment > MAX_FIXED_STEPS_PER_SEGMENT):
        raise ValueError(f"simulate: steps_per_segment = {steps_per_segment!r} must be an "
                         f"integer in [1, {MAX_FIXED_STEPS_PER_SEGMENT}] (or None: adaptive)")
    if isinstance(saveat, (int, np.integer)) and not isinstance(saveat, bool) and not (
            1 <= saveat <= MAX_OUTPUT_TIMES):
        raise ValueError(f"simulate: saveat = {saveat} output times must be in "
                         f"[1, {MAX_OUTPUT_TIMES}]")
    if isinstance(saveat, bool):
        raise ValueError("simulate: saveat must be None, an int or an array of times, "
                         "got a bool")
    if dt0 is not None:
        c = concrete_values(dt0)
        if c is not None and not (np.ndim(c) == 0 and np.isfinite(c) and c > 0):
            raise ValueError(f"simulate: dt0 = {dt0!r} must be a finite number > 0 (in the "
                             "segment variable s: one segment is 1)")


# Resource budgets of `simulate` (refused up front, with the size in the message).
MAX_OUTPUT_TIMES = 10_000_000
MAX_FIXED_STEPS_PER_SEGMENT = 1_000_000


def _traced_input_checks(params, trolley, hoist, t0, t1, y0, ts, rtol, atol):
    """[(bad, message)] of `simulate`'s inputs as traced predicates (per lane under vmap):
    the CraneParams invariants, t_span, tolerances, output times, y0, and the profiles at
    every segment boundary and midpoint (cable longer than |d - w| / 2, finite values)."""
    checks = list(traced_checks(params))
    if is_tracer(t0, t1):
        checks.append((~(jnp.isfinite(t0) & jnp.isfinite(t1) & (t1 > t0)),
                       "t_span must be finite with t_span[1] > t_span[0]"))
    for name, v in (("rtol", rtol), ("atol", atol)):
        if is_tracer(v):
            checks.append((~(jnp.isfinite(v) & (v > 0)), f"{name} must be finite and > 0"))
    if is_tracer(ts, t0, t1) and ts.shape[0] > 0:
        tol = 1e-12 * (1.0 + jnp.abs(t1))
        bad = (jnp.any(~jnp.isfinite(ts)) | jnp.any(ts < t0 - tol) | jnp.any(ts > t1 + tol)
               | jnp.any(jnp.diff(ts) < 0))
        checks.append((bad, "saveat times must be finite, non-decreasing and inside t_span"))
    if y0 is not None and is_tracer(y0):
        checks.append((jnp.any(~jnp.isfinite(y0)), "y0 must be finite"))
    if is_tracer(params, trolley, hoist, t0, t1):
        b = segment_breakpoints(trolley, hoist, t0, jnp.maximum(t1, t0))
        tm = 0.5 * (b[:-1] + b[1:])
        tt = jnp.concatenate([b[:-1], tm, b[1:]])
        refs = jnp.concatenate([tm, tm, tm])
        L = jax.vmap(hoist.evaluate)(tt, refs)
        F = jax.vmap(trolley.evaluate)(tt, refs)
        lo = 0.5 * jnp.abs(params.trolley_spacing - params.spreader_spacing)
        finite = jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in (*L, *F)]))
        checks.append((~finite, "the trolley and hoist profiles must be finite"))
        checks.append((jnp.any(~(L[0] > lo)),
                       "hoist: the cable length must exceed |d - w| / 2 (trolley_spacing, "
                       "spreader_spacing) [m] at every time, otherwise l of (2.9) is "
                       "imaginary"))
    return checks
