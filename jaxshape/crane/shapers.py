"""Input shapers for the container crane (dissertation Sections 3.1 and 3.3).

Every shaper is an `equinox.Module` with ONE interface (`AbstractShaper.command`): given the
plant parameters (`CraneParams`), the transfer distance S [m], the hoist plan (a cable-length
profile L(t) of (2.1)) and the trolley limits (max acceleration, max velocity,
motion-inversion delay), it returns a `ShapedCommand` whose ``trolley`` is a
`PiecewiseConstantAcceleration` (switching times and levels) that `simulate` integrates
exactly piece by piece. Switching times are computed with `jax.numpy`/optimistix only, so
they are differentiable in every parameter (the double-step constraint solve by implicit
differentiation at the root).

Shapers
-------
- `SingleStep` (bang-coast-bang, (3.1)-(3.9)), variants ``"LDP"`` (linear frequency of the
  double pendulum), ``"NDP"`` (nonlinear frequency (2.28) via (3.5)-(3.6)), ``"NSP"``
  (nonlinear simple pendulum (2.29) via (3.8)-(3.9)); constant cable length only.
- `DoubleStep` ((3.21)-(3.47)): two acceleration steps per stage; the four constraint
  equations (3.36), (3.45)-(3.47) per stage are solved for t_a1, t_o, t_c1, t_a2 with
  optimistix, acceleration and deceleration stage and the coast time T jointly.
  ``DoubleStep(method="exact")``: the times that zero the linear model's residual exactly
  (its time-varying solution by diffrax, `_exact_ds`).
- The linear catalogue `ZV`, `ZVD`, `ZVDD`, `MZV`, `EI`, `TwoHumpEI`, `ThreeHumpEI`
  (impulse sequences from the published closed forms) applied to the minimum-time rigid-body
  command by `Convolved`.

Conventions
-----------
The hoist plan is a profile of the four-bar cable length L [m] (what `simulate` takes). The
linear model (3.21)-(3.22) is written with "l ~ L"; we evaluate it with l = k_3 =
sqrt(L^2 - (d - w)^2 / 4), the vertical height of the hanging cable (the CG depth minus R).
With kbar = 1.0 m this reproduces Table 3.1's 20->20 row (CG depth 20 m, l = 17.5 m) to
5 digits; using L itself moves t_o by 7e-4 s (seed errata: Table 3.1's L is the CG depth).
"""

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, newton_solve, require_x64
from ..numerics._x64 import concrete_values
from .params import CraneParams
from .profiles import AbstractProfile, Constant, PiecewiseConstantAcceleration

__all__ = [
    "TrolleyLimits", "HoistPlan", "ShapedCommand", "AbstractShaper", "SingleStep",
    "DoubleStep", "AbstractImpulseShaper", "ZV", "ZVD", "ZVDD", "MZV", "EI", "TwoHumpEI",
    "ThreeHumpEI", "Convolved", "rigid_body_command", "residual_vibration",
    "insensitivity_band", "linear_frequency", "hoist_damping", "phase_integral",
    "damping_integral", "double_step_residual", "double_step_constraints", "CATALOGUE",
]

_GL_X, _GL_W = np.polynomial.legendre.leggauss(8)


def _f(x):
    return jnp.asarray(x, dtype=float)


def _concrete_float(x):
    v = concrete_values(x)
    return None if v is None else float(np.asarray(v).reshape(-1)[0]) if np.size(v) == 1 else v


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
        self.max_acceleration = _f(max_acceleration)
        self.max_velocity = _f(max_velocity)
        self.inversion_delay = _f(inversion_delay)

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

    # --------------------------------------------------------------- constructors
    @classmethod
    def constant(cls, params: CraneParams, length: ArrayLike, *,
                 cable_range: tuple[float, float] = (0.0, math.inf)) -> "HoistPlan":
        # Stored as a zero-length move (four switches at t = 0, zero levels) rather than a
        # `Constant`: the same pytree structure as a one-move plan, so jitted shapers and
        # simulations compile once for both.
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


# ============================================================== linear plant (3.22)
def _alpha(params):
    return (params.trolley_spacing - params.spreader_spacing) / params.spreader_spacing


def _hanging(params, L, Ld, Ldd):
    """l = k_3(L) = sqrt(L^2 - (d-w)^2/4) and its first two time derivatives."""
    c = 0.25 * (params.trolley_spacing - params.spreader_spacing) ** 2
    l = jnp.sqrt(L**2 - c)
    ld = L * Ld / l
    ldd = (Ld**2 + L * Ldd) / l - (L * Ld) ** 2 / l**3
    return l, ld, ldd


def _denominator(params, l):
    """L^2 - 2 alpha R L + alpha^2 (kbar^2 + R^2) of (3.22), at l [m^2]."""
    a, R, kb = _alpha(params), params.cg_offset, params.radius_of_gyration
    return l**2 - 2 * a * R * l + a**2 * (kb**2 + R**2)


def linear_frequency(params: CraneParams, L: ArrayLike, Ldot: ArrayLike = 0.0,
                     Lddot: ArrayLike = 0.0) -> Array:
    """omega_o(t) of (3.22) [rad/s] at cable length L [m] (evaluated at l = k_3(L)):

        omega_o^2 = [g (l + alpha^2 R) - alpha (d R / w) l''] / [l^2 - 2 alpha R l
                     + alpha^2 (kbar^2 + R^2)],   alpha = (d - w) / w.
    """
    l, _, ldd = _hanging(params, _f(L), _f(Ldot), _f(Lddot))
    a, R, d, w = _alpha(params), params.cg_offset, params.trolley_spacing, params.spreader_spacing
    num = params.gravity * (l + a**2 * R) - a * d * R * ldd / w
    return jnp.sqrt(num / _denominator(params, l))


def hoist_damping(params: CraneParams, L: ArrayLike, Ldot: ArrayLike) -> Array:
    """mu(t) of (3.22) [1/s]: mu = l' (l - alpha R) / [l^2 - 2 alpha R l + alpha^2 (kbar^2+R^2)].

    Positive when lowering (Ldot > 0): the sway decays; negative when hoisting.
    """
    l, ld, _ = _hanging(params, _f(L), _f(Ldot), 0.0)
    return ld * (l - _alpha(params) * params.cg_offset) / _denominator(params, l)


