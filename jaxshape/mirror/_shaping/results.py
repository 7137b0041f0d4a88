"""Result types of mirror voltage shaping (Chapter 10): `Target`, `Response`, `Metrics`,
`ShapedCommand`, `OptimizedCommand`, `Robustness`.

Inside a mirror model time is nondimensional, t = tau / T (T = `time_scale` [s], Section
5.3) and the tilt theta = theta_hat / theta_cr, the deflection u = u_hat / d. Every result
keeps those nondimensional fields (the dissertation's) and gives SI next to them:
``*_s`` / ``*_us`` seconds / microseconds, ``*_rad`` / ``*_deg`` radians / degrees,
``*_m`` metres. Each prints its values (not ``f64[]``).
"""

from __future__ import annotations

import math

import equinox as eqx
import numpy as np
from jaxtyping import Array


def _fmt(v) -> str:
    if v is None or isinstance(v, (bool, str, np.bool_)):
        return repr(v)
    try:
        a = np.asarray(v)
    except Exception:  # noqa: BLE001 (traced: no values to show)
        return type(v).__name__
    if a.dtype == object:
        return repr(v)
    if a.ndim == 0:
        return f"{a.item():.6g}" if np.issubdtype(a.dtype, np.floating) else repr(a.item())
    if a.size > 8:
        return f"array{tuple(a.shape)}"
    return np.array2string(a, precision=6, separator=", ")


def _repr(obj, names) -> str:
    try:
        body = ", ".join(f"{n}={_fmt(getattr(obj, n))}" for n in names)
    except Exception:  # noqa: BLE001 (traced leaves: the Module's own repr)
        return eqx.Module.__repr__(obj)
    return f"{type(obj).__name__}({body})"


class Target(eqx.Module):
    """Static target of a switching manoeuvre on a mirror model: the holding `voltage`
    [V] of the tilt `theta` (nondimensional, theta_hat / theta_cr), its deflection `u`
    (u_hat / d), the model coordinates `x` there, and `energy_scale`, the torsional strain
    energy of the target (1/2 k11 theta_cr^2 theta_d^2 [J] on `LumpedMirror`,
    sum Lambda_i p_i^2 in the ROM's units (5.26) on `GalerkinMirror`) that relative
    residual energies are measured against. `theta_cr` [rad] gives `theta_rad`."""

    voltage: Array
    theta: Array
    u: Array
    x: Array
    energy_scale: Array
    theta_cr: Array

    @property
    def theta_rad(self):
        """Target tilt [rad]."""
        return self.theta_cr * self.theta

    @property
    def theta_deg(self):
        """Target tilt [degrees]."""
        return self.theta_rad * (180.0 / math.pi)

    def __repr__(self):
        return _repr(self, ("voltage", "theta", "u", "energy_scale"))


class Response(eqx.Module):
    """Simulated response of a mirror model to a piecewise-constant voltage command.

    Nondimensional fields at each saved time: `t` (units of T), `theta`, `u` (the mirror
    tilt and deflection, (6.15) on the ROM), `theta_dot`, `u_dot` (their rates, per unit
    t), `voltage` [V]; `collapsed`: the mirror touched down (pull-in) or the solver gave
    up, the trajectory is valid up to its last finite point. `time_scale` T [s],
    `theta_cr` [rad] and `gap` [m] convert: `t_s`, `t_us`, `theta_rad`, `theta_deg`,
    `u_m`.
    """

    t: Array
    theta: Array
    u: Array
    theta_dot: Array
    u_dot: Array
    voltage: Array
    collapsed: Array
    time_scale: Array
    theta_cr: Array
    gap: Array

    @property
    def t_s(self):
        """Saved times [s]."""
        return self.t * self.time_scale

    @property
    def t_us(self):
        """Saved times [us]."""
        return self.t_s * 1e6

    @property
    def theta_rad(self):
        """Mirror tilt [rad]."""
        return self.theta * self.theta_cr

    @property
    def theta_deg(self):
        """Mirror tilt [degrees]."""
        return self.theta_rad * (180.0 / math.pi)

    @property
    def u_m(self):
        """Mirror deflection [m]."""
        return self.u * self.gap

    def __repr__(self):
        try:
            t = np.asarray(self.t_us)
            th = np.asarray(self.theta)
            fin = np.isfinite(th)
            return (f"Response({t.size} points, t {t[0]:.4g}..{t[-1]:.4g} us, theta "
                    f"{np.min(th[fin]) if fin.any() else np.nan:.4g}.."
                    f"{np.max(th[fin]) if fin.any() else np.nan:.4g}, "
                    f"collapsed={bool(np.asarray(self.collapsed))})")
        except Exception:  # noqa: BLE001 (traced)
            return eqx.Module.__repr__(self)


