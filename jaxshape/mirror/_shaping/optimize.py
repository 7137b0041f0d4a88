"""N-step voltage commands optimized by gradient through the simulation of a mirror model
(beyond the dissertation), their residual energy, and their robustness.

Levels and switching times of an N-step command (N = 2, 3, 4) minimise the residual
vibration energy at the last switch (plus a weight on the command duration), peak voltage
bounded, by optax Adam (`jaxshape.numerics.optimize`) through a diffrax simulation of the
model. On the Galerkin ROM (default for the text's mirror: `ROM_MODES` = 3 odd torsion + 1
bending mode) the L-stable Kvaerno5 is used: the higher torsion modes are ~2600 x faster
than the first and only quasi-statically excited, so it takes ~100 accuracy-bound steps
where Tsit5 takes ~11,000 stability-bound ones; final states agree to ~1e-7. Robustness of
any command over +-5 % beam thickness and gap is evaluated by vmap (`robustness`).
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array

from ..._progress import Progress, check_progress
from ...numerics import optimize, require_x64
from .._model import AbstractMirrorModel
from .._static_problem import _arrays, _check_bool, _check_int, _check_real
from .._lumped import LumpedMirror
from .._params import MirrorParams
from .._rom import GalerkinMirror
from .energy_balance import shape_voltage
from .results import OptimizedCommand, Robustness, ShapedCommand
from .simulate import (
    _MAX_LEVELS,
    SimulationOptions,
    check_levels,
    check_model,
    command_residual,
    pad,
)
from .target import target_voltage

ROM_MODES = (3, 1)
"""(odd torsion modes, bending modes) of the ROM that the optimized commands of the
report run through (``galerkin_model(params, *ROM_MODES)``): torsion i = 1, 3, 5 and the
first symmetric bending mode. Its fastest mode (torsion i = 5, omega ~ 13.6 / T at 0 V for
the Chapter 10 mirror) is ~2600 x omega_1; the text's 9 + 3 (omega_max ~ 50 / T) would
need ~4 x more steps per gradient."""


class CommandOptimizer(eqx.Module):
    """Options of `optimize_command`.

    - `n_steps`: levels of the command, N = 2, 3 or 4 (the last holds theta_d).
    - `steps`: Adam steps; `learning_rate`: its initial rate (cosine decay to 5 %).
    - `duration_weight`: weight of (command duration / t_p of the start shaper) added to
      the relative residual energy.
    - `v_max` [V]: bound of the levels (None: the start shaper's peak level).
    - `robust`: average the residual over the 3 x 3 grid of beam thickness and gap
      scaled by 1 +- `perturbation`.
    - `check_gradient`: compare the first step's gradient with central finite
      differences (step 1e-3 in the optimization variables).
    - `options`: `SimulationOptions` of the objective's simulation (None: the model's
      default, `SimulationOptions.default(model, "optimize")`).
    """

    n_steps: int = eqx.field(static=True, default=2)
    steps: int = eqx.field(static=True, default=150)
    learning_rate: float = eqx.field(static=True, default=0.02)
    duration_weight: float = eqx.field(static=True, default=1e-4)
    v_max: float | None = eqx.field(static=True, default=None)
    robust: bool = eqx.field(static=True, default=False)
    perturbation: float = eqx.field(static=True, default=0.05)
    check_gradient: bool = eqx.field(static=True, default=False)
    options: SimulationOptions | None = eqx.field(static=True, default=None)

    def __check_init__(self):
        if self.n_steps not in (2, 3, 4) or isinstance(self.n_steps, bool):
            raise ValueError(f"n_steps = {self.n_steps}: valid values are 2, 3, 4")
        _check_int("steps", self.steps, 1, 100_000)
        _check_real("learning_rate", self.learning_rate, 0.0, 10.0, lo_open=True)
        _check_real("perturbation", self.perturbation, 0.0, 0.5)
        _check_real("duration_weight", self.duration_weight, 0.0, np.inf, hi_open=True)
        _check_bool("robust", self.robust)
        _check_bool("check_gradient", self.check_gradient)
        if self.v_max is not None:
            v = float(self.v_max)
            if not (v > 0 and math.isfinite(v)):
                raise ValueError(f"v_max = {v} V is invalid: must be finite and > 0 V")
        if self.options is not None and not isinstance(self.options, SimulationOptions):
            raise TypeError("CommandOptimizer: options must be a SimulationOptions or None")


def _perturbed(params: MirrorParams, rel: float, n: int = 3):
    """Parameter sets with beam thickness and gap scaled by 1 + {-rel, 0, rel} (n x n
    grid, stacked for vmap)."""
    f = jnp.linspace(-rel, rel, n) if n > 1 else jnp.zeros(1)
    fh, fd = [a.ravel() for a in jnp.meshgrid(f, f, indexing="ij")]
    base = _arrays(params)
    m = fh.shape[0]
    # Every leaf batched (vmap maps all of them).
    batch = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (m,) + jnp.shape(x)), base)
    return eqx.tree_at(lambda p: (p.beam_thickness, p.gap), batch,
                       (base.beam_thickness * (1 + fh), base.gap * (1 + fd)))


def _describe(model) -> str:
    if isinstance(model, GalerkinMirror):
        return (f"GalerkinMirror(n_torsion={model.n_torsion}, n_bending={model.n_bending}, "
                f"electrostatics={model.electrostatics!r})")
    return f"{type(model).__name__}(electrostatics={model.electrostatics!r})"


_residual_jit = eqx.filter_jit(command_residual)


@eqx.filter_jit
def _batch_jit(model, batch, levels, switch_s, x_guess, opts):
    return jax.vmap(lambda p: command_residual(model, p, levels, switch_s, x_guess,
                                               opts))(batch)


def _guess(model, voltage):
    return jax.lax.stop_gradient(model.equilibrium(jax.lax.stop_gradient(voltage)))


def command_residual_energy(model: AbstractMirrorModel, voltages, times_s, *,
                            options: SimulationOptions | None = None):
    """Residual vibration energy at the last switch of the command (levels ``voltages``
    [V] switched at ``times_s`` [s], times_s[0] = 0), from rest at V = 0, about the
    equilibrium of ``model`` at the last level: [J] on `LumpedMirror`, the ROM's
    nondimensional energy units (5.26) on `GalerkinMirror`. Differentiable in voltages
    and times. ``options``: `SimulationOptions` (default: the model's optimization
    settings)."""
    require_x64("mirror.command_residual_energy")
    check_model(model, "command_residual_energy")
    opts = SimulationOptions.default(model, "optimize") if options is None else options
    lv = jnp.asarray(voltages, float)
    check_levels(lv)
    sw = jnp.asarray(times_s, float)[1:]
    k = _MAX_LEVELS - lv.shape[0]
    if k > 0:  # zero-length leading segments: one compilation for N = 1 ... 4 levels
        lv = jnp.concatenate([jnp.broadcast_to(lv[0], (k,)), lv])
        sw = jnp.concatenate([jnp.zeros(k), sw])
    return _residual_jit(model, model.params, lv, sw, _guess(model, lv[-1]), opts)


class _Problem(eqx.Module):
    """Everything the optimization's compiled step needs, as traced arrays (so one
    compilation serves every N, theta_d, bound and weight); the model's structure and the
    solver settings are static."""

    model: AbstractMirrorModel
    params: MirrorParams
    v2: Array
    vmax: Array
    tp_s: Array
    e_scale: Array
    x_guess: Array
    mask: Array
    duration_weight: Array
    opts: SimulationOptions = eqx.field(static=True)


def _unpack(z, pr: _Problem):
    # Logistic onto (0, v_max) for the levels, softplus (units of t_p) for durations;
    # masked-off slots have zero length (padding for N < 4).
    lev = pr.vmax * jax.nn.sigmoid(z[0])
    dur = pr.tp_s * jax.nn.softplus(z[1]) * pr.mask
    return jnp.concatenate([lev, pr.v2[None]]), jnp.cumsum(dur)


def _loss(z, pr: _Problem):
    levels, sw = _unpack(z, pr)
    e = command_residual(pr.model, pr.params, levels, sw, pr.x_guess, pr.opts)
    return e / pr.e_scale + pr.duration_weight * sw[-1] / pr.tp_s


_value_grad = eqx.filter_jit(jax.value_and_grad(_loss))
_objective_jit = eqx.filter_jit(_loss)


def _robust_vg(z, args):
    """Mean value and gradient over the perturbed parameter sets (``sets``), summed in set
    order: the nominal compiled value-and-gradient called once per set, from Python.

    One compiled program serves the nominal and the robust runs (issue 18): the robust
    mean as one program (a scan of the nominal step, or a vmap inside the gradient:
    measured 264 s vs ~90 s to compile under load) was a second compilation of the
    largest program of sec-10-opt. The sums are the same float64 additions in the same
    order (NumPy on the host), so the values equal the scan's."""
    pr, sets = args
    vg = eqx.filter_jit(_value_grad)  # the wrapper the optimize driver compiles
    v_sum, g_sum = None, None
    for p in sets:
        v, g = vg(z, eqx.tree_at(lambda r: r.params, pr, p))
        v, g = np.asarray(v), tuple(np.asarray(a) for a in g)
        if v_sum is None:
            v_sum, g_sum = 0.0 + v, tuple(0.0 + a for a in g)
        else:
            v_sum, g_sum = v_sum + v, tuple(x + a for x, a in zip(g_sum, g))
    m = len(sets)
    return jnp.asarray(v_sum / m), tuple(jnp.asarray(a / m) for a in g_sum)


