"""examples/own_system/hook_payload.py, run small: a user's hook-and-payload crane (a
double pendulum, two sway modes) through the crane tools, each number against an
independent reference (the closed-form two-mode frequencies, the linear two-mode residual
formula from numpy's eigenvectors, energy conservation, central differences)."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import crane

PATH = pathlib.Path(__file__).resolve().parents[1] / "examples" / "own_system" / "hook_payload.py"
_spec = importlib.util.spec_from_file_location("own_system_hook_payload", PATH)
hp = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(hp)


def test_linear_modes_against_the_closed_form():
    """The eigenvalues of the user model's Jacobian at rest (what the example calls its
    linear modes) against the quadratic-formula roots of det(K - w^2 M) = 0, over cable
    lengths and hook/payload/rigging values; and the omega -> 0 limits (a light hook: the
    simple pendulum of length L + l2; a light payload: sqrt(g / L))."""
    for m1, m2, l2 in ((1000.0, 2000.0, 4.0), (500.0, 8000.0, 2.0), (3000.0, 1000.0, 6.0)):
        model = hp.HookPayload(m1, m2, l2)
        for L in (2.0, 5.0, 7.0, 9.5, 12.0, 30.0):
            got, ref = np.asarray(hp.modes(model, L)), np.asarray(hp.closed_form(model, L))
            assert np.max(np.abs(got / ref - 1)) < 1e-10, (m1, m2, l2, L, got, ref)
    g = hp.P.gravity
    light_hook = hp.closed_form(hp.HookPayload(1e-12, 1000.0, 3.0), 7.0)
    assert abs(float(light_hook[0]) - np.sqrt(g / 10.0)) < 1e-10
    light_payload = hp.closed_form(hp.HookPayload(1000.0, 1e-12, 3.0), 7.0)
    assert abs(float(light_payload[0]) - np.sqrt(g / 7.0)) < 1e-10


def _two_mode_offset(model, L, times, jumps, ts):
    """Payload offset x(t) [m] after the last acceleration step, from the linearised
    equations M q'' + K q = -a(t) b (numpy eigenvectors of M^-1 K): mode i contributes
    (c . v_i) g_i / w_i^2 Re[e^{i w_i t} sum_k j_k e^{-i w_i t_k}], g = V^-1 M^-1 b."""
    m1, m2, l2, g0 = float(model.m1), float(model.m2), float(model.l2), hp.P.gravity
    M = np.array([[(m1 + m2) * L, m2 * l2], [L, l2]])
    K = np.diag([(m1 + m2) * g0, g0])
    lam, V = np.linalg.eig(np.linalg.solve(M, K))
    w = np.sqrt(lam.real)
    gi = np.linalg.solve(V, np.linalg.solve(M, np.array([m1 + m2, 1.0])))
    c = np.array([L, l2]) @ V
    S = np.sum(jumps[None, :] * np.exp(-1j * w[:, None] * times[None, :]), axis=1)
    modal = (c * gi / w**2)[:, None] * np.real(np.exp(1j * w[:, None] * ts[None, :]) * S[:, None])
    return modal.sum(0), w, np.abs(c * gi / w**2 * S)


def test_convolved_shaper_residual_against_the_linear_two_mode_formula():
    """A tiny transfer (linear regime) at a fixed cable: the simulated payload offset after
    the stop equals the linear two-mode formula; each mode's amplitude is the unshaped one
    times the product of the factors' Singer-Seering residuals (convolution); energy is
    conserved once the trolley is at rest (an independent check of the equations)."""
    model, L = hp.HookPayload(), 7.0
    w = np.asarray(hp.closed_form(model, L))
    # ZV*ZV designed for a 10 % shorter rigging: mode 2 is missed, mode 1 nearly hit
    wrong = np.asarray(hp.closed_form(hp.HookPayload(l2=3.6), L))
    shaper = crane.convolve(crane.ZV(), crane.ZV(), ratios=(1.0, wrong[1] / wrong[0]))
    limits = crane.TrolleyLimits(0.02, 0.02)  # 1 s ramps: both modes excited
    cmd = crane.Convolved(shaper, omega=float(wrong[0])).command(
        hp.P, 0.2, crane.HoistPlan.constant(hp.P, L), limits)
    prof = cmd.trolley
    stop = float(prof.switch_times[-1])
    ts = stop + np.linspace(0.0, 15.0, 61)
    sol = crane.simulate(model, hp.P, prof, L, (0.0, ts[-1]), saveat=jnp.asarray(ts))
    x = np.asarray(sol.payload_offset[:, 0])
    times = np.asarray(prof.switch_times)
    jumps = np.diff(np.concatenate([[0.0], np.asarray(prof.levels)]))
    ref, w_eig, amp = _two_mode_offset(model, L, times, jumps, ts)
    np.testing.assert_allclose(np.sort(w_eig), w, rtol=1e-12)
    assert np.max(np.abs(x - ref)) < 1e-4 * np.max(np.abs(ref)), np.max(np.abs(x - ref))
    # the modal amplitudes factor: unshaped amplitude x V(ZV at w1') x V(ZV at w2')
    bt, bj = crane.rigid_body_command(0.2, limits)
    _, _, amp0 = _two_mode_offset(model, L, np.asarray(bt), np.asarray(bj), ts)
    order = np.argsort(w_eig)
    for i in range(2):
        k = order[i]
        V = (float(crane.residual_vibration(crane.ZV(), float(wrong[0]), float(w_eig[k])))
             * float(crane.residual_vibration(crane.ZV(), float(wrong[1]), float(w_eig[k]))))
        assert abs(amp[k] - amp0[k] * V) < 1e-10 * amp0[k], (i, amp[k], amp0[k] * V)
    assert np.all(amp > 1e-3 * amp0)  # both modes are left (the design is off)
    E = np.asarray(jax.vmap(lambda y: model.energy(y, L, hp.P))(sol.ys))
    assert np.ptp(E) < 1e-6 * (np.max(E) - float(model.energy(jnp.zeros(4), L, hp.P)))


@pytest.mark.slow
def test_gradient_used_by_the_optimizer_against_central_differences():
    """d loss / d delays (reverse mode through crane.simulate of the user model, with
    hoisting: what numerics.optimize uses) against central differences, per delay."""
    w = hp.closed_form(hp.HookPayload(), 7.0)
    conv = crane.convolve(crane.ZV(), crane.ZV(), ratios=(1.0, float(w[1] / w[0])))
    x0 = jnp.tile(conv.impulses(w[0])[1][1:], 2)
    one = jax.tree_util.tree_map(lambda a: a[None], hp.HookPayload())
    vg = jax.jit(jax.value_and_grad(hp.loss))
    _, g = vg(x0, one)
    h = 1e-5
    for i in (0, 2, 4):
        e = jnp.zeros(6).at[i].set(h)
        fd = (vg(x0 + e, one)[0] - vg(x0 - e, one)[0]) / (2 * h)
        assert abs(float(g[i]) - float(fd)) < 1e-5 * float(jnp.max(jnp.abs(g))), (i, g[i], fd)


@pytest.mark.slow
def test_example_table_optimized_beats_convolved_zv():
    out = hp.run(quick=True)
    rows = out["rows"]
    assert list(rows) == ["unshaped", "ZV (mode 1)", "ZV*ZV", "ZVD*ZVD", "optimized", "robust"]
    res = {k: v[0] for k, v in rows.items()}
    # with hoisting the linear two-mode shapers leave residual sway; the gradient-optimized
    # command through the nonlinear simulation leaves less than the convolved ZV
    assert res["ZV*ZV"] < res["ZV (mode 1)"] < res["unshaped"]
    assert res["optimized"] < 0.5 * res["ZV*ZV"]
    assert rows["robust"][1] < rows["ZV*ZV"][1]  # worst over the m2, l2 samples
    # every command covers the 20 m transfer and ends at rest
    for k, tr in out["commands"].items():
        assert abs(float(tr.position(jnp.asarray([rows[k][2] + 1.0]))[0]) - hp.S) < 1e-9, k
