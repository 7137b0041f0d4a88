"""Tests of the mirror redesign (Section 9.3, `optimize_design` on a model, the saved
design, and ``jaxshape design mirror``)."""

import json
import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from helpers import assert_rel
from jaxshape import cli
from jaxshape.mirror import (
    LumpedMirror, MirrorParams, evaluate_design, exact_pull_in, frequency_curve,
    galerkin_model, load_mirror_design, natural_frequencies, optimize_design,
    save_mirror_design,
)
from jaxshape.mirror import _design as de

P = MirrorParams.table_6_1()


@pytest.fixture(scope="module")
def l45():
    return MirrorParams.table_6_1(beam_length=45e-6)


@pytest.fixture(scope="module")
def curve(l45):
    return frequency_curve(LumpedMirror(l45), 16)


def _run(argv, capsys):
    try:
        code = cli.main(["--no-cache", "design", "mirror"] + argv)
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


def _one_line(err, *words):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])


def test_zero_voltage_ratio_is_mechanical(l45, curve):
    # At V = 0 the lumped frequencies are sqrt(k/m): ratio = sqrt(k22 I / (k11 M)) / 2.
    p = l45
    mech = 0.5 * math.sqrt(float(p.bending_stiffness * p.mirror_inertia
                                 / (p.torsional_stiffness * p.mirror_mass)))
    assert_rel(float(curve.ratio[0]), mech, 1e-6, "ratio at V = 0")
    # The branch grid ends at pull-in.
    assert_rel(float(curve.voltage[-1]), float(curve.pull_in_voltage), 1e-4, "V at end")
    assert_rel(float(curve.pull_in_voltage), float(exact_pull_in(p).voltage), 1e-12, "V_p")
    np.testing.assert_allclose(np.asarray(curve.frequency_hz),
                               np.asarray(curve.omega) / (2 * np.pi * float(p.time_scale)),
                               rtol=1e-14)
    assert "FrequencyCurve(16 points" in repr(curve)


@pytest.mark.slow  # ~2.5 min of XLA compilation on the shared 2-core machine
def test_gradients_of_vp_and_ratio_vs_finite_differences(l45):
    def f(l_):
        p = eqx.tree_at(lambda q: q.beam_length, de._arrays(l45), l_)
        c = de._lumped_curve(p, 8)
        return jnp.stack([c.pull_in_voltage, c.ratio[3]])

    l0 = jnp.asarray(45e-6)
    jac = eqx.filter_jit(jax.jacfwd(f))(l0)
    h = 1e-9
    fj = eqx.filter_jit(f)
    fd = (fj(l0 + h) - fj(l0 - h)) / (2 * h)
    assert_rel(np.asarray(jac), np.asarray(fd), 1e-5, "d(V_p, ratio)/dl")


def test_infeasible_margin_and_bad_vary(tmp_path, capsys):
    lm = LumpedMirror(P)
    with pytest.raises(ValueError, match="feasible range is margin <"):
        optimize_design(lm, [5.0], vary=("l",))
    with pytest.raises(ValueError, match="valid design variables"):
        optimize_design(lm, [0.4], vary=("length",))
    with pytest.raises(TypeError, match="pass a model"):
        optimize_design(P, [0.4])
    with pytest.raises(TypeError, match="progress = 'yes' is invalid"):
        optimize_design(lm, [0.4], progress="yes")
    with pytest.raises(TypeError, match="LumpedMirror or GalerkinMirror"):
        frequency_curve(P)
    # the CLI: one line naming the argument, status 2, no traceback
    code, _, err = _run(["--margin", "5", "--vary", "l", "--out", str(tmp_path)], capsys)
    assert code == 2
    _one_line(err, "jaxshape design mirror: error:", "margin")
    code, _, err = _run(["--beam-length=-1e-6", "--out", str(tmp_path)], capsys)
    assert code == 2
    _one_line(err, "beam_length")
    bad = tmp_path / "bad.toml"
    bad.write_text("beam_lenght = 45e-6\n")
    code, _, err = _run(["--params", str(bad), "--out", str(tmp_path)], capsys)
    assert code == 2
    _one_line(err, "--params", "beam_lenght")
    bad.write_text("beam_length = \n")
    code, _, err = _run(["--params", str(bad)], capsys)
    assert code == 2
    _one_line(err, "--params", "TOML")
    junk = tmp_path / "junk.json"
    junk.write_text(json.dumps({"format": "something else"}))
    code, _, err = _run(["--load", str(junk)], capsys)
    assert code == 2
    _one_line(err, "not a saved mirror design")
    with pytest.raises(ValueError, match="not a saved mirror design"):
        load_mirror_design(junk)


def _old_loop(base, margins, steps, n):
    """The hand-written optax loop the redesign used before `numerics.optimize`."""
    vary = ("l", "alpha", "beta")
    bnds = {k: de.VARIABLES[k][1] for k in de.VARIABLES}
    z0 = de._pack(base, vary, bnds)
    v_ref = float(exact_pull_in(base).voltage)
    opt = optax.adam(optax.cosine_decay_schedule(0.05, steps, alpha=0.02), b2=0.9)

    def run(margin):
        def loss(z):
            p, _ = de._unpack(z, base, vary, bnds)
            c = de._lumped_curve(p, n)
            viol = jax.nn.relu(1.0 + margin - jnp.min(c.ratio))
            return c.pull_in_voltage / v_ref + 1e3 * viol**2, (c.pull_in_voltage,
                                                                jnp.min(c.ratio))

        def step(carry, _):
            z, s = carry
            (val, (vp, mr)), g = jax.value_and_grad(loss, has_aux=True)(z)
            upd, s = opt.update(g, s, z)
            return (optax.apply_updates(z, upd), s), vp

        (z, _), hvp = jax.lax.scan(step, (z0, opt.init(z0)), None, length=steps)
        _, (vp, mr) = loss(z)
        return vp, mr, hvp

    return eqx.filter_jit(jax.vmap(run))(jnp.asarray(margins))