class Metrics(eqx.Module):
    """Response metrics of a switching manoeuvre from theta_0 to theta_d.

    - `overshoot`: M_p = max excursion beyond theta_d over |theta_d - theta_0| [%]
      (inf when the mirror pulls in).
    - `settling_time`: first time after which |theta - theta_d| <= band |theta_d - theta_0|
      [nondim., units of T]; `settling_time_s` [s], `settling_time_us` [us]; `band` the
      band (fraction of the step).
    - `residual_amplitude`: max |theta - theta_d| after the last switch [1, nondim.];
      `residual_amplitude_rad` [rad].
    - `residual_energy`: vibration energy left at the last switch (the model's energy
      units, [J] on `LumpedMirror`; see `residual_energy`); `collapsed`: pulled in.
    """

    overshoot: float
    settling_time: float
    settling_time_s: float
    band: float
    residual_amplitude: float
    residual_energy: float
    collapsed: bool
    theta_cr: float = float("nan")

    @property
    def settling_time_us(self) -> float:
        return self.settling_time_s * 1e6

    @property
    def residual_amplitude_rad(self) -> float:
        return self.residual_amplitude * self.theta_cr

    def __repr__(self):
        return _repr(self, ("overshoot", "settling_time_us", "residual_amplitude",
                            "residual_energy", "collapsed"))


class ShapedCommand(eqx.Module):
    """A shaped voltage command (Fig. 10.1) and its simulated performance.

    - `voltages` [V]: the levels, V_1 then V_2.
    - `times`: switching times, nondimensional (units of T): times[0] = 0 (V_1 applied),
      times[1] = t_p the switch to V_2; `times_s` [s], `times_us` [us].
    - `v1_history` [V]: V_1 per iteration (Fig. 10.3c); `tp_history` t_p per iteration
      (units of T); `el_history` [J] damping loss per iteration.
    - `theta_d`, `u_d`: target tilt and its static deflection; `theta_0`, `u_0` start
      (nondimensional; `theta_d_rad`, `theta_d_deg` in SI).
    - `method`, `quality_factor` (Q_torsion, Q_bending); `converged`, `iterations`.
    - `metrics`: `Metrics` of the lumped-model simulation of the shaped command;
      `unshaped`: the same for the single step to V_2 (None without ``simulate``).
    """

    voltages: np.ndarray
    times: np.ndarray
    times_s: np.ndarray
    v1_history: np.ndarray
    tp_history: np.ndarray
    el_history: np.ndarray
    theta_d: float
    u_d: float
    theta_0: float
    u_0: float
    method: str
    quality_factor: object
    converged: bool
    iterations: int
    metrics: Metrics | None
    unshaped: Metrics | None
    theta_cr: float = float("nan")

    @property
    def times_us(self) -> np.ndarray:
        """Switching times [us]."""
        return np.asarray(self.times_s) * 1e6

    @property
    def theta_d_rad(self) -> float:
        return self.theta_d * self.theta_cr

    @property
    def theta_d_deg(self) -> float:
        return math.degrees(self.theta_d_rad)

    def __repr__(self):
        return _repr(self, ("voltages", "times_us", "theta_d", "method", "iterations",
                            "converged", "metrics", "unshaped"))


class OptimizedCommand(eqx.Module):
    """An N-step command optimized through the simulation (`optimize_command`).

    `voltages` [V] (N levels, the last holds theta_d statically on the model used),
    `times` (N, nondim.; times[0] = 0), `times_s` [s], `times_us` [us], `history`
    (objective per step), `residual_energy` at the last switch (nominal parameters; the
    model's energy units: [J] for `LumpedMirror`, the ROM's nondimensional units (5.26)
    for `GalerkinMirror`), `residual_relative` the same over the target's
    `Target.energy_scale`, `v_max` [V] the peak bound, `robust`, `model` (a description
    of the model used), `iterations`, `best_iteration`, `gradient_check`: with
    ``check_gradient=True``, (kind, slot, AD, FD, rel. error) per optimization variable
    at the start.
    """

    voltages: np.ndarray
    times: np.ndarray
    times_s: np.ndarray
    history: np.ndarray
    residual_energy: float
    v_max: float
    robust: bool
    model: str
    residual_relative: float
    gradient_check: list | None
    iterations: int
    best_iteration: int

    @property
    def times_us(self) -> np.ndarray:
        """Switching times [us]."""
        return np.asarray(self.times_s) * 1e6

    def __repr__(self):
        return _repr(self, ("voltages", "times_us", "residual_energy", "residual_relative",
                            "v_max", "robust", "model", "iterations"))


class Robustness(eqx.Module):
    """Residual energy of one command over a grid of perturbed parameters (`robustness`):
    `thickness_factors`, `gap_factors` (relative changes of the beam thickness and the
    gap, each (n*n,)), `energies` (n*n,) in the model's energy units (divide by
    `Target.energy_scale` for relative values); `worst`, `mean`."""

    thickness_factors: np.ndarray
    gap_factors: np.ndarray
    energies: np.ndarray

    @property
    def worst(self) -> float:
        return float(np.max(self.energies))

    @property
    def mean(self) -> float:
        return float(np.mean(self.energies))

    def __repr__(self):
        return _repr(self, ("worst", "mean", "energies"))
