"""Tests of the linear impulse-shaper catalogue (issue 20: the damped EI family and one
residual-vibration convention; issue 17: option validation; issue 19: the comparison view).

Every reference here is computed independently of jaxshape: the residual vibration in
numpy from its definition, scipy simulations of the damped oscillator, the published
undamped closed forms typed in, scipy brentq for band edges, central differences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from jaxshape import crane
from jaxshape.crane import EI, MZV, ZV, ZVD, ZVDD, ThreeHumpEI, TwoHumpEI
from jaxshape.numerics import RESULTS

EI_FAMILY = (EI(), TwoHumpEI(), ThreeHumpEI())
ZETAS = (0.0, 0.05, 0.1, 0.2, 0.3)


def V_np(A, t, w, zeta):
    """Singer-Seering residual (fraction) in numpy, straight from the definition."""
    A, t = np.asarray(A, float), np.asarray(t, float)
    w = np.asarray(w, float)[..., None]
    wd = w * math.sqrt(1 - zeta**2)
    S = np.sum(A * np.exp(zeta * w * t) * np.exp(1j * wd * t), axis=-1)
    return np.exp(-zeta * w[..., 0] * t[-1]) * np.abs(S)


def _published(name, V):
    """The undamped closed forms as published (Singhose et al. 1994, 1997), in periods."""
    if name == "EI":
        return [(1 + V) / 4, (1 - V) / 2, (1 + V) / 4], [0, 0.5, 1]
    if name == "2-hump EI":
        X = (V**2 * (math.sqrt(1 - V**2) + 1)) ** (1 / 3)
        a = (3 * X**2 + 2 * X + 3 * V**2) / (16 * X)
        return [a, 0.5 - a, 0.5 - a, a], [0, 0.5, 1, 1.5]
    a1 = (1 + 3 * V + 2 * math.sqrt(2 * V * (V + 1))) / 16
    a2 = (1 - V) / 4
    return [a1, a2, 1 - 2 * (a1 + a2), a2, a1], [0, 0.5, 1, 1.5, 2]


# ------------------------------------------------------------------ the damped EI family
@pytest.mark.parametrize("shaper", EI_FAMILY, ids=lambda s: s.name)
def test_undamped_equals_published_closed_form(shaper):
    w = 2.5
    A0, p0 = _published(shaper.name, 0.05)
    A, t = shaper.impulses(w)  # the closed form itself
    np.testing.assert_allclose(A, A0, rtol=0, atol=1e-15)
    np.testing.assert_allclose(t, np.array(p0) * 2 * np.pi / w, rtol=1e-15, atol=0)
    d = shaper.design(0.0)  # the constraint solve, started from the closed form
    np.testing.assert_allclose(d.amplitudes, A0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(d.times_per_period, p0, rtol=0, atol=1e-12)
    # the undamped structure: zeros/humps symmetric about r = 1 (r -> 2 - r)
    np.testing.assert_allclose(np.sort(2 - np.asarray(d.zero_ratios)), d.zero_ratios,
                               atol=1e-12)


@pytest.mark.parametrize("shaper", EI_FAMILY, ids=lambda s: s.name)
def test_damped_designs_meet_their_definition(shaper):
    """Residual at the design frequency <= tolerance (+1e-10) for zeta = 0 ... 0.3, the
    hump/zero structure on a dense grid, positive impulses, unity gain."""
    tol, w = shaper.tolerance, 2.5
    for z in ZETAS:
        A, t = (np.asarray(x) for x in shaper.impulses(w, z))
        assert abs(A.sum() - 1) < 1e-13 and np.all(A > 0) and np.all(np.diff(t) > 0)
        v_lib = float(crane.residual_vibration(shaper, w, w, z))
        v_ref = float(V_np(A, t, w, z))
        assert abs(v_lib - v_ref) < 1e-13
        assert v_ref <= tol + 1e-10, (z, v_ref)
        if shaper.name == "2-hump EI":  # a zero at the design frequency
            assert v_ref < 1e-10
        else:  # a hump exactly at the tolerance
            assert abs(v_ref - tol) < 1e-10
        d = shaper.design(z)
        zr, hr = np.asarray(d.zero_ratios), np.asarray(d.hump_ratios)
        assert np.all(V_np(A, t, w * zr, z) < 1e-10)
        np.testing.assert_allclose(V_np(A, t, w * hr, z), tol, atol=1e-10)
        for h in hr:  # humps are local maxima
            assert np.all(V_np(A, t, w * np.array([h - 1e-3, h + 1e-3]), z) < tol)
        # between the outermost zeros nothing exceeds the tolerance, and the humps are the
        # only local maxima that reach it (at large zeta the upper outer zero moves far out,
        # 6.9 x the design frequency for the 3-hump EI at zeta = 0.3, with a lower bump
        # before it)
        r = np.linspace(zr[0], zr[-1], 200001)
        v = V_np(A, t, w * r, z)
        assert v.max() <= tol + 1e-10
        peak = (v[1:-1] > v[:-2]) & (v[1:-1] > v[2:])
        assert np.sum(peak & (v[1:-1] > tol - 1e-4)) == len(hr), z


def _band_reference(A, t, zeta, level=0.05, r_max=2.0):
    """Band edges around r = 1 from a dense grid + brentq (clipped at [0.02, r_max])."""
    r = np.linspace(0.02, r_max, 400001)
    v = V_np(A, t, r, zeta) - level
    inside = v <= 1e-9
    i1 = np.argmin(abs(r - 1))
    lo = i1 - np.argmin(inside[i1::-1]) if not inside[:i1 + 1].all() else None
    hi = i1 + np.argmin(inside[i1:]) if not inside[i1:].all() else None
    f = lambda x: float(V_np(A, t, x, zeta)) - level
    r_lo = brentq(f, r[lo], r[lo + 1], xtol=1e-14) if lo is not None else r[0]
    r_hi = brentq(f, r[hi - 1], r[hi], xtol=1e-14) if hi is not None else r[-1]
    return r_lo, r_hi


@pytest.mark.parametrize("shaper", EI_FAMILY + (ZV(), ZVD()), ids=lambda s: s.name)
def test_band_widths_against_brentq(shaper):
    for z in (0.0, 0.1, 0.2, 0.3):
        A, t = shaper.impulses(1.0, z)
        ref = _band_reference(np.asarray(A), np.asarray(t), z)
        got = crane.insensitivity_band(shaper, 0.05, zeta=z)
        np.testing.assert_allclose(got, ref, atol=1e-9, err_msg=f"{shaper.name} zeta={z}")
    # why the damped design matters: the undamped EI on a damped mode misses its tolerance
    if shaper.name == "EI":
        v_undamped_design = float(crane.residual_vibration(shaper, 1.0, 1.0, 0.2,
                                                           design_zeta=0.0))
        assert v_undamped_design > 0.08  # the undamped EI leaves 8.4 % (> 5 %) at zeta = 0.2


def test_traced_zeta_jit_vmap_grad():
    """zeta may be traced: the design is solved in the graph (jit + vmap over zeta), equal
    to the concrete (cached) designs; d t_N / d zeta by implicit differentiation matches
    central differences; jit + vmap over omega with concrete zeta is the closed form."""
    s = EI()
    zs = jnp.array([0.0, 0.1, 0.3])
    A, t = jax.jit(jax.vmap(lambda z: s.impulses(2.0, z)))(zs)
    A0, p0 = _published("EI", 0.05)
    np.testing.assert_allclose(A[0], A0, atol=1e-12)
    np.testing.assert_allclose(t[0], np.array(p0) * np.pi, atol=1e-12)
    for i in (1, 2):
        Ac, tc = s.impulses(2.0, float(zs[i]))
        np.testing.assert_allclose(A[i], Ac, atol=1e-11)
        np.testing.assert_allclose(t[i], tc, atol=1e-11)
    g = float(jax.grad(lambda z: s.impulses(2.0, z)[1][-1])(0.1))
    h = 1e-5
    fd = (float(s.impulses(2.0, 0.1 + h)[1][-1]) - float(s.impulses(2.0, 0.1 - h)[1][-1])) / (2 * h)
    assert abs(g) > 1e-2 and abs(g - fd) < 1e-7 * max(1, abs(fd)), (g, fd)
    ws = jnp.array([1.0, 2.0, 4.0])
    _, tw = jax.jit(jax.vmap(lambda w: s.impulses(w, 0.1)))(ws)
    Ac, tc = s.impulses(1.0, 0.1)
    np.testing.assert_allclose(tw, np.asarray(tc)[None, :] / np.asarray(ws)[:, None], rtol=1e-14)


def test_existence_limit_is_reported():
    # 2-hump EI at 5 %: its upper zero leaves to infinity near zeta = 0.44
    with pytest.raises(ValueError, match=r"no\s+solution with positive impulses.*reached zeta"):
        TwoHumpEI().impulses(1.0, 0.47)
    d = TwoHumpEI().design(0.47, throw=False)
    assert d.result != RESULTS.successful
    assert 0.4 < float(d.solved_zeta) < 0.47
    assert np.all(np.isnan(np.asarray(d.amplitudes)))
    # traced (jit + vmap): throw=False marks the bad lane (NaN, failure code), the other
    # lane keeps its exact values; throw=True raises through eqx.error_if
    zs = jnp.array([0.1, 0.47])
    dv = jax.jit(jax.vmap(lambda z: TwoHumpEI().design(z, throw=False)))(zs)
    np.testing.assert_allclose(dv.amplitudes[0], TwoHumpEI().design(0.1).amplitudes, atol=1e-12)
    assert np.all(np.isnan(np.asarray(dv.amplitudes[1])))
    codes = np.asarray(dv.result._value)
    assert codes[0] == RESULTS.successful._value and codes[1] != RESULTS.successful._value
    with pytest.raises(Exception, match="no solution with positive impulses"):
        jax.jit(jax.vmap(lambda z: TwoHumpEI().impulses(1.0, z)))(zs)


# ------------------------------------------------------------------ one convention
def _simulate_ratio(A, t, w, zeta):
    """scipy: x'' + 2 zeta w x' + w^2 x = sum A_i delta(t - t_i) integrated impulse by
    impulse; the envelope sqrt(x^2 + ((x' + zeta w x)/w_d)^2) after the last impulse over
    that of a single unit impulse applied at t_N (the Singer-Seering reference: the
    unshaped command delayed to end with the shaper; simulated too), both at t_N + 1.3 s."""
    def f(_, y):
        return [y[1], -2 * zeta * w * y[1] - w * w * y[0]]

    def run(A, t, t_end):
        y = np.zeros(2)
        for i, (a, ti) in enumerate(zip(A, t)):
            y = y + [0.0, a]
            nxt = t[i + 1] if i + 1 < len(t) else t_end
            if nxt > ti:
                y = solve_ivp(f, (ti, nxt), y, rtol=1e-12, atol=1e-14, method="DOP853").y[:, -1]
        wd = w * math.sqrt(1 - zeta**2)
        return math.hypot(y[0], (y[1] + zeta * w * y[0]) / wd)

    t_end = float(t[-1]) + 1.3
    return run(A, t, t_end) / run([1.0], [float(t[-1])], t_end)


def test_residual_vibration_matches_simulation_for_every_shaper():
    w_design, zeta = 1.7, 0.1
    for name, s in crane.SHAPER_CATALOGUE.items():
        A, t = (np.asarray(x) for x in s.impulses(w_design, zeta))
        for r in (0.8, 1.0, 1.2):
            ref = _simulate_ratio(A, t, r * w_design, zeta)
            got = float(crane.residual_vibration(s, w_design, r * w_design, zeta))
            assert abs(got - ref) < 1e-8, (name, r, got, ref)
    # design_zeta: the undamped EI on a damped mode (what the old code silently did)
    A, t = (np.asarray(x) for x in EI().impulses(w_design, 0.0))
    ref = _simulate_ratio(A, t, w_design, 0.2)
    got = float(crane.residual_vibration(EI(), w_design, w_design, 0.2, design_zeta=0.0))
    assert abs(got - ref) < 1e-8 and got > 0.08


# ------------------------------------------------------------------ bad options (issue 17)
def test_bad_options_raise_naming_the_argument():
    for s in crane.SHAPER_CATALOGUE.values():
        for w in (0.0, -1.0, math.inf, math.nan):
            with pytest.raises(ValueError, match=r"omega = .* finite and > 0"):
                s.impulses(w)
        for z in (-0.1, 1.0, math.nan):
            with pytest.raises(ValueError, match=r"zeta = .*0 <= zeta"):
                s.impulses(1.0, z)
    with pytest.raises(ValueError, match=r"zeta = 0.6 .*<= 0.5"):
        EI().impulses(1.0, 0.6)
    with pytest.raises(ValueError, match="scalar"):
        EI().impulses(1.0, jnp.array([0.1, 0.2]))
    for cls in (EI, TwoHumpEI, ThreeHumpEI):
        for v in (1.5, 0.0, -0.1, 0.3, math.nan):
            with pytest.raises(ValueError, match=r"tolerance = .*0.001 <= tolerance <= 0.25"):
                cls(tolerance=v)
    with pytest.raises(ValueError, match="zeta"):
        crane.residual_vibration(ZV(), 1.0, 1.0, 1.5)
    with pytest.raises(ValueError, match="omega"):
        crane.residual_vibration(ZV(), 1.0, -1.0)
    with pytest.raises(ValueError, match="omega_design must be a scalar"):
        crane.residual_vibration(ZV(), jnp.array([1.0, 2.0]), 1.0)
    with pytest.raises(ValueError, match="level"):
        crane.insensitivity_band(ZV(), 0.0)
    with pytest.raises(ValueError, match="r_max"):
        crane.insensitivity_band(ZV(), 0.05, 0.5)
    with pytest.raises(ValueError, match="zeta"):
        crane.insensitivity_band(ZV(), 0.05, zeta=1.0)


def test_bad_options_traced():
    with pytest.raises(Exception, match="omega is invalid"):
        jax.jit(lambda w: ZV().impulses(w))(0.0)
    with pytest.raises(Exception, match="omega is invalid"):
        jax.vmap(lambda w: ZVD().impulses(w))(jnp.array([1.0, -1.0]))
    with pytest.raises(Exception, match="zeta is invalid"):
        jax.jit(lambda z: MZV().impulses(1.0, z))(-0.1)
    with pytest.raises(Exception, match="tolerance is invalid"):
        jax.jit(lambda v: EI(tolerance=v).impulses(1.0))(1.5)
    # valid traced input: the values, and gradients through the checks
    A, t = jax.jit(lambda w: ZVDD().impulses(w))(2.0)
    np.testing.assert_allclose(t, ZVDD().impulses(2.0)[1], rtol=1e-15)
    g = jax.grad(lambda w: ZV().impulses(w)[1][1])(2.0)
    assert abs(float(g) + np.pi / 4) < 1e-14  # d (pi / w) / dw at w = 2
    A, t = jax.jit(lambda v: EI(tolerance=v).impulses(1.0))(0.1)
    np.testing.assert_allclose(A, _published("EI", 0.1)[0], atol=1e-15)


# ------------------------------------------------------------------ comparison view
def _shaped_linear_residual(params, L, L_design, shaper, distance, t_after):
    """scipy: u'' + c u' + w(L)^2 u = -a(t), a the rigid-body move convolved with the
    impulses; the amplitude sqrt(u^2 + ((u' + zeta w u)/w_d)^2) at the stop + t_after."""
    w = float(crane.linear_frequency(params, L))
    w0 = float(crane.linear_frequency(params, L_design))
    c = float(params.damping)
    lim = crane.TrolleyLimits.of(params)
    bt, bj = (np.asarray(x) for x in crane.rigid_body_command(distance, lim))
    A, ti = (np.asarray(x) for x in shaper.impulses(w0, c / (2 * w0)))
    times = (bt[:, None] + ti[None, :]).ravel()
    jumps = (bj[:, None] * A[None, :]).ravel()
    order = np.argsort(times)
    times, levels = times[order], np.cumsum(jumps[order])
    t_end = times[-1] + t_after
    y = np.zeros(2)
    knots = list(times) + [t_end]
    for k in range(len(times)):
        if knots[k + 1] > knots[k]:
            a = levels[k]
            y = solve_ivp(lambda _, y, a=a: [y[1], -c * y[1] - w * w * y[0] - a],
                          (knots[k], knots[k + 1]), y, rtol=1e-12, atol=1e-14,
                          method="DOP853").y[:, -1]
    zeta = c / (2 * w)
    wd = w * math.sqrt(1 - zeta**2)
    return math.hypot(y[0], (y[1] + zeta * w * y[0]) / wd)


def test_compare_shapers_against_simulation_and_recommendation():
    params = crane.CraneParams.full_scale(damping=0.01)
    cands = {"ZV": ZV(), "ZVD": ZVD(), "EI": EI(), "EI 1 %": EI(tolerance=0.01)}
    cmp = crane.compare_shapers(params, 30.0, length_error=0.1, num=5, distance=40.0,
                                candidates=cands, max_residual=0.05, settle_time=5.0)
    assert cmp.residual_m.shape == (4, 5) and cmp.names == tuple(cands)
    for i, (n, s) in enumerate(cands.items()):
        for j in (0, 2, 4):
            ref = _shaped_linear_residual(params, float(cmp.cable_length[j]), 30.0, s, 40.0, 5.0)
            assert abs(float(cmp.residual_m[i, j]) - ref) < 1e-7 * max(ref, 1e-3), (n, j)
    # residual_fraction is the Singer-Seering V at the true frequency and damping ratio
    w0 = 2 * np.pi * float(cmp.design_frequency_hz)
    A, t = EI().impulses(w0, 0.01 / (2 * w0))
    wj = 2 * np.pi * float(cmp.frequency_hz[4])
    assert abs(float(cmp.residual_fraction[2, 4]) - V_np(A, t, wj, 0.01 / (2 * wj))) < 1e-12
    # the recommendation: the fastest that meets the criterion
    meets = np.asarray(cmp.worst_residual_m) <= 0.05
    np.testing.assert_array_equal(cmp.meets, meets)
    move = np.asarray(cmp.move_time_s)
    assert meets.any()
    assert cmp.recommended == cmp.names[int(np.argmin(np.where(meets, move, np.inf)))]
    text = repr(cmp)
    assert "recommended: " + cmp.recommended in text and "move time [s]" in text
    assert "f64[" not in text


def test_compare_shapers_figure_and_bad_input():
    import matplotlib

    matplotlib.use("Agg")
    params = crane.CraneParams.full_scale()
    cmp = crane.compare_shapers(params, 20.0, num=11)
    assert len(cmp.names) == len(crane.SHAPER_CATALOGUE)
    fig = crane.plot_shaper_comparison(cmp)
    ax, bx = fig.axes
    assert "[mm]" in ax.get_ylabel() and "[%]" in ax.get_xlabel() and "[s]" in bx.get_xlabel()
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    boxes = [a.get_window_extent(r) for a in (ax.xaxis.label, ax.yaxis.label, ax.title,
                                              bx.xaxis.label, bx.title, ax.get_legend())]
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            assert not boxes[i].overlaps(boxes[j]), (i, j)
    import matplotlib.pyplot as plt
    plt.close(fig)
    with pytest.raises(ValueError, match="cable_length"):
        crane.compare_shapers(params, 0.5)
    with pytest.raises(ValueError, match="cable_length"):
        crane.compare_shapers(params, -3.0)
    with pytest.raises(ValueError, match="length_error"):
        crane.compare_shapers(params, 20.0, length_error=1.5)
    with pytest.raises(ValueError, match="num"):
        crane.compare_shapers(params, 20.0, num=1)
    with pytest.raises(ValueError, match="distance"):
        crane.compare_shapers(params, 20.0, distance=0.0)
    with pytest.raises(ValueError, match="max_residual"):
        crane.compare_shapers(params, 20.0, max_residual=-1.0)
    with pytest.raises(ValueError, match="empty"):
        crane.compare_shapers(params, 20.0, candidates=[])
    with pytest.raises(TypeError, match="not an impulse shaper"):
        crane.compare_shapers(params, 20.0, candidates=[crane.DoubleStep()])


# ------------------------------------------------------------------ property tests
from hypothesis import given, settings
from hypothesis import strategies as st

_PROPS = settings(max_examples=25, deadline=None, derandomize=True)


@_PROPS
@given(w=st.floats(1e-3, 1e3), z=st.floats(0.0, 0.95),
       cls=st.sampled_from([ZV, ZVD, ZVDD, MZV]))
def test_property_closed_forms_valid_inputs(w, z, cls):
    A, t = (np.asarray(x) for x in cls().impulses(w, z))
    assert np.all(np.isfinite(t)) and np.all(A > 0) and abs(A.sum() - 1) < 1e-12
    assert float(crane.residual_vibration(cls(), w, w, z)) < 1e-9  # zero at the design


@_PROPS
@given(z=st.floats(0.0, 0.3), v=st.floats(0.002, 0.05),
       cls=st.sampled_from([EI, TwoHumpEI, ThreeHumpEI]))
def test_property_ei_family_valid_inputs(z, v, cls):
    # every (zeta <= 0.3, 0.2 % <= V <= 5 %) has a solution: finite, positive, unity gain,
    # the residual at the design frequency at most the tolerance (at V = 10 % the 3-hump EI
    # exists only to zeta = 0.24: the limit is reported, see test_existence_limit_is_reported)
    s = cls(tolerance=v)
    A, t = (np.asarray(x) for x in s.impulses(3.0, z))
    assert np.all(A > 0) and abs(A.sum() - 1) < 1e-12 and np.all(np.diff(t) > 0)
    assert float(V_np(A, t, 3.0, z)) <= v + 1e-10


@_PROPS
@given(bad=st.one_of(st.floats(max_value=0.0), st.just(math.inf), st.just(math.nan)),
       cls=st.sampled_from([type(s) for s in crane.SHAPER_CATALOGUE.values()]))
def test_property_bad_omega_raises(bad, cls):
    with pytest.raises(ValueError, match="omega"):
        cls().impulses(bad)


# ------------------------------------------------------------------ several modes
def test_convolved_shaper_is_the_product_of_its_factors():
    """ConvolvedShaper: unity gain, sorted positive impulses, the factors' durations added,
    and its residual the product of the factors' residuals (the published closed forms
    |cos(pi r / 2)| for ZV and cos^2(pi r / 2) for ZVD, undamped), zero at both modes."""
    w1, w2 = 0.9, 3.1
    s = crane.convolve(ZV(), ZVD(), ratios=(1.0, w2 / w1))
    assert s.name == "ZV*ZVD" and isinstance(s, crane.ConvolvedShaper)
    A, t = (np.asarray(x) for x in s.impulses(w1))
    assert A.shape == t.shape == (6,) and abs(A.sum() - 1) < 1e-15 and np.all(A > 0)
    assert t[0] == 0 and np.all(np.diff(t) >= 0)
    assert abs(t[-1] - (np.pi / w1 + 2 * np.pi / w2)) < 1e-12
    w = np.linspace(0.05, 6.0, 301)
    ref = np.abs(np.cos(np.pi * w / (2 * w1))) * np.cos(np.pi * w / (2 * w2)) ** 2
    got = np.asarray(crane.residual_vibration(s, w1, jnp.asarray(w)))
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-13)
    np.testing.assert_allclose(V_np(A, t, w, 0.0), ref, rtol=0, atol=1e-13)
    assert float(crane.residual_vibration(s, w1, w2)) < 1e-14
    # damped: each factor's damping ratio, the Singer-Seering residual factorises exactly
    z = 0.05
    sd = crane.convolve(ZV(), ZV(), ratios=(1.0, w2 / w1), zetas=(z, z))
    Ad, td = sd.impulses(w1)
    for wi in (0.5, w1, 2.0, w2):
        prod = (float(crane.residual_vibration(ZV(), w1, wi, z))
                * float(crane.residual_vibration(ZV(), w2, wi, z)))
        assert abs(V_np(Ad, td, wi, z) - prod) < 1e-13
    # any frequency shape, jit and grad through the base frequency
    assert s.impulses(jnp.array([0.9, 1.0]))[1].shape == (6, 2)
    g = jax.grad(lambda om: jax.jit(s.impulses)(om)[1][-1])(w1)
    assert abs(float(g) + np.pi / w1**2 + 2 * np.pi * w1 / w2 / w1**2) < 1e-12


def test_convolved_shaper_bad_input():
    with pytest.raises(TypeError, match="factors"):
        crane.ConvolvedShaper((crane.DoubleStep(),))
    with pytest.raises(TypeError, match="factors"):
        crane.convolve()
    with pytest.raises(ValueError, match="1 ratios for 2 factors"):
        crane.convolve(ZV(), ZV(), ratios=(1.0,))
    with pytest.raises(ValueError, match="ratios"):
        crane.convolve(ZV(), ZV(), ratios=(1.0, -2.0))
    with pytest.raises(ValueError, match="omega"):
        crane.convolve(ZV(), ZV()).impulses(-1.0)


# ------------------------------------------------------------------ comparison over ranges
def _rigid_envelope(params, distance, w):
    """|sum_k b_k e^{-i w t_k}| / w^2 [m]: the undamped residual amplitude of the
    minimum-time rigid-body move (bang-coast-bang at the drive limits), in numpy."""
    a, v = params.max_trolley_acceleration, params.max_trolley_velocity
    vp = min(v, math.sqrt(distance * a))
    ta, tc = vp / a, distance / vp - vp / a
    tk = np.array([0.0, ta, ta + tc, 2 * ta + tc])
    bk = np.array([a, -a, -a, a])
    w = np.asarray(w, float)[:, None]
    return np.abs(np.sum(bk * np.exp(-1j * w * tk), axis=1)) / w[:, 0] ** 2


def test_compare_shapers_over_a_frequency_range():
    """frequency_range: every shaper's residual against the closed-form residual vibration
    (ZV |cos(pi r / 2)|, ZVD cos^2, EI and MZV from their published impulses) times the
    rigid-body move's residual, and the recommendation the fastest meeting 250 mm."""
    params = crane.CraneParams.full_scale()
    f0 = 0.12
    cands = {"ZV": ZV(), "MZV": MZV(), "ZVD": ZVD(), "EI": EI(),
             "ZV*ZV": crane.convolve(ZV(), ZV())}
    cmp = crane.compare_shapers(params, None, design_frequency=f0, frequency_range=(0.114, 0.126),
                                num=25, distance=40.0, candidates=cands, max_residual=0.25)
    assert cmp.axis == "frequency" and np.all(np.isnan(np.asarray(cmp.cable_length)))
    f = np.linspace(0.114, 0.126, 25)
    np.testing.assert_allclose(cmp.frequency_hz, f, rtol=1e-15)
    r = f / f0
    A_ei, t_ei = _published("EI", 0.05)
    A_mzv = [1 - 1 / math.sqrt(2), math.sqrt(2) - 1, 1 - 1 / math.sqrt(2)]
    V = {"ZV": np.abs(np.cos(np.pi * r / 2)), "ZVD": np.cos(np.pi * r / 2) ** 2,
         "EI": V_np(A_ei, np.asarray(t_ei) / f0, 2 * np.pi * f, 0.0),
         "MZV": V_np(A_mzv, np.array([0, 3 / 8, 3 / 4]) / f0, 2 * np.pi * f, 0.0),
         "ZV*ZV": np.cos(np.pi * r / 2) ** 2}
    unshaped = _rigid_envelope(params, 40.0, 2 * np.pi * f)
    np.testing.assert_allclose(cmp.unshaped_residual_m, unshaped, rtol=1e-10)
    for i, n in enumerate(cmp.names):
        np.testing.assert_allclose(cmp.residual_fraction[i], V[n], rtol=0, atol=1e-12)
        np.testing.assert_allclose(cmp.residual_m[i], V[n] * unshaped, rtol=0, atol=1e-10)
    worst = np.array([np.max(V[n] * unshaped) for n in cmp.names])
    meets = worst <= 0.25
    np.testing.assert_array_equal(cmp.meets, meets)
    assert meets.any() and not meets.all()
    durations = {"ZV": 0.5, "MZV": 0.75, "ZVD": 1.0, "EI": 1.0, "ZV*ZV": 1.0}  # periods
    np.testing.assert_allclose(cmp.duration_s, [durations[n] / f0 for n in cmp.names],
                               rtol=1e-14)
    fastest = min((n for n, m in zip(cmp.names, meets) if m), key=lambda n: durations[n])
    assert cmp.recommended == fastest == "MZV"
    text = repr(cmp)
    assert "sway frequency 0.114 .. 0.126 Hz" in text and "design frequency 0.12 Hz" in text


def test_compare_shapers_over_a_cable_length_range_and_its_figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    params = crane.CraneParams.full_scale(damping=0.01)
    cmp = crane.compare_shapers(params, 20.0, cable_length_range=(15.0, 25.0), num=11,
                                candidates=[ZV(), ZVD()], settle_time=5.0)
    assert cmp.axis == "cable_length"
    L = np.linspace(15.0, 25.0, 11)
    np.testing.assert_allclose(cmp.cable_length, L, rtol=1e-15)
    np.testing.assert_allclose(cmp.length_error, L / 20.0 - 1, rtol=1e-14)
    # the frequencies are the crane's linear ones (3.22) at those lengths, and the
    # fractions the Singer-Seering V (numpy, from the definition) of the damped designs
    w0 = float(crane.compare_shapers(params, 20.0, num=2).design_frequency_hz) * 2 * np.pi
    z0 = 0.01 / (2 * w0)
    for j in (0, 5, 10):
        wj = 2 * np.pi * float(cmp.frequency_hz[j])
        A, t = ZVD().impulses(w0, z0)
        assert abs(float(cmp.residual_fraction[1, j]) - V_np(A, t, wj, 0.01 / (2 * wj))) < 1e-12
    fig = crane.plot_shaper_comparison(cmp)
    assert fig.axes[0].get_xlabel() == "cable length [m]"
    plt.close(fig)
    fig = crane.plot_shaper_comparison(crane.compare_shapers(
        params, 20.0, frequency_range=(0.1, 0.2), num=5, candidates=[ZV()]))
    assert fig.axes[0].get_xlabel() == "sway frequency [Hz]"
    plt.close(fig)
    with pytest.raises(ValueError, match="one of length_error, cable_length_range"):
        crane.compare_shapers(params, 20.0, length_error=0.1, frequency_range=(0.1, 0.2))
    with pytest.raises(ValueError, match="frequency_range"):
        crane.compare_shapers(params, 20.0, frequency_range=(0.2, 0.1))
    with pytest.raises(ValueError, match="cable_length_range"):
        crane.compare_shapers(params, 20.0, cable_length_range=(0.1, 30.0))
    with pytest.raises(ValueError, match="design_frequency"):
        crane.compare_shapers(params, None, frequency_range=(0.1, 0.2))
    with pytest.raises(ValueError, match="design_frequency"):
        crane.compare_shapers(params, 20.0, design_frequency=-1.0, frequency_range=(0.1, 0.2))
    with pytest.raises(ValueError, match="only valid with a frequency_range"):
        crane.compare_shapers(params, None, design_frequency=0.1)
