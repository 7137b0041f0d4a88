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
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, newton_solve, require_x64
from ..numerics._x64 import concrete_values
from ._params import CraneParams, apply_guard, check_cable_length, check_unbatched, traced_checks
from ._profiles import PiecewiseConstantAcceleration

__all__ = [
    "TrolleyLimits", "HoistPlan", "ShapedCommand", "AbstractShaper", "SingleStep",
    "DoubleStep", "AbstractImpulseShaper", "ZV", "ZVD", "ZVDD", "MZV", "EI", "TwoHumpEI",
    "ThreeHumpEI", "Convolved", "rigid_body_command", "residual_vibration",
    "insensitivity_band", "linear_frequency", "hoist_damping", "phase_integral",
    "damping_integral", "double_step_residual", "double_step_constraints", "CATALOGUE",
]

from ._impulse import (  # noqa: F401  (re-exported: the catalogue lives in its own module)
    CATALOGUE, EI, MZV, ZV, ZVD, ZVDD, AbstractImpulseShaper, ThreeHumpEI, TwoHumpEI,
    insensitivity_band, residual_vibration,
)
from ._limits import HoistPlan, TrolleyLimits, _arrays, _f
from ._ds_solve import (
    _coefficients, _ds_core, _ds_diagnosis, _nonlinear_freq, _ordered, _stage_distance,
    damping_integral, double_step_constraints, double_step_residual, hoist_damping,
    linear_frequency, phase_integral,
)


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


def _check_distance(distance, limits=None):
    if isinstance(distance, (str, bytes, bool, np.bool_)) or distance is None:
        raise TypeError(f"transfer distance = {distance!r}: expected a real number (m), got "
                        f"{type(distance).__name__}")
    if not isinstance(distance, jax.core.Tracer):
        d = np.asarray(distance)
        if d.dtype.kind not in "iuf":
            raise TypeError(f"transfer distance = {distance!r}: expected a real number (m), "
                            f"got dtype {d.dtype}")
    if jnp.ndim(distance) != 0:
        raise ValueError(f"transfer distance: expected a scalar (m), got shape "
                         f"{jnp.shape(distance)}; use jax.vmap for several distances")
    v = concrete_values(distance)
    if v is not None and not (np.isfinite(v) and v > 0):
        raise ValueError(f"transfer distance = {float(v)!r} m is invalid: must be finite and > 0")


def _entry(what, params, distance, hoist, limits, start, throw, *, use_limits=True):
    """Type and range checks at a shaper's public entry (eager: raise), and the traced
    invariants [(bad, message)] for `apply_guard` (under jit/vmap/grad)."""
    if not isinstance(throw, (bool, np.bool_)):
        raise TypeError(f"{what}: throw = {throw!r}: must be True or False")
    if not isinstance(params, CraneParams):
        raise TypeError(f"{what}: params must be a CraneParams, got {type(params).__name__}")
    check_unbatched(params, what)
    if not isinstance(hoist, HoistPlan):
        raise TypeError(f"{what}: hoist must be a HoistPlan (HoistPlan.constant / move / "
                        f"moves), got {type(hoist).__name__}")
    if not isinstance(limits, TrolleyLimits):
        raise TypeError(f"{what}: limits must be a TrolleyLimits (e.g. TrolleyLimits.of("
                        f"params)), got {type(limits).__name__}")
    _check_distance(distance)
    if isinstance(start, (str, bytes, bool, np.bool_)) or start is None or jnp.ndim(start):
        raise TypeError(f"{what}: start = {start!r}: expected a real scalar time (s)")
    sv = concrete_values(start)
    if sv is not None and not np.isfinite(sv):
        raise ValueError(f"{what}: start = {float(sv)!r} s is invalid: must be finite")
    checks = list(traced_checks(params))
    named = [("transfer distance", distance, lambda x: jnp.isfinite(x) & (x > 0),
              "must be finite and > 0 m"),
             ("start", start, jnp.isfinite, "must be a finite time [s]")]
    if use_limits:
        named += [("limits.max_acceleration", limits.max_acceleration,
                   lambda x: jnp.isfinite(x) & (x > 0), "must be finite and > 0 m/s^2"),
                  ("limits.max_velocity", limits.max_velocity,
                   lambda x: jnp.isfinite(x) & (x > 0), "must be finite and > 0 m/s")]
    for name, x, ok, rng in named:
        if isinstance(x, jax.core.Tracer):
            checks.append((jnp.any(~ok(jnp.asarray(x, dtype=float))),
                           f"{name} is invalid: {rng}"))
    return checks


