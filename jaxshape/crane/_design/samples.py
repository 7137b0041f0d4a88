"""Plant uncertainty samples and the residual-sway criterion of the robust designs
(issue 20): `UncertaintySamples` / `uncertainty_samples` (cable-length error and offset,
kbar, payload mass), `residual_after_stop` (max |sway| over
[t_stop + settle, t_stop + settle + W], vmapped over the samples) and `default_window`."""


import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ...numerics import require_x64
from .._models import AbstractCraneModel, FourBar
from .._params import CraneParams
from .._profiles import PiecewiseConstantAcceleration
from .._shapers import HoistPlan, linear_frequency
from .._simulate import simulate
from .checks import check_model, check_pos


class UncertaintySamples(eqx.Module):
    """Plant samples for a robust design: stacked `CraneParams` (leading axis N) and per
    sample the true cable length L_s(t) = (1 + cable_errors_s) L(t) + cable_offsets_s [m]
    for the planned L(t). Build it with `uncertainty_samples`."""

    params: CraneParams
    cable_errors: jax.Array
    cable_offsets: jax.Array

    @property
    def size(self) -> int:
        """N, the number of samples."""
        return int(self.cable_errors.shape[0])


def uncertainty_samples(params: CraneParams, cable_errors=(0.0,), *, cable_offsets=(0.0,),
                        kbars=None, payload_masses=None) -> UncertaintySamples:
    """The outer product of relative cable-length errors [1] (e.g. -0.1 ... 0.1 for
    +-10 %), absolute cable-length offsets [m], radii of gyration ``kbars`` [m] and payload
    masses [kg] (None: the nominal value; the sway does not depend on the mass unless the
    crane has damping, but it is accepted so a stated uncertainty can be sampled as is)."""
    def arr(x, what, lo=-np.inf, strict=False):
        a = np.atleast_1d(np.asarray(x, float))
        if a.ndim != 1 or a.size == 0 or not np.all(np.isfinite(a)) or \
                np.any(a <= lo if strict else a < lo):
            raise ValueError(f"uncertainty_samples: {what} = {x!r}: need a non-empty list of "
                             f"finite values {'>' if strict else '>='} {lo:g}")
        return a

    e = arr(cable_errors, "cable_errors", -1.0, strict=True)
    o = arr(cable_offsets, "cable_offsets")
    kb = arr(params.radius_of_gyration if kbars is None else kbars, "kbars", 0.0, True)
    m = arr(params.payload_mass if payload_masses is None else payload_masses,
            "payload_masses", 0.0, True)
    E, O, K, M = (g.ravel() for g in np.meshgrid(e, o, kb, m, indexing="ij"))
    ps = jax.tree_util.tree_map(lambda x: jnp.full(E.shape, x, dtype=float), params)
    ps = eqx.tree_at(lambda p: (p.radius_of_gyration, p.payload_mass), ps,
                     (jnp.asarray(K), jnp.asarray(M)))
    return UncertaintySamples(ps, jnp.asarray(E), jnp.asarray(O))


def _perturbed_hoist(prof, err, off):
    """L_s(t) = (1 + err) L(t) + off for a piecewise-constant-acceleration hoist profile."""
    if not isinstance(prof, PiecewiseConstantAcceleration):
        raise TypeError("robust designs need the hoist as a PiecewiseConstantAcceleration "
                        f"(a HoistPlan's profile), got {type(prof).__name__}")
    s = 1.0 + err
    return eqx.tree_at(lambda p: (p.initial_position, p.initial_velocity, p.levels), prof,
                       (s * prof.initial_position + off, s * prof.initial_velocity,
                        s * prof.levels))


