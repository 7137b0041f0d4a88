"""Parameters of the electrostatic torsional micromirror (dissertation Section 5.1).

All fields are SI. Nondimensional variables used inside the models follow (5.12) and
(5.17): theta = theta_hat / theta_cr, u = u_hat / d, xi = z / (2 l), t = tau / T.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

_LENGTHS = (
    "mirror_width", "mirror_length", "beam_length", "beam_width", "beam_thickness",
    "electrode_length", "gap",
)
_POSITIVE = ("youngs_modulus", "shear_modulus", "density", "permittivity")

# Field order (the dataclass order, also the positional order of the constructor) and
# the Table 6.1 defaults.
_DEFAULTS = dict(
    mirror_width=100e-6, mirror_length=100e-6, beam_length=65e-6, beam_width=1.55e-6,
    beam_thickness=1.50e-6, electrode_length=100e-6, alpha=0.06, beta=0.84, gap=2.75e-6,
    youngs_modulus=170e9, shear_modulus=66e9, density=2330.0, permittivity=8.85e-12,
    gravity=9.81,
)
_FIELDS = tuple(_DEFAULTS)

# Terms of the Saint-Venant series (5.16, corrected): tanh saturates at 1 and the
# series converges like (2n+1)^-5, so 40 terms are exact to float64 for any aspect ratio.
_N_SERIES = 40


def _rules(p, xp):
    """The invariants of `MirrorParams` as (field, fields involved, ok, valid range), ``ok``
    computed by ``xp`` (numpy for concrete values at construction, jax.numpy when
    traced). NaN fails every rule (comparisons with NaN are false)."""
    out = []
    for name in _LENGTHS:
        v = getattr(p, name)
        out.append((name, (name,), (v > 0) & (v < xp.inf), "must be a finite length > 0 m"))
    for name in _POSITIVE:
        v = getattr(p, name)
        out.append((name, (name,), (v > 0) & (v < xp.inf), "must be finite and > 0"))
    a, b = p.alpha, p.beta
    out.append(("alpha", ("alpha",), (a >= 0) & (a < 1),
                "valid range is 0 <= alpha < beta <= 1"))
    out.append(("beta", ("beta",), (b > 0) & (b <= 1), "valid range is 0 <= alpha < beta <= 1"))
    out.append(("alpha", ("alpha", "beta"), a < b,
                "must be smaller than beta (valid range 0 <= alpha < beta <= 1)"))
    out.append(("gravity", ("gravity",), xp.isfinite(p.gravity), "must be finite"))
    return out


def _validate_concrete(vals: dict) -> None:
    """Eager check of every rule whose fields are all concrete (traced ones are checked
    by the solvers)."""
    conc = {k: (None if isinstance(v, jax.core.Tracer) else np.asarray(v))
            for k, v in vals.items()}
    ns = type("_P", (), {k: (v if v is not None else np.nan) for k, v in conc.items()})
    with np.errstate(invalid="ignore"):
        rules = _rules(ns, np)
    show = lambda v: v.item() if v.ndim == 0 else v  # noqa: E731
    for name, fields, ok, valid in rules:
        if any(conc[f] is None for f in fields) or np.all(ok):
            continue
        if fields == ("alpha", "beta"):
            raise ValueError(f"MirrorParams.alpha = {show(conc['alpha'])!r} must be smaller "
                             f"than beta = {show(conc['beta'])!r} (valid range 0 <= alpha < beta <= 1)")
        raise ValueError(f"MirrorParams.{name} = {show(conc[name])!r} is invalid: {valid}")


#: Messages of the traced checks, in the order of `_rules` (index + 1 = violation code).
VIOLATIONS = tuple(f"MirrorParams.{name} is invalid: {valid}"
                   for name, _, _, valid in _rules(type("_P", (), _DEFAULTS), np))


def _convert(name, value):
    """One field as a float array: jax arrays (and tracers) stay on the device,
    anything else becomes a float64 NumPy copy (moved to the device by the caller)."""
    if isinstance(value, jax.Array):
        if not jnp.issubdtype(value.dtype, jnp.floating) or jnp.iscomplexobj(value):
            if jnp.iscomplexobj(value) or value.dtype == bool:
                raise TypeError(f"MirrorParams.{name}: expected a real number (SI), got an "
                                f"array of dtype {value.dtype}")
            value = value.astype(float)
        return value
    if value is None or isinstance(value, (bool, np.bool_)) or np.iscomplexobj(value):
        raise TypeError(f"MirrorParams.{name} = {value!r}: expected a real number (SI)")
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"MirrorParams.{name} = {value!r}: expected a real number (SI), "
                        f"got {type(value).__name__}") from None
    if arr.dtype == object:  # pragma: no cover - numpy refuses this above
        raise TypeError(f"MirrorParams.{name} = {value!r}: expected a real number (SI)")
    return arr


class MirrorParams(eqx.Module):
    """Geometry and material of the torsional micromirror of Fig. 5.1 (SI units).

    **Fields** (symbols of the dissertation in brackets):

    - `mirror_width` [a, m]: width of the mirror plate, across the torsion axis.
    - `mirror_length` [L_m, m]: length of the mirror plate, along the torsion axis.
    - `beam_length` [l, m]: length of each of the two suspension beams.
    - `beam_width` [w, m]: width of the suspension beams.
    - `beam_thickness` [h, m]: thickness of the beams (and of the plate).
    - `electrode_length` [b, m]: length of the electrodes, along the torsion axis.
    - `alpha` [alpha = a_1/a, 1]: inner edge of the electrode, fraction of the half width.
    - `beta` [beta = a_2/a, 1]: outer edge of the electrode, fraction of the half width.
    - `gap` [d, m]: distance between the undeformed mirror and the electrodes.
    - `youngs_modulus` [E, Pa], `shear_modulus` [G, Pa], `density` [rho, kg/m^3].
    - `permittivity` [eps_0, F/m]: dielectric constant of the gap (air).
    - `gravity` [g, m/s^2]: gravitational acceleration (acts toward the electrodes).

    Every field is converted to a float64 array at construction (a copy: changing the
    NumPy array passed in afterwards changes nothing) and kept on the device, so a
    `MirrorParams` is immutable and all its leaves are traced, never static, under
    `jax.jit`. (Constructed while JAX runs in float32 the fields stay float64 NumPy
    arrays; the solvers refuse float32 anyway.)

    Array fields (``MirrorParams(gap=[2.5e-6, 3e-6])``) are accepted on purpose: that is
    how a batch of mirrors is handed to `jax.vmap` (one pytree with batched leaves; the
    invariants are checked elementwise). Every solver takes one mirror and refuses such
    parameters unbatched with an error naming the field and its shape.

    Invariants: every length > 0, 0 <= alpha < beta <= 1, moduli, density and
    permittivity > 0, all finite. Checked at construction when the values are concrete
    (``ValueError`` naming the field and its range); traced values (a `MirrorParams`
    built under `jax.jit`/`jax.vmap`/`jax.grad`) are checked by every solver, which
    raises through `equinox.error_if` (``throw=True``) or returns NaN with
    ``RESULTS.invalid_input`` (``throw=False``).
    """

    mirror_width: Float[Array, "..."]
    mirror_length: Float[Array, "..."]
    beam_length: Float[Array, "..."]
    beam_width: Float[Array, "..."]
    beam_thickness: Float[Array, "..."]
    electrode_length: Float[Array, "..."]
    alpha: Float[Array, "..."]
    beta: Float[Array, "..."]
    gap: Float[Array, "..."]
    youngs_modulus: Float[Array, "..."]
    shear_modulus: Float[Array, "..."]
    density: Float[Array, "..."]
    permittivity: Float[Array, "..."]
    gravity: Float[Array, "..."]

    def __init__(
        self, mirror_width=_DEFAULTS["mirror_width"],
        mirror_length=_DEFAULTS["mirror_length"], beam_length=_DEFAULTS["beam_length"],
        beam_width=_DEFAULTS["beam_width"], beam_thickness=_DEFAULTS["beam_thickness"],
        electrode_length=_DEFAULTS["electrode_length"], alpha=_DEFAULTS["alpha"],
        beta=_DEFAULTS["beta"], gap=_DEFAULTS["gap"],
        youngs_modulus=_DEFAULTS["youngs_modulus"],
        shear_modulus=_DEFAULTS["shear_modulus"], density=_DEFAULTS["density"],
        permittivity=_DEFAULTS["permittivity"], gravity=_DEFAULTS["gravity"],
    ):
        given = dict(mirror_width=mirror_width, mirror_length=mirror_length,
                     beam_length=beam_length, beam_width=beam_width,
                     beam_thickness=beam_thickness, electrode_length=electrode_length,
                     alpha=alpha, beta=beta, gap=gap, youngs_modulus=youngs_modulus,
                     shear_modulus=shear_modulus, density=density,
                     permittivity=permittivity, gravity=gravity)
        vals = {k: _convert(k, v) for k, v in given.items()}
        _validate_concrete(vals)
        host = [k for k, v in vals.items() if isinstance(v, np.ndarray)]
        if host and jax.config.jax_enable_x64:
            # one transfer for all host fields; the solvers then never copy them again
            for k, v in zip(host, jax.device_put([vals[k] for k in host])):
                vals[k] = v
        else:
            for k in host:
                vals[k].setflags(write=False)
        for k in _FIELDS:
            setattr(self, k, vals[k])

    def invalid_index(self, skip: tuple = ()):
        """0 where the parameters are valid, else 1 + the index of the first violated
        invariant (its message is ``VIOLATIONS[index - 1]`` in
        `jaxshape/mirror/_params.py`); an int32 array, traceable (the solvers' traced
        checks). Invariants involving a field named in ``skip`` are not checked."""
        idx = jnp.asarray(0, jnp.int32)
        for k, (_, fields, ok, _) in reversed(list(enumerate(_rules(self, jnp)))):
            if not set(fields) & set(skip):
                idx = jnp.where(ok, idx, jnp.int32(k + 1))
        return idx

    # ------------------------------------------------------------------ presets
    @classmethod
    def table_6_1(cls, **overrides) -> "MirrorParams":
        """Table 6.1: the micromirror of Chapters 6-10 (keyword overrides allowed)."""
        return cls(**overrides)

    @classmethod
    def table_6_3(cls, **overrides) -> "MirrorParams":
        """Table 6.3: the mirror of the experiment of Degani et al. [65]."""
        base = dict(
            youngs_modulus=131e9, shear_modulus=73e9, density=2330.0, permittivity=8.85e-12,
            mirror_width=700e-6, mirror_length=1300e-6, beam_length=400e-6,
            beam_width=31e-6, beam_thickness=14e-6, electrode_length=1300e-6,
            alpha=0.614, beta=0.975, gap=4.55e-6,
        )
        base.update(overrides)
        return cls(**base)

    # ------------------------------------------------------ derived quantities
    @property
    def theta_cr(self):
        """Critical angle theta_cr = 2 d / a (5.12) [rad]: the mirror edge touches down."""
        return 2.0 * self.gap / self.mirror_width

    @property
    def torsion_constant(self):
        """Saint-Venant torsion constant J_b of one beam [m^4] ((5.16), corrected).

        J = (w h^3 / 3) [1 - (192/pi^5)(h/w) sum_n tanh((2n+1) pi w/(2h)) / (2n+1)^5].
        The series is exact for either aspect ratio (J(w, h) = J(h, w) to rounding).
        The printed "16 w^4/3", "(w/h)" and tanh argument are garbled (seed errata).
        """
        w, h = self.beam_width, self.beam_thickness
        k = 2.0 * jnp.arange(_N_SERIES) + 1.0
        s = jnp.sum(jnp.tanh(k * math.pi * jnp.asarray(w)[..., None] /
                             (2.0 * jnp.asarray(h)[..., None])) / k**5, axis=-1)
        return w * h**3 / 3.0 * (1.0 - 192.0 / math.pi**5 * (h / w) * s)

    @property
    def area_moment(self):
        """I_by = w h^3 / 12 [m^4]: bending out of the plane (across the thickness)."""
        return self.beam_width * self.beam_thickness**3 / 12.0

    @property
    def torsional_stiffness(self):
        """k_11 = 2 G J_b / l [N m/rad]: both beams in torsion (Section 7.2)."""
        return 2.0 * self.shear_modulus * self.torsion_constant / self.beam_length

    @property
    def bending_stiffness(self):
        """k_22 = 24 E I_by / l^3 [N/m]: both clamped-guided beams in bending (6.8)."""
        return 24.0 * self.youngs_modulus * self.area_moment / self.beam_length**3

    @property
    def kappa(self):
        """kappa = 3 E I_by a^2 / (G J_b l^2) (6.10, with a the mirror width) [1]."""
        return (3.0 * self.youngs_modulus * self.area_moment * self.mirror_width**2
                / (self.shear_modulus * self.torsion_constant * self.beam_length**2))

    @property
    def mirror_mass(self):
        """M = rho h L_m a [kg]."""
        return self.density * self.beam_thickness * self.mirror_length * self.mirror_width

    @property
    def mirror_inertia(self):
        """I_mzz = rho a h L_m (h^2 + a^2) / 12 [kg m^2], about the torsion axis."""
        h, a = self.beam_thickness, self.mirror_width
        return self.density * a * h * self.mirror_length * (h**2 + a**2) / 12.0

    @property
    def beam_mass_per_length(self):
        """m = rho h w [kg/m]."""
        return self.density * self.beam_thickness * self.beam_width

    @property
    def beam_inertia_per_length(self):
        """I_bzz = rho h w (h^2 + w^2) / 12 [kg m]."""
        h, w = self.beam_thickness, self.beam_width
        return self.density * h * w * (h**2 + w**2) / 12.0

    @property
    def mass_ratio(self):
        """m_r = M / (2 rho w h l) (5.21) [1]: plate mass over the mass of both beams."""
        return self.mirror_mass / (2.0 * self.beam_mass_per_length * self.beam_length)

    @property
    def time_scale(self):
        """T = sqrt(rho w h l^2 (h^2 + w^2) / (3 G J_b)) (Section 5.3) [s]."""
        w, h, l_ = self.beam_width, self.beam_thickness, self.beam_length
        return jnp.sqrt(self.density * w * h * l_**2 * (h**2 + w**2)
                        / (3.0 * self.shear_modulus * self.torsion_constant))

    @property
    def gamma_1(self):
        """gamma_1 = 12 d^2 / (theta_cr^2 (h^2 + w^2)) (5.17)."""
        return 12.0 * self.gap**2 / (self.theta_cr**2 * (self.beam_thickness**2 + self.beam_width**2))

    @property
    def gamma_2(self):
        """gamma_2 = E h^3 w d^2 / (48 G J_b l^2 theta_cr^2) (5.17)."""
        return (self.youngs_modulus * self.beam_thickness**3 * self.beam_width * self.gap**2
                / (48.0 * self.shear_modulus * self.torsion_constant * self.beam_length**2
                   * self.theta_cr**2))

    @property
    def gamma_3(self):
        """gamma_3 = a L_m (h^2 + a^2) / (2 l w (h^2 + w^2)) (5.17)."""
        a, h, w = self.mirror_width, self.beam_thickness, self.beam_width
        return a * self.mirror_length * (h**2 + a**2) / (2.0 * self.beam_length * w * (h**2 + w**2))

    @property
    def gamma_4(self):
        """gamma_4 = 6 L_m a d^2 / (w l (h^2 + w^2) theta_cr^2) (5.17)."""
        a, h, w = self.mirror_width, self.beam_thickness, self.beam_width
        return (6.0 * self.mirror_length * a * self.gap**2
                / (w * self.beam_length * (h**2 + w**2) * self.theta_cr**2))

    @property
    def gamma_5(self):
        """gamma_5 = 4 rho h a L_m g d l / (G J_b theta_cr^2) (5.17): gravity."""
        return (4.0 * self.density * self.beam_thickness * self.mirror_width * self.mirror_length
                * self.gravity * self.gap * self.beam_length
                / (self.shear_modulus * self.torsion_constant * self.theta_cr**2))

    @property
    def gamma_6(self):
        """gamma_6 / V^2 = 2 eps_0 b l / (G J_b theta_cr^3) [1/V^2] (5.17).

        The dissertation's gamma_6 carries V^2; this property is the coefficient of V^2,
        so gamma_6(V) = ``params.gamma_6 * V**2`` (see `gamma_6_at`).
        """
        return (2.0 * self.permittivity * self.electrode_length * self.beam_length
                / (self.shear_modulus * self.torsion_constant * self.theta_cr**3))

    def gamma_6_at(self, voltage):
        """gamma_6 at the voltage V [V] (nondimensional)."""
        return self.gamma_6 * jnp.asarray(voltage) ** 2

    @property
    def voltage_scale(self):
        """V_ref [V] with nu = (V / V_ref)^2 the nondimensional load of the statics.

        The exact static equations (6.8) read theta = nu dc/dtheta, u = nu dc/du / kappa
        + g_n with c the capacitance function of `jaxshape.mirror.electrostatics`;
        V_ref^2 = 2 theta_cr^3 k_11 / (eps_0 b).
        """
        return jnp.sqrt(2.0 * self.theta_cr**3 * self.torsional_stiffness
                        / (self.permittivity * self.electrode_length))

    @property
    def gravity_load(self):
        """g_n = M g / (k_22 d) [1]: static sag of the plate under gravity over the gap."""
        return self.mirror_mass * self.gravity / (self.bending_stiffness * self.gap)
