"""``jaxshape design crane``: the command-line app over `jaxshape.crane` 's design functions
(argparse, the parameters file, the robust summary, plots, JSON). The CLI enables float64;
the library never does.

``jaxshape design crane --distance 40 --hoist 30:22 [--robust L=+-10%] [--save FILE |
--load FILE]`` (``--help`` lists every option).
"""

import argparse
import dataclasses
import json
import time

import jax
import jax.numpy as jnp
import numpy as np

from ._common import (integer_option, number_option, read_params_file, writable_file,
                      writable_folder)
from ..crane import (
    CraneDesign, RobustOptimizer, ShaperOptimizer, load_design, optimize_robust,
    optimize_shaper, residual_after_stop, robust_samples, save_design, sway_metrics,
    uncertainty_samples,
)
from ..crane._params import CraneParams
from ..crane._shapers import DoubleStep, HoistPlan, TrolleyLimits

# ------------------------------------------------------------------ CLI
# Budgets of the design options: each robust sample is a four-bar simulation per design
# step (101 samples x 80 steps is about the work of a full `reproduce` experiment).
MAX_SAMPLES = 101
MAX_STEPS = 10_000
def _parse_robust(spec: str | None):
    """The stated uncertainty of ``--robust``: 'L=+-10%' (relative cable-length error),
    'L=+-1' (cable-length offset [m]), ',kbar=+-20%' or ',kbar=+-0.2' (radius of gyration,
    relative), ',m=+-10%' (payload mass, relative). Returns dict(cable_rel, cable_abs,
    kbar_rel, mass_rel) or None."""
    if not spec:
        return None
    out = dict(cable_rel=0.0, cable_abs=0.0, kbar_rel=0.0, mass_rel=0.0)
    for part in spec.split(","):
        key, eq, val = part.partition("=")
        key = key.strip()
        raw = val.strip()
        v = raw.replace("+-", "").replace("±", "")
        pct = v.endswith("%")
        try:
            x = float(v.rstrip("%")) / (100.0 if pct else 1.0)
        except ValueError:
            x = float("nan")
        if not eq or not np.isfinite(x) or x < 0:
            raise ValueError(f"--robust {spec!r}: {part!r} must be KEY=+-VALUE with a finite "
                             "VALUE >= 0 (e.g. L=+-10%, L=+-1 for metres, kbar=+-20%)")
        if key == "L":
            out["cable_rel" if pct else "cable_abs"] = x
        elif key in ("kbar", "k"):
            out["kbar_rel"] = x
        elif key in ("m", "mass"):
            out["mass_rel"] = x
        else:
            raise ValueError(f"--robust {spec!r}: unknown key {key!r} (use L=+-10% or L=+-DL "
                             "[m], kbar=+-DK, m=+-DM)")
    if out["cable_rel"] >= 1 or out["kbar_rel"] >= 1 or out["mass_rel"] >= 1:
        raise ValueError(f"--robust {spec!r}: relative errors must be below 100 %")
    return out


def _robust_from_spec(params, spec, n_cable):
    """UncertaintySamples for a parsed ``--robust`` spec: n_cable cable errors across the
    range, and the kbar and mass extremes with the nominal."""
    def three(x):
        return [0.0] if not x else [-x, 0.0, x]

    rel = np.linspace(-spec["cable_rel"], spec["cable_rel"], n_cable) \
        if spec["cable_rel"] else [0.0]
    off = np.linspace(-spec["cable_abs"], spec["cable_abs"], n_cable) \
        if spec["cable_abs"] else [0.0]
    kb = [float(params.radius_of_gyration) * (1 + d) for d in three(spec["kbar_rel"])]
    m = [float(params.payload_mass) * (1 + d) for d in three(spec["mass_rel"])]
    return uncertainty_samples(params, rel, cable_offsets=off, kbars=kb, payload_masses=m)


