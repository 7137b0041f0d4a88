"""Delayed-position feedback: Figs 3.6-3.8 (Section 3.2) and Figs 4.5-4.6 (Section 4.3).

Stability of (3.11) from its characteristic roots (`jaxshape.crane.rightmost_root`, vmapped),
the boundaries (3.19)-(3.20) for both signs of K (seed erratum), the hybrid shaper + feedback
transfer of Fig. 3.8 on the four-bar model, and a seeded operator-in-the-loop session on the
1:10 model with the neutral delay equation solved by `jaxshape.numerics.solve_delay`.
"""

import math

import jax
import jax.numpy as jnp
import numpy as np

import jaxshape.crane as M
from jaxshape.crane import (DelayedFeedback, DelaySolverOptions, characteristic, check_gain,
                            linear_coefficients, max_damping, pocket_optima, rightmost_root,
                            simulate_feedback, stability_boundaries, stability_chart,
                            trace_pocket_boundary, tune_feedback)
from jaxshape.crane import random_operator, settling_report, settling_times
from jaxshape.crane import CraneParams
from jaxshape.crane import simulate
from jaxshape.numerics import solve_delay
from jaxshape.report import compare, experiment, figure_style

NU = 0.0033  # relative damping of Fig. 3.6 (text)
# Dissertation values: references only.
FIG_3_8 = dict(residual=1.25, sway_after=0.05, K=0.4, gamma=0.28)
FIG_4_5_MAX_SWAY = 0.25
FIG_4_6_SETTLE = 4.0


def _linear_311(t, y, yd, dyd, args):
    """(3.11) as a first-order neutral system in omega_o time units: y = (phi, phidot)."""
    K, gamma, nu = args
    acc = -2 * nu * y[1] - y[0] - K * (dyd[1] + 2 * nu * yd[1])
    return jnp.stack([y[1], acc])


def _history(t):
    return jnp.stack([jnp.cos(t), -jnp.sin(t)])


def _decay_rate(K, gamma, nu, t_end=None):
    """Decay rate of a simulation of (3.11) (peak envelope fit over the second half)."""
    tau = 2 * math.pi * gamma
    n_int = int(math.ceil((t_end or 60.0) / tau))
    sol = solve_delay(_linear_311, 0.0, None, _history, tau, (K, gamma, nu),
                      steps_per_delay=24, n_intervals=n_int)
    ts, y = np.asarray(sol.ts), np.asarray(sol.ys)
    amp = np.sqrt(y[:, 0] ** 2 + y[:, 1] ** 2)
    # upper envelope: maxima over windows of 5 / omega_o (two nearly tied roots beat, and a
    # fit through the beating minima would be biased)
    m = ts > 0.5 * ts[-1]
    tw, aw = ts[m], amp[m]
    edges = np.arange(tw[0], tw[-1], 5.0)
    pk_t, pk_a = [], []
    for a, b in zip(edges[:-1], edges[1:]):
        w = (tw >= a) & (tw < b)
        i = np.argmax(aw[w])
        pk_t.append(tw[w][i])
        pk_a.append(aw[w][i])
    return np.polyfit(pk_t, np.log(pk_a), 1)[0]


