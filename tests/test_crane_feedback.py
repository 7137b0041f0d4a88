"""Delayed-position feedback: characteristic roots, boundaries, gradients, closed loop."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape.crane import CraneParams, DoublePendulum, PiecewiseConstantAcceleration, simulate
from jaxshape import crane as crane_api
from jaxshape.crane import (RESULTS, CraneSolution, DelayedFeedback, DelaySolverOptions,
                            characteristic, check_gain,
                            linear_coefficients, pocket_optima, rightmost_root,
                            simulate_feedback, stability_boundaries, stability_chart,
                            tune_feedback)
from jaxshape.crane import random_operator, settling_report, settling_times
from jaxshape.numerics import solve_delay

NU = 0.0033


def _zeros_right_of(K, g, nu, sigma0, X=3.0, Y=60.0, n=20000):
    """Number of zeros of D in (sigma0, X) x (-Y, Y) by the argument principle (numpy)."""
    def D(z):
        q = z * z + 2 * nu * z
        return q + 1 + K * q * np.exp(-2 * np.pi * g * z)
    corners = [sigma0 - 1j * Y, X - 1j * Y, X + 1j * Y, sigma0 + 1j * Y, sigma0 - 1j * Y]
    ang = 0.0
    for a, b in zip(corners[:-1], corners[1:]):
        z = a + (b - a) * np.linspace(0, 1, n)
        w = D(z)
        ang += np.sum(np.angle(w[1:] / w[:-1]))
    return round(ang / (2 * np.pi))


def test_313_314_are_re_im_of_characteristic():
    # (3.13)/(3.14), dimensional with omega_o = 1.3, at an arbitrary complex s
    wo, mu, K, tau = 1.3, 0.02, 0.37, 0.9
    sg, om = -0.11, 1.7
    A = sg**2 + 2 * mu * sg - om**2
    B = 2 * om * (mu + sg)
    e313 = K * A * math.sin(om * tau) - K * B * math.cos(om * tau) - B * math.exp(sg * tau)
    e314 = (K * A * math.cos(om * tau) + K * B * math.sin(om * tau)
            + (A + wo**2) * math.exp(sg * tau))
    s = sg + 1j * om
    # D in omega_o units: z = s / wo, gamma = tau / T, nu = mu / wo
    d = complex(characteristic(s / wo, K, tau * wo / (2 * np.pi), mu / wo)) * wo**2
    v = np.exp(s * tau) * d * np.exp(-1j * om * tau)
    assert abs(v.real - e314) < 1e-12 and abs(-v.imag - e313) < 1e-12


@pytest.mark.parametrize("K,g", [(0.4, 0.28), (-0.5, 0.7), (0.9, 0.08), (0.6, 0.45)])
def test_rightmost_root_is_rightmost(K, g):
    z = complex(rightmost_root(K, g, NU))
    assert abs(complex(characteristic(z, K, g, NU))) < 1e-9
    assert _zeros_right_of(K, g, NU, z.real + 1e-4) == 0
    # and it is counted when the contour includes it (the count is not trivially zero)
    assert _zeros_right_of(K, g, NU, z.real - 1e-3) >= 1


def test_rightmost_root_gradient_and_vmap():
    f = lambda k, g: rightmost_root(k, g, NU).real  # noqa: E731
    gk, gg = jax.grad(f, argnums=(0, 1))(0.35, 0.2)
    h = 1e-6
    fk = (f(0.35 + h, 0.2) - f(0.35 - h, 0.2)) / (2 * h)
    fg = (f(0.35, 0.2 + h) - f(0.35, 0.2 - h)) / (2 * h)
    assert abs(float(gk) - float(fk)) < 1e-6 and abs(float(gg) - float(fg)) < 1e-6
    Ks = jnp.linspace(0.1, 0.8, 4)
    zv = jax.vmap(lambda k: rightmost_root(k, 0.2, NU))(Ks)
    for k, z in zip(Ks, zv):
        assert abs(complex(z) - complex(rightmost_root(float(k), 0.2, NU))) < 1e-12
    ch = stability_chart(NU, Ks, jnp.array([0.2, 0.3]))
    assert ch.sigma.shape == (2, 4)
    assert abs(float(ch.sigma[0, 1]) - float(zv[1].real)) < 1e-12


def test_boundaries_both_signs():
    lam = np.linspace(0.05, 4.0, 400)
    b = stability_boundaries(NU, lam, j_max=2)
    for s in (1, -1):
        K, gs = b[s]
        assert np.all(np.sign(np.asarray(K)) == s)
        for j in range(3):
            r = np.asarray(characteristic(1j * lam, K, gs[j], NU))
            assert np.max(np.abs(r)) < 1e-10
    # the printed (3.20): arctan(...) + j pi covers both families (mod 1/lambda in gamma)
    printed = np.arctan(2 * NU / (lam * (lam**2 + 4 * NU**2 - 1)))
    for s in (1, -1):
        th = np.asarray(b[s][1][0]) * 2 * np.pi * lam
        k = (th - printed) / np.pi
        assert np.max(np.abs(k - np.round(k))) < 1e-9
    # the printed (3.19) sign (-) is the K < 0 family only
    mag = np.sqrt(4 * NU**2 + lam**2 * (lam**2 + 4 * NU**2 - 1) ** 2) / (lam * (lam**2 + 4 * NU**2))
    assert np.allclose(-mag, np.asarray(b[-1][0]))


def test_pocket_optima_every_pocket():
    ch = stability_chart(NU, np.linspace(-0.99, 0.99, 31), np.linspace(0.01, 1.0, 31))
    seen = []
    pk = pocket_optima(ch, steps=200, progress=lambda d, t, m: seen.append((d, t, m)))
    assert [(d, t) for d, t, _ in seen] == [(1, 2), (2, 2)] and "sigma" in seen[0][2]
    with pytest.raises(TypeError, match="pocket_optima: progress = 1 is invalid"):
        pocket_optima(ch, progress=1)
    # the ascent's result: path (K, gamma, sigma) of every evaluated iterate, from the start;
    # the best iterate is returned (numerics.optimize's best-so-far rule)
    o = pk[0].optimum
    path = np.asarray(o.path)
    assert path.shape == (200, 3) and tuple(path[0, :2]) == pk[0].start[:2]
    assert float(o.sigma) == pytest.approx(path[:, 2].min(), abs=1e-12)
    assert float(o.sigma) == pytest.approx(complex(rightmost_root(float(o.K), float(o.gamma),
                                                                  NU)).real, abs=1e-12)
    assert int(o.iterations) == 200 and "completed max_steps" in o.message
    assert repr(o).startswith("DampingOptimum(K=0.27") and "PocketOptimum(label=" in repr(pk[0])
    # two pockets in 0 < gamma < 1: K > 0 below gamma = 1/2, K < 0 above (the weakly stable
    # strip at K ~ 0 does not join them: pockets are where the feedback adds damping)
    assert len(pk) == 2
    (k1, g1, s1), (k2, g2, s2) = ((float(p_.optimum.K), float(p_.optimum.gamma),
                                   float(p_.optimum.sigma)) for p_ in pk)
    assert k1 > 0 and g1 < 0.5 and k2 < 0 and 0.5 < g2 < 1.0
    for p_, s_ in ((pk[0], s1), (pk[1], s2)):
        assert p_.inside and s_ <= p_.start[2] + 1e-12
    assert -s1 > 0.33 and -s2 > 0.17  # first pocket damps most
    # the optimum's root is truly the rightmost (argument principle, independent of Newton)
    assert _zeros_right_of(k1, g1, NU, s1 + 1e-4) == 0
    assert _zeros_right_of(k2, g2, NU, s2 + 1e-4) == 0


def _linear_311(t, y, yd, dyd, args):
    K, gamma, nu = args
    return jnp.stack([y[1], -2 * nu * y[1] - y[0] - K * (dyd[1] + 2 * nu * yd[1])])


class _Mode:
    """Exact solution Re(exp(z t)) of (3.11) at a characteristic root z, as a history."""

    def __init__(self, z):
        self.z = z

    def __call__(self, t):
        e = jnp.exp(self.z * t)
        return jnp.stack([e.real, (self.z * e).real])


def test_mode_solution_and_decay_rate():
    K, g = 0.4, 0.28
    z = complex(rightmost_root(K, g, NU))
    tau = 2 * np.pi * g
    sol = solve_delay(_linear_311, 0.0, 12.0, _Mode(z), tau, (K, g, NU), steps_per_delay=24)
    ts = np.asarray(sol.ts)
    exact = np.real(np.exp(z * ts))
    assert np.max(np.abs(np.asarray(sol.ys[:, 0]) - exact)) < 1e-6


def test_bad_input_and_warning():
    with pytest.raises(ValueError, match="delay"):
        DelayedFeedback(gain=0.4, delay=0.0)
    with pytest.raises(ValueError, match="delay"):
        DelayedFeedback(gain=0.4, delay=-1.0)
    with pytest.raises(ValueError, match="servo"):
        DelayedFeedback(gain=0.4, delay=1.0, quantization=1e-3)
    with pytest.warns(RuntimeWarning, match="outside every stability pocket"):
        s = check_gain(1.2, 0.3, NU)
    assert s > 0
    with pytest.warns(RuntimeWarning, match="grows at sigma"):
        check_gain(0.4, 0.75, NU)
    assert check_gain(0.4, 0.28, NU, warn=True) < 0


@pytest.fixture(scope="module")
def crane():
    p = CraneParams.scale_model()
    L = 1.6
    w, b = linear_coefficients(p, L)
    return p, L, float(w), float(b * p.vertical_cable_projection(L))


def test_closed_loop_decays_at_root_rate(crane):
    p, L, w, c4 = crane
    K, g = 0.25, 0.25  # loop gain c4 K_lit = 0.25
    fb = DelayedFeedback(gain=K / c4, delay=g * 2 * np.pi / w, ramp=0.0)
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.01)
    opts = DelaySolverOptions(steps_per_delay=16)
    sol = simulate_feedback(model, p, 0.0, L, fb, (0.0, 40.0), y0=y0, solver_options=opts)
    # the contract: the controller passed to crane.simulate gives the same solve
    sol2 = simulate(model, p, 0.0, L, (0.0, 40.0), y0=y0, controller=fb, solver_options=opts)
    assert isinstance(sol2, CraneSolution) and sol2.closed_loop
    assert np.array_equal(np.asarray(sol2.ts), np.asarray(sol.ts))
    assert np.array_equal(np.asarray(sol2.sway), np.asarray(sol.sway))
    with pytest.raises(ValueError, match="saveat must be None"):
        simulate(model, p, 0.0, L, (0.0, 40.0), y0=y0, controller=fb, saveat=10)
    with pytest.raises(TypeError, match="DelayedFeedback"):
        simulate(model, p, 0.0, L, (0.0, 40.0), controller=0.4)
    # solver options are options, not controller fields; diffrax's do not apply silently
    with pytest.raises(ValueError, match="dt0 configure the open-loop diffrax solve"):
        simulate(model, p, 0.0, L, (0.0, 40.0), y0=y0, controller=fb, dt0=0.1)
    with pytest.raises(ValueError, match="solver_options apply to a controller"):
        simulate(model, p, 0.0, L, (0.0, 40.0), solver_options=opts)
    with pytest.raises(TypeError, match="solver_options must be a crane.DelaySolverOptions"):
        simulate_feedback(model, p, 0.0, L, fb, (0.0, 40.0), solver_options=16)
    with pytest.raises(ValueError, match=r"steps_per_delay = 1 must be an integer in \[2, "):
        DelaySolverOptions(steps_per_delay=1)
    ts, phi = np.asarray(sol.ts), np.asarray(sol.sway)
    m = ts > 15.0
    # envelope from |phi| + |phidot| / omega (amplitude of the pendulum mode)
    amp = np.hypot(phi, np.asarray(sol.ys[:, 1]) / w)
    rate = np.polyfit(ts[m], np.log(amp[m]), 1)[0]
    z = complex(rightmost_root(K, g, 0.0))
    assert abs(rate - z.real * w) < 0.03 * abs(z.real * w), (rate, z.real * w)
    # ramp = 0 switches the feedback ACCELERATION on (position continuous): the trolley ends
    # displaced by -khat sin(phi(0 - tau)) = -khat sin(0.01)
    khat = fb.gain * float(p.vertical_cable_projection(L))
    assert abs(float(sol.feedback_position[-1]) + khat * math.sin(0.01)) < 2e-5


def test_simulate_feedback_warns_outside_pockets(crane):
    p, L, w, c4 = crane
    fb = DelayedFeedback(gain=1.1 / c4, delay=0.25 * 2 * np.pi / w)
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.01)
    with pytest.warns(RuntimeWarning, match="grows at sigma"):
        simulate_feedback(model, p, 0.0, L, fb, (0.0, 40.0), y0=y0, throw=False,
                          solver_options=DelaySolverOptions(steps_per_delay=16))


def test_operator_limits_and_reproducible():
    p = CraneParams.scale_model()
    a = random_operator(3, p, speed_fraction=0.5)
    b = random_operator(3, p, speed_fraction=0.5)
    assert np.allclose(np.asarray(a.trolley.times), np.asarray(b.trolley.times))
    ts = jnp.linspace(0.0, a.duration, 3001)
    v = np.asarray(a.trolley.velocity(ts))
    acc = np.asarray(a.trolley.acceleration(ts))
    x = np.asarray(a.trolley.position(ts))
    assert np.max(np.abs(v)) <= 0.5 * 1.0 + 1e-9
    assert np.max(np.abs(acc)) <= 0.5 + 1e-6
    assert 0.5 - 1e-9 <= x.min() and x.max() <= 4.5 + 1e-9
    L = np.asarray(a.hoist.position(ts))
    assert 1.0 - 1e-9 <= L.min() and L.max() <= 2.25 + 1e-9
    # position is the integral of velocity (trapezoid)
    integ = x[0] + np.concatenate([[0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    assert np.max(np.abs(integ - x)) < 1e-4
    st = settling_times(np.array([0, 1, 2, 3, 10.0]), np.array([0.1, 0.01, 0.001, 0.001, 0.0]),
                        np.array([[0.0, 0.5]]))
    assert st[0] == pytest.approx(1.5)
    # every step reported, with why it is (not) measurable
    # each stick movement restarts a decaying sway 0.05 exp(-(t - start)) [m]: below 5 mm
    # ln(10) s after the start
    ts = np.linspace(0.0, 20.0, 20001)
    starts = np.array([0.0, 1.0, 8.0])
    last = starts[np.maximum(np.searchsorted(starts, ts, side="left") - 1, 0)]
    rep = settling_report(ts, -0.05 * np.exp(-(ts - last)),
                          np.stack([starts, starts + 0.5], axis=1))
    assert [r["status"] for r in rep] == ["window too short", "settled", "settled"]
    assert rep[0]["window"] == pytest.approx(0.5)
    assert rep[0]["sway_at_window_end"] == pytest.approx(0.05 * np.exp(-0.5), rel=1e-3)
    for r in rep[1:]:
        assert r["settle"] == pytest.approx(np.log(10.0) - 0.5, abs=2e-3)


@pytest.mark.slow
def test_tune_feedback_gradient_matches_finite_differences(crane):
    import equinox as eqx

    from jaxshape.crane._feedback.tuning import _tuning_value_and_grad as tvg

    _tuning_value_and_grad = eqx.filter_jit(tvg)

    p, L, w, c4 = crane
    T = 2 * np.pi / w
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.02)
    # an open-loop free swing, feedback from t = 2 T: tune over [3 T, 4 T]
    fb = DelayedFeedback(gain=0.3 / c4, delay=0.3 * T, switch_on=2 * T)
    res = tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, steps=4,
                        solver_options=DelaySolverOptions(12), y0=y0)
    path = np.asarray(res.path)
    assert path.shape == (4, 3) and float(res.objective) <= path[0, 2]
    # the optimizer loop is numerics.optimize: iterations and history in the result
    assert int(res.iterations) == 4 and "completed max_steps" in res.message
    assert "FeedbackTuning(gain=" in repr(res) and "message=" in repr(res)
    # gradient of the objective in (gain, delay / delay0) vs central differences, at the
    # arguments tune_feedback hands to numerics.optimize (captured by a spy); progress: a
    # callable gets one call per step, True shows a bar
    import jaxshape.numerics as N
    calls, seen = {}, []
    orig = N.optimize

    def spy(fn, x0, args, **kw):
        calls["a"] = args
        return orig(fn, x0, args, **kw)

    N.optimize = spy
    try:
        tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, steps=2, y0=y0,
                      solver_options=DelaySolverOptions(12),
                      progress=lambda d, t, m: seen.append((d, t, m)))
    finally:
        N.optimize = orig
    assert [(d, t) for d, t, _ in seen] == [(1, 2), (2, 2)] and "objective" in seen[0][2]
    tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, steps=1, y0=y0,
                  solver_options=DelaySolverOptions(12), progress=True)
    a = calls["a"]
    x = jnp.array([0.3 / c4, 1.0])
    v, g = _tuning_value_and_grad(x, *a)
    for i in range(2):
        e = np.zeros(2)
        e[i] = 1e-5
        fd = (float(_tuning_value_and_grad(x + e, *a)[0])
              - float(_tuning_value_and_grad(x - e, *a)[0])) / 2e-5
        assert abs(float(g[i]) - fd) < 1e-5 * max(1.0, abs(fd)), (i, g, fd)


def test_tune_feedback_bad_arguments(crane):
    """Bad tuning windows and delay bounds are refused before any solve, naming the value."""
    p, L, w, c4 = crane
    T = 2 * np.pi / w
    fb = DelayedFeedback(gain=0.3 / c4, delay=0.3 * T, switch_on=2 * T)
    model = DoublePendulum()
    with pytest.raises(ValueError, match="delay_bounds"):
        tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, delay_bounds=(0.5, 0.2))
    with pytest.raises(ValueError, match="switch_on < t_measure < t_end"):
        tune_feedback(model, p, 0.0, L, fb, 4 * T, 3 * T)
    with pytest.raises(ValueError, match="must exceed the largest delay"):
        tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, delay_bounds=(0.1, 2.5 * T))
    with pytest.raises(TypeError, match="tune_feedback: progress = 'yes' is invalid"):
        tune_feedback(model, p, 0.0, L, fb, 3 * T, 4 * T, progress="yes")


# ------------------------------------------------------------------ defaults (issue 19)
def _transfer_with_feedback(crane, **fb_kw):
    """An unshaped 1.5 m transfer ending at 4 s, delayed feedback from the stop on."""
    p, L, w, c4 = crane
    trolley = PiecewiseConstantAcceleration([0.0, 1.0, 3.0, 4.0], [0.5, 0.0, -0.5, 0.0])
    fb = DelayedFeedback(gain=0.25 / c4, delay=0.25 * 2 * np.pi / w, switch_on=4.0, **fb_kw)
    return simulate_feedback(DoublePendulum(), p, trolley, L, fb, (0.0, 34.0))


def test_default_feedback_reaches_and_holds_target(crane):
    """Issue 19: with the former default ramp = 0 the trolley never stopped. The default
    (ramp = four delays) keeps the trolley at f_o + khat r sin(phi(t - tau)) exactly, so it
    comes to rest at the operator's target as the sway decays."""
    with pytest.warns(RuntimeWarning, match="trolley acceleration peaks at 0.58"):
        sol = _transfer_with_feedback(crane)  # this gain asks 0.59 m/s^2 of a 0.5 drive
    ts, f, v = (np.asarray(x) for x in (sol.ts, sol.trolley_position, sol.trolley_velocity))
    late = ts >= 24.0  # the last 10 s of the 30 s after switch-on
    assert np.max(np.abs(f[late] - 1.5)) < 1e-3, np.max(np.abs(f[late] - 1.5))
    assert np.max(np.abs(v[late])) < 1e-3
    assert np.max(np.abs(np.asarray(sol.sway)[late])) < 1e-3  # and the sway is gone
    # the former default, explicitly: the feedback leaves a velocity offset
    old = _transfer_with_feedback(crane, ramp=0.0)  # (within the limit: no warning)
    assert abs(float(old.trolley_velocity[-1])) > 1e-3
    assert abs(float(old.trolley_position[-1]) - 1.5) > 0.02


