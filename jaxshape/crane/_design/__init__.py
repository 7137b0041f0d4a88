"""Gradient design of crane shapers through a crane model (private; the public names are
re-exported by `jaxshape.crane`):

- `two_step`: `TwoStepDesign`, `optimize_shaper` (expected residual of a two-step command,
  Levenberg-Marquardt or Adam), `residual_rms`, `sway_metrics`, `robust_samples`,
  `robust_residuals`;
- `samples`: `UncertaintySamples`, `uncertainty_samples`, `residual_after_stop` (the
  criterion's metric), `default_window`;
- `robust`: `MultiPulseDesign`, `smooth_max`, `robust_objective`, `robust_initial_design`,
  `optimize_robust` (the fastest command whose worst case meets a criterion);
- `persistence`: `CraneDesign`, `save_design`, `load_design` (a designed transfer as JSON).

The command line ``jaxshape design crane`` lives in `jaxshape.cli.design_crane`.
"""