def _parameter_sets(batch) -> list:
    """The stacked parameter sets of `_perturbed` as a list of `MirrorParams` (host
    slicing and one transfer each: no compilation)."""
    leaves, treedef = jax.tree_util.tree_flatten(batch)
    host = [np.asarray(x) for x in leaves]
    m = host[0].shape[0]
    return [jax.tree_util.tree_unflatten(treedef, [jnp.asarray(x[i]) for x in host])
            for i in range(m)]

_OPTIMIZERS: dict = {}


def _adam(lr, steps):
    # One optax object per (learning rate, steps). Cosine decay to 5 % settles the iterate
    # (a constant rate oscillates about the minimum: measured at N = 4).
    key = (lr, steps)
    if key not in _OPTIMIZERS:
        _OPTIMIZERS[key] = optax.adam(optax.cosine_decay_schedule(lr, steps, alpha=0.05))
    return _OPTIMIZERS[key]


def _fd_check(z, g, pr, nlev, h: float = 1e-3):
    # Central differences of the compiled objective in each active variable: level and
    # duration of every non-padded slot (a forward-only compilation, shared by all N).
    out = []
    for part in (0, 1):
        for i in range(nlev):
            def shift(d, part=part, i=i):
                zz = [z[0], z[1]]
                zz[part] = zz[part].at[i].add(d)
                return tuple(zz)

            fd = (float(_objective_jit(shift(h), pr)) - float(_objective_jit(shift(-h), pr)))
            fd /= 2 * h
            ad = float(g[part][i])
            out.append((("level", "duration")[part], i, ad, fd, abs(ad / fd - 1)))
    return out


