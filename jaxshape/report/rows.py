"""One row of the reproduction report.

A row compares one computed quantity with the dissertation's value. The dissertation's
value enters ONLY as ``reference``; ``value`` must come from a computation in this run.
"""

import dataclasses
import math
from typing import Any

HELD_OUT = "held out"
"""The ``reference`` of a row whose dissertation value is held out (kept from the
implementation, see the seed README): its verdict is "computed (held out)"."""


@dataclasses.dataclass(frozen=True)
class Row:
    """A reproduced quantity.

    id:         ``<artifact>/<case>/<quantity>`` in the dissertation's numbering, e.g.
                ``table-6.2/exact/V_p``.
    quantity:   human-readable name.
    unit:       unit of ``value`` and ``reference`` ("1" for nondimensional).
    reference:  the dissertation's value, ``"held out"``, or None (no published value:
                a quantity jaxshape adds beyond the dissertation).
    value:      jaxshape's computed value.
    rel_diff:   |value - reference| / |reference| (None without a numeric reference).
    tolerance:  relative tolerance for the verdict (None without a numeric reference).
    verdict:    "reproduced", "differs: <reason>", "computed (held out)" or "computed".
    note:       anything the reader should know (model choice, reason of a difference).
    """

    id: str
    quantity: str
    unit: str
    reference: float | str | None
    value: float | str | None
    rel_diff: float | None
    tolerance: float | None
    verdict: str
    note: str = ""

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for k in ("value", "reference", "rel_diff", "tolerance"):
            v = d[k]
            if isinstance(v, float) and not math.isfinite(v):
                d[k] = None if math.isnan(v) else ("inf" if v > 0 else "-inf")
        return d


def _as_float(x: Any) -> float | str | None:
    if x is None or isinstance(x, str):
        return x
    try:
        return float(x)
    except TypeError:  # pragma: no cover
        return str(x)


def compare(
    id: str,
    quantity: str,
    value: Any,
    reference: Any = None,
    *,
    unit: str = "1",
    tolerance: float | None = None,
    reason: str = "",
    note: str = "",
) -> Row:
    """Build a row, computing ``rel_diff`` and the verdict.

    ``reason`` is the explanation used in the verdict when the value differs from the
    reference by more than ``tolerance`` ("differs: <reason>"). It must say why (typo,
    missing parameter, model difference, numerical error), not merely that it differs.
    """
    value = _as_float(value)
    reference = _as_float(reference)
    if isinstance(reference, str):
        return Row(id, quantity, unit, reference, value, None, None,
                   "computed (held out)" if reference == HELD_OUT else "computed", note)
    if reference is None or not isinstance(value, float):
        return Row(id, quantity, unit, reference, value, None, tolerance, "computed", note)
    if reference == 0.0:
        rel = abs(value)
    else:
        rel = abs(value - reference) / abs(reference)
    tol = 1e-2 if tolerance is None else tolerance
    if math.isfinite(rel) and rel <= tol:
        verdict = "reproduced"
    else:
        verdict = "differs: " + (reason or "see note")
    return Row(id, quantity, unit, reference, value, rel, tol, verdict, note)
