"""A shaper-comparison view (issue 19): every candidate impulse shaper's residual sway
against cable-length error, against cable length over a range, or against sway frequency
over a range, with its move time, and the recommended one (the fastest that meets a stated
criterion). Klipper's calibrate-and-plot workflow, for a crane.

Model (stated, for speed): the payload is the LINEAR pendulum of the crane's sway mode,

    u'' + c u' + omega(L)^2 u = -f''(t),

u [m] the payload's horizontal offset from the trolley, f''(t) the trolley acceleration
[m/s^2], omega(L) the crane's linear sway frequency (3.22) at cable length L
(`shapers.linear_frequency`) and c = `CraneParams.damping` [1/s] (damping ratio
zeta = c / (2 omega)). The command is the minimum-time rigid-body move
(`rigid_body_command`) convolved with the shaper's impulses (what `Convolved` sends), the
shaper designed for the nominal cable length. Everything is closed form: the free
oscillation after the last acceleration step is the sum of the steps' complex amplitudes,
evaluated for every cable length at once (`jax.vmap`). Four-bar effects (nonlinearity,
hoisting) are not in this view: check a chosen design with `simulate`.
"""

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics import require_x64
from ..numerics._x64 import concrete_values
from ._impulse import CATALOGUE, AbstractImpulseShaper, _residual
from ._params import CraneParams
from ._shapers import TrolleyLimits, linear_frequency, rigid_body_command


class ShaperComparison(eqx.Module):
    """What `compare_shapers` returns (SI units; arrays over shapers k and cable lengths m).

    - `names` (k,): the candidate shapers' names.
    - `axis`: what was varied, ``"length_error"`` (default), ``"cable_length"``
      (``cable_length_range``) or ``"frequency"`` (``frequency_range``); the plot's x axis.
    - `length_error` (m,): relative cable-length error e [1] (true L = L_design (1 + e));
      NaN over a frequency range.
    - `cable_length` (m,): the true cable lengths [m] (NaN over a frequency range);
      `design_cable_length` [m].
    - `frequency_hz` (m,): the true sway frequencies [Hz] (linear, (3.22), at the cable
      lengths, or the sampled range); `design_frequency_hz` [Hz]: the shapers' design
      frequency.
    - `residual_fraction` (k, m): the Singer-Seering residual vibration of each shaper
      (`residual_vibration`), a fraction of the unshaped residual.
    - `residual_m` (k, m): the residual sway amplitude [m] of the shaped transfer,
      `settle_time_s` after the trolley stops; `unshaped_residual_m` (m,): the same for
      the unshaped (rigid-body) move.
    - `duration_s` (k,): the shaper's length t_N [s]; `move_time_s` (k,): the transfer time
      of the shaped command [s] (rigid-body move + t_N); `rigid_move_time_s` [s].
    - `worst_residual_m` (k,): the largest residual over the lengths [m]; `meets` (k,):
      worst_residual_m <= `max_residual_m`.
    - `recommended_index`: the fastest shaper that meets the criterion (-1: none);
      `recommended` gives its name (or None).
    - `distance_m`, `max_residual_m`, `settle_time_s`, `damping`: the inputs [m, m, s, 1/s].
    """

    names: tuple[str, ...] = eqx.field(static=True)
    length_error: Array
    cable_length: Array
    design_cable_length: Array
    frequency_hz: Array
    design_frequency_hz: Array
    residual_fraction: Array
    residual_m: Array
    unshaped_residual_m: Array
    duration_s: Array
    move_time_s: Array
    rigid_move_time_s: Array
    worst_residual_m: Array
    meets: Array
    recommended_index: Array
    distance_m: Array
    max_residual_m: Array
    settle_time_s: Array
    damping: Array
    axis: str = eqx.field(static=True, default="length_error")

    @property
    def recommended(self) -> str | None:
        """Name of the fastest shaper meeting the criterion, None if none does."""
        i = int(np.asarray(self.recommended_index))
        return None if i < 0 else self.names[i]

    def __repr__(self) -> str:
        try:
            e = 100 * np.asarray(self.length_error)
            L, f = np.asarray(self.cable_length), np.asarray(self.frequency_hz)
            span = {"length_error": f"cable-length error {e[0]:+.3g} % .. {e[-1]:+.3g} % "
                                    f"({e.size} lengths)",
                    "cable_length": f"cable length {L[0]:.4g} .. {L[-1]:.4g} m ({L.size} "
                                    "lengths)",
                    "frequency": f"sway frequency {f[0]:.4g} .. {f[-1]:.4g} Hz ({f.size} "
                                 "frequencies)"}[self.axis]
            Ld = float(self.design_cable_length)
            fd = float(self.design_frequency_hz)
            head = (f"ShaperComparison: {float(self.distance_m):g} m transfer, design "
                    + (f"cable length {Ld:g} m ({fd:.4g} Hz)" if np.isfinite(Ld)
                       else f"frequency {fd:.4g} Hz")
                    + f", {span}; criterion: residual "
                    f"sway <= {1e3 * float(self.max_residual_m):g} mm "
                    + (f"{float(self.settle_time_s):g} s after the stop"
                       if float(self.settle_time_s) else "at the stop") + " (linear pendulum)")
            w = max(len(n) for n in self.names + ("unshaped",))
            lines = [head, f"  {'shaper':<{w}}  duration [s]  move time [s]  "
                           + "worst residual [mm]  meets"]
            unsh = 1e3 * float(np.max(np.asarray(self.unshaped_residual_m)))
            lines.append(f"  {'unshaped':<{w}}  {0.0:12.3f}  {float(self.rigid_move_time_s):13.3f}"
                         f"  {unsh:19.1f}  {'yes' if unsh <= 1e3 * float(self.max_residual_m) else 'no'}")
            for i, n in enumerate(self.names):
                lines.append(f"  {n:<{w}}  {float(self.duration_s[i]):12.3f}  "
                             f"{float(self.move_time_s[i]):13.3f}  "
                             f"{1e3 * float(self.worst_residual_m[i]):19.1f}  "
                             f"{'yes' if bool(self.meets[i]) else 'no'}")
            rec = self.recommended
            lines.append("  recommended: " + (f"{rec} (the fastest that meets the criterion)"
                                              if rec else "none meets the criterion"))
            return "\n".join(lines)
        except (TypeError, ValueError, IndexError, jax.errors.JAXTypeError):  # traced / batched
            return eqx.Module.__repr__(self)


