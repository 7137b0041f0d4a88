"""Natural frequencies of the micromirror versus voltage and electrode geometry
(dissertation Sections 7.1-7.3, Fig. 9.1), for the lumped model (7.8) and the Galerkin ROM.

Every point is on the stable static branch. The branch is parameterised, as in
`jaxshape.mirror.statics`, by r = beta theta_m / (1 - u_m) in (0, 1): for fixed r the
equilibrium follows from a scalar solve, with no solve in V, and the fold (pull-in) is the
maximum of the load nu(r). For the ROM the same holds for its statically condensed form
(see `jaxshape.mirror.rom`), and the full (p, q) follow exactly from (theta_m, u_m).

- `frequency_sweep(params, voltages, model=...)`: omega_i on a voltage grid, one vmapped
  call through `jaxshape.numerics.sweep` (NaN for V >= V_p).
- `frequency_grid(params, alphas, betas, fractions, model=...)`: omega_i over an
  (alpha, beta) grid at voltages V = fraction * V_p(alpha, beta), one vmapped call.
- `internal_resonance_voltage(params, model=...)`: the voltage where omega_2 = 2 omega_1
  (two-to-one internal resonance, Fig. 9.1), by a root solve in r (bisection, then one
  Newton step that carries the implicit derivative), not read off a grid.

Frequencies are nondimensional (units 1/T, T = `params.time_scale`; Hz = omega/(2 pi T)).
"""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import RESULTS, require_x64, sweep
from .lumped import LumpedMirror
from .params import MirrorParams
from .modes import torsion_basis
from .rom import GalerkinMirror, _arrays, _check_modes, _condensed_fold, _locate, _model
from ._static_problem import (
    _branch_point, _check_bool, _check_int, _check_real, _check_throw, _check_voltages,
    _guard, _mask, _Static,
)

Model = Literal["lumped", "rom"]


def _check_model(model):
    if model not in ("lumped", "rom"):
        raise ValueError(f"model={model!r}: valid values are 'lumped' (7.8) and 'rom' "
                         "(the Galerkin reduced-order model (5.29)-(5.30))")


def _check_options(exact_electrostatics, chunk):
    _check_bool("exact_electrostatics", exact_electrostatics)
    _check_int("chunk", chunk, 1, None, none_ok=True)


class _Branch(eqx.Module):
    """The stable branch of one model: r -> (V, omega), and the fold r_p, nu_p."""

    params: MirrorParams
    problem: _Static
    rom: GalerkinMirror | None
    s_t: Array
    r_p: Array
    nu_p: Array

    @staticmethod
    def build(params, model: str, torsion, n_bending: int, exact: bool):
        if model == "rom":
            rom = _model(params, torsion, n_bending, True, exact, None)
            problem = rom.condensed_problem()
            s_t = rom.compliances[0]
        else:
            rom = None
            problem = _Static.of(params, "exact" if exact else "small-angle")
            s_t = jnp.asarray(1.0)
        r_p, _, _, nu_p = _condensed_fold(problem)
        return _Branch(params, problem, rom, s_t, r_p, nu_p)

    def voltage_of_nu(self, nu):
        if self.rom is None:
            return self.params.voltage_scale * jnp.sqrt(nu)
        return jnp.sqrt(nu / (self.s_t * self.params.gamma_6))

    def nu_of_voltage(self, v):
        if self.rom is None:
            return (v / self.params.voltage_scale) ** 2
        return self.s_t * self.params.gamma_6 * v**2

    @property
    def pull_in_voltage(self):
        return self.voltage_of_nu(self.nu_p)

    def at(self, r):
        """(V, omega ascending) of the stable equilibrium at branch coordinate r."""
        th, u, nu = _branch_point(r, self.problem, 16)
        v = self.voltage_of_nu(nu)
        if self.rom is None:
            lm = LumpedMirror(self.params, electrostatics="exact" if self.problem.theta_cr
                              is not None else "small-angle")
            return v, lm.frequencies_at(jnp.stack([th, u]), v)
        g6 = nu / self.s_t
        x = self.rom.expand(th, u, g6)
        return v, self.rom.modes_at(x, g6)[0]

    def r_of_voltage(self, v):
        """Branch coordinate of the stable equilibrium at V (nu is monotone below r_p)."""
        target = jax.lax.stop_gradient(jnp.minimum(self.nu_of_voltage(v), self.nu_p))
        r0 = _locate(self.problem, target, jnp.asarray(0.0), self.r_p, levels=7)
        return r0

    def frequencies(self, v):
        beyond = self.nu_of_voltage(v) >= self.nu_p
        _, om = self.at(self.r_of_voltage(v))
        return jnp.where(beyond, jnp.nan, om)


