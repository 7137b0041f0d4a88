"""Robust crane designs (issue 20) and the design options' validation (issue 17)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import crane
from jaxshape.cli import design_crane as CLI


def _small():
    """Scale model, 1.5 m cable hoisted to 1.2 m (trapezoidal, 0.5 m/s^2 to 0.2 m/s), 5 m
    transfer: short simulations."""
    p = crane.CraneParams.scale_model()
    lim = crane.TrolleyLimits.of(p)
    plan = crane.HoistPlan.move(p, 1.5, 1.2, max_acceleration=0.5, max_velocity=0.2)
    return p, lim, plan


# ------------------------------------------------------------------ parametrisation
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multipulse_profile_covers_distance_and_respects_limits(seed):
    rng = np.random.default_rng(seed)
    lim = crane.TrolleyLimits(0.5, 3.0)
    K = 3
    d = crane.MultiPulseDesign(rng.normal(size=K), rng.normal(size=K - 1) * 3,
                               rng.normal(size=K), rng.normal(size=K - 1) * 3)
    S, t0 = 40.0, 2.0
    prof = d.profile(S, lim, t0)
    t = np.asarray(prof.switch_times)
    assert np.all(np.diff(t) >= 0) and t[0] == pytest.approx(t0)
    ts = jnp.linspace(0.0, t[-1] + 1.0, 1001)
    a = np.asarray(prof.acceleration(ts))
    v = np.asarray(prof.velocity(ts))
    assert np.max(np.abs(a)) <= 0.5 + 1e-12
    assert np.max(np.abs(v)) <= 3.0 + 1e-9
    end = jnp.asarray([t[-1] + 1.0])
    assert float(prof.position(end)[0]) == pytest.approx(S, abs=1e-9)
    assert float(prof.velocity(end)[0]) == pytest.approx(0.0, abs=1e-12)


def test_from_impulses_places_pulse_centres_at_the_impulses():
    lim = crane.TrolleyLimits(0.5, 3.0)
    A, ti = crane.ZVD().impulses(0.6)
    d = crane.MultiPulseDesign.from_impulses(A, ti, ti, lim)
    prof = d.profile(100.0, lim, 0.0)
    t = np.asarray(prof.switch_times)[:6]  # the acceleration stage comes first here
    starts, ends = t[0::2], t[1::2]
    np.testing.assert_allclose(0.5 * (starts + ends), np.asarray(ti) + 0.5 * 1.5, atol=1e-12)
    np.testing.assert_allclose((ends - starts) / 6.0, np.asarray(A), atol=1e-12)


# ------------------------------------------------------------------ smooth max
def test_smooth_max_bounds_and_gradient_vs_finite_differences():
    rng = np.random.default_rng(3)
    x = jnp.asarray(rng.normal(size=40) * 0.05)
    tau = 2e-3
    R = float(crane.smooth_max(x, tau))
    m = float(jnp.max(jnp.abs(x)))
    assert m <= R <= m + tau * np.log(2 * x.size)
    g = np.asarray(jax.grad(crane.smooth_max)(x, tau))
    h = 1e-7
    E = h * jnp.eye(x.size)
    f = jax.jit(jax.vmap(lambda y: crane.smooth_max(y, tau)))
    fd = np.asarray(f(x + E) - f(x - E)) / (2 * h)
    np.testing.assert_allclose(g, fd, atol=1e-7)
    # the softmax weights of |x|: d R / d|x_i| >= 0, summing to 1
    assert np.all(g * np.sign(np.asarray(x)) >= 0) and np.sum(np.abs(g)) == pytest.approx(1.0)


@pytest.mark.slow
def test_robust_objective_gradient_vs_finite_differences():
    p, lim, plan = _small()
    smp = crane.uncertainty_samples(p, [-0.1, 0.0, 0.1])
    d0 = crane.robust_initial_design(p, 5.0, plan, lim, start=0.5, samples=smp, steps=50)
    kw = dict(start=0.5, settle=1.0, window=4.0, tolerance=0.002, n=24, rtol=1e-10,
              temperature=1e-3)

    def J(d):
        return crane.robust_objective(d, p, 5.0, plan, lim, smp, **kw)[0]

    g = jax.grad(J)(d0)
    h = 1e-6
    for field in ("acc_gaps", "dec_widths"):
        for i in range(2):
            def shifted(s):
                import equinox as eqx
                return eqx.tree_at(lambda d: getattr(d, field), d0,
                                   getattr(d0, field).at[i].add(s))
            fd = (float(J(shifted(h))) - float(J(shifted(-h)))) / (2 * h)
            assert float(getattr(g, field)[i]) == pytest.approx(fd, rel=2e-4, abs=1e-6)


# ------------------------------------------------------------------ the metric
def test_residual_after_stop_matches_independent_simulations():
    """residual_after_stop re-evaluated by crane.simulate with hoist plans built directly at
    the perturbed lengths ((1 + e) L for every length, speed and acceleration)."""
    p, lim, plan = _small()
    errs = [-0.1, 0.05]
    smp = crane.uncertainty_samples(p, errs)
    # a rigid-body (bang-coast-bang) move: plenty of residual sway
    trolley = crane.PiecewiseConstantAcceleration([1.0, 3.0, 5.5, 7.5], [0.5, 0, -0.5, 0])
    r, stop = crane.residual_after_stop(p, trolley, plan, smp, settle=1.0, window=4.0, n=400)
    assert stop == 7.5
    for e, r_s in zip(errs, r):
        s = 1 + e
        pl = crane.HoistPlan.move(p, 1.5 * s, 1.2 * s, max_acceleration=0.5 * s,
                                  max_velocity=0.2 * s)
        ts = jnp.linspace(stop + 1.0, stop + 5.0, 4001)
        sol = crane.simulate(crane.FourBar(), p, trolley, pl.profile, (0.0, stop + 5.0),
                             saveat=ts, rtol=1e-10, atol=1e-10, check_limits=False)
        ref = float(np.max(np.abs(np.asarray(sol.payload_offset[:, 0]))))
        # 400 vs 4001 samples of a ~2.4 s oscillation: the coarse max is below by at most
        # 1 - cos(pi dt / T) of the amplitude
        assert ref > 0.01
        assert r_s <= ref * (1 + 1e-6) and r_s >= ref * (1 - 2e-3)


@pytest.mark.slow
def test_robust_worst_case_no_worse_than_nominal_design():
    """On a short transfer the robust command's worst case over the samples is no worse
    than the nominal (DS) design's worst case, and it meets its tolerance."""
    p, lim, plan = _small()
    smp = crane.uncertainty_samples(p, np.linspace(-0.1, 0.1, 5))
    kw = dict(settle=1.0, window=5.0)
    res = crane.optimize_robust(p, 5.0, plan, lim, smp, start=0.5, tolerance=0.004,
                                optimizer=crane.RobustOptimizer(steps=40), **kw)
    ds = crane.DoubleStep().command(p, 5.0, plan, lim, start=0.5)
    r_ds, _ = crane.residual_after_stop(p, ds.trolley, plan, smp, **kw)
    r_rob, _ = crane.residual_after_stop(p, res.profile, plan, smp, **kw)
    assert np.max(r_rob) == pytest.approx(res.worst_residual, rel=1e-6)
    assert np.max(r_rob) <= np.max(r_ds)
    assert res.feasible and res.worst_residual <= 0.004
    assert "RobustResult(feasible=True" in repr(res)


