"""Findings of the adversarial probe on the mirror (issue 17, H4's final run): each call
that returned a silent NaN / unchecked value or an unreadable error, now a clear error
naming the argument, or an explicit, documented result."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape import mirror
from jaxshape.mirror import (
    LumpedMirror,
    MirrorParams,
    exact_pull_in,
    frequency_sweep,
    galerkin_model,
    internal_resonance_voltage,
    pull_in_map,
    static_equilibrium,
)
from jaxshape.numerics import RESULTS

P = MirrorParams()
LM = LumpedMirror(P)


# ------------------------------------------------------------ LumpedMirror.equilibrium
def test_equilibrium_beyond_pull_in_names_voltage_and_pull_in():
    vp = float(exact_pull_in(P).voltage)
    with pytest.raises(ValueError, match=r"V = 100.0 V exceeds the pull-in voltage V_p") as e:
        LM.equilibrium(100.0)  # was NaN with no code
    assert f"{vp:.7g}" in str(e.value)


def test_equilibrium_below_pull_in_unchanged_and_traced_beyond_is_nan():
    # below pull-in: the same point as static_equilibrium (the reference solve)
    eq = static_equilibrium(P, 5.0)
    np.testing.assert_allclose(np.asarray(LM.equilibrium(5.0)),
                               np.asarray([eq.theta, eq.u]), rtol=1e-14)
    # traced: NaN as documented; the code comes from static_equilibrium(throw=False)
    x = jax.jit(lambda v: LM.equilibrium(v))(100.0)
    assert np.all(np.isnan(np.asarray(x)))
    code = jax.jit(lambda v: static_equilibrium(P, v, throw=False).result._value)(100.0)
    assert int(code) == RESULTS.beyond_pull_in._value


def test_equilibrium_guess_wrong_shape_names_guess():
    with pytest.raises(ValueError, match=r"guess: .*shape \(2,\).*got shape \(5,\)"):
        LM.equilibrium(5.0, guess=jnp.zeros(5))
    # the right shape still works: Newton from a nearby point gives the branch point
    x = LM.equilibrium(5.0, guess=jnp.asarray(LM.equilibrium(5.0)) * 1.01)
    np.testing.assert_allclose(np.asarray(x), np.asarray(LM.equilibrium(5.0)), rtol=1e-10)


# ------------------------------------------------------------ state shapes
def test_lumped_energy_and_mirror_state_check_the_state_size():
    with pytest.raises(ValueError, match=r"y: .*shape \(4,\).*got shape \(3,\)"):
        LM.energy(jnp.zeros(3), 5.0)  # was a finite number
    with pytest.raises(ValueError, match=r"x: .*shape \(2,\).*got shape \(7,\)"):
        LM.mirror_state(jnp.zeros(7))  # was (x[0], x[1])
    # right shapes: unchanged, also under vmap (the check sees one lane)
    y = jnp.asarray([0.1, 0.01, 0.0, 0.0])
    e = float(LM.energy(y, 5.0))
    ev = np.asarray(jax.vmap(lambda yy: LM.energy(yy, 5.0))(jnp.stack([y, y])))
    np.testing.assert_allclose(ev, [e, e], rtol=1e-14)
    assert tuple(float(t) for t in LM.mirror_state(y[:2])) == (0.1, 0.01)


def test_galerkin_energy_mirror_state_and_guess_check_the_size():
    rom = galerkin_model(P, 3, 1)
    n = rom.size
    with pytest.raises(ValueError, match=rf"y: .*shape \({2 * n},\).*got shape \(3,\)"):
        rom.energy(jnp.zeros(3), 5.0)
    with pytest.raises(ValueError, match=rf"x: .*shape \({n},\).*got shape \(7,\)"):
        rom.mirror_state(jnp.zeros(7))
    with pytest.raises(ValueError, match=rf"guess: .*shape \({n},\)"):
        rom.equilibrium(5.0, guess=jnp.zeros(n + 1))
    x = rom.equilibrium(5.0)
    th, u = rom.mirror_state(x)
    assert np.isfinite(float(th)) and float(th) > 0
    assert np.isfinite(float(rom.energy(jnp.concatenate([x, 0 * x]), 5.0)))


# ------------------------------------------------------------ frequency_sweep
def test_frequency_sweep_marks_the_voltages_beyond_pull_in():
    out = frequency_sweep(LM, jnp.asarray([5.0, 100.0]))
    om = np.asarray(out.omega)
    assert np.all(np.isfinite(om[0])) and np.all(np.isnan(om[1]))
    np.testing.assert_array_equal(np.asarray(out.beyond_pull_in), [False, True])
    assert "NaN at 1 voltage(s) >= V_p" in repr(out)
    assert "NaN" not in repr(frequency_sweep(LM, jnp.asarray([5.0])))
    # the mask is V >= V_p of the model's own pull-in
    assert float(out.pull_in_voltage) == pytest.approx(float(exact_pull_in(P).voltage),
                                                       rel=1e-9)


# ------------------------------------------------------------ internal resonance
def test_internal_resonance_large_ratio_is_a_real_crossing():
    # omega_1 -> 0 at the fold, so ratio = 100 is reachable just below V_p: the result
    # is a genuine crossing (checked on the frequencies there), not a silent value
    out = internal_resonance_voltage(LM, ratio=100.0, throw=False)
    assert int(out.result._value) == RESULTS.successful._value
    v = float(out.voltage)
    assert 0 < v < float(out.pull_in_voltage)
    om = np.asarray(LM.natural_frequencies(v))  # independent: eigenproblem at V
    assert om[1] / om[0] == pytest.approx(100.0, rel=1e-6)


def test_internal_resonance_unreachable_ratio_names_ratio_and_range():
    out = internal_resonance_voltage(LM, ratio=1.01, throw=False)  # below omega_2/omega_1(0)
    assert int(out.result._value) == RESULTS.invalid_input._value
    assert np.isnan(float(out.voltage))
    with pytest.raises(ValueError, match=r"ratio = 1\.01: .*reachable ratios are \(") as e:
        internal_resonance_voltage(LM, ratio=1.01)
    lo = float(str(e.value).split("reachable ratios are (")[1].split(",")[0])
    om0 = np.asarray(LM.natural_frequencies(0.0))
    assert lo == pytest.approx(om0[1] / om0[0], rel=1e-4)


# ------------------------------------------------------------ galerkin_model budget
def test_galerkin_model_refuses_sizes_beyond_the_budget():
    with pytest.raises(ValueError, match=r"n_torsion = 10000 is more than the budget of 1024"):
        galerkin_model(P, 10**4, 1)  # ran 148 s
    with pytest.raises(ValueError, match=r"2000 indices given, more than the budget of 1024"):
        galerkin_model(P, tuple(range(1, 4001, 2)), 1)


# ------------------------------------------------------------ electrostatics, pull_in_map
def test_capacitance_documents_its_domain():
    assert "Valid domain" in mirror.electrostatics.__doc__
    assert "1 - u - beta t > 0" in mirror.electrostatics.capacitance.__doc__


def test_pull_in_map_bad_alphas_are_named():
    b = jnp.asarray([0.5])
    with pytest.raises(TypeError, match=r"alphas = 'a': expected a real scalar or 1-D"):
        pull_in_map(P, "a", b)
    with pytest.raises(ValueError, match=r"alphas: the grid is empty"):
        pull_in_map(P, jnp.asarray([]), b)
    with pytest.raises(ValueError, match=r"betas: the grid is empty"):
        pull_in_map(P, jnp.asarray([0.1]), jnp.zeros((0,)))
