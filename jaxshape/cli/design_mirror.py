"""``jaxshape design mirror``: the command-line app over `jaxshape.mirror.optimize_design`
(argparse, the parameters file, plots, JSON). The CLI enables float64; the library never
does.

``jaxshape design mirror [--params FILE] [--beam-length 65e-6 ...] --margin 0.4
[--vary l,alpha,beta] [--model lumped|rom] [--save FILE | --load FILE]`` (``--help``
lists every option). The mirror is Table 6.1 unless a parameters file (TOML or JSON, every
`MirrorParams` field, optionally a ``[design]`` table of these options) or the field
flags say otherwise; the run's defaults are the library's (`optimize_design`).
"""

import argparse
import dataclasses
import inspect
import json
import time
from pathlib import Path

import numpy as np

from ._common import (integer_option, number_option, read_params_file, writable_file,
                      writable_folder)
from ..mirror import (
    DESIGN_VARIABLES, LumpedMirror, MirrorParams, galerkin_model, load_mirror_design,
    optimize_design, save_mirror_design,
)

_FIELDS = tuple(f.name for f in dataclasses.fields(MirrorParams))
_DEFAULTS = {k: v.default for k, v in inspect.signature(optimize_design).parameters.items()
             if v.default is not inspect.Parameter.empty}
_DESIGN_KEYS = ("margin", "vary", "steps", "grid", "lr", "pareto", "model", "n_torsion",
                "n_bending", "electrostatics", "quality_factor")


def _flag(field: str) -> str:
    return "--" + field.replace("_", "-")


def _read_params_file(path):
    """MirrorParams fields (top level or a [mirror] table) and an optional [design] table
    of this command's options, from TOML (``.toml``) or JSON."""
    return read_params_file(path, system="mirror", fields=_FIELDS, options_table="design",
                            option_keys=_DESIGN_KEYS)


def _parser():
    ap = argparse.ArgumentParser(
        prog="jaxshape design mirror",
        description="Gradient redesign of the micromirror: minimise V_p with "
                    "omega_2/(2 omega_1) >= 1 + margin over [0, V_p). The mirror is Table 6.1 "
                    "unless --params FILE or the field flags below say otherwise.")
    ap.add_argument("--params", metavar="FILE",
                    help="TOML or JSON file of MirrorParams fields (SI; top level or a "
                         "[mirror] table) and an optional [design] table of these options")
    ap.add_argument("--load", metavar="FILE",
                    help="re-evaluate a design saved by --save (or save_mirror_design) "
                         "instead of optimizing")
    ap.add_argument("--save", metavar="FILE",
                    help="where to write the design of the first margin (JSON; default "
                         "OUT/design.json)")
    ap.add_argument("--margin", type=float, default=None,
                    help="required min omega_2/(2 omega_1) - 1 over [0, V_p) (default 0.4)")
    ap.add_argument("--vary", default=None,
                    help=f"comma-separated subset of {','.join(DESIGN_VARIABLES)} (default "
                         f"{','.join(_DEFAULTS['vary'])})")
    ap.add_argument("--steps", type=int, default=None,
                    help=f"Adam steps (default {_DEFAULTS['steps']})")
    ap.add_argument("--grid", type=int, default=None,
                    help="points on the stable branch [0, V_p) for min omega_2/(2 omega_1) "
                         f"(default {_DEFAULTS['n_grid']})")
    ap.add_argument("--lr", type=float, default=None,
                    help=f"learning rate (default {_DEFAULTS['learning_rate']})")
    ap.add_argument("--pareto", default=None,
                    help="comma-separated further margins for the Pareto front (one "
                         "vmapped run)")
    ap.add_argument("--model", choices=["lumped", "rom"], default=None,
                    help="frequencies of the lumped model (7.8) (default) or of the "
                         "Galerkin ROM")
    ap.add_argument("--n-torsion", type=int, default=None, dest="n_torsion",
                    help="ROM odd torsion modes (default 9)")
    ap.add_argument("--n-bending", type=int, default=None, dest="n_bending",
                    help="ROM bending modes (default 3)")
    ap.add_argument("--electrostatics", choices=["small-angle", "exact"], default=None,
                    help="electrostatic forces: the small-angle expansion (5.11) (default) "
                         "or the exact tan/sec forms (5.9)")
    ap.add_argument("--out", default="mirror_design", help="output folder")
    ap.add_argument("--no-plots", action="store_true", help="do not write the PNG figures")
    ap.add_argument("--progress", action="store_true",
                    help="show a progress bar over the Adam steps")
    g = ap.add_argument_group("mirror parameters (SI; override --params and Table 6.1)")
    for f in _FIELDS:
        g.add_argument(_flag(f), type=float, default=None, dest=f, metavar="X")
    return ap


