"""The closed loop: crane model + delayed feedback as a neutral delay equation."""

import abc
import math
import warnings
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ..._progress import Progress, check_progress
from ...numerics import require_x64
from ...numerics._x64 import concrete_values
from .._controller import AbstractController
from .._solution import CraneSolution, closed_loop_result
from .checks import as_array_tree, finite_number, static_int
from .linear import TWO_PI, check_gain, linear_coefficients

__all__ = ["simulate_feedback", "AbstractDelayFeedback", "DelaySolverOptions"]


class DelaySolverOptions(eqx.Module):
    """Numerical options of the closed-loop delay solve (`jaxshape.numerics.solve_delay`).

    Solver options, not properties of the controller (issue 15): pass them as
    ``solver_options=`` to `simulate_feedback`, `tune_feedback` or
    ``crane.simulate(..., controller=..., solver_options=...)``, the way diffrax takes a
    ``stepsize_controller``.

    - ``steps_per_delay`` (int in [2, 100000], default 24): RK4 steps per delay interval,
      h = delay / steps_per_delay (fourth order in h; the open-loop history before
      switch-on is sampled at h / 2 and interpolated by cubic Hermite polynomials with the
      model's exact derivatives).
    - ``max_steps`` (int in [1, 2^40] or None): budget of delay-solver steps plus open-loop
      output times; None is the delay solver's `MAX_DELAY_STEPS` (2^20). A longer
      grid is refused up front with its size in the message.
    """

    steps_per_delay: int = eqx.field(static=True, default=24)
    max_steps: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        static_int("steps_per_delay", self.steps_per_delay, 2, 100_000, "DelaySolverOptions")
        if self.max_steps is not None:
            static_int("max_steps", self.max_steps, 1, 2**40, "DelaySolverOptions")

    @property
    def step_budget(self) -> int:
        """``max_steps``, or the delay solver's `MAX_DELAY_STEPS` when it is None."""
        from ...numerics._delay import MAX_DELAY_STEPS

        return MAX_DELAY_STEPS if self.max_steps is None else int(self.max_steps)


def _solver_options(options, where, default=None):
    if options is None:
        return DelaySolverOptions() if default is None else default
    if not isinstance(options, DelaySolverOptions):
        raise TypeError(f"{where}: solver_options must be a crane.DelaySolverOptions, got "
                        f"{type(options).__name__}")
    return options


class AbstractDelayFeedback(AbstractController):
    """What the closed loop needs of a delayed-feedback law (`DelayedFeedback` is the
    library's): the loop ``delay`` [s], ``switch_on`` [s], ``gain`` and
    ``servo_bandwidth`` [rad/s], the gain envelope g(t) [m] and the measured angle.
    (The closed-loop integration depends on this interface only, so the law's module
    imports this one and not the other way round.)"""

    gain: eqx.AbstractVar[Any]
    delay: eqx.AbstractVar[Any]
    switch_on: eqx.AbstractVar[Any]
    servo_bandwidth: eqx.AbstractVar[Any]

    @abc.abstractmethod
    def envelope(self, t, L_of_t):
        """g(t) = khat(t) r(t) [m]."""

    @abc.abstractmethod
    def measured(self, phi):
        """The measured sway angle [rad] of the true angle ``phi``."""


