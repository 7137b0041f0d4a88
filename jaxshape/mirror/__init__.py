"""The electrostatic torsional micromirror (dissertation Chapters 5-10)."""

from ._params import MirrorParams as MirrorParams
from . import electrostatics as electrostatics
from ._statics import (
    PullIn as PullIn,
    Equilibrium as Equilibrium,
    Branches as Branches,
    exact_pull_in as exact_pull_in,
    static_equilibrium as static_equilibrium,
    equilibrium_branches as equilibrium_branches,
    pull_in_map as pull_in_map,
)
from ._model import AbstractMirrorModel as AbstractMirrorModel
from ._lumped import LumpedMirror as LumpedMirror
from ._modes import (
    TorsionBasis as TorsionBasis,
    BendingBasis as BendingBasis,
    torsion_basis as torsion_basis,
    torsion_indices as torsion_indices,
    padded_torsion_indices as padded_torsion_indices,
    bending_basis as bending_basis,
    bending_eigenvalues as bending_eigenvalues,
    mass_weighted_gram as mass_weighted_gram,
    symmetric_characteristic as symmetric_characteristic,
    antisymmetric_characteristic as antisymmetric_characteristic,
    printed_characteristic as printed_characteristic,
)
from ._rom import (
    GalerkinMirror as GalerkinMirror,
    galerkin_model as galerkin_model,
    eigenfunctions as eigenfunctions,
)
from ._rom_solves import (
    rom_pull_in as rom_pull_in,
    rom_static_equilibrium as rom_static_equilibrium,
    modal_analysis as modal_analysis,
    natural_frequencies as natural_frequencies,
    NaturalFrequencies as NaturalFrequencies,
    RomEquilibrium as RomEquilibrium,
    RomModes as RomModes,
)
from ._frequencies import (
    frequency_sweep as frequency_sweep,
    frequency_grid as frequency_grid,
    internal_resonance_voltage as internal_resonance_voltage,
    FrequencySweep as FrequencySweep,
    FrequencyGrid as FrequencyGrid,
    ResonanceCrossing as ResonanceCrossing,
)
from ._resonance.taylor import (
    ALPHA_MONOMIALS as ALPHA_MONOMIALS,
    gammas as gammas,
    taylor_coefficients as taylor_coefficients,
)
from ._resonance.checks import Case as ResonanceCase
from ._resonance.multiple_scales import (
    modulation_equations as modulation_equations,
    ModulationEquations as ModulationEquations,
    effective_nonlinearity as effective_nonlinearity,
    modulation_state_from_response as modulation_state_from_response,
    modulation_equilibrium as modulation_equilibrium,
    primary_closed_form as primary_closed_form,
)
from ._resonance.results import (
    FrequencyResponse as FrequencyResponse,
    ResponseBranch as ResponseBranch,
    SteadyAmplitudes as SteadyAmplitudes,
    QuasiStaticSweep as QuasiStaticSweep,
)
from ._resonance.response import (
    frequency_response as frequency_response,
    force_response as force_response,
    find_isolated_branches as find_isolated_branches,
)
from ._resonance.time_domain import (
    ForcedTrajectory as ForcedTrajectory,
    simulate as simulate,
    steady_state_amplitudes as steady_state_amplitudes,
    quasi_static_sweep as quasi_static_sweep,
)
from ._shaping.results import (
    Target as Target,
    Response as Response,
    Metrics as Metrics,
    ShapedCommand as ShapedCommand,
    OptimizedCommand as OptimizedCommand,
    Robustness as Robustness,
)
from ._shaping.target import target_voltage as target_voltage
from ._shaping.energy_balance import (
    shape_voltage as shape_voltage,
    modal_expansion as modal_expansion,
    ModalExpansion as ModalExpansion,
)
from ._shaping.simulate import (
    SimulationOptions as SimulationOptions,
    simulate_command as simulate_command,
    shaped_response as shaped_response,
    response_metrics as response_metrics,
    residual_energy as residual_energy,
)
from ._shaping.optimize import (
    ROM_MODES as ROM_MODES,
    CommandOptimizer as CommandOptimizer,
    optimize_command as optimize_command,
    command_residual_energy as command_residual_energy,
    robustness as robustness,
)
from ._design import (
    optimize_design as optimize_design,
    MirrorDesign as MirrorDesign,
    FrequencyCurve as FrequencyCurve,
    frequency_curve as frequency_curve,
    min_frequency_ratio as min_frequency_ratio,
    evaluate_design as evaluate_design,
    save_mirror_design as save_mirror_design,
    load_mirror_design as load_mirror_design,
    DESIGN_VARIABLES as DESIGN_VARIABLES,
)
from ._actuator import (
    AbstractElectrostaticActuator as AbstractElectrostaticActuator,
    ActuatorEquilibrium as ActuatorEquilibrium,
    ActuatorPullIn as ActuatorPullIn,
    ActuatorFrequencies as ActuatorFrequencies,
    DynamicPullIn as DynamicPullIn,
    actuator_equilibrium as actuator_equilibrium,
    actuator_pull_in as actuator_pull_in,
    actuator_frequencies as actuator_frequencies,
    dynamic_pull_in as dynamic_pull_in,
)
from ._actuator_motion import (
    VoltageCommand as VoltageCommand,
    ActuatorSolution as ActuatorSolution,
    ActuatorCommand as ActuatorCommand,
    simulate_actuator as simulate_actuator,
    two_step_command as two_step_command,
    optimize_actuator_command as optimize_actuator_command,
    actuator_residual_energy as actuator_residual_energy,
)
