"""Frequency response of any periodically forced oscillator: harmonic balance and shooting.

A user describes the oscillator by subclassing `AbstractForcedOscillator`:

- ``vector_field(t, y, omega)``: dy/dt of the first-order state y (n,) at time t [s]
  under forcing of angular frequency omega [rad/s] (2 pi / omega periodic in t);
- ``rest_state()``: a state of the right shape (the unforced equilibrium), the start
  of the first solve;
- ``output(y)``: the scalar whose amplitude is reported (default ``y[0]``)

(or wraps a plain function with `ForcedOscillator`). `frequency_response` then gives
the response curve amplitude vs forcing frequency, continued in omega by
pseudo-arclength (`jaxshape.numerics.continuation`), with stability, folds (located as
one extended system by `jaxshape.numerics.fold_point`) and the jumps they cause, by

- `HarmonicBalance` (first order, one harmonic): y(t) ~ c0 + a cos(omega t) +
  b sin(omega t). The Galerkin projection of y' - f onto {1, cos, sin} (computed on
  ``num_samples`` equally spaced phases: exact for polynomial nonlinearities of degree
  < num_samples - 1, alternating frequency-time otherwise) gives the slow flow
  of the coefficients (first-order averaging):

      c0' = <f>,   a' = 2 <f cos> - omega b,   b' = 2 <f sin> + omega a.

  Its zeros are the harmonic-balance solutions, its Jacobian's eigenvalues decide
  their stability (the one-harmonic Hill method), and a real eigenvalue through zero is
  a fold of the curve, where d omega / d amplitude = 0.
- `Shooting` (``num_steps`` Tsit5 steps per period): periodic orbits
  phi_T(y0) = y0, T = 2 pi / omega (`jaxshape.numerics.ShootingResidual`), stability
  from the Floquet multipliers (eigenvalues of the monodromy matrix, |mu| < 1),
  folds where a multiplier crosses +1 (refined by `fold_point` on the shooting
  residual).

The amplitude of a point is that of the first harmonic of ``output`` over one period,
(2 / N) |sum_j output(y(t_j)) exp(-i omega t_j)|.
"""

import abc
import math
from collections.abc import Callable
from typing import Any

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array

from . import RESULTS, ShootingResidual, continuation, flow, fold_point, require_x64
from ._continuation import PseudoArclength


class AbstractForcedOscillator(eqx.Module):
    """Base of a user's periodically forced oscillator (subclass it).

    Implement ``vector_field(t, y, omega)`` (first-order form, period 2 pi / omega in
    t) and ``rest_state()``; optionally ``output(y)`` (default ``y[0]``). Every
    floating-point field must be finite (checked at construction).
    """

    @abc.abstractmethod
    def vector_field(self, t, y, omega):
        """dy/dt at time t [s], state y (n,), forcing frequency omega [rad/s]."""

    @abc.abstractmethod
    def rest_state(self):
        """A state (n,) of the right shape: the unforced equilibrium."""

    def output(self, y):
        """The scalar whose amplitude the response reports (default y[0])."""
        return y[0]

    def __check_init__(self):
        for path, leaf in jax.tree_util.tree_leaves_with_path(self):
            if isinstance(leaf, (float, np.ndarray, np.number, jax.Array)) and \
                    not isinstance(leaf, jax.core.Tracer):
                v = np.asarray(leaf)
                if np.issubdtype(v.dtype, np.number) and not np.all(np.isfinite(v)):
                    name = jax.tree_util.keystr(path).lstrip(".")
                    raise ValueError(f"{type(self).__name__}.{name} = {v.tolist()!r}: every "
                                     "parameter of an oscillator must be finite")


class ForcedOscillator(AbstractForcedOscillator):
    """Wrap a plain function ``fn(t, y, omega, args)`` as an oscillator."""

    fn: Callable = eqx.field(static=True)
    y0: Array
    args: Any = None

    def vector_field(self, t, y, omega):
        return self.fn(t, y, omega, self.args)

    def rest_state(self):
        return self.y0


