"""Benchmark: how every kind of sweep scales with its size, and bounded memory (issue 9).

One scaling curve (wall time after compile vs number of points N) per vmapped sweep of
jaxshape, each through `jaxshape.numerics._sweep`:

- exact pull-in map (Figs. 6.2-6.3), `mirror.pull_in_map(..., chunk=4096)`;
- delayed-feedback stability chart (Fig. 3.7), `crane.stability_chart`;
- eigen sweep, lumped natural frequencies vs voltage (Fig. 7.9), `mirror.frequency_sweep`;
- robust-shaper samples: residual sway of one double-step transfer over (cable-length
  error, radius of gyration) samples on the four-bar DAE (Section 3.3);
- frequency-response grid: steady amplitude of the lumped mirror by long-time
  integration (Fig. 8.1), `mirror.steady_state_amplitudes`.

N runs from 10 up to 10^6 for the cheap per-point solves (10^5 for pull-in and eigen
sweeps unless ``--full``); the sweeps whose points are whole time integrations stop at 10^3
(robust samples 10^4 with ``--full``): at ~2-40 ms per point, 10^6 of them is hours on a
2-core CPU and belongs on a device mesh (``mesh=``). The baseline for
the headline ratio is a Python loop of single exact pull-in solves (scaled per point).

Peak resident memory: a 1000 x 1000 pull-in map (``--full``; 316 x 316 otherwise) and a
100 x 100 one each run in a FRESH subprocess with ``chunk=4096``, and the children's peak
RSS is compared: with chunking the 100x larger map needs about the same memory.
Writes ``results/sweep_scaling.png``.
"""

import argparse
import json
import os
import resource
import subprocess
import sys
import textwrap
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxshape.mirror import MirrorParams, exact_pull_in  # noqa: E402

CHUNK = 4096


def _timed(run, n):
    t0 = time.perf_counter()
    run(n)
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    run(n)
    return time.perf_counter() - t0, first