def test_feedback_reports_drive_limits_and_gain_convention(crane):
    p0, L, w, c4 = crane
    p = CraneParams.scale_model(max_trolley_acceleration=0.05)
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.05)
    fb = DelayedFeedback(gain=0.25 / c4, delay=0.25 * 2 * np.pi / w)
    with pytest.warns(RuntimeWarning, match=r"trolley acceleration peaks at 0\.\d+ m/s\^2, "
                      r"beyond CraneParams.max_trolley_acceleration = 0.05"):
        sol = simulate_feedback(model, p, 0.0, L, fb, (0.0, 20.0), y0=y0)
    acc = np.asarray(sol.trolley_acceleration)
    assert float(sol.peak_trolley_acceleration) == np.max(np.abs(acc)) > 0.05
    # the gain convention in the result: gain = K = khat / k3, loop_gain = c4 K
    assert float(sol.gain) == fb.gain
    assert abs(float(sol.loop_gain) - 0.25) < 1e-12
    with pytest.raises(ValueError, match="trolley acceleration peaks at"):
        simulate_feedback(model, p, 0.0, L, fb, (0.0, 20.0), y0=y0, limits="raise")
    import warnings
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        simulate_feedback(model, p, 0.0, L, fb, (0.0, 20.0), y0=y0, limits="ignore")
        # within the limits: no warning by default
        simulate_feedback(model, p0, 0.0, L, fb, (0.0, 20.0), y0=y0)