def closed_loop_field(t, Y, Yd, dYd, args):
    """Neutral delay equation of model + feedback. Y = (model state, p, pdot), p the feedback
    displacement of the trolley. pddot = d^2/dt^2 [g(t) sin(phi_m(t - tau))] needs the
    DELAYED sway acceleration, i.e. dYd (the neutral term)."""
    model, params, trolley, hoist, fb = args
    n = model.state_size
    y, yd, dyd = Y[:n], Yd[:n], dYd[:n]
    tau = fb.delay
    td = t - tau

    def k3_of(s):
        return params.vertical_cable_projection(hoist.evaluate(s)[0])

    def gfun(s):
        return fb.envelope(s, k3_of)

    # g, g', g'' by nested forward mode (the ramp and a changing k3 both move g)
    def dg(s):
        return jax.jvp(gfun, (s,), (jnp.ones_like(s),))

    (g0, g1), (_, g2) = jax.jvp(dg, (t,), (jnp.ones_like(t),))

    # measured sway phi_m(t - tau) and its first two time derivatives along the delayed motion
    Lz, Lzd, Lzdd = hoist.evaluate(td)
    phi_d = model.sway(yd, Lz, params)
    phid_d = model.sway_rate(yd, Lz, Lzd, params)
    # phi'' (t - tau) = d/dt sway_rate(y, L, Ldot) along (ydot, Ldot, Lddot): the neutral term
    phidd_d = jax.jvp(lambda yy, l_, ld: model.sway_rate(yy, l_, ld, params),
                      (yd, Lz, Lzd), (dyd, Lzd, Lzdd))[1]
    s0 = jnp.sin(phi_d)
    s1 = jnp.cos(phi_d) * phid_d
    s2 = jnp.cos(phi_d) * phidd_d - jnp.sin(phi_d) * phid_d**2
    pdd_exact = g2 * s0 + 2.0 * g1 * s1 + g0 * s2
    ws = fb.servo_bandwidth
    command = g0 * jnp.sin(fb.measured(phi_d))
    pdd_servo = ws**2 * (command - Y[n]) - 2.0 * ws * Y[n + 1]
    pdd = jnp.where(ws > 0, pdd_servo, pdd_exact)
    _, _, acc_o = trolley.evaluate(t)
    L, Lv, La = hoist.evaluate(t)
    dy = model.rhs(y, acc_o + pdd, L, Lv, La, params)
    return jnp.concatenate([dy, jnp.stack([Y[n + 1], pdd])])


class HermiteHistory(eqx.Module):
    """Cubic Hermite interpolant through (t_k, y_k, ydot_k) on a uniform grid: the history of
    the delay equation from an open-loop `simulate` (derivatives from the model's rhs)."""

    t0: Array
    dt: Array
    ys: Array
    dys: Array

    def __call__(self, t):
        from ...numerics._delay import hermite

        m = self.ys.shape[0] - 1
        k = jnp.clip(jnp.floor((t - self.t0) / self.dt).astype(int), 0, m - 1)
        s = (t - self.t0 - k * self.dt) / self.dt
        return hermite(self.ys[k], self.ys[k + 1], self.dys[k], self.dys[k + 1], self.dt, s)


