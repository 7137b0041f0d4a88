"""Nonlinear resonance of the lumped mirror (7.8) (dissertation Chapters 8 and 9), one
file per concept: Taylor coefficients (`taylor`), multiple scales (`multiple_scales`),
frequency/force responses (`response`, `shooting`, `results`) and long-time integration
(`time_domain`). The public names are re-exported by `jaxshape.mirror`."""
