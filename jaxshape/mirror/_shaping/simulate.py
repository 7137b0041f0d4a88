"""Simulation of a piecewise-constant voltage command on any mirror model, response
metrics, and the residual vibration energy at the last switch.

Each segment of the command is solved in a rescaled time s in [0, 1]
(t = t_k + s (t_{k+1} - t_k)), so the switching times enter the vector field smoothly and
`jax.grad` with respect to them is exact (a single solve with a step function V(t) would
give zero derivative with respect to the jump times). The model enters only through
`AbstractMirrorModel` (`vector_field`, `mirror_state`, `energy`, `equilibrium`,
`rest_state`, `with_params`).
"""

from __future__ import annotations

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...numerics import require_x64
from ...numerics._x64 import concrete_values
from .._model import AbstractMirrorModel
from .._static_problem import _check_int, _check_real
from .._lumped import LumpedMirror
from .results import Metrics, Response

#: Most levels an optimized command has (N = 2, 3, 4); commands are padded to this many
#: levels with zero-length segments so that every N shares one compiled program.
_MAX_LEVELS = 4


class SimulationOptions(eqx.Module):
    """How a voltage command is integrated (diffrax): `solver`, tolerances `rtol` /
    `atol` of the PID step-size controller, initial step `dt0` (model time per segment
    length), `max_steps` per segment, and `checkpoints` (steps stored for the reverse
    pass of a gradient; None: diffrax's binomial checkpointing).

    `SimulationOptions.default(model)` gives each model's settings: the lumped model
    with Tsit5 at rtol 1e-9, atol 1e-11; the Galerkin ROM (and any other model) with the
    L-stable Kvaerno5 at 1e-7 / 1e-9, because its higher torsion modes are 10^3-10^4
    times faster than the first and only quasi-statically excited (Tsit5 would take
    stability-bound steps). ``purpose="optimize"`` gives the settings of the objective
    of `optimize_command` (ROM: 1024 steps per segment, every step stored)."""

    solver: diffrax.AbstractSolver = eqx.field(static=True)
    rtol: float = eqx.field(static=True, default=1e-9)
    atol: float = eqx.field(static=True, default=1e-11)
    dt0: float = eqx.field(static=True, default=0.02)
    max_steps: int = eqx.field(static=True, default=16384)
    checkpoints: int | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if not isinstance(self.solver, diffrax.AbstractSolver):
            raise TypeError(f"SimulationOptions: solver must be a diffrax solver, got "
                            f"{type(self.solver).__name__}")
        _check_real("rtol", self.rtol, 0.0, 1.0, lo_open=True, hi_open=True)
        _check_real("atol", self.atol, 0.0, 1.0, lo_open=True, hi_open=True)
        _check_real("dt0", self.dt0, 0.0, 1.0, lo_open=True)
        _check_int("max_steps", self.max_steps, 1, 100_000_000)

    @classmethod
    def default(cls, model: AbstractMirrorModel, purpose: str = "simulate"):
        """Each model's settings (see the class docstring); ``purpose`` is
        ``"simulate"`` or ``"optimize"``."""
        lumped = isinstance(model, LumpedMirror)
        if purpose == "simulate":
            if lumped:
                return cls(diffrax.Tsit5(), 1e-9, 1e-11, 0.02, 16384)
            return cls(diffrax.Kvaerno5(), 1e-7, 1e-9, 1e-3, 2_000_000)
        if purpose == "optimize":
            if lumped:
                return cls(diffrax.Tsit5(), 1e-9, 1e-11, 0.02, 16384)
            # Store every step for the reverse pass (1024 x 2 n floats is small): the
            # default binomial checkpointing recomputes the stiff steps of a segment
            # several times, ~5 x the cost of one gradient here (measured).
            return cls(diffrax.Kvaerno5(), 1e-7, 1e-9, 1e-3, 1024, 1024)
        raise ValueError(f"purpose={purpose!r}: valid values are 'simulate', 'optimize'")


