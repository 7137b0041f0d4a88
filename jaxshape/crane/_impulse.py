"""The linear impulse-shaper catalogue (ZV, ZVD, ZVDD, MZV, EI, 2-hump EI, 3-hump EI), its
residual vibration and insensitivity bands. Applied to a crane by `shapers.Convolved`.

Conventions (every shaper, every function here):

- A shaper for a mode of natural frequency omega [rad/s] and damping ratio zeta is a train
  of impulses of amplitudes A_i (sum A_i = 1, all > 0) at times t_i [s] (t_1 = 0).
- Its residual vibration is the Singer-Seering ratio, a FRACTION (not a percent): the
  amplitude of the free vibration after the last impulse t_N over that of a single unit
  impulse applied at t_N (the unshaped command delayed to end with the shaper), both
  observed at the same time,

      V(omega, zeta) = e^{-zeta omega t_N} | sum_i A_i e^{zeta omega t_i} e^{i omega_d t_i} |,
      omega_d = omega sqrt(1 - zeta^2).

  The same formula and the same zeta are used for every shaper (the EI family included).
  (Against an unshaped impulse at t = 0 the ratio would be e^{zeta omega t_N} times larger:
  that one credits the shaper with the decay during its own delay.)
- Bad options raise a `ValueError` naming the argument and its valid range when the value
  is concrete, and through `equinox.error_if` when it is traced (jit / vmap / grad).
"""

import abc
import functools
import math
from typing import ClassVar

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics import RESULTS, newton_solve, require_x64
from ..numerics._x64 import concrete_values
from ._impulse_checks import _check, _check_omega, _check_zeta, _f


# ============================================================== linear catalogue
class AbstractImpulseShaper(eqx.Module):
    """A linear impulse-sequence shaper: ``impulses(omega, zeta) -> (A, t)`` with
    sum A = 1 (unity gain), all A > 0, t_0 = 0 [s], for a mode of natural frequency
    omega [rad/s] (finite, > 0) and damping ratio zeta (``0 <= zeta <= max_damping``).
    Residual vibration: `residual_vibration` (a fraction of the unshaped residual)."""

    name: ClassVar[str] = ""
    max_damping: ClassVar[float] = 1.0  # zeta < 1 (exclusive) for the closed forms

    @abc.abstractmethod
    def impulses(self, omega: ArrayLike, zeta: ArrayLike = 0.0) -> tuple[Array, Array]:
        ...


def _damped(shaper, omega, zeta):
    omega = _check_omega(omega, f"{shaper.name}.impulses")
    zeta = _check_zeta(zeta, f"{shaper.name}.impulses")
    wd = omega * jnp.sqrt(1 - zeta**2)
    K = jnp.exp(-zeta * jnp.pi / jnp.sqrt(1 - zeta**2))
    return omega, zeta, wd, K


class ZV(AbstractImpulseShaper):
    """Zero vibration (Smith's posicast; Singer & Seering 1990): A = (1, K)/(1+K),
    t = (0, T_d/2), K = exp(-zeta pi / sqrt(1 - zeta^2)), T_d = 2 pi / omega_d [s]."""

    name: ClassVar[str] = "ZV"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(self, omega, zeta)
        Td = 2 * jnp.pi / wd
        A = jnp.stack([1.0 + 0 * K, K]) / (1 + K)
        return A, jnp.stack([0 * Td, Td / 2])


class ZVD(AbstractImpulseShaper):
    """Zero vibration and derivative (Singer & Seering 1990): A = (1, 2K, K^2)/(1+K)^2,
    t = (0, T_d/2, T_d)."""

    name: ClassVar[str] = "ZVD"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(self, omega, zeta)
        Td = 2 * jnp.pi / wd
        A = jnp.stack([1.0 + 0 * K, 2 * K, K**2]) / (1 + K) ** 2
        return A, jnp.stack([0 * Td, Td / 2, Td])


