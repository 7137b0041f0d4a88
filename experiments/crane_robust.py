"""Robust crane commands that meet the industrial criterion despite cable-length error
(issue 20, "Robust designs that meet the criterion"; dissertation Section 3.3's transfers).

Criterion: the payload within +-50 mm of rest from 5 s after the trolley stops. Metric
(`jaxshape.crane.residual_after_stop`): max |x(t)| over [t_stop + 5 s, t_stop + 5 s + W],
x the payload CG's horizontal offset from the (stopped) trolley on the four-bar model, W two
periods of the slowest sample (the sway is then a free oscillation: its maximum over two
periods is its maximum for all later times).

Uncertainty: cable-length error e in [-10 %, +10 %]: the true cable length is
(1 + e) L(t) for the planned L(t) during the whole transfer. The robust command is
designed on 7 errors (-10 % ... +10 %) and checked on 21 (every 1 %); every other shaper is
designed for the nominal plant: ZV, ZVD, EI and 2-hump EI convolved with the rigid-body
command at the linear frequency of the cable length when the trolley starts
(`Convolved(...)`), and the plain double-step shaper (`DoubleStep()`, which follows the
hoisting).

Transfers (full-scale crane, `CraneParams.full_scale()`, trolley 0.5 m/s^2 / 3 m/s, hoist
0.75 m/s^2 / 1.5 m/s from t = 0, trolley from t = 2 s):
- 40m-30-22: 40 m transfer hoisting the cable from 30 m to 22 m (issue 20);
- fig-3.14 / 3.15 / 3.16: the 50 m transfers of Figs 3.14-3.16 (CG depth 35 -> 20 m,
  20 -> 35 m, 35 -> 20 -> 25 m, the same hoist assumptions as those experiments).
"""

import numpy as np

from jaxshape.crane import (
    EI,
    ZV,
    ZVD,
    Convolved,
    CraneParams,
    DoubleStep,
    HoistPlan,
    RobustOptimizer,
    TrolleyLimits,
    TwoHumpEI,
    optimize_robust,
    residual_after_stop,
    uncertainty_samples,
)
from jaxshape.report import compare, experiment, figure_style

TOLERANCE = 0.05  # [m] +-50 mm
SETTLE = 5.0  # [s] after the trolley stops
START = 2.0  # [s] trolley start (the hoist accelerates over the first 2 s)

# key: (distance [m], lengths [m], lengths are CG depths?, title)
TRANSFERS = {
    "40m-30-22": (40.0, [30.0, 22.0], False, "40 m, cable 30 -> 22 m"),
    "fig-3.14": (50.0, [35.0, 20.0], True, "50 m, CG depth 35 -> 20 m (Fig 3.14)"),
    "fig-3.15": (50.0, [20.0, 35.0], True, "50 m, CG depth 20 -> 35 m (Fig 3.15)"),
    "fig-3.16": (50.0, [35.0, 20.0, 25.0], True, "50 m, CG depth 35 -> 20 -> 25 m (Fig 3.16)"),
}
SHAPERS = {"ZV": ZV(), "ZVD": ZVD(), "EI": EI(), "2-hump EI": TwoHumpEI()}


def _plan(p, lengths, cg_depth):
    L = [float(p.cable_length_for_cg_depth(x)) if cg_depth else x for x in lengths]
    return HoistPlan.moves(p, L[0], L[1:], max_acceleration=0.75, max_velocity=1.5)


@experiment("sec-3.3-robust", title="Robust commands meeting +-50 mm within 5 s under +-10 % "
                                    "cable-length error, vs ZV / ZVD / EI / 2-hump EI / DS")
