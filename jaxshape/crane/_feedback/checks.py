"""Shared eager checks of the delayed-feedback functions (names and ranges in messages)."""

import equinox as eqx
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



def module_repr(obj, fields, extra=()):
    """A readable repr of a result Module: scalars as numbers (6 digits), arrays by shape,
    ``extra`` (name, text) pairs appended; the equinox repr when the values are traced."""
    try:
        parts = []
        for name in fields:
            v = getattr(obj, name)
            if v is None or isinstance(v, (str, bool, int)):
                parts.append(f"{name}={v!r}")
                continue
            if isinstance(v, tuple):
                parts.append(f"{name}=({', '.join(f'{float(x):.6g}' for x in v)})")
                continue
            a = np.asarray(v)
            if a.ndim == 0:
                x = a.item()
                parts.append(f"{name}={x:.6g}" if isinstance(x, (float, complex))
                             else f"{name}={x!r}")
            else:
                parts.append(f"{name}={a.dtype}{list(a.shape)}")
        parts += [f"{k}={t}" for k, t in extra]
        return f"{type(obj).__name__}({', '.join(parts)})"
    except Exception:  # traced values (inside jit/vmap): the Module's own repr
        return eqx.Module.__repr__(obj)


def is_concrete(tree) -> bool:
    """True when no leaf of ``tree`` is a tracer (a repr can then print values)."""
    return not any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(tree))
