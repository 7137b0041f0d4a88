"""Crane invariants that hold when traced (issue 17): jit / vmap / grad, throw=True/False.

Eager calls raise a ValueError naming the argument (tested in the module tests); here the
same inputs arrive as tracers: with ``throw=True`` an `equinox.error_if` error naming the
argument, with ``throw=False`` NaN outputs and an ``invalid_input`` code for the bad lane
only, the other lanes bit-identical to a batch without it.
"""

import math
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import crane
from jaxshape.crane import (
    CraneParams,
    DelayedFeedback,
    DoublePendulum,
    PiecewiseConstantAcceleration,
    simulate,
)
from jaxshape.numerics import RESULTS

P = CraneParams.full_scale()
TROLLEY = PiecewiseConstantAcceleration([0.0, 6.0, 16.667, 22.667], [0.5, 0.0, -0.5, 0.0])
MODEL = DoublePendulum()


def _sim(L, throw):
    return simulate(MODEL, P, TROLLEY, L, (0.0, 30.0), saveat=5, throw=throw)


def test_simulate_vmap_marks_only_the_bad_lane():
    run = jax.jit(jax.vmap(lambda L: _sim(L, False)))
    bad = run(jnp.array([20.0, 0.5, 30.0]))  # 0.5 m < |d - w| / 2 = 0.706 m
    good = run(jnp.array([20.0, 25.0, 30.0]))  # same batch shape: one compilation
    code = np.asarray(bad.result._value)
    assert code[1] == crane.RESULTS.invalid_input._value
    assert code[0] == code[2] == crane.RESULTS.successful._value
    assert np.all(np.isnan(np.asarray(bad.sway[1])))
    assert np.all(np.isnan(np.asarray(bad.payload_position[1])))
    # the other lanes keep exactly their values
    for field in ("sway", "ys", "payload_offset", "trolley_position"):
        keep = np.array([0, 2])
        a, b = (np.asarray(getattr(o, field))[keep] for o in (bad, good))
        assert np.array_equal(a, b), field
    # and they are the eager values (to rounding: vmapped vs scalar solve)
    eager = _sim(20.0, True)
    assert np.allclose(np.asarray(bad.sway[0]), np.asarray(eager.sway), rtol=0, atol=1e-13)


def test_simulate_negative_cable_traced():
    """A negative cable length used to give the positive one's answer (L enters squared)."""
    with pytest.raises(ValueError, match="cable length = -20 m is too short"):
        _sim(-20.0, True)
    f = jax.jit(lambda L: _sim(L, True).sway)
    with pytest.raises(Exception, match="the cable length must exceed"):
        jax.block_until_ready(f(-20.0))
    g = jax.jit(lambda L: _sim(L, False))
    out = g(-20.0)
    assert out.result == crane.RESULTS.invalid_input
    assert np.all(np.isnan(np.asarray(out.sway)))
    assert g(20.0).result == crane.RESULTS.successful


def test_simulate_traced_params_and_span():
    def run(gravity, t1, throw):
        p = CraneParams.full_scale(gravity=gravity)
        return simulate(MODEL, p, TROLLEY, 20.0, (0.0, t1), throw=throw)

    f = jax.jit(lambda g, t1: run(g, t1, True).sway)
    assert np.isfinite(float(f(9.81, 30.0)[0]))
    with pytest.raises(Exception, match="CraneParams.gravity is invalid: must be finite and > 0"):
        jax.block_until_ready(f(-9.81, 30.0))
    with pytest.raises(Exception, match="t_span must be finite with t_span"):
        jax.block_until_ready(f(9.81, -1.0))
    h = jax.jit(jax.vmap(lambda g: run(g, 30.0, False)))
    out = h(jnp.array([9.81, jnp.nan]))
    assert int(out.result._value[1]) == crane.RESULTS.invalid_input._value
    assert np.isnan(float(out.sway[1, 0])) and np.isfinite(float(out.sway[0, 0]))