def damping_integral(params: CraneParams, hoist: HoistPlan, t1: ArrayLike, t2: ArrayLike):
    """int_{t1}^{t2} mu dt, in closed form: mu = d/dt [ln D(l)] / 2 with D the denominator
    of (3.22), so the integral is ln(D(l(t2)) / D(l(t1))) / 2 (exact, no quadrature)."""
    l1 = _hanging(params, hoist.kinematics(t1)[0], 0.0, 0.0)[0]
    l2 = _hanging(params, hoist.kinematics(t2)[0], 0.0, 0.0)[0]
    return 0.5 * jnp.log(_denominator(params, l2) / _denominator(params, l1))


def phase_integral(params: CraneParams, hoist: HoistPlan, t1: ArrayLike, t2: ArrayLike,
                   frequency=None):
    """int_{t1}^{t2} omega(t) dt [rad] ((3.41)-(3.44)), by Gauss-Legendre quadrature (8
    nodes) on every smooth piece of the hoist plan between t1 and t2: Lddot, hence omega,
    jumps at the hoist's switching times, so the interval is split there (the split points
    are clipped into [t1, t2], which keeps the integral smooth in t1, t2 and the hoist times).
    t1, t2 may be arrays of the same shape (one integral each).

    ``frequency(params, L, Ldot, Lddot)`` defaults to `linear_frequency` (3.22).
    """
    freq = linear_frequency if frequency is None else frequency
    t1, t2 = _f(t1), _f(t2)
    shape = jnp.shape(t1)
    t1, t2 = jnp.ravel(t1), jnp.ravel(t2)
    bp = jnp.sort(hoist.breakpoints)
    edges = jnp.concatenate([t1[:, None], jnp.clip(bp[None, :], t1[:, None], t2[:, None]),
                             t2[:, None]], axis=1)
    a, b = edges[:, :-1], edges[:, 1:]
    half, mid = 0.5 * (b - a), 0.5 * (b + a)
    nodes = mid[..., None] + half[..., None] * _GL_X
    refs = jnp.broadcast_to(mid[..., None], nodes.shape)

    def omega_at(t, ref):
        L, Ld, Ldd = hoist.kinematics(t, ref)
        return freq(params, L, Ld, Ldd)

    om = jax.vmap(omega_at)(nodes.ravel(), refs.ravel()).reshape(nodes.shape)
    return jnp.sum(half * (om @ _GL_W), axis=-1).reshape(shape)


# ============================================================== the command
class ShapedCommand(eqx.Module):
    """What a shaper produces.

    - `trolley`: the trolley acceleration profile f''(t) (`PiecewiseConstantAcceleration`).
    - `hoist`: the hoist plan it was designed for (pass ``hoist.profile`` to `simulate`).
    - `end_time` [s]: when the trolley stops (last switching time).
    - `switching_times` [s]: the shaper's own named times (shaper-specific layout, see
      each shaper), `result`: solver result code.
    """

    trolley: PiecewiseConstantAcceleration
    hoist: HoistPlan
    end_time: Array
    switching_times: Array
    result: RESULTS


class AbstractShaper(eqx.Module):
    """A trolley-acceleration shaper: ``command(params, distance, hoist, limits) ->
    ShapedCommand``. Concrete shapers are final (equinox abstract/final pattern)."""

    @abc.abstractmethod
    def command(self, params: CraneParams, distance: ArrayLike, hoist: HoistPlan,
                limits: TrolleyLimits, *, start: ArrayLike = 0.0,
                throw: bool = True) -> ShapedCommand:
        """The shaped trolley command for a transfer of `distance` [m] starting at `start` [s]."""