def _guard(cmd, checks, what, throw, inputs=None):
    """NaN outputs and RESULTS.invalid_input for a traced invalid input (throw=False, per
    lane under vmap; NaN derivatives in ``inputs`` there), or an error naming it
    (throw=True)."""
    return apply_guard(cmd, checks, throw, RESULTS, what + ": ", inputs)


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
    if not isinstance(limits, TrolleyLimits):
        raise TypeError("rigid_body_command: limits must be a TrolleyLimits, got "
                        f"{type(limits).__name__}")
    _check_distance(distance)
    sv = concrete_values(start)
    if sv is not None and not np.all(np.isfinite(sv)):
        raise ValueError(f"rigid_body_command: start = {sv!r} s is invalid: must be finite")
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
        n = self.coast_cycles
        if n is not None and (isinstance(n, (bool, np.bool_))
                              or not isinstance(n, (int, np.integer))):
            raise TypeError(f"SingleStep.coast_cycles = {n!r}: must be an integer >= 0 "
                            "(or None to choose it)")
        if n is not None and n < 0:
            raise ValueError(f"SingleStep.coast_cycles = {self.coast_cycles}: must be >= 0")
        x = self.xi_limit
        if isinstance(x, (str, bytes, bool, np.bool_)) or not np.isscalar(x) or not (
                float(x) > 0):
            raise ValueError(f"SingleStep.xi_limit = {x!r}: must be a number > 0 s^-2 "
                             "(the (2.28) validity limit, default 0.1; inf: no limit)")

    def periods(self, params: CraneParams, L: ArrayLike, acc: ArrayLike, coeffs=None):
        """(T_a, T_c) [s] at cable length L and trolley acceleration f'' [m/s^2].

        ``coeffs`` = (omega_o, c_1..c_4) of (2.15) at L (computed when None)."""
        check_cable_length(params, L, "SingleStep.periods: L (the cable length)")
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
        what = f"crane.SingleStep({self.variant}).command"
        checks = _entry(what, params, distance, hoist, limits, start, throw,
                        use_limits=self.coast_cycles is None)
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
        return _finish(_guard(cmd, checks, what, throw,
                              (params, distance, hoist, limits, start)), what, throw)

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


# Coast end (T - start) [s] up to which the DS constraint solve is tested: 1333 s (S = 4 km
# at 3 m/s, Table 3.1's plan) converges, 2000 s (S = 6 km) reaches max_steps (issue 17).
_DS_MAX_COAST = 1300.0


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
        checks = _entry("crane.DoubleStep.command", params, distance, hoist, limits, start,
                        throw)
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
                coast = float(T - t0)
                long_note = (
                    f"The coast ends T - start = {coast:.6g} s after the start: the transfer "
                    f"distance S = {float(S):.6g} m is beyond the DS solve's supported range "
                    f"(coast end up to about {_DS_MAX_COAST:.0f} s, i.e. S up to about "
                    f"{_DS_MAX_COAST * float(v):.3g} m at max_velocity = {float(v):.6g} m/s): "
                    "at such absolute times the deceleration stage's constraints cannot be "
                    "resolved to the solver's 1e-12 tolerance in float64; split the transfer "
                    "into shorter moves. "
                    if coast > _DS_MAX_COAST else "")
                detail = long_note + (
                          f"(constraint solve (3.36), (3.45)-(3.47) for S = {float(S):.6g} m, "
                          f"a = {float(a):.6g} m/s^2, v = {float(v):.6g} m/s; switching times "
                          f"{np.round(np.asarray(z), 4).tolist()}) "
                          + ("" if long_note else _ds_diagnosis(params, hoist, t0, z, a, v)))
        # a failed solve (throw=False) still gets a well-formed (monotone) profile
        Tp = jnp.maximum(T, t0 + z1[3])
        times = jnp.stack([t0, t0 + z1[0], t0 + jnp.maximum(z1[2], z1[0]), t0 + z1[3],
                           Tp, Tp + z2[0], Tp + jnp.maximum(z2[2], z2[0]), Tp + z2[3]])
        times = jax.lax.cummax(times)
        levels = jnp.stack([a, 0 * a, a, 0 * a, -a, 0 * a, -a, 0 * a])
        prof = PiecewiseConstantAcceleration(times, levels, start_time=t0)
        cmd = ShapedCommand(prof, hoist, times[-1], z, result)
        cmd = _guard(cmd, checks, "crane.DoubleStep.command", throw,
                     (params, distance, hoist, limits, start))
        return _finish(cmd, "crane.DoubleStep.command", throw, detail)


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

    def __check_init__(self):
        if not isinstance(self.shaper, AbstractImpulseShaper):
            raise TypeError(f"Convolved.shaper = {self.shaper!r}: must be an impulse shaper "
                            "instance (e.g. Convolved(ZV())), one of "
                            + ", ".join(sorted(CATALOGUE)))

    def command(self, params, distance, hoist, limits, *, start=0.0, throw=True):
        require_x64("crane.Convolved.command")
        checks = _entry("crane.Convolved.command", params, distance, hoist, limits, start,
                        throw)
        t0 = _f(start)
        omega = self.omega
        if omega is None:
            omega = linear_frequency(params, hoist.kinematics(t0)[0])
        A, ti = self.shaper.impulses(omega, self.zeta)
        bt, bj = rigid_body_command(distance, limits, t0)
        times = (bt[:, None] + ti[None, :]).ravel()
        jumps = (bj[:, None] * A[None, :]).ravel()
        prof = _steps_to_profile(times, jumps, t0)
        cmd = ShapedCommand(prof, hoist, jnp.max(times), ti, RESULTS.successful)
        return _guard(cmd, checks, "crane.Convolved.command", throw,
                      (params, distance, hoist, limits, start, self))