def test_simulate_grad_through_guard():
    """The checks cost nothing to differentiate and leave the gradient unchanged."""
    def final(t1):
        tr = PiecewiseConstantAcceleration(jnp.stack([0.0, 6.0, t1, t1 + 6.0]),
                                           jnp.array([0.5, 0.0, -0.5, 0.0]))
        return simulate(MODEL, P, tr, 20.0, (0.0, 30.0)).sway[0]

    g = float(jax.grad(final)(16.667))
    fd = (float(final(16.667 + 1e-5)) - float(final(16.667 - 1e-5))) / 2e-5
    assert abs(g - fd) < 1e-6 * max(1.0, abs(fd))


@pytest.mark.parametrize("kw,match", [
    ({"rtol": 0.0}, "rtol = 0.0 must be a finite number > 0"),
    ({"atol": math.nan}, "atol = nan must be a finite number > 0"),
    ({"max_steps": 0}, "max_steps = 0 must be an integer >= 1"),
    ({"steps_per_segment": 0}, r"steps_per_segment = 0 must be an integer in \[1, "),
    ({"saveat": 0}, r"saveat = 0 output times must be in \[1, "),
    ({"saveat": True}, "got a bool"),
    ({"dt0": -1.0}, "dt0 = -1.0 must be a finite number > 0"),
    ({"saveat": np.array([0.0, np.nan])}, "saveat must be a 1-D array of finite times"),
    ({"y0": np.array([np.nan, 0.0])}, "y0 = .* must be finite"),
])
def test_simulate_options_validated(kw, match):
    with pytest.raises(ValueError, match=match):
        simulate(MODEL, P, TROLLEY, 20.0, (0.0, 30.0), **kw)


def test_simulate_span_validated():
    with pytest.raises(ValueError, match="t_span = .* must be finite"):
        simulate(MODEL, P, TROLLEY, 20.0, (0.0, math.nan))
    with pytest.raises(ValueError, match="t_span must be"):
        simulate(MODEL, P, TROLLEY, 20.0, (0.0,))
    with pytest.raises(TypeError, match="params must be a CraneParams"):
        simulate(MODEL, {"gravity": 9.81}, TROLLEY, 20.0, (0.0, 30.0))


# ---------------------------------------------------------------- frequency coefficients
def test_frequency_coefficients_traced_cable():
    """Negative L gave the positive one's coefficients under jit; now NaN + invalid_input
    (throw=False) for that lane only, an error naming cable_length (throw=True)."""
    ref = crane.frequency_coefficients(P, 17.5)
    assert ref.result == RESULTS.successful
    f = jax.jit(lambda L: crane.frequency_coefficients(P, L, throw=False))
    good, bad = f(17.5), f(-17.5)
    assert float(good.omega_o) == float(ref.omega_o)
    assert bad.result == RESULTS.invalid_input and math.isnan(float(bad.omega_o))
    with pytest.raises(ValueError, match="cable_length = -17.5 m is too short"):
        crane.frequency_coefficients(P, -17.5)


@pytest.mark.slow
def test_frequency_coefficients_traced_throw():
    f = jax.jit(lambda L: crane.frequency_coefficients(P, L).omega_o)
    with pytest.raises(Exception, match="cable_length is too short for this geometry"):
        jax.block_until_ready(f(-17.5))


# ---------------------------------------------------------------- characteristic roots
def test_rightmost_root_eager_is_one_dispatch():
    """Issue 18: the eager call was op-by-op (161 ms); now one jitted dispatch."""
    z0 = crane.rightmost_root(0.4, 0.28, 0.0033)
    zj = jax.jit(lambda k, g, n: crane.rightmost_root(k, g, n))(0.4, 0.28, 0.0033)
    assert complex(z0) == complex(zj)
    t = time.perf_counter()
    for _ in range(20):
        jax.block_until_ready(crane.rightmost_root(0.4, 0.28, 0.0033))
    assert (time.perf_counter() - t) / 20 < 0.01  # generous for a shared machine