def _arrays(tree):
    """Python floats -> jnp arrays, so that filter_jit traces them instead of recompiling."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=float) if isinstance(x, (float, int)) and
        not isinstance(x, bool) else x, tree)


def _check_distance(distance, limits=None):
    v = concrete_values(distance)
    if v is not None and not (np.isfinite(v) and v > 0):
        raise ValueError(f"transfer distance = {float(v)!r} m is invalid: must be finite and > 0")


def _finish(cmd: ShapedCommand, what: str, throw: bool, detail: str = "") -> ShapedCommand:
    if not throw:
        return cmd
    r = concrete_values(cmd.result._value)
    if r is not None:
        if np.any(r != RESULTS.successful._value):
            raise RuntimeError(f"{what} failed: {RESULTS[cmd.result]} {detail}"
                               "(pass throw=False to get the result code instead)")
        return cmd
    return cmd.result.error_if(cmd, cmd.result != RESULTS.successful)


def _steps_to_profile(times, jumps, start):
    """Sorted switching times and levels from (unsorted) acceleration jumps."""
    order = jnp.argsort(times)
    t = times[order]
    lv = jnp.cumsum(jumps[order])
    return PiecewiseConstantAcceleration(t, lv, start_time=jnp.minimum(start, t[0]))


# ============================================================== rigid-body command
def rigid_body_command(distance: ArrayLike, limits: TrolleyLimits, start: ArrayLike = 0.0):
    """The minimum-time rigid-body move (no sway consideration): accelerate at a_max to
    v_peak = min(v_max, sqrt(S a_max)), coast, decelerate at a_max. Returns
    (times (4,), jumps (4,)) of the acceleration: a(t) = sum_i jumps_i H(t - times_i)."""
    S, a, v = _f(distance), limits.max_acceleration, limits.max_velocity
    vp = jnp.minimum(v, jnp.sqrt(S * a))
    ta = vp / a
    tc = S / vp - ta
    t0 = _f(start)
    times = jnp.stack([t0, t0 + ta, t0 + ta + tc, t0 + 2 * ta + tc])
    jumps = jnp.stack([a, -a, -a, a])
    return times, jumps


# ============================================================== single step (3.1)-(3.9)
class SingleStep(AbstractShaper):
    """Bang-coast-bang shaper of Section 3.1 for constant cable length.

    Accelerate at f'' for t_1 = T_a / 2, coast for (2n+1) T_c / 2 (3.1), decelerate for t_1
    (3.7). n is the smallest integer with Delta t_c >= tau_s (3.2) such that the normalised
    acceleration xi = f''/k_3 solving the distance equation (3.4)
    delta = S/k_3 = xi T_a^2/4 + (2n+1) xi T_a T_c / 4 satisfies xi <= xi_max =
    min(a_max / k_3, `xi_limit`) (the (2.28) validity limit 0.1 s^-2) and the peak speed
    f'' T_a / 2 <= v_max (the last test is ours: the text's full-scale example ignores v_max).
    Variants: ``"LDP"``: T_a = T_c = 2 pi / omega_o ((2.15) linear frequency);
    ``"NDP"``: T_a (3.5), T_c (3.6) from the (2.15) coefficients; ``"NSP"``: simple pendulum
    of length L (2.14), delta = S / L, eta = f''/L, T_a (3.8), T_c (3.9).

    `coast_cycles` fixes n (required under jit/grad, where n cannot be chosen by a Python
    loop). switching_times = (t_1, t_2, t_3) relative to `start`, plus n and f'' appended.
    """

    variant: str = eqx.field(static=True, default="NDP")
    coast_cycles: int | None = eqx.field(static=True, default=None)
    xi_limit: float = eqx.field(static=True, default=0.1)

    def __check_init__(self):
        if self.variant not in ("LDP", "NDP", "NSP"):
            raise ValueError(f"SingleStep.variant = {self.variant!r}: must be 'LDP', 'NDP' "
                             "or 'NSP'")
        if self.coast_cycles is not None and self.coast_cycles < 0:
            raise ValueError(f"SingleStep.coast_cycles = {self.coast_cycles}: must be >= 0")

    def periods(self, params: CraneParams, L: ArrayLike, acc: ArrayLike, coeffs=None):
        """(T_a, T_c) [s] at cable length L and trolley acceleration f'' [m/s^2].

        ``coeffs`` = (omega_o, c_1..c_4) of (2.15) at L (computed when None)."""
        L, acc = _f(L), _f(acc)
        if self.variant == "NSP":
            Om = jnp.sqrt(params.gravity / L)
            eta = acc / L
            Ta = 2 * jnp.pi / Om / (1 + 3 * eta**2 / (16 * Om**4))
            Tc = 2 * jnp.pi / Om / (1 - eta**2 / (4 * Om**4))
            return Ta, Tc
        w0, c1, c2, c3, c4 = _coefficients(params, L) if coeffs is None else coeffs
        if self.variant == "LDP":
            T = 2 * jnp.pi / w0
            return T, T
        xi = acc / params.vertical_cable_projection(L)
        Ta = 2 * jnp.pi / w0 / (1 + xi**2 / (2 * w0**4) * (
            2 * c2 * c4 - 15 * c3 * c4**2 / (4 * w0**2) - 1.5 * c1 * c4**2))
        Tc = 2 * jnp.pi / w0 / (1 - 4 * xi**2 * c4**2 / w0**4 * (c1 / 4 + 3 * c3 / (8 * w0**2)))
        return Ta, Tc

    def _scale(self, params, L):
        return L if self.variant == "NSP" else params.vertical_cable_projection(L)

    def _acceleration(self, params, S, L, n):
        """f'' solving (3.4) for n coast cycles, and (T_a, T_c)."""
        return _ss_core(self, _arrays(params), _f(S), _f(L), _f(n))

    def command(self, params, distance, hoist, limits, *, start=0.0, throw=True):
        require_x64("crane.SingleStep.command")
        _check_distance(distance)
        const = hoist.is_constant()
        if const is False:
            raise ValueError("SingleStep is a constant-cable-length shaper (Section 3.1): the "
                             "hoist plan moves; use DoubleStep for transfers with hoisting")
        L = hoist.kinematics(0.0)[0]
        S = _f(distance)
        n = self.coast_cycles
        if n is None:
            n = self._choose_n(params, S, L, limits)
        acc, Ta, Tc, result = self._acceleration(params, S, L, n)
        t1 = Ta / 2
        t2 = t1 + (2 * n + 1) * Tc / 2
        t3 = t2 + t1
        t0 = _f(start)
        prof = PiecewiseConstantAcceleration(jnp.stack([t0, t0 + t1, t0 + t2, t0 + t3]),
                                             jnp.stack([acc, 0 * acc, -acc, 0 * acc]),
                                             start_time=t0)
        cmd = ShapedCommand(prof, hoist, t0 + t3,
                            jnp.stack([t1, t2, t3, _f(n), acc]), result)
        return _finish(cmd, f"crane.SingleStep({self.variant}).command", throw)

    def _choose_n(self, params, S, L, limits):
        vals = [concrete_values(x) for x in (S, L, limits.max_acceleration,
                                             limits.max_velocity, limits.inversion_delay)]
        if any(v is None for v in vals):
            raise ValueError("SingleStep: pass coast_cycles=n to use it under jit/vmap/grad "
                             "(the number of coast cycles is chosen by a Python loop)")
        S_, L_, amax, vmax, tau = (float(v) for v in vals)
        k = float(self._scale(params, L_))
        Tc_lin = float(self.periods(params, L_, 0.0)[1])
        # (3.2): n >= (2 tau_s / T_c - 1) / 2, rounded up (including zero)
        n = max(0, math.ceil(0.5 * (2 * tau / Tc_lin - 1) - 1e-12))
        xi_max = min(amax / k, self.xi_limit)
        for _ in range(200):
            acc, Ta, _, _ = self._acceleration(params, S_, L_, n)
            acc = float(acc)
            if acc / k <= xi_max * (1 + 1e-12) and acc * float(Ta) / 2 <= vmax * (1 + 1e-12):
                return n
            n += 1
        raise ValueError(f"SingleStep: no coast-cycle count n <= 200 keeps xi <= {xi_max:.4g} "
                         f"s^-2 and the peak speed <= v_max = {vmax:.4g} m/s for S = {S_:.6g} m")


@eqx.filter_jit
def _ss_core(shaper, params, S, L, n):
    """Newton on the scalar (3.4) (implicit gradients); the (2.15) coefficients are computed
    once, outside the solve, and n is traced (one compilation for every n)."""
    coeffs = None if shaper.variant == "NSP" else _coefficients(params, L)
    k = shaper._scale(params, L)
    delta = S / k
    T0 = shaper.periods(params, L, 0.0, coeffs)[0]
    xi0 = 4 * delta / (T0**2 * (1 + (2 * n + 1)))

    def res(xi, args):
        coeffs, delta, n = args
        Ta, Tc = shaper.periods(params, L, xi * k, coeffs)
        return (xi * Ta**2 / 4 + (2 * n + 1) * xi * Ta * Tc / 4 - delta) / delta

    xi, result = newton_solve(res, xi0, (coeffs, delta, n))
    Ta, Tc = shaper.periods(params, L, xi * k, coeffs)
    return xi * k, Ta, Tc, result


def _coefficients(params, L):
    """(omega_o, c_1..c_4) of (2.15) at cable length L, by `_coefficients_autodiff`.

    `crane.frequency.frequency_coefficients` (issue 6) computes the same quantities by
    nested forward-mode autodiff; inside the shapers' jitted solves that compiled for ~40 s
    on the CI machine, so the shapers use the Chebyshev-interpolation form below. (During
    development it agreed with nested third-order autodiff of the same E to ~1e-10; the
    tests check omega_o and c_4 against the printed closed forms, exact for k1 = 1.)
    Jitted: called eagerly (SingleStep's coast-cycle choice, `periods`) its ~200 small ops
    took ~20 s of op-by-op dispatch and compilation.
    """
    return _coefficients_jit(_arrays(params), _f(L))


_CHEB_N = 12
_CHEB_H = 0.05
_CHEB_X = _CHEB_H * np.cos(np.pi * (np.arange(_CHEB_N) + 0.5) / _CHEB_N)
_CHEB_VINV = np.linalg.inv(np.vander(_CHEB_X / _CHEB_H, _CHEB_N, increasing=True))


@eqx.filter_jit
def _coefficients_jit(params, L):
    return _coefficients_autodiff(params, L)


def _coefficients_autodiff(params, L):
    """omega_o, c_1..c_4 of (2.15) from the exact double-pendulum Euler-Lagrange equation
    E = m(phi) phiddot + k(phi) + F(phi) fddot (at phidot = 0; E of `DoublePendulum`, fixed
    L): omega_o^2 = k'(0)/m(0), c_4 = k_3 F(0)/m(0), c_1 = m''(0)/(2 m(0)),
    c_3 = -k'''(0)/(6 m(0)), c_2 = -k_3 F''(0)/(2 m(0)) (normalised so that the phiddot
    coefficient is 1, xi = fddot/k_3, as in (2.15); the phi phidot^2 coefficient equals c_1
    by the Lagrangian structure).

    The Taylor coefficients of m, k, F come from interpolation at 12 Chebyshev points in
    |phi| <= 0.05 rad (E is analytic with a radius of about arcsin(w/d) = 0.5 rad, so the
    interpolant's coefficients are exact to about 1e-12): 36 evaluations of E, where nested
    third-order autodiff of E took about a minute to compile.
    """
    from .models import DoublePendulum

    L = _f(L)
    k3 = params.vertical_cable_projection(L)

    def E(phi, phidd, f):
        return DoublePendulum.euler_lagrange_residual(phi, 0.0 * phi, phidd, f, L, 0.0 * L,
                                                      0.0 * L, params)

    x = jnp.asarray(_CHEB_X)
    k = jax.vmap(lambda p: E(p, 0.0 * p, 0.0 * p))(x)
    m = jax.vmap(lambda p: E(p, 1.0 + 0.0 * p, 0.0 * p))(x) - k
    F = jax.vmap(lambda p: E(p, 0.0 * p, 1.0 + 0.0 * p))(x) - k
    scale = _CHEB_H ** jnp.arange(_CHEB_N)
    ck, cm, cF = (jnp.asarray(_CHEB_VINV) @ v / scale for v in (k, m, F))
    m0 = cm[0]
    return (jnp.sqrt(ck[1] / m0), cm[2] / m0, -k3 * cF[2] / m0, -ck[3] / m0, k3 * cF[0] / m0)


# ============================================================== double step (3.21)-(3.47)
def _wkb_log_ratio(params, hoist, t1, t2):
    """ln(omega(t2)/omega(t1)) / 2: the q^(-1/4) factor of the WKB amplitude (3.29)-(3.30)
    (q ~ omega_o^2), which the dissertation drops ("we only use the fact that the amplitude
    of the response is exponentially damped")."""
    w1 = linear_frequency(params, *hoist.kinematics(t1))
    w2 = linear_frequency(params, *hoist.kinematics(t2))
    return 0.5 * jnp.log(w2 / w1)


def double_step_residual(z, params, hoist, start, acc, vel, *, printed_signs=False,
                         frequency=None, wkb=False):
    """The four constraint equations of one DS stage starting at `start` [s], in the form
    that is solved: the phase-plane geometry of Fig. 3.11 written with complex numbers.

    z = (t_a1, t_o, t_c1, t_a2) relative to `start`. In the plane phi + i phidot/omega a
    step of phase angle a about the centre c with amplitude factor e^{-M} maps z to
    c + (z - c) e^{-M} e^{-i a} (clockwise; amplitude factor exp(-int mu dt) of (3.26)).
    With b = 1 (the geometry is homogeneous in b), e_1 = exp(-int_0^{t_a1} mu),
    e_2 = exp(+int_{t_c1}^{t_a2} mu), M_c = int_{t_a1}^{t_c1} mu, A = 1 - e_1 e^{-i a_1}
    (end of the first step), C = 1 - e_2 e^{+i a_2} (start of the second step, which must
    end at the origin):

        r_1 = e_1 sin(a_1 + b_1) - sin b_1         (A e^{-i b_1} is real: t_o is on phidot = 0)
        r_2 = e_2 sin(a_2 + b_2) - sin b_2         (C e^{+i b_2} is real)
        r_3 = e^{-M_c} Re(A e^{-i b_1}) - Re(C e^{i b_2})   (the coast path p_c joins A, C)
        r_4 = (a (t_a1 + t_a2 - t_c1) - v) / v     (3.36)

    r_1 is the law of sines of triangle OAB combined with the law of cosines, i.e. (3.45)
    ((3.37)-(3.38)) without the squaring that adds the spurious branch sin b_1 = 0; r_2 is
    (3.46), r_3 is (3.47) (equal coast amplitudes, on the same side of the axis). The
    printed (3.45)-(3.47), with the seed's errata applied, are `double_step_constraints`;
    the tests check that this system's root satisfies them.
    ``printed_signs=True`` flips the exponent signs back to the printed (3.31)-(3.35).
    ``wkb=True`` (beyond the text) adds the q^(-1/4) factor of the WKB amplitude.
    """
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    s = start
    # printed_signs / wkb may be bools or 0/1 arrays (traced flags: one compilation of the
    # DS solve serves every variant)
    sg = 1.0 - 2.0 * jnp.asarray(printed_signs, dtype=float)
    M1 = sg * damping_integral(params, hoist, s, s + ta1)
    M2 = sg * damping_integral(params, hoist, s + tc1, s + ta2)
    Mc = sg * damping_integral(params, hoist, s + ta1, s + tc1)
    if not (isinstance(wkb, bool) and not wkb):
        kw = jnp.asarray(wkb, dtype=float)
        M1 = M1 + kw * _wkb_log_ratio(params, hoist, s, s + ta1)
        M2 = M2 + kw * _wkb_log_ratio(params, hoist, s + tc1, s + ta2)
        Mc = Mc + kw * _wkb_log_ratio(params, hoist, s + ta1, s + tc1)
    a1, b1, b2, a2 = _phases(params, hoist, s, z, frequency)
    e1, e2 = jnp.exp(-M1), jnp.exp(M2)
    r1 = e1 * jnp.sin(a1 + b1) - jnp.sin(b1)
    r2 = e2 * jnp.sin(a2 + b2) - jnp.sin(b2)
    r3 = (jnp.exp(-Mc) * (jnp.cos(b1) - e1 * jnp.cos(a1 + b1))
          - (jnp.cos(b2) - e2 * jnp.cos(a2 + b2)))
    r4 = (acc * (ta1 + ta2 - tc1) - vel) / vel
    return jnp.stack([r1, r2, r3, r4])


def double_step_constraints(z, params, hoist, start, acc, vel, *, frequency=None):
    """The printed constraint equations (3.45), (3.46), (3.47), (3.36) with the seed's
    errata applied (residual form: left minus right side), for checking a solution:

        (3.45) e^{-2M1} sin^2 a1 / sin^2 b1 - (1 + e^{-2M1} - 2 e^{-M1} cos a1)
               [printed: exponent +2M1 (sign erratum (3.31)-(3.35)) and 2 e^{2M} cos a1,
               which reads 2 e^{M} cos a1]
        (3.46) e^{+2M2} sin^2 a2 / sin^2 b2 - (1 + e^{+2M2} - 2 e^{+M2} cos a2)
               [printed bounds t_c1..t_a1 read t_c1..t_a2; sign erratum]
        (3.47) e^{+M} sin a2 / sin b2 - sin a1 / sin b1, M = int_0^{t_a2} mu
               [printed exponent over 0..t_a1: it integrates over the whole stage]
        (3.36) a (t_a1 + t_a2 - t_c1) - v
    """
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    s = start
    M1 = damping_integral(params, hoist, s, s + ta1)
    M2 = damping_integral(params, hoist, s + tc1, s + ta2)
    M = damping_integral(params, hoist, s, s + ta2)
    a1, b1, b2, a2 = _phases(params, hoist, s, z, frequency)
    sin, cos, exp = jnp.sin, jnp.cos, jnp.exp
    r45 = exp(-2 * M1) * sin(a1) ** 2 / sin(b1) ** 2 - (1 + exp(-2 * M1) - 2 * exp(-M1) * cos(a1))
    r46 = exp(2 * M2) * sin(a2) ** 2 / sin(b2) ** 2 - (1 + exp(2 * M2) - 2 * exp(M2) * cos(a2))
    r47 = exp(M) * sin(a2) / sin(b2) - sin(a1) / sin(b1)
    r36 = acc * (ta1 + ta2 - tc1) - vel
    return jnp.stack([r45, r46, r47, r36])


def _phases(params, hoist, s, z, frequency):
    """(alpha_1, beta_1, beta_2, alpha_2) of (3.41)-(3.44) in one quadrature call."""
    ta1, to, tc1, ta2 = z[0], z[1], z[2], z[3]
    lo = s + jnp.stack([0.0 * ta1, ta1, to, tc1])
    hi = s + jnp.stack([ta1, to, tc1, ta2])
    if frequency is None or callable(frequency):
        fa = fc = frequency
    else:
        fa, fc = frequency
    if fa is fc:
        return phase_integral(params, hoist, lo, hi, fa)
    pa = phase_integral(params, hoist, lo[jnp.array([0, 3])], hi[jnp.array([0, 3])], fa)
    pc = phase_integral(params, hoist, lo[1:3], hi[1:3], fc)
    return pa[0], pc[0], pc[1], pa[1]


def _stage_guess(params, hoist, t, acc, vel, branch=0):
    """Fixed-length closed form at the cable length at time t: t_a1 = v / (2a),
    alpha = omega t_a1, beta = (pi/2 - alpha/2) mod pi (isosceles triangle of Fig. 3.11);
    ``branch`` k adds k pi to beta (k more coast periods: the same fixed-length root family)."""
    L, Ld, Ldd = hoist.kinematics(t)
    w = linear_frequency(params, L, 0.0, 0.0)
    ta1 = vel / (2 * acc)
    alpha = w * ta1
    beta = jnp.mod(0.5 * jnp.pi - 0.5 * alpha, jnp.pi) + branch * jnp.pi
    to = ta1 + beta / w
    tc1 = to + beta / w
    return jnp.stack([ta1, to, tc1, tc1 + ta1])


def _stage_distance(z, acc, vel0, sign):
    """Distance covered during one stage (accel: sign=+1 from v=0; decel: sign=-1 from v)."""
    ta1, _, tc1, ta2 = z[0], z[1], z[2], z[3]
    return vel0 * ta2 + sign * acc * (0.5 * ta2**2 - 0.5 * (ta2 - ta1) ** 2
                                      + 0.5 * (ta2 - tc1) ** 2)


def _nonlinear_freq(params, L, acc, vel, weight):
    """(omega_a, omega_c) functions: omega_o(t) times the (3.5) / (2.28) factors, blended
    as 1 + weight (factor - 1) (weight 0: linear, 1: nonlinear; a traced flag).

    The corrections are factors on the time-varying linear omega_o(t), with the (2.15)
    coefficients evaluated once at L (outside the Newton solve: the correction is O(xi^2)
    and varies slowly with L; evaluating the coefficients at every quadrature node made the
    solve compile for minutes)."""
    w0, c1, c2, c3, c4 = _coefficients(params, L)
    xi = acc / params.vertical_cable_projection(L)
    # (3.5): acceleration-step frequency at amplitude b = c4 xi / w0^2
    fa = 1 + xi**2 / (2 * w0**4) * (2 * c2 * c4 - 15 * c3 * c4**2 / (4 * w0**2)
                                    - 1.5 * c1 * c4**2)
    # (2.28) with xi = 0 at the coast amplitude of the fixed-length geometry,
    # 2 b sin(alpha/2), alpha = omega_o v / (2 a) ((3.6) has 2 b: the SS case)
    b = c4 * xi / w0**2
    amp = 2 * b * jnp.sin(0.5 * w0 * vel / (2 * acc))
    fc = 1 - amp**2 * (3 * c3 / (8 * w0**2) + c1 / 4)
    fa = 1 + weight * (fa - 1)
    fc = 1 + weight * (fc - 1)

    def accel(params, L, Ld, Ldd):
        return linear_frequency(params, L, Ld, Ldd) * fa

    def coast(params, L, Ld, Ldd):
        return linear_frequency(params, L, Ld, Ldd) * fc

    return (accel, coast)


class DoubleStep(AbstractShaper):
    """Double-step (DS) shaper of Section 3.3 for transfers with hoisting.

    Accelerate at a = a_max on [0, t_a1], coast to t_c1, accelerate again to t_a2 (reaching
    v_max, (3.36)); coast until T; decelerate in two steps the same way. Each stage's
    times solve (3.36), (3.45)-(3.47) (see `double_step_residual`, with the seed's errata)
    under the hoist plan's L(t): mu and omega_o of (3.22) are time-varying, their integrals
    exact (mu) or by quadrature (omega). The acceleration stage, the deceleration stage and
    T (from the distance S) are ONE optimistix Newton solve of 9 equations, so every
    switching time is differentiable by implicit differentiation.

    ``frequency``: ``"linear"`` (omega_a = omega_c = omega_o(t) of (3.22), as in Table 3.1)
    or ``"nonlinear"`` (omega_a, omega_c from (2.28) with the (2.15) coefficients at l(t):
    amplitude b = |c_4 xi| / omega_o^2 in the acceleration steps ((3.5)), the coast amplitude
    of the fixed-length geometry 2 b sin(alpha/2) in the coast ((2.28) with xi = 0); both as
    factors on the time-varying omega_o(t), with the (2.15) coefficients at the stage's
    initial cable length; Fig. 3.13).
    ``wkb_amplitude=True`` (beyond the text): include the q^(-1/4) factor of the WKB
    solution (3.30) in the amplitude ratios, which the dissertation's design drops.

    ``method``: ``"approximate"`` (default): the text's phase-plane constraints above.
    ``"exact"`` (issue 20): the switching times that zero the state (phi, phidot) of the
    linear model (3.21)-(3.22) itself at the end of each stage, with the seed's corrected
    forcing (l - alpha R) f'' / [l^2 - 2 alpha R l + alpha^2 (kbar^2 + R^2)]; t_o is the
    zero-velocity crossing of the coast. The linear time-varying ODE is integrated piece by
    piece (diffrax Dopri8, fixed steps on every smooth piece, split at the hoist's switches)
    as affine state maps, and the nine equations are one optimistix Newton solve (implicit
    gradients). No WKB, no stationary-B or averaged-damping approximation. With
    ``method="exact"`` ``frequency`` may be ``"four-bar"``: omega_o^2 of each stage scaled by
    (omega_o of (2.15) / omega_o of (3.22))^2 at the stage's initial cable length (1.0014^2
    at 17.5 m; (3.22)'s l ~ L drops the 2 k_4 term), which halves the four-bar residual of
    Figs 3.14-3.16.

    switching_times = (t_a1, t_o, t_c1, t_a2 | T | d_a1, d_o, d_c1, d_a2), the first four and
    last four relative to their stage start (`start` and T), T absolute.
    """

    frequency: str = eqx.field(static=True, default="linear")
    printed_signs: bool = eqx.field(static=True, default=False)
    wkb_amplitude: bool = eqx.field(static=True, default=False)
    method: str = eqx.field(static=True, default="approximate")

    def __check_init__(self):
        if self.frequency not in ("linear", "nonlinear", "four-bar"):
            raise ValueError(f"DoubleStep.frequency = {self.frequency!r}: 'linear' or "
                             "'nonlinear' (or 'four-bar' with method='exact')")
        if self.frequency == "four-bar" and self.method != "exact":
            raise ValueError("DoubleStep.frequency = 'four-bar' needs method='exact'")
        if self.method not in ("approximate", "exact"):
            raise ValueError(f"DoubleStep.method = {self.method!r}: 'approximate' "
                             "((3.45)-(3.47)) or 'exact' (the linear model's own solution)")
        if self.method == "exact" and (self.frequency == "nonlinear" or self.printed_signs
                                       or self.wkb_amplitude):
            raise ValueError("DoubleStep(method='exact') solves the linear model (3.21)-(3.22) "
                             "itself: frequency must be 'linear' or 'four-bar', and "
                             "printed_signs / wkb_amplitude False (they are variants of the "
                             "approximation)")

    def _freq(self, params, L, acc, vel):
        """(omega_a, omega_c) functions for a stage whose cable length is about L."""
        if self.frequency == "linear":
            return None
        return _nonlinear_freq(params, L, acc, vel, 1.0)

    def _flags(self):
        """printed_signs as a float array: traced by `_ds_core` (a sign, free), so that the
        printed-sign variant shares the default's compilation (as a static field it
        compiled its own, ~35 s). The frequency and the WKB factor stay static: tracing
        them put their extra terms into every default solve and made its compile (and the
        implicit-gradient compile) up to 2x slower."""
        return jnp.asarray([float(self.printed_signs)])

    def command(self, params, distance, hoist, limits, *, start=0.0, throw=True):
        require_x64("crane.DoubleStep.command")
        _check_distance(distance)
        S = _f(distance)
        t0 = _f(start)
        a, v = limits.max_acceleration, limits.max_velocity
        # the plan's cable range is a static field (validation only): strip it, or every
        # crane (full scale / scale model) would compile its own solve
        if self.method == "exact":
            from ._exact_ds import exact_ds_core

            z, result = exact_ds_core(_arrays(params), S, HoistPlan(hoist.profile), t0, a, v,
                                      self.frequency == "four-bar")
        else:
            z, result = _ds_core(self._flags(), self.frequency == "nonlinear",
                                 self.wkb_amplitude, _arrays(params), S,
                                 HoistPlan(hoist.profile), t0, a, v)
        z1, T, z2 = z[:4], z[4], z[5:]
        order_ok = _ordered(z1) & _ordered(z2)
        coast_ok = T >= t0 + z1[3] - 1e-9
        result = RESULTS.where((result == RESULTS.successful) & ~order_ok,
                               RESULTS.nonlinear_divergence, result)
        result = RESULTS.where((result == RESULTS.successful) & ~coast_ok,
                               RESULTS.invalid_input, result)
        detail = ""
        if throw:
            rc = concrete_values(result._value)
            if rc is not None and rc == RESULTS.invalid_input._value:
                smin = float(_stage_distance(z1, a, 0.0, 1.0) + _stage_distance(z2, a, v, -1.0))
                raise ValueError(
                    f"DoubleStep: transfer distance = {float(S):.6g} m is shorter than the "
                    f"distance {smin:.6g} m the two DS stages need to reach and leave "
                    f"max_velocity = {float(v):.6g} m/s at max_acceleration = {float(a):.6g} "
                    "m/s^2; lower max_velocity for this transfer")
            if rc is not None and rc != RESULTS.successful._value:
                detail = (f"(constraint solve (3.36), (3.45)-(3.47) for S = {float(S):.6g} m, "
                          f"a = {float(a):.6g} m/s^2, v = {float(v):.6g} m/s; switching times "
                          f"{np.round(np.asarray(z), 4).tolist()}) "
                          + _ds_diagnosis(params, hoist, t0, z, a, v))
        # a failed solve (throw=False) still gets a well-formed (monotone) profile
        Tp = jnp.maximum(T, t0 + z1[3])
        times = jnp.stack([t0, t0 + z1[0], t0 + jnp.maximum(z1[2], z1[0]), t0 + z1[3],
                           Tp, Tp + z2[0], Tp + jnp.maximum(z2[2], z2[0]), Tp + z2[3]])
        times = jax.lax.cummax(times)
        levels = jnp.stack([a, 0 * a, a, 0 * a, -a, 0 * a, -a, 0 * a])
        prof = PiecewiseConstantAcceleration(times, levels, start_time=t0)
        cmd = ShapedCommand(prof, hoist, times[-1], z, result)
        return _finish(cmd, "crane.DoubleStep.command", throw, detail)


def _ds_diagnosis(params, hoist, t0, z, a, v):
    """Why a DS solve can fail, in the user's terms: the two known limits of the design."""
    lines = []
    ta = float(v) / (2 * float(a))
    for k, t in enumerate((float(t0), float(z[4]) if np.isfinite(float(z[4])) else None)):
        if t is None:
            continue
        L0 = float(hoist.kinematics(t)[0])
        L1 = float(hoist.kinematics(t + 2 * ta + 2.0)[0])
        ph = float(linear_frequency(params, L0)) * ta
        off = abs((ph - math.pi) % (2 * math.pi) - math.pi)
        if off < 0.5:
            lines.append(f"stage {k + 1}: the step phase omega_o v / (2 a) = {ph:.3f} rad is "
                         f"{off:.3f} rad from an odd multiple of pi, where the two steps "
                         "decouple and the DS times are not determined (change max_velocity "
                         "or max_acceleration to move it away)")
        if abs(L1 - L0) > 0.25 * L0:
            lines.append(f"stage {k + 1}: the cable length changes from {L0:.3g} m to "
                         f"{L1:.3g} m during the stage, beyond the slowly varying hoisting the "
                         "DS design assumes (move the hoist before or after the stage, or "
                         "hoist slower)")
    return ("Likely cause: " + "; ".join(lines) + ". ") if lines else ""


def _ordered(z):
    # A realisable profile needs 0 < t_a1 <= t_c1 < t_a2. t_o (the phidot = 0 crossing of
    # Fig. 3.11) is a geometric intermediate: with strong hoisting/lowering the root can
    # have beta_2 < 0 (the second step starts before the crossing), which is still a valid
    # profile, so t_o is not required to lie in [t_a1, t_c1].
    return (z[0] > 0) & (z[2] >= z[0]) & (z[3] > z[2])


def _scaled_plan(hoist, lam, t_anchor):
    """The hoist plan L_lam(t) = L(t_a) + lam (L(t) - L(t_a)): lam = 0 holds the cable at
    its length at t_anchor, lam = 1 is the plan itself (a homotopy for the DS solves; a
    `PiecewiseConstantAcceleration` with its levels scaled; other profiles unchanged)."""
    prof = hoist.profile
    if not isinstance(prof, PiecewiseConstantAcceleration):
        return hoist
    La = prof.evaluate(t_anchor)[0]
    return HoistPlan(PiecewiseConstantAcceleration(
        prof.switch_times, lam * prof.levels, (1 - lam) * La + lam * prof.initial_position,
        lam * prof.initial_velocity, prof.start_time))


_HOMOTOPY_STEPS = 4  # lam = 1/4, 1/2, 3/4, 1 after the closed form at lam = 0


def _homotopy_solve(residual, params, S, hoist, t0, a, v, guess, max_steps=32):
    """Solve the nine DS equations ``residual(z, (params, S, h1, h2, t0, a, v))`` (stage 1
    under plan h1, stage 2 under h2) by continuation in the hoist amplitude: at lam = 0 the
    plans are frozen at the cable length at t0 (stage 1) and at the guessed T0 (stage 2),
    where the fixed-length closed form ``guess(branches)`` solves them; Newton at
    lam = 1/4, 1/2, 3/4 from the previous root (an intermediate failure keeps the previous
    root), then the real solve at lam = 1. Returns (z, result).

    Why: plain Newton from the fixed-length guess diverged or reached a non-realisable
    root for 30 of 200 random hoist plans (hoist moving during the acceleration stage, CG
    depth 10-45 m, tests/test_crane_shapers.py); with the continuation 22 of 200. The rest
    are plans where the cable length changes by more than ~25 % during a stage, or the
    step phase omega_o v / (2 a) is near an odd multiple of pi (there the two steps
    decouple: at fixed length any split t_a1 / t_a2 with a full-period coast is a root, so
    the hoisted root moves far, often to t_a1 < 0); the error message names these
    (`_ds_diagnosis`). (A retry from the next branch, beta + pi, for a non-realisable
    stage took it to 18 of 200 but doubled the compiled solve: left out.) Gradients are
    implicit at the final (lam = 1) solve."""

    def run(branches):
        z0 = guess(branches)
        T0 = z0[4]
        sp = jax.lax.stop_gradient

        def step(z, lam):
            h1, h2 = _scaled_plan(hoist, lam, t0), _scaled_plan(hoist, lam, T0)
            zn, res = newton_solve(residual, z, (sp(params), sp(S), sp(h1), sp(h2), sp(t0),
                                                 sp(a), sp(v)), max_steps=max_steps)
            good = jnp.all(jnp.isfinite(zn)) & (res == RESULTS.successful)
            return jnp.where(good, zn, z), good

        lams = jnp.arange(1, _HOMOTOPY_STEPS, dtype=float) / _HOMOTOPY_STEPS
        z, _ = jax.lax.scan(step, sp(z0), lams)
        args = (params, S, hoist, hoist, t0, a, v)
        z, result = newton_solve(residual, z, args, max_steps=max_steps)
        ok = jnp.max(jnp.abs(residual(z, args))) < 1e-9
        result = RESULTS.where((result == RESULTS.successful) & ~ok,
                               RESULTS.nonlinear_divergence, result)
        return z, result

    return run(jnp.zeros(2))


def _ds_guess(params, S, hoist, t0, a, v):
    def guess(branches):
        g1 = _stage_guess(params, hoist, t0, a, v, branches[0])
        T0 = t0 + g1[3] + (S - v * g1[3]) / v  # symmetric stages cover v t_a2 / 2 each
        g2 = _stage_guess(params, hoist, T0, a, v, branches[1])
        return jnp.concatenate([g1, T0[None], g2])
    return guess


@eqx.filter_jit
def _ds_core(flags, nonlinear, wkb, params, S, hoist, t0, a, v):
    ps = flags[0]
    g1 = _stage_guess(params, hoist, t0, a, v)
    T0 = t0 + g1[3] + (S - v * g1[3]) / v
    f1 = f2 = None  # linear: omega_a = omega_c = omega_o(t) of (3.22)
    if nonlinear:  # static (a Python bool under filter_jit)
        f1 = _nonlinear_freq(params, hoist.kinematics(t0)[0], a, v, 1.0)
        f2 = _nonlinear_freq(params, hoist.kinematics(T0)[0], a, v, 1.0)

    def residual(z, args):
        params, S, h1, h2, t0, a, v = args
        z1, T, z2 = z[:4], z[4], z[5:]
        r1 = double_step_residual(z1, params, h1, t0, a, v, printed_signs=ps,
                                  frequency=f1, wkb=wkb)
        r2 = double_step_residual(z2, params, h2, T, a, v, printed_signs=ps,
                                  frequency=f2, wkb=wkb)
        dist = (_stage_distance(z1, a, 0.0, 1.0) + v * (T - t0 - z1[3])
                + _stage_distance(z2, a, v, -1.0))
        return jnp.concatenate([r1, ((dist - S) / S)[None], r2])

    return _homotopy_solve(residual, params, S, hoist, t0, a, v,
                           _ds_guess(params, S, hoist, t0, a, v), max_steps=64)


from ._impulse import (  # noqa: F401  (re-exported: the catalogue lives in its own module)
    CATALOGUE, EI, MZV, ZV, ZVD, ZVDD, AbstractImpulseShaper, ThreeHumpEI, TwoHumpEI,
    insensitivity_band, residual_vibration,
)


class Convolved(AbstractShaper):
    """A linear impulse shaper applied as a trolley command: the minimum-time rigid-body
    acceleration command (`rigid_body_command`) convolved with the impulse sequence. The
    impulses are positive and sum to one, so the shaped command stays within a_max and
    v_max and covers the same distance.

    ``omega`` [rad/s]: the design frequency; None uses the linear frequency (3.22) at the
    cable length when the trolley starts (what a linear design would take).
    switching_times = impulse times (design).
    """

    shaper: AbstractImpulseShaper
    omega: float | None = None
    zeta: float = 0.0

    def command(self, params, distance, hoist, limits, *, start=0.0, throw=True):
        require_x64("crane.Convolved.command")
        _check_distance(distance)
        t0 = _f(start)
        omega = self.omega
        if omega is None:
            omega = linear_frequency(params, hoist.kinematics(t0)[0])
        A, ti = self.shaper.impulses(omega, self.zeta)
        bt, bj = rigid_body_command(distance, limits, t0)
        times = (bt[:, None] + ti[None, :]).ravel()
        jumps = (bj[:, None] * A[None, :]).ravel()
        prof = _steps_to_profile(times, jumps, t0)
        return ShapedCommand(prof, hoist, jnp.max(times), ti, RESULTS.successful)