# ------------------------------------------------------------------ bad options (issue 17)
@pytest.mark.parametrize("kw,name", [
    (dict(learning_rate=float("nan")), "learning_rate"),
    (dict(learning_rate=0.0), "learning_rate"),
    (dict(learning_rate=-1.0), "learning_rate"),
    (dict(time_weight=float("nan")), "time_weight"),
    (dict(time_weight=-0.1), "time_weight"),
    (dict(time_weight=0.0), "time_weight"),
    (dict(steps=0), "steps"),
    (dict(steps=2.5), "steps"),
    (dict(steps=True), "steps"),
    (dict(n=1), "n"),
    (dict(rtol=float("nan")), "rtol"),
    (dict(rtol=0.5), "rtol"),
    (dict(window=-1.0), "window"),
    (dict(levels="yes"), "levels"),
    (dict(method="sgd"), "method"),
    (dict(method="levenberg-marquardt", levels=True), "levels=True needs method='adam'"),
])
def test_shaper_optimizer_rejects_bad_options(kw, name):
    with pytest.raises(ValueError, match=name):
        crane.ShaperOptimizer(**kw)


@pytest.mark.parametrize("kw,name", [
    (dict(start=float("inf")), "start"),
    (dict(samples=(1, 2, 3)), "samples"),
    (dict(samples=(crane.CraneParams.full_scale(), [float("nan")])), "samples"),
])
def test_optimize_shaper_rejects_bad_options(kw, name):
    p = crane.CraneParams.full_scale()
    plan = crane.HoistPlan.constant(p, 20.0)
    with pytest.raises(ValueError, match=name):
        crane.optimize_shaper(p, 50.0, plan, crane.TrolleyLimits.of(p), **kw)
    with pytest.raises(TypeError, match="ShaperOptimizer"):
        crane.optimize_shaper(p, 50.0, plan, crane.TrolleyLimits.of(p), optimizer={"steps": 3})


