"""Tests of the crane input shapers (issue 7): jaxshape.crane.shapers."""

import diffrax
import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import assert_rel, central_difference
from jaxshape.crane import CraneParams
import jaxshape.crane as sh
from jaxshape.numerics import RESULTS
from jaxshape.crane import _ds_solve as plant  # the linear plant (3.22), private


@pytest.fixture(scope="module")
def params():
    return CraneParams.full_scale()


@pytest.fixture(scope="module")
def limits(params):
    return sh.TrolleyLimits.of(params)


def _plan(params, cg_i, cg_f):
    return sh.HoistPlan.move(params, params.cable_length_for_cg_depth(cg_i),
                             params.cable_length_for_cg_depth(cg_f), max_acceleration=0.75,
                             max_velocity=1.5)


@pytest.fixture(scope="module")
def ds_fixed(params, limits):
    return sh.DoubleStep().command(params, 50.0, _plan(params, 20.0, 20.0), limits, start=2.0)


@pytest.fixture(scope="module")
def ds_hoist(params, limits):
    return sh.DoubleStep().command(params, 50.0, _plan(params, 35.0, 20.0), limits, start=2.0)


# ------------------------------------------------------------------ double step
def test_table_3_1_fixed_length_row(ds_fixed):
    # Table 3.1, 20 -> 20 (CG depth): 3.0000 3.1859 3.3717 6.3717 (kbar = 1.0 m).
    z = np.asarray(ds_fixed.switching_times)
    np.testing.assert_allclose(z[:4], [3.0000, 3.1859, 3.3717, 6.3717], atol=6e-5)
    # fixed length: the deceleration stage is the mirror image of the acceleration stage
    np.testing.assert_allclose(z[5:], z[:4], atol=1e-10)


def test_ds_fixed_length_closed_form(params, ds_fixed):
    # mu = 0: isosceles triangle, alpha = omega t_a1, beta = pi/2 - alpha/2, t_a1 = v/(2a).
    w = float(sh.linear_frequency(params, params.cable_length_for_cg_depth(20.0)))
    ta1 = 3.0 / (2 * 0.5)
    beta = np.pi / 2 - w * ta1 / 2
    z = np.asarray(ds_fixed.switching_times)
    np.testing.assert_allclose(z[:4], [ta1, ta1 + beta / w, ta1 + 2 * beta / w,
                                       2 * ta1 + 2 * beta / w], rtol=1e-12)


def test_ds_hoisting_satisfies_printed_constraints(params, ds_hoist):
    z = ds_hoist.switching_times
    T = z[4]
    check = eqx.filter_jit(sh.double_step_constraints)  # eager: ~20 s of op dispatch
    for zs, s in ((z[:4], jnp.asarray(2.0)), (z[5:], T)):
        r = check(zs, params, ds_hoist.hoist, s, jnp.asarray(0.5), jnp.asarray(3.0))
        assert np.max(np.abs(np.asarray(r))) < 1e-10
    # the distance and the final velocity are exact
    te = ds_hoist.end_time
    assert abs(float(ds_hoist.trolley.position(te)) - 50.0) < 1e-9
    assert abs(float(ds_hoist.trolley.velocity(te))) < 1e-12
    assert abs(float(ds_hoist.trolley.velocity(2.0 + z[3])) - 3.0) < 1e-12
    # hoisting makes the stage asymmetric (negative damping): t_a1 < v / (2 a)
    assert float(z[0]) < 3.0 - 0.3


def _linear_field(t, y, args):
    """(3.21) with the corrected forcing (L - alpha R) fddot / D (seed erratum), l = k3(L)."""
    params, hoist, trolley = args
    a = (params.trolley_spacing - params.spreader_spacing) / params.spreader_spacing
    R = params.cg_offset
    L, Ld, Ldd = hoist.kinematics(t)
    l, ld, _ = plant._hanging(params, L, Ld, Ldd)
    D = plant._denominator(params, l)
    w = sh.linear_frequency(params, L, Ld, Ldd)
    mu = sh.hoist_damping(params, L, Ld)
    acc = trolley.acceleration(t)
    return jnp.stack([y[1], -2 * mu * y[1] - w**2 * y[0] - (l - a * R) * acc / D])


