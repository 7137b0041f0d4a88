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


class SteadyAmplitudes(tuple):
    """Result of `steady_state_amplitudes`: the pair ``(first_harmonic,
    half_peak_to_peak)`` (it unpacks as before), arrays like ``omega``, in units of
    theta_cr, with SI accessors from the model: `first_harmonic_rad`,
    `half_peak_to_peak_rad` [rad], `frequency_hz` / `frequency_rad_s` of the excitation
    (``omega`` [1/T]), `time_scale` T [s], `theta_cr` [rad]."""

    def __new__(cls, first_harmonic, half_peak_to_peak, omega, time_scale, theta_cr):
        self = super().__new__(cls, (np.asarray(first_harmonic), np.asarray(half_peak_to_peak)))
        self._omega = np.asarray(omega, dtype=float)
        self._units = (float(time_scale), float(theta_cr))
        return self

    @property
    def first_harmonic(self) -> np.ndarray:
        """First-harmonic amplitude of theta over the last period [theta_cr]."""
        return self[0]

    @property
    def half_peak_to_peak(self) -> np.ndarray:
        """(max theta - min theta) / 2 over the last period [theta_cr]."""
        return self[1]

    @property
    def first_harmonic_rad(self) -> np.ndarray:
        """First-harmonic tilt amplitude theta_cr a [rad]."""
        return self._units[1] * self[0]

    @property
    def half_peak_to_peak_rad(self) -> np.ndarray:
        """Half peak-to-peak tilt [rad]."""
        return self._units[1] * self[1]

    @property
    def omega(self) -> np.ndarray:
        """Excitation frequencies [1/T]."""
        return self._omega

    @property
    def frequency_rad_s(self) -> np.ndarray:
        """Excitation frequencies omega / T [rad/s]."""
        return self._omega / self._units[0]

    @property
    def frequency_hz(self) -> np.ndarray:
        """Excitation frequencies omega / (2 pi T) [Hz]."""
        return self.frequency_rad_s / (2.0 * np.pi)

    @property
    def time_scale(self) -> float:
        """T [s]."""
        return self._units[0]

    @property
    def theta_cr(self) -> float:
        """theta_cr [rad]: the unit of the amplitudes."""
        return self._units[1]

    def __repr__(self):
        a = np.asarray(self[0]).ravel()
        f = np.asarray(self.frequency_hz).ravel()
        if a.size == 0:
            return "SteadyAmplitudes(0 frequencies)"
        k = int(np.nanargmax(a)) if np.any(np.isfinite(a)) else 0
        return (f"SteadyAmplitudes({a.size} frequencies, {f.min():.6g} .. {f.max():.6g} Hz; "
                f"largest first-harmonic amplitude {self._units[1] * a[k]:.4g} rad "
                f"({a[k]:.4g} theta_cr) at {f[k]:.6g} Hz)")


@dataclasses.dataclass(frozen=True, repr=False)
class QuasiStaticSweep:
    """Result of `quasi_static_sweep`: ``v_ac`` [V], the step amplitudes; ``amplitude``
    the first-harmonic theta amplitude at the end of each step [theta_cr];
    `amplitude_rad` [rad]; ``omega`` [1/T] the fixed excitation frequency
    (`frequency_hz`); ``time_scale`` T [s]; ``theta_cr`` [rad]. Behaves as the array
    ``amplitude`` (``np.asarray``, indexing, ``len``), as the function returned
    before."""

    v_ac: np.ndarray
    amplitude: np.ndarray
    omega: float
    time_scale: float
    theta_cr: float

    @property
    def amplitude_rad(self) -> np.ndarray:
        """First-harmonic tilt amplitude theta_cr a [rad], one per V_ac step."""
        return self.theta_cr * np.asarray(self.amplitude)

    @property
    def frequency_rad_s(self) -> float:
        """Excitation frequency omega / T [rad/s]."""
        return self.omega / self.time_scale

    @property
    def frequency_hz(self) -> float:
        """Excitation frequency omega / (2 pi T) [Hz]."""
        return self.frequency_rad_s / (2.0 * np.pi)

    def __array__(self, dtype=None, copy=None):
        a = np.asarray(self.amplitude)
        return a if dtype is None else a.astype(dtype)

    def __len__(self):
        return len(self.amplitude)

    def __getitem__(self, index):
        return np.asarray(self.amplitude)[index]

    def __iter__(self):
        return iter(np.asarray(self.amplitude))

    def __repr__(self):
        a, v = np.asarray(self.amplitude), np.asarray(self.v_ac)
        if a.size == 0:
            return "QuasiStaticSweep(0 steps)"
        jump = int(np.argmax(np.abs(np.diff(a)))) if a.size > 1 else 0
        tail = (f"; largest step change {a[jump]:.4g} -> {a[jump + 1]:.4g} theta_cr between "
                f"V_ac = {v[jump]:.4g} and {v[jump + 1]:.4g} V" if a.size > 1 else "")
        return (f"QuasiStaticSweep({a.size} steps, V_ac {v[0]:.4g} -> {v[-1]:.4g} V at "
                f"{self.frequency_hz:.6g} Hz; amplitude {self.amplitude_rad.min():.4g} .. "
                f"{self.amplitude_rad.max():.4g} rad{tail})")
