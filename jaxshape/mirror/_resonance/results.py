"""Result types of the frequency and force responses, with SI accessors and readable
printing (the continuation runs in the model's units: sigma and omega in 1/T, amplitudes
in units of theta_cr)."""

import dataclasses

import numpy as np

from ...numerics._continuation import Branch
from .multiple_scales import ModulationEquations


def _fmt(values, digits=4):
    v = np.asarray(values, dtype=float).ravel()
    return "[" + ", ".join(f"{x:.{digits}g}" for x in v) + "]"


@dataclasses.dataclass(frozen=True, repr=False)
class ResponseBranch:
    """One continued branch of a frequency or force response.

    parameter: sigma [1/T] (frequency response, ``kind="sigma"``) or V_ac [V] (force
    response, ``kind="v_ac"``); amplitudes: (N, modes) a_n [theta_cr]; stable: (N,) bool;
    points: located bifurcations (`numerics.continuation.SpecialPoint`, kind fold / hopf /
    branch-point / period-doubling / neimark-sacker); branch: the raw
    `numerics.continuation.Branch`; modulation: the `ModulationEquations` of the response
    (its model gives the SI units: `frequency_hz`, `amplitudes_rad`, ...).
    """

    parameter: np.ndarray
    amplitudes: np.ndarray
    stable: np.ndarray
    points: tuple
    branch: Branch
    label: str = ""
    kind: str = "sigma"
    modulation: ModulationEquations | None = None

    def _need(self, kind):
        if self.modulation is None:
            raise ValueError("this branch carries no model (built by hand): no SI units")
        if kind is not None and self.kind != kind:
            raise ValueError(f"the parameter of this branch is {self.kind!r}, not {kind!r}")
        return self.modulation

    @property
    def detuning_rad_s(self) -> np.ndarray:
        """sigma / T [rad/s] along the branch (frequency responses)."""
        eqs = self._need("sigma")
        return np.asarray(self.parameter) / float(eqs.time_scale)

    @property
    def frequency_rad_s(self) -> np.ndarray:
        """Excitation frequency Omega = (omega_r + sigma) / T [rad/s] along the branch."""
        eqs = self._need("sigma")
        w_r = float(eqs.omega[eqs.resonant])
        return (w_r + np.asarray(self.parameter)) / float(eqs.time_scale)

    @property
    def frequency_hz(self) -> np.ndarray:
        """Excitation frequency Omega / (2 pi) [Hz] along the branch."""
        return self.frequency_rad_s / (2.0 * np.pi)

    @property
    def v_ac(self) -> np.ndarray:
        """AC amplitude V_ac [V] along the branch (force responses)."""
        self._need("v_ac")
        return np.asarray(self.parameter)

    @property
    def amplitudes_rad(self) -> np.ndarray:
        """Modal tilt amplitudes theta_cr a_n [rad], (N, modes)."""
        eqs = self._need(None)
        return float(eqs.model.params.theta_cr) * np.asarray(self.amplitudes)

    def __repr__(self):
        p = np.asarray(self.parameter)
        unit = "1/T" if self.kind == "sigma" else "V"
        kinds = {}
        for q in self.points:
            kinds.setdefault(q.kind, []).append(q.p)
        pts = ", ".join(f"{k} at {_fmt(v)} {unit}" for k, v in kinds.items()) or "none"
        a = np.asarray(self.amplitudes)
        amax = _fmt(a.max(axis=0)) if a.size else "[]"
        n_st = int(np.sum(self.stable)) if len(self.stable) else 0
        rng = f"{p.min():.4g} .. {p.max():.4g} {unit}" if p.size else "empty"
        return (f"ResponseBranch({self.label!r}, {p.size} points, {self.kind} {rng}, "
                f"max amplitude {amax} theta_cr, {n_st} stable, special points: {pts})")


@dataclasses.dataclass(frozen=True, repr=False)
class FrequencyResponse:
    """Result of `frequency_response` / `force_response`: ``branches`` (list of
    `ResponseBranch`), the ``method`` and the ``case``; ``omega`` = the linear
    frequencies (1/T) at V_dc (``omega_hz`` in Hz); ``modulation`` the multiple-scales
    equations (and through them the model: ``time_scale`` T [s])."""

    method: str
    case: str
    branches: list
    omega: np.ndarray
    modulation: ModulationEquations

    def folds(self):
        """The fold (saddle-node, jump) points of every branch."""
        return [q for b in self.branches for q in b.points if q.kind == "fold"]

    @property
    def time_scale(self) -> float:
        """T [s]: sigma and omega are in 1/T."""
        return float(self.modulation.time_scale)

    @property
    def omega_hz(self) -> np.ndarray:
        """Linear natural frequencies at V_dc [Hz]."""
        return np.asarray(self.omega) / (2.0 * np.pi * self.time_scale)

    @property
    def omega_rad_s(self) -> np.ndarray:
        """Linear natural frequencies at V_dc [rad/s]."""
        return np.asarray(self.omega) / self.time_scale

    def fold_frequencies_hz(self) -> np.ndarray:
        """Excitation frequencies [Hz] of the folds of a frequency response (the jump
        frequencies of a slow sweep), sorted."""
        if self.branches and self.branches[0].kind != "sigma":
            raise ValueError("fold_frequencies_hz: this is a force response (parameter "
                             "V_ac); its folds are jump voltages: [q.p for q in folds()]")
        w_r = float(self.modulation.omega[self.modulation.resonant])
        return np.sort((w_r + np.array([q.p for q in self.folds()]))
                       / (2.0 * np.pi * self.time_scale))

    def __repr__(self):
        kind = self.branches[0].kind if self.branches else "sigma"
        unit = "1/T" if kind == "sigma" else "V"
        n = [len(b.parameter) for b in self.branches]
        folds = sorted(q.p for q in self.folds())
        return (f"FrequencyResponse(method={self.method!r}, case={self.case!r}, "
                f"V_dc={float(self.modulation.v_dc):.6g} V, {len(self.branches)} branches "
                f"({n} points), omega={_fmt(self.omega)} /T = {_fmt(self.omega_hz)} Hz, "
                f"folds at {kind} = {_fmt(folds)} {unit})")
