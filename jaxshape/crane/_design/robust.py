"""Robust designs that meet a criterion (issue 20): `MultiPulseDesign` (full-drive pulses,
K per stage), `smooth_max`, `robust_objective` and `optimize_robust`: the fastest command
whose worst case over the samples meets the criterion (Adam on the move time with the
log-sum-exp worst case as a penalised constraint, through vmapped crane simulations,
started from `robust_initial_design`, a linear-model design)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..._progress import Progress, check_progress
from ...numerics import OptimizeResult, optimize, require_x64
from .._models import AbstractCraneModel, FourBar
from .._params import CraneParams
from .._profiles import PiecewiseConstantAcceleration
from .._shapers import (
    HoistPlan,
    TrolleyLimits,
    linear_frequency,
    rigid_body_command,
)
from .checks import check_int, check_model, check_pos
from .samples import (
    UncertaintySamples,
    _pad_profile,
    _window_offsets,
    default_window,
    residual_after_stop,
    uncertainty_samples,
)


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


def _robust_loss(design, data, n, rtol, temperature, model):
    (hoist_prof, samples, distance, limits, start, settle, window, tol, t_ref, mu) = data
    prof = design.profile(distance, limits, start)
    x, stop = _window_offsets(prof, hoist_prof, samples, settle, window, n, rtol, model)
    worst = smooth_max(x, temperature)
    excess = jax.nn.relu(worst / tol - 1.0)
    return stop / t_ref + mu * excess**2, (worst, stop, jnp.max(jnp.abs(x), axis=1))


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


def _stage_loss(x, args):
    """c / tv + 100 max(0, smooth_max(amplitudes) / tol - 1)^2 (the stage version of
    `optimize_robust`'s cost, on the linear model), with (max amplitude [m], c [s], x) as
    auxiliary output: the driver's history then holds every iterate."""
    tv, a, omegas, tol = args
    amp, c = _stage_amplitudes(x[0], x[1], tv, a, omegas)
    R = smooth_max(amp, 1e-3 * tol)
    return c / tv + 100.0 * jax.nn.relu(R / tol - 1.0)**2, (jnp.max(amp), c, x)


@eqx.filter_jit
def _stage_solve(wr, gr, tv, a, omegas, tol, steps, lr0):
    """Adam (`jaxshape.numerics.optimize`, scan loop, cosine-decayed rate from ``lr0`` [s]
    to 5 % of it) on `_stage_loss`; returns the fastest iterate whose max amplitude is
    below tol (else the smallest-amplitude one), the earliest on a tie. One compiled
    program (``tv``, ``a``, ``tol``, ``steps``, ``lr0`` static)."""
    def rate(count):
        return lr0 * (0.05 + 0.95 * 0.5 * (1 + jnp.cos(jnp.pi * count / steps)))

    adam = optax.chain(optax.scale_by_adam(), optax.scale_by_schedule(rate),
                       optax.scale(-1.0))
    res = optimize(_stage_loss, (wr, gr), (tv, a, omegas, tol), optimizer=adam,
                   max_steps=steps, has_aux=True, keep_best=False)
    amp, c, (ws, gs) = res.history["aux"]
    # the selection rule is not the objective's minimum: fastest feasible iterate first
    score = jnp.where(amp <= tol, c, 1e6 + amp)
    score = jnp.where(jnp.isnan(score), jnp.inf, score)
    k = jnp.argmin(score)
    ok = jnp.isfinite(score[k])
    return jnp.where(ok, ws[k], wr), jnp.where(ok, gs[k], gr)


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
    K = check_int("robust_initial_design", "pulses", pulses, 1)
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


class RobustOptimizer(eqx.Module):
    """Options of `optimize_robust` (checked at construction: a ValueError names the field).

    - ``steps`` Adam steps, cosine-decayed rate from ``learning_rate`` [s] to 5 % of it;
    - ``penalty`` [1] and ``margin`` [1] of the penalised constraint R <= (1 - margin) tol;
    - ``temperature`` [m] of the log-sum-exp worst case (None: tolerance / 50);
    - ``n``: window samples per simulation in the objective, ``rtol`` its tolerance;
    - ``verify_n``: window samples of the final check (`residual_after_stop`).
    """

    steps: int = eqx.field(static=True)
    learning_rate: float = eqx.field(static=True)
    penalty: float = eqx.field(static=True)
    margin: float = eqx.field(static=True)
    temperature: float | None = eqx.field(static=True)
    n: int = eqx.field(static=True)
    rtol: float = eqx.field(static=True)
    verify_n: int = eqx.field(static=True)

    def __init__(self, *, steps=80, learning_rate=0.05, penalty=100.0, margin=0.1,
                 temperature=None, n=48, rtol=1e-8, verify_n=600):
        fn = "RobustOptimizer"
        self.steps = check_int(fn, "steps", steps, 1)
        self.learning_rate = check_pos(fn, "learning_rate", learning_rate)
        self.penalty = check_pos(fn, "penalty", penalty)
        self.margin = check_pos(fn, "margin", margin, zero_ok=True, upper=1.0)
        self.temperature = (None if temperature is None
                            else check_pos(fn, "temperature", temperature))
        self.n = check_int(fn, "n", n, 2)
        self.rtol = check_pos(fn, "rtol", rtol, upper=1e-2)
        self.verify_n = check_int(fn, "verify_n", verify_n, 2)


class RobustResult(eqx.Module):
    """What `optimize_robust` returns.

    - ``design`` (`MultiPulseDesign`) and its trolley ``profile``; ``step``: the Adam
      iterate returned; ``initial``: the start design;
    - ``stop_time`` [s] (when the trolley stops), ``move_time`` [s] (start to stop);
    - ``worst_residual`` [m] and ``residuals`` (N,) [m]: verified by `residual_after_stop`;
    - ``feasible``: some iterate met the criterion (if False the least-bad one is returned);
    - ``initial_move_time`` [s], ``initial_worst_residual`` [m]: the start's;
    - ``history``: per step a dict (step, loss, smooth_max_m, stop_time); ``window`` [s];
    - ``optimization``: the driver's `jaxshape.numerics.OptimizeResult` (its history holds
      every iterate in ``history["aux"]``).
    """

    design: MultiPulseDesign
    profile: PiecewiseConstantAcceleration
    stop_time: float
    move_time: float
    worst_residual: float
    residuals: np.ndarray
    feasible: bool
    initial: MultiPulseDesign
    initial_move_time: float
    initial_worst_residual: float
    history: list
    window: float
    step: int
    optimization: OptimizeResult | None = None

    def __repr__(self):
        return (f"RobustResult(feasible={self.feasible}, move_time={self.move_time:.4f} s, "
                f"worst_residual={1e3 * self.worst_residual:.3f} mm, step={self.step}; "
                f"initial move_time={self.initial_move_time:.4f} s, worst_residual="
                f"{1e3 * self.initial_worst_residual:.3f} mm)")


def _robust_vg_args(design, args):
    data, n, rtol, temperature, model = args
    (val, (R, stop, _)), g = jax.value_and_grad(_robust_loss, has_aux=True)(
        design, data, n, rtol, temperature, model)
    return (val, (R, stop, design)), g


def _guarded_adam(schedule, steps):
    """optax Adam with the rate ``schedule(k)`` [s] of step k (tabulated from Python step
    numbers) whose update is zero, and its state kept, when the direction is not finite
    (a failed solve must not move the design)."""

    def init(params):
        return (_ADAM.init(params), jnp.asarray(0))

    rates = jnp.stack([jnp.asarray(schedule(k)) for k in range(steps)])

    def update(g, state, params=None):
        st, count = state
        upd, new = _ADAM.update(g, st, params)
        ok = jnp.all(jnp.stack([jnp.all(jnp.isfinite(u))
                                for u in jax.tree_util.tree_leaves(upd)]))
        upd = jax.tree_util.tree_map(lambda u: jnp.where(ok, u, 0.0), upd)
        new = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), new, st)
        lr = rates[jnp.minimum(count, steps - 1)]
        return (jax.tree_util.tree_map(lambda u: -(lr * u), upd), (new, count + 1))

    return optax.GradientTransformation(init, update)


