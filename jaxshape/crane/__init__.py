"""The quay-side container crane (dissertation Chapters 2-4)."""

from ._params import CraneParams as CraneParams
from ._profiles import (
    AbstractProfile as AbstractProfile,
    Constant as Constant,
    PiecewiseConstantAcceleration as PiecewiseConstantAcceleration,
    SmoothProfile as SmoothProfile,
)
from ._models import (
    AbstractCraneModel as AbstractCraneModel,
    FourBar as FourBar,
)
from ._pendulums import (
    DoublePendulum as DoublePendulum,
    SimplePendulum as SimplePendulum,
)
from ._controller import AbstractController as AbstractController
from ._simulate import simulate as simulate
from ._solution import CraneSolution as CraneSolution, RESULTS as RESULTS
from ._frequency import (
    frequency_coefficients as frequency_coefficients,
    FrequencyCoefficients as FrequencyCoefficients,
)
from ._feedback.linear import (
    characteristic as characteristic,
    rightmost_root as rightmost_root,
    stability_chart as stability_chart,
    StabilityChart as StabilityChart,
    stability_boundaries as stability_boundaries,
    check_gain as check_gain,
    linear_coefficients as linear_coefficients,
)
from ._feedback.controller import DelayedFeedback as DelayedFeedback
from ._feedback.closed_loop import (
    simulate_feedback as simulate_feedback,
    DelaySolverOptions as DelaySolverOptions,
)
from ._feedback.tuning import (
    max_damping as max_damping,
    DampingOptimum as DampingOptimum,
    PocketOptimum as PocketOptimum,
    pocket_optima as pocket_optima,
    trace_pocket_boundary as trace_pocket_boundary,
    tune_feedback as tune_feedback,
    FeedbackTuning as FeedbackTuning,
)
from ._operator import random_operator as random_operator, settling_times as settling_times
from ._shapers import (
    AbstractShaper as AbstractShaper,
    ShapedCommand as ShapedCommand,
    TrolleyLimits as TrolleyLimits,
    HoistPlan as HoistPlan,
    SingleStep as SingleStep,
    DoubleStep as DoubleStep,
    Convolved as Convolved,
    AbstractImpulseShaper as AbstractImpulseShaper,
    ZV as ZV,
    ZVD as ZVD,
    ZVDD as ZVDD,
    MZV as MZV,
    EI as EI,
    TwoHumpEI as TwoHumpEI,
    ThreeHumpEI as ThreeHumpEI,
    CATALOGUE as SHAPER_CATALOGUE,
    residual_vibration as residual_vibration,
    insensitivity_band as insensitivity_band,
    rigid_body_command as rigid_body_command,
)
from ._impulse import EIDesign as EIDesign
from ._convolve import ConvolvedShaper as ConvolvedShaper, convolve as convolve
from ._compare import (
    compare_shapers as compare_shapers,
    ShaperComparison as ShaperComparison,
    plot_shaper_comparison as plot_shaper_comparison,
)
from ._design.two_step import (
    TwoStepDesign as TwoStepDesign,
    LEVEL_MIN as LEVEL_MIN,
    optimize_shaper as optimize_shaper,
    ShaperOptimizer as ShaperOptimizer,
    ShaperResult as ShaperResult,
    residual_rms as residual_rms,
    sway_metrics as sway_metrics,
    robust_samples as robust_samples,
    robust_residuals as robust_residuals,
)
from ._design.samples import (
    UncertaintySamples as UncertaintySamples,
    uncertainty_samples as uncertainty_samples,
    residual_after_stop as residual_after_stop,
    default_window as default_window,
)
from ._design.robust import (
    MultiPulseDesign as MultiPulseDesign,
    optimize_robust as optimize_robust,
    RobustOptimizer as RobustOptimizer,
    RobustResult as RobustResult,
    robust_objective as robust_objective,
    robust_initial_design as robust_initial_design,
    smooth_max as smooth_max,
)
from ._design.persistence import (
    CraneDesign as CraneDesign,
    save_design as save_design,
    load_design as load_design,
)
from ._impulse import CATALOGUE as CATALOGUE
from ._ds_linear import (
    linear_frequency as linear_frequency,
    hoist_damping as hoist_damping,
    damping_integral as damping_integral,
    phase_integral as phase_integral,
    double_step_residual as double_step_residual,
    double_step_constraints as double_step_constraints,
)
from ._simulate import FORWARD_SENSITIVITY_MAX_INPUTS as FORWARD_SENSITIVITY_MAX_INPUTS
from ._models import (
    four_bar_constraint as four_bar_constraint,
    four_bar_constraint_terms as four_bar_constraint_terms,
    pendulum_cg as pendulum_cg,
    spreader_angle as spreader_angle,
)
from ._frequency import (
    from_rest_amplitude as from_rest_amplitude,
    k_constants as k_constants,
    measured_frequency as measured_frequency,
    nonlinear_frequency as nonlinear_frequency,
    printed_coefficients as printed_coefficients,
    simple_pendulum_frequency as simple_pendulum_frequency,
    sway_approximation as sway_approximation,
)
from ._operator import settling_report as settling_report