def _frequencies_core(params, voltages, model, n_torsion, n_bending, exact, chunk, mesh=None):
    # traced parameters / voltages: raised through equinox.error_if (no result code here)
    params, bad = _guard(params, True)
    ok = (voltages >= 0) & (voltages < jnp.inf)
    voltages = eqx.error_if(voltages, ~ok, "frequency_sweep: voltages are invalid: each "
                            "must be finite and >= 0 V")
    br = _Branch.build(params, model, n_torsion, n_bending, exact)
    om = sweep(br.frequencies, jnp.where(ok, voltages, 0.0), chunk=chunk, mesh=mesh)
    om = jnp.where(ok[:, None], om, jnp.nan)
    return _mask((om, br.pull_in_voltage), bad)


_frequencies_jit = eqx.filter_jit(_frequencies_core)


def frequency_sweep(
    params: MirrorParams, voltages, *, model: Model = "rom", n_torsion: int = 9,
    n_bending: int = 3, num_modes: int | None = None, exact_electrostatics: bool = False,
    chunk: int | None = None, mesh=None,
):
    """Natural frequencies on the stable branch at each of ``voltages`` [V] (1-D).

    Returns ``(omega, V_p)``: omega of shape (len(voltages), k) ascending, nondimensional
    (1/T), NaN where V >= V_p; V_p [V] of the same model. ``model="rom"`` gives all
    n + m ROM frequencies (``num_modes`` keeps the first ones), ``"lumped"`` the two of (7.8).
    ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.
    """
    require_x64("mirror.frequency_sweep")
    _check_model(model)
    _check_modes(n_torsion, n_bending)
    _check_options(exact_electrostatics, chunk)
    if num_modes is not None:
        _check_int("num_modes", num_modes, 1, None)
    vc = _check_voltages(voltages, "voltages")
    v = jnp.asarray(voltages, float) if vc is None else vc.astype(float)
    if v.ndim != 1 or v.shape[0] < 1:
        raise ValueError(f"voltages: expected a non-empty 1-D array of voltages [V], got "
                         f"shape {v.shape}")
    om, vp = _frequencies_jit(_arrays(params), jnp.asarray(v), model,
                              torsion_basis(n_torsion), n_bending, exact_electrostatics, chunk,
                              mesh)
    return (om if num_modes is None else om[:, :num_modes]), vp


def _grid_core(params, pairs, fractions, model, n_torsion, n_bending, exact, chunk, mesh=None):
    params, bad = _guard(params, True, skip=("alpha", "beta"))

    def one(ab):
        p = eqx.tree_at(lambda q: (q.alpha, q.beta), params, (ab[0], ab[1]))
        br = _Branch.build(p, model, n_torsion, n_bending, exact)
        vp = br.pull_in_voltage
        volts = fractions * vp
        return volts, jax.vmap(br.frequencies)(volts), vp

    return _mask(sweep(one, pairs, chunk=chunk, mesh=mesh), bad)


_grid_jit = eqx.filter_jit(_grid_core)


