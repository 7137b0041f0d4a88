"""Shared eager checks of the delayed-feedback functions (names and ranges in messages)."""

import jax
import jax.numpy as jnp
import numpy as np

from ...numerics._x64 import concrete_values


def static_int(name, v, lo, hi, where):
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
        raise ValueError(f"{where}: {name} = {v!r} must be an integer in [{lo}, {hi}]")
    return int(v)


def finite_number(name, v, where, *, lo=None, strict=False, hi=None):
    """Eager check of a concrete scalar option (name and range in the message); returns
    it as a Python float when it is one (traced values pass through unchecked)."""
    if isinstance(v, bool):
        raise TypeError(f"{where}: {name} must be a number, got the bool {v!r}")
    c = concrete_values(v)
    if c is None:
        return v
    ok = np.all(np.isfinite(c))
    if lo is not None:
        ok = ok and bool(np.all(c > lo) if strict else np.all(c >= lo))
    if hi is not None:
        ok = ok and bool(np.all(c <= hi))
    if not ok:
        rng = "" if lo is None else (f" > {lo}" if strict else f" >= {lo}")
        rng += "" if hi is None else f" and <= {hi}"
        raise ValueError(f"{where}: {name} = {c.tolist() if np.ndim(c) else float(c)} must "
                         f"be finite{rng}")
    return float(v) if isinstance(v, (int, np.integer)) else v


def as_array_tree(tree):
    # Python floats are static under filter_jit: a new gain would recompile the solve
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=float)
        if isinstance(x, (float, int)) and not isinstance(x, bool) else x, tree)

