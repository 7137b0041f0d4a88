"""The public solves of the Galerkin ROM (dissertation Chapters 6-7): `rom_pull_in`,
`rom_static_equilibrium`, `modal_analysis` and `natural_frequencies`, each taking a
`GalerkinMirror` (built by `galerkin_model`; its basis and electrostatics variant are
the model's).

Each jitted core rebuilds the model from its parameters and basis (one compiled call;
the same computation as `galerkin_model`, so the same numbers) and checks the parameters
when traced: with ``throw=True`` an invalid field raises naming it and its range; with
``throw=False`` that lane is NaN with ``RESULTS.invalid_input`` and, under `jax.vmap`,
the other lanes keep their values.
"""

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from ..numerics import RESULTS, fold_point, require_x64
from ..numerics._x64 import concrete_values
from ..numerics._secular import rank2_eigvalsh
from ._rom_branch import (
    RomEquilibrium, RomModes, _OmegaInSI, _condensed_fold, _equilibrium, _modes, _prepare,
    _repr,
)
from ._static_problem import (
    PullIn, _arrays, _check_ops, _check_scalar_params, _check_throw, _check_voltages,
    _finish, _guard, _mask, _raise_invalid, _replace,
)
from ._rom import GalerkinMirror, _model


def _check_rom(model, where: str) -> None:
    if not isinstance(model, GalerkinMirror):
        from ._params import MirrorParams

        hint = (" (pass galerkin_model(params, n_torsion, n_bending): the ROM's basis and "
                "electrostatics are the model's)" if isinstance(model, MirrorParams) else
                " (the lumped model's statics are the exact statics: exact_pull_in, "
                "static_equilibrium; its frequencies: frequency_sweep)"
                if type(model).__name__ == "LumpedMirror" else "")
        raise TypeError(f"{where}: model must be a GalerkinMirror, got "
                        f"{type(model).__name__}{hint}")
    _check_scalar_params(model.params, where)


# ------------------------------------------------------------------------- pull-in
@functools.partial(jax.jit, static_argnums=(2, 3, 4))  # jax.jit: ~35 us less dispatch than
def _rom_pull_in_core(params, torsion, n_bending, exact, throw):  # filter_jit (all arrays)
    params, bad = _guard(params, throw)
    out, x = _rom_pull_in_raw(params, torsion, n_bending, exact)
    out, result = _mask(out, bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result), _mask(x, bad)


def _rom_pull_in_raw(params, torsion, n_bending, exact):
    model = _model(params, torsion, n_bending, True, exact, None)
    problem = model.condensed_problem()
    s_t, _ = model.compliances
    _, th0, u0, nu0 = _condensed_fold(problem)  # condensed fold: the initial guess
    g0 = jax.lax.stop_gradient(nu0 / s_t)
    x0 = jax.lax.stop_gradient(model.expand(th0, u0, g0))
    phi0 = jax.lax.stop_gradient(model.condensed_null_vector(th0, u0, g0))
    # The condensed fold is the ROM's fold to rounding (|grad Pi| ~ 1e-15, |K ell| ~ 1e-12
    # against ||K|| ~ 1e4): the residual-first Newton confirms it without a step unless
    # it is off. atol 1e-10 on rows of size up to ||K|| (the J phi rows) is 1e-14 relative.
    fold = fold_point(lambda x, g, mdl: mdl.residual(x, g), x0, g0, model,
                      atol=1e-10, residual_first=True, null_vector0=phi0)
    theta, u = model.mirror_state(fold.x)
    g6 = fold.parameter
    ok = (g6 > 0) & (theta > 0) & (params.beta * theta < 1.0 - u)
    result = RESULTS.where((fold.result == RESULTS.successful) & ~ok, RESULTS.not_a_fold,
                           fold.result)
    voltage = jnp.sqrt(jnp.abs(g6) / params.gamma_6)
    return PullIn(voltage=voltage, theta=theta, u=u, angle=theta * params.theta_cr,
                  deflection=u * params.gap, result=result), fold.x