class HarmonicBalance(eqx.Module):
    """First-order (one-harmonic) harmonic balance on ``num_samples`` phases."""

    num_samples: int = eqx.field(static=True, default=32)

    def __check_init__(self):
        if not (isinstance(self.num_samples, int) and self.num_samples >= 4):
            raise ValueError(f"HarmonicBalance.num_samples = {self.num_samples!r}: must "
                             "be an integer >= 4")

    def signal(self, c, omega):
        """States y(t_j) (N, n) at the sample phases omega t_j = 2 pi j / N from the
        coefficients c = (c0, a, b) (3n,), and the times t_j [s]."""
        n = c.shape[0] // 3
        th = 2.0 * jnp.pi * jnp.arange(self.num_samples) / self.num_samples
        ys = c[None, :n] + c[None, n:2 * n] * jnp.cos(th)[:, None] + \
            c[None, 2 * n:] * jnp.sin(th)[:, None]
        return ys, th / omega

    def residual(self, c, omega, oscillator):
        """Slow flow dc/dt of the coefficients (3n,) [state units / s]: zero at a
        harmonic-balance solution; its Jacobian decides stability."""
        n = c.shape[0] // 3
        ys, ts = self.signal(c, omega)
        th = omega * ts
        fs = jax.vmap(lambda t, y: _vf(oscillator, t, y, omega, n))(ts, ys)
        f0 = jnp.mean(fs, axis=0)
        fc = 2.0 * jnp.mean(fs * jnp.cos(th)[:, None], axis=0)
        fsn = 2.0 * jnp.mean(fs * jnp.sin(th)[:, None], axis=0)
        return jnp.concatenate([f0, fc - omega * c[2 * n:], fsn + omega * c[n:2 * n]])

    def amplitude(self, c, omega, oscillator):
        ys, ts = self.signal(c, omega)
        return _first_harmonic(oscillator, ys, omega * ts)


class Shooting(eqx.Module):
    """Single shooting over one forcing period with ``num_steps`` Tsit5 steps;
    ``num_samples`` output samples for the amplitude."""

    num_steps: int = eqx.field(static=True, default=128)
    num_samples: int = eqx.field(static=True, default=32)

    def __check_init__(self):
        for name in ("num_steps", "num_samples"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 4):
                raise ValueError(f"Shooting.{name} = {v!r}: must be an integer >= 4")

    def residual(self, y0, omega, oscillator):
        """phi_T(y0) - y0, T = 2 pi / omega [state units]."""
        return _shooting(self.num_steps)(y0, omega, oscillator)

    def amplitude(self, y0, omega, oscillator):
        period = 2.0 * jnp.pi / omega
        ts = period * jnp.arange(self.num_samples) / self.num_samples
        ys = flow(_shoot_vf, y0, 0.0, period, (omega, oscillator), num_steps=self.num_steps,
                  saveat=diffrax.SaveAt(ts=ts))
        return _first_harmonic(oscillator, ys, omega * ts)


def _shoot_vf(t, y, pa):
    omega, oscillator = pa
    return oscillator.vector_field(t, y, omega)


def _shoot_period(p, args):
    return 2.0 * jnp.pi / p


def _shooting(num_steps):
    return ShootingResidual(vector_field=_shoot_vf, period=_shoot_period,
                            num_steps=num_steps)


def _vf(oscillator, t, y, omega, n):
    out = jnp.asarray(oscillator.vector_field(t, y, omega))
    if out.shape != (n,):
        raise ValueError(f"{type(oscillator).__name__}.vector_field returned shape "
                         f"{out.shape}; expected ({n},) like rest_state()")
    return out


def _first_harmonic(oscillator, ys, th):
    out = jax.vmap(oscillator.output)(ys)
    if out.shape != (ys.shape[0],):
        raise ValueError(f"{type(oscillator).__name__}.output(y) must return a scalar, "
                         f"got shape {out.shape[1:]}")
    return 2.0 * jnp.abs(jnp.mean(out * jnp.exp(-1j * th)))


