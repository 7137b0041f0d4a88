"""Long-time integration of the forced lumped mirror (7.8): one simulation, vmapped
steady-state amplitudes over many frequencies, and a quasi-static V_ac sweep."""

from typing import Literal

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._progress import Progress, check_progress
from ...numerics import require_x64
from ...numerics._x64 import concrete_values
from ...numerics._periodic import flow
from .._lumped import LumpedMirror
from .results import QuasiStaticSweep, SteadyAmplitudes
from .checks import _check_integration, _check_q, _check_voltages, _lumped, _prepared
from .taylor import _gammas


def _vf_forced(t, y, args):
    mirror, v_dc, v_ac, omega = args
    v = v_dc + v_ac * jnp.cos(omega * t)
    return jnp.concatenate([y[2:], mirror.acceleration(y[:2], y[2:], v)])


# ------------------------------------------------------------------ long-time integration
@eqx.filter_jit
def _simulate_core(mirror, v_dc, v_ac, omega, y0, t_end, num_steps, ts):
    return flow(_vf_forced, y0, 0.0, t_end, (mirror, v_dc, v_ac, omega),
                num_steps=num_steps, saveat=diffrax.SaveAt(ts=ts))


class ForcedTrajectory(tuple):
    """Result of `simulate`: the pair ``(ts, ys)`` (it unpacks as before), ts [T] and
    ys (len(ts), 4) = (theta, u, theta', u') in model units, with SI accessors from the
    model: `time_s` [s], `theta_rad`, `u_m`, `theta_rate_rad_s`, `u_rate_m_s`."""

    def __new__(cls, ts, ys, time_scale, theta_cr, gap):
        self = super().__new__(cls, (ts, ys))
        self._units = (float(time_scale), float(theta_cr), float(gap))
        return self

    @property
    def ts(self) -> np.ndarray:
        """Sample times in model units T."""
        return self[0]

    @property
    def ys(self) -> np.ndarray:
        """States (theta, u, theta', u') in model units, (len(ts), 4)."""
        return self[1]

    @property
    def time_scale(self) -> float:
        """T [s]."""
        return self._units[0]

    @property
    def time_s(self) -> np.ndarray:
        """Sample times [s]."""
        return self._units[0] * self[0]

    @property
    def theta_rad(self) -> np.ndarray:
        """Mirror tilt theta_cr theta [rad]."""
        return self._units[1] * self[1][:, 0]

    @property
    def u_m(self) -> np.ndarray:
        """Mirror deflection d u [m]."""
        return self._units[2] * self[1][:, 1]

    @property
    def theta_rate_rad_s(self) -> np.ndarray:
        """Tilt rate [rad/s]."""
        return self._units[1] / self._units[0] * self[1][:, 2]

    @property
    def u_rate_m_s(self) -> np.ndarray:
        """Deflection rate [m/s]."""
        return self._units[2] / self._units[0] * self[1][:, 3]

    def __repr__(self):
        ts = self[0]
        th = self.theta_rad
        span = (f"t = {ts[0]:.6g} .. {ts[-1]:.6g} T = {self.time_s[0]:.4g} .. "
                f"{self.time_s[-1]:.4g} s") if len(ts) else "no samples"
        tilt = f", tilt {th.min():.4g} .. {th.max():.4g} rad" if len(ts) else ""
        return f"ForcedTrajectory({len(ts)} samples, {span}{tilt})"


def simulate(model: LumpedMirror, v_dc, v_ac, omega, *, t_end, y0=None,
             steps_per_period: int = 64, ts=None) -> ForcedTrajectory:
    """Long-time integration of the lumped mirror ``model`` (7.8) (a `LumpedMirror`; its
    damping and electrostatics are used as they are) under V = V_dc + V_ac cos(omega t)
    [V] (t in units of T = ``params.time_scale``, ``omega`` in 1/T), from the static
    equilibrium at rest unless ``y0`` is given; diffrax Tsit5 with ``steps_per_period``
    equal steps per forcing period. Returns a `ForcedTrajectory`: the pair (ts, ys), ys
    (len(ts), 4) = (theta, u, theta', u') in model units, with ``time_s``,
    ``theta_rad`` ... in SI."""
    require_x64("mirror.simulate")
    mirror = _prepared(_lumped(model, "mirror.simulate"))
    _check_integration(omega=omega, t_end=t_end, steps_per_period=steps_per_period)
    x_s = _check_voltages(mirror, v_dc, v_ac)
    if y0 is None:
        y0 = jnp.concatenate([x_s, jnp.zeros(2)])
    omega = float(omega)
    n = int(np.ceil(float(t_end) * omega / (2 * np.pi) * steps_per_period))
    ts = jnp.linspace(0.0, t_end, 2001) if ts is None else jnp.asarray(ts)
    ys = _simulate_core(mirror, jnp.asarray(float(v_dc)), jnp.asarray(float(v_ac)),
                        jnp.asarray(omega), jnp.asarray(y0, dtype=float),
                        jnp.asarray(float(t_end)), n, ts)
    p = mirror.params
    return ForcedTrajectory(np.asarray(ts), np.asarray(ys), p.time_scale, p.theta_cr, p.gap)