@experiment("fig-3.6", title="Stability pockets of delayed-position feedback, nu = 0.0033")
def fig_3_6(ctx):
    plt = figure_style()
    n = 121 if ctx.quick else 301
    K = np.linspace(-0.999, 0.999, n)
    g = np.linspace(0.004, 2.0, n)
    ctx.progress(f"rightmost roots on a {n}x{n} grid")
    ch = stability_chart(NU, K, g)
    sig = np.asarray(ch.sigma)
    lam = np.linspace(0.02, 8.0, 4000)
    bounds = stability_boundaries(NU, lam, j_max=5)
    # every analytic boundary point must be a root on the imaginary axis of (3.11)
    resid = 0.0
    for s, (kk, gg) in bounds.items():
        for j in range(gg.shape[0]):
            r = characteristic(1j * lam, kk, gg[j], NU)
            resid = max(resid, float(jnp.max(jnp.abs(r))))
    # continuation of the first pocket's boundary, both ways from gamma = 0.2
    ctx.progress("continuation of the first pocket boundary")
    up = trace_pocket_boundary(NU, 0.4, 0.2, ds=0.01, gamma_max=0.8, direction=1)
    down = trace_pocket_boundary(NU, 0.4, 0.2, ds=0.01, gamma_max=0.8, direction=-1)
    path = np.concatenate([down[::-1], up[1:]])
    # each traced point against (3.19)-(3.20) at the frequency of its crossing root
    zs = np.asarray(jax.vmap(lambda k, gm: rightmost_root(k, gm, NU))(
        jnp.asarray(path[:, 0]), jnp.asarray(path[:, 1])))
    lam_c = np.abs(zs.imag)
    bnd = stability_boundaries(NU, lam_c, j_max=6)
    d = []
    for i, (k, gm) in enumerate(path):
        s_ = 1 if k > 0 else -1
        kk, gg = bnd[s_]
        d.append(max(abs(k - float(kk[i])), float(np.min(np.abs(gm - np.asarray(gg[:, i]))))))
    d = np.array(d)
    sig_path = float(np.max(np.abs(zs.real)))

    ctx.progress("maximum damping in every pocket of the chart")
    pockets = pocket_optima(ch)

    fig, ax = plt.subplots(figsize=(7, 5.5))
    ax.contourf(K, g, (sig < 0).astype(float), levels=[0.5, 1.5], colors=["#9ecae1"])
    for j, pk in enumerate(pockets):
        ko, go = float(pk.optimum.K), float(pk.optimum.gamma)
        ax.plot([ko], [go], "o", color="tab:green", ms=5,
                label="max damping in each pocket" if j == 0 else None)
    for s, (kk, gg) in bounds.items():
        for j in range(gg.shape[0]):
            ax.plot(np.asarray(kk), np.asarray(gg[j]), "-", lw=0.7,
                    color="k" if s > 0 else "tab:red",
                    label=(f"(3.19)-(3.20), K {'>' if s > 0 else '<'} 0" if j == 0 else None))
    ax.plot(path[:, 0], path[:, 1], "--", color="tab:orange", lw=2,
            label="first pocket, continuation")
    ax.plot([FIG_3_8["K"]], [FIG_3_8["gamma"]], "k*", ms=10, label="Fig. 3.8 (K, tau/T)")
    ax.set(xlim=(-1, 1), ylim=(0, 2), xlabel="gain K = khat / k3 [1]",
           ylabel="delay gamma = tau_d / T [1]",
           title="Stability pockets (shaded: all roots Re s < 0), nu = 0.0033")
    ax.legend(loc="upper left", fontsize=7)
    ctx.savefig(fig, "fig-3.6.png")

    neg = sig[:, K < 0]
    rows = [
        compare("fig-3.6/chart/stable_fraction", "stable fraction of abs(K) < 1, 0 < gamma < 2",
                float(np.mean(sig < 0)), note=f"{n}x{n} grid of rightmost roots"),
        compare("fig-3.6/chart/stable_fraction_negative_K", "stable fraction for K < 0",
                float(np.mean(neg < 0)),
                note="pockets with K < 0 exist (seed erratum: (3.19)'s leading minus keeps "
                     "only one family)"),
        compare("fig-3.6/boundaries/residual", "max abs D(i lambda) on (3.19)-(3.20), both signs",
                resid, note="both families are exact imaginary-axis roots of (3.11)"),
        compare("fig-3.6/continuation/points", "points traced on the first pocket boundary",
                float(len(path))),
        compare("fig-3.6/continuation/max_distance_to_3.19", "max abs(K - K(lambda)), abs(gamma - "
                "gamma_j(lambda)) of traced points vs (3.19)-(3.20)", float(d.max()),
                note="lambda = Im of the rightmost root at the traced point"),
        compare("fig-3.6/continuation/max_abs_sigma", "max abs(sigma) along the traced boundary",
                sig_path, unit="omega_o"),
        compare("fig-3.6/first-pocket/gamma_max_at_small_K", "largest gamma of the traced "
                "first-pocket boundary", float(path[:, 1].max())),
        compare("fig-3.6/pockets/count", "pockets in the chart (connected sets with sigma < "
                "-nu)", float(len(pockets)), note="abs(K) < 1, 0 < gamma < 2"),
    ]
    for j, pk in enumerate(pockets, 1):
        o = pk.optimum
        ko, go, so, lo = float(o.K), float(o.gamma), float(o.sigma), float(o.lam)
        kg, gg, sg = pk.start
        rows.append(compare(
            f"fig-3.6/pocket-{j}/max_damping", f"max -sigma in pocket {j} (gradient ascent)",
            -so, unit="omega_o",
            note=f"K = {ko:.4f}, gamma = {go:.4f}, lambda = {lo:.4f}; started at the best grid "
                 f"cell K = {kg:.3f}, gamma = {gg:.3f} (-sigma {-sg:.4f}); pocket spans K "
                 f"{pk.K_range[0]:.3f}..{pk.K_range[1]:.3f}, gamma "
                 f"{pk.gamma_range[0]:.3f}..{pk.gamma_range[1]:.3f}, {pk.cells} cells; "
                 f"optimum inside its pocket: {pk.inside}"))
    return rows