class ZVDD(AbstractImpulseShaper):
    """ZVDD (second derivative also zero): A = (1, 3K, 3K^2, K^3)/(1+K)^3,
    t = (0, T_d/2, T_d, 3T_d/2)."""

    name: ClassVar[str] = "ZVDD"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(self, omega, zeta)
        Td = 2 * jnp.pi / wd
        A = jnp.stack([1.0 + 0 * K, 3 * K, 3 * K**2, K**3]) / (1 + K) ** 3
        return A, jnp.stack([0 * Td, Td / 2, Td, 1.5 * Td])


class MZV(AbstractImpulseShaper):
    """Modified zero-vibration shaper: three impulses spaced by 3 T_d / 8 (phase 3 pi / 4).

    Zero vibration for three impulses (A_1, A_2 K, A_3 K^2) e^{i k 3pi/4} requires
    A_2 = -2 A_1 cos(3 pi / 4) = sqrt(2) A_1 (A_3 = A_1), so undamped
    A = (1 - 1/sqrt 2, sqrt 2 - 1, 1 - 1/sqrt 2): a duration of 0.75 T between ZV (0.5 T)
    and ZVD (T). (The form used e.g. by Klipper's input shapers; derived here.) Damping
    enters through K = exp(-zeta omega 3 T_d / 8) per spacing.
    """

    name: ClassVar[str] = "MZV"

    def impulses(self, omega, zeta=0.0):
        omega, zeta, wd, _ = _damped(self, omega, zeta)
        Td = 2 * jnp.pi / wd
        dt = 0.375 * Td
        K = jnp.exp(-zeta * omega * dt)
        A = jnp.stack([1.0 + 0 * K, jnp.sqrt(2.0) * K, K**2])
        return A / jnp.sum(A), jnp.stack([0 * Td, dt, 2 * dt])


# ============================================================== the EI family
class EIDesign(eqx.Module):
    """One solved extra-insensitive design, in units of the design frequency.

    - `amplitudes` (n,): A_i [1], sum 1.
    - `times_per_period` (n,): t_i / T [1] with T = 2 pi / omega the UNDAMPED period of the
      design frequency (``impulses`` returns t_i = times_per_period * T [s]).
    - `zero_ratios`: omega / omega_design [1] where the residual vibration is exactly zero.
    - `hump_ratios`: omega / omega_design [1] of the humps, where it equals `tolerance`
      with zero slope.
    - `solved_zeta`: how far the continuation from the undamped closed form got (equal to
      `zeta` on success; on failure the largest damping ratio it solved).
    - `result`: a `RESULTS` code (successful, or why not).
    """

    name: str = eqx.field(static=True)
    tolerance: Array
    zeta: Array
    amplitudes: Array
    times_per_period: Array
    zero_ratios: Array
    hump_ratios: Array
    solved_zeta: Array
    result: RESULTS

    def __repr__(self) -> str:
        try:
            f = lambda a: "(" + ", ".join(f"{x:.6g}" for x in np.atleast_1d(np.asarray(a))) + ")"
            return (f"EIDesign({self.name}, tolerance={float(self.tolerance):.4g}, "
                    f"zeta={float(self.zeta):.4g}, amplitudes={f(self.amplitudes)}, "
                    f"times_per_period={f(self.times_per_period)}, "
                    f"zero_ratios={f(self.zero_ratios)}, hump_ratios={f(self.hump_ratios)}, "
                    f"result={RESULTS[self.result]!r})")
        except (TypeError, ValueError, IndexError, jax.errors.JAXTypeError):  # traced
            return eqx.Module.__repr__(self)


# The constraint system of a design, for omega_design = 1 (nondimensional time tau = omega t,
# frequency ratio r = omega / omega_design). With
#     S(r) = sum_i A_i e^{zeta r (tau_i - tau_N)} e^{i r sqrt(1 - zeta^2) tau_i},  V(r) = |S(r)|,
# a "zero" at r is Re S = Im S = 0 (two equations), a "hump" at r is V(r)^2 = V_tol^2 and
# d V^2 / dr = 0 (two equations); "design" features sit at r = 1, the others at unknown r.
# Unknowns: A_1..A_n, tau_2..tau_n and the free ratios; equations: sum A = 1 and the
# features. Counting: EI 7 x 7, 2-hump 11 x 11, 3-hump 15 x 15.
def _unpack(y, n):
    return y[:n], jnp.concatenate([jnp.zeros(1), y[n:2 * n - 1]]), y[2 * n - 1:]


