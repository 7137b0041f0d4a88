"""Chapters 8-9: nonlinear resonance of the micromirror (issue 4).

Time is nondimensional (t = tau / T, T = MirrorParams.time_scale), so every detuning sigma
is in units of 1/T; both modes share the quality factor Q. Table 6.1 parameters.
"""

import numpy as np

from jaxshape import mirror
from jaxshape.mirror import LumpedMirror, MirrorParams
from jaxshape.report import compare, experiment, figure_style

P = MirrorParams.table_6_1()


def _lumped(q, params=P):
    """The lumped model (7.8) with quality factor q for both modes (Q = 50 in Chapter 8,
    250 in Chapter 9), built when an experiment runs (after x64 is on)."""
    return LumpedMirror(params, quality_factor=q)

SIG = "sigma [1/T]"


def _plot_branch(ax, x, y, stable, color, label=None, lw=1.5):
    ys = np.where(stable, y, np.nan)
    yu = np.where(~stable, y, np.nan)
    # join stable/unstable pieces at their ends
    for i in range(1, len(y)):
        if stable[i] != stable[i - 1]:
            yu[i - 1] = y[i - 1] if stable[i - 1] else yu[i - 1]
            yu[i] = y[i]
    ax.plot(x, ys, "-", color=color, lw=lw, label=label)
    ax.plot(x, yu, "--", color=color, lw=lw)
    # plain tick values (sigma ~ 1e-4 .. 1e-3 1/T), no detached "1e-3" offset label; five
    # ticks keep the longer labels apart
    from matplotlib.ticker import MaxNLocator

    ax.xaxis.set_major_locator(MaxNLocator(5, steps=[1, 2, 2.5, 5, 10]))
    ax.ticklabel_format(axis="x", style="plain", useOffset=False)


def _segments(p, a):
    """Split a curve into pieces monotone in p (for interpolation at given p)."""
    d = np.sign(np.diff(p))
    cuts = [0] + [i + 1 for i in range(len(d) - 1) if d[i] != d[i + 1] and d[i] != 0] + [len(p)]
    out = []
    for i0, i1 in zip(cuts[:-1], cuts[1:]):
        pp, aa = p[i0:i1 + 1], a[i0:i1 + 1]
        if len(pp) > 1:
            o = np.argsort(pp)
            out.append((pp[o], aa[o]))
    return out


def _amp_diff(mms_branches, p, a, j=0):
    """For each (p, a) of another method: relative difference to the closest multiple-
    scales solution (amplitude of mode j + 1) at the same parameter."""
    segs = [s for b in mms_branches for s in _segments(b.parameter, b.amplitudes[:, j])]
    out = []
    for pi, ai in zip(p, a):
        cands = [np.interp(pi, sp, sa) for sp, sa in segs if sp[0] <= pi <= sp[-1]]
        if cands:
            out.append(min(abs(c - ai) for c in cands) / max(abs(ai), 1e-12))
    return np.array(out)


@experiment("fig-8.1", title="Frequency-response curves, V_ac = 0.2 V, Q = 50 (with shooting)")
def fig_8_1(ctx):
    plt = figure_style()
    vdcs = [5.0, 10.0, 15.0] if ctx.quick else [5.0, 10.0, 15.0, 16.5]
    fig, ax = plt.subplots(figsize=(7, 4.5))
    rows = []
    colors = plt.cm.viridis(np.linspace(0, 0.85, len(vdcs)))
    for vdc, c in zip(vdcs, colors):
        fr = mirror.frequency_response(_lumped(50.0), vdc, 0.2, sigma_range=(-1.5e-3, 5e-4))
        for b in fr.branches:
            _plot_branch(ax, b.parameter, b.amplitudes[:, 0], b.stable, c,
                         f"$V_{{dc}}$ = {vdc:g} V (multiple scales)")
        for q in fr.folds():
            ax.plot(q.p, 2 * np.hypot(*q.x), "kx", ms=5)
        folds = sorted(q.p for q in fr.folds())
        if folds:
            rows.append(compare(f"fig-8.1/V_dc={vdc:g}/sigma_fold_low", "lower fold detuning",
                                folds[0], unit="1/T"))
            rows.append(compare(f"fig-8.1/V_dc={vdc:g}/sigma_fold_high", "upper fold detuning",
                                folds[-1], unit="1/T"))
        rows.append(compare(f"fig-8.1/V_dc={vdc:g}/a1_max", "peak amplitude a_1 (multiple scales)",
                            float(np.max(fr.branches[0].amplitudes[:, 0]))))
        ctx.progress(f"V_dc = {vdc} V: {len(fr.branches[0].parameter)} points")
        if vdc == 15.0 and not ctx.quick:
            fs = mirror.frequency_response(_lumped(50.0), vdc, 0.2,
                                           sigma_range=(-1.5e-3, 5e-4), method="shooting",
                                           num_steps=64, ds=0.1)
            for k, b in enumerate(fs.branches):
                _plot_branch(ax, b.parameter, b.amplitudes[:, 0], b.stable, "tab:red",
                             "15 V shooting (7.8)" if k == 0 else None, lw=1.0)
                d = _amp_diff(fr.branches, b.parameter, b.amplitudes[:, 0])
                small = b.amplitudes[:, 0] < 0.05
                dsmall = _amp_diff(fr.branches, b.parameter[small], b.amplitudes[small, 0])
                rows.append(compare(f"fig-8.1/V_dc=15/shooting-{k}/amp_reldiff_max",
                                    "max relative amplitude difference shooting vs MMS",
                                    float(np.max(d)) if len(d) else None,
                                    note=b.label + f"; a_1 < 0.05 part: max "
                                    f"{float(np.max(dsmall)) if len(dsmall) else float('nan'):.3g}"))
            for q in [q for b in fs.branches for q in b.points]:
                rows.append(compare(f"fig-8.1/V_dc=15/shooting/{q.kind}_sigma",
                                    f"shooting {q.kind}", q.p, unit="1/T"))
    ax.set_xlabel(r"detuning $\sigma$ [1/T]  ($\Omega = \omega_1 + \sigma$, t = $\tau$/T)")
    ax.set_ylabel(r"amplitude $a_1$ [$\theta/\theta_{cr}$]")
    ax.set_title("Fig 8.1: V_ac = 0.2 V, Q = 50 (dashed: unstable)")
    ax.legend(fontsize=7)
    ctx.savefig(fig, "fig-8.1.png")
    return rows


