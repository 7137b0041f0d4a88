"""Tests of jaxshape.mirror.design (Section 9.3 redesign, gradient redesign, CLI)."""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers import assert_rel
from jaxshape.mirror import MirrorParams, exact_pull_in
from jaxshape.mirror import design as de


@pytest.fixture(scope="module")
def l45():
    return MirrorParams.table_6_1(beam_length=45e-6)


@pytest.fixture(scope="module")
def curve(l45):
    return de.frequency_curve(l45, 16)


def test_zero_voltage_ratio_is_mechanical(l45, curve):
    # At V = 0 the lumped frequencies are sqrt(k/m): ratio = sqrt(k22 I / (k11 M)) / 2.
    p = l45
    mech = 0.5 * math.sqrt(float(p.bending_stiffness * p.mirror_inertia
                                 / (p.torsional_stiffness * p.mirror_mass)))
    assert_rel(float(curve.ratio[0]), mech, 1e-6, "ratio at V = 0")
    # The branch grid ends at pull-in.
    assert_rel(float(curve.voltage[-1]), float(curve.pull_in_voltage), 1e-4, "V at end")
    assert_rel(float(curve.pull_in_voltage), float(exact_pull_in(p).voltage), 1e-12, "V_p")


@pytest.mark.slow  # ~2.5 min of XLA compilation on the shared 2-core machine
def test_gradients_of_vp_and_ratio_vs_finite_differences(l45):
    def f(l_):
        p = eqx.tree_at(lambda q: q.beam_length, de._arrays(l45), l_)
        c = de._curve(p, 8)
        return jnp.stack([c.pull_in_voltage, c.ratio[3]])

    l0 = jnp.asarray(45e-6)
    jac = eqx.filter_jit(jax.jacfwd(f))(l0)
    h = 1e-9
    fj = eqx.filter_jit(f)
    fd = (fj(l0 + h) - fj(l0 - h)) / (2 * h)
    assert_rel(np.asarray(jac), np.asarray(fd), 1e-5, "d(V_p, ratio)/dl")


def test_infeasible_margin_and_bad_vary():
    with pytest.raises(ValueError, match="feasible range is margin <"):
        de.optimize_design(MirrorParams.table_6_1(), [5.0], vary=("l",))
    with pytest.raises(ValueError, match="valid design variables"):
        de.optimize_design(MirrorParams.table_6_1(), [0.4], vary=("length",))
    assert de.cli_main(["--margin", "5", "--vary", "l", "--out", "/tmp/_jaxshape_F_cli"]) == 2


@pytest.mark.slow
def test_redesign_reaches_margin_and_lowers_vp_vs_hand():
    # 250 steps: the penalty phase overshoots into the feasible set for ~150 steps first.
    res = de.optimize_design(MirrorParams.table_6_1(), [0.35], steps=250, n_grid=12)[0]
    assert res.feasible
    hand = MirrorParams.table_6_1(beam_length=45e-6, alpha=0.2, beta=1.0)
    assert res.min_ratio >= 1.35 - 2e-3
    assert res.pull_in_voltage <= float(exact_pull_in(hand).voltage) * 1.01


@pytest.mark.slow  # ~40 s CPU of XLA compilation (gradient of the fold + branch grid)
def test_cli_short_run_writes_json_and_png(tmp_path):
    # End to end: a short run (3 steps, 4-point branch grid) writes the summary and the
    # history figure; the default run (250 steps) is checked in the report, not here.
    out = tmp_path / "cli"
    assert de.cli_main(["--margin", "0.4", "--steps", "3", "--grid", "4",
                        "--out", str(out)]) == 0
    import json

    summary = json.loads((out / "summary.json").read_text())
    r = summary["results"][0]
    assert summary["steps"] == 3 and summary["grid"] == 4 and r["margin"] == 0.4
    assert math.isfinite(r["pull_in_voltage_V"]) and 10.0 < r["pull_in_voltage_V"] < 40.0
    assert set(r["variables_SI"]) == {"l", "alpha", "beta"}
    png = (out / "design_history.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