# ------------------------------------------------------------ progress and repr (issue 19)
def test_chart_and_boundary_progress_and_repr():
    K, g = np.linspace(0.1, 0.8, 5), np.linspace(0.05, 0.5, 23)
    ch = stability_chart(NU, K, g)
    seen = []
    ch2 = stability_chart(NU, K, g, progress=lambda d, t, m: seen.append((d, t, m)))
    # 23 delays in blocks of 2: 12 updates, the last one done == total
    assert [d for d, _, _ in seen] == list(range(1, 13)) and {t for _, t, _ in seen} == {12}
    assert "delays" in seen[0][2]
    np.testing.assert_allclose(np.asarray(ch2.sigma), np.asarray(ch.sigma), rtol=0, atol=1e-12)
    assert ch2.sigma.shape == (23, 5)
    stability_chart(NU, K, g[:3], progress=True)
    with pytest.raises(TypeError, match="stability_chart: progress = 'bar' is invalid"):
        stability_chart(NU, K, g, progress="bar")
    r = repr(ch)
    assert r.startswith("StabilityChart(nu=0.0033, K: 5 in [0.1, 0.8], gamma: 23 in [0.05, 0.5]")
    assert "stable fraction" in r
    pts = []
    path = crane_api.trace_pocket_boundary(NU, 0.4, 0.2, ds=0.05, max_points=5,
                                       progress=lambda d, t, m: pts.append((d, t, m)))
    assert len(pts) == len(path) - 1 and pts[-1][1] == 5 and "K" in pts[0][2]
    crane_api.trace_pocket_boundary(NU, 0.4, 0.2, ds=0.05, max_points=2, progress=True)
    with pytest.raises(TypeError, match="trace_pocket_boundary: progress = 3 is invalid"):
        crane_api.trace_pocket_boundary(NU, 0.4, 0.2, progress=3)