@pytest.mark.slow  # two compilations of the gradient through the fold (~1-3 min)
def test_optimize_design_equals_the_old_loop_and_progress_path():
    margins = [0.3, 0.4]
    res = optimize_design(LumpedMirror(P), margins, steps=3, n_grid=4)
    vp, mr, hvp = _old_loop(de._arrays(P), margins, 3, 4)
    for i, r in enumerate(res):
        assert_rel(r.pull_in_voltage, float(vp[i]), 1e-10, "V_p")
        assert_rel(r.min_ratio, float(mr[i]), 1e-10, "min ratio")
        assert_rel(r.history["V_p"], np.asarray(hvp[i]), 1e-10, "V_p history")
        assert r.iterations == 3 and r.message == "completed the steps"
    calls = []
    res2 = optimize_design(LumpedMirror(P), margins, steps=3, n_grid=4,
                           progress=lambda done, total, msg: calls.append((done, total, msg)))
    assert [c[:2] for c in calls] == [(1, 3), (2, 3), (3, 3)] and "loss" in calls[0][2]
    for r, r2 in zip(res, res2):
        assert_rel(r2.pull_in_voltage, r.pull_in_voltage, 1e-10, "python loop V_p")
        assert_rel(r2.history["min_ratio"], r.history["min_ratio"], 1e-10, "history")
    optimize_design(LumpedMirror(P), [0.4], steps=1, n_grid=4, progress=True)  # a bar


@pytest.mark.slow
def test_redesign_reaches_margin_and_lowers_vp_vs_hand():
    # 250 steps: the penalty phase overshoots into the feasible set for ~150 steps first.
    res = optimize_design(LumpedMirror(P), [0.35], steps=250, n_grid=12)[0]
    assert res.feasible
    hand = MirrorParams.table_6_1(beam_length=45e-6, alpha=0.2, beta=1.0)
    assert res.min_ratio >= 1.35 - 2e-3
    assert res.pull_in_voltage <= float(exact_pull_in(hand).voltage) * 1.01
    assert "MirrorDesign(margin=0.35" in repr(res)


@pytest.mark.slow  # the ROM curve and its gradient compile (~1-2 min)
def test_rom_model_decides_the_frequencies():
    rom = galerkin_model(P, 3, 2)
    c = frequency_curve(rom, 6)
    # independent reference: the ROM's structured eigen solve at the curve's voltages
    om = np.asarray(natural_frequencies(rom, np.asarray(c.voltage[:-1])).omega)
    np.testing.assert_allclose(np.asarray(c.omega[:-1]), om[:, :2], rtol=1e-9)
    lump = frequency_curve(LumpedMirror(P), 6)
    assert abs(float(c.pull_in_voltage) / float(lump.pull_in_voltage) - 1) > 1e-3
    r = optimize_design(rom, [0.2], steps=2, n_grid=4)[0]
    assert isinstance(r.model, type(rom)) and math.isfinite(r.pull_in_voltage)


@pytest.mark.slow  # ~1 min: a 3-step CLI run, then --load re-evaluates it
def test_cli_own_mirror_from_a_file_save_and_load(tmp_path, capsys):
    f = tmp_path / "mirror.toml"
    f.write_text("beam_length = 60e-6\n[design]\nmargin = 0.3\nsteps = 3\ngrid = 4\n")
    out = tmp_path / "run"
    code, stdout, err = _run(["--params", str(f), "--beta", "0.9", "--out", str(out),
                              "--progress"], capsys)
    assert code == 0, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["steps"] == 3 and summary["grid"] == 4
    r = summary["results"][0]
    assert r["margin"] == 0.3 and 10.0 < r["pull_in_voltage_V"] < 40.0
    assert set(r["variables_SI"]) == {"l", "alpha", "beta"}
    png = (out / "design_history.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    saved = json.loads((out / "design.json").read_text())
    assert saved["params"]["beam_length"] == pytest.approx(r["variables_SI"]["l"], rel=1e-15)
    assert saved["params"]["beam_width"] == float(P.beam_width)  # the untouched fields
    # the library reads it back and re-evaluates: V_p of the saved mirror, computed again
    d = load_mirror_design(out / "design.json")
    p = MirrorParams(**saved["params"])
    assert_rel(d.pull_in_voltage, float(exact_pull_in(p).voltage), 1e-12, "loaded V_p")
    assert d.margin == 0.3 and d.variables == pytest.approx(r["variables_SI"], rel=1e-15)
    code, stdout, err = _run(["--load", str(out / "design.json"), "--out",
                              str(tmp_path / "again")], capsys)
    assert code == 0, err
    again = json.loads((tmp_path / "again" / "summary.json").read_text())["results"][0]
    assert_rel(again["pull_in_voltage_V"], d.pull_in_voltage, 1e-12, "CLI --load V_p")


def test_save_and_load_round_trip(tmp_path):
    # an evaluated design (no optimization) through the JSON file and back
    d = evaluate_design(LumpedMirror(MirrorParams.table_6_1(beam_length=45e-6)), 0.3,
                        n_grid=8)
    path = save_mirror_design(tmp_path / "d.json", d)
    back = load_mirror_design(path, n_grid=8)
    assert back.pull_in_voltage == d.pull_in_voltage and back.min_ratio == d.min_ratio
    assert float(back.params.beam_length) == 45e-6 and back.margin == 0.3
    assert_rel(d.pull_in_voltage, float(exact_pull_in(d.params).voltage), 1e-14, "V_p")
