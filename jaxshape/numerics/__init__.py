"""System-independent numerics, each a thin layer over the JAX stack."""

from ._x64 import require_x64 as require_x64, is_tracer as is_tracer
from ._roots import (
    RESULTS as RESULTS,
    newton_solve as newton_solve,
    fold_point as fold_point,
    FoldSolution as FoldSolution,
)
from ._sweep import sweep as sweep, batch_mesh as batch_mesh
from ._optimize import (
    optimize as optimize,
    OptimizeResult as OptimizeResult,
    box_projection as box_projection,
)
from ._secular import rank2_eigvalsh as rank2_eigvalsh
from ._delay import solve_delay as solve_delay, DDESolution as DDESolution
from ._multi_delay import solve_multi_delay as solve_multi_delay
from ._linear_delay import (
    LinearDelaySystem as LinearDelaySystem,
    AbstractDelayModel as AbstractDelayModel,
    DelayStabilityChart as DelayStabilityChart,
    delay_rightmost_root as delay_rightmost_root,
    delay_stability_chart as delay_stability_chart,
    maximize_decay_rate as maximize_decay_rate,
)
from ._taylor import (
    taylor_tensors as taylor_tensors,
    taylor_eval as taylor_eval,
    monomial_coefficients as monomial_coefficients,
    monomial_coefficients_jet as monomial_coefficients_jet,
)
from ._continuation import (
    continuation as continuation,
    PseudoArclength as PseudoArclength,
    switch_branch as switch_branch,
    Branch as Branch,
    SpecialPoint as SpecialPoint,
)
from ._periodic import (
    flow as flow,
    monodromy as monodromy,
    floquet_multipliers as floquet_multipliers,
    periodic_orbit as periodic_orbit,
    PeriodicOrbit as PeriodicOrbit,
    ShootingResidual as ShootingResidual,
)
from ._response import (
    AbstractForcedOscillator as AbstractForcedOscillator,
    ForcedOscillator as ForcedOscillator,
    HarmonicBalance as HarmonicBalance,
    Shooting as Shooting,
    ResponseCurve as ResponseCurve,
    frequency_response as frequency_response,
)