@experiment("fig-8.2", title="Effective nonlinearity of mode 1 vs V_dc (and Fig 9.2)")
def fig_8_2(ctx):
    plt = figure_style()
    vp = float(mirror.static_equilibrium(P, 1.0).pull_in_voltage)
    vs = np.linspace(1.0, 0.995 * vp, 40 if ctx.quick else 120)
    single, two = [], []
    for v in vs:
        single.append(float(mirror.modulation_equations(_lumped(50.0), v)
                            .effective_nonlinearity()))
        two.append(float(mirror.modulation_equations(_lumped(250.0), v, case="internal-first")
                         .effective_nonlinearity()))
    single, two = np.array(single), np.array(two)
    # 2:1 crossing of the lumped model: omega_2 - 2 omega_1 = 0
    lm = LumpedMirror(P, 50.0)
    det = np.array([float(np.diff(np.asarray(lm.natural_frequencies(v)) * [2.0, 1.0])[0])
                    for v in vs])
    k = np.nonzero(np.sign(det[:-1]) != np.sign(det[1:]))[0]
    from scipy.optimize import brentq

    def g(v):
        w = np.asarray(lm.natural_frequencies(v))
        return w[1] - 2 * w[0]

    v21 = brentq(g, vs[k[0]], vs[k[0] + 1], xtol=1e-10) if len(k) else float("nan")
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    axs[0].semilogy(vs, np.abs(single), label="single-mode (Ch. 8)")
    axs[0].axvline(v21, color="gray", ls=":", label=rf"$\omega_2 = 2\omega_1$ at {v21:.3f} V")
    axs[0].set_xlabel("$V_{dc}$ [V]")
    axs[0].set_ylabel(r"$|\nu_e|$ [1/T]  (backbone $\Omega=\omega_1+\nu_e a_1^2$)")
    axs[0].set_title("Fig 8.2: effective nonlinearity (magnitude)")
    axs[0].legend(fontsize=8)
    axs[1].plot(vs, single, label="single-mode: singular at 2:1")
    axs[1].plot(vs, two, label="two-mode (9.12): regular")
    axs[1].set_ylim(-0.01, 0.01)
    axs[1].axvline(v21, color="gray", ls=":")
    axs[1].set_xlabel("$V_{dc}$ [V]")
    axs[1].set_ylabel(r"$\nu_e \propto -S_{16}$ [1/T]")
    axs[1].set_title("Fig 9.2: effective coefficient of mode 1")
    axs[1].legend(fontsize=8)
    ctx.savefig(fig, "fig-8.2.png")
    away = np.abs(vs - v21) > 0.3
    return [
        compare("fig-8.2/single-mode/fraction_negative", "fraction of V_dc (away from 2:1, "
                "|V - V_21| > 0.3 V) with nu_e < 0 (softening)", float(np.mean(single[away] < 0)),
                1.0, tolerance=1e-9,
                reason="the small-divisor singularity of the single-mode coefficient at 2:1 "
                "(the text's 'discontinuity') keeps nu_e > 0 on one side of V_21 further than "
                "0.3 V", note="V_dc with nu_e > 0: "
                f"{[round(float(v), 3) for v in vs[single > 0]]}"),
        compare("fig-9.2/two-to-one/V_dc", "V_dc of omega_2 = 2 omega_1 (singularity of S_16)",
                v21, 13.2, unit="V", tolerance=0.005,
                reason="model difference: the lumped model (7.8) crosses 2:1 at this voltage; "
                "the text's 13.2 V comes from its reduced-order-model frequencies (Fig 9.1)"),
        compare("fig-8.2/single-mode/nu_e_at_15V", "nu_e at 15 V", float(
            mirror.modulation_equations(_lumped(50.0), 15.0).effective_nonlinearity()),
            unit="1/T"),
    ]