def test_rightmost_root_invalid():
    for kw, match in (({"K": math.nan}, "K = nan must be finite"),
                      ({"gamma": -0.1}, "gamma = -0.1 must be finite >= 0"),
                      ({"nu": math.inf}, "nu = inf must be finite")):
        a = {"K": 0.4, "gamma": 0.28, "nu": 0.0033} | kw
        with pytest.raises(ValueError, match=match):
            crane.rightmost_root(a["K"], a["gamma"], a["nu"])
    with pytest.raises(ValueError, match=r"n_chain = 0 must be an integer in \[1, 1000\]"):
        crane.rightmost_root(0.4, 0.28, 0.0, n_chain=0)
    with pytest.raises(ValueError, match=r"iters = 2.5 must be an integer"):
        crane.rightmost_root(0.4, 0.28, 0.0, iters=2.5)
    f = jax.jit(jax.vmap(lambda g: crane.rightmost_root(0.4, g, 0.0033, throw=False)))
    z = np.asarray(f(jnp.array([0.28, -0.1])))
    assert np.isnan(z[1]) and z[0] == complex(crane.rightmost_root(0.4, 0.28, 0.0033))
    g = jax.jit(lambda g: crane.rightmost_root(0.4, g, 0.0033).real)
    with pytest.raises(Exception, match="gamma = tau / T finite and >= 0"):
        jax.block_until_ready(g(-0.1))


def test_stability_chart_invalid():
    K, g = jnp.linspace(-0.5, 0.5, 3), jnp.linspace(0.1, 1.0, 4)
    with pytest.raises(ValueError, match="gamma_grid must be finite and >= 0"):
        crane.stability_chart(0.0, K, -g)
    with pytest.raises(ValueError, match="K_grid must be finite"):
        crane.stability_chart(0.0, K.at[0].set(jnp.nan), g)
    with pytest.raises(ValueError, match="K_grid must be a non-empty 1-D array"):
        crane.stability_chart(0.0, jnp.zeros((2, 2)), g)
    with pytest.raises(ValueError, match=r"chunk = 0 must be an integer in \[1, "):
        crane.stability_chart(0.0, K, g, chunk=0)
    with pytest.raises(ValueError, match="over the budget of 50000000"):
        crane.stability_chart(0.0, jnp.zeros(10_000), jnp.zeros(10_000))
    ch = jax.jit(lambda gg: crane.stability_chart(0.0, K, gg, throw=False).sigma)(
        g.at[1].set(-1.0))
    ref = crane.stability_chart(0.0, K, g).sigma
    assert np.all(np.isnan(np.asarray(ch[1])))
    keep = np.array([0, 2, 3])
    assert np.array_equal(np.asarray(ch)[keep], np.asarray(ref)[keep])


# ---------------------------------------------------------------- delayed feedback
@pytest.mark.parametrize("kw,match", [
    ({"switch_on": math.nan}, "switch_on = nan must be finite"),
    ({"gain": math.inf}, "gain = inf must be finite"),
    ({"delay": math.inf}, "delay = inf s is invalid: it must be finite and > 0"),
    ({"ramp": math.inf}, "ramp = inf must be finite and >= 0"),
    ({"ramp": -1.0}, "ramp = -1.0 must be finite and >= 0"),
    ({"servo_bandwidth": math.nan}, "servo_bandwidth = nan must be finite and >= 0"),
])
def test_delayed_feedback_fields_validated(kw, match):
    a = {"gain": 0.4, "delay": 1.0} | kw
    with pytest.raises(ValueError, match=match):
        DelayedFeedback(**a)


@pytest.mark.parametrize("delay", [1e-6, 1e-12])
def test_feedback_grid_budget_refused_up_front(delay):
    """20 s at delay 1e-6 s ran for minutes; 1e-12 s exhausted memory."""
    p = CraneParams.scale_model()
    t = time.perf_counter()
    with pytest.raises(ValueError, match=r"over the budget max_steps = 1048576"):
        crane.simulate_feedback(MODEL, p, 0.0, 1.6, DelayedFeedback(gain=0.3, delay=delay),
                                (0.0, 20.0))
    with pytest.raises(ValueError, match=r"over the budget max_steps"):
        simulate(MODEL, p, 0.0, 1.6, (0.0, 20.0),
                 controller=DelayedFeedback(gain=0.3, delay=delay, switch_on=10.0))
    assert time.perf_counter() - t < 2.0