def _S(A, tau, r, zeta):
    amp = A * jnp.exp(zeta * r * (tau - tau[-1]))
    ph = r * jnp.sqrt(1 - zeta**2) * tau
    return jnp.sum(amp * jnp.cos(ph)), jnp.sum(amp * jnp.sin(ph))


def _ratios(y, spec):
    n, features = spec
    free = iter(range(2 * n - 1, len(features) - sum(d for _, d in features) + 2 * n - 1))
    return [jnp.ones((), y.dtype) if d else y[next(free)] for _, d in features]


def _system(y, args, spec):
    zeta, V = args
    n, features = spec
    A, tau, _ = _unpack(y, n)
    eqs = [jnp.sum(A) - 1]
    for (kind, _), r in zip(features, _ratios(y, spec)):
        if kind == "zero":
            eqs += list(_S(A, tau, r, zeta))
        else:
            v2 = lambda rr: sum(c**2 for c in _S(A, tau, rr, zeta))
            val, slope = jax.jvp(v2, (r,), (jnp.ones_like(r),))
            eqs += [(val - V**2) / (2 * V), slope / (2 * V)]  # ~ V - V_tol, dV/dr
    return jnp.stack(eqs)


def _structure_ok(y, spec):
    n, _ = spec
    A, tau, _ = _unpack(y, n)
    r = jnp.stack(_ratios(y, spec))
    return (jnp.all(jnp.isfinite(y)) & jnp.all(A > 0) & jnp.all(jnp.diff(tau) > 0)
            & jnp.all(r > 0) & jnp.all(jnp.diff(r) > 0))


_H_MAX, _H_MIN, _MAX_TRIES = 0.05, 1e-4, 200


@functools.partial(jax.jit, static_argnums=0)
def _solve(spec, zeta, V, y0):
    """Natural-parameter continuation in zeta from the undamped closed form y0 (dense
    Newton at each step, `newton_solve(residual_first=True)`; the step doubles after a
    success up to 0.05 and halves after a failure down to min(1e-4, zeta / 16)), then one
    Newton solve at zeta itself from the continued point: its implicit adjoint (optimistix
    implicit_jvp)
    gives the gradients with respect to zeta and the tolerance (the loop carries none)."""
    fn = functools.partial(_system, spec=spec)
    zs, Vs = jax.lax.stop_gradient(zeta), jax.lax.stop_gradient(V)

    def body(c):
        z, h, y, k = c
        zt = jnp.minimum(z + h, zs)
        yt, res = newton_solve(fn, y, (zt, Vs), max_steps=30, residual_first=True)
        good = (res == RESULTS.successful) & _structure_ok(yt, spec)
        return (jnp.where(good, zt, z), jnp.where(good, jnp.minimum(2 * h, _H_MAX), h / 2),
                jnp.where(good, yt, y), k + 1)

    h_min = jnp.minimum(_H_MIN, zs / 16)  # a tiny zeta is one tiny step, not "too small"

    def cond(c):
        z, h, _, k = c
        return (z < zs) & (h >= h_min) & (k < _MAX_TRIES)

    z, _, y, _ = jax.lax.while_loop(
        cond, body, (jnp.zeros_like(zs), jnp.minimum(_H_MAX, zs), jax.lax.stop_gradient(y0), 0))
    y, res = newton_solve(fn, y, (zeta, V), max_steps=8, residual_first=True)
    ok = (res == RESULTS.successful) & (z >= zs) & _structure_ok(y, spec)
    result = RESULTS.where(ok, RESULTS.successful, RESULTS.nonlinear_divergence)
    return y, z, result


