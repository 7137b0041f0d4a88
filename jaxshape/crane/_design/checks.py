"""Option checks shared by the crane design functions (issue 17: every option checked up
front, naming the function, the argument and its valid range)."""

import numpy as np

from .._models import AbstractCraneModel


def check_pos(fn, name, value, *, zero_ok=False, upper=None):
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{fn}: {name} = {value!r} must be a number") from None
    ok = np.isfinite(v) and (v >= 0 if zero_ok else v > 0) and (upper is None or v < upper)
    if not ok:
        rng = (">= 0" if zero_ok else "> 0") + ("" if upper is None else f" and < {upper:g}")
        raise ValueError(f"{fn}: {name} = {value!r} is invalid: must be finite and {rng}")
    return v


def check_model(fn, model):
    if not isinstance(model, AbstractCraneModel):
        raise TypeError(f"{fn}: model must be a jaxshape.crane.AbstractCraneModel (FourBar, "
                        f"DoublePendulum, SimplePendulum or your own), got "
                        f"{type(model).__name__}")


def check_int(fn, name, value, lo):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo:
        raise ValueError(f"{fn}: {name} = {value!r} is invalid: must be an integer >= {lo}")
    return int(value)
