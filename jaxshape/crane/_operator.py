"""A reproducible random crane operator (joystick-like commands) for Section 4.3.

A joystick operator commands VELOCITIES: hold the stick, release it, reverse. We model each
stick movement as a velocity step Delta v_i at time t_i, applied by the drive as a C^2 quintic
smoothstep S of duration D_i = 1.875 |Delta v_i| / a_max (1.875 = max S', so the peak
acceleration is exactly a_max):

    v(t) = sum_i Delta v_i S((t - t_i) / D_i),   S(x) = 10 x^3 - 15 x^4 + 6 x^5 on [0, 1],
    x(t) = x_0 + sum_i Delta v_i D_i I((t - t_i) / D_i),
    I(x) = 2.5 x^4 - 3 x^5 + x^6 on [0, 1], x - 1/2 beyond.

A move at speed v from rest back to rest covers exactly v (t_stop - t_start) (the two ramps'
areas cancel), so targets are hit exactly. The acceleration is C^1, which keeps the delay
solver at its order (no jump to step across). `random_operator` draws the moves with a seeded
`numpy.random.Generator`: alternating trolley targets on the usable track, hoist moves between
cable lengths, random speeds (a fraction of the allowed speed), pauses and overlaps, all
within Table 4.1's limits (or a fraction of them).
"""

import math

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from ._params import CraneParams
from ._profiles import AbstractProfile

__all__ = ["JoystickProfile", "OperatorSession", "random_operator"]


class JoystickProfile(AbstractProfile):
    """Smooth velocity-step profile (module docstring). Arrays: step times ``times`` [s],
    velocity steps ``dv`` [m/s], ramp durations ``durations`` [s]; ``initial`` [m]."""

    times: Array
    dv: Array
    durations: Array
    initial: Array

    def evaluate(self, t, ref=None):
        t = jnp.asarray(t, dtype=float)
        x = jnp.clip((t - self.times) / self.durations, 0.0, 1.0)
        xr = (t - self.times) / self.durations
        S = x**3 * (10 - 15 * x + 6 * x**2)
        dS = 30 * x**2 * (1 - x) ** 2
        integ = jnp.where(xr > 1.0, xr - 0.5, x**4 * (2.5 - 3 * x + x**2))
        integ = jnp.where(xr < 0.0, 0.0, integ)
        pos = self.initial + jnp.sum(self.dv * self.durations * integ)
        vel = jnp.sum(self.dv * S)
        acc = jnp.sum(self.dv * dS / self.durations)
        return pos, vel, acc

    def acceleration_steps(self):
        """(start, end) times [s] of each velocity change (numpy)."""
        t = np.asarray(self.times)
        return np.stack([t, t + np.asarray(self.durations)], axis=1)


class OperatorSession(eqx.Module):
    """A drawn session: ``trolley`` (position profile [m]), ``hoist`` (cable length [m]),
    ``duration`` [s], and the limits used (speed fraction of Table 4.1)."""

    trolley: JoystickProfile
    hoist: JoystickProfile
    duration: float = eqx.field(static=True)
    speed_fraction: float = eqx.field(static=True)


def _moves(rng, targets, start, x0, vmax, amax, vfrac_range, pause_range):
    times, dv, dur = [], [], []
    t, x = start, x0
    for target in targets:
        v = vmax * rng.uniform(*vfrac_range) * np.sign(target - x)
        dist = abs(target - x)
        D = 1.875 * abs(v) / amax
        # a move must at least contain its two ramps
        cruise = max(dist / abs(v), D)
        v = np.sign(v) * dist / cruise
        D = 1.875 * abs(v) / amax
        times += [t, t + cruise]
        dv += [v, -v]
        dur += [D, D]
        t = t + cruise + D + rng.uniform(*pause_range)
        x = target
    return times, dv, dur, t


