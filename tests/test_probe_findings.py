"""Findings of the issue-17 adversarial probe in numerics and the CLI, one test each.

Every input here used to give a silently wrong number, a NaN marked successful, an
unreadable internal error (KeyError, ZeroDivisionError, a JAX traceback) or, for the
CLI, a failure after minutes of work. Now: a clear error naming the argument, or (traced,
``throw=False``) NaN and a failure code for the bad lane only.
"""

import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from jaxshape import numerics
from jaxshape.numerics import RESULTS


def _vf(t, y, yd, dyd, a):  # y' = -a y(t - tau)
    return -a * yd


_H = jnp.array([1.0])
_KW = dict(n_intervals=3, steps_per_delay=4)


def _solve(delay, throw=False, a=1.0):
    return numerics.solve_delay(_vf, 0.0, None, _H, delay, a, throw=throw, **_KW)


_vsolve = jax.jit(jax.vmap(lambda d: _solve(d)))


# ------------------------------------------------------------------ solve_delay
def test_solve_delay_traced_bad_delay_is_a_coded_nan_lane():
    bad = _vsolve(jnp.array([1.0, -1.0, 0.5]))
    good = _vsolve(jnp.array([1.0, 0.7, 0.5]))
    code = np.asarray(bad.result._value)
    assert code[1] == RESULTS.invalid_input._value and code[0] == code[2] == 0
    assert np.all(np.isnan(np.asarray(bad.ys[1])))
    keep = np.array([0, 2])
    assert np.array_equal(np.asarray(bad.ys)[keep], np.asarray(good.ys)[keep])
    # and the good lanes are the eager values (y' = -y(t - 1) on [0, 1]: y = 1 - t)
    assert abs(float(bad.ys[0, 4, 0])) < 1e-14


def test_solve_delay_traced_bad_delay_grad_is_nan_and_throw_names_delay():
    g = jax.grad(lambda d: _solve(d).ys[-1, 0])(-1.0)
    assert np.isnan(float(g))
    g_ok = jax.grad(lambda d: _solve(d).ys[-1, 0])(1.0)
    assert np.isfinite(float(g_ok))
    f = jax.jit(lambda d: _solve(d, throw=True).ys)
    for bad in (0.0, np.nan, -2.0):
        with pytest.raises(Exception, match="delay must be finite and > 0"):
            jax.block_until_ready(f(bad))
    assert np.isfinite(np.asarray(f(1.0))).all()
    t0_bad = jax.jit(lambda t0: numerics.solve_delay(_vf, t0, None, _H, 1.0, 1.0,
                                                     throw=False, **_KW))(np.nan)
    assert t0_bad.result == RESULTS.invalid_input


@pytest.mark.parametrize("kw,match,exc", [
    (dict(stage_loop="x"), "stage_loop must be True or False", TypeError),
    (dict(throw="x"), "throw must be True or False", TypeError),
    (dict(delay="a"), "delay must be a number", TypeError),
    (dict(t1="a"), "t1 must be a number", TypeError),
    (dict(history="a"), "history .* must be a number", TypeError),
    (dict(history=jnp.array([np.nan])), r"history\(t0\) = \[nan\] is not finite", ValueError),
    (dict(history_derivative=3), "history_derivative must be a callable", TypeError),
    (dict(delay=jnp.array([1.0, 2.0])), "delay must be a scalar", ValueError),
    (dict(vector_field=lambda t, y, yd, dyd, a: jnp.zeros(3)),
     r"vector_field returns shape \(3,\)", ValueError),
])
def test_solve_delay_bad_arguments_name_themselves(kw, match, exc):
    call = dict(vector_field=_vf, t0=0.0, t1=3.0, history=_H, delay=1.0, args=1.0) | kw
    with pytest.raises(exc, match=match):
        numerics.solve_delay(**call)


def test_dde_evaluate_refuses_extrapolation():
    sol = numerics.solve_delay(_vf, 0.0, 3.0, _H, 1.0, 1.0, steps_per_delay=4)
    assert abs(float(sol.evaluate(0.5)[0]) - 0.5) < 1e-14  # y = 1 - t on [0, 1]
    float(sol.evaluate(3.0)[0])  # the end point itself is inside
    for t in (np.nan, 100.0, -5.0):
        with pytest.raises(ValueError, match="outside the solved interval"):
            sol.evaluate(t)
    inside = jax.jit(lambda t: sol.evaluate(t))(jnp.array([0.5, 100.0]))
    assert np.isfinite(inside[0]).all() and np.isnan(inside[1]).all()