@experiment("fig-8.3", title="Frequency-response curves, V_dc = 15 V, Q = 50, several V_ac")
def fig_8_3(ctx):
    plt = figure_style()
    fig, ax = plt.subplots(figsize=(7, 4.5))
    rows = []
    vacs = [0.05, 0.1, 0.2, 0.3]
    for vac, c in zip(vacs, plt.cm.plasma(np.linspace(0, 0.8, len(vacs)))):
        fr = mirror.frequency_response(_lumped(50.0), 15.0, vac, sigma_range=(-2.5e-3, 5e-4))
        b = fr.branches[0]
        _plot_branch(ax, b.parameter, b.amplitudes[:, 0], b.stable, c, f"$V_{{ac}}$ = {vac} V")
        rows.append(compare(f"fig-8.3/V_ac={vac:g}/n_folds", "number of folds",
                            len(fr.folds())))
    ax.set_xlabel(r"detuning $\sigma$ [1/T]")
    ax.set_ylabel(r"amplitude $a_1$ [$\theta/\theta_{cr}$]")
    ax.set_title("Fig 8.3: V_dc = 15 V, Q = 50 (dashed: unstable)")
    ax.legend(fontsize=8)
    ctx.savefig(fig, "fig-8.3.png")
    return rows


def _jumps(vs, amps):
    d = np.diff(amps)
    k = int(np.argmax(np.abs(d)))
    return 0.5 * (vs[k] + vs[k + 1]), float(d[k])


@experiment("fig-8.4", title="Force response and jump voltages, V_dc = 15 V, sigma = -0.00025, Q = 50")
def fig_8_4(ctx):
    plt = figure_style()
    sigma = -0.00025
    mms = mirror.force_response(_lumped(50.0), 15.0, sigma, v_ac_range=(0.01, 0.6))
    folds = sorted(q.p for q in mms.folds())
    rows = [
        compare("fig-8.4/multiple-scales/V_ac_jump_up", "jump-up V_ac (saddle-node)",
                folds[-1], 0.33, unit="V", tolerance=0.05, reason="numerical"),
        compare("fig-8.4/multiple-scales/V_ac_jump_down", "jump-down V_ac (saddle-node)",
                folds[0], 0.21, unit="V", tolerance=0.05, reason="numerical"),
    ]
    ctx.progress(f"multiple scales folds {folds}")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    for b in mms.branches:
        _plot_branch(ax, b.parameter, b.amplitudes[:, 0], b.stable, "tab:blue",
                     "multiple scales (8.26)")
    sh = mirror.force_response(_lumped(50.0), 15.0, sigma, v_ac_range=(0.05, 0.55),
                               method="shooting", num_steps=64, ds=0.1)
    sfolds = sorted(q.p for b in sh.branches for q in b.points if q.kind == "fold")
    ctx.progress(f"shooting folds {sfolds}")
    why = ("model difference: the text's values are those of the second-order perturbation "
           "solution; the lumped model (7.8) itself softens more at a_1 ~ 0.1-0.3 "
           "(theta_s = 0.19), so its saddle-nodes occur at lower V_ac")
    for b in sh.branches:
        _plot_branch(ax, b.parameter, b.amplitudes[:, 0], b.stable, "tab:red",
                     "shooting + continuation of (7.8)", lw=1.0)
        d = _amp_diff(mms.branches, b.parameter, b.amplitudes[:, 0])
        rows.append(compare("fig-8.4/shooting/amp_reldiff_max", "max relative amplitude "
                            "difference shooting vs multiple scales",
                            float(np.max(d)) if len(d) else None))
    if len(sfolds) >= 2:
        rows += [compare("fig-8.4/shooting/V_ac_jump_up", "jump-up V_ac, continuation of (7.8)",
                         sfolds[-1], 0.33, unit="V", tolerance=0.05, reason=why),
                 compare("fig-8.4/shooting/V_ac_jump_down", "jump-down V_ac, continuation of "
                         "(7.8)", sfolds[0], 0.21, unit="V", tolerance=0.05, reason=why)]
    # quasi-static sweeps up and down by long-time integration
    omega = float(mms.omega[0]) + sigma
    step = 0.01 if ctx.quick else 0.005
    up = np.arange(0.1, 0.45 + 1e-9, step)
    a_up = mirror.quasi_static_sweep(_lumped(50.0), 15.0, omega, up, n_periods=150)
    down = up[::-1]
    # start the down sweep on the large-amplitude orbit reached at the end of the up sweep
    a_down = mirror.quasi_static_sweep(_lumped(50.0), 15.0, omega, np.concatenate([up, down]),
                                       n_periods=150)[len(up):]
    vj_up, _ = _jumps(up, a_up)
    vj_down, _ = _jumps(down, a_down)
    rows += [compare("fig-8.4/simulation/V_ac_jump_up", "jump-up V_ac, slow sweep of (7.8)",
                     vj_up, 0.33, unit="V", tolerance=0.05, reason=why,
                     note=f"V_ac step {step} V, 150 periods per step"),
             compare("fig-8.4/simulation/V_ac_jump_down", "jump-down V_ac, slow sweep of (7.8)",
                     vj_down, 0.21, unit="V", tolerance=0.05, reason=why,
                     note=f"V_ac step {step} V, 150 periods per step")]
    ax.plot(up, a_up, "^", color="k", ms=3, label="simulation, V_ac increasing")
    ax.plot(down, a_down, "v", color="gray", ms=3, label="simulation, V_ac decreasing")
    for v in (0.33, 0.21):
        ax.axvline(v, color="tab:blue", ls=":", lw=0.8)
    ax.set_xlabel("$V_{ac}$ [V]")
    ax.set_ylabel(r"amplitude $a_1$ [$\theta/\theta_{cr}$]")
    ax.set_title("Fig 8.4 (dotted: text's jump voltages 0.33 V, 0.21 V)")
    ax.legend(fontsize=7)
    ctx.savefig(fig, "fig-8.4.png")
    return rows