# ------------------------------------------------------------------ CLI
# Budgets of the design options: each robust sample is a four-bar simulation per design
# step (101 samples x 80 steps is about the work of a full `reproduce` experiment).
MAX_SAMPLES = 101
MAX_STEPS = 10_000
_TRANSFER_KEYS = ("distance", "hoist", "length_is", "hoist_acceleration", "hoist_velocity",
                  "trolley_start", "robust", "tolerance", "settle")


def _read_params_file(path):
    """CraneParams fields (and an optional [transfer] table of CLI options) from TOML/JSON."""
    return read_params_file(path, system="crane",
                            fields=[f.name for f in dataclasses.fields(CraneParams)],
                            options_table="transfer", option_keys=_TRANSFER_KEYS)


def _positive(name, x, zero_ok=False):
    try:
        v = float(x)
    except (TypeError, ValueError):
        v = float("nan")
    if not (np.isfinite(v) and (v >= 0 if zero_ok else v > 0)):
        raise ValueError(f"{name} {x!r}: must be a finite number {'>=' if zero_ok else '>'} 0")
    return v


def cli_main(argv=None) -> int:
    """``jaxshape design crane --distance 40 --hoist 30:22 [--robust L=+-10%] [--save F]``.

    --hoist A:B[:C...]: the cable length L [m] from A to B (then C ...), or the payload CG
    depth below the trolley with ``--length-is cg-depth`` (Table 3.1's L). The hoist moves
    at --hoist-acceleration / --hoist-velocity (default 0.75 m/s^2, 1.5 m/s; scale model 0.5,
    1.0) from t = 0; the trolley starts at --trolley-start (default: when the first hoist
    acceleration ends, the assumption of Fig. 3.14). --params FILE (TOML or JSON): crane
    fields (CraneParams names) and an optional [transfer] table with these options (flags
    win). --robust states the uncertainty; the design is then `optimize_robust` (the
    fastest command meeting --tolerance [m] from --settle [s] after the stop at every
    sample), unless --method says otherwise, and the summary gives each command's worst
    residual over the stated uncertainty beside its nominal one. --save FILE writes the
    design (JSON, `load_design`); --load FILE simulates a saved one instead of designing.
    Writes profile / sway / phase-portrait PNGs and summary.json to --out.
    """
    ap = argparse.ArgumentParser(prog="jaxshape design crane",
                                 description="Shaped trolley commands for a crane transfer.")
    ap.add_argument("--distance", type=float, default=None,
                    help="transfer distance S [m] (default 50)")
    ap.add_argument("--hoist", default=None,
                    help="lengths start:end[:...] [m] (cable length unless --length-is "
                         "cg-depth; default 20:20)")
    ap.add_argument("--length-is", choices=("cable", "cg-depth"), default=None,
                    help="what --hoist gives: the cable length (default) or the CG depth")
    ap.add_argument("--hoist-acceleration", type=float, default=None,
                    help="hoist acceleration [m/s^2] (default 0.75; scale model 0.5)")
    ap.add_argument("--hoist-velocity", type=float, default=None,
                    help="hoist top speed [m/s] (default 1.5; scale model 1.0)")
    ap.add_argument("--trolley-start", type=float, default=None,
                    help="trolley start time [s] (default: end of the hoist acceleration)")
    ap.add_argument("--params", default=None, metavar="FILE",
                    help="crane parameters (and [transfer] options) from a TOML/JSON file")
    ap.add_argument("--robust", default=None,
                    help="stated uncertainty, e.g. L=+-10%% (relative), L=+-1 (m), "
                         "kbar=+-20%%, m=+-10%%")
    ap.add_argument("--samples", type=int, default=7,
                    help="cable-length samples across --robust's range (design; the "
                         "summary uses 2n-1)")
    ap.add_argument("--tolerance", type=float, default=None,
                    help="criterion: max |sway| [m] after the settle time (default 0.05)")
    ap.add_argument("--settle", type=float, default=None,
                    help="criterion: seconds after the stop (default 5)")
    ap.add_argument("--scale-model", action="store_true", help="1:10 scale model (Table 4.1)")
    ap.add_argument("--steps", type=int, default=None,
                    help="max Levenberg-Marquardt iterations / Adam steps (default 30; "
                         "robust 80)")
    ap.add_argument("--levels", action="store_true",
                    help="also optimise the four step levels (projected Adam, |a| <= a_max)")
    ap.add_argument("--method", choices=("levenberg-marquardt", "adam", "robust"),
                    default=None, help="default: robust with --robust, else "
                    "levenberg-marquardt (adam with --levels)")
    ap.add_argument("--time-weight", type=float, default=0.02,
                    help="weight of the transfer time in the levenberg-marquardt / adam cost")
    ap.add_argument("--save", default=None, metavar="FILE",
                    help="write the design as JSON (default OUT/design.json)")
    ap.add_argument("--load", default=None, metavar="FILE",
                    help="simulate a saved design instead of designing one")
    ap.add_argument("--out", default="results/design-crane")
    args = ap.parse_args(argv)
    jax.config.update("jax_enable_x64", True)
    t_start = time.perf_counter()

    def progress(msg):
        print(f"  [{time.perf_counter() - t_start:7.1f}s] {msg}", flush=True)

    file_params, transfer = ({}, {}) if args.params is None else _read_params_file(args.params)
    for k, v in transfer.items():  # flags win over the file
        dest = k
        if getattr(args, dest, None) is None:
            setattr(args, dest, v if k != "hoist" or isinstance(v, str)
                    else ":".join(str(x) for x in v))
    if args.load is not None:
        if args.params is not None or args.hoist is not None or args.distance is not None:
            raise ValueError("--load: the saved design fixes the crane and the transfer; "
                             "do not combine it with --params, --hoist or --distance")
        return _cli_load(args, progress)
    base = CraneParams.scale_model() if args.scale_model else CraneParams.full_scale()
    params = CraneParams(**({f.name: getattr(base, f.name) for f in dataclasses.fields(base)}
                            | file_params)) if file_params else base
    distance = _positive("--distance", 50.0 if args.distance is None else args.distance)
    length_is = args.length_is or "cable"
    hacc = _positive("--hoist-acceleration", args.hoist_acceleration if
                     args.hoist_acceleration is not None else (0.5 if args.scale_model
                                                               else 0.75))
    hvel = _positive("--hoist-velocity", args.hoist_velocity if args.hoist_velocity is not None
                     else (1.0 if args.scale_model else 1.5))
    hoist_spec = "20:20" if args.hoist is None else str(args.hoist)
    try:
        vals = [float(x) for x in hoist_spec.split(":")]
    except ValueError:
        vals = []
    if len(vals) < 2 or not all(np.isfinite(vals)):
        raise ValueError(f"--hoist {hoist_spec!r}: expected START:END[:...] lengths in m")
    # the CG depth of the shortest cable: just above |d - w| / 2 (at it (2.9) is singular
    # and the geometry refuses the length)
    lo = float(params.min_cable_length) if length_is == "cable" else \
        float(params.cg_depth(params.min_cable_length * (1.0 + 1e-9)))
    if any(v <= lo for v in vals):
        what = "cable length" if length_is == "cable" else "CG depth"
        raise ValueError(f"--hoist {hoist_spec!r}: every {what} must be > {lo:.4g} m (the "
                         "shortest the geometry allows)")
    L = vals if length_is == "cable" else [float(params.cable_length_for_cg_depth(v))
                                           for v in vals]
    hoist = HoistPlan.moves(params, L[0], L[1:], max_acceleration=hacc, max_velocity=hvel)
    start = (float(min(hvel / hacc, float(hoist.end_time()))) if args.trolley_start is None
             else _positive("--trolley-start", args.trolley_start, zero_ok=True))
    tol = _positive("--tolerance", 0.05 if args.tolerance is None else args.tolerance)
    settle = _positive("--settle", 5.0 if args.settle is None else args.settle, zero_ok=True)
    # every option is checked before the first solve (a bad one used to surface after
    # minutes of compilation, or ran for minutes: --samples 100000)
    integer_option("--samples", args.samples, 1, MAX_SAMPLES)
    integer_option("--steps", args.steps, 1, MAX_STEPS)
    number_option("--time-weight", args.time_weight, lo=0.0)
    spec = _parse_robust(args.robust)
    method = args.method or ("robust" if spec is not None else
                             ("adam" if args.levels else "levenberg-marquardt"))
    if method == "robust" and args.levels:
        raise ValueError("--levels: not used by --method robust (full-drive pulses)")
    limits = TrolleyLimits.of(params)
    out = writable_folder("--out", args.out)
    if args.save is not None:
        writable_file("--save", args.save)
    progress(f"S = {distance:g} m, cable length {' -> '.join(f'{x:.3f}' for x in L)} m, hoist "
             f"{hacc:g} m/s^2 / {hvel:g} m/s, trolley from t = {start:g} s")
    ds = DoubleStep().command(params, distance, hoist, limits, start=start)
    design_samples = None if spec is None else _robust_from_spec(params, spec, args.samples)
    if method == "robust":
        samples = design_samples if design_samples is not None else uncertainty_samples(params)
        res = optimize_robust(params, distance, hoist, limits, samples, start=start,
                              tolerance=tol, settle=settle, progress=_every(progress),
                              optimizer=RobustOptimizer(
                                  steps=80 if args.steps is None else args.steps))
        prof, dvars = res.profile, res.design
        info = dict(method="robust", feasible=res.feasible, adam_step=res.step)
    else:
        old = None
        if design_samples is not None:  # the legacy sample-mean objective over offsets
            offs = np.unique(np.asarray(design_samples.cable_offsets)
                             + np.asarray(design_samples.cable_errors) * L[0])
            old = robust_samples(params, offs, np.unique(np.asarray(
                design_samples.params.radius_of_gyration)))
        res = optimize_shaper(params, distance, hoist, limits, start=start, samples=old,
                              progress=_every(progress), optimizer=ShaperOptimizer(
                                  method, steps=30 if args.steps is None else args.steps,
                                  time_weight=args.time_weight, levels=args.levels))
        prof, dvars = res.profile, res.design
        info = dict(method=res.method, iterations=res.num_steps)
    check = None if spec is None else _robust_from_spec(params, spec, 2 * args.samples - 1)
    cmds = {"DS": ds.trolley, "optimized": prof}
    summary = dict(distance=distance, cable_lengths=L, length_is=length_is,
                   hoist_input=vals, hoist_acceleration=hacc, hoist_velocity=hvel,
                   trolley_start=start, robust=args.robust, criterion=dict(
                       tolerance_m=tol, settle_s=settle), method=method, commands={})
    for name, tr in cmds.items():
        summary["commands"][name] = _summarize(params, tr, hoist, start, check, tol, settle)
        s = summary["commands"][name]
        progress(f"{name}: move {s['move_time_s']:.2f} s, nominal residual "
                 f"{1e3 * s['nominal_residual_m']:.1f} mm" + (
                     "" if check is None else f", worst over the uncertainty "
                     f"{1e3 * s['worst_residual_m']:.1f} mm ({'meets' if s['meets'] else 'misses'}"
                     f" {1e3 * tol:g} mm)"))
    summary["optimized"] = dict(summary["commands"]["optimized"], **info)
    design = CraneDesign(params, prof, hoist, limits, distance, start, dvars,
                         dict(info, criterion=summary["criterion"], robust=args.robust,
                              summary=summary["commands"]["optimized"]))
    saved = save_design(args.save or out / "design.json", design)
    plt_ = _figure_style()
    zt = np.asarray(prof.switch_times)
    z = np.asarray(ds.switching_times)
    m_ds = sway_metrics(params, ds.trolley, hoist.profile, start + z[3], z[4],
                        float(ds.end_time))
    m_opt = sway_metrics(params, prof, hoist.profile, zt[3], zt[4], float(zt[-1]))
    _plots(plt_, out, params, [("DS shaper", ds.trolley, m_ds), ("optimized", prof, m_opt)],
           hoist)
    summary["history"] = res.history
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=float))
    progress(f"wrote {saved}, {out}/summary.json, profile.png, sway.png, phase.png")
    return 0