def test_simulate_feedback_options_validated():
    p = CraneParams.scale_model()
    fb = DelayedFeedback(gain=0.3, delay=0.5)
    for kw, match in (({"limits": "clip"}, "limits = 'clip' must be"),
                      ({"rtol": -1.0}, "rtol = -1.0 must be finite > 0")):
        with pytest.raises(ValueError, match=match):
            crane.simulate_feedback(MODEL, p, 0.0, 1.6, fb, (0.0, 5.0), **kw)
    for kw, match in (({"steps_per_delay": 1}, "steps_per_delay = 1 must be an integer"),
                      ({"max_steps": 0}, r"max_steps = 0 must be an integer")):
        with pytest.raises(ValueError, match=match):
            crane.DelaySolverOptions(**kw)
    with pytest.raises(ValueError, match="t_span = .* must be finite"):
        crane.simulate_feedback(MODEL, p, 0.0, 1.6, fb, (0.0, math.inf))
    with pytest.raises(TypeError, match="feedback must be a DelayedFeedback"):
        crane.simulate_feedback(MODEL, p, 0.0, 1.6, 0.3, (0.0, 5.0))


def test_profile_and_operator_options_validated():
    with pytest.raises(ValueError, match="Constant profile value = nan must be finite"):
        crane.Constant(math.nan)
    for name in ("initial_position", "initial_velocity", "start_time"):
        with pytest.raises(ValueError, match=f"PiecewiseConstantAcceleration.{name} = inf"):
            PiecewiseConstantAcceleration([1.0], [0.5], **{name: math.inf})
    p = CraneParams.scale_model()
    for kw, match in (({"n_trolley_cycles": -1}, "n_trolley_cycles = -1 must be an integer"),
                      ({"pause_range": (5.0, 1.0)}, r"pause_range = \(5.0, 1.0\) must be"),
                      ({"track": (0.0, math.nan)}, "track = .* must be finite"),
                      ({"min_move": math.nan}, "min_move = nan must be finite"),
                      ({"initial_cable": 9.0}, "initial_cable = 9.0 must lie in cable_range")):
        with pytest.raises(ValueError, match=match):
            crane.random_operator(3, p, **kw)
    with pytest.raises(ValueError, match="seed = -1 must be a non-negative integer"):
        crane.random_operator(-1, p)


# ---------------------------------------------------------------- four-bar initial state
def test_four_bar_initial_state_traced_cable_is_named():
    """A traced cable length at or below |d - w| / 2 (or NaN) said "Newton failed"; now the
    error names L and its range (throw=True) or the lane is NaN (throw=False), the other
    lanes equal to the eager call."""
    m = crane.FourBar()
    ref = np.asarray(m.initial_state(P, 17.5, 0.1, 0.05, 0.01))
    with pytest.raises(ValueError, match="too short"):
        m.initial_state(P, 0.5 * float(P.min_cable_length))  # eager: the ValueError
    f = jax.jit(lambda L: m.initial_state(P, L, 0.1, 0.05, 0.01))
    with pytest.raises(Exception, match=r"L \(the cable length\) is too short .* must "
                       r"exceed \|d - w\| / 2"):
        jax.block_until_ready(f(0.5 * float(P.min_cable_length)))
    g = jax.jit(jax.vmap(lambda L: m.initial_state(P, L, 0.1, 0.05, 0.01, throw=False)))
    ys = np.asarray(g(jnp.array([17.5, -3.0, jnp.nan])))
    np.testing.assert_allclose(ys[0], ref, rtol=1e-14, atol=1e-14)
    assert np.all(np.isnan(ys[1:]))


# ---------------------------------------------------------- shaper public entry (issue 17 probe)
import jaxshape.crane as _sh

_LIM = _sh.TrolleyLimits.of(P)
_PLAN = _sh.HoistPlan.move(P, 17.5, 32.5, max_acceleration=0.75, max_velocity=1.5)
_CONST = _sh.HoistPlan.constant(P, 17.5)
_DS = _sh.DoubleStep()