def _candidates(candidates) -> tuple[tuple[str, ...], list[AbstractImpulseShaper]]:
    if candidates is None:
        candidates = CATALOGUE
    if isinstance(candidates, Mapping):
        names, shapers = tuple(candidates), list(candidates.values())
    elif isinstance(candidates, Sequence) and not isinstance(candidates, str):
        shapers = list(candidates)
        names = tuple(getattr(s, "name", "") or type(s).__name__ for s in shapers)
    else:
        raise TypeError("compare_shapers: candidates must be None, a dict name -> shaper or a "
                        f"sequence of impulse shapers (got {type(candidates).__name__})")
    if not shapers:
        raise ValueError("compare_shapers: candidates is empty (give at least one shaper)")
    for n, s in zip(names, shapers):
        if not isinstance(s, AbstractImpulseShaper):
            raise TypeError(f"compare_shapers: candidate {n!r} is a {type(s).__name__}, not an "
                            "impulse shaper (ZV, ZVD, ZVDD, MZV, EI, TwoHumpEI, ThreeHumpEI)")
    if len(set(names)) != len(names):
        raise ValueError(f"compare_shapers: candidate names {names} are not unique (pass a "
                         "dict name -> shaper)")
    return names, shapers


def _positive(name, x, ok, rng):
    v = concrete_values(x)
    if v is None:
        raise ValueError(f"compare_shapers: {name} must be concrete (an eager view)")
    v = np.asarray(v, float)
    if v.ndim != 0 or not (np.isfinite(v) and ok(v)):
        raise ValueError(f"compare_shapers: {name} = {v!r} is invalid: must be {rng}")
    return float(v)


def _envelope(times, jumps, w, c, t_obs):
    """|Z(t_obs)|: the envelope [m] of u'' + c u' + w^2 u = -a(t) after the last step of
    a(t) = sum_k jumps_k H(t - times_k) (sum jumps = 0). A step b at t_k adds the free
    oscillation Re[(b / w^2)(1 - i zeta w / w_d) e^{s (t - t_k)}], s = -zeta w + i w_d;
    u = Re Z and (u' + zeta w u) / w_d = -Im Z, so |Z| is the amplitude."""
    zeta = c / (2 * w)
    wd = w * jnp.sqrt(1 - zeta**2)
    dt = t_obs - times
    amp = jumps * jnp.exp(-zeta * w * dt)
    re, im = jnp.sum(amp * jnp.cos(wd * dt)), jnp.sum(amp * jnp.sin(wd * dt))
    return jnp.hypot(re, im) * jnp.hypot(1.0, zeta * w / wd) / w**2


