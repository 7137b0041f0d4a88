"""Eager checks of `simulate`'s inputs that need more than a comparison: profile arguments
named in their errors, and the up-front step budget of long adaptive solves."""

import numpy as np

from ..numerics._x64 import concrete_values
from ._profiles import Constant, PiecewiseConstantAcceleration, as_profile


def named_profile(x, what):
    """`as_profile` with ``what`` (the argument and its meaning) in the message."""
    try:
        return as_profile(x)
    except (TypeError, ValueError) as e:
        raise type(e)(f"simulate: {what}: {e}") from None


def _moves(profile) -> bool:
    """False for a concrete profile at rest (a Constant, or a piecewise profile with zero
    levels and zero initial velocity); True otherwise (conservative)."""
    if isinstance(profile, Constant):
        return False
    if isinstance(profile, PiecewiseConstantAcceleration):
        lv = concrete_values(profile.levels)
        v0 = concrete_values(profile.initial_velocity)
        return lv is None or v0 is None or bool(np.any(lv != 0) or np.any(v0 != 0))
    return True


# Before refusing an adaptive solve up front, its sway period is overestimated by this
# factor: the refusal is for spans that need more than max_steps steps even at one step
# per (overestimated) period, which no adaptive solve of an undamped sway achieves.
_PERIOD_SAFETY = 4.0


def check_step_budget(params, trolley, hoist, y0, c0, c1, max_steps):
    """Refuse up front an adaptive solve that cannot finish in ``max_steps`` steps: an
    undamped sway (damping 0) that is excited (a moving profile or a non-rest y0) needs at
    least one step per sway period. Only looked at for spans over max_steps seconds (cheap
    for every ordinary call)."""
    span = float(np.max(c1 - c0))
    if not span > max_steps:  # every sway period of a crane is over 1 s
        return
    c = concrete_values(params.damping)
    if c is None or np.any(c != 0):
        return  # a damped sway decays: the steps may grow without bound
    rest = y0 is None or (concrete_values(y0) is not None and not np.any(np.asarray(y0)))
    if rest and not _moves(trolley) and not _moves(hoist):
        return  # nothing excites the sway: the solution is the rest state
    vals = [concrete_values(getattr(params, n)) for n in ("cg_offset", "radius_of_gyration",
                                                           "gravity")]
    if any(v is None for v in vals):
        return
    ts = np.linspace(float(np.min(c0)), float(np.max(c1)), 65)
    try:
        L = float(np.max(np.asarray(hoist.position(np.concatenate(
            [ts, np.asarray(hoist.breakpoints, dtype=float).ravel()])))))
    except Exception:  # noqa: BLE001  (a traced or exotic profile: no estimate, no refusal)
        return
    R, kb, g = (float(v) for v in vals)
    period = _PERIOD_SAFETY * 2 * np.pi * np.sqrt((L + R + kb) / g)
    need = span / period
    if need > max_steps:
        raise ValueError(
            f"simulate: t_span = ({float(np.min(c0)):.6g}, {float(np.max(c1)):.6g}) s spans "
            f"about {span / period * _PERIOD_SAFETY:.3g} sway periods of the undamped crane; "
            f"the adaptive solve needs at least one step per period, over the step budget "
            f"max_steps = {max_steps}. Shorten t_span, pass a larger max_steps (one step "
            "per period at least, ~20 for rtol 1e-10), or give params a damping > 0")