@pytest.mark.parametrize("call,exc,match", [
    (lambda: _DS.command(P, "50", _PLAN, _LIM), TypeError, "transfer distance = '50'"),
    (lambda: _DS.command(P, jnp.array([50.0, 60.0]), _PLAN, _LIM), ValueError,
     r"transfer distance: expected a scalar .* shape \(2,\)"),
    (lambda: _DS.command(P, 50.0, _PLAN, None), TypeError, "limits must be a TrolleyLimits"),
    (lambda: _DS.command(P, 50.0, 17.5, _LIM), TypeError, "hoist must be a HoistPlan"),
    (lambda: _DS.command(None, 50.0, _PLAN, _LIM), TypeError, "params must be a CraneParams"),
    (lambda: _DS.command(P, 50.0, _PLAN, _LIM, throw="no"), TypeError, "throw = 'no'"),
    (lambda: _sh.SingleStep().command(P, 50.0, _CONST, _LIM, start="0"), TypeError, "start"),
    (lambda: _sh.TrolleyLimits("a", 3.0), TypeError, "TrolleyLimits.max_acceleration = 'a'"),
    (lambda: _sh.TrolleyLimits(jnp.array([0.5, 0.6]), 3.0), ValueError,
     r"TrolleyLimits.max_acceleration: expected a scalar, got shape \(2,\)"),
    (lambda: crane.Constant("a"), TypeError, "Constant profile value = 'a'"),
    (lambda: CraneParams.full_scale(payload_mass="a"), TypeError, "CraneParams.payload_mass"),
    (lambda: crane.frequency_coefficients(P, "a"), TypeError, "cable_length = 'a'"),
    (lambda: _sh.HoistPlan.move(P, 17.5, 30.0, start=math.nan), ValueError,
     r"start = .* must be finite and >= 0"),
    (lambda: _sh.HoistPlan.move(P, 17.5, 30.0, start=-5.0), ValueError,
     r"start = .* must be finite and >= 0"),
    (lambda: _sh.HoistPlan.move(P, 17.5, 30.0, cable_range=(math.nan, math.inf)), ValueError,
     "cable_range"),
    (lambda: _sh.HoistPlan.constant(P, 17.5, cable_range=(50.0, 10.0)), ValueError,
     "cable_range"),
    (lambda: _sh.SingleStep(xi_limit=-1.0), ValueError, "SingleStep.xi_limit = -1.0: must be"),
    (lambda: _sh.SingleStep(xi_limit=math.nan), ValueError, "SingleStep.xi_limit = nan"),
    (lambda: _sh.SingleStep(coast_cycles=1.5), TypeError, "SingleStep.coast_cycles = 1.5"),
    (lambda: _sh.Convolved("ZV"), TypeError, "Convolved.shaper = 'ZV': must be an impulse"),
    (lambda: _sh.rigid_body_command(-1.0, _LIM), ValueError, "transfer distance = -1.0"),
    (lambda: _sh.rigid_body_command(50.0, None), TypeError, "limits must be a TrolleyLimits"),
    (lambda: _sh.linear_frequency(P, -1.0), ValueError, r"linear_frequency: L .* too short"),
    (lambda: _sh.linear_frequency(P, math.nan), ValueError, r"linear_frequency: L"),
    (lambda: _sh.hoist_damping(P, -1.0, 0.5), ValueError, r"hoist_damping: L .* too short"),
    (lambda: P.cable_length_for_cg_depth(-1.0), ValueError,
     r"depth = .* must be finite and > cg_offset"),
    (lambda: P.cable_length_for_cg_depth(math.nan), ValueError, "depth"),
    (lambda: crane.FourBar().initial_state(P, 17.5, sway=math.nan), ValueError,
     "sway = .* must be finite"),
    (lambda: crane.FourBar().initial_state(P, 17.5, Ldot=math.inf), ValueError,
     "Ldot = .* must be finite"),
    (lambda: DoublePendulum().initial_state(P, -1.0), ValueError,
     r"DoublePendulum.initial_state: L \(the cable length\) = -1 m is too short"),
    (lambda: DoublePendulum().initial_state(P, 17.5, sway=math.nan), ValueError, "sway"),
    (lambda: _sh.SingleStep().periods(P, -1.0, 0.1), ValueError, r"SingleStep.periods: L"),
    (lambda: P.vertical_cable_projection(0.1), ValueError, "vertical_cable_projection"),
])
def test_shaper_entry_bad_input_named(call, exc, match):
    """Wrong types, shapes and ranges at the public entry of the crane shapers, limits,
    profiles and models (issue 17 probe): a TypeError/ValueError naming the argument,
    never an internal AttributeError or a silently accepted value."""
    with pytest.raises(exc, match=match):
        call()