def test_multi_delay_traced_bad_delays_coded_and_bad_types():
    def run(d):
        return numerics.solve_multi_delay(
            lambda t, y, yd, dyd, a: -a[0] * yd[0] - a[1] * yd[1], 0.0, None, _H,
            jnp.stack([d, 2 * d]), jnp.array([1.0, 0.5]), delay_steps=[4, 8], n_blocks=2,
            throw=False)
    out = jax.jit(jax.vmap(run))(jnp.array([1.0, -1.0]))
    assert np.asarray(out.result._value).tolist() == [0, RESULTS.invalid_input._value]
    assert np.isnan(np.asarray(out.ys[1])).all() and np.isfinite(np.asarray(out.ys[0])).all()
    with pytest.raises(TypeError, match="delays must be a number"):
        numerics.solve_multi_delay(_vf, 0.0, 3.0, _H, "a", None)
    with pytest.raises(TypeError, match="throw must be True or False"):
        numerics.solve_multi_delay(_vf, 0.0, 3.0, _H, [1.0], None, throw="x")


# ------------------------------------------------------------------ roots, x64
def _quad(y, a):
    return y**2 - a


def test_newton_solve_clear_errors_for_y0_and_fn():
    with pytest.raises(TypeError, match="y0 must be an array of numbers"):
        numerics.newton_solve(_quad, "a", 2.0)
    _, r = numerics.newton_solve(_quad, jnp.array([np.nan]), 2.0)  # a code, not an error
    assert r != RESULTS.successful
    with pytest.raises(ValueError, match=r"fn\(y0, args\) returns shape \(3,\)"):
        numerics.newton_solve(lambda y, a: jnp.zeros(3), jnp.array([1.0]), 2.0)
    with pytest.raises(TypeError, match="fn must be callable"):
        numerics.newton_solve(3, jnp.array([1.0]), 2.0)
    y, r = numerics.newton_solve(_quad, jnp.array([1]), 2.0)  # an integer guess works
    assert r == RESULTS.successful and abs(float(y[0]) - np.sqrt(2)) < 1e-13
    with pytest.raises(TypeError, match="name must be a string"):
        numerics.require_x64(3)
    with pytest.raises(ValueError, match="p0 = nan is not finite"):
        numerics.fold_point(lambda x, p, a: x**2 + p, jnp.array([0.1]), np.nan)


# ------------------------------------------------------------------ rank2_eigvalsh
def test_rank2_eigvalsh_validates_options_and_values():
    d, c, S = jnp.array([1.0, 2.0, 3.0]), jnp.ones((3, 2)), jnp.eye(2)
    ref = np.linalg.eigvalsh(np.diag(d) - np.asarray(c) @ np.asarray(S) @ np.asarray(c).T)
    w, ok = numerics.rank2_eigvalsh(d, c, S)
    assert bool(ok) and np.allclose(np.asarray(w), ref, rtol=1e-12, atol=1e-12)
    for kw, match in ((dict(max_steps=0), "max_steps"), (dict(blocks=True), "blocks"),
                      (dict(blocks=2.0), "blocks")):
        with pytest.raises(ValueError, match=match):
            numerics.rank2_eigvalsh(d, c, S, **kw)
    with pytest.raises(TypeError, match="psd"):
        numerics.rank2_eigvalsh(d, c, S, psd="x")
    w, ok = numerics.rank2_eigvalsh(d.at[1].set(np.nan), c, S)  # reported, not raised
    assert not bool(ok)
    with pytest.raises(ValueError, match="S: must be symmetric"):
        numerics.rank2_eigvalsh(d, c, jnp.array([[1.0, 2.0], [0.0, 1.0]]))
    # traced non-finite input: not converged (callers fall back to a dense solver)
    _, ok = jax.jit(lambda x: numerics.rank2_eigvalsh(d.at[1].set(x), c, S))(np.nan)
    assert not bool(ok)


# ------------------------------------------------------------------ sweep, mesh
@pytest.mark.parametrize("kw,match,exc", [
    (dict(chunk=0), "chunk = 0 is invalid", ValueError),
    (dict(chunk=-1), "chunk = -1 is invalid", ValueError),
    (dict(chunk=2.5), "chunk = 2.5 is invalid", ValueError),
    (dict(chunk=True), "chunk = True is invalid", ValueError),
    (dict(fn=3), "fn must be callable", TypeError),
    (dict(batch=jnp.array(1.0)), "needs a leading batch axis", ValueError),
    (dict(batch=[1.0, 2.0]), "a Python list of numbers", ValueError),
    (dict(batch=None), "batch has no arrays", ValueError),
    (dict(mesh="x"), "mesh must be a jax.sharding.Mesh", TypeError),
    (dict(axis="batch"), "needs a mesh", ValueError),
])
def test_sweep_bad_options(kw, match, exc):
    call = dict(fn=lambda x: 2 * x, batch=jnp.arange(5.0)) | kw
    with pytest.raises(exc, match=match):
        numerics.sweep(call.pop("fn"), call.pop("batch"), **call)