class _ExtraInsensitive(AbstractImpulseShaper):
    """Shared machinery of the EI family: see `EI`."""

    tolerance: float = 0.05
    max_damping: ClassVar[float] = 0.5
    tolerance_range: ClassVar[tuple[float, float]] = (1e-3, 0.25)
    # features in increasing frequency: (kind, at the design frequency?)
    _features: ClassVar[tuple[tuple[str, bool], ...]] = ()
    _n: ClassVar[int] = 0

    def __check_init__(self):
        lo, hi = self.tolerance_range
        v = concrete_values(self.tolerance)
        real = v is None or v.dtype.kind in "iuf"  # a str or bool: TypeError, not a ufunc's
        if not real or v is not None and not (np.size(v) == 1 and np.isfinite(v)
                                              and lo <= v <= hi):
            raise (ValueError if real else TypeError)(
                f"{self.name}: tolerance = {v!r} is invalid: must be a residual "
                f"vibration fraction with {lo:g} <= tolerance <= {hi:g} (e.g. 0.05 for 5 %)")

    def _tol(self):
        lo, hi = self.tolerance_range
        return _check(self.tolerance, "tolerance", lambda v: (v >= lo) & (v <= hi),
                      f"{lo:g} <= tolerance <= {hi:g}", self.name)

    @abc.abstractmethod
    def _undamped(self, V) -> tuple[Array, Array, Array]:
        """Closed form (A, tau_2..tau_n, free ratios) at zeta = 0 (jnp; V may be traced)."""

    @abc.abstractmethod
    def _closed_impulses(self, omega) -> tuple[Array, Array]:
        """The published undamped closed form, exactly as before the damped designs."""

    @property
    def _spec(self):
        return (self._n, self._features)

    def design(self, zeta: ArrayLike = 0.0, *, throw: bool = True) -> EIDesign:
        """Solve the defining constraints of this shaper at damping ratio `zeta`
        (0 <= zeta <= `max_damping`) for the design frequency omega_design = 1: unity gain,
        residual vibration exactly `tolerance` with zero slope at each hump, exactly zero
        at each zero (see the class docstrings for the humps and zeros). Float64 Newton
        (optimistix) with continuation in zeta from the undamped closed form; implicit
        gradients with respect to `zeta` and `tolerance`. Not every (zeta, tolerance) has
        a solution with positive impulses (see the class docstrings): then a `ValueError`
        (concrete inputs) or `eqx.error_if` (traced) with ``throw=True``, else
        ``result = RESULTS.nonlinear_divergence`` and NaN arrays.

        Concrete inputs are solved once and cached (numpy constants inside a trace), so
        ``jit``/``vmap`` over omega of `impulses` costs nothing more than a closed form.
        """
        who = f"{self.name}.design"
        zeta = _check_zeta(zeta, who, self.max_damping, inclusive=True)
        V = self._tol()
        z, v = concrete_values(zeta), concrete_values(V)
        if z is not None and v is not None:
            out = _cached_design(type(self), float(z), float(v))
            if throw and out.result != RESULTS.successful:
                raise ValueError(
                    f"{self.name}(tolerance={float(v):g}): its defining constraints have no "
                    f"solution with positive impulses at damping ratio zeta = {float(z):g}; "
                    f"continuation from zeta = 0 reached zeta = {float(out.solved_zeta):.4f} "
                    "(the outermost zero-vibration frequency leaves to infinity and the last "
                    "impulse vanishes). Use a smaller zeta, or a smaller tolerance (the "
                    "family exists to larger damping at smaller tolerance).")
            return out
        out = self._design_traced(zeta, V)
        if throw:
            out = eqx.error_if(out, out.result != RESULTS.successful,
                               f"{self.name}.design: no solution with positive impulses at "
                               "this damping ratio / tolerance (traced inputs; see "
                               "EIDesign.solved_zeta with throw=False)")
        return out

    def _design_traced(self, zeta, V):
        require_x64(f"crane.{type(self).__name__}.design")
        A, tau, zeros, humps, reached, result = _design_core(type(self), zeta, V)
        return EIDesign(self.name, V, zeta, A, tau, zeros, humps, reached, result)

    def impulses(self, omega, zeta=0.0):
        """(A, t): amplitudes [1] and times [s] for design frequency omega [rad/s] (finite,
        > 0; any shape, t gets a leading impulse axis) and damping ratio zeta (scalar,
        0 <= zeta <= max_damping; may be traced: the design is then solved in the graph,
        with implicit gradients). The undamped case is the published closed form."""
        omega = _check_omega(omega, f"{self.name}.impulses")
        T = 2 * jnp.pi / omega
        ts = (-1,) + (1,) * jnp.ndim(T)
        if concrete_values(zeta) is not None:
            z = _check_zeta(zeta, f"{self.name}.impulses", self.max_damping, inclusive=True)
            if float(z) == 0.0:  # the published closed form
                V = self._tol()
                if concrete_values(V) is not None:
                    return self._closed_impulses(omega)  # bit for bit as before
                A, tau, _ = self._undamped(V)  # traced tolerance
                return A, jnp.concatenate([jnp.zeros(1), tau / (2 * jnp.pi)]).reshape(ts) * T
        d = self.design(zeta)
        return d.amplitudes, d.times_per_period.reshape(ts) * T