def random_operator(seed: int, params: CraneParams, *, n_trolley_cycles: int = 4,
                    n_hoist_cycles: int = 4, speed_fraction: float = 1.0,
                    track=(0.5, 4.5), cable_range=(1.0, 2.25), initial_cable=2.0,
                    min_move: float = 1.0, pause_range=(1.5, 5.0)) -> OperatorSession:
    """Seeded operator session within the drive limits of ``params`` times ``speed_fraction``.

    ``n_trolley_cycles`` back-and-forth trolley moves (2 moves each) on ``track`` [m] (Table 4.1:
    5 m usable), ``n_hoist_cycles`` hoist-lower cycles within ``cable_range`` [m] (Table 4.1:
    2.5 m maximum hoist distance), started at random instants during the trolley session (so
    they overlap with trolley moves). Speeds are drawn in [0.6, 1] x the allowed velocity
    (``speed_fraction`` x max velocity); accelerations are always at most the drive limit.
    ``pause_range`` [s]: the operator's pause after each trolley move.
    The same seed gives the same targets and timing pattern at any speed fraction.
    """
    where = "random_operator"
    if not 0 < speed_fraction <= 1:
        raise ValueError(f"speed_fraction = {speed_fraction} must be in (0, 1]")
    for name, v in (("n_trolley_cycles", n_trolley_cycles), ("n_hoist_cycles", n_hoist_cycles)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not 0 <= v <= 10_000:
            raise ValueError(f"{where}: {name} = {v!r} must be an integer in [0, 10000]")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"{where}: seed = {seed!r} must be a non-negative integer")
    for name, pair in (("track", track), ("cable_range", cable_range),
                       ("pause_range", pause_range)):
        a, b = (float(x) for x in pair)
        if not (np.isfinite(a) and np.isfinite(b) and a <= b) or (name != "track" and a < 0):
            raise ValueError(f"{where}: {name} = {tuple(pair)} must be finite with lo <= hi"
                             + ("" if name == "track" else " and lo >= 0"))
    if not (np.isfinite(min_move) and min_move >= 0):
        raise ValueError(f"{where}: min_move = {min_move} must be finite and >= 0")
    if not (np.isfinite(initial_cable) and cable_range[0] <= initial_cable <= cable_range[1]):
        raise ValueError(f"{where}: initial_cable = {initial_cable} must lie in cable_range "
                         f"{tuple(cable_range)}")
    rng = np.random.default_rng(seed)
    vt = float(params.max_trolley_velocity) * speed_fraction
    at = float(params.max_trolley_acceleration)
    vh = float(params.max_hoist_velocity) * speed_fraction
    ah = float(params.max_hoist_acceleration)
    for name, v in (("max_trolley_velocity", vt), ("max_trolley_acceleration", at),
                    ("max_hoist_velocity", vh), ("max_hoist_acceleration", ah)):
        if not np.isfinite(v):
            raise ValueError(f"random_operator: params.{name} must be finite (Table 4.1)")
    lo, hi = track
    targets, x = [], lo
    for _ in range(n_trolley_cycles):
        fwd = rng.uniform(max(x + min_move, lo + 0.5 * (hi - lo)), hi)
        back = rng.uniform(lo, max(lo, fwd - min_move))
        targets += [fwd, back]
        x = back
    tt, tdv, tdur, t_end = _moves(rng, targets, 1.0, lo, vt, at, (0.6, 1.0), pause_range)
    clo, chi = cable_range
    htargets, L = [], initial_cable
    for _ in range(n_hoist_cycles):
        up = rng.uniform(clo, clo + 0.3 * (chi - clo))
        down = rng.uniform(clo + 0.6 * (chi - clo), chi)
        htargets += [up, down]
    starts = np.sort(rng.uniform(1.0, max(2.0, t_end - 4.0), size=1))
    ht, hdv, hdur, h_end = _moves(rng, htargets, float(starts[0]), initial_cable, vh, ah,
                                  (0.6, 1.0), (1.0, 6.0))
    duration = float(max(t_end, h_end) + 8.0)
    f = lambda a: jnp.asarray(np.asarray(a, dtype=float))  # noqa: E731
    trolley = JoystickProfile(f(tt), f(tdv), f(tdur), f(lo))
    hoist = JoystickProfile(f(ht), f(hdv), f(hdur), f(initial_cable))
    return OperatorSession(trolley=trolley, hoist=hoist, duration=duration,
                           speed_fraction=float(speed_fraction))


