"""Trolley limits and hoist plans of the crane shapers (Section 3.1): `TrolleyLimits`,
`HoistPlan`. Re-exported by `crane.shapers` and `jaxshape.crane`."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics._x64 import concrete_values
from ._params import CraneParams
from ._profiles import AbstractProfile, Constant, PiecewiseConstantAcceleration


def _f(x):
    return jnp.asarray(x, dtype=float)


def _arrays(tree):
    """Python floats -> jnp arrays, so that filter_jit traces them instead of recompiling."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=float) if isinstance(x, (float, int)) and
        not isinstance(x, bool) else x, tree)


def _concrete_float(x):
    v = concrete_values(x)
    return None if v is None else float(np.asarray(v).reshape(-1)[0]) if np.size(v) == 1 else v


def _real_scalar(name, x):
    """x as a float array; a concrete non-number or non-scalar is refused (traced values,
    e.g. under vmap, are scalar tracers and pass)."""
    if isinstance(x, (str, bytes, bool, np.bool_)) or x is None:
        raise TypeError(f"{name} = {x!r}: expected a real number, got {type(x).__name__}")
    if not isinstance(x, jax.core.Tracer):
        a = np.asarray(x)
        if a.dtype.kind not in "iuf":
            raise TypeError(f"{name} = {x!r}: expected a real number, got dtype {a.dtype}")
        if a.ndim:
            raise ValueError(f"{name}: expected a scalar, got shape {a.shape} (use jax.vmap "
                             "over TrolleyLimits for several limits)")
    return _f(x)


# ============================================================== limits and hoist plan
class TrolleyLimits(eqx.Module):
    """Trolley drive limits used by a shaper.

    - `max_acceleration` [m/s^2]: a_max (> 0).
    - `max_velocity` [m/s]: v_max (> 0).
    - `inversion_delay` [s]: tau_s of (3.2), the motion-inversion delay of the drives
      (>= 0); it sets the minimum coast time of the single-step shaper.
    """

    max_acceleration: Array
    max_velocity: Array
    inversion_delay: Array

    def __init__(self, max_acceleration: ArrayLike, max_velocity: ArrayLike,
                 inversion_delay: ArrayLike = 0.0):
        self.max_acceleration = _real_scalar("TrolleyLimits.max_acceleration", max_acceleration)
        self.max_velocity = _real_scalar("TrolleyLimits.max_velocity", max_velocity)
        self.inversion_delay = _real_scalar("TrolleyLimits.inversion_delay", inversion_delay)

    def __check_init__(self):
        for name, ok, rng in (("max_acceleration", lambda v: v > 0, "> 0 m/s^2"),
                              ("max_velocity", lambda v: v > 0, "> 0 m/s"),
                              ("inversion_delay", lambda v: v >= 0, ">= 0 s")):
            v = concrete_values(getattr(self, name))
            if v is not None and not (np.all(np.isfinite(v)) and np.all(ok(v))):
                raise ValueError(f"TrolleyLimits.{name} = {v!r} is invalid: must be finite "
                                 f"and {rng}")

    @classmethod
    def of(cls, params: CraneParams, inversion_delay: ArrayLike = 0.0) -> "TrolleyLimits":
        """The trolley limits stored in `CraneParams` (full scale: 0.5 m/s^2, 3 m/s)."""
        if not isinstance(params, CraneParams):
            raise TypeError(f"TrolleyLimits.of: params must be a CraneParams, got "
                            f"{type(params).__name__}")
        return cls(params.max_trolley_acceleration, params.max_trolley_velocity,
                   inversion_delay)


