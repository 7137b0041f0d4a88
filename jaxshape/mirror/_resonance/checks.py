"""Input checks of the resonance functions (ValueError naming the argument and its range)
and the multiple-scales cases."""

from fractions import Fraction
from typing import Literal

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .._static_problem import _arrays, _check_bool, _check_int, _check_real
from .._statics import static_equilibrium

Case = Literal["primary", "internal-first", "internal-second"]
"""The multiple-scales case: ``"primary"`` (Chapter 8, mode 1 alone, Omega ~ omega_1),
``"internal-first"`` ((9.13): modes 1 and 2, Omega ~ omega_1) or ``"internal-second"``
((9.15): modes 1 and 2, Omega ~ omega_2). Exported as `jaxshape.mirror.ResonanceCase`."""
_CASES = {
    "primary": ((0,), (Fraction(1),), 0),
    "internal-first": ((0, 1), (Fraction(1), Fraction(2)), 0),
    "internal-second": ((0, 1), (Fraction(1, 2), Fraction(1)), 1),
}


def _lumped(model, where: str, *, small_angle: bool = False):
    """``model`` if it is a `LumpedMirror`, else a `TypeError` saying what is needed.

    The resonance analysis of Chapters 8-9 (Taylor coefficients, multiple scales, the
    shooting and time-domain responses) is built on the lumped two-degree-of-freedom model
    (7.8): a `GalerkinMirror` (or another `AbstractMirrorModel`) has no such form. With
    ``small_angle``, also a `ValueError` unless ``model.electrostatics`` is
    ``"small-angle"``: the Taylor expansion (8.2) is of the small-angle capacitance (5.11)."""
    from .._model import AbstractMirrorModel
    from .._lumped import LumpedMirror
    from .._params import MirrorParams

    if not isinstance(model, LumpedMirror):
        if isinstance(model, AbstractMirrorModel):
            raise TypeError(
                f"{where} needs the lumped 2-DOF model LumpedMirror (the resonance analysis "
                f"of Chapters 8-9 is built on (7.8)); got a {type(model).__name__}: use "
                "LumpedMirror(model.params, quality_factor=Q)")
        if isinstance(model, MirrorParams):
            raise TypeError(
                f"{where}: the first argument is a mirror model, got MirrorParams: pass "
                "LumpedMirror(params, quality_factor=Q)")
        raise TypeError(f"{where}: model must be a LumpedMirror, got "
                        f"{type(model).__name__}")
    if small_angle and model.electrostatics != "small-angle":
        raise ValueError(
            f"{where}: model.electrostatics = {model.electrostatics!r} is not supported: the "
            "multiple-scales expansion (8.2) is of the small-angle capacitance (5.11); use "
            "LumpedMirror(params, quality_factor=Q, electrostatics='small-angle')")
    return model


def _prepared(model):
    """``model`` with its parameters as float device arrays (`_arrays`; normally the same
    object), so that the jitted cores neither retrace nor transfer per call."""
    p = _arrays(model.params)
    return model if p is model.params else eqx.tree_at(lambda m: m.params, model, p)


def _check_q(model, where: str = "the resonance analysis"):
    """Both quality factors of ``model`` finite and > 0 (the responses need damping)."""
    q = np.asarray(model.quality_factor, dtype=float)
    if not np.all(np.isfinite(q)) or np.any(q <= 0):
        raise ValueError(f"{where}: quality_factor = {q.tolist()!r} is invalid: Q must be "
                         "finite and > 0 (the resonance analysis needs damping): "
                         "LumpedMirror(params, quality_factor=50.0)")


def _check_voltages(model, v_dc, v_ac=0.0):
    """x_s = (theta_s, u_s) at ``v_dc`` [V]; ValueError naming V_p unless
    0 < v_dc, 0 <= v_ac and v_dc + v_ac < V_p (for the model's electrostatics)."""
    vdc, vac = float(v_dc), float(v_ac)
    if not np.isfinite(vdc) or vdc <= 0:
        raise ValueError(f"v_dc = {v_dc!r} V is invalid: must be > 0 (the AC forcing of "
                         "(8.4) is proportional to V_dc)")
    if not np.isfinite(vac) or vac < 0:
        raise ValueError(f"v_ac = {v_ac!r} V is invalid: must be >= 0")
    # static_equilibrium raises (naming V and V_p) for v_dc beyond pull-in.
    eq = static_equilibrium(_arrays(model.params), vdc, electrostatics=model.electrostatics)
    vp = float(eq.pull_in_voltage)
    if vdc + vac >= vp:
        raise ValueError(f"v_dc + v_ac = {vdc + vac:.6g} V is at or beyond the pull-in voltage "
                         f"V_p = {vp:.6g} V: the forcing would pull the mirror in (valid range "
                         f"0 < v_dc + v_ac < V_p)")
    return jnp.stack([eq.theta, eq.u])


_MAX_INTEGRATION_STEPS = 10_000_000  # fixed steps of one long-time integration


def _check_integration(omega=None, t_end=None, steps_per_period=None, n_periods=None,
                       n_sample=None, chunk=None):
    """The integration options of `simulate`, `steady_state_amplitudes` and
    `quasi_static_sweep` (ValueError naming the option and its range), including the
    step budget: the fixed-step solves are refused up front beyond 10^7 steps."""
    if steps_per_period is not None:
        _check_int("steps_per_period", steps_per_period, 4, 100_000)
    if n_periods is not None:
        _check_int("n_periods", n_periods, 1, 1_000_000)
    if n_sample is not None:
        _check_int("n_sample", n_sample, 2, 100_000)
    _check_int("chunk", chunk, 1, None, none_ok=True)
    if omega is not None:
        _check_real("omega", omega, 0.0, np.inf, lo_open=True, hi_open=True)
    if t_end is not None:
        _check_real("t_end", t_end, 0.0, np.inf, lo_open=True, hi_open=True)
    if omega is not None and t_end is not None and steps_per_period is not None:
        n = float(t_end) * float(omega) / (2 * np.pi) * steps_per_period
        if n > _MAX_INTEGRATION_STEPS:
            raise ValueError(f"t_end = {t_end!r} at omega = {omega!r} with "
                             f"steps_per_period = {steps_per_period} is {n:.3g} steps, more "
                             f"than the budget of {_MAX_INTEGRATION_STEPS:.0e}")
    if n_periods is not None and steps_per_period is not None \
            and n_periods * steps_per_period > _MAX_INTEGRATION_STEPS:
        raise ValueError(f"n_periods * steps_per_period = {n_periods * steps_per_period} "
                         f"steps is more than the budget of {_MAX_INTEGRATION_STEPS:.0e}")


def _check_continuation(ds, steps, a_max, num_steps, branch_switch):
    _check_real("ds", ds, 0.0, 10.0, lo_open=True)
    _check_int("steps", steps, 1, 100_000)
    _check_real("a_max", a_max, 0.0, np.inf, lo_open=True, hi_open=True)
    _check_int("num_steps", num_steps, 8, 100_000)
    _check_bool("branch_switch", branch_switch)

