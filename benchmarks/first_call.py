"""Benchmark: first-call latency of the public entry points (issue 18), each in a FRESH
Python process, without and with a warm persistent compilation cache.

For every entry point below, two new processes run the same script: "cold" with an
empty compilation cache folder (a temporary one per entry point, so that no entry point
profits from another's executables; everything compiled is written there), then "warm"
reading that folder. Each process imports jax and jaxshape, enables float64, builds its
inputs (``setup``, not in the first call), then times

- first: the first call, until its outputs are ready (tracing, lowering, compiling or
  loading from the cache, running);
- steady: the minimum over repeated further calls (at least 2, for up to about 1 s);

and counts what the first call compiled through JAX's monitoring events: the number of
XLA executables built (or loaded), their backend compile time, tracing and lowering
time, and the largest ones by name (the compile-time analysis of issue 18).

Targets (issue 18; measured on an idle 2-core machine): first call <= 2 s cold and
<= 0.5 s warm for the single-point entry points, <= 10 s for optimize_command's step.

    python benchmarks/first_call.py [--quick] [--only NAME ...] [--with-off] [--json]

``--with-off`` adds a third process per entry point with no persistent cache at all
(the default of a library user); ``cold`` differs from it only by writing the cache.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

# name: (setup statements, the call, first-call target [s] or None). Public names only.
CASES = {
    "mirror.exact_pull_in": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.exact_pull_in(p).voltage", 2.0),
    "grad exact_pull_in voltage": (
        "p = mirror.MirrorParams.table_6_1()\n"
        "g = jax.grad(lambda a: mirror.exact_pull_in(eqx.tree_at(lambda q: q.alpha, p, a))"
        ".voltage)\n"
        "a0 = jnp.asarray(p.alpha, dtype=float)",
        "g(a0)", 2.0),
    "mirror.rom_pull_in": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.rom_pull_in(mirror.galerkin_model(p)).voltage", 2.0),
    "mirror.natural_frequencies(rom, 10.0)": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.natural_frequencies(mirror.galerkin_model(p), 10.0).omega", 2.0),
    "mirror.internal_resonance_voltage": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.internal_resonance_voltage(mirror.LumpedMirror(p))", 2.0),
    "mirror.shape_voltage(p, 0.15)": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.shape_voltage(mirror.LumpedMirror(p), 0.15)", 2.0),
    "mirror.optimize_command (1 step)": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.optimize_command(mirror.galerkin_model(p, *mirror.ROM_MODES), 0.15, "
        "mirror.CommandOptimizer(steps=1))", 10.0),
    "crane.frequency_coefficients(p, 17.5)": (
        "P = crane.CraneParams.full_scale()",
        "crane.frequency_coefficients(P, 17.5)", 2.0),
    "crane.rightmost_root(0.4, 0.28, 0.0033)": (
        "",
        "crane.rightmost_root(0.4, 0.28, 0.0033)", 2.0),
    "crane.simulate (four-bar, 30 s)": (
        "P = crane.CraneParams.full_scale()\n"
        "tr = crane.PiecewiseConstantAcceleration(jnp.array([0.0, 6.0, 16.0 + 2 / 3, "
        "22.0 + 2 / 3]), jnp.array([0.5, 0.0, -0.5, 0.0]))",
        "crane.simulate(crane.FourBar(), P, tr, 20.0, (0.0, 30.0), rtol=1e-8, atol=1e-8, "
        "check_limits=False, max_steps=4096).ys", None),
    "crane.stability_chart (51 x 51)": (
        "Ks, gs = np.linspace(-1.0, 1.0, 51), np.linspace(0.0, 2.0, 51)",
        "crane.stability_chart(0.0033, Ks, gs).sigma", None),
    "mirror.pull_in_map (21 x 10)": (
        "p = mirror.MirrorParams.table_6_1()\n"
        "al, be = np.linspace(0.0, 0.5, 21), np.linspace(0.55, 1.0, 10)",
        "mirror.pull_in_map(p, al, be)[2]", None),
    "mirror.frequency_response": (
        "p = mirror.MirrorParams.table_6_1()",
        "mirror.frequency_response(mirror.LumpedMirror(p, 50.0), 15.0, 0.2)", None),
    "crane optimize_shaper (1 step)": (
        "from jaxshape.crane import ShaperOptimizer, optimize_shaper\n"
        "P = crane.CraneParams.full_scale()\n"
        "plan, lim = crane.HoistPlan.constant(P, 20.0), crane.TrolleyLimits.of(P)",
        "optimize_shaper(P, 50.0, plan, lim, start=2.0, optimizer=ShaperOptimizer(steps=1))"
        ".profile", 10.0),
}
QUICK = ("mirror.exact_pull_in", "crane.rightmost_root(0.4, 0.28, 0.0033)",
         "crane.frequency_coefficients(p, 17.5)", "mirror.pull_in_map (21 x 10)")

_CHILD = textwrap.dedent("""
    import json, os, sys, time
    t0 = time.perf_counter()
    import jax
    jax.config.update("jax_enable_x64", True)
    import equinox as eqx
    import jax.numpy as jnp
    import numpy as np
    import jaxshape
    from jaxshape import crane, mirror
    cache = sys.argv[1]
    if cache != "off":
        jaxshape.enable_compilation_cache(cache, min_compile_time_secs=0.0)
    import_s = time.perf_counter() - t0
    import logging
    class _Uncached(logging.Handler):  # executables JAX refuses to write to the cache
        names = []
        def emit(self, record):
            msg = record.getMessage()
            if msg.startswith("Not writing persistent cache entry for"):
                self.names.append(msg.split("'")[1] + (" (host callbacks)" if
                                  "host callbacks" in msg else " (fast to compile)"))
    _h = _Uncached(level=logging.DEBUG)
    _lg = logging.getLogger("jax._src.compiler")
    _lg.addHandler(_h)
    _lg.setLevel(logging.DEBUG)
    _lg.propagate = False
    log = []
    jax.monitoring.register_event_duration_secs_listener(
        lambda event, duration, **kw: log.append((event, duration, kw.get("fun_name", ""))))
    hits = []
    jax.monitoring.register_event_listener(
        lambda event, **kw: hits.append(1) if event.endswith("cache_hits") else None)
    t0 = time.perf_counter()
    exec(sys.argv[2])
    setup_s = time.perf_counter() - t0
    n_setup = len(log)
    call = eval("lambda: " + sys.argv[3])
    t0 = time.perf_counter()
    jax.block_until_ready(call())
    first_s = time.perf_counter() - t0
    ev = log[n_setup:]
    n_hits = len(hits)
    steady, t_start = [], time.perf_counter()
    while len(steady) < 2 or (time.perf_counter() - t_start < 1.0 and len(steady) < 50):
        t0 = time.perf_counter()
        jax.block_until_ready(call())
        steady.append(time.perf_counter() - t0)
    n_later = sum(e == "/jax/core/compile/backend_compile_duration"
                  for e, _, _ in log[n_setup + len(ev):])
    comp = [(d, f) for e, d, f in ev if e == "/jax/core/compile/backend_compile_duration"]
    tot = lambda name: sum(d for e, d, _ in ev if e == name)
    print(json.dumps({
        "import_s": import_s, "setup_s": setup_s, "first_s": first_s,
        "steady_s": min(steady), "steady_calls": len(steady),
        "n_compiles": len(comp), "cache_hits": n_hits,
        "backend_compile_s": sum(d for d, _ in comp),
        "trace_s": tot("/jax/core/compile/jaxpr_trace_duration"),
        "lower_s": tot("/jax/core/compile/jaxpr_to_mlir_module_duration"),
        "top_compiles": sorted(comp, reverse=True)[:5],
        "recompiles_in_steady_calls": n_later, "not_cached": sorted(set(_h.names)),
        "by_name": {f: [sum(1 for _, g in comp if g == f), sum(d for d, g in comp if g == f)]
                    for f in sorted({g for _, g in comp})},
    }))
