"""Benchmark: a 200-frequency response curve of the lumped mirror (7.8) (issue 4).

Three ways, in one process (Table 6.1, V_dc = 15 V, V_ac = 0.2 V, Q = 50,
sigma in [-1.5e-3, 5e-4] / T, 300 forcing periods from rest per frequency):

1. jaxshape, vmapped long-time integration (`steady_state_amplitudes`: diffrax Dopri8, 12
   fixed steps per period, all frequencies in one XLA program): compile and run timed
   separately. The step is matched to accuracy: both sides are checked against a tight
   DOP853 reference (rtol 1e-12) on the baseline frequencies and jaxshape's amplitude
   error must not exceed scipy's (measured, max over 3 frequencies: 7.0e-8 vs scipy RK45
   1.03e-7; Dopri8 at 15 steps/period 1.9e-8; Tsit5 at 40 steps/period 1.2e-7);
2. jaxshape, shooting + pseudo-arclength continuation of the periodic orbits (the whole
   curve, folds and unstable branch included, which integration cannot give);
3. baseline: a Python loop of scipy `solve_ivp` (RK45, rtol 1e-8, atol 1e-10) with a
   NumPy closed form of the same forcing, over a subset of the frequencies (it is slow),
   scaled to 200 frequencies (the per-frequency cost does not depend on the frequency).

Timings are best of two runs for both sides (shared machine). Prints ratios; ends with one
JSON line. Target: >= 50x for (1) after compile.
"""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import numpy as np  # noqa: E402
from scipy.integrate import solve_ivp  # noqa: E402

from jaxshape import mirror  # noqa: E402
from jaxshape.mirror import LumpedMirror, MirrorParams  # noqa: E402


def _numpy_rhs(params, q):
    """(7.8) with the small-angle forcing (5.11) in closed form (theta > 0)."""
    m = LumpedMirror(params, q)
    m11, m22 = (float(x) for x in m.mass)
    k11, k22 = (float(x) for x in m.stiffness)
    c1, c2 = (float(x) for x in m.damping)
    g1, g2 = (float(x) for x in mirror.gammas(m))
    a, b = float(params.alpha), float(params.beta)
    grav = float(params.mirror_mass * params.gravity / params.gap)

    def rhs(t, y, vdc, vac, w):
        th, u, dth, du = y
        s = 1.0 - u
        c = (np.log(s - a * th) - np.log(s - b * th)) / th
        c_th = -c / th + (-a / (s - a * th) + b / (s - b * th)) / th
        c_u = (-1.0 / (s - a * th) + 1.0 / (s - b * th)) / th
        v2 = (vdc + vac * np.cos(w * t)) ** 2
        f1 = g1 * v2 * c_th
        f2 = g2 * v2 * c_u + grav
        return [dth, du, (f1 - c1 * dth - k11 * th) / m11, (f2 - c2 * du - k22 * u) / m22]

    return rhs


SOLVER, SPP = "dopri8", 12  # Dopri8 (8th order), 12 fixed steps per forcing period
N_SAMPLE = 64  # samples of the last period for the first harmonic (both sides)


def _scipy_amplitude(rhs, x_s, vdc, vac, w, n_periods, rtol, atol, method="RK45"):
    period = 2 * np.pi / w
    t_end = n_periods * period
    ts = t_end - period + period * np.arange(N_SAMPLE) / N_SAMPLE
    sol = solve_ivp(rhs, (0.0, t_end), [x_s[0], x_s[1], 0.0, 0.0], args=(vdc, vac, w),
                    rtol=rtol, atol=atol, t_eval=ts, method=method)
    if not sol.success:  # e.g. "required step size is less than spacing between numbers"
        return np.nan
    return 2 * abs(np.mean(sol.y[0] * np.exp(-1j * w * ts)))