@eqx.filter_jit
def _linear_solve(params, hoist, trolley, t0, t1):
    ts = jnp.linspace(t0, t1, 400)
    bps = jnp.concatenate([trolley.breakpoints, hoist.breakpoints])
    ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-10, atol=1e-12),
                                          jump_ts=bps)
    sol = diffrax.diffeqsolve(diffrax.ODETerm(_linear_field), diffrax.Dopri8(), t0, t1, 0.01,
                              jnp.zeros(2), args=(params, hoist, trolley),
                              saveat=diffrax.SaveAt(ts=ts), stepsize_controller=ctrl,
                              max_steps=20000)
    return ts, sol.ys


def _linear_3_21(params, hoist, trolley, t0, t1):
    # one compilation for every call: arrays only (floats would be static under filter_jit)
    p = jax.tree_util.tree_map(lambda x: jnp.asarray(x, float), params)
    ts, ys = _linear_solve(p, hoist, trolley, jnp.asarray(t0, float), jnp.asarray(t1, float))
    return np.asarray(ts), np.asarray(ys)


def test_ds_linear_model_zero_residual(params, ds_fixed, ds_hoist):
    # Fixed length: the DS stage is exact for the linear model (3.21): phi, phidot = 0 after it.
    ts, ys = _linear_3_21(params, ds_fixed.hoist, ds_fixed.trolley, 0.0,
                          float(ds_fixed.end_time) + 10.0)
    peak = np.max(np.abs(ys[:, 0]))
    after = ts > float(ds_fixed.end_time)
    assert np.max(np.abs(ys[after, 0])) < 1e-7 * peak
    # Hoisting 35 -> 20: the WKB/phase-plane design leaves a small residual, much smaller
    # than a rigid-body move's.
    ts, ys = _linear_3_21(params, ds_hoist.hoist, ds_hoist.trolley, 0.0,
                          float(ds_hoist.end_time) + 10.0)
    res_ds = np.max(np.abs(ys[ts > float(ds_hoist.end_time), 0]))
    assert res_ds < 0.06 * np.max(np.abs(ys[:, 0]))


def test_ds_gradient_matches_finite_difference(params, limits):
    plan = _plan(params, 35.0, 20.0)

    def ta1(kbar):
        p = CraneParams.full_scale(radius_of_gyration=kbar)
        return sh.DoubleStep().command(p, 50.0, plan, limits, start=2.0).switching_times[0]

    # One compiled program gives the gradient and the values of the finite difference (the
    # eager solve is a second compilation of the DS solve, about as large: half the time)
    vg = jax.jit(jax.value_and_grad(ta1))
    _, g = vg(jnp.asarray(1.0))
    fd = central_difference(lambda k: float(vg(jnp.asarray(k))[0]), 1.0, 1e-4)
    assert abs(float(g)) > 1e-3
    assert_rel(float(g), fd, 1e-5, "d t_a1 / d kbar")


def test_ds_variants_share_one_solve(params, limits, ds_hoist):
    # printed_signs is a traced flag of the default's compiled DS solve; the value from
    # its own compilation in the previous session (report issue 7): t_a1 = 3.97732 with
    # the printed exponent signs.
    plan = ds_hoist.hoist
    z_ps = sh.DoubleStep(printed_signs=True).command(params, 50.0, plan, limits, start=2.0)
    assert_rel(float(z_ps.switching_times[0]), 3.9773199055, 1e-8, "printed signs t_a1")


def test_two_step_design_levels(limits):
    # With free levels the profile still covers S, reaches v_max, ends at rest, stays in
    # |a| <= a_max; levels None is the same profile as levels = 1.
    from jaxshape.crane import TwoStepDesign
    u = jnp.array([2.5, 1.4, 2.4, 1.3])
    p1 = TwoStepDesign(u).profile(50.0, limits, 2.0)
    p2 = TwoStepDesign(u).with_levels(1.0).profile(50.0, limits, 2.0)
    np.testing.assert_allclose(np.asarray(p1.switch_times), np.asarray(p2.switch_times),
                               rtol=1e-15)
    d = TwoStepDesign(u, jnp.array([0.6, 0.9, 0.8, 0.45]))
    prof = d.profile(50.0, limits, 2.0)
    t = np.asarray(prof.switch_times)
    assert np.all(np.diff(t) >= 0)
    assert abs(float(prof.position(t[-1] + 1.0)) - 50.0) < 1e-9
    assert abs(float(prof.velocity(t[-1]))) < 1e-12
    assert abs(float(prof.velocity(0.5 * (t[3] + t[4]))) - 3.0) < 1e-12
    assert np.max(np.abs(np.asarray(prof.levels))) <= 0.5 * (1 + 1e-15)
    np.testing.assert_allclose(np.asarray(prof.levels)[[0, 2, 4, 6]],
                               0.5 * np.array([0.6, 0.9, -0.8, -0.45]), rtol=1e-15)
    # drive-limit enforcement is by projection in Adam only: LM refuses free levels
    from jaxshape.crane import ShaperOptimizer
    with pytest.raises(ValueError, match="levels=True needs method='adam'"):
        ShaperOptimizer("levenberg-marquardt", levels=True)
    with pytest.raises(ValueError, match="method"):
        ShaperOptimizer("sgd")