@experiment("fig-3.7", title="Damping sigma over the first stability pocket")
def fig_3_7(ctx):
    plt = figure_style()
    n = 81 if ctx.quick else 201
    K = np.linspace(0.002, 0.998, n)
    g = np.linspace(0.002, 0.55, n)
    ch = stability_chart(NU, K, g)
    sig = np.asarray(ch.sigma)
    i = np.nanargmin(sig)
    ctx.progress("gradient ascent on the damping (implicit derivative of the rightmost root)")
    opt = max_damping(NU, 0.4, 0.28)
    z38 = complex(rightmost_root(FIG_3_8["K"], FIG_3_8["gamma"], NU))
    pts = [(0.4, 0.28), (0.2, 0.25), (0.6, 0.15), (float(opt.K), float(opt.gamma))]
    if ctx.quick:
        pts = pts[:2]
    rows = []
    fig, ax = plt.subplots(figsize=(7, 5.5))
    c = ax.contourf(K, g, np.where(sig < 0, -sig, np.nan), 24, cmap="Greys")
    fig.colorbar(c, label="damping -sigma [omega_o]")
    path = np.asarray(opt.path)
    ax.plot(path[:, 0], path[:, 1], "-", color="tab:orange", lw=1, label="gradient ascent")
    ax.plot([float(opt.K)], [float(opt.gamma)], "o", color="tab:orange",
            label=f"max damping: K={float(opt.K):.3f}, gamma={float(opt.gamma):.3f}")
    ax.plot([0.4], [0.28], "k*", ms=10, label="Fig. 3.8: K = 0.4, gamma = 0.28")
    ax.set(xlabel="gain K [1]", ylabel="delay tau_d / T [1]",
           title="Damping of the rightmost root, first pocket (nu = 0.0033)")
    ax.legend(fontsize=7)
    ctx.savefig(fig, "fig-3.7.png")
    rows += [
        compare("fig-3.7/grid/max_damping", "max -sigma on the grid", -float(sig.flat[i]),
                unit="omega_o", note=f"at K = {K[i % n]:.3f}, gamma = {g[i // n]:.3f}"),
        compare("fig-3.7/optimized/max_damping", "max -sigma by gradient ascent",
                -float(opt.sigma), unit="omega_o",
                note="rightmost root's implicit gradient, Adam; the optimum is a tie between "
                     "the pendulum root and a neutral-chain root"),
        compare("fig-3.7/optimized/K", "gain of max damping", float(opt.K)),
        compare("fig-3.7/optimized/gamma", "delay of max damping", float(opt.gamma),
                unit="T"),
        compare("fig-3.7/K0.4-gamma0.28/sigma", "sigma at Fig. 3.8's (K, gamma)", z38.real,
                unit="omega_o", note=f"lambda = {z38.imag:.4f}"),
    ]
    for i_pt, (k, gm) in enumerate(pts):
        z = complex(rightmost_root(k, gm, NU))
        # at the optimum several roots nearly tie (a cluster within 1e-3): the envelope
        # converges slowly, so that point gets a longer window
        t_end = 150.0 if i_pt == 3 else 60.0
        rate = _decay_rate(k, gm, NU, t_end)
        rows.append(compare(f"fig-3.7/simulation-check/K{k:.3f}-gamma{gm:.3f}",
                            "simulated decay rate of (3.11) minus sigma", rate - z.real,
                            unit="omega_o",
                            note=f"simulated {rate:.6f}, rightmost root sigma {z.real:.6f}; "
                                 "neutral DDE solver, envelope fit over the 2nd half of "
                                 f"{t_end:.0f}/omega_o"))
    return rows


def _offset_x(model, params, sol):
    return np.asarray(jax.vmap(lambda y, L: model.payload_position(y, L, params)[0])(
        sol.ys, sol.cable_length))