def test_simulate_feedback_progress_and_repr(crane):
    p, L, w, c4 = crane
    fb = DelayedFeedback(gain=0.25 / c4, delay=0.25 * 2 * np.pi / w, switch_on=3.0)
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.01)
    seen = []
    opts = DelaySolverOptions(steps_per_delay=8)
    sol = simulate_feedback(model, p, 0.0, L, fb, (0.0, 6.0), y0=y0, solver_options=opts,
                            progress=lambda d, t, m: seen.append((d, t, m)))
    assert [(d, t) for d, t, _ in seen] == [(1, 2), (2, 2)]
    assert "open loop" in seen[0][2] and "closed loop" in seen[1][2]
    sol2 = simulate_feedback(model, p, 0.0, L, fb, (0.0, 6.0), y0=y0, solver_options=opts,
                             progress=True)
    assert np.array_equal(np.asarray(sol.sway), np.asarray(sol2.sway))
    with pytest.raises(TypeError, match="simulate_feedback: progress = 'x' is invalid"):
        simulate_feedback(model, p, 0.0, L, fb, (0.0, 6.0), progress="x")
    r = repr(sol)
    assert r.startswith("CraneSolution(closed loop, t=") and " s, max|sway|=" in r
    assert "gain=" in r and "(K = khat / k3)" in r and " rad" in r and " m/s^2" in r
    assert "loop_gain=0.25 (c4 K, the chart's K)" in r and "peak_trolley_acceleration=" in r
    assert "result=successful" in r
    r_open = repr(simulate(model, p, 0.0, L, (0.0, 6.0), y0=y0, saveat=5))
    assert r_open.startswith("CraneSolution(open loop, t=5 times in [0, 6] s") and \
        "loop_gain" not in r_open and "cable_length=1.6 -> 1.6 m" in r_open