class ResponseCurve(eqx.Module):
    """A frequency-response curve (points in arclength order along the branch).

    - ``frequency`` (N,) forcing frequency [rad/s]; ``amplitude`` (N,) first-harmonic
      amplitude of ``output``; ``stable`` (N,) bool; ``state`` (N, m): harmonic-balance
      coefficients (c0, a, b) or the orbit's state at t = 0;
    - ``fold_frequency``, ``fold_amplitude`` (k,) the folds [rad/s];
      ``fold_sweep`` (k,) +1 where a slow upward sweep of the frequency leaves the
      branch (a jump), -1 for a downward sweep; ``jump_amplitude`` (k,) the stable
      amplitude it lands on at that frequency (NaN if the curve has none there);
    - ``method`` ("harmonic balance" or "shooting"), ``result``, ``message``.
    """

    frequency: np.ndarray
    amplitude: np.ndarray
    stable: np.ndarray
    state: np.ndarray
    fold_frequency: np.ndarray
    fold_amplitude: np.ndarray
    fold_sweep: np.ndarray
    jump_amplitude: np.ndarray
    method: str = eqx.field(static=True)
    result: Any
    message: str = eqx.field(static=True)

    def __repr__(self):
        folds = ", ".join(f"{w:.6g} rad/s (a = {a:.4g}, {'up' if s > 0 else 'down'}-sweep "
                          f"jump to {j:.4g})" for w, a, s, j in zip(
                              self.fold_frequency, self.fold_amplitude, self.fold_sweep,
                              self.jump_amplitude))
        return (f"ResponseCurve({self.method}: {len(self.frequency)} points, omega "
                f"{self.frequency.min():.6g}..{self.frequency.max():.6g} rad/s, max "
                f"amplitude {self.amplitude.max():.6g}, folds: [{folds}]; {self.message})")


@eqx.filter_jit
def _amplitudes(method, states, omegas, oscillator):
    return jax.vmap(lambda c, w: method.amplitude(c, w, oscillator))(states, omegas)