@experiment("fig-3.8", title="Hybrid input shaping + delayed feedback, L = 16.5 m")
def fig_3_8(ctx):
    from jaxshape.crane import HoistPlan, SingleStep, TrolleyLimits

    plt = figure_style()
    # Section 3.1 assumes n = 1 coast cycle; its acceleration (1.13 m/s^2) exceeds the
    # full-scale preset's 0.5 m/s^2, so the limits are lifted for this figure.
    p = CraneParams.full_scale(max_trolley_acceleration=math.inf,
                               max_trolley_velocity=math.inf)
    L_design, L_true = 17.5, 16.5
    p0 = CraneParams.full_scale()
    cmd = SingleStep("NDP", coast_cycles=1).command(p0, 50.0, HoistPlan.constant(p0, L_design),
                                                    TrolleyLimits.of(p0))
    t3 = float(cmd.end_time)
    model = M.FourBar()
    w_d, _ = linear_coefficients(p, L_design)
    w_t, b_t = linear_coefficients(p, L_true)
    T_design = 2 * math.pi / float(w_d)
    c4 = float(b_t * p.vertical_cable_projection(L_true))
    horizon = t3 + (12.0 if ctx.quick else 25.0)
    ctx.progress(f"shaped transfer ends at {t3:.2f} s; open loop")
    ts_ol = np.linspace(0.0, horizon, 1500)
    ol = simulate(model, p, cmd.trolley, L_true, (0.0, horizon), saveat=ts_ol)
    x_ol = np.asarray(ol.payload_offset[:, 0])
    after = ts_ol >= t3
    res_ol = float(np.abs(x_ol[after]).max())

    def run(K, gamma, ramp):
        fb = DelayedFeedback(gain=K, delay=gamma * T_design, switch_on=t3, ramp=ramp)
        sol = simulate_feedback(model, p, cmd.trolley, L_true, fb, (0.0, horizon),
                                solver_options=DelaySolverOptions(steps_per_delay=24))
        x = _offset_x(model, p, sol)
        ts = np.asarray(sol.ts)
        return ts, x, sol

    ctx.progress("feedback K = 0.4, tau = 0.28 T from the end of the maneuver")
    ts_fb, x_fb, sol_fb = run(FIG_3_8["K"], FIG_3_8["gamma"], 0.0)
    m45 = ts_fb >= t3 + 4.5
    sway45 = float(np.abs(x_fb[m45]).max())
    tail = ts_fb >= horizon - 2 * T_design
    res_fb = float(np.abs(x_fb[tail]).max())
    # the damping the text's figure needs, and what the first pocket offers
    need = math.log(res_ol / FIG_3_8["sway_after"]) / 4.5
    opt = max_damping(NU, 0.4, 0.28)
    offer = -float(opt.sigma) * float(w_t)
    z_lit = complex(rightmost_root(c4 * FIG_3_8["K"], FIG_3_8["gamma"] * T_design
                                   * float(w_t) / (2 * math.pi), 0.0))
    ctx.progress(f"optimized loop gain {float(opt.K):.3f}, gamma {float(opt.gamma):.3f}")
    ts_o, x_o, sol_o = run(float(opt.K) / c4, float(opt.gamma) * (2 * math.pi / float(w_t))
                           / T_design, 0.0)
    sway45_o = float(np.abs(x_o[ts_o >= t3 + 4.5]).max())
    ts_r, x_r, sol_r = run(FIG_3_8["K"], FIG_3_8["gamma"], T_design / 4)
    sway45_r = float(np.abs(x_r[ts_r >= t3 + 4.5]).max())

    def time_below(ts, x, level):
        """Time after switch-on from which |x| stays below level (nan: not within horizon)."""
        m = ts >= t3
        above = np.nonzero(np.abs(x[m]) >= level)[0]
        if above.size == 0:
            return 0.0
        if above[-1] == m.sum() - 1:
            return math.nan
        return float(ts[m][above[-1] + 1] - t3)

    t05 = time_below(ts_fb, x_fb, FIG_3_8["sway_after"])
    sway5 = float(np.abs(x_fb[ts_fb >= t3 + 5.0]).max())
    # (3.11) with the loop gain itself = 0.4 (erratum: the four-bar multiplies K by c4)
    ctx.progress("loop gain c4 K = 0.4")
    ts_l, x_l, _ = run(FIG_3_8["K"] / c4, FIG_3_8["gamma"], 0.0)
    sway45_l = float(np.abs(x_l[ts_l >= t3 + 4.5]).max())
    t05_l = time_below(ts_l, x_l, FIG_3_8["sway_after"])

    # tune (K, tau) for the finite-time objective by gradient THROUGH the delay simulation
    starts = [(FIG_3_8["K"], FIG_3_8["gamma"] * T_design)]
    if not ctx.quick:
        starts.append((float(opt.K) / c4, float(opt.gamma) * 2 * math.pi / float(w_t)))
    tuned = []
    for k0, d0 in starts:
        ctx.progress(f"tuning (K, tau) for the sway after 4.5 s from K = {k0:.3f}, "
                     f"tau = {d0 / T_design:.3f} T")
        tr = tune_feedback(model, p, cmd.trolley, L_true,
                           DelayedFeedback(gain=k0, delay=d0, switch_on=t3, ramp=0.0), t3 + 4.5,
                           t3 + 4.5 + T_design, steps=6 if ctx.quick else 25,
                           delay_bounds=(0.1 * T_design, 0.6 * T_design))
        tuned.append(tr)
    tr = min(tuned, key=lambda r: float(r.objective))
    K_tu, g_tu = float(tr.gain), float(tr.delay) / T_design
    ts_t, x_t, _ = run(K_tu, g_tu, 0.0)
    sway45_t = float(np.abs(x_t[ts_t >= t3 + 4.5]).max())
    res_t = float(np.abs(x_t[ts_t >= horizon - 2 * T_design]).max())
    sig_t = check_gain(c4 * K_tu, g_tu * T_design * float(w_t) / (2 * math.pi), 0.0,
                       warn=False)
    # the best gain for the 4.5 s objective at tau = 0.28 T (same grid: no recompile)
    scan = []
    if not ctx.quick:
        ctx.progress("gain sweep at tau = 0.28 T")
        Ks = np.linspace(0.1, 0.5, 8)  # loop gains 0.12-0.59: inside the pocket at 0.29 T
        vals = []
        for K in Ks:
            ts_k, x_k, _ = run(float(K), FIG_3_8["gamma"], 0.0)
            vals.append(float(np.abs(x_k[ts_k >= t3 + 4.5]).max()))
        vals = np.array(vals)
        ib = int(np.argmin(vals))
        scan = [compare("fig-3.8/gain-sweep/best_sway_after_4.5s_m", "smallest sway 4.5 s after "
                        "switch-on over K in [0.1, 0.5], tau = 0.28 T", float(vals[ib]),
                        unit="m", note=f"at K = {Ks[ib]:.3f} (loop gain {c4 * Ks[ib]:.3f}); "
                                       "8 gains: " + ", ".join(f"{v:.3f}" for v in vals))]

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(8, 8), sharex=True)
    acc_ol = np.asarray(cmd.trolley.acceleration(jnp.asarray(ts_ol)))
    a1.plot(ts_ol, acc_ol, label="IS (NDP shaper, L = 17.5 m)")
    a1.plot(ts_fb, np.asarray(sol_fb.trolley_acceleration), "--",
            label="IS + FB (K = 0.4, tau = 0.28 T)")
    a1.set(ylabel="trolley acceleration [m/s^2]", title="Fig. 3.8 (a) input acceleration")
    a1.legend(fontsize=8)
    a2.plot(ts_ol, x_ol, label="IS only")
    a2.plot(ts_fb, x_fb, label="IS + FB, K = 0.4, tau = 0.28 T")
    a2.plot(ts_o, x_o, label=f"IS + FB, max-damping loop gain {float(opt.K):.3f}, "
                             f"gamma {float(opt.gamma):.3f}")
    a2.plot(ts_t, x_t, label=f"IS + FB, tuned for 4.5 s by gradient: K = {K_tu:.3f}, "
                             f"tau = {g_tu:.3f} T")
    a2.axvline(t3, color="k", lw=0.5)
    a2.axvline(t3 + 4.5, color="k", lw=0.5, ls=":")
    a2.plot([t3 + 4.5], [FIG_3_8["sway_after"]], "kv", label="text: < 0.05 m after 4.5 s")
    a2.plot([t3], [FIG_3_8["residual"]], "k^", label="text: IS residual ~ 1.25 m")
    a2.set(xlabel="time [s]", ylabel="payload sway (CG offset) [m]",
           title="Fig. 3.8 (b) sway, four-bar model, payload cable 16.5 m")
    # below the axes: inside, it covered the controlled sway curves
    a2.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    ctx.savefig(fig, "fig-3.8.png")

    why = (f"the first pocket's best damping is {offer:.3f} 1/s (sigma = {float(opt.sigma):.3f} "
           f"omega_o; the other pockets damp less, fig-3.6/pocket-* rows); reaching 0.05 m "
           f"in 4.5 s from {res_ol:.2f} m needs {need:.3f} 1/s")
    return [
        compare("fig-3.8/without-feedback/residual_m", "residual sway, shaper only",
                res_ol, FIG_3_8["residual"], unit="m", tolerance=0.05,
                note="NDP single-step shaper (n = 1) for a 17.5 m cable, four-bar model with a "
                     f"16.5 m cable; maneuver ends at {t3:.2f} s"),
        compare("fig-3.8/with-feedback/sway_after_4.5s_m", "sway 4.5 s after switch-on",
                sway45, FIG_3_8["sway_after"], unit="m", tolerance=0.0,
                reason=why + " (upper bound in the text)",
                note="K = 0.4 (khat = K k3), tau = 0.28 T(17.5 m), switched on at the end; "
                     f"the four-bar's loop gain is c4 K = {c4 * 0.4:.3f} (c4 = {c4:.4f}), "
                     f"rightmost root sigma = {z_lit.real:.4f} omega_o"),
        compare("fig-3.8/with-feedback/residual_m", "sway in the last 2 periods, with feedback",
                res_fb, unit="m", note=f"horizon {horizon - t3:.0f} s after the maneuver"),
        compare("fig-3.8/with-feedback/peak_acceleration", "peak trolley acceleration with FB",
                float(np.abs(np.asarray(sol_fb.trolley_acceleration)[ts_fb > t3]).max()),
                unit="m/s^2"),
        compare("fig-3.8/with-feedback/required_damping", "decay rate needed for the text",
                need, unit="1/s", note=why),
        compare("fig-3.8/first-pocket/max_damping", "best damping in the first pocket",
                offer, unit="1/s", note=f"at 16.5 m (omega_o = {float(w_t):.4f} rad/s)"),
        compare("fig-3.8/optimized/sway_after_4.5s_m", "sway 4.5 s after switch-on, optimized",
                sway45_o, unit="m",
                note=f"loop gain c4 K = {float(opt.K):.4f}, tau = {float(opt.gamma):.4f} T"),
        compare("fig-3.8/ramped/sway_after_4.5s_m", "sway 4.5 s after, K=0.4 ramped in T/4",
                sway45_r, unit="m", note="C^2 switch-on (no jump in trolley acceleration)"),
        compare("fig-3.8/with-feedback/time_to_0.05m_s", "time after switch-on (= end of the "
                "maneuver) from which the sway stays below 0.05 m", t05, 4.5, unit="s",
                tolerance=0.0, reason="upper bound in the text (4.5 s; 5 s in the conclusions)",
                note="K = 0.4, tau = 0.28 T, switched on at the end of the maneuver"),
        compare("fig-3.8/with-feedback/sway_after_5s_m", "sway 5 s after switch-on (the "
                "conclusions' wording)", sway5, unit="m"),
        compare("fig-3.8/loop-gain-0.4/sway_after_4.5s_m", "sway 4.5 s after switch-on with "
                "khat = 0.4 k3 / c4 (loop gain of (3.11) exactly 0.4)", sway45_l, unit="m",
                note=f"time to stay below 0.05 m: {t05_l:.2f} s; c4 = {c4:.4f}"),
        compare("fig-3.8/tuned/sway_after_4.5s_m", "sway 4.5 s after switch-on, (K, tau) tuned "
                "by gradient through the delay simulation", sway45_t, unit="m",
                note=f"K = {K_tu:.4f} (loop gain {c4 * K_tu:.4f}), tau = {g_tu:.4f} T(17.5 m); "
                     f"objective: p = 8 soft max over [4.5 s, 4.5 s + T], "
                     f"{float(tr.objective):.4f} m; {len(starts)} start(s); residual in the "
                     f"last 2 periods {res_t:.4f} m; linear sigma {sig_t:.4f} omega_o "
                     f"({'stable' if sig_t < 0 else 'UNSTABLE'})"),
        compare("fig-3.8/tuned/K", "tuned gain K", K_tu),
        compare("fig-3.8/tuned/gamma", "tuned delay tau / T(17.5 m)", g_tu, unit="T"),
    ] + scan