def test_ds_distance_too_short(params, limits):
    with pytest.raises(ValueError, match="shorter than the distance"):
        sh.DoubleStep().command(params, 10.0, _plan(params, 20.0, 20.0), limits, start=2.0)


def test_bad_inputs(params, limits):
    with pytest.raises(ValueError, match="outside the cable range"):
        sh.HoistPlan.move(params, 30.0, 0.5)
    with pytest.raises(ValueError, match="outside the cable range"):
        sh.HoistPlan.move(params, 30.0, 60.0, cable_range=(1.0, 50.0))
    with pytest.raises(ValueError, match="max_velocity"):
        sh.TrolleyLimits(0.5, -1.0)
    with pytest.raises(ValueError, match="distance"):
        sh.DoubleStep().command(params, -5.0, _plan(params, 20.0, 20.0), limits)
    with pytest.raises(ValueError, match="constant-cable-length"):
        sh.SingleStep().command(params, 50.0, _plan(params, 35.0, 20.0), limits)


# ------------------------------------------------------------------ single step
def test_single_step_variants(params):
    lim = sh.TrolleyLimits(2.0, 10.0, 8.0)  # tau_s = 8 s: n = 1 ((3.2), T_c ~ 6.7 s)
    plan = sh.HoistPlan.constant(params, 17.5)
    out = {}
    Ta, Tc = sh.SingleStep("LDP").periods(params, 17.5, 1.0)
    out["LDP"] = (float(Ta) / 2, 1.5 * float(Tc), None)
    for v in ("NDP", "NSP"):  # (LDP's command is the same code path with T_a = T_c)
        c = sh.SingleStep(v).command(params, 50.0, plan, lim)
        t1, t2, t3, n, acc = (float(x) for x in c.switching_times)
        assert n == 1
        # (3.3): S = f'' dt_a^2 + f'' dt_a dt_c
        assert_rel(acc * t1**2 + acc * t1 * (t2 - t1), 50.0, 1e-10, v)
        assert abs(float(c.trolley.position(c.end_time)) - 50.0) < 1e-9
        out[v] = (t1, t2 - t1, acc)
    # LDP: T_a = T_c = 2 pi / omega_o with the (2.15) linear frequency (printed closed form,
    # exact for k1 = 1)
    d, w, R, kb, g, L = 2.825, 1.4125, 2.5, 1.0, 9.81, 17.5
    k1, k3, k4 = (d - w) / w, np.sqrt(L * L - 0.25 * (d - w) ** 2), d * w / 8
    G0 = kb**2 * k1**2 + (k3 - k1 * R) ** 2
    w0 = np.sqrt(g * (k3**2 + 2 * k4 + k1**2 * k3 * R) / (k3 * G0))
    assert_rel(out["LDP"][0], np.pi / w0, 1e-9, "LDP t_1")
    assert_rel(out["LDP"][1], 1.5 * 2 * np.pi / w0, 1e-9, "LDP coast")
    # NDP: softening -> the acceleration-stage period is longer... (3.5) bracket > 1 here
    assert out["NDP"][0] != pytest.approx(out["LDP"][0], rel=1e-4)
    # NSP: simple pendulum of length L is much slower than the four-bar
    assert out["NSP"][0] > 1.2 * out["LDP"][0]


def test_coefficients_match_printed_closed_forms(params):
    # omega_o and c4 printed with (2.15) are right for k1 = 1 (seed errata)
    w0, c1, c2, c3, c4 = (float(x) for x in plant._coefficients(params, 17.5))  # jitted
    d, w, R, kb, L = 2.825, 1.4125, 2.5, 1.0, 17.5
    k1, k3 = (d - w) / w, np.sqrt(L * L - 0.25 * (d - w) ** 2)
    G0 = kb**2 * k1**2 + (k3 - k1 * R) ** 2
    assert_rel(c4, k3 * (k3 - k1 * R) / G0, 1e-9, "c4")
    assert_rel(w0, float(np.sqrt(9.81 * (k3**2 + d * w / 4 + k1**2 * k3 * R) / (k3 * G0))),
               1e-9, "omega_o")