""")


def _run_case(name, mode, cache_dir, timeout):
    setup, call, _ = CASES[name]
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    r = subprocess.run([sys.executable, "-c", _CHILD, "off" if mode == "off" else cache_dir,
                        setup, call], env=env, capture_output=True, text=True,
                       timeout=timeout)
    if r.returncode != 0:
        raise RuntimeError(f"{name} ({mode}): {r.stderr.strip().splitlines()[-1:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _load1():
    try:
        return os.getloadavg()[0]
    except OSError:  # pragma: no cover
        return float("nan")


def main(quick: bool = False, only=None, with_off: bool = False, timeout: float = 900.0,
         verbose: bool = True, partial=None) -> dict:
    names = list(only) if only else list(QUICK if quick else CASES)
    unknown = [n for n in names if n not in CASES]
    if unknown:
        raise ValueError(f"first_call: unknown entry points {unknown}; known: {list(CASES)}")
    modes = (["off"] if with_off else []) + ["cold", "warm"]
    cases, load = [], [_load1()]
    t_all = time.perf_counter()
    for name in names:
        try:
            with tempfile.TemporaryDirectory(prefix="jaxshape-first-call-") as d:
                res = {m: _run_case(name, m, d, timeout) for m in modes}
        except (RuntimeError, subprocess.TimeoutExpired) as exc:  # report, go on
            cases.append({"case": name, "error": str(exc)})
            print(f"  {name}: FAILED {exc}", flush=True)
            continue
        finally:
            load.append(_load1())
        c, w = res["cold"], res["warm"]
        target = CASES[name][2]
        row = {
            "case": name, "jaxshape_s": c["steady_s"], "compile_s": c["first_s"],
            "baseline_s": None, "speedup": None, "target": None,
            "first_cold_s": c["first_s"], "first_warm_s": w["first_s"],
            "steady_s": min(c["steady_s"], w["steady_s"]),
            "first_off_s": res["off"]["first_s"] if "off" in res else None,
            "target_first_s": target,
            "met_cold": None if target is None else c["first_s"] <= target,
            "met_warm": w["first_s"] <= 0.5 if target == 2.0 else None,
            "n_compiles": c["n_compiles"], "backend_compile_s": c["backend_compile_s"],
            "trace_s": c["trace_s"], "lower_s": c["lower_s"],
            "top_compiles": c["top_compiles"], "compiles_by_name": c["by_name"],
            "warm_cache_hits": w["cache_hits"],
            "warm_n_compiles": w["n_compiles"], "not_cached": c["not_cached"],
            # what a warm first call still pays: tracing and lowering (the cache key is
            # the lowered program), loading or compiling the executables
            "warm_trace_s": w["trace_s"], "warm_lower_s": w["lower_s"],
            "warm_backend_s": w["backend_compile_s"],
            "recompiles_in_steady_calls": c["recompiles_in_steady_calls"],
            "import_s": c["import_s"], "setup_s": c["setup_s"],
        }
        cases.append(row)
        if partial:  # what has been measured survives an interrupted run
            Path(partial).write_text(json.dumps(cases, indent=1))
        if verbose:
            print(f"  {name:42s} first {row['first_cold_s']:7.2f} s cold, "
                  f"{row['first_warm_s']:6.2f} s warm; steady {_ms(row['steady_s'])}; "
                  f"{row['n_compiles']} compiles ({row['backend_compile_s']:.2f} s XLA, "
                  f"{row['trace_s']:.2f} s tracing, {row['lower_s']:.2f} s lowering); "
                  f"load {load[-1]:.1f}", flush=True)
    out = {"benchmark": "first_call", "cases": cases, "quick": quick,
           "wall_s": time.perf_counter() - t_all, "load_avg_1min": load,
           "cpu_count": os.cpu_count()}
    if verbose:
        print(markdown_table(out))
    return out


def _ms(s):
    return f"{s * 1e3:.2f} ms" if s < 1.0 else f"{s:.2f} s"


def markdown_table(out: dict) -> str:
    """The README table: one row per entry point."""
    lines = ["| call | first call, no cache | first call, warm cache | then | compiles "
             "(XLA s) |", "|---|---|---|---|---|"]
    for c in out["cases"]:
        if "error" in c:
            lines.append(f"| `{c['case']}` | failed: {c['error'][:60]} | | | |")
            continue
        lines.append(f"| `{c['case']}` | {c['first_cold_s']:.2f} s | {c['first_warm_s']:.2f} s "
                     f"| {_ms(c['steady_s'])} | {c['n_compiles']} "
                     f"({c['backend_compile_s']:.1f}) |")
    la = out["load_avg_1min"]
    lines.append(f"\n{len(out['cases'])} entry points, each in fresh processes; "
                 f"{out['cpu_count']} CPUs, 1-min load average {min(la):.1f}-{max(la):.1f} "
                 f"during the run; {out['wall_s']:.0f} s in all.")
    return "\n".join(lines)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help=f"only {', '.join(QUICK)}")
    ap.add_argument("--only", nargs="+", metavar="NAME", help="entry point names (see CASES)")
    ap.add_argument("--with-off", action="store_true",
                    help="also a process with no persistent cache at all")
    ap.add_argument("--json", action="store_true", help="print the results as JSON only")
    ap.add_argument("--partial", metavar="FILE", help="rewrite FILE with the rows so far")
    a = ap.parse_args()
    res = main(quick=a.quick, only=a.only, with_off=a.with_off, verbose=not a.json,
               partial=a.partial)
    if a.json:
        print(json.dumps(res))
