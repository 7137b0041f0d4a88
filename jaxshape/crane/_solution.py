"""`CraneSolution`: what `simulate` returns, open and closed loop, and the crane's result
codes `RESULTS`.

One solution type for both loops (issue 15): the open loop (`simulate` without a
controller) and the closed loop (``simulate(..., controller=DelayedFeedback(...))`` or
`simulate_feedback`) fill the same fields the same way; the closed loop fills its own
fields besides (the feedback's share of the trolley motion, the gain convention, the
drive demand), which are None in the open loop. A caller that plots sway, payload or
trolley therefore never asks which loop produced the solution; ``closed_loop`` says it
when it matters.
"""

from typing import Any

import diffrax
import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array

__all__ = ["CraneSolution", "RESULTS"]


class RESULTS(diffrax.RESULTS):  # pyright: ignore[reportGeneralTypeIssues]
    """Result codes of `simulate`, open and closed loop: diffrax's (the open-loop solve),
    ``invalid_input`` (a traced input outside its valid range; the lane's outputs are NaN)
    and ``delay_nonfinite`` (the closed loop's delay solve, `jaxshape.numerics.solve_delay`,
    met a non-finite state)."""

    invalid_input = (
        "An input is outside its valid range (a CraneParams field, a cable shorter than "
        "|d - w| / 2 or a non-finite profile value, t_span[1] <= t_span[0], or output times "
        "outside t_span): the outputs of this lane are NaN."
    )
    delay_nonfinite = (
        "The closed-loop delay solve (jaxshape.numerics.solve_delay) produced a non-finite "
        "state: the loop diverged (a gain outside the stability pockets over a long "
        "window), the step delay / steps_per_delay is too coarse, or an input is not "
        "finite."
    )


def closed_loop_result(delay_result, open_loop=None):
    """The crane `RESULTS` code of a closed loop: ``open_loop``'s code (the open-loop part
    before switch-on) when that one failed, else ``delay_nonfinite`` when the delay
    solver's ``delay_result`` (a `jaxshape.numerics.RESULTS` code: ``successful`` or
    ``nonfinite``) is not successful, else ``successful``. Per lane under vmap."""
    from ..numerics._roots import RESULTS as NUMERICS_RESULTS

    ok = delay_result == NUMERICS_RESULTS.successful
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.delay_nonfinite)
    if open_loop is not None:
        result = RESULTS.where(open_loop == RESULTS.successful, result, open_loop)
    return result


def result_names(result) -> list[str]:
    """The names of the codes in ``result`` (one per lane of a batched result)."""
    names = {int(v._value): k for k, v in RESULTS._name_to_item.items()}
    return [names.get(int(v), f"code {int(v)}") for v in np.ravel(np.asarray(result._value))]


class CraneSolution(eqx.Module):
    """Output of `simulate` (open loop) and of the closed loop (``simulate(...,
    controller=...)``, `simulate_feedback`), one row per output time.

    Both loops fill the same fields the same way:

    - `ts` (n,) [s]: the output times (open loop: ``saveat``; closed loop: the open-loop
      grid up to switch-on, then the delay solver's grid); `ys` (n, state_size): the model
      state (relative to the trolley).
    - `sway` (n,) [rad], `sway_rate` (n,) [rad/s]: phi (positive ahead of the trolley).
    - `trolley_position` (n,) [m]: f(t), the operator's profile plus, in the closed loop,
      the feedback's share; `cable_length` (n,) [m]: L(t).
    - `payload_position` (n, 2) [m]: absolute CG position (f + x, depth below the trolley).
    - `payload_offset` (n, 2) [m]: CG position relative to the trolley midpoint O.
    - `constraint_residual` (n, 2) [m]: cable length errors |AB| - L, |DC| - L.
    - `result`: a `jaxshape.crane.RESULTS` code (diffrax's, ``invalid_input``,
      ``delay_nonfinite``); `num_steps`: solver steps (open loop: diffrax's accepted +
      rejected steps; closed loop: those of the open-loop part plus the delay solver's).

    Closed loop only (None in the open loop):

    - `trolley_velocity` (n,) [m/s], `trolley_acceleration` (n,) [m/s^2]: the trolley's
      motion, operator + feedback; `feedback_position` (n,) [m]: the feedback's share.
    - `gain` [1]: K = khat / k_3 as passed in `DelayedFeedback.gain`; `loop_gain` [1]:
      c_4 K, the gain of (3.11) the model sees at the switch-on cable length (the
      stability chart's K; see the gain convention of `DelayedFeedback`).
    - `peak_trolley_velocity` [m/s], `peak_trolley_acceleration` [m/s^2]: the largest
      |velocity| and |acceleration| on the grid (compare with the drive limits of
      `CraneParams`).
    """

    ts: Array
    ys: Array
    sway: Array
    sway_rate: Array
    trolley_position: Array
    cable_length: Array
    payload_position: Array
    payload_offset: Array
    constraint_residual: Array
    result: Any
    num_steps: Array
    trolley_velocity: Array | None = None
    trolley_acceleration: Array | None = None
    feedback_position: Array | None = None
    gain: Array | None = None
    loop_gain: Array | None = None
    peak_trolley_velocity: Array | None = None
    peak_trolley_acceleration: Array | None = None

    @property
    def closed_loop(self) -> bool:
        """True for a closed-loop solution (the feedback fields are set)."""
        return self.feedback_position is not None

    def __repr__(self):
        if any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(self)):
            return eqx.Module.__repr__(self)
        try:
            return self._summary()
        except Exception:  # anything unexpected: the Module's own repr
            return eqx.Module.__repr__(self)

    def _summary(self):
        ts = np.asarray(self.ts)
        loop = "closed loop" if self.closed_loop else "open loop"
        if ts.ndim != 1:
            # a batch (vmap): shapes, not values
            return (f"CraneSolution({loop}, batch {ts.shape[:-1]} of {ts.shape[-1]} times, "
                    f"state {tuple(np.shape(self.ys))[-1:]}, result="
                    f"{sorted(set(result_names(self.result)))})")

        def span(x, unit):
            x = np.asarray(x)
            return f"{x[0]:.6g} -> {x[-1]:.6g} {unit}" if x.size else f"(none) {unit}"

        sway = np.asarray(self.sway)
        off = np.asarray(self.payload_offset)
        res = np.asarray(self.constraint_residual)
        parts = [loop, f"t={ts.size} times in [{ts.min():.6g}, {ts.max():.6g}] s"]
        if sway.size:
            parts += [f"max|sway|={np.max(np.abs(sway)):.6g} rad",
                      f"final sway={sway[-1]:.6g} rad",
                      f"trolley_position={span(self.trolley_position, 'm')}",
                      f"cable_length={span(self.cable_length, 'm')}",
                      f"max|payload_offset x|={np.max(np.abs(off[:, 0])):.6g} m",
                      f"max|constraint_residual|={np.max(np.abs(res)):.3g} m"]
        for name, unit in (("gain", " (K = khat / k3)"),
                           ("loop_gain", " (c4 K, the chart's K)"),
                           ("peak_trolley_velocity", " m/s"),
                           ("peak_trolley_acceleration", " m/s^2")):
            v = getattr(self, name)
            if v is not None and np.ndim(v) == 0:
                parts.append(f"{name}={float(v):.6g}{unit}")
        parts.append(f"num_steps={int(np.asarray(self.num_steps))}")
        parts.append(f"result={result_names(self.result)[0]}")
        return f"CraneSolution({', '.join(parts)})"
