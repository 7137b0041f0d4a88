"""Delayed-position feedback on the crane (dissertation Sections 3.2 and 4.3), private.

One file per concept: `linear` (the characteristic equation (3.11), its rightmost root,
stability charts and boundaries), `controller` (the `DelayedFeedback` law and its
delay-solver options), `closed_loop` (the neutral delay equation of model + law,
`simulate_feedback`, drive-limit checks), `tuning` (maximum damping in the pockets, the
pocket boundary, time-domain tuning). The public names are re-exported by
`jaxshape.crane`.
"""
