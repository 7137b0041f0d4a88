"""Input checks of the impulse-shaper catalogue (`_impulse`): a concrete bad value raises a
ValueError naming the argument and its valid range, a traced one goes through
`equinox.error_if`."""

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..numerics._x64 import concrete_values


def _f(x):
    return jnp.asarray(x, dtype=float)


# ============================================================== input checks
def _check(x, name: str, ok, rng: str, who: str):
    """Concrete: ValueError naming the argument and its range. Traced: `eqx.error_if`."""
    v = concrete_values(x)
    if v is not None:
        v = np.asarray(v, dtype=float)
        with np.errstate(invalid="ignore"):
            good = np.all(np.isfinite(v) & ok(v))
        if not good:
            shown = float(v) if v.ndim == 0 else v
            raise ValueError(f"{who}: {name} = {shown!r} is invalid: must be {rng}")
        return v  # numpy: stays concrete inside a trace
    x = _f(x)
    return eqx.error_if(x, ~(jnp.isfinite(x) & ok(x)), f"{who}: {name} is invalid (traced "
                        f"value): must be {rng}")


def _check_omega(omega, who):
    return _check(omega, "omega", lambda v: v > 0, "finite and > 0 [rad/s]", who)


def _check_zeta(zeta, who, zmax=1.0, inclusive=False):
    ok = (lambda v: (v >= 0) & (v <= zmax)) if inclusive else (lambda v: (v >= 0) & (v < zmax))
    z = _check(zeta, "zeta", ok, f"a damping ratio with 0 <= zeta {'<=' if inclusive else '<'}"
               f" {zmax:g}", who)
    if jnp.ndim(z) != 0:
        raise ValueError(f"{who}: zeta must be a scalar damping ratio (got shape "
                         f"{jnp.shape(z)}); vmap over it instead")
    return z