def check_model(model, where: str) -> None:
    if not isinstance(model, AbstractMirrorModel):
        raise TypeError(f"{where}: model must be a mirror model (LumpedMirror, "
                        f"GalerkinMirror or an AbstractMirrorModel), got "
                        f"{type(model).__name__}")


def check_levels(levels):
    lv = concrete_values(levels)
    if lv is not None and (not np.all(np.isfinite(lv)) or np.any(lv < 0)):
        raise ValueError(f"voltage levels = {lv} V are invalid: each level must be finite "
                         "and >= 0 V")


def pad(levels, switch):
    """Pad a command to `_MAX_LEVELS` levels with zero-length leading segments."""
    lv = np.asarray(levels, float).reshape(-1)
    sw = np.asarray(switch, float).reshape(-1)
    k = _MAX_LEVELS - lv.size
    if k < 0:
        return lv, sw
    return (np.concatenate([np.full(k, lv[0]), lv]),
            np.concatenate([np.zeros(k), sw]))


def segments(model, levels, durations, y0, opts: SimulationOptions, n_save=None,
             touch_event: bool = True):
    """Piecewise-constant voltage command, one diffrax solve per level in rescaled time
    s in [0, 1], scanned over the levels. Returns (saved states (levels, n_save, 2N) or
    None, final state, dead, s grid). A run is dead after a touchdown event (edge of the
    mirror at 97 % of the electrode's reach) or a failed solve; its state then stays at
    the last good one."""
    p = model.params
    n = model.size
    s_grid = None if n_save is None else jnp.linspace(0.0, 1.0, n_save)

    def field(s, y, args):
        v, dur = args
        return dur * model.vector_field(s, y, lambda _: v)

    def touch(t, y, args, **kw):
        th, u = model.mirror_state(y[:n])
        return p.beta * th / (1.0 - u) > 0.97

    term = diffrax.ODETerm(field)
    saveat = (diffrax.SaveAt(t1=True) if s_grid is None
              else diffrax.SaveAt(ts=s_grid, t1=True))
    adjoint = (diffrax.RecursiveCheckpointAdjoint() if opts.checkpoints is None
               else diffrax.RecursiveCheckpointAdjoint(checkpoints=opts.checkpoints))

    def seg(carry, vd):
        y, dead = carry
        v, dur = vd
        dur = jnp.where(dead, 0.0, dur)
        sol = diffrax.diffeqsolve(
            term, opts.solver, 0.0, 1.0, opts.dt0, y, args=(v, dur), saveat=saveat,
            stepsize_controller=diffrax.PIDController(rtol=opts.rtol, atol=opts.atol),
            # Without the event (optimization: cheaper to compile) a pull-in shows up as
            # a failed or non-finite solve, which marks the run dead just the same.
            event=diffrax.Event(touch) if touch_event else None,
            max_steps=opts.max_steps, throw=False, adjoint=adjoint)
        ys = sol.ys
        y_end = ys[-1]
        ok = jnp.all(jnp.isfinite(y_end)) & (sol.result == diffrax.RESULTS.successful)
        dead_new = dead | ~ok
        y_next = jnp.where(dead_new, y, y_end)
        if s_grid is None:
            return (y_next, dead_new), None
        # Keep the trajectory up to the touchdown event (diffrax fills later saves with
        # inf); segments after a collapse are NaN.
        ys_out = jnp.where(jnp.isfinite(ys[:-1]) & ~dead, ys[:-1], jnp.nan)
        return (y_next, dead_new), (ys_out, y_end)

    (y_last, dead), out = jax.lax.scan(seg, (y0, jnp.asarray(False)), (levels, durations))
    return out, y_last, dead, s_grid