OPERATOR_CABLES = (1.0, 1.6, 2.0, 2.25)  # the session's cable range (random_operator)


def _damping_over_cables(p, L_mid, K_loop, gamma):
    """Decay rates [1/s] of the linear loop (3.11) at each cable length of OPERATOR_CABLES for
    a design (loop gain, gamma) made at L_mid: khat = K k3(L) keeps K, the fixed delay gives
    gamma(L) = gamma T(L_mid) / T(L), the loop gain is c4(L) K (arrays broadcast)."""
    w0, b0 = linear_coefficients(p, L_mid)
    c40 = float(b0 * p.vertical_cable_projection(L_mid))
    out = []
    for L in OPERATOR_CABLES:
        w, b = linear_coefficients(p, L)
        c4 = float(b * p.vertical_cable_projection(L))
        z = jax.vmap(lambda k, g: rightmost_root(k, g, NU))(
            jnp.ravel(jnp.asarray(K_loop * c4 / c40)), jnp.ravel(jnp.asarray(gamma * float(w)
                                                                            / float(w0))))
        out.append(-np.asarray(z.real).reshape(np.shape(K_loop)) * float(w))
    return np.stack(out)


def _robust_design(p, L_mid, n=61):
    """(loop gain, gamma) at L_mid maximising the WORST decay rate over the cable range."""
    Kg, gg = np.meshgrid(np.linspace(0.05, 0.95, n), np.linspace(0.05, 0.5, n))
    worst = np.nanmin(_damping_over_cables(p, L_mid, Kg, gg), axis=0)
    i = int(np.nanargmax(worst))
    return float(Kg.flat[i]), float(gg.flat[i]), float(worst.flat[i])


