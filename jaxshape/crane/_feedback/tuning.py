"""Design in the stability pockets (maximum damping, boundaries) and in the time domain."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..._progress import Progress, check_progress
from ...numerics import require_x64
from ...numerics._x64 import concrete_values
from .checks import as_array_tree, finite_number, is_concrete, module_repr, static_int
from .closed_loop import DelaySolverOptions, HermiteHistory, _solver_options, closed_loop_field
from .controller import DelayedFeedback
from .linear import MAX_CHAIN_GUESSES, StabilityChart, rightmost_core

__all__ = ["max_damping", "pocket_optima", "trace_pocket_boundary", "tune_feedback",
           "DampingOptimum", "PocketOptimum", "FeedbackTuning"]


# Adam on sigma(K, gamma) through `numerics.optimize` (issue 15: one optimization driver);
# the projection keeps the iterate in the neutral-stable strip |K| < 1 at positive delays.
_K_MAX, _GAMMA_MIN = 0.999, 1e-3


class DampingOptimum(eqx.Module):
    """Best (K, gamma) found by `max_damping`.

    - ``K`` [1]: the LOOP gain of (3.11), K = c_4 khat / k_3 (the stability chart's K; for
      the crane models pass ``DelayedFeedback(gain=K / c_4)``, see `DelayedFeedback`);
    - ``gamma`` [1]: the delay tau_d / T, T = 2 pi / omega_o;
    - ``sigma``, ``lam``: Re z and Im z of the rightmost root there [omega_o] (decay rate
      -sigma omega_o in 1/s);
    - ``path`` (steps, 3): (K, gamma, sigma) at every evaluated iterate of the ascent;
    - ``iterations``: steps evaluated; ``message``: why the optimizer stopped.
    """

    K: Array
    gamma: Array
    sigma: Array
    lam: Array
    path: Array
    iterations: Array
    stop_code: Array

    @property
    def message(self) -> str:
        from ...numerics import OptimizeResult

        return OptimizeResult.message.fget(self)

    def __repr__(self):
        return module_repr(self, ("K", "gamma", "sigma", "lam", "path", "iterations"),
                           [("message", repr(self.message))] if is_concrete(self) else [])


def _sigma_objective(x, args):
    nu, n_chain = args
    # aux: the iterate itself, so the history is the path (K, gamma) of the ascent
    return rightmost_core(x[0], x[1], nu, n_chain, 60).real, x


@eqx.filter_jit
def _ascent(nu, x0, lr, steps, n_chain):
    import optax

    from ...numerics import box_projection, optimize

    # the step decays geometrically to 2 % of lr: the optimum is a kink (two roots tie)
    opt = optax.adam(optax.exponential_decay(lr, transition_steps=steps, decay_rate=0.02))
    return optimize(lambda x, a: _sigma_objective(x, (a, n_chain)), x0, nu, optimizer=opt,
                    max_steps=steps, loop="scan", has_aux=True,
                    projection=box_projection(jnp.array([-_K_MAX, _GAMMA_MIN]),
                                              jnp.array([_K_MAX, jnp.inf])))


def max_damping(nu, K0, gamma0, *, steps: int = 300, lr: float = 0.02,
                n_chain: int = 12) -> DampingOptimum:
    """Loop gain and delay of maximum damping (most negative sigma) near (K0, gamma0).

    ``nu`` = mu / omega_o (relative damping of the pendulum), ``K0`` the starting loop gain
    K of (3.11) (the chart's K = c_4 khat / k_3, not `DelayedFeedback.gain`), ``gamma0`` the
    starting delay tau_d / T. Adam (optax, step lr decaying to 2 % over ``steps``) through
    `jaxshape.numerics.optimize` on sigma(K, gamma) = Re of `rightmost_root`, whose gradient
    is the implicit one; the iterate is projected onto |K| <= 0.999, gamma >= 0.001. The
    optimum of a rightmost root is typically where two roots tie (the pendulum root and a
    neutral-chain root): sigma is not smooth there, so the step decays geometrically and the
    best iterate (lowest sigma) is returned. Start inside the pocket you want.
    """
    require_x64("crane.max_damping")
    where = "crane.max_damping"
    steps = static_int("steps", steps, 1, 100_000, where)
    n_chain = static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    finite_number("lr", lr, where, lo=0.0, strict=True)
    finite_number("nu", nu, where)
    finite_number("K0", K0, where)
    finite_number("gamma0", gamma0, where, lo=0.0)
    return _max_damping(jnp.asarray(nu, dtype=float), jnp.array([K0, gamma0], dtype=float),
                        jnp.asarray(lr, dtype=float), steps, n_chain)


@eqx.filter_jit
def _max_damping(nu, x0, lr, steps, n_chain):
    # one compiled call: the ascent and the root at the best iterate (an eager call is one
    # dispatch, issue 18)
    res = _ascent(nu, x0, lr, steps, n_chain)
    xb = res.params
    z = rightmost_core(xb[0], xb[1], nu, n_chain, 60)
    h = res.history
    path = jnp.concatenate([h["aux"], h["value"][:, None]], axis=1)
    return DampingOptimum(K=xb[0], gamma=xb[1], sigma=z.real, lam=z.imag, path=path,
                          iterations=res.iterations, stop_code=res.stop_code)


class PocketOptimum(eqx.Module):
    """One stability pocket of a chart and its maximum damping (`pocket_optima`).

    ``label`` (the connected-component label), ``cells`` (grid cells), ``K_range``,
    ``gamma_range`` (its extent on the grid), ``start`` = (K, gamma, sigma) of its most
    damped grid cell, ``optimum`` (the `DampingOptimum` of the ascent from there) and
    ``inside`` (whether the optimum's nearest grid cell belongs to the same pocket). K is
    the loop gain of (3.11), gamma = tau_d / T, sigma in units of omega_o.
    """

    label: int = eqx.field(static=True)
    cells: int = eqx.field(static=True)
    K_range: tuple
    gamma_range: tuple
    start: tuple
    optimum: DampingOptimum
    inside: bool = eqx.field(static=True)

    def __repr__(self):
        o = self.optimum
        return (f"PocketOptimum(label={self.label}, cells={self.cells}, K_range="
                f"({self.K_range[0]:.4g}, {self.K_range[1]:.4g}), gamma_range="
                f"({self.gamma_range[0]:.4g}, {self.gamma_range[1]:.4g}), optimum: K="
                f"{float(o.K):.6g}, gamma={float(o.gamma):.6g}, sigma={float(o.sigma):.6g}, "
                f"inside={self.inside})")


def pocket_optima(chart: StabilityChart, *, min_cells: int = 4, steps: int = 300,
                  lr: float | None = None, n_chain: int = 12,
                  progress=False) -> list[PocketOptimum]:
    """Maximum damping in EVERY stability pocket of a chart (not only the first).

    The pockets are the connected components (4-neighbour, `scipy.ndimage.label`), with at
    least ``min_cells`` cells, of the cells where the feedback ADDS damping, sigma < -nu (the
    K = 0 value): near K = 0 the chart is stable for every delay (sigma = -nu -
    K sin(2 pi gamma) / 2 + O(K^2)), and that weakly stable strip joins all pockets into one
    stable set, so "stable" alone cannot separate them. In each, `max_damping` starts from
    the grid cell of most negative sigma; the Adam step is scaled to the pocket's extent
    (default lr = 0.02 x min(1, smaller side / 0.5), `max_damping`'s 0.02 for the first pocket)
    so the ascent stays inside it. Returns one `PocketOptimum` per pocket, sorted by the
    delay of its start. ``progress``: False/None, True (a tqdm bar) or a callable
    ``progress(done, total, message)``, one unit per pocket (`jaxshape._progress`).
    """
    from scipy import ndimage

    where = "crane.pocket_optima"
    check_progress(progress, where)
    if not isinstance(chart, StabilityChart):
        raise TypeError(f"{where}: chart must be a StabilityChart, got {type(chart).__name__}")
    min_cells = static_int("min_cells", min_cells, 1, 2**31 - 1, where)
    steps = static_int("steps", steps, 1, 100_000, where)
    if lr is not None:
        finite_number("lr", lr, where, lo=0.0, strict=True)
    sig = np.asarray(chart.sigma)
    K = np.asarray(chart.K)
    g = np.asarray(chart.gamma)
    nu = float(concrete_values(jnp.asarray(chart.nu)))
    lab, n = ndimage.label(np.isfinite(sig) & (sig < -nu - 1e-9))
    labels = [i for i in range(1, n + 1) if (lab == i).sum() >= min_cells]
    out = []
    with Progress(progress, total=len(labels), desc="pocket_optima", where=where) as bar:
        for i in labels:
            m = lab == i
            ig, ik = np.nonzero(m)
            j = np.argmin(np.where(m, sig, np.inf))
            jg, jk = divmod(int(j), sig.shape[1])
            k_rng = (float(K[ik.min()]), float(K[ik.max()]))
            g_rng = (float(g[ig.min()]), float(g[ig.max()]))
            side = max(min(k_rng[1] - k_rng[0], g_rng[1] - g_rng[0]), 1e-3)
            step = lr if lr is not None else 0.02 * min(1.0, side / 0.5)
            opt = max_damping(chart.nu, float(K[jk]), float(g[jg]), steps=steps, lr=step,
                              n_chain=n_chain)
            ko, go = float(opt.K), float(opt.gamma)
            near = lab[int(np.argmin(np.abs(g - go))), int(np.argmin(np.abs(K - ko)))]
            out.append(PocketOptimum(label=i, cells=int(m.sum()), K_range=k_rng,
                                     gamma_range=g_rng,
                                     start=(float(K[jk]), float(g[jg]), float(sig[jg, jk])),
                                     optimum=opt, inside=bool(near == i)))
            bar.update(1, pocket=i, sigma=f"{float(opt.sigma):.4f}")
    out.sort(key=lambda d: (d.start[1], d.start[0]))
    return out


@eqx.filter_jit
def _sigma_and_grad(nu, x, n_chain):
    return jax.value_and_grad(lambda y: rightmost_core(y[0], y[1], nu, n_chain, 60).real)(x)


def trace_pocket_boundary(nu, K0, gamma0, *, ds: float = 0.01, max_points: int = 400,
                          n_chain: int = 12, gamma_max: float | None = None,
                          direction: int = 1, progress=False):
    """Trace the boundary sigma(K, gamma) = 0 of the pocket containing (K0, gamma0).

    Pseudo-arclength continuation of the one equation sigma = Re z_rightmost = 0 in the plane
    (K, gamma): predictor along the tangent (grad sigma rotated by 90 degrees), corrector
    Newton along grad sigma (minimum-norm step); the gradient is the implicit derivative of the
    rightmost root, so the corners where the rightmost root changes branch are crossed by the
    corrector. Starts from the boundary point found by bisection from (K0, gamma0) (inside,
    sigma < 0) towards larger K. Stops on closing the loop or leaving |K| < 1, gamma > 0 (or
    gamma > gamma_max). ``direction`` = +1 / -1 picks the sense of travel. Returns an (m, 2)
    numpy array of (K, gamma) (K the loop gain of (3.11), gamma = tau_d / T).
    ``progress``: False/None, True (a tqdm bar) or a callable ``progress(done, total,
    message)``, one unit per traced point (total ``max_points``, an upper bound).
    """
    require_x64("crane.trace_pocket_boundary")
    where = "crane.trace_pocket_boundary"
    check_progress(progress, where)
    finite_number("ds", ds, where, lo=0.0, strict=True)
    max_points = static_int("max_points", max_points, 1, 1_000_000, where)
    n_chain = static_int("n_chain", n_chain, 1, MAX_CHAIN_GUESSES, where)
    if direction not in (1, -1):
        raise ValueError(f"{where}: direction = {direction!r} must be +1 or -1")
    if gamma_max is not None:
        finite_number("gamma_max", gamma_max, where, lo=0.0, strict=True)
    for name, v in (("nu", nu), ("K0", K0), ("gamma0", gamma0)):
        finite_number(name, v, where)
    nu = jnp.asarray(nu, float)

    def sig(x):
        v, g = _sigma_and_grad(nu, jnp.asarray(x, float), int(n_chain))
        return float(v), np.asarray(g)

    s0, _ = sig([K0, gamma0])
    if not s0 < 0:
        raise ValueError(f"trace_pocket_boundary: (K0, gamma0) = ({K0}, {gamma0}) is not inside "
                         f"a pocket (sigma = {s0:.4g} >= 0)")
    lo, hi = float(K0), 0.999
    if sig([hi, gamma0])[0] < 0:
        raise ValueError("trace_pocket_boundary: no boundary between K0 and K = 0.999 at gamma0")
    for _ in range(50):
        mid = 0.5 * (lo + hi)
        if sig([mid, gamma0])[0] < 0:
            lo = mid
        else:
            hi = mid
    x = np.array([0.5 * (lo + hi), gamma0])
    pts = [x.copy()]
    _, g = sig(x)
    tang = direction * np.array([-g[1], g[0]]) / np.linalg.norm(g)
    with Progress(progress, total=max_points, desc="trace_pocket_boundary",
                  where=where) as bar:
        for _ in range(max_points):
            xp = x + ds * tang
            for _ in range(8):
                v, g = sig(xp)
                xp = xp - v * g / max(float(g @ g), 1e-300)
                if abs(v) < 1e-12:
                    break
            if not np.all(np.isfinite(xp)):
                break
            _, g = sig(xp)
            new_t = np.array([-g[1], g[0]]) / np.linalg.norm(g)
            if new_t @ tang < 0:
                new_t = -new_t
            step = xp - x
            if np.linalg.norm(step) > 0:
                # follow the secant through corners (the gradient turns abruptly there)
                sec = step / np.linalg.norm(step)
                new_t = new_t if new_t @ sec > 0.5 else sec
            x, tang = xp, new_t
            pts.append(x.copy())
            bar.update(1, K=f"{x[0]:.4f}", gamma=f"{x[1]:.4f}")
            if abs(x[0]) >= 0.999 or x[1] <= 0 or (gamma_max is not None and x[1] > gamma_max):
                break
            if len(pts) > 10 and np.linalg.norm(x - pts[0]) < 1.5 * ds:
                break
    return np.array(pts)


# ====================================================================== design in the time domain
class FeedbackTuning(eqx.Module):
    """Result of `tune_feedback`.

    - ``gain`` [1]: the tuned `DelayedFeedback.gain`, K = khat / k_3 (NOT the loop gain:
      the crane model's loop gain is c_4 K, see `DelayedFeedback`);
    - ``delay`` [s]: the tuned loop delay tau_d;
    - ``objective`` [m]: the soft maximum of the payload sway over the window there;
    - ``path`` (steps, 3): (gain, delay [s], objective [m]) at every evaluated iterate;
    - ``iterations``: steps evaluated; ``message``: why the optimizer stopped.
    """

    gain: Array
    delay: Array
    objective: Array
    path: Array
    iterations: Array
    stop_code: Array

    @property
    def message(self) -> str:
        from ...numerics import OptimizeResult

        return OptimizeResult.message.fget(self)

    def __repr__(self):
        return module_repr(self, ("gain", "delay", "objective", "path", "iterations"),
                           [("message", repr(self.message))] if is_concrete(self) else [])


def _tuning_value_and_grad(x, model, params, trolley, hoist, fb0, hist, t_on, d0, t_samples,
                           n_per, n_int, pnorm):
    # Not jitted here: `_tuning_step_jit` compiles `_tuning_step` around it (one program,
    # no nested jit).
    from ...numerics._delay import solve_delay

    n = model.state_size

    def objective(x):
        fb = eqx.tree_at(lambda f: (f.gain, f.delay), fb0, (x[0], x[1] * d0))
        sol = solve_delay(closed_loop_field, t_on, None, hist, fb.delay,
                          (model, params, trolley, hoist, fb), steps_per_delay=n_per,
                          n_intervals=n_int, stage_loop=True, throw=False)
        ys = sol.evaluate(t_samples)[:, :n]
        L = jax.vmap(lambda t: hoist.evaluate(t)[0])(t_samples)
        x_cg = jax.vmap(lambda y, l_: model.payload_position(y, l_, params)[0])(ys, L)
        # soft maximum of |sway| over the window: the p-norm mean (-> max as p grows)
        return jnp.mean(jnp.abs(x_cg) ** pnorm) ** (1.0 / pnorm)

    # forward mode, two tangents in one vmapped pass (the four-bar's lineax solve is cheaper
    # to differentiate forwards than to reverse through the delay scan)
    vals, ders = jax.vmap(lambda e: jax.jvp(objective, (x,), (e,)))(jnp.eye(2))
    return vals[0], ders


def tune_feedback(model, params, trolley, hoist, feedback: DelayedFeedback, t_measure: float,
                  t_end: float, *, steps: int = 30, lr: float = 0.03,
                  delay_bounds: tuple[float, float] | None = None,
                  solver_options: DelaySolverOptions | None = None, pnorm: float = 8.0,
                  n_samples: int = 240, y0=None, progress=False) -> FeedbackTuning:
    """Tune (gain, delay) of ``feedback`` for the sway over [t_measure, t_end] by gradient.

    Objective: the p-norm mean (a soft maximum) of the payload's horizontal CG offset
    relative to the trolley [m] on ``n_samples`` times in [t_measure, t_end], from the closed
    loop integrated by `jaxshape.numerics.solve_delay` (the neutral delay equation of
    `simulate_feedback`, from ``feedback.switch_on``; the open-loop history is computed once,
    it depends on neither the gain nor the delay). The gradient with respect to the gain AND
    the delay is taken through the delay solver (forward mode; the step h = delay / N moves
    with the delay); Adam (optax) in (gain, delay / delay_0) with the delay projected onto
    ``delay_bounds`` [s] (default 0.3x-2x the initial delay). Not the asymptotic damping: a
    finite-time objective, where the switch-on transient counts. The open loop runs from
    t = 0 (state ``y0``, default rest). Verify the result with
    `simulate_feedback` and `check_gain` (the objective window does not guarantee stability).
    ``solver_options``: a `DelaySolverOptions` (default 12 steps per delay here, half of
    `simulate_feedback`'s: the objective is a smooth norm over many samples). The Adam
    loop is `jaxshape.numerics.optimize` (``loop="python"``, best iterate kept).
    ``progress``: False/None, True (a tqdm bar) or a callable ``progress(done, total,
    message)``, one unit per gradient step (`jaxshape._progress`).
    """
    import optax

    from ...numerics import box_projection, optimize
    from .._profiles import as_profile
    from .._simulate import simulate

    require_x64("crane.tune_feedback")
    where = "crane.tune_feedback"
    check_progress(progress, where)
    if not isinstance(feedback, DelayedFeedback):
        raise TypeError(f"{where}: feedback must be a DelayedFeedback, got "
                        f"{type(feedback).__name__}")
    steps = static_int("steps", steps, 1, 100_000, where)
    opts = _solver_options(solver_options, where, DelaySolverOptions(steps_per_delay=12))
    steps_per_delay, budget = opts.steps_per_delay, opts.step_budget
    n_samples = static_int("n_samples", n_samples, 1, 10_000_000, where)
    finite_number("lr", lr, where, lo=0.0, strict=True)
    finite_number("pnorm", pnorm, where, lo=1.0)
    finite_number("t_measure", t_measure, where)
    finite_number("t_end", t_end, where)
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    d0 = float(concrete_values(jnp.asarray(feedback.delay)))
    ton = float(concrete_values(jnp.asarray(feedback.switch_on)))
    lo, hi = delay_bounds if delay_bounds is not None else (0.3 * d0, 2.0 * d0)
    if not 0 < lo < hi < math.inf:
        raise ValueError(f"tune_feedback: delay_bounds = {(lo, hi)} must satisfy "
                         "0 < lo < hi < inf")
    if not ton < t_measure < t_end:
        raise ValueError(f"tune_feedback: need switch_on < t_measure < t_end, got {ton}, "
                         f"{t_measure}, {t_end}")
    if not ton - hi > 0:
        raise ValueError(f"tune_feedback: switch_on = {ton} s must exceed the largest delay "
                         f"{hi} s (the history comes from the open-loop solve from t = 0)")
    n = model.state_size
    # open-loop history on [switch_on - hi, switch_on], fine fixed grid (Hermite, exact rhs
    # derivatives): independent of the tuned parameters, so computed once
    dt = min(0.02, (hi - lo) / 50)
    m = int(np.ceil(hi / dt))
    n_int = int(np.ceil((t_end - ton) / lo)) + 1
    if n_int * steps_per_delay + m > budget:
        raise ValueError(f"{where}: the delay grid needs {n_int} x {steps_per_delay} steps + "
                         f"{m} history samples, over the budget of {budget} "
                         "(raise the lower delay bound or shorten the window)")
    ts_h = ton - hi + (hi / m) * np.arange(m + 1)
    ts_ol = np.concatenate([[0.0], ts_h]) if ts_h[0] > 0 else ts_h
    ol = simulate(model, params, trolley, hoist, (0.0, ton), y0=y0, saveat=ts_ol, rtol=1e-10,
                  atol=1e-10)
    yb = ol.ys[-(m + 1):]

    def deriv(t, ref, y):
        _, _, a = trolley.evaluate(t, ref)
        L, Lv, La = hoist.evaluate(t, ref)
        return model.rhs(y, a, L, Lv, La, params)

    # left limit at the switch-on node (see `simulate_feedback`)
    refs = np.array(ts_h, dtype=float)
    refs[-1] = ts_h[-1] - 0.25 * (hi / m)
    dyb = jax.vmap(deriv)(jnp.asarray(ts_h), jnp.asarray(refs), yb)
    z = jnp.zeros((yb.shape[0], 2))
    hist = HermiteHistory(t0=jnp.asarray(ton - hi), dt=jnp.asarray(hi / m),
                           ys=jnp.concatenate([yb, z], axis=1),
                           dys=jnp.concatenate([dyb, z], axis=1))
    t_samples = jnp.linspace(t_measure, t_end, int(n_samples))
    args = as_array_tree((model, params, trolley, hoist, feedback))
    fb0 = args[4]
    opt = optax.adam(optax.exponential_decay(lr, transition_steps=max(int(steps), 1),
                                             decay_rate=0.1))
    # (the schedule decays the step: the finite-time objective is a soft max of oscillating
    # samples, rough on the scale of a few per cent of the delay). jit=False: the driver
    # calls the compiled `_tuning_step_jit` and applies the Adam update and the projection
    # op by op, the arithmetic of the former hand-written loop (its compiled, fused update
    # differs by an ulp per iterate, which this rough objective amplifies: fig-3.8's tuned K
    # moved by 8e-10 relative)
    x0 = jnp.array([float(concrete_values(jnp.asarray(feedback.gain))), 1.0])
    opt_args = (*args[:4], fb0, hist, jnp.asarray(ton), jnp.asarray(d0), t_samples,
                int(steps_per_delay), n_int, float(pnorm))
    with Progress(progress, total=int(steps), desc="tune_feedback", where=where) as bar:
        res = optimize(None, x0, opt_args, optimizer=opt, max_steps=int(steps),
                       value_and_grad=_tuning_step_jit, has_aux=True, loop="python",
                       jit=False,
                       projection=box_projection(jnp.array([-jnp.inf, lo / d0]),
                                                 jnp.array([jnp.inf, hi / d0])),
                       callback=((lambda k, v: bar.update(1, objective=f"{v:.4g} m"))
                                 if bar.active else None))
    xs = res.history["aux"]
    path = jnp.stack([xs[:, 0], xs[:, 1] * d0, res.history["value"]], axis=1)
    return FeedbackTuning(gain=res.params[0], delay=res.params[1] * d0, objective=res.value,
                          path=path, iterations=res.iterations, stop_code=res.stop_code)


def _tuning_step(x, args):
    """``numerics.optimize``'s value_and_grad for `tune_feedback`: ((objective, x), grad)
    (module level, so the compiled step is shared between calls)."""
    val, g = _tuning_value_and_grad(x, *args)
    return (val, x), g


_tuning_step_jit = eqx.filter_jit(_tuning_step)
