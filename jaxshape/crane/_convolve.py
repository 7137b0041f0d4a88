"""Shapers for several vibration modes: the convolution of impulse shapers
(`ConvolvedShaper`, `convolve`), e.g. one factor per sway mode of a hook and a payload.
Applied to a crane by `shapers.Convolved`, compared by `compare_shapers` like any
catalogue shaper."""

import jax.numpy as jnp

from ._impulse import AbstractImpulseShaper, _check, _check_omega, _f


class ConvolvedShaper(AbstractImpulseShaper):
    """The convolution of impulse shapers, one factor per vibration mode: a shaper for a
    system with several modes (e.g. a hook and a payload, two sway modes).

    ``factors``: the shapers (each an `AbstractImpulseShaper`); ``ratios``: factor k is
    designed for the frequency ``omega * ratios[k]`` (default all 1), ``omega`` [rad/s]
    being the frequency passed to `impulses` (so ``ratios = (1, omega_2 / omega_1)``
    designs for modes omega_1 and omega_2 with ``impulses(omega_1)``); ``zetas``: the
    damping ratio of each factor's mode (None: the one passed to `impulses`).

    Impulses: every product A_i B_j at time t_i + s_j (n_1 n_2 ... impulses, sorted by
    time; coincident times are kept as separate impulses), so sum A = 1, all A > 0 and the
    duration is the sum of the factors' durations. Because
    sum_ij A_i B_j e^{s (t_i + s_j)} factors, the residual vibration (`residual_vibration`)
    of the convolution is exactly the product of the factors' residuals at every
    frequency: zero wherever any factor's is.
    """

    factors: tuple[AbstractImpulseShaper, ...]
    ratios: tuple[float, ...] | None = None
    zetas: tuple[float, ...] | None = None

    def __check_init__(self):
        if not isinstance(self.factors, tuple) or not self.factors or not all(
                isinstance(f, AbstractImpulseShaper) for f in self.factors):
            raise TypeError("ConvolvedShaper: factors must be a non-empty tuple of impulse "
                            f"shapers (ZV(), ZVD(), ...), got {self.factors!r}")
        for what, v in (("ratios", self.ratios), ("zetas", self.zetas)):
            if v is not None and len(v) != len(self.factors):
                raise ValueError(f"ConvolvedShaper: {len(v)} {what} for "
                                 f"{len(self.factors)} factors")
        if self.ratios is not None:
            for r in self.ratios:
                _check(r, "ratios", lambda v: v > 0, "finite and > 0 (omega_k / omega)",
                       "ConvolvedShaper")

    @property
    def name(self) -> str:  # a property: overrides the ClassVar of the base
        """'ZV*ZV', 'ZVD*ZVD', ...: the factors' names joined by '*'."""
        return "*".join(f.name for f in self.factors)

    def impulses(self, omega, zeta=0.0):
        """(A, t): amplitudes [1] (sum 1) and times [s], t sorted with t_0 = 0, for base
        frequency omega [rad/s] (any shape; t gets a leading impulse axis) and damping
        ratio zeta (used by every factor whose ``zetas`` entry is not given)."""
        omega = _check_omega(omega, f"{self.name}.impulses")
        ratios = (1.0,) * len(self.factors) if self.ratios is None else self.ratios
        zetas = (None,) * len(self.factors) if self.zetas is None else self.zetas
        A, t = jnp.ones((1,)), jnp.zeros((1,) + jnp.shape(omega))
        for f, r, z in zip(self.factors, ratios, zetas):
            Ak, tk = f.impulses(omega * _f(r), zeta if z is None else z)
            tk = jnp.broadcast_to(tk, (tk.shape[0],) + jnp.shape(omega))
            A = (A[:, None] * Ak[None, :]).reshape(-1)
            t = (t[:, None] + tk[None, :]).reshape((-1,) + jnp.shape(omega))
        # every time scales with 1/omega (the factors' designs are per unit frequency), so
        # one order sorts all frequencies
        order = jnp.argsort(t.reshape(t.shape[0], -1)[:, 0], stable=True)
        return A[order], t[order]


def convolve(*shapers: AbstractImpulseShaper, ratios=None, zetas=None) -> ConvolvedShaper:
    """The shaper of several modes: ``convolve(ZV(), ZV(), ratios=(1, w2 / w1))`` is the
    `ConvolvedShaper` whose ``impulses(w1)`` cancels the modes w1 and w2 [rad/s]."""
    return ConvolvedShaper(tuple(shapers), None if ratios is None else tuple(ratios),
                           None if zetas is None else tuple(zetas))
