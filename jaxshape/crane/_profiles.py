"""Trolley and hoist motion profiles: position, velocity and acceleration as functions of t.

A profile is an `equinox.Module`; its array fields are differentiable. The trolley position
f(t) and the cable length L(t) of (2.1) are both given by profiles.

- `Constant(value)`: a fixed position (e.g. a fixed cable length).
- `PiecewiseConstantAcceleration(switch_times, levels, ...)`: the acceleration jumps to
  ``levels[i]`` at ``switch_times[i]`` (zero before the first switch). Position and velocity
  are the exact piecewise quadratic / linear integrals, written with ramps (t - t_i)_+ so
  they are smooth functions of the switching times.
- `SmoothProfile(fn)`: any differentiable function of t (velocity and acceleration by
  forward-mode autodiff).

**Discontinuities.** A piecewise-constant acceleration makes the vector field jump at the
switching times; an adaptive integrator that steps across a jump loses its order and, worse,
the solution's derivative with respect to the switching time is lost (the Heaviside step has
zero derivative). `simulate` therefore integrates piecewise: it takes the union of all
profiles' `breakpoints`, maps each segment [b_k, b_k+1] onto [k, k+1] (t = b_k + (s - k)
(b_k+1 - b_k)), and integrates in s with the integer boundaries as diffrax ``jump_ts``. The
switching times then enter the solve only through smooth segment lengths, so `jax.grad`
with respect to them is exact. The piece of a profile is selected by a reference time
``ref`` inside the segment (its midpoint), never by comparing t with a switching time:
see `AbstractProfile.evaluate`.
"""

import abc

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics._x64 import concrete_values, is_tracer


class AbstractProfile(eqx.Module):
    """A prescribed motion x(t) with its first two derivatives (SI units of the quantity)."""

    @abc.abstractmethod
    def evaluate(self, t: ArrayLike, ref: ArrayLike | None = None) -> tuple[Array, Array, Array]:
        """(position, velocity, acceleration) at scalar time t.

        ``ref`` selects the piece of a piecewise profile (a time strictly inside the same
        smooth piece as t; default t itself). Smooth profiles ignore it.
        """

    @property
    def breakpoints(self) -> Array:
        """Times where the acceleration may jump (shape (k,), possibly empty)."""
        return jnp.zeros((0,))

    def position(self, t: ArrayLike) -> Array:
        """x(t) at time(s) t [s] (any shape). Non-finite t: a ValueError when concrete;
        traced (under jit/vmap/grad), NaN at that t, for every profile alike."""
        return _vectorised(lambda s: self.evaluate(s)[0], t, "position")

    def velocity(self, t: ArrayLike) -> Array:
        """dx/dt at time(s) t [s]; non-finite t as in `position`."""
        return _vectorised(lambda s: self.evaluate(s)[1], t, "velocity")

    def acceleration(self, t: ArrayLike) -> Array:
        """d^2x/dt^2 at time(s) t [s]; non-finite t as in `position`."""
        return _vectorised(lambda s: self.evaluate(s)[2], t, "acceleration")


def _vectorised(fn, t, what="position"):
    c = concrete_values(t)
    if c is not None:
        if c.dtype.kind not in "iuf" or isinstance(t, (bool, np.bool_)):
            raise TypeError(f"profile.{what}: t = {t!r}: expected a real time (s)")
        if not np.all(np.isfinite(c)):
            raise ValueError(f"profile.{what}: t = {c.tolist() if c.size < 8 else c!r} s "
                             "must be finite")
    t = jnp.asarray(t, dtype=float)
    if t.ndim == 0:
        out = fn(t)
    else:
        out = jax.vmap(fn)(t.ravel()).reshape(t.shape)
    if c is None:
        # traced t: NaN where t is not finite, whatever the profile (a Constant would
        # otherwise return its value at t = NaN, a piecewise profile a NaN)
        out = jnp.where(jnp.isfinite(t), out, jnp.nan)
    return out