def test_optimize_shaper_rejects_samples_too_short_or_mismatched():
    p = crane.CraneParams.full_scale()
    plan = crane.HoistPlan.constant(p, 20.0)
    ps, dls = crane.robust_samples(p, [-25.0, 0.0], [1.0])
    with pytest.raises(ValueError, match="too short"):
        crane.optimize_shaper(p, 50.0, plan, crane.TrolleyLimits.of(p), samples=(ps, dls))
    with pytest.raises(ValueError, match="leading size"):
        crane.optimize_shaper(p, 50.0, plan, crane.TrolleyLimits.of(p), samples=(ps, dls[:1]))


@pytest.mark.parametrize("kw,name", [
    (dict(tolerance=0.0), "tolerance"),
    (dict(settle=-1.0), "settle"),
    (dict(learning_rate=float("nan")), "learning_rate"),
    (dict(steps=0), "steps"),
    (dict(margin=1.0), "margin"),
    (dict(penalty=-1.0), "penalty"),
    (dict(temperature=0.0), "temperature"),
    (dict(verify_n=1), "verify_n"),
])
def test_optimize_robust_rejects_bad_options(kw, name):
    p, lim, plan = _small()
    smp = crane.uncertainty_samples(p, [0.0])
    with pytest.raises(ValueError, match=name):
        if name in ("tolerance", "settle"):
            crane.optimize_robust(p, 5.0, plan, lim, smp, **kw)
        else:
            crane.RobustOptimizer(**kw)


@pytest.mark.parametrize("kw,name", [
    (dict(cable_errors=[-1.0]), "cable_errors"),
    (dict(cable_errors=[float("nan")]), "cable_errors"),
    (dict(cable_errors=[]), "cable_errors"),
    (dict(kbars=[0.0]), "kbars"),
    (dict(payload_masses=[-1.0]), "payload_masses"),
])
def test_uncertainty_samples_rejects_bad_values(kw, name):
    with pytest.raises(ValueError, match=name):
        crane.uncertainty_samples(crane.CraneParams.full_scale(), **kw)


