"""Benchmark: the delayed-feedback phase of the hybrid transfer (Fig. 3.8) and the sigma chart.

1. Single solve: the crane equation (2.15) (coefficients of `crane.frequency` at L = 16.5 m,
   full scale) closed by f = khat sin(phi(t - tau)) (K = 0.4, tau = 0.28 T): the trolley
   acceleration fddot = khat d^2/dt^2 sin(phi(t - tau)) carries the delayed sway ACCELERATION,
   a neutral delay equation. History: the residual free oscillation phi = A cos(omega_o t)
   (A = 1.27 m / 16.5 m), feedback on at t = 0, 30 s. jaxshape: `numerics.solve_delay`
   (delay-locked RK4). Baseline: jitcdde (adaptive Bogacki-Shampine with Hermite history,
   neutral terms through ``dy``; C code compiled once, gain a control parameter), with
   ``step_on_discontinuities``. Accuracy is matched: both are compared with a fine jaxshape
   reference (steps_per_delay = 512) and the jaxshape step is the coarsest whose error is
   below jitcdde's at rtol = atol = 1e-8.
2. Batch: 256 gains K in the first pocket, one vmapped jaxshape call vs 256 jitcdde runs.
3. A 500 x 500 chart of sigma (rightmost root of (3.11)) vs a per-point scipy.optimize.root
   loop over the same starting guesses (pendulum + neutral chain), timed on a subsample and
   scaled per point.

Targets: >= 1x jitcdde single, >= 20x batched, >= 100x for the chart (returned as ``cases``;
the top-level ratio is the single solve). Timings are the best of several runs for BOTH sides.
jitcdde (and a C compiler) is required: ``pip install jaxshape[bench]``; its C build runs in a
temporary directory with logging restored afterwards (`_isolated_build`).
"""

import argparse
import contextlib
import json
import logging
import math
import os
import tempfile
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.optimize  # noqa: E402

from jaxshape.crane import CraneParams, frequency_coefficients  # noqa: E402
from jaxshape.crane import stability_chart  # noqa: E402
from jaxshape.numerics import solve_delay  # noqa: E402

NU = 0.0033


def _problem():
    p = CraneParams.full_scale()
    fc = frequency_coefficients(p, 16.5)
    c = {k: float(getattr(fc, k)) for k in ("omega_o", "c1", "c2", "c3", "c4", "k3")}
    c["T"] = 2 * math.pi / c["omega_o"]
    c["tau"] = 0.28 * c["T"]
    c["A"] = 1.27 / 16.5
    return c


def _field(t, y, yd, dyd, args):
    w, c1, c2, c3, c4, k3, K = args
    khat = K * k3
    fdd = khat * (jnp.cos(yd[0]) * dyd[1] - jnp.sin(yd[0]) * yd[1] ** 2)
    xi = fdd / k3
    phi, v = y[0], y[1]
    acc = (-c1 * phi * v**2 - w**2 * phi + c2 * xi * phi**2 + c3 * phi**3 - c4 * xi) / (
        1 + c1 * phi**2)
    return jnp.stack([v, acc])


class _Hist(eqx.Module):
    A: jax.Array
    w: jax.Array

    def __call__(self, t):
        return jnp.stack([self.A * jnp.cos(self.w * t), -self.A * self.w * jnp.sin(self.w * t)])


UNROLL = 4  # lax.scan unrolling of the steps inside a delay interval (static)


def _ours(c, K, n_per, t_end):
    args = tuple(jnp.asarray(c[k]) for k in ("omega_o", "c1", "c2", "c3", "c4", "k3")) + (
        jnp.asarray(K),)
    n_int = int(math.ceil(t_end / c["tau"]))
    return solve_delay(_field, 0.0, None, _Hist(jnp.asarray(c["A"]), jnp.asarray(c["omega_o"])),
                       c["tau"], args, steps_per_delay=n_per, n_intervals=n_int, unroll=UNROLL)