@functools.partial(jax.jit, static_argnums=0)
def _design_core(cls, zeta, V):
    """The design of shaper class `cls` as arrays, one compiled program (closed-form
    start, continuation + final solve, unpacking): (A, t/T, zero ratios, hump ratios,
    reached zeta, result). NaN arrays where it failed."""
    shaper = cls()
    A0, tau0, r0 = shaper._undamped(V)
    y, reached, result = _solve(shaper._spec, zeta, V, jnp.concatenate([A0, tau0, r0]))
    y = jnp.where(result == RESULTS.successful, y, jnp.nan)
    A, tau, _ = _unpack(y, shaper._n)
    r = _ratios(y, shaper._spec)
    zeros = jnp.stack([ri for (k, _), ri in zip(shaper._features, r) if k == "zero"])
    humps = jnp.stack([ri for (k, _), ri in zip(shaper._features, r) if k == "hump"])
    return A, tau / (2 * jnp.pi), zeros, humps, reached, result


def _staging() -> bool:
    """True inside a jit trace (where even constant operations are staged)."""
    return isinstance(jnp.zeros(()) + 1.0, jax.core.Tracer)


@functools.lru_cache(maxsize=256)
def _cached_design(cls, zeta: float, V: float) -> EIDesign:
    def run():
        d = cls(tolerance=V)._design_traced(jnp.asarray(zeta), jnp.asarray(V))
        return jax.tree_util.tree_map(lambda x: jnp.asarray(np.asarray(x)), d)

    if not _staging():
        return run()
    # concrete inputs inside a jit trace: solve now, embed the numbers as constants (the
    # first such call of a class traces its solver here, evaluating its trace-time
    # constants eagerly: about 1 s once)
    with jax.ensure_compile_time_eval():
        return run()


