"""The delayed-position feedback law (3.10) as a crane controller."""

import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ...numerics._x64 import concrete_values
from .closed_loop import AbstractDelayFeedback, simulate_controlled
from .linear import TWO_PI, linear_coefficients

__all__ = ["DelayedFeedback"]


def _smoothstep(x):
    """C^2 ramp 0 -> 1 on [0, 1] (quintic: zero first and second derivatives at both ends)."""
    x = jnp.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


class DelayedFeedback(AbstractDelayFeedback):
    """Delayed-position feedback (3.10): f = f_o + khat r(t) sin(phi(t - delay)).

    - ``gain`` K [1]: K = khat / k_3 of (3.11), k_3 = sqrt(L^2 - (d - w)^2 / 4) at the current
      cable length (so K is the nondimensional gain of the stability chart when L changes).
      **Gain convention:** ``gain`` is K = khat / k_3, NOT the loop gain of the stability
      chart. (2.15) gives the feedback term c_4 (khat / k_3) phi''(t - tau), so the loop gain
      of the crane model is c_4 K (erratum, beyond the seed's list; c_4 = 1 only for the
      simple pendulum): to put the loop at a chart point K_chart pass
      ``gain = K_chart / c_4``. `effective_gain` returns c_4 K; the closed loop's
      `CraneSolution` reports both (``gain`` and ``loop_gain``).
    - ``delay`` tau_d [s], finite and > 0 (it is the whole loop delay: measurement, sampling
      and drive lags are folded into it, see `sensor_delay`).
    - ``switch_on`` [s], finite: the controller acts from this time (end of a shaped
      maneuver). Times are absolute (``t_span[0]`` may be negative), so any finite value is
      meaningful: switch_on <= t_span[0] closes the loop from the start with a rest history
      (the ramp, if any, then already partly done at t_span[0]).
    - ``ramp`` [s], finite and >= 0, or None (default): r(t) rises from 0 to 1 over
      [switch_on, switch_on + ramp] (C^2, quintic); the trolley position, velocity and
      acceleration stay continuous at switch-on, the trolley position is exactly
      f_o + khat r sin(phi(t - tau)) afterwards, so the trolley reaches and holds the
      operator's target as the sway decays. None: four loop delays (ramp = 4 ``delay``,
      about one sway period at the first pocket's delays tau ~ 0.25 T; the ramp's own
      acceleration demand falls as 1 / ramp^2).
      ramp = 0 switches the feedback ACCELERATION on abruptly (position and velocity
      continuous): with the exact drive (servo_bandwidth = 0) the feedback then leaves a
      constant velocity offset, the trolley keeps moving after the sway has decayed and
      never reaches its target (the former default; pass it explicitly to reproduce that).
    - ``servo_bandwidth`` omega_s [rad/s] >= 0: 0 (default) applies the command exactly
      (the trolley position IS f_o + khat r sin(phi(t - tau)): a neutral delay equation). > 0:
      the trolley drive tracks the command through a critically damped servo,
      p'' = omega_s^2 (command - p) - 2 omega_s p' (a retarded equation); its lag ~ 2/omega_s
      is part of the loop delay (see `with_loop_delay`).
    - ``quantization`` [rad] >= 0: encoder resolution; the measured angle is
      Delta round(phi / Delta). Needs a servo (a staircase position command cannot be
      applied exactly).
    - ``sensor_delay`` [s] >= 0: measurement delay, included in ``delay`` (the controller's
      programmed delay is delay - sensor_delay).

    The delay solver's numerical options (steps per delay, step budget) are not fields of
    the controller: pass a `DelaySolverOptions` as ``solver_options=``.

    Drive limits: the feedback adds to the operator's motion; `simulate_feedback` reports
    (warns, or raises with ``limits="raise"``) when the closed-loop trolley velocity or
    acceleration exceeds ``CraneParams.max_trolley_velocity`` /
    ``max_trolley_acceleration``, with the peak demand (it does not saturate the drive).

    Use with ``jaxshape.crane.simulate(model, params, trolley, hoist, t_span,
    controller=DelayedFeedback(...))`` or `simulate_feedback` (same solve: the neutral delay
    equation by `jaxshape.numerics.solve_delay`).
    """

    gain: float | Array
    delay: float | Array
    switch_on: float | Array = 0.0
    ramp: float | Array | None = None
    quantization: float | Array = 0.0
    sensor_delay: float | Array = 0.0
    servo_bandwidth: float | Array = 0.0

    def __check_init__(self):
        for name in ("gain", "delay", "switch_on", "ramp", "quantization", "sensor_delay",
                     "servo_bandwidth"):
            x = getattr(self, name)
            if x is None and name == "ramp" or isinstance(x, jax.core.Tracer):
                continue
            if isinstance(x, (str, bytes, bool, np.bool_)) or x is None \
                    or np.asarray(x).dtype.kind not in "iuf":
                raise TypeError(f"DelayedFeedback.{name} = {x!r}: expected a real number "
                                f"(SI), got {type(x).__name__}")
        d = concrete_values(jnp.asarray(self.delay))
        if d is not None and not np.all(np.isfinite(d) & (d > 0)):
            raise ValueError(f"DelayedFeedback.delay = {d} s is invalid: it must be finite "
                             "and > 0")
        for name in ("gain", "switch_on"):
            v = concrete_values(jnp.asarray(getattr(self, name)))
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"DelayedFeedback.{name} = {v} must be finite")
        for name in ("ramp", "quantization", "sensor_delay", "servo_bandwidth"):
            x = getattr(self, name)
            if x is None:
                continue
            v = concrete_values(jnp.asarray(x))
            if v is not None and not np.all(np.isfinite(v) & (v >= 0)):
                raise ValueError(f"DelayedFeedback.{name} = {v} must be finite and >= 0")
        q = concrete_values(jnp.asarray(self.quantization))
        w = concrete_values(jnp.asarray(self.servo_bandwidth))
        if q is not None and w is not None and np.any((q > 0) & ~(w > 0)):
            raise ValueError(f"DelayedFeedback.quantization = {q} rad needs servo_bandwidth > 0 "
                             "(a quantized, staircase position command cannot be applied "
                             "exactly by the trolley)")
        sd = concrete_values(jnp.asarray(self.sensor_delay))
        if d is not None and sd is not None and np.any(sd >= d):
            raise ValueError(f"DelayedFeedback.sensor_delay = {sd} s must be smaller than "
                             f"the loop delay {d} s (it is folded into it)")

    @classmethod
    def from_period(cls, gain, gamma, params, cable_length, **kw):
        """Delay tau = gamma T with T = 2 pi / omega_o at ``cable_length`` (the (3.17) scaling)."""
        w, _ = linear_coefficients(params, cable_length)
        return cls(gain=gain, delay=gamma * TWO_PI / w, **kw)

    def effective_gain(self, params, cable_length):
        """c_4 K: the gain of (3.11) that the crane model actually sees (see ``gain``)."""
        w, b = linear_coefficients(params, cable_length)
        return b * params.vertical_cable_projection(cable_length) * self.gain

    def measured(self, phi):
        q = self.quantization
        safe = jnp.where(q > 0, q, 1.0)
        return jnp.where(q > 0, jnp.round(phi / safe) * safe, phi)

    @classmethod
    def with_loop_delay(cls, gain, loop_delay, *, sensor_delay=0.0, servo_bandwidth=0.0,
                        **kw):
        """Fold measurement delay and servo lag into a designed loop delay tau_d [s].

        The pure delay of the equation is tau_d - 2 / omega_s (the low-frequency lag of the
        critically damped servo); the controller is programmed with that minus sensor_delay.
        """
        lag = 2.0 / servo_bandwidth if servo_bandwidth > 0 else 0.0
        delay = loop_delay - lag
        if not delay > sensor_delay:
            raise ValueError(f"loop delay {loop_delay} s is shorter than the sensor delay "
                             f"{sensor_delay} s plus the servo lag {lag:.4g} s")
        return cls(gain=gain, delay=delay, sensor_delay=sensor_delay,
                   servo_bandwidth=servo_bandwidth, **kw)

    @property
    def ramp_time(self):
        """The ramp duration [s] in use: ``ramp``, or 4 ``delay`` when ``ramp`` is None."""
        return 4.0 * self.delay if self.ramp is None else self.ramp

    def closed_loop(self, model, params, trolley, hoist, t_span, *, y0=None, saveat=None,
                    solver_options=None, rtol: float = 1e-10, atol: float = 1e-10,
                    check_limits: bool = True, throw: bool = True):
        """The closed loop of ``crane.simulate(..., controller=self)``: the neutral delay
        equation integrated by `simulate_feedback` on the delay grid, with
        ``solver_options`` (a `DelaySolverOptions`, default 24 steps per delay). Returns a
        `CraneSolution` with its closed-loop fields set; ``saveat`` must be None."""
        return simulate_controlled(self, model, params, trolley, hoist, t_span, y0=y0,
                                   saveat=saveat, solver_options=solver_options, rtol=rtol,
                                   atol=atol, check_limits=check_limits, throw=throw)

    def envelope(self, t, L_of_t):
        """g(t) = khat(t) r(t) = K k_3(L(t)) r(t) [m] (a scalar function of t)."""
        def g(s):
            ramp = jnp.asarray(self.ramp_time, dtype=float)
            x = (s - self.switch_on) / jnp.where(ramp > 0, ramp, 1.0)
            r = jnp.where(ramp > 0, _smoothstep(x), 1.0)
            return self.gain * L_of_t(s) * r
        return g(t)