class HoistPlan(eqx.Module):
    """The cable length L(t) [m] of (2.1) during a transfer, as a profile.

    Build it with `HoistPlan.constant`, `HoistPlan.move` (one trapezoidal-velocity hoist
    move) or `HoistPlan.moves` (a sequence). `profile` is what `simulate` takes as ``hoist``.
    The plan is validated against the cable range [`min_length`, `max_length`]: the lower
    bound is at least |d - w| / 2 (below it (2.9) is imaginary).
    """

    profile: AbstractProfile
    min_length: float = eqx.field(static=True, default=0.0)
    max_length: float = eqx.field(static=True, default=math.inf)

    def __check_init__(self):
        if not isinstance(self.profile, AbstractProfile):
            raise TypeError(f"HoistPlan: profile = {self.profile!r} must be a profile of the "
                            "cable length (e.g. Constant(L)); build plans with "
                            "HoistPlan.constant / move / moves")

    # --------------------------------------------------------------- constructors
    @classmethod
    def constant(cls, params: CraneParams, length: ArrayLike, *,
                 cable_range: tuple[float, float] = (0.0, math.inf)) -> "HoistPlan":
        # Stored as a zero-length move (four switches at t = 0, zero levels) rather than a
        # `Constant`: the same pytree structure as a one-move plan, so jitted shapers and
        # simulations compile once for both.
        _check_cable_range(cable_range)
        _check_range(params, length, cable_range, "HoistPlan.constant: length")
        z = jnp.zeros((4,))
        return cls(PiecewiseConstantAcceleration(z, z, initial_position=_f(length)),
                   *_range(params, cable_range))

    @classmethod
    def move(cls, params: CraneParams, initial: ArrayLike, final: ArrayLike, *,
             start: ArrayLike = 0.0, max_acceleration: ArrayLike | None = None,
             max_velocity: ArrayLike | None = None,
             cable_range: tuple[float, float] = (0.0, math.inf)) -> "HoistPlan":
        """One hoist move from cable length `initial` to `final` starting at `start` [s].

        Trapezoidal velocity (bang-coast-bang acceleration) at the hoist limits (default:
        ``params.max_hoist_acceleration`` / ``max_hoist_velocity``), triangular when the
        move is too short to reach the top speed.
        """
        return cls.moves(params, initial, [final], starts=[start],
                         max_acceleration=max_acceleration, max_velocity=max_velocity,
                         cable_range=cable_range)

    @classmethod
    def moves(cls, params: CraneParams, initial: ArrayLike, targets, *, starts=None,
              max_acceleration: ArrayLike | None = None,
              max_velocity: ArrayLike | None = None,
              cable_range: tuple[float, float] = (0.0, math.inf)) -> "HoistPlan":
        """Consecutive hoist moves initial -> targets[0] -> targets[1] ...

        ``starts[i]`` is the start time of move i; None (or a None entry) starts it when the
        previous move ends (the first at t = 0).
        """
        a = params.max_hoist_acceleration if max_acceleration is None else max_acceleration
        v = params.max_hoist_velocity if max_velocity is None else max_velocity
        for name, val in (("hoist max_acceleration", a), ("hoist max_velocity", v)):
            c = concrete_values(val)
            if c is not None and not (np.isfinite(c) and c > 0):
                raise ValueError(f"HoistPlan: {name} = {float(c)!r} must be finite and > 0 "
                                 "(set it in CraneParams or pass it)")
        a, v = _f(a), _f(v)
        targets = list(targets)
        starts = [None] * len(targets) if starts is None else list(starts)
        if len(starts) != len(targets):
            raise ValueError(f"HoistPlan.moves: {len(starts)} starts for {len(targets)} targets")
        for i, st in enumerate(starts):
            if st is None:
                continue
            if isinstance(st, (str, bytes, bool, np.bool_)):
                raise TypeError(f"HoistPlan: start = {st!r}: expected a time in s")
            c = concrete_values(st)
            if c is not None and not (np.all(np.isfinite(c)) and np.all(c >= 0)):
                raise ValueError(f"HoistPlan: start = {c!r} s (move {i}) is invalid: must be "
                                 "finite and >= 0 s (a move cannot start before t = 0)")
        _check_cable_range(cable_range)
        _check_range(params, jnp.stack([_f(initial)] + [_f(x) for x in targets]), cable_range,
                     "HoistPlan: cable length")
        times, levels = [], []
        current, t_free = _f(initial), _f(0.0)
        for target, start in zip(targets, starts):
            target = _f(target)
            t0 = t_free if start is None else jnp.maximum(_f(start), t_free)
            delta = target - current
            dist = jnp.abs(delta)
            sgn = jnp.sign(delta)
            # trapezoid if the move reaches v, else triangle
            t_acc = jnp.minimum(v / a, jnp.sqrt(dist / a))
            t_cru = jnp.maximum(dist - a * t_acc**2, 0.0) / v
            times += [t0, t0 + t_acc, t0 + t_acc + t_cru, t0 + 2 * t_acc + t_cru]
            levels += [sgn * a, 0.0 * a, -sgn * a, 0.0 * a]
            current, t_free = target, t0 + 2 * t_acc + t_cru
        prof = PiecewiseConstantAcceleration(jnp.stack(times), jnp.stack(levels),
                                             initial_position=_f(initial))
        return cls(prof, *_range(params, cable_range))

    # --------------------------------------------------------------- queries
    @property
    def breakpoints(self) -> Array:
        return self.profile.breakpoints

    def kinematics(self, t: ArrayLike, ref: ArrayLike | None = None):
        """(L, Ldot, Lddot) at scalar t."""
        return self.profile.evaluate(t, ref)

    def end_time(self) -> Array:
        bp = self.breakpoints
        return jnp.max(bp) if bp.shape[0] else _f(0.0)

    def is_constant(self) -> bool | None:
        """True if the plan has no motion (concrete); None under tracing."""
        if isinstance(self.profile, Constant):
            return True
        if isinstance(self.profile, PiecewiseConstantAcceleration):
            lv = concrete_values(self.profile.levels)
            v0 = concrete_values(self.profile.initial_velocity)
            if lv is None or v0 is None:
                return None
            return bool(np.all(lv == 0) and np.all(v0 == 0))
        return False


def _check_cable_range(cable_range):
    try:
        lo, hi = (float(x) for x in cable_range)
    except (TypeError, ValueError):
        raise TypeError(f"HoistPlan: cable_range = {cable_range!r}: expected (min, max) in m")
    if math.isnan(lo) or math.isnan(hi) or not (0 <= lo < hi):
        raise ValueError(f"HoistPlan: cable_range = {cable_range!r} is invalid: must be "
                         "(min, max) [m] with 0 <= min < max (max may be inf)")


def _range(params, cable_range):
    lo = max(float(cable_range[0]), float(concrete_values(params.min_cable_length) or 0.0))
    return lo, float(cable_range[1])


def _check_range(params, lengths, cable_range, what):
    v = concrete_values(lengths)
    if v is None:
        return
    lo, hi = _range(params, cable_range)
    v = np.atleast_1d(v)
    if not np.all(np.isfinite(v)):
        raise ValueError(f"{what} = {v!r} must be finite")
    bad = v[(v <= lo) | (v > hi)]
    if bad.size:
        raise ValueError(
            f"{what} = {float(bad[0]):.6g} m is outside the cable range ({lo:.6g}, {hi:.6g}] m"
            + (" (the lower bound |d - w|/2 is where (2.9) becomes imaginary)"
               if lo == float(concrete_values(params.min_cable_length) or 0.0) else ""))