@experiment("fig-8.5", title="Sensitivity of the effective nonlinearity to alpha, beta")
def fig_8_5(ctx):
    plt = figure_style()
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    rows = []
    n = 25 if ctx.quick else 60
    for ax, (name, vals) in zip(axs, [("alpha", [0.0, 0.05, 0.1]), ("beta", [0.75, 0.85, 0.95])]):
        for v in vals:
            p = MirrorParams.table_6_1(**({"alpha": v, "beta": 0.85} if name == "alpha"
                                          else {"alpha": 0.05, "beta": v}))
            vp = float(mirror.static_equilibrium(p, 1.0).pull_in_voltage)
            vs = np.linspace(1.0, 0.99 * vp, n)
            model = _lumped(50.0, p)
            nu = np.array([float(mirror.modulation_equations(model, x).effective_nonlinearity())
                           for x in vs])
            ax.semilogy(vs, np.abs(nu), label=f"{name} = {v} ($V_p$ = {vp:.2f} V)")
            rows.append(compare(f"fig-8.5/{name}={v}/nu_e_at_0.8Vp", "nu_e at 0.8 V_p",
                                float(mirror.modulation_equations(model, 0.8 * vp)
                                      .effective_nonlinearity()), unit="1/T"))
        ax.set_xlabel("$V_{dc}$ [V]")
        ax.set_ylabel(r"$|\nu_e|$ [1/T]")
        ax.set_title(f"Fig 8.5: varying {name}")
        ax.legend(fontsize=7)
    ctx.savefig(fig, "fig-8.5.png")
    return rows