def test_uncertainty_samples_outer_product():
    p = crane.CraneParams.full_scale()
    s = crane.uncertainty_samples(p, [-0.1, 0.1], kbars=[0.8, 1.0, 1.2])
    assert s.size == 6
    np.testing.assert_allclose(np.asarray(s.cable_errors), [-0.1] * 3 + [0.1] * 3)
    np.testing.assert_allclose(np.asarray(s.params.radius_of_gyration), [0.8, 1.0, 1.2] * 2)


# ------------------------------------------------------------------ saved designs and the CLI
def test_save_and_load_design_round_trip(tmp_path):
    p, lim, plan = _small()
    d = crane.MultiPulseDesign([1.0, 2.0, 1.0], [0.3, 0.4], [1.0, 2.0, 1.0], [0.2, 0.1])
    cd = crane.CraneDesign(p, d.profile(5.0, lim, 0.5), plan, lim, 5.0, 0.5, d,
                           {"method": "robust"})
    path = crane.save_design(tmp_path / "d.json", cd)
    back = crane.load_design(path)
    for f in ("switch_times", "levels"):
        np.testing.assert_array_equal(np.asarray(getattr(back.trolley, f)),
                                      np.asarray(getattr(cd.trolley, f)))
        np.testing.assert_array_equal(np.asarray(getattr(back.hoist.profile, f)),
                                      np.asarray(getattr(plan.profile, f)))
    assert back.params == p or all(
        float(getattr(back.params, k)) == float(getattr(p, k))
        for k in ("trolley_spacing", "cg_offset", "radius_of_gyration", "max_trolley_velocity"))
    assert isinstance(back.design, crane.MultiPulseDesign)
    np.testing.assert_array_equal(np.asarray(back.design.acc_gaps), [0.3, 0.4])
    assert back.distance == 5.0 and back.start == 0.5 and back.info["method"] == "robust"
    assert back.move_time == pytest.approx(cd.move_time)


def test_load_design_rejects_other_files(tmp_path):
    f = tmp_path / "x.json"
    f.write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match="not a saved crane design"):
        crane.load_design(f)
    with pytest.raises(ValueError, match="cannot read"):
        crane.load_design(tmp_path / "missing.json")


@pytest.mark.parametrize("argv,name", [
    (["--hoist", "35:-3"], "--hoist"),
    (["--hoist", "35"], "--hoist"),
    (["--hoist", "a:b"], "--hoist"),
    (["--distance", "-5"], "--distance"),
    (["--distance", "nan"], "--distance"),
    (["--hoist-acceleration", "0"], "--hoist-acceleration"),
    (["--hoist-velocity", "-1"], "--hoist-velocity"),
    (["--trolley-start", "-1"], "--trolley-start"),
    (["--tolerance", "0"], "--tolerance"),
    (["--robust", "L=+-x"], "--robust"),
    (["--robust", "q=+-1"], "--robust"),
    (["--robust", "L=+-150%"], "--robust"),
    (["--samples", "0"], "--samples"),
    (["--hoist", "0.1:1", "--length-is", "cg-depth", "--scale-model"], "--hoist"),
])
def test_cli_bad_arguments_name_the_argument(argv, name, tmp_path):
    with pytest.raises(ValueError, match=name):
        CLI.cli_main(argv + ["--out", str(tmp_path)])


def test_cli_params_file_is_validated(tmp_path):
    f = tmp_path / "crane.toml"
    f.write_text("trolley_spacing = 2.0\nbogus = 1\n")
    with pytest.raises(ValueError, match="bogus"):
        CLI.cli_main(["--params", str(f), "--out", str(tmp_path)])
    f.write_text("trolley_spacing = -2.0\n")
    with pytest.raises(ValueError, match="trolley_spacing"):
        CLI.cli_main(["--params", str(f), "--out", str(tmp_path)])
    g = tmp_path / "crane.json"
    g.write_text('{"transfer": {"hoist": "35:-3"}}')
    with pytest.raises(ValueError, match="--hoist"):
        CLI.cli_main(["--params", str(g), "--out", str(tmp_path)])