def _every(progress, k=10):
    """The library's progress convention (done, total, message) as this CLI's status
    lines, one every ``k`` steps."""
    def report(done, total, message):
        if done % k == 1 or done == total:
            progress(f"{done}/{total}: {message}")
    return report


def _summarize(params, trolley, hoist, start, samples, tol, settle):
    r_nom, stop = residual_after_stop(params, trolley, hoist, None, settle=settle)
    out = dict(move_time_s=stop - start, stop_time_s=stop,
               nominal_residual_m=float(r_nom[0]))
    if samples is not None:
        r, _ = residual_after_stop(params, trolley, hoist, samples, settle=settle)
        out.update(worst_residual_m=float(np.max(r)), residuals_m=np.asarray(r).tolist(),
                   cable_errors=np.asarray(samples.cable_errors).tolist(),
                   cable_offsets_m=np.asarray(samples.cable_offsets).tolist(),
                   meets=bool(np.max(r) <= tol))
    else:
        out["meets"] = bool(r_nom[0] <= tol)
    return out


def _cli_load(args, progress):
    d = load_design(args.load)
    out = writable_folder("--out", args.out)
    crit = d.info.get("criterion", {})
    tol = _positive("--tolerance", args.tolerance if args.tolerance is not None
                    else crit.get("tolerance_m", 0.05))
    settle = _positive("--settle", args.settle if args.settle is not None
                       else crit.get("settle_s", 5.0), zero_ok=True)
    spec = _parse_robust(args.robust if args.robust is not None else d.info.get("robust"))
    check = None if spec is None else _robust_from_spec(d.params, spec, 2 * args.samples - 1)
    s = _summarize(d.params, d.trolley, d.hoist, d.start, check, tol, settle)
    progress(f"{args.load}: move {s['move_time_s']:.2f} s, nominal residual "
             f"{1e3 * s['nominal_residual_m']:.1f} mm" + (
                 "" if check is None else f", worst {1e3 * s['worst_residual_m']:.1f} mm"))
    zt = np.asarray(d.trolley.switch_times)
    m = sway_metrics(d.params, d.trolley, d.hoist.profile, zt[0], zt[-1], float(zt[-1]))
    _plots(_figure_style(), out, d.params, [("loaded", d.trolley, m)], d.hoist)
    (out / "summary.json").write_text(json.dumps(dict(loaded=str(args.load), **s), indent=2,
                                                 default=float))
    progress(f"wrote {out}/summary.json, profile.png, sway.png, phase.png")
    return 0