def _opt(a, design: dict, key: str, default):
    v = getattr(a, key)
    return design.get(key, default) if v is None else v


def _mirror(a):
    vals, design = _read_params_file(a.params) if a.params else ({}, {})
    vals = vals | {f: getattr(a, f) for f in _FIELDS if getattr(a, f) is not None}
    return MirrorParams.table_6_1(**vals), design


def _model(a, params, design):
    kind = _opt(a, design, "model", "lumped")
    es = _opt(a, design, "electrostatics", "small-angle")
    if kind == "rom":
        return galerkin_model(params, _opt(a, design, "n_torsion", 9),
                              _opt(a, design, "n_bending", 3), electrostatics=es)
    if kind != "lumped":
        raise ValueError(f"model = {kind!r}: must be 'lumped' or 'rom'")
    return LumpedMirror(params, electrostatics=es)


def _summary(r) -> dict:
    return dict(margin=r.margin, pull_in_voltage_V=r.pull_in_voltage,
                pull_in_theta=r.pull_in_theta, pull_in_angle_rad=r.pull_in_angle_rad,
                min_ratio=r.min_ratio, feasible=r.feasible, variables_SI=r.variables,
                iterations=r.iterations, message=r.message,
                final_loss=float(r.history["loss"][-1]) if r.history else None)


def _line(r) -> str:
    return (f"  margin {r.margin:.3f}: V_p = {r.pull_in_voltage:.4f} V, min ratio "
            f"{r.min_ratio:.4f}, feasible {r.feasible}, " +
            ", ".join(f"{k} = {v * DESIGN_VARIABLES[k][2]:.4g} {DESIGN_VARIABLES[k][3]}"
                      for k, v in r.variables.items()))


