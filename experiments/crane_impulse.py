"""The damped extra-insensitive family and the shaper-comparison view (issues 20 and 19).

- ``damped-ei``: EI, 2-hump EI and 3-hump EI designed for damping ratios 0 ... 0.3 by
  solving their defining constraints (`EI.design`): the residual vibration at the design
  frequency, the 5 % insensitivity band and the duration for each damping ratio, what the
  undamped design leaves on the damped mode, and how far each family exists at V = 5 %.
- ``shaper-comparison``: `crane.compare_shapers` on the full-scale crane, a 40 m transfer at
  a 30 m cable with +-10 % cable-length error, criterion 50 mm 5 s after the stop (linear
  pendulum model): every candidate's move time and worst residual, and the recommendation.

No dissertation values: these quantities are beyond the text (rows are "computed").
"""

import numpy as np

from jaxshape import crane
from jaxshape.numerics import RESULTS
from jaxshape.report import compare, experiment, figure_style

FAMILY = (crane.EI(), crane.TwoHumpEI(), crane.ThreeHumpEI())
ZETAS = (0.0, 0.05, 0.1, 0.2, 0.3)
R_MAX = 3.0  # band search range in omega / omega_design (damped bands can reach past 2)


def _key(name):
    return name.replace(" ", "")


@experiment("damped-ei", title="The damped EI family: constraint-solved designs, 5 % bands")
def damped_ei(ctx):
    rows = []
    plt = figure_style()
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharey=True, layout="constrained")
    r = np.linspace(0.3, R_MAX, 1351)
    for ax, s in zip(axes, FAMILY):
        k, tol = _key(s.name), s.tolerance
        for z in ZETAS:
            d = s.design(z)
            V = np.asarray(crane.residual_vibration(s, 1.0, r, z))
            ax.plot(r, 100 * V, label=f"zeta = {z:g}")
            v1 = float(crane.residual_vibration(s, 1.0, 1.0, z))
            lo, hi = crane.insensitivity_band(s, 0.05, R_MAX, zeta=z)
            case = f"damped-ei/{k}/zeta={z:g}"
            rows += [
                compare(f"{case}/residual_at_design", f"{s.name}: residual vibration at the "
                        "design frequency (fraction)", v1,
                        note=f"tolerance {tol:g}; the design puts "
                        + ("a zero" if s.name == "2-hump EI" else "a hump") + " there"),
                compare(f"{case}/band_lo", "5 % band lower edge omega/omega_design", lo),
                compare(f"{case}/band_hi", "5 % band upper edge omega/omega_design", hi,
                        note=(f"not reached below {R_MAX:g}: V -> A_N = "
                              f"{float(d.amplitudes[-1]):.3g} < 5 % as omega -> infinity"
                              if hi >= R_MAX - 1e-9 else "")),
                compare(f"{case}/band_width", "5 % band width (r_hi - r_lo)", hi - lo),
                compare(f"{case}/duration", "shaper duration t_N / T (T = 2 pi / omega)",
                        float(d.times_per_period[-1]), unit="T"),
                compare(f"{case}/A1", "first impulse A_1", float(d.amplitudes[0])),
            ]
            if z > 0:  # the old behaviour: the undamped design on the damped mode
                v0 = float(crane.residual_vibration(s, 1.0, 1.0, z, design_zeta=0.0))
                rows.append(compare(f"{case}/undamped_design_residual", "residual at the "
                                    "design frequency of the UNDAMPED design on this mode", v0))
        ref = s.design(0.2)
        V0 = np.asarray(crane.residual_vibration(s, 1.0, r, 0.2, design_zeta=0.0))
        ax.plot(r, 100 * V0, "k--", lw=1, label="undamped design, zeta = 0.2")
        ax.plot(np.asarray(ref.hump_ratios), 100 * np.full(len(ref.hump_ratios), tol), "kv",
                ms=5, label="humps (zeta = 0.2)")
        ax.axhline(100 * tol, ls=":", c="k", lw=1)
        ax.set_title(s.name)
        ax.set_xlabel("actual / design frequency [1]")
        ax.set_ylim(0, 30)
        # how far a positive solution exists at this tolerance (continuation's reach)
        far = s.design(s.max_damping, throw=False)
        exists = bool(far.result == RESULTS.successful)
        rows.append(compare(f"damped-ei/{k}/max_damping_ratio", f"{s.name} (V = {tol:g}): "
                            "largest damping ratio with a solution", float(far.solved_zeta),
                            note=("solved up to the validated limit" if exists else
                                  "continuation's reach (step 1e-4): beyond it the upper "
                                  "outer zero leaves to infinite frequency as the last two "
                                  "impulses merge")))
        ctx.progress(f"{s.name}: done")
    axes[0].set_ylabel("residual vibration [% of unshaped]")
    handles, labels = axes[-1].get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside lower center", ncol=len(labels), fontsize=8,
               frameon=False)
    ctx.savefig(fig, "damped-ei.png")
    return rows


@experiment("shaper-comparison", title="Shaper comparison on the crane (linear pendulum view)")
def shaper_comparison(ctx):
    rows = []
    params = crane.CraneParams.full_scale()
    cands = dict(crane.SHAPER_CATALOGUE)
    cands["EI 1 %"] = crane.EI(tolerance=0.01)
    cands["2-hump EI 1 %"] = crane.TwoHumpEI(tolerance=0.01)
    cmp = crane.compare_shapers(params, 30.0, length_error=0.1, num=41, distance=40.0,
                                candidates=cands, max_residual=0.05, settle_time=5.0)
    ctx.progress("\n" + repr(cmp))
    case = "shaper-comparison/40m-L30"
    for i, n in enumerate(cmp.names):
        k = _key(n).replace("%", "pct")
        rows += [compare(f"{case}/{k}/move_time", f"{n}: transfer time", float(cmp.move_time_s[i]),
                         unit="s"),
                 compare(f"{case}/{k}/worst_residual", f"{n}: worst residual sway over "
                         "+-10 % cable length, 5 s after the stop (linear pendulum)",
                         float(cmp.worst_residual_m[i]), unit="m")]
    rows += [compare(f"{case}/unshaped/worst_residual", "rigid-body move: worst residual",
                     float(np.max(np.asarray(cmp.unshaped_residual_m))), unit="m"),
             compare(f"{case}/recommended", "fastest shaper meeting 50 mm at every sampled "
                     "cable length", cmp.recommended or "none",
                     note="linear pendulum at the crane's (3.22) frequency; fixed cable "
                     "length; check on the four-bar with simulate")]
    fig = crane.plot_shaper_comparison(cmp)
    ctx.savefig(fig, "shaper-comparison.png")
    return rows