@pytest.mark.slow
def test_cli_robust_design_saves_and_loads(tmp_path, capsys):
    import json

    f = tmp_path / "scale.toml"
    f.write_text("radius_of_gyration = 0.1\n[transfer]\ndistance = 5.0\nhoist = [1.5, 1.2]\n"
                 "hoist_acceleration = 0.5\nhoist_velocity = 1.0\ntrolley_start = 0.0\n")
    out = tmp_path / "out"
    rc = CLI.cli_main(["--scale-model", "--params", str(f), "--robust", "L=+-10%",
                     "--samples", "2", "--steps", "3", "--tolerance", "0.004", "--settle",
                     "1", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["cable_lengths"] == [1.5, 1.2] and s["trolley_start"] == 0.0
    opt = s["commands"]["optimized"]
    assert len(opt["residuals_m"]) == 3 and opt["worst_residual_m"] == max(opt["residuals_m"])
    d = crane.load_design(out / "design.json")
    r, stop = d.residuals(crane.uncertainty_samples(d.params, [-0.1, 0.0, 0.1]), settle=1.0)
    np.testing.assert_allclose(r, opt["residuals_m"], rtol=1e-6)
    rc = CLI.cli_main(["--load", str(out / "design.json"), "--out", str(tmp_path / "again")])
    assert rc == 0
    s2 = json.loads((tmp_path / "again" / "summary.json").read_text())
    assert s2["worst_residual_m"] == pytest.approx(opt["worst_residual_m"], rel=1e-6)


# ------------------------------------------------------------------ any crane model
class _LinearPendulum(crane.AbstractCraneModel):
    """A user's own model: the linearised pendulum phi'' = -(g phi + fddot) / L (fixed
    cable), payload offset L phi."""

    state_size = 2

    def rhs(self, y, trolley_acc, L, Ldot, Lddot, params):
        return jnp.stack([y[1], -(params.gravity * y[0] + trolley_acc) / L])

    def sway(self, y, L, params):
        return y[0]

    def sway_rate(self, y, L, Ldot, params):
        return y[1]

    def payload_position(self, y, L, params):
        return jnp.stack([L * y[0], L + 0.0 * y[0]])

    def constraint_residual(self, y, L, params):
        return jnp.zeros(2)

    def energy(self, y, L, params):
        return 0.5 * L**2 * y[1]**2 + 0.5 * params.gravity * L * y[0]**2

    def initial_state(self, params, L, Ldot=0.0, sway=0.0, sway_rate=0.0):
        return jnp.stack([jnp.asarray(sway, float), jnp.asarray(sway_rate, float)])


def _linear_offset(p, L, times, jumps, ts):
    """Closed form: x(t) = -L sum_i (da_i / g) (1 - cos omega (t - t_i)) for t > t_i."""
    om = np.sqrt(float(p.gravity) / L)
    d = np.asarray(ts)[:, None] - np.asarray(times)[None, :]
    return -L * np.sum(np.where(d > 0, np.asarray(jumps) / float(p.gravity)
                                * (1 - np.cos(om * d)), 0.0), axis=1)


def _user_setup():
    p = crane.CraneParams.scale_model()
    return p, crane.HoistPlan.constant(p, 1.5), crane.TrolleyLimits.of(p)


def test_design_metrics_run_on_a_user_model_against_the_closed_form():
    """residual_after_stop, residual_rms and sway_metrics on a user AbstractCraneModel
    subclass match the linear pendulum's closed-form response (and the default model is
    still the four-bar)."""
    p = crane.CraneParams.scale_model()
    L = 1.5
    plan = crane.HoistPlan.constant(p, L)
    lim = crane.TrolleyLimits.of(p)
    trolley = crane.PiecewiseConstantAcceleration([1.0, 3.0, 5.5, 7.5], [0.5, 0, -0.5, 0])
    jumps = [0.5, -0.5, -0.5, 0.5]
    model = _LinearPendulum()
    r, stop = crane.residual_after_stop(p, trolley, plan, settle=1.0, window=4.0, n=200,
                                        model=model)
    ts = stop + 1.0 + np.linspace(0.0, 4.0, 200)
    ref = np.max(np.abs(_linear_offset(p, L, [1.0, 3.0, 5.5, 7.5], jumps, ts)))
    assert ref > 0.01 and abs(r[0] - ref) < 1e-6 * ref
    rms = float(crane.residual_rms(p, trolley, plan.profile, 7.5, 4.0, n=64, model=model))
    x = _linear_offset(p, L, [1.0, 3.0, 5.5, 7.5], jumps, 7.5 + np.linspace(0, 4.0, 64))
    assert abs(rms - np.sqrt(np.mean(x**2))) < 1e-6 * rms


@pytest.mark.slow
def test_optimizers_run_on_a_user_model():
    """optimize_shaper and optimize_robust take a user AbstractCraneModel."""
    p, plan, lim = _user_setup()
    model = _LinearPendulum()
    trolley = crane.PiecewiseConstantAcceleration([1.0, 3.0, 5.5, 7.5], [0.5, 0, -0.5, 0])
    m = crane.sway_metrics(p, trolley, plan.profile, 3.0, 5.5, 7.5, window=4.0, n=400,
                       model=model)
    assert m["solution"].ys.shape[1] == 2  # the user model's state was integrated
    x = _linear_offset(p, 1.5, [1.0, 3.0, 5.5, 7.5], [0.5, -0.5, -0.5, 0.5],
                       np.asarray(m["solution"].ts))
    assert abs(m["transient"] - np.max(np.abs(x))) < 1e-6 * m["transient"]
    four_bar, _ = crane.residual_after_stop(p, trolley, plan, settle=1.0, window=4.0, n=200)
    mine, _ = crane.residual_after_stop(p, trolley, plan, settle=1.0, window=4.0, n=200,
                                        model=model)
    assert abs(four_bar[0] - mine[0]) > 1e-4 * mine[0]  # the default is another model
    calls = []
    res = crane.optimize_shaper(p, 5.0, plan, lim, model=model,
                                optimizer=crane.ShaperOptimizer("adam", steps=3, n=16),
                                progress=lambda *a: calls.append(a))
    assert np.all(np.isfinite(res.residual_rms)) and "ShaperResult(method='adam'" in repr(res)
    # the progress convention: (done, total, message) once per Adam step
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)] and "loss" in calls[0][2]
    assert len(res.history) == 3 and res.optimization is not None
    rob = crane.optimize_robust(p, 5.0, plan, lim, crane.uncertainty_samples(p, [0.0]),
                                optimizer=crane.RobustOptimizer(steps=2, n=16, verify_n=50),
                                model=model, progress=True)
    assert np.isfinite(rob.worst_residual) and len(rob.history) == 2


def test_optimizers_reject_a_bad_progress():
    p, plan, lim = _user_setup()
    with pytest.raises(TypeError, match="optimize_shaper: progress"):
        crane.optimize_shaper(p, 5.0, plan, lim, progress="yes")
    with pytest.raises(TypeError, match="optimize_robust: progress"):
        crane.optimize_robust(p, 5.0, plan, lim, crane.uncertainty_samples(p), progress=1)


def test_design_functions_reject_a_non_model():
    p, plan, lim = _user_setup()
    with pytest.raises(TypeError, match="optimize_shaper: model"):
        crane.optimize_shaper(p, 5.0, plan, lim, model="four-bar")
    with pytest.raises(TypeError, match="residual_after_stop: model"):
        crane.residual_after_stop(p, crane.PiecewiseConstantAcceleration([1.0, 2.0], [0.5, 0]),
                                  plan, model=crane.ZV())
