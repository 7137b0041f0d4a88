"""Micromirror statics and pull-in: Fig. 6.1, Table 6.2 (exact row), Figs. 6.2-6.3, Table 6.4.

Dissertation Sections 6.1-6.2. The exact solution is (6.8) with the small-angle
electrostatics (5.11) as in the text; the tan/sec form (5.9) is reported beside it.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optimistix as optx

from jaxshape.mirror import MirrorParams, equilibrium_branches, exact_pull_in, pull_in_map
from jaxshape.report import HELD_OUT, compare, experiment, figure_style

# Dissertation values: references only.
TABLE_6_2_EXACT = dict(V_p=17.74, theta_p=0.418593, u_p=0.0797966)

_REASON_62 = (
    "no single kappa reproduces the published (theta_p, u_p) (see table-6.2/diagnosis rows: "
    "matching theta_p needs kappa -2.3 %, then u_p is 0.6 % high); likely a different "
    "evaluation of J_b (its formula (5.16) is printed garbled): with the aspect ratio of its "
    "tanh series inverted all three published values are within 1 % (rows "
    "table-6.2/diagnosis-inverted-Jb); our fold residual is < 1e-12"
)


@experiment("table-6.2", title="Exact pull-in of the Table 6.1 mirror (6.8)-(6.9)")
def table_6_2(ctx):
    p = MirrorParams.table_6_1()
    pi = exact_pull_in(p)
    ctx.progress(f"V_p = {float(pi.voltage):.6f} V, theta_p = {float(pi.theta):.6f}, "
                 f"u_p = {float(pi.u):.7f}")
    rows = [
        compare("table-6.2/exact/V_p", "exact pull-in voltage", pi.voltage,
                TABLE_6_2_EXACT["V_p"], unit="V", tolerance=0.01, reason=_REASON_62,
                note="(6.8)+(6.9) as one extended Newton system; small-angle (5.11)"),
        compare("table-6.2/exact/theta_p", "exact pull-in angle theta_p/theta_cr",
                pi.theta, TABLE_6_2_EXACT["theta_p"], tolerance=0.01, reason=_REASON_62),
        compare("table-6.2/exact/u_p", "exact pull-in deflection u_p/d", pi.u,
                TABLE_6_2_EXACT["u_p"], tolerance=0.01, reason=_REASON_62,
                note="u_p is the most sensitive to kappa (du_p/dkappa / u_p ~ -0.6 per unit "
                     "relative kappa)"),
        compare("table-6.2/exact/angle_deg", "exact pull-in angle", np.degrees(pi.angle),
                unit="deg"),
        compare("table-6.2/exact/kappa", "kappa (6.10) of Table 6.1 (Saint-Venant J_b)",
                p.kappa),
    ]

    # Beyond: the tan/sec electrostatics (5.9) instead of the small-angle form.
    pe = exact_pull_in(p, electrostatics="exact")
    for q, v in (("V_p", pe.voltage), ("theta_p", pe.theta), ("u_p", pe.u)):
        rows.append(compare(f"table-6.2/exact-tan/{q}", f"pull-in {q}, tan/sec (5.9)", v,
                            unit="V" if q == "V_p" else "1",
                            note="small-angle vs exact trigonometric electrostatics: "
                                 f"{100 * (float(v) / float(getattr(pi, _F[q])) - 1):+.3f} %"))

    # Beyond: implicit gradients of V_p (no differentiation through Newton iterations).
    grads = jax.grad(lambda q: exact_pull_in(q).voltage)(p)
    for name, unit in (("alpha", "V"), ("beta", "V"), ("beam_length", "V/m"), ("gap", "V/m")):
        g = float(getattr(grads, name))
        h = 1e-6 * max(abs(float(getattr(p, name))), 1e-3)
        vp = lambda x: float(exact_pull_in(eqx.tree_at(lambda q: getattr(q, name), p, x)).voltage)
        x0 = float(getattr(p, name))
        fd = (vp(x0 + h) - vp(x0 - h)) / (2 * h)
        rows.append(compare(f"table-6.2/exact/dVp_d{name}", f"dV_p/d{name} (implicit)", g,
                            unit=unit,
                            note=f"central finite difference: {fd:.8g} "
                                 f"(rel. diff {abs(g - fd) / abs(fd):.1e})"))

    # Diagnosis of the residual difference: which kappa do the published theta_p, u_p imply?
    # theta_p depends only on (kappa, alpha, beta): solve theta_p(kappa) = published value
    # by Newton with the implicit derivative d theta_p / d kappa.
    def fn(s, target_attr):
        target, attr = target_attr
        q = eqx.tree_at(lambda q: q.beam_length, p, p.beam_length * jnp.exp(-0.5 * s))
        return getattr(exact_pull_in(q), attr) - target

    for q, target in (("theta_p", TABLE_6_2_EXACT["theta_p"]),
                      ("u_p", TABLE_6_2_EXACT["u_p"])):
        attr = _F[q]
        sol = optx.root_find(fn, optx.Newton(1e-10, 1e-12), jnp.asarray(0.0), (target, attr))
        kap = float(p.kappa * np.exp(float(sol.value)))
        qp = eqx.tree_at(lambda r: r.beam_length, p, p.beam_length * jnp.exp(-0.5 * sol.value))
        pk = exact_pull_in(qp)
        rows.append(compare(f"table-6.2/diagnosis/kappa_implied_by_{q}",
                            f"kappa reproducing the published {q}", kap,
                            note=f"{100 * (kap / float(p.kappa) - 1):+.2f} % vs Table 6.1's "
                                 f"kappa; at this kappa theta_p = {float(pk.theta):.6f}, "
                                 f"u_p = {float(pk.u):.7f} (published "
                                 f"{TABLE_6_2_EXACT['theta_p']}, {TABLE_6_2_EXACT['u_p']})"))
    # A candidate for the dissertation's own J_b: the series of (5.16) with the aspect ratio
    # of the tanh argument inverted (tanh((2n+1) pi h/(2w)) instead of pi w/(2h)), one way
    # to read the garbled print. Only G J_b enters the statics (k_11 = 2 G J_b / l and
    # kappa ~ 1/(G J_b)), so scaling G by J_alt/J_b evaluates (6.8)-(6.9) with J_alt.
    w, h = float(p.beam_width), float(p.beam_thickness)
    k = 2.0 * np.arange(200) + 1.0
    j_alt = w * h**3 / 3.0 * (1.0 - 192.0 / np.pi**5 * (h / w)
                              * np.sum(np.tanh(k * np.pi * h / (2.0 * w)) / k**5))
    ratio = j_alt / float(p.torsion_constant)
    pa = exact_pull_in(eqx.tree_at(lambda q: q.shear_modulus, p, p.shear_modulus * ratio))
    for q, v in (("V_p", pa.voltage), ("theta_p", pa.theta), ("u_p", pa.u)):
        rows.append(compare(
            f"table-6.2/diagnosis-inverted-Jb/{q}",
            f"pull-in {q} with J_b's tanh aspect ratio inverted", v,
            reference=TABLE_6_2_EXACT[q], unit="V" if q == "V_p" else "1", tolerance=0.01,
            reason="candidate reading of the garbled (5.16), not the corrected J_b",
            note=f"J_alt/J_b = {ratio:.5f}, kappa = {float(p.kappa) / ratio:.4f}: with this "
                 "J_b all three published values are within 1 %; the main rows keep the "
                 "seed's corrected Saint-Venant J_b"))
    _figure_6_1(ctx, p, pi)
    return rows


_F = {"V_p": "voltage", "theta_p": "theta", "u_p": "u"}


def _figure_6_1(ctx, p, pi):
    plt = figure_style()
    br = equilibrium_branches(p, num=200 if ctx.quick else 600)
    v, th, u, st = (np.asarray(x) for x in (br.voltage, br.theta, br.u, br.stable))
    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for ax, y, lab, ref in ((axes[0], th, r"rotation $\theta_m=\hat\theta_m/\theta_{cr}$",
                             TABLE_6_2_EXACT["theta_p"]),
                            (axes[1], u, r"deflection $u_m=\hat u_m/d$", TABLE_6_2_EXACT["u_p"])):
        ax.plot(v[st], y[st], "b-", label="stable branch")
        ax.plot(v[~st], y[~st], "r--", label="unstable branch")
        ax.plot([float(pi.voltage)], [float(getattr(pi, "theta" if y is th else "u"))], "ko",
                label=f"pull-in (jaxshape) {float(pi.voltage):.3f} V")
        ax.plot([TABLE_6_2_EXACT["V_p"]], [ref], "gx", ms=10, mew=2,
                label="pull-in (dissertation, Table 6.2)")
        ax.set_xlabel("voltage V [V]")
        ax.set_ylabel(lab + " [-]")
        ax.legend()
    fig.suptitle("Fig. 6.1: equilibria vs voltage (Table 6.1 mirror, exact solution (6.8))")
    ctx.savefig(fig, "fig-6.1.png")


def _maps(ctx, figname, kappa):
    p = MirrorParams.table_6_1()
    n = 12 if ctx.quick else 41
    alphas = np.linspace(0.0, 0.9, n)
    betas = np.linspace(0.1, 1.0, n)
    th, u, vp, res = pull_in_map(p, alphas, betas, kappa=kappa)
    th, u, vp, res = (np.asarray(x) for x in (th, u, vp, res))
    ok = np.isfinite(vp)
    ctx.progress(f"kappa={kappa}: {ok.sum()} valid points, V_p in "
                 f"[{np.nanmin(vp):.3g}, {np.nanmax(vp):.3g}] V")
    l_used = float(p.beam_length * np.sqrt(float(p.kappa) / kappa))
    plt = figure_style()
    from matplotlib.colors import LogNorm

    fig, axes = plt.subplots(1, 3, figsize=(17, 4.8), constrained_layout=True)
    B, A = np.meshgrid(betas, alphas)
    for ax, z, lab in ((axes[0], th, r"pull-in angle $\theta_p$ [-]"),
                       (axes[1], u, r"pull-in deflection $u_p$ [-]"),
                       (axes[2], vp, r"pull-in voltage $V_p$ [V] (log scale)")):
        if z is vp:
            lv = np.geomspace(np.nanmin(vp), np.nanmax(vp), 21)
            cs = ax.contourf(A, B, z, levels=lv, norm=LogNorm(), cmap="viridis")
            ax.contour(A, B, z, levels=lv[::2], colors="k", linewidths=0.4)
            fig.colorbar(cs, ax=ax, label=lab, ticks=lv[::4], format="%.0f")
            cs = None
        else:
            cs = ax.contourf(A, B, z, levels=20, cmap="viridis")
            ax.contour(A, B, z, levels=10, colors="k", linewidths=0.4)
        if cs is not None:
            fig.colorbar(cs, ax=ax, label=lab)
        ax.set_xlabel(r"$\alpha = a_1/a$ [-]")
        ax.set_ylabel(r"$\beta = a_2/a$ [-]")
        ax.plot([p.alpha], [p.beta], "r*", ms=10, label="Table 6.1 electrode")
    # Beyond the text: where theta_p > 1 - u_p the mirror edge reaches the substrate
    # before the electrostatic fold, so pull-in is preempted by touch-down.
    touch = th + u - 1.0
    if np.nanmax(touch) > 0:
        axes[0].contour(A, B, touch, levels=[0.0], colors="r", linewidths=1.5)
        axes[0].plot([], [], "r-", label="edge touches substrate first (below/left)")
    for ax in axes:
        ax.legend(loc="upper right", fontsize=7)
    fig.suptitle(f"{figname}: exact pull-in, kappa = {kappa:g} (set by beam length "
                 f"l = {l_used * 1e6:.2f} um)")
    ctx.savefig(fig, f"{figname.lower().replace('. ', '-').replace(' ', '-')}.png")
    # Trends claimed by the text, checked on the computed map (fraction of grid cells).
    dvb = np.diff(vp, axis=1)
    dva = np.diff(vp, axis=0)
    dtb = np.diff(th, axis=1)
    fid = figname.lower().replace(". ", "-").replace(" ", "-")

    def frac(x):
        x = x[np.isfinite(x)]
        return float(np.mean(x < 0)) if x.size else float("nan")

    rows = [
        compare(f"{fid}/kappa-{kappa:g}/beam_length_um", "beam length giving this kappa",
                l_used * 1e6, unit="um", note="kappa set by varying l (6.10)"),
        compare(f"{fid}/kappa-{kappa:g}/frac_Vp_decreasing_in_beta",
                "fraction of the grid where V_p decreases as beta grows", frac(dvb), 1.0,
                tolerance=0.02, reason="the monotonicity the text states does not hold "
                "everywhere on the grid", note="text: V_p decreases as beta is increased"),
        compare(f"{fid}/kappa-{kappa:g}/frac_Vp_increasing_in_alpha",
                "fraction of the grid where V_p increases as alpha grows", 1.0 - frac(dva)
                if np.isfinite(frac(dva)) else float("nan"), 1.0, tolerance=0.02,
                reason="the monotonicity the text states does not hold everywhere",
                note="text: V_p increases as alpha is increased"),
        compare(f"{fid}/kappa-{kappa:g}/frac_thetap_decreasing_in_beta",
                "fraction of the grid where theta_p decreases as beta grows", frac(dtb),
                1.0 if kappa > 50 else None, tolerance=0.02,
                reason="theta_p is not monotone in beta over the whole grid",
                note="text (kappa=110): theta_p decreases as beta is increased"),
        compare(f"{fid}/kappa-{kappa:g}/V_p_table_6_1_electrode",
                "V_p at the Table 6.1 electrode (alpha 0.06, beta 0.84)",
                float(exact_pull_in(eqx.tree_at(lambda q: q.beam_length, p, l_used)).voltage),
                unit="V"),
    ]
    return rows


@experiment("fig-6.2", title="Pull-in maps over (alpha, beta) for kappa = 110")
def fig_6_2(ctx):
    return _maps(ctx, "Fig. 6.2", 110.0)


@experiment("fig-6.3", title="Pull-in maps over (alpha, beta) for kappa = 4")
def fig_6_3(ctx):
    return _maps(ctx, "Fig. 6.3", 4.0)


@experiment("table-6.4", title="Exact pull-in of the Degani et al. mirror (Table 6.3)")
def table_6_4(ctx):
    p = MirrorParams.table_6_3()
    pi = exact_pull_in(p)
    pe = exact_pull_in(p, electrostatics="exact")
    ctx.progress(f"Degani: V_p = {float(pi.voltage):.5f} V")
    return [
        compare("table-6.4/exact/V_p", "exact pull-in voltage (Table 6.3 mirror)",
                pi.voltage, HELD_OUT, unit="V"),
        compare("table-6.4/exact/theta_p", "exact pull-in angle (Table 6.3 mirror)",
                pi.theta, HELD_OUT),
        compare("table-6.4/exact/u_p", "exact pull-in deflection (Table 6.3 mirror)",
                pi.u, HELD_OUT),
        compare("table-6.4/exact/angle_deg", "exact pull-in angle (Table 6.3 mirror)",
                np.degrees(pi.angle), unit="deg"),
        compare("table-6.4/exact/kappa", "kappa of the Table 6.3 mirror", p.kappa),
        compare("table-6.4/exact-tan/V_p", "pull-in voltage with tan/sec electrostatics",
                pe.voltage, unit="V"),
    ]