_H_SERIES_RADIUS = 0.05
_H_TERMS = 12  # 0.05**12 < 3e-16: the truncated series is exact to rounding


def _h_and_slope(x):
    """h(x) = -log(1 - x)/x and h'(x) = [x/(1 - x) + log(1 - x)]/x^2, both written out.

    Hand-written (no library provides it) because it is the inner loop of the vmapped
    long-time integration: one log and a few divisions instead of autodiff through the
    10-node quadrature of `electrostatics._h` (3.5x fewer operations per right-hand side,
    measured). Near 0 the quotients cancel (relative error ~ eps/x^2), so for
    |x| < 0.05 the Taylor series h = sum x^k/(k+1), h' = sum k x^(k-1)/(k+1) is summed by
    Horner's rule (unrolled: no loop primitive). Tested against autodiff of
    `electrostatics.capacitance_function`."""
    small = jnp.abs(x) < _H_SERIES_RADIUS
    xs = jnp.where(small, x, 0.0)
    h_ser, d_ser = 0.0, 0.0
    for k in range(_H_TERMS, 0, -1):
        h_ser = h_ser * xs + 1.0 / (k + 1)
        d_ser = d_ser * xs + k / (k + 1.0)
    h_ser = h_ser * xs + 1.0
    xl = jnp.where(small, 0.5, x)
    lg = jnp.log1p(-xl)
    h = -lg / xl
    d = (xl / (1.0 - xl) + lg) / (xl * xl)
    return jnp.where(small, h_ser, h), jnp.where(small, d_ser, d)


def _grad_c_small_angle(theta, u, alpha, beta):
    """(dc/dtheta, dc/du) of the small-angle capacitance (5.11),
    c = (1/s) G(z), s = 1 - u, z = theta/s, G(z) = beta h(beta z) - alpha h(alpha z):
    dc/dtheta = G'(z)/s^2, dc/du = [G(z) + z G'(z)]/s^2, G' = beta^2 h'(beta z) -
    alpha^2 h'(alpha z)."""
    s = 1.0 - u
    z = theta / s
    hb, db = _h_and_slope(beta * z)
    ha, da = _h_and_slope(alpha * z)
    g = beta * hb - alpha * ha
    gp = beta**2 * db - alpha**2 * da
    return jnp.stack([gp, g + z * gp]) / s**2


def _vf_forced_fast(t, y, args):
    """(7.8) written directly on the capacitance gradient, Gamma_i V^2 grad c + gravity
    (the same function as `LumpedMirror.forcing`, tested), with the gradient in closed
    form (`_grad_c_small_angle`) and without the dimensional moment/force round trip:
    fewer operations per right-hand-side evaluation, which is what vmapped long-time
    integration spends its time on."""
    mirror, v_dc, v_ac, omega = args
    p = mirror.params
    v = v_dc + v_ac * jnp.cos(omega * t)
    g = _gammas(p)
    dc = _grad_c_small_angle(y[0], y[1], p.alpha, p.beta)
    f = g * v**2 * dc + jnp.stack([0.0, p.mirror_mass * p.gravity / p.gap])
    acc = (f - mirror.damping * y[2:] - mirror.stiffness * y[:2]) / mirror.mass
    return jnp.concatenate([y[2:], acc])


_SOLVERS = {"tsit5": diffrax.Tsit5, "dopri8": diffrax.Dopri8}


def _steady_amplitude_one(mirror, v_dc, v_ac, omega, y0, n_periods, steps_per_period,
                          n_sample, solver="tsit5"):
    period = 2.0 * jnp.pi / omega
    t_end = n_periods * period
    ts = t_end - period + period * jnp.arange(n_sample) / n_sample
    # the closed-form gradient is of the small-angle capacitance (5.11) only
    vf = _vf_forced_fast if mirror.electrostatics == "small-angle" else _vf_forced
    ys = flow(vf, y0, 0.0, t_end, (mirror, v_dc, v_ac, omega),
              num_steps=n_periods * steps_per_period, saveat=diffrax.SaveAt(ts=ts),
              solver=_SOLVERS[solver]())
    th = ys[:, 0]
    Y = jnp.mean(th * jnp.exp(-1j * omega * ts))
    return 2.0 * jnp.abs(Y), 0.5 * (jnp.max(th) - jnp.min(th))


