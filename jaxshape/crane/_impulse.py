"""The linear impulse-shaper catalogue (ZV, ZVD, ZVDD, MZV, EI, 2-hump EI, 3-hump EI), its
residual vibration and insensitivity bands. Applied to a crane by `shapers.Convolved`."""

import abc
import math
from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from ..numerics._x64 import concrete_values


def _f(x):
    return jnp.asarray(x, dtype=float)


# ============================================================== linear catalogue
class AbstractImpulseShaper(eqx.Module):
    """A linear impulse-sequence shaper: ``impulses(omega, zeta) -> (A, t)`` with
    sum A = 1 (unity gain), t_0 = 0, for a mode of natural frequency omega [rad/s] and
    damping ratio zeta. Residual vibration: `residual_vibration`."""

    name: ClassVar[str] = ""

    @abc.abstractmethod
    def impulses(self, omega: ArrayLike, zeta: ArrayLike = 0.0) -> tuple[Array, Array]:
        ...


def _damped(omega, zeta):
    omega, zeta = _f(omega), _f(zeta)
    wd = omega * jnp.sqrt(1 - zeta**2)
    K = jnp.exp(-zeta * jnp.pi / jnp.sqrt(1 - zeta**2))
    return omega, zeta, wd, K


class ZV(AbstractImpulseShaper):
    """Zero vibration (Smith's posicast; Singer & Seering 1990): A = (1, K)/(1+K),
    t = (0, T_d/2), K = exp(-zeta pi / sqrt(1 - zeta^2))."""

    name: ClassVar[str] = "ZV"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(omega, zeta)
        Td = 2 * jnp.pi / wd
        A = jnp.stack([1.0 + 0 * K, K]) / (1 + K)
        return A, jnp.stack([0 * Td, Td / 2])


class ZVD(AbstractImpulseShaper):
    """Zero vibration and derivative (Singer & Seering 1990): A = (1, 2K, K^2)/(1+K)^2,
    t = (0, T_d/2, T_d)."""

    name: ClassVar[str] = "ZVD"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(omega, zeta)
        Td = 2 * jnp.pi / wd
        A = jnp.stack([1.0 + 0 * K, 2 * K, K**2]) / (1 + K) ** 2
        return A, jnp.stack([0 * Td, Td / 2, Td])


class ZVDD(AbstractImpulseShaper):
    """ZVDD (second derivative also zero): A = (1, 3K, 3K^2, K^3)/(1+K)^3,
    t = (0, T_d/2, T_d, 3T_d/2)."""

    name: ClassVar[str] = "ZVDD"

    def impulses(self, omega, zeta=0.0):
        _, _, wd, K = _damped(omega, zeta)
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
        omega, zeta, wd, _ = _damped(omega, zeta)
        Td = 2 * jnp.pi / wd
        dt = 0.375 * Td
        K = jnp.exp(-zeta * omega * dt)
        A = jnp.stack([1.0 + 0 * K, jnp.sqrt(2.0) * K, K**2])
        return A / jnp.sum(A), jnp.stack([0 * Td, dt, 2 * dt])


class EI(AbstractImpulseShaper):
    """Extra-insensitive shaper (Singer & Seering; Singhose et al. 1994), undamped closed
    form: A = ((1+V)/4, (1-V)/2, (1+V)/4), t = (0, T/2, T); residual V at the nominal
    frequency and zero at two frequencies around it. `tolerance` V (default 5 %).
    Undamped only (the published damped forms are curve fits)."""

    name: ClassVar[str] = "EI"
    tolerance: float = 0.05

    def impulses(self, omega, zeta=0.0):
        _undamped_only(self, zeta)
        V = self.tolerance
        T = 2 * jnp.pi / _f(omega)
        A = jnp.array([(1 + V) / 4, (1 - V) / 2, (1 + V) / 4])
        return A, jnp.stack([0 * T, T / 2, T])


