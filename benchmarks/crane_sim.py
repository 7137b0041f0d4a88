"""Benchmark: simulating the four-bar DAE crane model (issue 6).

1. Single: a 50 m bang-coast-bang transfer (0.5 m/s^2, 3 m/s, L = 17.5 m, 30 s) on the full
   DAE `FourBar()` (default: acceleration-level saddle-point solve per evaluation by
   block elimination with the diagonal mass matrix and a `lineax` solve of the 2x2 Schur
   complement, constraint terms in closed form; Baumgarte terms). jaxshape:
   `crane.simulate` (diffrax Dopri8, adaptive, piecewise between switching times), under
   `jax.jit`, after compile (the un-jitted call,
   with its Python-side argument handling, is reported beside it). Baseline: scipy
   `solve_ivp(method="DOP853")` at the same rtol = atol on the same equations (the very
   `FourBar().rhs`, jitted, called from scipy), also integrated piecewise between the
   switching times (scipy's best case), same time span.
2. Batch: 256 cable lengths 15-35 m by one vmapped `simulate` vs the scipy loop (timed on a
   subsample of the loop, scaled per solve). diffrax under vmap steps all lanes together
   until the slowest is done: the lanes' step counts are reported (max / mean = the
   wasted fraction). `FourBar(saddle_point="lu")` (the whole 5x5 system by lineax LU, the
   former default) is reported beside it, single and batched.
3. Gradient: `jax.value_and_grad` of the final sway with respect to the first switching
   time over the forward cost. The reported (target) number is the library's DEFAULT path
   for `jax.grad` of a `simulate` output: with few perturbed inputs (here the 4 switching
   times of the profile, at most `FORWARD_SENSITIVITY_MAX_INPUTS`) the VJP is assembled
   from forward sensitivities (`diffrax.ForwardMode`, tangents vmapped, primal once).
   Beside it: diffrax's checkpointed reverse mode forced explicitly
   (``adjoint=RecursiveCheckpointAdjoint(checkpoints=max_steps)``, which the default falls
   back to for many perturbed inputs) and `jax.jacfwd` with ``adjoint=ForwardMode()``.

Targets: >= 10x single, >= 100x batched, gradient <= 4x forward. Timings are minima of
repeated runs (shared machine; forward and gradient timed interleaved); compile time is
reported separately.
"""

import argparse
import json
import logging
import os
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax  # noqa: E402

jax.config.update("jax_enable_x64", True)

import diffrax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import scipy.integrate  # noqa: E402

from jaxshape.crane import CraneParams, FourBar, PiecewiseConstantAcceleration, simulate  # noqa: E402,E501
from jaxshape.crane import FORWARD_SENSITIVITY_MAX_INPUTS  # noqa: E402

P = CraneParams.full_scale()
MODEL = FourBar()
LU = FourBar(saddle_point="lu")  # same equations, the whole 5x5 system by lineax LU
TOL = 1e-8
MAX_STEPS = 4096
T_END = 30.0
SWITCH = (0.0, 6.0, 16.0 + 2.0 / 3.0, 22.0 + 2.0 / 3.0)
LEVELS = (0.5, 0.0, -0.5, 0.0)


def _trolley(t1=SWITCH[1]):
    ts = jnp.stack([SWITCH[0], t1, SWITCH[2], SWITCH[3]])
    return PiecewiseConstantAcceleration(ts, jnp.asarray(LEVELS))


def _jax_solve(L, t1=SWITCH[1], adjoint=None, model=MODEL):
    return simulate(model, P, _trolley(t1), L, (0.0, T_END), rtol=TOL, atol=TOL,
                    check_limits=False, adjoint=adjoint, max_steps=MAX_STEPS)


def _jax_final(L, t1=SWITCH[1], adjoint=None, model=MODEL):
    return _jax_solve(L, t1, adjoint, model).ys[-1]


_rhs = jax.jit(lambda y, a, L: MODEL.rhs(y, a, L, 0.0, 0.0, P))