def rom_pull_in(model: GalerkinMirror, *, throw: bool = True) -> PullIn:
    """Pull-in of the reduced-order model ``model``: voltage [V], tilt ``angle`` [rad] and
    ``deflection`` [m] (nondimensional theta, u too), from (6.11)-(6.12) and (6.14) as ONE
    extended system.

    ``jaxshape.numerics.fold_point`` on grad Pi(x; gamma_6) = 0 in the n + m coordinates
    (odd torsion modes, symmetric bending modes), with gamma_6 as the fold parameter;
    theta_p, u_p from (6.15), V_p = sqrt(gamma_6 / (gamma_6 / V^2)). Differentiable
    (implicit function theorem through the fold system and the bending eigenvalues).
    ``throw=False``: a failed fold or invalid traced parameters give NaN and the result
    code (per lane under `jax.vmap`).
    """
    require_x64("mirror.rom_pull_in")
    _check_rom(model, "rom_pull_in")
    _check_throw(throw)
    params = _arrays(model.params)
    # concrete inputs: the callback-free core (cacheable), raised here from its code
    check = _check_ops(throw, params, model.torsion)
    out, _ = _rom_pull_in_core(params, model.torsion, model.n_bending, model.exact, check)
    if throw and not check:
        _raise_invalid(params, out.result, "mirror.rom_pull_in")
    return _finish(out, out.result, "mirror.rom_pull_in", throw)


def _voltage_guard(voltages, throw, what: str):
    """Traced voltage check: finite and >= 0 V; bad entries become 0 V (harmless) and are
    returned as a mask (raised through `equinox.error_if` when ``throw``)."""
    ok = (voltages >= 0) & (voltages < jnp.inf)
    if throw:
        voltages = eqx.error_if(voltages, ~ok,
                                f"{what}: voltage is invalid: must be finite and >= 0 V")
    return _replace(~ok, 0.0, voltages), ~ok  # (NaN derivative there)


