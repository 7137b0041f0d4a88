"""The crane findings of the adversarial probe (issue 17, /tmp/team/reports/H4_probe.md,
"Final run, crane and mirror"): each bad input gives an error naming the argument, never a
silent value, a raw internal error or a zero gradient at an invalid input."""

import math

import diffrax
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import crane
from jaxshape.crane import CraneParams, DoublePendulum, PiecewiseConstantAcceleration

P = CraneParams.full_scale()
TROLLEY = PiecewiseConstantAcceleration([0.0, 6.0, 16.667, 22.667], [0.5, 0.0, -0.5, 0.0])
MODEL = DoublePendulum()


def _sim(**kw):
    base = dict(t_span=(0.0, 4.0), hoist=20.0, saveat=5)
    base.update(kw)
    return crane.simulate(MODEL, P, TROLLEY, base.pop("hoist"), base.pop("t_span"), **base)


# ---------------------------------------------------------------- batched CraneParams
BATCHED = CraneParams.full_scale(gravity=np.array([9.81, 9.0]))


def test_batched_params_are_for_vmap():
    """Array fields are the batch form for jax.vmap (kept, as MirrorParams); a solver
    called with them outside vmap refuses, naming the field, its shape and jax.vmap."""
    with pytest.raises(ValueError, match=r"CraneParams.gravity has shape \(2,\).*jax.vmap"):
        crane.frequency_coefficients(BATCHED, 17.5)
    with pytest.raises(ValueError, match=r"CraneParams.gravity has shape \(2,\).*jax.vmap"):
        crane.simulate(MODEL, BATCHED, TROLLEY, 20.0, (0.0, 4.0), saveat=5)
    # the vmapped call is the supported form, lane by lane equal to the scalar calls
    full = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (2,)), BATCHED)
    w = jax.vmap(lambda p: crane.frequency_coefficients(p, 17.5).omega_o)(full)
    ref = [float(crane.frequency_coefficients(CraneParams.full_scale(gravity=g), 17.5).omega_o)
           for g in (9.81, 9.0)]
    np.testing.assert_allclose(np.asarray(w), ref, rtol=1e-12)


def test_frequency_coefficients_array_length_and_throw():
    with pytest.raises(ValueError, match=r"cable_length has shape \(2,\).*jax.vmap"):
        crane.frequency_coefficients(P, [20.0, 30.0])
    with pytest.raises(TypeError, match="throw = 'no'"):
        crane.frequency_coefficients(P, 17.5, throw="no")


# ---------------------------------------------------------------- profiles
@pytest.mark.parametrize("make, exc, pattern", [
    (lambda: PiecewiseConstantAcceleration([[0.0, 1.0]], [[1.0, 0.0]]), ValueError,
     r"switch_times has shape \(1, 2\)"),
    (lambda: PiecewiseConstantAcceleration([], []), ValueError, r"switch_times has shape \(0,\)"),
    (lambda: PiecewiseConstantAcceleration([0.0, 1.0], "a"), TypeError, "levels = 'a'"),
    (lambda: PiecewiseConstantAcceleration([0.0, 1.0], [1.0, 0.0], initial_velocity="v"),
     TypeError, "initial_velocity = 'v'"),
    (lambda: crane.Constant([1.0, 2.0]), ValueError, r"Constant profile value has shape \(2,\)"),
    (lambda: crane.SmoothProfile(3), TypeError, "SmoothProfile: fn = 3 must be a callable"),
    (lambda: crane.SmoothProfile(None), TypeError, "SmoothProfile: fn = None"),
    (lambda: crane.HoistPlan(profile=17.5), TypeError, "HoistPlan: profile = 17.5"),
    (lambda: crane.TrolleyLimits.of(None), TypeError, "TrolleyLimits.of: params must be"),
])
def test_profile_arguments(make, exc, pattern):
    with pytest.raises(exc, match=pattern):
        make()


def test_valid_profiles_still_build():
    pr = PiecewiseConstantAcceleration([0.0, 2.0], [0.5, 0.0])
    assert float(pr.velocity(3.0)) == pytest.approx(1.0, rel=1e-14)  # 0.5 m/s^2 for 2 s
    assert float(crane.Constant(3.0).position(1.0)) == 3.0
    assert float(crane.SmoothProfile(lambda t: t**2).velocity(2.0)) == pytest.approx(4.0)
    # traced times (built inside vmap) stay allowed: one 1-D profile per lane
    v = jax.vmap(lambda t1: PiecewiseConstantAcceleration(jnp.stack([0.0, t1]),
                                                          jnp.array([0.5, 0.0])).velocity(5.0))(
        jnp.array([1.0, 2.0]))
    np.testing.assert_allclose(np.asarray(v), [0.5, 1.0], rtol=1e-14)