def _operator_run(ctx, fraction, seed, controlled, design="max-damping"):
    p = CraneParams.scale_model()
    n_t, n_h = (3, 2) if not controlled else (4, 4)
    sess = random_operator(seed, p, n_trolley_cycles=n_t, n_hoist_cycles=n_h,
                           speed_fraction=fraction, pause_range=(4.0, 8.0))
    model = M.DoublePendulum()
    L_mid = 1.6
    w, b = linear_coefficients(p, L_mid)
    c4 = float(b * p.vertical_cable_projection(L_mid))
    T = 2 * math.pi / float(w)
    if controlled:
        if design == "max-damping":
            opt = max_damping(NU, 0.4, 0.28)
            K_loop, gam = float(opt.K), float(opt.gamma)
        else:
            K_loop, gam, _ = _robust_design(p, L_mid)
        fb = DelayedFeedback.with_loop_delay(
            K_loop / c4, gam * T, sensor_delay=0.015, servo_bandwidth=30.0,
            quantization=2 * math.pi / 10000, ramp=0.0)  # the former default, kept
        sol = simulate_feedback(model, p, sess.trolley, sess.hoist, fb, (0.0, sess.duration),
                                solver_options=DelaySolverOptions(steps_per_delay=48))
        ts, x = np.asarray(sol.ts), _offset_x(model, p, sol)
        f = np.asarray(sol.trolley_position)
        acc = np.asarray(sol.trolley_acceleration)
        L = np.asarray(sol.cable_length)
        rates = _damping_over_cables(p, L_mid, np.array(K_loop), np.array(gam))
        extra = dict(K=K_loop, gamma=gam, gain=fb.gain, delay=fb.delay,
                     rates=[float(r) for r in rates])
    else:
        ts = np.linspace(0.0, sess.duration, 3000)
        sol = simulate(model, p, sess.trolley, sess.hoist, (0.0, sess.duration), saveat=ts)
        x = np.asarray(sol.payload_offset[:, 0])
        f = np.asarray(sol.trolley_position)
        acc = np.asarray(sess.trolley.acceleration(jnp.asarray(ts)))
        L = np.asarray(sol.cable_length)
        extra = {}
    steps = sess.trolley.acceleration_steps()
    st = settling_times(ts, x, steps)
    extra["report"] = settling_report(ts, x, steps)
    return sess, ts, x, f, acc, L, st, extra, T