def _scipy_final(L):
    y = np.asarray(MODEL.initial_state(P, L))
    bounds = list(SWITCH[1:]) + [T_END]
    starts = [SWITCH[0]] + list(SWITCH[1:])
    nfev = 0
    for t0, t1, a in zip(starts, bounds, LEVELS):
        if t1 <= t0:
            continue
        sol = scipy.integrate.solve_ivp(lambda t, y_, a=a: np.asarray(_rhs(y_, a, L)),
                                        (t0, t1), y, method="DOP853", rtol=TOL, atol=TOL)
        y = sol.y[:, -1]
        nfev += sol.nfev
    return y, nfev


CPU = {}  # minimum process CPU time per timed label (less sensitive to a loaded machine)


def _interleaved(fns, repeat, labels=None):
    """Minimum wall time of each fn, timed round-robin (load changes hit all alike); the
    minimum process CPU time is kept in CPU[label]."""
    for f in fns:
        jax.block_until_ready(f())
    out = [[] for _ in fns]
    cpu = [[] for _ in fns]
    for _ in range(repeat):
        for i, f in enumerate(fns):
            c0, t0 = time.process_time(), time.perf_counter()
            jax.block_until_ready(f())
            out[i].append(time.perf_counter() - t0)
            cpu[i].append(time.process_time() - c0)
    for lab, c in zip(labels or [], cpu):
        CPU[lab] = float(np.min(c))
    return [float(np.min(o)) for o in out]