# ---------------------------------------------------------------- shapers
def test_shaper_arguments():
    with pytest.raises(TypeError, match="EI: tolerance = .*'a'.*0.001 <= tolerance <= 0.25"):
        crane.EI(tolerance="a")
    with pytest.raises(TypeError, match="residual_vibration: shaper = 'ZV'"):
        crane.residual_vibration("ZV", 1.0, 1.0)
    with pytest.raises(ValueError, match="residual_vibration: omega_design = 0.0"):
        crane.residual_vibration(crane.ZV(), 0.0, 1.0)
    with pytest.raises(ValueError, match="cable_length_range = .*increasing and positive"):
        crane.compare_shapers(P, None, cable_length_range=(30.0, 10.0))
    # a valid call is unchanged: ZV has zero residual vibration at its design frequency
    assert float(crane.residual_vibration(crane.ZV(), 1.0, 1.0)) < 1e-12


# ---------------------------------------------------------------- simulate
@pytest.mark.parametrize("kw, exc, pattern", [
    (dict(throw="x"), TypeError, "simulate: throw = 'x' must be True or False"),
    (dict(check_limits="x"), TypeError, "simulate: check_limits = 'x'"),
    (dict(saveat="x"), TypeError, "simulate: saveat = 'x'"),
    (dict(solver="Tsit5"), TypeError, r"solver = 'Tsit5'.*diffrax.Tsit5\(\)"),
    (dict(hoist=math.nan), ValueError, r"simulate: hoist \(the cable length"),
    (dict(hoist="x"), TypeError, r"simulate: hoist \(the cable length"),
    (dict(t_span=(0.0, 1e9)), ValueError,
     r"t_span = \(0, 1e\+09\) s .*max_steps = 16384"),
])
def test_simulate_arguments(kw, exc, pattern):
    with pytest.raises(exc, match=pattern):
        _sim(**kw)


def test_simulate_step_budget_spares_undriven_and_damped_solves():
    """The up-front refusal is only for an excited, undamped sway: at rest, the long span
    is solved (the steps grow), and a diffrax solver instance is accepted."""
    sol = crane.simulate(MODEL, P, 0.0, 20.0, (0.0, 1e9), saveat=3)
    assert np.all(np.asarray(sol.sway) == 0.0)
    sol = _sim(solver=diffrax.Tsit5(), t_span=(0.0, 2.0), rtol=1e-8, atol=1e-8)
    assert bool(sol.result == crane.RESULTS.successful)


# ---------------------------------------------------------------- settling, feedback
def test_settling_times_arguments():
    ts = np.linspace(0.0, 10.0, 11)
    with pytest.raises(ValueError, match="settling_times: threshold = -1.0"):
        crane.settling_times(ts, np.zeros(11), [[1.0, 2.0]], threshold=-1.0)
    with pytest.raises(ValueError, match=r"ts has shape \(11,\) and sway_m \(5,\)"):
        crane.settling_times(ts, np.zeros(5), [[1.0, 2.0]])
    with pytest.raises(ValueError, match=r"steps has shape \(1,\)"):
        crane.settling_times(ts, np.zeros(11), [5.0])
    # valid: sway below threshold everywhere after the step: settles at once
    np.testing.assert_array_equal(crane.settling_times(ts, np.zeros(11), [[1.0, 2.0]]), [0.0])


def test_delayed_feedback_arguments():
    with pytest.raises(TypeError, match="DelayedFeedback.gain = 'a'"):
        crane.DelayedFeedback(gain="a", delay=1.0)
    with pytest.raises(TypeError, match="DelayedFeedback.ramp = 'r'"):
        crane.DelayedFeedback(gain=0.3, delay=1.0, ramp="r")
    # a negative switch_on is meaningful (absolute times; <= t0: closed from the start)
    assert crane.DelayedFeedback(gain=0.3, delay=1.0, switch_on=-1.0).switch_on == -1.0


def test_rightmost_root_gradient_is_nan_at_invalid_gamma():
    g = jax.grad(lambda gam: crane.rightmost_root(0.4, gam, 0.0033, throw=False).real)
    assert math.isnan(float(g(-1.0)))
    # a valid gamma: finite, and the central difference agrees
    d = float(g(0.3))
    f = lambda gam: float(crane.rightmost_root(0.4, gam, 0.0033).real)
    h = 1e-6
    assert d == pytest.approx((f(0.3 + h) - f(0.3 - h)) / (2 * h), rel=1e-5)
    with pytest.raises(TypeError, match="throw = 'x'"):
        crane.rightmost_root(0.4, 0.3, 0.0033, throw="x")
