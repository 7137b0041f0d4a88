"""Frequency and force responses: continuation of the equilibria of the modulation
equations (and, with ``method="shooting"``, of the periodic orbits of (7.8)); isolas."""

from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..._progress import Progress, check_progress
from ...numerics import require_x64
from ...numerics._continuation import PseudoArclength, continuation, switch_branch
from .._static_problem import _check_real
from .._lumped import LumpedMirror
from .checks import Case, _check_continuation, _check_q, _lumped, _prepared
from .multiple_scales import modulation_equations
from .results import FrequencyResponse, ResponseBranch
from .shooting import _shooting_response


# ------------------------------------------------------------------ continuation
def _mod_res_sigma(x, p, args):
    eqs, v_ac = args
    return eqs.rate(x, p, v_ac)


def _mod_res_vac(x, p, args):
    eqs, sigma = args
    return eqs.rate(x, sigma, p)


@eqx.filter_jit
def _amplitudes_of(eqs, xs):
    return jax.vmap(eqs.amplitudes)(xs)


def _branch_amplitudes(eqs, xs):
    """Mode amplitudes 2 |Z_j| at every point of a branch, (N, modes): one compiled call
    (point by point, the eager ops were a dispatch each, and a compilation each in a
    fresh process)."""
    xs = np.asarray(xs, dtype=float)
    if xs.shape[0] == 0:
        return np.zeros((0, len(eqs.active)))
    return np.asarray(_amplitudes_of(eqs, jnp.asarray(xs)))


def _mms_branches(eqs, res_fn, p0, p1, args, x_scale, p_scale, ds, steps, a_max,
                  branch_switch=True, bar=None):
    kind = "sigma" if res_fn is _mod_res_sigma else "v_ac"

    def stop(x, p):
        if bar is not None:  # called once per accepted continuation step
            bar.update(1, f"{kind} = {p:.5g}")
        return bool(np.max(2.0 * np.abs(x[0::2] + 1j * x[1::2])) > a_max)

    n = eqs.n_state
    scale = np.concatenate([np.full(n, x_scale), [p_scale]])
    direction = 1 if p1 > p0 else -1
    br = continuation(res_fn, jnp.zeros(n), p0, args,
                      stepping=PseudoArclength(ds, ds_max=8 * ds), steps=steps,
                      p_min=min(p0, p1), p_max=max(p0, p1), direction=direction,
                      scale=scale, stop=stop)
    out = [br]
    if br.message != "left the parameter interval" or \
            abs(br.p[-1] - p1) > abs(br.p[-1] - p0):
        # The curve did not come back to the far end (e.g. stopped at a_max on the
        # softening branch): continue also from the far end, until it meets the first.
        first = np.concatenate([br.x, br.p[:, None]], axis=1) / scale

        def stop2(x, p):
            zz = np.concatenate([x, [p]]) / scale
            return stop(x, p) or bool(np.min(np.linalg.norm(first - zz, axis=1)) < 0.5 * ds)

        br2 = continuation(res_fn, jnp.zeros(n), p1, args,
                           stepping=PseudoArclength(ds, ds_max=8 * ds), steps=steps,
                           p_min=min(p0, p1), p_max=max(p0, p1), direction=-direction,
                           scale=scale, stop=stop2, throw=False)
        if len(br2.p) > 2:
            out.append(br2)
    n_plain = len(out)
    if branch_switch:
        # One direction per branch point: with the Z_1 -> -Z_1 symmetry of (9.15) the
        # other leads to the mirror image of the same physical solution.
        for q in br.of_kind("branch-point"):
            zq = np.concatenate([q.x, [q.p]]) / scale
            if any(np.min(np.linalg.norm(np.concatenate([b.x, b.p[:, None]], 1) / scale - zq,
                                         axis=1)) < 16 * ds for b in out[n_plain:]):
                continue  # a branch already found runs through this branch point
            try:
                nb = switch_branch(res_fn, q, args,
                                   stepping=PseudoArclength(ds, ds_max=8 * ds),
                                   direction=1, scale=scale,
                                   steps=steps, p_min=min(p0, p1), p_max=max(p0, p1),
                                   stop=stop, throw=False)
            except RuntimeError:
                continue
            if len(nb.p) > 2:
                out.append(nb)
    res = []
    for k, b in enumerate(out):
        amps = _branch_amplitudes(eqs, b.x)
        res.append(ResponseBranch(parameter=b.p, amplitudes=amps, stable=b.stable,
                                  points=b.points, branch=b,
                                  label="main" if k == 0 else ("from far end" if k < n_plain
                                                               else f"switched-{k}"),
                                  kind=kind, modulation=eqs))
    return res