def _start_model(model) -> LumpedMirror:
    if isinstance(model, LumpedMirror):
        return model
    q = np.asarray(model.quality_factor, float).reshape(-1)
    return LumpedMirror(model.params, float(q[0]) if q.size else np.inf)


def optimize_command(model: AbstractMirrorModel, theta_d,
                     optimizer: CommandOptimizer | None = None, *,
                     start: ShapedCommand | None = None,
                     init: OptimizedCommand | None = None,
                     progress=None) -> OptimizedCommand:
    """Optimize the levels [V] and switching times [s] of an N-step command that moves
    ``model`` (`GalerkinMirror`, e.g. ``galerkin_model(params, *ROM_MODES)``, or
    `LumpedMirror`) from rest to the nondimensional tilt theta_d, by gradient (optax
    Adam through `jaxshape.numerics.optimize`) through a diffrax simulation of the model.

    Objective: residual vibration energy at the last switch (nonlinear, about the target
    equilibrium of the model) over the target's `Target.energy_scale` (1/2 k11
    theta_cr^2 theta_d^2 lumped, sum Lambda_i p_i^2 ROM), plus ``duration_weight`` x
    (command duration / t_p of the start shaper). The last level holds theta_d statically
    on the model (`target_voltage`); the others are bounded to [0, v_max] (default: the
    start shaper's peak level). Durations are positive (softplus). Options
    (`CommandOptimizer`): N, steps, learning rate, duration weight, bound, robust
    (3 x 3 grid of beam thickness and gap scaled by 1 +- perturbation), gradient check;
    None: ``CommandOptimizer()``.

    - ``start``: the energy-balance shaper to start from (default: `shape_voltage` on the
      lumped model of the same parameters, with the first quality factor); its first
      interval is split into N - 1 equal steps at V_1.
    - ``init``: start from this N-step command instead (e.g. the nominal optimum as the
      start of the robust variant).
    - ``progress``: False/None, True (a tqdm bar) or ``progress(done, total, message)``,
      one update per step.
    """
    require_x64("mirror.optimize_command")
    check_model(model, "optimize_command")
    optimizer = CommandOptimizer() if optimizer is None else optimizer
    if not isinstance(optimizer, CommandOptimizer):
        raise TypeError(f"optimize_command: optimizer must be a CommandOptimizer, got "
                        f"{type(optimizer).__name__}")
    check_progress(progress, "optimize_command")
    o = optimizer
    n_steps = o.n_steps
    opts = SimulationOptions.default(model, "optimize") if o.options is None else o.options
    params = _arrays(model.params)
    if start is None:
        start = shape_voltage(_start_model(model), theta_d, simulate=False)
    tg = target_voltage(model, theta_d)
    v2, xg, e_scale = tg.voltage, tg.x, tg.energy_scale
    vmax = float(np.max(start.voltages)) if o.v_max is None else float(o.v_max)
    if vmax <= 0 or not math.isfinite(vmax):
        raise ValueError(f"v_max = {vmax} V is invalid: must be finite and > 0 V")
    # the holding level itself is never above the bound's meaning
    vmax = max(vmax, float(v2))
    T = params.time_scale
    tp_s = float(start.times_s[1])
    nlev = n_steps - 1
    slots = _MAX_LEVELS - 1
    lev0 = np.full(slots, min(float(start.voltages[0]), vmax * 0.999))
    dur0 = np.full(slots, tp_s / nlev)
    if init is not None:
        if len(init.voltages) != n_steps:
            raise ValueError(f"init has {len(init.voltages)} levels: n_steps = {n_steps} "
                             "needs the same number")
        lev0[:nlev] = np.clip(np.asarray(init.voltages[:-1], float), 1e-3 * vmax,
                              0.999 * vmax)
        dur0[:nlev] = np.maximum(np.diff(np.asarray(init.times_s, float)), 1e-3 * tp_s)
    mask = (np.arange(slots) < nlev).astype(float)
    z = (jnp.asarray(np.log(lev0 / (vmax - lev0))), jnp.asarray(np.log(np.expm1(dur0 / tp_s))))
    pr = _Problem(model, params, jnp.asarray(v2, float), jnp.asarray(vmax),
                  jnp.asarray(tp_s), jnp.asarray(e_scale, float), jnp.asarray(xg, float),
                  jnp.asarray(mask), jnp.asarray(o.duration_weight), opts)
    if o.robust:
        args, vg = (pr, _parameter_sets(_perturbed(params, o.perturbation))), _robust_vg
    else:
        args, vg = pr, _value_grad
    gcheck = None
    if o.check_gradient and not o.robust:
        # the first step's gradient (the same compiled program the driver runs)
        _, g0 = eqx.filter_jit(vg)(z, args)
        gcheck = _fd_check(z, g0, pr, nlev)
    desc = f"optimize_command N={n_steps}" + (" robust" if o.robust else "")
    with Progress(progress, total=o.steps, desc=desc) as bar:
        # robust: vg calls the compiled nominal step per set (jit=False: not retraced)
        res = optimize(None, z, args, optimizer=_adam(float(o.learning_rate), int(o.steps)),
                       max_steps=int(o.steps), value_and_grad=vg, loop="python",
                       jit=not o.robust,
                       callback=(lambda k, v: bar.update(1, J=f"{v:.3e}"))
                       if bar.active else None)
    levels, sw = _unpack(res.params, pr)
    levels, sw = np.asarray(levels), np.asarray(sw)
    # Drop the zero-length padding slots.
    keep = np.concatenate([mask > 0, [True]])
    levels, sw = levels[keep], sw[mask > 0]
    lvp, swp = (jnp.asarray(a) for a in pad(levels, sw))
    e_nom = float(_residual_jit(model, params, lvp, swp, pr.x_guess, opts))
    times_s = np.concatenate([[0.0], sw])
    return OptimizedCommand(levels, times_s / float(T), times_s,
                            np.asarray(res.history["value"]), e_nom, vmax, o.robust,
                            _describe(model), e_nom / float(e_scale), gcheck,
                            int(res.iterations), int(res.best_iteration))