def _fig_9_4_isolas(ctx, axs, vdc, fr):
    """The text's 'another small branch of solutions at sigma_1 ~ -0.00018' (11 V): search
    for equilibria of (9.13) off the continued branches (seeded Newton grid), continue
    any found; and locate the secondary (2:1) peak of a_2 on the main branch."""
    sig = np.linspace(-1e-3, 4e-4, 29 if ctx.quick else 57)
    iso, n_ok, n_off = mirror.find_isolated_branches(fr, 0.1, sig)
    for k, b in enumerate(iso):
        for j in range(2):
            _plot_branch(axs[j], b.parameter, b.amplitudes[:, j], b.stable, "tab:orange",
                         "isolated branch (9.13)" if k == 0 else None)
    rows = [compare(f"fig-9.4/V_dc={vdc:g}/n_isolated_branches", "branches of (9.13) off the "
                    "continued curve (seeded Newton search + continuation)", len(iso),
                    note=f"{n_ok} converged Newton solves at {len(sig)} sigma_1 values, "
                    f"{n_off} distinct solutions off the continued branches"
                    + (f"; isola sigma_1 range {[(round(float(b.parameter.min()), 7), round(float(b.parameter.max()), 7)) for b in iso]}" if iso else ""))]
    if vdc == 11.0:
        b = fr.branches[0]
        a2, pp = b.amplitudes[:, 1], b.parameter
        peak1 = pp[int(np.argmax(b.amplitudes[:, 0]))]
        loc = [i for i in range(1, len(a2) - 1) if a2[i] > a2[i - 1] and a2[i] >= a2[i + 1]
               and pp[i] < peak1 - 5e-5]
        if loc:
            i = max(loc, key=lambda i: a2[i])
            for j in range(2):
                axs[j].axvline(-0.00018, color="gray", ls=":", lw=0.8)
            axs[1].annotate("2:1 peak", (pp[i], a2[i]), fontsize=7)
            eqs = fr.modulation
            half = 0.5 * float(eqs.omega[1] - 2 * eqs.omega[0])
            rows.append(compare(
                "fig-9.4/V_dc=11/sigma_second_branch", "sigma_1 of the second (2:1) branch: "
                "local peak of a_2 on the main curve", float(pp[i]), -0.00018, unit="1/T",
                tolerance=0.1, reason="model difference: in the lumped model the second "
                "branch at 11 V is a small peak of a_2 ON the main curve near sigma_1 = "
                "sigma_2/2, not a separate branch; its position follows sigma_2, which "
                "differs from the text's (2:1 at 13.0 V here, 13.2 V there)",
                note=f"a_2 = {a2[i]:.3g}, a_1 = {b.amplitudes[i, 0]:.3g} there; sigma_2/2 = "
                f"{half:.4g}"))
    return rows


def _fig_9_4_shooting(ctx, axs, vdc, fr):
    """Periodic orbits of (7.8) itself near the 2:1 resonance (period 2 pi/Omega: mode 1
    at Omega, mode 2 at 2 Omega), continued in sigma_1 with Floquet stability, against
    the equilibria of (9.13)."""
    fs = mirror.frequency_response(_lumped(250.0), vdc, 0.1, sigma_range=(-1e-3, 4e-4),
                                   method="shooting", case="internal-first", num_steps=64,
                                   ds=0.1, steps=600)
    rows = []
    for k, b in enumerate(fs.branches):
        for j in range(2):
            _plot_branch(axs[j], b.parameter, b.amplitudes[:, j], b.stable, "tab:red",
                         "shooting (7.8)" if k == 0 else None, lw=0.9)
            d = _amp_diff(fr.branches, b.parameter, b.amplitudes[:, j], j)
            small = b.amplitudes[:, 0] < 0.1
            ds_ = _amp_diff(fr.branches, b.parameter[small], b.amplitudes[small, j], j)
            rows.append(compare(
                f"fig-9.4/V_dc={vdc:g}/shooting-{k}/a{j + 1}_reldiff_median",
                f"median relative difference of a_{j + 1} along the shooting curve vs the "
                "closest multiple-scales solution at the same sigma_1",
                float(np.median(d)) if len(d) else None,
                note=f"{b.label}, {len(b.parameter)} points; max {float(np.max(d)) if len(d) else float('nan'):.3g}; "
                f"a_1 < 0.1 part: median {float(np.median(ds_)) if len(ds_) else float('nan'):.3g}, "
                f"max {float(np.max(ds_)) if len(ds_) else float('nan'):.3g}"))
        for q in b.points:
            if q.kind in ("neimark-sacker", "period-doubling"):
                for j in range(2):
                    axs[j].axvline(q.p, color="m" if q.kind == "neimark-sacker" else "c",
                                   ls=":", lw=0.8)
    for kind in ("fold", "neimark-sacker", "period-doubling"):
        pts = sorted(q.p for b in fs.branches for q in b.points if q.kind == kind)
        rows.append(compare(f"fig-9.4/V_dc={vdc:g}/shooting/n_{kind}",
                            f"number of {kind} points of the periodic orbits (Floquet)",
                            len(pts), note=f"sigma_1 = {[f'{x:.3g}' for x in pts]}"))
    ctx.progress(f"V_dc = {vdc}: shooting {[len(b.parameter) for b in fs.branches]} points")
    return rows


