"""The interface every mirror model implements (`LumpedMirror`, `GalerkinMirror`, a user's own).

A capability of `jaxshape.mirror` (frequencies vs voltage, the 2:1 crossing, simulation of a
voltage command, energy-balance shaping, optimized commands, redesign) takes a model object
and calls only the methods below, as diffrax runs every solver through `AbstractSolver`.
Where a capability needs something only one model has (the multiple-scales analysis needs
the lumped two-degree-of-freedom model), it says so with a `TypeError`.

Units. Inside a model, time is nondimensional, t = tau / T with T = `time_scale` [s]
(Section 5.3); the mirror tilt theta = theta_hat / theta_cr and the deflection u = u_hat / d
are nondimensional. `tilt_rad` and `deflection_m` convert to SI.
"""

import abc
from collections.abc import Callable
from typing import Literal

import equinox as eqx
import numpy as np
from jaxtyping import Array, Float

from ._params import MirrorParams

Electrostatics = Literal["small-angle", "exact"]
ELECTROSTATICS = ("small-angle", "exact")


def check_electrostatics(electrostatics, where: str) -> None:
    """`ValueError` naming ``where`` unless ``electrostatics`` is one of `ELECTROSTATICS`."""
    if not isinstance(electrostatics, str) or electrostatics not in ELECTROSTATICS:
        raise ValueError(f"{where}: electrostatics = {electrostatics!r} is invalid: must be "
                         "'small-angle' (the expansion (5.11)) or 'exact' (the tan/sec "
                         "forms (5.9))")


def check_shape(name: str, x, shape: tuple, what: str) -> None:
    """`ValueError` naming ``name`` unless ``x`` has ``shape`` (the model's state size).
    Shapes are static, so this also holds under `jax.jit` / `jax.vmap` (per lane)."""
    got = tuple(np.shape(x))
    if got != tuple(shape):
        raise ValueError(f"{name}: expected {what}, of shape {tuple(shape)} for this model, "
                         f"got shape {got}")


class AbstractMirrorModel(eqx.Module):
    """A model of the electrostatic torsional micromirror: its parameters, electrostatics
    variant and damping, and the few methods the mirror pipelines call.

    Subclasses (equinox abstract/final pattern) define the fields `params` (`MirrorParams`),
    `electrostatics` (``"small-angle"`` or ``"exact"``) and `quality_factor`, and the
    abstract methods. State y = (x, xdot) with x the model's generalized coordinates
    (nondimensional), of length `size` each.
    """

    params: eqx.AbstractVar[MirrorParams]
    electrostatics: eqx.AbstractVar[str]
    quality_factor: eqx.AbstractVar[Array]

    @property
    def time_scale(self) -> Float[Array, ""]:
        """T [s]: physical time = T x model time (Section 5.3)."""
        return self.params.time_scale

    @property
    @abc.abstractmethod
    def size(self) -> int:
        """Number of generalized coordinates x (the state has 2 `size` entries)."""

    @abc.abstractmethod
    def vector_field(self, t, y, args: Callable[[Array], Array]) -> Float[Array, " 2N"]:
        """diffrax vector field dy/dt at model time t; ``args`` is the voltage command
        V(t) [V] as a function of model time."""

    @abc.abstractmethod
    def mirror_state(self, x) -> tuple[Array, Array]:
        """(theta, u): nondimensional mirror tilt and deflection at coordinates x."""

    @abc.abstractmethod
    def equilibrium(self, voltage, guess=None) -> Float[Array, " N"]:
        """Coordinates of the stable static equilibrium at ``voltage`` [V] (below pull-in);
        with ``guess`` (a nearby point on the stable branch), Newton from it."""

    @abc.abstractmethod
    def energy(self, y, voltage) -> Float[Array, ""]:
        """Total energy at constant ``voltage`` [V] (kinetic + potential - electrostatic),
        conserved when undamped; the units are the model's own (J for `LumpedMirror`)."""

    @abc.abstractmethod
    def natural_frequencies(self, voltage) -> Float[Array, " N"]:
        """Nondimensional natural frequencies (units 1/T, ascending) at the stable
        equilibrium for ``voltage`` [V]; divide by 2 pi T for Hz."""

    @abc.abstractmethod
    def with_params(self, params: MirrorParams) -> "AbstractMirrorModel":
        """The same kind of model (same options) for other parameters (sweeps, redesign)."""

    @abc.abstractmethod
    def rest_state(self) -> Float[Array, " N"]:
        """Coordinates of the equilibrium at V = 0 (theta = 0, the gravity sag)."""

    # ------------------------------------------------------------------ outputs
    def tilt_rad(self, theta) -> Array:
        """Mirror tilt [rad] from the nondimensional theta (theta_hat = theta_cr theta)."""
        return self.params.theta_cr * theta

    def deflection_m(self, u) -> Array:
        """Mirror deflection [m] from the nondimensional u (u_hat = d u)."""
        return self.params.gap * u

    def time_s(self, t) -> Array:
        """Physical time [s] from model time t."""
        return self.time_scale * t