@contextlib.contextmanager
def _isolated_build():
    """Build jitcdde's C extension in a temporary directory and restore logging afterwards.

    jitcdde compiles through setuptools, which reads ``pyproject.toml`` from the CURRENT
    directory (jaxshape's own, when run from the checkout: it then validates our project
    table) and lowers logging levels (DEBUG output in every benchmark that runs after it)."""
    manager = logging.Logger.manager
    names = [""] + list(manager.loggerDict)
    levels = {n: logging.getLogger(n).level for n in names}
    handlers = list(logging.getLogger().handlers)
    disable = logging.root.manager.disable
    cwd = os.getcwd()
    with tempfile.TemporaryDirectory(prefix="jaxshape-jitcdde-") as d:
        os.chdir(d)
        try:
            yield
        finally:
            os.chdir(cwd)
            for n in list(manager.loggerDict) + [""]:
                lg = logging.getLogger(n)
                lg.setLevel(levels.get(n, logging.NOTSET))
            root = logging.getLogger()
            for hd in list(root.handlers):
                if hd not in handlers:
                    root.removeHandler(hd)
            logging.disable(disable)


def _jitcdde_setup(c):
    with _isolated_build():
        return _jitcdde_build(c)


def _jitcdde_build(c):
    import symengine
    from jitcdde import dy, jitcdde, t, y

    K = symengine.Symbol("K")
    tau = c["tau"]
    khat = K * c["k3"]
    fdd = khat * (symengine.cos(y(0, t - tau)) * dy(1, t - tau)
                  - symengine.sin(y(0, t - tau)) * y(1, t - tau) ** 2)
    xi = fdd / c["k3"]
    phi, v = y(0), y(1)
    acc = (-c["c1"] * phi * v**2 - c["omega_o"] ** 2 * phi + c["c2"] * xi * phi**2
           + c["c3"] * phi**3 - c["c4"] * xi) / (1 + c["c1"] * phi**2)
    dde = jitcdde([v, acc], control_pars=[K], max_delay=tau, verbose=False)
    t0 = time.perf_counter()
    dde.compile_C(simplify=False, do_cse=False, verbose=False)
    return dde, time.perf_counter() - t0


def _jitcdde_run(dde, c, K, ts, tol):
    dde.purge_past()
    A, w = c["A"], c["omega_o"]
    # the same history as jaxshape's, as 201 Hermite anchors on [-tau, 0]
    for s in np.linspace(-c["tau"], 0.0, 201):
        dde.add_past_point(s, [A * math.cos(w * s), -A * w * math.sin(w * s)],
                           [-A * w * math.sin(w * s), -A * w * w * math.cos(w * s)])
    dde.set_integration_parameters(atol=tol, rtol=tol, first_step=1e-3, max_step=0.1)
    dde.set_parameters(K)
    dde.step_on_discontinuities()
    return np.array([dde.integrate(tt) for tt in ts])


def _start_guesses(K, gamma, nu, n_chain):
    """Starting guesses for the scipy baseline's root loop (numpy): the pendulum roots
    near +-i shifted to first order in K, and the neutral chain's asymptotes
    z_m = [ln|K| + i (2 pi m - arg(-1/K))] / (2 pi gamma), as the library starts from."""
    two_pi = 2.0 * math.pi
    pend = np.array([1.0j, 0.7j, 1.3j, 0.4j, 2.0j, 0.3, -0.3]) - nu
    pend[0] += -0.5j * K * np.exp(-two_pi * 1.0j * gamma)
    absk = max(abs(K), 1e-300)
    theta = math.pi if K > 0 else 0.0
    m = np.arange(1, n_chain + 1)
    gg = max(gamma, 1e-12)
    chain = (math.log(absk) + 1.0j * (two_pi * m - theta)) / (two_pi * gg)
    chain0 = math.log(absk) / (two_pi * gg) + 0.0j
    return np.concatenate([pend, chain, [chain0]])


