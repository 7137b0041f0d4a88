"""Sweeps: plain, chunked and sharded evaluation give the same numbers (issue 9).

The sharded path runs on CPU with 4 virtual devices in a subprocess
(XLA_FLAGS=--xla_force_host_platform_device_count=4), since the device count is fixed
when JAX starts. Several processes (multi-host): tests/test_multihost.py.
"""

import os
import subprocess
import sys
import textwrap

import jax.numpy as jnp
import numpy as np
import pytest

from jaxshape.numerics import sweep


def _f(x, a):
    return jnp.sin(a * x[0]) + x[1] ** 2, x[0] * a


def test_chunked_equals_plain():
    b = (jnp.linspace(0, 1, 37), jnp.linspace(-1, 2, 37))
    plain = sweep(_f, b, 2.0)
    seen = []
    chunked = sweep(_f, b, 2.0, chunk=8, progress=lambda d, n, m: seen.append((d, n)))
    for p, c in zip(plain, chunked):
        np.testing.assert_allclose(np.asarray(p), np.asarray(c), rtol=0, atol=1e-15)
    assert seen[-1] == (40, 40) and len(seen) == 5  # 37 padded to 5 chunks of 8


def test_single_argument_form_and_errors():
    out = sweep(lambda x: 2 * x, jnp.arange(5.0))
    np.testing.assert_array_equal(np.asarray(out), 2 * np.arange(5.0))
    with pytest.raises(ValueError, match="leading axis"):
        sweep(lambda x: x[0], (jnp.arange(3.0), jnp.arange(4.0)))


_SCRIPT = textwrap.dedent("""
    import os, json
    import jax
    import jaxshape
    jax.config.update("jax_enable_x64", True)
    jaxshape.enable_compilation_cache()  # $JAXSHAPE_CACHE: the suite's cache (conftest)
    import numpy as np
    import jax.numpy as jnp
    from jaxshape.numerics import sweep, batch_mesh
    from jaxshape.numerics._sweep import _sharded_fn, _place
    from jaxshape.mirror import MirrorParams, pull_in_map

    assert jax.device_count() == 4, jax.devices()
    mesh = batch_mesh()
    p = MirrorParams.table_6_1()
    al, be = np.linspace(0.0, 0.5, 5), np.linspace(0.55, 1.0, 3)
    plain = pull_in_map(p, al, be)
    sharded = pull_in_map(p, al, be, mesh=mesh)
    both = pull_in_map(p, al, be, mesh=mesh, chunk=2)
    diffs = [float(np.max(np.abs(np.asarray(s[i]) - np.asarray(plain[i]))))
             for s in (sharded, both) for i in range(3)]
    same_codes = all(np.array_equal(np.asarray(s[3]), np.asarray(plain[3]))
                     for s in (sharded, both))
    # the work is split: each of the 4 devices holds one quarter of the batch
    f = lambda x, a: jnp.cos(a * x)
    out = _sharded_fn(f, True, mesh, "batch")(_place(jnp.arange(8.0), mesh, "batch"), 1.5)
    shards = sorted((s.device.id, s.data.shape[0]) for s in out.addressable_shards)

    # Public sweeps whose jitted core passes `mesh` to the traced sweep (GSPMD sharding
    # constraints): stability chart, eigen (frequency) sweep, frequency-response grid.
    from jaxshape.crane import stability_chart
    from jaxshape.mirror import LumpedMirror, frequency_sweep, steady_state_amplitudes
    Ks, gs = np.linspace(0.05, 0.6, 4), np.linspace(0.05, 0.5, 2)
    c0, c1 = stability_chart(0.0033, Ks, gs), stability_chart(0.0033, Ks, gs, mesh=mesh)
    diffs.append(float(np.max(np.abs(np.asarray(c0.sigma) - np.asarray(c1.sigma)))))
    chart_devices = len(c1.sigma.sharding.device_set)
    vs = np.linspace(0.0, 15.0, 8)
    f0, f1 = (frequency_sweep(LumpedMirror(p), vs, mesh=m).omega for m in (None, mesh))
    diffs.append(float(np.max(np.abs(np.asarray(f0) - np.asarray(f1)))))
    om = np.linspace(0.0055, 0.0065, 4)
    a0, a1 = (steady_state_amplitudes(LumpedMirror(p, 20.0), 10.0, 0.05, om, n_periods=20,
                                      steps_per_period=32, mesh=m)[0] for m in (None, mesh))
    diffs.append(float(np.max(np.abs(a0 - a1))))
    # robust-shaper samples (four-bar DAE per sample), a short transfer
    from jaxshape.crane import CraneParams, HoistPlan, TrolleyLimits
    from jaxshape.crane import TwoStepDesign, robust_residuals, robust_samples
    cp = CraneParams.full_scale()
    plan = HoistPlan.constant(cp, 20.0)
    lim = TrolleyLimits.of(cp)
    # any two-step command will do (the check is sharded vs single-device residuals, not
    # the design): a fixed one, so no double-step solve is compiled (a fifth of the run)
    design = TwoStepDesign(jnp.array([2.5, 1.0, 2.5, 1.0]))
    smp = robust_samples(cp, [-0.5, 0.5], [0.9, 1.1])
    r0, r1 = (np.asarray(robust_residuals(design, 30.0, plan, lim, smp, window=3.0, n=8,
                                          mesh=m)[0]) for m in (None, mesh))
    # adaptive DAE steps: lanes grouped differently round differently (relative 1e-10)
    robust_rel = float(np.max(np.abs(r0 - r1)) / np.max(np.abs(r0)))
    # the traced sweep splits its work: a batch of 8 stays sharded 2 per device
    from jaxshape.numerics import sweep as sw
    g = jax.jit(lambda b: sw(lambda x: jnp.cos(x) * 2.0, b, mesh=mesh))(jnp.arange(8.0))
    traced_shards = sorted((s.device.id, s.data.shape[0]) for s in g.addressable_shards)
    print(json.dumps({"diffs": diffs, "same_codes": same_codes, "shards": shards,
                      "traced_shards": traced_shards, "chart_devices": chart_devices,
                      "robust_rel": robust_rel}))
""")


def test_sharded_sweeps_match_single_device(jax_cache_env):
    env = dict(jax_cache_env, XLA_FLAGS="--xla_force_host_platform_device_count=4")
    r = subprocess.run([sys.executable, "-c", _SCRIPT], env=env, capture_output=True,
                       text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    import json

    res = json.loads(r.stdout.strip().splitlines()[-1])
    assert max(res["diffs"]) < 1e-12, {i: f"{d:.1e}" for i, d in enumerate(res["diffs"])
                                       if d >= 1e-12}
    assert res["same_codes"]
    assert res["shards"] == [[0, 2], [1, 2], [2, 2], [3, 2]]
    assert res["traced_shards"] == [[0, 2], [1, 2], [2, 2], [3, 2]]
    assert res["chart_devices"] == 4
    assert res["robust_rel"] < 1e-9, res["robust_rel"]