def _check_real(name, x):
    """TypeError naming ``name`` unless ``x`` is real (numbers, nested lists, arrays)."""
    if is_tracer(x):  # a tracer, or a list holding one (checked where concrete)
        return
    try:
        kind = np.asarray(x).dtype.kind
    except (TypeError, ValueError):
        kind = "O"
    if isinstance(x, (str, bytes, bool, np.bool_)) or x is None or kind not in "iuf":
        raise TypeError(f"{name} = {x!r}: expected real numbers (SI)")


class Constant(AbstractProfile):
    """x(t) = value: a trolley at rest or a fixed cable length."""

    value: Array

    def __init__(self, value: ArrayLike):
        if isinstance(value, (str, bytes, bool, np.bool_)) or value is None or (
                not isinstance(value, jax.core.Tracer)
                and np.asarray(value).dtype.kind not in "iuf"):
            raise TypeError(f"Constant profile value = {value!r}: expected a real number "
                            "(SI units: m for a position or cable length)")
        if not is_tracer(value) and np.ndim(value) != 0:
            raise ValueError(f"Constant profile value has shape {np.shape(value)}: expected "
                             "a scalar (m); for a batch build the profile inside jax.vmap")
        self.value = jnp.asarray(value, dtype=float)

    def __check_init__(self):
        v = concrete_values(self.value)
        if v is not None and not np.all(np.isfinite(v)):
            raise ValueError(f"Constant profile value = {v.tolist()} must be finite")

    def evaluate(self, t, ref=None):
        z = jnp.zeros_like(self.value)
        return self.value, z, z