@experiment("fig-9.4", title="Two-to-one internal resonance, Omega ~ omega_1: a1, a2 vs sigma_1")
def fig_9_4(ctx):
    plt = figure_style()
    fig, axs = plt.subplots(3, 2, figsize=(10, 9))
    rows = []
    for i, vdc in enumerate([11.0, 13.2, 15.0]):
        fr = mirror.frequency_response(_lumped(250.0), vdc, 0.1, sigma_range=(-1e-3, 4e-4),
                                       case="internal-first", ds=0.1, steps=1200)
        for b in fr.branches:
            for j in range(2):
                _plot_branch(axs[i, j], b.parameter, b.amplitudes[:, j], b.stable,
                             "tab:blue")
            n_hopf = 0
            for q in b.points:
                a = 2 * np.hypot(q.x[0::2], q.x[1::2])
                mk = {"hopf": "rs", "fold": "kx", "branch-point": "g^"}[q.kind]
                for j in range(2):
                    axs[i, j].plot(q.p, a[j], mk, ms=5)
                    if q.kind == "hopf":  # close Hopf pairs: labels right and left
                        axs[i, j].annotate("H", (q.p, a[j]), textcoords="offset points",
                                           xytext=(4, 0) if n_hopf % 2 == 0 else (-11, 0),
                                           va="center", fontsize=8)
                n_hopf += q.kind == "hopf"
        for kind in ("hopf", "fold"):
            pts = sorted(q.p for b in fr.branches for q in b.points if q.kind == kind)
            rows.append(compare(f"fig-9.4/V_dc={vdc:g}/n_{kind}", f"number of {kind} points",
                                len(pts), note=f"sigma_1 = {[f'{x:.3g}' for x in pts]}"))
        rows += _fig_9_4_isolas(ctx, axs[i], vdc, fr)
        if not ctx.quick and vdc == 13.2:  # the 2:1 case; one voltage keeps the run short
            rows += _fig_9_4_shooting(ctx, axs[i], vdc, fr)
        for j in range(2):
            axs[i, j].set_xlabel(r"$\sigma_1$ [1/T]")
            axs[i, j].set_ylabel(f"$a_{j + 1}$ [1]")
            axs[i, j].set_title(f"V_dc = {vdc} V", fontsize=9)
            if vdc == 13.2 and not ctx.quick:
                axs[i, j].legend(fontsize=7)
        ctx.progress(f"V_dc = {vdc}")
    fig.suptitle("Fig 9.4: V_ac = 0.1 V, Q = 250. Blue: modulation equations (9.13) (H: Hopf, "
                 "x: fold); red: shooting of (7.8)\n(magenta dotted: Neimark-Sacker); dashed: "
                 "unstable; gray dotted: text's second branch at -0.00018", fontsize=9)
    ctx.savefig(fig, "fig-9.4.png")
    return rows


@experiment("fig-9.6", title="Two-to-one internal resonance, Omega ~ omega_2: a1, a2 vs sigma_1")
def fig_9_6(ctx):
    plt = figure_style()
    fig, axs = plt.subplots(3, 2, figsize=(10, 9))
    rows = []
    refs = {13.2: (-0.000073, 0.000058), 15.0: (-0.0006, -0.00055)}
    for i, vdc in enumerate([11.0, 13.2, 15.0]):
        fr = mirror.frequency_response(_lumped(250.0), vdc, 0.1, sigma_range=(-1.5e-3, 6e-4),
                                       case="internal-second", ds=0.1, steps=1200)
        for b in fr.branches:
            for j in range(2):
                _plot_branch(axs[i, j], b.parameter, b.amplitudes[:, j], b.stable,
                             "tab:orange" if b.label.startswith("switched") else "tab:blue")
        bps = sorted(q.p for q in fr.branches[0].points if q.kind == "branch-point")
        for x in bps:
            for j in range(2):
                axs[i, j].axvline(x, color="green", ls=":", lw=0.8)
        for x in refs.get(vdc, ()):  # the text's pitchforks, for comparison
            for j in range(2):
                axs[i, j].axvline(x, color="gray", ls="--", lw=0.6)
        if vdc in refs and len(bps) >= 2:
            lo, hi = refs[vdc]
            why = ("model difference: 2:1 detuning sigma_2 = omega_2 - 2 omega_1 of the lumped "
                   "model at this V_dc differs from the text's (its 2:1 voltage is 13.0 V, "
                   "not 13.2 V), which moves the pitchforks")
            rows.append(compare(f"fig-9.6/V_dc={vdc:g}/sigma_pitchfork_low", "pitchfork of the "
                                "single-mode solution (lower)", bps[0], lo, unit="1/T",
                                tolerance=0.1, reason=why))
            rows.append(compare(f"fig-9.6/V_dc={vdc:g}/sigma_pitchfork_high", "pitchfork of the "
                                "single-mode solution (upper)", bps[-1], hi, unit="1/T",
                                tolerance=0.1, reason=why))
        else:
            rows.append(compare(f"fig-9.6/V_dc={vdc:g}/n_pitchfork", "number of pitchforks",
                                len(bps)))
        for j in range(2):
            axs[i, j].set_xlabel(r"$\sigma_1$ [1/T]  ($\Omega = \omega_2 + \sigma_1$)")
            axs[i, j].set_ylabel(f"$a_{j + 1}$ [1]")
            axs[i, j].set_title(f"V_dc = {vdc} V (green dotted: pitchforks; gray dashed: "
                                "the text's)" if vdc in refs else
                                f"V_dc = {vdc} V (dotted: pitchforks)", fontsize=9)
        ctx.progress(f"V_dc = {vdc}: pitchforks {bps}")
    fig.suptitle("Fig 9.6: V_ac = 0.1 V, Q = 250, modulation equations (9.15)")
    ctx.savefig(fig, "fig-9.6.png")
    return rows