# ------------------------------------------------------------------ linear catalogue
def test_catalogue_unity_gain_and_zero_vibration():
    for name, s in sh.CATALOGUE.items():
        A, t = s.impulses(1.0)
        assert_rel(float(jnp.sum(A)), 1.0, 1e-12, name)
        assert np.all(np.asarray(A) > 0)
        v = float(sh.residual_vibration(s, 1.0, 1.0))
        if name in ("EI", "3-hump EI"):
            assert abs(v - 0.05) < 1e-12, name  # V_tol at the nominal frequency by design
        else:  # ZV, ZVD, ZVDD, MZV and 2-hump EI vanish at the nominal frequency
            assert v < 1e-12, name
    # damped ZV/ZVD/ZVDD/MZV: zero vibration at the design point
    for s in (sh.ZV(), sh.ZVD(), sh.ZVDD(), sh.MZV()):
        assert float(sh.residual_vibration(s, 2.0, 2.0, 0.1)) < 1e-12


def test_insensitivity_bands():
    # published 5 % insensitivities: ZV ~ +-3 % (I = 0.06), ZVD ~ +-14 %, EI ~ +-20 %,
    # 2-hump EI ~ +-35 %; ZV's is exact: |cos(pi r / 2)| = 0.05.
    lo, hi = sh.insensitivity_band(sh.ZV())
    r = 2 * np.arccos(0.05) / np.pi
    assert_rel(hi, 2 - r, 1e-9, "ZV upper")
    assert_rel(lo, r, 1e-9, "ZV lower")
    widths = {n: np.subtract(*sh.insensitivity_band(s)[::-1]) for n, s in sh.CATALOGUE.items()}
    assert 0.06 < widths["ZV"] < 0.07
    assert 0.27 < widths["ZVD"] < 0.30
    assert 0.38 < widths["EI"] < 0.42
    assert 0.68 < widths["2-hump EI"] < 0.76
    assert widths["3-hump EI"] > widths["2-hump EI"]
    assert widths["ZV"] < widths["MZV"] < widths["ZVD"] < widths["ZVDD"]


def _oscillator(t, y, args):
    w, trolley = args
    return jnp.stack([y[1], -w**2 * y[0] - trolley.acceleration(t)])


def test_convolved_command_matches_linear_oscillator():
    # A ZVD-shaped rigid-body move on a linear oscillator x'' + w^2 x = -u(t) (diffrax) leaves
    # the residual predicted by residual_vibration when w is off-design.
    from jaxshape.crane import PiecewiseConstantAcceleration
    params = CraneParams.full_scale()
    lim = sh.TrolleyLimits(0.5, 3.0)
    w_design, w_true = 0.8, 0.92
    plan = sh.HoistPlan.constant(params, 20.0)
    shaped = sh.Convolved(sh.ZVD(), omega=w_design).command(params, 50.0, plan, lim)
    te = float(shaped.end_time)
    assert abs(float(shaped.trolley.position(te)) - 50.0) < 1e-9
    bt, bj = sh.rigid_body_command(50.0, lim)
    k = shaped.trolley.switch_times.shape[0]
    # the unshaped move padded with zero-jump switches to the shaped one's size: one
    # compiled diffrax solve serves both
    base = PiecewiseConstantAcceleration(
        jnp.concatenate([bt, jnp.full((k - 4,), bt[-1])]),
        jnp.concatenate([jnp.cumsum(bj), jnp.zeros((k - 4,))]))

    @jax.jit
    def run(trolley):
        ctrl = diffrax.ClipStepSizeController(diffrax.PIDController(rtol=1e-10, atol=1e-12),
                                              jump_ts=trolley.breakpoints)
        sol = diffrax.diffeqsolve(diffrax.ODETerm(_oscillator), diffrax.Dopri8(), 0.0, te,
                                  0.01, jnp.zeros(2), args=(w_true, trolley),
                                  stepsize_controller=ctrl, max_steps=20000)
        y = sol.ys[-1]
        return jnp.hypot(y[0], y[1] / w_true)

    ratio = float(run(shaped.trolley)) / float(run(base))
    assert_rel(ratio, float(sh.residual_vibration(sh.ZVD(), w_design, w_true)), 1e-6,
               "shaped / unshaped residual")