def _pad_profile(prof, multiple):
    """The same motion with zero-jump switches appended, to a multiple of `multiple`
    switches (shapers of different lengths then share one compiled simulation)."""
    k = prof.switch_times.shape[0]
    n = max(multiple, -(-k // multiple) * multiple)
    if n == k:
        return prof
    t = jnp.concatenate([prof.switch_times, jnp.full((n - k,), prof.switch_times[-1])])
    lv = jnp.concatenate([prof.levels, jnp.full((n - k,), prof.levels[-1])])
    return PiecewiseConstantAcceleration(t, lv, prof.initial_position, prof.initial_velocity,
                                         prof.start_time)


def _window_offsets(trolley, hoist_prof, samples, settle, window, n, rtol, model):
    """x_s(t_k) [m]: payload CG offset from the trolley at t_k = t_stop + settle + k W/(n-1)
    for each sample (vmapped four-bar simulations)."""
    stop = trolley.switch_times[-1]
    ts = stop + settle + jnp.linspace(0.0, 1.0, n) * window

    def one(p, e, o):
        # from t = -1 s (at rest: nothing moves before the profiles' first switch): a switch
        # at the initial time t0 = 0 made the JVP through simulate non-finite (lineax
        # refused it) when a triangular hoist move was sampled
        sol = simulate(model, p, trolley, _perturbed_hoist(hoist_prof, e, o),
                       (-1.0, ts[-1]), saveat=ts, rtol=rtol, atol=rtol, check_limits=False,
                       throw=False)
        # a failed solve (NaN) must not read as a small residual
        x = sol.payload_offset[:, 0]
        # (the code's integer value: simulate's result enumeration extends diffrax's)
        ok = sol.result._value == diffrax.RESULTS.successful._value
        return jnp.where(ok, x, jnp.inf)

    return jax.vmap(one)(samples.params, samples.cable_errors, samples.cable_offsets), stop


@eqx.filter_jit
def _window_offsets_jit(trolley, hoist_prof, samples, settle, window, n, rtol, model):
    return _window_offsets(trolley, hoist_prof, samples, settle, window, n, rtol, model)


def default_window(params: CraneParams, hoist: HoistPlan, samples: UncertaintySamples,
                   periods=2.0):
    """W [s]: ``periods`` times the longest linear sway period 2 pi / omega(L) (3.22) over
    the samples' cable lengths at the end of the hoist plan (where the motion after the
    stop is a free oscillation)."""
    prof = hoist.profile
    t_end = float(hoist.end_time())
    L_end = float(prof.position(jnp.asarray([t_end]))[0])
    Ls = (1 + np.asarray(samples.cable_errors)) * L_end + np.asarray(samples.cable_offsets)
    kb = np.asarray(samples.params.radius_of_gyration)
    om = [float(linear_frequency(eqx.tree_at(lambda p: p.radius_of_gyration, params,
                                             float(k)), float(L)))
          for L, k in {(float(L), float(k)) for L, k in zip(Ls, kb)}]
    return float(periods * 2 * np.pi / min(om))


def residual_after_stop(params: CraneParams, trolley, hoist: HoistPlan,
                        samples: UncertaintySamples | None = None, *, settle=5.0,
                        window=None, n=800, rtol=1e-9,
                        model: AbstractCraneModel = FourBar()):  # noqa: B008
    """Residual sway [m] of a trolley command, per uncertainty sample: the criterion metric

        r_s = max |x_s(t)| over t in [t_stop + settle, t_stop + settle + W],

    x_s the payload CG's horizontal offset from the trolley (the trolley is at rest after
    t_stop, so this is the distance from the rest position), computed by the four-bar
    model (`FourBar`, `simulate`) on ``n`` equally spaced times. ``settle`` [s] = 5 for the
    industrial criterion "within +-50 mm of rest within 5 s after the trolley stops"; W
    (``window``) defaults to `default_window` (two periods of the slowest sample: after the
    hoist has stopped the sway is a free oscillation, so its maximum over two periods is
    its maximum for all later times). ``trolley``: a `PiecewiseConstantAcceleration` (e.g.
    ``command.trolley`` or ``design.profile(...)``); the hoist must have stopped by
    t_stop + settle. ``model``: the crane model simulated (any `AbstractCraneModel`,
    default `FourBar`). Returns (r (N,) [m], t_stop [s]).
    """
    require_x64("crane.residual_after_stop")
    check_model("residual_after_stop", model)
    samples = uncertainty_samples(params) if samples is None else samples
    check_pos("residual_after_stop", "settle", settle, zero_ok=True)
    if not (isinstance(n, int) and n >= 2):
        raise ValueError(f"residual_after_stop: n = {n!r} must be an integer >= 2")
    window = default_window(params, hoist, samples) if window is None else window
    check_pos("residual_after_stop", "window", window)
    stop = float(trolley.switch_times[-1])
    if float(hoist.end_time()) > stop + settle + 1e-9:
        raise ValueError(f"residual_after_stop: the hoist moves until {float(hoist.end_time()):.3f}"
                         f" s, after t_stop + settle = {stop + settle:.3f} s; the residual is "
                         "defined once both have stopped")
    args = (_pad_profile(trolley, 16), _pad_profile(hoist.profile, 8))
    w = (jnp.asarray(settle, float), jnp.asarray(window, float))
    x, stop = _window_offsets_jit(*args, samples, *w, n, rtol, model)
    r = np.max(np.abs(np.asarray(x)), axis=1)
    for i in np.flatnonzero(~np.isfinite(r)):
        # a lane whose solve failed inside the vmapped batch (seen once, for one of 21
        # lanes that succeeds on its own): solved again alone at a 10x tighter rtol; still
        # failing stays inf (never read as a small residual)
        one = jax.tree_util.tree_map(lambda a, i=i: a[i:i + 1], samples)
        xi, _ = _window_offsets_jit(*args, one, *w, n, rtol / 10, model)
        r[i] = np.max(np.abs(np.asarray(xi)))
    return r, float(stop)
