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
    out = pp.run()
    for key in ("pull_in_V", "pull_in_x", "omega", "dynamic_ratio", "two_step_V1"):
        assert _rel(*out[key]) < 1e-10, (key, out[key])
    for key in ("dVp_dk", "dVp_dgap", "dVp_darea"):   # implicit gradients vs closed form
        assert _rel(*out[key]) < 1e-8, (key, out[key])
    assert _rel(*out["two_step_t1"]) < 1e-8           # vs Gauss-Legendre quadrature
    peak = out["two_step_peak/target"][0]
    assert 1 - 1e-6 < peak < 1 + 1e-6                 # reaches g/6, no overshoot
    assert out["step_peak/target"][0] > 1.9           # the plain step overshoots ~2x
    assert out["optimized_residual/move_energy"][0] < 1e-10
    assert out["optimized_peak/target"][0] < 1 + 1e-6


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
    r = duf.run(periods=120)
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