def test_double_pendulum_initial_state_traced_cable_named():
    f = jax.jit(lambda L: DoublePendulum().initial_state(P, L, sway=0.1))
    np.testing.assert_array_equal(np.asarray(f(17.5)), [0.1, 0.0])
    with pytest.raises(Exception, match=r"DoublePendulum.initial_state: L \(the cable "
                       "length\\) is too short"):
        jax.block_until_ready(f(-1.0))


def test_single_step_traced_bad_distance_nan_lane():
    """A traced invalid transfer distance / start (throw=False): NaN and invalid_input for
    that lane only, the good lane bit-identical to a batch of valid distances; with
    throw=True the error names the distance."""
    ss = _sh.SingleStep(coast_cycles=1)
    g = jax.jit(jax.vmap(lambda S: ss.command(P, S, _CONST, _LIM, throw=False)))
    ok, bad = g(jnp.array([50.0, 60.0])), g(jnp.array([50.0, -5.0]))
    assert np.all(np.asarray(ok.result._value) == RESULTS.successful._value)
    np.testing.assert_array_equal(np.asarray(bad.switching_times[0]),
                                  np.asarray(ok.switching_times[0]))
    assert np.asarray(bad.result._value)[1] == RESULTS.invalid_input._value
    assert np.all(np.isnan(np.asarray(bad.switching_times[1])))
    assert np.isnan(np.asarray(bad.end_time[1]))
    h = jax.jit(lambda S: ss.command(P, S, _CONST, _LIM).switching_times)
    with pytest.raises(Exception, match="transfer distance is invalid: must be finite and > 0"):
        jax.block_until_ready(h(-5.0))
    r = jax.jit(lambda t: ss.command(P, 50.0, _CONST, _LIM, start=t, throw=False))(jnp.nan)
    assert r.result == RESULTS.invalid_input and np.all(np.isnan(np.asarray(r.end_time)))


def test_convolved_traced_bad_limit_nan():
    c = _sh.Convolved(_sh.ZV())
    f = jax.jit(lambda a: c.command(P, 50.0, _CONST, _sh.TrolleyLimits(a, 3.0), throw=False))
    good = f(0.5)
    assert good.result == RESULTS.successful
    np.testing.assert_allclose(np.asarray(good.end_time),
                               np.asarray(c.command(P, 50.0, _CONST, _LIM).end_time),
                               rtol=1e-14)
    bad = f(-0.5)
    assert bad.result == RESULTS.invalid_input and np.isnan(np.asarray(bad.end_time))


@pytest.mark.slow
def test_double_step_traced_bad_inputs_nan_lane():
    """DoubleStep under jit/vmap with a negative distance or limit (throw=False): the bad
    lane NaN with invalid_input (it used to carry finite times), the good lane
    bit-identical to a batch of valid distances; throw=True names the distance."""
    g = jax.jit(jax.vmap(lambda S: _DS.command(P, S, _PLAN, _LIM, throw=False)))
    ok, bad = g(jnp.array([50.0, 60.0])), g(jnp.array([50.0, -1.0]))
    np.testing.assert_array_equal(np.asarray(bad.switching_times[0]),
                                  np.asarray(ok.switching_times[0]))
    assert np.asarray(bad.result._value)[1] == RESULTS.invalid_input._value
    assert np.all(np.isnan(np.asarray(bad.switching_times[1])))
    f = jax.jit(lambda a: _DS.command(P, 50.0, _PLAN, _sh.TrolleyLimits(a, 3.0), throw=False))
    r = f(-0.5)
    assert r.result == RESULTS.invalid_input and np.all(np.isnan(np.asarray(r.switching_times)))
    h = jax.jit(lambda S: _DS.command(P, S, _PLAN, _LIM).switching_times)
    with pytest.raises(Exception, match="transfer distance is invalid: must be finite and > 0"):
        jax.block_until_ready(h(-10.0))


# ---------------------------------------------------------- gradients at invalid lanes (issue 17)
def test_grad_at_invalid_traced_input_is_nan():
    """jax.grad at an invalid traced input with throw=False is NaN (it was 0: the mask had
    no derivative, so an invalid lane looked like a flat optimum); at a valid input the
    gradient is unchanged (finite differences), and under vmap only the bad lane is NaN."""
    ss = _sh.SingleStep(coast_cycles=1)

    def end(S):
        return ss.command(P, S, _CONST, _LIM, throw=False).end_time

    g = jax.grad(end)
    assert math.isnan(float(g(-5.0)))
    fd = (float(end(50.0 + 1e-4)) - float(end(50.0 - 1e-4))) / 2e-4
    assert abs(float(g(50.0)) - fd) < 1e-7
    gv = np.asarray(jax.vmap(g)(jnp.array([50.0, -5.0])))
    assert gv[0] == float(g(50.0)) and math.isnan(gv[1])