class EI(_ExtraInsensitive):
    """Extra-insensitive shaper (Singhose, Seering & Singer 1994): three impulses whose
    residual vibration `residual_vibration` is exactly `tolerance` V (default 0.05 = 5 %,
    valid 0.001 <= V <= 0.25) with zero slope at the design frequency (one hump) and exactly
    zero at one frequency below and one above it.

    Undamped closed form: A = ((1+V)/4, (1-V)/2, (1+V)/4), t = (0, T/2, T), T = 2 pi/omega.
    Damped (0 < zeta <= 0.5): the same constraints solved (`design`; 7 equations in
    A_1..A_3, t_2, t_3 and the two zero frequencies); the amplitudes grow toward the front
    and t_2, t_3 move off T/2, T. A solution with positive impulses exists up to
    zeta ~ 0.62 at V = 5 % (less at larger V)."""

    name: ClassVar[str] = "EI"
    _n: ClassVar[int] = 3
    _features: ClassVar = (("zero", False), ("hump", True), ("zero", False))

    def _undamped(self, V):
        V = _f(V)
        A = jnp.stack([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
        r1 = jnp.arccos(-(1 - V) / (1 + V)) / jnp.pi
        return A, jnp.stack([jnp.pi + 0 * V, 2 * jnp.pi + 0 * V]), jnp.stack([r1, 2 - r1])

    def _closed_impulses(self, omega):
        V = self.tolerance
        T = 2 * jnp.pi / omega
        A = jnp.array([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
        return A, jnp.stack([0 * T, T / 2, T])


class TwoHumpEI(_ExtraInsensitive):
    """Two-hump EI (Singhose, Porter, Tuttle & Singer 1997): four impulses whose residual
    vibration is exactly zero at the design frequency, exactly `tolerance` V with zero slope
    at one hump below and one above it, and exactly zero again beyond each hump.

    Undamped closed form: X = (V^2 (sqrt(1 - V^2) + 1))^(1/3),
    A_1 = A_4 = (3X^2 + 2X + 3V^2) / (16 X), A_2 = A_3 = 1/2 - A_1, t = (0, T/2, T, 3T/2).
    Damped: the same 11 constraints solved (`design`). A solution with positive impulses
    exists up to zeta ~ 0.36 at V = 5 % (0.30 at V = 10 %)."""

    name: ClassVar[str] = "2-hump EI"
    _n: ClassVar[int] = 4
    _features: ClassVar = (("zero", False), ("hump", False), ("zero", True), ("hump", False),
                           ("zero", False))

    def _undamped(self, V):
        V = _f(V)
        X = (V**2 * (jnp.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        xz, xh = jnp.sqrt((8 * a1 - 1) / (8 * a1)), jnp.sqrt((8 * a1 - 1) / (24 * a1))
        rz, rh = 2 / jnp.pi * jnp.arccos(xz), 2 / jnp.pi * jnp.arccos(xh)
        A = jnp.stack([a1, 0.5 - a1, 0.5 - a1, a1])
        return A, jnp.pi * jnp.arange(1.0, 4.0) + 0 * V, jnp.stack([rz, rh, 2 - rh, 2 - rz])

    def _closed_impulses(self, omega):
        V = self.tolerance
        X = (V**2 * (math.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        T = 2 * jnp.pi / omega
        A = jnp.array([a1, 0.5 - a1, 0.5 - a1, a1])
        return A, jnp.stack([0 * T, T / 2, T, 1.5 * T])


class ThreeHumpEI(_ExtraInsensitive):
    """Three-hump EI (Singhose, Porter, Tuttle & Singer 1997): five impulses whose residual
    vibration is exactly `tolerance` V with zero slope at the design frequency and at one
    hump below and one above it, and exactly zero between the humps and beyond the outer
    ones (four zeros).

    Undamped closed form: A_1 = A_5 = (1 + 3V + 2 sqrt(2 V (V + 1))) / 16,
    A_2 = A_4 = (1 - V)/4, A_3 = 1 - 2 (A_1 + A_2), t = (0, T/2, T, 3T/2, 2T).
    Damped: the same 15 constraints solved (`design`). A solution with positive impulses
    exists only up to zeta ~ 0.27 at V = 5 % (0.39 at V = 1 %; 0.19 at V = 10 %): beyond it
    the upper outer zero leaves to infinite frequency as A_5 -> 0 (Klipper's curve fit of the
    published solutions stops at zeta = 0.2)."""

    name: ClassVar[str] = "3-hump EI"
    _n: ClassVar[int] = 5
    _features: ClassVar = (("zero", False), ("hump", False), ("zero", False), ("hump", True),
                           ("zero", False), ("hump", False), ("zero", False))

    def _undamped(self, V):
        V = _f(V)
        a1 = (1 + 3 * V + 2 * jnp.sqrt(2 * V * (V + 1))) / 16
        a2 = (1 - V) / 4
        a3 = 1 - 2 * (a1 + a2)
        # symmetric: S = e^{2i theta} (4 a1 x^2 + 2 a2 x + a3 - 2 a1), x = cos(pi r)
        disc = jnp.sqrt(a2**2 - 4 * a1 * (a3 - 2 * a1))
        x_hi, x_lo = (-a2 + disc) / (4 * a1), (-a2 - disc) / (4 * a1)
        rz1, rz2 = jnp.arccos(x_hi) / jnp.pi, jnp.arccos(x_lo) / jnp.pi
        rh = jnp.arccos(-a2 / (4 * a1)) / jnp.pi
        A = jnp.stack([a1, a2, a3, a2, a1])
        return (A, jnp.pi * jnp.arange(1.0, 5.0) + 0 * V,
                jnp.stack([rz1, rh, rz2, 2 - rz2, 2 - rh, 2 - rz1]))

    def _closed_impulses(self, omega):
        V = self.tolerance
        a1 = (1 + 3 * V + 2 * math.sqrt(2 * V * (V + 1))) / 16
        a2 = (1 - V) / 4
        T = 2 * jnp.pi / omega
        A = jnp.array([a1, a2, 1 - 2 * (a1 + a2), a2, a1])
        return A, jnp.stack([0 * T, T / 2, T, 1.5 * T, 2 * T])


CATALOGUE: dict[str, AbstractImpulseShaper] = {
    s.name: s for s in (ZV(), ZVD(), ZVDD(), MZV(), EI(), TwoHumpEI(), ThreeHumpEI())
}
"""The linear impulse shapers by name ("ZV", "ZVD", "ZVDD", "MZV", "EI", "2-hump EI",
"3-hump EI"), each with its default options (EI family: tolerance 0.05): what
`compare_shapers` compares by default."""


def residual_vibration(shaper: AbstractImpulseShaper, omega_design: ArrayLike,
                       omega: ArrayLike, zeta: ArrayLike = 0.0, *,
                       design_zeta: ArrayLike | None = None) -> Array:
    """Residual vibration of a linear mode, as a FRACTION of the unshaped residual (1 = as
    much as an unshaped step or impulse, 0.05 = 5 %), for every shaper the same way.

    The mode has natural frequency `omega` [rad/s] (>= 0, any shape) and damping ratio
    `zeta` (0 <= zeta < 1); the shaper is designed for `omega_design` [rad/s] (a scalar,
    > 0) and damping ratio `design_zeta` (None: the same `zeta`, what a designer who knows
    the damping does). The Singer-Seering measure: the envelope of the free vibration after
    the last impulse t_N relative to that of a single unit impulse applied at t_N (the
    unshaped command delayed to end with the shaper), both observed at the same time:

        V = e^{-zeta omega t_N} | sum_i A_i e^{zeta omega t_i} e^{i omega_d t_i} |,
        omega_d = omega sqrt(1 - zeta^2).

    (Multiply by 100 for percent.)
    """
    who = "residual_vibration"
    if not isinstance(shaper, AbstractImpulseShaper):
        raise TypeError(f"{who}: shaper = {shaper!r} must be a shaper instance, e.g. ZV()")
    zeta = _check_zeta(zeta, who)
    omega = _check(omega, "omega", lambda v: v >= 0, "finite and >= 0 [rad/s]", who)
    if jnp.ndim(omega_design) != 0:
        raise ValueError(f"{who}: omega_design must be a scalar design frequency [rad/s] (got "
                         f"shape {jnp.shape(omega_design)}); vmap over it instead")
    _check(omega_design, "omega_design", lambda v: v > 0, "finite and > 0 [rad/s]", who)
    A, t = shaper.impulses(omega_design, zeta if design_zeta is None else design_zeta)
    return _residual(A, t, omega, zeta)


@jax.jit
def _residual(A, t, omega, zeta):
    """The Singer-Seering V of impulses (A, t) [s] at frequencies omega (any shape) [rad/s]
    and damping ratio zeta (broadcasting with omega)."""
    shape = jnp.shape(omega)
    om = jnp.ravel(omega)[:, None]
    z = jnp.ravel(jnp.broadcast_to(zeta, shape))[:, None]
    wd = om * jnp.sqrt(1 - z**2)
    amp = A[None, :] * jnp.exp(z * om * (t - t[-1])[None, :])
    ph = wd * t[None, :]
    re, im = jnp.sum(jnp.cos(ph) * amp, -1), jnp.sum(jnp.sin(ph) * amp, -1)
    return jnp.sqrt(re**2 + im**2).reshape(shape)


def insensitivity_band(shaper: AbstractImpulseShaper, level: float = 0.05,
                       r_max: float = 2.0, zeta: float = 0.0) -> tuple[float, float]:
    """(r_lo, r_hi): the contiguous band of frequency ratios r = omega / omega_design [1]
    containing 1 over which `residual_vibration` (a fraction) stays <= `level`
    (0 < level < 1), for a mode of damping ratio `zeta` (concrete, 0 <= zeta < 1, within
    the shaper's `max_damping`) and the shaper designed for that same damping ratio. The
    edges come from a 20000-point grid on [0.02, r_max] (r_max > 1) refined by bisection to
    1e-12. (EI humps sit exactly at `level` by design; the band is the closure.) An edge
    not reached inside [0.02, r_max] is returned as 0.02 or r_max: with damping V -> A_N
    (the last impulse) as r -> infinity, so a damped shaper whose last impulse is below
    `level` (the EI family at large zeta) has a band unbounded above. Eager (numpy)
    evaluation: not for use under jit."""
    who = "insensitivity_band"
    for name, x, ok, rng in (("level", level, lambda v: (v > 0) & (v < 1), "0 < level < 1"),
                             ("r_max", r_max, lambda v: v > 1, "finite and > 1")):
        if concrete_values(x) is None:
            raise ValueError(f"{who}: {name} must be concrete (eager numpy evaluation)")
        _check(x, name, ok, rng, who)
    if concrete_values(zeta) is None:
        raise ValueError(f"{who}: zeta must be concrete (eager numpy evaluation)")
    z = float(_check_zeta(zeta, who))
    A, t = (np.asarray(x) for x in shaper.impulses(1.0, z))
    b = math.sqrt(1 - z * z)

    def V(r):  # residual_vibration in numpy (many scalar calls below)
        r = np.asarray(r, float)[..., None]
        return np.abs(np.sum(A * np.exp(z * r * (t - t[-1])) * np.exp(1j * r * b * t), axis=-1))

    f = lambda r: float(V(r)) - level
    grid = np.linspace(0.02, r_max, 20000)
    vals = V(grid) - level
    i1 = int(np.argmin(np.abs(grid - 1.0)))
    ok = vals <= 1e-6  # the EI humps touch the level exactly: keep them inside
    ok[i1] = True
    lo = i1
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = i1
    while hi < len(grid) - 1 and ok[hi + 1]:
        hi += 1

    def bisect(a, b):  # f(a) <= 0 < f(b) or reverse; returns the crossing
        fa = f(a)
        for _ in range(60):
            m = 0.5 * (a + b)
            if (f(m) <= 0) == (fa <= 0):
                a, fa = m, f(m)
            else:
                b = m
        return 0.5 * (a + b)

    # the run may end on a point just above the level (within the slack): step inward to
    # the last point at or below it, so that each bisection brackets a sign change
    while lo < i1 and vals[lo] > 0:
        lo += 1
    while hi > i1 and vals[hi] > 0:
        hi -= 1
    r_lo = bisect(grid[lo], grid[lo - 1]) if lo > 0 else grid[0]
    r_hi = bisect(grid[hi], grid[hi + 1]) if hi < len(grid) - 1 else grid[-1]
    return float(r_lo), float(r_hi)