def test_sweep_mesh_axis_and_batch_mesh():
    with pytest.raises(ValueError, match="not an axis of the mesh"):
        numerics.sweep(lambda x: x, jnp.arange(4.0), mesh=numerics.batch_mesh(), axis="no")
    with pytest.raises(ValueError, match="devices is empty"):
        numerics.batch_mesh([])
    with pytest.raises(TypeError, match="axis must be a non-empty string"):
        numerics.batch_mesh(axis=3)
    with pytest.raises(TypeError, match="must be jax devices"):
        numerics.batch_mesh(["cpu"])
    out = numerics.sweep(lambda x: 2 * x, jnp.arange(5.0), chunk=100)  # one chunk
    assert np.array_equal(np.asarray(out), 2 * np.arange(5.0))


# ------------------------------------------------------------------ optimize
def test_optimize_flags_and_callables_and_box():
    fq = lambda x, c: jnp.sum((x - c) ** 2)
    kw = dict(optimizer=optax.sgd(0.1), max_steps=3)
    for name, val, exc in (("keep_best", "x", TypeError), ("has_aux", "x", TypeError),
                           ("projection", 3, TypeError), ("value_and_grad", 3, TypeError)):
        with pytest.raises(exc, match=name):
            numerics.optimize(fq, jnp.zeros(2), 1.0, **kw, **{name: val})
    with pytest.raises(TypeError, match="fn must be callable"):
        numerics.optimize(3, jnp.zeros(2), 1.0, **kw)
    with pytest.raises(ValueError, match="lower .* exceeds upper"):
        numerics.box_projection(jnp.array([1.0]), jnp.array([0.0]))
    with pytest.raises(ValueError, match="lower .* has a NaN bound"):
        numerics.box_projection(jnp.array([np.nan]), jnp.array([1.0]))
    with pytest.raises(ValueError, match="neither of the parameters' structure"):
        numerics.box_projection((0.0, 0.0, 0.0), 1.0)((jnp.zeros(2), jnp.zeros(3)))
    proj = numerics.box_projection([0.0, 0.5], 1.0)  # a list broadcast to a (2,) iterate
    assert np.array_equal(np.asarray(proj(jnp.array([-1.0, 2.0]))), [0.0, 1.0])


# ------------------------------------------------------------------ linear delay systems
class _MSD(numerics.AbstractDelayModel):
    def system(self, p):
        A = jnp.array([[0.0, 1.0], [-4.0, -0.2]])
        return numerics.LinearDelaySystem(A, jnp.array([[0.0, 0.0], [-1.0, 0.0]]) * p[0],
                                          p[1])


def test_linear_delay_options():
    A = jnp.array([[0.0, 1.0], [-4.0, -0.2]])
    with pytest.raises(TypeError, match="delays must be an array of numbers"):
        numerics.LinearDelaySystem(A, jnp.zeros((2, 2)), "a")
    sys_ = numerics.LinearDelaySystem(A, jnp.zeros((2, 2)), 1.0)
    with pytest.raises(ValueError, match="collocation eigenproblem"):
        numerics.delay_rightmost_root(sys_, nodes=10**6)
    m, p0 = _MSD(), jnp.array([1.0, 1.0])
    with pytest.raises(ValueError, match="chunk = 0"):
        numerics.delay_stability_chart(m, jnp.ones(2), jnp.ones(2), chunk=0)
    for kw, match in ((dict(learning_rate=np.nan), "learning_rate"),
                      (dict(learning_rate=-0.1), "learning_rate"),
                      (dict(learning_rate=0.0), "learning_rate"),
                      (dict(steps=0), "steps")):
        with pytest.raises(ValueError, match=match):
            numerics.maximize_decay_rate(m, p0, [0.0, 0.05], [6.0, 4.0], **kw)
    with pytest.raises(ValueError, match="outside the box"):
        numerics.maximize_decay_rate(m, jnp.array([10.0, 10.0]), [0.0, 0.05], [6.0, 4.0])
    with pytest.raises(TypeError, match="optimizer"):
        numerics.maximize_decay_rate(m, p0, [0.0, 0.05], [6.0, 4.0], optimizer="adam")


