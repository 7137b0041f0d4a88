"""Parameters of the quay-side container crane (dissertation Chapters 2-4).

All fields are SI. The geometry is that of the four-bar mechanism of Fig. 2.1: two
hoisting cables (one per side in the plane of Fig. 2.1) of length L, spaced d at the trolley
and w at the spreader bar; the payload's centre of gravity lies R below the midpoint P of the
spreader bar; kbar is the radius of gyration of payload + spreader about that centre of
gravity (M = diag(m, m, m kbar^2) of (2.2)).

The radius of gyration is not given in the dissertation. Both presets use kbar = 1.0 m for
the full-scale crane (about that of a 2.44 m x 2.59 m container cross-section; it
reproduces Table 3.1's 20->20 row when the table's L is read as the CG depth, see the
seed's errata) and the geometric 1:10 scaling, kbar = 0.10 m, for the scale model. State
another value by keyword when it matters.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..numerics._x64 import concrete_values, is_tracer


def _check(name: str, value, ok, valid: str) -> None:
    v = concrete_values(value)
    if v is None:  # traced (under jit/vmap/grad): validated where the value is concrete
        return
    if v.dtype.kind not in "iuf" or isinstance(value, (bool, np.bool_)):
        raise TypeError(f"CraneParams.{name} = {value!r}: expected a real number (SI), got "
                        f"{type(value).__name__}")
    if not np.all(np.isfinite(v) | np.isposinf(v)) or not np.all(ok(v)):
        raise ValueError(f"CraneParams.{name} = {v!r} is invalid: {valid}")


class CraneParams(eqx.Module):
    """Geometry, inertia and drive limits of the crane of Figs. 2.1-2.2 (SI units).

    **Fields** (symbols of the dissertation in brackets):

    - `trolley_spacing` [d, m]: distance between the two cable attachment points at the
      trolley (A and D in Fig. 2.1).
    - `spreader_spacing` [w, m]: distance between the cable attachment points at the
      spreader bar (B and C).
    - `cg_offset` [R, m]: distance from the spreader-bar midpoint P down to the payload's
      centre of gravity.
    - `radius_of_gyration` [kbar, m]: radius of gyration of payload + spreader bar about
      their centre of gravity (not given in the text: see the module docstring).
    - `payload_mass` [m, kg]: mass of payload + spreader bar. It scales energies and forces
      only; the sway dynamics are independent of it.
    - `gravity` [g, m/s^2].
    - `damping` [c, 1/s]: mass-proportional viscous damping of the payload's motion relative
      to the trolley, Rayleigh function D = c/2 (m |v_rel|^2 + m kbar^2 thetadot^2). The
      dissertation's models are undamped; the default is 0.
    - `max_trolley_velocity` [m/s], `max_trolley_acceleration` [m/s^2],
      `max_hoist_velocity` [m/s], `max_hoist_acceleration` [m/s^2]: drive limits. `simulate`
      refuses a profile that exceeds them (inf: no limit).

    Invariants (checked at construction, when the values are concrete): d > 0, w > 0,
    R >= 0, kbar > 0, m > 0, g > 0, damping >= 0, limits > 0. d = w (parallel cables) is
    allowed: then the spreader bar translates without rotating.
    """

    trolley_spacing: float = 2.825
    spreader_spacing: float = 1.4125
    cg_offset: float = 2.5
    radius_of_gyration: float = 1.0
    payload_mass: float = 65.0e3
    gravity: float = 9.81
    damping: float = 0.0
    max_trolley_velocity: float = math.inf
    max_trolley_acceleration: float = math.inf
    max_hoist_velocity: float = math.inf
    max_hoist_acceleration: float = math.inf

    def __check_init__(self):
        for name in ("trolley_spacing", "spreader_spacing", "radius_of_gyration"):
            _check(name, getattr(self, name), lambda v: (v > 0) & np.isfinite(v),
                   "must be a finite length > 0 m")
        _check("cg_offset", self.cg_offset, lambda v: (v >= 0) & np.isfinite(v),
               "must be a finite length >= 0 m")
        _check("payload_mass", self.payload_mass, lambda v: (v > 0) & np.isfinite(v),
               "must be a finite mass > 0 kg")
        _check("gravity", self.gravity, lambda v: (v > 0) & np.isfinite(v),
               "must be finite and > 0 m/s^2")
        _check("damping", self.damping, lambda v: (v >= 0) & np.isfinite(v),
               "must be finite and >= 0 1/s")
        for name in ("max_trolley_velocity", "max_trolley_acceleration",
                     "max_hoist_velocity", "max_hoist_acceleration"):
            _check(name, getattr(self, name), lambda v: v > 0, "must be > 0 (inf: no limit)")

    # ------------------------------------------------------------------ presets
    @classmethod
    def full_scale(cls, **overrides) -> "CraneParams":
        """The 65-ton quay-side crane of Chapter 3: R 2.5 m, d 2.825 m, w 1.4125 m.

        kbar = 1.0 m (not in the text; seed errata). Drive limits of Section 3.2's
        simulations: trolley 3 m/s and 0.5 m/s^2, hoist 2 m/s and 0.75 m/s^2 (the text
        quotes Ldot <= 2 m/s, Lddot <= 0.5 m/s^2 as typical but hoists at 0.75 m/s^2 in
        Fig. 3.14). Payload mass 65 t (the rating; it does not affect the sway).
        """
        base = dict(trolley_spacing=2.825, spreader_spacing=1.4125, cg_offset=2.5,
                    radius_of_gyration=1.0, payload_mass=65.0e3, gravity=9.81,
                    max_trolley_velocity=3.0, max_trolley_acceleration=0.5,
                    max_hoist_velocity=2.0, max_hoist_acceleration=0.75)
        base.update(overrides)
        return cls(**base)

    @classmethod
    def scale_model(cls, **overrides) -> "CraneParams":
        """The 1:10 scale model of Chapter 4 (Table 4.1): d 0.28 m, w 0.14 m, R 0.25 m.

        kbar = 0.10 m: the full-scale 1.0 m scaled 1:10 (not in the text). Limits of
        Table 4.1: trolley and hoist 1 m/s and 0.5 m/s^2. Payload 50 lb = 22.68 kg.
        """
        base = dict(trolley_spacing=0.28, spreader_spacing=0.14, cg_offset=0.25,
                    radius_of_gyration=0.10, payload_mass=22.68, gravity=9.81,
                    max_trolley_velocity=1.0, max_trolley_acceleration=0.5,
                    max_hoist_velocity=1.0, max_hoist_acceleration=0.5)
        base.update(overrides)
        return cls(**base)

    # ------------------------------------------------------ derived quantities
    @property
    def k1(self):
        """k_1 = (d - w) / w of (2.15) [1]; k1 = 1 for the full-scale geometry d = 2w."""
        return (self.trolley_spacing - self.spreader_spacing) / self.spreader_spacing

    @property
    def min_cable_length(self):
        """Shortest cable for which the hanging configuration exists: |d - w| / 2 [m].

        Below it l of (2.9) is imaginary at theta = 0 (the cables cannot reach).
        """
        return 0.5 * jnp.abs(self.trolley_spacing - self.spreader_spacing)

    @property
    def max_sway(self):
        """Largest sway angle for which (2.8) is real: arcsin(w/d) if d > w, else pi/2 [rad]."""
        ratio = jnp.minimum(self.spreader_spacing / self.trolley_spacing, 1.0)
        return jnp.arcsin(ratio)

    def vertical_cable_projection(self, cable_length):
        """k_3 = sqrt(L^2 - (d - w)^2 / 4): the height of the hanging cable [m] (2.15)."""
        check_cable_length(self, cable_length, "vertical_cable_projection: cable_length")
        return jnp.sqrt(cable_length**2 - 0.25 * (self.trolley_spacing - self.spreader_spacing)**2)

    def cg_depth(self, cable_length):
        """Depth of the CG below the trolley at rest, k_3 + R [m] (Table 3.1's 'L')."""
        return self.vertical_cable_projection(cable_length) + self.cg_offset

    def cable_length_for_cg_depth(self, depth):
        """Inverse of `cg_depth`: the cable length L that hangs the CG at `depth` [m]
        (depth > R = ``cg_offset``: the CG hangs below the spreader's attachment points)."""
        v, R = concrete_values(depth), concrete_values(self.cg_offset)
        if v is not None and R is not None:
            if v.dtype.kind not in "iuf":
                raise TypeError(f"cable_length_for_cg_depth: depth = {depth!r}: expected a "
                                "real number (m)")
            if not (np.all(np.isfinite(v)) and np.all(v > R)):
                raise ValueError(f"cable_length_for_cg_depth: depth = {v!r} m is invalid: must "
                                 f"be finite and > cg_offset = {float(R):.6g} m")
        k3 = depth - self.cg_offset
        return jnp.sqrt(k3**2 + 0.25 * (self.trolley_spacing - self.spreader_spacing)**2)

    def check_cable_length(self, cable_length, what: str = "cable_length") -> None:
        """Raise a clear error if a concrete cable length is too short for the geometry.

        Traced values are not checked here: the solvers check them with `equinox.error_if`
        (`traced_checks`)."""
        check_cable_length(self, cable_length, what)


def check_cable_length(params: CraneParams, cable_length, what: str = "cable_length") -> None:
    """`CraneParams.check_cable_length` as a plain function (cheaper on an eager hot path
    than a bound method of an equinox Module)."""
    d, w = params.trolley_spacing, params.spreader_spacing
    if type(cable_length) is float and type(d) is float and type(w) is float:
        # the common scalar case in plain Python (no NumPy: a few us per eager call)
        if math.isfinite(cable_length) and cable_length > 0.5 * abs(d - w):
            return
    v = concrete_values(cable_length)
    if v is None:
        return
    if v.dtype.kind not in "iuf" or isinstance(cable_length, (bool, np.bool_)):
        raise TypeError(f"{what} = {cable_length!r}: expected a real cable length (m), got "
                        f"{type(cable_length).__name__}")
    d, w = concrete_values(d), concrete_values(w)
    if d is None or w is None:
        return
    lo = 0.5 * np.abs(d - w)  # numpy, not jnp: no eager dispatch on the hot path
    if not np.all(np.isfinite(v)) or not np.all(v > lo):
        bad = np.min(v) if np.size(v) else v
        raise ValueError(
            f"{what} = {float(bad):.6g} m is too short for this geometry: it must exceed "
            f"|d - w| / 2 = {float(np.max(lo)):.6g} m, otherwise l of (2.9) is imaginary"
        )


def check_flag(name: str, value, where: str) -> None:
    """A TypeError naming ``name`` unless ``value`` is a bool (``throw='no'`` is truthy and
    was silently taken as True)."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{where}: {name} = {value!r} must be True or False, got "
                        f"{type(value).__name__}")


_FIELDS = ("trolley_spacing", "spreader_spacing", "cg_offset", "radius_of_gyration",
           "payload_mass", "gravity", "damping", "max_trolley_velocity",
           "max_trolley_acceleration", "max_hoist_velocity", "max_hoist_acceleration")


def check_unbatched(params: "CraneParams", where: str) -> None:
    """Refuse concrete array-valued `CraneParams` fields in a solver called outside
    `jax.vmap`: array fields are the batch form for vmap (as `MirrorParams`), not a grid a
    solver sweeps (it would broadcast them into wrong shapes or raise deep inside)."""
    for name in _FIELDS:
        v = getattr(params, name)
        if type(v) is float or isinstance(v, jax.core.Tracer):
            continue
        if np.ndim(v) != 0:
            raise ValueError(
                f"{where}: CraneParams.{name} has shape {np.shape(v)}: the solvers take "
                "scalar fields; array fields are the batch form for jax.vmap (map the "
                "solver over the batched params, e.g. jax.vmap(lambda p: solver(p, ...))"
                "(params))")


# ------------------------------------------------------------------ traced invariants
# The invariants of `CraneParams.__check_init__` as traced predicates (bad = True), with
# messages naming the field and its valid range, for `equinox.error_if` under jit/vmap/grad
# (the eager checks above skip tracers).
_FIELD_RULES = (
    ("trolley_spacing", "pos", "must be a finite length > 0 m"),
    ("spreader_spacing", "pos", "must be a finite length > 0 m"),
    ("radius_of_gyration", "pos", "must be a finite length > 0 m"),
    ("cg_offset", "nonneg", "must be a finite length >= 0 m"),
    ("payload_mass", "pos", "must be a finite mass > 0 kg"),
    ("gravity", "pos", "must be finite and > 0 m/s^2"),
    ("damping", "nonneg", "must be finite and >= 0 1/s"),
    ("max_trolley_velocity", "limit", "must be > 0 (inf: no limit)"),
    ("max_trolley_acceleration", "limit", "must be > 0 (inf: no limit)"),
    ("max_hoist_velocity", "limit", "must be > 0 (inf: no limit)"),
    ("max_hoist_acceleration", "limit", "must be > 0 (inf: no limit)"),
)


def _bad(kind, v):
    v = jnp.asarray(v)
    if kind == "pos":
        return ~(jnp.isfinite(v) & (v > 0))
    if kind == "nonneg":
        return ~(jnp.isfinite(v) & (v >= 0))
    return ~(v > 0)  # limit: > 0, inf allowed, NaN rejected


def traced_checks(params: "CraneParams", cable_length=None,
                  what: str = "cable_length") -> list:
    """[(bad, message), ...]: the `CraneParams` invariants (and, if given, the cable length
    > |d - w| / 2 and finite) as JAX predicates, for `apply_guard`. Only fields that are tracers are
    checked (concrete ones were checked at construction)."""
    out = []
    for name, kind, valid in _FIELD_RULES:
        v = getattr(params, name)
        if isinstance(v, jax.core.Tracer):
            out.append((jnp.any(_bad(kind, v)), f"CraneParams.{name} is invalid: {valid}"))
    if cable_length is not None and is_tracer(cable_length, params.trolley_spacing,
                                              params.spreader_spacing):
        lo = 0.5 * jnp.abs(jnp.asarray(params.trolley_spacing)
                           - jnp.asarray(params.spreader_spacing))
        L = jnp.asarray(cable_length)
        out.append((jnp.any(~(jnp.isfinite(L) & (L > lo))),
                    f"{what} is too short for this geometry or not finite: it must exceed "
                    "|d - w| / 2 (trolley_spacing, spreader_spacing) [m], otherwise l of "
                    "(2.9) is imaginary"))
    return out


def apply_guard(out, checks, throw: bool, results, prefix: str = "", inputs=None):
    """Traced checks on a result with a ``result`` field: with ``throw`` an
    `equinox.branched_error_if` naming the first failing check; without, NaN floating
    outputs and ``results.invalid_input`` where the input is invalid (per lane under vmap),
    the other lanes untouched; the derivatives with respect to the traced leaves of
    ``inputs`` are NaN in an invalid lane (`poison_invalid`). ``out.result`` is an item of
    the enumeration ``results``."""
    if not checks:
        return out
    bads = jnp.stack([jnp.asarray(b) for b, _ in checks])
    valid = jax.lax.stop_gradient(~jnp.any(bads))
    if throw:
        return eqx.branched_error_if(out, ~valid, jnp.argmax(bads),
                                     [prefix + m for _, m in checks])
    res = out.result
    out = poison_invalid(out, valid, inputs)
    return eqx.tree_at(lambda o: o.result, out,
                       results.where(valid, res, results.invalid_input))


def _float_leaf(x):
    if isinstance(x, float):
        return x
    if isinstance(x, (bool, np.bool_)):
        raise TypeError(f"expected a number, got the bool {x!r}")
    if isinstance(x, (int, np.integer)):
        return float(x)
    if isinstance(x, (jax.Array, np.ndarray)) and jnp.issubdtype(x.dtype, jnp.floating):
        return x
    return jnp.asarray(x, dtype=float)


def float_leaves(tree):
    """``tree`` with every leaf a float or a floating array (ints converted), for a
    module-level `jax.jit`: floats and float arrays pass untouched (no eager dispatch)."""
    if isinstance(tree, (float, jax.Array, np.ndarray, int)):
        return _float_leaf(tree)
    return jax.tree_util.tree_map(_float_leaf, tree)


def poison_invalid(tree, valid, inputs):
    """Floating leaves of ``tree`` NaN where ``valid`` is False, with a NaN derivative there
    with respect to every traced floating leaf of ``inputs`` (None ``valid``: as is).

    A plain ``jnp.where(valid, x, nan)`` has derivative 0 in the invalid lane, so
    `jax.grad` at an invalid traced input returned 0 (a flat optimum) instead of NaN. Here
    the NaN branch is ``nan + p`` with p = where(valid, 0, nan) * sum(u - stop_gradient(u))
    over the inputs u: its value is NaN and its derivative in every input is NaN, while the
    solver internals still get a zero cotangent from the invalid lane (a NaN pushed into an
    implicit solve's adjoint would raise there). Valid lanes: the value and derivative of
    x exactly (the other branch is not selected and its cotangent 0 * 0)."""
    if valid is None:
        return tree
    us = [u for u in jax.tree_util.tree_leaves(inputs)
          if isinstance(u, jax.core.Tracer) and eqx.is_inexact_array(u)]
    if us:
        zero = sum(jnp.sum(u - jax.lax.stop_gradient(u)) for u in us)
        poison = jnp.where(valid, 0.0, jnp.nan) * zero
    else:
        poison = jnp.asarray(0.0)

    def f(x):
        if eqx.is_inexact_array(x):
            return jnp.where(valid, x, (jnp.nan + poison).astype(x.dtype))
        return x
    return jax.tree_util.tree_map(f, tree)


def nan_where_invalid(tree, valid):
    """Floating leaves of ``tree`` replaced by NaN where ``valid`` is False (None: as is).
    (Derivative 0 there: see `poison_invalid` for the public outputs.)"""
    if valid is None:
        return tree

    def f(x):
        if eqx.is_inexact_array(x):
            return jnp.where(valid, x, jnp.nan)
        return x
    return jax.tree_util.tree_map(f, tree)