@eqx.filter_jit
def simulate_core(model, levels, t_switch, t_end, y0, n_save, opts):
    starts = jnp.concatenate([jnp.zeros(1), t_switch])
    stops = jnp.concatenate([t_switch, t_end[None]])
    durations = jnp.maximum(stops - starts, 0.0)
    (ys, ends), _, dead, s = segments(model, levels, durations, y0, opts, n_save)
    t = starts[:, None] + s[None, :] * durations[:, None]
    v = jnp.broadcast_to(levels[:, None], t.shape)
    return t.ravel(), ys.reshape(-1, 2 * model.size), v.ravel(), dead, ends


def to_response(model, t, ys, v, dead) -> Response:
    n = model.size
    th, u = jax.vmap(lambda y: model.mirror_state(y[:n]))(ys)
    thd, ud = jax.vmap(lambda y: model.mirror_state(y[n:]))(ys)
    p = model.params
    return Response(t, th, u, thd, ud, v, dead, p.time_scale, p.theta_cr, p.gap)


def simulate_command(model: AbstractMirrorModel, levels, switch_times, *, t_end, x0=None,
                     v0=None, n_save: int = 200,
                     options: SimulationOptions | None = None) -> Response:
    """Response of the mirror ``model`` (`LumpedMirror`, `GalerkinMirror`, ...) to the
    piecewise-constant command V = ``levels[k]`` [V] on ``[switch_times[k-1], switch_times[k])``
    (``switch_times`` in model time, units of T, excluding t = 0) until ``t_end``, from
    the state (x0, v0) (model coordinates; default: rest at the V = 0 equilibrium,
    `AbstractMirrorModel.rest_state`). Damping and electrostatics are the model's.

    ``n_save`` points per segment; ``options``: `SimulationOptions` (default
    `SimulationOptions.default(model)`: Tsit5 for the lumped model, Kvaerno5 for the
    ROM). `Response.collapsed` is set on touchdown and when the solver fails (e.g. runs
    out of ``max_steps``): the trajectory is valid up to its last finite point.
    Commands of up to 4 levels share one compilation."""
    require_x64("mirror.simulate_command")
    check_model(model, "simulate_command")
    opts = SimulationOptions.default(model) if options is None else options
    if not isinstance(opts, SimulationOptions):
        raise TypeError(f"simulate_command: options must be a SimulationOptions, got "
                        f"{type(opts).__name__}")
    levels = jnp.asarray(levels, float)
    ts = jnp.asarray(switch_times, float).reshape(-1)
    check_levels(levels)
    _check_int("n_save", n_save, 2, 1_000_000)
    _check_real("t_end", t_end, 0.0, np.inf, lo_open=True, hi_open=True)
    if levels.ndim != 1 or not 1 <= levels.shape[0] <= 10_000:
        raise ValueError(f"levels: expected a 1-D array of 1 to 10000 voltage levels, got "
                         f"shape {levels.shape}")
    tc = concrete_values(ts)
    if tc is not None and not (np.all(np.isfinite(tc)) and np.all(tc > 0)
                               and np.all(np.diff(tc) >= 0)):
        raise ValueError(f"switch_times = {tc} are invalid: finite, > 0 and nondecreasing "
                         "(nondimensional time, t = 0 excluded)")
    if levels.shape[0] != ts.shape[0] + 1:
        raise ValueError(f"levels has {levels.shape[0]} entries: it must have one more than "
                         f"switch_times ({ts.shape[0]})")
    n = model.size
    x0 = model.rest_state() if x0 is None else jnp.asarray(x0, float)
    v0 = jnp.zeros(n) if v0 is None else jnp.asarray(v0, float)
    if x0.shape != (n,) or v0.shape != (n,):
        raise ValueError(f"x0, v0: expected shape ({n},) (the model's coordinates), got "
                         f"{x0.shape}, {v0.shape}")
    y0 = jnp.concatenate([x0, v0])
    lv, sw = pad(np.asarray(levels), np.asarray(ts))  # one compilation for 1-4 levels
    t, ys, v, dead, _ = simulate_core(model, jnp.asarray(lv), jnp.asarray(sw),
                                      jnp.asarray(t_end, float), y0, n_save, opts)
    return to_response(model, t, ys, v, dead)