# ------------------------------------------------------------------ CLI
def _cli(*argv, tmp=None):
    return subprocess.run([sys.executable, "-m", "jaxshape.cli", *argv], capture_output=True,
                          text=True, timeout=300, cwd=tmp)


def test_cli_unwritable_out_fails_before_any_work(tmp_path):
    """`bench --out` / `reproduce --out` in a folder that cannot be written: one line
    naming --out, status 2, before the minutes of work (it used to fail at the end)."""
    r = _cli("bench", "--only", "first_call", "--quick", "--out", "/dev/null/x/bench.json")
    assert r.returncode == 2 and "Traceback" not in r.stderr, r.stderr[-2000:]
    assert "--out /dev/null/x/bench.json: cannot write there" in r.stderr
    assert "[1/1]" not in r.stderr + r.stdout  # no benchmark ran
    r = _cli("reproduce", "--only", "table-6.2", "--out", "/dev/null/x")
    assert r.returncode == 2 and "--out /dev/null/x/report.json: cannot write" in r.stderr


def test_cli_params_file_shared_reader(tmp_path):
    from jaxshape.cli._common import read_params_file

    f = tmp_path / "p.toml"
    f.write_text('gravity = 9.8\n[crane]\npayload_mass = 1000\n[transfer]\ndistance = 30\n')
    vals, opts = read_params_file(f, system="crane", fields=["gravity", "payload_mass"],
                                  options_table="transfer", option_keys=["distance"])
    assert vals == {"gravity": 9.8, "payload_mass": 1000.0} and opts == {"distance": 30}
    for text, match in (('gravity = "x"\n', "gravity = 'x' must be a number"),
                        ('bogus = 1\n', r"unknown crane field\(s\) \['bogus'\]"),
                        ('crane = 3\n', r"\[crane\] must be a table"),
                        ('transfer = 3\n', r"\[transfer\] must be a table"),
                        ('[transfer]\nq = 1\n', r"unknown \[transfer\] key")):
        f.write_text(text)
        with pytest.raises(ValueError, match=match):
            read_params_file(f, system="crane", fields=["gravity"], options_table="transfer",
                             option_keys=["distance"])
    f.write_bytes(b"\xff\xfe")
    with pytest.raises(ValueError, match="cannot read it as TOML"):
        read_params_file(f, system="mirror", fields=[], options_table="design", option_keys=[])


@pytest.mark.parametrize("system,argv,match", [
    ("crane", ["--samples", "100000", "--robust", "L=+-10%"], r"--samples 100000: must be an integer in \[1, 101\]"),
    ("crane", ["--steps", "0"], r"--steps 0: must be an integer in \[1, 10000\]"),
    ("crane", ["--time-weight", "nan"], "--time-weight nan: must be a finite number >= 0"),
    ("crane", ["--out", "/dev/null/x"], "--out '/dev/null/x': cannot write there"),
    ("crane", ["--save", "/dev/null/x/d.json"], "--save '/dev/null/x': cannot write there"),
    ("mirror", ["--steps", "0"], r"--steps 0: must be an integer in \[1, 100000\]"),
    ("mirror", ["--grid", "1"], r"--grid 1: must be an integer in \[2, 100000\]"),
    ("mirror", ["--lr", "nan"], "--lr nan: must be a finite number > 0"),
    ("mirror", ["--lr", "-1"], "--lr -1.0: must be a finite number > 0"),
    ("mirror", ["--margin", "inf"], "--margin inf: must be a finite number"),
    ("mirror", ["--out", "/dev/null/x"], "--out '/dev/null/x': cannot write there"),
    ("mirror", ["--save", "/tmp"], "--save '/tmp': is a folder"),
    ("crane", ["--save", "/tmp"], "--save '/tmp': is a folder"),
])
def test_design_options_checked_before_any_solve(system, argv, match, tmp_path, monkeypatch):
    """Each used to run the double-step solve / the compilation first (or for minutes)."""
    from jaxshape.cli import design_crane, design_mirror

    mod = design_crane if system == "crane" else design_mirror
    called = []
    monkeypatch.setattr(mod, "DoubleStep" if system == "crane" else "optimize_design",
                        lambda *a, **k: called.append(1) or (_ for _ in ()).throw(
                            AssertionError("a solve ran before the options were checked")))
    if "--out" not in argv:
        argv = argv + ["--out", str(tmp_path / "out")]
    with pytest.raises(ValueError, match=match):
        mod.cli_main(argv)
    assert not called