# ------------------------------------------------------------------- the sweeps
def _pull_in(n):
    from jaxshape.mirror import pull_in_map

    p = MirrorParams.table_6_1()
    side = max(int(round(np.sqrt(n))), 1)
    al = np.linspace(0.0, 0.5, side)
    be = np.linspace(0.55, 1.0, max(n // side, 1))
    np.asarray(pull_in_map(p, al, be, chunk=min(CHUNK, al.size * be.size))[2])


def _chart(n):
    from jaxshape.crane import stability_chart

    side = max(int(round(np.sqrt(n))), 1)
    K = np.linspace(0.01, 0.8, side)
    g = np.linspace(0.01, 1.0, max(n // side, 1))
    np.asarray(stability_chart(0.0033, K, g, chunk=min(CHUNK * 16, n)).sigma)


def _eigen(n):
    from jaxshape.mirror import LumpedMirror, frequency_sweep

    v = np.linspace(0.0, 17.0, n)
    np.asarray(frequency_sweep(LumpedMirror(MirrorParams.table_6_1()), v,
                               chunk=min(CHUNK, n)).omega)


_ROBUST = {}


def _robust(n):
    from jaxshape.crane import CraneParams, DoubleStep, HoistPlan, TrolleyLimits
    from jaxshape.crane import residual_rms
    from jaxshape.numerics import sweep

    if not _ROBUST:
        p = CraneParams.full_scale()
        plan = HoistPlan.move(p, 35.0, 20.0)
        cmd = DoubleStep().command(p, 50.0, plan, TrolleyLimits.of(p))
        stop = float(cmd.end_time)

        def one(sample, args):
            dl, kbar = sample
            params, trolley, hoist = args
            q = eqx.tree_at(lambda c: c.radius_of_gyration, params, kbar)
            prof = hoist.profile  # the hoist plan with its cable lengths shifted by dl
            shifted = eqx.tree_at(lambda r: r.initial_position, prof,
                                  prof.initial_position + dl)
            return residual_rms(q, trolley, shifted, stop, 10.0)

        _ROBUST.update(fn=one, args=(jax.tree_util.tree_map(jnp.asarray, p), cmd.trolley,
                                     plan))
    rng = np.random.default_rng(0)
    batch = (jnp.asarray(rng.uniform(-1.0, 1.0, n)), jnp.asarray(rng.uniform(0.8, 1.2, n)))
    np.asarray(sweep(_ROBUST["fn"], batch, _ROBUST["args"], chunk=min(256, n)))


def _response(n):
    from jaxshape.mirror import LumpedMirror, steady_state_amplitudes

    om = np.linspace(0.0055, 0.0065, n)
    steady_state_amplitudes(LumpedMirror(MirrorParams.table_6_1(), 50.0), 15.0, 0.2, om,
                            n_periods=100, steps_per_period=64, chunk=min(512, n))


SWEEPS = {
    "pull-in map": (_pull_in, 5, 6, "points (alpha, beta)"),
    "stability chart": (_chart, 6, 6, "points (K, gamma)"),
    "eigen sweep (lumped)": (_eigen, 5, 6, "voltages"),
    "robust shaper samples": (_robust, 3, 4, "parameter samples (four-bar DAE runs)"),
    "frequency response": (_response, 3, 3, "excitation frequencies (100 periods each)"),
}


# -------------------------------------------------------------------- peak RSS
_RSS_CHILD = textwrap.dedent("""
    import json, resource, sys, time
    import jax
    jax.config.update("jax_enable_x64", True)
    import numpy as np
    from jaxshape.mirror import MirrorParams, pull_in_map
    side = int(sys.argv[1])
    t0 = time.perf_counter()
    out = pull_in_map(MirrorParams.table_6_1(), np.linspace(0.0, 0.5, side),
                      np.linspace(0.55, 1.0, side), chunk=4096, progress=side >= 700)
    ok = int(np.sum(np.asarray(out[3]) == 0))
    print(json.dumps({"side": side, "seconds": time.perf_counter() - t0, "converged": ok,
                      "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
""")


def _rss(side: int) -> dict:
    r = subprocess.run([sys.executable, "-c", _RSS_CHILD, str(side)], capture_output=True,
                       text=True, env=dict(os.environ, JAX_PLATFORMS="cpu"))
    if r.returncode != 0:
        raise RuntimeError(r.stderr[-2000:])
    return json.loads(r.stdout.strip().splitlines()[-1])


def main(quick: bool = False, full: bool = False) -> dict:
    results = {}
    for name, (run, top, top_full, what) in SWEEPS.items():
        top = min(top, 3 if quick else top)
        if full:
            top = top_full
        sizes = [10**k for k in range(1, top + 1)]
        rows = []
        for n in sizes:
            dt, first = _timed(run, n)
            rows.append(dict(points=n, seconds=dt, first_call_s=first,
                             per_point_us=dt / n * 1e6))
            print(f"{name:24s} N = {n:>8d}: {dt:9.3f} s after compile "
                  f"({dt / n * 1e6:9.2f} us/point; first call {first:.1f} s)", flush=True)
        results[name] = dict(rows=rows, what=what)

    # Baseline for the headline ratio: a Python loop of single pull-in solves.
    p = MirrorParams.table_6_1()
    exact_pull_in(eqx.tree_at(lambda q: q.alpha, p, 0.01)).voltage.block_until_ready()
    m = 20
    t0 = time.perf_counter()
    for a in np.linspace(0.0, 0.5, m):
        exact_pull_in(eqx.tree_at(lambda q: q.alpha, p, float(a))).voltage.block_until_ready()
    loop_per_point = (time.perf_counter() - t0) / m
    big = results["pull-in map"]["rows"][-1]
    baseline_s = loop_per_point * big["points"]
    speedup = baseline_s / big["seconds"]
    print(f"Python loop of exact_pull_in: {loop_per_point * 1e3:.2f} ms/point; the "
          f"{big['points']}-point map is {speedup:.0f}x faster per point")

    big_side = 1000 if full else (100 if quick else 316)
    rss = [_rss(s) for s in (30, big_side)]
    for r in rss:
        print(f"fresh process, {r['side']}x{r['side']} pull-in map (chunk {CHUNK}): "
              f"{r['seconds']:.1f} s incl. compile, peak RSS {r['peak_rss_mb']:.0f} MB, "
              f"{r['converged']}/{r['side'] ** 2} converged", flush=True)

    from jaxshape.report import figure_style

    plt = figure_style()
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    for name, res in results.items():
        n = np.array([r["points"] for r in res["rows"]])
        t = np.array([r["seconds"] for r in res["rows"]])
        axes[0].loglog(n, t, "o-", label=name)
        axes[1].loglog(n, t / n * 1e6, "o-", label=f"{name}: {res['what']}")
    nn = np.logspace(1, 6, 10)
    axes[0].loglog(nn, loop_per_point * nn, "k--", label="Python loop of single pull-in solves")
    axes[0].set_xlabel("number of points N [-]")
    axes[0].set_ylabel("wall time after compile [s]")
    axes[0].set_title("Sweep time vs size (linear once per-call overhead is amortised)")
    axes[1].set_xlabel("number of points N [-]")
    axes[1].set_ylabel("time per point [us]")
    axes[1].set_title(f"Cost per point; peak RSS {rss[0]['peak_rss_mb']:.0f} MB "
                      f"({rss[0]['side']}^2) vs {rss[1]['peak_rss_mb']:.0f} MB "
                      f"({rss[1]['side']}^2 points)", fontsize=9)
    for ax in axes:
        ax.grid(True, which="both", alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[1].legend(fontsize=7)
    out_dir = Path("results")
    out_dir.mkdir(exist_ok=True)
    fig.savefig(out_dir / "sweep_scaling.png", dpi=130, bbox_inches="tight")
    plt.close(fig)
    return {"benchmark": "sweep_scaling", "jaxshape_s": big["seconds"],
            "baseline_s": baseline_s, "speedup": speedup, "compile_s":
            results["pull-in map"]["rows"][-1]["first_call_s"] - big["seconds"],
            "target": None, "sweeps": results, "peak_rss": rss,
            "resource_self_peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
            / 1024}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--full", action="store_true",
                    help="up to 10^6 points (the 1000 x 1000 map) and 10^4 integrations")
    a = ap.parse_args()
    res = main(a.quick, a.full)
    print(json.dumps({k: res[k] for k in ("benchmark", "jaxshape_s", "baseline_s", "speedup",
                                          "compile_s", "target")}))