# ------------------------------------------------------------------ exact double step (issue 20)
def _np_profile(prof):
    """(position, velocity, acceleration) of a PiecewiseConstantAcceleration in NumPy."""
    ts = np.asarray(prof.switch_times, float)
    lv = np.asarray(prof.levels, float)
    da = lv - np.concatenate([[0.0], lv[:-1]])
    x0, v0, t0 = (float(prof.initial_position), float(prof.initial_velocity),
                  float(prof.start_time))

    def ev(t):
        d = np.maximum(t - ts, 0.0)
        on = t >= ts
        return (x0 + v0 * (t - t0) + 0.5 * np.sum(da * d**2), v0 + np.sum(da * d),
                float(np.sum(da * on)))
    return ev, ts


def _scipy_linear(params, hoist, trolley, t_end):
    """Independent integration (scipy DOP853, rtol 1e-12) of the linear variable-length
    pendulum (3.21)-(3.22) with the corrected forcing (l - alpha R) f'' / D (seed erratum),
    l = k3(L), from rest at t = 0; piece by piece between all switching times."""
    from scipy.integrate import solve_ivp
    d, w, R, kb, g = (float(params.trolley_spacing), float(params.spreader_spacing),
                      float(params.cg_offset), float(params.radius_of_gyration),
                      float(params.gravity))
    al, c = (d - w) / w, 0.25 * (d - w) ** 2
    hz, hts = _np_profile(hoist.profile)
    fz, fts = _np_profile(trolley)

    def rhs(t, y):
        L, Ld, Ldd = hz(t)
        l = np.sqrt(L * L - c)
        ld = L * Ld / l
        ldd = (Ld**2 + L * Ldd) / l - (L * Ld) ** 2 / l**3
        D = l * l - 2 * al * R * l + al**2 * (kb**2 + R**2)
        w2 = (g * (l + al**2 * R) - al * d * R * ldd / w) / D
        mu = ld * (l - al * R) / D
        return [y[1], -2 * mu * y[1] - w2 * y[0] - (l - al * R) / D * fz(t)[2]]

    edges = np.unique(np.concatenate([[0.0, t_end], hts, fts]))
    edges = edges[(edges >= 0) & (edges <= t_end)]
    y = np.zeros(2)
    out = {}
    for a_, b_ in zip(edges[:-1], edges[1:]):
        # the right-hand side is evaluated inside each piece only (one-sided at its ends)
        e = 1e-12 * max(1.0, b_)

        def inside(t, y, lo=a_ + e, hi=b_ - e):
            return rhs(min(max(t, lo), hi), y)

        sol = solve_ivp(inside, (a_, b_), y, method="DOP853", rtol=1e-12, atol=1e-14)
        y = sol.y[:, -1]
        out[float(b_)] = y.copy()
    return out


@pytest.fixture(scope="module")
def exact_hoist(params, limits):
    return sh.DoubleStep(method="exact").command(params, 50.0, _plan(params, 35.0, 20.0),
                                                 limits, start=2.0)


def test_exact_ds_zero_residual_on_linear_model(params, exact_hoist):
    # The exact DS leaves the linear model at rest after each stage, to the solver's
    # tolerance, on an independent scipy integration; the approximate (3.45)-(3.47) does not.
    c = exact_hoist
    z = np.asarray(c.switching_times)
    te = float(c.end_time)
    states = _scipy_linear(params, c.hoist, c.trolley, te)
    L0 = float(params.cable_length_for_cg_depth(35.0))
    l0 = np.sqrt(L0**2 - 0.25 * (2.825 - 1.4125) ** 2)
    phi_L = 0.5 * (l0 - 2.5) / (9.81 * (l0 + 2.5))  # static deflection scale at a = 0.5
    for t in (2.0 + z[3], te):  # end of the acceleration stage, end of the transfer
        y = states[min(states, key=lambda s: abs(s - t))]
        assert abs(y[0]) < 1e-9 * phi_L and abs(y[1]) < 1e-9 * phi_L, (t, y)
    # t_o is the zero-velocity crossing of the coast (Fig. 3.11)
    states_o = _scipy_linear(params, c.hoist, c.trolley.__class__(
        c.trolley.switch_times[:2], c.trolley.levels[:2], start_time=2.0), 2.0 + z[1])
    assert abs(states_o[max(states_o)][1]) < 1e-9 * phi_L
    # the approximate design's residual on the same model is far from zero
    approx = sh.DoubleStep().command(params, 50.0, c.hoist, sh.TrolleyLimits.of(params),
                                     start=2.0)
    za = np.asarray(approx.switching_times)
    ya = _scipy_linear(params, approx.hoist, approx.trolley, 2.0 + za[3])[2.0 + za[3]]
    assert np.hypot(*ya) > 1e-3 * phi_L
    # (3.36), the distance and the stop are exact
    assert abs(0.5 * (z[0] + z[3] - z[2]) - 3.0) < 1e-12
    assert abs(float(c.trolley.position(te)) - 50.0) < 1e-9
    # the exact times (scipy fsolve on the same model, rtol 1e-12, during development:
    # 2.588398214, 3.664752894, 3.980205445, 7.391807231)
    np.testing.assert_allclose(z[:4], [2.588398214, 3.664752894, 3.980205445, 7.391807231],
                               atol=2e-9)