@experiment("fig-9.10", title="Force response, Omega ~ omega_2, V_dc = 13.2 V, sigma_1 = -0.00002")
def fig_9_10(ctx):
    plt = figure_style()
    fr = mirror.force_response(_lumped(250.0), 13.2, -0.00002, v_ac_range=(1e-3, 0.5),
                               case="internal-second", ds=0.1, steps=1200)
    rows = []
    bps = sorted(q.p for q in fr.branches[0].points if q.kind == "branch-point")
    folds = sorted(q.p for b in fr.branches for q in b.points if q.kind == "fold")
    why = ("model difference: sigma_2 of the lumped model at 13.2 V differs from the text's "
           "(2:1 at 13.0 V here)")
    if bps:
        rows.append(compare("fig-9.10/V_dc=13.2/V_ac_pitchfork", "pitchfork of the single-mode "
                            "solution", bps[0], 0.011, unit="V", tolerance=0.1, reason=why))
    if folds:
        rows.append(compare("fig-9.10/V_dc=13.2/V_ac_saddle_node", "saddle-node of the two-mode "
                            "solution", folds[-1], 0.315, unit="V", tolerance=0.1, reason=why,
                            note=f"all folds: {[f'{x:.4g}' for x in folds]}"))
    fig, axs = plt.subplots(1, 2, figsize=(10, 4))
    seen = set()
    for b in fr.branches:
        two = b.label.startswith("switched")
        name = ("two-mode solution (from the pitchfork)" if two
                else r"single-mode solution ($a_1 = 0$)")
        for j in range(2):
            _plot_branch(axs[j], b.parameter, b.amplitudes[:, j], b.stable,
                         "tab:orange" if two else "tab:blue",
                         name if j == 0 and name not in seen else None)
        seen.add(name)
    for j in range(2):
        for v in (0.011, 0.315):
            axs[j].axvline(v, color="gray", ls=":", lw=0.8,
                           label="text's values" if j == 0 and v == 0.011 else None)
        axs[j].set_xlabel("$V_{ac}$ [V]")
        axs[j].set_ylabel(f"$a_{j + 1}$ [1]")
    # below the panels, off the branches
    fig.legend(*axs[0].get_legend_handles_labels(), loc="outside lower center", ncol=3,
               fontsize=7)
    fig.suptitle("Fig 9.10 (dotted: text's 0.011 V pitchfork, 0.315 V saddle-node)")
    ctx.savefig(fig, "fig-9.10.png")
    return rows


