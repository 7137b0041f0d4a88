"""Precision guard shared by every public solver."""

import jax
import numpy as np


def require_x64(name: str) -> None:
    """Raise a clear error if JAX is running in float32.

    Pull-in voltages, switching times and characteristic roots are compared to 5-6
    significant digits; float32 Newton solves stall at ~1e-7 relative and the fold
    (singular-Jacobian) systems lose half of that. Library code must not flip the global
    flag at import, so the caller is told how to do it.
    """
    if not isinstance(name, str):
        raise TypeError(f"require_x64: name must be a string (the caller's name, for the "
                        f"message), got {name!r}")
    if not jax.config.jax_enable_x64:
        raise RuntimeError(
            f"jaxshape.{name} requires float64, but JAX is running in float32. "
            "Enable it before any JAX computation with "
            "`jax.config.update('jax_enable_x64', True)` (or set the environment "
            "variable JAX_ENABLE_X64=1)."
        )


def is_tracer(*xs) -> bool:
    """True if any leaf is a JAX tracer (we are under jit/vmap/grad)."""
    leaves = jax.tree_util.tree_leaves(xs)
    return any(isinstance(x, jax.core.Tracer) for x in leaves)


def concrete_values(x):
    """Return x as a numpy array if it is concrete, else None (under tracing)."""
    if isinstance(x, jax.core.Tracer):
        return None
    try:
        return np.asarray(x)
    except Exception:  # pragma: no cover - exotic array types
        return None
