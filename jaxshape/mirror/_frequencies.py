"""Natural frequencies of the micromirror versus voltage and electrode geometry
(dissertation Sections 7.1-7.3, Fig. 9.1), for the lumped model (7.8) and the Galerkin ROM.

Every point is on the stable static branch. The branch is parameterised, as in
`jaxshape/mirror/_statics.py`, by r = beta theta_m / (1 - u_m) in (0, 1): for fixed r the
equilibrium follows from a scalar solve, with no solve in V, and the fold (pull-in) is the
maximum of the load nu(r). For the ROM the same holds for its statically condensed form
(see `jaxshape/mirror/_rom.py`), and the full (p, q) follow exactly from (theta_m, u_m).

Every function takes a mirror model, `LumpedMirror` (7.8) or `GalerkinMirror` (the ROM:
its basis and electrostatics variant are the model's), and dispatches on its type to the
model's structured branch parametrisation:

- `frequency_sweep(model, voltages)`: omega_i on a voltage grid, one vmapped call through
  `jaxshape.numerics.sweep` (NaN for V >= V_p); a `FrequencySweep`.
- `frequency_grid(model, alphas, betas, fractions)`: omega_i over an (alpha, beta) grid
  (each pair through ``model.with_params``) at voltages V = fraction * V_p(alpha, beta),
  one vmapped call; a `FrequencyGrid`.
- `internal_resonance_voltage(model)`: the voltage where omega_2 = 2 omega_1 (two-to-one
  internal resonance, Fig. 9.1), by a root solve in r (bisection, then one Newton step
  that carries the implicit derivative), not read off a grid; a `ResonanceCrossing`.

Results keep the nondimensional omega (units 1/T, T = `MirrorParams.time_scale`) and give
SI through ``frequency_hz`` and ``frequency_rad_s``; voltages are in V.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import RESULTS, require_x64, sweep
from ._model import AbstractMirrorModel
from ._lumped import LumpedMirror
from ._params import MirrorParams
from ._rom import GalerkinMirror, _model
from ._rom_branch import _OmegaInSI, _condensed_fold, _locate
from ._static_problem import (
    _arrays, _branch_point, _check_int, _check_ops, _check_real, _check_throw,
    _check_voltages, _guard, _mask, _raise_invalid, _replace, _Static, _violation,
)


def _check_model(model, where: str):
    """`TypeError` naming ``where`` unless ``model`` is a LumpedMirror or GalerkinMirror."""
    if isinstance(model, (LumpedMirror, GalerkinMirror)):
        return
    if isinstance(model, AbstractMirrorModel):
        raise TypeError(
            f"{where} needs a LumpedMirror or GalerkinMirror (it follows their stable "
            f"branch in closed form), got {type(model).__name__}: for your own model use "
            "jax.vmap(model.natural_frequencies) over the voltages")
    raise TypeError(f"{where}: model must be a mirror model (mirror.LumpedMirror(params) or "
                    f"mirror.galerkin_model(params, n_torsion, n_bending)), got "
                    f"{type(model).__name__}" + (" (the model strings 'lumped'/'rom' are "
                    "gone: pass the model object)" if isinstance(model, str) else ""))


def _check_chunk(chunk):
    _check_int("chunk", chunk, 1, None, none_ok=True)


def _spec(model):
    """(params, static structure) of a model for the jitted cores: the cores rebuild the
    ROM from its parameters and basis (as one compiled call, the same numbers as the
    model's own matrices), so only these cross the jit boundary."""
    params = _arrays(model.params)
    if isinstance(model, GalerkinMirror):
        return params, ("rom", model.torsion, model.n_bending, model.symmetric_only,
                        model.exact)
    return params, ("lumped", None, None, None, model.exact)


def _fmt(x, digits=6) -> str:
    try:
        a = np.asarray(x)
    except Exception:  # traced
        return "traced"
    if a.ndim == 0:
        return f"{float(a):.{digits}g}"
    return f"array{tuple(a.shape)}"


class FrequencySweep(_OmegaInSI):
    """Natural frequencies of a mirror model on a voltage grid (`frequency_sweep`).

    - `voltage` [V], shape (n,); `omega`: nondimensional frequencies (units 1/T,
      ascending), shape (n, k), NaN at V >= V_p (no equilibrium beyond pull-in: those
      rows are marked by `beyond_pull_in`, and the repr counts them); `pull_in_voltage`
      [V] of the model; `time_scale` T [s].
    - `frequency_hz` (n, k) [Hz] and `frequency_rad_s` (n, k) [rad/s]: omega in SI.
    """

    voltage: Float[Array, " n"]
    omega: Float[Array, "n k"]
    pull_in_voltage: Float[Array, ""]
    time_scale: Float[Array, ""]

    @property
    def beyond_pull_in(self) -> Array:
        """Mask (n,): True where V >= V_p, the voltages whose omega rows are NaN."""
        return self.voltage >= self.pull_in_voltage

    def __repr__(self) -> str:
        try:
            f = np.asarray(self.frequency_hz)
            first = ", ".join(f"{x:.6g}" for x in f[0, :2])
            n_out = int(np.sum(np.asarray(self.beyond_pull_in)))
            out = (f", NaN at {n_out} voltage(s) >= V_p (beyond pull-in)" if n_out else "")
            return (f"FrequencySweep({f.shape[0]} voltages x {f.shape[1]} modes, "
                    f"V_p={_fmt(self.pull_in_voltage, 7)} V, at {_fmt(self.voltage[0])} V: "
                    f"{first} Hz{out})")
        except Exception:  # traced
            return eqx.Module.__repr__(self)


class FrequencyGrid(_OmegaInSI):
    """Natural frequencies over an (alpha, beta) grid (`frequency_grid`).

    - `alpha` (A,), `beta` (B,): the electrode edges [1]; `voltage` [V] (A, B, F): the
      voltages fraction * V_p; `omega` (A, B, F, k): nondimensional frequencies (1/T,
      ascending); `pull_in_voltage` [V] (A, B); `time_scale` T [s].
    - `frequency_hz`, `frequency_rad_s`: omega in SI.
    """

    alpha: Float[Array, " A"]
    beta: Float[Array, " B"]
    voltage: Float[Array, "A B F"]
    omega: Float[Array, "A B F k"]
    pull_in_voltage: Float[Array, "A B"]
    time_scale: Float[Array, ""]

    def __repr__(self) -> str:
        try:
            sh = np.asarray(self.omega).shape
            vp = np.asarray(self.pull_in_voltage)
            return (f"FrequencyGrid({sh[0]} alphas x {sh[1]} betas x {sh[2]} voltages x "
                    f"{sh[3]} modes, V_p in [{np.nanmin(vp):.6g}, {np.nanmax(vp):.6g}] V)")
        except Exception:
            return eqx.Module.__repr__(self)


class _Branch(eqx.Module):
    """The stable branch of one model: r -> (V, omega), and the fold r_p, nu_p."""

    params: MirrorParams
    problem: _Static
    model: AbstractMirrorModel
    s_t: Array
    r_p: Array
    nu_p: Array

    @staticmethod
    def build(model):
        """Dispatch on the model's type: the ROM's statically condensed problem (its
        exact two-DOF form, `jaxshape.mirror.GalerkinMirror.condensed_problem`), or the
        lumped model's statics, which are the exact statics (6.8)."""
        params = model.params
        if isinstance(model, GalerkinMirror):
            problem = model.condensed_problem()
            s_t = model.compliances[0]
        else:
            problem = _Static.of(params, model.electrostatics)
            s_t = jnp.asarray(1.0)
        r_p, _, _, nu_p = _condensed_fold(problem)
        return _Branch(params, problem, model, s_t, r_p, nu_p)

    @property
    def rom(self) -> bool:
        return isinstance(self.model, GalerkinMirror)

    def voltage_of_nu(self, nu):
        if not self.rom:
            return self.params.voltage_scale * jnp.sqrt(nu)
        return jnp.sqrt(nu / (self.s_t * self.params.gamma_6))

    def nu_of_voltage(self, v):
        if not self.rom:
            return (v / self.params.voltage_scale) ** 2
        return self.s_t * self.params.gamma_6 * v**2

    @property
    def pull_in_voltage(self):
        return self.voltage_of_nu(self.nu_p)

    def at(self, r):
        """(V, omega ascending) of the stable equilibrium at branch coordinate r."""
        th, u, nu = _branch_point(r, self.problem, 16)
        v = self.voltage_of_nu(nu)
        if not self.rom:
            return v, self.model.frequencies_at(jnp.stack([th, u]), v)
        g6 = nu / self.s_t
        x = self.model.expand(th, u, g6)
        return v, self.model.modes_at(x, g6)[0]

    def r_of_voltage(self, v):
        """Branch coordinate of the stable equilibrium at V (nu is monotone below r_p)."""
        target = jax.lax.stop_gradient(jnp.minimum(self.nu_of_voltage(v), self.nu_p))
        r0 = _locate(self.problem, target, jnp.asarray(0.0), self.r_p, levels=7)
        return r0

    def frequencies(self, v):
        beyond = self.nu_of_voltage(v) >= self.nu_p
        _, om = self.at(self.r_of_voltage(v))
        return jnp.where(beyond, jnp.nan, om)


def _rebuild(model, params):
    """``model`` for ``params`` inside a jitted core. The ROM is rebuilt undamped from
    its basis (its frequencies and statics do not depend on the damping; same
    computation as `galerkin_model`), the lumped model through ``with_params``."""
    if isinstance(model, GalerkinMirror):
        return _model(params, model.torsion, model.n_bending, model.symmetric_only,
                      model.exact, None)
    return model.with_params(params)


def _frequencies_core(model, voltages, chunk, mesh=None, check=True):
    # traced parameters / voltages (``check``): raised through equinox.error_if (no
    # result code here); concrete ones: ``bad`` goes back and the host raises
    params, bad = _guard(model.params, check)
    ok = (voltages >= 0) & (voltages < jnp.inf)
    if check:
        voltages = eqx.error_if(voltages, ~ok, "frequency_sweep: voltages are invalid: "
                                "each must be finite and >= 0 V")
    br = _Branch.build(_rebuild(model, params))
    om = sweep(br.frequencies, _replace(~ok, 0.0, voltages), chunk=chunk, mesh=mesh)
    om = jnp.where(ok[:, None], om, jnp.nan)
    # T [s] computed here: eagerly, its Saint-Venant series is ~20 op-by-op compilations
    return _mask((om, br.pull_in_voltage), bad), bad, model.params.time_scale


_frequencies_jit = eqx.filter_jit(_frequencies_core)


def _codes(bad):
    """Result codes from a core's invalid-input mask (traced under a caller's jit)."""
    if isinstance(bad, jax.core.Tracer):
        return bad
    return np.where(np.asarray(bad), RESULTS.invalid_input._value, 0)


def _model_arrays(model):
    # MirrorParams leaves as device arrays (a Python float would be static under jit)
    return eqx.tree_at(lambda m: m.params, model, _arrays(model.params))


def frequency_sweep(
    model: AbstractMirrorModel, voltages, *, num_modes: int | None = None,
    chunk: int | None = None, mesh=None,
) -> FrequencySweep:
    """Natural frequencies of ``model`` on its stable branch at each of ``voltages`` [V]
    (1-D array).

    ``model``: a `LumpedMirror` (the two frequencies of (7.8)) or a `GalerkinMirror` (all
    n + m ROM frequencies of its basis; ``num_modes`` keeps the first ones); its
    electrostatics variant is used. Returns a `FrequencySweep`: omega (len(voltages), k)
    ascending, nondimensional (1/T; ``frequency_hz`` in Hz), NaN where V >= V_p (no
    equilibrium beyond pull-in; not an error: `FrequencySweep.beyond_pull_in` marks those
    rows), and V_p [V] of the same model. ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`,
    e.g. `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.
    """
    require_x64("mirror.frequency_sweep")
    _check_model(model, "frequency_sweep")
    _check_chunk(chunk)
    if num_modes is not None:
        _check_int("num_modes", num_modes, 1, None)
    vc = _check_voltages(voltages, "voltages")
    v = jnp.asarray(voltages, float) if vc is None else vc.astype(float)
    if v.ndim != 1 or v.shape[0] < 1:
        raise ValueError(f"voltages: expected a non-empty 1-D array of voltages [V], got "
                         f"shape {v.shape}")
    v = jnp.asarray(v)
    model = _model_arrays(model)
    check = _check_ops(True, model, v)
    (om, vp), bad, time_scale = _frequencies_jit(model, v, chunk, mesh, check)
    if not check:
        _raise_invalid(model.params, _codes(bad), "mirror.frequency_sweep")
    return FrequencySweep(voltage=v, omega=om if num_modes is None else om[:, :num_modes],
                          pull_in_voltage=vp, time_scale=time_scale)


def _grid_core(model, pairs, fractions, chunk, mesh=None, check=True):
    # ``check``: traced parameters raise through equinox.error_if; concrete ones give
    # ``bad`` back to the host, which raises
    params, bad = _guard(model.params, check, skip=("alpha", "beta"))
    base = _rebuild(model, params)

    def one(ab):
        p = eqx.tree_at(lambda q: (q.alpha, q.beta), params, (ab[0], ab[1]))
        br = _Branch.build(base.with_params(p))
        vp = br.pull_in_voltage
        volts = fractions * vp
        return volts, jax.vmap(br.frequencies)(volts), vp

    return (_mask(sweep(one, pairs, chunk=chunk, mesh=mesh), bad), bad,
            model.params.time_scale)


_grid_jit = eqx.filter_jit(_grid_core)


def frequency_grid(
    model: AbstractMirrorModel, alphas, betas, fractions, *, chunk: int | None = None,
    mesh=None,
) -> FrequencyGrid:
    """Frequencies of ``model`` over an (alpha, beta) grid (Figs. 7.10-7.11) as one
    vmapped call: each pair is the model with those electrode edges
    (``model.with_params``), its other parameters and options unchanged.

    For each pair the voltages are ``fractions * V_p(alpha, beta)`` (fractions in
    [0, 1)), so every point is below its own pull-in. Returns a `FrequencyGrid` with
    voltage (A, B, F) [V], omega (A, B, F, k) [1/T] (``frequency_hz`` in Hz) and V_p
    (A, B) [V]. ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.
    """
    require_x64("mirror.frequency_grid")
    _check_model(model, "frequency_grid")
    _check_chunk(chunk)
    try:
        a = np.atleast_1d(np.asarray(alphas, float))
        b = np.atleast_1d(np.asarray(betas, float))
        f = np.atleast_1d(np.asarray(fractions, float))
    except (TypeError, ValueError, jax.errors.TracerArrayConversionError):
        raise TypeError("alphas, betas, fractions: expected concrete real arrays (the grid "
                        "is built on the host; vmap over frequency_sweep instead)") from None
    if a.ndim != 1 or b.ndim != 1 or f.ndim != 1:
        raise ValueError("alphas, betas, fractions: expected scalars or 1-D arrays")
    if not np.all((f >= 0) & (f < 1)):  # NaN fails
        raise ValueError(f"fractions = {fractions!r} is invalid: each must be in [0, 1) "
                         "(fraction of the pull-in voltage)")
    A, B = np.meshgrid(a, b, indexing="ij")
    if not np.all((A >= 0) & (A < B) & (B <= 1)):  # NaN fails
        raise ValueError("alphas/betas invalid: every pair needs 0 <= alpha < beta <= 1")
    if A.size * f.size > 10_000_000:
        raise ValueError(f"frequency_grid: {A.size} pairs x {f.size} fractions is more "
                         "than the budget of 10^7 points")
    pairs = jnp.stack([jnp.asarray(A.ravel()), jnp.asarray(B.ravel())], axis=1)
    model = _model_arrays(model)
    check = _check_ops(True, model)
    (V, om, vp), bad, time_scale = _grid_jit(model, pairs, jnp.asarray(f), chunk, mesh,
                                             check)
    if not check:
        _raise_invalid(model.params, _codes(bad), "mirror.frequency_grid",
                       skip=("alpha", "beta"))
    sh = A.shape
    return FrequencyGrid(alpha=jnp.asarray(a), beta=jnp.asarray(b),
                         voltage=V.reshape(sh + (f.size,)),
                         omega=om.reshape(sh + (f.size, om.shape[-1])),
                         pull_in_voltage=vp.reshape(sh), time_scale=time_scale)


# ----------------------------------------------------------- internal resonance
class ResonanceCrossing(eqx.Module):
    """Where omega_2 = ratio * omega_1 on the stable branch (`internal_resonance_voltage`).

    - `voltage` [V]; `omega_1`, `omega_2` (nondimensional, 1/T); `theta`, `u`: mirror
      state (nondim.); `pull_in_voltage` [V]; `time_scale` T [s]; `result`
      (`RESULTS.invalid_input` when no crossing lies in (0, V_p)).
    - `frequency_hz`: (f_1, f_2) [Hz]; `frequency_rad_s`: (omega_1, omega_2) / T [rad/s];
      `tilt_rad`: the mirror tilt [rad] there.
    """

    voltage: Float[Array, ""]
    omega_1: Float[Array, ""]
    omega_2: Float[Array, ""]
    theta: Float[Array, ""]
    u: Float[Array, ""]
    pull_in_voltage: Float[Array, ""]
    result: RESULTS
    time_scale: Float[Array, ""]
    theta_cr: Float[Array, ""]

    @property
    def frequency_rad_s(self) -> Array:
        """(omega_1, omega_2) / T [rad/s]."""
        return jnp.stack([self.omega_1, self.omega_2], axis=-1) / self.time_scale[..., None]

    @property
    def frequency_hz(self) -> Array:
        """(f_1, f_2) = (omega_1, omega_2) / (2 pi T) [Hz]."""
        return self.frequency_rad_s / (2.0 * math.pi)

    @property
    def tilt_rad(self) -> Array:
        """Mirror tilt theta_cr theta [rad] at the crossing."""
        return self.theta_cr * self.theta

    def __repr__(self) -> str:
        try:
            f = np.asarray(self.frequency_hz)
            if f.ndim != 1:
                return f"ResonanceCrossing(batch {f.shape[:-1]})"
            return (f"ResonanceCrossing(voltage={_fmt(self.voltage, 7)} V, f_1={f[0]:.6g} Hz, "
                    f"f_2={f[1]:.6g} Hz, V_p={_fmt(self.pull_in_voltage, 7)} V, "
                    f"result={'successful' if int(np.asarray(self.result._value)) == 0 else 'no crossing'})")
        except Exception:
            return eqx.Module.__repr__(self)


@eqx.filter_jit
def _resonance_core(model, ratio, throw):
    params, bad = _guard(model.params, throw)
    out = _resonance_raw(_rebuild(model, params), ratio)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


def _resonance_raw(model, ratio):
    br = _Branch.build(model)
    _, om0 = br.at(jnp.asarray(1e-6))
    scale = jax.lax.stop_gradient(om0[1])

    def g(r, b):
        _, om = b.at(r)
        # next to the fold omega_1^2 may round to a tiny negative number: omega_1 = 0 there
        om = jnp.where(jnp.isnan(om), 0.0, om)
        return (om[1] - ratio * om[0]) / scale

    lo, hi = jnp.asarray(1e-6), br.r_p * (1.0 - 1e-7)
    b_const = jax.lax.stop_gradient(br)
    g_lo, g_hi = g(lo, b_const), g(hi, b_const)
    bracketed = (g_lo < 0) & (g_hi > 0)

    def halve(_, lh):
        a, b = lh
        mid = 0.5 * (a + b)
        neg = g(mid, b_const) < 0
        return jnp.where(neg, mid, a), jnp.where(neg, b, mid)

    a, b = jax.lax.fori_loop(0, 64, halve, (lo, hi))
    r0 = jax.lax.stop_gradient(0.5 * (a + b))
    # One Newton step from the bisected root: same value to rounding, and its derivative
    # with respect to the parameters is the implicit one, dr/dp = -g_p / g_r.
    val, der = jax.jvp(lambda r: g(r, br), (r0,), (jnp.ones_like(r0),))
    r = r0 - val / der
    v, om = br.at(r)
    th, u, _ = _branch_point(r, br.problem)
    result = RESULTS.where(bracketed, RESULTS.successful, RESULTS.invalid_input)
    nan = jnp.nan
    return ResonanceCrossing(voltage=jnp.where(bracketed, v, nan),
                             omega_1=jnp.where(bracketed, om[0], nan),
                             omega_2=jnp.where(bracketed, om[1], nan),
                             theta=jnp.where(bracketed, th, nan),
                             u=jnp.where(bracketed, u, nan),
                             pull_in_voltage=br.pull_in_voltage, result=result,
                             time_scale=model.params.time_scale,
                             theta_cr=model.params.theta_cr)


def internal_resonance_voltage(
    model: AbstractMirrorModel, *, ratio: float = 2.0, throw: bool = True,
) -> ResonanceCrossing:
    """Voltage [V] of the two-to-one internal resonance omega_2 = ``ratio`` omega_1 of
    ``model`` (Fig. 9.1), with both frequencies there (``frequency_hz``).

    A root solve along the stable branch (see module docstring). ``model``: a
    `LumpedMirror` ((7.8)) or a `GalerkinMirror` (omega_1, omega_2 are its two lowest
    frequencies); its electrostatics variant is used. Differentiable in the model's
    parameters (implicit). omega_1 -> 0 at the fold, so every ``ratio`` above
    omega_2/omega_1 at V = 0 has a crossing (large ratios just below V_p; the search
    resolves the branch to 1e-7 of the fold, which bounds the ratio from above). With
    ``throw=True`` a missing crossing (omega_2 >= ratio omega_1 already at V = 0, or
    not reached within that resolution) raises ``ValueError`` naming ``ratio`` and the
    reachable range;
    with ``throw=False`` it is NaN with ``RESULTS.invalid_input``, as is an invalid
    traced parameter (per lane under `jax.vmap`).
    """
    require_x64("mirror.internal_resonance_voltage")
    _check_model(model, "internal_resonance_voltage")
    _check_throw(throw)
    _check_real("ratio", ratio, 0.0, np.inf, lo_open=True, hi_open=True)
    model = _model_arrays(model)
    ratio = jnp.asarray(ratio, float)
    check = _check_ops(throw, model, ratio)
    out = _resonance_core(model, ratio, check)
    if throw and not check and not out.result.is_traced():
        # invalid parameters first (the same code as no crossing)
        msg = (_violation(model.params) if np.any(np.asarray(out.result._value)
                                                   == RESULTS.invalid_input._value) else None)
        if msg is not None:
            raise ValueError(f"mirror.internal_resonance_voltage: {msg}")
    if throw and not out.result.is_traced():
        if np.asarray(out.result._value) != RESULTS.successful._value:
            lo, hi = (float(x) for x in _ratio_range(model))
            raise ValueError(
                f"ratio = {float(ratio):.6g}: no voltage in (0, V_p = "
                f"{float(out.pull_in_voltage):.6g} V) has omega_2 = ratio omega_1 for the "
                f"{type(model).__name__}: the reachable ratios are ({lo:.6g}, {hi:.6g}) "
                "(omega_2/omega_1 at V = 0 and next to pull-in; pass throw=False for NaN "
                "and RESULTS.invalid_input)")
    return out


@eqx.filter_jit
def _ratio_range(model):
    # omega_2/omega_1 at the two ends of the bracket of `_resonance_raw` (only on the
    # error path: it names the range of ratios a crossing exists for)
    params, _ = _guard(model.params, False)
    br = _Branch.build(_rebuild(model, params))

    def q(r):
        _, om = br.at(r)
        om = jnp.where(jnp.isnan(om), 0.0, om)
        return om[1] / om[0]

    return q(jnp.asarray(1e-6)), q(br.r_p * (1.0 - 1e-7))
