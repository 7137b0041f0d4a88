"""The "your own system" examples, run small, each number against its independent
reference (closed forms, quadrature, brute-force time integration)."""

import importlib.util
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import mirror
from jaxshape.numerics import RESULTS

ROOT = pathlib.Path(__file__).resolve().parents[1] / "examples" / "own_system"


def _load(name):
    spec = importlib.util.spec_from_file_location(f"own_system_{name}", ROOT / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


pp = _load("parallel_plate")
duf = _load("duffing")


def _rel(got, ref):
    got, ref = np.asarray(got, float), np.asarray(ref, float)
    return float(np.max(np.abs(got - ref) / np.abs(ref)))


def test_parallel_plate_example():
    # the example's gradient-optimized command (steps > 0) is checked, with the same
    # optimizer run, by test_parallel_plate_damped_two_step_matches_optimized
    out = pp.run(steps=0)
    assert not any(k.startswith("optimized") for k in out)
    for key in ("pull_in_V", "pull_in_x", "omega", "dynamic_ratio", "two_step_V1"):
        assert _rel(*out[key]) < 1e-10, (key, out[key])
    for key in ("dVp_dk", "dVp_dgap", "dVp_darea"):   # implicit gradients vs closed form
        assert _rel(*out[key]) < 1e-8, (key, out[key])
    assert _rel(*out["two_step_t1"]) < 1e-8           # vs Gauss-Legendre quadrature
    peak = out["two_step_peak/target"][0]
    assert 1 - 1e-6 < peak < 1 + 1e-6                 # reaches g/6, no overshoot
    assert out["step_peak/target"][1] > 2.0           # the plain step overshoots 2.2x:
    assert _rel(*out["step_peak/target"]) < 1e-4      # sampled peak vs closed form


class _Plate(mirror.AbstractElectrostaticActuator):
    k: float = 1.0
    m: float = 1e-9
    gap: float = 2e-6
    area: float = 1e-8

    def mass_matrix(self):
        return jnp.array([[self.m]])

    def elastic_energy(self, x):
        return 0.5 * self.k * x[0] ** 2

    def capacitance(self, x):
        return pp.EPS0 * self.area / (self.gap - x[0])


def test_actuator_bad_input():
    class NoCap(mirror.AbstractElectrostaticActuator):
        def mass_matrix(self):
            return jnp.eye(1)

        def elastic_energy(self, x):
            return 0.5 * x[0] ** 2

    with pytest.raises(TypeError, match="capacitance"):
        NoCap()

    class WrongShape(_Plate):
        def capacitance(self, x):
            return jnp.ones(2) * self.area

    with pytest.raises(ValueError, match=r"capacitance\(x\) returned shape \(2,\); expected"):
        mirror.actuator_pull_in(WrongShape())
    with pytest.raises(ValueError, match="k = nan"):
        _Plate(k=float("nan"))
    with pytest.raises(RuntimeError, match="pull-in"):
        mirror.actuator_equilibrium(_Plate(), 6.0)   # V_p = 5.17 V
    eq = mirror.actuator_equilibrium(_Plate(), 6.0, throw=False)
    assert eq.result == RESULTS.beyond_pull_in
    with pytest.raises(ValueError, match="beyond static pull-in"):
        mirror.two_step_command(_Plate(), 5.5)
    with pytest.raises(ValueError, match="voltage"):
        mirror.actuator_equilibrium(_Plate(), -1.0)
    # traced non-finite parameter: eqx.error_if inside the solve
    with pytest.raises(Exception, match="not finite"):
        jax.jit(lambda k: mirror.actuator_pull_in(_Plate(k=k)).voltage)(jnp.nan)
    # voltage beyond pull-in under vmap: that lane NaN and marked, the others exact
    fr = mirror.actuator_frequencies(_Plate(), jnp.array([1.0, 6.0]), throw=False)
    om = np.asarray(fr.omega[:, 0])
    assert np.isfinite(om[0]) and np.isnan(om[1])
    with pytest.raises(RuntimeError, match="beyond pull-in"):
        mirror.actuator_frequencies(_Plate(), jnp.array([1.0, 6.0]))


def test_duffing_example():
    # 60 periods per frequency settle the sweep as well as 120 (same jump brackets)
    r = duf.run(periods=60)
    for key in ("hb_fold_W", "hb_fold_A"):     # vs the closed-form HB folds
        assert _rel(*r[key]) < 1e-10, (key, r[key])
    lo, hi = r["shooting_fold_W"]
    a, b = r["sweep_up_jump"]
    assert a <= hi <= b, (a, hi, b)           # brute-force up sweep jumps past the fold
    a, b = r["sweep_down_jump"]
    assert a <= lo <= b, (a, lo, b)
    # shooting (exact periodic orbits) and first-order HB agree to the HB error
    assert _rel(r["shooting_fold_W"], r["hb_fold_W"][0]) < 5e-3
    sh = r["shooting"]
    assert np.all(sh.fold_sweep[np.argsort(sh.fold_frequency)] == [-1, 1])
    assert not np.all(sh.stable) and np.any(sh.stable)


def test_parallel_plate_dynamic_pull_in_by_simulation():
    """The energy criterion against the undamped simulation: just below V_dyn the step
    response turns at the closed-form x* = g/2 (1 - sqrt(1 - (V/V_dyn)^2)) < g/2; just
    above it passes the saddle g/2 and runs into the electrode."""
    plate = pp.ParallelPlate()
    g = plate.gap
    vd = float(mirror.dynamic_pull_in(plate).voltage)
    ts = jnp.linspace(0.0, 4e-4, 4001)        # ~2 rest periods
    below = mirror.simulate_actuator(plate, mirror.VoltageCommand([0.99 * vd]), ts,
                                     damped=False)
    x_turn = 0.5 * g * (1 - np.sqrt(1 - 0.99**2))
    assert float(jnp.max(below.x)) == pytest.approx(x_turn, rel=1e-5)
    above = mirror.simulate_actuator(plate, mirror.VoltageCommand([1.01 * vd]), ts,
                                     damped=False, throw=False)
    xs = np.asarray(above.x[:, 0])
    assert above.result != RESULTS.successful or np.nanmax(xs) > 0.9 * g


def test_parallel_plate_damped_two_step_matches_optimized():
    """Two independent designs through the damped simulation: the two-step energy balance
    with the damping loss (Newton on the peak conditions) and the L-BFGS minimum of the
    residual energy from a poor guess give the same command; the optimized command's
    residual energy vanishes and the damped plate reaches the target without overshoot
    (the checks of the example's own optimized command, `parallel_plate.run(steps=12)`,
    made here on this test's optimizer run)."""
    plate = pp.ParallelPlate()
    k, g, A = plate.k, plate.gap, plate.area
    xt = g / 6
    vt = np.sqrt(2 * k * xt * (g - xt) ** 2 / (pp.EPS0 * A))
    two = mirror.two_step_command(plate, vt)               # damped=True: model's damping
    t1 = float(two.command.switch_times[0])
    opt = mirror.optimize_actuator_command(plate, vt, mirror.VoltageCommand(
        [1.3 * vt, vt], [0.8 * t1]), steps=12)
    np.testing.assert_allclose(opt.command.levels, two.command.levels, rtol=1e-6)
    np.testing.assert_allclose(opt.command.switch_times, two.command.switch_times, rtol=1e-6)
    assert float(opt.residual_energy) / (0.5 * k * xt**2) < 1e-10
    damped = mirror.simulate_actuator(plate, opt.command, jnp.linspace(0.0, 10 * t1, 2001))
    assert float(jnp.max(damped.x)) / xt < 1 + 1e-6
    assert abs(float(two.residual_energy)) < 1e-10 * 0.5 * k * xt**2
    und = mirror.two_step_command(plate, vt, damped=False)
    assert float(two.command.levels[0]) > float(und.command.levels[0])  # pays the loss


def test_quality_factor_damping_default():
    """damping_matrix() default: modal damping omega_i / Q from a quality_factor field
    (2 DOF: C = M Phi diag(omega / Q) Phi^T M, so Phi^T C Phi = diag(omega / Q))."""

    class TwoMass(mirror.AbstractElectrostaticActuator):
        quality_factor: float = 20.0

        def mass_matrix(self):
            return jnp.diag(jnp.array([1e-9, 2e-9]))

        def elastic_energy(self, x):
            return 0.5 * (1.0 * x[0] ** 2 + 3.0 * (x[1] - x[0]) ** 2)

        def capacitance(self, x):
            return pp.EPS0 * 1e-8 / (2e-6 - x[1])

    mdl = TwoMass()
    m = np.diag([1e-9, 2e-9])
    k = np.array([[4.0, -3.0], [-3.0, 3.0]])
    import scipy.linalg
    lam, phi = scipy.linalg.eigh(k, m)          # mass-normalised modes
    modal = phi.T @ np.asarray(mdl.damping_matrix()) @ phi
    np.testing.assert_allclose(modal, np.diag(np.sqrt(lam) / 20.0), rtol=1e-10,
                               atol=1e-12 * np.max(np.abs(modal)))
    assert np.all(np.asarray(_Plate().damping_matrix()) == 0)   # no Q: undamped
    # several DOF: the electrode sees x[1] only, through k_eff = 1 / (K^-1)_22 = 0.75 N/m,
    # so pull-in is the parallel plate's with k_eff, and so is the energy barrier
    vp = np.sqrt(8 * 0.75 * (2e-6) ** 3 / (27 * pp.EPS0 * 1e-8))
    pin = mirror.actuator_pull_in(mdl)
    assert float(pin.voltage) == pytest.approx(vp, rel=1e-10)
    np.testing.assert_allclose(pin.x, np.linalg.solve(k, [0.0, 1.0]) * 0.75 * 2e-6 / 3,
                               rtol=1e-10)
    assert float(mirror.dynamic_pull_in(mdl).ratio) == pytest.approx(np.sqrt(27 / 32),
                                                                      rel=1e-10)
    fr = mirror.actuator_frequencies(mdl, jnp.array([0.0]))
    np.testing.assert_allclose(fr.omega[0], np.sqrt(lam), rtol=1e-10)