def response_metrics(resp: Response, theta_0, theta_d, t_last, *, band: float = 0.02,
                     residual_energy: float = float("nan")) -> Metrics:
    """Overshoot [%], settling time to ``band`` (fraction of the step) and residual
    amplitude after ``t_last`` (model time) of a `Response` from theta_0 to theta_d
    (nondimensional tilts)."""
    t = np.asarray(resp.t)
    th = np.asarray(resp.theta)
    tcr = float(resp.theta_cr)
    if bool(resp.collapsed) or not np.all(np.isfinite(th)):
        return Metrics(float("inf"), float("inf"), float("inf"), band, float("inf"),
                       float("inf"), True, tcr)
    span = abs(theta_d - theta_0)
    sgn = np.sign(theta_d - theta_0)
    over = max(0.0, float(np.max(sgn * (th - theta_d)))) / span * 100.0
    err = np.abs(th - theta_d)
    outside = np.nonzero(err > band * span)[0]
    if outside.size == 0:
        ts = 0.0
    elif outside[-1] == t.size - 1:
        ts = float("inf")
    else:
        ts = float(t[outside[-1] + 1])
    after = t >= t_last - 1e-12
    resid = float(np.max(err[after])) if after.any() else float("nan")
    return Metrics(over, ts, ts * float(resp.time_scale), band, resid,
                   float(residual_energy), False, tcr)


def residual_energy(model: AbstractMirrorModel, y, voltage, x_eq):
    """Residual vibration energy about the equilibrium x_eq at the final ``voltage``
    [V]: E(y) - E(x_eq, 0) with the model's `energy` ([J] on the lumped model; >= 0 near
    a stable equilibrium, nonlinear)."""
    yeq = jnp.concatenate([x_eq, jnp.zeros_like(x_eq)])
    return model.energy(y, voltage) - model.energy(yeq, voltage)


def shaped_response(model: AbstractMirrorModel, cmd, *, t_end, n_save: int = 300,
                    options: SimulationOptions | None = None) -> Response:
    """Response of ``model`` to a `ShapedCommand` from its initial state (theta_0, u_0):
    on the lumped model exactly; on another model from its rest state (a command from
    rest) or else a `ValueError`."""
    if isinstance(model, LumpedMirror):
        x0 = jnp.array([cmd.theta_0, cmd.u_0])
    elif cmd.theta_0 == 0.0:
        x0 = None
    else:
        raise ValueError("shaped_response: a command from theta_0 != 0 is defined by the "
                         "lumped model's state; simulate it on a LumpedMirror")
    return simulate_command(model, cmd.voltages, cmd.times[1:], t_end=t_end, x0=x0,
                            n_save=n_save, options=options)


def durations(t_sw):
    starts = jnp.concatenate([jnp.zeros(1), t_sw[:-1]])
    return jnp.maximum(t_sw - starts, 0.0)


def command_residual(model, params, levels, switch_s, x_guess, opts: SimulationOptions):
    """Residual energy at the last switch of a command whose switch times are in SECONDS
    (so perturbed parameters, with another time scale T, see the same physical command),
    from rest at V = 0, about the equilibrium of the model (rebuilt for ``params``) at
    the final level; a dead run (pull-in, failed solve) is penalised."""
    m = model.with_params(params)
    x0 = m.rest_state()
    y0 = jnp.concatenate([x0, jnp.zeros_like(x0)])
    dur = durations(switch_s / params.time_scale)
    _, y_end, dead, _ = segments(m, levels[:-1], dur, y0, opts, None, touch_event=False)
    xe = m.equilibrium(levels[-1], x_guess)
    e = residual_energy(m, y_end, levels[-1], xe)
    return jnp.where(dead, 1e3 * jnp.abs(e) + 1.0, e)