_ADAM = optax.scale_by_adam()  # one instance: its functions are static jit arguments


def optimize_robust(params: CraneParams, distance, hoist: HoistPlan, limits: TrolleyLimits,
                    samples: UncertaintySamples, *, start=0.0, tolerance=0.05, settle=5.0,
                    window=None, init: MultiPulseDesign | None = None,
                    optimizer: RobustOptimizer = RobustOptimizer(),  # noqa: B008
                    model: AbstractCraneModel = FourBar(),  # noqa: B008
                    progress=None) -> RobustResult:
    """The fastest command whose worst-case residual over ``samples`` meets the criterion.

    Criterion: `residual_after_stop` <= ``tolerance`` [m] (default 50 mm) from ``settle``
    [s] (default 5) after the trolley stops, over a window ``window`` [s] (default
    `default_window`), at every sample. Method (options in ``optimizer``, a
    `RobustOptimizer`):

    1. Design variables: a `MultiPulseDesign` (default ``init``: `robust_initial_design`,
       ZVD in pulse form at the stage frequencies), so distance, rest and the drive limits
       hold for every iterate.
    2. ``steps`` optax Adam steps (cosine-decayed rate from ``learning_rate`` [s]), run by
       `jaxshape.numerics.optimize`, on
       J = t_stop / t_ref + penalty max(0, R / ((1 - margin) tolerance) - 1)^2, R the
       `smooth_max` (log-sum-exp, an upper bound of the sampled max |x|) of the payload
       offsets over all samples and ``n`` window times (vmapped crane simulations,
       reverse mode through diffrax): the move time in the objective and the worst case
       as a penalised constraint, with a ``margin`` for the coarse design grid;
       ``temperature`` [m] of the log-sum-exp defaults to tolerance / 50. A simulation
       that fails inside the solver is evaluated again once at a 100x tighter rtol (kept
       for the later steps); a second failure raises a `RuntimeError` saying so.
    3. Every iterate with R <= tolerance is a candidate; the candidates are checked
       from the fastest on by `residual_after_stop` (``verify_n`` window times, tighter
       rtol) and the first that meets the criterion at every sample is returned.

    ``model``: the crane model simulated (any `AbstractCraneModel`, e.g. a user's own
    subclass; default the four-bar `FourBar`). The initial design stays the linear one.
    ``progress``: the package convention (True: a bar; a callable
    ``progress(done, total, message)``; False/None: silent).

    Returns a `RobustResult`.
    """
    require_x64("crane.optimize_robust")
    fn = "optimize_robust"
    check_model(fn, model)
    check_progress(progress, fn)
    if not isinstance(optimizer, RobustOptimizer):
        raise TypeError(f"{fn}: optimizer must be a RobustOptimizer, got "
                        f"{type(optimizer).__name__}")
    opt = optimizer
    steps, n, rtol = opt.steps, opt.n, opt.rtol
    tolerance = check_pos(fn, "tolerance", tolerance)
    settle = check_pos(fn, "settle", settle, zero_ok=True)
    # the log-sum-exp overestimates the max by at most temperature log(2 N n): scaled with
    # the tolerance (1 mm for 50 mm), so the bound stays a few % of it on any crane
    temperature = tolerance / 50 if opt.temperature is None else opt.temperature
    check_pos(fn, "distance", distance)
    start = check_pos(fn, "start", start, zero_ok=True)
    if not isinstance(samples, UncertaintySamples):
        raise TypeError(f"{fn}: samples must be an UncertaintySamples (uncertainty_samples)")
    window = default_window(params, hoist, samples) if window is None else window
    window = check_pos(fn, "window", window)
    init = robust_initial_design(params, distance, hoist, limits, start=start,
                                 samples=samples, tolerance=tolerance) if init is None else init
    data = _robust_data(params, distance, hoist, limits, samples, start, settle, window,
                        (1 - opt.margin) * tolerance, opt.penalty)
    # cosine decay from learning_rate to 5 % of it (optax's schedule), tabulated per step
    adam = _guarded_adam(optax.cosine_decay_schedule(opt.learning_rate, steps, alpha=0.05),
                         steps)
    with Progress(progress, total=steps + 1, desc=fn) as bar:
        res = None
        while res is None:
            try:
                # one compiled step per iteration: value, gradient and the Adam update in
                # one program (jit="step"), the former loop's arithmetic
                res = optimize(None, init, (data, n, rtol, temperature, model),
                               optimizer=adam, max_steps=steps, has_aux=True,
                               value_and_grad=_robust_vg_args, loop="python", jit="step",
                               callback=lambda k, v: bar.update(1, loss=f"{v:.4g}"))
            except (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError) as err:
                # a simulation of an iterate failed inside the solver (its derivative met a
                # non-finite value; seen at rtol 1e-8 on the 1:10 scale model, not at 1e-10)
                if rtol > 1e-11:
                    rtol = rtol / 100
                    bar.update(0, f"simulation failed; restarting at rtol {rtol:g}")
                    continue
                raise RuntimeError(f"{fn}: a simulation failed inside the solver also at "
                                   f"rtol = {rtol:g} (pass a smaller learning_rate or "
                                   "another start design)") from err
        vals = np.asarray(res.history["value"])
        Rs, stops, designs = res.history["aux"]
        Rs, stops = np.asarray(Rs), np.asarray(stops)
        history, cands = [], []
        for k in range(len(vals)):
            if not np.isfinite(vals[k]):
                break
            R, stop = float(Rs[k]), float(stops[k])
            d = jax.tree_util.tree_map(lambda x, k=k: x[k], designs)
            history.append(dict(step=k, loss=float(vals[k]), smooth_max_m=R, stop_time=stop))
            cands.append((R > tolerance, stop if R <= tolerance else R, k, d))
        if not cands:  # the very first simulation failed: report the start design
            cands = [(True, np.inf, 0, init)]
        cands.sort(key=lambda c: (c[0], c[1], c[2]))
        kw = dict(settle=settle, window=window, n=opt.verify_n, model=model)
        r0, t0_ = residual_after_stop(params, init.profile(distance, limits, start), hoist,
                                      samples, **kw)
        chosen = None
        for bad, _, k, d in cands[:8]:
            r, stop = residual_after_stop(params, d.profile(distance, limits, start), hoist,
                                          samples, **kw)
            if chosen is None:
                chosen = (d, r, stop, k)
            if not bad and np.max(r) <= tolerance:
                chosen = (d, r, stop, k)
                break
        d, r, stop, k = chosen
        feasible = bool(np.max(r) <= tolerance)
        bar.update(1, f"step {k}, t_stop {stop:.3f} s, worst residual "
                   f"{1e3 * np.max(r):.1f} mm ({'meets' if feasible else 'misses'} "
                   f"{1e3 * tolerance:g} mm); start {t0_:.3f} s / {1e3 * np.max(r0):.1f} mm")
    return RobustResult(d, d.profile(distance, limits, start), stop, stop - start,
                        float(np.max(r)), r, feasible, init, t0_ - start, float(np.max(r0)),
                        history, window, k, res)