def test_simulate_grad_at_invalid_traced_input_is_nan():
    """simulate(throw=False): an invalid lane runs on safe stand-ins; its gradient is NaN
    (it was 0), valid gradients match finite differences, also for a traced params field."""
    def sway(L):  # simulate's guard: the invalid lane runs on stand-ins, its gradient NaN
        return simulate(MODEL, P, TROLLEY, L, (0.0, 10.0), throw=False).sway[-1]

    gs = jax.grad(sway)
    assert math.isnan(float(gs(0.5)))  # 0.5 m < |d - w| / 2
    fd = (float(sway(20.0 + 1e-4)) - float(sway(20.0 - 1e-4))) / 2e-4
    assert abs(float(gs(20.0)) - fd) < 1e-6 * max(1.0, abs(fd))

    def sway_kbar(kb):  # a traced scalar params field (its tangent used to be dropped)
        p = CraneParams.full_scale(radius_of_gyration=kb)
        return simulate(MODEL, p, TROLLEY, 20.0, (0.0, 10.0), throw=False).sway[-1]

    gk = jax.grad(sway_kbar)
    assert math.isnan(float(gk(-1.0)))
    fd = (float(sway_kbar(1.0 + 1e-5)) - float(sway_kbar(1.0 - 1e-5))) / 2e-5
    assert abs(float(gk(1.0)) - fd) < 1e-6 * max(1.0, abs(fd))


def test_initial_state_sway_beyond_the_model_refused():
    """FourBar/DoublePendulum.initial_state(sway=3) returned a value although (2.8) has no
    real spreader angle beyond arcsin(w/d): now a ValueError naming sway and the range;
    traced, an error (throw=True) or a NaN lane (throw=False)."""
    lim = float(P.max_sway)
    for model in (crane.FourBar(), DoublePendulum()):
        with pytest.raises(ValueError, match=r"sway = 3 rad is outside the model's valid "
                           rf"range \|sway\| < arcsin\(w / d\) = {lim:.6g} rad"):
            model.initial_state(P, 17.5, sway=3.0)
    with pytest.raises(ValueError, match="sway = -0.6 rad is outside"):
        crane.FourBar().initial_state(P, 17.5, sway=-0.6)
    crane.FourBar().initial_state(P, 17.5, sway=0.5)  # inside: fine
    m = crane.FourBar()
    g = jax.jit(jax.vmap(lambda s: m.initial_state(P, 17.5, sway=s, throw=False)))
    ys = np.asarray(g(jnp.array([0.2, 3.0])))
    np.testing.assert_allclose(ys[0], np.asarray(m.initial_state(P, 17.5, sway=0.2)),
                               rtol=1e-14, atol=1e-14)
    assert np.all(np.isnan(ys[1]))
    f = jax.jit(lambda s: DoublePendulum().initial_state(P, 17.5, sway=s))
    with pytest.raises(Exception, match="sway is outside the model's valid range"):
        jax.block_until_ready(f(3.0))


def test_profile_non_finite_time():
    """position/velocity/acceleration(t=nan) gave a silent NaN (or, for a Constant, its
    value): a ValueError when t is concrete; traced, NaN at that t for every profile."""
    pr = PiecewiseConstantAcceleration([0.0, 6.0], [0.5, 0.0])
    for fn in (pr.position, pr.velocity, pr.acceleration, crane.Constant(3.0).position):
        with pytest.raises(ValueError, match=r"t = \[?nan\]? s must be finite"):
            fn(math.nan)
    with pytest.raises(ValueError, match="must be finite"):
        pr.position(np.array([1.0, np.inf]))
    for prof in (pr, crane.Constant(3.0)):
        out = np.asarray(jax.jit(lambda t, prof=prof: prof.position(t))(jnp.array([1.0, jnp.nan])))
        assert out[0] == float(prof.position(1.0)) and np.isnan(out[1])
