"""Benchmark: shaper optimisation through the four-bar model (issue 7).

Cases (the `jaxshape bench` convention: one row each, with its own target):
1. "gradient": one Adam step's work (value + gradient of the residual-sway loss with respect
   to the DS switching intervals, reverse mode through the diffrax four-bar simulation) over
   one forward evaluation of the same loss. Target <= 4x (issue 6's gradient-cost target).
2. "lm-jacobian": one Levenberg-Marquardt iteration's derivative work (the forward-mode
   Jacobian of the sampled residual offsets, 4 tangents, `diffrax.ForwardMode`) over one
   forward evaluation. Same <= 4x target.
3. "robust-vmap": the residual over 256 parameter samples (cable length, kbar) as one
   vmapped jitted call vs a Python loop over the (jitted) single-sample function; target
   >= 1x (the summary row of the benchmark).

    python benchmarks/shaper_opt.py [--quick]

Prints compile times separately and ends with one JSON line.
"""

import json
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

import jaxshape.crane as sh  # noqa: E402
import diffrax  # noqa: E402

from jaxshape.crane import TwoStepDesign, residual_rms, robust_samples  # noqa: E402
from jaxshape.crane import simulate  # noqa: E402
from jaxshape.crane import FourBar  # noqa: E402
from jaxshape.crane import CraneParams  # noqa: E402


def _shifted(plan, dl):
    """The hoist profile of ``plan`` with every cable length shifted by dl [m]."""
    prof = plan.profile
    return eqx.tree_at(lambda r: r.initial_position, prof, prof.initial_position + dl)


def _time(fn, *args, reps=3):
    best = np.inf
    for _ in range(reps):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def main(quick: bool = False) -> dict:
    p = CraneParams.full_scale()
    lim = sh.TrolleyLimits.of(p)
    L = [float(p.cable_length_for_cg_depth(d)) for d in (35.0, 20.0)]
    plan = sh.HoistPlan.move(p, L[0], L[1], max_acceleration=0.75, max_velocity=1.5)
    cmd = sh.DoubleStep().command(p, 50.0, plan, lim, start=2.0)
    design = TwoStepDesign.from_command(cmd)
    window = 14.0
    pa = jax.tree_util.tree_map(lambda x: jnp.asarray(x, float), p)

    def loss(design, params, dl):
        prof = design.profile(50.0, lim, 2.0)
        return residual_rms(params, prof, _shifted(plan, dl), prof.switch_times[-1],
                            window, n=48, rtol=1e-8)

    fwd = eqx.filter_jit(loss)
    vg = eqx.filter_jit(jax.value_and_grad(loss))
    t = time.perf_counter()
    jax.block_until_ready(fwd(design, pa, 0.0))
    c_fwd = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(vg(design, pa, 0.0))
    c_vg = time.perf_counter() - t
    t_fwd = _time(fwd, design, pa, 0.0)
    t_vg = _time(vg, design, pa, 0.0)
    ratio_grad = t_vg / t_fwd
    print(f"forward simulation + loss: {1e3 * t_fwd:.1f} ms (compile {c_fwd:.1f} s)")
    print(f"value + gradient:          {1e3 * t_vg:.1f} ms (compile {c_vg:.1f} s)")
    print(f"gradient step / forward:   {ratio_grad:.2f}x")

    def offsets(u, params):  # the LM residual vector: sampled offsets after the stop
        prof = TwoStepDesign(u).profile(50.0, lim, 2.0)
        stop = prof.switch_times[-1]
        ts = stop + jnp.linspace(0.0, window, 48)
        sol = simulate(FourBar(), params, prof, plan.profile, (0.0, stop + window), saveat=ts,
                       rtol=1e-8, atol=1e-8, check_limits=False, throw=False,
                       adjoint=diffrax.ForwardMode())
        return sol.payload_offset[:, 0]

    off = eqx.filter_jit(offsets)
    jac = eqx.filter_jit(jax.jacfwd(offsets))
    t = time.perf_counter()
    jax.block_until_ready(off(design.u, pa))
    c_off = time.perf_counter() - t
    t = time.perf_counter()
    jax.block_until_ready(jac(design.u, pa))
    c_jac = time.perf_counter() - t
    t_off = _time(off, design.u, pa)
    t_jac = _time(jac, design.u, pa)
    ratio_jac = t_jac / t_off
    print(f"forward offsets (ForwardMode adjoint): {1e3 * t_off:.1f} ms (compile {c_off:.1f} s)")
    print(f"forward-mode Jacobian (4 tangents):    {1e3 * t_jac:.1f} ms (compile {c_jac:.1f} s)")
    print(f"LM Jacobian / forward:                 {ratio_jac:.2f}x")

    n = 32 if quick else 256
    rng = np.random.default_rng(0)
    ps, dls = robust_samples(p, [0.0], [1.0])
    dl = jnp.asarray(rng.uniform(-1.0, 1.0, n))
    kb = jnp.asarray(rng.uniform(0.8, 1.2, n))
    ps = jax.tree_util.tree_map(lambda x: jnp.full((n,), x[0]), ps)
    ps = eqx.tree_at(lambda q: q.radius_of_gyration, ps, kb)
    batched = eqx.filter_jit(jax.vmap(loss, in_axes=(None, 0, 0)))
    t = time.perf_counter()
    jax.block_until_ready(batched(design, ps, dl))
    c_b = time.perf_counter() - t
    t_b = _time(batched, design, ps, dl, reps=2)

    def loop():
        out = []
        for i in range(n):
            pi = jax.tree_util.tree_map(lambda x: x[i], ps)
            out.append(fwd(design, pi, dl[i]))
        return jnp.stack(out)

    jax.block_until_ready(fwd(design, jax.tree_util.tree_map(lambda x: x[0], ps), dl[0]))
    t_loop = _time(loop, reps=1)  # (warmed up: the traced-sample signature compiled above)
    speedup = t_loop / t_b
    print(f"robust residual, {n} samples: vmap {t_b:.2f} s (compile {c_b:.1f} s), "
          f"Python loop {t_loop:.2f} s: {speedup:.2f}x")
    cases = [
        dict(case="gradient", jaxshape_s=t_vg, baseline_s=t_fwd, speedup=ratio_grad,
             target=4.0, lower_is_better=True, compile_s=c_fwd + c_vg),
        dict(case="lm-jacobian", jaxshape_s=t_jac, baseline_s=t_off, speedup=ratio_jac,
             target=4.0, lower_is_better=True, compile_s=c_off + c_jac),
        dict(case="robust-vmap", jaxshape_s=t_b, baseline_s=t_loop, speedup=speedup,
             target=1.0, compile_s=c_b),
    ]
    out = dict(benchmark="shaper_opt", jaxshape_s=t_b, baseline_s=t_loop, speedup=speedup,
               compile_s=c_fwd + c_vg + c_off + c_jac + c_b, target=1.0, cases=cases,
               grad_over_forward=ratio_grad, jacobian_over_forward=ratio_jac,
               forward_s=t_fwd, value_and_grad_s=t_vg, samples=n)
    return out


if __name__ == "__main__":
    res = main(quick="--quick" in sys.argv)
    print(json.dumps({k: res[k] for k in ("benchmark", "jaxshape_s", "baseline_s", "speedup",
                                          "compile_s", "target")}))
