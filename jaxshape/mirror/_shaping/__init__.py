"""Voltage shaping of the micromirror (dissertation Chapter 10), on any mirror model:
`target` (the holding voltage), `energy_balance` (the two-impulse shaper of Section 10.2),
`simulate` (commands, metrics, residual energy), `optimize` (N-step commands optimized
through the simulation, robustness), `results` (the result types). The public names are
re-exported flat from `jaxshape.mirror`."""