def _plots(res, out: Path) -> None:
    from ..report import figure_style

    plt = figure_style()
    r0 = res[0]
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.6))
    ax[0].plot(r0.history["V_p"], label="V_p")
    ax[0].set_xlabel("Adam step")
    ax[0].set_ylabel("pull-in voltage V_p [V]")
    ax2 = ax[0].twinx()
    ax2.plot(r0.history["min_ratio"], "C1", label="min omega_2/(2 omega_1)")
    ax2.axhline(1 + r0.margin, color="C1", ls=":", label="1 + margin")
    ax2.set_ylabel("min omega_2/(2 omega_1) [1]")
    # one legend for both y axes, below the panel (two legends on a twin axis covered the
    # ratio curve; constrained layout keeps it inside the canvas)
    h0, l0 = ax[0].get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax[0].legend(h0 + h2, l0 + l2, loc="upper center", bbox_to_anchor=(0.5, -0.18),
                 ncols=3, fontsize=8)
    for k in r0.variables:
        lo, hi = DESIGN_VARIABLES[k][1]
        ax[1].plot((r0.history[k] - lo) / (hi - lo), label=f"{k} (fraction of its box)")
    ax[1].set_xlabel("Adam step")
    ax[1].set_ylabel("design variable, (x - lo)/(hi - lo) [1]")
    ax[1].legend(loc="upper center", bbox_to_anchor=(0.5, -0.18), ncols=2, fontsize=8)
    fig.savefig(out / "design_history.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    if len(res) > 1:
        fig, ax = plt.subplots(figsize=(5, 3.8))
        ms = np.array([r.margin for r in res])
        vs = np.array([r.pull_in_voltage for r in res])
        order = np.argsort(ms)
        ax.plot(ms[order], vs[order], "o-", label="gradient optimum")
        ax.set_xlabel("required margin: min omega_2/(2 omega_1) - 1 [1]")
        ax.set_ylabel("pull-in voltage V_p [V]")
        ax.legend()
        fig.savefig(out / "pareto.png", dpi=120, bbox_inches="tight")
        plt.close(fig)


def cli_main(argv: list[str] | None = None) -> int:
    """``jaxshape design mirror`` (see the module docstring and ``--help``). Returns the
    exit status; invalid option values raise ``ValueError`` naming the option (the
    ``jaxshape`` command prints it as one line with status 2)."""
    a = _parser().parse_args(argv)
    # options checked before any computation (a bad one used to surface after the
    # compilation, or as a traceback)
    out = writable_folder("--out", a.out)
    if a.save:
        writable_file("--save", a.save)
    if a.load:
        d = load_mirror_design(a.load)
        print(f"jaxshape design mirror: loaded {a.load} ({type(d.model).__name__})")
        print(_line(d), flush=True)
        out.mkdir(parents=True, exist_ok=True)
        (out / "summary.json").write_text(json.dumps(dict(loaded=str(a.load),
                                                          results=[_summary(d)]), indent=2))
        print(f"wrote {out / 'summary.json'}", flush=True)
        return 0
    params, design = _mirror(a)
    model = _model(a, params, design)
    margin = float(_opt(a, design, "margin", 0.4))
    vary_s = _opt(a, design, "vary", ",".join(_DEFAULTS["vary"]))
    vary = [v.strip() for v in (vary_s.split(",") if isinstance(vary_s, str) else vary_s)
            if str(v).strip()]
    steps = integer_option("--steps", _opt(a, design, "steps", _DEFAULTS["steps"]), 1, 100_000)
    grid = integer_option("--grid", _opt(a, design, "grid", _DEFAULTS["n_grid"]), 2, 100_000)
    lr = number_option("--lr", _opt(a, design, "lr", _DEFAULTS["learning_rate"]), lo=0.0,
                       lo_open=True)
    number_option("--margin", margin)
    pareto = _opt(a, design, "pareto", "")
    try:
        extra = [float(x) for x in (pareto.split(",") if isinstance(pareto, str) else pareto)
                 if str(x).strip()]
    except ValueError:
        raise ValueError(f"--pareto {pareto!r}: must be comma-separated numbers") from None
    margins = [margin] + extra
    print(f"jaxshape design mirror: {type(model).__name__}, vary {vary}, margins {margins}, "
          f"{steps} Adam steps, {grid}-point branch grid (compiling...)", flush=True)
    t0 = time.perf_counter()
    res = optimize_design(model, margins, vary=vary, steps=steps, learning_rate=lr,
                          n_grid=grid, progress=bool(a.progress))
    print(f"optimized in {time.perf_counter() - t0:.1f} s (compile included)", flush=True)
    for r in res:
        print(_line(r), flush=True)
    out.mkdir(parents=True, exist_ok=True)
    if not a.no_plots:
        _plots(res, out)
    saved = save_mirror_design(a.save or out / "design.json", res[0])
    (out / "summary.json").write_text(json.dumps(
        dict(model=type(model).__name__, vary=vary, steps=steps, grid=grid,
             learning_rate=lr, design_file=str(saved),
             results=[_summary(r) for r in res]), indent=2))
    print(f"wrote {out / 'summary.json'}, {saved}" + ("" if a.no_plots else " and PNGs"),
          flush=True)
    return 0
