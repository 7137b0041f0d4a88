"""The double-step solve ((3.36), (3.45)-(3.47)) shared by `shapers.DoubleStep` and the
exact double step (`_exact_ds`): the guesses, the hoist-amplitude continuation with the
global-search fallback (`_ds_search`), on the linear plant of `_ds_linear`."""


import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, newton_solve
from ._params import CraneParams, check_cable_length
from ._profiles import PiecewiseConstantAcceleration
from ._limits import HoistPlan, _arrays, _f

from ._ds_linear import (  # noqa: F401 (re-exported to the shapers)
    _alpha,
    _hanging,
    _denominator,
    linear_frequency,
    hoist_damping,
    damping_integral,
    phase_integral,
    _coefficients,
    _coefficients_jit,
    _coefficients_autodiff,
    _wkb_log_ratio,
    double_step_residual,
    double_step_constraints,
    _phases,
    _stage_guess,
    _stage_distance,
    _CHEB_N,
    _CHEB_H,
    _CHEB_X,
    _CHEB_VINV,
)
from ._ds_search import search_guess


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


def _homotopy_solve(residual, params, S, hoist, t0, a, v, guess, max_steps=32,
                    fallback=None):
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
    stage took it to 18 of 200 but doubled the compiled solve: left out.) Issue 17: those
    roots exist (the first step then takes almost all of v / a); ``fallback(params, S,
    hoist, t0, a, v)`` (the global search of `_ds_search`) gives the start of one more
    Newton when the continuation's root is not realisable: 0 of 200 fail. Gradients are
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
        if fallback is not None:
            # a root that is not realisable (or none): Newton from the global search's
            # start instead (the primary path, and so every value it gives, is unchanged)
            ok = ((result == RESULTS.successful) & _ordered(z[:4]) & _ordered(z[5:])
                  & (z[4] >= t0 + z[3] - 1e-9) & jnp.all(jnp.isfinite(z))
                  & (jnp.max(jnp.abs(residual(z, args))) < 1e-9))

            def retry(ops):
                zs = fallback(*sp(ops[2]))
                return newton_solve(residual, zs, args, max_steps=max_steps)

            z, result = jax.lax.cond(jax.lax.stop_gradient(ok), lambda ops: (ops[0], ops[1]),
                                     retry, (z, result, (params, S, hoist, t0, a, v)))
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

    def fallback(*args):
        return search_guess(*args, printed_signs=jax.lax.stop_gradient(ps),
                            wkb=1.0 if wkb else None)

    return _homotopy_solve(residual, params, S, hoist, t0, a, v,
                           _ds_guess(params, S, hoist, t0, a, v), max_steps=64,
                           fallback=fallback)