@eqx.filter_jit
def _steady_sweep(mirror, v_dc, v_ac, omegas, y0, n_periods, steps_per_period, n_sample,
                  chunk=None, mesh=None, solver="tsit5"):
    from ...numerics import sweep

    return sweep(lambda w: _steady_amplitude_one(mirror, v_dc, v_ac, w, y0, n_periods,
                                                 steps_per_period, n_sample, solver),
                 omegas,
                 chunk=chunk, mesh=mesh)


def steady_state_amplitudes(model: LumpedMirror, v_dc, v_ac, omegas, *,
                            n_periods: int = 400, steps_per_period: int = 64,
                            n_sample: int = 64, chunk: int | None = None, mesh=None,
                            solver: Literal["tsit5", "dopri8"] = "tsit5", progress=False):
    """Steady amplitude of theta after ``n_periods`` forcing periods of the lumped
    ``model`` (a `LumpedMirror` with finite quality factors) under V = V_dc + V_ac
    cos(omega t) [V], for every excitation
    frequency in ``omegas`` [1/T] at once (vmapped diffrax through `numerics.sweep`),
    each from the static equilibrium at rest, with ``steps_per_period`` equal steps of
    ``solver`` (diffrax Tsit5, 5th order, or Dopri8, 8th order: for the same accuracy
    Dopri8 needs about a third of the steps). Returns (first-harmonic amplitude,
    half peak-to-peak) of theta over the last period, arrays like ``omegas``, in units
    of theta_cr, as a `SteadyAmplitudes` (it unpacks as that pair) with the same in SI:
    `SteadyAmplitudes.first_harmonic_rad`, `half_peak_to_peak_rad` [rad] and the
    excitation `frequency_hz`.
    ``chunk`` bounds memory; ``mesh`` (a `jax.sharding.Mesh`, e.g.
    `jaxshape.numerics.batch_mesh()`) shards the batch over devices and hosts
    (`numerics.sweep`); the numbers do not depend on it.

    ``progress``: ``True`` (a tqdm bar) or a callable ``progress(done, total, message)``
    counting frequencies: the batch is then run in blocks of ``chunk`` frequencies (a
    tenth of them without ``chunk``), one compiled block reused; equal to the one-batch
    result to rounding (a lane does not depend on the others)."""
    require_x64("mirror.steady_state_amplitudes")
    where = "mirror.steady_state_amplitudes"
    check_progress(progress, where)
    mirror = _prepared(_lumped(model, where))
    if solver not in _SOLVERS:
        raise ValueError(f"solver = {solver!r}: valid values are {tuple(_SOLVERS)}")
    _check_q(mirror, where)
    _check_integration(n_periods=n_periods, steps_per_period=steps_per_period,
                       n_sample=n_sample, chunk=chunk)
    om_c = concrete_values(omegas)
    if om_c is not None and not np.all((om_c > 0) & (om_c < np.inf)):
        raise ValueError(f"omegas = {omegas!r} is invalid: each must be finite and > 0 "
                         "(1/T)")
    x_s = _check_voltages(mirror, v_dc, v_ac)
    y0 = jnp.concatenate([x_s, jnp.zeros(2)])
    vdc, vac = jnp.asarray(float(v_dc)), jnp.asarray(float(v_ac))
    om = jnp.asarray(omegas, dtype=float)
    with Progress(progress, int(om.size), desc=where) as bar:
        if not bar.active or mesh is not None or om.ndim != 1:
            a1, pp = _steady_sweep(mirror, vdc, vac, om, y0, n_periods, steps_per_period,
                                   n_sample, chunk, mesh, solver)
            bar.update(int(om.size))
            return SteadyAmplitudes(a1, pp, om, mirror.params.time_scale,
                                    mirror.params.theta_cr)
        block = chunk or max(1, -(-int(om.size) // 10))
        parts = []
        for i in range(0, int(om.size), block):
            part = om[i:i + block]
            k = int(part.shape[0])
            if k < block:  # pad the last block: the compiled block is reused
                part = jnp.concatenate([part, jnp.full(block - k, part[-1])])
            a, p = _steady_sweep(mirror, vdc, vac, part, y0, n_periods, steps_per_period,
                                 n_sample, None, None, solver)
            parts.append((np.asarray(a)[:k], np.asarray(p)[:k]))
            bar.update(k, f"omega = {float(om[i + k - 1]):.5g} /T")
    return SteadyAmplitudes(np.concatenate([a for a, _ in parts]),
                            np.concatenate([p for _, p in parts]), om,
                            mirror.params.time_scale, mirror.params.theta_cr)


@eqx.filter_jit
def _quasi_static_core(mirror, v_dc, omega, vacs, y0, n_periods, steps_per_period,
                       n_sample, carry_out=False):
    period = 2.0 * jnp.pi / omega

    def step(y, vac):
        t_end = n_periods * period
        ts = t_end - period + period * jnp.arange(n_sample) / n_sample
        ys = flow(_vf_forced, y, 0.0, t_end, (mirror, v_dc, vac, omega),
                  num_steps=n_periods * steps_per_period,
                  saveat=diffrax.SaveAt(ts=jnp.concatenate([ts, t_end[None]])))
        th = ys[:-1, 0]
        amp = 2.0 * jnp.abs(jnp.mean(th * jnp.exp(-1j * omega * ts)))
        # t_end is a whole number of periods: the phase of the forcing restarts at 0.
        return ys[-1], amp

    y_end, amps = jax.lax.scan(step, y0, vacs)
    return (y_end, amps) if carry_out else amps


def quasi_static_sweep(model: LumpedMirror, v_dc, omega, v_acs, *, n_periods: int = 150,
                       steps_per_period: int = 64, n_sample: int = 64, y0=None,
                       progress=False):
    """Slow sweep of V_ac through ``v_acs`` [V] at the fixed frequency ``omega`` [1/T]
    and V_dc = ``v_dc`` [V] on the lumped ``model`` (a `LumpedMirror` with finite quality
    factors), as an experiment would: at each V_ac integrate (7.8) ``n_periods`` forcing periods
    starting from the final state of the previous V_ac (`jax.lax.scan` of diffrax solves).
    Returns the first-harmonic theta amplitude at the end of each step; a jump between
    consecutive steps is a saddle-node of the response (Fig 8.4). A `QuasiStaticSweep`:
    ``amplitude`` in units of theta_cr, `QuasiStaticSweep.amplitude_rad` [rad], the
    ``v_ac`` steps [V] and the excitation `frequency_hz`; it behaves as the array
    ``amplitude`` (``np.asarray``, indexing, ``len``).

    ``progress``: ``True`` (a tqdm bar) or a callable ``progress(done, total, message)``
    counting V_ac steps: the scan then runs in blocks of a tenth of the steps, each
    starting from the state the previous block ended in."""
    require_x64("mirror.quasi_static_sweep")
    where = "mirror.quasi_static_sweep"
    check_progress(progress, where)
    mirror = _prepared(_lumped(model, where))
    _check_q(mirror, where)
    _check_integration(omega=omega, n_periods=n_periods, steps_per_period=steps_per_period,
                       n_sample=n_sample)
    v_acs = np.asarray(v_acs, dtype=float)
    if v_acs.ndim != 1 or v_acs.size < 1 or not np.all((v_acs >= 0) & (v_acs < np.inf)):
        raise ValueError(f"v_acs = {v_acs!r} is invalid: a non-empty 1-D array of finite "
                         "amplitudes >= 0 V")
    x_s = _check_voltages(mirror, v_dc, float(np.max(v_acs)))
    y0 = jnp.concatenate([x_s, jnp.zeros(2)]) if y0 is None else jnp.asarray(y0)
    vdc, om = jnp.asarray(float(v_dc)), jnp.asarray(float(omega))
    n = v_acs.size
    with Progress(progress, n, desc=where) as bar:
        if not bar.active:
            return _sweep_result(v_acs, _quasi_static_core(
                mirror, vdc, om, jnp.asarray(v_acs), y0, n_periods, steps_per_period,
                n_sample), omega, mirror)
        block = max(1, -(-n // 10))
        out, y = [], y0
        for i in range(0, n, block):
            part = v_acs[i:i + block]
            k = part.size
            if k < block:  # padded last block (its final state is not used)
                part = np.concatenate([part, np.full(block - k, part[-1])])
            y, amps = _quasi_static_core(mirror, vdc, om, jnp.asarray(part), y, n_periods,
                                         steps_per_period, n_sample, carry_out=True)
            out.append(np.asarray(amps)[:k])
            bar.update(k, f"V_ac = {v_acs[i + k - 1]:.4g} V")
    return _sweep_result(v_acs, np.concatenate(out), omega, mirror)


def _sweep_result(v_acs, amps, omega, mirror):
    p = mirror.params
    return QuasiStaticSweep(np.asarray(v_acs), np.asarray(amps), float(omega),
                            float(p.time_scale), float(p.theta_cr))