class TwoHumpEI(AbstractImpulseShaper):
    """Two-hump EI (Singhose, Seering & Singer 1997, undamped closed form):
    X = (V^2 (sqrt(1 - V^2) + 1))^(1/3), A_1 = A_4 = (3X^2 + 2X + 3V^2) / (16 X),
    A_2 = A_3 = 1/2 - A_1, t = (0, T/2, T, 3T/2)."""

    name: ClassVar[str] = "2-hump EI"
    tolerance: float = 0.05

    def impulses(self, omega, zeta=0.0):
        _undamped_only(self, zeta)
        V = self.tolerance
        X = (V**2 * (math.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a1 = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        T = 2 * jnp.pi / _f(omega)
        A = jnp.array([a1, 0.5 - a1, 0.5 - a1, a1])
        return A, jnp.stack([0 * T, T / 2, T, 1.5 * T])


class ThreeHumpEI(AbstractImpulseShaper):
    """Three-hump EI (Singhose, Seering & Singer 1997, undamped closed form):
    A_1 = A_5 = (1 + 3V + 2 sqrt(2 V (V + 1))) / 16, A_2 = A_4 = (1 - V)/4,
    A_3 = 1 - 2 (A_1 + A_2), t = (0, T/2, T, 3T/2, 2T)."""

    name: ClassVar[str] = "3-hump EI"
    tolerance: float = 0.05

    def impulses(self, omega, zeta=0.0):
        _undamped_only(self, zeta)
        V = self.tolerance
        a1 = (1 + 3 * V + 2 * math.sqrt(2 * V * (V + 1))) / 16
        a2 = (1 - V) / 4
        T = 2 * jnp.pi / _f(omega)
        A = jnp.array([a1, a2, 1 - 2 * (a1 + a2), a2, a1])
        return A, jnp.stack([0 * T, T / 2, T, 1.5 * T, 2 * T])


def _undamped_only(shaper, zeta):
    z = concrete_values(zeta)
    if z is not None and np.any(z != 0):
        raise ValueError(f"{shaper.name}: only the undamped closed form is implemented "
                         f"(damping ratio = {float(z)!r}; use 0)")


CATALOGUE: dict[str, AbstractImpulseShaper] = {
    s.name: s for s in (ZV(), ZVD(), ZVDD(), MZV(), EI(), TwoHumpEI(), ThreeHumpEI())
}


def residual_vibration(shaper: AbstractImpulseShaper, omega_design: ArrayLike,
                       omega: ArrayLike, zeta: ArrayLike = 0.0) -> Array:
    """Percentage residual vibration V(omega) (fraction of the unshaped impulse response)
    of a linear mode with frequency omega when the shaper is designed for omega_design:

        V = e^{-zeta omega t_N} | sum_i A_i e^{zeta omega t_i} e^{i omega_d t_i} |.
    """
    A, t = shaper.impulses(omega_design, 0.0 * _f(zeta) if isinstance(
        shaper, (EI, TwoHumpEI, ThreeHumpEI)) else zeta)
    omega, zeta = _f(omega), _f(zeta)
    shape = jnp.shape(omega)
    om = jnp.ravel(omega)[:, None]
    wd = om * jnp.sqrt(1 - zeta**2)
    amp = A[None, :] * jnp.exp(zeta * om * (t - t[-1])[None, :])
    ph = wd * t[None, :]
    re, im = jnp.sum(jnp.cos(ph) * amp, -1), jnp.sum(jnp.sin(ph) * amp, -1)
    return jnp.sqrt(re**2 + im**2).reshape(shape)


def insensitivity_band(shaper: AbstractImpulseShaper, level: float = 0.05,
                       r_max: float = 2.0) -> tuple[float, float]:
    """(r_lo, r_hi): the contiguous band of omega / omega_design containing 1 over which the
    undamped residual vibration stays <= `level`; each edge refined by bisection to 1e-12.
    (EI shapers sit exactly at `level` at r = 1 by design; the band is the closure.)"""
    A, t = (np.asarray(x) for x in shaper.impulses(1.0))

    def V(r):  # undamped residual_vibration in numpy (many scalar calls below)
        r = np.asarray(r, float)[..., None]
        return np.abs(np.sum(A * np.exp(1j * r * t), axis=-1))

    f = lambda r: float(V(r)) - level  # noqa: E731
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

    r_lo = bisect(grid[lo], grid[lo - 1]) if lo > 0 else grid[0]
    r_hi = bisect(grid[hi], grid[hi + 1]) if hi < len(grid) - 1 else grid[-1]
    return float(r_lo), float(r_hi)