def _operator_figure(ctx, name, ts, x, f, acc, L, title):
    plt = figure_style()
    fig, (a, b, c) = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
    a.plot(ts, f)
    a.set(ylabel="trolley position [m]", title=title)
    b.plot(ts, L)
    b.set(ylabel="cable length [m]")
    c.plot(ts, acc, lw=0.8, label="trolley acceleration [m/s^2]")
    c.plot(ts, x, lw=1.2, label="payload sway [m]")
    c.axhline(0.005, color="k", lw=0.4, ls=":")
    c.axhline(-0.005, color="k", lw=0.4, ls=":", label="+-5 mm")
    c.set(xlabel="time [s]", ylabel="[m/s^2], [m]")
    # off the data, below the panels: a figure legend that the constrained layout makes room
    # for (an axes legend anchored below the axes pushed the y label off the canvas)
    fig.legend(*c.get_legend_handles_labels(), loc="outside lower center", ncols=3, fontsize=7)
    ctx.savefig(fig, name)


@experiment("fig-4.5", title="Operator in the loop, controller off, half speed (1:10 model)")
def fig_4_5(ctx):
    sess, ts, x, f, acc, L, st, _, T = _operator_run(ctx, 0.5, 45, controlled=False)
    _operator_figure(ctx, "fig-4.5.png", ts, x, f, acc, L,
                     "Fig. 4.5: seeded operator, controller off, half speed")
    fin = np.isfinite(st)
    return [
        compare("fig-4.5/controller-off/max_sway_m", "max payload sway", float(np.abs(x).max()),
                FIG_4_5_MAX_SWAY, unit="m", tolerance=0.5,
                reason="a different (random) operator: the sway depends on the operator's "
                       "timing relative to the period",
                note=f"seed 45, 3 back-and-forth moves, 2 hoist cycles, {sess.duration:.0f} s"),
        compare("fig-4.5/controller-off/steps_settled", "acceleration steps after which the sway "
                "fell below 5 mm before the next", float(fin.sum()),
                note=f"of {len(st)} steps (undamped model: sustained oscillation)"),
    ]