@eqx.filter_jit
def _newton_grid(eqs, sig, x0, v_ac):
    from ...numerics import RESULTS, newton_solve

    def one(s, x):
        y, r = newton_solve(lambda x, a: eqs.rate(x, s, v_ac), x, None, rtol=1e-10,
                            atol=1e-10, max_steps=60)
        return y, (r == RESULTS.successful) & jnp.all(jnp.isfinite(y))

    return jax.vmap(one)(sig, x0)


def _state_on_branches(branches, p, x, tol):
    """Whether the state x at parameter p lies (within tol) on one of the branches:
    linear interpolation of the branch state between the two points bracketing p."""
    for b in branches:
        bp, bx = np.asarray(b.branch.p), np.asarray(b.branch.x)
        for k in range(len(bp) - 1):
            lo, hi = min(bp[k], bp[k + 1]), max(bp[k], bp[k + 1])
            if lo <= p <= hi:
                w = 0.0 if hi == lo else (p - bp[k]) / (bp[k + 1] - bp[k])
                if np.linalg.norm(bx[k] + w * (bx[k + 1] - bx[k]) - x) < tol:
                    return True
    return False


def find_isolated_branches(fr: FrequencyResponse, v_ac, sigmas, *,
                           a1_seeds=(0.005, 0.01, 0.02, 0.04, 0.08, 0.16, 0.32),
                           a2_seeds=(0.0005, 0.002, 0.008, 0.03), n_phase: int = 4,
                           ds: float = 0.05, steps: int = 800, a_max: float = 0.6):
    """Solution branches of a multiple-scales frequency response that continuation from
    the ends cannot reach (isolas). A vmapped Newton solve of the modulation equations
    at every ``sigmas`` [1/T] from a polar grid of seeds (amplitudes ``a1_seeds``,
    ``a2_seeds`` x ``n_phase`` phases each) collects all equilibria it finds; those
    not on a branch of ``fr`` are continued in both directions (a closed curve stops
    where it returns). Returns (list of `ResponseBranch` labelled "isola-k", number of
    converged Newton solves, number of off-branch solutions)."""
    require_x64("mirror.find_isolated_branches")
    eqs = fr.modulation
    n = eqs.n_state
    phases = np.arange(n_phase) * 2 * np.pi / n_phase + 0.3
    seeds = []
    for a1 in a1_seeds:
        for p1 in phases:
            z1 = [0.5 * a1 * np.cos(p1), 0.5 * a1 * np.sin(p1)]
            if n == 2:
                seeds.append(z1)
                continue
            for a2 in a2_seeds:
                for p2 in phases:
                    seeds.append(z1 + [0.5 * a2 * np.cos(p2), 0.5 * a2 * np.sin(p2)])
    seeds = np.array(seeds)
    sigmas = np.asarray(sigmas, dtype=float)
    S = np.repeat(sigmas, len(seeds))
    X = np.tile(seeds, (len(sigmas), 1))
    vac = jnp.asarray(float(v_ac))
    y, ok = _newton_grid(eqs, jnp.asarray(S), jnp.asarray(X), vac)
    y, ok = np.asarray(y), np.asarray(ok)
    x_scale = 0.05
    off = []
    known = list(fr.branches)
    for s_ in sigmas:
        sel = ok & (S == s_)
        for x_ in np.unique(np.round(y[sel], 8), axis=0):  # distinct solutions at s_
            if np.max(2.0 * np.hypot(x_[0::2], x_[1::2])) > a_max:
                continue
            if _state_on_branches(known, s_, x_, 0.01 * x_scale):
                continue
            off.append((s_, x_))
    n_off = len(off)
    omega = np.asarray(eqs.omega)
    w_r = float(omega[eqs.resonant])
    p_scale = w_r / (2.0 * 250.0)
    scale = np.concatenate([np.full(n, x_scale), [p_scale]])
    p_lo, p_hi = float(sigmas.min()), float(sigmas.max())
    found = []
    for s_, x_ in off:
        if _state_on_branches(known + found, s_, x_, 1e-3 * x_scale):
            continue  # on an isola already continued
        def cont(direction, n_steps, x_=x_, s_=s_):
            return continuation(_mod_res_sigma, jnp.asarray(x_), s_, (eqs, vac),
                                stepping=PseudoArclength(ds, ds_max=8 * ds),
                                steps=n_steps, p_min=p_lo - 0.5 * (p_hi - p_lo),
                                p_max=p_hi + 0.5 * (p_hi - p_lo), direction=direction,
                                scale=scale, throw=False, detect=False)

        # A candidate off a coarse known branch only by interpolation error continues
        # along that branch: a genuine isola never does. A short run decides.
        probe = cont(1, 12)
        if len(probe.p) < 2 or np.mean([_state_on_branches(known, pp, xx, 0.05 * x_scale)
                                        for pp, xx in zip(probe.p, probe.x)]) > 0.2:
            continue
        parts = []
        for direction in (1, -1):
            br = continuation(_mod_res_sigma, jnp.asarray(x_), s_, (eqs, vac),
                              stepping=PseudoArclength(ds, ds_max=8 * ds),
                              steps=steps, p_min=p_lo - 0.5 * (p_hi - p_lo),
                              p_max=p_hi + 0.5 * (p_hi - p_lo), direction=direction,
                              scale=scale, throw=False)
            parts.append(br)
            if br.message.startswith("closed curve"):
                break
        for br in parts:
            if len(br.p) < 2:
                continue
            amps = _branch_amplitudes(eqs, br.x)
            found.append(ResponseBranch(parameter=br.p, amplitudes=amps, stable=br.stable,
                                        points=br.points, branch=br,
                                        label=f"isola-{len(found)}", kind="sigma",
                                        modulation=eqs))
    return found, int(ok.sum()), n_off