def test_exact_ds_fixed_length_is_closed_form(params, limits, ds_fixed):
    # mu = 0 and a constant forcing coefficient: the exact DS is the closed form, i.e. the
    # approximate DS.
    ce = sh.DoubleStep(method="exact").command(params, 50.0, ds_fixed.hoist, limits,
                                               start=2.0)
    np.testing.assert_allclose(np.asarray(ce.switching_times),
                               np.asarray(ds_fixed.switching_times), rtol=0, atol=1e-11)


def test_exact_ds_options_validated():
    with pytest.raises(ValueError, match="method"):
        sh.DoubleStep(method="bogus")
    with pytest.raises(ValueError, match="printed_signs"):
        sh.DoubleStep(method="exact", printed_signs=True)
    with pytest.raises(ValueError, match="frequency"):
        sh.DoubleStep(method="exact", frequency="nonlinear")
    with pytest.raises(ValueError, match="needs method='exact'"):
        sh.DoubleStep(frequency="four-bar")


def test_exact_ds_fourbar_frequency_ratio(params):
    # omega_o of (2.15) over omega_o of (3.22): the printed (2.15) closed form is exact for
    # k1 = 1 (seed errata); (3.22) is g (l + R) / ((l - R)^2 + kbar^2) at k1 = 1.
    from jaxshape.crane._exact_ds import frequency_ratio
    L = 17.5
    d, w, R, kb, g = 2.825, 1.4125, 2.5, 1.0, 9.81
    k3 = np.sqrt(L * L - 0.25 * (d - w) ** 2)
    G0 = kb**2 + (k3 - R) ** 2
    w215 = np.sqrt(g * (k3**2 + d * w / 4 + k3 * R) / (k3 * G0))
    w322 = np.sqrt(g * (k3 + R) / G0)
    assert_rel(float(frequency_ratio(params, L)), w215 / w322, 1e-9, "omega ratio")


@pytest.mark.slow
def test_exact_ds_gradient_matches_finite_difference(params, limits):
    # implicit gradient through the optimistix root solve and the diffrax transition maps
    plan = _plan(params, 35.0, 20.0)

    def times(kbar):
        p = CraneParams.full_scale(radius_of_gyration=kbar)
        z = sh.DoubleStep(method="exact").command(p, 50.0, plan, limits,
                                                  start=2.0).switching_times
        return z[0], z[4]

    g = jax.grad(lambda k: times(k)[0])(jnp.asarray(1.0))
    fd = central_difference(lambda k: float(times(jnp.asarray(k))[0]), 1.0, 1e-4)
    assert abs(float(g)) > 1e-4
    assert_rel(float(g), fd, 1e-5, "d t_a1 / d kbar (exact DS)")
    gT = jax.grad(lambda k: times(k)[1])(jnp.asarray(1.0))
    fdT = central_difference(lambda k: float(times(jnp.asarray(k))[1]), 1.0, 1e-4)
    assert_rel(float(gT), fdT, 1e-5, "d T / d kbar (exact DS)")


