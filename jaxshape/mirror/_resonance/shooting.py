"""Periodic orbits of (7.8) by shooting and pseudo-arclength continuation (beyond the
dissertation), seeded by the multiple-scales solution; modal harmonic amplitudes."""

import diffrax
import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ...numerics._continuation import PseudoArclength, continuation
from ...numerics._periodic import ShootingResidual, flow
from .multiple_scales import _rate_at
from .results import FrequencyResponse, ResponseBranch
from .time_domain import _vf_forced


def _vf_sigma(t, y, pa):
    sigma, (mirror, v_dc, v_ac, w_r, _n) = pa
    return _vf_forced(t, y, (mirror, v_dc, v_ac, w_r + sigma))


def _period_sigma(sigma, args):
    _, _, _, w_r, n_per = args
    return n_per * 2.0 * jnp.pi / (w_r + sigma)


def _vf_vac(t, y, pa):
    v_ac, (mirror, v_dc, omega, _n) = pa
    return _vf_forced(t, y, (mirror, v_dc, v_ac, omega))


def _period_vac(v_ac, args):
    _, _, omega, n_per = args
    return n_per * 2.0 * jnp.pi / omega


@eqx.filter_jit
def _orbit_harmonics(vf, y0, period, args, num_steps, n_per, phi_left, m_eff, harmonics):
    """Modal harmonic amplitudes of a periodic orbit: a_j = 2 |w_j M Y_{k_j}| / m_j with
    Y_k the Fourier coefficient at k Omega of (theta, u) over the orbit."""
    ts = jnp.linspace(0.0, period, num_steps + 1)[:-1]
    ys = flow(vf, y0, 0.0, period, args, num_steps=num_steps,
              saveat=diffrax.SaveAt(ts=ts))
    x = ys[:, :2]
    omega = 2.0 * jnp.pi * n_per / period
    out = []
    for j, k in enumerate(harmonics):
        Y = jnp.mean(x * jnp.exp(-1j * k * omega * ts)[:, None], axis=0)
        out.append(2.0 * jnp.abs(phi_left[:, j] @ Y) / m_eff[j])
    return jnp.stack(out)


def _mms_guess_state(eqs, x_mod, sigma, v_ac, n_per, period):
    """Initial state (theta, u, theta', u') at t = 0 of the orbit predicted by the
    multiple-scales solution (first order)."""
    t = jnp.array([0.0])
    h = 1e-3 * period
    th = eqs.response(jnp.asarray(x_mod), sigma, v_ac, jnp.array([0.0, h]))
    pos = th[:, 0]
    vel = (th[:, 1] - th[:, 0]) / h
    del t
    return jnp.concatenate([pos, vel])


def _shooting_response(mirror, v_dc, eqs, which, p0, p1, vac, sigma, p_scale, ds, steps,
                       a_max, num_steps, both_ends=True, bar=None):
    from ...numerics import newton_solve

    w_r = eqs.omega[eqs.resonant]
    n_per = 2 if eqs.case == "internal-second" else 1
    vdc = jnp.asarray(float(v_dc))
    w1 = eqs.omega[0]
    # Velocities ~ omega a: scale them like the positions.
    y_scale = jnp.array([1.0, 1.0, 1.0, 1.0]) * jnp.stack([1.0, 1.0, w1, w1])
    harmonics = tuple(float(k) for k in eqs.harmonic)
    if which == "sigma":
        sr = ShootingResidual(_vf_sigma, _period_sigma, num_steps * n_per, y_scale)
        args = (mirror, vdc, vac, w_r, n_per)
    else:
        sr = ShootingResidual(_vf_vac, _period_vac, num_steps * n_per, y_scale)
        args = (mirror, vdc, w_r + sigma, n_per)
    left = jnp.stack([eqs.phi[:, n] * mirror.metric for n in eqs.active], axis=1)
    M = jnp.diag(mirror.mass)
    m_eff = jnp.stack([left[:, j] @ M @ eqs.phi[:, n] for j, n in enumerate(eqs.active)])
    theta_s = float(eqs.x_s[0])

    def amps(y, p):
        period = sr.period(p, args)
        return _orbit_harmonics(sr.vector_field, y, period, (p, args), sr.num_steps,
                                n_per, M @ left, m_eff, harmonics)

    scale = np.concatenate([np.full(4, 0.05), [p_scale]])
    starts = [(p0, 1 if p1 > p0 else -1)]
    if both_ends and which == "sigma":
        starts.append((p1, -1 if p1 > p0 else 1))
    out, previous = [], []
    for start, direction in starts:
        sig0, vac0 = (start, vac) if which == "sigma" else (sigma, jnp.asarray(start))
        # Initial guess: the multiple-scales orbit at this (low-amplitude) end.
        x_mod, _ = newton_solve(_rate_at, jnp.zeros(eqs.n_state),
                                (eqs, jnp.asarray(sig0, dtype=float), vac0))
        period0 = float(_period_sigma(sig0, (None, None, None, w_r, n_per)))
        y0 = _mms_guess_state(eqs, x_mod, sig0, vac0, n_per, period0)
        prev = [np.asarray(b) for b in previous]

        def stop(yhat, p, prev=prev, start=start):
            if bar is not None:  # once per accepted continuation step
                bar.update(1, f"from {start:.4g}: {which} = {p:.5g}")
            y = np.asarray(yhat) * np.asarray(y_scale)
            if abs(y[0] - theta_s) > 1.5 * a_max:
                return True
            # a run from the other end stops where it meets the first branch
            zz = np.concatenate([np.asarray(yhat), [p]]) / scale
            return any(np.min(np.linalg.norm(q - zz, axis=1)) < 0.5 * ds for q in prev)

        br = continuation(sr, y0 / y_scale, start, args,
                          stepping=PseudoArclength(ds, ds_max=8 * ds, tol=1e-9), steps=steps,
                          p_min=min(p0, p1), p_max=max(p0, p1), direction=direction,
                          scale=scale, kind="periodic", stop=stop)
        previous.append(np.concatenate([br.x, br.p[:, None]], axis=1) / scale)
        a = np.array([np.asarray(amps(jnp.asarray(x) * y_scale, jnp.asarray(p)))
                      for x, p in zip(br.x, br.p)])
        out.append(ResponseBranch(parameter=br.p, amplitudes=a, stable=br.stable,
                                  points=br.points, branch=br,
                                  label=f"shooting from {start:.4g}", kind=which,
                                  modulation=eqs))
    return FrequencyResponse("shooting", eqs.case, out, np.asarray(eqs.omega), eqs)