@experiment("fig-9.3", title="Time histories and phase portraits at the text's operating points (Figs 9.3, 9.5, 9.7-9.9)")
def fig_9_3(ctx):
    plt = figure_style()
    rows = []
    n_per = 1200 if ctx.quick else 2500
    cases = [("fig-9.3", 13.21, -0.0002, "internal-first"),
             ("fig-9.5", 11.0, 0.0, "internal-first"),
             ("fig-9.5", 13.2, 0.0, "internal-first"),
             ("fig-9.5", 15.0, 0.0, "internal-first"),
             ("fig-9.7", 11.0, 0.0, "internal-second"),
             ("fig-9.8", 13.2, 0.0, "internal-second"),
             ("fig-9.9", 15.0, 0.0, "internal-second")]
    fig, axs = plt.subplots(len(cases), 2, figsize=(11, 2.5 * len(cases)))
    T_ms = float(P.time_scale) * 1e3  # model time unit T in ms (axes in ms, no offsets)
    for i, (fid, vdc, s1, case) in enumerate(cases):
        eqs = mirror.modulation_equations(_lumped(250.0), vdc, case=case)
        w_exc = float(eqs.omega[eqs.resonant]) + s1
        period = 2 * np.pi / w_exc
        t_end = n_per * period
        ts = np.linspace(t_end - 40 * period, t_end, 4000)
        _, ys = mirror.simulate(_lumped(250.0), vdc, 0.1, w_exc, t_end=t_end, ts=ts)
        th = ys[:, 0]
        # envelope modulation over the last 40 periods: periodic if ~0
        # (window: one response period, two forcing periods when mode 1 answers at Omega/2)
        win = 200 if case == "internal-second" else 100
        env = np.array([th[k:k + win].max() - th[k:k + win].min()
                        for k in range(0, 4000 - win + 1, win)])
        mod = float((env.max() - env.min()) / max(env.mean(), 1e-12))
        axs[i, 0].plot((ts - ts[0]) * T_ms, th, lw=0.6)
        axs[i, 0].set_xlabel(r"$t - t_0$ [ms]")
        axs[i, 0].set_ylabel(r"$\theta$ [$\theta_{cr}$]")
        axs[i, 0].set_title(f"{fid}: V_dc = {vdc} V, $\\sigma_1$ = {s1} /T, {case}; last 40 "
                            f"periods, $t_0$ = {ts[0] * T_ms:.4g} ms", fontsize=8)
        axs[i, 1].plot(ys[:, 0], ys[:, 2] / T_ms, lw=0.5, label="simulation of (7.8)")
        # modulation-equation equilibrium reconstructed to second order. Seeded from the
        # modal amplitudes the simulation reached (near 2:1 several solutions coexist and
        # a fixed guess may land on an unstable one, e.g. the single-mode solution of
        # Fig 9.8), then from fixed guesses if that Newton fails.
        x_sim = mirror.modulation_state_from_response(eqs, ts[:-1], ys[:-1], s1)
        found = None
        for x0 in [x_sim] + [np.zeros(eqs.n_state) + np.eye(eqs.n_state)[0] * a
                             for a in (0.1, 0.01, 0.0)]:
            x, ok, stable = mirror.modulation_equilibrium(eqs, x0, s1, 0.1)
            if ok and (found is None or (stable and not found[2])):
                found = (x, x0 is x_sim, stable)
            if ok and stable:
                break
        if found is not None:
            x, seeded, stable = found
            tt = np.linspace(0, 2 * period * (2 if case == "internal-second" else 1), 400)
            yy = np.asarray(eqs.response(x, s1, 0.1, tt))
            dt = tt[1] - tt[0]
            axs[i, 1].plot(yy[0], np.gradient(yy[0], dt) / T_ms, "r--", lw=0.8,
                           label="multiple scales, 2nd order (equilibrium of the "
                           "modulation equations)")
            axs[i, 1].set_title(f"phase portrait; multiple-scales solution "
                                f"{'stable' if stable else 'UNSTABLE'}", fontsize=8)
            a_mms = np.asarray(eqs.amplitudes(x))
            seed_note = (f"multiple-scales equilibrium {'stable' if stable else 'unstable'}, "
                         f"Newton seeded {'from the simulated modal amplitudes' if seeded else 'by a fixed guess'}")
        else:
            a_mms = np.full(2, np.nan)
            seed_note = "no multiple-scales equilibrium found"
        axs[i, 1].set_xlabel(r"$\theta$ [$\theta_{cr}$]")
        axs[i, 1].set_ylabel(r"$d\theta/dt$ [$\theta_{cr}$/ms]")
        Y1 = 2 * abs(np.mean(th[-1000:] * np.exp(-1j * w_exc * ts[-1000:])))
        Yh = 2 * abs(np.mean(th[-2000:] * np.exp(-0.5j * w_exc * ts[-2000:])))
        a_num = Yh if case == "internal-second" else Y1
        if mod < 1e-2 and np.isfinite(a_mms[0]) and a_mms[0] > 1e-6:
            rows.append(compare(f"{fid}/V_dc={vdc:g}/sigma_1={s1:g}/{case}/a1_reldiff",
                                "relative difference of a_1: simulation (harmonic at "
                                "k_1 Omega) vs multiple scales", abs(a_num - a_mms[0]) / a_num,
                                note=f"simulation {a_num:.4g}, multiple scales {a_mms[0]:.4g}; "
                                + seed_note))
        rows.append(compare(f"{fid}/V_dc={vdc:g}/sigma_1={s1:g}/{case}/envelope_modulation",
                            "relative envelope modulation of theta (0: periodic)", mod,
                            note=f"theta harmonics at Omega: {Y1:.4g}, Omega/2: {Yh:.4g}; "
                            "multiple-scales "
                            f"a = {np.round(a_mms, 4).tolist()} ({seed_note})"))
        ctx.progress(f"{fid} {vdc} V done (modulation {mod:.3g})")
    # one legend for all panels, above them (constrained layout keeps it clear)
    fig.legend(*axs[0, 1].get_legend_handles_labels(), loc="outside upper center", ncol=2,
               fontsize=8)
    ctx.savefig(fig, "fig-9.3.png")
    return rows