class PiecewiseConstantAcceleration(AbstractProfile):
    """Acceleration ``levels[i]`` from ``switch_times[i]`` to ``switch_times[i+1]``.

    a(t) = sum_i (levels[i] - levels[i-1]) H(t - t_i) (levels[-1] := 0),
    v(t) = v0 + sum_i Delta a_i (t - t_i)_+,
    x(t) = x0 + v0 (t - t_start) + sum_i Delta a_i (t - t_i)_+^2 / 2,

    with x0, v0 the position and velocity at ``start_time`` (acceleration zero before the
    first switch). The last level holds after the last switch (end a maneuver with 0).
    Switching times must be non-decreasing and >= start_time (checked when concrete).

    Example, a bang-coast-bang (SS) transfer of 50 m at 0.5 m/s^2 with 3 m/s top speed:
    ``PiecewiseConstantAcceleration([0, 6, 16.667, 22.667], [0.5, 0, -0.5, 0])``.
    """

    switch_times: Array
    levels: Array
    initial_position: Array
    initial_velocity: Array
    start_time: Array

    def __init__(self, switch_times: ArrayLike, levels: ArrayLike,
                 initial_position: ArrayLike = 0.0, initial_velocity: ArrayLike = 0.0,
                 start_time: ArrayLike = 0.0):
        args = (("switch_times", switch_times), ("levels", levels),
                ("initial_position", initial_position), ("initial_velocity", initial_velocity),
                ("start_time", start_time))
        for name, x in args:
            _check_real(f"PiecewiseConstantAcceleration: {name}", x)
        for name, x in args[:2]:
            if not is_tracer(x):
                n = np.ndim(x)
                if n != 1 or np.size(x) == 0:
                    raise ValueError(
                        f"PiecewiseConstantAcceleration: {name} has shape {np.shape(x)}: "
                        "expected a non-empty 1-D array (one entry per switch; use Constant "
                        "for a fixed position, and build batches inside jax.vmap)")
        self.switch_times = jnp.asarray(switch_times, dtype=float)
        self.levels = jnp.asarray(levels, dtype=float)
        self.initial_position = jnp.asarray(initial_position, dtype=float)
        self.initial_velocity = jnp.asarray(initial_velocity, dtype=float)
        self.start_time = jnp.asarray(start_time, dtype=float)

    def __check_init__(self):
        if self.switch_times.shape[-1:] != self.levels.shape[-1:]:
            raise ValueError(
                f"PiecewiseConstantAcceleration: switch_times has shape {self.switch_times.shape}"
                f" but levels has shape {self.levels.shape}; they must have the same length")
        ts = concrete_values(self.switch_times)
        t0 = concrete_values(self.start_time)
        for name in ("initial_position", "initial_velocity", "start_time"):
            v = concrete_values(getattr(self, name))
            if v is not None and not np.all(np.isfinite(v)):
                raise ValueError(f"PiecewiseConstantAcceleration.{name} = {v.tolist()} must "
                                 "be finite")
        lv = concrete_values(self.levels)
        if lv is not None and not np.all(np.isfinite(lv)):
            raise ValueError(f"PiecewiseConstantAcceleration.levels = {lv!r} must be finite")
        if ts is not None:
            if not np.all(np.isfinite(ts)):
                raise ValueError(
                    f"PiecewiseConstantAcceleration.switch_times = {ts!r} must be finite")
            if ts.shape[-1] > 1 and np.any(np.diff(ts, axis=-1) < 0):
                raise ValueError(
                    f"PiecewiseConstantAcceleration.switch_times = {ts!r} must be "
                    "non-decreasing")
            if t0 is not None and ts.shape[-1] and np.any(ts[..., 0] < t0):
                raise ValueError(
                    f"PiecewiseConstantAcceleration.switch_times[0] = {ts[..., 0]!r} is before "
                    f"start_time = {t0!r}")

    @property
    def jumps(self) -> Array:
        """Delta a_i: the jump of the acceleration at each switching time."""
        previous = jnp.concatenate([jnp.zeros_like(self.levels[..., :1]), self.levels[..., :-1]],
                                   axis=-1)
        return self.levels - previous

    @property
    def breakpoints(self) -> Array:
        return self.switch_times

    def evaluate(self, t, ref=None):
        t = jnp.asarray(t, dtype=float)
        ref = t if ref is None else jnp.asarray(ref, dtype=float)
        active = (ref >= self.switch_times).astype(t.dtype)
        # (t - t_i) * active rather than a ramp max(t - t_i, 0): inside the piece selected by
        # ref this is the exact polynomial, smooth in t and in every t_i.
        dt = (t - self.switch_times) * active
        da = self.jumps
        acc = jnp.sum(da * active)
        vel = self.initial_velocity + jnp.sum(da * dt)
        pos = (self.initial_position + self.initial_velocity * (t - self.start_time)
               + 0.5 * jnp.sum(da * dt**2))
        return pos, vel, acc


class SmoothProfile(AbstractProfile):
    """x(t) = fn(t) for a smooth, JAX-traceable scalar function (velocity, acceleration by
    `jax.jvp`). ``fn`` may be an `equinox.Module` with array fields to make the profile's own
    parameters differentiable.

    Example: a hoist from 35 m to 20 m following a smooth step,
    ``SmoothProfile(lambda t: 35.0 - 15.0 * jax.nn.sigmoid(t - 10.0))``.
    """

    fn: object

    def __check_init__(self):
        if not callable(self.fn):
            raise TypeError(f"SmoothProfile: fn = {self.fn!r} must be a callable of t (s) "
                            "returning the position (use Constant for a fixed value)")

    def evaluate(self, t, ref=None):
        t = jnp.asarray(t, dtype=float)

        def vel(s):
            return jax.jvp(self.fn, (s,), (jnp.ones_like(s),))

        (pos, v), (_, a) = jax.jvp(vel, (t,), (jnp.ones_like(t),))
        return pos, v, a


def as_profile(x) -> AbstractProfile:
    """A profile from a profile, a number (constant) or a callable (smooth)."""
    if isinstance(x, AbstractProfile):
        return x
    if callable(x):
        return SmoothProfile(x)
    return Constant(x)
