"""Multi-host sweeps for real (issue 18): two local processes joined by
`jax.distributed.initialize` (coordinator on 127.0.0.1, CPU collectives over gloo), one
CPU device each, run a sharded pull-in map (eager `numerics.sweep` over `batch_mesh()`)
and a stability chart (the traced sweep inside its jitted core). Both processes must get
the single-process numbers, and each must have computed only its own half of the batch.

Loopback only; every subprocess has a timeout and is killed if the other one fails.
"""

import json
import socket
import subprocess
import sys
import textwrap

import numpy as np

_ALPHAS = np.linspace(0.0, 0.8, 5)  # 5 x 3 = 15 points (3 with alpha >= beta, invalid):
# padded to 16 over the 2 processes
_BETAS = np.linspace(0.55, 1.0, 3)
_KS = np.linspace(0.05, 0.6, 4)
_GAMMAS = np.linspace(0.05, 0.5, 3)
_NU = 0.0033

_WORKER = textwrap.dedent("""
    import json, sys
    import jax
    import jaxshape
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jaxshape.enable_compilation_cache()  # $JAXSHAPE_CACHE: the suite's cache
    pid, port = int(sys.argv[1]), int(sys.argv[2])
    # On a cluster this is jax.distributed.initialize() with no arguments (SLURM,
    # Open MPI, ... are detected); here the two processes are given explicitly.
    jax.distributed.initialize(f"127.0.0.1:{port}", num_processes=2, process_id=pid,
                               cluster_detection_method="deactivate",
                               initialization_timeout=60, shutdown_timeout_seconds=30)
    import numpy as np
    import jax.numpy as jnp
    from jaxshape.numerics import batch_mesh, sweep
    from jaxshape.mirror import MirrorParams, pull_in_map
    from jaxshape.crane import stability_chart

    A, B, Ks, gs, nu = (np.asarray(x) for x in json.loads(sys.argv[3]))
    mesh = batch_mesh()  # all devices of both processes

    # Which batch elements did this process compute? Record what sits on this process's
    # device just before the results are shared: in the eager sweep the addressable
    # shards before `_gather`; in the traced one (inside the chart's jit) the local shard
    # seen by a partitioned callback before the all-gather.
    sw = sys.modules["jaxshape.numerics._sweep"]  # the module (the package exports the function)
    shares = {"pull_in": [], "chart": []}
    gather, replicate = sw._gather, sw._replicate_multihost
    def recording_gather(out):
        v = out[2]  # pull-in voltage, batch-sharded over the mesh
        shares["pull_in"] += [[s.index[0].start, s.index[0].stop, np.asarray(s.data).tolist()]
                              for s in v.addressable_shards]
        return gather(out)
    def recording_replicate(out, mesh):
        jax.debug.callback(lambda z: shares["chart"].append(
            [np.real(z).tolist(), np.imag(z).tolist()]), out, partitioned=True)
        return replicate(out, mesh)
    sw._gather, sw._replicate_multihost = recording_gather, recording_replicate

    theta, u, V, res = (np.asarray(x) for x in pull_in_map(MirrorParams.table_6_1(), A, B,
                                                           mesh=mesh))
    chart = stability_chart(nu, Ks, gs, mesh=mesh)
    sigma, lam = np.asarray(chart.sigma), np.asarray(chart.lam)
    jax.effects_barrier()
    print(json.dumps({
        "pid": jax.process_index(), "processes": jax.process_count(),
        "devices": jax.device_count(), "local": jax.local_device_count(),
        "pull_in": [theta.tolist(), u.tolist(), V.tolist(), res.tolist()],
        "sigma": sigma.tolist(), "lam": lam.tolist(),
        "chart_replicated": bool(chart.sigma.is_fully_replicated), "shares": shares,
    }), flush=True)
    jax.distributed.shutdown()
""")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_two(env, timeout=240, meanwhile=lambda: None):
    """Run the two workers; ``meanwhile()`` runs in this process while they start and
    compute (the single-process reference: the three processes overlap). Returns the
    workers' JSON and what ``meanwhile`` returned."""
    port = _free_port()
    grids = json.dumps([_ALPHAS.tolist(), _BETAS.tolist(), _KS.tolist(), _GAMMAS.tolist(),
                        _NU])
    procs = [subprocess.Popen([sys.executable, "-c", _WORKER, str(i), str(port), grids],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for i in range(2)]
    outs = []
    try:
        ref = meanwhile()
        for p in procs:
            outs.append(p.communicate(timeout=timeout))
    finally:
        for p in procs:  # a hung or failed peer must not outlive the test
            if p.poll() is None:
                p.kill()
                p.communicate()
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-3000:]
    return [json.loads(out.strip().splitlines()[-1]) for out, _ in outs], ref


def _reference():
    from jaxshape.crane import stability_chart
    from jaxshape.mirror import MirrorParams, pull_in_map

    ref = [np.asarray(x) for x in pull_in_map(MirrorParams.table_6_1(), _ALPHAS, _BETAS)]
    return ref, stability_chart(_NU, _KS, _GAMMAS)


def test_two_processes_share_pull_in_map_and_stability_chart(jax_cache_env):
    env = dict(jax_cache_env, XLA_FLAGS="")  # one CPU device per process
    env.pop("JAX_COORDINATOR_ADDRESS", None)
    workers, (ref, chart) = _run_two(env, meanwhile=_reference)
    assert sorted(w["pid"] for w in workers) == [0, 1]
    for w in workers:
        assert (w["processes"], w["devices"], w["local"]) == (2, 2, 1)
        got = [np.asarray(x, dtype=float) for x in w["pull_in"]]
        for g, r in zip(got[:3], ref[:3]):  # theta_p, u_p, V_p: NaN where invalid
            np.testing.assert_allclose(g, r, rtol=1e-12, atol=0)
        np.testing.assert_array_equal(got[3], ref[3])  # result codes
        assert np.isfinite(got[2]).sum() == 12 and np.isnan(got[2]).sum() == 3
        np.testing.assert_allclose(w["sigma"], np.asarray(chart.sigma), rtol=0, atol=1e-12)
        np.testing.assert_allclose(w["lam"], np.asarray(chart.lam), rtol=0, atol=1e-12)
        assert w["chart_replicated"]  # every process can read the whole chart
    # Each process computed its own half of the batch and only that. Pull-in map: 15
    # points padded to 16 (the pad lane repeats point 0), 8 per process, in order.
    v_ref = np.append(ref[2].ravel(), ref[2].ravel()[0])
    z_ref = np.asarray(chart.sigma).ravel() + 1j * np.asarray(chart.lam).ravel()
    for w in workers:
        half = w["pid"]
        (start, stop, v), = w["shares"]["pull_in"]
        assert (start, stop) == (8 * half, 8 * half + 8)
        ok = np.isfinite(v_ref[start:stop])  # invalid electrodes are masked only afterwards
        assert ok.sum() >= 5
        np.testing.assert_allclose(np.asarray(v, dtype=float)[ok], v_ref[start:stop][ok],
                                   rtol=1e-12)
        # Chart: 4 x 3 = 12 roots, 6 per process (the traced sweep inside its jit).
        (re, im), = w["shares"]["chart"]
        np.testing.assert_allclose(np.asarray(re) + 1j * np.asarray(im),
                                   z_ref[6 * half:6 * half + 6], rtol=0, atol=1e-12)