def _check_settling_inputs(ts, sway_m, steps, threshold, min_window, where):
    """ValueErrors naming the argument: 1-D ts and sway_m of one length, steps (k, 2),
    threshold > 0 and min_window >= 0 finite. Returns (ts, |sway_m|, steps) as arrays."""
    for name, v, lo in (("threshold", threshold, None), ("min_window", min_window, 0.0)):
        try:
            a = None if isinstance(v, (bool, str)) else np.asarray(v, dtype=float)
        except (TypeError, ValueError):
            a = None
        if a is None or a.ndim != 0 or not np.isfinite(a) or (a <= 0 if lo is None
                                                               else a < lo):
            raise ValueError(f"{where}: {name} = {v!r} must be a finite number "
                             f"{'> 0 m' if lo is None else '>= 0 s'}")
    ts, sway_m = np.asarray(ts, dtype=float), np.asarray(sway_m, dtype=float)
    if ts.ndim != 1 or ts.size == 0 or sway_m.shape != ts.shape:
        raise ValueError(f"{where}: ts has shape {ts.shape} and sway_m {sway_m.shape}: they "
                         "must be non-empty 1-D arrays of one length (the sway [m] at each time "
                         "[s])")
    steps = np.asarray(steps, dtype=float)
    if steps.size == 0:
        steps = steps.reshape(0, 2)
    if steps.ndim != 2 or steps.shape[1] != 2:
        raise ValueError(f"{where}: steps has shape {steps.shape}: expected (k, 2), one "
                         "(start, end) pair [s] per acceleration step")
    return ts, np.abs(sway_m), steps


def settling_times(ts, sway_m, steps, threshold: float = 5e-3, min_window: float = 4.0):
    """For each acceleration step (start, end): time after its end until |sway| stays below
    ``threshold`` [m] up to the next step's start. If it does not settle in that window: inf
    when the window is at least ``min_window`` [s] long, NaN (not measurable) otherwise."""
    ts, sway_m, steps = _check_settling_inputs(ts, sway_m, steps, threshold, min_window,
                                               "settling_times")
    order = np.argsort(steps[:, 0])
    steps = steps[order]
    out = []
    for i, (s, e) in enumerate(steps):
        nxt = steps[i + 1, 0] if i + 1 < len(steps) else ts[-1]
        if nxt <= e:
            continue  # the next stick movement starts during this ramp: no window
        m = (ts >= e) & (ts <= nxt)
        if not m.any():
            continue
        above = np.nonzero(sway_m[m] >= threshold)[0]
        tw = ts[m]
        if above.size == 0:
            out.append(0.0)
        elif above[-1] == tw.size - 1:
            out.append(np.inf if nxt - e >= min_window else np.nan)
        else:
            out.append(float(tw[above[-1] + 1] - e))
    return np.array(out)


def settling_report(ts, sway_m, steps, threshold: float = 5e-3, min_window: float = 4.0):
    """Every acceleration step, settled or not (the per-step detail of `settling_times`).

    Settling time: from the END of the step until |sway| stays below ``threshold`` [m] up to
    the start of the next stick movement (the next step's start, or the end of the record).
    Returns one dict per step, in time order: ``start``, ``end``, ``window`` [s] (next start
    minus end; <= 0 when the next movement starts during this ramp), ``settle`` [s] (nan if
    it did not settle inside the window), ``status`` ("settled", "not settled" when the window
    is at least ``min_window``, "window too short" otherwise, "overlapped" for window <= 0),
    ``sway_at_window_end`` [m] (max |sway| over the last 0.5 s of the window) and
    ``peak_after`` [m] (max |sway| in the window).
    """
    ts, sway_m, steps = _check_settling_inputs(ts, sway_m, steps, threshold, min_window,
                                               "settling_report")
    steps = steps[np.argsort(steps[:, 0])]
    out = []
    for i, (s, e) in enumerate(steps):
        nxt = steps[i + 1, 0] if i + 1 < len(steps) else ts[-1]
        d = dict(start=float(s), end=float(e), window=float(nxt - e), settle=math.nan,
                 sway_at_window_end=math.nan, peak_after=math.nan)
        m = (ts >= e) & (ts <= nxt)
        if nxt <= e or not m.any():
            d["status"] = "overlapped"
            out.append(d)
            continue
        tw, aw = ts[m], sway_m[m]
        d["peak_after"] = float(aw.max())
        d["sway_at_window_end"] = float(aw[tw >= tw[-1] - 0.5].max())
        above = np.nonzero(aw >= threshold)[0]
        if above.size == 0:
            d["settle"], d["status"] = 0.0, "settled"
        elif above[-1] == tw.size - 1:
            d["status"] = "not settled" if nxt - e >= min_window else "window too short"
        else:
            d["settle"], d["status"] = float(tw[above[-1] + 1] - e), "settled"
        out.append(d)
    return out


__all__ += ["settling_times", "settling_report"]