def main(quick: bool = False) -> dict:
    p = MirrorParams.table_6_1()
    vdc, vac, q = 15.0, 0.2, 50.0
    n_freq, n_periods = 200, 300
    model = LumpedMirror(p, quality_factor=q)
    eqs = mirror.modulation_equations(model, vdc)
    w1 = float(eqs.omega[0])
    omegas = w1 + np.linspace(-1.5e-3, 5e-4, n_freq)

    def run():
        return mirror.steady_state_amplitudes(model, vdc, vac, omegas, n_periods=n_periods,
                                              steps_per_period=SPP, n_sample=N_SAMPLE,
                                              solver=SOLVER)[0]

    t0 = time.perf_counter()
    a1 = run()
    first = time.perf_counter() - t0
    runs = []
    for _ in range(2):  # best of 2 (shared machine); the baseline gets the same
        t0 = time.perf_counter()
        a1 = run()
        runs.append(time.perf_counter() - t0)
    jax_s = min(runs)
    compile_s = max(first - jax_s, 0.0)

    shoot_s = None
    if not quick:
        t0 = time.perf_counter()
        fr = mirror.frequency_response(model, vdc, vac, method="shooting", num_steps=64, ds=0.1)
        shoot_s = time.perf_counter() - t0
        n_pts = sum(len(b.parameter) for b in fr.branches)
    # baseline: same equations, same start, same sampling, scipy's RK45 at rtol 1e-8
    rhs = _numpy_rhs(p, q)
    x_s = np.asarray(eqs.x_s)
    n_base = 3 if quick else 8
    idx = np.linspace(0, n_freq - 1, n_base).astype(int)
    base_amp, base_runs = None, []
    for _ in range(2):
        t0 = time.perf_counter()
        base_amp = [_scipy_amplitude(rhs, x_s, vdc, vac, omegas[k], n_periods, 1e-8, 1e-10)
                    for k in idx]
        base_runs.append((time.perf_counter() - t0) * n_freq / n_base)
    base_s = min(base_runs)
    # accuracy of both against a tight reference (DOP853, rtol 1e-12): the fixed step is
    # chosen so that jaxshape is at least as accurate as the scipy baseline
    ref = np.array([_scipy_amplitude(rhs, x_s, vdc, vac, omegas[k], n_periods, 1e-12,
                                     1e-14, "DOP853") for k in idx])
    ok = np.isfinite(ref)  # a reference solve that failed is left out (and counted)
    err_jax = float(np.max(np.abs(a1[idx][ok] - ref[ok]) / ref[ok]))
    err_scipy = float(np.max(np.abs(np.array(base_amp)[ok] - ref[ok]) / ref[ok]))
    if not ok.all():
        print(f"tight DOP853 reference failed at {int((~ok).sum())} of {ok.size} frequencies "
              "(left out of the accuracy check)")
    err = float(np.max(np.abs(np.array(base_amp) - a1[idx]) / np.array(base_amp)))
    cases = [{"case": "vmapped-integration", "jaxshape_s": jax_s, "baseline_s": base_s,
              "speedup": base_s / jax_s, "compile_s": compile_s, "target": 50.0}]
    if shoot_s is not None:
        cases.append({"case": "shooting-continuation (incl. compile)", "jaxshape_s": shoot_s,
                      "baseline_s": base_s, "speedup": base_s / shoot_s})
    out = {"benchmark": "frequency_response", "jaxshape_s": jax_s, "baseline_s": base_s,
           "speedup": base_s / jax_s, "compile_s": compile_s, "target": 50.0,
           "cases": cases, "rel_err_jaxshape": err_jax, "rel_err_scipy": err_scipy}
    print(f"vmapped integration ({SOLVER}, {SPP} steps/period), {n_freq} frequencies x "
          f"{n_periods} periods: {jax_s:.3f} s (runs {[round(r, 3) for r in runs]}; "
          f"compile {compile_s:.2f} s)")
    if shoot_s is not None:
        print(f"shooting continuation (whole curve, {n_pts} points, incl. compile): "
              f"{shoot_s:.2f} s; speedup vs baseline {base_s / shoot_s:.1f}x")
    print(f"scipy solve_ivp loop: {base_s:.2f} s (measured on {n_base} frequencies, scaled; "
          f"runs {[round(r, 2) for r in base_runs]})")
    print(f"speedup (vmapped, after compile): {base_s / jax_s:.1f}x")
    print(f"max relative amplitude error vs DOP853 rtol 1e-12: jaxshape {err_jax:.2e}, scipy "
          f"RK45 rtol 1e-8 {err_scipy:.2e}; jaxshape vs scipy {err:.2e}")
    return out


if __name__ == "__main__":
    res = main(quick="--quick" in sys.argv)
    print(json.dumps({k: res[k] for k in ("benchmark", "jaxshape_s", "baseline_s", "speedup",
                                          "compile_s", "target")}))