def _figure_style():
    from ..report import figure_style

    return figure_style()


def _plots(plt, out, params, runs, hoist):
    fig, ax = plt.subplots(2, 1, figsize=(7, 5), sharex=True)
    for name, prof, m in runs:
        ts = np.asarray(m["solution"].ts)
        ax[0].plot(ts, np.asarray(prof.acceleration(jnp.asarray(ts))), label=name)
    ax[1].plot(ts, np.asarray(hoist.profile.position(jnp.asarray(ts))), "k")
    ax[0].set_ylabel("trolley acceleration [m/s$^2$]")
    ax[1].set_ylabel("cable length L [m]")
    ax[1].set_xlabel("time [s]")
    ax[0].legend()
    fig.savefig(out / "profile.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(7, 3.5))
    for name, prof, m in runs:
        sol = m["solution"]
        ax.plot(np.asarray(sol.ts), 1e3 * np.asarray(sol.payload_offset[:, 0]), label=name)
        ax.axvline(m["total_time"], ls=":", c="gray")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("payload offset from trolley [mm]")
    ax.legend()
    fig.savefig(out / "sway.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, ax = plt.subplots(figsize=(4.5, 4.5))
    for name, prof, m in runs:
        sol = m["solution"]
        ax.plot(1e3 * np.asarray(sol.sway), 1e3 * np.asarray(sol.sway_rate), label=name, lw=0.8)
    ax.set_xlabel("sway angle phi [mrad]")
    ax.set_ylabel("sway rate [mrad/s]")
    ax.legend()
    fig.savefig(out / "phase.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
