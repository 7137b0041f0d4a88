"""`CraneSolution`: what `simulate` returns, and the crane's result codes `RESULTS`."""

from typing import Any

import diffrax
import equinox as eqx
from jaxtyping import Array


class RESULTS(diffrax.RESULTS):  # pyright: ignore[reportGeneralTypeIssues]
    """Result codes of `simulate`: diffrax's, plus ``invalid_input`` (a traced input outside
    its valid range; the lane's outputs are NaN)."""

    invalid_input = (
        "An input is outside its valid range (a CraneParams field, a cable shorter than "
        "|d - w| / 2 or a non-finite profile value, t_span[1] <= t_span[0], or output times "
        "outside t_span): the outputs of this lane are NaN."
    )


class CraneSolution(eqx.Module):
    """Output of `simulate`, one row per output time.

    - `ts` (n,) [s]; `ys` (n, state_size): the model state (relative to the trolley).
    - `sway` (n,) [rad], `sway_rate` (n,) [rad/s]: phi (positive ahead of the trolley).
    - `trolley_position` (n,) [m]: f(t); `cable_length` (n,) [m]: L(t).
    - `payload_position` (n, 2) [m]: absolute CG position (f + x, depth below the trolley).
    - `payload_offset` (n, 2) [m]: CG position relative to the trolley midpoint O.
    - `constraint_residual` (n, 2) [m]: cable length errors |AB| - L, |DC| - L.
    - `result`: `jaxshape.crane.RESULTS` (diffrax's codes plus ``invalid_input``);
      `num_steps`: accepted + rejected steps.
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