# ------------------------------------------------------------------ robust DS solves (issue 17)
def _random_plans(params, n, seed, wide=False):
    """Random transfers inside what the constructors accept: CG depth 10-45 m (wide: 5-50 m),
    hoist at 0.2-0.75 m/s^2 and 0.5-2 m/s (full scale allows 0.75 and 2), S 30-120 m; the
    hoist starts during the acceleration stage (0-4 s; wide: anywhere in the transfer, and
    trolley limits a 0.2-0.5 m/s^2, v 1-3 m/s)."""
    rng = np.random.default_rng(seed)
    lo, hi = (5.0, 50.0) if wide else (10.0, 45.0)
    d0, d1 = rng.uniform(lo, hi, n), rng.uniform(lo, hi, n)  # CG depths [m]
    L0 = np.asarray(params.cable_length_for_cg_depth(d0))
    L1 = np.asarray(params.cable_length_for_cg_depth(d1))
    S = rng.uniform(30.0, 120.0, n)
    ha, hv = rng.uniform(0.2, 0.75, n), rng.uniform(0.5, 2.0, n)
    if wide:
        a, v = rng.uniform(0.2, 0.5, n), rng.uniform(1.0, 3.0, n)
        hs = rng.uniform(0.0, 1.0, n) * S / v
    else:
        a, v = np.full(n, 0.5), np.full(n, 3.0)
        hs = rng.uniform(0.0, 4.0, n)
    return [dict(L0=L0[k], L1=L1[k], S=S[k], hs=hs[k], ha=ha[k], hv=hv[k], a=a[k], v=v[k])
            for k in range(n)]


def _plan_of(params, q):
    return sh.HoistPlan.move(params, q["L0"], q["L1"], start=q["hs"],
                             max_acceleration=q["ha"], max_velocity=q["hv"])


@jax.jit
def _ds_checks(z, S, a, v, L0, L1, hs, ha, hv):
    """Residuals of the solved equations ((3.36), (3.45)-(3.47) in the solved form, both
    stages), evaluated by the public function."""
    p = CraneParams.full_scale()
    plan = sh.HoistPlan.move(p, L0, L1, start=hs, max_acceleration=ha, max_velocity=hv)
    r1 = sh.double_step_residual(z[:4], p, plan, 0.0, a, v)
    r2 = sh.double_step_residual(z[5:], p, plan, z[4], a, v)
    return jnp.concatenate([r1, r2])


def _check_random_plans(params, plans, verify_infeasible):
    # Every plan: either switching times that solve the DS equations (checked here by the
    # public residual functions: the solved form and the printed (3.45)-(3.47)) and give a
    # realisable profile that covers S and stops, or invalid_input (with throw=True: the
    # ValueError naming the transfer distance and max_velocity), which
    # `verify_infeasible` confirms independently. Before the global search of `_ds_search`
    # 22 of these 200 plans failed ("nonlinear solve diverged"); the continuation alone
    # from the fixed-length closed form misses the roots where the first step takes almost
    # all of v / a.
    infeasible = []
    for q in plans:
        plan = _plan_of(params, q)
        lim = sh.TrolleyLimits(q["a"], q["v"])
        c = sh.DoubleStep().command(params, q["S"], plan, lim, throw=False)
        rc = int(c.result._value)
        if rc == int(RESULTS.invalid_input._value):
            infeasible.append(q)
            with pytest.raises(ValueError, match="transfer distance .* shorter than the "
                               "distance .* max_velocity"):
                sh.DoubleStep().command(params, q["S"], plan, lim)
            continue
        assert rc == 0, (q, rc)
        z = np.asarray(c.switching_times)
        r = _ds_checks(c.switching_times, *(jnp.asarray(q[k]) for k in
                                            ("S", "a", "v", "L0", "L1", "hs", "ha", "hv")))
        assert np.max(np.abs(np.asarray(r))) < 1e-9, (q, z)
        for zz in (z[:4], z[5:]):
            assert zz[0] > 0 and zz[2] >= zz[0] and zz[3] > zz[2], (q, z)
        assert z[4] >= z[3] - 1e-9
        te = c.end_time
        assert abs(float(c.trolley.position(te + 1.0)) - q["S"]) < 1e-8
        assert abs(float(c.trolley.velocity(te))) < 1e-10
    for q in infeasible:
        verify_infeasible(params, q)
    return infeasible


def test_ds_random_plans(params):
    # 200 plans, eager (one compiled solve, the module's): all solved (22 failed before).
    infeasible = _check_random_plans(params, _random_plans(params, 200, 1), None)
    assert not infeasible