@eqx.filter_jit
def _equilibria_core(params, torsion, n_bending, symmetric_only, exact, voltages, stable,
                     throw):
    params, bad = _guard(params, throw)
    v_in = voltages
    voltages, v_bad = _voltage_guard(voltages, throw, "rom_static_equilibrium")
    model = _model(params, torsion, n_bending, symmetric_only, exact, None)
    prep = _prepare(model)
    out = jax.vmap(lambda v: _equilibrium(prep, v, stable))(voltages)
    out = eqx.tree_at(lambda o: o.voltage, out, v_in)
    out, result = _mask(out, bad | v_bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


def _volts(voltage):
    volts = jnp.atleast_1d(jnp.asarray(voltage, float))
    if volts.ndim != 1:
        raise ValueError(f"voltage: expected a scalar or 1-D array, got shape {volts.shape}")
    return volts


_BAD_VOLTAGE = "voltage is invalid: must be finite and >= 0 V"


def _solve_at(core, model, voltage, throw, what: str, *options):
    """``core(params, basis..., volts, *options, check)`` at ``voltage`` [V] (scalar or
    1-D): the check ops compiled in only for traced inputs; for concrete ones an
    invalid input is raised here from the result code (same message)."""
    volts = _volts(voltage)
    params = _arrays(model.params)
    check = _check_ops(throw, params, model.torsion, volts)
    out = core(params, model.torsion, model.n_bending, model.symmetric_only, model.exact,
               volts, *options, check)
    if throw and not check:
        _raise_invalid(params, out.result, f"mirror.{what}", _BAD_VOLTAGE)
    if jnp.ndim(voltage) == 0:
        out = jax.tree_util.tree_map(lambda a: a[0], out)
    return out


def _modes_text(model) -> str:
    return f"n_torsion={model.n_torsion}, n_bending={model.n_bending}"


def rom_static_equilibrium(
    model: GalerkinMirror, voltage, *, branch: str = "stable", throw: bool = True,
) -> RomEquilibrium:
    """Static equilibria (6.11)-(6.12) of the ROM ``model`` at ``voltage`` [V] (scalar or
    1-D array): the modal coefficients ``x``, the mirror tilt ``angle`` [rad] and
    ``deflection`` [m] (nondimensional ``theta``, ``u``), on the ``"stable"`` or
    ``"unstable"`` branch.

    A voltage >= V_p of the ROM raises ``ValueError`` naming V and V_p (``throw=True``);
    with ``throw=False`` those entries are NaN with ``RESULTS.beyond_pull_in``, and
    invalid traced parameters or voltages NaN with ``RESULTS.invalid_input`` (that lane
    only under `jax.vmap`).
    """
    require_x64("mirror.rom_static_equilibrium")
    _check_rom(model, "rom_static_equilibrium")
    if branch not in ("stable", "unstable"):
        raise ValueError(f"branch={branch!r}: valid values are 'stable' and 'unstable'")
    v = _check_voltages(voltage)
    _check_throw(throw)
    out = _solve_at(_equilibria_core, model, voltage, throw, "rom_static_equilibrium",
                    branch == "stable")
    if throw and not out.result.is_traced():
        bad = np.asarray(out.result._value) == RESULTS.beyond_pull_in._value
        if bad.any():
            raise ValueError(
                f"voltage V = {v} V is outside the valid range 0 <= V < V_p = "
                f"{float(np.ravel(out.pull_in_voltage)[0]):.7g} V (ROM pull-in, "
                f"{_modes_text(model)})")
    return _finish(out, out.result, "mirror.rom_static_equilibrium", throw)


@eqx.filter_jit
def _modes_core(model, voltages):
    # The even torsion / antisymmetric bending functions (symmetric_only=False) have
    # psi(1/2) = phi(1/2) = 0: condensation gives them zero static coefficients, so the
    # same branch machinery serves both bases.
    prep = _prepare(model)
    li = model.inverse_cholesky()
    return jax.vmap(lambda v: _modes(prep, v, li))(voltages)


@eqx.filter_jit
def _modes_from_params(params, torsion, n_bending, symmetric_only, exact, voltages, throw):
    # One compiled call from the parameters (the model is built inside): each separate
    # dispatch of a jitted function with the model's many leaves costs ~0.5 ms.
    params, bad = _guard(params, throw)
    v_in = voltages
    voltages, v_bad = _voltage_guard(voltages, throw, "modal_analysis")
    model = _model(params, torsion, n_bending, symmetric_only, exact, None)
    out = _modes_core(model, voltages)
    out = eqx.tree_at(lambda o: o.voltage, out, v_in)
    out, result = _mask(out, bad | v_bad, out.result)
    return eqx.tree_at(lambda o: o.result, out, result)


@functools.partial(jax.jit, static_argnums=(2, 3, 4, 6))
def _frequencies_from_params(params, torsion, n_bending, symmetric_only, exact, voltages,
                             throw):
    """omega at each voltage without eigenvectors: equilibria as in `_modes_core`, then
    the eigenvalues of diag(d) - c S(V) c^T for all voltages in one vectorised
    secular/Laguerre iteration (`GalerkinMirror.modal_structure`). Should any voltage fail
    that solver's convergence or invariant check, the whole batch falls back to the dense
    eigh of the autodiff Hessian (one `lax.cond`, not per voltage). Traced parameters
    and voltages are checked (raised through `equinox.error_if` when ``throw``, else NaN
    and `RESULTS.invalid_input`)."""
    params, bad = _guard(params, throw)
    voltages, v_bad = _voltage_guard(voltages, throw, "natural_frequencies")
    model = _model(params, torsion, n_bending, symmetric_only, exact, None)
    prep = _prepare(model)
    eq = jax.vmap(lambda v: _equilibrium(prep, v, True))(voltages)
    beyond = eq.result == RESULTS.beyond_pull_in
    x = jnp.where(beyond[:, None], 0.0, eq.x)
    g6 = model.gamma_6(voltages)
    S = jax.vmap(model.electrostatic_hessian)(x, g6)
    d, c = model.modal_structure()
    # the small-angle capacitance is convex in (theta, u) (1/(1 - u - x theta) is, for
    # each x on the electrode), so S is positive semidefinite
    lam, ok = rank2_eigvalsh(d, c, S, blocks=model.n_torsion, psd=not exact)

    def dense(_):
        li = model.inverse_cholesky()
        W = jax.vmap(lambda xx, gg: li @ model.stiffness(xx, gg) @ li.T)(x, g6)
        return jnp.linalg.eigvalsh(W)

    lam = jax.lax.cond(jnp.all(ok), lambda _: lam, dense, None)
    om = jnp.where(beyond[:, None], jnp.nan, jnp.sqrt(lam))
    vp = jnp.sqrt(prep.nu_p / prep.s_t / model.params.gamma_6)  # one scalar to the host
    (om, vp), result = _mask((om, vp), bad, eq.result)  # (under EQX_ON_ERROR=nan)
    (om,), result = _mask((om,), v_bad, result)
    # T [s] computed here: eagerly, its Saint-Venant series is ~20 op-by-op compilations
    return om, vp, result, model.params.time_scale


def _check_linearisation_range(v, pull_in_voltage, model):
    vp = concrete_values(pull_in_voltage)
    if v is not None and vp is not None:
        vp = float(np.ravel(np.asarray(vp))[0])
        bad = np.ravel(np.asarray(v))[np.ravel(np.asarray(v)) >= vp]
        if bad.size:
            shown = f"{bad[0]:.7g}" if bad.size == 1 else \
                f"{bad.min():.7g} (and {bad.size - 1} more)"
            raise ValueError(
                f"voltage V = {shown} V is outside the valid range 0 <= V < V_p = {vp:.7g} V "
                f"for the linearisation (ROM pull-in, {_modes_text(model)}): no stable "
                "equilibrium to linearise about")


def modal_analysis(model: GalerkinMirror, voltage, *, throw: bool = True) -> RomModes:
    """Natural frequencies (1/T; ``frequency_hz`` [Hz]) and eigenvectors of the ROM
    ``model`` at ``voltage`` [V] (scalar or 1-D).

    Linearises about the stable static equilibrium with the autodiff Hessian of Pi and
    solves (K - omega^2 M) A = 0 (7.4). Valid for 0 <= V < V_p (V_p of the same ROM):
    outside, ``ValueError`` names the voltage and V_p (``throw=False``: NaN with
    ``RESULTS.beyond_pull_in``; invalid traced inputs NaN with ``RESULTS.invalid_input``,
    per lane under `jax.vmap`). A model built with ``symmetric_only=False`` includes the
    even torsion / antisymmetric bending functions; the statics are unchanged by them
    (they decouple), only extra V-independent frequencies appear.
    """
    require_x64("mirror.modal_analysis")
    _check_rom(model, "modal_analysis")
    v = _check_voltages(voltage)
    _check_throw(throw)
    out = _solve_at(_modes_from_params, model, voltage, throw, "modal_analysis")
    if throw:
        _check_linearisation_range(v, out.pull_in_voltage, model)
    return _finish(out, out.result, "mirror.modal_analysis", throw)


class NaturalFrequencies(_OmegaInSI):
    """Natural frequencies of the ROM at voltages (`natural_frequencies`).

    - `voltage` [V]; `omega`: nondimensional frequencies (units 1/T, ascending), shape
      voltage.shape + (N,); `pull_in_voltage` [V]; `time_scale` T [s]; `result`.
    - `frequency_hz` [Hz] and `frequency_rad_s` [rad/s]: omega in SI.
    """

    voltage: Float[Array, "..."]
    omega: Float[Array, "... N"]
    pull_in_voltage: Float[Array, ""]
    time_scale: Float[Array, ""]
    result: RESULTS

    def __repr__(self) -> str:
        return _repr(self, "NaturalFrequencies", (("voltage", "V"), ("pull_in_voltage", "V")),
                     hz=True)


def natural_frequencies(model: GalerkinMirror, voltage, *,
                        throw: bool = True) -> NaturalFrequencies:
    """Natural frequencies of the ROM ``model`` at ``voltage`` [V] (scalar or 1-D),
    0 <= V < V_p: ``omega`` (1/T, ascending; ``frequency_hz`` in Hz).

    The structured eigenproblem of `GalerkinMirror.modal_structure` (a rank-two update
    of a fixed diagonal, `jaxshape.numerics.rank2_eigvalsh`), several times faster on a
    voltage sweep than `modal_analysis` (the dense one, with eigenvectors; the same
    frequencies). Outside [0, V_p) ``ValueError`` names V and V_p (``throw=False``: NaN
    with ``RESULTS.beyond_pull_in``); invalid traced inputs raise, or with
    ``throw=False`` are NaN with ``RESULTS.invalid_input`` (that lane only under
    `jax.vmap`)."""
    require_x64("mirror.natural_frequencies")
    _check_rom(model, "natural_frequencies")
    v = _check_voltages(voltage)
    _check_throw(throw)
    # numpy, not jnp: a concrete voltage array goes straight to the jitted call
    volts = np.atleast_1d(v.astype(float)) if v is not None else \
        jnp.atleast_1d(jnp.asarray(voltage, float))
    if volts.ndim != 1:
        raise ValueError(f"voltage: expected a scalar or 1-D array, got shape {volts.shape}")
    params = _arrays(model.params)
    check = _check_ops(throw, params, model.torsion, volts)
    om, vp, result, time_scale = _frequencies_from_params(
        params, model.torsion, model.n_bending, model.symmetric_only, model.exact, volts,
        check)
    if throw and not check:
        _raise_invalid(params, result, "mirror.natural_frequencies", _BAD_VOLTAGE)
    if throw:
        _check_linearisation_range(v, vp, model)
    om = _finish(om, result, "mirror.natural_frequencies", throw)
    scalar = np.ndim(voltage) == 0
    if scalar:
        om = om[0]
        result = eqx.tree_at(lambda r: r._value, result, result._value[0])
    return NaturalFrequencies(voltage=jnp.asarray(voltage, float), omega=om,
                              pull_in_voltage=vp, time_scale=time_scale,
                              result=result)