def simulate_feedback(model, params, trolley, hoist, feedback: AbstractDelayFeedback, t_span, *,
                      y0=None, solver_options: DelaySolverOptions | None = None,
                      rtol: float = 1e-10, atol: float = 1e-10, check_limits: bool = True,
                      limits: str = "warn", throw: bool = True,
                      progress=False) -> CraneSolution:
    """Simulate a crane model with the operator profile ``trolley`` plus delayed feedback.

    Before ``feedback.switch_on`` the loop is open: `jaxshape.crane.simulate` (diffrax) runs the
    model for the trolley and hoist profiles and its samples on the delay grid of the last
    delay interval become the history. From switch-on the neutral delay equation
    (`closed_loop_field`) is integrated by `jaxshape.numerics.solve_delay` with
    ``solver_options`` (a `DelaySolverOptions`; default 24 steps per delay). If switch_on
    <= t0 the history is rest (``y0`` or the model's rest state, constant).

    Returns a `CraneSolution` (the type of the open loop: the same fields, filled the same
    way) on the two grids concatenated: the open-loop output grid up to switch-on, then
    the delay grid. Its closed-loop fields are set: ``trolley_velocity``,
    ``trolley_acceleration``, ``feedback_position``, ``gain``, ``loop_gain`` and the peak
    drive demand; ``result`` is the open-loop part's code if that failed, else
    ``RESULTS.delay_nonfinite`` if the delay solve did; ``num_steps`` counts both solvers'
    steps. `jax.vmap` over feedback gains works (the delay fixes the grid: keep it fixed
    in a batch).

    ``feedback.gain`` is K = khat / k_3 (the loop gain is c_4 K: see `DelayedFeedback`);
    the result carries both. ``limits``: what to do when the closed-loop trolley motion
    exceeds ``params.max_trolley_velocity`` / ``max_trolley_acceleration`` (concrete
    results only): "warn" (default, a RuntimeWarning with the peak demand and the limit),
    "raise" (ValueError) or "ignore"; the drive is never saturated. ``rtol``, ``atol``:
    tolerances of the open-loop (diffrax) solve before switch-on. A delay grid beyond
    ``solver_options.max_steps`` is refused up front with its size in the message.
    ``progress``: False/None, True (a tqdm bar) or a callable ``progress(done, total,
    message)`` (`jaxshape._progress`), one unit per stage: the open-loop solve up to
    switch-on and the closed-loop delay solve (each one compiled call).
    """
    from ...numerics._delay import solve_delay
    from .._profiles import as_profile
    from .._simulate import simulate

    require_x64("crane.simulate_feedback")
    where = "crane.simulate_feedback"
    check_progress(progress, where)
    if not isinstance(feedback, AbstractDelayFeedback):
        raise TypeError(f"{where}: feedback must be a DelayedFeedback, got "
                        f"{type(feedback).__name__}")
    opts = _solver_options(solver_options, where)
    steps_per_delay, max_steps = opts.steps_per_delay, opts.step_budget
    if limits not in ("warn", "raise", "ignore"):
        raise ValueError(f"{where}: limits = {limits!r} must be 'warn', 'raise' or 'ignore'")
    finite_number("rtol", rtol, where, lo=0.0, strict=True)
    finite_number("atol", atol, where, lo=0.0, strict=True)
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    if len(t_span) != 2:
        raise ValueError(f"{where}: t_span must be (t0, t1), got {t_span!r}")
    t0, t1 = (float(t) for t in t_span)
    if not (math.isfinite(t0) and math.isfinite(t1) and t1 > t0):
        raise ValueError(f"{where}: t_span = ({t0}, {t1}) must be finite with t1 > t0")
    tau = concrete_values(jnp.asarray(feedback.delay))
    ton = concrete_values(jnp.asarray(feedback.switch_on))
    if tau is None or ton is None:
        raise ValueError("simulate_feedback: feedback.delay and feedback.switch_on must be "
                         "concrete (they fix the time grid); vmap over the gain instead")
    tau, ton = float(tau), float(ton)
    _check_grid_budget(tau, ton, t0, t1, steps_per_delay, max_steps, where)
    gain = concrete_values(jnp.asarray(feedback.gain))
    L_on = hoist.evaluate(jnp.asarray(max(ton, t0)))[0]
    w_on, b_on = linear_coefficients(params, L_on)
    loop_gain = b_on * params.vertical_cable_projection(L_on) * feedback.gain
    lg = concrete_values(loop_gain)
    if gain is not None and gain.ndim == 0 and float(gain) != 0.0 and lg is not None:
        # warn (with the growth rate) when the linearised loop (3.11) at the switch-on cable
        # length lies outside every pocket: loop gain c4 K, gamma = tau / T, nu = c / (2 omega_o)
        check_gain(float(lg), tau * float(w_on) / TWO_PI,
                   float(params.damping) / (2 * float(w_on)))
    with Progress(progress, total=2, desc="simulate_feedback", where=where) as bar:
        n = model.state_size
        h = tau / steps_per_delay
        if ton > t0 + 1e-12:
            if ton - tau < t0 - 1e-12:
                raise ValueError(f"simulate_feedback: switch_on = {ton} s must be at least one "
                                 f"delay ({tau} s) after t0 = {t0} s (the history needs it)")
            n_ol = max(int(np.ceil((ton - tau - t0) / (0.5 * h))), 1)
            ts_a = np.linspace(t0, ton - tau, n_ol + 1)
            ts_b = ton - tau + 0.5 * h * np.arange(1, 2 * steps_per_delay + 1)
            ts_ol = np.concatenate([ts_a, ts_b])
            ol = simulate(model, params, trolley, hoist, (t0, ton), y0=y0, saveat=ts_ol,
                          rtol=rtol, atol=atol, check_limits=check_limits, throw=throw)
            bar.update(1, stage="open loop to switch-on")
            yb = ol.ys[n_ol:]

            def deriv(t, ref, y):
                _, _, a = trolley.evaluate(t, ref)
                L, Lv, La = hoist.evaluate(t, ref)
                return model.rhs(y, a, L, Lv, La, params)

            # The derivative at the switch-on node is its LEFT limit (the history ends there; the
            # solver takes it as phi'(t0-)): a maneuver that stops exactly at switch-on has a
            # jump there, and its right limit made the history's last cubic wrong by O(1) in
            # slope, an O(h) velocity error that the neutral loop never corrects (the trolley
            # drifted by ~1 mm/s at 24 steps per delay, first order in h).
            th = np.asarray(ts_ol[n_ol:])
            refs = th.copy()
            refs[-1] = th[-1] - 0.25 * h
            dyb = jax.vmap(deriv)(jnp.asarray(th), jnp.asarray(refs), yb)
            z = jnp.zeros((yb.shape[0], 2))
            hist = HermiteHistory(t0=jnp.asarray(ton - tau), dt=jnp.asarray(0.5 * h),
                                   ys=jnp.concatenate([yb, z], axis=1),
                                   dys=jnp.concatenate([dyb, z], axis=1))
            ol_part = (np.asarray(ts_ol[:-1]), ol.ys[:-1])
        else:
            if y0 is None:
                L0, Ld0, _ = hoist.evaluate(t0)
                y0 = model.initial_state(params, L0, Ld0)
            hist = jnp.concatenate([jnp.asarray(y0, dtype=float), jnp.zeros(2)])
            ol_part = None
            bar.update(1, stage="rest history")
        args = as_array_tree((model, params, trolley, hoist, feedback))
        # stage_loop: the crane vector fields are expensive to compile (the four-bar's
        # saddle-point solve), trace them once
        sol = solve_delay(closed_loop_field, ton if ton > t0 else t0, t1, hist, tau, args,
                          steps_per_delay=steps_per_delay, stage_loop=True, max_steps=max_steps,
                          throw=throw)
        bar.update(1, stage=f"closed loop, {sol.ts.shape[0] - 1} delay steps")
    ts, ys = sol.ts, sol.ys[:, :n]
    p, pd = sol.ys[:, n], sol.ys[:, n + 1]
    pdd = sol.dys_right[:, n + 1]
    if ol_part is not None:
        ts = jnp.concatenate([jnp.asarray(ol_part[0]), ts])
        ys = jnp.concatenate([ol_part[1], ys])
        k = ol_part[0].shape[0]
        p = jnp.concatenate([jnp.zeros(k), p])
        pd = jnp.concatenate([jnp.zeros(k), pd])
        pdd = jnp.concatenate([jnp.zeros(k), pdd])

    def outs(t, y):
        f, v, a = trolley.evaluate(t)
        L, Lv, _ = hoist.evaluate(t)
        return (model.sway(y, L, params), f, v, a, L, model.sway_rate(y, L, Lv, params),
                model.payload_position(y, L, params), model.constraint_residual(y, L, params))

    sway, f, v, a, L, rate, off, cres = jax.vmap(outs)(ts, ys)
    vel, acc = v + pd, a + pdd
    f_total = f + p
    num_steps = jnp.asarray(sol.ts.shape[0] - 1)
    if ol_part is not None:
        num_steps = num_steps + ol.num_steps
    out = CraneSolution(ts=ts, ys=ys, sway=sway, sway_rate=rate, trolley_position=f_total,
                        cable_length=L, payload_position=off + jnp.stack(
                            [f_total, jnp.zeros_like(f_total)], axis=-1),
                        payload_offset=off, constraint_residual=cres,
                        result=closed_loop_result(
                            sol.result, ol.result if ol_part is not None else None),
                        num_steps=num_steps, trolley_velocity=vel, trolley_acceleration=acc,
                        feedback_position=p, gain=jnp.asarray(feedback.gain, dtype=float),
                        loop_gain=loop_gain, peak_trolley_velocity=jnp.max(jnp.abs(vel)),
                        peak_trolley_acceleration=jnp.max(jnp.abs(acc)))
    if limits != "ignore":
        _check_drive_limits(out, params, limits)
    return out