def _stage_roots_np(params, plan, s_of, a, v, D, cmax):
    """All roots (d_1, c) in 0 < d_1 < D, 0 <= c <= cmax of one stage's reduced equation
    F = A e^{-M_c} e^{-i theta_c} - C (see `_ds_search`), independently: the phases by
    scipy quad of `linear_frequency`, the damping by `damping_integral`, roots by
    scipy.optimize.root from an 8 x 20 grid of starts. ``s_of(y)``: the stage start."""
    import scipy.integrate as si
    import scipy.optimize as so

    w = jax.jit(lambda t: sh.linear_frequency(params, *plan.kinematics(t)))
    M = jax.jit(lambda t1, t2: sh.damping_integral(params, plan, t1, t2))
    bps = np.asarray(plan.breakpoints)

    def ph(t1, t2):
        pts = [b for b in bps if min(t1, t2) < b < max(t1, t2)]
        return si.quad(lambda t: float(w(t)), t1, t2, points=pts or None, epsabs=1e-12,
                       epsrel=1e-12, limit=200)[0]

    def F(y):
        d1, c = y
        s = s_of(y)
        a1, th, a2 = ph(s, s + d1), ph(s + d1, s + d1 + c), ph(s + d1 + c, s + c + D)
        M1, Mc = float(M(s, s + d1)), float(M(s + d1, s + d1 + c))
        M2 = float(M(s + d1 + c, s + c + D))
        A = 1 - np.exp(-M1 - 1j * a1)
        C = 1 - np.exp(M2 + 1j * a2)
        f = A * np.exp(-Mc - 1j * th) - C
        return [f.real, f.imag]

    roots = []
    for d1 in np.linspace(0.06, 0.94, 8) * D:
        for c in np.linspace(0.0, 1.0, 20) * cmax:
            sol = so.root(F, [d1, c], tol=1e-12)
            y = sol.x
            if (sol.success and np.max(np.abs(F(y))) < 1e-9 and 0 < y[0] < D
                    and 0 <= y[1] <= cmax
                    and not any(np.allclose(y, r, atol=1e-6) for r in roots)):
                roots.append(y)
    return roots


def _verify_distance_too_short(params, q):
    """No DS root pair (stage coasts up to 2 slowest periods) fits the transfer: for every
    stage-1 root and every stage-2 root (its start T eliminated by the distance equation),
    T < the end of stage 1, i.e. the stages need more than S."""
    plan = _plan_of(params, q)
    a, v, S = q["a"], q["v"], q["S"]
    D = v / a
    Lmax = max(q["L0"], q["L1"])
    cmax = 2 * 2 * np.pi / float(sh.linear_frequency(params, Lmax))

    def dist(y, sign, v0):
        ta1, tc1, ta2 = y[0], y[0] + y[1], y[1] + D
        return v0 * ta2 + sign * a * (0.5 * ta2**2 - 0.5 * (ta2 - ta1) ** 2
                                      + 0.5 * (ta2 - tc1) ** 2)

    roots1 = _stage_roots_np(params, plan, lambda y: 0.0, a, v, D, cmax)
    assert roots1, q
    for y1 in roots1:
        def T_of(y2, y1=y1):
            return y1[1] + D + (S - dist(y1, 1.0, 0.0) - dist(y2, -1.0, v)) / v
        for y2 in _stage_roots_np(params, plan, T_of, a, v, D, cmax):
            assert T_of(y2) < y1[1] + D, (q, y1, y2)


@pytest.mark.slow
def test_ds_random_plans_wide(params):
    # 400 plans over a wider range (hoisting anywhere in the transfer, CG depth 5-50 m,
    # trolley limits varied): all solved but those whose stages need more than S, each
    # confirmed by the independent scipy root scan. Measured (seed 3): 0 of 400 left; when
    # the search took the shortest-coast root instead of the shortest-distance one, 2 were
    # reported too short and this scan found root pairs that fit (fixed).
    infeasible = _check_random_plans(params, _random_plans(params, 400, 3, wide=True),
                                     _verify_distance_too_short)
    assert len(infeasible) <= 4


def test_double_step_too_long_transfer_is_explained(params):
    """Issue 17 probe: S = 1e6 m ended in a bare "maximum number of steps" RuntimeError
    blaming the hoist; now the message says the distance is beyond the DS solve's supported
    range and why (the coast end time at which float64 cannot resolve the constraints)."""
    lim = sh.TrolleyLimits.of(params)
    plan = sh.HoistPlan.move(params, 17.5, 32.5, max_acceleration=0.75, max_velocity=1.5)
    with pytest.raises(RuntimeError, match=r"transfer distance S = 1e\+06 m is beyond the DS "
                       r"solve's supported range"):
        sh.DoubleStep().command(params, 1e6, plan, lim)
    r = sh.DoubleStep().command(params, 1e6, plan, lim, throw=False)
    assert r.result != RESULTS.successful
