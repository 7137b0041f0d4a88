"""Result types of the frequency and force responses."""

import dataclasses

import numpy as np

from ...numerics.continuation import Branch
from .multiple_scales import ModulationEquations


@dataclasses.dataclass(frozen=True)
class ResponseBranch:
    """One continued branch of a frequency or force response.

    parameter: sigma [1/T] (frequency response) or V_ac [V] (force response);
    amplitudes: (N, modes) a_n; stable: (N,) bool; points: located bifurcations
    (`numerics.continuation.SpecialPoint`, kind fold / hopf / branch-point /
    period-doubling / neimark-sacker); branch: the raw `numerics.continuation.Branch`.
    """

    parameter: np.ndarray
    amplitudes: np.ndarray
    stable: np.ndarray
    points: tuple
    branch: Branch
    label: str = ""


@dataclasses.dataclass(frozen=True)
class FrequencyResponse:
    """Result of `frequency_response` / `force_response`: ``branches`` (list of
    `ResponseBranch`), the ``method`` and the ``case``; ``omega`` = the linear
    frequencies (1/T) at V_dc; ``modulation`` the multiple-scales equations."""

    method: str
    case: str
    branches: list
    omega: np.ndarray
    modulation: ModulationEquations

    def folds(self):
        return [q for b in self.branches for q in b.points if q.kind == "fold"]