@jax.jit
def _core(trains, bt, bj, w, c, ts):
    """Residual envelopes [m] and Singer-Seering fractions of each impulse train (A, t) for
    every sway frequency w (vmapped), the shaper lengths and move times, and the unshaped
    (rigid-body) move's envelope. One compilation per candidate set."""

    def over_lengths(times, jumps, t_obs):
        return jax.vmap(lambda wi: _envelope(times, jumps, wi, c, t_obs))(w)

    res, fracs, dur, move = [], [], [], []
    for A, ti in trains:
        times = (bt[:, None] + ti[None, :]).ravel()
        jumps = (bj[:, None] * A[None, :]).ravel()
        t_stop = jnp.max(times)
        res.append(over_lengths(times, jumps, t_stop + ts))
        fracs.append(jax.vmap(lambda wi, A=A, ti=ti: _residual(A, ti, wi, c / (2 * wi)))(w))
        dur.append(ti[-1])
        move.append(t_stop)
    unshaped = over_lengths(bt, bj, bt[-1] + ts)
    return jnp.stack(res), jnp.stack(fracs), jnp.stack(dur), jnp.stack(move), unshaped


def compare_shapers(params: CraneParams, cable_length: ArrayLike | None, *,
                    length_error: float | None = None, num: int = 41, distance: float = 40.0,
                    limits: TrolleyLimits | None = None,
                    candidates: Mapping[str, AbstractImpulseShaper]
                    | Sequence[AbstractImpulseShaper] | None = None,
                    max_residual: float = 0.05, settle_time: float = 0.0,
                    cable_length_range: tuple[float, float] | None = None,
                    frequency_range: tuple[float, float] | None = None,
                    design_frequency: float | None = None) -> ShaperComparison:
    """Compare impulse shapers for one crane transfer over a cable-length uncertainty, a
    cable-length range or a sway-frequency range, and recommend the fastest one whose
    residual sway meets the criterion (linear pendulum model: see the module docstring;
    SI units).

    - `params`: the crane (`CraneParams`); its `damping` c [1/s] damps the sway mode, and
      each shaper is designed for the damping ratio c / (2 omega) at the design frequency.
    - `cable_length` [m]: the design (nominal) cable length; every shaper is designed for
      its linear sway frequency (3.22). May be None when `design_frequency` is given.
    - `design_frequency` [Hz] (> 0): design the shapers for this sway frequency instead
      (e.g. a measured one, or the mode of a model of your own); default the linear
      frequency at `cable_length`.
    - What varies (one of, `num` values, 2 <= num <= 10001):
      `length_error` [1] (default 0.1): the true cable length ranges over L (1 + e) for e
      in [-length_error, +length_error] (0 <= length_error < 1);
      `cable_length_range` = (L_lo, L_hi) [m]: the true cable length over [L_lo, L_hi]
      (both longer than the geometry's minimum, L_lo < L_hi), e.g. the lengths a hoist
      passes through;
      `frequency_range` = (f_lo, f_hi) [Hz] (0 < f_lo < f_hi): the true sway frequency over
      [f_lo, f_hi], for a mode that is not the crane's pendulum (a hook and payload's
      second mode, a measured resonance); ``cable_length`` is then only used for the
      default design frequency.
    - `distance` [m] (> 0) with `limits` (default `TrolleyLimits.of(params)`, finite): the
      transfer, commanded as the minimum-time rigid-body move convolved with each shaper.
    - `candidates`: a dict name -> shaper or a sequence of shapers (default: the whole
      catalogue ZV, ZVD, ZVDD, MZV, EI, 2-hump EI, 3-hump EI).
    - `max_residual` [m] (> 0; default 0.05 = 50 mm) and `settle_time` [s] (>= 0): the
      criterion "the residual sway amplitude `settle_time` after the trolley stops is at
      most `max_residual` at every sampled cable length (or frequency)".

    Returns a `ShaperComparison` (its repr is a table); `plot_shaper_comparison` draws it.
    """
    require_x64("crane.compare_shapers")
    names, shapers = _candidates(candidates)
    given = [k for k, v in (("length_error", length_error),
                            ("cable_length_range", cable_length_range),
                            ("frequency_range", frequency_range)) if v is not None]
    if len(given) > 1:
        raise ValueError(f"compare_shapers: give one of length_error, cable_length_range, "
                         f"frequency_range (got {', '.join(given)})")
    axis = {"cable_length_range": "cable_length", "frequency_range": "frequency"}.get(
        given[0] if given else "", "length_error")
    # the range first: a reversed range is named as such, not as a missing design input
    if axis == "cable_length":
        _range("cable_length_range", cable_length_range, "[m]")
    elif axis == "frequency":
        _range("frequency_range", frequency_range, "[Hz]")
    if cable_length is None and design_frequency is None:
        raise ValueError("compare_shapers: cable_length = None needs a design_frequency [Hz]")
    if cable_length is None and axis != "frequency":
        raise ValueError("compare_shapers: cable_length = None is only valid with a "
                         "frequency_range (the other views vary the cable length about it)")
    L0 = None if cable_length is None else _positive(
        "cable_length", cable_length, lambda v: v > 0, "finite and > 0 [m]")
    err = _positive("length_error", 0.1 if length_error is None else length_error,
                    lambda v: (v >= 0) & (v < 1), "0 <= length_error < 1 (a relative error)")
    f_design = None if design_frequency is None else _positive(
        "design_frequency", design_frequency, lambda v: v > 0, "finite and > 0 [Hz]")
    S = _positive("distance", distance, lambda v: v > 0, "finite and > 0 [m]")
    vmax = _positive("max_residual", max_residual, lambda v: v > 0, "finite and > 0 [m]")
    ts = _positive("settle_time", settle_time, lambda v: v >= 0, "finite and >= 0 [s]")
    if isinstance(num, bool) or not isinstance(num, (int, np.integer)) or not 2 <= num <= 10001:
        raise ValueError(f"compare_shapers: num = {num!r} is invalid: must be an integer "
                         "with 2 <= num <= 10001")
    if L0 is not None:
        params.check_cable_length(L0, "compare_shapers: cable_length")
    if axis == "length_error":
        e = jnp.linspace(-err, err, int(num))
        L = L0 * (1 + e)
        params.check_cable_length(np.asarray(L),
                                  "compare_shapers: cable_length (1 - length_error)")
    elif axis == "cable_length":
        lo, hi = _range("cable_length_range", cable_length_range, "[m]")
        params.check_cable_length(lo, "compare_shapers: cable_length_range[0]")
        L = jnp.linspace(lo, hi, int(num))
        e = L / L0 - 1
    else:
        lo, hi = _range("frequency_range", frequency_range, "[Hz]")
        L = e = jnp.full((int(num),), jnp.nan)
    limits = TrolleyLimits.of(params) if limits is None else limits
    c = jnp.asarray(params.damping, float)

    w0 = linear_frequency(params, L0) if f_design is None else jnp.asarray(2 * np.pi * f_design)
    if axis == "frequency":
        w = 2 * jnp.pi * jnp.linspace(lo, hi, int(num))
    else:
        w = jax.vmap(lambda l: linear_frequency(params, l))(L)
    zeta_design = float(np.asarray(c / (2 * w0)))
    if not zeta_design < 1:
        raise ValueError(f"compare_shapers: the design mode is overdamped (damping "
                         f"{float(c):g} 1/s, design frequency {float(w0) / (2 * np.pi):g} Hz)")
    bt, bj = rigid_body_command(S, limits, 0.0)
    t_rigid = bt[-1]

    trains = tuple(s.impulses(w0, zeta_design) for s in shapers)  # concrete designs
    res, fracs, dur, move, unshaped = _core(trains, bt, bj, w, c, jnp.asarray(ts))
    worst = jnp.max(res, axis=1)
    meets = worst <= vmax
    order = np.argsort(np.asarray(move), kind="stable")
    ok = [int(i) for i in order if bool(meets[i])]
    return ShaperComparison(
        names, e, L, jnp.asarray(np.nan if L0 is None else L0), w / (2 * jnp.pi),
        w0 / (2 * jnp.pi), fracs, res, unshaped, dur, move, t_rigid, worst, meets,
        jnp.asarray(ok[0] if ok else -1), jnp.asarray(S), jnp.asarray(vmax), jnp.asarray(ts),
        c, axis)