def robustness(model: AbstractMirrorModel, voltages, times_s, *, perturbation: float = 0.05,
               n: int = 3, options: SimulationOptions | None = None,
               progress=None) -> Robustness:
    """Residual energy of a command (levels ``voltages`` [V], switch times ``times_s``
    [s], times_s[0] = 0) on ``model`` over the n x n grid of beam thickness and gap
    scaled by 1 +- ``perturbation`` (vmap; the model rebuilt for each set by
    `AbstractMirrorModel.with_params`): [J] lumped, ROM energy units on the ROM.
    Commands are padded to 4 levels (one compilation for N = 2, 3, 4). ``progress``:
    False/None, True or ``progress(done, total, message)`` (one update when the batch
    is done: it is one compiled call)."""
    require_x64("mirror.robustness")
    check_model(model, "robustness")
    check_progress(progress, "robustness")
    _check_int("n", n, 1, 101)
    _check_real("perturbation", perturbation, 0.0, 0.5)
    opts = SimulationOptions.default(model, "optimize") if options is None else options
    params = _arrays(model.params)
    lv0 = jnp.asarray(voltages, float)
    check_levels(lv0)
    with Progress(progress, total=1, desc="robustness") as bar:
        batch = _perturbed(params, perturbation, n)
        lv, sw = pad(np.asarray(voltages, float), np.asarray(times_s, float)[1:])
        lv, sw = jnp.asarray(lv), jnp.asarray(sw)
        xg = model.equilibrium(lv[-1])
        e = _batch_jit(model, batch, lv, sw, xg, opts)
        e = np.asarray(e)
        bar.update(1, worst=f"{float(np.max(e)):.3e}")
    return Robustness(np.asarray(batch.beam_thickness / params.beam_thickness - 1),
                      np.asarray(batch.gap / params.gap - 1), e)