def _checked_inputs(model, where, method, ds, steps, a_max, num_steps, branch_switch,
                    progress):
    """The checks `frequency_response` and `force_response` share; returns the model
    prepared for the responses (a small-angle `LumpedMirror` with finite Q)."""
    check_progress(progress, where)
    model = _prepared(_lumped(model, where, small_angle=True))
    if method not in ("multiple-scales", "shooting"):
        raise ValueError(f"method = {method!r}: valid values are 'multiple-scales' and "
                         "'shooting'")
    _check_q(model, where)
    _check_continuation(ds, steps, a_max, num_steps, branch_switch)
    return model


def frequency_response(model: LumpedMirror, v_dc, v_ac, *, sigma_range=(-1.5e-3, 5e-4),
                       method: Literal["multiple-scales", "shooting"] = "multiple-scales",
                       case: Case = "primary", ds: float = 0.05, steps: int = 800,
                       a_max: float = 0.6, num_steps: int = 128,
                       branch_switch: bool = True, progress=False) -> FrequencyResponse:
    """Frequency-response curves of the lumped mirror ``model`` (a `LumpedMirror` with
    finite quality factors and small-angle electrostatics) under V = V_dc + V_ac
    cos(Omega t), ``v_dc``, ``v_ac`` in V.

    ``sigma_range`` [1/T]: detuning interval, Omega = omega_r + sigma (omega_r = omega_1
    for ``case`` "primary"/"internal-first", omega_2 for "internal-second"). The branch is
    continued by pseudo-arclength from the low-amplitude end ``sigma_range[0]``; folds,
    Hopf and branch points are located, and with ``branch_switch`` the branches through
    branch points (the two-mode solutions of (9.15)) are continued too.

    ``method="multiple-scales"``: equilibria of the modulation equations (8.24) /
    (9.13) / (9.15), stability from their Jacobian. ``method="shooting"``: periodic
    orbits of (7.8) itself (period 2 pi/Omega; 4 pi/Omega for "internal-second", whose
    mode 1 responds at Omega/2), continued in sigma, stability from Floquet multipliers;
    amplitudes are the modal harmonic amplitudes (theta-normalised like (8.22)).

    ``progress``: ``True`` (a tqdm bar) or a callable ``progress(done, total, message)``,
    called once per continuation step (the shooting response takes seconds per step).
    The result prints its values and gives SI units (`FrequencyResponse.omega_hz`,
    `ResponseBranch.frequency_hz`, `ResponseBranch.amplitudes_rad`).

    Raises TypeError for a model other than `LumpedMirror`, ValueError for an infinite
    Q, v_dc <= 0 or v_dc + v_ac >= V_p, RuntimeError when the continuation fails (no
    silently truncated curve).
    """
    require_x64("mirror.frequency_response")
    where = "mirror.frequency_response"
    model = _checked_inputs(model, where, method, ds, steps, a_max, num_steps,
                            branch_switch, progress)
    s0, s1 = map(float, sigma_range)
    if not (np.isfinite(s0) and np.isfinite(s1) and s0 < s1):
        raise ValueError(f"sigma_range = {sigma_range!r}: must be finite and increasing")
    eqs = modulation_equations(model, v_dc, case=case, v_ac=v_ac)
    omega = np.asarray(eqs.omega)
    w_r = float(omega[eqs.resonant])
    p_scale = w_r / (2.0 * float(np.max(np.asarray(model.quality_factor))))
    vac = jnp.asarray(float(v_ac))
    with Progress(progress, None, desc=where) as bar:
        bar = bar if bar.active else None
        if method == "multiple-scales":
            brs = _mms_branches(eqs, _mod_res_sigma, s0, s1, (eqs, vac), 0.05, p_scale, ds,
                                steps, a_max, branch_switch, bar)
            return FrequencyResponse("multiple-scales", case, brs, omega, eqs)
        return _shooting_response(model, v_dc, eqs, "sigma", s0, s1, vac, None, p_scale, ds,
                                  steps, a_max, num_steps, bar=bar)