def test_one_solution_type_for_open_and_closed_loop(crane):
    """The closed loop returns the open loop's CraneSolution: with zero gain its common
    fields equal an independent open-loop diffrax solve at the same times (RK4 on the delay
    grid, 8 steps per delay, vs Dopri8 at 1e-10); with a gain, sway_rate is the time
    derivative of sway (finite differences) and the payload position is trolley + offset.
    The closed-loop fields are None in the open loop. (The configuration of
    test_simulate_feedback_progress_and_repr: one compiled closed loop for both.)"""
    p, L, w, c4 = crane
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.01)
    opts = DelaySolverOptions(steps_per_delay=8)
    delay = 0.25 * 2 * np.pi / w
    off = DelayedFeedback(gain=0.0, delay=delay, switch_on=3.0)
    cl = simulate(model, p, 0.0, L, (0.0, 6.0), y0=y0, controller=off, solver_options=opts)
    # (the delay grid runs to the end of the last delay interval, past t_span[1])
    ts = np.asarray(cl.ts)
    keep = ts <= 6.0
    ol = simulate(model, p, 0.0, L, (0.0, 6.0), y0=y0, saveat=ts[keep])
    assert not ol.closed_loop and ol.trolley_velocity is None and ol.gain is None
    assert cl.closed_loop and cl.result == RESULTS.successful
    assert int(cl.num_steps) > int(ol.num_steps) > 0
    for name in ("sway", "sway_rate", "trolley_position", "cable_length", "payload_position",
                 "payload_offset", "constraint_residual", "ys"):
        a, b = np.asarray(getattr(cl, name))[keep], np.asarray(getattr(ol, name))
        assert a.shape == b.shape, name
        # (RK4 at h = delay / 8 on the delay grid: ~1e-5 at most)
        np.testing.assert_allclose(a, b, atol=3e-5, err_msg=name)
    on = DelayedFeedback(gain=0.25 / c4, delay=delay, switch_on=3.0)
    sol = simulate(model, p, 0.0, L, (0.0, 6.0), y0=y0, controller=on, solver_options=opts)
    ts, phi = np.asarray(sol.ts), np.asarray(sol.sway)
    k = ts > 3.0 + 1e-9  # the delay grid (uniform)
    fd = np.gradient(phi[k], ts[k])
    np.testing.assert_allclose(np.asarray(sol.sway_rate)[k][2:-2], fd[2:-2], atol=6e-4)
    np.testing.assert_array_equal(np.asarray(sol.payload_position[:, 0]),
                                  np.asarray(sol.trolley_position + sol.payload_offset[:, 0]))
    assert np.max(np.abs(np.asarray(sol.feedback_position))) > 1e-4  # the loop acts


def test_closed_loop_failure_is_a_crane_result_code(crane):
    """One RESULTS for both loops: a closed loop that overflows is
    RESULTS.delay_nonfinite for its lane only (vmap over the gain, throw=False)."""
    p, L, w, c4 = crane
    model = DoublePendulum()
    y0 = model.initial_state(p, L, 0.0, sway=0.01)
    opts = DelaySolverOptions(steps_per_delay=8)

    def run(gain):
        fb = DelayedFeedback(gain=gain, delay=0.25 * 2 * np.pi / w, ramp=0.0)
        sol = simulate_feedback(model, p, 0.0, L, fb, (0.0, 3.0), y0=y0, throw=False,
                                solver_options=opts, limits="ignore")
        return sol.result._value, sol.sway[-1]

    codes, last = jax.vmap(run)(jnp.array([0.25 / c4, 1e300]))
    assert int(codes[0]) == int(RESULTS.successful._value) and np.isfinite(last[0])
    assert int(codes[1]) == int(RESULTS.delay_nonfinite._value)
    assert "delay solve" in RESULTS[RESULTS.delay_nonfinite]