def main(quick: bool = False) -> dict:
    # jitcdde (delay_feedback benchmark, same `jaxshape bench` process) lowers the root
    # logging level to DEBUG; keep JAX's compile logs quiet here.
    logging.getLogger("jax").setLevel(logging.WARNING)
    n_batch = 64 if quick else 256
    n_loop = 4 if quick else 16
    repeat = 3 if quick else 7
    fast_repeat = 5 if quick else 40  # millisecond-scale solves: many repeats (shared machine)
    L0 = 17.5

    # ---- single
    single = jax.jit(_jax_final)
    t0 = time.perf_counter()
    y_jax = jax.block_until_ready(single(L0))
    compile_single = time.perf_counter() - t0
    steps_single = int(_jax_solve(L0).num_steps)
    # the same through the un-jitted Python entry point (profile checks skipped, argument
    # conversion and dispatch included)
    jax.block_until_ready(_jax_final(L0))
    single_lu = jax.jit(lambda L: _jax_final(L, model=LU))
    y_sp, nfev = _scipy_final(L0)  # also warms the jitted rhs
    jax_single, jax_single_python, jax_single_lu, scipy_single = _interleaved(
        [lambda: single(L0), lambda: _jax_final(L0), lambda: single_lu(L0),
         lambda: _scipy_final(L0)[0]], fast_repeat // 2,
        ["single", "single_python", "single_lu", "scipy_single"])
    err = float(np.max(np.abs(np.asarray(y_jax) - y_sp)))

    # ---- batch
    Ls = jnp.linspace(15.0, 35.0, n_batch)
    batched = jax.jit(jax.vmap(_jax_final))
    t0 = time.perf_counter()
    jax.block_until_ready(batched(Ls))
    compile_batch = time.perf_counter() - t0
    lane_steps = np.asarray(jax.jit(jax.vmap(lambda L: _jax_solve(L).num_steps))(Ls))
    batched_lu = jax.jit(jax.vmap(lambda L: _jax_final(L, model=LU)))
    jax_batch, jax_batch_lu = _interleaved([lambda: batched(Ls), lambda: batched_lu(Ls)],
                                           max(2, repeat // 2), ["batch", "batch_lu"])
    # where the batch time goes: the vmapped vector field alone (1000 evaluations of all
    # lanes in a fori_loop) times the evaluations the solve makes (Dopri8: 13 per step,
    # 14 after a jump; all lanes step until the slowest is done)
    Y = jax.vmap(lambda L: MODEL.initial_state(P, L))(Ls)
    rhs_loop = jax.jit(lambda Y: jax.lax.fori_loop(0, 1000, lambda i, Y: Y + 1e-9 * jax.vmap(
        lambda y, L: MODEL.rhs(y, 0.3, L, 0.0, 0.0, P))(Y, Ls), Y))
    (rhs_1000,) = _interleaved([lambda: rhs_loop(Y)], repeat)
    rhs_eval = rhs_1000 / 1000
    rhs_share = rhs_eval * 13 * int(lane_steps.max()) / jax_batch
    idx = np.linspace(0, n_batch - 1, n_loop).astype(int)
    t0 = time.perf_counter()
    for i in idx:
        _scipy_final(float(Ls[i]))
    scipy_batch = (time.perf_counter() - t0) / n_loop * n_batch

    # ---- gradient
    fwd = jax.jit(lambda t1: _jax_final(L0, t1)[0])
    vg = jax.jit(jax.value_and_grad(lambda t1: _jax_final(L0, t1)[0]))
    rev = diffrax.RecursiveCheckpointAdjoint(checkpoints=MAX_STEPS)
    vg_rev = jax.jit(jax.value_and_grad(lambda t1: _jax_final(L0, t1, rev)[0]))
    jf = jax.jit(jax.jacfwd(lambda t1: _jax_final(L0, t1, diffrax.ForwardMode())[0]))
    t0 = time.perf_counter()
    jax.block_until_ready((fwd(6.0), vg(6.0)))
    compile_grad = time.perf_counter() - t0
    jax.block_until_ready((vg_rev(6.0), jf(6.0)))
    t_fwd, t_vg, t_rev, t_jf = _interleaved(
        [lambda: fwd(6.0), lambda: vg(6.0), lambda: vg_rev(6.0), lambda: jf(6.0)], fast_repeat,
        ["fwd", "vg", "vg_rev", "jf"])
    g_default, g_rev, g_jf = float(vg(6.0)[1]), float(vg_rev(6.0)[1]), float(jf(6.0))
    h = 1e-4
    g_fd = float((fwd(6.0 + h) - fwd(6.0 - h)) / (2 * h))

    sp_single, sp_batch, ratio = scipy_single / jax_single, scipy_batch / jax_batch, t_vg / t_fwd
    cases = [
        dict(case="single", jaxshape_s=jax_single, baseline_s=scipy_single, speedup=sp_single,
             target=10.0, compile_s=compile_single),
        dict(case="batched", jaxshape_s=jax_batch, baseline_s=scipy_batch, speedup=sp_batch,
             target=100.0, compile_s=compile_batch),
        dict(case="gradient", jaxshape_s=t_vg, baseline_s=t_fwd, speedup=ratio, target=4.0,
             lower_is_better=True, compile_s=compile_grad),
        dict(case="single-lu (info)", jaxshape_s=jax_single_lu, baseline_s=scipy_single,
             speedup=scipy_single / jax_single_lu, target=None),
        dict(case="batched-lu (info)", jaxshape_s=jax_batch_lu, baseline_s=scipy_batch,
             speedup=scipy_batch / jax_batch_lu, target=None),
        dict(case="gradient-reverse (info)", jaxshape_s=t_rev, baseline_s=t_fwd,
             speedup=t_rev / t_fwd, target=None, lower_is_better=True),
        dict(case="gradient-jacfwd (info)", jaxshape_s=t_jf, baseline_s=t_fwd,
             speedup=t_jf / t_fwd, target=None, lower_is_better=True),
    ]
    res = dict(
        single=dict(jaxshape_s=jax_single, jaxshape_unjitted_call_s=jax_single_python,
                    scipy_s=scipy_single, speedup=sp_single, scipy_nfev=nfev,
                    jaxshape_steps=steps_single, max_state_difference=err,
                    lu_s=jax_single_lu, speedup_lu=scipy_single / jax_single_lu),
        batch=dict(n=n_batch, jaxshape_s=jax_batch, scipy_s=scipy_batch,
                   scipy_timed_solves=n_loop, speedup=sp_batch,
                   lane_steps_min=int(lane_steps.min()), lane_steps_max=int(lane_steps.max()),
                   lane_steps_mean=float(lane_steps.mean()),
                   lu_s=jax_batch_lu, speedup_lu=scipy_batch / jax_batch_lu,
                   vmapped_rhs_eval_s=rhs_eval, rhs_fraction_estimate=rhs_share),
        gradient=dict(forward_s=t_fwd, value_and_grad_default_s=t_vg, ratio=ratio,
                      default_path=(f"forward sensitivities (<= {FORWARD_SENSITIVITY_MAX_INPUTS}"
                                    " perturbed inputs; here 4)"),
                      value_and_grad_reverse_s=t_rev, reverse_ratio=t_rev / t_fwd,
                      jacfwd_forward_mode_s=t_jf, jacfwd_ratio=t_jf / t_fwd,
                      grad_default=g_default, grad_reverse=g_rev, grad_jacfwd=g_jf,
                      grad_central_fd=g_fd),
        compile_s=dict(single=compile_single, batch=compile_batch, gradient=compile_grad),
        cpu_s=dict(CPU),
    )
    print(f"single 50 m transfer (FourBar DAE, rtol=atol={TOL:g}): jaxshape "
          f"{jax_single * 1e3:.2f} ms ({steps_single} steps), scipy DOP853 "
          f"{scipy_single * 1e3:.1f} ms ({nfev} rhs evals) -> {sp_single:.1f}x; |state diff| "
          f"{err:.1e}; un-jitted simulate() call {jax_single_python * 1e3:.2f} ms "
          f"({scipy_single / jax_single_python:.1f}x)")
    print(f"batch of {n_batch} cable lengths: jaxshape {jax_batch * 1e3:.1f} ms, scipy loop "
          f"{scipy_batch:.2f} s (from {n_loop} timed solves) -> {sp_batch:.0f}x; lane steps "
          f"{lane_steps.min()}-{lane_steps.max()} (mean {lane_steps.mean():.0f}: "
          f"{lane_steps.max() / lane_steps.mean():.2f}x the mean work); vmapped vector field "
          f"{rhs_eval * 1e6:.1f} us per evaluation of all lanes -> ~{rhs_share:.0%} of the batch "
          "time (13 per step x max lane steps), the rest diffrax's per-stage/step work")
    print(f"FourBar(saddle_point='lu') (same equations, 5x5 lineax LU): single "
          f"{jax_single_lu * 1e3:.2f} ms ({scipy_single / jax_single_lu:.1f}x), batch "
          f"{jax_batch_lu * 1e3:.1f} ms ({scipy_batch / jax_batch_lu:.0f}x)")
    print(f"gradient wrt switching time: forward {t_fwd * 1e3:.2f} ms; value_and_grad "
          f"(default path: forward sensitivities) {t_vg * 1e3:.2f} ms ({ratio:.2f}x); "
          f"checkpointed reverse mode {t_rev * 1e3:.2f} ms ({t_rev / t_fwd:.2f}x); jacfwd "
          f"ForwardMode {t_jf * 1e3:.2f} ms ({t_jf / t_fwd:.2f}x); dsway/dt1 default "
          f"{g_default:.10f}, reverse {g_rev:.10f}, jacfwd {g_jf:.10f}, central FD {g_fd:.10f}")
    print(f"process CPU time minima (less load-sensitive): single {CPU['single'] * 1e3:.2f} ms, "
          f"scipy {CPU['scipy_single'] * 1e3:.1f} ms ({CPU['scipy_single'] / CPU['single']:.1f}x); "
          f"gradient: forward {CPU['fwd'] * 1e3:.2f} ms, value_and_grad {CPU['vg'] * 1e3:.2f} ms "
          f"({CPU['vg'] / CPU['fwd']:.2f}x), reverse {CPU['vg_rev'] / CPU['fwd']:.2f}x, "
          f"jacfwd {CPU['jf'] / CPU['fwd']:.2f}x")
    print(f"compile: single {compile_single:.1f} s, batch {compile_batch:.1f} s, "
          f"gradient (fwd+value_and_grad) {compile_grad:.1f} s")
    res["summary"] = {
        "benchmark": "crane_sim",
        "jaxshape_s": jax_single,
        "baseline_s": scipy_single,
        "speedup": sp_single,
        "compile_s": compile_single,
        "target": 10.0,
    }
    res["cases"] = cases
    return res


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    out = main(quick=ap.parse_args().quick)
    print(json.dumps(out["summary"]))
