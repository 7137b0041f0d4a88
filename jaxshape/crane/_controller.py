"""The controller interface that `crane.simulate` closes the loop with.

A controller is a feedback law acting on the trolley. It does not integrate anything
itself in the open-loop sense: `crane.simulate(model, params, trolley, hoist, t_span,
controller=c)` hands the operator's profiles to ``c.closed_loop(...)``, which integrates
the closed loop with the solver its law needs (a delay law needs the delay solver) and
returns its solution type. `simulate` knows only this interface, so the open-loop
simulation never imports a particular controller (no import cycle), and a user's own law
plugs in by subclassing `AbstractController`.
"""

import abc

import equinox as eqx

__all__ = ["AbstractController"]


class AbstractController(eqx.Module):
    """Base of every crane feedback law used through ``crane.simulate(..., controller=)``.

    Subclasses implement `closed_loop`; `jaxshape.crane.DelayedFeedback` (delayed-position
    feedback of the sway, Section 3.2) is the library's.
    """

    @abc.abstractmethod
    def closed_loop(self, model, params, trolley, hoist, t_span, *, y0=None, saveat=None,
                    solver_options=None, rtol: float = 1e-10, atol: float = 1e-10,
                    check_limits: bool = True, throw: bool = True):
        """Integrate ``model`` with this law closing the loop over ``t_span`` [s].

        ``trolley`` and ``hoist`` are the operator's trolley-position and cable-length
        profiles [m]; the law's action adds to the trolley motion. ``solver_options``: the
        numerical options of the solver the law needs (for `DelayedFeedback` a
        `DelaySolverOptions`; None: its defaults), passed through from
        ``crane.simulate(..., solver_options=...)``; ``rtol``/``atol`` are the tolerances
        of any open-loop (diffrax) part. Returns a `jaxshape.crane.CraneSolution`
        (the open loop's type, with the closed-loop fields the law has; for
        `DelayedFeedback` all of them, on the delay solver's grid).
        """