def frequency_response(oscillator: AbstractForcedOscillator, omega_span, *,
                       method: HarmonicBalance | Shooting | None = None,
                       ds: float = 0.02, steps: int = 2000, y_scale=None,
                       throw: bool = True) -> ResponseCurve:
    """Response curve of ``oscillator`` for forcing frequencies from ``omega_span[0]``
    to ``omega_span[1]`` [rad/s], by pseudo-arclength continuation in omega.

    ``method``: `HarmonicBalance()` (default; first order, one harmonic) or `Shooting()` (periodic
    orbits and Floquet multipliers). The first point is solved by Newton at
    ``omega_span[0]`` from ``rest_state()``: start the span away from resonance. ``ds``: initial arclength step in scaled variables
    (state / ``y_scale``, omega / omega_span[0]); ``y_scale`` (n,) typical magnitudes
    of the state (default ones). Folds are located by the continuation (sign change of
    the tangent's omega-component, regula falsi on the curve) and, for harmonic
    balance, refined by `jaxshape.numerics.fold_point` on the HB residual. For
    gradients of a fold, call `fold_point` on ``method.residual`` (either method)
    from the returned fold: implicit differentiation. ``throw=True``: a
    failed continuation raises (else ``result`` says so and the partial curve is kept).
    """
    require_x64("numerics.frequency_response")
    method = HarmonicBalance() if method is None else method
    if not isinstance(oscillator, AbstractForcedOscillator):
        raise TypeError("oscillator must be an instance of a subclass of "
                        "jaxshape.numerics.AbstractForcedOscillator, got "
                        f"{type(oscillator).__name__}")
    if not isinstance(method, (HarmonicBalance, Shooting)):
        raise TypeError("method must be numerics.HarmonicBalance() or numerics.Shooting(), "
                        f"got {type(method).__name__}")
    w0, w1 = (float(w) for w in omega_span)
    if not (np.isfinite(w0) and np.isfinite(w1) and w0 > 0 and w1 > 0 and w0 != w1):
        raise ValueError(f"omega_span = {omega_span!r}: two different finite positive "
                         "frequencies [rad/s]")
    oscillator = jax.tree_util.tree_map(
        lambda v: jnp.asarray(v, float) if isinstance(v, float) else v, oscillator)
    y0 = jnp.asarray(oscillator.rest_state(), float)
    if y0.ndim != 1:
        raise ValueError(f"{type(oscillator).__name__}.rest_state() must be a 1-d state, "
                         f"got shape {y0.shape}")
    n = y0.shape[0]
    _vf(oscillator, 0.0, y0, jnp.asarray(w0), n)
    ys = jnp.ones(n) if y_scale is None else jnp.asarray(y_scale, float)
    if ys.shape != (n,) or not bool(jnp.all(ys > 0)):
        raise ValueError(f"y_scale: expected {n} positive numbers, got {y_scale!r}")
    # The first point: Newton at omega_span[0] from rest_state() (continuation's first
    # correction; start the span away from resonance, where the response is near linear).
    if isinstance(method, HarmonicBalance):
        residual = _HBResidual(method)
        x0 = jnp.concatenate([y0, jnp.zeros(2 * n)])
        scale_x, name, kind = jnp.tile(ys, 3), "harmonic balance", "equilibrium"
    else:
        residual = _shooting(method.num_steps)
        x0, scale_x, name, kind = y0, ys, "shooting", "periodic"
    scale = jnp.concatenate([scale_x, jnp.asarray([w0])])
    branch = continuation(residual, x0, w0, oscillator, stepping=PseudoArclength(ds),
                          steps=steps,
                          p_min=min(w0, w1), p_max=max(w0, w1),
                          direction=1 if w1 > w0 else -1, scale=scale, kind=kind,
                          refine_folds=False, throw=throw)
    folds = []
    for q in branch.of_kind("fold"):
        ok = False
        if kind == "equilibrium":
            # HB: refine as one extended system (cheap; quadratic convergence). Shooting
            # folds are kept as located by continuation (the tangent's omega-component
            # zero to 1e-10, omega itself to far below that): an extended shooting system
            # would cost a second-order forward pass through the flow to compile.
            fp = fold_point(residual, jnp.asarray(q.x), jnp.asarray(q.p), oscillator)
            ok = bool(fp.result == RESULTS.successful) and \
                abs(float(fp.parameter) - q.p) <= 1e-2 * abs(q.p)
        folds.append((np.asarray(fp.x) if ok else q.x, float(fp.parameter) if ok else q.p,
                      q.index))
    ws = np.asarray(branch.p)
    amps = np.asarray(_amplitudes(method, jnp.asarray(branch.x), jnp.asarray(ws),
                                  oscillator))
    fw = np.array([f[1] for f in folds])
    fa = np.asarray(_amplitudes(method, jnp.asarray(np.array([f[0] for f in folds])
                                                   .reshape(len(folds), -1)),
                                jnp.asarray(fw), oscillator)) if folds else np.zeros(0)
    sweep = np.array([1 if ws[max(f[2], 0)] < f[1] else -1 for f in folds], int)
    jumps = np.array([_landing(ws, amps, branch.stable, f[1], a)
                      for f, a in zip(folds, fa)]) if folds else np.zeros(0)
    return ResponseCurve(frequency=ws, amplitude=amps, stable=np.asarray(branch.stable),
                         state=np.asarray(branch.x), fold_frequency=fw, fold_amplitude=fa,
                         fold_sweep=sweep, jump_amplitude=jumps, method=name,
                         result=branch.result, message=branch.message)


def _landing(ws, amps, stable, w, a_fold):
    """Stable amplitude at frequency w on another part of the curve (interpolated on the
    stable segments that cross w), the one farthest from the fold's amplitude."""
    best = math.nan
    for i in range(len(ws) - 1):
        if not (stable[i] and stable[i + 1]):
            continue
        lo, hi = sorted((ws[i], ws[i + 1]))
        if lo <= w <= hi and hi > lo:
            a = amps[i] + (amps[i + 1] - amps[i]) * (w - ws[i]) / (ws[i + 1] - ws[i])
            if abs(a - a_fold) > 1e-3 * max(abs(a_fold), 1e-300) and \
                    (math.isnan(best) or abs(a - a_fold) > abs(best - a_fold)):
                best = a
    return best


class _HBResidual(eqx.Module):
    method: HarmonicBalance

    def __call__(self, c, omega, oscillator):
        return self.method.residual(c, omega, oscillator)