def force_response(model: LumpedMirror, v_dc, sigma, *, v_ac_range=(1e-3, 0.6),
                   method: Literal["multiple-scales", "shooting"] = "multiple-scales",
                   case: Case = "primary", ds: float = 0.05, steps: int = 800,
                   a_max: float = 0.6, num_steps: int = 128,
                   branch_switch: bool = True, progress=False) -> FrequencyResponse:
    """Force-response curves (amplitude vs V_ac [V]) of the lumped ``model`` at ``v_dc``
    [V] and fixed detuning ``sigma`` [1/T] (Fig 8.4, Fig 9.10); folds are the jump
    voltages. ``progress`` as in `frequency_response`. See `frequency_response`."""
    require_x64("mirror.force_response")
    where = "mirror.force_response"
    model = _checked_inputs(model, where, method, ds, steps, a_max, num_steps,
                            branch_switch, progress)
    _check_real("sigma", sigma)
    v0, v1 = map(float, v_ac_range)
    if not (0 <= v0 < v1 < np.inf):
        raise ValueError(f"v_ac_range = {v_ac_range!r}: must satisfy 0 <= start < end")
    eqs = modulation_equations(model, v_dc, case=case, v_ac=v1)
    omega = np.asarray(eqs.omega)
    sig = jnp.asarray(float(sigma))
    with Progress(progress, None, desc=where) as bar:
        bar = bar if bar.active else None
        if method == "multiple-scales":
            brs = _mms_branches(eqs, _mod_res_vac, v0, v1, (eqs, sig), 0.05, 0.05, ds,
                                steps, a_max, branch_switch, bar)
            return FrequencyResponse("multiple-scales", case, brs, omega, eqs)
        return _shooting_response(model, v_dc, eqs, "v_ac", v0, v1, None, sig, 0.05, ds,
                                  steps, a_max, num_steps, bar=bar)