def _scipy_point(K, g, nu, guesses):
    def F(x):
        z = x[0] + 1j * x[1]
        q = z * z + 2 * nu * z
        d = q + 1 + K * q * np.exp(-2 * np.pi * g * z)
        return [d.real, d.imag]

    best = -np.inf
    for z0 in guesses:
        r = scipy.optimize.root(F, [z0.real, z0.imag], method="hybr", tol=1e-12)
        if r.success and np.hypot(*F(r.x)) < 1e-9 * (1 + np.hypot(*r.x) ** 2):
            best = max(best, r.x[0])
    return best


def main(quick: bool = False) -> dict:
    c = _problem()
    t_end = 30.0
    out = {}
    try:
        import jitcdde  # noqa: F401
        have_jitc = True
    except ImportError:
        have_jitc = False

    # ---- 1. single solve, accuracy-matched
    ref = _ours(c, 0.4, 512, t_end)
    ts_chk = np.asarray(ref.ts[::512])  # the delay grid points
    ref_y = np.asarray(ref.ys[::512, 0])
    if have_jitc:
        dde, c_compile = _jitcdde_setup(c)
        yj = _jitcdde_run(dde, c, 0.4, ts_chk[1:], 1e-8)[:, 0]  # warm-up (module load)
        jitc_single = math.inf
        for _ in range(15):  # best of 15: the machine is shared
            t0 = time.perf_counter()
            yj = _jitcdde_run(dde, c, 0.4, ts_chk[1:], 1e-8)[:, 0]
            jitc_single = min(jitc_single, time.perf_counter() - t0)
        err_j = float(np.max(np.abs(yj - ref_y[1:])))
        baseline_name = "jitcdde"
    else:
        raise SystemExit("jitcdde is not installed: pip install jaxshape[bench]")
    n_per = 8
    while True:
        sol = _ours(c, 0.4, n_per, t_end)
        err_o = float(np.max(np.abs(np.asarray(sol.ys[::n_per, 0])[1:] - ref_y[1:])))
        if err_o <= err_j or n_per >= 256:
            break
        n_per *= 2
    # compile (first call at this n_per happened above), then time warm calls
    t0 = time.perf_counter()
    sol = _ours(c, 0.41, n_per, t_end)
    sol.ys.block_until_ready()
    ours_single = time.perf_counter() - t0
    for i in range(15):  # best of 15, as for the baseline
        t0 = time.perf_counter()
        _ours(c, 0.42 + 0.001 * i, n_per, t_end).ys.block_until_ready()
        ours_single = min(ours_single, time.perf_counter() - t0)
    print(f"single: jaxshape {ours_single * 1e3:.2f} ms (steps_per_delay {n_per}, err "
          f"{err_o:.2e}) vs {baseline_name} {jitc_single * 1e3:.2f} ms (err {err_j:.2e}); "
          f"jitcdde C compile {c_compile:.1f} s")

    # ---- 2. batch of gains
    nb = 64 if quick else 256
    Ks = jnp.linspace(0.05, 0.9, nb)
    args0 = tuple(jnp.asarray(c[k]) for k in ("omega_o", "c1", "c2", "c3", "c4", "k3"))
    n_int = int(math.ceil(t_end / c["tau"]))

    @jax.jit
    def batch(Ks):
        def one(K):
            s = solve_delay(_field, 0.0, None,
                            _Hist(jnp.asarray(c["A"]), jnp.asarray(c["omega_o"])), c["tau"],
                            args0 + (K,), steps_per_delay=n_per, n_intervals=n_int,
                            unroll=UNROLL, throw=False)
            return s.ys[::n_per, 0]
        return jax.vmap(one)(Ks)

    t0 = time.perf_counter()
    yb = batch(Ks).block_until_ready()
    compile_batch = time.perf_counter() - t0
    # best of REPEAT passes for BOTH sides (the machine is shared): each pass is the full
    # batch (256 vmapped solves / 256 jitcdde runs, same equations, history and tolerance)
    repeat = 3
    ours_batch = math.inf
    for r in range(repeat):
        t0 = time.perf_counter()
        yb = batch(Ks + 1e-12 * (r + 1)).block_until_ready()
        ours_batch = min(ours_batch, time.perf_counter() - t0)
    nj = nb if not quick else 16
    jitc_batch = math.inf
    for r in range(repeat):
        errs = []
        t0 = time.perf_counter()
        for i in range(nj):
            yj = _jitcdde_run(dde, c, float(Ks[i]), ts_chk[1:], 1e-8)[:, 0]
            errs.append(np.max(np.abs(yj - np.asarray(yb[i, 1:]))))
        jitc_batch = min(jitc_batch, (time.perf_counter() - t0) * nb / nj)
    print(f"batch of {nb} gains: jaxshape {ours_batch:.3f} s (compile {compile_batch:.1f} s) vs "
          f"jitcdde {jitc_batch:.3f} s ({'measured' if nj == nb else f'{nj} runs scaled'}; "
          f"best of {repeat} passes each); max |difference| {max(errs):.2e} rad")

    # ---- 3. sigma chart
    n = 100 if quick else 500
    K = np.linspace(0.002, 0.998, n)
    g = np.linspace(0.002, 0.55, n)
    t0 = time.perf_counter()
    ch = stability_chart(NU, K, g)
    ch.sigma.block_until_ready()
    compile_chart = time.perf_counter() - t0
    ours_chart = math.inf
    for r in range(2):  # best of 2 for both sides
        t0 = time.perf_counter()
        ch = stability_chart(NU, K + 1e-13 * (r + 1), g)
        ch.sigma.block_until_ready()
        ours_chart = min(ours_chart, time.perf_counter() - t0)
    rng = np.random.default_rng(0)
    m = 100 if quick else 400
    idx = rng.integers(0, n * n, size=m)
    sigma_np = np.asarray(ch.sigma)
    guess = [_start_guesses(K[int(k) % n], g[int(k) // n], NU, 12)
             for k in idx]  # the starting guesses, not timed
    scipy_chart = math.inf
    for r in range(2):
        t0 = time.perf_counter()
        diffs = []
        for k, gs in zip(idx, guess):
            ig, ik = divmod(int(k), n)
            s = _scipy_point(K[ik], g[ig], NU, gs)
            diffs.append(abs(s - sigma_np[ig, ik]))
        scipy_chart = min(scipy_chart, (time.perf_counter() - t0) / m * n * n)
    print(f"{n}x{n} chart: jaxshape {ours_chart:.2f} s (compile {compile_chart:.1f} s) vs "
          f"scipy root loop {scipy_chart:.1f} s (scaled from {m} points); "
          f"median |sigma difference| {np.median(diffs):.1e}, "
          f"points differing > 1e-6: {int(np.sum(np.array(diffs) > 1e-6))}")

    r1 = jitc_single / ours_single
    r2 = jitc_batch / ours_batch
    r3 = scipy_chart / ours_chart
    print(f"speedups: single {r1:.2f}x (target 1x), batch {r2:.1f}x (target 20x), "
          f"chart {r3:.0f}x (target 100x)")
    out = {"benchmark": "delay_feedback", "jaxshape_s": ours_single, "baseline_s": jitc_single,
           "speedup": r1, "compile_s": compile_batch + compile_chart, "target": 1.0,
           "cases": [
               {"case": "single", "jaxshape_s": ours_single, "baseline_s": jitc_single,
                "speedup": r1, "target": 1.0},
               {"case": f"batch{nb}", "jaxshape_s": ours_batch, "baseline_s": jitc_batch,
                "speedup": r2, "target": 20.0, "compile_s": compile_batch},
               {"case": f"chart{n}x{n}", "jaxshape_s": ours_chart, "baseline_s": scipy_chart,
                "speedup": r3, "target": 100.0, "compile_s": compile_chart},
           ],
           "batch_speedup": r2, "chart_speedup": r3, "single_error": err_o,
           "baseline_error": err_j, "steps_per_delay": n_per, "unroll": UNROLL,
           "load_average": os.getloadavg()}
    return out


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    res = main(quick=a.quick)
    keys = ("benchmark", "jaxshape_s", "baseline_s", "speedup", "compile_s", "target")
    print(json.dumps({k: res[k] for k in keys}))