def _check_grid_budget(tau, ton, t0, t1, steps_per_delay, max_steps, where):
    """Refuse, before anything is allocated, a closed-loop grid (delay-solver steps +
    open-loop output times) beyond ``max_steps``, with its size in the message."""
    n_steps = int(np.ceil((t1 - max(ton, t0)) / tau - 1e-12)) * steps_per_delay
    n_ol = (int(np.ceil((ton - tau - t0) / (0.5 * tau / steps_per_delay))) + 2 * steps_per_delay
            if ton > t0 + 1e-12 else 0)
    if n_steps + n_ol > max_steps:
        raise ValueError(
            f"{where}: the delay grid needs {n_steps} solver steps + {n_ol} open-loop output "
            f"times = {n_steps + n_ol} (delay {tau:.6g} s, steps_per_delay {steps_per_delay}, "
            f"window {t1 - t0:.6g} s), over the budget max_steps = {max_steps}; use a longer "
            "delay, fewer steps per delay, a shorter window or a larger max_steps")


def _check_drive_limits(out, params, limits):
    """Warn or raise when the (concrete) closed loop exceeds the trolley drive limits."""
    for what, peak, name, unit in (
            ("velocity", out.peak_trolley_velocity, "max_trolley_velocity", "m/s"),
            ("acceleration", out.peak_trolley_acceleration, "max_trolley_acceleration",
             "m/s^2")):
        pk, lim = concrete_values(peak), concrete_values(jnp.asarray(getattr(params, name)))
        if pk is None or lim is None or np.ndim(pk) or np.ndim(lim):
            continue
        if np.isfinite(lim) and pk > float(lim) * (1 + 1e-9):
            msg = (f"crane.simulate_feedback: the closed-loop trolley {what} peaks at "
                   f"{float(pk):.6g} {unit}, beyond CraneParams.{name} = {float(lim):.6g} "
                   f"{unit} (the drive is not saturated: lower the gain, ramp it in, or "
                   "raise the limit)")
            if limits == "raise":
                raise ValueError(msg)
            warnings.warn(msg, RuntimeWarning, stacklevel=3)