def robust_criterion(ctx):
    p = CraneParams.full_scale()
    lim = TrolleyLimits.of(p)
    keys = list(TRANSFERS) if not ctx.quick else ["40m-30-22"]
    design_err = np.linspace(-0.1, 0.1, 7 if not ctx.quick else 3)
    check_err = np.linspace(-0.1, 0.1, 21 if not ctx.quick else 5)
    design_samples = uncertainty_samples(p, design_err)
    check_samples = uncertainty_samples(p, check_err)
    rows, curves = [], {}
    for key in keys:
        S, lengths, cg, title = TRANSFERS[key]
        plan = _plan(p, lengths, cg)
        res = optimize_robust(p, S, plan, lim, design_samples, start=START, tolerance=TOLERANCE,
                              settle=SETTLE, progress=_every(ctx),
                              optimizer=RobustOptimizer(steps=80 if not ctx.quick else 8))
        profiles = {name: Convolved(s).command(p, S, plan, lim, start=START).trolley
                    for name, s in SHAPERS.items()}
        profiles["DS"] = DoubleStep().command(p, S, plan, lim, start=START).trolley
        profiles["robust"] = res.profile
        curves[key] = {}
        for name, prof in profiles.items():
            r, t_stop = residual_after_stop(p, prof, plan, check_samples, settle=SETTLE)
            worst = float(np.max(r))
            curves[key][name] = (t_stop - START, 1e3 * r)
            base = f"sec-3.3-robust/{key}/{name}"
            meets = worst <= TOLERANCE
            rows += [
                compare(f"{base}/worst_residual_mm", f"{name}: worst residual over the "
                        f"{len(check_err)} cable errors in +-10 % ({title})", 1e3 * worst,
                        unit="mm", note=f"meets +-50 mm within 5 s at every error: {meets}; "
                        f"nominal {1e3 * float(r[len(r) // 2]):.1f} mm"),
                compare(f"{base}/move_time_s", f"{name}: move time (trolley start to stop)",
                        t_stop - START, unit="s"),
            ]
            ctx.progress(f"{key} {name}: move {t_stop - START:.2f} s, worst {1e3 * worst:.1f} mm")
        t_rob = curves[key]["robust"][0]
        rows += [
            compare(f"sec-3.3-robust/{key}/robust/meets_criterion",
                    "robust command meets 50 mm within 5 s at every checked error (1 = yes)",
                    float(np.max(curves[key]["robust"][1]) <= 1e3 * TOLERANCE)),
            compare(f"sec-3.3-robust/{key}/robust/time_saved_vs_ZVD_s",
                    "ZVD's move time minus the robust command's", curves[key]["ZVD"][0] - t_rob,
                    unit="s"),
            compare(f"sec-3.3-robust/{key}/robust/adam_step", "Adam iterate returned "
                    "(the fastest that passed the check)", res.step),
            compare(f"sec-3.3-robust/{key}/robust/initial_worst_residual_mm",
                    "linear-model start design: worst residual over the design errors",
                    1e3 * res.initial_worst_residual, unit="mm",
                    note=f"its move time {res.initial_move_time:.2f} s"),
        ]
    _figure(ctx, keys, curves, check_err)
    return rows


def _every(ctx, k=10):
    """The progress convention's callable, a status line to ``ctx`` every ``k`` steps."""
    def progress(done, total, message):
        if done % k == 1 or done == total:
            ctx.progress(f"{done}/{total}: {message}")
    return progress


def _figure(ctx, keys, curves, errs):
    plt = figure_style()
    ncol = 2 if len(keys) > 1 else 1
    nrow = -(-len(keys) // ncol)
    fig, axes = plt.subplots(nrow, ncol, figsize=(7.6 * ncol, 4.0 * nrow), squeeze=False,
                             constrained_layout=True)
    for ax, key in zip(axes.ravel(), keys):
        for name, (t, r) in curves[key].items():
            style = dict(lw=2.2, c="k") if name == "robust" else dict(lw=1.2)
            ax.semilogy(100 * errs, np.maximum(r, 1e-2), "o-", ms=3,
                        label=f"{name} ({t:.1f} s)", **style)
        ax.axhline(1e3 * TOLERANCE, ls=":", c="r", label="criterion 50 mm")
        ax.set_title(TRANSFERS[key][3], fontsize=9)
        ax.set_xlabel("cable-length error [%]")
        ax.set_ylabel("max |sway| from 5 s after the stop [mm]")
        # outside the axes: the curves fill the whole error range
        ax.legend(fontsize=7, title="shaper (move time)", title_fontsize=7,
                  loc="upper left", bbox_to_anchor=(1.01, 1.0))
    for ax in axes.ravel()[len(keys):]:
        ax.set_visible(False)
    ctx.savefig(fig, "sec-3.3-robust.png")