@experiment("fig-4.6", title="Operator in the loop, controller on, full speed (1:10 model)")
def fig_4_6(ctx):
    sess, ts, x, f, acc, L, st, ex, T = _operator_run(ctx, 1.0, 46, controlled=True)
    _operator_figure(ctx, "fig-4.6.png", ts, x, f, acc, L,
                     "Fig. 4.6: seeded operator, delayed feedback on, full speed")
    fin = st[np.isfinite(st)]
    n_inf = int(np.isinf(st).sum())
    n_nan = int(np.isnan(st).sum())
    rows = [
        compare("fig-4.6/controller-on/max_sway_m", "max payload sway", float(np.abs(x).max()),
                unit="m", note="during the moves (transient sway cannot be removed by feedback)"),
        compare("fig-4.6/controller-on/settle_time_max_s", "longest time to abs(sway) < 5 mm after "
                "an acceleration step", float(fin.max()) if fin.size else math.nan,
                FIG_4_6_SETTLE, unit="s", tolerance=0.0,
                reason="upper bound in the text; see steps_settled",
                note=f"{fin.size} of {len(st)} steps settled; {n_inf} did not settle in a "
                     f"window >= 4 s; {n_nan} were followed by the next stick movement "
                     "within 4 s (not measurable)"),
        compare("fig-4.6/controller-on/settle_time_median_s", "median settling time",
                float(np.median(fin)) if fin.size else math.nan, unit="s"),
        compare("fig-4.6/controller-on/steps_settled", "steps settled below 5 mm before the next",
                float(fin.size), note=f"of {len(st)}"),
        compare("fig-4.6/controller-on/peak_acceleration", "peak trolley acceleration",
                float(np.abs(acc).max()), unit="m/s^2",
                note="operator 0.5 m/s^2 (Table 4.1) plus feedback: the drive limit is exceeded "
                     "briefly"),
        compare("fig-4.6/controller-on/loop_gain", "loop gain c4 K (first-pocket optimum)",
                ex["K"], note=f"gamma = {ex['gamma']:.4f}, T = {T:.4f} s at L = 1.6 m; "
                              f"encoder 10000 counts/rev, 15 ms sensor delay, 30 rad/s servo "
                              "folded into the loop delay"),
        compare("fig-4.6/controller-on/worst_decay_rate", "smallest linear decay rate over "
                "the session's cable lengths", min(ex["rates"]), unit="1/s",
                note="at L = " + ", ".join(f"{L:g} m: {r:.3f}" for L, r in
                                          zip(OPERATOR_CABLES, ex["rates"]))
                     + " (designed at 1.6 m; the delay is fixed, gamma moves with T(L))"),
    ]
    rows += _step_rows("fig-4.6/controller-on", ex["report"])
    settled = [r["settle"] for r in ex["report"] if r["status"] == "settled"]
    rows.append(compare("fig-4.6/controller-on/settled_within_4s", "steps settled below 5 mm "
                        "within 4 s of their end", float(sum(t < 4.0 for t in settled)),
                        note=f"of {len(ex['report'])} steps; "
                             f"{sum(r['status'] != 'settled' for r in ex['report'])} had the "
                             "next stick movement before the sway settled"))
    # a design for the whole cable range: max over (K, gamma) of the WORST decay rate
    ctx.progress("robust design over the cable range")
    sess2, ts2, x2, f2, acc2, L2, st2, ex2, _ = _operator_run(ctx, 1.0, 46, controlled=True,
                                                              design="robust")
    fin2 = st2[np.isfinite(st2)]
    rows += [
        compare("fig-4.6/robust-design/loop_gain", "loop gain maximising the worst decay rate "
                "over L = 1-2.25 m", ex2["K"], note=f"gamma = {ex2['gamma']:.4f} at 1.6 m; "
                "decay rates " + ", ".join(f"{L:g} m: {r:.3f}" for L, r in
                                           zip(OPERATOR_CABLES, ex2["rates"])) + " 1/s"),
        compare("fig-4.6/robust-design/settle_time_max_s", "longest settling time, robust "
                "design", float(fin2.max()) if fin2.size else math.nan, FIG_4_6_SETTLE,
                unit="s", tolerance=0.0, reason="upper bound in the text",
                note=f"{fin2.size} of {len(st2)} steps measurable (same operator, seed 46)"),
        compare("fig-4.6/robust-design/settle_time_median_s", "median settling time, robust "
                "design", float(np.median(fin2)) if fin2.size else math.nan, unit="s"),
        compare("fig-4.6/robust-design/max_sway_m", "max payload sway, robust design",
                float(np.abs(x2).max()), unit="m"),
    ]
    rows += _step_rows("fig-4.6/robust-design", ex2["report"])
    return rows


def _step_rows(prefix, report):
    """One row per acceleration step (settled or not, with why)."""
    rows = []
    for i, r in enumerate(report, 1):
        rows.append(compare(
            f"{prefix}/step-{i:02d}/settle_time_s", f"time after step {i} ends until abs(sway) "
            "stays < 5 mm", r["settle"], unit="s",
            note=f"{r['status']}; step {r['start']:.2f}-{r['end']:.2f} s, window to the next "
                 f"stick movement {r['window']:.2f} s, peak abs(sway) in it "
                 f"{1e3 * r['peak_after']:.1f} mm, at its end {1e3 * r['sway_at_window_end']:.1f}"
                 " mm"))
    return rows