def simulate_controlled(controller, model, params, trolley, hoist, t_span, *, y0=None,
                        saveat=None, solver_options: DelaySolverOptions | None = None,
                        rtol: float = 1e-10, atol: float = 1e-10, check_limits: bool = True,
                        throw: bool = True) -> CraneSolution:
    """The ``controller=`` branch of `jaxshape.crane.simulate` (issue 8 contract).

    ``crane.simulate(model, params, trolley, hoist, t_span, controller=DelayedFeedback(...))``
    routes here: ``trolley`` / ``hoist`` are the OPERATOR's profiles, the controller's delayed
    term is added to the trolley motion, and the closed loop is integrated by
    `simulate_feedback` with the same ``solver_options`` (identical numbers). Returns a
    `CraneSolution` (with its closed-loop fields set) on the solver's grid (open-loop output
    grid up to switch-on, then the delay grid), so ``saveat`` must be None.
    ``check_limits`` checks the operator profiles against the drive limits (the feedback
    adds to them).
    """
    from .._profiles import as_profile
    from .._simulate import check_profiles

    if not isinstance(controller, AbstractDelayFeedback):
        raise TypeError("crane.simulate: controller must be a jaxshape.crane.DelayedFeedback, "
                        f"got {type(controller).__name__}")
    if saveat is not None:
        raise ValueError("crane.simulate with a controller returns the delay solver's grid "
                         "(CraneSolution.ts): saveat must be None")
    opts = _solver_options(solver_options, "crane.simulate")
    trolley = as_profile(0.0 if trolley is None else trolley)
    hoist = as_profile(hoist)
    t0, t1 = (float(t) for t in t_span)
    if not t1 > t0:
        raise ValueError(f"simulate: t_span = ({t0}, {t1}) must satisfy t_span[1] > t_span[0]")
    tau = concrete_values(jnp.asarray(controller.delay))
    ton = concrete_values(jnp.asarray(controller.switch_on))
    if tau is not None and ton is not None and np.ndim(tau) == 0 and np.ndim(ton) == 0:
        _check_grid_budget(float(tau), float(ton), t0, t1, opts.steps_per_delay,
                           opts.step_budget, "crane.simulate")
    if check_limits:
        check_profiles(params, trolley, hoist, t0, t1)
    return simulate_feedback(model, params, trolley, hoist, controller, (t0, t1), y0=y0,
                             solver_options=opts, rtol=rtol, atol=atol, check_limits=False,
                             throw=throw)
