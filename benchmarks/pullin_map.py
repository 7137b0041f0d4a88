"""Benchmark: a 100 x 100 (alpha, beta) exact pull-in map (Figs. 6.2-6.3).

jaxshape: one jit + vmap call of the extended fold system (Newton, optimistix).
Baseline: the same equations ((6.8) with (5.11) and det J = 0) solved point by point with
scipy.optimize.root (hybr, finite-difference Jacobians), from the same kind of initial
guess (a coarse scan along the equilibrium branch), on a subsample of the grid; scipy's
time is scaled per point. The largest difference between the two maps on the subsample is
printed. Target: >= 300x per point after compile.
"""

import argparse
import json
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
import scipy.optimize  # noqa: E402

from jaxshape.mirror import MirrorParams, pull_in_map  # noqa: E402

TARGET = 300.0


def _scipy_point(alpha, beta, kappa, g_n, vref):
    """(theta_p, u_p, V_p) of one electrode by scipy (same nondimensional equations)."""

    def cgrad(th, u):
        A, B = 1 - u - alpha * th, 1 - u - beta * th
        if abs(th) < 1e-8:
            return (beta**2 - alpha**2) / (2 * (1 - u) ** 2), (beta - alpha) / (1 - u) ** 2
        c_th = (beta * th / B - alpha * th / A + np.log(B / A)) / th**2
        c_u = (1 / B - 1 / A) / th
        return c_th, c_u

    def res(th, u, nu):
        c_th, c_u = cgrad(th, u)
        return np.array([nu * c_th - th, nu * c_u / kappa + g_n - u])

    def full(z):
        th, u, nu = z
        e = 1e-7
        J = np.column_stack([(res(th + e, u, nu) - res(th - e, u, nu)) / (2 * e),
                             (res(th, u + e, nu) - res(th, u - e, nu)) / (2 * e)])
        return np.concatenate([res(th, u, nu), [np.linalg.det(J)]])

    # initial guess: coarse scan along the branch r = beta theta / (1 - u)
    best = None
    for r in np.linspace(0.02, 0.98, 48):
        u = g_n
        for _ in range(40):
            th = r * (1 - u) / beta
            c_th, c_u = cgrad(th, u)
            u = th * c_u / (kappa * c_th) + g_n
        th = r * (1 - u) / beta
        nu = th / cgrad(th, u)[0]
        if best is None or nu > best[2]:
            best = (th, u, nu)
    sol = scipy.optimize.root(full, best, method="hybr", tol=1e-12)
    th, u, nu = sol.x
    return th, u, vref * np.sqrt(nu)


def main(quick: bool = False) -> dict:
    p = MirrorParams.table_6_1()
    n = 30 if quick else 100
    alphas = np.linspace(0.0, 0.5, n)
    betas = np.linspace(0.55, 1.0, n)

    t0 = time.perf_counter()
    th, u, v, res = pull_in_map(p, alphas, betas)
    v.block_until_ready()
    first = time.perf_counter() - t0
    reps = 3
    t0 = time.perf_counter()
    for _ in range(reps):
        th, u, v, res = pull_in_map(p, alphas, betas)
        v.block_until_ready()
    jax_s = (time.perf_counter() - t0) / reps
    compile_s = first - jax_s
    npts = n * n

    rng = np.random.default_rng(0)
    m = 40 if quick else 200
    idx = rng.choice(npts, size=m, replace=False)
    kappa, g_n, vref = float(p.kappa), float(p.gravity_load), float(p.voltage_scale)
    A, B = np.meshgrid(alphas, betas, indexing="ij")
    t0 = time.perf_counter()
    ref = np.array([_scipy_point(A.flat[k], B.flat[k], kappa, g_n, vref) for k in idx])
    scipy_s = (time.perf_counter() - t0) / m * npts
    ours = np.stack([np.asarray(th).ravel()[idx], np.asarray(u).ravel()[idx],
                     np.asarray(v).ravel()[idx]], axis=1)
    maxdiff = np.max(np.abs(ours - ref) / np.abs(ref), axis=0)
    speedup = scipy_s / jax_s
    print(f"grid {n}x{n} = {npts} points")
    print(f"jaxshape (jit+vmap, after compile): {jax_s:.3f} s  -> {npts / jax_s:,.0f} points/s")
    print(f"jaxshape compile (first call minus steady): {compile_s:.2f} s")
    print(f"scipy.optimize.root loop: {scipy_s / npts * 1e3:.2f} ms/point on {m} points "
          f"-> {npts / scipy_s:,.0f} points/s (scaled to the grid: {scipy_s:.1f} s)")
    print(f"speed-up per point: {speedup:.0f}x (target >= {TARGET:.0f}x)")
    print(f"largest relative difference (theta_p, u_p, V_p): "
          f"{maxdiff[0]:.1e}, {maxdiff[1]:.1e}, {maxdiff[2]:.1e}")
    load = os.getloadavg()[0]
    print(f"load average (1 min) at the end: {load:.2f} (shared machine: timings are noisy)")
    return {"benchmark": "pullin_map", "jaxshape_s": jax_s, "baseline_s": scipy_s,
            "speedup": speedup, "compile_s": compile_s, "target": TARGET,
            "points": npts, "max_rel_diff": float(np.max(maxdiff)), "load_avg": load}


if __name__ == "__main__":
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    out = main(ap.parse_args().quick)
    print(json.dumps(out))