def frequency_grid(
    params: MirrorParams, alphas, betas, fractions, *, model: Model = "rom",
    n_torsion: int = 9, n_bending: int = 3, exact_electrostatics: bool = False,
    chunk: int | None = None, mesh=None,
):
    """Frequencies over an (alpha, beta) grid (Figs. 7.10-7.11) as one vmapped call.

    For each pair the voltages are ``fractions * V_p(alpha, beta)`` (fractions in
    [0, 1)), so every point is below its own pull-in. Returns ``(V, omega, V_p)`` with
    shapes (A, B, F), (A, B, F, k), (A, B). ``chunk`` bounds memory; ``mesh`` (a
    `jax.sharding.Mesh`, e.g. `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.
    """
    require_x64("mirror.frequency_grid")
    _check_model(model)
    _check_modes(n_torsion, n_bending)
    _check_options(exact_electrostatics, chunk)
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
    V, om, vp = _grid_jit(_arrays(params), pairs, jnp.asarray(f), model,
                          torsion_basis(n_torsion), n_bending, exact_electrostatics, chunk,
                          mesh)
    sh = A.shape
    return V.reshape(sh + (f.size,)), om.reshape(sh + (f.size, om.shape[-1])), vp.reshape(sh)


# ----------------------------------------------------------- internal resonance
class ResonanceCrossing(eqx.Module):
    """Where omega_2 = ratio * omega_1 on the stable branch.

    - `voltage` [V]; `omega_1`, `omega_2` (1/T); `theta`, `u`: mirror state (nondim.);
    - `pull_in_voltage` [V]; `result` (`RESULTS.invalid_input` when no crossing lies in
      (0, V_p)).
    """

    voltage: Float[Array, ""]
    omega_1: Float[Array, ""]
    omega_2: Float[Array, ""]
    theta: Float[Array, ""]
    u: Float[Array, ""]
    pull_in_voltage: Float[Array, ""]
    result: RESULTS


@eqx.filter_jit
def _resonance_core(params, model, n_torsion, n_bending, exact, ratio, throw):
    params, bad = _guard(params, throw)
    out = _resonance_raw(params, model, n_torsion, n_bending, exact, ratio)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


def _resonance_raw(params, model, n_torsion, n_bending, exact, ratio):
    br = _Branch.build(params, model, n_torsion, n_bending, exact)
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
                             pull_in_voltage=br.pull_in_voltage, result=result)


def internal_resonance_voltage(
    params: MirrorParams, model: Model = "lumped", n_torsion: int = 9, n_bending: int = 3,
    *, ratio: float = 2.0, exact_electrostatics: bool = False, throw: bool = True,
) -> ResonanceCrossing:
    """Voltage of the two-to-one internal resonance omega_2 = ``ratio`` omega_1 (Fig. 9.1).

    A root solve along the stable branch (see module docstring). ``model="lumped"``
    uses (7.8); ``"rom"`` the Galerkin ROM with ``n_torsion`` odd torsion and
    ``n_bending`` symmetric bending modes (omega_1, omega_2 are its two lowest
    frequencies). Differentiable in ``params`` (implicit). With ``throw=True`` a missing
    crossing (omega_2 >= ratio omega_1 already at V = 0, or never reached before pull-in)
    raises ``ValueError``.
    """
    require_x64("mirror.internal_resonance_voltage")
    _check_model(model)
    _check_modes(n_torsion, n_bending)
    _check_options(exact_electrostatics, None)
    _check_throw(throw)
    _check_real("ratio", ratio, 0.0, np.inf, lo_open=True, hi_open=True)
    out = _resonance_core(_arrays(params), model, torsion_basis(n_torsion), n_bending,
                          exact_electrostatics, jnp.asarray(ratio, float), bool(throw))
    if throw and not out.result.is_traced():
        if np.asarray(out.result._value) != RESULTS.successful._value:
            raise ValueError(
                f"no voltage in (0, V_p = {float(out.pull_in_voltage):.6g} V) has "
                f"omega_2 = {ratio} omega_1 for model={model!r} (pass throw=False for NaN)")
    return out


__all__ = ["frequency_sweep", "frequency_grid", "internal_resonance_voltage",
           "ResonanceCrossing"]