def _range(name, rng, unit):
    try:
        lo, hi = (float(v) for v in rng)
    except (TypeError, ValueError):
        raise ValueError(f"compare_shapers: {name} = {rng!r} is invalid: must be a pair "
                         f"(low, high) {unit}") from None
    if not (np.isfinite(lo) and np.isfinite(hi) and 0 < lo < hi):
        raise ValueError(f"compare_shapers: {name} = {rng!r} is invalid: must be increasing "
                         f"and positive, finite with 0 < low < high {unit}")
    return lo, hi


def plot_shaper_comparison(comparison: ShaperComparison, *, ylim_factor: float = 4.0):
    """A two-panel matplotlib figure of a `ShaperComparison`: (left) residual sway [mm]
    against cable-length error [%] per shaper, with the criterion line; (right) each
    shaper's move time [s], bars coloured by whether it meets the criterion, the
    recommended one marked. The residual axis is cut at `ylim_factor` x the criterion.
    Returns the figure (the caller saves or shows it)."""
    import matplotlib.pyplot as plt

    cmp = comparison
    e, xlabel = {"length_error": (100 * np.asarray(cmp.length_error), "cable-length error [%]"),
                 "cable_length": (np.asarray(cmp.cable_length), "cable length [m]"),
                 "frequency": (np.asarray(cmp.frequency_hz), "sway frequency [Hz]")}[cmp.axis]
    lim_mm = 1e3 * float(cmp.max_residual_m)
    rec = cmp.recommended
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11.5, 4.4), width_ratios=[1.6, 1],
                                 layout="constrained")
    ax.plot(e, 1e3 * np.asarray(cmp.unshaped_residual_m), color="0.6", ls="--", lw=1,
            label=f"unshaped ({float(cmp.rigid_move_time_s):.1f} s)")
    for i, n in enumerate(cmp.names):
        ax.plot(e, 1e3 * np.asarray(cmp.residual_m[i]), lw=2.6 if n == rec else 1.3,
                label=f"{n} ({float(cmp.move_time_s[i]):.1f} s)" + ("  <- recommended"
                                                                    if n == rec else ""))
    ax.axhline(lim_mm, color="k", ls=":", lw=1)
    ax.annotate(f"criterion {lim_mm:g} mm", (e[0], lim_mm), xytext=(2, 3),
                textcoords="offset points", fontsize=8)
    ax.set_ylim(0, ylim_factor * lim_mm)
    ax.set_xlim(e[0], e[-1])
    ax.set_xlabel(xlabel)
    ts = float(cmp.settle_time_s)
    ax.set_ylabel("residual sway " + (f"{ts:g} s after the stop" if ts else "at the stop")
                  + " [mm]")
    Ld = float(cmp.design_cable_length)
    ax.set_title(f"{float(cmp.distance_m):g} m transfer, design "
                 + (f"L = {Ld:g} m (" if np.isfinite(Ld) else "frequency ")
                 + f"{float(cmp.design_frequency_hz):.3g} Hz" + (")" if np.isfinite(Ld) else ""),
                 fontsize=10)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.16), ncol=3,
              frameon=False)
    y = np.arange(len(cmp.names))
    colors = ["tab:green" if bool(m) else "tab:red" for m in np.asarray(cmp.meets)]
    bx.barh(y, np.asarray(cmp.move_time_s), color=colors)
    bx.axvline(float(cmp.rigid_move_time_s), color="0.6", ls="--", lw=1)
    bx.set_yticks(y, [n + (" *" if n == rec else "") for n in cmp.names])
    bx.invert_yaxis()
    for i in range(len(cmp.names)):
        bx.annotate(f"{1e3 * float(cmp.worst_residual_m[i]):.0f} mm",
                    (float(cmp.move_time_s[i]), i), xytext=(3, 0), textcoords="offset points",
                    va="center", fontsize=7)
    bx.set_xlim(0, 1.25 * float(np.max(np.asarray(cmp.move_time_s))))
    bx.set_xlabel("move time [s]")
    bx.set_title("green: meets the criterion (worst residual)\n* recommended", fontsize=9)
    return fig
